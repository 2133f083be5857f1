"""The online hard-iron fit's applied offset in what a run hands back: the Results' mag_offset
fields, the summary's line and the Rerun recording's /mag/offset series, read back from a
real .rrd written by `esekf replay`.

Truth is the simulator's: its magnetometer reports the Earth field plus a known body-fixed
offset.
"""

from __future__ import annotations

import numpy as np
import pytest
from cli_logs import read_rrd, rrd_scalars, rrd_times, run_cli, write_log_csv

from esekf.config import FilterConfig, load_config
from esekf.readers import read_log
from esekf.run import run_filter
from esekf.simulate import SimConfig, simulate
from esekf.summary import format_summary, summarize

HARD_IRON = (30.0, -20.0, 15.0)  # uT
NORM = 45.0  # uT, the simulator's default Earth field
IRON_TOML = "[filter]\nmag_iron_tau = 300.0\n"


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    """A 40 s log with hard iron, as CSV, replayed by the CLI with the fit on; the log as the
    CLI reads it and the in-process run of it."""
    d = tmp_path_factory.mktemp("iron")
    sim = simulate(SimConfig(duration_s=40.0, seed=1, mag_hard_iron_ut=HARD_IRON))
    write_log_csv(d / "iron.csv", sim.log)
    (d / "iron.toml").write_text(IRON_TOML)
    log = read_log(d / "iron.csv")
    r = run_filter(log, load_config(d / "iron.toml"))  # first: the CLI then finds it compiled
    proc = run_cli(["replay", "iron.csv", "--config", "iron.toml", "--rerun", "save", "run.rrd",
                    "--out", "est.csv"], cwd=d, timeout=600.0)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return d, proc.stdout, log, r


def test_results_hold_the_applied_offset_and_its_sigma(replayed):
    _, _, _, r = replayed
    applied = r.flag("mag_iron")
    first = np.flatnonzero(applied)[0]
    # zero until the fit is trusted; from then on the true offset within its own sigma
    assert np.all(r.mag_offset[:first] == 0.0) and np.all(r.mag_offset_sigma[:first] == 0.0)
    o, s = r.mag_offset[applied], r.mag_offset_sigma[applied]
    assert np.all(s > 0.0) and np.all(s < 0.1 * NORM)
    assert np.all(np.abs(o - HARD_IRON) < 3.0 * s + 0.01 * NORM)
    # the sigma shrinks as the motion covers more directions
    assert np.all(s[-1] < s[0])


def test_summary_line_gives_the_offset_its_sigma_and_when_it_was_first_applied(replayed):
    _, out, log, r = replayed
    s = summarize(log, r)
    applied = np.flatnonzero(r.flag("mag_iron"))
    assert s.mag_offset == tuple(r.mag_offset[applied[-1]])
    assert s.mag_iron_since_s == pytest.approx(r.t_s[applied[0]])
    assert s.as_dict()["mag_iron_since_s"] == s.mag_iron_since_s
    line = [x for x in out.splitlines() if x.startswith("mag iron")]
    assert len(line) == 1, out
    assert f"x {s.mag_offset[0]:+.3g} ± {s.mag_offset_sigma[0]:.2g}" in line[0]
    assert f"applied from {s.mag_iron_since_s:.1f} s" in line[0]
    # the CLI's summary is the in-process one
    assert line[0] in format_summary(log, r, s, []).splitlines()


def test_summary_says_so_when_no_offset_is_applied():
    """A calibrated magnetometer: the fit finds no offset for sure and says it applied none."""
    sim = simulate(SimConfig(duration_s=30.0, seed=2))
    r = run_filter(sim.log, FilterConfig(mag_iron_tau=300.0))
    s = summarize(sim.log, r)
    assert s.mag_iron and s.mag_iron_since_s is None
    lines = [x for x in format_summary(sim.log, r, s, []).splitlines() if x.startswith("mag ")]
    assert lines == ["mag iron   no hard-iron offset applied (the motion showed none for sure)"]


def test_rrd_holds_the_applied_offset_as_a_time_series(replayed):
    d, _, _, r = replayed
    ent = read_rrd(d / "run.rrd")["/mag/offset"]
    np.testing.assert_array_equal(rrd_times(ent), r.t_ns)
    v = rrd_scalars(ent)
    assert v.shape == (len(r), 9)
    np.testing.assert_allclose(v[:, 0:3], r.mag_offset)
    np.testing.assert_allclose(v[:, 3:6] - v[:, 0:3], 3.0 * r.mag_offset_sigma)
    np.testing.assert_allclose(v[:, 0:3] - v[:, 6:9], 3.0 * r.mag_offset_sigma)
    # the offset it shows at the end is the truth's, to the fit's own sigma
    assert np.all(np.abs(v[-1, 0:3] - HARD_IRON) < 3.0 * r.mag_offset_sigma[-1] + 0.01 * NORM)
