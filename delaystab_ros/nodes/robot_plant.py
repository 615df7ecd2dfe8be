"""
robot_plant: a kinematic differential-drive robot (a unicycle) that speaks Twist and Odometry.

It takes ``geometry_msgs/Twist`` on ``cmd_vel`` (linear.x = v, angular.z =
omega) and publishes ``nav_msgs/Odometry`` on ``odom`` (frame ``odom``, child
``base_link``, the heading as a quaternion, the twist it moves with), as a
real base does; both names are relative, so ``--ros-args -r cmd_vel:=/my/cmd``
and namespaces work.  Between two samples it moves exactly along the arc of
the command it holds (:func:`core.unicycle.arc_step`).  Its node name is
``plant`` (``plant`` with ``system: unicycle`` runs this node), so one params
file serves both.

``mode: sim`` (lockstep on the messages, the robot graph's default): once
``odom`` has a subscriber and ``cmd_vel`` one live publisher, it publishes
odometry k stamped k h (integer ns from t = 0; the twist is the command
applied over the step before, zero for k = 0), waits for exactly one Twist
(the answer to it), integrates the arc over h and publishes k + 1, until
``duration`` / h steps.  Sim mode never offers a pose again: the relay on odom
would count it twice.  A silent loop is reported (an ERROR naming what is
missing) after ``peer_timeout``; the node stays up.

``mode: wall``: a timer every ``step`` integrates the command held since the
last tick over the steady time that really passed and publishes odometry
stamped with ROS time now.  A command older than ``cmd_timeout`` is replaced
by zero (a real base stops when its driver goes quiet); such ticks are counted.

Untrusted input: a Twist with a NaN, an infinite value or a motion a
differential drive cannot make is refused with its reason and counted; so is
everything on ``cmd_vel`` while it has more than one live publisher, and for
a moment after (:meth:`GraphMember.sole_source`, an ERROR naming every
publisher), except the controller's next answer, told by its DDS publication
sequence number (the one after that of the answer taken last), so that a
forged publisher does not move the robot and, as a rule, does not stall the
lockstep either (a flood of Twists that pushes the answer out of the reader's
history does: sim mode never offers a pose again, so the stall is reported as
a missing answer, and the robot stays where it is).  In sim mode
a Twist that does not continue that sequence is refused even from a sole
publisher: one written in the moment of its writer's discovery can arrive
before the count shows a second publisher.  The sequence numbers come
with rclpy's message info, which its EventsExecutor cannot deliver: ``main``
spins this node on the SingleThreadedExecutor (``DELAYSTAB_EXECUTOR``);
on EventsExecutor a second publisher pauses the sim loop and may cost it the
answer in flight, which is then reported as missing.
"""
from __future__ import annotations

import math
import os
from typing import Callable, Optional

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node

from ..core.sampled import round_half_up
from ..core.unicycle import arc_step, Limits, read_back
from ..ros import topics
from ..ros.common import (destroyed_on_error, GraphMember, node_name, publisher_names, run_node,
                          steady_ns)
from ..ros.conversions import MessageError, msg_to_command, NS, odometry_msg, POSE_BOUND
from ..ros.parameters import ParameterSet, Spec

ODOM, CMD_VEL = 'odom', 'cmd_vel'   # relative: namespaced and remapped the usual way
ODOMETRY_TYPE = 'nav_msgs/msg/Odometry'
# What GraphMember.sole_source counts when it refuses: a second publisher, or the
# quarantine after one left (its messages may still be queued here).
CROWD_COUNTS = ('foreign publisher', 'quarantine')
SYSTEM = 'unicycle'
MODES = ('sim', 'wall')
WATCHDOG_S = 0.02
START_POLL_NS = 100_000_000
DIAGNOSTICS_PERIOD_S = 1.0
# Sim mode starts this long after its own two endpoints matched: DDS matches the
# controller's writer to this reader about when this reader matched it, and a first
# answer lost would stall a loop that never offers a pose again.
SETTLE_NS = 300_000_000
BASE_LIMITS = {'v_max': '|v| [m/s]', 'omega_max': '|omega| [rad/s]'}
LATE_TICK = 1.5     # a wall tick later than this many periods is counted late


