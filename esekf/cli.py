"""The ``esekf`` command line: parser, subcommand dispatch and exit codes.

``esekf`` (the installed program) and ``python -m esekf`` run :func:`entry`; :func:`main`
is the same without leaving the process, for callers that go on afterwards.

Exit codes: 0 done, 1 bad input (the message on stderr, no traceback), 2 bad usage
(argparse, with the subcommand's own usage), 130 interrupted, 141 stdout closed by its
reader (``| head``; nothing is printed). Set ``ESEKF_TRACEBACK=1`` to see the traceback of a
bad-input error as well. Nothing heavy is imported here: each subcommand imports what it
needs when it runs (see :mod:`esekf.commands`).
"""

from __future__ import annotations

import argparse
import atexit
import os
import sys
import threading
from typing import NoReturn

from esekf import __version__
from esekf.commands import COMMANDS, load

__all__ = ["build_parser", "entry", "main"]

DESCRIPTION = """\
Attitude estimation with an error-state Kalman filter: replay IMU logs (MCAP, ROS bags,
BROAD .mat, CSV, EuRoC) through the filter into Rerun, CSV or MCAP, inspect and convert
logs, and score estimates against ground truth.
"""

EPILOG = """\
examples:
  esekf replay                         replay the bundled sample, save ./<log>.rrd
  rerun broad_01_undisturbed_slow_rotation_A.rrd     ...and open it in the Rerun viewer
  esekf replay LOG.mcap --out est.csv --rerun none
  esekf replay LOG.mcap --rerun spawn --realtime 4
  esekf info LOG.mcap
  esekf evaluate trials/*.mat --json
  esekf config --default > my.toml;  esekf replay LOG --config my.toml

`esekf COMMAND --help` describes each command.
"""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with command (a name in :data:`esekf.commands.COMMANDS`), the
    other subcommands are listed without their options, which a run of that one never reads."""
    parser = argparse.ArgumentParser(
        prog="esekf",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"esekf {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for name in COMMANDS:
        mod = load(name)
        p = sub.add_parser(
            name,
            help=mod.HELP,
            description=getattr(mod, "DESCRIPTION", mod.HELP),
            epilog=getattr(mod, "EPILOG", None),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        if command is None or name == command:
            mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _subparser=p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``esekf`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    from esekf.commands.common import BadInput
    from esekf.errors import LogError

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else None)
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:
            # Unknown options belong to the subcommand's usage, not to the top-level one.
            (getattr(args, "_subparser", None) or parser).error(
                f"unrecognized arguments: {' '.join(extra)}"
            )
    except SystemExit as e:  # --help, --version (0) and bad usage (2)
        return int(e.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    args._argv = argv
    try:
        code = int(args._run(args) or 0)
        sys.stdout.flush()  # here, where a closed pipe can still be handled
        return code
    except SystemExit as e:  # a subcommand's own usage check (parser.error: 2)
        return int(e.code or 0)
    except BrokenPipeError:
        return _stdout_closed()
    except (LogError, BadInput) as e:
        return _fail(str(e))
    except FileNotFoundError as e:
        return _fail(f"{e.filename}: no such file or directory" if e.filename else str(e))
    except OSError as e:
        # Output files that cannot be written (permission, full disk, a folder in the way).
        where = f"{e.filename}: " if e.filename else ""
        return _fail(f"{where}{e.strerror or e}")
    except KeyboardInterrupt:
        print("esekf: interrupted", file=sys.stderr)
        return 130


def entry() -> NoReturn:
    """The ``esekf`` program: :func:`main`, then the process exits with its code."""
    code = main()
    _exit_now(code)
    sys.exit(code)


# Packages whose objects finish their work as they are freed: Rerun's recordings send what
# is left, database sessions (the tuner's storage) close cleanly.
_FINISH_WHEN_FREED = ("rerun", "optuna", "sqlalchemy")


def _exit_now(code: int) -> None:
    """Exit at once, without the interpreter's teardown, which frees every module and numba's
    compiled code object by object for memory the process hands back to the system anyway. The exit
    handlers run first. Returns, leaving the ordinary exit, where something may wait for the
    teardown: another thread still running (the interpreter would join it), a package of
    :data:`_FINISH_WHEN_FREED` loaded, or an output that cannot be flushed."""
    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is None or any(name in sys.modules for name in _FINISH_WHEN_FREED):
        return
    main_thread = threading.main_thread()
    if any(t is not main_thread and not t.daemon and t.is_alive() for t in threading.enumerate()):
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        return  # the ordinary exit reports it, and runs the exit handlers once
    run_exit_handlers()
    try:
        sys.stdout.flush()  # what the handlers wrote
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os._exit(code)


def _stdout_closed() -> int:
    """The reader of stdout went away (``esekf evaluate ... | head``): stop quietly, as
    Unix tools do. stdout is pointed at /dev/null so that the interpreter's last flush of
    the unwritten rest does not complain either; the code is that of a SIGPIPE death."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured in tests)
        pass
    return 128 + 13


def _fail(message: str) -> int:
    if os.environ.get("ESEKF_TRACEBACK"):
        import traceback

        traceback.print_exc()
    print(f"esekf: error: {message}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    entry()
