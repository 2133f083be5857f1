"""The smoothers (RTS, two-filter, and their combination): better than the forward filter
where the model holds, the backward filter integrating the log exactly backwards, and
consistent in both conventions and error definitions; on real BROAD data, the default
smoother's inclination better than both RTS's and the two-filter fusion's."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import quatlib
from esekf.config import FilterConfig
from esekf.kernel.loop import time_steps
from esekf.metrics import score
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from esekf.smoother import METHODS, _reversed, smooth


@pytest.fixture(scope="module")
def sim():
    return simulate(
        SimConfig(
            duration_s=90.0,
            rate_hz=200.0,
            seed=4,
            lin_acc_episodes=4,
            mag_disturbances=2,
            rest_breaks=2,
            gyr_noise=1e-4,
            gyr_bias_rw=1e-5,
        )
    )


# the simulated gyro's own noise levels, and none of the BROAD sensor's traits (the
# simulated IMU and magnetometer do not lag, the gyro has no rate-proportional error, and with
# white measurement noise the Kalman gain on the bias is the right one); the real-data
# defences left as shipped
SIM_NOISE = {
    "gyr_noise": 1e-4,
    "gyr_bias_rw": 1e-5,
    "gyr_rate_noise": 0.0,
    "mag_delay": 0.0,
    "imu_delay": 0.0,
    "acc_bias_gain": 1.0,
    "mag_bias_gain": 1.0,
}


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(
    "config", [FilterConfig(**SIM_NOISE), FilterConfig(error="global", convention="jpl", **SIM_NOISE)]
)
def test_smoother_beats_the_filter_on_simulated_truth(sim, config, method):
    f = run_filter(sim.log, config)
    s = smooth(sim.log, config, method=method)
    sf = score(f.q_wb, sim.q_wb, sim.moving)
    ss = score(s.q_wb, sim.q_wb, sim.moving)
    # every method uses the whole log: none may be worse than the causal filter, in
    # inclination or in bias; nor in the total, but for the two-filter method alone, whose
    # heading trusts a backward pass that starts without a field reference (esekf.smoother:
    # the reason the other methods take RTS's heading)
    assert ss.inclination < sf.inclination
    if method != "two-filter":
        assert ss.total < sf.total
    assert np.abs(s.bias - sim.bias).mean() < np.abs(f.bias - sim.bias).mean()
    if method in ("combined", "average"):
        # they take RTS's bias (the better one: see esekf.smoother), exactly
        np.testing.assert_array_equal(s.bias, smooth(sim.log, config, method="rts").bias)
    if method == "rts":
        # the last sample has no future: smoothed equals filtered there
        np.testing.assert_allclose(s.q_wb[-1], f.q_wb[-1], atol=1e-12)
    # the smoothed uncertainty is never above the filtered one
    assert np.all(s.sigma <= f.sigma * (1 + 1e-9))
    assert np.all(np.isfinite(s.q_wb)) and np.all(np.isfinite(s.sigma))
    assert s.meta["smoothed"] == method


@pytest.mark.parametrize("method", ["combined", "average"])
def test_combined_and_average_keep_the_rts_heading(sim, method):
    """combined: the two-filter inclination; average: the inclination of the geodesic
    midpoint of RTS and the two-filter attitude (by scipy: half the relative rotation
    vector); both the RTS heading when heading_tau is None (its default blend with the
    forward heading: tests/test_smoother_heading.py)."""
    from scipy.spatial.transform import Rotation

    config = FilterConfig(**SIM_NOISE)
    rts = smooth(sim.log, config, method="rts").q_wb
    two = smooth(sim.log, config, method="two-filter").q_wb
    comb = smooth(sim.log, config, method=method, heading_tau=None).q_wb
    if method == "combined":
        tilt_from = two
    else:
        ra, rb = (Rotation.from_quat(quatlib.wxyz_to_xyzw(q)) for q in (rts, two))
        mid = ra * Rotation.from_rotvec(0.5 * (ra.inv() * rb).as_rotvec())
        tilt_from = quatlib.xyzw_to_wxyz(mid.as_quat())
    # inclination: where the world's up axis lies in body coordinates
    up = np.array([0.0, 0.0, 1.0])

    def body_up(q):
        return quatlib.rotate(quatlib.conjugate(q), up)

    np.testing.assert_allclose(body_up(comb), body_up(tilt_from), atol=1e-9)
    # heading: comb differs from rts by a swing only (the twist about the vertical is zero)
    e = quatlib.product(rts, quatlib.conjugate(comb))
    twist = 2.0 * np.arctan2(e[:, 3], e[:, 0])
    assert np.abs(np.angle(np.exp(1j * twist))).max() < 1e-9
    assert quatlib.angle_between(comb, two).max() > 1e-6  # and the two differ: a real choice
    assert quatlib.angle_between(comb, rts).max() > 1e-6


def test_reversed_log_integrates_backwards_exactly(sim):
    """Forward, sample i integrates gyr[i] over dt[i] = t[i] - t[i-1]; the reversed log must
    undo exactly that, step by step (an off-by-one sample would not)."""
    log = sim.log
    n = 400
    dt = time_steps(log.t_ns[:n])
    gyr = log.gyr_b[:n]
    q = np.empty((n, 4))
    q[0] = [1.0, 0.0, 0.0, 0.0]
    for i in range(1, n):
        q[i] = quatlib.product(q[i - 1], quatlib.Exp(gyr[i] * dt[i]))
    t_r, g_r, _, _, _ = _reversed(log.t_ns[:n], gyr, log.acc_b[:n], log.mag_b[:n], log.mag_new[:n])
    dt_r = time_steps(t_r)
    assert dt_r[0] == 0.0
    qb = np.empty((n, 4))
    qb[0] = q[-1]
    for j in range(1, n):
        qb[j] = quatlib.product(qb[j - 1], quatlib.Exp(g_r[j] * dt_r[j]))
    assert quatlib.angle_between(qb[::-1], q).max() < 1e-12


def test_unknown_method_is_refused(sim):
    with pytest.raises(ValueError, match="method"):
        smooth(sim.log, method="kalman")


@pytest.mark.parametrize("use_mag", [True, False])
@pytest.mark.parametrize("method", METHODS)
def test_smoother_conventions_agree(sim, method, use_mag):
    a = smooth(sim.log, FilterConfig(use_mag=use_mag), method=method)
    b = smooth(sim.log, FilterConfig(convention="jpl", use_mag=use_mag), method=method)
    assert quatlib.angle_between(a.q_wb, b.q_wb).max() < 1e-9


@pytest.mark.parametrize("method", ["two-filter", "combined"])
def test_local_and_global_error_agree_closely(sim, method):
    """The 6D heading alignment must turn a global-error covariance with the world: then the
    local and global smoothers agree to 1e-5 deg on every sample (different linearisation
    points); a covariance left unturned fuses the wrong axes, 2e-2 deg apart here."""
    a = smooth(sim.log, FilterConfig(use_mag=False, **SIM_NOISE), method=method)
    b = smooth(sim.log, FilterConfig(use_mag=False, error="global", **SIM_NOISE), method=method)
    assert np.degrees(quatlib.angle_between(a.q_wb, b.q_wb)).max() < 1e-4
    sa = score(a.q_wb, sim.q_wb, sim.moving, six_d=True)
    sb = score(b.q_wb, sim.q_wb, sim.moving, six_d=True)
    assert abs(sa.inclination - sb.inclination) < 1e-6


def test_average_inclination_beats_both_on_real_data(broad_dir):
    """BROAD trial 01 (slow rotation), in 9D and in 6D: RTS and the two-filter fusion each
    improve on the filter's inclination, and their geodesic midpoint (the default, "average")
    is no worse than the mean of the two (the midpoint's error is at most the mean of the two
    errors, sample by sample); the heading stays RTS's."""
    from esekf.readers import read_log

    log = read_log(broad_dir / "01_undisturbed_slow_rotation_A.mat")
    gt, mask = log.truth_at_samples(), log.score_mask
    for use_mag in (True, False):
        config = FilterConfig(use_mag=use_mag)
        f = score(run_filter(log, config).q_wb, gt, mask, six_d=not use_mag)
        r = score(smooth(log, config, method="rts").q_wb, gt, mask, six_d=not use_mag)
        t = score(smooth(log, config, method="two-filter").q_wb, gt, mask, six_d=not use_mag)
        a = score(smooth(log, config, heading_tau=None).q_wb, gt, mask, six_d=not use_mag)
        assert max(r.inclination, t.inclination) < f.inclination, (use_mag, f, r, t)
        assert a.inclination <= 0.5 * (r.inclination + t.inclination), (use_mag, r, t, a)
        if use_mag:
            # the heading is RTS's twist; the score's heading moves only by the swing's share
            assert abs(a.heading - r.heading) < 0.002 * r.heading, (r, a)