class RobotPlant(GraphMember, Node):
    """
    The robot plant node; see the module docstring for topics, modes and parameters.

    Parameters
    ----------
    message_info : bool, optional
        Take the publishers' sequence numbers with each Twist (SingleThreadedExecutor
        only); default: when ``DELAYSTAB_EXECUTOR`` is ``single``.

    Attributes
    ----------
    start_gate : callable or None
        In-process runner hook: sim mode also waits until it returns True
        (then without the settle time).
    on_finish : callable or None
        Called with the node when the sim run has ended.

    """

    def __init__(self, message_info: Optional[bool] = None, **kwargs):
        super().__init__('plant', **kwargs)
        with destroyed_on_error(self):
            self._init_member()
            self.params = ParameterSet(self, [
                Spec('system', 'string', SYSTEM,
                     'the robot: a unicycle (differential drive); `plant` runs this node for it',
                     choices=(SYSTEM,), read_only=True),
                Spec('mode', 'string', 'sim',
                     'sim: lockstep on the messages (one Twist per odometry, stamps k step); '
                     'wall: ticks of the steady clock', choices=MODES, read_only=True),
                Spec('step', 'double', 0.01,
                     'sim: the sampling step h; wall: the tick period [s] (whole ns)',
                     range=(1e-6, 1.0), read_only=True, check=_whole_nanoseconds),
                Spec('duration', 'double', 20.0, 'length of the run [s]; 0: no end',
                     range=(0.0, 1e6), check=self._check_duration),
                Spec('initial_pose', 'double_array', [1.0, 0.5, 0.0],
                     'the pose at t = 0, [x, y, theta] [m, m, rad]',
                     range=(-POSE_BOUND, POSE_BOUND), max_len=3, read_only=True,
                     check=check_pose),
                Spec('cmd_timeout', 'double', 0.5,
                     'wall mode: a command older than this is replaced by zero [s]',
                     range=(0.0, 3600.0)),
                Spec('peer_timeout', 'double', 2.0,
                     'wall seconds without an answer before the controller is reported missing',
                     range=(0.05, 3600.0)),
                *[Spec(name, 'double', 0.0, f'limit of the base on {what}: a command beyond it '
                       'is clipped; 0: none', range=(0.0, 1e6))
                  for name, what in BASE_LIMITS.items()],
            ], on_change=self._on_param)
            self.mode = self.params['mode']
            if self.mode == 'wall' and self.uses_sim_time():
                raise ValueError('mode: wall runs on real time: use_sim_time must be false '
                                 '(sim time only moves when a sim-mode plant steps)')
            if message_info is None:
                message_info = os.environ.get('DELAYSTAB_EXECUTOR', 'events') == 'single'
            self.message_info = bool(message_info)
            self.h = float(self.params['step'])
            self.h_ns = int(round(self.h * NS))
            self.n_steps = self._steps(self.params['duration'])
            self.pose = np.array(self.params['initial_pose'], dtype=float)
            self.k = 0
            reason = self._check_duration(self.params['duration'])
            if reason:
                raise ValueError(f'invalid parameters for node {self.get_name()!r}: {reason}')
            self.base_limits = self._base_limits()
            self.command = (0.0, 0.0)       # applied over the last step (sim) / to the next tick
            self.odom_pub = self.data_publisher(Odometry, ODOM)
            self.odom_msg = Odometry()
            guarded = self.guarded(self._on_cmd)
            self.cmd_sub = self.subscribe(Twist, CMD_VEL, self._on_cmd, topics.DATA_QOS,
                                          sole_source=True)
            if self.message_info:
                # Two arguments: rclpy then passes the message info (sequence numbers).
                self.cmd_sub.callback = lambda msg, info: guarded(msg, info)
            self.watch_types()
            self.started = self.finished = self.waiting = False
            self.closing_answered = False   # the answer to the closing pose came (and is unused)
            self.answer_seq = None          # publication sequence number of the last answer
            self.counts = dict.fromkeys(('commands', 'late_commands', 'clipped',
                                         'kept_while_crowded', 'stale_ticks', 'late_ticks'), 0)
            self.sent_ns = steady_ns()      # when the loop last moved (or the node started)
            self.ready_since = None
            self.missing = None             # what was reported missing, until it answers
            self.waited_reported = False
            self.start_gate: Optional[Callable[[], bool]] = None
            self.on_finish: Optional[Callable[['RobotPlant'], None]] = None
            self.settle_ns = SETTLE_NS
            self.silence_checked_ns = 0     # when the graph was last looked up (start, silence)
            self.wall_timer(DIAGNOSTICS_PERIOD_S, self._diagnostics)
            if self.mode == 'sim':
                self.wall_timer(WATCHDOG_S, self._watchdog)
            else:
                self.last_tick_ns = None
                self.t_ns = 0               # steady time integrated
                self.held = (0.0, 0.0)      # the newest command and when it came
                self.held_ns = None
                self.ticker = self.wall_timer(self.h, self._tick)
            self.get_logger().info(
                f'unicycle at {self.pose.tolist()}, mode {self.mode}, step {self.h:g} s, '
                f'{"no end" if not self.n_steps else f"{self.n_steps} steps"}; '
                f'{self.cmd_sub.topic_name} -> {self.odom_pub.topic_name}')

    def _on_param(self, name, value):
        if name in BASE_LIMITS:
            self.base_limits = self._base_limits({name: value})
        if name == 'duration':
            # A live change moves the end of the run (never before the current step).
            self.n_steps = max(self._steps(value), self.k) if value > 0 else 0
        self.get_logger().info(f'{name} = {value!r}')
        return None

    def _base_limits(self, changed=None):
        """Return the base's own speed limits (core.unicycle.Limits) from the parameters."""
        values = {name: self.params[name] for name in BASE_LIMITS}
        values.update(changed or {})
        return Limits(**values)

    def _check_duration(self, value):
        if not hasattr(self, 'h_ns'):
            return None   # at start-up, before the step is known: checked once it is
        h_ns = self.h_ns
        if value > 0 and not int(round_half_up(value / (h_ns / NS))):
            return (f'duration: {value!r} s is no whole step of {h_ns / NS:g} s (0 means no '
                    'end: say 0 for that)')
        return None

    def _steps(self, duration):
        # The twin's count: round(duration / h), ties up (core.sampled.round_half_up).
        return int(round_half_up(duration / (self.h_ns / NS))) if duration > 0 else 0

    @property
    def t_now(self) -> float:
        """Time of the current pose [s]: k h (sim), the steady time integrated (wall)."""
        return self.k * self.h_ns / NS if self.mode == 'sim' else self.t_ns / NS

    # -- what goes out --------------------------------------------------------------
    def publish_odometry(self, stamp_ns):
        self.odom_pub.publish(odometry_msg(self.pose, self.command, stamp_ns,
                                           out=self.odom_msg))

    # -- what comes in -----------------------------------------------------------------
    def _on_cmd(self, msg, info=None):
        try:
            v, omega = msg_to_command(msg)
        except MessageError as exc:
            self.reject('cmd_vel', str(exc))
            return
        seq = None if info is None else info.get('publication_sequence_number')
        known = seq is not None and self.answer_seq is not None
        # The controller's next answer (its writer's sequence goes on from the last one
        # taken), not a foreign Twist nor one the extra publisher left queued: taken
        # while the topic is crowded too, so the loop neither stalls nor moves by a
        # forged command.
        nxt = known and seq == self.answer_seq + 1
        if not self.sole_source(self.cmd_sub, exempt=nxt):
            return   # refused: sole_source counted it (and named every publisher)
        if nxt and self.live_publishers(self.cmd_sub) > 1:
            self.counts['kept_while_crowded'] += 1
        elif known and not nxt and self.mode == 'sim':
            # One publisher, but not the controller's next answer: a Twist written in the
            # moment of its writer's discovery, before the count showed a second one (the
            # sim loop's controller answers every pose once, so its sequence has no gaps).
            self.reject('cmd_vel', f'publication sequence number {seq} does not follow the '
                                   f'answer taken last ({self.answer_seq}): not the next '
                                   'answer of the controller')
            return
        self.answer_seq = seq
        v, omega = self._clip(v, omega)
        self.counts['commands'] += 1
        if self.mode == 'wall':
            self.held, self.held_ns = (v, omega), steady_ns()
            self._answered()
            return
        if not self.waiting:
            if self.finished and not self.closing_answered:
                self.closing_answered = True   # the loop answers the closing pose too
            else:
                self.counts['late_commands'] += 1
            return
        self._step(v, omega)

    def _clip(self, v, omega):
        if not self.base_limits.active:
            return v, omega
        clipped = tuple(map(float, self.base_limits.apply(v, omega)))
        if clipped != (v, omega):
            self.counts['clipped'] += 1
        return clipped

    def _answered(self):
        self.sent_ns = steady_ns()
        if self.missing:
            text = f'{self.missing}: answering again'
            self.get_logger().info(text)
            self.diagnose('OK', text)
            self.missing = None

    # -- sim mode -----------------------------------------------------------------------
    def _watchdog(self):
        if self.finished:
            return
        if not self.started:
            now = steady_ns()
            # Graph queries: ten times a second is prompt enough for a start.
            if now - self.silence_checked_ns >= START_POLL_NS:
                self.silence_checked_ns = now
                self._try_start()
        elif self.waiting:
            self._report_silence()

    def _try_start(self):
        missing = self._peers_missing()
        gate = self.start_gate
        if missing or (gate is not None and not gate()):
            self.ready_since = None
            if missing and not self.waited_reported and \
                    (steady_ns() - self.sent_ns) / NS > self.params['peer_timeout']:
                self.waited_reported = True
                text = f'waiting to start: missing {"; ".join(missing)}'
                self.get_logger().warning(text)
                self.diagnose('WARN', text)
            return
        now = steady_ns()
        if self.ready_since is None:
            self.ready_since = now
        if gate is None and now - self.ready_since < self.settle_ns:
            return
        self.started = True
        self.get_logger().info(f'run started: {self.n_steps or "no end of"} steps of '
                               f'{self.h:g} s from {self.pose.tolist()}')
        self._offer()

    def _peers_missing(self, starting=True):
        """
        Say what the loop lacks: a reader of odom, one live writer on cmd_vel.

        ``starting``: also that the loop is whole (the controller reads odom or a
        relay's output of it) and every endpoint found is matched: an observer on
        odom is no relay, and a pose sent before the loop is whole is lost for good.
        """
        missing = []
        odom, cmd = self.odom_pub.topic_name, self.cmd_sub.topic_name
        if self.odom_pub.get_subscription_count() == 0:
            missing.append(f'the relay (or controller) subscribed to {odom}')
        live = self.live_publishers(self.cmd_sub)
        if live == 0:
            missing.append(f'the controller publishing on {cmd}')
        elif live > 1 and starting:
            self.sole_source(self.cmd_sub)   # the ERROR naming them; no start until one
            missing.append(f'one publisher on {cmd} (it has {live})')
        if starting and not missing:
            readers = self.get_subscriptions_info_by_topic(odom)
            writers = self.get_publishers_info_by_topic(cmd)
            if self.odom_pub.get_subscription_count() < len(readers) or \
                    self.cmd_sub.get_publisher_count() < len(writers):
                missing.append(f'the match of every endpoint found on {odom} and {cmd}')
            elif not self._loop_closes({node_name(i) for i in readers},
                                       {node_name(i) for i in writers}, odom):
                missing.append(f'a path from {odom} to the publisher of {cmd} (a relay whose '
                               'output the controller reads)')
        return missing

    def _loop_closes(self, readers, writers, odom) -> bool:
        """Tell whether a writer of cmd_vel reads odom, or an Odometry topic that odom feeds."""
        if readers & writers:
            return True
        for name, types in self.get_topic_names_and_types():
            if name == odom or ODOMETRY_TYPE not in types:
                continue
            if {node_name(i) for i in self.get_publishers_info_by_topic(name)} & readers and \
                    {node_name(i) for i in self.get_subscriptions_info_by_topic(name)} & writers:
                return True
        return False

    def _offer(self):
        """Publish pose k and wait for its answer."""
        self.publish_odometry(self.k * self.h_ns)
        self.waiting = True
        self.sent_ns = steady_ns()

    def _step(self, v, omega):
        self.waiting = False
        self.pose = arc_step(self.pose, v, omega, self.h_ns / NS)
        self.command = (v, omega)
        self.k += 1
        self._answered()
        if self.n_steps and self.k >= self.n_steps:
            self.publish_odometry(self.k * self.h_ns)   # the closing pose, not waited for
            self._finish()
            return
        self._offer()

    def _finish(self):
        self.finished = True
        x, y, th = (float(a) for a in read_back(self.pose))
        kept = self.counts['kept_while_crowded']
        self.get_logger().info(
            f'run ended at t = {self.t_now:.6f} s after {self.k} steps: pose ({x:.6g} m, '
            f'{y:.6g} m, {math.degrees(th):.6g} deg); {self.counts["commands"]} commands, '
            f'{sum(self.rejected.values())} refused' +
            (f' ({kept} answers taken while {self.cmd_sub.topic_name} had another publisher, '
             "by the sequence numbers of the controller's writer)" if kept else ''))
        self.diagnose('OK', f'run ended after {self.k} steps', **self.summary())
        if self.on_finish is not None:
            self.on_finish(self)

    def _report_silence(self):
        now = steady_ns()
        silent = (now - self.sent_ns) / NS
        # The graph queries below cost: once a second while the loop is silent, not at
        # every watchdog tick.
        if silent <= self.params['peer_timeout'] or now - self.silence_checked_ns < NS:
            return
        self.silence_checked_ns = now
        missing = self._peers_missing(starting=False)
        if missing:
            text = 'missing ' + '; '.join(missing)
        else:
            names = publisher_names(self, self.cmd_sub.topic_name, Twist)
            text = (f'no answer on {self.cmd_sub.topic_name} to odometry {self.k} (t = '
                    f'{self.t_now:.6f} s) from {", ".join(names) or "anyone"}: a stalled peer')
            refused = sum(self.rejected.get(k, 0) for k in CROWD_COUNTS)
            if refused:
                # Without the count: the text is said once, and the count keeps moving.
                text += (' (Twists were refused while the topic had a second publisher: '
                         'the answer may have been among them, and sim mode cannot ask for '
                         'it again)')
        if text != self.missing:
            self.missing = text
            self.get_logger().error(f'sim loop at t = {self.t_now:.6f} s: {text}, silent for '
                                    f'{silent:.1f} s')
            self.diagnose('ERROR', f'missing peer: {text}', t=self.t_now, silent_for=silent)

    # -- wall mode --------------------------------------------------------------------
    def _tick(self):
        now = steady_ns()
        if self.last_tick_ns is None:
            self.last_tick_ns = now
            self.started = True
            self.get_logger().info(f'ticking every {self.h:g} s from {self.pose.tolist()}')
        else:
            dt_ns = now - self.last_tick_ns
            self.last_tick_ns = now
            if dt_ns > LATE_TICK * self.h_ns:
                self.counts['late_ticks'] += 1
            # Exact under the command chosen at the last tick, over the time that passed.
            self.pose = arc_step(self.pose, *self.command, dt_ns / NS)
            self.t_ns += dt_ns
            self.k += 1
        stale = self.held_ns is None or (now - self.held_ns) / NS > self.params['cmd_timeout']
        if stale and self.held_ns is not None:
            self.counts['stale_ticks'] += 1
        self.command = (0.0, 0.0) if stale else self.held
        self.publish_odometry(self.get_clock().now().nanoseconds)
        self._watch_wall(now)
        if self.n_steps and self.t_ns >= self.n_steps * self.h_ns:
            self.ticker.cancel()
            self._finish()

    def _watch_wall(self, now):
        if self.held_ns is None or self.missing:
            return
        silent = (now - self.held_ns) / NS
        if silent > self.params['peer_timeout']:
            names = publisher_names(self, self.cmd_sub.topic_name, Twist)
            self.missing = (f'no command on {self.cmd_sub.topic_name} for {silent:.1f} s '
                            f'(publishers: {", ".join(names) or "none"}); standing still')
            self.get_logger().error(f'wall loop at t = {self.t_now:.3f} s: {self.missing}')
            self.diagnose('ERROR', f'missing peer: {self.missing}', t=self.t_now)

    # -- reporting ---------------------------------------------------------------------
    def summary(self) -> dict:
        """Return the run so far: steps, time, pose (read back as odometry has it), counts."""
        return dict(mode=self.mode, steps=self.k, t=self.t_now, step=self.h,
                    pose=[float(a) for a in read_back(self.pose)], **self.counts,
                    rejected=dict(self.rejected))

    def _diagnostics(self):
        if self.missing or (self.finished and self.mode == 'sim'):
            return   # said as it happened; the ERROR stands until the peer answers
        what = 'running' if self.started and not self.finished else \
            'finished' if self.finished else 'waiting for the controller'
        self.diagnose('OK', f'{self.mode} {what}: t = {self.t_now:.3f} s', **self.summary())


def _whole_nanoseconds(value):
    if abs(value * NS - round(value * NS)) > 1e-6:
        return f'must be a whole number of nanoseconds (stamps are exact), got {value!r}'
    return None


def check_pose(value):
    """Refuse a pose parameter that is not three values [x, y, theta] (Spec check)."""
    if len(value) != 3:
        return f'needs three values [x, y, theta], got {len(value)}'
    return None


def main(args=None):
    # The publishers' sequence numbers (message info) tell the controller's answers from
    # a second publisher's Twists; rclpy's EventsExecutor cannot deliver them.
    os.environ.setdefault('DELAYSTAB_EXECUTOR', 'single')
    return run_node(RobotPlant, args)


if __name__ == '__main__':
    raise SystemExit(main())
