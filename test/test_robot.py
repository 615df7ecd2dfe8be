"""
The robot graph: the unicycle's nodes, its messages, its twin, and a robot of the test's own.

* Odometry and Twist conversions: the pose reads back as the twin reads it;
  malformed messages are refused with the reason.
* The sim-mode robot graph (robot_plant -> topic_relay on odom ->
  parking_controller) in one process (graph/parking.py) and as three OS
  processes equals the sampled twin (core.unicycle.simulate_parking_sampled)
  to 1e-12, from three poses inside the parking basin, with and without limits.
* A TEST ROBOT written here (a small rclpy node of its own: Twist in, Odometry
  out, wall clock, its own integration; not the package's plant) is parked by
  the package's topic_relay (wall mode, tau = 0.05 s on odom) and
  parking_controller, as processes, from three poses, at a goal that is not
  the origin, to within 1 cm and 2 degrees; the final pose is read from the
  test robot's own odom.
* Attacks, each from a process of its own: a forged second publisher on
  cmd_vel and NaN Twists during a sim run (refused, named, the poses still
  equal the twin), bad parameters (exit 2, one line), a killed controller (the
  plant reports it and stays up).

Every process runs on a domain id reserved for the test; every wait is a
bounded poll on a condition (matched endpoints, a message, a log line), never
a sleep that hopes.
"""
from __future__ import annotations

import contextlib
import math
from pathlib import Path
import signal
import subprocess
import sys
import time

from delaystab_ros.core.unicycle import (goal_error, Limits, ParkingLaw, read_back,
                                         simulate_parking_sampled, to_brockett)
from delaystab_ros.graph.parking import (load_robot_params, robot_params, run_parking, twin_of)
from delaystab_ros.graph.runner import reserved_domain_id
from delaystab_ros.ros.conversions import (MessageError, msg_to_command, msg_to_pose,
                                           odometry_msg, twist_msg)
from graph_helpers import new_context
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from redteam_graph import Graph, no_traceback, wait_for
import yaml

REPO = Path(__file__).resolve().parents[1]
ALPHA = 1.0
TAU = 0.05
GOAL = [0.5, -0.3, 0.5]
# Inside the parking basin |x3| < (alpha/2)(x1^2 + x2^2) with room to spare (ratios
# 0.22, 0.28, 0.37 of the bound; test_poses_are_inside_the_basin checks it).
POSES = [[1.03, 0.33, 1.1], [-0.4, -0.45, 0.0], [-0.23, -0.98, 0.8]]
POSITION_TOL, HEADING_TOL = 0.01, math.radians(2.0)
TOL = 1e-12
PLANT = 'delaystab_ros.nodes.robot_plant'
RELAY = 'delaystab_ros.nodes.topic_relay'
CONTROLLER = 'delaystab_ros.nodes.parking_controller'


# -- conversions ---------------------------------------------------------------------
def test_odometry_round_trip_reads_the_pose_as_the_twin_does():
    rng = np.random.default_rng(12)
    for pose in rng.uniform(-7.0, 7.0, size=(200, 3)):
        msg = odometry_msg(pose, (0.3, -0.2), 123_456_789_012)
        back, stamp = msg_to_pose(msg)
        assert stamp == 123_456_789_012
        assert np.array_equal(back, read_back(pose))      # bit for bit the twin's reading
        assert -math.pi < back[2] <= math.pi
    assert (msg.header.frame_id, msg.child_frame_id) == ('odom', 'base_link')
    assert (msg.twist.twist.linear.x, msg.twist.twist.angular.z) == (0.3, -0.2)
    q = msg.pose.pose.orientation
    assert q.x == q.y == 0.0 and q.z ** 2 + q.w ** 2 == pytest.approx(1.0, abs=1e-15)


def _odometry(**fields):
    msg = odometry_msg((1.0, 2.0, 0.5), (0.0, 0.0), 0)
    for path, value in fields.items():
        obj = msg
        *parents, last = path.split('__')
        for name in parents:
            obj = getattr(obj, name)
        setattr(obj, last, value)
    return msg


