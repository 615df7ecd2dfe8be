"""Convergence bookkeeping for a run, bounded in memory whatever its length or batch.

Used by the monitor node and by ``delaystab replay``; plain numpy.
"""
from __future__ import annotations

import numpy as np

from .systems import LieSystem

RESERVOIR = 100_000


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

    def __init__(self, system: LieSystem, initial, fit_window, x_tol=1e-2, y_factor=100.0):
        self.system = system
        self.initial = np.atleast_2d(np.asarray(initial, dtype=float))
        self.batch = self.initial.shape[0]
        self.window = tuple(fit_window)
        self.x_tol, self.y_factor = x_tol, y_factor
        self.sums = np.zeros((5, self.batch))  # n, t, t^2, y, t y
        self.prev_signs = None
        self.switch_count = np.zeros(self.batch, dtype=np.int64)
        self.last_state = self.initial.copy()
        self.last_t = 0.0
        self.max_norm = system.norm(self.initial)
        self.samples = 0

    def update(self, t, states):
        """Add the states at time ``t``; return (member, entry, new sign) of switches."""
        norms = self.system.norm(states)
        self.max_norm = np.maximum(self.max_norm, norms)
        lo, hi = self.window
        if lo <= t <= hi:
            y = np.log(np.maximum(norms, 1e-300))
            sums = self.sums
            sums[0] += 1.0
            sums[1] += t
            sums[2] += t * t
            sums[3] += y
            sums[4] += t * y
        signs = np.sign(self.system.y_part(states))
        switches = ()
        if self.prev_signs is not None:
            changed = (signs != self.prev_signs) & (self.prev_signs != 0)
            if changed.any():
                m, e = np.nonzero(changed)
                self.switch_count += changed.sum(axis=1)
                switches = (m, e, signs[m, e])
        self.prev_signs = signs
        self.last_state, self.last_t = states, t
        self.samples += 1
        return switches

    def rates(self):
        n, st, stt, sy, sty = self.sums
        denom = n * stt - st * st
        with np.errstate(invalid='ignore', divide='ignore'):
            slope = np.where((n >= 2) & (denom > 0), (n * sty - st * sy) / denom, np.nan)
        return -slope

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
        if self.system.n == 2:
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
