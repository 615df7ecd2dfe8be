"""Convergence bookkeeping for a run, bounded in memory whatever its length or batch.

Used by the monitor node and by ``delaystab replay``; plain numpy.
"""
from __future__ import annotations

import numpy as np

from .systems import CartanSystem

RESERVOIR = 100_000
# log||state|| is floored where ||state||^2 would underflow (||state|| < 1.5e-154).
_SQ_FLOOR = np.finfo(float).tiny


class ConvergenceTracker:
    """Online summary of a batch trajectory: norms, fitted rate, switches, final state.

    Convergence of a member is decided at the end as
    ``||x(T)|| <= x_tol * ||x(0)||`` and ``||Y(T)|| <= y_factor * ||x(T)||^2``
    (plus a floor far below any physical scale): Y settles at a non-zero
    value exactly when the switching stops before x is gone, and while the
    state converges Y stays within a band proportional to ||x||^2 (z ~ r^2,
    ERRATA's numerical note), so an absolute threshold on Y would misjudge
    small initial conditions.

    The rate is the least-squares slope of log ||state|| over ``fit_window``
    (sums kept online, so memory does not grow with the run).
    """

    def __init__(self, system: CartanSystem, initial, fit_window, x_tol=1e-2, y_factor=100.0):
        self.system = system
        self.initial = np.atleast_2d(np.asarray(initial, dtype=float))
        self.batch = self.initial.shape[0]
        self.window = tuple(fit_window)
        self.x_tol, self.y_factor = x_tol, y_factor
        # Least-squares sums of y = log||state|| against t. Every member is sampled
        # at the same times, so n, sum t and sum t^2 are scalars.
        self._n = self._st = self._stt = 0.0
        self._sy = np.zeros(self.batch)
        self._sty = np.zeros(self.batch)
        self.prev_signs = None
        self.switch_count = np.zeros(self.batch, dtype=np.int64)
        self.last_state = self.initial.copy()
        self.last_t = 0.0
        # Scratch for the norms and the fit: the monitor runs them on the whole
        # batch at every step, and fresh (batch, dim) temporaries cost as much as
        # the arithmetic.
        self._products = np.empty_like(self.initial)
        self._sq = np.empty(self.batch)
        self._y = np.empty(self.batch)
        self._max_sq = self._squared_norms(self.initial).copy()
        self.samples = 0

    def _squared_norms(self, states):
        """||state||^2 per member, into scratch.

        Squares summed column by column: ~10x faster than np.linalg.norm over
        (batch, dim) for the small dims of the paper's systems.  Not a mat-vec
        with ones, which is faster alone but a BLAS call: a threaded BLAS spins
        on the core the other nodes need.
        """
        p = self._products
        if states.shape != p.shape or p.shape[-1] > 8:
            return np.einsum('...i,...i->...', states, states)
        np.multiply(states, states, out=p)
        sq = self._sq
        np.copyto(sq, p[:, 0])
        for j in range(1, p.shape[1]):
            np.add(sq, p[:, j], out=sq)
        return sq

    @property
    def max_norm(self):
        """Largest ||state|| of each member seen so far."""
        return np.sqrt(self._max_sq)

    def update(self, t, states):
        """Add the states at time ``t``; return (member, entry, new sign) of switches."""
        states = np.asarray(states, dtype=float)
        sq = self._squared_norms(states)
        np.maximum(self._max_sq, sq, out=self._max_sq)
        lo, hi = self.window
        if lo <= t <= hi:
            y = np.maximum(sq, _SQ_FLOOR, out=self._y)
            np.log(y, out=y)
            y *= 0.5
            self._n += 1.0
            self._st += t
            self._stt += t * t
            self._sy += y
            y *= t
            self._sty += y
        signs = np.sign(self.system.y_part(states))
        switches = ()
        if self.prev_signs is not None:
            changed = signs != self.prev_signs
            # Most steps switch nothing: the test for a zero before is only paid
            # when something changed.
            if changed.any():
                changed &= self.prev_signs != 0
            if changed.any():
                m, e = np.nonzero(changed)
                self.switch_count += changed.sum(axis=1)
                switches = (m, e, signs[m, e])
        self.prev_signs = signs
        self.last_state, self.last_t = states, t
        self.samples += 1
        return switches

    def rates(self):
        n, st, stt = self._n, self._st, self._stt
        denom = n * stt - st * st
        if n < 2 or not denom > 0:
            return np.full(self.batch, np.nan)
        return -(n * self._sty - st * self._sy) / denom

    def converged(self):
        x = np.linalg.norm(self.system.x_part(self.last_state), axis=-1)
        Y = np.linalg.norm(self.system.y_part(self.last_state), axis=-1)
        x0 = np.linalg.norm(self.system.x_part(self.initial), axis=-1)
        scale = np.maximum(self.max_norm, 1e-300)
        return (x <= self.x_tol * x0) & (Y <= self.y_factor * x * x + 1e-14 * scale)

    def summary(self):
        """Plain-JSON summary: batch-1 runs report scalars, ensembles lists and counts."""
        conv = self.converged()
        rates = self.rates()
        final_norm = self.system.norm(self.last_state)
        y_final = self.system.y_part(self.last_state)
        out = {
            't_end': float(self.last_t),
            'batch': int(self.batch),
            'converged_count': int(conv.sum()),
            'samples': int(self.samples),
        }
        per = {
            'converged': conv.tolist(),
            'final_norm': final_norm.tolist(),
            'rate': [None if not np.isfinite(r) else float(r) for r in rates],
            'switches': self.switch_count.tolist(),
            'final_state': self.last_state.tolist(),
        }
        if self.system.n_y == 1:
            per['z_final'] = y_final[:, 0].tolist()
        else:
            per['Y_final'] = y_final.tolist()
        if self.batch == 1:
            per = {k: v[0] for k, v in per.items()}
        out.update(per)
        return out


