"""monitor: records every run and says on /diagnostics how it is going.

Per run it writes, under ``out_dir/run<id>/``: ``run.json`` (the run's start
event: system, step, initial states), ``trajectory.csv`` (every
``record_every``-th state of the first ``record_members`` members),
``controls.csv`` (the applied controls with the delay each carried, of as
many of those members as the plant's ``applied_members`` lets it see),
``switches.csv`` (every sign change of z, or of each Y_ij, of every member),
``events.jsonl`` (parameter changes with the sim time they took effect, peer
losses) and, when the run ends, ``summary.json``.  Rows are flushed as they
are written, so a monitor killed mid-run leaves everything up to the kill on
disk (``delaystab replay`` recomputes the summary from it).
"""
from __future__ import annotations

import json
import os
from collections import deque

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from .. import jsonfile
from ..core.record import ConvergenceTracker, DelayStats
from ..core.systems import LieSystem
from ..ros import topics
from ..ros.common import GraphMember, run_node, steady_ns
from ..ros.conversions import NS, PRIME, MessageError, msg_to_applied, msg_to_vectors, parse_tag
from ..ros.parameters import ParameterSet, Spec

MAX_EARLY = 10_000
# Diagnostics during a run, 4 Hz: the plant takes their silence for a lost monitor.
HEARTBEAT_S = 0.25


def take_effect(pending, t_source_abs, t_applied, h, record):
    """Write the controller's parameter changes first used by the control computed from
    the sample stamped ``t_source_abs`` (their ``source_t``), at its application time;
    return the changes still waiting."""
    keep = []
    for ev in pending:
        if abs(ev['source_t'] - t_source_abs) < 0.5 * h:
            record.event(dict(ev, t=t_applied, step=int(round(t_applied / h))))
        else:
            keep.append(ev)
    return keep


class RunRecord:
    """The files of one run; every row is flushed when written."""

    def __init__(self, directory, cfg, record_members):
        os.makedirs(directory, exist_ok=True)
        self.dir = directory
        self.system = LieSystem(int(cfg['n']))
        self.members = min(int(record_members), int(cfg['batch']))
        with open(os.path.join(directory, 'run.json'), 'w') as f:
            jsonfile.dump(cfg, f)
        comps = self.system.component_names
        self.traj = self._open('trajectory.csv', 't,member,' + ','.join(comps))
        self.ctrl = self._open('controls.csv', 't_applied,t_source,carried_delay,t_arrival,member,'
                               + ','.join(self.system.control_names))
        self.sw = self._open('switches.csv', 't,member,entry,sign')
        self.events = open(os.path.join(directory, 'events.jsonl'), 'w', buffering=1)

    def _open(self, name, header):
        f = open(os.path.join(self.dir, name), 'w', buffering=1)
        f.write(header + '\n')
        return f

    @staticmethod
    def _rows(f, t_cols, values):
        lines = []
        for m, row in enumerate(values):
            lines.append(','.join([*t_cols, str(m), *map(repr, row.tolist())]))
        f.write('\n'.join(lines) + '\n')
        f.flush()

    def state(self, t, states):
        self._rows(self.traj, [repr(t)], states[:self.members])

    def control(self, t_applied, t_source, t_arrival, u):
        # u holds the plant's applied_members, which may be fewer than self.members.
        self._rows(self.ctrl, [repr(t_applied), repr(t_source), repr(t_applied - t_source),
                               repr(t_arrival)], u[:self.members])

    def switches(self, t, m, e, s):
        # Plain ints, not numpy scalars: an ensemble switching together writes
        # thousands of rows at once, and formatting numpy scalars is ~4x slower.
        prefix = f'{t!r},'
        self.sw.write(''.join([f'{prefix}{mi},{ei},{si}\n' for mi, ei, si in
                               zip(np.asarray(m).tolist(), np.asarray(e).tolist(),
                                   np.asarray(s).astype(np.int64).tolist())]))
        self.sw.flush()

    def event(self, event):
        self.events.write(json.dumps(event, sort_keys=True) + '\n')
        self.events.flush()

    def close(self, summary=None):
        if summary is not None:
            tmp = os.path.join(self.dir, 'summary.json.tmp')
            with open(tmp, 'w') as f:
                jsonfile.dump(summary, f)
            os.replace(tmp, os.path.join(self.dir, 'summary.json'))  # never a half-written file
        for f in (self.traj, self.ctrl, self.sw, self.events):
            f.close()


