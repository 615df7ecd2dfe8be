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
at internal breakpoints, each piece stored as Chebyshev coefficients of degree
q = ``degree`` for every state component (values at the q + 1
Chebyshev-Lobatto nodes, so neighbouring pieces share their end values).

Because u(t) depends ONLY on the past, no implicit solve is needed:

* on a piece where sign(Y(t - tau)) = S is constant,
  u(t) = (a S - I) x(t - tau) is exactly the stored past polynomial mapped
  forward (degree q);
* x(t) = x(t_a) + int u is integrated exactly (Chebyshev antiderivative);
* Y(t) = Y(t_a) + int (x u^T - u x^T): the integrand has degree 2q + 1 and is
  integrated exactly by interpolation on 2q + 2 Chebyshev-Lobatto nodes.

So the values at a piece's nodes are exact given the past; the only error is
storing x (degree q + 1) and Y (degree 2q + 2) as degree-q polynomials,
O(h^(q+1)) per piece.  It feeds into the future only through u (integrated,
one factor h) and through the located switching times, so the global error is
O(h^(q+1)): the claimed order is ``degree + 1`` (checked in test_dde.py).

Switches at their true times
----------------------------
sign(Y(t - tau)) jumps at every zero of an entry of Y in the past.  After a
step is computed, each entry of Y on each of its pieces is sampled at
2q + 3 Chebyshev points; a sign change between neighbouring samples brackets
a zero, refined by safeguarded Newton on the polynomial (bisection whenever
Newton leaves the bracket).  The zero time t0 splits step k + m at t0 + tau
(generation 0: u jumps, x has a kink).  A kink at generation g is a jump in
the (g+1)-th derivative of x; it is propagated one delay later as generation
g + 1 and dropped after ``breakpoint_generations`` (default q) generations,
when its effect is below the order of the method anyway.

Numerical traps (ERRATA "Numerical traps")
------------------------------------------
z scales like r^2 (Y like |x|^2), so nothing here compares z with an
absolute tolerance: a zero crossing is a SIGN CHANGE of the stored
polynomial, the sign on a piece is the sign of the polynomial at the piece's
midpoint, and Newton stops on the width of the bracket in the local variable
(relative to the piece length), not on |z|.  Late switching times, when
r(t)^2 is 1e-12 or smaller, are therefore located as accurately as early
ones.  Two zeros closer than the sample spacing (about h / (2q) apart, a
near-tangency of Y with 0) are not resolved; their effect on u lasts less than
that spacing.

Accuracy controls
-----------------
``steps_per_delay`` (m, step h = tau / m; default: the smallest m with
h <= 0.0125) and ``degree`` (q, default 5, order 6).  There is no adaptive
error control: the error is set by (h, q) and is measured, not estimated.
Measured for alpha = 1, tau = 0.1, (x0, y0, z0) = (1, 0, 0.3) (about 20
switches by t = 5), sup over a dense t_eval against m = 32, q = 7: about
1e-15 with the defaults (test_dde.py asserts < 1e-10); with q = 2 the error
falls at order 3.1 (m = 4, 8, 16).  Values at grid points are often more
accurate than the dense output in between (superconvergence at the nodes);
the order is claimed for the dense output.  An independent adaptive solver
(jitcdde, rtol 1e-12) agrees to 6e-13 on that run.  The cost is a Python loop
over the N = t_final / h steps, vectorised over members: small delays mean
many steps (tau = 0.001 with m = 1 is 20000 steps to t = 20).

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
Only the last m steps of polynomials are kept (a ring buffer); the output is
recorded on ``t_eval`` or every ``record_every`` steps.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache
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
    """Node sets and matrices of the degree-q scheme (see the module docstring)."""
    if q < 1:
        raise ValueError(f'degree must be >= 1, got {q}')
    s = _lobatto(q + 1)                        # storage nodes
    to_coef = np.linalg.inv(cheb_basis(s, q))  # values at s -> coefficients
    R = 2 * q + 2                              # exact for the degree-(2q+1) integrand
    f = _lobatto(R)
    fine_to_coef = np.linalg.inv(cheb_basis(f, R - 1))
    A_q = _antiderivative_matrix(q)
    A_R = _antiderivative_matrix(R - 1)
    ops = {
        's': s, 'to_coef': to_coef,
        'interp_fine': cheb_basis(f, q) @ to_coef,                 # (R, q+1)
        'int_store': cheb_basis(s, q + 1) @ A_q @ to_coef,         # (q+1, q+1)
        'int_fine': cheb_basis(f, q + 1) @ A_q @ to_coef,          # (R, q+1)
        'int_fine_to_store': cheb_basis(s, R) @ A_R @ fine_to_coef,  # (q+1, R)
    }
    samples = _lobatto(2 * q + 3)
    ops['samples'] = samples
    ops['sample_basis'] = cheb_basis(samples, q)                # (S, q+1)
    der = np.zeros((q + 1, q + 1))
    for k in range(q + 1):
        e = np.zeros(q + 1)
        e[k] = 1.0
        d = _cheb.chebder(e)
        der[:len(d), k] = d
    ops['derivative'] = der                                     # coefs -> coefs of d/ds
    return ops


