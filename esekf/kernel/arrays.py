"""The arrays the whole-log loops (esekf.kernel.loop) take, made with numpy alone.

Apart from the loops so that a run whose compiled code comes from the native library
(esekf.native) sets them up without importing numba.
"""

from __future__ import annotations

import numpy as np

from esekf.kernel import layout as L

__all__ = ["new_state", "no_aids", "time_steps"]


def new_state(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x, P, aux, rec before the first sample: identity attitude, zero bias, the priors."""
    x = np.zeros(L.N_X)
    x[L.X_Q] = 1.0
    P = np.zeros((L.N_ERR, L.N_ERR))
    t = slice(L.E_THETA, L.E_THETA + 3)
    P[t, t] = np.diag([p[L.P_INIT_TILT] ** 2, p[L.P_INIT_TILT] ** 2, p[L.P_INIT_HEADING] ** 2])
    for i in range(L.E_BIAS, L.E_BIAS + 3):
        P[i, i] = p[L.P_INIT_BIAS] ** 2
    return x, P, np.zeros(L.N_AUX), np.zeros(L.N_REC)


def no_aids() -> tuple[np.ndarray, ...]:
    """The aiding arguments of :func:`run_log` for a run without aiding streams."""
    return (
        np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)),
        np.zeros((0, L.N_AID_PARAMS)), np.zeros((0, L.N_AID_STATE)), np.zeros((0, L.N_AID_OUT)),
    )  # fmt: skip


def time_steps(t_ns: np.ndarray) -> np.ndarray:
    """dt (s) into each sample; 0 for the first (it initialises the filter)."""
    dt = np.zeros(t_ns.shape[0])
    dt[1:] = np.diff(t_ns).astype(np.float64) * 1e-9
    return dt
