"""Where everything lives in the compiled kernel's arrays, from one declaration.

Each array is declared below as an ordered list of ``(name, size)`` blocks; at import the
offsets become module-level ints (``X_Q``, ``A_GLP``, ``R_ACC_NIS``, ``E_BIAS`` ...), which
numba freezes into the compiled code as constants. The parameter vector is
FilterConfig's fields in order (:data:`esekf.config.PARAM_NAMES`): ``P_<FIELD>``, or the
short name in :data:`PARAM_ALIASES` where the field's number means something narrower.

Adding a field, a record slot, an aux slot or a flag is an edit to a declaration: the numba
cache is stamped with :func:`signature` as well as the kernel's sources (esekf.kernel.cache),
so a change of FilterConfig's fields, which this module reads from config.py, recompiles too.
A new error block is not yet that: cov.py's load/store, the initialisation and the smoother
still assume the 6-state error (the magnetometer offset and the gyro scale factor live in
aux for that reason).
"""

from __future__ import annotations

from esekf.config import PARAM_NAMES

# -- error state: named blocks of the error vector dx (and of P's rows and columns) -----------
# Attitude error (body or world frame, per the configuration), then the gyro bias error.
# The covariance code (cov.py) and the smoother assume these two blocks (see the module
# docstring).
ERROR_BLOCKS: tuple[tuple[str, int], ...] = (
    ("theta", 3),
    ("bias", 3),
)

# -- nominal state x ---------------------------------------------------------------------------
STATE: tuple[tuple[str, int], ...] = (
    ("q", 4),  # attitude, scalar first, in the configured convention
    ("b", 3),  # gyro bias (rad/s, body frame)
)

