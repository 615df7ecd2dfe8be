"""
plant: holds the state of the system (or a batch of members) and integrates it.

Between two samples the plant integrates exactly under the control it applied
last, held (the core's sampled-data twin).  It owns time: in ``sim`` mode it
publishes ``/clock`` and advances one step per control received, a lockstep
handshake on the data path (publish state k, wait for the control to apply
over [t_k, t_k+1]), so the run is deterministic and as fast as the machine
allows.  ``wall`` mode ticks on the steady clock instead (see README).

The node is the shell: parameters, topics, the reset service, what both modes
share (publishing a state, ending a run, run events, a missing peer), and a
driver for its mode that moves the run on: ros.lockstep (sim) or
ros.wallclock (wall).  One run's state and counts are a ros.plant_run.PlantRun
that the next run replaces.
"""
from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ..core.systems import make_system, N_RANGE, SYSTEMS
from ..record.jsonfile import to_jsonable
from ..ros import topics
from ..ros.common import clock_name, destroyed_on_error, GraphMember, run_node, steady_ns
from ..ros.conversions import (applied_to_cdr, clock_msg, MessageError, msg_to_block, new_key, NS,
                               RUN_ID_MAX, RunKey, vectors_to_cdr)
from ..ros.events import MAX_TEXT, parse_progress
from ..ros.lockstep import LockstepDriver
from ..ros.parameters import ParameterSet, Spec
from ..ros.plant_run import PlantRun
from ..ros.wallclock import WallClockDriver

CLOCK_QOS = 10
CLOCK_MIN_PERIOD_NS = 10_000_000  # /clock at most 100 Hz of wall time
OBSERVERS = ('monitor', 'bag_recorder')  # nodes that watch the loop without closing it
DRIVERS = {'sim': LockstepDriver, 'wall': WallClockDriver}  # mode -> what moves a run on


