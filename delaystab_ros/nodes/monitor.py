"""
monitor: records every run and says on /diagnostics how it is going.

Per run it writes a run folder, ``out_dir/run<id>/`` (layout in
``record.folder``): ``run.json`` (the run's start event: system, step,
initial states), ``trajectory.csv`` (every ``record_every``-th state of the
first ``record_members`` members), ``controls.csv`` (the applied controls
with the delay each carried, of as many of those members as the plant's
``applied_members`` lets it see), ``switches.csv`` (every sign change of z,
or of each Y_ij, of every member), ``events.jsonl`` (parameter changes with
the sim time they took effect, peer losses) and, when the run ends,
``summary.json``.  Rows are flushed as they are written, so a monitor killed
mid-run leaves on disk everything it had taken (``delaystab replay``
recomputes the summary from it); in sim mode that is all but the last states
it held to take together, at most 200 steps and a quarter second of them.

What is kept of each message, and the summary drawn from it, is
``record.ingest.RunIngest``'s (the bag replay drives the same class); this
node routes messages by run key, logs and diagnoses what the ingestion
refuses, watches the plant's liveness and decides when the record closes.
"""
from __future__ import annotations

import numpy as np
from rclpy.node import Node
from std_msgs.msg import String

from ..record.folder import new_run_dir, RunRecord
from ..record.ingest import CONFLICT, REFUSED, REPEAT, RunIngest
from ..ros import topics
from ..ros.common import (Announcements, destroyed_on_error, EarlyBuffer, GraphMember,
                          publisher_names, run_node, steady_ns)
from ..ros.conversions import (held_bytes, MessageError, msg_to_applied, msg_to_block, NS,
                               parse_tag, PRIME, RunKey)
from ..ros.events import progress_msg
from ..ros.parameters import ParameterSet, Spec

MAX_EARLY = 10_000
MAX_ANNOUNCED = 8        # start events kept until their first state
STARVED_FRACTION = 0.75  # wall mode: fewer fresh controls than this and not converged
# Diagnostics during a run, 4 Hz: the plant takes their silence for a lost monitor.
HEARTBEAT_S = 0.25
# Sim mode: consecutive small state messages are taken as one block (the record does
# not depend on how the samples were cut, RunIngest.states), up to this many samples or
# bytes; a message of more than GATHER_MESSAGE_BYTES of samples is taken on its own.
GATHER_SAMPLES = topics.PROGRESS_EVERY
GATHER_BYTES = 256 << 10
GATHER_MESSAGE_BYTES = 8 << 10
MAX_SUMMARIES = 64   # summaries kept for the in-process runner (a session's runs go on)


