"""Whole-log loops: the compiled step inside one loop.

Every way of running the filter goes through :func:`run_log` (the whole-log run, its
progress chunks, the step API's single samples, each filter of a batch), so that all of
them give bit-identical numbers: the compiler may fuse multiply-adds, and only one
compiled copy of the step per kind of run (:func:`run_log_plain`, :func:`run_log_general`)
guarantees it fuses them the same way everywhere.

The loops allocate nothing (kernel functions run without reference counting) and release
the GIL: state and outputs are allocated by the caller (esekf.run), which also sets up
the initial state with :func:`new_state`, and batches run on Python threads.
"""

from __future__ import annotations

import numpy as np

from esekf.kernel import layout as L
from esekf.kernel.arrays import new_state, no_aids, time_steps
from esekf.kernel.extend import COPIES, copy_for
from esekf.kernel.jit import entry, kernel
from esekf.kernel.step import reported_q, step, step_recording

__all__ = [
    "new_state", "no_aids", "run_log", "run_log_general", "run_log_plain", "run_log_recording",
    "store_records", "time_steps",
]  # fmt: skip


def run_log(
    dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, var_out, rec_out, flags_out, cov_out,
    aid_idx, aid_sid, aid_q, aid_par, aid_st, aid_out,
) -> None:  # fmt: skip
    """Run the filter over a log (or one chunk of it) from state (x, P, aux), one output row
    per sample. dt: (N,) seconds into each sample (see :func:`time_steps`).

    q_out: (N, 4) the reported attitude (:func:`esekf.kernel.step.reported_q`: the state
    quaternion, turned forward over imu_delay; Hamilton q_wb, for JPL q_bw the same numbers),
    b_out: (N, 3), var_out: (N, 6) diagonal of P, rec_out: (N, N_REC), flags_out: (N,),
    cov_out: (N, 6, 6) full covariance, or a (0, 6, 6) array to skip it. mag may be (0, 3)
    for a log without magnetometer.

    Aiding (see :func:`no_aids` for none): measurement j of all streams together, sorted by
    aid_idx, the sample of this call it is applied at; aid_sid[j] its stream, aid_q[j] its
    attitude (Hamilton q_wb, wxyz), aid_out[j] what the update made of it (layout AO_*);
    aid_par (S, N_AID_PARAMS) and aid_st (S, N_AID_STATE) each stream's parameters and
    state, carried from one call to the next like x, P and aux.

    It calls one of two compiled copies of the loop (esekf.kernel.extend.copy_for): the
    plain filter's (:func:`run_log_plain`) for a run that cannot carry the states beyond
    [dtheta, db], the general one (:func:`run_log_general`) for any other. Both are compiled
    from the one source and give the same numbers on a run without those states
    (tests/test_kernel_plain.py). esekf.native.entry("run_log") makes the same choice.
    """
    copy = run_log_general if copy_for(p, aux) == COPIES[1] else run_log_plain
    copy(dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, var_out, rec_out, flags_out, cov_out,
         aid_idx, aid_sid, aid_q, aid_par, aid_st, aid_out)  # fmt: skip


@entry
def run_log_plain(
    dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, var_out, rec_out, flags_out, cov_out,
    aid_idx, aid_sid, aid_q, aid_par, aid_st, aid_out,
):  # fmt: skip
    """:func:`run_log` for a run that cannot carry the extra states: the loop compiled with
    them known to be off."""
    _run(dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, var_out, rec_out, flags_out, cov_out,
         aid_idx, aid_sid, aid_q, aid_par, aid_st, aid_out, False)  # fmt: skip


@entry
def run_log_general(
    dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, var_out, rec_out, flags_out, cov_out,
    aid_idx, aid_sid, aid_q, aid_par, aid_st, aid_out,
):  # fmt: skip
    """:func:`run_log` through the general loop, the one that may carry the extra states
    (any run may take it: the plain loop is tested against it)."""
    _run(dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, var_out, rec_out, flags_out, cov_out,
         aid_idx, aid_sid, aid_q, aid_par, aid_st, aid_out, True)  # fmt: skip