@pytest.mark.parametrize('fields, why', [
    ({'pose__pose__position__x': math.nan}, 'NaN or infinite'),
    ({'twist__twist__angular__z': math.inf}, 'NaN or infinite'),
    ({'pose__pose__orientation__w': 0.5}, 'not a unit quaternion'),
    ({'pose__pose__orientation__x': 0.3, 'pose__pose__orientation__w': math.sqrt(
        1.0 - 0.3 ** 2 - math.sin(0.25) ** 2)}, 'tilted by 34.9 deg'),
    ({'pose__pose__position__y': -2e6}, 'more than 1e\\+06 m'),
])
def test_malformed_odometry_is_refused_with_the_reason(fields, why):
    with pytest.raises(MessageError, match=why):
        msg_to_pose(_odometry(**fields))


def test_a_slightly_tilted_or_float32_orientation_still_gives_the_heading():
    # A base on a ramp: roll 2 deg about x, then the heading 0.5 rad about z.
    roll, yaw = math.radians(2.0), 0.5
    msg = _odometry()
    q = msg.pose.pose.orientation
    q.x = math.cos(yaw / 2) * math.sin(roll / 2)
    q.y = math.sin(yaw / 2) * math.sin(roll / 2)      # q = q_z(yaw) * q_x(roll)
    q.z = math.sin(yaw / 2) * math.cos(roll / 2)
    q.w = math.cos(yaw / 2) * math.cos(roll / 2)
    pose, _ = msg_to_pose(msg)
    assert pose[2] == pytest.approx(yaw, abs=1e-12)
    # Kept in float32 by a driver: off norm 1 by ~1e-7.
    msg = _odometry()
    q = msg.pose.pose.orientation
    q.z, q.w = (float(np.float32(a)) for a in (q.z, q.w))
    assert msg_to_pose(msg)[0][2] == pytest.approx(0.5, abs=1e-6)


def test_twist_conversions_and_their_refusals():
    assert msg_to_command(twist_msg(0.4, -1.5)) == (0.4, -1.5)
    for field, value, why in (('linear.x', math.nan, 'NaN'), ('angular.z', -math.inf, 'NaN'),
                              ('linear.y', 0.2, 'along x and turns about z only'),
                              ('angular.x', 0.1, 'along x and turns about z only')):
        msg = twist_msg(0.4, -1.5)
        part, name = field.split('.')
        setattr(getattr(msg, part), name, value)
        with pytest.raises(MessageError, match=why):
            msg_to_command(msg)


def test_poses_are_inside_the_basin():
    for pose in POSES:
        x1, x2, x3 = to_brockett(pose, GOAL)
        assert abs(x3) < 0.4 * (ALPHA / 2) * (x1 ** 2 + x2 ** 2), pose


# -- the sim-mode graph in one process equals the twin ---------------------------------
def park_errors(poses, goal=GOAL):
    e = goal_error(poses, goal)
    return np.hypot(e[..., 0], e[..., 1]), np.abs(e[..., 2])


@pytest.mark.graph
@pytest.mark.parametrize('pose', POSES)
def test_in_process_robot_graph_equals_the_twin(pose):
    params = robot_params(pose, GOAL, alpha=ALPHA, delay=TAU, step=0.01, duration=7.0)
    run = run_parking(params, check_twin=True)
    twin = twin_of(params)
    s = run.summary
    assert s['complete'] and s['steps'] == 700 and len(run.poses) == 701, s
    assert s['delay_steps'] == 5
    assert np.array_equal(run.t, twin.t)   # stamps k h to the nanosecond
    assert np.max(np.abs(run.poses - read_back(twin.poses))) <= TOL
    assert np.max(np.abs(run.commands - twin.commands)) <= TOL
    assert s['twin_max_pose_difference'] <= TOL and s['twin_max_command_difference'] <= TOL
    # The controller answered the pre-history (pose 0 for the first d + 1 answers) with one
    # Twist each, and refused nothing.
    assert s['controller']['repeated'] == 5 and s['controller']['rejected'] == {}
    assert s['plant']['rejected'] == {} and s['plant']['late_commands'] == 0
    # ... and it parked: the comparison had a moving robot to compare.
    assert s['parked'] and s['distance'] < POSITION_TOL and s['time_to_park'] < 6.0, s
    assert np.max(np.abs(run.commands[:, 0])) > 0.5


