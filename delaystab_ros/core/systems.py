"""
The control systems of the paper: dx/dt = u, dY/dt = [u, x] on a Cartan pair.

A :class:`CartanSystem` is the system (eq:genLie) on one
:class:`~delaystab_ros.core.algebra.CartanPair`.  A state is stored as one
flat vector ``[x_1..x_m, Y_1..Y_h]``: the coordinates of x in m first, then
those of Y in h (for so(n) and sl(n): the upper entries Y_12, Y_13, ..,
Y_(n-1)n of the skew matrix, row by row).

* ``planar`` (so(2)) is the nonholonomic (Brockett) integrator
  (eq:nh_integrator) in the paper's coordinates (x, y, z), z = Y_12:
  dz/dt = x v - y u.
* ``so3`` is the cross-product system dx/dt = u, dy/dt = x cross u with
  y = (Y_23, Y_31, Y_12) = (Y_23, -Y_13, Y_12), i.e. Y = -hat(y).
* ``son`` is the so(n) family of Section VI, ``sln`` the sl(n) system
  (eq:sl(n)); sl(2) is the planar integrator (test_systems.py).

All functions broadcast over leading batch axes: a state array has shape
``(..., dim)`` with ``dim = dim_m + dim_h``.  :data:`SYSTEMS` is the one
registry of system names (the CLI's and the nodes' choices come from it).
"""
from __future__ import annotations

import numpy as np

from .algebra import CartanPair, pair_names, sl_pair, so_pair


def running_sum(a):
    """
    Replace ``a`` by its running sums along axis 0, in place: row i becomes a[0] + .. + a[i].

    Added in sequence, row after row: bitwise ``np.add.accumulate(a, axis=0)``.  A
    row loop when the rows are long (an ensemble: accumulate walks each column
    down the rows, across the cache), accumulate itself when they are short.
    """
    if a[0].size >= 256:
        for i in range(1, len(a)):
            np.add(a[i - 1], a[i], out=a[i])
    else:
        np.add.accumulate(a, axis=0, out=a)
    return a


