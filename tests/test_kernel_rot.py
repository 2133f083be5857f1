"""The kernel's compiled quaternion primitives (esekf.kernel.rot) against quatlib and scipy.

The kernel keeps its own scalar-tuple copies of the products, Exp and the matrices (it
cannot call numpy from its allocation-free loop); this is the check that the two
implementations agree, small-angle branch and its boundary included.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

import quatlib
from esekf.kernel import rot
from quatlib import HAMILTON, JPL

unit = st.floats(-1.0, 1.0, allow_nan=False)
quats = hnp.arrays(np.float64, 4, elements=unit).filter(lambda q: np.linalg.norm(q) > 0.1).map(
    lambda q: q / np.linalg.norm(q)
)
directions = hnp.arrays(np.float64, 3, elements=unit).filter(lambda v: np.linalg.norm(v) > 0.1).map(
    lambda v: v / np.linalg.norm(v)
)
# angles across the Taylor branch (below rot._EXP_TAYLOR), its boundary and up to 2 pi
angles = st.one_of(
    st.floats(0.0, 1e-6),
    st.floats(1e-6, rot._EXP_TAYLOR),
    st.floats(rot._EXP_TAYLOR * (1 - 1e-9), rot._EXP_TAYLOR * (1 + 1e-9)),
    st.floats(rot._EXP_TAYLOR, 2 * np.pi),
)


# the first call of each primitive compiles it
no_deadline = settings(deadline=None)


def _t(a) -> tuple[float, ...]:
    return tuple(float(x) for x in a)


@no_deadline
@given(quats, quats)
def test_hamilton_product_is_quatlibs(p, q):
    np.testing.assert_allclose(rot.qmul_h(_t(p), _t(q)), quatlib.product(p, q), atol=1e-15)


@no_deadline
@given(quats, quats)
def test_jpl_product_is_quatlibs_and_the_reversed_hamilton_one(p, q):
    got = rot.qmul_j(_t(p), _t(q))
    np.testing.assert_allclose(got, JPL.product(p, q), atol=1e-15)
    np.testing.assert_allclose(got, quatlib.product(q, p), atol=1e-15)


@no_deadline
@given(directions, angles)
def test_exp_is_quatlibs_on_both_sides_of_the_series_branch(u, a):
    phi = u * a
    got = np.array(rot.qexp(*_t(phi)))
    np.testing.assert_allclose(got, quatlib.Exp(phi), atol=2e-16, rtol=0)
    # the vector part keeps its relative precision at tiny angles too
    if a > 0:
        np.testing.assert_allclose(got[1:], quatlib.Exp(phi)[1:], rtol=1e-14, atol=0)
    np.testing.assert_allclose(np.linalg.norm(got), 1.0, atol=2e-16)


def test_exp_is_continuous_across_its_branch():
    u = np.array([0.6, -0.48, 0.64])
    below = np.array(rot.qexp(*_t(u * np.nextafter(rot._EXP_TAYLOR, 0.0))))
    above = np.array(rot.qexp(*_t(u * rot._EXP_TAYLOR)))
    np.testing.assert_allclose(below, above, atol=1e-17)


@no_deadline
@given(quats)
def test_hamilton_matrix_is_scipys(q):
    R = np.array(rot.rotmat_h(_t(q))).reshape(3, 3)
    np.testing.assert_allclose(R, Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(R, HAMILTON.matrix(q), atol=1e-15)


@no_deadline
@given(quats)
def test_jpl_matrix_is_quatlibs_and_r_wb_its_transpose(q):
    C = np.array(rot.rotmat_j(_t(q))).reshape(3, 3)
    np.testing.assert_allclose(C, JPL.matrix(q), atol=1e-15)
    np.testing.assert_allclose(np.array(rot.r_wb(_t(q), True)).reshape(3, 3), C.T, atol=0)
    np.testing.assert_allclose(np.array(rot.r_wb(_t(q), False)).reshape(3, 3),
                               HAMILTON.matrix(q), atol=1e-15)


@no_deadline
@given(quats, directions, st.floats(0.0, 3.0))
def test_body_and_world_composition_are_quatlibs_perturbations(q, u, a):
    d = u * a
    dq = rot.qexp(*_t(d))
    for conv, jpl in ((HAMILTON, False), (JPL, True)):
        np.testing.assert_allclose(rot.compose_body(_t(q), dq, jpl), conv.perturb_local(q, d), atol=1e-15)
        np.testing.assert_allclose(rot.compose_world(_t(q), dq, jpl), conv.perturb_global(q, d), atol=1e-15)


@no_deadline
@given(quats, st.floats(0.5, 2.0))
def test_normalize(q, s):
    np.testing.assert_allclose(rot.qnormalize(_t(q * s)), q, atol=2e-16)
