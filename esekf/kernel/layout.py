"""Index layout shared by the compiled kernel and the Python side.

Literal integers on purpose: numba freezes module globals into the compiled code. Its
cache is stamped with this file too (esekf.kernel.cache), so a change here recompiles
everything that uses it; tests check that this layout matches
:data:`esekf.config.PARAM_NAMES`.
"""

# -- parameter vector (order of esekf.config.FilterConfig fields) -----------------------------
P_JPL = 0
P_GLOBAL = 1
P_USE_MAG = 2
P_MAG_VECTOR = 3
P_DECOUPLE = 4
P_GYR_NOISE = 5
P_GYR_BIAS_RW = 6
P_GYR_RATE_NOISE = 7
P_GRAVITY = 8
P_ACC_NOISE = 9
P_ACC_LP_TAU = 10
P_ACC_LP_ORDER = 11
P_ACC_RATE = 12
P_ACC_INFLATION = 13
P_ACC_GATE = 14
P_ACC_GATE_TIMEOUT = 15
P_ACC_SAT = 16
P_ACC_BIAS_GAIN = 17
P_MAG_NOISE = 18
P_MAG_RATE = 19
P_MAG_NORM_TOL = 20
P_MAG_DIP_TOL = 21
P_MAG_GATE = 22
P_MAG_GATE_TIMEOUT = 23
P_MAG_REF_TAU = 24
P_MAG_NEWREF_TIME = 25
P_MAG_DELAY = 26
P_MAG_BIAS_GAIN = 27
P_REST_GYR = 28
P_REST_ACC = 29
P_REST_MAX_RATE = 30
P_REST_TIME = 31
P_REST_TAU = 32
P_ZRU_NOISE = 33
P_ZRU_PERIOD = 34
P_IMU_DELAY = 35
P_INIT_TILT = 36
P_INIT_HEADING = 37
P_INIT_BIAS = 38
P_GYR_SAT = 39
P_MAX_DT = 40
N_PARAMS = 41

# -- nominal state x: q (4, scalar first, in the configured convention), gyro bias (3) -------
X_Q = 0
X_B = 4
N_X = 7

# -- auxiliary state (detectors, references, timers) -------------------------------------------
A_INIT = 0  # 1 once initialised
A_GLP = 1  # gyro low-pass (3)
A_ALP = 4  # accelerometer low-pass (3)
A_REST_T = 7  # time the rest conditions have held
A_MREF_NORM = 8  # reference field norm (uT)
A_MREF_DIP = 9  # reference dip (rad, positive down)
A_MREF_N = 10  # samples that built the reference so far
A_ACC_REJ_T = 11  # time of continuous accelerometer gating
A_MAG_REJ_T = 12  # time of continuous magnetometer gating
A_MCAND_NORM = 13  # candidate new reference norm
A_MCAND_DIP = 14  # candidate new reference dip
A_MCAND_T = 15  # time the candidate has been stable
A_GYR_LAST = 16  # last good gyro sample (3), held over bad ones
A_REST_INIT = 19  # 1 once the rest low-pass is seeded
A_MAG_DT = 20  # time since the last magnetometer sample
A_QI = 21  # gyro-integrated attitude of the accelerometer low-pass frame (4, Hamilton numbers)
A_ALPI = 25  # accelerometer low-pass in that frame (3)
A_ACC_T = 28  # time since the last accelerometer update
A_ZRU_SUM = 29  # gyro sum over the current rest block (3)
A_ZRU_N = 32  # samples in it
A_ZRU_T = 33  # its duration
A_MAG_T = 34  # time since the last magnetometer update
A_ALPI2 = 35  # second stage of the accelerometer low-pass (3)
N_AUX = 38

# -- per-sample record written by each step (innovations and test statistics) ------------------
R_ACC_INNOV = 0  # 2: accelerometer direction residual in the tangent plane (rad)
R_ACC_NIS = 2
R_MAG_INNOV = 3  # heading: [heading residual, 0]; vector: 2-D tangent residual (rad)
R_MAG_NIS = 5
R_MAG_NORM_DEV = 6  # |m| / reference - 1
R_MAG_DIP_DEV = 7  # dip - reference dip (rad)
R_ACC_VAR = 8  # effective accelerometer direction variance used (rad^2)
N_REC = 9

# -- flags (bit values) ------------------------------------------------------------------------
F_ACC_USED = 1 << 0
F_ACC_GATED = 1 << 1
F_ACC_INFLATED = 1 << 2
F_ACC_BAD = 1 << 3
F_ACC_FORCED = 1 << 4
F_MAG_USED = 1 << 5
F_MAG_GATED = 1 << 6
F_MAG_DISTURBED = 1 << 7
F_MAG_BAD = 1 << 8
F_MAG_FORCED = 1 << 9
F_MAG_NEWREF = 1 << 10
F_REST = 1 << 11
F_ZRU_USED = 1 << 12
F_GYR_BAD = 1 << 13
F_GYR_SAT = 1 << 14
F_DT_BAD = 1 << 15
F_INIT = 1 << 16
F_COV_CLAMPED = 1 << 17
F_MAG_NONE = 1 << 18  # no new magnetometer sample at this step (or 6D)

FLAG_NAMES = {
    F_ACC_USED: "acc_used",
    F_ACC_GATED: "acc_gated",
    F_ACC_INFLATED: "acc_inflated",
    F_ACC_BAD: "acc_bad",
    F_ACC_FORCED: "acc_forced",
    F_MAG_USED: "mag_used",
    F_MAG_GATED: "mag_gated",
    F_MAG_DISTURBED: "mag_disturbed",
    F_MAG_BAD: "mag_bad",
    F_MAG_FORCED: "mag_forced",
    F_MAG_NEWREF: "mag_newref",
    F_REST: "rest",
    F_ZRU_USED: "zru_used",
    F_GYR_BAD: "gyr_bad",
    F_GYR_SAT: "gyr_sat",
    F_DT_BAD: "dt_bad",
    F_INIT: "init",
    F_COV_CLAMPED: "cov_clamped",
    F_MAG_NONE: "mag_none",
}