class Monitor(GraphMember, Node):
    """The monitor node; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('monitor', **kwargs)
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
                 check=_check_window),
            Spec('peer_timeout', 'double', 2.0,
                 'wall seconds without a state during a run before the plant is reported lost',
                 range=(0.05, 3600.0)),
            Spec('diverge_factor', 'double', 10.0,
                 '||state|| above this times its initial value is reported as diverging',
                 range=(1.0, 1e12)),
        ])
        self.create_subscription(JointState, topics.STATE, self._on_state, topics.DATA_QOS)
        self.create_subscription(JointState, topics.APPLIED, self._on_applied, topics.DATA_QOS)
        self.create_subscription(String, topics.RUN_EVENT, self._on_event, topics.EVENT_QOS)
        self.run = None
        self.record = None
        self.summaries = {}      # run id -> summary, for the in-process runner
        self.ended = {}          # run id -> end event waiting for its last state
        self.pending_changes = []
        self.early = deque()     # messages that arrived before their run's start event
        self.finished_runs = set()
        self.last_seen_ns = steady_ns()
        self.lost = False
        self.on_finish = None  # in-process runner hook
        self.wall_timer(HEARTBEAT_S, self._watch)
        self.watch_types()

    # -- run lifecycle ----------------------------------------------------------
    def _on_event(self, msg):
        event = self.read_event(msg)
        if event is None:
            return
        kind, run = event['event'], event['run']
        if kind == 'start':
            if self.run is not None and self.run['run'] != run:
                self._finish('superseded by run %d' % run)
            if self.run is None or self.run['run'] != run:
                self._begin(event)
            return
        if self.run is None or run != self.run['run']:
            return
        if kind in ('relay', 'parameter') and event.get('name', 'delay') == 'delay' and \
                ('delay' in event or 'value' in event) and 'node' in event and \
                event['node'] != 'controller':
            value = event.get('effective_delay', event.get('value', event.get('delay')))
            # From the step it took effect on (sim mode says which); the applied
            # records that come 50 to a message may predate the event.
            since = float(event['t']) if 't' in event else -np.inf
            self.relay_delays.setdefault(event['node'], []).append((since, float(value)))
        if kind == 'relay_stats':
            self.relay_stats[event.get('node', 'delay_relay')] = event
        if kind == 'wall_start' and self.t0_ns is None:
            self.t0_ns = int(event['t0_ns'])
        if kind == 'end':
            self.ended[run] = event
            self.end_seen_ns = steady_ns()
            self._finish_if_complete()
        elif kind == 'parameter' and 'source_t' in event:
            self.pending_changes.append(event)   # resolved at application, see _on_applied
        else:
            self.record.event(event)

    def _begin(self, cfg):
        self.run = cfg
        self.h = cfg['step']
        system = LieSystem(int(cfg['n']))
        window = self.params['fit_window']
        if len(window) == 0:
            window = [0.5 * cfg['duration'], cfg['duration']]
        self.tracker = ConvergenceTracker(system, np.reshape(cfg['initial_state'],
                                                             (-1, system.dim)), window)
        self.delays = DelayStats()
        self.transport = DelayStats()
        self.count_states = 0
        self.count_applied = 0
        self.repeats = 0
        self.end_seen_ns = None
        self.relay_delays = {}    # relay node -> [(since t, delay it holds)] (transport = rest)
        self.relay_stats = {}     # relay node -> its latest counts (drops, releases)
        self.wall = cfg.get('mode') == 'wall'
        self.t0_ns = None if self.wall else 0
        self.rejected = {}
        # Records from before applied_members existed carry the whole batch.
        self.applied_members = int(cfg.get('applied_members', cfg['batch']))
        self.last_seen_ns = steady_ns()
        self.lost = False
        directory = os.path.join(self.params['out_dir'], f"run{cfg['run']}")
        part = 1
        while os.path.exists(directory):
            # A monitor restarted mid-run keeps what its predecessor wrote.
            part += 1
            directory = os.path.join(self.params['out_dir'], f"run{cfg['run']}_part{part}")
        self.record = RunRecord(directory, dict(cfg, fit_window=list(window)),
                                self.params['record_members'])
        self.get_logger().info(f"recording run {cfg['run']} to {directory}")
        if self.record.members > self.applied_members:
            self.get_logger().warning(
                f'controls.csv holds the controls of {self.applied_members} member(s): the '
                f"plant's applied_members = {self.applied_members} is below record_members = "
                f'{self.record.members} (trajectory.csv has all {self.record.members})')
        early, self.early = self.early, deque()
        for run, handler, msg in early:
            if run == cfg['run']:
                handler(msg)
            elif run > cfg['run']:
                self.early.append((run, handler, msg))

    def _finish(self, how):
        if self.run is None:
            return
        summary = self.summary(how)
        level, message = self._verdict(summary)
        summary['verdict'] = {'level': level, 'message': message}
        record, run = self.record, self.run['run']
        self.run, self.record = None, None  # closed once, whatever happens below
        record.close(summary)
        self.finished_runs.add(run)
        self.summaries[run] = summary
        if self.on_finish is not None:
            self.on_finish(summary)
        if self.context.ok():
            self.diagnose(level, message, run=run, t=summary['t_end'])

    def summary(self, how='running'):
        s = {'run': self.run['run'], 'status': how, 'system': self.run['system'],
             'step': self.h, 'mode': self.run.get('mode', 'sim'), 'record': self.record.dir}
        s.update(self.tracker.summary())
        s['carried_delay'] = self.delays.summary()
        s['relay_delay'] = sum(v[-1][1] for v in self.relay_delays.values())
        s['fresh_control_fraction'] = self.count_applied / max(self.count_states, 1)
        if self.relay_stats:
            s['dropped'] = sum(int(e.get('dropped', 0)) for e in self.relay_stats.values())
            s['relay_stats'] = {k: {f: e[f] for f in ('released', 'dropped', 'prehistory',
                                                        'queued') if f in e}
                                for k, e in self.relay_stats.items()}
        s['transport_latency'] = self.transport.summary()
        s['rejected'] = dict(self.rejected)
        s['states_received'] = self.count_states
        s['controls_applied'] = self.count_applied
        s['repeated_states'] = self.repeats
        end = self.ended.get(self.run['run'], {})
        for key in ('late_controls', 'reoffers', 'missed_ticks', 'late_ticks', 'stale_ticks',
                    'out_of_order_controls', 'error'):
            if key in end:
                s[key] = end[key]
        return s

    def _verdict(self, summary):
        if self.lost:
            return 'ERROR', 'plant lost: no state for peer_timeout'
        norm = np.atleast_1d(summary['final_norm'])
        initial = self.tracker.system.norm(self.tracker.initial)
        if np.any(norm > self.params['diverge_factor'] * initial):
            return 'ERROR', 'diverging: ||state|| grew beyond diverge_factor x initial'
        if self.wall and summary['fresh_control_fraction'] < 0.75:
            return 'WARN', (f"controls missing: only {summary['fresh_control_fraction']:.0%} of "
                            'states had a fresh control (drops or a stalled relay)')
        if summary['converged_count'] == summary['batch']:
            return 'OK', 'converging'
        return 'WARN', f"stalled: {summary['batch'] - summary['converged_count']} of " \
                       f"{summary['batch']} member(s) not converging"

    # -- data -------------------------------------------------------------------
    def _check_run(self, msg, handler):
        try:
            run, step = parse_tag(msg.header.frame_id)
        except MessageError as exc:
            self.reject('message', str(exc))
            return False
        if step == PRIME:
            return False  # wall mode's loop check before t = 0: not part of the run
        if self.run is not None and run == self.run['run']:
            return True
        if run not in self.finished_runs:
            # Topics are not ordered with each other: the first states of a run
            # can overtake its start event. Hold them until it arrives.
            if len(self.early) >= MAX_EARLY:
                self.reject('message', f'no start event for run {run}')
            else:
                self.early.append((run, handler, msg))
        return False

    def _on_state(self, msg):
        if not self._check_run(msg, self._on_state):
            return
        try:
            states, stamp_ns, _ = msg_to_vectors(msg, self.tracker.system.component_names,
                                                 batch=self.tracker.batch)
        except MessageError as exc:
            self.reject('state', str(exc))
            return
        if self.t0_ns is None:
            self.t0_ns = stamp_ns  # wall mode: the run's first state is t = 0
        t = (stamp_ns - self.t0_ns) / NS
        if self.count_states and t == self.tracker.last_t and \
                np.array_equal(states, self.tracker.last_state):
            self.repeats += 1  # the plant offered the same state again after a lost answer
            return
        if self.count_states and t <= self.tracker.last_t:
            self.reject('state', f'stamp {t:.9f} s is not after the last one '
                                 f'{self.tracker.last_t:.9f} s')
            return
        self.last_seen_ns = steady_ns()
        if self.lost:
            self.lost = False
            self.diagnose('OK', 'plant is back')
        switches = self.tracker.update(t, states)
        if len(switches):
            self.record.switches(t, *switches)
        if self.count_states % self.params['record_every'] == 0:
            self.record.state(t, states)
        self.count_states += 1
        self._finish_if_complete()

    def _on_applied(self, msg):
        if not self._check_run(msg, self._on_applied):
            return
        try:
            times, controls, _ = msg_to_applied(msg, self.tracker.system.control_names,
                                                self.applied_members)
        except MessageError as exc:
            self.reject('applied control', str(exc))
            return
        t0 = (self.t0_ns or 0) / NS
        every = self.params['record_every']
        for (t_applied_abs, t_source_abs, t_arrival_abs), u in zip(times.tolist(), controls):
            t_applied = t_applied_abs - t0
            self.delays.add(t_applied_abs - t_source_abs)
            self.transport.add(t_arrival_abs - t_source_abs - self._relay_delay_at(t_applied))
            if self.count_applied % every == 0:
                self.record.control(t_applied, t_source_abs - t0, t_arrival_abs - t0, u)
            self.count_applied += 1
            if self.pending_changes:
                self.pending_changes = take_effect(self.pending_changes, t_source_abs,
                                                   t_applied, self.h, self.record)
        self._finish_if_complete()

    def _relay_delay_at(self, t):
        """The delay the relays held for a control applied at run time ``t``."""
        total = 0.0
        for changes in self.relay_delays.values():
            for since, value in reversed(changes):
                if since <= t + 0.5 * self.h:
                    total += value
                    break
        return total

    def _finish_if_complete(self, grace_over=False):
        """End the record once the last state and (sim mode) every applied control are in.

        The end event, the last state and the last applied control travel on
        three topics, in no guaranteed order across processes.
        """
        end = self.ended.get(self.run['run']) if self.run is not None else None
        if end is None or self.tracker.last_t < end['t'] - 0.5 * self.h:
            if not grace_over:
                return
        if not self.wall and end is not None and self.count_applied < end['steps'] \
                and not grace_over:
            return
        missing = '' if self.wall or end is None or self.count_applied >= end['steps'] else \
            f" (missing {end['steps'] - self.count_applied} applied-control records)"
        self._finish('completed' + missing)

    def _watch(self):
        if self.run is None:
            return
        if self.end_seen_ns is not None and (steady_ns() - self.end_seen_ns) / NS > \
                self.params['peer_timeout']:
            self._finish_if_complete(grace_over=True)
            return
        if (steady_ns() - self.last_seen_ns) / NS > self.params['peer_timeout']:
            if self.lost:
                return  # said once; the state callback says when it is back
            self.lost = True
            self.record.event({'event': 'peer_missing', 'peer': 'plant', 'run': self.run['run'],
                               't': self.tracker.last_t})
            self.diagnose('ERROR', 'missing peer: plant (no state for peer_timeout)',
                          run=self.run['run'], t=self.tracker.last_t)
            return
        s = self.tracker
        if s.samples:
            level, text = ('OK', 'converging')
            norm = s.system.norm(s.last_state)
            initial = s.system.norm(s.initial)
            fresh = self.count_applied / max(self.count_states, 1)
            if np.any(norm > self.params['diverge_factor'] * initial):
                level, text = 'ERROR', 'diverging'
            elif self.wall and self.count_states > 100 and fresh < 0.75:
                level, text = 'WARN', (f'controls missing: only {fresh:.0%} of states had a '
                                       'fresh control')
            self.diagnose(level, text, run=self.run['run'], t=s.last_t,
                          max_norm=float(np.max(norm)))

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