@kernel
def _run(
    dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, var_out, rec_out, flags_out, cov_out,
    aid_idx, aid_sid, aid_q, aid_par, aid_st, aid_out, ext,
):  # fmt: skip
    """:func:`run_log`'s loop; ext: see :func:`esekf.kernel.step.step`."""
    n = dt.shape[0]
    have_mag = mag.shape[0] == n and p[L.P_USE_MAG] > 0.5
    store_cov = cov_out.shape[0] == n
    m = aid_idx.shape[0]
    j0 = 0
    for i in range(n):
        gyr_i = (gyr[i, 0], gyr[i, 1], gyr[i, 2])
        acc_i = (acc[i, 0], acc[i, 1], acc[i, 2])
        j1 = j0
        while j1 < m and aid_idx[j1] <= i:
            j1 += 1
        # the step records straight into its output row (copied into rec once, at the end)
        if have_mag:
            mag_i = (mag[i, 0], mag[i, 1], mag[i, 2])
            f = step(x, P, aux, rec_out[i], p, gyr_i, acc_i, mag_i, mag_new[i], dt[i],
                     aid_sid, aid_q, aid_par, aid_st, aid_out, j0, j1, ext)  # fmt: skip
        else:
            f = step(x, P, aux, rec_out[i], p, gyr_i, acc_i, (0.0, 0.0, 0.0), False, dt[i],
                     aid_sid, aid_q, aid_par, aid_st, aid_out, j0, j1, ext)  # fmt: skip
        j0 = j1
        q = reported_q(x, aux, p)
        for j in range(4):
            q_out[i, j] = q[j]
        for j in range(3):
            b_out[i, j] = x[L.X_B + j]
        for j in range(L.N_ERR):
            var_out[i, j] = P[j, j]
        flags_out[i] = f
        if store_cov:
            for a in range(L.N_ERR):
                for b in range(L.N_ERR):
                    cov_out[i, a, b] = P[a, b]
    if n > 0:
        for j in range(L.N_REC):
            rec[j] = rec_out[n - 1, j]


@entry
def store_records(
    rows, acc_innov, acc_nis, acc_sigma, mag_innov, mag_nis, mag_norm_dev, mag_dip_dev, mag_offset,
    mag_offset_sigma,
):  # fmt: skip
    """The record rows (m, N_REC) of a chunk taken apart into the fields of
    esekf.results.Records (each the chunk's m rows), the variances made sigmas: one pass
    over the rows while they are in cache. mag_offset and mag_offset_sigma may be (0, 3),
    for a run without the offset's states."""
    offset = mag_offset.shape[0] == rows.shape[0]
    for i in range(rows.shape[0]):
        r = rows[i]
        for j in range(2):
            acc_innov[i, j] = r[L.R_ACC_INNOV + j]
            mag_innov[i, j] = r[L.R_MAG_INNOV + j]
        acc_nis[i] = r[L.R_ACC_NIS]
        acc_sigma[i] = np.sqrt(r[L.R_ACC_VAR])
        mag_nis[i] = r[L.R_MAG_NIS]
        mag_norm_dev[i] = r[L.R_MAG_NORM_DEV]
        mag_dip_dev[i] = r[L.R_MAG_DIP_DEV]
        if offset:
            for j in range(3):
                mag_offset[i, j] = r[L.R_MAG_OFFSET + j]
                mag_offset_sigma[i, j] = np.sqrt(r[L.R_MAG_OFFSET_VAR + j])


@entry
def run_log_recording(dt, gyr, acc, mag, mag_new, p, x, P, aux, rec, q_out, b_out, rec_out, flags_out,
                      P_post, x_prior, P_prior, F, aid_idx, aid_sid, aid_q, aid_par, aid_st,
                      aid_out):  # fmt: skip
    """The forward pass of the smoother: :func:`run_log` keeping per sample the posterior
    covariance P_post (N, 6, 6), the prior state and covariance x_prior (N, 7),
    P_prior (N, 6, 6) and the transition F (N, 6, 6) into the sample. q_out is the state
    itself, not carried forward over imu_delay: the smoother carries its own result.
    Aiding as in :func:`run_log`."""
    n = dt.shape[0]
    have_mag = mag.shape[0] == n and p[L.P_USE_MAG] > 0.5
    m = aid_idx.shape[0]
    j0 = 0
    for i in range(n):
        gyr_i = (gyr[i, 0], gyr[i, 1], gyr[i, 2])
        acc_i = (acc[i, 0], acc[i, 1], acc[i, 2])
        mag_i = (mag[i, 0], mag[i, 1], mag[i, 2]) if have_mag else (0.0, 0.0, 0.0)
        has = mag_new[i] if have_mag else False
        j1 = j0
        while j1 < m and aid_idx[j1] <= i:
            j1 += 1
        f = step_recording(x, P, aux, rec, p, gyr_i, acc_i, mag_i, has, dt[i], x_prior[i], P_prior[i], F[i],
                           aid_sid, aid_q, aid_par, aid_st, aid_out, j0, j1, True)  # fmt: skip
        j0 = j1
        for j in range(4):
            q_out[i, j] = x[L.X_Q + j]
        for j in range(3):
            b_out[i, j] = x[L.X_B + j]
        for j in range(L.N_REC):
            rec_out[i, j] = rec[j]
        flags_out[i] = f
        for a in range(L.N_ERR):
            for b in range(L.N_ERR):
                P_post[i, a, b] = P[a, b]