@pytest.mark.graph
def test_in_process_robot_graph_with_limits_and_a_fine_step_equals_the_twin():
    limits = {'v_max': 0.8, 'omega_max': 1.0, 'accel_max': 2.0, 'angular_accel_max': 3.0}
    params = robot_params(POSES[0], GOAL, alpha=2.0, delay=TAU, step=1e-3, duration=2.0,
                          **limits)
    run = run_parking(params)
    twin = simulate_parking_sampled(POSES[0], ParkingLaw(2.0, GOAL, limits=Limits(**limits)),
                                    TAU, 2.0, 1e-3)
    assert len(run.poses) == 2001 and run.summary['delay_steps'] == 50
    assert np.max(np.abs(run.poses - read_back(twin.poses))) <= TOL
    assert np.max(np.abs(run.commands - twin.commands)) <= TOL
    # The limits bit: |v| reached v_max and the first changes were acceleration-limited.
    v = run.commands[:, 0]
    assert np.max(np.abs(v)) == pytest.approx(0.8, abs=1e-12)
    assert np.max(np.abs(np.diff(v))) <= 2.0 * 1e-3 + 1e-12
    unlimited = simulate_parking_sampled(POSES[0], ParkingLaw(2.0, GOAL), TAU, 2.0, 1e-3)
    assert np.max(np.abs(unlimited.poses - twin.poses)) > 1e-2


@pytest.mark.graph
def test_config_robot_yaml_parks_the_robot():
    params = load_robot_params(REPO / 'config' / 'robot.yaml')
    assert params['plant']['mode'] == 'sim' and params['topic_relay']['delay'] == TAU
    params['plant']['duration'] = 8.0
    run = run_parking(params, check_twin=True)
    s = run.summary
    assert s['twin_max_pose_difference'] <= TOL, s
    assert s['parked'] and s['goal_pose'] != [0.0, 0.0, 0.0], s


@pytest.mark.graph
def test_parameters_are_refused_at_runtime_with_the_reason_and_kept():
    from delaystab_ros.nodes.parking_controller import ParkingController
    from delaystab_ros.nodes.robot_plant import RobotPlant
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        node = ParkingController(context=ctx)
        stack.callback(node.destroy_node)
        for name, value, why in (('alpha', 0.0, 'must be > 0'), ('alpha', math.nan, 'alpha'),
                                 ('goal_pose', [1.0, 2.0], 'three values'),
                                 ('v_max', -1.0, 'v_max'), ('order', 'sideways', 'one of')):
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and why in result.reason, (name, result.reason)
        assert node.law.alpha == 1.0 and node.law.goal.tolist() == [0.0, 0.0, 0.0]
        assert node.set_parameters([Parameter('goal_pose', value=GOAL)])[0].successful
        assert node.law.goal.tolist() == GOAL
        plant = RobotPlant(context=ctx)
        stack.callback(plant.destroy_node)
        result = plant.set_parameters([Parameter('initial_pose', value=[0.0, 0.0, 0.0])])[0]
        assert not result.successful and 'read-only' in result.reason


