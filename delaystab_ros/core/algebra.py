"""
Cartan pairs g = h + m: the algebra of the paper's Section VI (eq:genLie).

The systems of the paper all have the form

    dx/dt = u,    dY/dt = [u, x],    x, u in m,  Y in h,

for a Lie algebra with Cartan decomposition g = h + m ([h, h] in h,
[h, m] in m, [m, m] in h).  A :class:`CartanPair` is that algebra given once,
in coordinates: a basis of m (the components of x and u) and of h (the
components of Y), the bracket m x m -> h and the action of h on m, both as
lists of structure constants.  Everything else -- the system, the feedback
law, the history embeddings, the first-order theory and every engine -- is
written against these two operations, so a new algebra is a new instance
here and nothing else.

Instances
---------
:func:`so_pair` (n)
    h = so(n) (skew n x n, coordinates the upper entries Y_ij, i < j),
    m = R^n, [u, x] = x u^T - u x^T, [Y, x] = Y x: so(n) + R^n = so(n + 1)
    (Section VI).  n = 2 is the nonholonomic integrator (z = Y_12), n = 3 the
    cross-product system.
:func:`sl_pair` (n)
    h = so(n), m = sym_0(n) (traceless symmetric), both brackets the matrix
    commutator (eq:sl(n)).  The basis of m is orthonormal for the Frobenius
    product and, for n = 2, is the paper's identification
    X = (x D + y O) with D = diag(1, -1)/sqrt 2, O = -(E_12 + E_21)/sqrt 2,
    so that sl(2) in these coordinates is the planar integrator exactly.

The law's gain
--------------
The feedback law is u = -x + alpha g [sign(Y), x] (:mod:`.feedback`) with a
gain g that belongs to the pair (``switch_gain``).  For so(n) g = 1, the
paper's planar and so(3) laws.  For sl(n) g = -1/2: the sign because m is of
non-compact type (symmetric, tr(M^2) > 0), which reverses
<d/dt Y, sign(Y)> compared with the compact so(n + 1); the 1/2 because
ad(E_12 - E_21) has norm 2 on sym_0(2) in the basis above and norm 1 on R^2.
With it, sl(2) gives the paper's planar controls exactly (test_algebra.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True, eq=False)
class CartanPair:
    """
    g = h + m in coordinates.

    Attributes
    ----------
    name : str
        'so<n>' or 'sl<n>'.
    n : int
        The matrix size of the family.
    m_names, h_names, u_names : tuple of str
        Names of the components of x, of Y and of u.
    bracket_terms : tuple
        For each component k of h, the terms ``(c, a, b)`` of
        [u, x]_k = sum c x_a u_b, in evaluation order.
    action_terms : tuple
        The terms ``(out, k, b, c)`` of [Y, x]_out += c Y_k x_b, in
        accumulation order.
    switch_gain : float
        g of the law u = -x + alpha g [sign(Y), x] (module docstring).
    m_basis, h_basis : ndarray
        The basis matrices (dim_m, N, N) and (dim_h, N, N) the coordinates
        refer to (N = n for sl(n), n + 1 for so(n)); for tests and plots.

    """

    name: str
    n: int
    m_names: tuple
    h_names: tuple
    u_names: tuple
    bracket_terms: tuple
    action_terms: tuple
    switch_gain: float
    m_basis: np.ndarray
    h_basis: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, '_kernels', {})

    def __reduce__(self):
        # Pickled by name (a worker process builds or finds its own, kernels and all):
        # compiled kernels are functions made at run time and do not pickle.
        return (so_pair if self.name.startswith('so') else sl_pair, (self.n,))

    @property
    def dim_m(self) -> int:
        return len(self.m_names)

    @property
    def dim_h(self) -> int:
        return len(self.h_names)

    def bracket(self, u, x, axis=-1, out=None):
        """
        [u, x] in h, components along ``axis`` (of ``u``, ``x`` and the result).

        Parameters
        ----------
        u, x : ndarray
            Elements of m, component axis ``axis`` (-1 or -2); they broadcast.
        axis : int
            The component axis of ``u``, ``x`` and the result.
        out : ndarray, optional
            Written in place (components along ``axis``).

        """
        return self._kernel('bracket', axis)(np.asarray(u, dtype=float),
                                             np.asarray(x, dtype=float), out)

    def add_action(self, out, Y, x, axis=-1):
        """
        Accumulate out += [Y, x]; ``Y`` has its components last, ``x`` and ``out`` along ``axis``.

        Accumulating into ``out`` (instead of returning [Y, x]) lets the law
        u = -x + g [S, x] be one pass over the terms, in the same floating
        point order in every engine.
        """
        self._kernel('action', axis)(out, np.asarray(Y, dtype=float), x)
        return out

    def _kernel(self, which, axis):
        """Return the compiled loop over the terms (:func:`_compile`), built once per axis."""
        key = (which, axis)
        kernel = self._kernels.get(key)
        if kernel is None:
            kernel = self._kernels[key] = _compile(self, which, axis)
        return kernel

    def action(self, Y, x, axis=-1):
        """[Y, x] in m (components of ``Y`` last, of ``x`` along ``axis``)."""
        x = np.asarray(x, dtype=float)
        Y = np.asarray(Y, dtype=float)
        shape = np.broadcast_shapes(x.shape, _as_m_shape(Y.shape[:-1], x, axis))
        return self.add_action(np.zeros(shape), Y, x, axis)

    def action_matrix(self, Y):
        """Return the matrix of x -> [Y, x], shape ``Y.shape[:-1] + (dim_m, dim_m)``."""
        Y = np.asarray(Y, dtype=float)
        A = np.zeros(Y.shape[:-1] + (self.dim_m, self.dim_m))
        for o, k, b, c in self.action_terms:
            A[..., o, b] += c * Y[..., k]
        return A

    # Matrices (tests, plots): the coordinates in the basis and back.
    def m_matrix(self, x):
        """Return x as a matrix of g, shape ``x.shape[:-1] + (N, N)``."""
        return np.tensordot(np.asarray(x, dtype=float), self.m_basis, axes=(-1, 0))

    def h_matrix(self, Y):
        return np.tensordot(np.asarray(Y, dtype=float), self.h_basis, axes=(-1, 0))


def _compile(pair, which, axis):
    """
    Write the loop over the structure constants out as straight-line numpy code.

    One statement per term, with plain integer indices: the same floating point
    operations, in the same order, as a loop over the terms, without a Python
    loop or a fancy-indexed gather per call (the plant and the controller call
    these once per step).
    """
    if axis not in (-1, -2):
        raise ValueError(f'component axis must be -1 or -2, got {axis}')
    tail = '' if axis == -1 else ', :'
    col = '' if axis == -1 else ', None'
    lines = []
    if which == 'bracket':
        lines.append('def kernel(u, x, out):')
        for k, terms in enumerate(pair.bracket_terms):
            expr = ''
            for c, a, b in terms:
                p = f'(x[..., {a}{tail}] * u[..., {b}{tail}])'
                if not expr:
                    expr = p if c == 1 else (f'-{p}' if c == -1 else f'{c!r} * {p}')
                else:
                    expr += f' + {p}' if c == 1 else (f' - {p}' if c == -1 else f' + {c!r} * {p}')
            lines.append(f'    e{k} = {expr or "0.0 * x[..., 0" + tail + "]"}')
        shape = ('e0.shape + (%d,)' if axis == -1 else 'e0.shape[:-1] + (%d, e0.shape[-1])')
        lines.append('    if out is None:')
        lines.append(f'        out = empty({shape % pair.dim_h})')
        lines += [f'    out[..., {k}{tail}] = e{k}' for k in range(pair.dim_h)]
        lines.append('    return out')
    else:
        lines.append('def kernel(out, Y, x):')
        for o, k, b, c in pair.action_terms:
            y = f'Y[..., {k}{col}]'
            if c == 1:
                lines.append(f'    out[..., {o}{tail}] += {y} * x[..., {b}{tail}]')
            elif c == -1:
                lines.append(f'    out[..., {o}{tail}] -= {y} * x[..., {b}{tail}]')
            else:
                lines.append(f'    out[..., {o}{tail}] += ({c!r} * {y}) * x[..., {b}{tail}]')
        lines.append('    return out')
    namespace = {'empty': np.empty}
    exec(compile('\n'.join(lines) + '\n', f'<{pair.name} {which} axis {axis}>', 'exec'),
         namespace)
    return namespace['kernel']


def _as_m_shape(batch, x, axis):
    shape = list(batch) + [1] * (-axis)
    shape[axis] = x.shape[axis]
    return tuple(shape)


# --------------------------------------------------------------------------
# Structure constants from basis matrices
# --------------------------------------------------------------------------

# Every structure constant of these bases is +-sqrt(q / L) with q an integer: the
# normalisations are 1/sqrt 2 and 1/sqrt(k (k + 1)), k < N_MAX.
_SNAP_DENOMINATOR = int(np.lcm.reduce([4] + [2 * k * (k + 1) for k in range(1, 32)]))


def _snap(c):
    """
    Remove the basis' rounding from structure constants, which are +-sqrt(rational).

    The sl(2) constants come out as 0.9999999999999998 from the 1/sqrt 2
    normalisations; snapped, sl(2) in the paper's coordinates is the planar
    integrator to the last bit.  A value is replaced only by a snapped one
    within 1e-12 of it, so the snap can never change a constant.
    """
    c = np.asarray(c, dtype=float)
    snapped = np.sign(c) * np.sqrt(np.round(c * c * _SNAP_DENOMINATOR) / _SNAP_DENOMINATOR)
    out = np.where(np.abs(snapped - c) <= 1e-12 * np.abs(c), snapped, c)
    return np.where(np.abs(c) < 1e-12, 0.0, out)


def _terms_from_bases(m_basis, h_basis, h_coord, m_coord):
    """Bracket and action terms: [B_b, B_a] in h and [H_k, B_b] in m, as term lists."""
    def commutators(A, B):           # [A_i, B_j] for every i, j: (i, j, N, N)
        return np.einsum('ail,bld->abid', A, B) - np.einsum('bil,ald->abid', B, A)
    C = _snap(h_coord(commutators(m_basis, m_basis)))     # C[b, a, k]: [B_b, B_a]_k
    bracket = tuple(tuple((float(C[b, a, k]), a, b) for a in range(len(m_basis))
                          for b in range(len(m_basis)) if C[b, a, k])
                    for k in range(len(h_basis)))
    D = _snap(m_coord(commutators(h_basis, m_basis)))     # D[k, b, o]: [H_k, B_b]_o
    action = tuple((o, k, b, float(D[k, b, o])) for k, b, o in zip(*np.nonzero(D)))
    return bracket, action


def _upper(n):
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


@lru_cache(maxsize=None)
def so_pair(n: int) -> CartanPair:
    """so(n) + R^n = so(n + 1) (Section VI): [u, x] = x u^T - u x^T, [Y, x] = Y x."""
    n = _check_n(n, 2)
    up = _upper(n)
    # Written directly (not from bases): x_i u_j - u_i x_j is the form the
    # engines were validated in, and its two terms are exact for +-1.
    bracket = tuple(((1.0, i, j), (-1.0, j, i)) for i, j in up)
    action = tuple(t for k, (i, j) in enumerate(up) for t in ((i, k, j, 1.0), (j, k, i, -1.0)))
    N = n + 1
    m_basis = np.zeros((n, N, N))
    for i in range(n):                      # [[0, -x^T], [x, 0]]
        m_basis[i, i + 1, 0], m_basis[i, 0, i + 1] = 1.0, -1.0
    h_basis = np.zeros((len(up), N, N))
    for k, (i, j) in enumerate(up):         # [[0, 0], [0, Y]]
        h_basis[k, i + 1, j + 1], h_basis[k, j + 1, i + 1] = 1.0, -1.0
    return CartanPair(f'so{n}', n, *pair_names('so', n), bracket, action, 1.0, m_basis,
                      h_basis)


@lru_cache(maxsize=None)
def sl_pair(n: int) -> CartanPair:
    """sl(n) = so(n) + sym_0(n) (eq:sl(n)): both brackets the matrix commutator."""
    n = _check_n(n, 2)
    up = _upper(n)
    basis = []
    for k in range(1, n):                   # traceless diagonal, orthonormal
        d = np.zeros(n)
        d[:k], d[k] = 1.0, -float(k)
        basis.append(np.diag(d) / np.sqrt(k * (k + 1)))
    for i, j in up:                         # -(E_ij + E_ji)/sqrt 2: the paper's sign for n = 2
        o = np.zeros((n, n))
        o[i, j] = o[j, i] = -1.0 / np.sqrt(2.0)
        basis.append(o)
    m_basis = np.array(basis)
    h_basis = np.zeros((len(up), n, n))
    for k, (i, j) in enumerate(up):
        h_basis[k, i, j], h_basis[k, j, i] = 1.0, -1.0
    iu = tuple(np.array(up).T) if up else ((), ())

    def h_coord(M):
        return M[..., iu[0], iu[1]]

    def m_coord(M):
        return np.einsum('kij,...ij->...k', m_basis, M)

    bracket, action = _terms_from_bases(m_basis, h_basis, h_coord, m_coord)
    return CartanPair(f'sl{n}', n, *pair_names('sl', n), bracket, action, -0.5, m_basis,
                      h_basis)


def pair_names(family, n):
    """
    Return the names of x, Y and u for ``family`` 'so' or 'sl' and n, without building the pair.

    The planar names for n = 2 (sl(2) is the planar integrator); the nodes tell
    the systems apart by these names, so they are cheap to make for any n.
    """
    n = _check_n(n, 2)
    up = _upper(n)
    if n == 2:
        return ('x', 'y'), ('z',), ('u', 'v')
    h_names = tuple(f'Y{i + 1}{j + 1}' for i, j in up)
    if family == 'so':
        return (tuple(f'x{i + 1}' for i in range(n)), h_names,
                tuple(f'u{i + 1}' for i in range(n)))
    if family != 'sl':
        raise ValueError(f"family must be 'so' or 'sl', got {family!r}")
    m_names = tuple(f'd{k}' for k in range(1, n)) + tuple(f'X{i + 1}{j + 1}' for i, j in up)
    return m_names, h_names, tuple('U' + s[1:] if s.startswith('X') else 'u' + s
                                   for s in m_names)


N_MAX = 16   # so(n) and sl(n) for n up to this (sl(16): 255 components)


def _check_n(n, low):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not low <= n <= N_MAX:
        raise ValueError(f'n must be an integer from {low} to {N_MAX}, got {n!r}')
    return int(n)