# --------------------------------------------------------------------------
# One step of the solution: piecewise polynomials for all members
# --------------------------------------------------------------------------

_PAD_GEN = np.iinfo(np.int64).max // 2


@dataclass
class _Step:
    """
    Solution on [t_k, t_{k+1}] for every member.

    edges : (B, P+1) piece boundaries; trailing zero-length padding pieces
        repeat t_{k+1}.
    gens : (B, P-1) generation of each interior edge (_PAD_GEN for padding).
    coefs : (B, P, dim, q+1) Chebyshev coefficients on each piece.
    vals : (B, P, dim, q+1) the values at the storage nodes (same polynomial).
    next_edges, next_gens : (B, E) the breakpoints this step hands to step
        k + m (in this step's time, +inf padding), sorted per member.
    """

    t0: float
    t1: float
    edges: np.ndarray
    gens: np.ndarray
    coefs: np.ndarray
    vals: np.ndarray
    next_edges: np.ndarray = None
    next_gens: np.ndarray = None


def _eval_step(step: _Step, t, comps=slice(None), members=None):
    """
    Evaluate ``step`` at per-member times.

    ``t`` has shape (B, K) (one row per member), or (F, K) with ``members``
    (F,) naming the member of each row.  Returns (rows, K, n_comps).
    """
    edges, coefs = step.edges, step.coefs
    if members is not None:
        edges, coefs = edges[members], coefs[members]
    B, P = coefs.shape[:2]
    q = coefs.shape[-1] - 1
    t = np.asarray(t, dtype=float)
    c = coefs[:, :, comps, :]
    if P == 1:
        a, b = edges[:, :1], edges[:, 1:2]
        cg = None
    else:
        # Piece p holds (edges[p], edges[p+1]]: strict comparison, so a time on
        # an interior edge uses the piece ending there (the solution is
        # continuous), and zero-length pieces are never selected.
        idx = np.sum(edges[:, None, 1:-1] < t[:, :, None], axis=-1)
        a = np.take_along_axis(edges[:, :-1], idx, axis=1)
        b = np.take_along_axis(edges[:, 1:], idx, axis=1)
        cg = c[np.arange(B)[:, None], idx]
    width = b - a
    safe = np.where(width > 0, width, 1.0)
    s = np.where(width > 0, (2.0 * t - a - b) / safe, 0.0)
    s = np.clip(s, -1.0, 1.0)
    T = cheb_basis(s, q)
    if cg is None:
        return np.einsum('bcq,bkq->bkc', c[:, 0], T)
    return np.einsum('bkcq,bkq->bkc', cg, T)


def _history_step(system, history: History, t0, t1, q):
    """Pre-history step [t0, t1] (t1 <= 0) as a one-piece polynomial."""
    ops = _operators(q)
    B = history.batch
    nodes = t0 + 0.5 * (t1 - t0) * (1.0 + ops['s'])
    vals = history(nodes)                      # (q+1, B, dim); exact for a linear phi
    vals = np.moveaxis(np.asarray(vals, dtype=float), 0, -1)[:, None]   # (B, 1, dim, q+1)
    coefs = vals @ ops['to_coef'].T                                     # (B, 1, dim, q+1)
    edges = np.tile(np.array([t0, t1], dtype=float), (B, 1))
    return _Step(t0, t1, edges, np.zeros((B, 0), dtype=np.int64), coefs, vals)


# --------------------------------------------------------------------------
# Zeros of the entries of Y (vectorised over members, pieces and entries)
# --------------------------------------------------------------------------

