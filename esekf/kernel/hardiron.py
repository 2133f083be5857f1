"""An attitude-free online estimate of the magnetometer's hard-iron offset (mag_iron_tau > 0).

A body-fixed offset b puts the raw field on a sphere about b, whatever the attitude:
|m - b|^2 = r^2. That is linear in (b, c = r^2 - |b|^2): |m|^2 = 2 m . b + c, so a least-squares
fit over the samples seen so far needs only their exponentially weighted moments (forgetting
time mag_iron_tau). With c eliminated it is 4 Cov(u) b = 2 Cov(u, |u|^2), u the field in
units of the first sample's norm (any magnetometer unit works the same). The fit never looks
at the filter's attitude, so a wrong heading cannot corrupt it.

- Coverage: Cov(u) is the spread of the field's directions. With sigma^2 the variance of the
  fit's residual |u|^2 - 2 u . b - c, the offset's covariance is
  sigma^2 / (4 N) (Cov(u) + ridge)^-1, N the independent samples: the seconds of data (up to
  the forgetting time) over CORR_TIME, so that the rate does not decide it. A small ridge
  keeps directions the motion never spanned at zero offset (a level vehicle turning only about
  up leaves the vertical offset unknown: it is left out, and it hardly turns the heading).
- Trust: the offset is applied once the part of its uncertainty that turns the heading (the
  components across the body's up axis, from the accelerometer-held tilt, against the
  horizontal field) is below mag_iron_tol, and only where the offset is certainly there
  (SIGNIFICANT, with the evidence counted once per SIGNIFICANCE_TIME): correcting a
  calibrated field by a noisy estimate of zero, or by what a disturbance did to the fit,
  only adds error. An offset that turns the raw field's heading by many times its own
  uncertainty is applied before that (provisionally, up to PROVISIONAL_TOL times
  mag_iron_tol), once the field has stayed on the fit's sphere for QUIET_TIME. Until
  first trusted, the raw field goes to the filter's usual norm and dip detector; once an
  offset has been applied, a lapse of the trust keeps the last applied offset (the raw
  field is as biased as before), with the larger uncertainty as extra noise.
- Robustness: a sample whose residual is beyond ROBUST_K times its predicted std (the fit's
  scatter and the parameters' uncertainty at that direction) enters with weight
  (ROBUST_K std / |residual|)^2; once the fit is trusted, an episode of such samples (a
  magnet near the sensor, a disturbance that changes the field's norm) is left out of the
  fit whole, and the trust is kept as it was while it lasts (the field itself then meets the
  filter's norm and dip detector).
- Rate: the moments move over mag_iron_tau, so the fit is solved again only every
  SOLVE_TIME of field (iron_refresh, after the sample is fed); the robust weights and the
  trust test read the stored solution. Its state lives in aux, so the step API and the
  whole-log run still agree bit for bit.
"""

from __future__ import annotations

import math

from esekf.kernel import cov
from esekf.kernel import layout as L
from esekf.kernel import mat3 as m3
from esekf.kernel.jit import kernel

# s: the residuals (soft iron, calibration errors, the motion's pattern) are correlated over
# seconds; they count as independent once per CORR_TIME
CORR_TIME = 5.0
# s, the same for the question whether there is an offset at all: a magnetic disturbance
# lasts seconds and moves the fit's centre coherently over them, so the evidence of an offset
# counts one independent sample per this much longer time (the offset's covariance, which
# the heading's trust and the robust weights use, keeps CORR_TIME)
SIGNIFICANCE_TIME = 30.0
RIDGE = 1e-4  # of Cov(u), dimensionless: a direction spread below ~1 % of the field stays at b = 0
ROBUST_K = 3.0  # residuals beyond this many sigma are down-weighted
EPISODE_TIME = 1.0  # s, the residuals' average that tells an episode of disturbed samples
MIN_SAMPLES = 50.0  # samples before the robust weights and the trust test start
# the smallest residual std assumed (relative to |u|^2 ~ 1): a noiseless sphere is not exact
NOISE_FLOOR = 1e-3
# s of field between solutions of the fit (iron_refresh); early on, while the moments still
# change fast, at most SOLVE_FRACTION of the data's duration (but never less than each sample)
SOLVE_TIME = 0.1
SOLVE_FRACTION = 0.02
# squared Mahalanobis distance of the offset from zero (3 dof) beyond which it is certainly
# there (about 4 sigma)
SIGNIFICANT = 25.0
# a large offset turns the raw field's heading by far more than the fit's uncertainty does:
# it is applied provisionally (hi_ok 0.6) once its uncertainty across up is below
# PROVISIONAL_TOL times mag_iron_tol and its part across up exceeds RAW_K times that
# uncertainty, kept while the uncertainty stays below twice that; only where the offset is
# significant and the field has stayed on the fit's sphere for QUIET_TIME (a field that left
# it, a magnet brought near, leaves the fit a mixture of two fields for a while). It does not
# arm the episode rejection: a fit not yet settled keeps learning from every sample.
PROVISIONAL_TOL = 3.5
RAW_K = 4.0
QUIET_TIME = 10.0  # s
# beyond this many radii the "offset" is a small sphere fitted through a patch of directions
# (a body that hardly turns: BROAD's slow translations), not a hard iron (real ones reach
# about twice the field); such a fit is applied only by the strict tolerance
LARGE_MAX = 3.0