@pytest.mark.graph
def test_wall_mode_robot_plant_parks_and_stops_when_its_commands_go_stale():
    """The package's plant on the steady clock, with the relay and controller in wall mode."""
    from delaystab_ros.nodes.parking_controller import ParkingController
    from delaystab_ros.nodes.robot_plant import RobotPlant
    from delaystab_ros.nodes.topic_relay import TopicRelay
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        plant = RobotPlant(context=ctx, message_info=True, parameter_overrides=[
            Parameter('mode', value='wall'), Parameter('initial_pose', value=POSES[0]),
            Parameter('duration', value=0.0), Parameter('cmd_timeout', value=0.2),
            Parameter('peer_timeout', value=0.5)])
        relay = TopicRelay(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in {
                'input_topic': 'odom', 'output_topic': 'odom_delayed', 'mode': 'wall',
                'delay': TAU}.items()])
        controller = ParkingController(context=ctx, cli_args=[
            '--ros-args', '-r', 'odom:=odom_delayed', '-p', f'goal_pose:={GOAL}'])
        ex = SingleThreadedExecutor(context=ctx)
        stack.callback(ex.shutdown)
        for node in (plant, relay, controller):
            stack.callback(node.destroy_node)
            ex.add_node(node)

        def spin_until(cond, seconds):
            deadline = time.monotonic() + seconds
            while not cond():
                assert time.monotonic() < deadline, plant.summary()
                ex.spin_once(timeout_sec=0.05)

        spin_until(lambda: controller.parked and plant.t_now > 2.0, 30.0)
        d, h = park_errors(read_back(plant.pose))
        assert d < POSITION_TOL and h < HEADING_TOL
        # The controller goes: its last command is held for cmd_timeout, then zero.
        ex.remove_node(controller)
        controller.destroy_node()
        stale = plant.counts['stale_ticks']
        spin_until(lambda: plant.counts['stale_ticks'] > stale + 20, 10.0)
        still = plant.pose.copy()
        spin_until(lambda: plant.counts['stale_ticks'] > stale + 40, 10.0)
        assert np.array_equal(plant.pose, still) and plant.command == (0.0, 0.0)
        spin_until(lambda: plant.missing is not None, 10.0)
        assert 'no command on /cmd_vel' in plant.missing
        assert plant.counts['commands'] > 100 and plant.rejected == {}


# -- processes ------------------------------------------------------------------------
class RobotGraph(Graph):
    """The nodes as `python -m` processes (the tree's Graph: logs, stop, attackers)."""

    def start_module(self, label, module, *args):
        log = self.tmp / f'{label}.log'
        self.logs[label] = log
        with open(log, 'w') as f:
            self.procs[label] = subprocess.Popen(
                [sys.executable, '-m', module, '--ros-args', '--params-file', str(self.params),
                 *args], cwd=self.tmp, env=self.env, stdin=subprocess.DEVNULL, stdout=f,
                stderr=subprocess.STDOUT, start_new_session=True)

    def start_script(self, label, script, *args):
        """Run ``script`` (Python text) as process ``label`` with ``args``."""
        log = self.tmp / f'{label}.log'
        self.logs[label] = log
        with open(log, 'w') as f:
            self.procs[label] = subprocess.Popen(
                [sys.executable, '-c', script, *map(str, args)], cwd=self.tmp, env=self.env,
                stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                start_new_session=True)

    def start_loop(self, plant=True):
        """Relay, controller (reading the relay's output) and the package's plant."""
        self.start_module('topic_relay', RELAY)
        self.start_module('parking_controller', CONTROLLER, '-r', 'odom:=odom_delayed')
        if plant:
            self.start_module('plant', PLANT)

    def assert_alive(self, *labels):
        dead = {n: self.procs[n].poll() for n in labels if not self.alive(n)}
        assert not dead, f'died: {dead}\n' + '\n'.join(self.log(n)[-2000:] for n in dead)


def write_robot_params(path: Path, plant=None, relay=None, controller=None) -> Path:
    params = {
        'topic_relay': {'ros__parameters': {'input_topic': 'odom', 'output_topic': 'odom_delayed',
                                            'type': 'nav_msgs/msg/Odometry', 'mode': 'sim',
                                            'delay': TAU, **(relay or {})}},
        'parking_controller': {'ros__parameters': {'alpha': ALPHA, 'goal_pose': GOAL,
                                                   **(controller or {})}},
    }
    if plant is not None:
        params['plant'] = {'ros__parameters': plant}
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


