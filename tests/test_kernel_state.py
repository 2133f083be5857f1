"""The state quaternion's renormalisation (esekf.kernel.state.normalize_state) against the
exact q / |q|: one Newton step near unit norm, the exact form for any other."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from esekf.kernel.layout import N_X, X_Q
from esekf.kernel.state import normalize_state

unit = st.floats(-1.0, 1.0, allow_nan=False)
quats = hnp.arrays(np.float64, 4, elements=unit).filter(lambda q: np.linalg.norm(q) > 0.1).map(
    lambda q: q / np.linalg.norm(q)
)


def _normalized(q: np.ndarray) -> np.ndarray:
    x = np.zeros(N_X)
    x[X_Q : X_Q + 4] = q
    x[X_Q + 4 :] = 7.0  # the rest of the state is left alone
    normalize_state(x)
    assert np.all(x[X_Q + 4 :] == 7.0)
    return x[X_Q : X_Q + 4]


@settings(deadline=None)
@given(quats, st.floats(-1e-8, 1e-8))
def test_near_unit_norm_within_rounding_of_the_exact_quotient(q, e):
    """A product of unit quaternions is off unit norm by rounding (here up to 1e-8 in the
    squared norm, far beyond what rounding gives): the Newton step lands within a few units
    of the last place of q / |q| and at unit norm to the unit roundoff."""
    q = q * np.sqrt(1.0 + e)
    got = _normalized(q)
    np.testing.assert_allclose(got, q / np.sqrt(np.dot(q, q)), rtol=0, atol=4e-16)
    assert abs(np.dot(got, got) - 1.0) < 4.5e-16


@settings(deadline=None)
@given(quats, st.one_of(st.floats(1e-7, 0.5), st.floats(-0.99, -1e-7)))
def test_any_other_norm_takes_the_exact_form(q, e):
    """Beyond the Newton step's range (where one step would leave the norm off by 3 e^2 / 8)
    the exact division: unit norm from any start, e.g. a step-API caller's raw quaternion."""
    q = q * np.sqrt(1.0 + e)
    got = _normalized(q)
    np.testing.assert_allclose(got, q / np.linalg.norm(q), rtol=0, atol=4e-16)
    assert abs(np.dot(got, got) - 1.0) < 4.5e-16
