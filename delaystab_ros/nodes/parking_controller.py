"""
parking_controller: parks a differential-drive robot at a goal pose with the Brockett law.

It answers every ``nav_msgs/Odometry`` on ``odom`` at once with one
``geometry_msgs/Twist`` on ``cmd_vel``: :meth:`core.unicycle.ParkingLaw.command`
on the pose it was sent (the law of the package's planar system on the pose's
Brockett coordinates in the goal frame, mapped back to (v, omega) with the q
of that same pose), then the optional speed and acceleration limits (0 = off).
It knows nothing of a delay: in the robot graph a topic_relay sits between the
robot's odom and this node (remap ``odom`` to the relay's output).

The acceleration limits need the time between two commands: it is the time
between the stamps of the two poses they answer (the robot's sampling step).
An odometry stamped and posed like the one before (the relay's constant
pre-history repeats the first pose) is answered with the same Twist again,
which is also what the law with the limits gives; one stamped at or before
the first pose of the stream starts a new stream (a restarted robot: the
limits start afresh); one older than the last but after the first is out of
order and is not answered (a newer pose has been).  The sampled twin
(:func:`core.unicycle.simulate_parking_sampled`) does the same arithmetic.

Diagnostics (every second): distance and heading error to the goal, ``parked``
once within ``position_tolerance`` and ``heading_tolerance``, the parameters.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node

from .robot_plant import check_pose
from ..core.feedback import ORDERS
from ..core.unicycle import goal_error, Limits, ParkingLaw
from ..ros import topics
from ..ros.common import destroyed_on_error, GraphMember, run_node
from ..ros.conversions import MessageError, msg_to_pose, NS, POSE_BOUND, twist_msg
from ..ros.parameters import ParameterSet, Spec

ODOM, CMD_VEL = 'odom', 'cmd_vel'   # relative: namespaced and remapped the usual way
LIMITS = ('v_max', 'omega_max', 'accel_max', 'angular_accel_max')
LIMIT_UNITS = {'v_max': '|v| [m/s]', 'omega_max': '|omega| [rad/s]',
               'accel_max': 'the change of v per second [m/s^2]',
               'angular_accel_max': 'the change of omega per second [rad/s^2]'}
DIAGNOSTICS_PERIOD_S = 1.0


class Answer(NamedTuple):
    """The last odometry answered: its stamp, pose and the command sent for it."""

    stamp_ns: int
    pose: np.ndarray
    command: tuple


class ParkingController(GraphMember, Node):
    """The parking controller node; see the module docstring for what it does."""

    def __init__(self, **kwargs):
        super().__init__('parking_controller', **kwargs)
        with destroyed_on_error(self):
            self._init_member()
            self.params = ParameterSet(self, [
                Spec('alpha', 'double', 1.0,
                     'gain alpha of the switching term (> 0: the law parks only then)',
                     range=(0.0, 100.0), check=_positive),
                Spec('order', 'string', 'consistent',
                     "the law's order (printed: the law with -alpha)", choices=ORDERS),
                Spec('goal_pose', 'double_array', [0.0, 0.0, 0.0],
                     'goal pose [x, y, theta] in the odometry frame [m, m, rad]',
                     range=(-POSE_BOUND, POSE_BOUND), max_len=3, check=check_pose),
                *[Spec(name, 'double', 0.0, f'limit on {LIMIT_UNITS[name]}; 0: no limit',
                       range=(0.0, 1e6)) for name in LIMITS],
                Spec('position_tolerance', 'double', 0.01,
                     'parked within this distance of the goal [m]', range=(0.0, 1e6)),
                Spec('heading_tolerance', 'double', math.radians(2.0),
                     'parked within this heading error [rad] (default 2 degrees)',
                     range=(0.0, math.pi)),
            ], on_change=self._on_param)
            self.values = {name: self.params[name] for name in self.params.specs}
            self.law = self.make_law(self.values)
            self.sub = self.subscribe(Odometry, ODOM, self._on_odom, topics.DATA_QOS,
                                      sole_source=True)
            self.pub = self.data_publisher(Twist, CMD_VEL)
            self.twist = Twist()
            self.first_ns: Optional[int] = None   # stamp of the stream's first pose
            self.last: Optional[Answer] = None
            self.answered = self.repeated = self.restarts = 0
            self.error = None          # (distance, heading error) of the last pose
            self.parked = False
            self.parked_at = None      # stamp [s] the robot last came within the tolerances
            self.watch_types()
            self.wall_timer(DIAGNOSTICS_PERIOD_S, self._diagnostics)
            self.get_logger().info(f'parking at {self._goal_text()} with {self._law_text()}; '
                                   f'{self.sub.topic_name} -> {self.pub.topic_name}')

    # -- parameters ---------------------------------------------------------------
    @staticmethod
    def make_law(values):
        """Return the ParkingLaw of the parameter values ``values`` (every one given)."""
        return ParkingLaw(values['alpha'], list(values['goal_pose']), values['order'],
                          Limits(*(values[name] for name in LIMITS)))

    def _on_param(self, name, value):
        # Called for each value of a set once all passed: the law is built from them all.
        self.values[name] = list(value) if name == 'goal_pose' else value
        self.law = self.make_law(self.values)
        self.get_logger().info(f'{name} = {self.values[name]!r}: from the next odometry on')
        return None

    def _goal_text(self):
        x, y, th = self.law.goal
        return f'({x:g} m, {y:g} m, {math.degrees(th):g} deg)'

    def _law_text(self):
        on = {k: v for k, v in self.law.limits.as_dict().items() if v > 0}
        limits = ', '.join(f'{k} {v:g}' for k, v in on.items()) or 'no limits'
        return f'alpha {self.law.alpha:g}, order {self.law.order}, {limits}'

    # -- the loop -------------------------------------------------------------------
    def _on_odom(self, msg):
        if not self.sole_source(self.sub):
            return
        try:
            pose, stamp = msg_to_pose(msg)
        except MessageError as exc:
            self.reject('odometry', str(exc))
            return
        command = self._command(pose, stamp)
        if command is None:
            return
        self.pub.publish(twist_msg(*command, out=self.twist))
        self.answered += 1
        self.last = Answer(stamp, pose, command)
        self._track(pose, stamp)

    def _command(self, pose, stamp):
        """Return the command for ``pose`` stamped ``stamp`` [ns], or None (refused)."""
        last = self.last
        if last is not None and stamp == last.stamp_ns:
            if np.array_equal(pose, last.pose):
                self.repeated += 1
                return last.command   # the pre-history, or the same pose offered again
            self.reject('odometry', f'stamp {stamp / NS:.9f} s is that of the previous pose '
                                    f'with another pose {pose.tolist()} (was '
                                    f'{last.pose.tolist()})')
            return None
        previous = step = None
        if last is None or stamp <= self.first_ns:
            if last is not None:
                self.restarts += 1
                self.get_logger().info(f'odometry stamped {stamp / NS:.9f} s, at or before the '
                                       'first one: a new stream (the robot restarted?); the '
                                       'acceleration limits start afresh')
            self.first_ns = stamp
        elif stamp < last.stamp_ns:
            self.reject('odometry', f'stamp {stamp / NS:.9f} s is before the last one '
                                    f'answered ({last.stamp_ns / NS:.9f} s): out of order')
            return None
        else:
            previous, step = last.command, (stamp - last.stamp_ns) / NS
        with np.errstate(over='ignore', invalid='ignore'):
            v, omega = self.law.command(pose, previous, step)
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.reject('odometry', f'the law gives no finite command for the pose '
                                    f'{pose.tolist()} (v = {float(v)!r}, omega = '
                                    f'{float(omega)!r})')
            return None
        return float(v), float(omega)

    # -- how close it is ---------------------------------------------------------------
    def _track(self, pose, stamp):
        ex, ey, eth = (float(a) for a in goal_error(pose, self.law.goal))
        distance, heading = math.hypot(ex, ey), abs(eth)
        self.error = (distance, heading)
        parked = distance <= self.values['position_tolerance'] and \
            heading <= self.values['heading_tolerance']
        if parked != self.parked:
            self.parked = parked
            t = stamp / NS
            if parked:
                self.parked_at = t
                self.get_logger().info(f'parked at t = {t:.3f} s: {distance:.4g} m and '
                                       f'{math.degrees(heading):.3g} deg from the goal')
            else:
                self.get_logger().info(f'left the goal at t = {t:.3f} s: {distance:.4g} m and '
                                       f'{math.degrees(heading):.3g} deg from it')

    def _diagnostics(self):
        values = dict(alpha=self.law.alpha, order=self.law.order,
                      goal_pose=self.law.goal.tolist(), **self.law.limits.as_dict(),
                      position_tolerance=self.values['position_tolerance'],
                      heading_tolerance=self.values['heading_tolerance'],
                      answered=self.answered, repeated=self.repeated, restarts=self.restarts,
                      rejected=sum(self.rejected.values()))
        crowded = self._crowded.get(self.sub.topic_name)
        if crowded is not None:
            # Nothing on the topic is used while so: not 'parked', whatever it was.
            self.diagnose('ERROR', crowded[0], **values)
            return
        if self.error is None:
            self.diagnose('OK', f'waiting for odometry on {self.sub.topic_name}', **values)
            return
        distance, heading = self.error
        values.update(distance=distance, heading_error=heading, parked=self.parked)
        if self.parked:
            text = f'parked ({distance:.3g} m, {math.degrees(heading):.3g} deg from the goal)'
        else:
            text = f'parking: {distance:.3g} m and {math.degrees(heading):.3g} deg from the goal'
        self.diagnose('OK', text, **values)


def _positive(value):
    return None if value > 0 else 'must be > 0 (the law parks only for alpha > 0)'


def main(args=None):
    return run_node(ParkingController, args)


if __name__ == '__main__':
    raise SystemExit(main())