class CartanSystem:
    """
    The system dx/dt = u, dY/dt = [u, x] on a Cartan pair.

    Parameters
    ----------
    pair : CartanPair

    """

    def __init__(self, pair: CartanPair):
        self.pair = pair
        self.n = pair.n
        self.n_x = pair.dim_m
        self.n_y = pair.dim_h
        self.dim = self.n_x + self.n_y
        # Built once: the nodes name every message they send and check every one
        # they take.
        self._component_names = tuple(pair.m_names + pair.h_names)
        self._control_names = tuple(pair.u_names)
        self.name = 'planar' if pair.name == 'so2' else pair.name

    def __eq__(self, other):
        return isinstance(other, CartanSystem) and other.pair.name == self.pair.name

    def __hash__(self):
        return hash(self.pair.name)

    def __repr__(self):
        return f'CartanSystem({self.pair.name})'

    @property
    def family(self) -> str:
        """Return the registry name of the system ('planar', 'so3', 'son', 'sln')."""
        if self.name in ('planar', 'so3'):
            return self.name
        return self.pair.name[:2] + 'n'

    @property
    def component_names(self) -> list[str]:
        """Names of the flat state components (the paper's for the planar system)."""
        return list(self._component_names)

    @property
    def control_names(self) -> list[str]:
        return list(self._control_names)

    def split(self, state):
        """
        ``(x, Y)``: x's coordinates ``(..., n_x)`` and Y as a skew ``(..., n, n)`` matrix.

        Both families store Y by its upper entries Y_ij (i < j) of an n x n
        skew matrix; x is R^n for so(n) and the coordinates of X for sl(n)
        (``pair.m_matrix`` gives X itself).
        """
        state = np.asarray(state, dtype=float)
        self._check(state)
        i, j = np.triu_indices(self.n, k=1)
        Y = np.zeros(state.shape[:-1] + (self.n, self.n))
        Y[..., i, j] = state[..., self.n_x:]
        Y[..., j, i] = -state[..., self.n_x:]
        return state[..., :self.n_x], Y

    def x_part(self, state):
        return np.asarray(state)[..., :self.n_x]

    def y_part(self, state):
        """Return the coordinates of Y, shape ``(..., n_y)``."""
        return np.asarray(state)[..., self.n_x:]

    def rhs(self, state, u):
        """Time derivative of the state under control ``u`` (shape ``(..., n_x)``)."""
        state = np.asarray(state, dtype=float)
        u = np.asarray(u, dtype=float)
        return np.concatenate([u, self.pair.bracket(u, state[..., :self.n_x])], axis=-1)

    def step_held(self, state, u, h):
        """
        Exact flow over a time ``h`` under a control held constant.

        Under a constant u, x is linear in time and [u, x + s u] = [u, x]
        (the bracket is bilinear and [u, u] = 0), so dY/dt is constant over the
        step: an explicit Euler step is the exact solution.
        """
        state = np.asarray(state, dtype=float)
        u = np.asarray(u, dtype=float)
        # A per-member step (shape (...,)) broadcasts over the state components.
        hb = np.asarray(h, dtype=float)[..., None]
        n = self.n_x
        x = state[..., :n]
        out = np.empty(np.broadcast_shapes(state.shape, u.shape[:-1] + (self.dim,)))
        # Written into one buffer: this runs once per step in the plant node.
        np.add(x, hb * u, out=out[..., :n])
        np.add(state[..., n:], hb * self.pair.bracket(u, x), out=out[..., n:])
        return out

    def step_held_block(self, state, controls, h):
        """
        Return the states after each of ``b`` steps of held controls, in O(1) numpy calls.

        Parameters
        ----------
        state : ndarray (..., dim)
            The state before the first step.
        controls : ndarray (b, ..., n_x)
            The control held over each step, in order.
        h : float
            The step.

        Returns
        -------
        ndarray (b, ..., dim)
            State after step 1, .., b.

        Notes
        -----
        x and Y advance by running sums of the exact increments h u_j and
        h [u_j, x_j] (:func:`running_sum`), added in sequence starting from the
        state itself, so every float operation is the one :meth:`step_held`
        does step by step: the result is bitwise the same at every block size.

        """
        state = np.asarray(state, dtype=float)
        u = np.asarray(controls, dtype=float)
        b, n = u.shape[0], self.n_x
        lead = np.broadcast_shapes(state.shape[:-1], u.shape[1:-1])
        # x and Y apart, each contiguous: running sums over strided views are ~20x slower.
        x = np.empty((b + 1,) + lead + (n,))
        x[0] = state[..., :n]
        np.multiply(h, u, out=x[1:])
        running_sum(x)
        Y = np.empty((b + 1,) + lead + (self.n_y,))
        Y[0] = state[..., n:]
        np.multiply(h, self.pair.bracket(u, x[:-1]), out=Y[1:])
        running_sum(Y)
        return np.concatenate([x[1:], Y[1:]], axis=-1)

    def norm(self, state):
        """Euclidean norm of the flat state (the paper's ||T_t(phi)|| at one time)."""
        return np.linalg.norm(np.asarray(state, dtype=float), axis=-1)

    def check_state(self, state):
        """Validate a state array; raise ValueError with a reason otherwise."""
        state = np.asarray(state, dtype=float)
        self._check(state)
        if not np.all(np.isfinite(state)):
            raise ValueError('state contains NaN or infinite values')
        return state

    def _check(self, state):
        if state.shape[-1:] != (self.dim,):
            raise ValueError(
                f'{self.name} state must have length {self.dim} '
                f'({", ".join(self.component_names)}), got shape {state.shape}')


# name -> (pair builder, n fixed by the name or None, what it is)
SYSTEMS = {
    'planar': (so_pair, 2, 'the nonholonomic integrator (x, y, z)'),
    'so3': (so_pair, 3, 'the so(3) cross-product system'),
    'son': (so_pair, None, 'the so(n) family of Section VI, with n'),
    'sln': (sl_pair, None, 'the sl(n) system (eq:sl(n)), with n'),
}
N_RANGE = (2, 16)


