"""The compiled filter: numba functions on plain float64 arrays and tuples, no Python objects.

jit         - the decorators (no reference counting, forced inlining, FMA contraction)
cache       - numba's cache, stamped with every compiled source and the layout
layout      - where each parameter, state block, record slot and flag lives, from declarations
mat3        - 3-vectors and 3x3 matrices as tuples
rot         - quaternion and rotation primitives in both conventions
cov         - covariance propagation, Joseph-form updates and the reset, on 3x3 blocks
state       - small helpers on the state arrays
update      - the one measurement update: S, NIS, gate and timeout, Joseph, injection, reset
initial     - the attitude from the first usable sample
predict     - nominal kinematics and covariance propagation
models_rest - rest detection and the zero-rate update
models_acc  - the gravity direction from the accelerometer
models_mag  - the magnetometer: heading or field direction, disturbance detection
models_aid  - absolute attitude or heading from another source (aiding streams)
step        - one IMU sample through all of them, and the step API's separate parts
loop        - the whole-log loop every run goes through, and the smoother's forward pass
extend      - which of the loop's two compiled copies a run takes (importable without numba)
"""
