"""
The continuous reference engine for the delayed feedback DDE.

Solves, for a whole batch of members at once,

    dx/dt = u(t),   dY/dt = [u, x],   u(t) = feedback(state(t - tau)),

(eq:delayed_feedback_dynamics for n = 2, Section VI for so(n)) with a history
phi on [-tau, 0].  The interface mirrors ``scipy.integrate.solve_ivp``.

Method (method of steps on a grid aligned with the delay)
----------------------------------------------------------
The grid is uniform, h = tau / m (m = ``steps_per_delay``), so the delayed
argument of step k, [t_k - tau, t_{k+1} - tau], is exactly step k - m, and the
breakpoints that t = 0 propagates (t = tau, 2 tau, ...) are grid points.

On every step each member's solution is a piecewise polynomial: pieces split
at internal breakpoints, each piece stored as its values at the q + 1
Chebyshev-Lobatto nodes (degree q = ``degree``) for every state component, so
neighbouring pieces share their end values.

Because u(t) depends ONLY on the past, no implicit solve is needed:

* on a piece where sign(Y(t - tau)) = S is constant,
  u(t) = (a S - I) x(t - tau) is exactly the stored past polynomial mapped
  forward (degree q);
* x(t) = x(t_a) + int u is integrated exactly (Chebyshev antiderivative);
* Y(t) = Y(t_a) + int [u, x]: the integrand has degree 2q + 1 and is
  integrated exactly by interpolation on 2q + 2 Chebyshev-Lobatto nodes.

So the values at a piece's nodes are exact given the past; the only error is
storing x (degree q + 1) and Y (degree 2q + 2) as degree-q polynomials,
O(h^(q+1)) per piece.  It feeds into the future only through u (integrated,
one factor h) and through the located switching times, so the global error is
O(h^(q+1)): the claimed order is ``degree + 1`` (checked in test_dde.py).

One delay interval per pass
---------------------------
The m steps of [j tau, (j + 1) tau) depend only on the interval before, so
they are computed together, with all members: one row per (member, step),
pieces padded per row with zero-length pieces, every operator one matrix
product over all rows and pieces.  The start of a piece is the only thing it
takes from the pieces before it in the same interval, and it enters linearly
(x increments do not depend on it; Y increments only through [X, x(t_a)]),
so running sums over a member's pieces replace the loop over steps.  A piece
that is a past piece shifted by tau (its edges continue two consecutive past
edges: almost every piece) takes the stored node values and midpoint sign
directly; only pieces split by a new zero or spanning a dropped breakpoint
are evaluated from the past polynomials.  A large batch runs in member chunks
(``CHUNK_ROWS`` rows) whose arrays stay in cache.

Switches at their true times
----------------------------
sign(Y(t - tau)) jumps at every zero of an entry of Y in the past.  After an
interval is computed, each entry of Y on each of its pieces is sampled at
2q + 3 Chebyshev points; a sign change between neighbouring samples brackets
a zero.  Newton from the secant through the two samples, two steps, reaches
rounding (Y is nearly linear across a sample gap); a root whose predicted
next correction |f''/(2 f')| dx^2 exceeds 2 ulp (in s, relative to the piece
length) or that left the bracket is redone by safeguarded Newton (bisection
whenever Newton leaves the bracket).  The zero time t0 splits the piece of
step k + m at t0 + tau (generation 0: u jumps, x has a kink).  A kink at
generation g is a jump in the (g+1)-th derivative of x; it is propagated one
delay later as generation g + 1 and dropped after ``breakpoint_generations``
(default q) generations, when its effect is below the order of the method
anyway.

Numerical traps (ERRATA "Numerical traps")
------------------------------------------
z scales like r^2 (Y like |x|^2), so nothing here compares z with an
absolute tolerance: a zero crossing is a SIGN CHANGE of the stored
polynomial, the sign on a piece is the sign of the polynomial at the piece's
midpoint, and Newton stops on a step size in the local variable (relative to
the piece length), not on |z|.  Late switching times, when r(t)^2 is 1e-12
or smaller, are therefore located as accurately as early ones.  Two zeros
closer than the sample spacing (about h / (2q) apart, a near-tangency of Y
with 0) are not resolved; their effect on u lasts less than that spacing.  A
zero exactly on a grid point (z0 = 0) is found from the exact zero of Y(t_k)
and the signs just before and after it; the integration operators are exact
at s = -1, so such a zero is not also seen as a rounding-sized sign change.

Accuracy controls and cost
--------------------------
``steps_per_delay`` (m, step h = tau / m; default: the smallest m with
h <= 0.0125) and ``degree`` (q, default 5, order 6).  There is no adaptive
error control: the error is set by (h, q) and is measured, not estimated.
Measured for alpha = 1, tau = 0.1, (x0, y0, z0) = (1, 0, 0.3) (about 20
switches by t = 5), sup over a dense t_eval against m = 32, q = 7: about
1e-15 with the defaults (test_dde.py asserts < 1e-10); with q = 2 the error
falls at order 3.1 (m = 4, 8, 16).  Values at grid points are often more
accurate than the dense output in between (superconvergence at the nodes);
the order is claimed for the dense output.  An independent adaptive solver
(jitcdde, rtol 1e-12) agrees to 6e-13 on that run.

The cost is one pass per delay interval (t_final / tau passes), vectorised
over members, steps and pieces.  In numpy a pass is a fixed number (about a
hundred) of small array operations, so for one member it costs about 0.15 ms
whatever m and q are: the per-call overhead, not the arithmetic.  The
compiled pass (:mod:`.dde_kernel`, numba; used when numba is installed,
``USE_KERNEL``) does the same pass -- the interval, its zeros and the
breakpoints it hands on -- as loops in one call, about 25 us for one member.
It agrees with the numpy path to rounding, not to the last bit (its products
sum in index order; test_dde.py checks the agreement), and the numpy path
stays the reference (``USE_KERNEL = False`` selects it; so does a law
patched in :func:`feedback.switching_law`, since the compiled pass carries a
copy of the law, checked to the last bit against it).  One trajectory of the
run above to t = 20 (200 passes, 82 switches) takes about 5 ms compiled and
30 ms in numpy (the loop over steps it replaced took 0.45 s), against 25 ms
for jitcdde at rtol 1e-10 and 55 ms at rtol 1e-12 (compiled C; same run,
benchmarks/bench_engine.py), with errors 7e-16 against 8e-11 and 5e-13.  A
batch shares the passes: about 0.3 ms per trajectory to t = 5 from 1000
members up compiled (0.6 ms in numpy).  numba compiles the pass once per
install (about 9 s, cached next to the module); a later process loads it in
about 0.3 s.  Small delays still mean many passes (tau = 0.001 is m = 1 and
20000 passes to t = 20).

tau = 0
-------
For the planar system the undelayed law is a Filippov system with a sliding
mode on z = 0, solved in closed form: w = x + i y, sigma = sign(z0),

    w(t) = w0 exp(-(1 + i alpha sigma) t),
    z(t) = z0 - sigma alpha V0 (1 - exp(-2 t)) / 2,

until z reaches 0 (if |z0| < alpha V0 / 2, at t* = -ln(1 - 2|z0|/(alpha V0))/2);
then sliding: z = 0, u = -x, v = -y (the equivalent control of the
Filippov convex combination that keeps dz/dt = 0).  The history is irrelevant
at tau = 0; ``order='printed'`` means alpha -> -alpha as for every n.  If
alpha <= 0 the plane repels and z0 = 0 is kept on it (one of the Filippov
solutions).  For so(n), n >= 3, there is no closed
form and :func:`solve_dde` raises ValueError; use the sampled twin
(:func:`delaystab_ros.core.sampled.simulate_sampled`) with delay 0.

Memory
------
Only the last delay interval of polynomials is kept; the output is recorded
on ``t_eval`` or every ``record_every`` steps (a time on the grid is read from
the running state at that step's start, any other is evaluated on its step).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
import importlib.util
import os
import time as _time

import numpy as np
from numpy.polynomial import chebyshev as _cheb

from . import feedback
from .feedback import check_order, law_gain
from .history import History, make_history

DEFAULT_DEGREE = 5
DEFAULT_MAX_STEP = 0.0125
DEFAULT_MAX_BREAKPOINTS = 8
_NEWTON_ITERATIONS = 60
# Run each delay interval through the compiled pass (dde_kernel, numba) when
# it is available; False selects the numpy path, the reference it is tested
# against.
# numba itself is imported with the first pass (about 0.2 s): a command that
# never solves a DDE does not pay for it.
USE_KERNEL = os.environ.get('DELAYSTAB_DDE_KERNEL', '1') != '0' and \
    importlib.util.find_spec('numba') is not None
# The law the compiled pass carries a copy of (dde_kernel._law, checked to the
# last bit against it): a law patched in feedback runs the numpy path.
_COMPILED_LAW = feedback.switching_law


def _compiled_pass():
    """Return the compiled pass's module, or None if the numpy path runs."""
    global USE_KERNEL
    if not USE_KERNEL or feedback.switching_law is not _COMPILED_LAW:
        return None
    from . import dde_kernel
    if not dde_kernel.AVAILABLE:   # numba there, but it does not import
        USE_KERNEL = False
        return None
    return dde_kernel