class Listener:
    """The test's own reader of odom (and cmd_vel), on the graph's domain."""

    def __init__(self, stack, domain):
        ctx = new_context(stack, domain)
        from rclpy.node import Node
        self.node = Node('test_listener', context=ctx)
        stack.callback(self.node.destroy_node)
        self.ex = SingleThreadedExecutor(context=ctx)
        stack.callback(self.ex.shutdown)
        self.ex.add_node(self.node)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.odometry = []      # (stamp ns, x, y, theta, v, omega), decoded here
        self.sub = self.node.create_subscription(Odometry, 'odom', self._on_odom, qos)

    def _on_odom(self, msg):
        p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
        stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        theta = 2.0 * math.atan2(q.z, q.w)   # the test's own reading, not the package's
        self.odometry.append((stamp, p.x, p.y, theta, t.linear.x, t.angular.z))

    def spin_until(self, cond, seconds, what, graph=None):
        deadline = time.monotonic() + seconds
        while not cond():
            if graph is not None:
                dead = [n for n, p in graph.procs.items()
                        if p.poll() is not None and n != 'intruder']   # it leaves when done
                if dead:
                    pytest.fail(f'{dead} exited while waiting for {what}\n' +
                                '\n'.join(graph.log(n)[-2000:] for n in dead))
            if time.monotonic() > deadline:
                report = '' if graph is None else '\n'.join(
                    f'--- {n}\n{graph.log(n)[-1500:]}' for n in graph.logs)
                what = what() if callable(what) else what
                pytest.fail(f'no {what} within {seconds} s\n{report}')
            self.ex.spin_once(timeout_sec=0.05)

    def describe(self) -> str:
        """Say how many poses were taken, and the first and last stamps."""
        if not self.odometry:
            return ('no odometry; matched publishers %d; graph %s' % (
                self.sub.get_publisher_count(), self.node.get_topic_names_and_types()))
        stamps = [o[0] / 1e9 for o in self.odometry]
        return f'{len(stamps)} poses, stamps {stamps[:3]} .. {stamps[-3:]}'

    def poses(self):
        a = np.array(self.odometry, dtype=float).reshape(-1, 6)
        return a[:, 0].astype(np.int64), a[:, 1:4], a[:, 4:6]


# The test robot: an rclpy node of its own, nothing from the package.  Twist in,
# Odometry out every PERIOD of wall time, the midpoint rule over the elapsed time, a
# command older than TIMEOUT replaced by zero (a base whose driver went quiet stops).
TEST_ROBOT = r"""
import math, sys, time
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

PERIOD, TIMEOUT = 0.02, 0.5
x, y, th = (float(a) for a in sys.argv[1:4])
rclpy.init()
node = Node('test_robot')
cmd = [0.0, 0.0, None]


def on_cmd(msg):
    if math.isfinite(msg.linear.x) and math.isfinite(msg.angular.z):
        cmd[:] = [msg.linear.x, msg.angular.z, time.monotonic()]


node.create_subscription(Twist, 'cmd_vel', on_cmd, 10)
pub = node.create_publisher(Odometry, 'odom', 10)
last = [time.monotonic()]


def tick():
    global x, y, th
    now = time.monotonic()
    dt, last[0] = now - last[0], now
    fresh = cmd[2] is not None and now - cmd[2] <= TIMEOUT
    v, w = (cmd[0], cmd[1]) if fresh else (0.0, 0.0)
    mid = th + 0.5 * w * dt
    x, y, th = x + v * dt * math.cos(mid), y + v * dt * math.sin(mid), th + w * dt
    msg = Odometry()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(th / 2), math.cos(th / 2)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, w
    pub.publish(msg)


node.create_timer(PERIOD, tick)
print('test robot up', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    rclpy.try_shutdown()
"""

PARK_TIMEOUT = 40.0   # s of wall time for the loop to close and the robot to park
HOLD = 1.0            # s the robot must stay within the tolerances


def parked_for(listener, hold=HOLD):
    """Stamp [ns] from which the robot has stayed parked for ``hold`` s, or None."""
    if not listener.odometry:
        return None
    stamps, poses, _ = listener.poses()
    d, h = park_errors(poses)
    outside = np.flatnonzero((d > POSITION_TOL) | (h > HEADING_TOL))
    first = 0 if not outside.size else outside[-1] + 1
    if first >= len(stamps) or (stamps[-1] - stamps[first]) / 1e9 < hold:
        return None
    return int(stamps[first])


