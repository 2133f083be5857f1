"""Whole-log runs of the compiled filter: one configuration, or K of them at once."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence

import numpy as np

from esekf.aid import AidArrays, AidResults
from esekf.config import FilterConfig
from esekf.kernel import layout
from esekf.log import ImuLog
from esekf.results import Records, Results, from_kernel

__all__ = ["AidInputs", "log_aids", "run_arrays", "run_batch", "run_filter"]

Progress = Callable[[int, int], None]  # (samples done, samples in all)
# samples per compiled call of a whole-log run: its record rows' scratch (1 MiB) stays in
# cache while they are taken apart into their fields, instead of going out to memory
# and back (the calls' own cost is a few microseconds each)
CHUNK = 1 << 13
BATCH_CHUNK = 4096  # samples per compiled call in a batch: its scratch outputs stay in cache


def _as_inputs(t_ns, gyr, acc, mag, mag_new):
    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    n = t.shape[0]
    if t.ndim != 1:
        raise ValueError(f"t_ns: expected shape (N,), got {t.shape}")
    g = np.ascontiguousarray(gyr, dtype=np.float64)
    a = np.ascontiguousarray(acc, dtype=np.float64)
    for name, arr in (("gyr", g), ("acc", a)):
        if arr.shape != (n, 3):
            raise ValueError(f"{name}: expected shape ({n}, 3), got {arr.shape}")
    if mag is None:
        m = np.zeros((0, 3))
        mn = np.zeros(0, dtype=np.bool_)
    else:
        m = np.ascontiguousarray(mag, dtype=np.float64)
        if m.shape != (n, 3):
            raise ValueError(f"mag: expected shape ({n}, 3), got {m.shape}")
        mn = np.ones(n, np.bool_) if mag_new is None else np.ascontiguousarray(mag_new, dtype=np.bool_)
        if mn.shape != (n,):
            raise ValueError(f"mag_new: expected shape ({n},), got {mn.shape}")
    return t, g, a, m, mn


class AidInputs:
    """The aiding streams as the compiled loop takes them: all measurements in one list
    sorted by sample (stable: a stream keeps its order), a stream id each, one parameter row
    and one state row per stream."""

    def __init__(self, aids: Sequence[AidArrays], n: int) -> None:
        from esekf.kernel.arrays import no_aids

        self.aids = tuple(aids)
        if not self.aids:
            self.idx, self.sid, self.q, self.par, self.st, self.out = no_aids()
            self.order = np.zeros(0, np.int64)
            return
        idx, sid, q = [], [], []
        self.par = np.zeros((len(self.aids), layout.N_AID_PARAMS))
        for s, a in enumerate(self.aids):
            i = np.asarray(a.idx, dtype=np.int64)
            qa = np.asarray(a.q_wb_wxyz, dtype=np.float64)
            if i.ndim != 1 or qa.shape != (i.shape[0], 4):
                raise ValueError(f"aid {a.name}: shapes (M,) and (M, 4) expected, got {i.shape}, {qa.shape}")
            if i.size and (i[0] < 0 or i[-1] >= n or np.any(np.diff(i) < 0)):
                raise ValueError(f"aid {a.name}: idx must be non-decreasing sample numbers in 0..{n - 1}")
            if not (a.noise_rad > 0.0 and np.isfinite(a.noise_rad)):
                raise ValueError(f"aid {a.name}: noise_rad must be positive, got {a.noise_rad!r}")
            self.par[s, layout.AP_HEADING_ONLY] = float(a.heading_only)
            self.par[s, layout.AP_NOISE] = a.noise_rad
            self.par[s, layout.AP_GATE] = a.gate
            # 0: never forced (the kernel's gate forces once the timer reaches the timeout)
            self.par[s, layout.AP_GATE_TIMEOUT] = a.gate_timeout_s if a.gate_timeout_s > 0 else np.inf
            self.par[s, layout.AP_ALIGN] = float(a.align_heading)
            idx.append(i)
            sid.append(np.full(i.shape[0], s, np.int64))
            q.append(qa)
        all_idx = np.concatenate(idx)
        self.order = np.argsort(all_idx, kind="stable")
        self.idx = np.ascontiguousarray(all_idx[self.order])
        self.sid = np.ascontiguousarray(np.concatenate(sid)[self.order])
        self.q = np.ascontiguousarray(np.concatenate(q)[self.order])
        self.st = np.zeros((len(self.aids), layout.N_AID_STATE))
        self.out = np.zeros((self.idx.shape[0], layout.N_AID_OUT))

    def fresh_state(self) -> np.ndarray:
        """The streams' state before the first sample (each filter of a batch has its own)."""
        return np.zeros_like(self.st)

    def chunk(self, i0: int, i1: int, st: np.ndarray, out: np.ndarray) -> tuple[np.ndarray, ...]:
        """The loop's aiding arguments for samples i0..i1-1 (their indices made relative)."""
        j0, j1 = np.searchsorted(self.idx, (i0, i1))
        return self.idx[j0:j1] - i0, self.sid[j0:j1], self.q[j0:j1], self.par, st, out[j0:j1]

    def results(self, st: np.ndarray, out: np.ndarray) -> tuple[AidResults, ...]:
        if not self.aids:
            return ()
        from esekf.kernel.outcomes import FORCED, GATED, USED

        rows = np.empty_like(out)
        rows[self.order] = out  # back to each stream's own order, streams one after another
        res, at = [], 0
        for s, a in enumerate(self.aids):
            r = rows[at : at + len(a)]
            at += len(a)
            code = r[:, layout.AO_CODE]
            res.append(
                AidResults(
                    name=a.name,
                    idx=np.asarray(a.idx, dtype=np.int64),
                    innov=r[:, layout.AO_INNOV : layout.AO_INNOV + 3].copy(),
                    nis=r[:, layout.AO_NIS].copy(),
                    used=(code == USED) | (code == FORCED),
                    gated=code == GATED,
                    forced=code == FORCED,
                    yaw_offset_rad=float(st[s, layout.AS_YAW]),
                )
            )
        return tuple(res)


