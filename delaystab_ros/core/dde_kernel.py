"""
Compiled (numba) pass over one delay interval of the reference engine.

:func:`interval` is :func:`delaystab_ros.core.dde.advance_interval`, the
zero search of ``dde._find_zeros`` (fast Newton and its safeguarded fallback)
and ``dde._hand_on`` in one call: the same method, the same formulas in the
same order, written as loops over members, steps and pieces instead of
array operations.  A pass of the numpy engine is a fixed number (about a
hundred) of small array operations whose cost is per call, not per element;
here it is one call, which makes one trajectory several times faster and a
large batch no slower.

The numpy path stays the reference (``dde.USE_KERNEL = False`` selects it).
The two agree to rounding, not to the last bit: the matrix products here sum
in index order where numpy's BLAS and einsum pick their own order, and
cos/arccos come from libm instead of numpy's SIMD routines
(test_dde.py checks the agreement).

``numba`` is optional: without it (or with the environment variable
``DELAYSTAB_DDE_KERNEL=0``) :data:`AVAILABLE` is False and the engine runs
its numpy path.  Compiled code is cached next to this file (``cache=True``),
so only the first run after an install pays the compile (a few seconds).
"""
from __future__ import annotations

import os

import numpy as np

try:  # pragma: no cover - depends on the install
    if os.environ.get('DELAYSTAB_DDE_KERNEL', '1') == '0':
        raise ImportError('disabled by DELAYSTAB_DDE_KERNEL=0')
    from numba import njit
    AVAILABLE = True
except ImportError:  # pragma: no cover
    AVAILABLE = False

    def njit(*args, **kwargs):
        """Stand-in decorator: the functions stay plain Python (never called)."""
        return (lambda f: f) if not args or not callable(args[0]) else args[0]


def term_arrays(pair):
    """
    Return the structure constants of ``pair`` as arrays for :func:`interval`.

    Returns ``(action, action_c, bracket, bracket_c, bracket_start)``:
    action rows (out, k, b, mode), bracket rows (a, b, mode) grouped per
    component of h by ``bracket_start``; mode 0 is c = 1, 1 is c = -1, 2 any
    other c (multiplied as the numpy kernels of ``algebra._compile`` do).
    """
    def mode(c):
        return 0 if c == 1 else (1 if c == -1 else 2)
    act = np.array([(int(o), int(k), int(b), mode(c)) for o, k, b, c in pair.action_terms],
                   dtype=np.int64).reshape(-1, 4)
    act_c = np.array([float(c) for *_, c in pair.action_terms], dtype=float)
    rows, coef, start = [], [], [0]
    for terms in pair.bracket_terms:
        for c, a, b in terms:
            rows.append((int(a), int(b), mode(c)))
            coef.append(float(c))
        start.append(len(rows))
    return (act, act_c, np.array(rows, dtype=np.int64).reshape(-1, 3), np.array(coef, dtype=float),
            np.array(start, dtype=np.int64))


@njit(cache=True, error_model='numpy', nogil=True)
def _sign(v):
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return v          # 0.0 (with its sign bit, as np.sign), or nan


@njit(cache=True, error_model='numpy', nogil=True)
def _law(x, G, act, act_c, u):
    """
    Write u = -x + [G, x] into ``u`` (n, nodes): ``feedback.switching_law``, G = gain * signs.

    The same operations in the same order as the numpy kernel that
    ``algebra._compile`` writes for ``add_action``: equal to the last bit
    (test_dde.py checks it for so(n) and sl(n)).
    """
    n, nq = x.shape
    for c in range(n):
        for q in range(nq):
            u[c, q] = -x[c, q]
    for a in range(act.shape[0]):
        o, k, b, md = act[a, 0], act[a, 1], act[a, 2], act[a, 3]
        if md == 0:
            for q in range(nq):
                u[o, q] += G[k] * x[b, q]
        elif md == 1:
            for q in range(nq):
                u[o, q] -= G[k] * x[b, q]
        else:
            gk = act_c[a] * G[k]
            for q in range(nq):
                u[o, q] += gk * x[b, q]