@pytest.mark.graph
@pytest.mark.parametrize('pose', POSES)
def test_a_robot_of_its_own_is_parked_through_the_wall_mode_relay(tmp_path, pose):
    params = write_robot_params(tmp_path / 'robot.yaml', relay={'mode': 'wall'})
    with contextlib.ExitStack() as stack:
        domain = stack.enter_context(reserved_domain_id())
        graph = stack.enter_context(RobotGraph(domain, tmp_path, params))
        listener = Listener(stack, domain)
        graph.start_script('test_robot', TEST_ROBOT, *pose)
        # The loop starts once this test reads the robot standing at its initial pose.
        listener.spin_until(lambda: listener.odometry, 30, 'odometry of the test robot', graph)
        graph.start_loop(plant=False)
        listener.spin_until(lambda: parked_for(listener), PARK_TIMEOUT, 'a parked robot', graph)
        graph.assert_alive('test_robot', 'topic_relay', 'parking_controller')
        codes = graph.stop('parking_controller', 'topic_relay')
        logs = {n: graph.log(n) for n in ('parking_controller', 'topic_relay')}
    stamps, poses, twists = listener.poses()
    assert np.allclose(poses[0], pose, atol=1e-12) and not np.any(twists[0])
    d, h = park_errors(poses)
    assert d[-1] < POSITION_TOL and h[-1] < HEADING_TOL, (poses[-1], d[-1], h[-1])
    assert np.hypot(*(np.array(pose[:2]) - GOAL[:2])) > 0.5   # it did travel
    moving = np.flatnonzero(np.any(twists != 0.0, axis=1))
    time_to_park = (parked_for(listener) - stamps[moving[0]]) / 1e9
    print(f'pose {pose}: parked {d[-1] * 100:.3f} cm and {math.degrees(h[-1]):.3f} deg from '
          f'the goal, {time_to_park:.2f} s after the first command')
    assert 0.0 < time_to_park < 10.0
    assert codes == {'parking_controller': 0, 'topic_relay': 0}, codes
    assert 'parked at t =' in logs['parking_controller']
    for text in logs.values():
        assert no_traceback(text), text[-3000:]


# -- the package's robot plant as processes (sim mode) equals the twin -----------------
SIM_DURATION = 6.0
SIM_STEP = 0.01


def sim_plant_params(duration=SIM_DURATION, **extra):
    return {'system': 'unicycle', 'mode': 'sim', 'step': SIM_STEP, 'duration': duration,
            'initial_pose': POSES[1], **extra}


def recorded_equals_twin(listener, duration=SIM_DURATION):
    stamps, poses, twists = listener.poses()
    n = int(round(duration / SIM_STEP))
    assert len(stamps) == n + 1, f'{len(stamps)} poses recorded, expected {n + 1}'
    assert np.array_equal(stamps, np.arange(n + 1) * int(SIM_STEP * 1e9))
    twin = simulate_parking_sampled(POSES[1], ParkingLaw(ALPHA, GOAL), TAU, duration, SIM_STEP)
    diff = poses - read_back(twin.poses)
    diff[:, 2] = np.remainder(diff[:, 2] + math.pi, 2 * math.pi) - math.pi   # headings mod 2 pi
    pose_diff = np.max(np.abs(diff))
    command_diff = np.max(np.abs(twists[1:] - twin.commands))
    assert pose_diff <= TOL and command_diff <= TOL, (pose_diff, command_diff)
    return pose_diff


def start_plant_first(graph, listener):
    """
    Start the plant, and the loop once the listener reads its odom.

    The plant starts its run when the loop's endpoints and every reader it has
    found are matched; a reader it has not found yet (discovery is slow on a busy
    machine) would miss the first poses, so the test's own is found first.
    """
    graph.start_module('plant', PLANT)
    listener.spin_until(lambda: listener.sub.get_publisher_count() >= 1, 60,
                        'the plant matched to the listener', graph)
    graph.start_loop(plant=False)


