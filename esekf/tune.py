"""Offline tuning: search filter parameters against ground truth over one or many logs.

optuna's TPE sampler proposes configurations; each batch of proposals runs through the
batched filter (one compiled pass per log for the whole batch) and is scored with the
BROAD metric. Cross-validation across logs reports how a configuration chosen on some logs
does on the others: with F folds, F studies each tune on the logs outside one fold and
score the best on that fold; a final study on all logs gives the configuration written out.

Many workers (processes, or machines) share one study through an optuna storage (see
:mod:`esekf.tune_storage`: a journal file or SQLite for one machine, PostgreSQL for many);
each worker asks for trials until the study holds the requested number. An interrupted
worker marks the trials it had asked for as failed, so that a resumed study holds no
trial that stays "running" for ever.

Logs may come with aiding streams (:class:`esekf.aid.AidStream`, per log): every run of a
trial uses them, prepared with the trial's aid settings (:class:`esekf.aid_config.AidSettings`);
parameters named ``aid.<field>`` (:data:`esekf.tune_space.AID_SPACE`) search that field of
every stream's :class:`esekf.aid_config.AidConfig`.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from esekf.aid import AidStream
from esekf.aid_config import AidSettings
from esekf.config import FilterConfig
from esekf.log import ImuLog
from esekf.tune_space import AID_PREFIX, AID_SPACE, DEFAULT_SPACE, OBJECTIVES, ParamRange

__all__ = ["DEFAULT_SPACE", "OBJECTIVES", "ParamRange", "TuneResult", "evaluate", "make_folds", "tune"]


def make_folds(names: Sequence[str], k: int) -> list[list[int]]:
    """k folds of log indices, deterministic: sorted by name, dealt round-robin."""
    order = sorted(range(len(names)), key=lambda i: names[i])
    return [order[j::k] for j in range(k)]


def _metric(objective: str, six_d: bool):
    from esekf.metrics import score

    def f(q: np.ndarray, log: ImuLog, gt: np.ndarray) -> float:
        s = score(q, gt, log.score_mask, six_d=six_d)
        if objective == "total":
            return s.total
        if objective == "heading":
            return s.heading
        if objective == "inclination":
            return s.inclination
        raise ValueError(f"objective {objective!r} has no per-run metric")

    return f


def _nees_objective(log: ImuLog, gt: np.ndarray, config: FilterConfig, aids: Sequence = ()) -> float:
    """|ln(mean attitude NEES / 3)| against the ground truth: 0 for a filter whose attitude
    covariance is exactly as large as its errors (aids: the prepared aiding streams)."""
    import quatlib
    from esekf.run import run_filter

    r = run_filter(log, config, store_cov=True, aids=aids or ())
    ok = np.all(np.isfinite(gt), axis=1)
    if log.score_mask is not None:
        ok &= log.score_mask
    q, g, P = r.q_wb[ok], gt[ok], r.cov[ok, :3, :3]
    # the error the filter's covariance describes: g = q (+) e on the filter's side
    e = quatlib.boxminus_right(g, q) if config.error == "local" else quatlib.boxminus_left(g, q)
    nees = np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])
    return abs(math.log(float(np.mean(nees)) / 3.0))


def evaluate(
    logs: Sequence[ImuLog],
    configs: Sequence[FilterConfig],
    objective: str = "total",
    six_d: bool = False,
    truths: Sequence[np.ndarray] | None = None,
    aids: Sequence[Sequence[AidStream]] | None = None,
    aid_settings: Sequence[AidSettings] | None = None,
) -> np.ndarray:
    """(K, L) objective of K configurations on L logs (degrees, or the NEES figure).

    aids: the aiding streams of each log (default none); aid_settings: how configuration k
    uses them (default: :class:`AidSettings`' defaults for all).

    "combined" is the 9D total RMSE plus the 6D inclination RMSE of the same configuration
    run without its magnetometer: one parameter set good for both uses. "balanced" counts the
    6D inclination three times: 9D totals run about three times 6D inclinations (2.43 and
    0.73 deg for vqf on BROAD), so that a relative change in either weighs about the same.
    """
    from esekf.run import run_batch

    if objective not in OBJECTIVES:
        raise ValueError(f"objective: expected one of {', '.join(OBJECTIVES)}, got {objective!r}")
    truths = truths if truths is not None else [log.truth_at_samples() for log in logs]
    if objective in ("combined", "balanced"):
        w6 = 3.0 if objective == "balanced" else 1.0
        return evaluate(logs, configs, "total", False, truths, aids, aid_settings) + w6 * evaluate(
            logs, configs, "inclination", True, truths, aids, aid_settings
        )
    configs = [c.with_overrides(use_mag=False) if six_d else c for c in configs]
    streams_of = list(aids) if aids is not None else [()] * len(logs)
    settings = list(aid_settings) if aid_settings is not None else [AidSettings()] * len(configs)
    if len(streams_of) != len(logs) or len(settings) != len(configs):
        raise ValueError("aids: one sequence per log; aid_settings: one per configuration")
    # Configurations that use the aids alike share one batched run.
    groups: list[list[int]] = []
    for k, s in enumerate(settings):
        g = next((g for g in groups if settings[g[0]] == s), None)
        if g is None:
            groups.append([k])
        else:
            g.append(k)
    out = np.empty((len(configs), len(logs)))
    metric = _metric(objective, six_d)
    for j, (log, gt, streams) in enumerate(zip(logs, truths, streams_of, strict=True)):
        for g in groups:
            prepared = _prepared(streams, settings[g[0]], log)
            if objective == "nees":
                out[g, j] = [_nees_objective(log, gt, configs[k], prepared) for k in g]
                continue
            q = run_batch(log, [configs[k] for k in g], aids=prepared)
            for i, k in enumerate(g):
                out[k, j] = metric(q[i], log, gt)
    return out


def _prepared(streams: Sequence[AidStream], settings: AidSettings, log: ImuLog) -> list:
    """The streams as the kernel takes them, each with its settings (remarks on samples
    outside the log are the caller's to make, once: see the tune command)."""
    if not streams:
        return []
    from esekf.aid_prepare import prepare

    return [prepare(s, settings.for_stream(s.name), log.t_ns) for s in streams]


def _aid_settings_with(settings: AidSettings, names: Sequence[str], values: dict) -> AidSettings:
    """``settings`` with the AidConfig fields ``values`` set for the default and every
    stream of ``names`` that has its own table."""
    if not values:
        return settings
    return AidSettings(
        replace(settings.default, **values),
        {k: replace(v, **values) if k in names else v for k, v in settings.streams.items()},
    )


@dataclass(frozen=True)
class FoldResult:
    held_out: tuple[str, ...]
    train_value: float
    held_out_value: float
    config: FilterConfig
    held_out_baseline: float = float("nan")  # the starting configuration on the same logs
    aid: AidSettings | None = None  # the aid settings that go with config (None: no aiding streams)


@dataclass(frozen=True)
class TuneResult:
    config: FilterConfig
    value: float  # mean objective over all logs of the written configuration
    per_log: dict[str, float]
    baseline: float  # the same for the starting configuration
    folds: tuple[FoldResult, ...]
    study_name: str
    storage: str | None
    n_trials: int
    history: tuple[float, ...] = field(default=())  # objective per trial of the final study, in order
    importance: dict[str, float] = field(default_factory=dict)
    elapsed_s: float = 0.0
    aid: AidSettings | None = None  # the aid settings that go with config (None: no aiding streams)

    @property
    def held_out_value(self) -> float:
        """Mean over the folds of the tuned configurations on their held-out logs (nan: no folds)."""
        return float(np.mean([f.held_out_value for f in self.folds])) if self.folds else float("nan")

    @property
    def held_out_baseline(self) -> float:
        """The same for the starting configuration, on the same held-out logs."""
        return float(np.mean([f.held_out_baseline for f in self.folds])) if self.folds else float("nan")

    @property
    def generalises(self) -> bool | None:
        """Whether tuning beat the starting configuration on logs it did not see (None: no folds
        to tell). When it did not, the search fitted the tuning logs, not the sensor."""
        if not self.folds:
            return None
        return self.held_out_value <= self.held_out_baseline


def _config_from(base: FilterConfig, params: dict) -> FilterConfig:
    values = {k: v for k, v in params.items() if not k.startswith(AID_PREFIX)}
    if "gyr_noise" in values:
        # a gyro noise measured at rest would replace the searched one after the first rest,
        # leaving the search nearly blind to it: the tuned value is the one the filter uses
        values["gyr_noise_at_rest"] = False
    return replace(base, **values)


@dataclass(frozen=True, eq=False)
class _Search:
    """What one study searches, everything a worker process needs (it is pickled to them)."""

    logs: Sequence[ImuLog]
    truths: Sequence[np.ndarray]
    space: dict[str, ParamRange]
    base: FilterConfig
    objective: str
    six_d: bool
    n_trials: int
    batch: int
    aids: Sequence[Sequence[AidStream]] = ()  # per log; empty: no aiding streams
    aid_base: AidSettings = field(default_factory=AidSettings)
    aid_names: tuple[str, ...] = ()

    def subset(self, idx: Sequence[int]) -> _Search:
        return replace(
            self,
            logs=[self.logs[i] for i in idx],
            truths=[self.truths[i] for i in idx],
            aids=[self.aids[i] for i in idx] if self.aids else (),
        )

    def aid_from(self, params: dict) -> AidSettings:
        """The aid settings of a trial's parameters (the ``aid.`` ones)."""
        values = {k[len(AID_PREFIX):]: v for k, v in params.items() if k.startswith(AID_PREFIX)}
        return _aid_settings_with(self.aid_base, self.aid_names, values)

    def start(self) -> dict:
        """The searched parameters' values in the starting configuration."""
        first = self.aid_base.for_stream(self.aid_names[0]) if self.aid_names else self.aid_base.default
        return {
            k: getattr(first, k[len(AID_PREFIX):]) if k.startswith(AID_PREFIX) else getattr(self.base, k)
            for k in self.space
        }

    def evaluate(
        self, configs: Sequence[FilterConfig], aid: Sequence[AidSettings] | None = None
    ) -> np.ndarray:
        return evaluate(
            self.logs, configs, self.objective, self.six_d, self.truths,
            self.aids or None, aid or [self.aid_base] * len(configs),
        )  # fmt: skip


def _study(storage, name: str, seed: int):
    """(study, whether this call created it): workers that open a new study at the same
    moment all get it, and exactly one of them is told it made it."""
    import optuna

    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True)
    try:
        study = optuna.create_study(storage=storage, study_name=name, direction="minimize", sampler=sampler)
        return study, True
    except optuna.exceptions.DuplicatedStudyError:
        return optuna.load_study(storage=storage, study_name=name, sampler=sampler), False


def _run_study(study, search: _Search, progress, label: str, at_least_one: bool = False) -> None:
    """Ask batches of trials until the study holds n_trials finished ones.

    at_least_one: run one batch even if the study is already full (a worker process that
    started after the others filled it still contributes; a study shared by J workers may
    then end with up to (J - 1) * batch extra trials).
    """
    import optuna

    done = lambda: sum(t.state.is_finished() for t in study.get_trials(deepcopy=False))  # noqa: E731
    n_trials = search.n_trials
    first = at_least_one
    # Interrupts land only while the filter runs: one inside a storage call could leave the
    # storage's locks (a database connection pool, a journal's lock file) held, and the
    # trials just made could not be marked failed.
    while True:
        with _interrupts_deferred():
            if not ((n := done()) < n_trials or first):
                return
        k = max(1, min(search.batch, n_trials - n))
        first = False
        trials = []
        try:
            with _interrupts_deferred():
                for _ in range(k):
                    trials.append(study.ask())
                params = [{name: r.suggest(t, name) for name, r in search.space.items()} for t in trials]
                configs = [_config_from(search.base, p) for p in params]
                aid = [search.aid_from(p) for p in params]
            values = search.evaluate(configs, aid).mean(axis=1)
        except BaseException:  # interrupted (Ctrl-C, a stopped worker) or failed
            with _interrupts_deferred():
                for t in trials:
                    with contextlib.suppress(Exception):
                        study.tell(t, state=optuna.trial.TrialState.FAIL)
            raise
        with _interrupts_deferred():
            for t, v in zip(trials, values, strict=True):
                t.set_user_attr("worker_pid", os.getpid())
                study.tell(
                    t, float(v) if np.isfinite(v) else float("inf"), state=optuna.trial.TrialState.COMPLETE
                )
            if progress is not None:
                progress(min(done(), n_trials), n_trials, label)


@contextlib.contextmanager
def _interrupts_deferred():
    """Signals whose Python handler would interrupt (Ctrl-C's KeyboardInterrupt, a stopped
    worker's SIGTERM) are held back meanwhile and acted on when it ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(sig)
        if callable(handler):
            old[sig] = handler
            signal.signal(sig, lambda signum, _frame: got.append(signum))
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    for sig in got:
        old[sig](sig, None)


def _stop(*_: object) -> None:
    raise KeyboardInterrupt


def _worker(storage: str, study_name: str, search: _Search, seed: int) -> None:
    """Entry point of a worker process: join the study and help fill it.

    It starts with Ctrl-C ignored (see _optimize); the parent stops it with SIGTERM, which
    ends the current batch as an interrupt would, quietly.
    """
    import optuna

    from esekf.tune_storage import open_storage

    signal.signal(signal.SIGTERM, _stop)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        study, _ = _study(open_storage(storage), study_name, seed)
        _run_study(study, search, None, "", at_least_one=True)
    except KeyboardInterrupt:
        raise SystemExit(130) from None


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored meanwhile (processes started now inherit it); only the main thread
    may change signal handlers, elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


_STOP_WAIT_S = 10.0  # how long stopped workers get to mark their trials failed


def _optimize(search: _Search, storage, url, name: str, jobs: int, seed: int, progress, label: str):
    """One study (possibly shared with other workers); returns (best config, its aid
    settings, study).

    storage: the opened storage; url: what worker processes open (they cannot share it).
    """
    study, created = _study(storage, name, seed)
    base, space = search.base, search.space
    # start from the given configuration, so the search can only improve on it (only the
    # worker that created the study: simultaneous workers would each enqueue it)
    if created:
        study.enqueue_trial({k: v for k, v in search.start().items() if _in_range(space[k], v)})
    procs = []
    if jobs > 1:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        # Workers inherit Ctrl-C ignored, so that the terminal's SIGINT (sent to the whole
        # process group) reaches only this process, which stops them in order: no worker
        # prints its own traceback, and none is left running when only this one was signalled.
        with _sigint_ignored():
            for j in range(jobs - 1):
                pr = ctx.Process(target=_worker, args=(url, name, search, seed + 1 + j))
                pr.start()
                procs.append(pr)
    try:
        _run_study(study, search, progress, label)
        for pr in procs:
            pr.join()
    except BaseException:
        for pr in procs:
            pr.terminate()
        deadline = time.monotonic() + _STOP_WAIT_S
        for pr in procs:
            pr.join(max(0.0, deadline - time.monotonic()))
            if pr.is_alive():
                pr.kill()
                pr.join()
        raise
    for pr in procs:
        if pr.exitcode != 0:
            raise RuntimeError(f"a tuning worker failed (exit code {pr.exitcode})")
    return _config_from(base, study.best_params), search.aid_from(study.best_params), study


def _in_range(r: ParamRange, v) -> bool:
    if r.choices:
        return v in r.choices
    return r.low <= v <= r.high


def tune(
    logs: Sequence[ImuLog],
    *,
    objective: str = "total",
    n_trials: int = 100,
    params: Sequence[str] | None = None,
    base: FilterConfig | None = None,
    six_d: bool = False,
    folds: int | None = None,
    storage: str | None = None,
    study_name: str | None = None,
    jobs: int = 1,
    batch: int = 8,
    seed: int = 0,
    progress: Callable[[int, int, str], None] | None = None,
    aids: Sequence[Sequence[AidStream]] | None = None,
    aid_settings: AidSettings | None = None,
) -> TuneResult:
    """Tune over ``logs`` (each with ground truth). See the module docstring.

    folds: cross-validation folds across logs (default: min(5, number of logs) when there
    are at least 2 logs, else none). storage: where the study lives, as
    :func:`esekf.tune_storage.open_storage` reads it (default: a temporary journal file when
    jobs > 1, else in memory). study_name: default "esekf-<objective>". aids: each log's
    aiding streams (the same names in every log; default: the logs' own, ``ImuLog.aids``);
    aid_settings: how they are used (the ``[aid]`` table; default: AidConfig's defaults),
    the starting point of ``aid.`` params.
    """
    import optuna

    from esekf.tune_storage import open_storage

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    start = time.perf_counter()
    if not logs:
        raise ValueError("no logs to tune on")
    for log in logs:
        if log.truth is None:
            raise ValueError(f"{log.source or log.name}: no ground truth to tune against")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective: expected one of {', '.join(OBJECTIVES)}, got {objective!r}")
    base = base or FilterConfig()
    if six_d:
        base = base.with_overrides(use_mag=False)
    if aids is None:
        aids = [log.aids for log in logs]
    aid_names = _aid_names(logs, aids)
    tunable = {**DEFAULT_SPACE, **(AID_SPACE if aid_names else {})}
    names = list(params) if params else list(DEFAULT_SPACE)
    unknown = [n for n in names if n not in tunable]
    if unknown:
        hint = (" (the aiding streams' settings: give the streams, --aid-topic)"
                if any(n in AID_SPACE for n in unknown) else "")
        raise ValueError(
            f"--params: cannot tune {', '.join(unknown)}{hint}; tunable: {', '.join(tunable)}"
        )
    space = {n: tunable[n] for n in names}
    aid_base = aid_settings or AidSettings()
    truths = [log.truth_at_samples() for log in logs]
    if folds is None:
        folds = min(5, len(logs)) if len(logs) >= 2 else 0
    if folds == 1 or folds > len(logs):
        raise ValueError(f"folds: need 0 or 2..{len(logs)} for {len(logs)} logs, got {folds}")
    tmp = None
    if storage is None and jobs > 1:
        tmp = tempfile.TemporaryDirectory(prefix="esekf-tune-")
        storage = str(Path(tmp.name) / "study.log")
    name = study_name or f"esekf-{objective}{'-6d' if six_d else ''}"
    search = _Search(logs, truths, space, base, objective, six_d, n_trials, batch,
                     list(aids) if aid_names else (), aid_base, aid_names)
    try:
        opened = open_storage(storage)
        fold_results = []
        log_names = [log.name for log in logs]
        for f, held in enumerate(make_folds(log_names, folds) if folds else []):
            train = [i for i in range(len(logs)) if i not in held]
            cfg, aid, study = _optimize(
                search.subset(train),
                opened,
                storage,
                f"{name}-fold{f}",
                jobs,
                seed,
                progress,
                f"fold {f + 1}/{folds}",
            )
            held_value, held_base = search.subset(held).evaluate([cfg, base], [aid, aid_base]).mean(axis=1)
            fold_results.append(
                FoldResult(tuple(log_names[i] for i in held), float(study.best_value), float(held_value),
                           cfg, float(held_base), aid if aid_names else None)
            )
        cfg, aid, study = _optimize(
            search, opened, storage, name, jobs, seed, progress, "final study" if folds else "study"
        )
        per = search.evaluate([cfg, base], [aid, aid_base])
        history = tuple(
            t.value
            for t in sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)
            if t.value is not None
        )
        try:
            importance = dict(optuna.importance.get_param_importances(study))
        except Exception:  # too few trials, or a constant objective
            importance = {}
        return TuneResult(
            config=cfg,
            value=float(per[0].mean()),
            per_log=dict(zip(log_names, per[0].tolist(), strict=True)),
            baseline=float(per[1].mean()),
            folds=tuple(fold_results),
            study_name=name,
            storage=None if tmp is not None else storage,
            n_trials=n_trials,
            history=history,
            importance=importance,
            elapsed_s=time.perf_counter() - start,
            aid=aid if aid_names else None,
        )
    finally:
        if tmp is not None:
            tmp.cleanup()


def _aid_names(logs: Sequence[ImuLog], aids: Sequence[Sequence[AidStream]] | None) -> tuple[str, ...]:
    """The aiding streams' names, the same for every log (a search tunes one set of streams)."""
    if not aids or not any(aids):
        return ()
    if len(aids) != len(logs):
        raise ValueError(f"aids: one sequence of streams per log ({len(logs)}), got {len(aids)}")
    names = tuple(s.name for s in aids[0])
    for log, streams in zip(logs, aids, strict=True):
        if tuple(s.name for s in streams) != names:
            raise ValueError(
                f"{log.source or log.name}: aiding streams {', '.join(s.name for s in streams) or 'none'}, "
                f"the first log's are {', '.join(names)}; every log needs the same streams"
            )
    return names


def plot(result: TuneResult, path: str | Path) -> Path:
    """A PNG: the objective over the final study's trials (and its running best), and the
    parameters' importance (optuna's fANOVA)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    h = np.array(result.history, dtype=float)
    a.plot(np.arange(h.size), h, ".", color="tab:gray", label="trial")
    a.plot(np.arange(h.size), np.minimum.accumulate(h), "-", color="tab:orange", label="best so far")
    a.axhline(result.baseline, color="tab:blue", ls="--", label="starting configuration")
    a.set_xlabel("trial")
    a.set_ylabel("objective (mean over logs)")
    a.set_ylim(0, max(result.baseline, float(np.nanmin(h))) * 2.0)
    a.legend()
    a.grid(alpha=0.3)
    if result.importance:
        names = list(result.importance)[::-1]
        b.barh(names, [result.importance[n] for n in names], color="tab:orange")
        b.set_xlabel("importance (fANOVA)")
    b.set_title("parameter importance")
    fig.suptitle(f"esekf tune: {result.study_name}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
