"""The so(n) family and its planar and so(3) identifications."""
from delaystab_ros.core.feedback import feedback
from delaystab_ros.core.systems import (hat, make_system, planar, sln, so3, so3_to_state, son,
                                        state_to_so3, SYSTEMS)
import numpy as np
import pytest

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


@pytest.mark.parametrize('s', [son(2), son(3), son(5), sln(3), sln(4)], ids=str)
def test_step_held_is_the_exact_flow_under_a_held_control(s):
    p = RNG.normal(size=(7, s.dim))
    u = RNG.normal(size=(7, s.n_x))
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
        make_system('so')
    with pytest.raises(ValueError, match='needs the dimension n'):
        make_system('sln')
    assert make_system('son', 4).dim == 10
    assert make_system('sln', 3).dim == 8
    # every registry name builds, and a system's own name builds it back
    for name in SYSTEMS:
        s = make_system(name, 3)
        assert make_system(s.name, s.n) == s


def test_sl2_in_the_papers_identification_is_the_planar_integrator():
    """X = (1/sqrt 2)[[x, -y], [-y, -x]] (Section VI): [U, X] = (x v - y u) E_12 - ..."""
    s = sln(2)
    assert s.component_names == ['x', 'y', 'z'] and s.control_names == ['u', 'v']
    p = RNG.normal(size=(200, 3))
    u = RNG.normal(size=(200, 2))
    x, y = p[:, 0], p[:, 1]
    X = s.pair.m_matrix(p[:, :2])
    np.testing.assert_allclose(X, np.stack([np.stack([x, -y], -1), np.stack([-y, -x], -1)], -2)
                               / np.sqrt(2), rtol=0, atol=1e-15)
    # the same floating point operations as the planar system: equal to the last bit
    np.testing.assert_array_equal(s.rhs(p, u), planar().rhs(p, u))
    np.testing.assert_array_equal(s.step_held(p, u, 0.01), planar().step_held(p, u, 0.01))
    # and the Cartan-form law u = -x - (alpha/2)[sign(Y), x] is the paper's planar law
    alpha = RNG.uniform(0.1, 3.0, size=200)
    np.testing.assert_array_equal(feedback(s, p, alpha), feedback(planar(), p, alpha))
    np.testing.assert_array_equal(feedback(s, p, alpha)[:, 0], -x + alpha * y * np.sign(p[:, 2]))


@pytest.mark.parametrize('s', [sln(3), sln(4), son(3), son(4)], ids=str)
def test_brackets_are_the_matrix_brackets_of_g(s):
    """[u, x] and [Y, x] in coordinates are the commutators of the basis matrices."""
    pair = s.pair
    x, u = RNG.normal(size=(2, 25, s.n_x))
    Y = RNG.normal(size=(25, s.n_y))
    X, U, H = pair.m_matrix(x), pair.m_matrix(u), pair.h_matrix(Y)
    UX = U @ X - X @ U
    np.testing.assert_allclose(pair.h_matrix(pair.bracket(u, x)), UX, rtol=0, atol=1e-13)
    HX = H @ X - X @ H
    np.testing.assert_allclose(pair.m_matrix(pair.action(Y, x)), HX, rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.einsum('bij,bj->bi', pair.action_matrix(Y), x),
                               pair.action(Y, x), rtol=0, atol=1e-14)
    # the Cartan conditions: the basis of m is orthonormal, [m, m] lies in h
    G = np.einsum('aij,bij->ab', pair.m_basis, pair.m_basis)
    np.testing.assert_allclose(G, np.eye(s.n_x) * G[0, 0], atol=1e-15)