def sim_run(tmp_path, plant_extra=None, attack=None, duration=SIM_DURATION, ready='intruder up'):
    """Run the three processes (and an attacker) to the end; return listener, graph logs."""
    params = write_robot_params(tmp_path / 'robot.yaml',
                                plant=sim_plant_params(duration, **(plant_extra or {})))
    n = int(round(duration / SIM_STEP))
    with contextlib.ExitStack() as stack:
        domain = stack.enter_context(reserved_domain_id())
        graph = stack.enter_context(RobotGraph(domain, tmp_path, params))
        listener = Listener(stack, domain)
        if attack is not None:
            graph.attack('intruder', attack)
            # Its readers exist before the plant does: the plant's start waits for every
            # reader it has found to match, so the attacker sees the run from its start.
            wait_for(lambda: ready in graph.log('intruder'), 30, 'the intruder')
        start_plant_first(graph, listener)
        listener.spin_until(lambda: len(listener.odometry) >= n + 1, 90,
                            lambda: f'whole run (got {listener.describe()})', graph)
        listener.spin_until(lambda: 'run ended' in graph.log('plant'), 10, 'the end line')
        graph.assert_alive('plant', 'topic_relay', 'parking_controller')
        if attack is not None:
            wait_for(lambda: graph.procs['intruder'].poll() is not None, 30, 'the intruder')
        codes = graph.stop('plant', 'parking_controller', 'topic_relay')
        logs = {n: graph.log(n) for n in graph.logs}
    assert codes == {'plant': 0, 'parking_controller': 0, 'topic_relay': 0}, (codes, logs)
    for name in ('plant', 'parking_controller', 'topic_relay'):
        assert no_traceback(logs[name]), logs[name][-3000:]
    return listener, logs


@pytest.mark.graph
def test_robot_plant_processes_equal_the_twin(tmp_path):
    listener, logs = sim_run(tmp_path)
    print(f'processes vs twin: largest difference {recorded_equals_twin(listener):.3g}')
    assert ', 0 refused' in logs['plant'], logs['plant'][-2000:]


# A forger on cmd_vel during the sim run: it waits until the run is 2 s in (by the
# plant's own stamps), then sends Twists that would drive the robot away, NaN ones and a
# sideways one, and leaves.
FORGER = """
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
stamps = []
node.create_subscription(Odometry, 'odom', lambda m: stamps.append(m.header.stamp.sec), 100)
print('listening', flush=True)
while not stamps or stamps[-1] < 2:
    spin(0.01)
pub = node.create_publisher(Twist, 'cmd_vel', 10)
assert matched(pub)
bad = []
for i in range(20):
    msg = Twist()
    msg.linear.x, msg.angular.z = 3.0, -2.0
    bad.append(msg)
for i in range(5):
    msg = Twist()
    msg.linear.x = float('nan')
    bad.append(msg)
msg = Twist()
msg.linear.y = 1.0
bad.append(msg)
for msg in bad:
    pub.publish(msg)
    spin(0.005)
print('forged', len(bad), 'while the run was at', stamps[-1], 's', flush=True)
spin(1.0)   # long enough for the plant to learn this node's name and say it
"""


@pytest.mark.graph
def test_a_forged_publisher_and_nan_twists_change_nothing_of_a_sim_run(tmp_path):
    # 40 s of sim time are ~6 s of wall time: the forger acts within the run even if its
    # reader of odom matched late (a busy machine).
    listener, logs = sim_run(tmp_path, attack=FORGER, duration=40.0, ready='listening')
    recorded_equals_twin(listener, 40.0)
    plant = logs['plant']
    assert 'forged 26 while the run was at' in logs['intruder'], logs['intruder']
    stamp = int(logs['intruder'].split('while the run was at ')[1].split()[0])
    assert 2 <= stamp < 40, 'the forger did not act during the run'
    # Named, with every publisher; refused; the NaN and sideways ones with their reasons.
    assert '/cmd_vel has 2 live publishers' in plant and '/intruder' in plant and \
        '/parking_controller' in plant, plant[-3000:]
    assert 'rejected cmd_vel: twist contains NaN or infinite values' in plant
    assert 'along x and turns about z only' in plant
    refused = int(plant.split(' commands, ')[1].split(' refused')[0])
    assert refused >= 20, plant[-2000:]   # the 20 forged ones at least; also what was crowded
    assert '/cmd_vel has one publisher again' in plant
    # The controller's answers that came while the forger was there were told apart from
    # the forged Twists (by the sequence numbers of its writer), so the loop went on.
    assert int(plant.split(' refused (')[1].split(' answers taken')[0]) > 0, plant[-2000:]


