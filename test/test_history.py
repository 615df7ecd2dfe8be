"""History embeddings: (I1) phi(0) = p and (I2) the derivative-consistent slope."""
import numpy as np
import pytest

from delaystab_ros.core.feedback import feedback
from delaystab_ros.core.history import make_history
from delaystab_ros.core.systems import LieSystem, planar

RNG = np.random.default_rng(5)


@pytest.mark.parametrize('n,kind', [(2, 'iota+'), (2, 'iota-'), (3, 'iota'), (4, 'iota+')])
def test_iota_is_derivative_consistent_under_its_sign_pattern(n, kind):
    s = LieSystem(n)
    p = RNG.normal(size=(30, s.dim))
    alpha, tau = 0.9, 0.15
    h = make_history(s, p, kind, alpha=alpha, delay=tau)
    np.testing.assert_array_equal(h(0.0), p)                        # (I1)
    past = h(-tau)
    # (I2): the slope is the law applied to phi(-tau) with the assumed signs.
    x_past = past[:, :n]
    S = np.zeros((30, n, n))
    i, j = s.upper_indices
    S[:, i, j], S[:, j, i] = h.signs, -h.signs
    u0 = -x_past + alpha * np.einsum('bij,bj->bi', S, x_past)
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
