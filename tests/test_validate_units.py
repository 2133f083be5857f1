"""The gyro's unit check: the tilt residual of several gyro scales integrated side by side."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from esekf.paths import sample_log
from esekf.readers import read_log
from esekf.validate import G0, _cross, gyro_tilt_residuals, row_norms


def _residual_with_scipy(gyr, acc, t_ns, scale, window=20):
    """The tilt residual as its docstring defines it, integrated with scipy's rotations."""
    m = gyr.shape[0] // window
    dt = np.diff(t_ns, append=t_ns[-1] + (t_ns[-1] - t_ns[-2])) * 1e-9
    na = row_norms(acc)
    calm = (np.abs(na - G0) < 0.05 * G0)[: m * window].reshape(m, window).all(axis=1)
    first = np.arange(m) * window
    u0 = acc[first] / na[first, None]
    u1 = acc[first + window - 1] / na[first + window - 1, None]
    v = u0
    for j in range(window - 1):
        v = Rotation.from_rotvec(-scale * gyr[first + j] * dt[first + j, None]).apply(v)
    moved = np.arccos(np.clip(np.sum(u0 * u1, axis=1), -1.0, 1.0))
    sel = calm & (moved > np.radians(2.0))
    return float(np.median(np.arccos(np.clip(np.sum(v[sel] * u1[sel], axis=1), -1.0, 1.0))))


def test_tilt_residuals_of_several_scales_match_scipy():
    try:
        log = read_log(sample_log())
    except FileNotFoundError:
        pytest.skip("no bundled sample log in datasets/")
    scales = (1.0, np.pi / 180.0, 0.5, 2.0)
    got = gyro_tilt_residuals(log.gyr_b, log.acc_b, log.t_ns, scales)
    want = [_residual_with_scipy(log.gyr_b, log.acc_b, log.t_ns, s) for s in scales]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # the gyro is in rad/s: read so, it predicts the tilt best
    assert got[0] == min(got)


rows3 = arrays(np.float64, st.tuples(st.integers(1, 20), st.just(3)),
                     elements=st.floats(allow_nan=True, allow_infinity=True))  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(rows3, st.data())
def test_cross_is_numpys_bit_for_bit(a, data):
    b = data.draw(arrays(np.float64, a.shape, elements=st.floats(allow_nan=True, allow_infinity=True)))
    with np.errstate(all="ignore"):  # inf * 0 and inf - inf: NaN, on both sides
        np.testing.assert_array_equal(_cross(a, b), np.cross(a, b))