@pytest.mark.graph
def test_a_killed_controller_is_reported_and_the_plant_stays_up(tmp_path):
    params = write_robot_params(tmp_path / 'robot.yaml',
                                plant=sim_plant_params(0.0, peer_timeout=0.5))
    with contextlib.ExitStack() as stack:
        domain = stack.enter_context(reserved_domain_id())
        graph = stack.enter_context(RobotGraph(domain, tmp_path, params))
        listener = Listener(stack, domain)
        start_plant_first(graph, listener)
        listener.spin_until(lambda: len(listener.odometry) >= 200, 60, '200 poses', graph)
        graph.procs['parking_controller'].send_signal(signal.SIGKILL)
        graph.procs['parking_controller'].wait(timeout=10)
        graph.procs.pop('parking_controller')

        def reported():
            # At peer_timeout: no answer from /parking_controller; once its liveliness has
            # lapsed (about a second after the kill): the controller is missing.
            return any('sim loop at t = ' in line and 'ERROR' in line and (
                'missing the controller publishing on /cmd_vel' in line or
                'no answer on /cmd_vel' in line and '/parking_controller' in line)
                for line in graph.log('plant').splitlines())

        listener.spin_until(reported, 20, 'the plant reporting the controller', graph)
        graph.assert_alive('plant', 'topic_relay')
        codes = graph.stop('plant', 'topic_relay')
        plant = graph.log('plant')
    assert codes == {'plant': 0, 'topic_relay': 0}, (codes, plant[-2000:])
    assert no_traceback(plant), plant[-3000:]


@pytest.mark.graph
@pytest.mark.parametrize('module, args, names', [
    (PLANT, ['-p', 'step:=0.0'], ['step', '[1e-06, 1.0]']),
    (PLANT, ['-p', 'initial_pose:=[1.0, 2.0]'], ['initial_pose', 'three values']),
    (PLANT, ['-p', 'mode:=fast'], ['mode', "['sim', 'wall']"]),
    (PLANT, ['-p', 'plant:intial_pose:=[0.0, 0.0, 0.0]'], ['intial_pose', 'initial_pose']),
    (CONTROLLER, ['-p', 'alpha:=0.0'], ['alpha', 'must be > 0']),
    (CONTROLLER, ['-p', 'goal_pose:=[0.0, .nan, 0.0]'], ['goal_pose', 'nan']),
    (CONTROLLER, ['-p', 'accel_max:=-1.0'], ['accel_max', '[0.0, 1000000.0]']),
])
def test_a_bad_parameter_stops_a_node_with_one_line(tmp_path, module, args, names):
    with reserved_domain_id() as domain:
        env = Graph(domain, tmp_path, tmp_path / 'none.yaml').env
        proc = subprocess.run([sys.executable, '-m', module, '--ros-args', *args], cwd=tmp_path,
                              env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith('[')]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr[-2000:]
    for name in names:
        assert name in lines[0], (name, lines[0])


def test_plant_runs_the_robot_plant_for_system_unicycle_under_a_namespace_too(tmp_path):
    from delaystab_ros.nodes.plant import is_robot
    path = tmp_path / 'ns.yaml'
    path.write_text('/r1/plant:\n  ros__parameters:\n    system: unicycle\n')
    assert is_robot(['plant', '--ros-args', '-p', 'system:=unicycle'])
    assert is_robot(['plant', '--ros-args', '-r', '__ns:=/r1', '--params-file', str(path)])
    # The same file for another namespace, or another node name, is not the robot's.
    assert not is_robot(['plant', '--ros-args', '-r', '__ns:=/r2', '--params-file', str(path)])
    assert not is_robot(['plant', '--ros-args', '-r', '__ns:=/r1', '-r', '__node:=base',
                         '--params-file', str(path)])
    assert not is_robot(['plant', '--ros-args', '-p', 'system:=planar'])
