"""The log carries its aiding streams: ``read_log(..., aid_topics=...)`` fills ``ImuLog.aids``,
and the runs use them unless told otherwise.

Judged against the separate reader (``esekf.aid_read.read_aids``), the explicit preparation
(``esekf.aid_prepare.prepare``) and the simulator's truth.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

from esekf.aid_config import AidConfig, AidSettings
from esekf.aid_prepare import prepare, prepare_log
from esekf.aid_read import read_aids
from esekf.config import FilterConfig
from esekf.errors import LogError
from esekf.log import ImuLog
from esekf.metrics import score
from esekf.readers import read_log
from esekf.run import run_batch, run_filter
from esekf.simulate import SimConfig, simulate
from esekf.writers.ros2_log import write_ros2_log

SIM = SimConfig(duration_s=40.0, rate_hz=100.0, seed=5, gyr_scale_error=(0.03, 0.03, 0.03),
                aid_rate_hz=10.0, aid_noise_deg=1.0, aid_yaw_offset_deg=25.0)
# a gyro noise far above the white noise, so that the filter listens to the aid rather than to
# a gyro with a scale error; kept as configured (not replaced by the noise measured at rest)
CFG_6D = FilterConfig(use_mag=False, gyr_noise=1e-2, gyr_noise_at_rest=False)
TOPIC = "/vision/pose"


@pytest.fixture(scope="module")
def sim():
    return simulate(SIM)


@pytest.fixture(scope="module")
def mcap(sim, tmp_path_factory):
    path = tmp_path_factory.mktemp("aids") / "log.mcap"
    write_ros2_log(sim.log, path, aids=(sim.aid,))
    return path


def test_read_log_fills_the_aids_the_reader_gives(mcap):
    log = read_log(mcap, aid_topics=(TOPIC,))
    (a,) = log.aids
    (b,) = read_aids(mcap, [TOPIC]).streams
    assert a.name == TOPIC and a.kind == "orientation"
    assert np.array_equal(a.t_ns, b.t_ns) and np.array_equal(a.q_as_wxyz, b.q_as_wxyz)
    # without the option the log carries none
    assert read_log(mcap).aids == ()


def test_a_missing_aid_topic_is_an_error_naming_it(mcap):
    with pytest.raises(LogError, match="/nope"):
        read_log(mcap, aid_topics=("/nope",))


def test_run_filter_uses_the_logs_aids_by_default(sim, mcap):
    log = read_log(mcap, aid_topics=(TOPIC,))
    by_default = run_filter(log, CFG_6D)
    explicit = run_filter(log, CFG_6D, aids=[prepare(log.aids[0], AidConfig(), log.t_ns)])
    without = run_filter(log, CFG_6D, aids=())
    assert np.array_equal(by_default.q_wb, explicit.q_wb)
    assert len(by_default.aids) == 1 and without.aids == ()
    truth = sim.log.truth_at_samples()
    held = score(by_default.q_wb, truth, six_d=True).heading
    drift = score(without.q_wb, truth, six_d=True).heading
    # a 3 % gyro scale error turns a free 6D heading away; the aid holds it
    assert drift > 2.0 and held < drift / 2
    # the batched run reads them alike, bit for bit
    q = run_batch(log, [CFG_6D])
    assert np.array_equal(q[0], by_default.q_wb)
    assert np.array_equal(run_batch(log, [CFG_6D], aids=())[0], without.q_wb)


def test_a_slice_keeps_the_aid_samples_in_its_span(mcap):
    log = read_log(mcap, aid_topics=(TOPIC,))
    part = log.slice(1000, 2500)
    (a,) = part.aids
    t0, t1 = part.t_ns[0], part.t_ns[-1]
    full = log.aids[0].t_ns
    assert np.array_equal(a.t_ns, full[(full >= t0) & (full <= t1)])
    assert a.q_as_wxyz.shape == (a.t_ns.size, 4)
    assert part.without_mag().aids == part.aids


def test_streams_are_named_once(sim):
    with pytest.raises(LogError, match="distinct names"):
        replace(sim.log, aids=(sim.aid, sim.aid))


def test_samples_outside_the_log_are_said_not_dropped_in_silence(sim):
    # the aid shifted by 5 s: its last 5 s fall after the log's end
    log: ImuLog = replace(sim.log, aids=(sim.aid,))
    settings = AidSettings(default=AidConfig(time_offset_s=5.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (p,) = prepare_log(log, settings)
    assert any("outside" in str(w.message) for w in caught)
    assert len(p) < len(sim.aid)
    said: list[str] = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        prepare_log(log, settings, said)
    assert len(said) == 1 and TOPIC in said[0]


def test_the_smoother_uses_the_logs_aids_by_default(sim):
    """As run_filter: the log's own streams unless told otherwise."""
    from esekf.smoother import smooth

    log = replace(sim.log, aids=(sim.aid,))
    by_default = smooth(log, CFG_6D)
    explicit = smooth(log, CFG_6D, aids=[prepare(sim.aid, AidConfig(), log.t_ns)])
    without = smooth(log, CFG_6D, aids=())
    assert np.array_equal(by_default.q_wb, explicit.q_wb)
    assert len(by_default.aids) == 1 and without.aids == ()
    truth = sim.log.truth_at_samples()
    held = score(by_default.q_wb, truth, six_d=True).heading
    assert held < score(without.q_wb, truth, six_d=True).heading / 2
