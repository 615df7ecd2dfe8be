"""
History embeddings: initial data on [-delay, 0] for the delayed feedback.

A DDE needs a whole history function phi on [-tau, 0] (Section III).  The
paper compares basins through an embedding iota: R^dim -> C_tau with

(I1) iota(p)(0) = p, and
(I2) the solution is differentiable at t = 0.

For a linear history phi(s) = p + s m, (I2) asks that the history slope equal
the first control applied, which is the law evaluated on phi(-tau):

    m_x = A (p_x - tau m_x)  =>  m_x = (I + tau A)^{-1} A p_x,

with A the law for the sign pattern S assumed for Y(-tau)
(:func:`feedback.law_matrix`: u = -x + a [S, x]).  The slope of Y follows from
dY/dt = [u, x] at t = 0: m_Y = [m_x, p_x].  The construction uses nothing but
the pair's two brackets, so it holds for every Cartan pair: for sl(n) as for
so(n), (I1) holds by construction and (I2) exactly when sign(Y(-tau)) is the
assumed pattern (test_history.py checks both for so(3) and sl(3)).  For the planar system
with pattern + this is the paper's iota+ (mu+, nu+, xi+ = x0 nu+ - y0 mu+; ERRATA 5: the
z-slope is xi, printed as "nu t").  The embedding is self-consistent only
where sign(Y(-tau)) really is the assumed pattern: for y0 = 0 that is exactly
P+ for iota+ (see :func:`is_consistent`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .feedback import first_order_controls, law_gain

KINDS = ('constant', 'iota+', 'iota-', 'iota')


class History:
    """
    phi(s) for s in [-delay, 0], for a batch of members.

    Attributes
    ----------
    initial_states : ndarray, shape (batch, dim)
        phi(0).
    slope : ndarray, shape (batch, dim) or None
        For a linear history, phi(s) = initial_states + s * slope; None for a
        user callable.
    kind : str

    """

    def __init__(self, system, initial_states, kind: str, slope=None,
                 function: Callable | None = None):
        self.system = system
        self.initial_states = np.atleast_2d(np.asarray(initial_states, dtype=float))
        self.kind = kind
        self.slope = None if slope is None else np.asarray(slope, dtype=float)
        self._function = function

    @property
    def batch(self) -> int:
        return self.initial_states.shape[0]

    def __call__(self, s):
        """phi(s); ``s`` scalar gives (batch, dim), ``s`` of shape (k,) gives (k, batch, dim)."""
        s = np.asarray(s, dtype=float)
        if self._function is not None:
            if s.ndim == 0:
                return self._checked(self._function(float(s)))
            return np.stack([self._checked(self._function(float(si))) for si in s])
        return self.initial_states + s[..., None, None] * self.slope

    def _checked(self, value):
        value = np.broadcast_to(np.asarray(value, dtype=float), self.initial_states.shape)
        if not np.all(np.isfinite(value)):
            raise ValueError(f'history function returned non-finite values: {value}')
        return value


def iota_slope(system, initial_states, signs, alpha, delay, order='consistent'):
    """
    Slope of the derivative-consistent linear history under a sign pattern.

    (I2) asks the slope of x to be the first control applied, the law on
    phi(-tau) = p - tau m: that is the first-order delayed law
    (:func:`feedback.first_order_controls`).  The slope of Y is dY/dt at
    t = 0, [m_x, p_x].

    Parameters
    ----------
    system : CartanSystem
        The system of the loop.
    initial_states : array_like (batch, dim) or (dim,)
        phi(0) of every member.
    signs : array_like, shape (..., n_y)
        The sign pattern assumed for Y(-delay), entries +-1.
    alpha : float or array_like (batch,)
        Gain of the switching term, per member allowed.
    delay : float or array_like (batch,)
        The delay tau >= 0, per member allowed.
    order : {'consistent', 'printed'}
        Order of the law (:func:`feedback.law_gain`).

    """
    p = np.atleast_2d(np.asarray(initial_states, dtype=float))
    signs = np.broadcast_to(np.asarray(signs, dtype=float), p.shape[:-1] + (system.n_y,))
    gain = np.broadcast_to(law_gain(system, alpha, order), p.shape[:-1])
    px = p[..., :system.n_x]
    mx = first_order_controls(system, px, signs, gain, np.broadcast_to(delay, p.shape[:-1]))
    return np.concatenate([mx, system.pair.bracket(mx, px)], axis=-1)


def make_history(system, initial_states, kind='iota+', *, alpha=None, delay=None,
                 order='consistent', signs=None) -> History:
    """
    Build a history embedding for a batch of initial states.

    Parameters
    ----------
    system : CartanSystem
        The system of the loop.
    initial_states : array_like (batch, dim) or (dim,)
        phi(0) of every member.
    kind : {'constant', 'iota+', 'iota-', 'iota'} or callable
        ``'iota+'``/``'iota-'`` assume every entry of Y(-delay) is +/- (the
        paper's iota^+- for the planar system); ``'iota'`` uses ``signs`` if
        given, else the sign pattern of Y(0) (a zero entry counts as +).  A
        callable ``f(s) -> (batch, dim)`` is used as it is.
    alpha, delay : float or array_like (batch,), optional
        Needed for the iota embeddings (the slopes depend on both).
    order : {'consistent', 'printed'}
        Order of the law the iota slopes follow (:func:`feedback.law_gain`).
    signs : array_like, shape (..., n_y), optional
        The sign pattern of ``'iota'`` (entries +-1); default: that of Y(0).

    """
    system.check_state(np.atleast_2d(initial_states))
    p = np.atleast_2d(np.asarray(initial_states, dtype=float))
    if callable(kind):
        return History(system, p, 'callable', function=kind)
    if kind == 'constant':
        return History(system, p, kind, slope=np.zeros_like(p))
    if kind not in KINDS:
        raise ValueError(f'history must be one of {KINDS} or a callable, got {kind!r}')
    if alpha is None or delay is None:
        raise ValueError(f'history {kind!r} needs alpha and delay (its slopes depend on both)')
    if kind == 'iota+':
        pattern = np.ones(p.shape[:-1] + (system.n_y,))
    elif kind == 'iota-':
        pattern = -np.ones(p.shape[:-1] + (system.n_y,))
    elif signs is not None:
        pattern = np.asarray(signs, dtype=float)
    else:
        pattern = np.where(system.y_part(p) < 0, -1.0, 1.0)
    if not np.all(np.abs(pattern) == 1):
        raise ValueError(f'sign pattern entries must be +1 or -1, got {pattern}')
    slope = iota_slope(system, p, pattern, alpha, delay, order)
    h = History(system, p, kind, slope=slope)
    h.signs = np.broadcast_to(pattern, p.shape[:-1] + (system.n_y,)).copy()
    return h


def is_consistent(history: History, delay) -> np.ndarray:
    """Whether sign(Y(-delay)) equals the pattern the iota embedding assumed, per member."""
    signs = getattr(history, 'signs', None)
    if signs is None:
        return np.ones(history.batch, dtype=bool)
    tau = np.asarray(delay, dtype=float)
    past = history.initial_states - tau[..., None] * history.slope
    return np.all(np.sign(history.system.y_part(past)) == signs, axis=-1)