def _find_zeros(system, step: _Step):
    """
    Interior zeros (sign changes) of every entry of Y on every piece.

    Returns flat arrays ``member, entry, time``.  Decisions use signs of
    polynomial values only (no absolute tolerance; see the module docstring).
    """
    ops = _operators(step.coefs.shape[-1] - 1)
    n = system.n_x
    cY = step.coefs[:, :, n:, :]                                  # (B, P, ny, q+1)
    vals = cY @ ops['sample_basis'].T                             # (B, P, ny, S)
    width = step.edges[:, 1:] - step.edges[:, :-1]                # (B, P)
    sg = np.sign(vals)
    live = (width > 0)[:, :, None, None]
    brackets = (sg[..., :-1] * sg[..., 1:] < 0) & live
    nonzero = np.any(vals != 0, axis=-1, keepdims=True)
    exact = (vals[..., 1:-1] == 0) & nonzero & live
    b, p, e, i = np.nonzero(brackets)
    samples = ops['samples']
    roots_s = np.empty(0)
    if b.size:
        roots_s = _newton_bracketed(cY[b, p, e], samples[i], samples[i + 1],
                                    vals[b, p, e, i], ops['derivative'])
    be, pe, ee, ie = np.nonzero(exact)
    members = np.concatenate([b, be])
    pieces = np.concatenate([p, pe])
    entries = np.concatenate([e, ee])
    s = np.concatenate([roots_s, samples[ie + 1]])
    a = step.edges[members, pieces]
    w = width[members, pieces]
    times = a + 0.5 * w * (1.0 + s)
    return members, entries, times


