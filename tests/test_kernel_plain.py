"""The plain filter's loop against the general one, bit for bit.

esekf.kernel.loop.run_log runs a log that cannot carry the states beyond [dtheta, db]
(magnetometer offset, gyro scale) through a copy of its loop compiled with those states
known to be off (run_log_plain), any other through the general copy (run_log_general).
Both come from one source, and on a run without those states they must give every output
bit for bit, through the branches: gaps, dropped samples, bad and saturated gyro samples,
bad magnetometer samples, disturbances, gating and its timeouts, rest, both conventions and
error frames, the field direction, the delays, the hard-iron fit, an aiding stream.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from esekf import native
from esekf.config import FilterConfig
from esekf.kernel import extend
from esekf.kernel import layout as L
from esekf.run import run_arrays, run_filter
from esekf.simulate import SimConfig, simulate

CONFIGS = {
    "default": {},
    "6D": {"use_mag": False},
    "JPL global": {"convention": "jpl", "error": "global"},
    "vector coupled": {"mag_mode": "vector", "decouple": False, "acc_lp_order": 1.0},
    "delays, no fit": {"imu_delay": 0.004, "mag_delay": 0.003, "mag_iron_tau": 0.0},
    "tight gates": {"acc_gate": 2.0, "mag_gate": 1.0, "acc_gate_timeout": 0.2, "mag_gate_timeout": 0.3},
}


@pytest.fixture(scope="module")
def sim():
    return simulate(SimConfig(duration_s=60.0, seed=11, rest_breaks=2, lin_acc_episodes=3, mag_disturbances=2,
                              mag_hard_iron_ut=(15.0, -8.0, 4.0), aid_rate_hz=10.0, aid_gaps=1,
                              aid_yaw_offset_deg=25.0))  # fmt: skip


def _outputs(r) -> dict[str, np.ndarray]:
    out = {k: v for k, v in vars(r).items() if isinstance(v, np.ndarray)}
    for i, s in enumerate(r.aids):
        out.update({f"aid{i}.{k}": v for k, v in vars(s).items() if isinstance(v, np.ndarray)})
    return out


def _plain_and_general(monkeypatch, run):
    """run() through run_log (the plain copy for these configurations) and through the general
    copy, numba's own code both times."""
    monkeypatch.setenv(native.ENV, "0")
    a = run()
    monkeypatch.setitem(native.ENTRY_POINTS, "run_log_plain", ("esekf.kernel.loop", "run_log_general"))
    b = run()
    return _outputs(a), _outputs(b)


def _assert_same(a, b) -> None:
    assert a.keys() == b.keys() and len(a) > 10
    for k in a:
        assert a[k].shape == b[k].shape and a[k].tobytes() == b[k].tobytes(), k


def _corrupted(sim):
    """The log's arrays with dropped samples, a gap, a non-finite and a saturated gyro sample
    and non-finite magnetometer samples."""
    log = sim.log
    keep = np.ones(len(log), bool)
    keep[3000:3004] = False  # dropped samples
    t = log.t_ns[keep].copy()
    t[6000:] += 800_000_000  # a gap of 0.8 s, beyond max_dt
    g, a, m = log.gyr_b[keep].copy(), log.acc_b[keep].copy(), log.mag_b[keep].copy()
    g[4000, 1] = np.nan
    g[4500] = (40.0, 0.0, 0.0)  # beyond gyr_saturation
    m[5000:5010, 2] = np.nan
    return t, g, a, m, log.mag_new[keep].copy()


@pytest.mark.parametrize("name", list(CONFIGS))
def test_the_plain_loop_gives_the_general_loops_bits(sim, monkeypatch, name):
    config = FilterConfig().with_overrides(**CONFIGS[name])
    p = config.to_params()
    assert not extend.may_extend(p, np.zeros(L.N_AUX)), "the configuration must take the plain loop"
    log = dataclasses.replace(sim.log, aids=(sim.aid,))
    a, b = _plain_and_general(monkeypatch, lambda: run_filter(log, config, store_cov=True))
    _assert_same(a, b)
    assert np.isfinite(a["q_wb"]).all()


@pytest.mark.parametrize("name", ["default", "JPL global", "tight gates"])
def test_the_plain_loop_gives_the_general_loops_bits_on_bad_samples(sim, monkeypatch, name):
    config = FilterConfig().with_overrides(**CONFIGS[name])
    t, g, a_, m, mn = _corrupted(sim)
    a, b = _plain_and_general(monkeypatch, lambda: run_arrays(t, g, a_, m, mn, config, store_cov=True))
    _assert_same(a, b)
    assert np.isfinite(a["q_wb"]).all()


def test_a_run_with_the_extra_states_takes_the_general_loop(sim, monkeypatch):
    aux = np.zeros(L.N_AUX)
    assert extend.copy_for(FilterConfig().to_params(), aux) == "run_log_plain"
    for config in (FilterConfig(mag_offset_sigma=1.0), FilterConfig(gyr_scale_sigma=0.01)):
        assert extend.copy_for(config.to_params(), aux) == "run_log_general"
    for flag in (L.A_MO_INIT, L.A_GS_INIT):  # a state that already carries them
        on = aux.copy()
        on[flag] = 1.0
        assert extend.copy_for(FilterConfig().to_params(), on) == "run_log_general"
    # and the runs go there, through the same choice the native library's loader makes
    monkeypatch.setenv(native.ENV, "0")
    taken: list[str] = []
    real = native.numba_entry
    monkeypatch.setattr(native, "numba_entry", lambda name: taken.append(name) or real(name))
    run_filter(sim.log, FilterConfig(gyr_scale_sigma=0.01))
    assert {n for n in taken if n.startswith("run_log")} == {"run_log_general"}
    taken.clear()
    run_filter(sim.log, FilterConfig())
    assert {n for n in taken if n.startswith("run_log")} == {"run_log_plain"}


def test_loading_for_a_run_loads_the_copy_its_configuration_takes(monkeypatch):
    """esekf.compiled.load (the compile notice's and the native build's list) names the copy
    the run will take: the plain one for the defaults, the general one for extra states."""
    from esekf import compiled
    from esekf.kernel import loop

    assert compiled._calls(False)[0][0] is loop.run_log_plain
    assert compiled._calls(False, general=True)[0][0] is loop.run_log_general
    monkeypatch.setenv(native.ENV, "0")
    seen: list[bool] = []
    monkeypatch.setattr(
        compiled, "_calls", lambda smoother, csv=False, general=False: seen.append(general) or []
    )
    compiled.load(enabled=False)
    compiled.load(enabled=False, config=FilterConfig(gyr_scale_sigma=0.01))
    compiled.load(enabled=False, config=FilterConfig(mag_offset_sigma=0.5))
    assert seen == [False, True, True]
