"""esekf: an attitude error-state Kalman filter, IMU log readers and writers, and tools.

The main entry points are importable from the package itself::

    import esekf

    log = esekf.read_log("datasets/broad_01_undisturbed_slow_rotation_A.mcap")
    res = esekf.run_filter(log, esekf.FilterConfig())
    print(esekf.score(res.q_wb, log.truth_at_samples(), log.score_mask))

- :class:`FilterConfig` (esekf.config): the filter's configuration.
- :func:`read_log` (esekf.readers): any supported log into an :class:`ImuLog` (esekf.log).
- :func:`run_filter`, :func:`run_batch` (esekf.run): the compiled filter over a whole log, or K
  configurations over one log at once.
- :func:`smooth` (esekf.smoother): the offline smoother.
- :class:`Eskf` (esekf.filter): the step API for embedding.
- :func:`score` (esekf.metrics): BROAD's error metric against ground truth.

They are loaded on first use (PEP 562), so ``import esekf`` and ``esekf --help`` stay fast:
numba and the compiled kernel are imported only when the filter is.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# name -> the module that defines it
_EXPORTS: dict[str, str] = {
    "FilterConfig": "esekf.config",
    "load_config": "esekf.config",
    "read_log": "esekf.readers",
    "ImuLog": "esekf.log",
    "run_filter": "esekf.run",
    "run_batch": "esekf.run",
    "Results": "esekf.results",
    "smooth": "esekf.smoother",
    "Eskf": "esekf.filter",
    "score": "esekf.metrics",
    "Scores": "esekf.metrics",
}

__all__ = [
    "Eskf",
    "FilterConfig",
    "ImuLog",
    "Results",
    "Scores",
    "__version__",
    "load_config",
    "read_log",
    "run_batch",
    "run_filter",
    "score",
    "smooth",
]

if TYPE_CHECKING:
    from esekf.config import FilterConfig, load_config
    from esekf.filter import Eskf
    from esekf.log import ImuLog
    from esekf.metrics import Scores, score
    from esekf.readers import read_log
    from esekf.results import Results
    from esekf.run import run_batch, run_filter
    from esekf.smoother import smooth


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'esekf' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