# -- auxiliary state (detectors, references, timers) -------------------------------------------
AUX: tuple[tuple[str, int], ...] = (
    ("init", 1),  # 1 once initialised
    ("glp", 3),  # gyro low-pass
    ("alp", 3),  # accelerometer low-pass
    ("rest_t", 1),  # time the rest conditions have held
    ("mref_norm", 1),  # reference field norm (uT)
    ("mref_dip", 1),  # reference dip (rad, positive down)
    ("mref_n", 1),  # samples that built the reference so far
    ("acc_rej_t", 1),  # time of continuous accelerometer gating
    ("mag_rej_t", 1),  # time of continuous magnetometer gating
    ("mcand_norm", 1),  # candidate new reference norm
    ("mcand_dip", 1),  # candidate new reference dip
    ("mcand_t", 1),  # time the candidate has been stable
    ("gyr_last", 3),  # last good gyro sample, held over bad ones
    ("rest_init", 1),  # 1 once the rest low-pass is seeded
    ("mag_dt", 1),  # time since the last magnetometer sample
    ("alpi", 3),  # accelerometer low-pass, body frame, turned with the body by each predict
    ("acc_t", 1),  # time since the last accelerometer update
    ("zru_sum", 3),  # gyro sum over the current rest block
    ("zru_n", 1),  # samples in it
    ("zru_t", 1),  # its duration
    ("mag_t", 1),  # time since the last magnetometer update
    ("alpi2", 3),  # second stage of the accelerometer low-pass (body frame, turned likewise)
    ("clock", 1),  # time since the first sample (s): the aiding streams' gate timers use it
    # The magnetometer's hard-iron offset (mag_offset_sigma > 0): its estimate (the field's
    # unit) and the covariance blocks that couple it to the error state [dtheta, db], kept
    # here so that P, the nominal state and every array shaped by them stay those of the
    # filter without it (the smoother's backward pass treats the offset as a known input).
    ("mo", 3),  # offset estimate o
    ("mo_init", 1),  # 1 once its prior is set (at the first magnetometer update)
    ("p_to", 9),  # cov(dtheta, do), row-major
    ("p_bo", 9),  # cov(db, do)
    ("p_oo", 9),  # cov(do, do)
    # the accelerometer noise learned from its residuals (esekf.kernel.adapt)
    ("acc_est", 1),  # estimated direction variance per component (rad^2), per sample
    ("acc_est_n", 1),  # accelerometer updates that built it
    # when the hard-iron offset becomes observable (esekf.kernel.models_mag)
    ("mo_dir", 3),  # running mean of the Earth field's direction in the body frame
    ("mo_dir_n", 1),  # magnetometer samples that built it
    ("mo_learn", 1),  # 1 once the motion has turned the field enough for the offset to be learned
    # the gyro's white noise measured at rest (gyr_noise_at_rest, esekf.kernel.adapt)
    ("zru_ref", 3),  # first gyro sample of the current rest block (the sums are about it)
    ("zru_sq", 3),  # sum of squares about it over the block
    ("gn_ss", 1),  # sum over finished blocks of squared deviations from their mean, times dt
    ("gn_dof", 1),  # their degrees of freedom (3 (n - 1) per block)
    # the online hard-iron sphere fit (esekf.kernel.hardiron), u = raw field / hi_scale
    ("hi_scale", 1),  # norm of the first field sample (field units): the fit's unit
    ("hi_mu", 3),  # weighted mean of u
    ("hi_my", 1),  # weighted mean of |u|^2
    ("hi_c", 6),  # weighted covariance of u, upper triangle (xx, xy, xz, yy, yz, zz)
    ("hi_cy", 3),  # weighted covariance of u with |u|^2
    ("hi_yy", 1),  # weighted variance of |u|^2
    ("hi_n", 1),  # samples fed
    ("hi_t", 1),  # seconds of data fed
    ("hi_nm", 1),  # mean of the raw |u|
    ("hi_b", 3),  # the offset applied (field units; 0 while it is not)
    ("hi_ok", 1),  # 1 while the offset is trusted and applied
    ("hi_z", 1),  # the fit's squared normalised residual, averaged over about a second
    ("hi_rej_t", 1),  # time of the current episode of samples off the trusted fit
    ("hi_b_var", 3),  # the applied offset's variances (field units squared; 0 while not applied)
    # The gyro's scale-factor correction s (gyr_scale_sigma > 0; omega = (1 + s) (w_m - b) per
    # axis, esekf.kernel.predict): its estimate and the covariance blocks that couple it to
    # [dtheta, db, do], kept here for the reason the offset's are (see above)
    ("gs", 3),  # scale correction estimate s (dimensionless)
    ("gs_init", 1),  # 1 once its prior is set (at the initialisation)
    ("p_tk", 9),  # cov(dtheta, ds), row-major
    ("p_bk", 9),  # cov(db, ds)
    ("p_kk", 9),  # cov(ds, ds)
    ("p_ok", 9),  # cov(do, ds)
    # 1 during an accelerometer update the scale must not learn from (esekf.kernel.models_acc):
    # a Schmidt update of the scale (esekf.kernel.update); 0 for every other measurement
    ("gs_hold", 1),
    # the hard-iron fit's last solution (esekf.kernel.hardiron.iron_refresh): the moments
    # change over mag_iron_tau, so it is solved at a lower rate than the field is sampled
    ("hi_sol_ok", 1),  # 1: the solution below is valid; 0: the fit could not be solved
    ("hi_sol_b", 3),  # offset b (units of hi_scale)
    ("hi_sol_c", 1),  # c = r^2 - |b|^2
    ("hi_sol_cov", 9),  # the offset's covariance, row-major
    ("hi_sol_s2", 1),  # the fit's residual variance
    ("hi_sol_d2", 1),  # the offset's squared Mahalanobis distance from zero
    ("hi_sol_age", 1),  # seconds of field since it was solved; negative: never solved
    # the sample period the recorder keeps (s), a running mean of the steps
    # (esekf.kernel.predict._missed_time); 0 before the first step
    ("dt_nom", 1),
    ("dt_missed", 1),  # the time no sample covered in the last step (s; dropped samples, a gap)
    # the attitude variance that time added (rad^2 per axis; esekf.kernel.predict)
    ("dt_missed_var", 1),
    # seconds of field since the fit's averaged residual (hi_z) was last beyond ROBUST_K^2
    ("hi_quiet_t", 1),
    # the relative variance across up of the offset when it was last trusted
    # (esekf.kernel.hardiron.iron_correct); 0 until an offset has been applied
    ("hi_last_v", 1),
    ("gsl1", 3),  # slow low-pass of the accelerometer that teaches the scale, first stage (body)
    ("gsl2", 3),  # its second stage
    ("gsl_d1", 9),  # sensitivity of the first stage to the scale correction, d m / d s (row-major)
    ("gsl_d2", 9),  # ... of the second
    ("gsl_t", 1),  # time since the slow low-pass (re)started (s); 0: not started
    ("gsl_due", 1),  # time since its last scale update (s)
    # the gyro smoothed over RATE_SMOOTH_S and the running mean square of its angular
    # acceleration ((rad/s^2)^2, over ANG_ACC_S), esekf.kernel.predict._track_ang_acc
    ("gyr_smooth", 3),
    ("ang_acc_ms", 1),
    # with mag_rate: the raw field samples since the last magnetometer update, summed (body
    # frame, field units), their count and the sum of their times since that update (s)
    ("mag_sum", 3),
    ("mag_sum_n", 1),
    ("mag_sum_t", 1),
)

# -- per-sample record written by each step (innovations and test statistics) ------------------
RECORD: tuple[tuple[str, int], ...] = (
    ("acc_innov", 2),  # accelerometer direction residual in the tangent plane (rad)
    ("acc_nis", 1),
    ("mag_innov", 2),  # heading: [heading residual, 0]; vector: 2-D tangent residual (rad)
    ("mag_nis", 1),
    ("mag_norm_dev", 1),  # |m| / reference - 1
    ("mag_dip_dev", 1),  # dip - reference dip (rad)
    ("acc_var", 1),  # effective accelerometer direction variance used (rad^2)
    # hard-iron offset after the step: the offset states' estimate, or the online fit's applied
    # offset (0 with neither, or while the fit's is not applied)
    ("mag_offset", 3),
    ("mag_offset_var", 3),  # its variances (the diagonal of cov(do, do), or of the fit's)
)

