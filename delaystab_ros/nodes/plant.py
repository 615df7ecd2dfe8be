"""plant: holds the state of the system (or a batch of members) and integrates it.

Between two samples the plant integrates exactly under the control it applied
last, held (the core's sampled-data twin).  It owns time: in ``sim`` mode it
publishes ``/clock`` and advances one step per control received, a lockstep
handshake on the data path (publish state k, wait for the control to apply
over [t_k, t_k+1]), so the run is deterministic and as fast as the machine
allows.  ``wall`` mode ticks on the steady clock instead (see README).
"""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ..core.systems import SYSTEMS, make_system
from ..record.jsonfile import to_jsonable
from ..ros import topics
from ..ros.common import GraphMember, clock_name, run_node, steady_ns
from ..ros.conversions import (NS, PRIME, RUN_ID_MAX, MessageError, RunKey, applied_to_msg,
                               clock_msg, msg_to_vectors, new_key, outgoing, vectors_to_msg)
from ..ros.events import MAX_TEXT, parse_progress
from ..ros.parameters import ParameterSet, Spec

CLOCK_QOS = 10
CLOCK_MIN_PERIOD_NS = 10_000_000  # /clock at most 100 Hz of wall time
OBSERVERS = ('monitor', 'bag_recorder')  # nodes that watch the loop without closing it
OBSERVERS_EVERY_NS = 250_000_000  # sim mode: who the observers are, re-read this often
FLOW_ANNOUNCE_S = 0.25  # a wait for an observer this long is said on run_event
AUTOSTART_SETTLE_NS = 300_000_000
WALL_SETTLE_NS = 2_000_000_000
PRIME_RETRY_S = 0.05
RETRY_S = 0.25  # re-offer a state whose answer has not come back after this long
WALL_APPLIED_FLUSH_NS = 50_000_000  # wall mode: applied records wait at most this long


