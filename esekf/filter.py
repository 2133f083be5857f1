"""The step API: the compiled filter one sample at a time, for embedding.

:meth:`Eskf.step` runs the whole-log loop over one sample, so stepping through a log gives
the same numbers as :func:`esekf.run.run_filter`, bit for bit (a test checks this); the
separate parts (predict, update_acc, ...) are the same functions, compiled on their own,
and agree to rounding. Each call crosses from
Python into compiled code (about a microsecond); use the whole-log run for logs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

import quatlib
from esekf.aid import AidArrays
from esekf.config import FilterConfig
from esekf.kernel import layout
from esekf.results import FLAGS

__all__ = ["Eskf"]


def _vec3(v, name: str) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected 3 values, got shape {np.shape(v)}")
    return float(a[0]), float(a[1]), float(a[2])


class Eskf:
    """Attitude ESKF, one sample at a time.

    Typical use per IMU sample::

        f = Eskf(FilterConfig())
        flags = f.step(dt, gyr_b, acc_b, mag_b)   # or the individual steps below
        q_wb, bias, P = f.q_wb, f.bias, f.covariance

    The first call to :meth:`step` (or :meth:`initialize`) initialises the attitude from
    that sample. Units: rad/s, m/s^2, any magnetometer unit, seconds.
    """

    def __init__(self, config: FilterConfig | None = None, aids: Sequence[AidArrays] = ()) -> None:
        from esekf.kernel.loop import new_state
        from esekf.run import AidInputs

        self.config = config or FilterConfig()
        # the streams' parameters (their measurements, if any, are not used here)
        self._aids = AidInputs(tuple(replace(a, idx=a.idx[:0], q_wb_wxyz=a.q_wb_wxyz[:0]) for a in aids), 1)
        self._aid_st = self._aids.fresh_state()
        self._aid_n = 0
        self._aid_buf = {"idx": np.zeros(len(aids), np.int64), "sid": np.arange(len(aids), dtype=np.int64),
                         "q": np.zeros((len(aids), 4)), "out": np.zeros((len(aids), layout.N_AID_OUT))}
        self._p = self.config.to_params()
        self._x, self._P, self._aux, self._rec = new_state(self._p)
        # q_wb after step() is the loop's own output row (bit for bit the whole-log run's);
        # after the separate parts it is computed from the state
        self._q_fresh = False
        # one-sample buffers for step(): the whole-log loop, run over one row
        self._buf = {
            "dt": np.zeros(1),
            "gyr": np.zeros((1, 3)),
            "acc": np.zeros((1, 3)),
            "mag": np.zeros((1, 3)),
            "mag_new": np.zeros(1, dtype=np.bool_),
            "q": np.zeros((1, 4)),
            "b": np.zeros((1, 3)),
            "var": np.zeros((1, layout.N_ERR)),
            "rec": np.zeros((1, layout.N_REC)),
            "flags": np.zeros(1, dtype=np.uint32),
            "cov": np.zeros((0, layout.N_ERR, layout.N_ERR)),
        }

    # -- the steps -------------------------------------------------------------------------
    def initialize(self, gyr, acc, mag=None) -> int:
        """Attitude from one accelerometer (and magnetometer) sample; returns flags."""
        self._q_fresh = False
        from esekf.kernel.step import initialize

        has_mag = mag is not None
        m = _vec3(mag, "mag") if has_mag else (0.0, 0.0, 0.0)
        return int(
            initialize(self._x, self._P, self._aux, self._p, _vec3(gyr, "gyr"), _vec3(acc, "acc"), m, has_mag)
        )

    def predict(self, gyr, dt: float) -> int:
        """Propagate over dt seconds with this gyro sample (the interval it ends)."""
        self._q_fresh = False
        from esekf.kernel.step import predict

        return int(predict(self._x, self._P, self._aux, self._p, _vec3(gyr, "gyr"), float(dt)))

    def update_rest(self, gyr, acc, dt: float) -> int:
        """Rest detection; at rest, the zero-rate update of the gyro bias."""
        self._q_fresh = False
        from esekf.kernel.step import update_rest

        return int(
            update_rest(
                self._x,
                self._P,
                self._aux,
                self._rec,
                self._p,
                _vec3(gyr, "gyr"),
                _vec3(acc, "acc"),
                float(dt),
            )
        )

    def update_acc(self, acc, dt: float) -> int:
        """Gravity-direction update (dt: time since the previous accelerometer sample)."""
        self._q_fresh = False
        from esekf.kernel.step import update_acc

        return int(update_acc(self._x, self._P, self._aux, self._rec, self._p, _vec3(acc, "acc"), float(dt)))

    def update_mag(self, mag) -> int:
        """Magnetometer update (heading or field direction, per the configuration)."""
        self._q_fresh = False
        from esekf.kernel.step import update_mag

        return int(update_mag(self._x, self._P, self._aux, self._rec, self._p, _vec3(mag, "mag")))

    def step(self, dt: float, gyr, acc, mag=None, aid=None) -> int:
        """One IMU sample: predict, rest, accelerometer and (if given) magnetometer updates,
        then the aiding measurements of this sample; initialises on the first call. It runs
        the whole-log loop over this one sample, so stepping through a log gives bit for bit
        what :func:`esekf.run.run_filter` gives.

        aid: ``{stream: q_wb_wxyz}``, stream an index into the constructor's ``aids``; the
        measurements of a sample are applied in stream order (as the whole-log run applies
        those of one sample). What became of them: :attr:`aid_results`."""
        from esekf.native import entry

        run_log = entry("run_log")

        b = self._buf
        b["dt"][0] = float(dt)
        b["gyr"][0] = _vec3(gyr, "gyr")
        b["acc"][0] = _vec3(acc, "acc")
        if mag is not None:
            b["mag"][0] = _vec3(mag, "mag")
        b["mag_new"][0] = mag is not None
        self._q_fresh = True
        run_log(
            b["dt"],
            b["gyr"],
            b["acc"],
            b["mag"],
            b["mag_new"],
            self._p,
            self._x,
            self._P,
            self._aux,
            self._rec,
            b["q"],
            b["b"],
            b["var"],
            b["rec"],
            b["flags"],
            b["cov"],
            *self._aid_args(aid),
        )
        return int(b["flags"][0])

    def _aid_args(self, aid) -> tuple[np.ndarray, ...]:
        b = self._aid_buf
        k = 0
        for s in sorted(aid or {}):
            if not 0 <= s < len(b["sid"]):
                raise ValueError(f"aid: stream {s} not among the {len(b['sid'])} given to Eskf")
            b["sid"][k] = s
            b["q"][k] = np.asarray(aid[s], dtype=np.float64).reshape(4)
            k += 1
        b["out"][:] = 0.0
        self._aid_n = k
        return b["idx"][:k], b["sid"][:k], b["q"][:k], self._aids.par, self._aid_st, b["out"][:k]

    def update_aid(self, stream: int, q_wb_wxyz) -> int:
        """One aiding measurement of stream ``stream`` (see :meth:`step`); returns flags."""
        self._q_fresh = False
        from esekf.kernel.step import update_aid

        self._aid_args({stream: q_wb_wxyz})
        b = self._aid_buf
        return int(update_aid(self._x, self._P, self._aux, self._p, self._aids.par[stream],
                              self._aid_st[stream], tuple(b["q"][0]), b["out"][0]))

    @property
    def aid_results(self) -> list[dict[str, object]]:
        """What the last step (or update_aid) made of each of its aiding measurements: stream,
        innovation (rad, error frame), NIS, outcome (used / gated / forced / bad)."""
        from esekf.kernel.update import BAD, FORCED, GATED, USED

        names = {BAD: "bad", GATED: "gated", USED: "used", FORCED: "forced"}
        b = self._aid_buf
        return [
            {
                "stream": int(b["sid"][k]),
                "innov": b["out"][k, layout.AO_INNOV : layout.AO_INNOV + 3].copy(),
                "nis": float(b["out"][k, layout.AO_NIS]),
                "outcome": names.get(int(b["out"][k, layout.AO_CODE]), "not applied"),
            }
            for k in range(self._aid_n)
        ]

    @property
    def aid_yaw_offsets(self) -> np.ndarray:
        """Per stream: the estimated heading of the filter's world in the aid's (rad)."""
        return self._aid_st[:, layout.AS_YAW].copy()

    # -- the state -------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return bool(self._aux[layout.A_INIT] > 0.5)

    @property
    def q(self) -> np.ndarray:
        """The state quaternion in the configured convention (Hamilton q_wb or JPL q_bw), not
        carried over ``imu_delay`` (see :attr:`q_wb`)."""
        return self._x[layout.X_Q : layout.X_Q + 4].copy()

    @property
    def q_wb(self) -> np.ndarray:
        """The reported attitude: Hamilton, wxyz, body-to-world, whatever the convention;
        the state turned forward over ``imu_delay`` (the state itself when it is 0)."""
        if self._q_fresh:
            q = self._buf["q"][0].copy()
        else:
            from esekf.kernel.step import reported_q

            q = np.array(reported_q(self._x, self._aux, self._p))
        return quatlib.jpl_bw_to_hamilton_wb(q) if self.config.convention == "jpl" else q

    @property
    def bias(self) -> np.ndarray:
        """Gyro bias estimate (rad/s, body frame)."""
        return self._x[layout.X_B : layout.X_B + 3].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Error-state covariance (N_ERR x N_ERR): [dtheta (rad), db (rad/s)], in the error frame."""
        return self._P.copy()

    @property
    def state(self) -> dict[str, np.ndarray]:
        return {"q_wb": self.q_wb, "bias": self.bias, "P": self.covariance}

    @property
    def innovations(self) -> dict[str, float | np.ndarray]:
        """What the last step measured: residuals (rad) and NIS of its updates (0 if none ran)."""
        r = self._rec
        return {
            "acc_innov": r[layout.R_ACC_INNOV : layout.R_ACC_INNOV + 2].copy(),
            "acc_nis": float(r[layout.R_ACC_NIS]),
            "mag_innov": r[layout.R_MAG_INNOV : layout.R_MAG_INNOV + 2].copy(),
            "mag_nis": float(r[layout.R_MAG_NIS]),
        }

    @staticmethod
    def flag_names(flags: int) -> list[str]:
        """The names of the flags set in a step's return value."""
        return [name for name, bit in FLAGS.items() if flags & bit]
