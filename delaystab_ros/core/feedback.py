"""The sign-switching feedback laws (eq:no_delay_control, eq:so3_control).

On the so(n) family the law is

    u = -x + alpha * sign(Y) x        (sign taken entrywise),

which for n = 2 is exactly the planar law of the paper,
u = -x + alpha y sign(z), v = -y - alpha x sign(z), and for n = 3 is
u = -x + alpha (x cross sign(y)) (ERRATA 7: the order consistent with the
planar law).  The order printed in (eq:so3_control), sign(y) cross x, is the
same expression with the sign of alpha flipped; it is offered as
``order='printed'`` so the paper's heatmap can be computed both ways.

A delayed law is the same function evaluated on the delayed state: the
controller does not know about the delay.
"""
from __future__ import annotations

import numpy as np

from .systems import LieSystem

ORDERS = ('consistent', 'printed')


def check_order(order: str) -> str:
    if order not in ORDERS:
        raise ValueError(f"law order must be one of {ORDERS}, got {order!r}")
    return order


def sign_pattern(system: LieSystem, state):
    """sign(Y) as the stored upper-triangular entries, shape ``(..., n_y)``."""
    return np.sign(system.y_part(state))


def feedback_from_signs(system: LieSystem, x, signs, alpha, order: str = 'consistent'):
    """u = -x + a S x with S the skew matrix whose upper entries are ``signs``.

    ``a = alpha`` for the consistent order, ``-alpha`` for the printed one.
    ``alpha`` may be a scalar or one value per batch member (shape ``(...,)``).
    """
    check_order(order)
    x = np.asarray(x, dtype=float)
    a = np.asarray(alpha, dtype=float)
    if order == 'printed':
        a = -a
    return -x + a[..., None] * skew_apply(system, signs, x)


def skew_apply(system: LieSystem, upper, x):
    """S x for the skew matrix S with stored upper entries ``upper`` (shape (..., n_y))."""
    signs = np.asarray(upper, dtype=float)
    i, j = system.upper_indices
    batch = x.shape[:-1] if x.shape[:-1] == signs.shape[:-1] else \
        np.broadcast_shapes(x.shape[:-1], signs.shape[:-1])
    Sx = np.zeros(batch + (system.n,))
    # n_y is small (3 for so(3)); a loop over entries beats building S per member.
    for k, (a, b) in enumerate(zip(i.tolist(), j.tolist())):
        Sx[..., a] += signs[..., k] * x[..., b]
        Sx[..., b] -= signs[..., k] * x[..., a]
    return Sx


def feedback(system: LieSystem, state, alpha, order: str = 'consistent'):
    """The sign-switching control u(state), shape ``(..., n)``.

    Parameters
    ----------
    system : LieSystem
    state : array_like, shape (..., system.dim)
        The (possibly delayed) state the law acts on.
    alpha : float or array_like, shape (...,)
        Gain of the switching term; one value per batch member allowed.
    order : {'consistent', 'printed'}
        See the module docstring (ERRATA 7).
    """
    state = np.asarray(state, dtype=float)
    return feedback_from_signs(system, state[..., :system.n], sign_pattern(system, state),
                               alpha, order)