class Plant(GraphMember, Node):
    """The plant node; see the module docstring and the README for topics and parameters."""

    def __init__(self, **kwargs):
        super().__init__('plant', **kwargs)
        self._init_member()
        self.params = ParameterSet(self, [
            Spec('system', 'string', 'planar', 'planar (x, y, z), so3, son or sln (with n)',
                 choices=tuple(SYSTEMS), read_only=True),
            Spec('n', 'integer', 2, 'dimension n of x for system son', range=(2, 16),
                 read_only=True),
            Spec('initial_state', 'double_array', [1.0, 0.0, 0.3],
                 'initial state(s), batch x dim row-major; used from the next reset',
                 check=self._check_initial_state),
            Spec('step', 'double', 1e-3, 'sample/integration step h [s]', range=(1e-6, 1.0),
                 read_only=True, check=_whole_nanoseconds),
            Spec('duration', 'double', 20.0, 'length of a run [s]', range=(0.0, 1e6)),
            Spec('mode', 'string', 'sim', 'sim: lockstep on sim time; wall: steady-clock ticks',
                 choices=('sim', 'wall'), read_only=True),
            Spec('peer_timeout', 'double', 2.0,
                 'wall seconds without an answer before a peer is reported missing',
                 range=(0.05, 3600.0)),
            Spec('require_monitor', 'bool', True,
                 'wait for a subscriber on /delaystab/applied (the monitor) before stepping'),
            Spec('autostart', 'bool', True, 'start run 1 as soon as the peers are matched'),
            Spec('peer_wait', 'double', 10.0,
                 'wall mode: wall seconds to wait for the peers at a run start before the run '
                 'is ended with an error', range=(0.0, 3600.0)),
            Spec('stale_control', 'string', 'hold',
                 'wall mode, when no fresh control has arrived: hold the last one, or zero',
                 choices=('hold', 'zero')),
            Spec('applied_members', 'integer', 16,
                 'members whose control /delaystab/applied repeats (the monitor writes at most '
                 'these to controls.csv; /delaystab/control carries all); used from the next run',
                 range=(1, 1_000_000)),
            Spec('applied_every', 'integer', 50,
                 'applied-control records sent together on /delaystab/applied (1: a message '
                 'per step; the rest of a run, a hold or a reset flushes them; wall mode also '
                 'flushes records 50 ms old)', range=(1, 100_000)),
            Spec('stale_after', 'double', 0.01,
                 'wall mode: a control older than this (since its arrival) is stale [s]',
                 range=(0.0, 3600.0)),
        ], on_change=self._on_param)
        self.mode = self.params['mode']
        self.system = make_system(self.params['system'], self.params['n'])
        self.h = float(self.params['step'])
        self.h_ns = int(round(self.h * NS))
        self.state_pub = self.data_publisher(JointState, topics.STATE)
        self.state_msg = outgoing()
        self.applied_pub = self.data_publisher(JointState, topics.APPLIED)
        self.clock_pub = self.create_publisher(Clock, '/clock', CLOCK_QOS)
        self.control_sub = self.subscribe(JointState, topics.CONTROL, self._on_control,
                                          topics.DATA_QOS, sole_source=True)
        self.serve(Trigger, '~/reset', self._on_reset)
        self.subscribe(String, topics.PROGRESS, self._on_progress, topics.PROGRESS_QOS)
        self.watch_types()
        if self.mode == 'wall' and self.uses_sim_time():
            raise ValueError('mode: wall runs on real time: use_sim_time must be false '
                             '(sim time only moves when a sim-mode plant steps)')
        self.run_id = 0
        self.run_key = None       # RunKey of the current run: its id and 64-bit key
        self.old_keys = set()     # keys of this plant's earlier runs (their stragglers are late)
        self.observed = {}        # observer node -> last step it has taken (sim flow control)
        self.observers = []       # observers subscribed to the state topic
        self.observers_read_ns = 0
        self.flow_since = None    # steady ns the loop began waiting for an observer
        self.flow_reported = self.flow_announced = None
        self.k = 0
        self.n_steps = 0
        self.state = None
        self.waiting = False      # a state is out, its control not yet back
        self.running = False
        self.finished = False
        self.hold_at = None       # runner hook: stop before publishing this step
        self.holding = False
        self.sent_ns = 0
        self.missing = None       # name of the peer reported missing, if any
        self.late_controls = 0
        self.reoffers = 0
        self.offered_ns = 0
        self.clock_sent_ns = 0
        self.on_hold = self.on_finish = None  # in-process runner hooks
        # Sim mode: applied-control records waiting to go out together (one message
        # per step would be a fifth message per step for bookkeeping only).
        self.applied_times, self.applied_controls = [], []
        self.applied_members = 1
        self.applied_step = None
        self.closing_answered = True  # no run yet, nothing in flight
        self.watchdog = self.wall_timer(0.02, self._watchdog)
        self.t0_ns = 0
        if self.mode == 'wall':
            self.ticker = self.wall_timer(self.h, self._tick)
        # Run ids continue those the graph has seen (a restarted plant must not
        # reuse one), so run 1 starts from the watchdog once the peers are there.
        self.seen_run = 0
        self.subscribe(String, topics.RUN_EVENT, self._on_event, topics.EVENT_QOS)
        self.autostart_at = None
        self.pending_autostart = bool(self.params['autostart'])
        self.monitor_seen_ns = None
        self.monitor_lost = False
        self.subscribe(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                       topics.DIAGNOSTICS_QOS)

    # -- parameters ---------------------------------------------------------
    def _check_initial_state(self, value):
        dim = make_system(self.get_parameter_or_default('system', 'planar'),
                               self.get_parameter_or_default('n', 2)).dim
        if len(value) == 0 or len(value) % dim:
            return (f'needs a whole number of states of length {dim} '
                    f'(batch x {dim} values), got {len(value)} values')
        return None

    def get_parameter_or_default(self, name, default):
        return self.get_parameter(name).value if self.has_parameter(name) else default

    def _on_param(self, name, value):
        if name == 'duration' and self.running:
            # A live change moves the end of this run (never before the current step).
            self.n_steps = max(int(round(value / self.h)), self.k)
        if self.running:
            self.publish_event(event='parameter', run=self.run_key, name=name,
                               value=to_jsonable(value), t=self.t_now(), step=self.k)
        return None

    # -- runs ---------------------------------------------------------------
    def new_run(self):
        """Reset to the initial state at t = 0; the run starts once the peers are matched."""
        init = np.asarray(self.params['initial_state'], dtype=float).reshape(-1, self.system.dim)
        self.system.check_state(init)
        if self.running:
            # A reset mid-run ends the old run first, so no reader has to guess
            # whether a new run's first states are a reset or a second plant.
            self._end_run(superseded_by=max(self.run_id, self.seen_run) + 1)
        if self.run_key is not None:
            self.old_keys.add(self.run_key.key)
        self.run_id = max(self.run_id, self.seen_run) + 1
        self.run_key = RunKey(self.run_id, new_key())
        self.observed = {}
        self.flow_since = self.flow_reported = self.flow_announced = None
        # Counts reported with this run's end, not since the node started.
        self.late_controls = self.reoffers = self.applied_sent = 0
        self.closing_answered = False
        self.rejected = {}
        self.initial = init
        self.state = init.copy()
        # The record of what was applied repeats a few members' controls: the whole
        # batch again would double the control traffic of a large ensemble.
        self.applied_members = min(int(self.params['applied_members']), init.shape[0])
        self.k = 0
        self.n_steps = int(round(self.params['duration'] / self.h))
        self.waiting = False
        self.finished = False
        self.running = True
        self.sent_ns = steady_ns()
        self._reset_wall()
        self.publish_event(event='start', run=self.run_key, system=self.system.name,
                           t0_ns=self.t0_ns, clock=clock_name(self),
                           n=self.system.n, dim=self.system.dim, batch=int(init.shape[0]),
                           step=self.h, step_ns=self.h_ns, duration=self.n_steps * self.h,
                           steps=self.n_steps, mode=self.params['mode'],
                           applied_members=self.applied_members,
                           names=self.system.component_names,
                           initial_state=init.ravel().tolist())
        self.get_logger().info(
            f'run {self.run_id} started: {self.system.name}, batch {init.shape[0]}, '
            f'h = {self.h:g} s, {self.n_steps} steps, mode {self.mode}')
        self._advance()

    def _on_reset(self, request, response):
        try:
            self.new_run()
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            return response
        response.success, response.message = True, f'run {self.run_id} started at t = 0'
        return response

    def peers_missing(self, by_name=False):
        """What the loop needs and cannot see, in loop order.

        The cheap check (every step) counts matched endpoints; ``by_name``
        (at a start and when an answer is overdue) looks at who they are, since
        a monitor or recorder on the state topic is no substitute for the relay.
        """
        if not by_name:
            counts = (self.state_pub.get_subscription_count(),
                      self.control_sub.get_publisher_count(),
                      self.applied_pub.get_subscription_count())
            if counts[0] and counts[1] and (counts[2] or not self.params['require_monitor']):
                return []
        loop = [i.node_name for i in self.get_subscriptions_info_by_topic(topics.STATE)
                if not i.node_name.startswith(OBSERVERS)]
        sources = [i.node_name for i in
                   self.get_publishers_info_by_topic(self.control_sub.topic_name)]
        monitors = [i.node_name for i in self.get_subscriptions_info_by_topic(topics.APPLIED)
                    if i.node_name.startswith('monitor')]
        missing = []
        if not loop:
            missing.append(f'the delay_relay (or controller) subscribed to {topics.STATE}')
        if not sources:
            missing.append(f'the controller (or actuator-side delay_relay) publishing on '
                           f'{self.control_sub.topic_name}')
        if self.params['require_monitor'] and not monitors:
            missing.append(f'the monitor subscribed to {topics.APPLIED}')
        return missing

    def flush_applied(self):
        """Send the applied-control records not sent yet, in one message."""
        if not self.applied_times:
            return
        self.applied_pub.publish(applied_to_msg(
            self.applied_times, np.stack(self.applied_controls), self.system.control_names,
            self.run_key, step=self.applied_step))
        self.applied_sent += len(self.applied_times)
        self.applied_times, self.applied_controls = [], []

    def _end_run(self, **extra):
        self.flush_applied()
        self.running, self.finished = False, True
        if self.mode == 'wall':
            self.closing_answered = True  # no closing state waits for an answer
        if self.on_finish is not None:
            self.on_finish(self.run_id)
        self.publish_event(event='end', run=self.run_key, t=self.t_now(), steps=self.k,
                           late_controls=self.late_controls, reoffers=self.reoffers,
                           applied=self.applied_sent,
                           rejected=self.rejected,
                           **self.wall_counts, **extra)
        how = (f"error: {extra['error']}" if 'error' in extra else
               f"superseded by run {extra['superseded_by']}" if 'superseded_by' in extra
               else 'completed')
        self.get_logger().info(f'run {self.run_id} ended at t = {self.t_now():.6f} s after '
                               f'{self.k} steps ({how}); the monitor has the record')

    def t_now(self):
        """Run time of the current state [s]."""
        return self.k * self.h if self.mode == 'sim' else self.run_ns / NS

    def _advance(self):
        """Publish state k (and /clock) unless the run is over, held, or peers are missing."""
        if not self.running or self.waiting or self.mode == 'wall':
            return
        if self.k >= self.n_steps:
            self._publish_state()
            self._end_run()
            return
        if self.hold_at is not None and self.k >= self.hold_at:
            self.flush_applied()
            self.holding = True
            if self.on_hold is not None:
                self.on_hold(self.k)
            return
        if self.peers_missing(by_name=self.k == 0):
            return  # the watchdog retries and reports
        if not self._observers_keep_up():
            return  # the observers' progress (or the watchdog) starts it again
        self.holding = False
        self._publish_state()
        self.waiting = True
        self.sent_ns = self.offered_ns = steady_ns()

    def _observers_keep_up(self):
        """Sim mode: has every observer taken the states up to FLOW_WINDOW steps back?

        A reliable writer keeps only DATA_QOS.depth messages for a reader that
        does not take them (a monitor stopped by SIGSTOP, a disk that is full):
        past that, states would be lost while the record still looked whole.
        """
        behind = [o for o in self.observers
                  if self.k - self.observed.get(o, -1) > topics.FLOW_WINDOW]
        if not behind:
            if self.flow_since is not None:
                if self.flow_reported:
                    self.diagnose('OK', f'observers caught up; run {self.run_id} continues')
                if self.flow_announced:
                    self.publish_event(event='flow', run=self.run_key, paused=False,
                                       waiting_for='')
                self.flow_since = self.flow_reported = self.flow_announced = None
            return True
        if self.flow_since is None:
            self.flow_since = steady_ns()
            self._refresh_observers()   # one that has left is not waited for
            return self._observers_keep_up()
        self.flow_behind = behind
        return False

    def _refresh_observers(self):
        """The nodes that take every state and say so on /delaystab/progress (monitor,
        bag_recorder); at the watchdog's rate, not per step: graph queries cost."""
        self.observers_read_ns = steady_ns()
        readers = {_node_name(i) for i in self.get_subscriptions_info_by_topic(topics.STATE)}
        self.observers = sorted(readers & {
            _node_name(i) for i in self.get_publishers_info_by_topic(topics.PROGRESS)})

    def _on_progress(self, msg):
        try:
            node, run, step = parse_progress(msg)
        except MessageError as exc:
            self.reject('progress', str(exc))
            return
        if run != self.run_key:
            return  # of another run or another graph
        if step > self.observed.get(node, -1):
            self.observed[node] = step
        if self.flow_since is not None and self.running and not self.waiting and \
                not self.holding:
            self._advance()

    def _report_flow(self):
        """Say once per stall which observer the sim loop is waiting for: at once on
        run_event (the other observers then do not take the silence for a lost plant),
        after peer_timeout as a WARN."""
        if self.flow_since is None:
            return
        waited = (steady_ns() - self.flow_since) / NS
        if not self.flow_announced and waited > FLOW_ANNOUNCE_S:
            self.flow_announced = True
            self.publish_event(event='flow', run=self.run_key, paused=True,
                               waiting_for=', '.join(self.flow_behind)[:MAX_TEXT])
        if self.flow_reported or waited <= self.params['peer_timeout']:
            return
        self.flow_reported = True
        text = ', '.join(f'{o} (has taken up to step {self.observed.get(o, -1)})'
                         for o in self.flow_behind)
        message = (f'sim loop paused at step {self.k}: waiting for {text}; it goes on when '
                   'they catch up, so the record loses nothing')
        self.get_logger().warning(message)
        self.diagnose('WARN', message, t=self.t_now(), run=self.run_id)

    def _publish_state(self):
        # Wall mode stamps ROS (system) time, the clock the relay and the monitor read:
        # t0 + the steady time integrated would drift from it by the clock's slew.
        if self.mode == 'sim':
            t_ns = self.k * self.h_ns
        else:  # state 0 is the run's t0 exactly, so every reader agrees on t = 0
            t_ns = self.t0_ns if self.k == 0 else self.get_clock().now().nanoseconds
        now = steady_ns()
        if now - self.clock_sent_ns >= CLOCK_MIN_PERIOD_NS or self.k == 0 or \
                self.k >= self.n_steps:
            # /clock is for ROS tools (the data path never reads it), and every
            # node's time source takes each message: 100 Hz of wall time is plenty.
            self.clock_pub.publish(clock_msg(t_ns))
            self.clock_sent_ns = now
        self.state_pub.publish(vectors_to_msg(self.state, self.system.component_names,
                                              t_ns, self.run_key, step=self.k,
                                              out=self.state_msg))

    def release(self):
        """Runner hook: continue after a hold."""
        self.hold_at = None
        self._advance()

    def _on_control(self, msg):
        if self.run_key is None:
            return  # no run yet: nothing to apply it to
        batch = self.state.shape[0]
        try:
            u, source_ns, tag = msg_to_vectors(msg, self.system.control_names, 'effort',
                                               batch=batch)
        except MessageError as exc:
            self.reject('control', str(exc))
            return
        if tag.run_key != self.run_key:
            if tag.key not in self.old_keys:
                self.reject('control', f'tag {msg.header.frame_id!r} is not of run '
                                       f'{self.run_id} (another graph, or made up)')
            # else an answer to an earlier run (its closing state, a re-offer): not ours
            return
        if not self.sole_source(self.control_sub):
            return  # the state is offered again once the extra publisher is gone
        step = tag.step
        if self.mode == 'wall':
            self._on_wall_control(u, source_ns, step)
            return
        if not self.waiting or step != self.k:
            if self.finished and step == self.n_steps:
                self.closing_answered = True  # the loop has answered the closing state
            else:
                self.late_controls += 1  # an answer to an old step, or a repeat
            return
        t_ns = self.k * self.h_ns
        if source_ns > t_ns:
            self.reject('control', f'source stamp {source_ns / NS:.9f} s is after the '
                                   f'application time {t_ns / NS:.9f} s')
            return
        # In sim mode a control arrives at the time it is applied.
        self.applied_times.append((t_ns / NS, source_ns / NS, t_ns / NS))
        self.applied_controls.append(u[:self.applied_members].copy())
        self.applied_step = self.k
        if len(self.applied_times) >= self.params['applied_every']:
            self.flush_applied()
        self.state = self.system.step_held(self.state, u, self.h)
        self.k += 1
        self.waiting = False
        if self.missing:
            self.diagnose('OK', f'{self.missing} is back; run {self.run_id} continues')
            self.missing = None
        self._advance()

    # -- wall mode --------------------------------------------------------------
    def _reset_wall(self):
        self.run_ns = 0
        self.t0_ns = 0 if self.mode == 'sim' else self.get_clock().now().nanoseconds
        self.started = self.mode == 'sim'
        self.last_tick_ns = None
        self.control = np.zeros((self.state.shape[0], self.system.n_x))
        self.control_source_ns = None     # source stamp of the control held
        self.control_arrival_ns = None    # steady time it arrived
        self.control_arrival_sys = None
        self.fresh = False                # arrived since the last tick
        self.primer = None                # wall mode: the loop's answer to the priming state
        self.ticks_reported_ns = 0
        self.ticks_reported = (0, 0)
        self.wall_counts = {'missed_ticks': 0, 'late_ticks': 0, 'stale_ticks': 0,
                            'out_of_order_controls': 0} if self.mode == 'wall' else {}

    def _on_wall_control(self, u, source_ns, step=None):
        if not self.running:
            self.late_controls += 1
            return
        if step == PRIME:
            if not self.started and self.primer is None:
                self.primer = u
            return
        if source_ns > self.get_clock().now().nanoseconds:
            self.reject('control', f'source stamp {source_ns / NS:.9f} s is in the future')
            return
        if self.control_source_ns is not None and source_ns <= self.control_source_ns:
            # Jitter reorders messages; the newest sample is the one to apply.
            self.wall_counts['out_of_order_controls'] += 1
            return
        self.control = u
        self.control_source_ns = source_ns
        self.control_arrival_ns = steady_ns()
        self.control_arrival_sys = self.get_clock().now().nanoseconds
        self.fresh = True
        if self.missing:
            self.diagnose('OK', f'{self.missing} is back; run {self.run_id} continues')
            self.missing = None

    def _tick(self):
        """Wall mode: integrate over the real elapsed time under the held control, publish."""
        if not self.running:
            return
        now = steady_ns()
        if not self.started:
            missing = self.peers_missing(by_name=True)
            if missing:
                if (now - self.sent_ns) / NS > self.params['peer_wait']:
                    text = '; '.join(missing)
                    self.get_logger().error(f'run {self.run_id} not started: missing {text}')
                    self.diagnose('ERROR', f'missing peer: {text}', run=self.run_id)
                    self._end_run(error=f'peers missing at start: {text}'[:MAX_TEXT])
                return
            if self.primer is None:
                # Prime the loop before t = 0: the first messages over freshly
                # matched DDS endpoints are slow (tens of ms), and a plant that
                # ticked meanwhile would run open-loop. The relay answers a
                # priming state at once with the pre-history phi(-tau).
                if (now - self.offered_ns) / NS > PRIME_RETRY_S:
                    self.state_pub.publish(vectors_to_msg(
                        self.state, self.system.component_names,
                        self.get_clock().now().nanoseconds, self.run_key, step=PRIME))
                    self.offered_ns = now
                if (now - self.sent_ns) / NS > self.params['peer_wait']:
                    self.diagnose('ERROR', 'the loop never answered a priming state',
                                  run=self.run_id)
                    self._end_run(error='no answer to the priming state within peer_wait')
                return
            self.started = True
            self.last_tick_ns = now
            self.t0_ns = self.get_clock().now().nanoseconds
            # The answer to the primer is the control for t = 0: K(phi(-tau)).
            self.control = self.primer
            self.control_arrival_ns = now
            self.publish_event(event='wall_start', run=self.run_key, t0_ns=self.t0_ns)
            self._apply_and_publish(now)
            return
        dt_ns = now - self.last_tick_ns
        self.last_tick_ns = now
        ticks = dt_ns / self.h_ns
        if ticks > 1.5:
            self.wall_counts['missed_ticks'] += int(round(ticks)) - 1
        if ticks > 1.2:
            self.wall_counts['late_ticks'] += 1
        # Exact under the control held since the last tick, over the time that really passed.
        self.state = self.system.step_held(self.state, self.applied_u, dt_ns / NS)
        self.run_ns += dt_ns
        self.k += 1
        self._apply_and_publish(now)
        if self.run_ns >= self.n_steps * self.h_ns:
            self._end_run()

    def _apply_and_publish(self, now):
        stale = (self.control_arrival_ns is None or
                 (now - self.control_arrival_ns) / NS > self.params['stale_after'])
        if stale:
            self.wall_counts['stale_ticks'] += 1
        zero = stale and self.params['stale_control'] == 'zero'
        self.applied_u = np.zeros_like(self.control) if zero else self.control
        t_sys = self.get_clock().now().nanoseconds
        if self.fresh:
            self.fresh = False
            # Batched as in sim mode: a message per tick to the monitor alone cost it
            # a tenth of a core at 1 kHz (benchmarks/bench_wall_load.py).
            if not self.applied_times:
                self.applied_since_ns = now
            self.applied_times.append(
                (t_sys / NS, self.control_source_ns / NS, self.control_arrival_sys / NS))
            self.applied_controls.append(self.control[:self.applied_members].copy())
            self.applied_step = self.k
        if self.applied_times and (len(self.applied_times) >= self.params['applied_every'] or
                                   now - self.applied_since_ns >= WALL_APPLIED_FLUSH_NS):
            self.flush_applied()
        self._publish_state()

    def _on_event(self, msg):
        event = self.read_event(msg)
        if event is None:
            return
        # Run ids continue those the graph has seen (a restarted plant must not reuse
        # one): its own start events died with it, the other nodes' events are kept.
        # Any node can send an event, so an id that leaves no room is not taken.
        if event['run'] < RUN_ID_MAX // 2:
            self.seen_run = max(self.seen_run, event['run'])
        if event['event'] == 'start':
            return
        if not self.running or RunKey(event['run'], event['key']) != self.run_key:
            return
        if event['event'] == 'refuse':
            text = (f"run {self.run_id} refused by {event['node']}: "
                    f"{event['reason']}")[:MAX_TEXT // 2]
            self.get_logger().error(text)
            self.diagnose('ERROR', text, run=self.run_id)
            self._end_run(error=text)

    def _autostart(self):
        if self.peers_missing(by_name=True):
            self.autostart_at = None
            return
        now = steady_ns()
        if self.autostart_at is None:
            # Give the run-event history of the peers a moment to arrive; in wall mode
            # also let DDS finish matching the other endpoints (parameter services,
            # logging, events): that burst stalls every process for tens of ms.
            self.autostart_at = now + (AUTOSTART_SETTLE_NS if self.mode == 'sim'
                                       else WALL_SETTLE_NS)
        elif now >= self.autostart_at:
            self.pending_autostart = False
            self.new_run()

    def _watchdog(self):
        if self.mode == 'sim' and steady_ns() - self.observers_read_ns > OBSERVERS_EVERY_NS:
            self._refresh_observers()
        if self.pending_autostart:
            self._autostart()
        if not self.running:
            return
        self._report_flow()
        if self.mode == 'wall':
            if self.started:
                # The plant keeps ticking on the held control; a silent control
                # topic is still a lost peer, said once until it answers again.
                self._report_missing(steady_ns() - (self.control_arrival_ns or self.sent_ns))
                self._watch_monitor()
                self._report_ticks()
            return
        if not self.waiting:
            if not self.holding:
                self._advance()
            if self.running and not self.waiting and not self.holding and \
                    self.flow_since is None:
                self._report_missing(steady_ns() - self.sent_ns)
            return
        silent = steady_ns() - self.sent_ns
        if silent / NS > min(RETRY_S, self.params['peer_timeout']) and not self.peers_missing() \
                and (steady_ns() - self.offered_ns) / NS > RETRY_S:
            # The state went out and nothing came back (across processes the
            # first answers can be lost while the relay->controller link is still
            # matching): offer the same state again. Answers carry their step, so
            # a repeat is never applied twice.
            self._publish_state()
            self.offered_ns = steady_ns()
            self.reoffers += 1
        self._report_missing(silent)

    def _report_ticks(self):
        """Once a second in wall mode: ticks missed or late since the last report."""
        now = steady_ns()
        if now - self.ticks_reported_ns < NS:
            return
        self.ticks_reported_ns = now
        counts = (self.wall_counts['missed_ticks'], self.wall_counts['late_ticks'])
        missed, late = (c - r for c, r in zip(counts, self.ticks_reported))
        self.ticks_reported = counts
        if missed or late:
            text = f'{missed} tick(s) missed and {late} late in the last second'
            self.get_logger().warning(f'{text} (run {self.run_id}, t = {self.t_now():.3f} s; '
                                      f'{counts[0]} missed in all)')
            self.diagnose('WARN', text, missed_ticks=counts[0], late_ticks=counts[1],
                          t=self.t_now())

    def _on_diagnostics(self, msg):
        now = steady_ns()
        for status in msg.status:
            if status.name.startswith('delaystab/monitor'):
                self.monitor_seen_ns = now

    def _watch_monitor(self):
        """The monitor sends nothing to the plant but its diagnostics (4 Hz during a
        run); their silence is how a killed monitor shows within peer_timeout, long
        before DDS drops its endpoints."""
        if not self.params['require_monitor'] or self.monitor_seen_ns is None:
            return
        silent = (steady_ns() - self.monitor_seen_ns) / NS
        if silent > self.params['peer_timeout'] and not self.monitor_lost:
            self.monitor_lost = True
            text = f'the monitor (no diagnostics for {silent:.1f} s)'
            self.get_logger().error(f'wall loop at t = {self.t_now():.6f}: missing {text}')
            self.diagnose('ERROR', f'missing peer: {text}', t=self.t_now(), run=self.run_id)
            self.publish_event(event='peer_missing', run=self.run_key, peer=text[:MAX_TEXT],
                               t=self.t_now())
        elif silent <= self.params['peer_timeout'] and self.monitor_lost:
            self.monitor_lost = False
            self.diagnose('OK', f'the monitor is back; run {self.run_id} continues')

    def _report_missing(self, silent_ns):
        """Say once (until it answers again) which peer is gone, if silent too long."""
        if silent_ns / NS <= self.params['peer_timeout']:
            return
        missing = self.peers_missing(by_name=True) or \
            [f'an answer on {self.control_sub.topic_name} (a peer is alive but stalled)']
        text = '; '.join(missing)
        if text != self.missing:
            self.missing = text
            self.get_logger().error(f'{self.mode} loop at t = {self.t_now():.6f}: missing {text}')
            self.diagnose('ERROR', f'missing peer: {text}', t=self.t_now(), run=self.run_id)
            self.publish_event(event='peer_missing', run=self.run_key, peer=text[:MAX_TEXT],
                               t=self.t_now())


    def close(self):
        """At shutdown: send the applied-control records not sent yet."""
        if self.context.ok():
            self.flush_applied()


def _node_name(info):
    return f'{info.node_namespace.rstrip("/")}/{info.node_name}'


def _whole_nanoseconds(value):
    if abs(value * NS - round(value * NS)) > 1e-6:
        return f'must be a whole number of nanoseconds (stamps are exact), got {value!r}'
    return None


def main(args=None):
    return run_node(Plant, args)


if __name__ == '__main__':
    main()
