"""Whole-log loops: the compiled step inside one loop.

Every way of running the filter goes through :func:`run_log` (the whole-log run, its
progress chunks, the step API's single samples, each filter of a batch), so that all of
them give bit-identical numbers: the compiler may fuse multiply-adds, and only one
compiled copy of the step guarantees it fuses them the same way everywhere.

The loops allocate nothing (kernel functions run without reference counting) and release
the GIL: state and outputs are allocated by the caller (esekf.run), which also sets up
the initial state with :func:`new_state`, and batches run on Python threads.
"""

from __future__ import annotations

import numpy as np

from esekf.kernel.jit import entry
from esekf.kernel.layout import (
    N_AUX,
    N_REC,
    N_X,
    P_INIT_BIAS,
    P_INIT_HEADING,
    P_INIT_TILT,
    P_USE_MAG,
    X_B,
    X_Q,
)
from esekf.kernel.step import reported_q, step, step_recording


def new_state(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x, P, aux, rec before the first sample: identity attitude, zero bias, the priors."""
    x = np.zeros(N_X)
    x[X_Q] = 1.0
    P = np.zeros((6, 6))
    P[0, 0] = P[1, 1] = p[P_INIT_TILT] ** 2
    P[2, 2] = p[P_INIT_HEADING] ** 2
    for i in range(3, 6):
        P[i, i] = p[P_INIT_BIAS] ** 2
    return x, P, np.zeros(N_AUX), np.zeros(N_REC)


def time_steps(t_ns: np.ndarray) -> np.ndarray:
    """dt (s) into each sample; 0 for the first (it initialises the filter)."""
    dt = np.zeros(t_ns.shape[0])
    dt[1:] = np.diff(t_ns).astype(np.float64) * 1e-9
    return dt


@entry
def run_log(
    dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, var_out, rec_out, flags_out, cov_out
):
    """Run the filter over a log (or one chunk of it) from state (x, P, aux), one output row
    per sample. dt: (N,) seconds into each sample (see :func:`time_steps`).

    q_out: (N, 4) the reported attitude (:func:`esekf.kernel.step.reported_q`: the state
    quaternion, turned forward over imu_delay; Hamilton q_wb, for JPL q_bw the same numbers),
    b_out: (N, 3), var_out: (N, 6) diagonal of P, rec_out: (N, N_REC), flags_out: (N,),
    cov_out: (N, 6, 6) full covariance, or a (0, 6, 6) array to skip it. mag may be (0, 3)
    for a log without magnetometer.
    """
    n = dt.shape[0]
    have_mag = mag.shape[0] == n and p[P_USE_MAG] > 0.5
    store_cov = cov_out.shape[0] == n
    for i in range(n):
        gyr_i = (gyr[i, 0], gyr[i, 1], gyr[i, 2])
        acc_i = (acc[i, 0], acc[i, 1], acc[i, 2])
        if have_mag:
            f = step(x, P, aux, rec, p, gyr_i, acc_i, (mag[i, 0], mag[i, 1], mag[i, 2]), mag_new[i], dt[i])
        else:
            f = step(x, P, aux, rec, p, gyr_i, acc_i, (0.0, 0.0, 0.0), False, dt[i])
        q = reported_q(x, aux, p)
        for j in range(4):
            q_out[i, j] = q[j]
        for j in range(3):
            b_out[i, j] = x[X_B + j]
        for j in range(6):
            var_out[i, j] = P[j, j]
        for j in range(N_REC):
            rec_out[i, j] = rec[j]
        flags_out[i] = f
        if store_cov:
            for a in range(6):
                for b in range(6):
                    cov_out[i, a, b] = P[a, b]


@entry
def run_log_recording(dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, rec_out, flags_out,
                      P_post, x_prior, P_prior, F):
    """The forward pass of the smoother: :func:`run_log` keeping per sample the posterior
    covariance P_post (N, 6, 6), the prior state and covariance x_prior (N, 7),
    P_prior (N, 6, 6) and the transition F (N, 6, 6) into the sample. q_out is the state
    itself, not carried forward over imu_delay: the smoother carries its own result."""
    n = dt.shape[0]
    have_mag = mag.shape[0] == n and p[P_USE_MAG] > 0.5
    for i in range(n):
        gyr_i = (gyr[i, 0], gyr[i, 1], gyr[i, 2])
        acc_i = (acc[i, 0], acc[i, 1], acc[i, 2])
        mag_i = (mag[i, 0], mag[i, 1], mag[i, 2]) if have_mag else (0.0, 0.0, 0.0)
        has = mag_new[i] if have_mag else False
        f = step_recording(x, P, aux, rec, p, gyr_i, acc_i, mag_i, has, dt[i], x_prior[i], P_prior[i], F[i])
        for j in range(4):
            q_out[i, j] = x[X_Q + j]
        for j in range(3):
            b_out[i, j] = x[X_B + j]
        for j in range(N_REC):
            rec_out[i, j] = rec[j]
        flags_out[i] = f
        for a in range(6):
            for b in range(6):
                P_post[i, a, b] = P[a, b]