# --------------------------------------------------------------------------
# Chebyshev machinery (fixed small matrices per degree)
# --------------------------------------------------------------------------

def cheb_basis(s, q: int):
    """T_0(s) .. T_q(s), shape ``s.shape + (q + 1,)``."""
    s = np.asarray(s, dtype=float)
    T = np.empty(s.shape + (q + 1,))
    T[..., 0] = 1.0
    if q >= 1:
        T[..., 1] = s
    for k in range(2, q + 1):
        T[..., k] = 2.0 * s * T[..., k - 1] - T[..., k - 2]
    return T


def _lobatto(npts: int):
    """Chebyshev-Lobatto points in increasing order, endpoints included."""
    return -np.cos(np.pi * np.arange(npts) / (npts - 1))


def _antiderivative_matrix(q: int):
    """Map Chebyshev coefficients (q+1) to those of int_{-1}^s (q+2)."""
    eye = np.eye(q + 1)
    return np.stack([_cheb.chebint(eye[k], lbnd=-1) for k in range(q + 1)], axis=1)


@lru_cache(maxsize=None)
def _operators(q: int):
    """
    Node sets and matrices of the degree-q scheme (see the module docstring).

    Every matrix acts on the values at the storage nodes (the last axis of
    the arrays it multiplies, on the right).
    """
    if q < 1:
        raise ValueError(f'degree must be >= 1, got {q}')
    s = _lobatto(q + 1)                        # storage nodes
    to_coef = np.linalg.inv(cheb_basis(s, q))  # values at s -> coefficients
    R = 2 * q + 2                              # exact for the degree-(2q+1) integrand
    f = _lobatto(R)
    fine_to_coef = np.linalg.inv(cheb_basis(f, R - 1))
    A_q = _antiderivative_matrix(q)
    A_R = _antiderivative_matrix(R - 1)
    interp_fine = cheb_basis(f, q) @ to_coef                 # (R, q+1)
    int_store = cheb_basis(s, q + 1) @ A_q @ to_coef         # (q+1, q+1)
    int_fine = cheb_basis(f, q + 1) @ A_q @ to_coef          # (R, q+1)
    fine_to_store = cheb_basis(s, R) @ A_R @ fine_to_coef    # (q+1, R)
    samples = _lobatto(2 * q + 3)
    to_samples = cheb_basis(samples, q) @ to_coef           # (2q+3, q+1)
    # Both ends of every node set are s = -1 and s = 1: make those rows exact
    # (an integral from -1 is 0 at -1, an interpolant is its end value), so
    # that a piece starts exactly at its start value and a zero start (z0 = 0)
    # is not turned into a rounding-sized sign change.
    for op in (int_store, int_fine, fine_to_store):
        op[0] = 0.0
    for op in (interp_fine, to_samples):
        op[[0, -1]] = np.eye(q + 1)[[0, -1]]
    der = np.zeros((q + 1, q + 1))
    for k in range(q + 1):
        e = np.zeros(q + 1)
        e[k] = 1.0
        d = _cheb.chebder(e)
        der[:len(d), k] = d
    return {
        's': s, 'to_coef': to_coef, 'fine': R, 'derivative': der,
        # u at the storage nodes -> [u at the fine nodes | int u at the fine
        # nodes | int u at the storage nodes] in one product.
        'integrate': np.ascontiguousarray(
            np.concatenate([interp_fine.T, int_fine.T, int_store.T], axis=1)),
        'fine_to_store': np.ascontiguousarray(fine_to_store.T),
        # Sign samples of Y; the middle one (s = 0 up to rounding) is Y at the
        # piece's midpoint, whose sign is the pattern the piece imposes one
        # delay later.
        'samples': samples, 'sample_gap': np.diff(samples), 'middle': q + 1,
        'to_samples': np.ascontiguousarray(to_samples.T),
        # values -> coefficients of (f, f', f'') for Newton
        'to_newton': np.ascontiguousarray(
            to_coef.T @ np.concatenate([np.eye(q + 1), der.T, (der @ der).T], axis=1)),
        'k': np.arange(q + 1, dtype=float),
        # the storage nodes and the midpoint, as 1 + s (new node positions)
        'nodes_mid': 1.0 + np.append(s, 0.0),
    }


def _weights(s, ops):
    """
    Rows that map the values at the storage nodes to the value at ``s`` (F,).

    T_k(s) = cos(k arccos s) gives the whole basis in three array operations;
    it is as accurate as the recurrence on [-1, 1] (the angle's rounding is
    damped by sin(k theta) where arccos is steep).
    """
    return np.dot(np.cos(np.arccos(s)[:, None] * ops['k']), ops['to_coef'])


# --------------------------------------------------------------------------
# One delay interval: piecewise polynomials for all members and steps
# --------------------------------------------------------------------------