def system_key(name: str, n: int | None = None):
    """
    Return ``(family, n)`` of a system name, checked but not built (cheap for any input).

    ``family`` is 'so' or 'sl'.  The names systems report (``'so4'``, ``'sl3'``)
    carry their n, which must then agree with ``n`` when that is given too;
    ValueError otherwise, and for an n outside :data:`N_RANGE`.  A registry
    name with its own n ('planar', 'so3') ignores ``n``, as the plant does.
    """
    key = str(name).strip().lower()[:16]
    if key == 'so2':
        key = 'planar'
    if key not in SYSTEMS and key[:2] in ('so', 'sl') and key[2:].isdigit():
        named = int(key[2:])
        if n is not None and int(n) != named:
            raise ValueError(f'system {name!r} has n = {named}, not {n!r}')
        n, key = named, key[:2] + 'n'
    if key not in SYSTEMS:
        raise ValueError(f"unknown system {name!r}: expected one of {', '.join(SYSTEMS)}")
    build, fixed, _ = SYSTEMS[key]
    if fixed is not None:
        return 'so', fixed
    if n is None:
        raise ValueError(f'system {key!r} needs the dimension n')
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or \
            not N_RANGE[0] <= n <= N_RANGE[1]:
        raise ValueError(f'system {key!r}: n must be an integer from {N_RANGE[0]} to '
                         f'{N_RANGE[1]}, got {n!r}')
    return key[:2], int(n)


def make_system(name: str, n: int | None = None) -> CartanSystem:
    """
    Return a system by its registry name (:data:`SYSTEMS`) and, for 'son'/'sln', n.

    Also accepted: the names systems report (``'so4'``, ``'sl3'``) and 'so2'.
    """
    family, n = system_key(name, n)
    return CartanSystem(so_pair(n) if family == 'so' else sl_pair(n))


def component_names(name: str, n: int | None = None) -> list:
    """Return the state's component names of a system without building it (cheap)."""
    m_names, h_names, _ = pair_names(*system_key(name, n))
    return list(m_names + h_names)


def system_from_config(cfg) -> CartanSystem:
    """Return the system a run's start event (or run.json) names: its 'system' and 'n'."""
    return make_system(cfg['system'], int(cfg['n']))


def planar() -> CartanSystem:
    """Return the nonholonomic integrator (eq:nh_integrator), state (x, y, z)."""
    return CartanSystem(so_pair(2))


def so3() -> CartanSystem:
    """Return the so(3) cross-product system of Section VI-A."""
    return CartanSystem(so_pair(3))


def son(n: int) -> CartanSystem:
    """Return the so(n) family: x in R^n, Y in so(n)."""
    return CartanSystem(so_pair(n))


def sln(n: int) -> CartanSystem:
    """Return the sl(n) system: X traceless symmetric, Y in so(n)."""
    return CartanSystem(sl_pair(n))


def hat(y):
    """
    Return the so(3) hat map of y.

    ``hat(y) @ w == cross(y, w)``.
    """
    y = np.asarray(y, dtype=float)
    Z = np.zeros(y.shape[:-1] + (3, 3))
    Z[..., 0, 1], Z[..., 0, 2] = -y[..., 2], y[..., 1]
    Z[..., 1, 0], Z[..., 1, 2] = y[..., 2], -y[..., 0]
    Z[..., 2, 0], Z[..., 2, 1] = -y[..., 1], y[..., 0]
    return Z


def so3_to_state(x, y):
    """Paper coordinates (x, y in R^3, dy/dt = x cross u) to the flat so(3) state."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    # Y = -hat(y): Y_12 = y_3, Y_13 = -y_2, Y_23 = y_1.
    return np.concatenate([x, np.stack([y[..., 2], -y[..., 1], y[..., 0]], axis=-1)], axis=-1)


def state_to_so3(state):
    """Flat so(3) state to the paper's ``(x, y)``."""
    state = np.asarray(state, dtype=float)
    x = state[..., :3]
    Y12, Y13, Y23 = state[..., 3], state[..., 4], state[..., 5]
    return x, np.stack([Y23, -Y13, Y12], axis=-1)
