"""
The sign-switching feedback law, written once for every Cartan pair.

In the paper's Section VI terms the law is

    u = -x + a [sign(Y), x],    a = alpha g (g: the pair's ``switch_gain``),

with sign(Y) the element of h whose coordinates are the signs of those of Y.
For the planar system it is the paper's law (eq:no_delay_control),
u = -x + alpha y sign(z), v = -y - alpha x sign(z); for so(3) it is
u = -x + alpha (x cross sign(y)) (docs/ERRATA.md, item 7: the order
consistent with the planar law).  The order printed in (eq:so3_control),
sign(y) cross x, is the same expression with the sign of alpha flipped; it is
offered as ``order='printed'`` for every system, so the paper's heatmap can be
computed both ways.

A delayed law is the same function evaluated on the delayed state: the
controller does not know about the delay.  :func:`switching_law` is the one
place the law is written: the sampled twin, the controller node, the
reference engine, the iota histories (:func:`first_order_controls`) and the
first-order theory all call it, so a change here (a saturation, say) changes
every engine and the graph (test_feedback.py shows it).
"""
from __future__ import annotations

import numpy as np

ORDERS = ('consistent', 'printed')


def check_order(order: str) -> str:
    if order not in ORDERS:
        raise ValueError(f'law order must be one of {ORDERS}, got {order!r}')
    return order


def law_gain(system, alpha, order: str = 'consistent'):
    """Return a = alpha g, with the sign flip of the 'printed' order; shape of ``alpha``."""
    check_order(order)
    a = np.asarray(alpha, dtype=float) * system.pair.switch_gain
    return -a if order == 'printed' else a


def sign_pattern(system, state):
    """sign(Y) in coordinates, shape ``(..., n_y)``."""
    return np.sign(system.y_part(state))


def switching_law(system, x, signs, gain, axis=-1):
    """
    Return u = -x + gain [signs, x]: the law for a given sign pattern.

    Parameters
    ----------
    system : CartanSystem
        The system whose bracket the law uses.
    x : ndarray
        Elements of m, components along ``axis`` (-1, or -2 in the reference
        engine's (member, piece, component, node) layout).
    signs : ndarray, shape (..., n_y)
        The sign pattern (components last).
    gain : ndarray, shape (...,)
        :func:`law_gain` per member (the leading axes of ``signs``).
    axis : int
        The component axis of ``x`` and of the result.

    """
    x = np.asarray(x, dtype=float)
    u = -x
    G = np.asarray(gain, dtype=float)[..., None] * np.asarray(signs, dtype=float)
    return system.pair.add_action(u, G, x, axis)


def feedback(system, state, alpha, order: str = 'consistent'):
    """
    Return the sign-switching control u(state), shape ``(..., n_x)``.

    Parameters
    ----------
    system : CartanSystem
        The system the law acts on.
    state : array_like, shape (..., system.dim)
        The (possibly delayed) state the law acts on.
    alpha : float or array_like, shape (...,)
        Gain of the switching term; one value per batch member allowed.
    order : {'consistent', 'printed'}
        See the module docstring.

    """
    state = np.asarray(state, dtype=float)
    n = system.n_x
    # gain[..., None] broadcasts a scalar or a per-member alpha over the signs.
    return switching_law(system, state[..., :n], np.sign(state[..., n:]),
                         law_gain(system, alpha, order))


def law_matrix(system, signs, gain):
    """
    Return the law for a fixed sign pattern as a matrix A: u = A x, shape (..., n_x, n_x).

    Built by applying :func:`switching_law` to the basis of m, so it is the
    same law (and the same rounding) as the one the engines apply.
    """
    signs = np.asarray(signs, dtype=float)
    gain = np.broadcast_to(np.asarray(gain, dtype=float), signs.shape[:-1])
    n = system.n_x
    eye = np.broadcast_to(np.eye(n), signs.shape[:-1] + (n, n))   # rows: basis vectors
    cols = switching_law(system, eye, signs[..., None, :], gain[..., None])
    return np.swapaxes(cols, -1, -2)


def first_order_controls(system, x, signs, gain, delay):
    """
    Return the first-order delayed law: u = A (x - tau u) solved for u.

    Replacing the delayed state by its Taylor expansion x(t - tau) ~ x - tau u
    (eq:first_order_taylor) turns the delayed law with a fixed sign pattern
    into the linear system (I + tau A) u = A x.  For the planar system with
    the patterns +-1 it is (eq:positive_controls) and (eq:negative_controls);
    it is also the slope of the iota histories (:mod:`.history`).
    """
    A = law_matrix(system, signs, gain)
    tau = np.asarray(delay, dtype=float)
    M = np.eye(system.n_x) + tau[..., None, None] * A
    x = np.asarray(x, dtype=float)
    return np.linalg.solve(M, (A @ x[..., None]))[..., 0]