class Monitor(GraphMember, Node):
    """The monitor node; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('monitor', **kwargs)
        with destroyed_on_error(self):
            self._init_member()
            self.params = ParameterSet(self, [
                Spec('out_dir', 'string', 'results/monitor', 'folder the run records go to',
                     read_only=True),
                Spec('record_every', 'integer', 1, 'keep every k-th state and control on disk',
                     range=(1, 1_000_000)),
                Spec('record_members', 'integer', 16,
                     'members of an ensemble whose trajectory is written in full',
                     range=(1, 1_000_000)),
                Spec('fit_window', 'double_array', [],
                     '[t0, t1] of the fit of log||state||; empty: the second half of the run',
                     range=(0.0, float('inf')), check=_check_window),
                Spec('peer_timeout', 'double', 2.0,
                     'wall seconds without a state during a run before the plant is reported lost',
                     range=(0.05, 3600.0)),
                Spec('diverge_factor', 'double', 10.0,
                     '||state|| above this times its initial value is reported as diverging',
                     range=(1.0, 1e12)),
                Spec('max_early_bytes', 'integer', 64 << 20,
                     'most bytes of messages held for a run not (yet) started (more are dropped '
                     'with a WARN)', range=(0, 1 << 36), read_only=True),
            ])
            self.state_sub = self.subscribe_joint_states(topics.STATE, self._on_state,
                                                         topics.DATA_QOS, 'state')
            self.applied_sub = self.subscribe_joint_states(topics.APPLIED, self._on_applied,
                                                           topics.DATA_QOS, 'applied')
            self.subscribe(String, topics.RUN_EVENT, self._on_event, topics.EVENT_QOS)
            self.progress_pub = self.create_publisher(String, topics.PROGRESS, topics.PROGRESS_QOS)
            self.run = None          # start event of the run being recorded
            self.key = None          # its RunKey
            self.record = None       # its RunRecord (the run folder)
            self.ingest = None       # its RunIngest
            self.announced = Announcements(MAX_ANNOUNCED)  # starts no state has confirmed yet
            self.summaries = {}      # run id -> summary, for the in-process runner
            self.ended = {}          # RunKey -> end event waiting for its last state
            self.early = EarlyBuffer(MAX_EARLY, self.params['max_early_bytes'])  # (handler, msg)
            self.taken = None        # (RunKey, step) of the latest state taken off the wire
            self.finished = set()    # RunKeys recorded and closed
            self.last_seen_ns = self.last_watch_ns = self.state_seen_ns = steady_ns()
            self.lost = False
            # Sim mode's states in order, not taken yet (_gather): [states], steps, tag,
            # stamp of the first, record_every they came under, bytes.
            self.gathered, self.gathered_steps, self.gathered_bytes = [], 0, 0
            self.gathered_head = self.gathered_every = None
            self.on_finish = None  # in-process runner hook
            self.wall_timer(HEARTBEAT_S, self._watch)
            self.watch_types()

    # -- run lifecycle ----------------------------------------------------------
    def _on_event(self, msg):
        self._take_gathered()
        event = self.read_event(msg)
        if event is None:
            return
        kind, key = event['event'], RunKey(event['run'], event['key'])
        if kind == 'start':
            if key in self.finished or key == self.key:
                return  # transient-local history of a run already recorded, or a repeat
            # Only announced: the record begins with the first state that carries
            # this key (from the one publisher of the state topic), so a start
            # event made up by hand neither opens a record nor cuts the current one.
            self.announced.announce(key, event)
            if self._may_begin() and \
                    self.early.has(key, lambda item: item[0] == self._on_state):
                self._begin(self.announced.pop(key))   # its first state came first
            return
        if key != self.key:
            if key not in self.finished:
                self._hold(key, self._on_event, msg, len(msg.data))
            return
        if kind == 'end':
            early_end = 'error' in event or 'superseded_by' in event
            if not self.ingest.wall and self.planned_steps is not None and (
                    event['steps'] > self.planned_steps if early_end
                    else event['steps'] != self.planned_steps):
                self.reject('run event', f'end at step {event["steps"]} does not fit run '
                                         f'{key.run}, planned for {self.planned_steps} steps')
                return
            self.ended[key] = event
            self.end_seen_ns = steady_ns()
            if 'superseded_by' in event:
                self._finish(f"superseded by run {event['superseded_by']}")
            else:
                self._finish_if_complete()
            return
        self.ingest.event(event)   # written, or (a controller change) held for its first use
        if kind == 'flow':
            # The plant waits for an observer (maybe another one): its silence is no loss.
            self.paused = event['paused']
            self.last_seen_ns = steady_ns()
        if kind == 'parameter' and event['name'] == 'duration':
            self.planned_steps = None   # the plant moved the end: any later step may be it
        self._check_record()

    def _hold(self, key, handler, msg, size):
        refused = self.early.hold(key, (handler, msg), size)
        if refused:
            self.reject('message', refused)

    def _begin(self, cfg):
        if self.run is not None:
            self._finish(f"superseded by run {cfg['run']}", begin_next=False)
        self.run = cfg
        self.key = RunKey(cfg['run'], cfg['key'])
        window = self.params['fit_window']
        if len(window) and not 0 <= window[0] < window[1] <= cfg['duration']:
            reason = (f'parameter fit_window {list(window)} is not inside run {cfg["run"]} '
                      f"[0, {cfg['duration']:g}] s")
            self.get_logger().error(f"run {cfg['run']} refused: {reason}")
            self.diagnose('ERROR', f"run {cfg['run']} refused: {reason}", run=cfg['run'])
            self.publish_event(event='refuse', run=RunKey(cfg['run'], cfg['key']),
                               reason=reason)
        if len(window) == 0:
            window = [0.5 * cfg['duration'], cfg['duration']]
        self.paused = False       # the plant said it waits for an observer
        self.end_seen_ns = None
        self.planned_steps = cfg['steps']   # sim mode; a wall run ends after the ticks it got
        # last_seen_ns: the plant alive (states, and flow events); state_seen_ns: states alone.
        self.last_seen_ns = self.state_seen_ns = steady_ns()
        self.lost = False
        directory = new_run_dir(self.params['out_dir'], cfg['run'])
        self.record = RunRecord(directory, dict(cfg, fit_window=list(window)),
                                self.params['record_members'])
        self.ingest = RunIngest(cfg, window, self.record, self.params['record_every'])
        self.record_failed = None
        self.get_logger().info(f"recording run {cfg['run']} ({cfg['system']}, batch "
                               f"{cfg['batch']}, mode {cfg['mode']}) to {directory}")
        self._check_record()
        applied_members = self.ingest.applied_members
        if self.record.members > applied_members:
            self.get_logger().warning(
                f'controls.csv holds the controls of {applied_members} member(s): the '
                f"plant's applied_members = {applied_members} is below record_members = "
                f'{self.record.members} (trajectory.csv has all {self.record.members})')
        for handler, msg in self.early.take(self.key):
            handler(msg)

    def _check_record(self):
        """Say once when the record cannot be written; the sim loop waits for it."""
        failed = self.record.failed
        if failed and not self.record_failed:
            self.record_failed = failed
            text = (f"cannot write the record of run {self.run['run']}: {failed}; "
                    f'{self.record.pending_bytes} bytes wait in memory'
                    + ('' if self.ingest.wall else ' and the sim loop waits for them'))
            self.get_logger().error(text)
            self.diagnose('ERROR', text, run=self.run['run'], record=self.record.dir)

    def _finish(self, how, begin_next=True):
        if self.run is None:
            return
        summary = self.summary(how)   # takes the held states first
        level, message = self._verdict(summary)
        summary['verdict'] = {'level': level, 'message': message}
        record, run, key = self.record, self.run['run'], self.key
        self.run, self.record, self.key = None, None, None  # closed once, whatever happens
        written = record.close(summary)
        if record.failed:   # close() has marked the summary write_failed, incomplete
            level, message = 'ERROR', f'record incomplete: {record.failed}'
            summary['verdict'] = {'level': level, 'message': message}
        self.finished.add(key)
        self.ended.pop(key, None)
        self.rejected = {}   # what is refused from now on goes with the next record
        self.summaries[run] = summary
        while len(self.summaries) > MAX_SUMMARIES:
            del self.summaries[next(iter(self.summaries))]
        rate = summary.get('rate')
        rate = f'{rate:.4g}' if isinstance(rate, float) else rate
        self.get_logger().info(
            f"run {run} {summary['status']}: {summary['converged_count']} of {summary['batch']} "
            f"converged, rate {rate}, {'complete' if summary['complete'] else 'INCOMPLETE'}"
            f"{'' if written else ' (summary.json not written)'}; {level}: {message}; "
            f'record {record.dir}')
        if self.on_finish is not None:
            self.on_finish(summary)
        if self.context.ok():
            self.diagnose(level, message, run=run, t=summary['t_end'])
        if begin_next:
            self._begin_held()

    def summary(self, how='running'):
        """
        Return the run's summary so far (the states held to take together taken first).

        ``how`` is its status: 'completed' once it ended as planned.
        """
        self._take_gathered()
        end = self.ended.get(self.key, {})
        s = {'run': self.run['run'], 'status': how, 'system': self.run['system'],
             'step': self.ingest.h, 'mode': self.run['mode'], 'record': self.record.dir}
        s.update(self.ingest.summary(end))
        s['rejected'] = dict(self.rejected)
        s['early_dropped'] = self.early.dropped   # held for a run that did not start
        s['record_every'] = int(self.params['record_every'])
        s['complete'] = self.ingest.complete(end, how == 'completed') and \
            not self.record.failed
        for key in ('late_controls', 'reoffers', 'missed_ticks', 'late_ticks', 'stale_ticks',
                    'out_of_order_controls', 'state_messages', 'error'):
            if key in end:
                s[key] = end[key]
        if 'rejected' in end:
            s['rejected_by'] = {end['node']: end['rejected']}
        return s

    def _verdict(self, summary):
        if self.lost:
            return 'ERROR', 'plant lost: no state for peer_timeout'
        if 'error' in summary:
            return 'ERROR', f"run ended with an error: {summary['error']}"
        norm = np.atleast_1d(summary['final_norm'])
        tracker = self.ingest.tracker
        initial = tracker.system.norm(tracker.initial)
        if np.any(norm > self.params['diverge_factor'] * initial):
            return 'ERROR', 'diverging: ||state|| grew beyond diverge_factor x initial'
        if summary['conflicts']:
            return 'ERROR', (f'record not to be trusted: {summary["conflicts"]} step(s) came '
                             "twice with different states under the run's own key")
        if summary['gaps']:
            missing = sum(g['to_step'] - g['from_step'] + 1 for g in summary['gaps'])
            return 'WARN', (f'record incomplete: {missing} state(s) missing in '
                            f'{len(summary["gaps"])} gap(s)')
        not_converged = summary['batch'] - summary['converged_count']
        if not not_converged:
            return 'OK', 'converging'
        fresh = summary['fresh_control_fraction']
        if self.ingest.wall and fresh < STARVED_FRACTION:
            return 'WARN', (f'the loop starved: only {fresh:.0%} of the states had a fresh '
                            f'control (drops, a stalled relay, or a loaded machine) and '
                            f"{not_converged} of {summary['batch']} member(s) did not converge")
        return 'WARN', f"stalled: {not_converged} of {summary['batch']} member(s) not converging"

    # -- data -------------------------------------------------------------------
    def _check_run(self, msg, handler, sub):
        """
        Return the message's Tag if it belongs to the run being recorded, else None.

        A state of an announced run begins its record; None: the message was
        held, late or refused.
        """
        try:
            tag = parse_tag(msg.header.frame_id)
        except MessageError as exc:
            self.reject('message', str(exc))
            return None
        if tag.step == PRIME:
            return None  # wall mode's loop check before t = 0: not part of the run
        key = tag.run_key
        if sub is self.state_sub and tag.step is not None and tag.key is not None:
            self.taken = (key, tag.step)
            # A block's size needs its run's batch; rows (>= samples) only decide whether
            # to speak, and the word says the first step (never more than was taken).
            rows = len(msg.position) // max(len(msg.name), 1)
            if key != self.key and topics.reports_progress(tag.step, max(rows, 1)):
                self._progress()
        # No one-publisher rule here, unlike the loop's nodes: the loop pauses on its
        # own when a topic is crowded, and an observer that refused what the loop
        # took would lose it (each node sees a new publisher at its own moment).
        # The key, the step sequence and the stamp grid sort the messages instead.
        if key == self.key:
            return tag
        if key in self.finished:
            return None  # a straggler of a run already closed
        if tag.key is None:
            self.reject('message', f'tag {msg.header.frame_id!r} carries no run key')
            return None
        if sub is self.state_sub and key in self.announced and self._may_begin():
            self._begin(self.announced.pop(key))
            return tag
        self._hold(key, handler, msg, held_bytes(msg))
        return None

    def _may_begin(self):
        """
        Tell whether a new run's record may begin now.

        Only once the one being recorded has ended (the plant ends a run before
        it starts the next) or its plant is lost: states of another run while
        this one goes on are a second plant's.
        """
        return self.run is None or self.key in self.ended or self.lost

    def _begin_held(self):
        """Begin an announced run whose first states wait in the early buffer."""
        for key in list(self.announced):
            if self.early.has(key, lambda item: item[0] == self._on_state):
                self._begin(self.announced.pop(key))
                return

    def _on_state(self, msg):
        tag = self._check_run(msg, self._on_state, self.state_sub)
        if tag is None:
            return
        ingest = self.ingest
        try:
            states, stamp_ns, _ = msg_to_block(msg, ingest.system.component_names, 'position',
                                               ingest.batch, 1 if ingest.wall else None)
        except MessageError as exc:
            self.reject('state', str(exc))
            return
        if self._gather(tag, states, stamp_ns):
            return
        self._take_gathered()
        intake = ingest.states(tag, states, stamp_ns, self._now_ns if ingest.wall else None,
                               self.params['record_every'])
        if intake.verdict == REPEAT:
            # The plant offering its state again (a loop blocked downstream, e.g. by a
            # second publisher on a topic) is a plant alive, not a lost one.
            self.last_seen_ns = self.state_seen_ns = steady_ns()
        if not intake.taken:
            if intake.verdict in (CONFLICT, REFUSED):
                self.reject('state', intake.reason)
            if intake.verdict == CONFLICT:
                self._conflict(tag.step)
            return
        if intake.gap is not None:
            self.get_logger().warning(
                f"run {self.run['run']}: states {intake.gap['from_step']}.."
                f"{intake.gap['to_step']} never arrived: the record has a gap")
        self._taken(tag, len(states))

    def _taken(self, tag, samples):
        """Follow states taken: the plant is alive, the progress word, the record's end."""
        self.last_seen_ns = self.state_seen_ns = steady_ns()
        if self.lost:
            self.lost = False
            self.diagnose('OK', 'plant is back')
        if self.record.failed:
            self._check_record()
        self.taken = (tag.run_key, tag.step + samples - 1)
        if topics.reports_progress(tag.step, samples):
            self._progress()
        self._finish_if_complete()

    def _gather(self, tag, states, stamp_ns):
        """
        Hold a sim-mode state that is plainly the next one, to be taken with the next ones.

        Taking one sample costs ~30 us of array calls that a block of 200 shares;
        and a state that is the step expected next, stamped with its step's time,
        is one the ingestion takes (RunIngest.states), so holding it changes nothing
        but when.  Anything else (a gap, a repeat, a conflict, wall mode, a large
        message) takes what is held first, then goes the usual way.  Whatever reads
        what states feed (run events, the watch, the end, the summary) takes the
        held states first (:meth:`_take_gathered`); the progress word, which the
        plant's flow control waits for, comes after them.
        """
        ingest = self.ingest
        k, b = tag.step, len(states)
        every = self.params['record_every']
        if ingest.wall or states.nbytes > GATHER_MESSAGE_BYTES or \
                k != ingest.next_step + self.gathered_steps or stamp_ns != k * ingest.step_ns \
                or (self.gathered and every != self.gathered_every) or self.record.failed \
                or self.lost:
            return False
        if not self.gathered:
            self.gathered_head, self.gathered_every = (tag, stamp_ns), every
        self.gathered.append(states)
        self.gathered_steps += b
        self.gathered_bytes += states.nbytes
        last = k + b - 1
        if self.gathered_steps >= GATHER_SAMPLES or self.gathered_bytes >= GATHER_BYTES or \
                topics.reports_progress(k, b) or self.key in self.ended or \
                (self.planned_steps is not None and last >= self.planned_steps):
            self._take_gathered()
            self._taken(tag, b)
        else:
            self.last_seen_ns = self.state_seen_ns = steady_ns()
            self.taken = (tag.run_key, last)
        return True

    def _take_gathered(self):
        """Take the states :meth:`_gather` holds, as one block."""
        if not self.gathered:
            return
        held, (tag, stamp_ns), every = self.gathered, self.gathered_head, self.gathered_every
        self.gathered, self.gathered_steps, self.gathered_bytes = [], 0, 0
        self.gathered_head = self.gathered_every = None
        states = held[0] if len(held) == 1 else np.concatenate(held)
        intake = self.ingest.states(tag, states, stamp_ns, None, every)
        if not intake.taken:   # _gather held only what is taken: a bug, said, not hidden
            self.reject('state', f'held states {tag.step}..{tag.step + len(states) - 1} '
                                 f'were not taken: {intake.reason}')
        elif self.record.failed:
            self._check_record()

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _conflict(self, k):
        if self.ingest.conflicts == 1:
            text = (f"run {self.run['run']}: two different states for step {k} under the "
                    f"run's own key; publishers on {topics.STATE}: "
                    f'{", ".join(publisher_names(self, topics.STATE))}; the record is marked '
                    'incomplete')
            self.get_logger().error(text)
            self.diagnose('ERROR', text, run=self.run['run'])

    def _progress(self):
        """
        Tell the plant which states are off the wire (sim mode: it waits for this).

        Every state taken counts, recorded or not (held for a run not started,
        refused): what matters to the plant is that DDS holds no more of them.
        Only rows waiting for a full disk hold the word back, so the loop waits
        for the disk instead of losing them.
        """
        if self.taken is None:
            return
        key, step = self.taken
        if key == self.key and self.record.pending_bytes:
            return
        self.progress_pub.publish(progress_msg(self.get_fully_qualified_name(), key, step))

    def _on_applied(self, msg):
        # Not a reason to take the held states: applied controls go to their own rows
        # and counts (they come every applied_every steps, which would cut the blocks).
        if self._check_run(msg, self._on_applied, self.applied_sub) is None:
            return
        ingest = self.ingest
        try:
            times, controls, _ = msg_to_applied(msg, ingest.system.control_names,
                                                ingest.applied_members)
        except MessageError as exc:
            self.reject('applied control', str(exc))
            return
        refused = ingest.applied(times, controls, self.params['record_every'])
        if refused is not None:
            self.reject('applied control', refused)
            return
        self._check_record()
        self._finish_if_complete()

    def _finish_if_complete(self, grace_over=False):
        """
        End the record once the last state and (sim mode) every applied control are in.

        That is :meth:`RunIngest.all_in`; or, ``grace_over``, with what came.
        """
        if self.run is None:
            return
        end = self.ended.get(self.key)
        if end is not None:
            self._take_gathered()
        # A full disk: the rows still wait to be written (pending_bytes).
        if not grace_over and (not self.ingest.all_in(end) or self.record.pending_bytes):
            return
        if end is not None and 'error' in end:
            self._finish('ended_with_error')
            return
        short = 0 if end is None else self.ingest.expected_applied(end) - \
            self.ingest.count_applied
        # The status text is part of summary.json: 'records' is kept as it was.
        self._finish('completed' + (f' (missing {short} applied-control records)'
                                    if short > 0 else ''))

    def _watch(self):
        self._take_gathered()
        now = steady_ns()
        stalled = (now - self.last_watch_ns) / NS > 4 * HEARTBEAT_S
        self.last_watch_ns = now
        if self.run is None:
            return
        if stalled:
            # This node was stopped (SIGSTOP, a swapped-out machine): the silence
            # was ours, not the plant's; the states it sent are still queued.
            self.last_seen_ns = self.state_seen_ns = now
        if self.record.failed and self.record.pending_bytes and self.record.retry():
            self.record_failed = None
            self.get_logger().info(f"record of run {self.run['run']} is written again")
            self.diagnose('OK', f"record of run {self.run['run']} is written again")
        self._progress()
        if self.end_seen_ns is not None and self._end_grace_over(now):
            self._finish_if_complete(grace_over=True)
            return
        if self.paused:
            self.last_seen_ns = now
        # After the run's end event the plant's silence is the run's end, not a lost
        # plant: the record waits out its grace above (a wall run with a gap on record,
        # whose last state came a little before the end event, was once called lost).
        if self.end_seen_ns is None and (now - self.last_seen_ns) / NS > \
                self.params['peer_timeout']:
            if self.lost:
                return  # said once; the state callback says when it is back
            self.lost = True
            self.record.event({'event': 'peer_missing', 'peer': 'plant', 'run': self.run['run'],
                               't': self.ingest.tracker.last_t,
                               'silent_for': (now - self.last_seen_ns) / NS})
            self.diagnose('ERROR', 'missing peer: plant (no state for peer_timeout)',
                          run=self.run['run'], t=self.ingest.tracker.last_t)
            self._begin_held()   # a restarted plant's run may be waiting
            return
        s = self.ingest.tracker
        if s.samples:
            level, text = ('OK', 'converging')
            norm = s.system.norm(s.last_state)
            initial = s.system.norm(s.initial)
            if np.any(norm > self.params['diverge_factor'] * initial):
                level, text = 'ERROR', 'diverging'
            elif self.record.failed:
                level, text = 'ERROR', f'record not written: {self.record.failed}'
            self.diagnose(level, text, run=self.run['run'], t=s.last_t,
                          max_norm=float(np.max(norm)))

    def _end_grace_over(self, now):
        """
        Tell whether the states the run's end event announced have stopped coming.

        Wall mode: ``peer_timeout`` after the end event.  Sim mode: that long (at
        least topics.SIM_END_GRACE_S) after the newer of the end event and the last state
        (states alone: a plant paused for an observer when the run ended says
        nothing more): a reliable writer keeps every state of the flow window, but
        one this node missed while stopped comes again only at the writer's next
        heartbeat once the plant sends nothing more (3 s in Fast DDS).
        """
        grace = self.params['peer_timeout']
        if self.ingest.wall:
            return (now - self.end_seen_ns) / NS > grace
        return (now - max(self.end_seen_ns, self.state_seen_ns)) / NS > \
            max(grace, topics.SIM_END_GRACE_S)

    def close(self):
        if self.run is not None:
            self._finish('interrupted')


def _check_window(value):
    if len(value) not in (0, 2) or (len(value) == 2 and not value[0] < value[1]):
        return f'must be empty or [t0, t1] with t0 < t1, got {list(value)!r}'
    return None


def main(args=None):
    return run_node(Monitor, args)


if __name__ == '__main__':
    main()
