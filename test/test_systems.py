"""The so(n) family and its planar and so(3) identifications."""
import numpy as np
import pytest

from delaystab_ros.core.systems import (LieSystem, hat, planar, so3, so3_to_state, state_to_so3,
                                        system_from_name)

RNG = np.random.default_rng(3)


def test_planar_rhs_is_the_nonholonomic_integrator():
    s = planar()
    p = RNG.normal(size=(50, 3))
    u = RNG.normal(size=(50, 2))
    d = s.rhs(p, u)
    x, y = p[:, 0], p[:, 1]
    np.testing.assert_array_equal(d[:, :2], u)
    np.testing.assert_allclose(d[:, 2], x * u[:, 1] - y * u[:, 0], rtol=0, atol=1e-15)


def test_so3_identification_gives_the_cross_product_system():
    s = so3()
    x, y, u = RNG.normal(size=(3, 40, 3))
    state = so3_to_state(x, y)
    xr, yr = state_to_so3(state)
    np.testing.assert_array_equal(xr, x)
    np.testing.assert_array_equal(yr, y)
    dx, dy = state_to_so3(s.rhs(state, u))
    np.testing.assert_allclose(dy, np.cross(x, u), rtol=0, atol=1e-14)
    # and Y = -hat(y): the matrix form dY/dt = x u^T - u x^T is the same system.
    _, Y = s.split(state)
    np.testing.assert_allclose(Y, -hat(y), rtol=0, atol=0)
    _, dY = s.split(s.rhs(state, u))
    np.testing.assert_allclose(dY, x[:, :, None] * u[:, None, :] - u[:, :, None] * x[:, None, :],
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize('n', [2, 3, 5])
def test_step_held_is_the_exact_flow_under_a_held_control(n):
    s = LieSystem(n)
    p = RNG.normal(size=(7, s.dim))
    u = RNG.normal(size=(7, n))
    h = 0.37
    # Integrate the same held control with many small steps of the exact ODE (RK4 is
    # exact for this polynomial flow up to rounding).
    q = p.copy()
    m = 64
    for _ in range(m):
        k1 = s.rhs(q, u)
        k2 = s.rhs(q + h / m / 2 * k1, u)
        k3 = s.rhs(q + h / m / 2 * k2, u)
        k4 = s.rhs(q + h / m * k3, u)
        q = q + h / m / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(s.step_held(p, u, h), q, rtol=0, atol=1e-12)
    # a per-member step broadcasts over the components
    hs = np.full(7, h)
    np.testing.assert_array_equal(s.step_held(p, u, hs), s.step_held(p, u, h))


def test_bad_states_and_names_are_refused():
    with pytest.raises(ValueError, match='length 3'):
        planar().check_state([1.0, 2.0])
    with pytest.raises(ValueError, match='NaN'):
        planar().check_state([1.0, np.nan, 0.0])
    with pytest.raises(ValueError, match='unknown system'):
        system_from_name('so')
    assert system_from_name('son', 4).dim == 10
