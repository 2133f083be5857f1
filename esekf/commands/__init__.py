"""The subcommands of ``esekf``: one module per subcommand, registered here.

Each module named in :data:`COMMANDS` provides

- ``HELP``: the one-line summary shown by ``esekf --help``;
- ``DESCRIPTION``: the longer text of ``esekf NAME --help`` (optional);
- ``add_arguments(parser)``: its options, on an :class:`argparse.ArgumentParser`;
- ``run(args) -> int``: the work; bad input raises :class:`esekf.errors.LogError` or
  :class:`esekf.commands.common.BadInput`, which the command line turns into exit code 1.

Modules import only the standard library at their top, so that ``esekf --help`` stays fast;
numpy, numba, mcap and rerun are imported inside ``run``. To add a subcommand, write its
module and add its name below.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["COMMANDS", "load"]

# Order is the order of `esekf --help`.
COMMANDS: tuple[str, ...] = (
    "replay", "info", "evaluate", "convert", "calibrate", "tune", "allan", "config"
)


def load(name: str) -> ModuleType:
    """The module of subcommand ``name``."""
    return importlib.import_module(f"esekf.commands.{name.replace('-', '_')}")
