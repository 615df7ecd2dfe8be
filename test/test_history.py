"""History embeddings: (I1) phi(0) = p and (I2) the derivative-consistent slope."""
from delaystab_ros.core.feedback import feedback
from delaystab_ros.core.history import make_history
from delaystab_ros.core.systems import planar, sln, son
import numpy as np
import pytest

RNG = np.random.default_rng(5)


@pytest.mark.parametrize('s,kind', [(son(2), 'iota+'), (son(2), 'iota-'), (son(3), 'iota'),
                                    (son(4), 'iota+'), (sln(3), 'iota'), (sln(3), 'iota+')],
                         ids=str)
def test_iota_is_derivative_consistent_under_its_sign_pattern(s, kind):
    n = s.n_x
    p = RNG.normal(size=(30, s.dim))
    alpha, tau = 0.9, 0.15
    h = make_history(s, p, kind, alpha=alpha, delay=tau)
    np.testing.assert_array_equal(h(0.0), p)                        # (I1)
    past = h(-tau)
    # (I2): the slope is the law applied to phi(-tau) with the assumed signs.
    x_past = past[:, :n]
    # the law written out in matrices: -x + alpha g [S, x], g = 1 (so(n)) or -1/2 (sl(n))
    X = s.pair.m_matrix(x_past)
    S = s.pair.h_matrix(h.signs)
    SX = S @ X - X @ S
    coords = np.einsum('kij,bij->bk', s.pair.m_basis, SX) / np.einsum(
        'kij,kij->k', s.pair.m_basis, s.pair.m_basis)
    u0 = -x_past + alpha * s.pair.switch_gain * coords
    np.testing.assert_allclose(h.slope[:, :n], u0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(h.slope[:, n:], s.rhs(p, u0)[:, n:], rtol=0, atol=1e-12)
    # where the assumed pattern is the true sign of Y(-tau), it is the law itself
    real = np.all(np.sign(s.y_part(past)) == h.signs, axis=1)
    if real.any():
        np.testing.assert_allclose(feedback(s, past[real], alpha), u0[real], atol=1e-12)


def test_constant_and_callable_histories():
    p = np.array([[1.0, 0.0, 0.3]])
    h = make_history(planar(), p, 'constant')
    np.testing.assert_array_equal(h(-0.3), p)
    g = make_history(planar(), p, lambda s: p + s)
    np.testing.assert_array_equal(g(-0.5), p - 0.5)
    with pytest.raises(ValueError, match='needs alpha and delay'):
        make_history(planar(), p, 'iota+')
    with pytest.raises(ValueError, match='non-finite'):
        make_history(planar(), p, lambda s: p * np.nan)(-0.1)
