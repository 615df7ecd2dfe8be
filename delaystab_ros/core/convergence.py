"""
Convergence of a run: the rule (:func:`converged`) and its online bookkeeping.

The rule is written here once; the monitor (through
:class:`ConvergenceTracker`), ``delaystab replay`` and the sweeps of
``experiments.sweeps`` (on the reference engine's final states) all call it.
The tracker is bounded in memory whatever the run's length or batch.  Plain
numpy.
"""
from __future__ import annotations

import numpy as np

from .systems import running_sum


RESERVOIR = 100_000
X_TOL = 1e-2        # ||x(T)|| <= X_TOL * ||x(0)||
Y_FACTOR = 100.0    # ||Y(T)|| <= Y_FACTOR * ||x(T)||^2 (+ the floor)
# log||state|| is floored where ||state||^2 would underflow (||state|| < 1.5e-154).
_SQ_FLOOR = np.finfo(float).tiny


def converged(system, initial, final, max_norm=None, x_tol=X_TOL,
              y_factor=Y_FACTOR, includes_final=False):
    """
    Tell which members of a batch converged: the package's one convergence rule.

    A member converged when ``||x(T)|| <= x_tol * ||x(0)||`` and
    ``||Y(T)|| <= y_factor * ||x(T)||^2 + 1e-14 * max ||state||``.  Y settles
    at a non-zero value exactly when the switching stops before x is gone,
    and while the state converges Y stays within a band proportional to
    ||x||^2 (z ~ r^2, ERRATA's numerical note), so an absolute threshold on Y
    would misjudge small initial conditions; the floor, far below any
    physical scale, keeps a state that is numerically zero converged.

    Parameters
    ----------
    system : CartanSystem
        The system the states belong to.
    initial, final : array_like, shape (batch, dim) or (dim,)
        Each member's initial and final state.
    max_norm : array_like, shape (batch,) or scalar, optional
        The largest ||state|| of each member over the run, for the floor.
        ``None``: ``||initial||``.  The final state's norm is taken when it is
        larger, unless ``includes_final``.
    x_tol, y_factor : float
        The rule's two tolerances.
    includes_final : bool
        ``max_norm`` already covers the final state (a running maximum, as
        :attr:`ConvergenceTracker.max_norm`): it is used as it is.  Taking the
        maximum with ``||final||`` again would not be a no-op for dim > 8,
        where the tracker sums the squares in another order than
        ``np.linalg.norm`` and the two can differ in the last bit.

    Returns
    -------
    numpy.ndarray of bool, shape (batch,)
        True for each member that converged.

    """
    initial = np.atleast_2d(np.asarray(initial, dtype=float))
    final = np.atleast_2d(np.asarray(final, dtype=float))
    x = np.linalg.norm(system.x_part(final), axis=-1)
    Y = np.linalg.norm(system.y_part(final), axis=-1)
    x0 = np.linalg.norm(system.x_part(initial), axis=-1)
    scale = system.norm(initial) if max_norm is None else np.asarray(max_norm, dtype=float)
    if max_norm is None or not includes_final:
        scale = np.maximum(scale, system.norm(final))
    scale = np.maximum(scale, 1e-300)
    with np.errstate(invalid='ignore'):   # a NaN state is simply not converged
        return (x <= x_tol * x0) & (Y <= y_factor * x * x + 1e-14 * scale)


def nonzero_indices(mask):
    """
    Return ``np.nonzero(mask)``: the same index arrays, in the same (C) order.

    ``np.nonzero`` of a 3-d mask costs ~13x what the flat indices and their
    unravelling do (an ensemble of 10,000 members: 136 against 11 us a sample).
    """
    return np.unravel_index(np.flatnonzero(mask), mask.shape)


