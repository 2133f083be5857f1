"""imu_delay: the reported attitude carried forward over the IMU's lag, on a simulator whose
IMU lags its ground truth by a known time, and by its definition against quatlib."""

from __future__ import annotations

import re

import numpy as np
import pytest

import quatlib
from esekf.config import FilterConfig
from esekf.metrics import score
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from esekf.smoother import smooth

FAST = {"duration_s": 60.0, "rate_hz": 250.0, "max_rate": 5.0, "rate_bandwidth_hz": 1.0}
LAG_S = 0.008  # two samples at 250 Hz
# the simulated gyro's noise, no magnetometer lag
SIM = FilterConfig(gyr_noise=2e-4, gyr_bias_rw=2e-5, mag_delay=0.0, imu_delay=0.0)


@pytest.fixture(scope="module")
def lagging():
    return simulate(SimConfig(seed=5, imu_delay_s=LAG_S, **FAST))


@pytest.fixture(scope="module")
def prompt():
    """The same sensor samples as ``lagging`` (the delay moves only the truth), with the
    truth of an IMU that does not lag: what compensation must reach."""
    return simulate(SimConfig(seed=5, imu_delay_s=0.0, **FAST))


def test_compensation_removes_the_error_of_a_lagging_imu(lagging, prompt):
    """With the known lag compensated, the error is what the same filter makes on an IMU
    without a lag (within the few per cent that carrying the attitude forward by one
    sample's rate, first order, leaves), instead of five times that."""
    gt, mask = lagging.q_wb, lagging.moving
    np.testing.assert_array_equal(prompt.log.gyr_b, lagging.log.gyr_b)
    runs = {d: run_filter(lagging.log, SIM.with_overrides(imu_delay=d)) for d in (0.0, LAG_S, 2 * LAG_S)}
    late, fixed, double = (score(runs[d].q_wb, gt, mask) for d in (0.0, LAG_S, 2 * LAG_S))
    best = score(run_filter(prompt.log, SIM).q_wb, prompt.q_wb, mask)
    assert abs(fixed.total - best.total) < 0.05 * best.total, (fixed, best)
    assert late.total > 2.0 * best.total, (late, best)  # the lag matters on this motion
    assert fixed.inclination < 0.2 * late.inclination, (late, fixed)
    # twice the lag is about as wrong as none: the sign and the size are right
    assert double.total > 0.8 * late.total
    # only the report moves: the state, its covariance and the updates are those of d = 0
    for d in (LAG_S, 2 * LAG_S):
        np.testing.assert_array_equal(runs[d].bias, runs[0.0].bias)
        np.testing.assert_array_equal(runs[d].flags, runs[0.0].flags)


@pytest.mark.parametrize(
    "kw", [{}, {"convention": "jpl"}, {"error": "global"}, {"convention": "jpl", "error": "global"}]
)
def test_the_report_is_the_state_turned_by_the_rate_less_the_bias(lagging, kw):
    """q_wb(d) = q_wb(0) (x) Exp((w - b) d) with Hamilton q_wb, whatever the convention."""
    log = lagging.log.slice(0, 4000)
    d = 0.004
    state = run_filter(log, SIM.with_overrides(**kw))
    rep = run_filter(log, SIM.with_overrides(imu_delay=d, **kw))
    want = quatlib.product(state.q_wb, quatlib.Exp((log.gyr_b - state.bias) * d))
    assert quatlib.angle_between(rep.q_wb[1:], want[1:]).max() < 1e-12
    # the rate is real: the report differs from the state by |w - b| d
    turned = quatlib.angle_between(rep.q_wb, state.q_wb)
    assert turned.max() > 0.5 * d * np.linalg.norm(log.gyr_b, axis=1).max()


def test_smoother_compensates_the_lag(lagging, prompt):
    gt, mask = lagging.q_wb, lagging.moving
    for method in ("rts", "two-filter", "combined"):
        late = score(smooth(lagging.log, SIM, method=method).q_wb, gt, mask)
        fixed = score(smooth(lagging.log, SIM.with_overrides(imu_delay=LAG_S), method=method).q_wb, gt, mask)
        best = score(smooth(prompt.log, SIM, method=method).q_wb, prompt.q_wb, mask)
        assert abs(fixed.total - best.total) < 0.03 * best.total, (method, fixed, best)
        assert late.total > 2.0 * best.total, (method, late, best)


def test_a_delay_in_seconds_is_refused():
    with pytest.raises(ValueError, match="imu_delay: expected seconds"):
        FilterConfig(imu_delay=2.5)
    assert FilterConfig(imu_delay=-0.003).imu_delay == -0.003  # a lead is allowed


def test_evaluate_finds_the_lag_of_the_simulated_imu(tmp_path, capsys):
    """`esekf evaluate --lag` on BROAD-format files of two simulated trials whose IMU lags the
    truth by LAG_S: the delay it reports is the simulated one, and the error there is lower."""
    import json

    from cli_logs import Motion, write_broad_mat

    from esekf.cli import main

    paths = []
    for seed in (7, 8):
        s = simulate(SimConfig(seed=seed, imu_delay_s=LAG_S, **{**FAST, "duration_s": 30.0}))
        m = Motion(s.log.t_ns, s.q_wb, s.log.gyr_b, s.log.acc_b, s.log.mag_b, s.moving)
        paths.append(str(write_broad_mat(tmp_path / f"lag{seed}.mat", m, rate_hz=FAST["rate_hz"])))
    cfg = tmp_path / "sim.toml"
    cfg.write_text(SIM.to_toml())
    assert main(["evaluate", *paths, "--config", str(cfg), "--lag", "--json", "-q"]) == 0
    lag = json.loads(capsys.readouterr().out)["imu_delay"]
    assert abs(lag["seconds"] - LAG_S) < 0.0005, lag
    assert lag["logs"] == 2 and lag["what"] == "total"
    assert lag["error_deg"] < 0.5 * lag["error_at_zero_deg"]
    assert main(["evaluate", *paths, "--config", str(cfg), "--lag", "-q", "--6d"]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    m = re.match(r"IMU lag behind the truth: (-?[\d.]+) ms over 2 log\(s\) \(mean inclination ", line)
    assert m and abs(float(m.group(1)) * 1e-3 - LAG_S) < 0.0005, line
