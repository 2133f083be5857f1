"""One IMU sample through the filter: predict, then every measurement model, in one place.

State: ``x`` (q in the configured convention, gyro bias; layout X_*), ``P`` (N_ERR, N_ERR)
error covariance, ``aux`` (detectors, references, timers; A_*), ``rec`` (this step's
innovations and NIS; R_*). ``p`` is the parameter vector (P_*). Each function returns flag
bits (F_*).

The error state is dx = [dtheta, db]; dtheta is body-frame ("local", q_true = q (+) Exp(dtheta)
on the right in Hamilton) or world-frame ("global", on the left) per p[P_GLOBAL].
Sola (2017): nominal kinematics sec. 5.4.1 eq. (260); error kinematics sec. 5.4.2-5.4.3;
observation and update sec. 6.1; injection sec. 6.2; reset sec. 6.3; global error sec. 7.
The models live in their own modules (predict, models_rest, models_acc, models_mag,
models_aid) and share one update routine (update.measure).
"""

from __future__ import annotations

from esekf.kernel import cov
from esekf.kernel import layout as L
from esekf.kernel.initial import initialize
from esekf.kernel.jit import kernel
from esekf.kernel.models_acc import acc_blocks
from esekf.kernel.models_aid import aid_update
from esekf.kernel.models_mag import mag_blocks, record_offset
from esekf.kernel.models_rest import rest_blocks
from esekf.kernel.predict import predict_blocks
from esekf.kernel.rot import compose_body, qexp, qnormalize
from esekf.kernel.state import clear_record, gyr_scale, normalize_state, state_q
from esekf.kernel.update import BAD, FORCED, GATED

# aid_out[j, AO_CODE] of a measurement the run never reached: at or before the initialisation
AID_NOT_APPLIED = -1.0  # before initialisation, at the initialising sample

__all__ = [
    "initialize", "predict", "reported_q", "step", "step_recording", "update_acc", "update_aid",
    "update_mag", "update_rest",
]  # fmt: skip


# -- the array forms: each loads P, runs one part, stores P (the step API uses these) --------
# (as a run that may carry the extra states: the general code)


@kernel
def predict(x, P, aux, p, gyr, dt):
    """Propagate over dt with this gyro sample (see predict.predict_blocks); returns flags."""
    f, Pb, _, _, _ = predict_blocks(x, cov.load(P, aux, True), aux, p, gyr, dt)
    cov.store(P, aux, Pb)
    normalize_state(x)
    return f


@kernel
def update_rest(x, P, aux, rec, p, gyr, acc, dt):
    """Rest detection and zero-rate update (see models_rest.rest_blocks); returns flags."""
    f, Pb = rest_blocks(x, cov.load(P, aux, True), aux, rec, p, gyr, acc, dt)
    cov.store(P, aux, Pb)
    normalize_state(x)
    return f


@kernel
def update_acc(x, P, aux, rec, p, acc, dt):
    """Accelerometer update (see models_acc.acc_blocks); returns flags."""
    f, Pb = acc_blocks(x, cov.load(P, aux, True), aux, rec, p, acc, dt)
    cov.store(P, aux, Pb)
    normalize_state(x)
    return f


@kernel
def update_mag(x, P, aux, rec, p, mag):
    """Magnetometer update (see models_mag.mag_blocks); returns flags."""
    f, Pb = mag_blocks(x, cov.load(P, aux, True), aux, rec, p, mag)
    cov.store(P, aux, Pb)
    normalize_state(x)
    record_offset(aux, rec, p)
    return f


@kernel
def _aid_flags(outcome):
    if outcome == BAD:
        return 0
    if outcome == GATED:
        return L.F_AID_GATED
    if outcome == FORCED:
        return L.F_AID_USED | L.F_AID_FORCED
    return L.F_AID_USED


@kernel
def update_aid(x, P, aux, p, par, st, qm, out):
    """One aiding measurement (see models_aid.aid_update); returns flags."""
    outcome, Pb = aid_update(x, cov.load(P, aux, True), p, par, st, qm, out, aux)
    cov.store(P, aux, Pb)
    normalize_state(x)
    out[L.AO_CODE] = outcome
    return _aid_flags(outcome)


@kernel
def _imu_updates(x, Pb, aux, rec, p, gyr, acc, mag, has_mag, dt, flags):
    """After predict: rest / zero-rate, accelerometer and magnetometer updates."""
    if flags & (L.F_GYR_BAD | L.F_DT_BAD) == 0:
        f, Pb = rest_blocks(x, Pb, aux, rec, p, gyr, acc, dt)
        flags |= f
    f, Pb = acc_blocks(x, Pb, aux, rec, p, acc, dt)
    flags |= f
    if has_mag:
        f, Pb = mag_blocks(x, Pb, aux, rec, p, mag)
        flags |= f
    else:
        flags |= L.F_MAG_NONE
    return flags, Pb


@kernel
def _aid_updates(x, Pb, aux, p, aid_sid, aid_q, aid_par, aid_st, aid_out, j0, j1, flags):
    """The aiding measurements j0 <= j < j1 of this sample, after the IMU's updates."""
    for j in range(j0, j1):
        s = aid_sid[j]
        qm = (aid_q[j, 0], aid_q[j, 1], aid_q[j, 2], aid_q[j, 3])
        outcome, Pb = aid_update(x, Pb, p, aid_par[s], aid_st[s], qm, aid_out[j], aux)
        aid_out[j, L.AO_CODE] = outcome
        flags |= _aid_flags(outcome)
    return flags, Pb