@kernel
def iron_solve(aux, tau):
    """(ok, b, c, cov_b, s2, d2) of the current moments, in units of the first field's norm:
    the offset, c = r^2 - |b|^2, the offset's covariance, the fit's residual variance and
    the offset's squared Mahalanobis distance from zero."""
    C = (
        aux[L.A_HI_C], aux[L.A_HI_C + 1], aux[L.A_HI_C + 2],
        aux[L.A_HI_C + 1], aux[L.A_HI_C + 3], aux[L.A_HI_C + 4],
        aux[L.A_HI_C + 2], aux[L.A_HI_C + 4], aux[L.A_HI_C + 5],
    )  # fmt: skip
    tr = C[0] + C[4] + C[8]
    ok, Ci = cov.inv3(m3.add_diag(C, RIDGE * tr + 1e-12))
    if not ok:
        return False, (0.0, 0.0, 0.0), 0.0, C, 0.0, 0.0
    cuy = (aux[L.A_HI_CY], aux[L.A_HI_CY + 1], aux[L.A_HI_CY + 2])
    b = m3.mv(Ci, cuy)
    b = (0.5 * b[0], 0.5 * b[1], 0.5 * b[2])
    mu = (aux[L.A_HI_MU], aux[L.A_HI_MU + 1], aux[L.A_HI_MU + 2])
    c = aux[L.A_HI_MY] - 2.0 * m3.dot(mu, b)
    # the residual y - 2 u.b - c has mean zero; its variance from the centred moments
    s2 = aux[L.A_HI_YY] - 4.0 * m3.dot(b, cuy) + 4.0 * m3.dot(b, m3.mv(C, b))
    s2 = max(s2, NOISE_FLOOR * NOISE_FLOOR)
    n = max(1.0, min(aux[L.A_HI_T], tau) / CORR_TIME)
    Cr = m3.add_diag(C, RIDGE * tr + 1e-12)
    # b^T cov_b^-1 b, with the longer correlation time: how far from no offset
    ns = max(1.0, min(aux[L.A_HI_T], tau) / SIGNIFICANCE_TIME)
    d2 = 4.0 * ns / s2 * m3.dot(b, m3.mv(Cr, b))
    return True, b, c, m3.scale(s2 / (4.0 * n), Ci), s2, d2


@kernel
def iron_refresh(aux, tau, dt):
    """Solve the fit again (into the hi_sol_* slots) once SOLVE_TIME of field, or
    SOLVE_FRACTION of the data's duration, has passed since the last solution: the moments
    move over mag_iron_tau, so solving at every sample only repeats the same answer."""
    if aux[L.A_HI_N] < MIN_SAMPLES:
        return
    aux[L.A_HI_SOL_AGE] += dt
    if aux[L.A_HI_SOL_OK] > 0.5 and aux[L.A_HI_SOL_AGE] < min(SOLVE_TIME, SOLVE_FRACTION * aux[L.A_HI_T]):
        return
    aux[L.A_HI_SOL_AGE] = 0.0
    ok, b, c, Sb, s2, d2 = iron_solve(aux, tau)
    aux[L.A_HI_SOL_OK] = 1.0 if ok else 0.0
    for i in range(3):
        aux[L.A_HI_SOL_B + i] = b[i]
    for i in range(9):
        aux[L.A_HI_SOL_COV + i] = Sb[i]
    aux[L.A_HI_SOL_C] = c
    aux[L.A_HI_SOL_S2] = s2
    aux[L.A_HI_SOL_D2] = d2