@njit(cache=True, error_model='numpy', nogil=True)
def _law_rows(x, G, act, act_c):
    u = np.empty_like(x)
    for i in range(x.shape[0]):
        _law(x[i], G[i], act, act_c, u[i])
    return u


def switching_law(system, x, signs, gain):
    """
    Apply the compiled pass's copy of the law (for tests).

    ``x`` (K, n_x, nodes), ``signs`` (K, n_y), ``gain`` (K,).  Returns u
    (K, n_x, nodes), which must equal
    ``feedback.switching_law(system, x, signs, gain, axis=-2)``.
    """
    act, act_c = term_arrays(system.pair)[:2]
    G = np.asarray(gain, dtype=float)[:, None] * np.asarray(signs, dtype=float)
    return _law_rows(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(G), act, act_c)


@njit(cache=True, error_model='numpy', nogil=True)
def _bracketed(c, dc, lo, hi, flo, iterations):
    """Find one root as ``dde._newton_bracketed`` does; ``dc``: the derivative's coefficients."""
    nq = c.size
    T = np.empty(nq)
    x = 0.5 * (lo + hi)
    for _ in range(iterations):
        T[0] = 1.0
        if nq > 1:
            T[1] = x
        for k in range(2, nq):
            T[k] = 2.0 * x * T[k - 1] - T[k - 2]
        fx = 0.0
        dfx = 0.0
        for k in range(nq):
            fx += c[k] * T[k]
            dfx += dc[k] * T[k]
        exact = fx == 0.0
        same = _sign(fx) == _sign(flo)
        if same and not exact:
            lo = x
            flo = fx
        if not same and not exact:
            hi = x
        xn = x - fx / dfx
        if not np.isfinite(xn) or xn <= lo or xn >= hi:
            xn = 0.5 * (lo + hi)
        done = exact or (hi - lo <= 4.5e-16) or (abs(xn - x) <= 2.3e-16)
        if exact:
            lo = x
            hi = x
        else:
            x = xn
        if done:
            break
    return min(max(x, lo), hi)


