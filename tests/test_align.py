"""A slower sensor onto the IMU timeline: esekf.readers.align against a plain loop."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from esekf.readers.align import align_mag


def _by_loop(t_imu, t_mag, mag):
    """The definition: the latest sample stamped at or before each IMU stamp; new at the
    first IMU sample it applies to."""
    out, new, last = [], [], -1
    for t in t_imu:
        j = max((k for k in range(len(t_mag)) if t_mag[k] <= t), default=-1)
        out.append(mag[max(j, 0)])
        new.append(j >= 0 and j > last)
        last = max(last, j)
    return np.array(out), np.array(new)


def test_a_sample_stamped_at_an_imu_stamp_is_used_there():
    t_imu = np.array([0, 10, 20, 30, 40])
    t_mag = np.array([10, 25, 40])
    mag = np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    m, new = align_mag(t_imu, t_mag, mag)
    np.testing.assert_array_equal(new, [False, True, False, True, True])
    np.testing.assert_array_equal(m[:, 0], [1.0, 1.0, 1.0, 2.0, 3.0])


@given(
    st.lists(st.integers(0, 200), min_size=1, max_size=40),
    st.lists(st.integers(0, 200), min_size=1, max_size=40),
)
def test_alignment_is_its_definition(imu, mag_t):
    t_imu = np.array(sorted(set(imu)), dtype=np.int64)
    t_mag = np.array(sorted(mag_t), dtype=np.int64)
    mag = np.arange(3 * t_mag.size, dtype=np.float64).reshape(-1, 3)
    m, new = align_mag(t_imu, t_mag, mag)
    # of equal stamps the later sample wins: the loop's max index does the same
    m_ref, new_ref = _by_loop(t_imu, t_mag, mag)
    np.testing.assert_array_equal(m, m_ref)
    np.testing.assert_array_equal(new, new_ref)
