"""The Results' record fields are the kernel's record rows, taken apart exactly.

The truth is one call of the compiled loop over the whole log, its (N, N_REC) rows kept:
run_filter's chunked run (several chunks here) must give each field bit for bit, the
variances as their square roots, with and without the magnetometer offset's states."""

from __future__ import annotations

import numpy as np
import pytest

from esekf.config import FilterConfig
from esekf.kernel import layout as L
from esekf.kernel.loop import new_state, no_aids, run_log, time_steps
from esekf.run import CHUNK, run_filter
from esekf.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def sim():
    s = simulate(SimConfig(duration_s=120.0, seed=3, mag_hard_iron_ut=(20.0, -10.0, 5.0)))
    assert len(s.log) > 2 * CHUNK  # the records go through more than one chunk
    return s


def kernel_rows(log, config: FilterConfig) -> np.ndarray:
    p = config.to_params()
    x, P, aux, rec = new_state(p)
    n = len(log)
    rows = np.full((n, L.N_REC), np.nan)
    run_log(
        time_steps(log.t_ns), log.gyr_b, log.acc_b, log.mag_b, log.mag_new, p, x, P, aux, rec,
        np.empty((n, 4)), np.empty((n, 3)), np.empty((n, L.N_ERR)), rows, np.empty(n, np.uint32),
        np.empty((0, L.N_ERR, L.N_ERR)), *no_aids(),
    )  # fmt: skip
    return rows


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("offset_sigma", [0.0, 1.0])
def test_record_fields_are_the_kernel_rows(sim, offset_sigma):
    # without the offset's states and without the hard-iron fit, which records its offset there
    config = FilterConfig(mag_offset_sigma=offset_sigma, mag_iron_tau=0.0 if offset_sigma == 0.0 else 300.0)
    rows = kernel_rows(sim.log, config)
    r = run_filter(sim.log, config, aids=())
    assert np.count_nonzero(r.mag_nis) > 1000 and np.count_nonzero(r.acc_nis) > 1000
    assert same(r.acc_innov, rows[:, L.R_ACC_INNOV : L.R_ACC_INNOV + 2])
    assert same(r.acc_nis, rows[:, L.R_ACC_NIS])
    assert same(r.acc_sigma, np.sqrt(rows[:, L.R_ACC_VAR]))
    assert same(r.mag_innov, rows[:, L.R_MAG_INNOV : L.R_MAG_INNOV + 2])
    assert same(r.mag_nis, rows[:, L.R_MAG_NIS])
    assert same(r.mag_norm_dev, rows[:, L.R_MAG_NORM_DEV])
    assert same(r.mag_dip_dev, rows[:, L.R_MAG_DIP_DEV])
    offset = rows[:, L.R_MAG_OFFSET : L.R_MAG_OFFSET + 3]
    sigma = np.sqrt(rows[:, L.R_MAG_OFFSET_VAR : L.R_MAG_OFFSET_VAR + 3])
    if offset_sigma:
        assert np.all(sigma[-1] > 0) and np.any(offset[-1] != 0)
        assert same(np.ascontiguousarray(r.mag_offset), offset)
        assert same(np.ascontiguousarray(r.mag_offset_sigma), sigma)
    else:  # no states: zeros, as the kernel writes there
        assert not np.any(offset) and not np.any(sigma)
        assert not np.any(r.mag_offset) and not np.any(r.mag_offset_sigma)
