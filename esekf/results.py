"""What a filter run returns: per-sample attitude, bias, uncertainty, innovations, flags."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from esekf.aid import AidResults
from esekf.config import FilterConfig
from esekf.kernel import layout

__all__ = ["FLAGS", "Records", "Results"]

# name -> bit value, for users and sinks (CSV, Rerun)
FLAGS: dict[str, int] = {name: bit for bit, name in layout.FLAG_NAMES.items()}


@dataclass(frozen=True, eq=False)
class Results:
    """One row per IMU sample.

    q_wb: Hamilton, scalar first, body(sensor)-to-reference, whatever the filter's
    convention (a JPL run's q_bw holds the same four numbers; see quatlib.conventions).
    sigma: square roots of the diagonal of P, [dtheta (rad), db (rad/s)], in the filter's
    error frame: body axes for the local error, world axes for the global one.
    acc_innov / mag_innov: residuals in the measurement's tangent plane (rad); the
    heading update uses only mag_innov[:, 0]. NIS: normalised innovation squared, 2 dof
    for direction updates and 1 for heading. Rows whose update did not run hold 0; the
    flags say which ran (see FLAGS and :meth:`flag`). aids: one AidResults per aiding
    stream of the run, in the order given.
    """

    t_ns: np.ndarray
    q_wb: np.ndarray
    bias: np.ndarray
    sigma: np.ndarray
    flags: np.ndarray
    acc_innov: np.ndarray
    acc_nis: np.ndarray
    acc_sigma: np.ndarray
    mag_innov: np.ndarray
    mag_nis: np.ndarray
    mag_norm_dev: np.ndarray
    mag_dip_dev: np.ndarray
    config: FilterConfig
    final_P: np.ndarray
    cov: np.ndarray | None = None
    elapsed_s: float = 0.0
    meta: dict[str, str] = field(default_factory=dict)
    aids: tuple[AidResults, ...] = ()
    # the magnetometer's hard-iron offset (field unit, body axes) and its sigma per sample:
    # the offset states' (FilterConfig.mag_offset_sigma > 0) or the online fit's applied one
    # (mag_iron_tau > 0; zeros while it is not applied); zeros with neither
    mag_offset: np.ndarray | None = None
    mag_offset_sigma: np.ndarray | None = None
    # the gyro scale correction s (omega = (1 + s) (w_m - b) per axis) and its sigma at the
    # end of the run (FilterConfig.gyr_scale_sigma > 0); None without the scale's states
    gyr_scale: np.ndarray | None = None
    gyr_scale_sigma: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def t_s(self) -> np.ndarray:
        return (self.t_ns - self.t_ns[0]) * 1e-9

    def flag(self, name: str) -> np.ndarray:
        """Boolean mask of the samples carrying flag ``name`` (one of FLAGS)."""
        try:
            return (self.flags & FLAGS[name]) != 0
        except KeyError:
            raise ValueError(f"unknown flag {name!r}; known: {', '.join(FLAGS)}") from None

    def counts(self) -> dict[str, int]:
        """How many samples carry each flag."""
        return {name: int(np.count_nonzero(self.flags & bit)) for name, bit in FLAGS.items()}

    @property
    def samples_per_s(self) -> float:
        return len(self) / self.elapsed_s if self.elapsed_s > 0 else float("nan")


class Records:
    """The kernel's per-sample record rows (layout.RECORD) as the Results fields they become.

    The kernel writes whole rows into a scratch block; :meth:`store` takes a block's rows
    apart into one array per field (the variances made sigmas on the way; compiled:
    esekf.kernel.loop.store_records, from esekf.native where it can), so a run holds
    the fields it returns and never the (N, N_REC) rows as well. Without the offset's
    states (``offset`` False) the kernel writes zeros there: the offset and its sigma are
    then one read-only row of zeros broadcast to (N, 3), which holds no memory.
    """

    def __init__(self, n: int, *, offset: bool) -> None:
        self.n = n
        self.offset = offset
        self.acc_innov = np.empty((n, 2))
        self.acc_nis = np.empty(n)
        self.acc_sigma = np.empty(n)
        self.mag_innov = np.empty((n, 2))
        self.mag_nis = np.empty(n)
        self.mag_norm_dev = np.empty(n)
        self.mag_dip_dev = np.empty(n)
        if offset:
            self.mag_offset = np.empty((n, 3))
            self.mag_offset_sigma = np.empty((n, 3))
        else:
            self.mag_offset = self.mag_offset_sigma = np.broadcast_to(np.zeros(3), (n, 3))

    @classmethod
    def for_params(cls, n: int, p: np.ndarray) -> Records:
        """Records for a run with the kernel's parameter vector ``p`` (the offset's columns
        where the kernel fills them)."""
        iron = p[layout.P_MAG_IRON_TAU] > 0.0 and p[layout.P_USE_MAG] > 0.5  # the fit needs the field
        return cls(n, offset=bool(p[layout.P_MAG_OFFSET_SIGMA] > 0.0 or iron))

    def store(self, i0: int, rows: np.ndarray) -> None:
        """The kernel's rows of samples i0, i0 + 1, ... (shape (m, N_REC), C order)."""
        from esekf.native import entry

        store_records = entry("store_records")
        i1 = i0 + rows.shape[0]
        offset = (self.mag_offset[i0:i1], self.mag_offset_sigma[i0:i1]) if self.offset else _NO_OFFSET
        store_records(
            rows, self.acc_innov[i0:i1], self.acc_nis[i0:i1], self.acc_sigma[i0:i1], self.mag_innov[i0:i1],
            self.mag_nis[i0:i1], self.mag_norm_dev[i0:i1], self.mag_dip_dev[i0:i1], *offset,
        )  # fmt: skip


