"""The sign-switching laws: the planar law and the two so(3) orders (docs/ERRATA.md, item 7)."""
from delaystab_ros.core.feedback import feedback
from delaystab_ros.core.systems import planar, sln, so3, so3_to_state, son
import numpy as np

RNG = np.random.default_rng(11)


def test_n2_is_exactly_the_papers_planar_law():
    p = RNG.normal(size=(100, 3))
    alpha = RNG.uniform(0.1, 3.0, size=100)     # one alpha per member
    u = feedback(planar(), p, alpha)
    x, y, z = p.T
    np.testing.assert_array_equal(u[:, 0], -x + alpha * y * np.sign(z))
    np.testing.assert_array_equal(u[:, 1], -y - alpha * x * np.sign(z))


def test_n3_consistent_order_is_x_cross_sign_y_and_printed_is_sign_y_cross_x():
    x, y = RNG.normal(size=(2, 100, 3))
    state = so3_to_state(x, y)
    u = feedback(so3(), state, 0.8)
    np.testing.assert_allclose(u, -x + 0.8 * np.cross(x, np.sign(y)), rtol=0, atol=1e-15)
    u_printed = feedback(so3(), state, 0.8, order='printed')
    np.testing.assert_allclose(u_printed, -x + 0.8 * np.cross(np.sign(y), x), rtol=0, atol=1e-15)


def test_son_law_is_minus_x_plus_alpha_sign_Y_x():
    s = son(4)
    p = RNG.normal(size=(20, s.dim))
    x, Y = s.split(p)
    expected = -x + 1.3 * np.einsum('bij,bj->bi', np.sign(Y), x)
    np.testing.assert_allclose(feedback(s, p, 1.3), expected, rtol=0, atol=1e-14)


def test_sln_law_is_minus_X_minus_half_alpha_commutator_of_sign_Y():
    """U = -X - (alpha/2)[sign(Y), X] as matrices: the law's form for sl(n)."""
    s = sln(3)
    p = RNG.normal(size=(20, s.dim))
    X = s.pair.m_matrix(p[:, :s.n_x])
    _, Y = s.split(p)
    S = np.sign(Y)
    expected = -X - 0.65 * (S @ X - X @ S)
    np.testing.assert_allclose(s.pair.m_matrix(feedback(s, p, 1.3)), expected, rtol=0, atol=1e-14)
