"""
What a run's record takes from the loop's messages: one ingestion for every reader.

The monitor node (live, from DDS) and the bag replay (``bag``, from a bag's
messages in log order) both drive a :class:`RunIngest` with the same calls,
so what they keep of a run, and the summary they draw from it, follow one set
of rules:

- states are taken by step: a step before the next one expected is a repeat
  (the plant offered the same state again after a lost answer), a conflict
  (a second, different state of the last step: someone else writes on the
  topic with the run's tags) or refused (the steps went backwards); a step
  past it leaves a gap.  In sim mode a stamp must be its step's time; run
  time is the stamp minus the run's ``t0`` (wall mode: the ``wall_start``
  event's, else the first state's).
- taken states feed the :class:`~delaystab_ros.core.convergence.ConvergenceTracker`,
  and every ``record_every``-th of them, with every sign switch, goes to the
  run folder (:class:`~delaystab_ros.record.folder.RunRecord`).
- applied controls (the plant's ``[t_applied, t_source, t_arrival]`` entries,
  many to a message) must come in increasing application time; each adds the
  delay it carried and its transport latency (what it carried beyond the
  relays' hold) to :class:`~delaystab_ros.core.convergence.DelayStats`.
- the controller's parameter changes take effect at the application time of
  the first control computed from the state they name (``source_t``): they
  are written to events.jsonl only then, with that time.
- a run is complete when its end event came, says no error and was not
  superseded, every state up to its last step and every applied control it
  announces are in, and no step came twice with different states.

The drivers keep what is theirs: converting messages, routing them by run
key, logging and diagnosing the reasons returned here, and (the monitor)
liveness and when to close the record.  No node and no executor: it reads
only the run tags of :mod:`delaystab_ros.ros.conversions`.
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import numpy as np

from ..core.convergence import ConvergenceTracker, DelayStats
from ..core.systems import system_from_config
from ..ros.conversions import NS, PRIME, run_tag, RunKey

# What became of a state (:attr:`Intake.verdict`).
TAKEN = 'taken'
REPEAT = 'repeat'      # the last step's state again, unchanged: left out, counted
CONFLICT = 'conflict'  # a second, different state of the last step: the record is suspect
REFUSED = 'refused'    # not the run's (bad stamp, steps backwards, ...): left out

MAX_RUN_S = 1e7          # run time no plant reaches (duration is at most 1e6 s)
FUTURE_SLACK_NS = 1_000_000_000  # wall mode: a stamp this far past our clock is made up


class Intake(NamedTuple):
    """
    What :meth:`RunIngest.state` did with a state.

    Attributes
    ----------
    verdict : str
        :data:`TAKEN`, :data:`REPEAT`, :data:`CONFLICT` or :data:`REFUSED`.
    reason : str or None
        Why it was not taken (REFUSED and CONFLICT), in words for a log.
    t : float or None
        Run time of a taken state.
    gap : dict or None
        The gap a taken state ended: the steps before it that never came
        (an entry of the summary's ``gaps``).

    """

    verdict: str
    reason: Optional[str] = None
    t: Optional[float] = None
    gap: Optional[dict] = None

    @property
    def taken(self) -> bool:
        """Whether the state was taken into the record."""
        return self.verdict == TAKEN


class RunIngest:
    """
    Everything a record keeps of one run, fed message by message.

    Parameters
    ----------
    cfg : dict
        The run's start event (``run``, ``key``, ``n``, ``batch``, ``step``,
        ``step_ns``, ``duration``, ``mode``, ``applied_members``,
        ``initial_state``).
    fit_window : sequence of two floats, optional
        ``[t0, t1]`` of the rate fit; empty or None: the second half of the run.
    record : RunRecord, optional
        The run folder taken states, switches, applied controls and events go
        to; None keeps only the counts, the tracker and the summary.
    record_every : int
        Every k-th taken state and applied control is written (a call may
        give another value: the monitor's parameter can change mid-run).

    """

    def __init__(self, cfg, fit_window=None, record=None, record_every=1):
        self.cfg = cfg
        self.key = RunKey(int(cfg['run']), cfg['key'])
        self.system = system_from_config(cfg)
        self.h = float(cfg['step'])
        self.step_ns = int(cfg['step_ns'])
        self.wall = cfg.get('mode', 'sim') == 'wall'
        duration = float(cfg['duration'])
        if fit_window is None or len(fit_window) == 0:
            fit_window = (0.5 * duration, duration)
        initial = np.reshape(cfg['initial_state'], (-1, self.system.dim))
        self.tracker = ConvergenceTracker(self.system, initial, fit_window)
        self.batch = self.tracker.batch
        self.applied_members = int(cfg.get('applied_members', self.batch))
        self.record = record
        self.record_every = int(record_every)
        # Stamps are t0_ns + run time; sim mode's t0 is 0, wall mode's comes with
        # the wall_start event or, failing it, is the first state's stamp.
        self.t0_ns = None if self.wall else 0
        self.next_step = 0        # the state step expected next
        self.last_block = (0, None)   # (first step, samples) of the block taken last
        self.gaps = []            # steps that never came, between taken states
        self.count_states = 0     # states taken
        self.repeats = 0          # states offered again, unchanged
        self.conflicts = 0        # steps that came twice with different values
        self.count_applied = 0    # applied controls taken
        self.last_applied_t = -np.inf
        self.rows_written = 0     # rows of trajectory.csv given to the record
        self.delays = DelayStats()      # delay each applied control carried
        self.transport = DelayStats()   # what it carried beyond the relays' hold
        self.relay_delays = {}    # relay node -> [(since t, delay it holds)]
        self.relay_stats = {}     # relay node -> its latest counts (drops, releases)
        self.refusals = []        # 'node: reason' of the run's refuse events
        self.pending_changes = []  # parameter events waiting for their first use

    # -- messages ---------------------------------------------------------------------

    def owns(self, tag) -> bool:
        """
        Tell whether the message tagged ``tag`` (a ``ros.conversions.Tag``) is part of this run.

        Wall mode's priming message before t = 0 carries the run's key but is not.
        """
        return tag.run_key == self.key and tag.step != PRIME

    def state(self, tag, states, stamp_ns, clock_ns: Optional[Callable[[], int]] = None,
              record_every=None) -> Intake:
        """Take one sample ``(batch, dim)``: :meth:`states` with a block of one."""
        return self.states(tag, np.asarray(states)[None], stamp_ns, clock_ns, record_every)

    def states(self, tag, states, stamp_ns, clock_ns: Optional[Callable[[], int]] = None,
               record_every=None) -> Intake:
        """
        Take the block of samples ``(b, batch, dim)`` of the run's message ``tag``.

        Sample i is step ``tag.step + i``, stamped ``stamp_ns + i h``
        (ros.conversions, "block").  What is written does not depend on how the
        samples were cut into blocks.

        Parameters
        ----------
        tag : ros.conversions.Tag
            The message's tag (the driver has checked it is the run's: :meth:`owns`).
        states : numpy.ndarray, shape (b, batch, dim)
            The message's samples; in each, one row a member.
        stamp_ns : int
            The message's header stamp (its first sample's).
        clock_ns : callable, optional
            The receiver's clock in ns (wall mode: a stamp more than a second
            past it is made up); None, as for a bag, skips that check.
        record_every : int, optional
            Every k-th taken state is written; None: the constructor's value.

        Returns
        -------
        Intake
            What became of the block (a gap before it, the time of its first sample).

        """
        k, b = tag.step, len(states)
        if k is None:
            return Intake(REFUSED, f'tag {run_tag(tag.run_key)!r} names no step')
        if self.wall and b != 1:
            return Intake(REFUSED, f'a block of {b} samples in wall mode (one a message)')
        if not self.wall and stamp_ns != k * self.step_ns:
            return Intake(REFUSED, f'stamp {stamp_ns / NS:.9f} s is not the time of step {k}')
        tracker = self.tracker
        last = k + b - 1
        if k < self.next_step:
            first_kept, kept = self.last_block
            if last == self.next_step - 1 and k >= first_kept:
                if np.array_equal(states, kept[k - first_kept:]):
                    self.repeats += 1
                    return Intake(REPEAT)
                # The record cannot tell which of the two was the plant's.
                self.conflicts += 1
                steps = f'step {k}' if k == last else f'a step of {k}..{last}'
                return Intake(CONFLICT, f'a second, different state for {steps}: the '
                                        'record is not to be trusted')
            return Intake(REFUSED, f'stamp went backwards: step {k} after step '
                                   f'{self.next_step - 1}')
        if self.t0_ns is None:
            self.t0_ns = stamp_ns
        t = (stamp_ns - self.t0_ns) / NS
        if self.count_states and t <= tracker.last_t:
            return Intake(REFUSED, f'stamp {t:.9f} s is not after the last one '
                                   f'{tracker.last_t:.9f} s')
        if self.wall and (t > MAX_RUN_S or (
                clock_ns is not None and stamp_ns > clock_ns() + FUTURE_SLACK_NS)):
            return Intake(REFUSED, f'stamp {t:.6f} s of run time is in the future')
        gap = None
        if k > self.next_step:
            gap = self._gap_entry(self.next_step, k - 1, t)
            self.gaps.append(gap)
        self.next_step = last + 1
        # What a repeat must equal, whole: a block offered again is the same block.
        self.last_block = (k, states)   # a view of the message's own buffer, kept alive
        # Each sample's time from its own stamp, as if it had come alone.
        ts = np.array([t]) if b == 1 else \
            (stamp_ns + np.arange(b, dtype=np.int64) * self.step_ns - self.t0_ns) / NS
        i, m, e, s = tracker.update_block(ts, states)
        record = self.record
        if record is not None:
            record.switches_block(ts, i, m, e, s)
            every = self.record_every if record_every is None else int(record_every)
            if b == 1:   # the common case of one sample a message, without index arrays
                written = [0] if self.count_states % every == 0 else []
            else:
                written = np.flatnonzero((self.count_states + np.arange(b)) % every == 0)
            if len(written):
                record.states(ts[written], states[written])
            self.rows_written += record.members * len(written)
        self.count_states += b
        return Intake(TAKEN, t=t, gap=gap)

    def applied(self, times, controls, record_every=None) -> Optional[str]:
        """
        Take one message's applied controls.

        Parameters
        ----------
        times : numpy.ndarray, shape (m, 3)
            ``[t_applied, t_source, t_arrival]`` of each, on the stamps' clock.
        controls : numpy.ndarray, shape (m, applied_members, controls)
            The controls applied, of the members the plant reports.
        record_every : int, optional
            Every k-th applied control is written; None: the constructor's value.

        Returns
        -------
        str or None
            Why the message was refused (its controls are not after the last
            ones taken), else None.

        """
        if times[0, 0] <= self.last_applied_t or np.any(np.diff(times[:, 0]) <= 0):
            return (f'controls applied at {times[0, 0]:.9f} s are not after the last one '
                    f'({self.last_applied_t:.9f} s)')
        self.last_applied_t = times[-1, 0]
        t0 = (self.t0_ns or 0) / NS
        every = self.record_every if record_every is None else int(record_every)
        record = self.record
        applied_abs, source_abs, arrival_abs = times.T
        applied = applied_abs - t0
        # The same arithmetic as one control at a time, element by element.
        self.delays.add_many(applied_abs - source_abs)
        self.transport.add_many(arrival_abs - source_abs - self.relay_delays_at(applied))
        if record is not None:
            written = np.flatnonzero((self.count_applied + np.arange(len(times))) % every == 0)
            record.controls(applied[written], source_abs[written] - t0,
                            arrival_abs[written] - t0, controls[written])
        self.count_applied += len(times)
        for i in range(len(times) if self.pending_changes else 0):
            self._take_effect(float(source_abs[i]), float(applied[i]))
        return None

    def event(self, event):
        """
        Take one of the run's events other than its start and end (those are the drivers').

        Relay delays and counts, wall mode's t0 and refusals are kept; a
        controller parameter change waits for its first use, every other event
        is written as it is.
        """
        kind = event['event']
        if kind in ('relay', 'parameter') and event.get('name', 'delay') == 'delay' and \
                ('delay' in event or 'value' in event) and event['node'] != 'controller':
            value = event.get('effective_delay', event.get('value', event.get('delay')))
            # From the step it took effect on (sim mode says which); the applied
            # controls that come 50 to a message may predate the event.
            since = float(event['t']) if 't' in event else -np.inf
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                self.relay_delays.setdefault(event['node'], []).append((since, float(value)))
        if kind == 'relay_stats':
            self.relay_stats[event['node']] = event
        if kind == 'wall_start' and self.t0_ns is None:
            self.t0_ns = int(event['t0_ns'])
        if kind == 'refuse':
            self.refusals.append(f"{event['node']}: {event['reason']}")
        if kind == 'parameter' and 'source_t' in event:
            self.pending_changes.append(event)   # written by _take_effect
        elif self.record is not None:
            self.record.event(event)

    def _take_effect(self, t_source_abs, t_applied):
        """
        Write the parameter changes first used by a control, at its application time.

        That control was computed from the state stamped ``t_source_abs``, the
        changes' ``source_t``.
        """
        keep = []
        for ev in self.pending_changes:
            if abs(ev['source_t'] - t_source_abs) < 0.5 * self.h:
                if self.record is not None:
                    self.record.event(dict(ev, t=t_applied, step=int(round(t_applied / self.h))))
            else:
                keep.append(ev)
        self.pending_changes = keep

    def relay_delay_at(self, t) -> float:
        """Sum the delays the relays held for a control applied at run time ``t``."""
        return float(self.relay_delays_at(np.array([float(t)]))[0])

    def relay_delays_at(self, t):
        """:meth:`relay_delay_at` of each of the times ``t`` (an array)."""
        total = np.zeros(len(t))
        for changes in self.relay_delays.values():
            held = np.zeros(len(t))
            for since, value in changes:   # the newest change in force wins
                held[since <= t + 0.5 * self.h] = value
            total += held
        return total

    # -- the end ----------------------------------------------------------------------

    def _gap_entry(self, first, last, t_next=None):
        """
        Describe the missing steps ``first..last`` as a ``gaps`` entry.

        In wall mode the times are those of the samples on either side (the
        missing ones have no known stamps).
        """
        if self.wall:
            t_from = self.tracker.last_t if self.count_states else None
            return {'from_step': int(first), 'to_step': int(last), 't_from': t_from,
                    't_to': t_next}
        return {'from_step': int(first), 'to_step': int(last), 't_from': first * self.h,
                't_to': last * self.h}

    def missing(self, end=None) -> list:
        """
        List the summary's ``gaps``.

        They are the holes between taken states and, given the run's end
        event, the states after the last one taken that never came.
        """
        gaps = list(self.gaps)
        if end and self.next_step <= end['steps']:
            gaps.append(self._gap_entry(self.next_step, end['steps']))
        return gaps

    def expected_applied(self, end) -> int:
        """Count the applied controls the end event says the plant sent (sim: one a step)."""
        return int(end.get('applied', 0 if self.wall else end['steps']))

    def all_in(self, end) -> bool:
        """
        Tell whether the last state and every applied control the end event announces are in.

        The end event, the last state and the last applied control travel on
        three topics, in no guaranteed order across processes.
        """
        if not end or self.tracker.last_t < end['t'] - 0.5 * self.h:
            return False
        return self.count_applied >= self.expected_applied(end)

    def finished_as_planned(self, end) -> bool:
        """
        Tell whether the run ended as planned: what the monitor closes as 'completed'.

        That is: without an error, not superseded, and all in (:meth:`all_in`).
        """
        return bool(end) and 'error' not in end and 'superseded_by' not in end and \
            self.all_in(end)

    def complete(self, end, finished=None) -> bool:
        """
        Tell whether the record holds the whole run: the ``complete`` rule.

        The run ended (``finished``; None: :meth:`finished_as_planned`), no
        state is missing, no step came twice with different states, and every
        applied control announced is in.
        """
        if finished is None:
            finished = self.finished_as_planned(end)
        return bool(end) and bool(finished) and not self.missing(end) and \
            not self.conflicts and self.count_applied >= self.expected_applied(end)

    def summary(self, end=None) -> dict:
        """
        Return the summary fields drawn from the messages.

        The tracker's, the delays, the counts, ``gaps``, ``conflicts`` and
        (when there were any) ``refused``.
        """
        s = self.tracker.summary()
        s['carried_delay'] = self.delays.summary()
        s['relay_delay'] = sum(v[-1][1] for v in self.relay_delays.values())
        s['fresh_control_fraction'] = self.count_applied / max(self.count_states, 1)
        if self.relay_stats:
            s['dropped'] = sum(int(e.get('dropped', 0)) for e in self.relay_stats.values())
            fields = ('released', 'dropped', 'prehistory', 'queued')
            s['relay_stats'] = {k: {f: e[f] for f in fields if f in e}
                                for k, e in self.relay_stats.items()}
        s['transport_latency'] = self.transport.summary()
        s['states_received'] = self.count_states
        s['controls_applied'] = self.count_applied
        s['repeated_states'] = self.repeats
        s['rows_written'] = self.rows_written
        s['gaps'] = self.missing(end)
        s['conflicts'] = self.conflicts
        if self.refusals:
            s['refused'] = list(self.refusals)
        return s


__all__ = ['RunIngest', 'Intake', 'TAKEN', 'REPEAT', 'CONFLICT', 'REFUSED', 'MAX_RUN_S',
           'FUTURE_SLACK_NS']
