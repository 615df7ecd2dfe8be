"""
A peer that disappears stops the lockstep with an ERROR naming it.

When it is back the run goes on.
"""
import contextlib
import time

from delaystab_ros.core.sampled import simulate_sampled
from delaystab_ros.core.systems import planar
from delaystab_ros.graph.runner import read_events, read_trajectory
from delaystab_ros.nodes.controller import Controller
from delaystab_ros.nodes.delay_relay import DelayRelay
from delaystab_ros.nodes.monitor import Monitor
from delaystab_ros.nodes.plant import Plant
from delaystab_ros.ros import topics
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from graph_helpers import new_context, spin_until
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

pytestmark = pytest.mark.graph


def _params(d):
    return [Parameter(k, value=v) for k, v in d.items()]


def test_controller_loss_is_reported_and_the_run_continues(tmp_path):
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        init = [1.0, 0.0, 0.3]
        plant = Plant(context=ctx, parameter_overrides=_params(
            {'autostart': False, 'initial_state': init, 'duration': 1.0, 'peer_timeout': 0.3}))
        relay = DelayRelay(context=ctx)
        monitor = Monitor(context=ctx, parameter_overrides=_params({'out_dir': str(tmp_path)}))
        controller = Controller(context=ctx)
        diags = []
        listener = Node('listener', context=ctx)
        listener.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                     lambda m: diags.extend(m.status), topics.DIAGNOSTICS_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (plant, relay, monitor, controller, listener):
            ex.add_node(n)
        spin_until(ex, lambda: listener.count_publishers(topics.DIAGNOSTICS) >= 4, 10)
        plant.new_run()
        spin_until(ex, lambda: plant.k >= 300, 30)
        ex.remove_node(controller)
        controller.destroy_node()

        def reported():
            return any(d.level == DiagnosticStatus.ERROR and 'missing peer' in d.message
                       and topics.CONTROL in d.message and 'controller' in d.message
                       for d in diags)
        spin_until(ex, reported, 10)
        stopped_at = plant.k
        assert 300 <= stopped_at < 1000 and not plant.finished
        # Nothing advances while the controller is gone.
        t_wait = time.monotonic() + 0.5
        while time.monotonic() < t_wait:
            ex.spin_once(timeout_sec=0.05)
        assert plant.k == stopped_at
        back = Controller(context=ctx)
        ex.add_node(back)
        spin_until(ex, lambda: 1 in monitor.summaries, 30)
        summary = monitor.summaries[1]
        assert summary['status'] == 'completed' and summary['states_received'] == 1001
        t, y = read_trajectory(str(tmp_path / 'run1'))
        twin = simulate_sampled(planar(), 1.0, 0.1, np.array([init]), 1.0, 1e-3)
        assert np.max(np.abs(y - twin.y[0].T)) <= 1e-12
        assert any(d.level == DiagnosticStatus.OK and 'is back' in d.message for d in diags)
        for n in (plant, relay, monitor, back, listener):
            n.destroy_node()


def test_reset_service_starts_a_new_run_that_every_node_follows(tmp_path):
    from std_srvs.srv import Trigger
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        init = [1.0, 0.0, 0.3]
        plant = Plant(context=ctx, parameter_overrides=_params(
            {'autostart': False, 'initial_state': init, 'duration': 0.6}))
        nodes = [plant, DelayRelay(context=ctx), Controller(context=ctx),
                 Monitor(context=ctx, parameter_overrides=_params({'out_dir': str(tmp_path)}))]
        caller = Node('caller', context=ctx)
        client = caller.create_client(Trigger, '/plant/reset')
        ex = SingleThreadedExecutor(context=ctx)
        for n in nodes + [caller]:
            ex.add_node(n)
        plant.new_run()
        spin_until(ex, lambda: plant.k >= 250, 30)
        spin_until(ex, client.service_is_ready, 10)
        future = client.call_async(Trigger.Request())
        spin_until(ex, future.done, 10)
        assert future.result().success and 'run 2' in future.result().message
        monitor = nodes[-1]
        spin_until(ex, lambda: 2 in monitor.summaries, 30)
        assert monitor.summaries[1]['status'] == 'superseded by run 2'
        assert monitor.summaries[1]['complete'] is False
        # The reset ended run 1 first: nobody waited for it to look lost.
        assert 'plant lost' not in monitor.summaries[1]['verdict']['message']
        assert not [e for e in read_events(str(tmp_path / 'run1'))
                    if e['event'] == 'peer_missing']
        assert 250 <= monitor.summaries[1]['states_received'] < 601
        assert monitor.summaries[2]['states_received'] == 601
        # Run 2 starts from t = 0 with a fresh relay history: it is the twin again.
        t, y = read_trajectory(str(tmp_path / 'run2'))
        twin = simulate_sampled(planar(), 1.0, 0.1, np.array([init]), 0.6, 1e-3)
        assert t[0] == 0.0 and np.max(np.abs(y - twin.y[0].T)) <= 1e-12
        for n in nodes + [caller]:
            n.destroy_node()
