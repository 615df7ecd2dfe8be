"""
The sim-mode plant's driver: a lockstep handshake on the data path.

The plant publishes state k and waits for the control to apply over
[t_k, t_k+1]; its answer advances the run.  Sim time is k h, so the run is
deterministic and as fast as the machine allows.

The delay's slack makes it a block handshake: the controls of steps k ..
k + d - 1 are the law on samples of steps before k, so the relay answers
state k with up to d of them at once (``topics.release_count``, the plant's
``block`` and ``block_bytes``).  The plant applies them all, or fewer where it
must stop (the run's end, the runner's ``hold_at``), and publishes the states
it computed as one message (ros.conversions, "block"): the next request.
Which controls went out together changes no number: the states are the
running sums of ``CartanSystem.step_held_block``, bitwise the same at every
block size.  The driver also
keeps the loop from running away from the observers (monitor, bag_recorder):
a reliable writer keeps only ``DATA_QOS.depth`` states for a reader that does
not take them, so the loop pauses rather than lose states while the record
still looks whole.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import topics
from .common import node_name, steady_ns
from .conversions import NS
from .events import MAX_TEXT
from .plant_run import PlantRun

OBSERVERS_EVERY_NS = 250_000_000  # who the observers are, re-read this often
FLOW_ANNOUNCE_S = 0.25  # a wait for an observer this long is said on run_event
AUTOSTART_SETTLE_NS = 300_000_000
RETRY_S = 0.25  # re-offer a state whose answer has not come back after this long


@dataclass(eq=False)
class LockstepRun:
    """
    What the handshake and the flow control keep for one run.

    Attributes
    ----------
    waiting : bool
        A state is out, its control not yet back.
    observed : dict
        Observer node -> the last step it has said it has taken.
    flow_since : int or None
        Steady time the loop began waiting for an observer (None: not waiting).
    flow_reported, flow_announced : bool or None
        The stall has been said as a WARN / on run_event.
    flow_behind : list of str
        The observers the loop waits for.
    unsent : tuple or None
        ``(first step, states (b, batch, dim))`` computed and not yet published.
    offered : tuple or None
        The block published last, offered again if its answer does not come.
    sent_last : deque of int
        The last step of each of the last FLOW_WINDOW messages published: what
        an observer's word is measured against.
    messages : int
        State messages published (not counting offers again): the end event's
        ``state_messages``.

    """

    waiting: bool = False
    observed: dict = field(default_factory=dict)
    flow_since: Optional[int] = None
    flow_reported: Optional[bool] = None
    flow_announced: Optional[bool] = None
    flow_behind: list = field(default_factory=list)
    unsent: Optional[tuple] = None
    offered: Optional[tuple] = None
    sent_last: deque = field(default_factory=lambda: deque(maxlen=topics.FLOW_WINDOW))
    messages: int = 0


class LockstepDriver:
    """
    Steps the plant's run one control at a time (``mode: sim``).

    Parameters
    ----------
    plant : Plant
        The node (nodes.plant) whose runs this drives: its topics, its
        parameters and the things both modes share (publishing a state,
        ending a run, reporting a missing peer).

    Notes
    -----
    ``holding`` and ``offered_ns`` are the driver's, not a run's: the hold is
    the runner's (``plant.hold_at``, set before a run begins) and lasts until
    the next state goes out, across a reset too.

    """

    settle_ns = AUTOSTART_SETTLE_NS  # autostart: the run-event history of the peers arrives

    def __init__(self, plant):
        """Drive ``plant``'s runs; no run yet."""
        self.plant = plant
        self.observers = []       # observers subscribed to the state topic
        self.observers_read_ns = 0
        self.holding = False
        self.offered_ns = 0
        self.current = LockstepRun()
        self.most_controls = 1

    # -- the plant's calls ----------------------------------------------------
    def prepare(self, run: PlantRun):
        """Start the handshake afresh at t = 0 for ``run``, about to be announced."""
        plant = self.plant
        self.current = LockstepRun(unsent=(0, run.state[None]))
        # The relay answers with at most this many controls (any delay).
        self.most_controls = topics.release_count(
            int(plant.params['block']), int(plant.params['block_bytes']), topics.BLOCK_MAX,
            run.state.shape[0], plant.system.dim)

    def start(self):
        """Offer state 0 of the run just announced."""
        self.advance()

    def release(self):
        """Go on after the runner's hold (``plant.hold_at`` has already moved)."""
        self.advance()

    def t_now(self) -> float:
        """Run time of the current state [s]: k h."""
        return self.plant.run.k * self.plant.h

    def end(self, run: PlantRun):
        """Let ``run`` end; its closing state's answer is still to come."""

    def end_counts(self) -> dict:
        """Return the counts of this mode for the end event: the state messages (blocks)."""
        return {'state_messages': self.current.messages}

    def refresh_graph(self):
        """Re-read who the observers are, at their own rate (every watchdog tick, run or not)."""
        if steady_ns() - self.observers_read_ns > OBSERVERS_EVERY_NS:
            self.refresh_observers()

    # -- the handshake --------------------------------------------------------
    def advance(self):
        """Publish state k (and /clock) unless the run is over, held, or peers are missing."""
        plant, run = self.plant, self.plant.run
        if run is None or not run.running or self.current.waiting:
            return
        if run.k >= run.n_steps:
            self.publish_state()
            plant.end_run()
            return
        if plant.hold_at is not None and run.k >= plant.hold_at:
            plant.flush_applied()
            self.holding = True
            if plant.on_hold is not None:
                plant.on_hold(run.k)
            return
        if plant.peers_missing(by_name=run.k == 0):
            return  # the watchdog retries and reports
        if not self.observers_keep_up():
            return  # the observers' progress (or the watchdog) starts it again
        self.holding = False
        self.publish_state()
        self.current.waiting = True
        run.sent_ns = self.offered_ns = steady_ns()

    def publish_state(self):
        """Publish the states computed since the last message (up to state k), or offer again."""
        plant, flow = self.plant, self.current
        if flow.unsent is not None:
            flow.offered, flow.unsent = flow.unsent, None
            first, states = flow.offered
            flow.sent_last.append(first + len(states) - 1)
            flow.messages += 1
        first, states = flow.offered
        plant.publish_state(first * plant.h_ns, states, first)

    def on_control(self, u, source_ns: int, step):
        """
        Take a block of controls ``(b, batch, n)`` of this run, from the loop's one publisher.

        They are applied, and the run steps, if they answer the state that is out:
        all of them, or as many as the run's end and the runner's hold allow.
        """
        plant, run = self.plant, self.plant.run
        if not self.current.waiting or step != run.k:
            if run.finished and step == run.n_steps:
                run.closing_answered = True  # the loop has answered the closing state
            else:
                run.late_controls += 1  # an answer to an old step, or a repeat
            return
        t_ns = run.k * plant.h_ns
        if source_ns > t_ns:
            plant.reject('control', f'source stamp {source_ns / NS:.9f} s is after the '
                                    f'application time {t_ns / NS:.9f} s')
            return
        take = min(len(u), run.n_steps - run.k)
        if plant.hold_at is not None and plant.hold_at > run.k:
            take = min(take, plant.hold_at - run.k)
        if take > 1 and source_ns + (take - 1) * plant.h_ns > t_ns:
            # Sample i was computed from the state of source + i h: all must be out already.
            plant.reject('control', f'a block of {take} controls from source stamp '
                                    f'{source_ns / NS:.9f} s reaches states after the last one '
                                    f'published ({t_ns / NS:.9f} s)')
            return
        if take == 1:   # one sample a message: the same numbers without the block's arrays
            run.hold_applied((t_ns / NS, source_ns / NS, t_ns / NS), u[0])
            if len(run.applied_times) >= plant.params['applied_every']:
                plant.flush_applied()
            run.state = plant.system.step_held(run.state, u[0], plant.h)
            self.current.unsent = (run.k + 1, run.state[None])
            run.k += 1
        elif take > 1:
            u = u[:take]
            steps = np.arange(take)
            applied = (run.k + steps) * plant.h_ns / NS
            # In sim mode a control arrives at the time it is applied.
            run.hold_applied_block(np.stack([applied, (source_ns + steps * plant.h_ns) / NS,
                                             applied], axis=-1), u)
            if len(run.applied_times) >= plant.params['applied_every']:
                plant.flush_applied()
            states = plant.system.step_held_block(run.state, u, plant.h)
            self.current.unsent = (run.k + 1, states)
            run.state = states[-1]
            run.k += take
        self.current.waiting = False
        plant.peer_answered()
        self.advance()

    def watch(self):
        """
        Look after the run, at every watchdog tick of a run.

        Say a stall, step on if nothing is out, re-offer a block whose answer
        is overdue, report a silent peer.
        """
        plant, run = self.plant, self.plant.run
        self.report_flow()
        if not self.current.waiting:
            if not self.holding:
                self.advance()
            if plant.running and not self.current.waiting and not self.holding and \
                    self.current.flow_since is None:
                plant.report_missing(steady_ns() - run.sent_ns)
            return
        silent = steady_ns() - run.sent_ns
        if silent / NS > min(RETRY_S, plant.params['peer_timeout']) and \
                not plant.peers_missing() and (steady_ns() - self.offered_ns) / NS > RETRY_S:
            # The state went out and nothing came back (across processes the
            # first answers can be lost while the relay->controller link is still
            # matching): offer the same state again. Answers carry their step, so
            # a repeat is never applied twice.
            self.publish_state()
            self.offered_ns = steady_ns()
            run.reoffers += 1
        plant.report_missing(silent)

    # -- flow control with the observers -----------------------------------------
    def on_progress(self, node: str, step: int):
        """Note that observer ``node`` has taken the states up to ``step``."""
        flow = self.current
        if step > flow.observed.get(node, -1):
            flow.observed[node] = step
        if flow.flow_since is not None and self.plant.running and not flow.waiting and \
                not self.holding:
            self.advance()

    def observers_keep_up(self) -> bool:
        """
        Tell whether every observer has taken the states up to FLOW_WINDOW messages back.

        A reliable writer keeps only DATA_QOS.depth messages for a reader that
        does not take them (a monitor stopped by SIGSTOP, a disk that is full):
        past that, states would be lost while the record still looked whole.
        """
        plant, flow = self.plant, self.current
        sent = flow.sent_last
        behind = [o for o in self.observers if flow.observed.get(o, -1) < sent[0]] \
            if len(sent) == sent.maxlen else []
        if not behind:
            if flow.flow_since is not None:
                if flow.flow_reported:
                    plant.diagnose('OK', f'observers caught up; run {plant.run_id} continues')
                if flow.flow_announced:
                    plant.publish_event(event='flow', run=plant.run_key, paused=False,
                                        waiting_for='')
                flow.flow_since = flow.flow_reported = flow.flow_announced = None
            return True
        if flow.flow_since is None:
            flow.flow_since = steady_ns()
            self.refresh_observers()   # one that has left is not waited for
            return self.observers_keep_up()
        flow.flow_behind = behind
        return False

    def refresh_observers(self):
        """
        Re-read the observers: who takes every state and says so on /delaystab/progress.

        They are the monitor and the bag_recorder; read at the watchdog's rate,
        not per step: graph queries cost.
        """
        plant = self.plant
        self.observers_read_ns = steady_ns()
        readers = {node_name(i) for i in plant.get_subscriptions_info_by_topic(topics.STATE)}
        self.observers = sorted(readers & {
            node_name(i) for i in plant.get_publishers_info_by_topic(topics.PROGRESS)})

    def report_flow(self):
        """
        Say once per stall which observer the loop is waiting for.

        At once on run_event (the other observers then do not take the silence
        for a lost plant), after peer_timeout as a WARN.
        """
        plant, flow = self.plant, self.current
        if flow.flow_since is None:
            return
        waited = (steady_ns() - flow.flow_since) / NS
        if not flow.flow_announced and waited > FLOW_ANNOUNCE_S:
            flow.flow_announced = True
            plant.publish_event(event='flow', run=plant.run_key, paused=True,
                                waiting_for=', '.join(flow.flow_behind)[:MAX_TEXT])
        if flow.flow_reported or waited <= plant.params['peer_timeout']:
            return
        flow.flow_reported = True
        text = ', '.join(f'{o} (has taken up to step {flow.observed.get(o, -1)})'
                         for o in flow.flow_behind)
        message = (f'sim loop paused at step {plant.k}: waiting for {text}; it goes on when '
                   'they catch up, so the record loses nothing')
        plant.get_logger().warning(message)
        plant.diagnose('WARN', message, t=plant.t_now(), run=plant.run_id)