@settings(max_examples=200, deadline=None)  # the first call loads the compiled function
@given(
    st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4),
    st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4),
)
def test_with_heading_of_keeps_one_inclination_and_the_other_heading(a, b):
    """Property: the combined attitude has q_tilt's inclination (where world up lies in the
    body) and differs from q_heading by a swing only (no twist about the vertical)."""
    from esekf.smoother_passes import with_heading_of

    qa, qb = np.array(a), np.array(b)
    assume(np.linalg.norm(qa) > 0.1 and np.linalg.norm(qb) > 0.1)
    qa, qb = qa / np.linalg.norm(qa), qb / np.linalg.norm(qb)
    e = quatlib.product(qb, quatlib.conjugate(qa))
    assume(np.hypot(e[0], e[3]) > 1e-6)  # a half-turn about a horizontal axis has no twist
    out = np.empty((1, 4))
    with_heading_of(qa[None], qb[None], out)
    up = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(
        quatlib.rotate(quatlib.conjugate(out[0]), up), quatlib.rotate(quatlib.conjugate(qa), up), atol=1e-9
    )
    r = quatlib.product(qb, quatlib.conjugate(out[0]))
    assert abs(r[3]) < 1e-9 * max(1.0, abs(r[0])) or abs(r[0]) < 1e-12


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("config", [FilterConfig(), FilterConfig(use_mag=False, error="global")])
def test_segmented_backward_sweep_equals_the_whole_log_one(sim, config, method):
    """The smoother holds the matrices of one segment at a time and recomputes the forward
    pass per segment from checkpoints: any segment length gives the whole-log result
    (lengths that do not divide the log; short ones carry between segments often)."""
    whole = smooth(sim.log, config, method=method, segment=len(sim.log))
    for segment in (997, 50) if method == "average" else (997,):
        part = smooth(sim.log, config, method=method, segment=segment)
        for name in ("q_wb", "bias", "sigma", "final_P"):
            np.testing.assert_allclose(getattr(part, name), getattr(whole, name), rtol=0, atol=1e-12)
        assert np.array_equal(part.flags, whole.flags)
        assert np.array_equal(part.acc_nis, whole.acc_nis)


def test_smoother_reports_progress_over_both_sweeps(sim):
    calls = []
    smooth(sim.log, method="rts", segment=5000, progress=lambda d, t: calls.append((d, t)))
    total = 2 * len(sim.log)
    assert all(t == total for _, t in calls)
    done = [d for d, _ in calls]
    assert done == sorted(done) and done[-1] == total and len(done) == 2 * -(-len(sim.log) // 5000)