# -- per aiding stream: its parameters (from AidArrays) and its state --------------------------
AID_PARAMS: tuple[tuple[str, int], ...] = (
    ("heading_only", 1),  # 1: only the heading about up is used
    ("noise", 1),  # 1-sigma per axis (rad)
    ("gate", 1),  # NIS gate; 0: none
    ("gate_timeout", 1),  # s of continuous gating before a measurement is forced; 0: never
    ("align", 1),  # 1: estimate the yaw of the filter's world in the aid's at its first sample
)
AID_STATE: tuple[tuple[str, int], ...] = (
    ("aligned", 1),  # 1 once the world yaw has been fixed (or is not estimated)
    ("yaw", 1),  # heading of the filter's world in the aid's world (rad)
    ("rej_t", 1),  # time of continuous gating
    ("last_t", 1),  # time of the stream's last measurement (s, into the run)
)
AID_OUT: tuple[tuple[str, int], ...] = (  # per measurement: what the update made of it
    ("innov", 3),  # residual rotation vector (rad), error frame; heading: the vertical one only
    ("nis", 1),
    ("code", 1),  # esekf.kernel.update's outcome (BAD, GATED, USED, FORCED); -1: not applied
)

# -- flags (bit values, in this order) ---------------------------------------------------------
FLAGS: tuple[str, ...] = (
    "acc_used",
    "acc_gated",
    "acc_inflated",
    "acc_bad",
    "acc_forced",
    "mag_used",
    "mag_gated",
    "mag_disturbed",
    "mag_bad",
    "mag_forced",
    "mag_newref",
    "rest",
    "zru_used",
    "gyr_bad",
    "gyr_sat",
    "dt_bad",
    "init",
    "cov_clamped",
    "mag_none",  # no new magnetometer sample at this step (or 6D)
    "aid_used",  # an aiding measurement was applied at this step
    "aid_gated",
    "aid_forced",
    "mag_iron",  # the field was corrected by the online hard-iron estimate
)

# Fields whose kernel constant is not simply P_<FIELD>: the name says what the number means.
PARAM_ALIASES: dict[str, str] = {
    "convention": "JPL",  # 1 for JPL
    "error": "GLOBAL",  # 1 for the global error
    "mag_mode": "MAG_VECTOR",  # 1 for the field direction
    "acc_saturation": "ACC_SAT",
    "gyr_saturation": "GYR_SAT",
    "init_tilt_sigma": "INIT_TILT",
    "init_heading_sigma": "INIT_HEADING",
    "init_bias_sigma": "INIT_BIAS",
}


def offsets(blocks: tuple[tuple[str, int], ...]) -> tuple[dict[str, int], int]:
    """Offset of each block when they are laid end to end, and the total size."""
    out: dict[str, int] = {}
    at = 0
    for name, size in blocks:
        if name in out or size < 1:
            raise ValueError(f"layout: block {name!r} repeated or empty")
        out[name] = at
        at += size
    return out, at


def param_constant(field: str) -> str:
    """The kernel's name for a FilterConfig field's slot in the parameter vector."""
    return "P_" + PARAM_ALIASES.get(field, field.upper())


def _build() -> dict[str, int]:
    names: dict[str, int] = {}
    for prefix, blocks, total in (
        ("E_", ERROR_BLOCKS, "N_ERR"),
        ("X_", STATE, "N_X"),
        ("A_", AUX, "N_AUX"),
        ("R_", RECORD, "N_REC"),
        ("AP_", AID_PARAMS, "N_AID_PARAMS"),
        ("AS_", AID_STATE, "N_AID_STATE"),
        ("AO_", AID_OUT, "N_AID_OUT"),
    ):
        at, n = offsets(blocks)
        names.update({prefix + k.upper(): v for k, v in at.items()})
        names[total] = n
    for i, field in enumerate(PARAM_NAMES):
        names[param_constant(field)] = i
    names["N_PARAMS"] = len(PARAM_NAMES)
    for i, flag in enumerate(FLAGS):
        names["F_" + flag.upper()] = 1 << i
    if len(FLAGS) > 32:
        raise ValueError("layout: more than 32 flags do not fit the uint32 flag words")
    return names


CONSTANTS: dict[str, int] = _build()
globals().update(CONSTANTS)

# bit value -> name, for users and sinks (CSV, Rerun)
FLAG_NAMES: dict[int, str] = {1 << i: name for i, name in enumerate(FLAGS)}


def signature() -> str:
    """Every constant of the layout, as text: part of the numba cache's stamp."""
    return ";".join(f"{k}={v}" for k, v in sorted(CONSTANTS.items()))


def __getattr__(name: str) -> int:  # pragma: no cover - only for a clear message
    raise AttributeError(f"esekf.kernel.layout has no constant {name!r} (see its declarations)")