_PAD_GEN = np.int64(np.iinfo(np.int64).max // 2)
_TINY = np.finfo(float).tiny
# The origin of a breakpoint that continues no edge of the interval before (a
# zero): far below every row offset, so that no piece next to it counts as a
# shifted past piece, and a gather through it (mode 'clip') stays in bounds.
_ZERO_ORIGIN = -(1 << 40)
# Newton stops when the predicted next correction, |f''/(2 f')| dx^2, is below
# 2.3e-16 in the local variable s (2 ulp of 1, relative to the piece length).
NEWTON_TOL = 4.6e-16


@lru_cache(maxsize=64)
def _layout(R: int, P: int):
    """Index arrays of an interval with R rows of P pieces (built once per shape)."""
    return {
        'rows': np.arange(R)[:, None],
        'offsets': (np.arange(R) * P)[:, None],
        'origins': np.broadcast_to(np.arange(P + 1), (R, P + 1)),
        'neg': np.full((R, 1), -np.inf), 'pos': np.full((R, 1), np.inf),
        'pad': np.full((R, 1), _PAD_GEN, dtype=np.int64),
    }


class _Interval:
    """
    The solution on one delay interval [t_k, t_(k + steps)) for every member.

    One row per (member, step), member-major (row = member * steps + step),
    so the pieces of one member are consecutive in time over its rows.  Row
    r of an interval is one delay after row r of the interval before: the
    grid is aligned with the delay.

    edges : (R, P+1) piece boundaries per row; trailing zero-length padding
        pieces repeat the row's end.
    half : (R, P) half-widths of the pieces.
    centre, scale : (R * P,) centre and inverse half-width of each piece, to
        evaluate it anywhere (a zero-length piece is a constant, and its huge
        scale just clips every time to one of its equal ends).
    gens : (R, P-1) generation of each interior edge (_PAD_GEN for padding).
    vx, vY : (R, P, n_x, q+1), (R, P, n_y, q+1) values of x and Y at the
        storage nodes of each piece.
    ymid : (R * P, n_y) Y at each piece's midpoint: its sign is the pattern
        the piece imposes one delay later.
    steps : steps per member (rows = members * steps).
    ends : (R, 1) the column of ``edges`` where each row's last real piece
        ends (the number of pieces that are not padding).
    next_t, next_g, next_o : (R, E+2) the breakpoints handed to the next
        interval (this interval's time, sorted per row, a -inf and a +inf
        column standing for the row's ends), their generation, and the column
        of ``edges`` each one continues (_ZERO_ORIGIN for a zero).
    """

    __slots__ = ('edges', 'half', '_centre', '_scale', 'gens', 'vx', 'vY', 'ymid', 'steps',
                 '_ends', 'next_t', 'next_g', 'next_o', 'found', 'grid_zero')

    def __init__(self, edges, half, gens, vx, vY, ymid, steps, ends):
        self.edges, self.half, self.gens = edges, half, gens
        self._centre = (edges[:, :-1] + half).ravel()
        self._scale = 1.0 / np.maximum(half.ravel(), _TINY)
        self.vx, self.vY, self.ymid = vx, vY, ymid
        self.steps, self._ends = steps, ends
        self.next_t = self.next_g = self.next_o = self.found = self.grid_zero = None

    # An interval from the compiled pass (``_advance_kernel``) has no
    # ``gens`` (its breakpoints are handed on already) and computes these
    # three only when they are asked for, by the same formulas.
    @property
    def centre(self):
        if self._centre is None:
            self._centre = (self.edges[:, :-1] + self.half).ravel()
        return self._centre

    @property
    def scale(self):
        if self._scale is None:
            self._scale = 1.0 / np.maximum(self.half.ravel(), _TINY)
        return self._scale

    @property
    def ends(self):
        if self._ends is None:
            # The last column of ``edges`` is the row's end t1; real edges are before it.
            self._ends = (self.edges < self.edges[:, -1:]).sum(axis=1, keepdims=True)
        return self._ends

    def first_steps(self, steps):
        """Restrict the interval to its first ``steps`` steps (for a last, partial interval)."""
        B = self.edges.shape[0] // self.steps
        rows = (np.arange(B)[:, None] * self.steps + np.arange(steps)).ravel()
        P, ny = self.half.shape[1], self.ymid.shape[1]
        gens = None if self.gens is None else self.gens[rows]
        part = _Interval(self.edges[rows], self.half[rows], gens, self.vx[rows],
                         self.vY[rows], self.ymid.reshape(-1, P, ny)[rows].reshape(-1, ny), steps,
                         self.ends[rows])
        part.next_t, part.next_g, part.next_o = (self.next_t[rows], self.next_g[rows],
                                                 self.next_o[rows])
        return part


def _locate(iv: _Interval, rows, t, ops):
    """
    Piece (flat index) holding each time ``t`` (F,) of its row, and the row of weights there.

    The weights map a piece's values at the storage nodes to its value at t.
    """
    P = iv.half.shape[1]
    piece = rows * P
    if P > 1:
        # Piece p holds (edges[p], edges[p+1]]: strict comparison, so a time on
        # an interior edge uses the piece ending there (the solution is
        # continuous), and a zero-length piece is only ever taken for a time
        # at its row's start, where it is that constant.
        piece += (iv.edges.take(rows, axis=0)[:, 1:-1] < t[:, None]).sum(axis=1)
    s = t - iv.centre.take(piece)
    s *= iv.scale.take(piece)
    np.minimum(np.maximum(s, -1.0, out=s), 1.0, out=s)
    return piece, _weights(s, ops)


def _evaluate(iv: _Interval, rows, t, ops):
    """Evaluate x and Y of ``iv`` at times ``t`` (F,), each on its row ``rows`` (F,)."""
    piece, W = _locate(iv, rows, t, ops)
    nq = W.shape[1]
    return (np.einsum('fcq,fq->fc', iv.vx.reshape(-1, iv.vx.shape[2], nq).take(piece, axis=0), W),
            np.einsum('fcq,fq->fc', iv.vY.reshape(-1, iv.vY.shape[2], nq).take(piece, axis=0), W))


def _history_interval(system, phi, hist_t, ops):
    """
    Pre-history [-tau, 0] as m one-piece rows per member; also the samples of Y.

    ``phi`` (m, q+1, B, dim) holds the history at the storage nodes of the
    steps ``hist_t`` (m, 2) (exact for a linear phi).
    """
    m, nq, B = phi.shape[:3]
    n = system.n_x
    vals = phi.transpose(2, 0, 3, 1).reshape(B * m, 1, -1, nq)
    vx, vY = np.ascontiguousarray(vals[:, :, :n]), np.ascontiguousarray(vals[:, :, n:])
    Ys = np.dot(vY.reshape(-1, nq), ops['to_samples'])
    edges = np.tile(hist_t, (B, 1))
    iv = _Interval(edges, 0.5 * (edges[:, 1:] - edges[:, :-1]),
                   np.zeros((B * m, 0), dtype=np.int64), vx, vY,
                   np.ascontiguousarray(Ys[:, ops['middle']].reshape(B * m, -1)), m,
                   np.ones((B * m, 1), dtype=np.int64))
    return iv, Ys


# --------------------------------------------------------------------------
# Zeros of the entries of Y (vectorised over members, steps, pieces, entries)
# --------------------------------------------------------------------------

def _find_zeros(iv: _Interval, Ys, ops):
    """
    Interior zeros (sign changes) of every entry of Y on every piece of ``iv``.

    ``Ys`` (pieces * n_y, S) holds each entry sampled at 2q + 3 Chebyshev
    points of each piece.  Returns flat arrays ``row, entry, time``, or None
    if there is no zero.  Decisions use signs of polynomial values only (no
    absolute tolerance; see the module docstring).
    """
    sg = np.sign(Ys)
    S = Ys.shape[1]
    if np.abs(sg.sum(axis=1)).min() == S:          # one strict sign per entry and piece
        return None
    prod = sg[:, :-1] * sg[:, 1:]
    pe, i = np.divmod(np.flatnonzero(prod < 0), S - 1)
    nq = iv.vY.shape[-1]
    if pe.size:
        flat = Ys.ravel()
        k = pe * S + i
        roots = _newton(iv.vY.reshape(-1, nq)[pe], i, flat[k], flat[k + 1], ops)
    else:
        roots = np.zeros(0)
    if (prod == 0).any():
        # A sample exactly on a zero (and the entry not identically 0 there).
        exact = (Ys[:, 1:-1] == 0) & (Ys != 0).any(axis=1, keepdims=True)
        pe_e, i_e = np.nonzero(exact)
        pe = np.concatenate([pe, pe_e])
        roots = np.concatenate([roots, ops['samples'][i_e + 1]])
    if not pe.size:
        return None
    piece, entry = np.divmod(pe, iv.vY.shape[2])
    row = piece // iv.half.shape[1]
    times = iv.half.ravel()[piece] * (1.0 + roots)
    times += iv.edges.ravel()[piece + row]      # edges has one column more than pieces per row
    return row, entry, times


def _newton(v, i, flo, fhi, ops):
    """
    Root in s of each polynomial with values ``v`` (K, q+1) between samples i and i + 1.

    Y is nearly linear across a sample gap: Newton from the secant through
    the two samples reaches rounding in two steps, and the predicted size of
    the next correction, |f''/(2 f')| dx^2 (NEWTON_TOL), decides.  A root
    that fails that test or leaves the bracket is redone by the safeguarded
    iteration (:func:`_newton_bracketed`).
    """
    lo, gap = ops['samples'][i], ops['sample_gap'][i]
    C = np.dot(v, ops['to_newton']).reshape(-1, 3, v.shape[1])    # coefficients of f, f', f''
    x = lo - flo * gap / (fhi - flo)
    k = ops['k']
    with np.errstate(divide='ignore', invalid='ignore'):
        for _ in range(2):
            F = np.matmul(C, np.cos(np.multiply.outer(np.arccos(x), k))[:, :, None])[:, :, 0]
            dx = F[:, 0] / F[:, 1]
            x = x - dx
        ok = (np.abs(F[:, 2] * dx * dx) <= NEWTON_TOL * np.abs(F[:, 1])) & (x >= lo)
        ok &= x <= lo + gap
    if not ok.all():
        bad = ~ok
        x[bad] = _newton_bracketed(C[bad, 0], lo[bad], lo[bad] + gap[bad], flo[bad],
                                   ops['derivative'])
    return x


def _newton_bracketed(c, lo, hi, flo, der):
    """
    Root of the Chebyshev series ``c`` (K, q+1) in [lo, hi] with a sign change.

    Safeguarded Newton: the bracket shrinks on the sign of f every iteration,
    and a Newton step leaving the bracket is replaced by bisection.  Stops on
    the bracket width in the local variable s in [-1, 1] (2 ulp of 1), i.e.
    relative to the piece length, never on |f|.
    """
    q = c.shape[-1] - 1
    dc = c @ der.T
    lo, hi, flo = lo.copy(), hi.copy(), flo.copy()
    x = 0.5 * (lo + hi)
    active = np.ones(x.shape, dtype=bool)
    for _ in range(_NEWTON_ITERATIONS):
        if not np.any(active):
            break
        T = cheb_basis(x, q)
        fx = np.einsum('rq,rq->r', c, T)
        dfx = np.einsum('rq,rq->r', dc, T)
        exact = fx == 0
        same = np.sign(fx) == np.sign(flo)
        lo = np.where(same & ~exact, x, lo)
        flo = np.where(same & ~exact, fx, flo)
        hi = np.where(~same & ~exact, x, hi)
        with np.errstate(divide='ignore', invalid='ignore'):
            xn = x - fx / dfx
        bad = ~np.isfinite(xn) | (xn <= lo) | (xn >= hi)
        xn = np.where(bad, 0.5 * (lo + hi), xn)
        done = exact | (hi - lo <= 4.5e-16) | (np.abs(xn - x) <= 2.3e-16)
        lo = np.where(exact, x, lo)
        hi = np.where(exact, x, hi)
        x = np.where(active & ~exact, xn, x)
        active &= ~done
    return np.clip(x, lo, hi)


# --------------------------------------------------------------------------
# Breakpoints, and one interval from the one before
# --------------------------------------------------------------------------

def _hand_on(iv: _Interval, zeros, generations: int):
    """
    Set the breakpoints ``iv`` hands to the next interval (``iv.next_*``).

    They are its zeros (generation 0) and its own interior edges one
    generation older, dropped after ``generations``: in row r, one delay
    later, they are the jumps and kinks of the delayed argument.
    """
    edges, gens = iv.edges, iv.gens
    R, P = iv.half.shape
    lay = _layout(R, P)
    keep = gens < generations                      # padding has _PAD_GEN
    own = np.where(keep, edges[:, 1:-1], np.inf)
    if zeros is None:
        t = np.concatenate((lay['neg'], own, lay['pos']), axis=1)
        g = np.concatenate((lay['pad'], gens + 1, lay['pad']), axis=1)
        o = lay['origins']
        # Unless an edge expired, the rows stay sorted, and the width only
        # shrinks if a whole column became padding.
        expired = (gens == generations) if generations >= 0 else (gens != _PAD_GEN)
        if not expired.any():
            if P > 1 and not keep[:, -1].any():
                t, g, o = _trim(t, g, o)
            iv.next_t, iv.next_g, iv.next_o = t, g, o
            return
    else:
        rows, times = zeros[0], zeros[2]
        counts = np.bincount(rows, minlength=R)
        Z = int(counts.max())
        zt = np.full((R, Z), np.inf)
        if Z == 1:
            zt[rows, 0] = times
        else:
            order = np.argsort(rows, kind='stable')
            rows = rows[order]
            zt[rows, np.arange(rows.size) - (np.cumsum(counts) - counts)[rows]] = times[order]
        t = np.concatenate((lay['neg'], own, zt, lay['pos']), axis=1)
        g = np.concatenate((lay['pad'], gens + 1, np.zeros((R, Z), dtype=np.int64), lay['pad']),
                           axis=1)
        o = np.concatenate((lay['origins'][:, :-1], np.full((R, Z), _ZERO_ORIGIN),
                            lay['origins'][:, -1:]), axis=1)
    srt = t.argsort(axis=1, kind='stable')
    rix = lay['rows']
    iv.next_t, iv.next_g, iv.next_o = _trim(t[rix, srt], g[rix, srt], o[rix, srt])


def _trim(t, g, o):
    """Drop the columns that are padding in every row (the finite times are a prefix)."""
    used = int(np.isfinite(t).any(axis=0).sum()) + 2
    return t[:, :used], g[:, :used], o[:, :used]


def _cap_breakpoints(t, g, o, cap):
    """Drop the highest-generation breakpoints beyond ``cap`` per row (never generation 0)."""
    it, ig, io = t[:, 1:-1], g[:, 1:-1], o[:, 1:-1]
    fin = np.isfinite(it)
    if not np.any(np.sum(fin, axis=1) > cap):
        return t, g, o, 0
    key = np.where(fin, ig, _PAD_GEN + 1)
    rank_order = np.argsort(key, axis=1, kind='stable')
    rank = np.empty_like(rank_order)
    np.put_along_axis(rank, rank_order, np.arange(it.shape[1])[None, :].repeat(it.shape[0], 0),
                      axis=1)
    drop = fin & (rank >= cap) & (ig > 0)
    it = np.where(drop, np.inf, it)
    srt = np.argsort(it, axis=1, kind='stable')
    rix = np.arange(it.shape[0])[:, None]
    t, g, o = (np.concatenate([a[:, :1], b[rix, srt], a[:, -1:]], axis=1)
               for a, b in ((t, it), (g, ig), (o, io)))
    return (*_trim(t, g, o), int(drop.sum()))


def advance_interval(system, past: _Interval, tau, t0, t1, state, gain, ops, cap,
                     generations=None):
    """
    Compute one delay interval from the interval before it.

    With ``generations`` given and the compiled pass available
    (``USE_KERNEL``), the interval's zeros are found and its breakpoints
    handed on in the same call (:func:`_advance_kernel`): the samples of Y
    returned are then None and the zeros are ``iv.found``.

    ``t0``, ``t1`` (R, 1) are each row's step; ``state`` (B, dim) the state
    at the interval's start; ``gain`` (R, 1).  Arrays are laid out (row,
    piece, component, node), so every fixed-matrix operation is one matrix
    product over all members, steps and pieces.

    Returns the interval, the samples of Y for its zeros, the states D (B,
    Q+1, dim) at the start of each of a member's Q pieces and at the end, and
    the number of breakpoints dropped.
    """
    nt, ng, no = past.next_t, past.next_g, past.next_o
    dropped = 0
    if nt.shape[1] > cap + 2:
        nt, ng, no, dropped = _cap_breakpoints(nt, ng, no, cap)
    if generations is not None and _compiled_pass() is not None:
        iv, D = _advance_kernel(system, past, nt, ng, no, tau, t0, t1, state, gain, ops,
                                generations)
        return iv, None, D, dropped
    # The -inf and +inf columns become the row's ends.
    edges = nt + tau
    np.maximum(edges, t0, out=edges)
    np.minimum(edges, t1, out=edges)
    real = edges < t1
    gens = np.where(real[:, 1:-1], ng[:, 1:-1], _PAD_GEN)
    # Breakpoints at the row's end continue the end of the past row's last real piece.
    origins = np.where(real, no, past.ends)
    R, P = edges.shape[0], edges.shape[1] - 1
    n, ny, nq = system.n_x, system.n_y, ops['s'].size
    half = edges[:, 1:] - edges[:, :-1]
    half *= 0.5                                                        # (R, P)

    # A piece between two consecutive edges of the past row is that past piece
    # shifted by tau: its nodes ARE the past piece's nodes, and the stored node
    # values (and midpoint sign) are used directly.  Only pieces split by a
    # zero or spanning a dropped edge are evaluated from the past polynomials;
    # zero-length pieces contribute nothing (their width multiplies all).
    left = origins[:, :-1]
    flat = left + _layout(R, past.half.shape[1])['offsets']
    xd = past.vx.reshape(-1, n, nq).take(flat, axis=0, mode='clip')      # (R, P, n, nq)
    ym = past.ymid.take(flat, axis=0, mode='clip')                       # (R, P, ny)
    live = half > 0
    split = origins[:, 1:] - left != 1
    split &= live
    if split.any():
        bi, pi = split.nonzero()
        start = edges[bi, pi] - tau
        t = (start[:, None] + half[bi, pi][:, None] * ops['nodes_mid']).ravel()
        piece, W = _locate(past, bi.repeat(nq + 1), t, ops)
        xs = np.einsum('fcq,fq->fc', past.vx.reshape(-1, n, nq).take(piece, axis=0), W)
        xd[bi, pi] = xs.reshape(-1, nq + 1, n)[:, :nq].transpose(0, 2, 1)
        mid = slice(nq, None, nq + 1)
        ym[bi, pi] = np.einsum('fcq,fq->fc', past.vY.reshape(-1, ny, nq).take(piece[mid], axis=0),
                               W[mid])

    # u at the storage nodes: the past polynomial mapped forward (exact), under
    # the sign pattern of Y(t - tau), constant on each piece (every zero is an
    # edge).
    u = feedback.switching_law(system, xd, np.sign(ym), gain, axis=-2)
    Rf = ops['fine']
    M = np.dot(u.reshape(-1, nq), ops['integrate']).reshape(R, P, n, -1)
    half4 = half[:, :, None, None]
    M[..., Rf:] *= half4                        # the half-width turns d/ds into d/dt

    # The state at every piece start: the increments on a piece do not depend
    # on its start for x, and only through the bracket with x(t_a) for Y, so
    # running sums over a member's pieces (consecutive over its rows) replace
    # the loop over steps and pieces.
    B = state.shape[0]
    Q = R // B * P
    D = np.empty((B, Q + 1, system.dim))
    D[:, 0] = state
    Dx, DY = D[:, :, :n], D[:, :, n:]
    Dx[:, 1:] = M[..., -1].reshape(B, Q, n)
    np.add.accumulate(Dx, axis=1, out=Dx)
    x_a = Dx[:, :-1].reshape(R, P, n)[..., None]
    # Y - Y(t_a) = int [u, x(t_a) + X]: degree 2q + 1, exact on the fine nodes.
    integrand = system.pair.bracket(M[..., :Rf], M[..., Rf:2 * Rf] + x_a, axis=-2)
    vY = np.dot(integrand.reshape(-1, Rf), ops['fine_to_store']).reshape(R, P, ny, nq)
    vY *= half4
    DY[:, 1:] = vY[..., -1].reshape(B, Q, ny)
    np.add.accumulate(DY, axis=1, out=DY)
    vY += DY[:, :-1].reshape(R, P, ny)[..., None]
    Ys = np.dot(vY.reshape(-1, nq), ops['to_samples'])
    iv = _Interval(edges, half, gens, M[..., 2 * Rf:] + x_a, vY,
                   Ys[:, ops['middle']].reshape(R * P, ny), R // B,
                   real.sum(axis=1, keepdims=True))
    return iv, Ys, D, dropped


@lru_cache(maxsize=None)
def _kernel_terms(pair):
    """Return the structure constants of ``pair`` as the compiled pass takes them (cached)."""
    return _compiled_pass().term_arrays(pair)


def _kernel_ops(ops):
    """Return the operators of ``ops`` as the compiled pass takes them (once per degree)."""
    kops = ops.get('kernel')
    if kops is None:
        kops = ops['kernel'] = tuple(np.ascontiguousarray(ops[key]) for key in (
            'k', 'to_coef', 'nodes_mid', 'integrate', 'fine_to_store', 'to_samples',
            'to_newton', 'samples', 'sample_gap', 'derivative')) + (int(ops['middle']),)
    return kops


def _advance_kernel(system, past, nt, ng, no, tau, t0, t1, state, gain, ops, generations):
    """
    :func:`advance_interval`, :func:`_find_zeros` and :func:`_hand_on` in one compiled call.

    Returns the interval (its zeros in ``iv.found``, its breakpoints handed
    on, ``iv.grid_zero`` whether Y is exactly 0 at a step's start) and D, as
    :func:`advance_interval`.
    """
    con = np.ascontiguousarray
    (edges, half, vx, vY, ymid, D, z_int, z_time, next_t, next_go,
     grid_zero) = _compiled_pass().interval(
        con(nt), con(ng), con(no), float(tau), con(t0), con(t1), con(past.edges), con(past.half),
        con(past.vx), con(past.vY), con(past.ymid), con(state), con(gain), past.steps,
        *_kernel_ops(ops), *_kernel_terms(system.pair), float(NEWTON_TOL), _NEWTON_ITERATIONS,
        int(generations), int(_PAD_GEN), _ZERO_ORIGIN, _TINY)
    iv = _Interval.__new__(_Interval)
    iv.edges, iv.half, iv.vx, iv.vY, iv.ymid, iv.steps = edges, half, vx, vY, ymid, past.steps
    iv._centre = iv._scale = iv._ends = iv.gens = None
    iv.next_t, iv.next_g, iv.next_o = next_t, next_go[0], next_go[1]
    iv.found = (z_int[0], z_int[1], z_time) if z_time.size else None
    iv.grid_zero = grid_zero
    return iv, D


# --------------------------------------------------------------------------
# Public interface
# --------------------------------------------------------------------------

@dataclass
class DDEResult:
    """
    Result of :func:`solve_dde` (fields after ``scipy.integrate.OdeResult``).

    Attributes
    ----------
    t : ndarray (n_points,)
    y : ndarray (batch, dim, n_points)
    final_state : ndarray (batch, dim)
        The state at t_final.
    zero_times : list of ndarray
        Per member, increasing times in [-delay, t_final] at which an entry of
        Y changes sign (negative times: zeros of the history).
    zero_entries : list of ndarray of int
        Per member, which stored entry of Y (index into ``system.y_part``;
        0 is z for the planar system) each zero belongs to.
    switch_times : list of ndarray
        ``zero_times + delay``: the times the control jumps (the last ones may
        lie beyond t_final).
    status : int
        0 if every member stayed finite, -1 otherwise.
    message : str
    success : bool
    step, steps_per_delay, degree, order_claimed, n_steps, max_pieces,
    dropped_breakpoints, wall_time : step information.

    """

    t: np.ndarray
    y: np.ndarray
    final_state: np.ndarray
    zero_times: list
    zero_entries: list
    switch_times: list
    status: int
    message: str
    delay: float
    alpha: np.ndarray
    step: float | None = None
    steps_per_delay: int | None = None
    degree: int | None = None
    order_claimed: int | None = None
    n_steps: int = 0
    max_pieces: int = 1
    dropped_breakpoints: int = 0
    wall_time: float = 0.0
    method: str = 'steps'
    info: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == 0


def default_steps_per_delay(delay, max_step=DEFAULT_MAX_STEP) -> int:
    """Smallest m with tau / m <= max_step (at least 1)."""
    return max(1, int(np.ceil(float(delay) / max_step - 1e-9)))


def _scalar_delay(delay, batch):
    d = np.asarray(delay, dtype=float)
    if d.ndim > 0:
        if d.size == 0 or np.any(d != d.flat[0]):
            raise ValueError('solve_dde integrates one delay per call (its grid is aligned with '
                             'the delay); group the members by delay')
        d = d.flat[0]
    d = float(d)
    if not np.isfinite(d) or d < 0:
        raise ValueError(f'delay must be finite and >= 0, got {d!r}')
    return d


def solve_dde(system, alpha, delay, initial_states, t_final, *, history='iota+',
              order='consistent', steps_per_delay=None, degree=DEFAULT_DEGREE, t_eval=None,
              record_every=1, breakpoint_generations=None,
              max_breakpoints=DEFAULT_MAX_BREAKPOINTS) -> DDEResult:
    """
    Integrate the delayed feedback DDE for a batch of initial conditions.

    Parameters
    ----------
    system : CartanSystem
        The system whose delayed feedback loop is integrated.
    alpha : float or array_like (batch,)
        Gain, per member allowed.
    delay : float
        tau >= 0 (an array is accepted if all its entries are equal).
    initial_states : array_like (batch, dim) or (dim,)
        phi(0) of every member.
    t_final : float
        End of the integration interval [0, t_final].
    history : str, callable or History
        'iota+' (default), 'iota-', 'iota', 'constant', a callable
        ``f(s) -> (batch, dim)`` or a prebuilt History (see
        :func:`history.make_history`).
    order : {'consistent', 'printed'}
        Order of the so(3) law (docs/ERRATA.md, item 7).
    steps_per_delay : int, optional
        m; the step is h = tau / m.  Default: smallest m with h <= 0.0125.
    degree : int
        q, degree of the stored polynomials; the method is of order q + 1.
    t_eval : array_like, optional
        Output times in [0, t_final] (sorted).  Default: the grid every
        ``record_every`` steps, plus t_final.
    record_every : int
        Spacing, in steps, of the default ``t_eval`` grid.
    breakpoint_generations : int, optional
        How many delays a derivative kink is propagated (default q).
    max_breakpoints : int
        Capacity of internal breakpoints per step and member; beyond it the
        highest generations are dropped first (zeros themselves never are).

    Returns
    -------
    DDEResult

    """
    check_order(order)
    wall0 = _time.perf_counter()
    p = np.atleast_2d(np.asarray(initial_states, dtype=float))
    system.check_state(p)
    B = p.shape[0]
    a = np.asarray(alpha, dtype=float)
    alpha_b = np.full(B, float(a)) if a.ndim == 0 else a.astype(float).copy()
    if alpha_b.shape != (B,):
        raise ValueError(f'alpha must be a scalar or have shape ({B},), got {a.shape}')
    tau = _scalar_delay(delay, B)
    t_final = float(t_final)
    if not t_final >= 0:
        raise ValueError(f't_final must be >= 0, got {t_final!r}')
    if t_eval is not None:
        t_eval = np.asarray(t_eval, dtype=float).ravel()
        if t_eval.size and (np.any(np.diff(t_eval) < 0) or t_eval[0] < 0
                            or t_eval[-1] > t_final * (1 + 1e-12)):
            raise ValueError('t_eval must be sorted and lie in [0, t_final]')

    if tau == 0.0:
        if (system.n_x, system.n_y) != (2, 1):
            raise ValueError(
                f'solve_dde has no tau = 0 solver for {system.name}: the undelayed so(n) law has '
                'sliding modes on several planes and no closed form; use the sampled twin '
                'delaystab_ros.core.sampled.simulate_sampled(system, alpha, 0.0, ...) instead')
        res = _undelayed_planar(alpha_b, p, t_final, t_eval, order)
        res.wall_time = _time.perf_counter() - wall0
        return res

    q = int(degree)
    m = default_steps_per_delay(tau) if steps_per_delay is None else int(steps_per_delay)
    if m < 1:
        raise ValueError(f'steps_per_delay must be >= 1, got {m}')
    generations = q if breakpoint_generations is None else int(breakpoint_generations)
    h = tau / m
    N = int(np.ceil(t_final / h - 1e-9)) if t_final > 0 else 0
    gain = law_gain(system, alpha_b, order)

    hist = history if isinstance(history, History) else make_history(
        system, p, history, alpha=alpha_b, delay=tau, order=order)
    if hist.batch != B:
        raise ValueError(f'history has {hist.batch} members, states have {B}')

    if t_eval is None:
        ks = list(range(0, N + 1, max(1, int(record_every))))
        t_out = np.array([k * h for k in ks if k * h < t_final * (1 - 1e-12)] + [t_final])
    else:
        t_out = t_eval
    ops = _operators(q)
    # phi at the storage nodes of the m pre-history steps [-tau, 0], (m, q+1, B, dim).
    j = np.arange(-m, 0)
    hist_t = np.stack([j * tau / m, (j + 1) * tau / m], axis=1)
    nodes = hist_t[:, :1] + 0.5 * (hist_t[:, 1:] - hist_t[:, :1]) * (1.0 + ops['s'])
    phi = np.asarray(hist(nodes.ravel()), dtype=float).reshape(m, ops['s'].size, B, -1)
    grid = np.arange(N + 1) * tau / m                  # t_k = k tau / m
    plan = _OutputPlan(t_out, grid, m)
    y = np.empty((B, system.dim, t_out.size))
    final_state = np.empty((B, system.dim))
    zeros_log, max_pieces, dropped, passes = [], 1, 0, set()
    # Members are independent: a large batch runs in chunks whose arrays stay
    # in cache (a whole delay interval of a chunk is one pass).
    chunk = max(1, CHUNK_ROWS // m)
    for c0 in range(0, B, chunk):
        sl = slice(c0, min(B, c0 + chunk))
        run = _solve_members(system, phi[:, :, sl], hist.initial_states[sl], gain[sl], tau,
                             hist_t, grid, plan, ops, generations, max_breakpoints, t_final)
        y[sl], final_state[sl] = run['y'], run['final_state']
        zeros_log += [(mem + c0, ent, tim) for mem, ent, tim in run['zeros']]
        max_pieces, dropped = max(max_pieces, run['max_pieces']), dropped + run['dropped']
        passes |= run['passes']

    if zeros_log:
        members, entries, times = (np.concatenate(z) for z in zip(*zeros_log))
    else:
        members, entries, times = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                                   np.zeros(0))
    keep = times <= t_final
    members, entries, times = members[keep], entries[keep], times[keep]
    order_ix = np.lexsort((times, members))
    splits = np.cumsum(np.bincount(members, minlength=B))[:-1]
    zero_times = np.split(times[order_ix], splits)
    zero_entries = np.split(entries[order_ix].astype(np.int64), splits)
    switch_times = [zt + tau for zt in zero_times]

    bad = ~np.all(np.isfinite(final_state), axis=-1)
    status, message = (0, 'ok') if not np.any(bad) else (
        -1, f'{int(bad.sum())} of {B} members became non-finite')
    return DDEResult(
        t=t_out, y=y, final_state=final_state, zero_times=zero_times, zero_entries=zero_entries,
        switch_times=switch_times, status=status, message=message, delay=tau, alpha=alpha_b,
        step=h, steps_per_delay=m, degree=q, order_claimed=q + 1, n_steps=N,
        max_pieces=max_pieces, dropped_breakpoints=dropped,
        wall_time=_time.perf_counter() - wall0, method='steps',
        info={'breakpoint_generations': generations, 'max_breakpoints': max_breakpoints,
              'history': getattr(hist, 'kind', None),
              # Which pass ran (the same method; they agree to rounding): the passes that
              # computed the intervals, 'none' when there was no interval to compute.
              'interval_pass': '+'.join(sorted(passes)) or 'none'})


# Rows (members x steps) of one pass; beyond this a batch runs in chunks.
CHUNK_ROWS = 4096


def _solve_members(system, phi, initial_states, gain, tau, hist_t, grid, plan, ops, generations,
                   cap, t_final):
    """
    Run the method of steps, one delay interval per pass, for a chunk of members.

    ``phi`` (m, q+1, B, dim) holds the history at the storage nodes of the
    pre-history steps ``hist_t`` (m, 2).  Returns the outputs, the final
    state, the zeros (member, entry, time) and step information.
    """
    m, B, n = hist_t.shape[0], initial_states.shape[0], system.n_x
    N = grid.size - 1
    y = np.empty((B, system.dim, plan.size))
    zeros = []
    past, Ys = _history_interval(system, phi, hist_t, ops)
    found = _find_zeros(past, Ys, ops)
    if found is not None:
        zeros.append((found[0] // m, found[1], found[2]))
    _hand_on(past, found, generations)

    state = initial_states.copy()
    # Output points at t = 0 (and any before) come from phi(0).
    y[:, :, :plan.n_start] = state[:, :, None]
    max_pieces, dropped, passes = 1, 0, set()
    gain_rows = gain.repeat(m)[:, None]
    zB = np.zeros((B, 1))
    iv = past
    for j in range(-(-N // m)):
        k0 = j * m
        steps = min(m, N - k0)
        prev = past
        if steps < m:
            past = prev.first_steps(steps)
            gain_rows = gain.repeat(steps)[:, None]
        g = grid[k0:k0 + steps + 1]
        if B == 1:
            t0, t1 = g[:-1, None], g[1:, None]
        else:
            t0, t1 = (zB + g[:-1]).reshape(-1, 1), (zB + g[1:]).reshape(-1, 1)
        iv, Ys, D, drop = advance_interval(system, past, tau, t0, t1, state, gain_rows, ops, cap,
                                           generations)
        dropped += drop
        passes.add('numpy' if Ys is not None else 'compiled')
        P = iv.half.shape[1]
        max_pieces = max(max_pieces, P)
        found = iv.found if Ys is None else _find_zeros(iv, Ys, ops)
        if found is not None:
            zeros.append((found[0] // steps, found[1], found[2]))
        # Y exactly 0 at a step's start (the compiled pass checks it itself)?
        if iv.grid_zero if Ys is None else not D[:, :-1:P, n:].all():
            zeros.append(_grid_zeros(iv, prev, D[:, :-1:P, n:], grid, k0, ops))
        if Ys is not None:
            _hand_on(iv, found, generations)
        plan.record(y, j, iv, D, ops)
        state = D[:, -1]
        past = iv
    if plan.size and plan.t[-1] == t_final:
        final_state = y[:, :, -1].copy()
    elif N:
        rows = np.arange(B) * iv.steps + iv.steps - 1
        final_state = np.concatenate(_evaluate(iv, rows, np.full(B, t_final), ops), axis=1)
    else:
        final_state = state.copy()
    return {'y': y, 'final_state': final_state, 'zeros': zeros, 'max_pieces': max_pieces,
            'dropped': dropped, 'passes': passes}


class _OutputPlan:
    """
    Which output times each delay interval records, and how.

    A time on the grid (within 4 ulp of a t_k) is read from the running state
    at that step's start, the value at a node; any other time is evaluated on
    its step, the first whose end is later (the last step takes the rest).
    Times <= 0 are phi(0), the first ``n_start``.
    """

    def __init__(self, t_out, grid, m):
        self.t, self.size = t_out, t_out.size
        self.n_start = n0 = int(np.searchsorted(t_out, 0.0, side='right'))
        t = t_out[n0:]
        N = grid.size - 1
        J = -(-N // m)
        idx = np.arange(n0, t_out.size)
        g = np.clip(np.rint(t / grid[1]) if N else np.zeros(t.size), 0, N).astype(np.int64)
        on_grid = np.abs(t - grid[g]) <= 4 * np.spacing(np.maximum(np.abs(t), grid[g]))
        # On the grid: the interval whose column col (0 .. steps) is t_k.
        gi = np.minimum(g[on_grid] // m, max(J - 1, 0))
        self.grid_idx, self.grid_col = idx[on_grid], g[on_grid] - gi * m
        self.grid_bounds = np.searchsorted(gi, np.arange(J + 1)).tolist()
        k = np.minimum(np.searchsorted(grid[1:], t[~on_grid], side='right'), max(N - 1, 0))
        ki = k // m
        self.eval_idx, self.eval_t, self.eval_step = idx[~on_grid], t[~on_grid], k - ki * m
        self.eval_bounds = np.searchsorted(ki, np.arange(J + 1)).tolist()

    def record(self, y, j, iv, D, ops):
        """Write the output times of interval ``j`` into ``y``."""
        lo, hi = self.grid_bounds[j], self.grid_bounds[j + 1]
        if hi > lo:
            cols = self.grid_col[lo:hi] * iv.half.shape[1]
            y[:, :, self.grid_idx[lo:hi]] = D[:, cols].transpose(0, 2, 1)
        lo, hi = self.eval_bounds[j], self.eval_bounds[j + 1]
        if hi > lo:
            B, n = D.shape[0], iv.vx.shape[2]
            rows = (np.arange(B)[:, None] * iv.steps + self.eval_step[lo:hi]).ravel()
            x, Y = _evaluate(iv, rows, np.tile(self.eval_t[lo:hi], B), ops)
            idx = self.eval_idx[lo:hi]
            y[:, :n, idx] = x.reshape(B, hi - lo, -1).transpose(0, 2, 1)
            y[:, n:, idx] = Y.reshape(B, hi - lo, -1).transpose(0, 2, 1)


def _grid_zeros(iv, past, starts, grid, k0, ops):
    """
    Zeros exactly on a grid point t_k (e.g. z0 = 0): they are interior to no piece.

    Only exact zeros of Y(t_k) (``starts``, (B, steps, n_y)) are checked (no
    tolerance); the sign just after t_k is compared with the sign just before
    it, both read a fraction 1e-7 of a step away from t_k.
    """
    b, i, e = np.nonzero(starts == 0)
    tk = grid[k0 + i]
    eps = 1e-7 * (grid[k0 + i + 1] - tk)
    steps, ps = iv.steps, past.steps
    after = np.sign(_evaluate(iv, b * steps + i, tk + eps, ops)[1][np.arange(b.size), e])
    # Just before t_k: the step before, in this interval or (first step) the one before it.
    first = i == 0
    before = np.empty(b.size)
    for sel, ivb, rows in ((~first, iv, b * steps + i - 1), (first, past, b * ps + ps - 1)):
        if sel.any():
            before[sel] = _evaluate(ivb, rows[sel], tk[sel] - eps[sel],
                                    ops)[1][np.arange(sel.sum()), e[sel]]
    before = np.sign(before)
    hit = (after != before) & (after != 0) & (before != 0)
    return b[hit], e[hit], tk[hit]


# --------------------------------------------------------------------------
# tau = 0, planar: closed-form Filippov solution
# --------------------------------------------------------------------------

def undelayed_planar_state(alpha, initial_states, t, order='consistent'):
    """
    Closed-form Filippov solution of the undelayed planar law at times ``t``.

    Parameters
    ----------
    alpha : array (batch,)
        Gain of the switching term, per member.
    initial_states : array (batch, 3)
        Initial planar states (x0, y0, z0).
    t : array (n_points,)
        Output times.
    order : {'consistent', 'printed'}
        As in :func:`feedback.law_gain`: 'printed' is the law with -alpha.

    Returns
    -------
    states : ndarray (batch, 3, n_points)
    t_hit : ndarray (batch,)
        Time at which z reaches the sliding plane z = 0 (inf if never; 0 if
        z0 = 0).

    """
    check_order(order)
    p = np.atleast_2d(np.asarray(initial_states, dtype=float))
    # As in feedback.law_gain, the 'printed' order is the law with -alpha.
    a = np.broadcast_to(np.asarray(alpha, dtype=float), p.shape[:1]) * (
        -1.0 if order == 'printed' else 1.0)
    t = np.asarray(t, dtype=float)
    x0, y0, z0 = p[:, 0], p[:, 1], p[:, 2]
    V0 = x0 ** 2 + y0 ** 2
    sigma = np.sign(z0)
    # z(t) = z0 - sigma alpha V0 (1 - e^{-2t}) / 2 reaches 0 iff alpha V0 / 2 > |z0|.
    reach = a * V0 * 0.5
    with np.errstate(divide='ignore', invalid='ignore'):
        frac = np.where(reach > 0, np.abs(z0) / np.where(reach > 0, reach, 1.0), np.inf)
    with np.errstate(divide='ignore'):
        t_hit = np.where(z0 == 0, 0.0,
                         np.where(frac < 1, -0.5 * np.log1p(-np.minimum(frac, 1.0)), np.inf))
    w0 = x0 + 1j * y0
    T = t[None, :]
    th = t_hit[:, None]
    t_rot = np.minimum(T, th)                      # time spent rotating (before sliding)
    rot = w0[:, None] * np.exp(-(1.0 + 1j * a[:, None] * sigma[:, None]) * t_rot)
    w = rot * np.exp(-(T - t_rot))                 # sliding: u = -x, v = -y
    z = z0[:, None] - sigma[:, None] * a[:, None] * V0[:, None] * (-np.expm1(-2.0 * t_rot)) / 2
    z = np.where(T >= th, 0.0, z)
    return np.stack([w.real, w.imag, z], axis=1), t_hit


def _undelayed_planar(alpha_b, p, t_final, t_eval, order):
    t_out = np.array([0.0, t_final]) if t_eval is None else t_eval
    y, t_hit = undelayed_planar_state(alpha_b, p, t_out, order)
    final, _ = undelayed_planar_state(alpha_b, p, np.array([t_final]), order)
    B = p.shape[0]
    zero_times = [np.array([th]) if th <= t_final else np.zeros(0) for th in t_hit]
    return DDEResult(
        t=t_out, y=y, final_state=final[:, :, 0], zero_times=zero_times,
        zero_entries=[np.zeros(len(z), dtype=np.int64) for z in zero_times],
        switch_times=[z.copy() for z in zero_times], status=0, message='ok (closed form)',
        delay=0.0, alpha=alpha_b, method='closed_form_tau0', n_steps=0,
        info={'t_hit': t_hit, 'batch': B})