_NO_OFFSET = (np.empty((0, 3)), np.empty((0, 3)))  # store_records' arguments without the offset


def from_kernel(
    t_ns: np.ndarray,
    q_state: np.ndarray,
    bias: np.ndarray,
    var: np.ndarray,
    flags: np.ndarray,
    records: Records,
    config: FilterConfig,
    final_P: np.ndarray,
    *,
    cov: np.ndarray | None = None,
    elapsed_s: float = 0.0,
    meta: dict[str, str] | None = None,
    aids: tuple[AidResults, ...] = (),
    final_aux: np.ndarray | None = None,
) -> Results:
    """Results from the kernel's per-sample arrays: q in the configured convention (made
    Hamilton q_wb here), the variances (made sigmas) and the records (see :class:`Records`).

    The arrays are handed over, not copied: ``var`` becomes the sigmas in place, so that a
    long log holds one (N, 6) array of them, not two."""
    # A JPL q_bw and the Hamilton q_wb of the same attitude hold the same four numbers
    # (quatlib.conventions.jpl_bw_to_hamilton_wb, which would validate and copy them): the
    # kernel's unit quaternions are taken as they are, in either convention.
    q = q_state
    r = records
    return Results(
        t_ns=t_ns,
        q_wb=q,
        bias=bias,
        sigma=np.sqrt(var, out=var),
        flags=flags,
        acc_innov=r.acc_innov,
        acc_nis=r.acc_nis,
        acc_sigma=r.acc_sigma,
        mag_innov=r.mag_innov,
        mag_nis=r.mag_nis,
        mag_norm_dev=r.mag_norm_dev,
        mag_dip_dev=r.mag_dip_dev,
        config=config,
        final_P=final_P,
        cov=cov,
        elapsed_s=elapsed_s,
        meta=meta or {},
        aids=aids,
        mag_offset=r.mag_offset,
        mag_offset_sigma=r.mag_offset_sigma,
        **_scale_of(final_aux),
    )


def _scale_of(aux: np.ndarray | None) -> dict[str, np.ndarray]:
    """The gyro scale's estimate and sigma from the final auxiliary state, where it has them."""
    if aux is None or aux[layout.A_GS_INIT] < 0.5:
        return {}
    pkk = aux[layout.A_P_KK : layout.A_P_KK + 9].reshape(3, 3)
    return {"gyr_scale": aux[layout.A_GS : layout.A_GS + 3].copy(), "gyr_scale_sigma": np.sqrt(np.diag(pkk))}