@kernel
def iron_solution(aux):
    """The last solution iron_refresh stored: (ok, b, c, cov_b, s2, d2)."""
    b = (aux[L.A_HI_SOL_B], aux[L.A_HI_SOL_B + 1], aux[L.A_HI_SOL_B + 2])
    k = L.A_HI_SOL_COV
    Sb = (
        aux[k], aux[k + 1], aux[k + 2],
        aux[k + 3], aux[k + 4], aux[k + 5],
        aux[k + 6], aux[k + 7], aux[k + 8],
    )  # fmt: skip
    return aux[L.A_HI_SOL_OK] > 0.5, b, aux[L.A_HI_SOL_C], Sb, aux[L.A_HI_SOL_S2], aux[L.A_HI_SOL_D2]


@kernel
def iron_feed(aux, p, mag, dt):
    """Add one raw field sample (field units) to the fit's moments, robustly weighted: a
    residual beyond ROBUST_K times its predicted std (the fit's scatter plus the parameters'
    uncertainty at this direction) enters with weight (that / |residual|)^2, both from the
    fit's last stored solution; the solution is then refreshed (iron_refresh)."""
    if aux[L.A_HI_SCALE] <= 0.0:
        aux[L.A_HI_SCALE] = math.sqrt(m3.dot(mag, mag))
    tau = p[L.P_MAG_IRON_TAU]
    s = 1.0 / aux[L.A_HI_SCALE]
    u = (mag[0] * s, mag[1] * s, mag[2] * s)
    y = m3.dot(u, u)
    n = aux[L.A_HI_N]
    a = max(1.0 / (n + 1.0), min(1.0, dt / tau))
    du = (u[0] - aux[L.A_HI_MU], u[1] - aux[L.A_HI_MU + 1], u[2] - aux[L.A_HI_MU + 2])
    dy = y - aux[L.A_HI_MY]
    if n >= MIN_SAMPLES:
        ok, b, c, Sb, s2, _ = iron_solution(aux)
        if ok:
            e = y - 2.0 * m3.dot(u, b) - c
            pv = s2 * (1.0 + CORR_TIME / max(aux[L.A_HI_T], CORR_TIME)) + 4.0 * m3.dot(du, m3.mv(Sb, du))
            k2 = ROBUST_K * ROBUST_K
            z = e * e / pv
            if z > k2:
                a *= k2 / z
            # an episode: the residuals stay large over EPISODE_TIME. Samples of a magnet carried
            # along lie on a sphere about another centre, which crosses the true one: some of
            # them fit, one by one, and would drag the fit over. Once the fit is trusted, the
            # whole episode is left out (for at most mag_newref_time: a field that stays
            # different that long is the new one).
            aux[L.A_HI_Z] += min(1.0, dt / EPISODE_TIME) * (min(z, 10.0 * k2) - aux[L.A_HI_Z])
            aux[L.A_HI_QUIET_T] = 0.0 if aux[L.A_HI_Z] > k2 else aux[L.A_HI_QUIET_T] + dt
            if aux[L.A_HI_OK] > 0.8 and aux[L.A_HI_Z] > k2:
                aux[L.A_HI_REJ_T] += dt
                if aux[L.A_HI_REJ_T] < p[L.P_MAG_NEWREF_TIME]:
                    return  # the moments stay as they are, and so does their solution
            else:
                aux[L.A_HI_REJ_T] = 0.0
    # exponentially weighted means and centred (co)variances, in their recursive centred form
    k = 0
    for i in range(3):
        for j in range(i, 3):
            aux[L.A_HI_C + k] = (1.0 - a) * (aux[L.A_HI_C + k] + a * du[i] * du[j])
            k += 1
        aux[L.A_HI_CY + i] = (1.0 - a) * (aux[L.A_HI_CY + i] + a * du[i] * dy)
        aux[L.A_HI_MU + i] += a * du[i]
    aux[L.A_HI_YY] = (1.0 - a) * (aux[L.A_HI_YY] + a * dy * dy)
    aux[L.A_HI_MY] += a * dy
    # the raw norm's mean, unweighted: the horizontal field's bound in iron_correct
    a0 = max(1.0 / (n + 1.0), min(1.0, dt / tau))
    aux[L.A_HI_NM] += a0 * (math.sqrt(y) - aux[L.A_HI_NM])
    aux[L.A_HI_N] = n + 1.0
    aux[L.A_HI_T] += dt
    iron_refresh(aux, tau, dt)