def _newton_bracketed(c, lo, hi, flo, der):
    """
    Root of the Chebyshev series ``c`` (R, q+1) in [lo, hi] with a sign change.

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
# Building step k from step k - m
# --------------------------------------------------------------------------

def _next_edges(step: _Step, zero_members, zero_times, generations: int):
    """Breakpoints step k hands to step k + m: its zeros (gen 0) and its own edges (gen + 1)."""
    B = step.edges.shape[0]
    inner = step.edges[:, 1:-1]
    g = step.gens + 1
    keep = (step.gens != _PAD_GEN) & (g <= generations)
    own_t = np.where(keep, inner, np.inf)
    own_g = np.where(keep, g, _PAD_GEN)
    counts = np.bincount(zero_members, minlength=B)
    Z = int(counts.max()) if zero_members.size else 0
    zt = np.full((B, Z), np.inf)
    zg = np.full((B, Z), _PAD_GEN, dtype=np.int64)
    if Z:
        order = np.argsort(zero_members, kind='stable')
        zm = zero_members[order]
        start = np.cumsum(counts) - counts
        col = np.arange(zm.size) - start[zm]
        zt[zm, col] = zero_times[order]
        zg[zm, col] = 0
    t = np.concatenate([own_t, zt], axis=1)
    gg = np.concatenate([own_g, zg], axis=1)
    srt = np.argsort(t, axis=1, kind='stable')
    t = np.take_along_axis(t, srt, axis=1)
    gg = np.take_along_axis(gg, srt, axis=1)
    used = int(np.max(np.sum(np.isfinite(t), axis=1))) if t.size else 0
    return t[:, :used], gg[:, :used]


def _cap_edges(t, g, cap):
    """Drop the highest-generation breakpoints beyond ``cap`` per member (never gen 0)."""
    n_fin = np.sum(np.isfinite(t), axis=1)
    if t.shape[1] <= cap or not np.any(n_fin > cap):
        return t, g, 0
    key = np.where(np.isfinite(t), g, _PAD_GEN + 1)
    rank_order = np.argsort(key, axis=1, kind='stable')
    rank = np.empty_like(rank_order)
    np.put_along_axis(rank, rank_order, np.arange(t.shape[1])[None, :].repeat(t.shape[0], 0),
                      axis=1)
    drop = np.isfinite(t) & (rank >= cap) & (g > 0)
    dropped = int(drop.sum())
    t = np.where(drop, np.inf, t)
    g = np.where(drop, _PAD_GEN, g)
    srt = np.argsort(t, axis=1, kind='stable')
    t = np.take_along_axis(t, srt, axis=1)
    g = np.take_along_axis(g, srt, axis=1)
    used = int(np.max(np.sum(np.isfinite(t), axis=1)))
    return t[:, :used], g[:, :used], dropped


def _exclusive_cumsum(a, axis=1):
    """Sum of the entries before each one along ``axis`` (exactly 0 for the first)."""
    c = np.cumsum(a, axis=axis)
    out = np.zeros_like(a)
    out[:, 1:] = c[:, :-1]
    return out


def _past_x_at_nodes(system, past: _Step, a, b, tau, q):
    """
    x(t - tau) at the storage nodes of every new piece, shape (B, P, n, q+1).

    Most new pieces are a past piece shifted by exactly tau (up to rounding of
    the times); their nodes ARE the past piece's nodes, and the stored node
    values are used directly.  Only pieces split by a new breakpoint are
    evaluated from the past polynomial; zero-length (padding) pieces get 0,
    as their width multiplies everything they contribute.
    """
    ops = _operators(q)
    n = system.n_x
    B, P = a.shape
    live = b > a
    pa = a - tau
    pb = b - tau
    Pp = past.coefs.shape[1]
    if Pp == 1:
        parent = np.zeros((B, P), dtype=np.int64)
        e0, e1 = past.edges[:, :1], past.edges[:, 1:2]
    else:
        mid = 0.5 * (pa + pb)
        parent = np.sum(past.edges[:, None, 1:-1] < mid[:, :, None], axis=-1)
        e0 = np.take_along_axis(past.edges[:, :-1], parent, axis=1)
        e1 = np.take_along_axis(past.edges[:, 1:], parent, axis=1)
    # Rounding of t +- tau is a few ulp of t; 16 ulp is far below anything the
    # scheme resolves and far above that rounding.
    tol = 16.0 * np.spacing(max(abs(float(b.max())), abs(tau), 1.0))
    aligned = live & (np.abs(pa - e0) <= tol) & (np.abs(pb - e1) <= tol)
    if Pp == 1:
        out = np.broadcast_to(past.vals[:, :1, :n], (B, P, n, q + 1)).copy()
    else:
        out = np.take_along_axis(past.vals[:, :, :n], parent[:, :, None, None], axis=1)
    out[~aligned] = 0.0
    split = live & ~aligned
    if np.any(split):
        bi, pi = np.nonzero(split)
        w = 0.5 * (pb[bi, pi] - pa[bi, pi])
        nodes = pa[bi, pi][:, None] + w[:, None] * (1.0 + ops['s'])        # (F, q+1)
        out[bi, pi] = np.swapaxes(_eval_step(past, nodes, slice(0, n), members=bi), 1, 2)
    return out


def _advance(system, past: _Step, tau, t0, t1, state, gain, q, cap):
    """
    Compute step [t0, t1] from the past step [t0 - tau, t1 - tau].

    Arrays are laid out (member, piece, component, node) so that every
    fixed-matrix operation is one matrix product over all members.
    """
    ops = _operators(q)
    B = state.shape[0]
    n = system.n_x
    inner = past.next_edges + tau
    inner, gens, dropped = _cap_edges(inner, past.next_gens, cap)
    inner = np.where(np.isfinite(inner), np.clip(inner, t0, t1), t1)
    gens = np.where(inner < t1, gens, _PAD_GEN)
    edges = np.concatenate([np.full((B, 1), t0), inner, np.full((B, 1), t1)], axis=1)
    P = edges.shape[1] - 1
    a, b = edges[:, :-1], edges[:, 1:]
    w = 0.5 * (b - a)                                                   # (B, P)
    nq = q + 1
    R = 2 * q + 2

    # The sign pattern of Y(t - tau) is constant on each piece (every zero is
    # an edge); read it at the piece midpoint, away from the zeros.
    signs = np.sign(_eval_step(past, 0.5 * (a + b) - tau, slice(n, None)))  # (B, P, ny)

    # u at the storage nodes: the past polynomial mapped forward (exact).
    u = feedback.switching_law(system, _past_x_at_nodes(system, past, a, b, tau, q), signs,
                               gain[:, None], axis=-2)
    u2 = u.reshape(-1, nq)
    # The piece half-width w turns d/ds into d/dt; applied to u once (it is
    # cheaper on q+1 nodes than on the 2q+2 fine ones).
    wu2 = (w[:, :, None, None] * u).reshape(-1, nq)

    # x - x(t_a) and Y - Y(t_a) on each piece, with zero start values.
    X_s = (wu2 @ ops['int_store'].T).reshape(B, P, n, nq)
    X_f = (wu2 @ ops['int_fine'].T).reshape(B, P, n, R)
    u_f = (u2 @ ops['interp_fine'].T).reshape(B, P, n, R)
    ny = system.n_y
    integrand = system.pair.bracket(u_f, X_f, axis=-2, out=np.empty((B, P, ny, R)))
    G = (integrand.reshape(-1, R) @ ops['int_fine_to_store'].T).reshape(B, P, ny, nq)
    G *= w[:, :, None, None]

    # Start values of the pieces: x increments do not depend on the start, and
    # Y increments are linear in it, so an exclusive cumulative sum over the
    # (few) pieces replaces a sequential loop.
    x_a = state[:, None, :n] + _exclusive_cumsum(X_s[:, :, :, -1])      # (B, P, n)
    dY = G
    dY += system.pair.bracket(X_s, x_a[:, :, :, None], axis=-2)
    Y_a = state[:, None, n:] + _exclusive_cumsum(dY[:, :, :, -1])
    vals = np.empty((B, P, system.dim, nq))
    np.add(x_a[:, :, :, None], X_s, out=vals[:, :, :n])
    np.add(Y_a[:, :, :, None], dY, out=vals[:, :, n:])
    coefs = (vals.reshape(-1, nq) @ ops['to_coef'].T).reshape(vals.shape)
    new_state = vals[:, -1, :, -1].copy()
    return _Step(t0, t1, edges, gens, coefs, vals), new_state, dropped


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
    y = np.empty((B, system.dim, t_out.size))
    zm_all, ze_all, zt_all = [], [], []

    def log_zeros(step):
        members, entries, times = _find_zeros(system, step)
        zm_all.append(members)
        ze_all.append(entries)
        zt_all.append(times)
        return members, times

    ring = deque()
    for j in range(-m, 0):
        st = _history_step(system, hist, j * tau / m, (j + 1) * tau / m if j < -1 else 0.0, q)
        zmem, ztim = log_zeros(st)
        st.next_edges, st.next_gens = _next_edges(st, zmem, ztim, generations)
        ring.append(st)

    state = hist.initial_states.copy()
    # Output points at t = 0 (and any before the first step ends) come from phi(0).
    n_done = 0
    while n_done < t_out.size and t_out[n_done] <= 0.0:
        y[:, :, n_done] = state
        n_done += 1
    max_pieces, dropped = 1, 0
    prev = ring[-1]
    for k in range(N):
        t0 = k * tau / m
        t1 = (k + 1) * tau / m
        past = ring.popleft()
        step, new_state, drop = _advance(system, past, tau, t0, t1, state, gain, q,
                                         max_breakpoints)
        dropped += drop
        max_pieces = max(max_pieces, step.coefs.shape[1])
        zmem, ztim = log_zeros(step)
        _log_grid_zeros(system, prev, step, state, zm_all, ze_all, zt_all)
        step.next_edges, step.next_gens = _next_edges(step, zmem, ztim, generations)
        ring.append(step)
        last = k == N - 1
        hi = t_out.size if last else np.searchsorted(t_out, t1, side='left')
        if hi > n_done:
            tt = np.broadcast_to(t_out[n_done:hi], (B, hi - n_done))
            y[:, :, n_done:hi] = np.swapaxes(_eval_step(step, tt), 1, 2)
            n_done = hi
        state = new_state
        prev = step
    final_state = y[:, :, -1].copy() if (t_out.size and t_out[-1] == t_final) else (
        _eval_final(ring, t_final, state, B) if N else state.copy())

    members = np.concatenate(zm_all) if zm_all else np.zeros(0, dtype=np.int64)
    entries = np.concatenate(ze_all) if ze_all else np.zeros(0, dtype=np.int64)
    times = np.concatenate(zt_all) if zt_all else np.zeros(0)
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
              'history': getattr(hist, 'kind', None)})


def _eval_final(ring, t_final, state, B):
    step = ring[-1]
    return _eval_step(step, np.full((B, 1), t_final))[:, 0]


def _log_grid_zeros(system, prev, step, start_state, zm_all, ze_all, zt_all):
    """
    Record zeros exactly on the grid point t_k (e.g. z0 = 0): they are interior to no piece.

    Only exact zeros of Y(t_k) are checked (no tolerance); the sign just after
    t_k is compared with the sign just before it, both read a fraction 1e-7 of
    a step away from t_k.
    """
    n = system.n_x
    at_zero = start_state[:, n:] == 0
    if not np.any(at_zero):
        return
    B = start_state.shape[0]
    t0, t1 = step.t0, step.t1
    eps = 1e-7 * (t1 - t0)
    after = np.sign(_eval_step(step, np.full((B, 1), t0 + eps), slice(n, None))[:, 0])
    before = np.sign(_eval_step(prev, np.full((B, 1), t0 - eps), slice(n, None))[:, 0])
    hit = at_zero & (after != before) & (after != 0) & (before != 0)
    b, e = np.nonzero(hit)
    zm_all.append(b)
    ze_all.append(e)
    zt_all.append(np.full(b.size, t0))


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
