"""Which compiled copy of the whole-log loop a run takes, decided once per run.

Importable without numba: the native library's loader (esekf.native) makes the same choice
between the two copies it holds. A run that cannot carry the error states beyond
[dtheta, db] (the magnetometer offset's, the gyro scale's) goes through the plain copy,
compiled with those states known to be off, so that their blocks and branches fold away;
any other through the general copy. Each copy is compiled when a run first needs it, so a
run with the defaults never waits for the general one.
"""

from __future__ import annotations

import numpy as np

from esekf.kernel import layout as L

__all__ = ["COPIES", "copy_for", "may_extend"]

COPIES = ("run_log_plain", "run_log_general")  # esekf.kernel.loop's two compiled copies


def may_extend(p: np.ndarray, aux: np.ndarray) -> bool:
    """Whether a run from this state may carry the states beyond [dtheta, db]: configured
    (mag_offset_sigma or gyr_scale_sigma > 0; only then are their flags ever set) or already
    on."""
    return bool(
        p[L.P_MAG_OFFSET_SIGMA] > 0.0 or p[L.P_GYR_SCALE_SIGMA] > 0.0 or aux[L.A_MO_INIT] > 0.5
        or aux[L.A_GS_INIT] > 0.5
    )  # fmt: skip


def copy_for(p: np.ndarray, aux: np.ndarray) -> str:
    """The name of the loop's copy (one of :data:`COPIES`) a run from this state takes."""
    return COPIES[1] if may_extend(p, aux) else COPIES[0]