@njit(cache=True, error_model='numpy', nogil=True)
def interval(nt, ng, no, tau, t0, t1, p_edges, p_half, p_vx, p_vY, p_ymid, state, gain, steps,
             kvec, to_coef, nodes_mid, integrate, fine_to_store, to_samples, to_newton,
             samples, sample_gap, der, middle, act, act_c, br, br_c, br_start,
             newton_tol, newton_iterations, generations, pad_gen, zero_origin, tiny):
    """
    Compute one delay interval from the one before (see ``dde.advance_interval``).

    ``nt, ng, no`` (R, W) are the breakpoints the past interval hands on
    (capped already), ``t0, t1`` (R, 1) each row's step, ``p_*`` the past
    interval's arrays, ``state`` (B, dim) the state at the interval's
    start, ``gain`` (R, 1).

    Returns edges, half, vx, vY, ymid, D, the zeros ((row, entry) (2, Z)
    and time (Z,)), the breakpoints handed on (next_t, (next_g, next_o)),
    and whether an entry of Y is exactly 0 at a step's start.
    """
    R, W = nt.shape
    P = W - 1
    Pp = p_edges.shape[1] - 1
    NP = R * Pp
    n, nq = p_vx.shape[2], p_vx.shape[3]
    ny = p_vY.shape[2]
    Rf = fine_to_store.shape[0]
    S = to_samples.shape[1]
    NM = integrate.shape[1]                 # 2 Rf + nq
    B, dim = state.shape
    Q = steps * P

    # Edges of the pieces, their generations and the past piece each continues.
    edges = np.empty((R, P + 1))
    half = np.empty((R, P))
    gens = np.empty((R, max(P - 1, 0)), dtype=np.int64)
    origins = np.empty((R, P + 1), dtype=np.int64)
    # The past pieces' centres and inverse half-widths (as _Interval has them),
    # and the column where each past row's last real piece ends.
    p_centre = np.empty(NP)
    p_scale = np.empty(NP)
    p_ends = np.empty(R, dtype=np.int64)
    for r in range(R):
        cnt = 0
        for j in range(Pp):
            p_centre[r * Pp + j] = p_edges[r, j] + p_half[r, j]
            p_scale[r * Pp + j] = 1.0 / max(p_half[r, j], tiny)
            cnt += p_edges[r, j] < p_edges[r, Pp]
        p_ends[r] = cnt
    for r in range(R):
        lo, hi = t0[r, 0], t1[r, 0]
        for j in range(W):
            e = nt[r, j] + tau
            if e < lo:
                e = lo
            if e > hi:
                e = hi
            edges[r, j] = e
            real = e < hi
            origins[r, j] = no[r, j] if real else p_ends[r]
            if 1 <= j < W - 1:
                gens[r, j - 1] = ng[r, j] if real else pad_gen
        for j in range(P):
            hj = edges[r, j + 1] - edges[r, j]
            hj *= 0.5
            half[r, j] = hj

    vx = np.empty((R, P, n, nq))
    vY = np.empty((R, P, ny, nq))
    ymid = np.empty((R * P, ny))
    Ys = np.empty((R * P * ny, S))
    D = np.empty((B, Q + 1, dim))
    xd = np.empty((n, nq))
    ym = np.empty(ny)
    G = np.empty(ny)
    u = np.empty((n, nq))
    M = np.empty((n, NM))
    xf = np.empty((n, Rf))
    integ = np.empty((ny, Rf))
    vy = np.empty(nq)
    Tk = np.empty(nq)
    Wt = np.empty(nq)
    for b in range(B):
        for c in range(dim):
            D[b, 0, c] = state[b, c]
        for i in range(steps):
            r = b * steps + i
            for j in range(P):
                idx = i * P + j
                h = half[r, j]
                left = origins[r, j]
                if origins[r, j + 1] - left != 1 and h > 0.0:
                    # Split by a zero or spanning a dropped edge: evaluate the
                    # past polynomials at the nodes and the midpoint.
                    start = edges[r, j] - tau
                    for node in range(nq + 1):
                        t = start + h * nodes_mid[node]
                        pc = r * Pp
                        if Pp > 1:
                            for cc in range(1, Pp):
                                if p_edges[r, cc] < t:
                                    pc += 1
                        s = t - p_centre[pc]
                        s *= p_scale[pc]
                        pr, pj = pc // Pp, pc % Pp
                        s = min(max(s, -1.0), 1.0)
                        th = np.arccos(s)
                        for k in range(nq):
                            Tk[k] = np.cos(th * kvec[k])
                        for q in range(nq):
                            acc = 0.0
                            for k in range(nq):
                                acc += Tk[k] * to_coef[k, q]
                            Wt[q] = acc
                        if node < nq:
                            for c in range(n):
                                acc = 0.0
                                for q in range(nq):
                                    acc += p_vx[pr, pj, c, q] * Wt[q]
                                xd[c, node] = acc
                        else:
                            for e in range(ny):
                                acc = 0.0
                                for q in range(nq):
                                    acc += p_vY[pr, pj, e, q] * Wt[q]
                                ym[e] = acc
                else:
                    flat = left + r * Pp
                    if flat < 0:
                        flat = 0
                    elif flat > NP - 1:
                        flat = NP - 1
                    pr, pj = flat // Pp, flat % Pp
                    for c in range(n):
                        for q in range(nq):
                            xd[c, q] = p_vx[pr, pj, c, q]
                    for e in range(ny):
                        ym[e] = p_ymid[flat, e]
                # The law u = -x + g [S, x] at the storage nodes.
                g = gain[r, 0]
                for e in range(ny):
                    G[e] = g * _sign(ym[e])
                _law(xd, G, act, act_c, u)
                # u at the fine nodes, int u at the fine and storage nodes (each
                # sum in node order; the loop over columns is the inner one).
                for c in range(n):
                    for col in range(NM):
                        M[c, col] = 0.0
                    for q in range(nq):
                        uq = u[c, q]
                        for col in range(NM):
                            M[c, col] += uq * integrate[q, col]
                    for col in range(Rf, NM):
                        M[c, col] *= h
                for c in range(n):
                    xa = D[b, idx, c]
                    D[b, idx + 1, c] = xa + M[c, NM - 1]
                    for f in range(Rf):
                        xf[c, f] = M[c, Rf + f] + xa
                    for q in range(nq):
                        vx[r, j, c, q] = M[c, 2 * Rf + q] + xa
                # [u, x(t_a) + X] at the fine nodes (terms in the order of
                # algebra._compile's expression).
                for e in range(ny):
                    t_lo, t_hi = br_start[e], br_start[e + 1]
                    if t_hi == t_lo:
                        for f in range(Rf):
                            integ[e, f] = 0.0 * xf[0, f]
                    for tt in range(t_lo, t_hi):
                        a, bb, md, cf = br[tt, 0], br[tt, 1], br[tt, 2], br_c[tt]
                        if tt == t_lo:
                            for f in range(Rf):
                                p = xf[a, f] * M[bb, f]
                                integ[e, f] = p if md == 0 else (-p if md == 1 else cf * p)
                        elif md == 0:
                            for f in range(Rf):
                                integ[e, f] += xf[a, f] * M[bb, f]
                        elif md == 1:
                            for f in range(Rf):
                                integ[e, f] -= xf[a, f] * M[bb, f]
                        else:
                            for f in range(Rf):
                                integ[e, f] += cf * (xf[a, f] * M[bb, f])
                for e in range(ny):
                    for q in range(nq):
                        vy[q] = 0.0
                    for f in range(Rf):
                        w = integ[e, f]
                        for q in range(nq):
                            vy[q] += w * fine_to_store[f, q]
                    for q in range(nq):
                        vy[q] *= h
                    ya = D[b, idx, n + e]
                    D[b, idx + 1, n + e] = ya + vy[nq - 1]
                    row = (r * P + j) * ny + e
                    for smp in range(S):
                        Ys[row, smp] = 0.0
                    for q in range(nq):
                        v = vy[q] + ya
                        vY[r, j, e, q] = v
                        for smp in range(S):
                            Ys[row, smp] += v * to_samples[q, smp]
                    ymid[r * P + j, e] = Ys[row, middle]

    # Zeros: sign changes between samples, then samples exactly on a zero.
    NR = R * P * ny
    n_change = 0
    n_exact = 0
    for row in range(NR):
        nonzero = False
        for smp in range(S):
            if Ys[row, smp] != 0.0:
                nonzero = True
        for smp in range(S - 1):
            if _sign(Ys[row, smp]) * _sign(Ys[row, smp + 1]) < 0.0:
                n_change += 1
            if nonzero and 0 < smp and Ys[row, smp] == 0.0:
                n_exact += 1
    NZ = n_change + n_exact
    z_pe = np.empty(NZ, dtype=np.int64)
    z_root = np.empty(NZ)
    if NZ:
        C = np.empty((3, nq))
        T = np.empty(nq)
        F = np.empty(3)
        dc = np.empty(nq)
        kz = 0
        for row in range(NR):
            for smp in range(S - 1):
                flo, fhi = Ys[row, smp], Ys[row, smp + 1]
                if _sign(flo) * _sign(fhi) < 0.0:
                    v = vY[(row // ny) // P, (row // ny) % P, row % ny]
                    for jj in range(3):
                        for q in range(nq):
                            acc = 0.0
                            for qq in range(nq):
                                acc += v[qq] * to_newton[qq, jj * nq + q]
                            C[jj, q] = acc
                    lo, gap = samples[smp], sample_gap[smp]
                    x = lo - flo * gap / (fhi - flo)
                    dx = 0.0
                    for _ in range(2):
                        th = np.arccos(x)
                        for k in range(nq):
                            T[k] = np.cos(th * kvec[k])
                        for jj in range(3):
                            acc = 0.0
                            for q in range(nq):
                                acc += C[jj, q] * T[q]
                            F[jj] = acc
                        dx = F[0] / F[1]
                        x = x - dx
                    ok = (abs(F[2] * dx * dx) <= newton_tol * abs(F[1])) and x >= lo
                    ok = ok and x <= lo + gap
                    if not ok:
                        for k in range(nq):
                            acc = 0.0
                            for q in range(nq):
                                acc += C[0, q] * der[k, q]
                            dc[k] = acc
                        x = _bracketed(C[0], dc, lo, lo + gap, flo, newton_iterations)
                    z_pe[kz] = row
                    z_root[kz] = x
                    kz += 1
        for row in range(NR):
            nonzero = False
            for smp in range(S):
                if Ys[row, smp] != 0.0:
                    nonzero = True
            if nonzero:
                for smp in range(1, S - 1):
                    if Ys[row, smp] == 0.0:
                        z_pe[kz] = row
                        z_root[kz] = samples[smp]
                        kz += 1
    z_int = np.empty((2, NZ), dtype=np.int64)
    z_row, z_entry = z_int[0], z_int[1]
    z_time = np.empty(NZ)
    counts = np.zeros(R, dtype=np.int64)
    for kz in range(NZ):
        piece = z_pe[kz] // ny
        z_entry[kz] = z_pe[kz] % ny
        rr = piece // P
        z_row[kz] = rr
        tz = half[rr, piece % P] * (1.0 + z_root[kz])
        tz += edges[rr, piece % P]
        z_time[kz] = tz
        counts[rr] += 1

    # Breakpoints handed on: own interior edges one generation older (dropped
    # after ``generations``) and the zeros (generation 0), sorted per row.
    first = np.empty(R + 1, dtype=np.int64)
    first[0] = 0
    for r in range(R):
        first[r + 1] = first[r] + counts[r]
    by_row = np.empty(NZ, dtype=np.int64)
    fill = first[:R].copy()
    for kz in range(NZ):
        by_row[fill[z_row[kz]]] = kz
        fill[z_row[kz]] += 1
    Zmax = 0
    for r in range(R):
        Zmax = max(Zmax, counts[r])
    L = P + 1 + Zmax
    bt = np.empty((R, L))
    bg = np.empty((R, L), dtype=np.int64)
    bo = np.empty((R, L), dtype=np.int64)
    n_fin = 0
    for r in range(R):
        m = 0
        for j in range(1, P):
            gg = gens[r, j - 1]
            bt[r, m] = edges[r, j] if gg < generations else np.inf
            bg[r, m] = gg + 1
            bo[r, m] = j
            m += 1
        for kk in range(first[r], first[r + 1]):
            bt[r, m] = z_time[by_row[kk]]
            bg[r, m] = 0
            bo[r, m] = zero_origin
            m += 1
        # Stable insertion sort by time.
        for a in range(1, m):
            ta, ga, oa = bt[r, a], bg[r, a], bo[r, a]
            c = a - 1
            while c >= 0 and bt[r, c] > ta:
                bt[r, c + 1], bg[r, c + 1], bo[r, c + 1] = bt[r, c], bg[r, c], bo[r, c]
                c -= 1
            bt[r, c + 1], bg[r, c + 1], bo[r, c + 1] = ta, ga, oa
        fin = 0
        for a in range(m):
            if np.isfinite(bt[r, a]):
                fin += 1
        n_fin = max(n_fin, fin)
        counts[r] = m
    Wn = n_fin + 2
    next_t = np.empty((R, Wn))
    next_go = np.empty((2, R, Wn), dtype=np.int64)
    next_g, next_o = next_go[0], next_go[1]
    for r in range(R):
        next_t[r, 0], next_g[r, 0], next_o[r, 0] = -np.inf, pad_gen, 0
        for a in range(1, Wn):
            if a - 1 < counts[r]:
                next_t[r, a], next_g[r, a], next_o[r, a] = (bt[r, a - 1], bg[r, a - 1],
                                                            bo[r, a - 1])
            else:
                next_t[r, a], next_g[r, a], next_o[r, a] = np.inf, pad_gen, P
    grid_zero = False
    for b in range(B):
        for i in range(steps):
            for e in range(ny):
                if D[b, i * P, n + e] == 0.0:
                    grid_zero = True
    return edges, half, vx, vY, ymid, D, z_int, z_time, next_t, next_go, grid_zero
