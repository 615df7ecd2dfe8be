"""
The robot graph in one process: robot plant -> topic relay on odom -> parking controller.

:func:`run_parking` builds the three nodes of the sim-mode robot graph and a
recorder in one rclpy Context on a reserved DDS domain id (as
:mod:`.runner` does for the Brockett graph), spins them on one executor until
the plant's run is over and the recorder has the closing pose, and returns
what the recorder took off the wire: every pose as a reader of ``odom`` gets
it (:func:`ros.conversions.msg_to_pose`), the command applied over each step
(the twist of the next odometry), and a JSON-able summary.  The run is
deterministic: its poses equal the sampled twin
(:func:`core.unicycle.simulate_parking_sampled`) on the controller's law, the
relay's delay and the plant's step (``check_twin`` puts the largest difference
in the summary; the robot's own ``v_max``/``omega_max`` are not in the twin).

The executor is rclpy's SingleThreadedExecutor: the robot plant takes the
controller's DDS sequence numbers with each Twist (``nodes.robot_plant``),
which EventsExecutor cannot deliver.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
import math
import time

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from .runner import reserve_domain_id, RunError
from .scenario import load_params_file
from ..core.unicycle import delay_steps_ns, goal_error, read_back, simulate_parking_sampled
from ..nodes import robot_node_classes
from ..nodes.parking_controller import ParkingController
from ..nodes.robot_plant import CMD_VEL, ODOM, RobotPlant
from ..nodes.topic_relay import TopicRelay
from ..record.jsonfile import to_jsonable
from ..ros import topics
from ..ros.conversions import MessageError, msg_to_command, msg_to_pose, NS
from ..ros.parameters import node_specs

DELAYED_ODOM = 'odom_delayed'   # the relay's output: the controller's odom, remapped
ROBOT_NODES = robot_node_classes()   # {node name: class}, the nodes package's one list
RELAY_DEFAULTS = {'input_topic': ODOM, 'output_topic': DELAYED_ODOM,
                  'type': 'nav_msgs/msg/Odometry', 'mode': 'sim'}
CLOSING_WAIT_S = 5.0   # after the plant's end: the longest wait for the closing pose


def robot_params(initial_pose, goal_pose=(0.0, 0.0, 0.0), *, alpha=1.0, delay=0.05,
                 step=0.01, duration=20.0, order='consistent', **limits) -> dict:
    """Return the ``{node: {parameter: value}}`` of one sim-mode robot run."""
    return {
        'plant': {'initial_pose': [float(a) for a in initial_pose], 'step': float(step),
                  'duration': float(duration)},
        'topic_relay': {'delay': float(delay), 'max_delay': max(1.0, float(delay))},
        'parking_controller': {'alpha': float(alpha), 'order': order,
                               'goal_pose': [float(a) for a in goal_pose],
                               **{k: float(v) for k, v in limits.items()}},
    }


def load_robot_params(path) -> dict:
    """
    Read the robot graph's ``{node: {parameter: value}}`` from a params file, as rcl would.

    Every entry must reach one of the three nodes (root namespace) and every
    parameter must be one a node it reaches declares (``/**`` ones only go to
    the nodes that declare them); otherwise ParamsFileError names the file, the
    entry and the closest valid name (:func:`.scenario.load_params_file`).
    """
    return load_params_file(path, tuple(ROBOT_NODES), ROBOT_NODES)


@dataclass
class ParkingRun:
    """
    One run of the robot graph, as recorded from its topics.

    Attributes
    ----------
    t : ndarray (n + 1,)
        Stamps of the odometry [s].
    poses : ndarray (n + 1, 3)
        The poses as read back from odometry (theta wrapped into (-pi, pi]).
    commands : ndarray (n, 2)
        (v, omega) applied over step k (the twist of odometry k + 1).
    twists : ndarray (m, 2)
        Every Twist seen on cmd_vel (the controller answers the closing pose too).
    summary : dict
        Plain JSON: the run, the final error to the goal, the nodes' counts.

    """

    t: np.ndarray
    poses: np.ndarray
    commands: np.ndarray
    twists: np.ndarray
    summary: dict = field(default_factory=dict)


class _Recorder(Node):
    """Takes every odometry and Twist of the loop off the wire."""

    def __init__(self, context):
        super().__init__('parking_recorder', context=context)
        self.odometry, self.twists, self.bad = [], [], []
        self.odom_sub = self.create_subscription(Odometry, ODOM, self._on_odom,
                                                 topics.DATA_QOS)
        self.cmd_sub = self.create_subscription(Twist, CMD_VEL, self._on_twist,
                                                topics.DATA_QOS)

    def _on_odom(self, msg):
        try:
            pose, stamp = msg_to_pose(msg)
        except MessageError as exc:
            self.bad.append(str(exc))
            return
        twist = msg.twist.twist
        self.odometry.append((stamp, pose, (twist.linear.x, twist.angular.z)))

    def _on_twist(self, msg):
        try:
            self.twists.append(msg_to_command(msg))
        except MessageError as exc:
            self.bad.append(str(exc))


def _overrides(values):
    return [Parameter(k, value=v) for k, v in values.items()]


def _matched(plant, relay, controller, recorder) -> bool:
    """Every link of the loop and of the recorder matched, on both sides."""
    return (relay.sub is not None and relay.sub.get_publisher_count() >= 1 and
            relay.pub.get_subscription_count() >= 1 and
            controller.sub.get_publisher_count() >= 1 and
            controller.pub.get_subscription_count() >= 2 and
            plant.cmd_sub.get_publisher_count() >= 1 and
            plant.odom_pub.get_subscription_count() >= 2 and
            recorder.odom_sub.get_publisher_count() >= 1 and
            recorder.cmd_sub.get_publisher_count() >= 1)


def run_parking(params: dict, *, domain_id=None, timeout=600.0, check_twin=False) -> ParkingRun:
    """
    Run the sim-mode robot graph once, in this process.

    Parameters
    ----------
    params : dict
        ``{node: {parameter: value}}`` for ``plant``, ``topic_relay`` and
        ``parking_controller`` (as :func:`robot_params` or :func:`load_robot_params`
        give them); the relay's topics default to odom -> odom_delayed.
    domain_id : int, optional
        DDS domain id; default: one reserved for the run.
    timeout : float
        Wall seconds the run may take before a RunError.
    check_twin : bool
        Also run the sampled twin and put the largest difference of the poses
        and commands in the summary.

    Raises
    ------
    ValueError
        A parameter a node refuses (the node's own reason).
    RunError
        A sim-mode plant, a run without end, or one that did not finish in time.

    """
    unknown = sorted(set(params) - set(ROBOT_NODES))
    params = {n: dict(params.get(n, {})) for n in ROBOT_NODES}
    if unknown:
        raise RunError(f'no node {unknown[0]!r} in the robot graph; it has {list(ROBOT_NODES)}')
    params['topic_relay'] = {**RELAY_DEFAULTS, **params['topic_relay']}
    if params['plant'].get('mode', 'sim') != 'sim' or params['topic_relay']['mode'] != 'sim':
        raise RunError('run_parking runs the sim-mode graph: plant and topic_relay mode: sim')
    with contextlib.ExitStack() as stack:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=reserve_domain_id(stack) if domain_id is None
                   else domain_id)
        stack.callback(rclpy.shutdown, context=ctx)
        nodes = []
        stack.callback(lambda: [n.destroy_node() for n in reversed(nodes)])
        relay_topic = params['topic_relay']['output_topic']
        plant = RobotPlant(context=ctx, parameter_overrides=_overrides(params['plant']),
                           message_info=True)
        nodes.append(plant)
        if not plant.n_steps:
            raise RunError('plant duration 0 runs without end: give the run a duration')
        relay = TopicRelay(context=ctx, parameter_overrides=_overrides(params['topic_relay']))
        nodes.append(relay)
        controller = ParkingController(
            context=ctx, parameter_overrides=_overrides(params['parking_controller']),
            cli_args=['--ros-args', '-r', f'{ODOM}:={relay_topic}'])
        nodes.append(controller)
        recorder = _Recorder(ctx)
        nodes.append(recorder)
        ex = SingleThreadedExecutor(context=ctx)
        stack.callback(ex.shutdown)
        for n in nodes:
            ex.add_node(n)
        plant.start_gate = lambda: _matched(plant, relay, controller, recorder)
        t0 = time.perf_counter()
        deadline = t0 + timeout
        while not plant.finished:
            if time.perf_counter() > deadline:
                raise RunError(f'the robot run did not finish within {timeout:g} s (at step '
                               f'{plant.k} of {plant.n_steps}; started: {plant.started})')
            ex.spin_once(timeout_sec=0.1)
        wall = time.perf_counter() - t0
        closing = time.perf_counter() + CLOSING_WAIT_S
        while len(recorder.odometry) < plant.n_steps + 1 and time.perf_counter() < closing:
            ex.spin_once(timeout_sec=0.05)
        run = _result(recorder, plant, relay, controller, wall)
    if check_twin:
        twin = twin_of(params, controller_law=controller.law)
        run.summary['twin_max_pose_difference'] = float(np.max(np.abs(
            run.poses - read_back(twin.poses)))) if len(run.poses) == len(twin.poses) else None
        run.summary['twin_max_command_difference'] = float(np.max(np.abs(
            run.commands - twin.commands), initial=0.0)) \
            if len(run.commands) == len(twin.commands) else None
    return run


def twin_of(params: dict, controller_law=None):
    """
    Return the sampled twin of a robot run with ``params``.

    ``controller_law``: the ParkingLaw the controller ran (default: built by a
    ParkingController's rules from ``params``, through :func:`controller_law`).
    """
    plant = params.get('plant', {})
    specs = {s.name: s.default for s in node_specs(RobotPlant)[1]}
    relay = {s.name: s.default for s in node_specs(TopicRelay)[1]}
    relay.update(params.get('topic_relay', {}))
    law = controller_law if controller_law is not None else \
        controller_law_of(params.get('parking_controller', {}))
    return simulate_parking_sampled(plant.get('initial_pose', specs['initial_pose']), law,
                                    relay['delay'], plant.get('duration', specs['duration']),
                                    plant.get('step', specs['step']))


def controller_law_of(values: dict):
    """Return the ParkingLaw a parking_controller with the parameters ``values`` applies."""
    full = {s.name: s.default for s in node_specs(ParkingController)[1]}
    full.update(values)
    return ParkingController.make_law(full)


def _result(recorder, plant, relay, controller, wall) -> ParkingRun:
    stamps = np.array([s for s, _, _ in recorder.odometry], dtype=np.int64)
    poses = np.array([p for _, p, _ in recorder.odometry], dtype=float).reshape(-1, 3)
    applied = np.array([c for _, _, c in recorder.odometry[1:]], dtype=float).reshape(-1, 2)
    twists = np.array(recorder.twists, dtype=float).reshape(-1, 2)
    t = stamps / NS
    law = controller.law
    tol_p = controller.values['position_tolerance']
    tol_h = controller.values['heading_tolerance']
    errors = goal_error(poses, law.goal) if len(poses) else np.zeros((0, 3))
    distance = np.hypot(errors[:, 0], errors[:, 1])
    heading = np.abs(errors[:, 2])
    inside = (distance <= tol_p) & (heading <= tol_h)
    # Parked from the first step after which the pose never leaves the tolerances.
    outside = np.flatnonzero(~inside)
    first_in = 0 if not outside.size else int(outside[-1]) + 1
    parked_at = float(t[first_in]) if first_in < len(t) else None
    d, _, _ = delay_steps_ns(relay.params['delay'], plant.h)
    complete = bool(len(poses) == plant.n_steps + 1 and
                    np.array_equal(stamps, np.arange(len(stamps)) * plant.h_ns))
    summary = {
        'steps': plant.k, 'step': plant.h, 'duration': plant.n_steps * plant.h_ns / NS,
        'delay': relay.params['delay'], 'delay_steps': d,
        'initial_pose': plant.params['initial_pose'],
        'goal_pose': law.goal, 'alpha': law.alpha, 'order': law.order,
        'limits': law.limits.as_dict(),
        'final_pose': poses[-1] if len(poses) else None,
        'distance': distance[-1] if len(poses) else None,
        'heading_error': heading[-1] if len(poses) else None,
        'heading_error_deg': math.degrees(heading[-1]) if len(poses) else None,
        'position_tolerance': tol_p, 'heading_tolerance': tol_h,
        'parked': bool(len(poses) and inside[-1]), 'time_to_park': parked_at,
        'recorded_poses': len(poses), 'complete': complete,
        'recorder_refused': len(recorder.bad), 'wall_time': wall,
        'plant': plant.summary(),
        'controller': {'answered': controller.answered, 'repeated': controller.repeated,
                       'rejected': dict(controller.rejected)},
        'relay': relay.counts(),
    }
    return ParkingRun(t=t, poses=poses, commands=applied, twists=twists,
                      summary=to_jsonable(summary))
