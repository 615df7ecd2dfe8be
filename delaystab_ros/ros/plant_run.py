"""
One run of the plant: what a reset starts afresh and the run's end event reports.

The plant node keeps what lives as long as the node (its parameters, topics,
the graph's run ids, the peer it last reported missing); everything that
belongs to one run is here, in one object that the next run replaces, so no
count of an earlier run can leak into a later one's end event.  The driver of
the plant's mode (ros.lockstep, ros.wallclock) keeps its own per-run state
beside it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .conversions import RunKey


@dataclass(eq=False)
class PlantRun:
    """
    The state and the counts of one plant run.

    Attributes
    ----------
    key : RunKey
        The run's id and its 64-bit key, in every tag and event of the run.
    earlier_keys : frozenset of str
        Keys of this plant's earlier runs: a message tagged with one is a
        straggler of a run that has ended (late), not a made-up tag.
    initial : ndarray, shape (batch, dim)
        The state the run started from (the start event carries it).
    state : ndarray, shape (batch, dim)
        The state at step ``k``.
    n_steps : int
        Steps of the run; a live change of ``duration`` moves it.
    applied_members : int
        Members whose controls the applied records repeat.
    sent_ns : int
        Steady time the last state went out (the run start until then): how
        long the loop has been silent.

    """

    key: RunKey
    earlier_keys: frozenset
    initial: np.ndarray
    state: np.ndarray
    n_steps: int
    applied_members: int
    sent_ns: int
    k: int = 0
    t0_ns: int = 0             # ROS time of t = 0 (0 in sim mode)
    running: bool = True
    finished: bool = False
    # False until the loop's answer to the closing state is back (the runner
    # waits for it before changing parameters for the next run).
    closing_answered: bool = False
    late_controls: int = 0
    reoffers: int = 0
    applied_sent: int = 0
    # The node's reject counts (GraphMember.rejected) point here while the run
    # is the newest, so the end event reports this run's alone.
    rejected: dict = field(default_factory=dict)
    # Applied-control records not sent yet: a message per step would be a fifth
    # message per step for bookkeeping only, so they go out together.
    applied_times: list = field(default_factory=list)
    applied_controls: list = field(default_factory=list)
    applied_step: Optional[int] = None
    applied_since_ns: int = 0  # steady time the oldest of them was held (wall mode)

    @classmethod
    def after(cls, previous: Optional['PlantRun'], key: RunKey, initial: np.ndarray,
              **values) -> 'PlantRun':
        """
        Make the run that follows ``previous`` (None for the node's first).

        Parameters
        ----------
        previous : PlantRun or None
            The run this one replaces; its key joins ``earlier_keys``.
        key : RunKey
            The new run's id and key.
        initial : ndarray, shape (batch, dim)
            The initial state (copied into ``state``).
        **values
            The other fields (``n_steps``, ``applied_members``, ``sent_ns``).

        """
        earlier = frozenset() if previous is None else \
            previous.earlier_keys | {previous.key.key}
        return cls(key=key, earlier_keys=earlier, initial=initial, state=initial.copy(),
                   **values)

    @property
    def run_id(self) -> int:
        """Return the run's id (``key.run``)."""
        return self.key.run

    def hold_applied(self, record, control: np.ndarray, now_ns: Optional[int] = None):
        """
        Keep the applied record ``(t_applied, t_source, t_arrival)`` [s] of step ``k``.

        Only the first ``applied_members`` members of ``control`` are repeated:
        the whole batch again would double the control traffic of a large
        ensemble.  ``now_ns`` (steady) dates the oldest record held, for a
        caller that flushes by age.
        """
        if now_ns is not None and not self.applied_times:
            self.applied_since_ns = now_ns
        self.applied_times.append(record)
        self.applied_controls.append(control[None, :self.applied_members].copy())
        self.applied_step = self.k

    def hold_applied_block(self, records: np.ndarray, controls: np.ndarray):
        """
        Keep the applied records ``(b, 3)`` of steps ``k .. k + b - 1`` (sim mode's blocks).

        As :meth:`hold_applied`, one record a step; ``controls`` is (b, batch, n).
        """
        self.applied_times.extend(map(tuple, records.tolist()))
        # One chunk for the block (records by the chunk, (count, members, n)): a
        # hundred single-record arrays cost more to stack than their values.
        self.applied_controls.append(controls[:, :self.applied_members].copy())
        self.applied_step = self.k + len(records) - 1

    def flush_applied(self, send):
        """
        Give the records held to ``send(times, controls, step)``, then let them go.

        ``controls`` is stacked, (records, members, n); ``step`` is that of the
        newest record.  Once ``send`` has returned they count as sent (the end
        event's ``applied``); if it raises they are still held.
        """
        if not self.applied_times:
            return
        send(self.applied_times, np.concatenate(self.applied_controls), self.applied_step)
        self.applied_sent += len(self.applied_times)
        self.applied_times, self.applied_controls = [], []