@kernel
def iron_correct(aux, p, mag, up):
    """The field to use: (state, m, extra_var). state 1: the raw field; 2: corrected, m - b,
    with extra_var the squared uncertainty of b across up relative to the horizontal field
    (rad^2 of heading); 3: the trust has lapsed since an offset was applied, m less that
    offset. up: the body's up axis (unit, body frame)."""
    if aux[L.A_HI_N] < MIN_SAMPLES:
        return 1, mag, 0.0
    ok, b, c, Sb, _, d2 = iron_solution(aux)
    r2 = c + m3.dot(b, b)
    trusted = False
    level = 0.0
    v = 0.0
    sc = aux[L.A_HI_SCALE]
    if ok and r2 > 0.0:
        mc = (mag[0] / sc - b[0], mag[1] / sc - b[1], mag[2] / sc - b[2])
        mu = m3.dot(mc, up)
        # the horizontal field the heading comes from: of the fit's sphere, but never larger
        # than the raw field's (a fit to a small patch of directions can put its centre far
        # away, with a radius to match)
        h2 = min(r2, aux[L.A_HI_NM] ** 2) * (1.0 - mu * mu / max(m3.dot(mc, mc), 1e-300))
        Su = m3.mv(Sb, up)
        v = max(0.0, (Sb[0] + Sb[4] + Sb[8]) - m3.dot(up, Su)) / max(h2, 1e-300)
        tol = p[L.P_MAG_IRON_TOL]
        old = aux[L.A_HI_OK]
        lt = PROVISIONAL_TOL * tol
        prov = (
            d2 > SIGNIFICANT
            and aux[L.A_HI_QUIET_T] >= QUIET_TIME
            and m3.dot(b, b) < LARGE_MAX * LARGE_MAX * r2
        )
        if aux[L.A_HI_REJ_T] > 0.0:
            # an episode left out of the fit: this sample's field is not the one the fit
            # describes, so its horizontal part says nothing about the offset's trust
            level = old
        elif old > 0.8 and v < 4.0 * tol * tol:
            level = 1.0  # hysteresis: kept until its uncertainty doubles
        elif v < tol * tol and d2 > SIGNIFICANT:
            # applied only where the fit shows an offset for sure: correcting a calibrated
            # field by a noisy estimate of zero (or by a disturbance's) only adds error
            level = 1.0
        elif old > 0.5 and prov and v < 4.0 * lt * lt:
            level = 0.6  # kept provisionally (also a strict trust that lost its precision)
        elif prov:
            # provisional: the raw field's heading error (the offset across up over the
            # horizontal field) is many times what the corrected field's is
            bu = m3.dot(b, up)
            raw2 = (m3.dot(b, b) - bu * bu) / max(h2, 1e-300)
            if v < lt * lt and raw2 > RAW_K * RAW_K * v:
                level = 0.6
        trusted = level > 0.5
    aux[L.A_HI_OK] = level if trusted else 0.0
    if trusted:
        aux[L.A_HI_LAST_V] = max(v, 1e-300)
        for i in range(3):
            aux[L.A_HI_B + i] = b[i] * sc
            aux[L.A_HI_B_VAR + i] = Sb[4 * i] * sc * sc
        return 2, (mag[0] - b[0] * sc, mag[1] - b[1] * sc, mag[2] - b[2] * sc), v
    if aux[L.A_HI_LAST_V] > 0.0:
        # A hard iron is fixed to the board: once the motion has shown it, a fit whose
        # precision has lapsed (a disturbance in its moments, a horizontal field that
        # shrank) still leaves the raw field biased by it. The last applied offset stays,
        # with the larger of its uncertainty then and the fit's now as the field's extra noise.
        bl = (aux[L.A_HI_B], aux[L.A_HI_B + 1], aux[L.A_HI_B + 2])
        return 3, (mag[0] - bl[0], mag[1] - bl[1], mag[2] - bl[2]), max(v, aux[L.A_HI_LAST_V])
    return 1, mag, 0.0
