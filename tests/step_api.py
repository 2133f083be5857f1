"""The step API driven over a whole log, sample by sample, as an embedded user would."""

from __future__ import annotations

import numpy as np

from esekf.config import FilterConfig
from esekf.filter import Eskf
from esekf.log import ImuLog


def step_attitudes(log: ImuLog, cfg: FilterConfig) -> np.ndarray:
    """q_wb (N, 4) after each sample of ``log`` through :class:`Eskf` (the magnetometer
    where a fresh sample arrived)."""
    f = Eskf(cfg)
    q = np.empty((len(log), 4))
    for i in range(len(log)):
        dt = (log.t_ns[i] - log.t_ns[i - 1]) * 1e-9 if i else 0.0
        f.step(dt, log.gyr_b[i], log.acc_b[i], log.mag_b[i] if log.mag_new[i] else None)
        q[i] = f.q_wb
    return q