def run_arrays(
    t_ns: np.ndarray,
    gyr: np.ndarray,
    acc: np.ndarray,
    mag: np.ndarray | None = None,
    mag_new: np.ndarray | None = None,
    config: FilterConfig | None = None,
    *,
    store_cov: bool = False,
    progress: Progress | None = None,
    aids: Sequence[AidArrays] = (),
) -> Results:
    """Run the filter on raw arrays (rad/s, m/s^2, any magnetometer unit; int64 ns).

    Nothing is validated beyond shapes: this is the entry point for data the filter must
    survive as it comes (NaN, inf, saturation, bad time steps are flagged per sample, never
    propagated). Readers' validated logs go through :func:`run_filter`. aids: aiding
    streams, applied at their samples after the IMU's updates (a measurement that is not a
    unit quaternion is skipped, as one at the initialising sample); Results.aids holds what
    became of each.
    """
    from esekf.kernel.arrays import new_state, time_steps
    from esekf.native import entry

    run_log = entry("run_log")
    config = config or FilterConfig()
    t, g, a, m, mn = _as_inputs(t_ns, gyr, acc, mag, mag_new)
    n = t.shape[0]
    dt = time_steps(t)
    p = config.to_params()
    x, P, aux, rec = new_state(p)
    q = np.empty((n, 4))
    b = np.empty((n, 3))
    var = np.empty((n, layout.N_ERR))
    # The record rows go through a chunk's scratch into their fields (see Records, CHUNK).
    step = max(1, min(n, CHUNK))
    recs = np.empty((step, layout.N_REC))
    records = Records.for_params(n, p)
    flags = np.empty(n, dtype=np.uint32)
    ne = layout.N_ERR
    cov = np.empty((n, ne, ne)) if store_cov else np.empty((0, ne, ne))
    ad = AidInputs(aids, n)
    aid_st = ad.fresh_state()
    # Load (or compile) the loop outside the timing: a call over zero samples does only that.
    run_log(dt[:0], g[:0], a[:0], m[:0], mn[:0], p, x, P, aux, rec, q[:0], b[:0], var[:0], recs[:0],
            flags[:0], cov[:0], *ad.chunk(0, 0, aid_st, ad.out))  # fmt: skip
    start = time.perf_counter()
    for i0 in range(0, n, step):
        i1 = min(n, i0 + step)
        mm, mmn = (m, mn) if m.shape[0] == 0 else (m[i0:i1], mn[i0:i1])
        run_log(
            dt[i0:i1], g[i0:i1], a[i0:i1], mm, mmn, p, x, P, aux, rec, q[i0:i1], b[i0:i1],
            var[i0:i1], recs[: i1 - i0], flags[i0:i1], cov[i0:i1] if store_cov else cov,
            *ad.chunk(i0, i1, aid_st, ad.out),
        )  # fmt: skip
        records.store(i0, recs[: i1 - i0])
        if progress is not None:
            progress(i1, n)
    return from_kernel(
        t,
        q,
        b,
        var,
        flags,
        records,
        config,
        P.copy(),
        cov=cov if store_cov else None,
        elapsed_s=time.perf_counter() - start,
        aids=ad.results(aid_st, ad.out),
        final_aux=aux,
    )


