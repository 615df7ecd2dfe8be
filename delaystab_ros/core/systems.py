"""The Lie-algebraic family of the paper (Section VI) and its planar and so(3) cases.

The family is

    dx/dt = u,    dY/dt = x u^T - u x^T,

with x, u in R^n and Y in so(n) (skew-symmetric).  A state is stored as one
flat vector ``[x_1..x_n, Y_12, Y_13, .., Y_1n, Y_23, .., Y_(n-1)n]``: x first,
then the strictly upper-triangular entries of Y row by row (1-based names).

* n = 2 is the nonholonomic (Brockett) integrator (eq:nh_integrator) in the
  paper's coordinates (x, y, z) with z = Y_12: dz/dt = x v - y u.
* n = 3 is the cross-product system dx/dt = u, dy/dt = x cross u with
  y = (Y_23, Y_31, Y_12) = (Y_23, -Y_13, Y_12), i.e. Y = -hat(y), where
  hat(y) w = y cross w.

All functions broadcast over leading batch axes: a state array has shape
``(..., dim)`` with ``dim = n + n (n - 1) / 2``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class LieSystem:
    """The system dx/dt = u, dY/dt = x u^T - u x^T on R^n x so(n).

    Parameters
    ----------
    n : int
        Dimension of x (n >= 2).
    """

    n: int
    _iu: tuple = field(init=False, repr=False, compare=False)
    _names: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if not isinstance(self.n, (int, np.integer)) or self.n < 2:
            raise ValueError(f'n must be an integer >= 2, got {self.n!r}')
        object.__setattr__(self, '_iu', tuple(np.triu_indices(int(self.n), k=1)))
        # Built once: the nodes name every message they send and check every one
        # they take.
        if self.n == 2:
            names = (('x', 'y', 'z'), ('u', 'v'))
        else:
            xs = tuple(f'x{i + 1}' for i in range(self.n))
            ys = tuple(f'Y{i + 1}{j + 1}' for i, j in zip(*self._iu))
            names = (xs + ys, tuple(f'u{i + 1}' for i in range(self.n)))
        object.__setattr__(self, '_names', names)

    @property
    def n_y(self) -> int:
        """Number of independent entries of Y (n (n - 1) / 2)."""
        return self.n * (self.n - 1) // 2

    @property
    def dim(self) -> int:
        """Length of the flat state vector."""
        return self.n + self.n_y

    @property
    def name(self) -> str:
        return {2: 'planar', 3: 'so3'}.get(self.n, f'so{self.n}')

    @property
    def component_names(self) -> list[str]:
        """Names of the flat state components (the paper's for n = 2)."""
        return list(self._names[0])

    @property
    def control_names(self) -> list[str]:
        return list(self._names[1])

    @property
    def upper_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices (0-based) of the stored entries of Y."""
        return self._iu

    def split(self, state):
        """Return ``(x, Y)`` with shapes ``(..., n)`` and ``(..., n, n)``."""
        state = np.asarray(state, dtype=float)
        self._check(state)
        x = state[..., :self.n]
        Y = np.zeros(state.shape[:-1] + (self.n, self.n))
        i, j = self._iu
        Y[..., i, j] = state[..., self.n:]
        Y[..., j, i] = -state[..., self.n:]
        return x, Y

    def join(self, x, Y):
        """Inverse of :meth:`split`."""
        x = np.asarray(x, dtype=float)
        Y = np.asarray(Y, dtype=float)
        i, j = self._iu
        return np.concatenate([x, Y[..., i, j]], axis=-1)

    def x_part(self, state):
        return np.asarray(state)[..., :self.n]

    def y_part(self, state):
        """The stored upper-triangular entries of Y, shape ``(..., n_y)``."""
        return np.asarray(state)[..., self.n:]

    def rhs(self, state, u):
        """Time derivative of the state under control ``u`` (shape ``(..., n)``)."""
        state = np.asarray(state, dtype=float)
        u = np.asarray(u, dtype=float)
        x = state[..., :self.n]
        i, j = self._iu
        dY = x[..., i] * u[..., j] - u[..., i] * x[..., j]
        return np.concatenate([u, dY], axis=-1)

    def step_held(self, state, u, h):
        """Exact flow over a time ``h`` under a control held constant.

        Under a constant u, x is linear in time and
        (x + s u) u^T - u (x + s u)^T = x u^T - u x^T, so dY/dt is constant
        over the step: an explicit Euler step is the exact solution.
        """
        state = np.asarray(state, dtype=float)
        u = np.asarray(u, dtype=float)
        # A per-member step (shape (...,)) broadcasts over the state components.
        hb = np.asarray(h, dtype=float)[..., None]
        n, (i, j) = self.n, self._iu
        x = state[..., :n]
        out = np.empty(np.broadcast_shapes(state.shape, u.shape[:-1] + (self.dim,)))
        # Written into one buffer: this runs once per step in the plant node.
        np.add(x, hb * u, out=out[..., :n])
        np.add(state[..., n:], hb * (x[..., i] * u[..., j] - u[..., i] * x[..., j]),
               out=out[..., n:])
        return out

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


def planar() -> LieSystem:
    """The nonholonomic integrator (eq:nh_integrator), state (x, y, z)."""
    return LieSystem(2)


def so3() -> LieSystem:
    """The so(3) cross-product system of Section VI-A."""
    return LieSystem(3)


def system_from_name(name: str, n: int | None = None) -> LieSystem:
    """``'planar'``, ``'so3'`` or ``'son'``/``'so<n>'`` (with ``n``) to a LieSystem."""
    key = str(name).strip().lower()
    if key in ('planar', 'nh', 'nonholonomic', 'so2'):
        return LieSystem(2)
    if key == 'so3':
        return LieSystem(3)
    if key == 'son':
        if n is None:
            raise ValueError("system 'son' needs the dimension n")
        return LieSystem(int(n))
    if key.startswith('so') and key[2:].isdigit():
        return LieSystem(int(key[2:]))
    raise ValueError(f"unknown system {name!r}: expected 'planar', 'so3' or 'son' (with n)")


def hat(y):
    """The so(3) hat map: ``hat(y) @ w == cross(y, w)``."""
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