class Plant(GraphMember, Node):
    """
    The plant node; see the module docstring and the README for topics and parameters.

    Attributes
    ----------
    run : PlantRun or None
        The newest run (None before the first); it stays after its end until
        the next one replaces it.
    driver : LockstepDriver or WallClockDriver
        Moves the run on, by the ``mode`` parameter.
    hold_at, on_hold, on_finish
        In-process runner hooks: stop before publishing step ``hold_at`` (sim
        mode) and call ``on_hold(k)``; ``on_finish(run_id)`` at a run's end.

    """

    def __init__(self, **kwargs):
        super().__init__('plant', **kwargs)
        with destroyed_on_error(self):
            self._init_member()
            self.params = ParameterSet(self, [
                Spec('system', 'string', 'planar', 'planar (x, y, z), so3, son or sln (with n); '
                     'unicycle runs the robot plant (Twist in, Odometry out) instead',
                     choices=tuple(SYSTEMS), read_only=True),
                Spec('n', 'integer', 2, 'n of so(n) or sl(n) for system son or sln',
                     range=N_RANGE,
                     read_only=True),
                Spec('initial_state', 'double_array', [1.0, 0.0, 0.3],
                     'initial state(s), batch x dim row-major; used from the next reset',
                     check=self._check_initial_state),
                Spec('step', 'double', 1e-3, 'sample/integration step h [s]', range=(1e-6, 1.0),
                     read_only=True, check=_whole_nanoseconds),
                Spec('duration', 'double', 20.0, 'length of a run [s]', range=(0.0, 1e6)),
                Spec('mode', 'string', 'sim',
                     'sim: lockstep on sim time; wall: steady-clock ticks',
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
                     'members whose control /delaystab/applied repeats (the monitor writes at '
                     'most these to controls.csv; /delaystab/control carries all); used from '
                     'the next run',
                     range=(1, 1_000_000)),
                Spec('applied_every', 'integer', 50,
                     'applied-control records sent together on /delaystab/applied (1: a message '
                     'per step; the rest of a run, a hold or a reset flushes them; wall mode also '
                     'flushes records 50 ms old)', range=(1, 100_000)),
                Spec('block', 'integer', topics.BLOCK_AUTO,
                     'sim mode: samples per message on the loop (the delay lets up to d = '
                     'tau / h controls go out at once); 0: the most that fit in block_bytes; '
                     '1: one per message; used from the next run',
                     range=(0, topics.BLOCK_MAX)),
                Spec('block_bytes', 'integer', topics.BLOCK_BYTES_DEFAULT,
                     'sim mode, block 0: most bytes of samples in one message; used from the '
                     'next run', range=(1024, 64 << 20)),
                Spec('stale_after', 'double', 0.01,
                     'wall mode: a control older than this (since its arrival) is stale [s]',
                     range=(0.0, 3600.0)),
            ], on_change=self._on_param)
            self.mode = self.params['mode']
            self.system = make_system(self.params['system'], self.params['n'])
            self.h = float(self.params['step'])
            self.h_ns = int(round(self.h * NS))
            self.state_pub = self.data_publisher(JointState, topics.STATE)
            self.applied_pub = self.data_publisher(JointState, topics.APPLIED)
            self.clock_pub = self.create_publisher(Clock, '/clock', CLOCK_QOS)
            self.control_sub = self.subscribe_joint_states(topics.CONTROL, self._on_control,
                                                           topics.DATA_QOS, 'control',
                                                           sole_source=True)
            self.serve(Trigger, '~/reset', self._on_reset)
            self.subscribe(String, topics.PROGRESS, self._on_progress, topics.PROGRESS_QOS)
            self.watch_types()
            self.run = None
            self.missing = None       # name of the peer reported missing, if any
            self.clock_sent_ns = 0
            self.hold_at = None
            self.on_hold = self.on_finish = None
            self.watchdog = self.wall_timer(0.02, self._watchdog)
            # The one place the mode is looked at (a wall driver refuses sim time).
            self.driver = DRIVERS[self.mode](self)
            # Run ids continue those the graph has seen (a restarted plant must not
            # reuse one), so run 1 starts from the watchdog once the peers are there.
            self.seen_run = 0
            self.subscribe(String, topics.RUN_EVENT, self._on_event, topics.EVENT_QOS)
            self.autostart_at = None
            self.pending_autostart = bool(self.params['autostart'])
            self.monitor_seen_ns = None
            self.subscribe(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                           topics.DIAGNOSTICS_QOS)

    # -- the run, as the runner and the tests read it ---------------------------
    @property
    def running(self) -> bool:
        """Return True while the newest run is on (started, not ended)."""
        return self.run is not None and self.run.running

    @property
    def finished(self) -> bool:
        """Return True once the newest run has ended."""
        return self.run is not None and self.run.finished

    @property
    def run_id(self) -> int:
        """Return the newest run's id (0 before the first)."""
        return 0 if self.run is None else self.run.run_id

    @property
    def run_key(self):
        """Return the newest run's RunKey (None before the first)."""
        return None if self.run is None else self.run.key

    @property
    def k(self) -> int:
        """Return the newest run's step (0 before the first)."""
        return 0 if self.run is None else self.run.k

    @property
    def n_steps(self) -> int:
        """Return the newest run's number of steps (0 before the first)."""
        return 0 if self.run is None else self.run.n_steps

    @property
    def closing_answered(self) -> bool:
        """Return True unless a run's closing state still waits for the loop's answer."""
        return self.run is None or self.run.closing_answered  # no run: nothing in flight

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
            self.run.n_steps = max(int(round(value / self.h)), self.run.k)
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
            self.end_run(superseded_by=max(self.run_id, self.seen_run) + 1)
        run_id = max(self.run_id, self.seen_run) + 1
        # The record of what was applied repeats a few members' controls: the whole
        # batch again would double the control traffic of a large ensemble.
        run = PlantRun.after(self.run, RunKey(run_id, new_key()), init,
                             n_steps=int(round(self.params['duration'] / self.h)),
                             applied_members=min(int(self.params['applied_members']),
                                                 init.shape[0]),
                             sent_ns=steady_ns())
        self.run = run
        # Counts reported with this run's end, not since the node started.
        self.rejected = run.rejected
        self.driver.prepare(run)
        self.publish_event(event='start', run=run.key, system=self.system.name,
                           t0_ns=run.t0_ns, clock=clock_name(self),
                           n=self.system.n, dim=self.system.dim, batch=int(init.shape[0]),
                           step=self.h, step_ns=self.h_ns, duration=run.n_steps * self.h,
                           steps=run.n_steps, mode=self.params['mode'],
                           applied_members=run.applied_members,
                           block=int(self.params['block']),
                           block_bytes=int(self.params['block_bytes']),
                           names=self.system.component_names,
                           initial_state=init.ravel().tolist())
        self.get_logger().info(
            f'run {run.run_id} started: {self.system.name}, batch {init.shape[0]}, '
            f'h = {self.h:g} s, {run.n_steps} steps, mode {self.mode}')
        self.driver.start()

    def _on_reset(self, request, response):
        try:
            self.new_run()
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            return response
        response.success, response.message = True, f'run {self.run_id} started at t = 0'
        return response

    def release(self):
        """
        Runner hook: continue after a hold.

        ``hold_at`` is the runner's: it has moved it to the next change (or to
        None) before releasing; clearing it here lost every change after the
        first.
        """
        self.driver.release()

    def t_now(self):
        """Run time of the current state [s]."""
        return self.driver.t_now()

    def publish_state(self, t_ns, states=None, step=None):
        """
        Publish the run's state k stamped ``t_ns`` (and /clock, at most 100 Hz).

        Sim mode passes a block: ``states`` (b, batch, dim) of steps ``step`` ..
        ``step + b - 1``, ``t_ns`` the first one's time.
        """
        run = self.run
        now = steady_ns()
        if now - self.clock_sent_ns >= CLOCK_MIN_PERIOD_NS or run.k == 0 or \
                run.k >= run.n_steps:
            # /clock is for ROS tools (the data path never reads it), and every
            # node's time source takes each message: 100 Hz of wall time is plenty.
            newest = t_ns if states is None else t_ns + (len(states) - 1) * self.h_ns
            self.clock_pub.publish(clock_msg(newest))
            self.clock_sent_ns = now
        values = run.state if states is None else states.reshape(-1, self.system.dim)
        self.state_pub.publish(vectors_to_cdr(values, self.system.component_names, t_ns,
                                              run.key, step=run.k if step is None else step))

    def flush_applied(self):
        """Send the applied-control records not sent yet, in one message."""
        if self.run is not None:
            self.run.flush_applied(self._send_applied)

    def _send_applied(self, times, controls, step):
        self.applied_pub.publish(applied_to_cdr(times, controls, self.system.control_names,
                                                self.run.key, step=step))

    def end_run(self, **extra):
        """End the run: its last records, the end event with its counts, the INFO line."""
        run = self.run
        self.flush_applied()
        run.running, run.finished = False, True
        self.driver.end(run)
        if self.on_finish is not None:
            self.on_finish(run.run_id)
        self.publish_event(event='end', run=run.key, t=self.t_now(), steps=run.k,
                           late_controls=run.late_controls, reoffers=run.reoffers,
                           applied=run.applied_sent,
                           rejected=run.rejected,
                           **self.driver.end_counts(), **extra)
        how = (f"error: {extra['error']}" if 'error' in extra else
               f"superseded by run {extra['superseded_by']}" if 'superseded_by' in extra
               else 'completed')
        self.get_logger().info(f'run {run.run_id} ended at t = {self.t_now():.6f} s after '
                               f'{run.k} steps ({how}); the monitor has the record')

    # -- the loop's input ---------------------------------------------------------
    def _on_control(self, msg):
        run = self.run
        if run is None:
            return  # no run yet: nothing to apply it to
        try:
            u, source_ns, tag = msg_to_block(msg, self.system.control_names, 'effort',
                                             run.state.shape[0], self.driver.most_controls)
        except MessageError as exc:
            self.reject('control', str(exc))
            return
        if tag.run_key != run.key:
            if tag.key not in run.earlier_keys:
                self.reject('control', f'tag {msg.header.frame_id!r} is not of run '
                                       f'{run.run_id} (another graph, or made up)')
            # else an answer to an earlier run (its closing state, a re-offer): not ours
            return
        if not self.sole_source(self.control_sub):
            return  # the state is offered again once the extra publisher is gone
        self.driver.on_control(u, source_ns, tag.step)

    def _on_progress(self, msg):
        try:
            node, run, step = parse_progress(msg)
        except MessageError as exc:
            self.reject('progress', str(exc))
            return
        if run != self.run_key:
            return  # of another run or another graph
        self.driver.on_progress(node, step)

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
            self.end_run(error=text)

    def _on_diagnostics(self, msg):
        now = steady_ns()
        for status in msg.status:
            if status.name.startswith('delaystab/monitor'):
                self.monitor_seen_ns = now

    # -- peers ------------------------------------------------------------------
    def _autostart(self):
        if self.peers_missing(by_name=True):
            self.autostart_at = None
            return
        now = steady_ns()
        if self.autostart_at is None:
            # Give the run-event history of the peers a moment to arrive (the
            # driver says how long its mode needs).
            self.autostart_at = now + self.driver.settle_ns
        elif now >= self.autostart_at:
            self.pending_autostart = False
            self.new_run()

    def _watchdog(self):
        self.driver.refresh_graph()
        if self.pending_autostart:
            self._autostart()
        if self.running:
            self.driver.watch()

    def peers_missing(self, by_name=False):
        """
        Return what the loop needs and cannot see, in loop order.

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

    def report_missing(self, silent_ns):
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
                               t=self.t_now(), silent_for=silent_ns / NS)

    def peer_answered(self):
        """Say that a peer reported missing is back, now that an answer came."""
        if self.missing:
            self.diagnose('OK', f'{self.missing} is back; run {self.run_id} continues')
            self.missing = None

    def close(self):
        """At shutdown: send the applied-control records not sent yet."""
        if self.context.ok():
            self.flush_applied()


def _whole_nanoseconds(value):
    if abs(value * NS - round(value * NS)) > 1e-6:
        return f'must be a whole number of nanoseconds (stamps are exact), got {value!r}'
    return None


ROBOT_SYSTEM = 'unicycle'


def is_robot(argv) -> bool:
    """
    Tell whether ``plant`` with ``argv`` is the robot plant (``system: unicycle``).

    The unicycle speaks Twist and Odometry, not the Cartan systems' JointState, so it
    is its own node (:mod:`.robot_plant`); the choice is made from the parameters
    rcl will give the node ``/plant``, read before any node exists.  A params file
    that does not parse is left to ``run_node``, which says why.
    """
    from ..ros.params_file import command_line_entries, node_overrides, ParamsFileError
    try:
        given = node_overrides(command_line_entries(argv), _fqn(argv)).get('system')
    except ParamsFileError:
        return False
    return given is not None and given[0] == ROBOT_SYSTEM


def _fqn(argv, name='plant', namespace='/') -> str:
    """Return the node's full name after the ``-r __ns:=`` and ``-r __node:=`` rules."""
    ros = False
    for flag, rule in zip(argv, argv[1:]):
        ros = (ros or flag == '--ros-args') and flag != '--'
        if not ros or flag not in ('-r', '--remap') or ':=' not in rule:
            continue
        key, value = rule.split(':=', 1)
        key = key.split(':', 1)[1] if key.startswith(f'{name}:') else key
        if key == '__ns':
            namespace = value
        elif key in ('__node', '__name'):
            name = value
    return namespace.rstrip('/') + '/' + name


def main(args=None):
    if is_robot(list(args if args is not None else sys.argv)):
        from . import robot_plant
        return robot_plant.main(args)
    return run_node(Plant, args)


if __name__ == '__main__':
    main()
