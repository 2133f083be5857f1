"""esekf tune: search filter parameters against ground truth, cross-validated across logs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from esekf.commands.common import (
    BadInput,
    add_aid_arguments,
    add_config_arguments,
    add_read_arguments,
    aid_settings,
    config_header,
    effective_config,
    positive_int,
    prepare_aids,
    read_one,
    refuse_overwriting,
    warn,
)
from esekf.writers.atomic import atomic_output, atomic_outputs

HELP = "tune the filter's parameters against ground truth (optuna), cross-validated across logs"
DESCRIPTION = """\
Search the filter parameters that minimise an objective over LOG... (each with ground
truth): the mean over the logs of BROAD's total, inclination or heading RMSE, "combined"
(9D total plus 6D inclination: one set for both uses), "balanced" (the same with the 6D
inclination counted three times, so that relative changes in both weigh about the same),
or "nees" (how far the attitude NEES is from its expected value). optuna's TPE sampler
proposes batches of configurations that run through the batched filter. With several
logs, cross-validation reports how a configuration tuned on some logs does on the others
(train and held-out scores); a final study on all logs gives the configuration written to
--out, the TOML `replay --config` reads, with a plot of the objective over the trials and
of the parameters' importance.

With --aid-topic T (repeatable; the same streams in every log), every run uses those
aiding streams, with the [aid] tables of --config; --params aid.noise_deg (aid.gate,
aid.time_offset_s) searches that setting of all of them, and the tuned [aid] table is
written with the configuration.

Scale: --jobs N runs N worker processes on this machine. Workers started independently
(other terminals, a batch system, other machines) share one study when each is given the
same --storage and --study; start as many as you like, at the same time, on a new study:
  --storage study.log        a journal file (or study.journal, journal:PATH): optuna's
                             storage made for many processes on one machine or on a shared
                             file system (NFS); the first choice on one machine
  --storage sqlite:///s.db   SQLite, one machine (the schema of a new file is created under
                             a lock on s.db.lock, so simultaneous workers do not collide)
  --storage postgresql://user:pw@host/db   many machines (pip install esekf[postgres]); the
                             schema of a new database is created under a server-side lock
