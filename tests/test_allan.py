"""Allan deviation against the simulator's known noise densities, and the analytic white-noise
line; and the refusal of a log in motion."""

from __future__ import annotations

import numpy as np
import pytest

from esekf.allan import allan_deviation, analyse
from esekf.simulate import SimConfig, simulate


def test_white_noise_follows_n_over_sqrt_tau():
    rng = np.random.default_rng(0)
    rate, density = 200.0, 3e-3
    x = rng.normal(0.0, density * np.sqrt(rate), (200_000, 1))
    taus, adev = allan_deviation(x, rate)
    sel = taus < 10.0
    np.testing.assert_allclose(adev[sel, 0], density / np.sqrt(taus[sel]), rtol=0.1)


def test_static_simulation_recovers_the_noise_parameters(tmp_path):
    sim = simulate(
        SimConfig(
            duration_s=900.0,
            rate_hz=100.0,
            rest_start_s=900.0,
            rest_end_s=0.0,
            gyr_noise=2e-4,
            gyr_bias_rw=2e-5,
            acc_noise=0.03,
            seed=2,
        )
    )
    r = analyse(sim.log)
    for f in r.gyr:
        assert f.density == pytest.approx(2e-4, rel=0.1)
    for f in r.acc:
        assert f.density == pytest.approx(0.03 / np.sqrt(100.0), rel=0.1)
    cfg = r.config()
    assert cfg.gyr_noise == pytest.approx(2e-4, rel=0.1)
    assert 5e-6 < cfg.gyr_bias_rw < 8e-5  # the random walk, from a 15-minute log
    assert cfg.zru_noise == pytest.approx(2e-4 * 10.0, rel=0.1)
    from esekf.allan import plot

    plot(r, tmp_path / "allan.png")
    assert (tmp_path / "allan.png").stat().st_size > 10_000


def test_a_moving_log_is_refused():
    sim = simulate(SimConfig(duration_s=30.0, rate_hz=100.0))
    with pytest.raises(ValueError, match="not static"):
        analyse(sim.log)


def _static(duration_s: float):
    return simulate(
        SimConfig(
            duration_s=duration_s,
            rate_hz=100.0,
            rest_start_s=duration_s,
            rest_end_s=0.0,
            gyr_noise=2e-4,
            gyr_bias_rw=2e-5,
            acc_noise=0.03,
            seed=2,
        )
    ).log


def test_figures_read_beyond_the_span_are_named():
    # The bias instability sits near tau = sqrt(3) N / K = 17 s: a 900 s log holds 50 such
    # stretches, a 60 s log only 3.
    long = analyse(_static(900.0))
    assert not [f for f in long.short_span_figures() if "bias instability" in f]
    for axis, f in zip("xyz", long.gyr, strict=True):
        if not any(s.startswith(f"gyro {axis} random walk") for s in long.short_span_figures()):
            assert f.random_walk == pytest.approx(2e-5, rel=0.5)  # what is not named is usable
    short = analyse(_static(60.0))
    named = short.short_span_figures()
    assert any(s.startswith("gyro") and "bias instability" in s for s in named)
    assert not any("density" in s for s in named)


def test_allan_warns_when_the_span_is_too_short(tmp_path, capsys):
    from esekf.cli import main
    from esekf.writers.ros2_log import write_ros2_log

    path = write_ros2_log(_static(60.0), tmp_path / "short.mcap")
    rc = main(["allan", str(path)])
    out, err = capsys.readouterr()
    assert rc == 0 and "density" in out
    lines = [ln for ln in err.splitlines() if "too short" in ln]
    assert len(lines) == 1, err
    assert "short.mcap: the span (60.0 s) is too short for gyro" in lines[0]
    assert "bias instability" in lines[0] and "unreliable" in lines[0] and "gyr_bias_rw" in lines[0]