class DelayStats:
    """Mean, p50, p99, max of a stream of delays with a bounded reservoir."""

    def __init__(self, seed=0):
        self.values = np.empty(RESERVOIR)
        self.n = 0
        self.total = 0.0
        self.maximum = -np.inf
        self.minimum = np.inf
        self._rng = np.random.default_rng(seed)

    def add(self, value):
        self.total += value
        self.maximum = max(self.maximum, value)
        self.minimum = min(self.minimum, value)
        if self.n < RESERVOIR:
            self.values[self.n] = value
        else:
            j = self._rng.integers(0, self.n + 1)
            if j < RESERVOIR:
                self.values[j] = value
        self.n += 1

    def summary(self):
        if self.n == 0:
            return {'count': 0}
        v = self.values[:min(self.n, RESERVOIR)]
        return {'count': int(self.n), 'mean': self.total / self.n,
                'p50': float(np.percentile(v, 50)), 'p99': float(np.percentile(v, 99)),
                'max': float(self.maximum), 'min': float(self.minimum)}


def converged(system, initial, final, max_norm=None, x_tol=1e-2, y_factor=100.0):
    """Temporary: replaced by the record owner's version at merge."""
    initial = np.atleast_2d(np.asarray(initial, dtype=float))
    final = np.atleast_2d(np.asarray(final, dtype=float))
    x = np.linalg.norm(system.x_part(final), axis=-1)
    Y = np.linalg.norm(system.y_part(final), axis=-1)
    x0 = np.linalg.norm(system.x_part(initial), axis=-1)
    scale = system.norm(initial) if max_norm is None else np.asarray(max_norm, dtype=float)
    scale = np.maximum(np.maximum(scale, system.norm(final)), 1e-300)
    with np.errstate(invalid='ignore'):
        return (x <= x_tol * x0) & (Y <= y_factor * x * x + 1e-14 * scale)