@kernel
def reported_q(x, aux, p):
    """The attitude the filter reports: the state quaternion turned forward over imu_delay
    by the last good gyro sample less the bias: the predict's nominal kinematics (Sola 2017,
    eq. (260)) over d, q (x) Exp((w - b) d) for Hamilton. The samples lag the motion by d,
    so the state after sample k is the attitude at t_k - d; the rate of the last sample
    carries it to t_k with only past samples used."""
    q = state_q(x)
    d = p[L.P_IMU_DELAY]
    if d == 0.0 or aux[L.A_INIT] < 0.5:
        return q
    k = gyr_scale(aux)  # ones without the gyro scale's states
    dq = qexp(
        k[0] * (aux[L.A_GYR_LAST] - x[L.X_B]) * d,
        k[1] * (aux[L.A_GYR_LAST + 1] - x[L.X_B + 1]) * d,
        k[2] * (aux[L.A_GYR_LAST + 2] - x[L.X_B + 2]) * d,
    )
    return qnormalize(compose_body(q, dq, p[L.P_JPL] > 0.5))


@kernel
def step(x, P, aux, rec, p, gyr, acc, mag, has_mag, dt, aid_sid, aid_q, aid_par, aid_st, aid_out, j0, j1,
         ext):  # fmt: skip
    """One IMU sample: predict with this sample's gyro over dt (the interval it ends), then
    rest detection / zero-rate update, accelerometer and magnetometer updates, then the
    aiding measurements j0 <= j < j1 of this sample (stream aid_sid[j], measured aid_q[j],
    results into aid_out[j]; the stream's parameters and state are aid_par / aid_st rows).

    The first call initialises from the sample instead (its aiding measurements are not
    applied). gyr, acc, mag are 3-tuples; has_mag: a fresh magnetometer sample arrived with
    this IMU sample. P is loaded once and stored once; in between it lives in registers.
    ext: the run may carry the states beyond [dtheta, db] (esekf.kernel.extend.may_extend), a
    constant of the caller's loop, so that without them the compiled step is the plain
    filter's.
    """
    clear_record(rec)
    if aux[L.A_INIT] < 0.5:
        for j in range(j0, j1):
            aid_out[j, L.AO_CODE] = AID_NOT_APPLIED
        return initialize(x, P, aux, p, gyr, acc, mag, has_mag) | (0 if has_mag else L.F_MAG_NONE)
    flags, Pb, _, _, _ = predict_blocks(x, cov.load(P, aux, ext), aux, p, gyr, dt)
    flags, Pb = _imu_updates(x, Pb, aux, rec, p, gyr, acc, mag, has_mag, dt, flags)
    flags, Pb = _aid_updates(x, Pb, aux, p, aid_sid, aid_q, aid_par, aid_st, aid_out, j0, j1, flags)
    cov.store(P, aux, Pb)
    normalize_state(x)
    record_offset(aux, rec, p)
    return flags


@kernel
def step_recording(x, P, aux, rec, p, gyr, acc, mag, has_mag, dt, x_prior, P_prior, F,
                   aid_sid, aid_q, aid_par, aid_st, aid_out, j0, j1, ext):  # fmt: skip
    """:func:`step`, also writing the prior (after predict, before the updates) into
    x_prior and P_prior and the step's transition into F (N_ERR, N_ERR): what the smoother
    needs."""
    clear_record(rec)
    if aux[L.A_INIT] < 0.5:
        for j in range(j0, j1):
            aid_out[j, L.AO_CODE] = AID_NOT_APPLIED
        f = initialize(x, P, aux, p, gyr, acc, mag, has_mag) | (0 if has_mag else L.F_MAG_NONE)
        for i in range(L.N_X):
            x_prior[i] = x[i]
        for i in range(L.N_ERR):
            for j in range(L.N_ERR):
                P_prior[i, j] = P[i, j]
                F[i, j] = 1.0 if i == j else 0.0
        return f
    flags, Pb, A, B, P6 = predict_blocks(x, cov.load(P, aux, ext), aux, p, gyr, dt)
    cov.store(P_prior, aux, P6)  # the aux blocks it writes are overwritten by the final store
    for i in range(L.N_X):
        x_prior[i] = x[i]
    for i in range(L.N_ERR):
        for j in range(L.N_ERR):
            F[i, j] = 1.0 if i == j else 0.0
    for i in range(3):
        for j in range(3):
            F[L.E_THETA + i, L.E_THETA + j] = A[3 * i + j]
            F[L.E_THETA + i, L.E_BIAS + j] = B[3 * i + j]
    flags, Pb = _imu_updates(x, Pb, aux, rec, p, gyr, acc, mag, has_mag, dt, flags)
    flags, Pb = _aid_updates(x, Pb, aux, p, aid_sid, aid_q, aid_par, aid_st, aid_out, j0, j1, flags)
    cov.store(P, aux, Pb)
    normalize_state(x)
    record_offset(aux, rec, p)
    return flags