class ConvergenceTracker:
    """
    Online summary of a batch trajectory: norms, fitted rate, switches, final state.

    Convergence of a member is decided at the end by :func:`converged` on the
    last state, with the largest norm seen as the floor's scale.

    The rate is the least-squares slope of log ||state|| over ``fit_window``
    (sums kept online, so memory does not grow with the run).
    """

    def __init__(self, system, initial, fit_window, x_tol=X_TOL, y_factor=Y_FACTOR):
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
        self._max_sq = self._squared_norms(self.initial)
        self.samples = 0

    def _squared_norms(self, states):
        """
        Compute ||state||^2 per member (and per sample of a block).

        Squares summed column by column, in the same order at every block
        size (the record must not depend on how the samples came): ~10x faster
        than np.linalg.norm over (batch, dim) for the small dims of the paper's
        systems.  Not a mat-vec with ones, which is faster alone but a BLAS
        call: a threaded BLAS spins on the core the other nodes need.
        """
        p = states * states
        sq = p[..., 0].copy()
        for j in range(1, p.shape[-1]):
            np.add(sq, p[..., j], out=sq)
        return sq

    @property
    def max_norm(self):
        """Largest ||state|| of each member seen so far."""
        return np.sqrt(self._max_sq)

    def update(self, t, states):
        """
        Add the states at time ``t``; return (member, entry, new sign) of switches.

        One sample: the arithmetic of :meth:`update_block` on a block of one
        (each running sum is one addition), without its array bookkeeping,
        which costs more than the sums for a small batch.
        """
        t = float(t)
        states = np.asarray(states, dtype=float)
        sq = self._squared_norms(states)
        np.maximum(self._max_sq, sq, out=self._max_sq)
        lo, hi = self.window
        if lo <= t <= hi:
            y = np.maximum(sq, _SQ_FLOOR)
            np.log(y, out=y)
            y *= 0.5
            self._n += 1.0
            self._st += t
            self._stt += t * t
            self._sy = self._sy + y
            y *= t
            self._sty = self._sty + y
        signs = np.sign(self.system.y_part(states))
        switches = ()
        if self.prev_signs is not None:
            changed = signs != self.prev_signs
            # Most samples switch nothing: the zero test is only paid when one did.
            if changed.any():
                changed &= self.prev_signs != 0
            if changed.any():
                m, e = nonzero_indices(changed)
                self.switch_count += changed.sum(axis=1)
                switches = (m, e, signs[m, e])
        self.prev_signs = signs
        self.last_state, self.last_t = states, t
        self.samples += 1
        return switches

    def update_block(self, ts, states):
        """
        Add a block of samples: ``states`` (b, batch, dim) at times ``ts`` (b,).

        Returns ``(sample, member, entry, new sign)`` of the switches.  Every sum
        runs in sample order (``systems.running_sum`` from the sum so far), so the
        summary is bitwise the same whether the samples come one by one or in
        blocks of any size.
        """
        ts = np.asarray(ts, dtype=float)
        states = np.asarray(states, dtype=float)
        if len(ts) == 1:
            switches = self.update(ts[0], states[0])
            m, e, s = switches if switches else (np.zeros(0, dtype=np.int64),) * 2 + \
                (np.zeros(0),)
            return np.zeros(len(m), dtype=np.int64), m, e, s
        sq = self._squared_norms(states)
        np.maximum(self._max_sq, sq.max(axis=0), out=self._max_sq)
        lo, hi = self.window
        inside = (lo <= ts) & (ts <= hi)
        if inside.any():
            tw = ts[inside]
            y = np.maximum(sq[inside], _SQ_FLOOR)
            np.log(y, out=y)
            y *= 0.5
            self._n += float(len(tw))
            self._st = float(running_sum(np.concatenate([[self._st], tw]))[-1])
            self._stt = float(running_sum(np.concatenate([[self._stt], tw * tw]))[-1])
            self._sy = running_sum(np.concatenate([self._sy[None], y]))[-1]
            y *= tw[:, None]
            self._sty = running_sum(np.concatenate([self._sty[None], y]))[-1]
        signs = np.sign(self.system.y_part(states))
        first = 0 if self.prev_signs is not None else 1
        prev = signs[:-1] if self.prev_signs is None else \
            np.concatenate([self.prev_signs[None], signs[:-1]])
        changed = signs[first:] != prev
        # A sign leaving 0 is no switch.
        changed &= prev != 0
        if changed.any():
            i, m, e = nonzero_indices(changed)
            self.switch_count += changed.sum(axis=(0, 2))
            i = i + first
        else:   # most blocks switch nothing: no index arrays of the whole block
            i = m = e = np.zeros(0, dtype=np.int64)
        self.prev_signs = signs[-1]
        self.last_state, self.last_t = states[-1], float(ts[-1])
        self.samples += len(ts)
        return i, m, e, signs[i, m, e]

    def rates(self):
        n, st, stt = self._n, self._st, self._stt
        denom = n * stt - st * st
        if n < 2 or not denom > 0:
            return np.full(self.batch, np.nan)
        return -(n * self._sty - st * self._sy) / denom

    def converged(self):
        """:func:`converged` of each member's last state (bool, shape (batch,))."""
        return converged(self.system, self.initial, self.last_state, self.max_norm,
                         self.x_tol, self.y_factor, includes_final=True)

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

    def add_many(self, values):
        """:meth:`add` each of ``values`` in order (the same sums and the same draws)."""
        values = np.asarray(values, dtype=float)
        if not len(values):
            return
        fill = min(max(RESERVOIR - self.n, 0), len(values))
        if fill:
            head = values[:fill]
            self.total = float(np.add.accumulate(np.concatenate([[self.total], head]))[-1])
            self.maximum = max(self.maximum, float(head.max()))
            self.minimum = min(self.minimum, float(head.min()))
            self.values[self.n:self.n + fill] = head
            self.n += fill
        for value in values[fill:].tolist():  # past the reservoir: one draw each
            self.add(value)

    def summary(self):
        if self.n == 0:
            return {'count': 0}
        v = self.values[:min(self.n, RESERVOIR)]
        return {'count': int(self.n), 'mean': self.total / self.n,
                'p50': float(np.percentile(v, 50)), 'p99': float(np.percentile(v, 99)),
                'max': float(self.maximum), 'min': float(self.minimum)}