def run_filter(
    log: ImuLog,
    config: FilterConfig | None = None,
    *,
    store_cov: bool = False,
    progress: Progress | None = None,
    aids: Sequence[AidArrays] | None = None,
) -> Results:
    """Run the filter over a validated log and its aiding streams (see :func:`run_arrays`):
    by default the log's own (``log.aids``), prepared with the default aid settings
    (:func:`esekf.aid_prepare.prepare_log`); ``aids=()`` runs without them.
    6D when config.use_mag is False or the log has no magnetometer."""
    config = config or FilterConfig()
    if aids is None:
        aids = log_aids(log)
    use_mag = config.use_mag and log.has_mag
    return run_arrays(
        log.t_ns,
        log.gyr_b,
        log.acc_b,
        log.mag_b if use_mag else None,
        log.mag_new if use_mag else None,
        config if use_mag or not config.use_mag else config.with_overrides(use_mag=False),
        store_cov=store_cov,
        progress=progress,
        aids=aids,
    )


def run_batch(
    log: ImuLog,
    configs: Sequence[FilterConfig],
    *,
    threads: int | None = None,
    progress: Progress | None = None,
    aids: Sequence[AidArrays] | None = None,
) -> np.ndarray:
    """K configurations over one log at once; returns q_wb (K, N, 4), Hamilton wxyz.

    For tuning: only the attitude is kept. Each configuration gives bit for bit what
    :func:`run_filter` gives it alone (the same compiled loop runs each, in chunks whose
    other outputs are scratch). The K filters are independent: ``threads`` Python threads
    (default: one per CPU) run them at once, the compiled loop releasing the GIL. aids: as
    for :func:`run_filter` (default: the log's own), each filter with its own aiding state.
    """
    from concurrent.futures import ThreadPoolExecutor

    from esekf.kernel.arrays import new_state, time_steps
    from esekf.native import entry

    run_log = entry("run_log")
    if not configs:
        raise ValueError("configs: at least one configuration is needed")
    t, g, a, m, mn = _as_inputs(log.t_ns, log.gyr_b, log.acc_b, log.mag_b, log.mag_new)
    dt = time_steps(t)
    params = np.stack([c.to_params() for c in configs])
    if not log.has_mag:
        params[:, layout.P_USE_MAG] = 0.0
    K, n = params.shape[0], t.shape[0]
    q = np.empty((K, n, 4))
    chunk = min(n, BATCH_CHUNK)

    ad = AidInputs(log_aids(log) if aids is None else aids, n)

    def one(k: int) -> None:
        p = params[k]
        x, P, aux, rec = new_state(p)
        b = np.empty((chunk, 3))
        var = np.empty((chunk, layout.N_ERR))
        recs = np.empty((chunk, layout.N_REC))
        flags = np.empty(chunk, dtype=np.uint32)
        cov = np.empty((0, layout.N_ERR, layout.N_ERR))
        aid_st = ad.fresh_state()
        aid_out = np.zeros_like(ad.out)
        for i0 in range(0, n, chunk):
            i1 = min(n, i0 + chunk)
            c = i1 - i0
            mm, mmn = (m, mn) if m.shape[0] == 0 else (m[i0:i1], mn[i0:i1])
            run_log(
                dt[i0:i1], g[i0:i1], a[i0:i1], mm, mmn, p, x, P, aux, rec, q[k, i0:i1], b[:c],
                var[:c], recs[:c], flags[:c], cov, *ad.chunk(i0, i1, aid_st, aid_out),
            )  # fmt: skip

    workers = max(1, min(K, threads or os.cpu_count() or 1))
    if workers == 1:
        for k in range(K):
            one(k)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(one, range(K)))
    if progress is not None:
        progress(n, n)
    # JPL rows hold q_bw, the same numbers as the Hamilton q_wb (see results.from_kernel)
    return q


def log_aids(log: ImuLog) -> list[AidArrays]:
    """The log's own aiding streams, prepared for the filter (esekf.aid_prepare); [] if none."""
    if not log.aids:
        return []
    from esekf.aid_prepare import prepare_log

    return prepare_log(log)