Without --storage the study lives in memory (with --jobs, in a temporary journal file);
with a storage the study is kept, and a rerun resumes it.
"""
EPILOG = """\
examples:
  esekf tune trials/*.mat --trials 200 --out best.toml
  esekf tune trials/*.mat --objective combined --jobs 2 --storage tune.log
  esekf tune trials/*.mat --storage postgresql://me:pw@db.lan/tune --study broad   (each machine)
  esekf tune log.mcap --params acc_noise,mag_noise --folds 0 --out best.toml
  esekf tune log.mcap --aid-topic /vision/pose --params aid.noise_deg,gyr_noise --out best.toml
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from esekf.tune_space import AID_SPACE, DEFAULT_SPACE, OBJECTIVES  # standard library only

    p.add_argument("logs", nargs="+", metavar="LOG", help="logs with ground truth")
    add_read_arguments(p)
    add_aid_arguments(
        p, "an aiding stream every run uses, as `esekf replay --aid-topic` reads it; may be repeated"
    )
    add_config_arguments(p)
    g = p.add_argument_group("tuning")
    g.add_argument(
        "--objective", choices=OBJECTIVES, default="total", help="what to minimise (default: total)"
    )
    g.add_argument("--trials", type=positive_int, default=100, help="trials per study (default 100)")
    g.add_argument(
        "--params",
        metavar="NAME,...",
        help=f"parameters to search (default: all of {', '.join(DEFAULT_SPACE)}); with --aid-topic "
        f"also {', '.join(AID_SPACE)}",
    )
    g.add_argument(
        "--folds", type=int, default=None, help="cross-validation folds (default: min(5, logs); 0: none)"
    )
    g.add_argument(
        "--storage",
        metavar="URL",
        help="where the study lives, shared by workers: study.log (journal file), "
        "sqlite:///study.db, postgresql://user:pw@host/db (see above)",
    )
    g.add_argument("--study", metavar="NAME", help="study name in the storage (default: esekf-<objective>)")
    g.add_argument(
        "--jobs", type=positive_int, default=1, help="worker processes on this machine (default 1)"
    )
    g.add_argument(
        "--batch", type=positive_int, default=8, help="configurations per batched filter run (default 8)"
    )
    g.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    g.add_argument("--out", metavar="BEST.toml", help="write the best configuration here")
    g.add_argument(
        "--plot", metavar="FILE.png", help="objective and importance plot (default: next to --out)"
    )
    g.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    g.add_argument(
        "--keep-tuned",
        action="store_true",
        help="write the tuned configuration even when it scores worse than the starting one on the "
        "held-out logs (by default the starting one is written then, with a warning)",
    )


def run(args: argparse.Namespace) -> int:
    from esekf.tune import plot, tune

    if args.out and not args.out.endswith(".toml"):
        args._subparser.error(f"--out {args.out}: the file name must end in .toml")
    png = Path(args.plot) if args.plot else Path(args.out).with_suffix(".png") if args.out else None
    refuse_overwriting(
        [*([("--out", Path(args.out))] if args.out else []), *([("--plot", png)] if png else [])],
        [*args.logs, args.config],
    )
    base = effective_config(args)
    logs = [read_one(path, args) for path in args.logs]
    aid_settings, aids = _aids(args, logs)
    params = [s.strip() for s in args.params.split(",") if s.strip()] if args.params else None
    with _PhaseBars(enabled=not args.quiet) as bars:
        try:
            res = tune(
                logs,
                objective=args.objective,
                n_trials=args.trials,
                params=params,
                base=base,
                six_d=not base.use_mag,
                folds=args.folds,
                storage=args.storage,
                study_name=args.study,
                jobs=args.jobs,
                batch=args.batch,
                seed=args.seed,
                progress=bars,
                aids=aids,
                aid_settings=aid_settings,
            )
        except ValueError as e:
            raise BadInput(str(e)) from None
    lines = [f"objective: mean {args.objective} over {len(logs)} log(s), {args.trials} trials per study"]
    if res.folds:
        lines.append("cross-validation (tuned on the other folds, scored on this one):")
        for k, f in enumerate(res.folds):
            lines.append(
                f"  fold {k + 1}: train {f.train_value:.3f}, held out {f.held_out_value:.3f}  "
                f"({', '.join(f.held_out)})"
            )
        import numpy as np

        lines.append(
            f"  mean: train {np.mean([f.train_value for f in res.folds]):.3f}, "
            f"held out {res.held_out_value:.3f} (the starting configuration there: "
            f"{res.held_out_baseline:.3f})"
        )
    lines.append(f"all logs: {res.value:.3f} (the starting configuration: {res.baseline:.3f})")
    if res.importance:
        top = sorted(res.importance.items(), key=lambda kv: -kv[1])[:6]
        lines.append("most important: " + ", ".join(f"{k} {v:.2f}" for k, v in top))
    chosen, chosen_aid = res.config, res.aid
    if res.generalises is False:
        verdict = (
            f"the tuned configurations score worse on the logs they did not see than the starting "
            f"configuration ({res.held_out_value:.3f} against {res.held_out_baseline:.3f} held out): "
            "the search fitted these logs, not the sensor"
        )
        if args.keep_tuned:
            lines.append(f"warning: {verdict}; written anyway (--keep-tuned)")
        else:
            chosen, chosen_aid = base, aid_settings
            lines.append(f"warning: {verdict}; the starting configuration is written instead "
                         "(--keep-tuned writes the tuned one; more logs or fewer --params may help)")
    elif res.generalises is None:
        lines.append("note: no held-out logs (one log, or --folds 0): nothing tells whether the result "
                     "generalises beyond the tuning logs")
    print("\n".join(lines))
    if res.generalises is False:
        warn(lines[-1].removeprefix("warning: "))
    aid_toml = "\n" + chosen_aid.to_toml(args.aid_topic) if args.aid_topic else ""
    if args.out:
        header = config_header(args._argv, args.logs) + "\n" + "\n".join(lines)
        with atomic_outputs([args.out, png]) as (tmp, tmp_png):
            tmp.write_text(chosen.to_toml(header) + aid_toml)
            plot(res, tmp_png)
        print(f"wrote {args.out} and {png}")
    else:
        sys.stdout.write(chosen.to_toml() + aid_toml)
        if png:
            with atomic_output(png) as tmp_png:
                plot(res, tmp_png)
    if res.value > res.baseline:
        warn("no trial beat the starting configuration")
    return 0


def _aids(args: argparse.Namespace, logs: list):
    """(the [aid] settings, each log's --aid-topic streams); (None, None) without --aid-topic.

    Each stream is prepared once here, with the starting settings, so that samples outside
    a log are said once (not at every trial) and a stream with none inside is refused early.
    """
    settings = aid_settings(args)
    if settings is None:
        return None, None
    for log in logs:
        prepare_aids(log, settings)
    return settings, [log.aids for log in logs]


class _PhaseBars:
    """One progress bar per study ("tune fold 2/3", "tune final study"): each starts at 0 %
    with its own estimate of the time left, and says which study it is."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.bar = None
        self.phase: str | None = None

    def __call__(self, done: int, total: int, phase: str) -> None:
        from esekf.progress import Progress

        if phase != self.phase:
            self.close()
            self.bar, self.phase = Progress(f"tune {phase}", enabled=self.enabled), phase
        self.bar(done, total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> _PhaseBars:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
