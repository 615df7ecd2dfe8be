"""
The sampled-data twin: the delayed feedback as a clocked, zero-order-hold loop.

This is the arithmetic the ROS node graph (plant, delay relay, controller)
performs, written once so both can be checked against each other to 1e-12.
With a sampling step h and a delay of d steps,

    sample_j = state_j                 for j >= 0,
    sample_j = phi(j h)                for j < 0   (the history, built with the
                                                    *requested* delay),
    u_k      = feedback(sample_{k-d})  (eq:delayed_controls on the sample),
    state_{k+1} = step_held(state_k, u_k, h)   (exact flow under the held u_k),

for k = 0 .. N-1 with N = round(t_final / h).  The integer delay is
d = delay_steps(delay, h) = round(delay / h), ties rounded up: a delay that is
not a multiple of h is rounded to the nearest step, and the delay actually
applied, d h, is reported as ``effective_delay`` in the result.

As h -> 0 (with d h -> tau) the twin converges to the continuous DDE
(eq:delayed_feedback_dynamics) at first order: the held control lags the
continuous one by h/2 on average, and a switch is seen up to one step late.

Nothing here knows about ROS; it is plain numpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .feedback import check_order, feedback, sign_pattern
from .history import History, make_history
from .systems import CartanSystem

# Relative slack when rounding a ratio of floats to an integer: 0.15 / 0.05 is
# 2.9999999999999996 in binary, and a ratio meant to be an exact tie (0.15/0.1)
# must round up as documented, not down by one ulp.
_ROUND_SLACK = 1e-9
_BLOCK_BYTES = 4 << 20


def round_half_up(ratio):
    """
    Nearest integer to ``ratio`` (array or scalar), ties rounded up.

    A relative slack of 1e-9 absorbs the binary representation error of a
    ratio of decimal floats, so that e.g. 0.15 / 0.1 counts as the tie 1.5.
    """
    r = np.asarray(ratio, dtype=float)
    return np.floor(r + 0.5 + _ROUND_SLACK * np.maximum(1.0, np.abs(r))).astype(np.int64)


def delay_steps(delay, step):
    """
    Return the number of sampling steps d the delay is rounded to: round(delay / step), ties up.

    Parameters
    ----------
    delay : float or array_like (batch,)
        Requested delay tau >= 0.
    step : float
        Sampling step h > 0.

    Returns
    -------
    int or ndarray of int
        d with |d h - tau| <= h / 2; the effective delay is ``d * step``.

    """
    step = float(step)
    if not step > 0:
        raise ValueError(f'sampling step must be > 0, got {step!r}')
    delay = np.asarray(delay, dtype=float)
    if np.any(~np.isfinite(delay)) or np.any(delay < 0):
        raise ValueError(f'delay must be finite and >= 0, got {delay!r}')
    d = round_half_up(delay / step)
    return int(d) if d.ndim == 0 else d


class SwitchLog:
    """
    Control switching times per member, stored as growing flat chunks.

    Appending one step costs O(number of members that switched); the per-member
    lists are only built on request, so long runs with many members stay cheap.
    """

    def __init__(self, batch: int):
        self.batch = int(batch)
        self._members: list[np.ndarray] = []
        self._times: list[np.ndarray] = []
        self.counts = np.zeros(self.batch, dtype=np.int64)

    def add(self, mask, t):
        """Record a switch at time ``t`` for every member where ``mask`` is True."""
        idx = np.flatnonzero(mask)
        if idx.size:
            self._members.append(idx)
            self._times.append(np.full(idx.size, float(t)))
            self.counts[idx] += 1

    def add_block(self, masks, times):
        """Record the switches of consecutive steps: ``masks`` (steps, batch) at ``times``."""
        step, idx = np.nonzero(masks)
        if idx.size:
            self._members.append(idx)
            self._times.append(np.asarray(times, dtype=float)[step])
            np.add.at(self.counts, idx, 1)

    def flat(self):
        """``(members, times)`` of all switches in recording order."""
        if not self._members:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        return np.concatenate(self._members), np.concatenate(self._times)

    def per_member(self) -> list[np.ndarray]:
        """List (one entry per member) of increasing switch-time arrays."""
        members, times = self.flat()
        order = np.argsort(members, kind='stable')
        splits = np.cumsum(self.counts)[:-1]
        return np.split(times[order], splits)


def _as_batch(system: CartanSystem, initial_states):
    p = np.atleast_2d(np.asarray(initial_states, dtype=float))
    system.check_state(p)
    return p


def _per_member(value, batch: int, name: str):
    v = np.asarray(value, dtype=float)
    if v.ndim == 0:
        return np.full(batch, float(v))
    if v.shape != (batch,):
        raise ValueError(f'{name} must be a scalar or have shape ({batch},), got {v.shape}')
    return v.copy()


class SampledTwin:
    """
    Step-by-step sampled-data loop; :func:`simulate_sampled` is a loop over :meth:`step`.

    Parameters
    ----------
    system : CartanSystem
    alpha : float or array_like (batch,)
        Gain of the switching term, per member allowed.
    delay : float or array_like (batch,)
        Requested delay tau, per member allowed; rounded to ``d`` steps.
    initial_states : array_like (batch, dim) or (dim,)
        phi(0) for every member.
    step : float
        Sampling step h.
    history : str, callable or History
        History on [-tau, 0]; a string or callable goes to
        :func:`history.make_history` with the requested alpha and delay.
    order : {'consistent', 'printed'}
        Order of the so(3) law (ERRATA 7).

    Attributes
    ----------
    k : int
        Index of the current state (time ``k * step``).
    state : ndarray (batch, dim)
        state_k.
    d : ndarray of int (batch,)
        Delay in steps.
    last_control, last_sample : ndarray or None
        u_{k-1} and the sample it was computed from.
    switches : SwitchLog

    """

    def __init__(self, system: CartanSystem, alpha, delay, initial_states, step, *,
                 history='iota+', order='consistent'):
        check_order(order)
        self.system = system
        self.state = _as_batch(system, initial_states).copy()
        B = self.state.shape[0]
        self.batch = B
        self.alpha = _per_member(alpha, B, 'alpha')
        self.delay = _per_member(delay, B, 'delay')
        self.step_size = float(step)
        self.d = np.asarray(delay_steps(self.delay, self.step_size), dtype=np.int64)
        self.order = order
        if isinstance(history, History):
            if history.batch != B:
                raise ValueError(f'history has {history.batch} members, states have {B}')
            self.history = history
        else:
            self.history = make_history(system, self.state, history, alpha=self.alpha,
                                        delay=self.delay, order=order)
        self.k = 0
        # Ring buffer of the last max(d)+1 states: state_j lives in slot j mod L.
        self._L = int(self.d.max()) + 1
        self._ring = np.empty((self._L, B, system.dim))
        self._ring[0] = self.state
        self._rows = np.arange(B)
        self._prev_signs = None
        self.last_control = None
        self.last_sample = None
        self.switches = SwitchLog(B)

    @property
    def t(self) -> float:
        """Time of the current state, ``k * step``."""
        return self.k * self.step_size

    @property
    def effective_delay(self) -> np.ndarray:
        return self.d * self.step_size

    @property
    def max_block(self) -> int:
        """
        Most steps :meth:`step_block` can take at once: min(d), at least 1.

        The controls of steps k .. k + d - 1 are the law on samples k - d ..
        k - 1, all known at step k; with d = 0 a control needs the state of
        its own step.
        """
        return max(int(self.d.min()), 1)

    def _history_at(self, s):
        """phi(s) for sample times ``s`` of shape ``(..., batch)``: shape ``(..., batch, dim)``."""
        h = self.history
        if h.slope is not None:
            # Same elementwise arithmetic as History.__call__ at a scalar time.
            return h.initial_states + s[..., None] * h.slope
        out = np.empty(s.shape + (self.system.dim,))
        for value in np.unique(s):
            rows = s == value
            out[rows] = h(value)[np.nonzero(rows)[-1]]
        return out

    def samples(self, b: int = 1):
        """sample_{k+i-d} for i < b and every member: shape ``(b, batch, dim)``."""
        j = self.k + np.arange(b)[:, None] - self.d
        past = j >= 0
        if np.all(past):
            return self._ring[j % self._L, self._rows]
        out = np.empty((b, self.batch, self.system.dim))
        rows = np.broadcast_to(self._rows, j.shape)
        out[past] = self._ring[j[past] % self._L, rows[past]]
        pre = ~past
        # j * step, not (j * step) rounded to the requested delay: the relay
        # hands out the history at the pre-history sampling instants.
        out[pre] = self._history_at(j.astype(float) * self.step_size)[pre]
        return out

    def sample(self):
        """sample_{k-d} for every member (the input of the controller at step k)."""
        return self.samples(1)[0]

    def step_block(self, b: int):
        """
        Advance ``b`` steps at once (at most :attr:`max_block`); returns states k+1 .. k+b.

        Bitwise the same as ``b`` calls of :meth:`step`: the controls are the
        law on each sample and the states the running sums of
        :meth:`CartanSystem.step_held_block`.
        """
        b = int(b)
        if not 1 <= b <= self.max_block:
            raise ValueError(f'a block has 1 to {self.max_block} steps (min delay in steps), '
                             f'got {b}')
        sample = self.samples(b)
        signs = sign_pattern(self.system, sample)
        first = 0 if self._prev_signs is not None else 1
        prev = signs[:-1] if self._prev_signs is None else \
            np.concatenate([self._prev_signs[None], signs[:-1]])
        changed = np.any(signs[first:] != prev, axis=-1)
        self.switches.add_block(changed, (self.k + first + np.arange(b - first)) * self.step_size)
        self._prev_signs = signs[-1]
        u = feedback(self.system, sample, self.alpha, self.order)
        new = self.system.step_held_block(self.state, u, self.step_size)
        self._ring[(self.k + 1 + np.arange(b)) % self._L] = new
        self.k += b
        self.state = new[-1]
        self.last_control = u[-1]
        self.last_sample = sample[-1]
        return new

    def step(self):
        """Advance one sampling step; returns state_{k+1} (and increments k)."""
        return self.step_block(1)[0]


@dataclass
class SampledResult:
    """
    Output of :func:`simulate_sampled` (same layout as the DDE engine's result).

    Attributes
    ----------
    t : ndarray (n_points,)
        Recording times (every ``record_every`` steps, plus the final step).
    y : ndarray (batch, dim, n_points)
    final_state : ndarray (batch, dim)
        state_N at ``t_final_effective``.
    step : float
    delay : ndarray (batch,)
        Requested delays.
    delay_steps : ndarray of int (batch,)
    effective_delay : ndarray (batch,)
        ``delay_steps * step``, the delay the loop actually applies.
    n_steps : int
        N = round(t_final / step).
    t_final_effective : float
        N * step.
    switch_times : list of ndarray
        Per member, the step times t_k (k >= 1) at which the sign of Y in the
        sample used by the control changed against the sample of step k - 1
        (for the planar system: sign(z)).  The first control is not a switch.
    switch_counts : ndarray of int (batch,)

    """

    t: np.ndarray
    y: np.ndarray
    final_state: np.ndarray
    step: float
    delay: np.ndarray
    delay_steps: np.ndarray
    effective_delay: np.ndarray
    alpha: np.ndarray
    n_steps: int
    t_final_effective: float
    switch_times: list = field(default_factory=list)
    switch_counts: np.ndarray | None = None
    history: str = 'iota+'
    order: str = 'consistent'
    status: int = 0
    message: str = 'ok'

    @property
    def success(self) -> bool:
        return self.status == 0


def simulate_sampled(system: CartanSystem, alpha, delay, initial_states, t_final, step, *,
                     history='iota+', order='consistent', record_every=1) -> SampledResult:
    """
    Run the sampled-data twin for a batch of members.

    Parameters
    ----------
    system : CartanSystem
        The system of the loop.
    alpha : float or array_like (batch,)
        Gain of the switching term, per member allowed.
    delay : float or array_like (batch,)
        Requested delays; each is rounded to ``delay_steps(delay, step)`` steps.
    initial_states : array_like (batch, dim) or (dim,)
        phi(0) for every member.
    t_final : float
        The run has N = round(t_final / step) steps (ties up).
    step : float
        Sampling step h.
    history, order
        As in :class:`SampledTwin`.
    record_every : int
        Record state_k when k is a multiple of this (and always state_N);
        memory is O(batch * (max(d) + 1 + N / record_every)).

    Returns
    -------
    SampledResult

    """
    record_every = int(record_every)
    if record_every < 1:
        raise ValueError(f'record_every must be >= 1, got {record_every}')
    if not float(t_final) >= 0:
        raise ValueError(f't_final must be >= 0, got {t_final!r}')
    twin = SampledTwin(system, alpha, delay, initial_states, step, history=history, order=order)
    N = int(round_half_up(float(t_final) / twin.step_size))
    rec_k = list(range(0, N + 1, record_every))
    if rec_k[-1] != N:
        rec_k.append(N)
    y = np.empty((twin.batch, system.dim, len(rec_k)))
    y[:, :, 0] = twin.state
    rec = np.asarray(rec_k)
    # A block's states take O(b batch dim) memory: blocks stop at a few MB.
    most = max(1, min(twin.max_block, _BLOCK_BYTES // (8 * twin.batch * system.dim)))
    while twin.k < N:
        k0 = twin.k
        new = twin.step_block(min(most, N - k0))
        lo, hi = np.searchsorted(rec, [k0 + 1, twin.k + 1])
        if hi > lo:
            y[:, :, lo:hi] = np.moveaxis(new[rec[lo:hi] - k0 - 1], 0, -1)
    status, message = 0, 'ok'
    bad = ~np.all(np.isfinite(twin.state), axis=-1)
    if np.any(bad):
        status, message = -1, f'{int(bad.sum())} members became non-finite'
    return SampledResult(
        t=np.array(rec_k, dtype=float) * twin.step_size, y=y, final_state=twin.state.copy(),
        step=twin.step_size, delay=twin.delay, delay_steps=twin.d,
        effective_delay=twin.effective_delay, alpha=twin.alpha, n_steps=N,
        t_final_effective=N * twin.step_size, switch_times=twin.switches.per_member(),
        switch_counts=twin.switches.counts.copy(),
        history=history if isinstance(history, str) else getattr(history, 'kind', 'callable'),
        order=order, status=status, message=message)
