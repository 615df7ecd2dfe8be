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


def test_a_sim_record_waits_for_the_last_states_from_the_newest_then_closes(tmp_path,
                                                                            monkeypatch):
    # The monitor fed by hand on a clock of the test's: the run ended while the plant
    # was paused for an observer (its last flow event says paused), states 2 and 3
    # still on their way.
    from delaystab_ros.nodes import monitor as monitor_module
    from delaystab_ros.ros.conversions import decode_joint_state, RunKey, vectors_to_cdr
    from delaystab_ros.ros.events import event_msg
    now = [10 ** 12]
    monkeypatch.setattr(monitor_module, 'steady_ns', lambda: now[0])
    key = RunKey(1, '00000000000000ab')
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        monitor = Monitor(context=ctx, parameter_overrides=_params({'out_dir': str(tmp_path)}))
        stack.callback(monitor.destroy_node)

        def state(k):
            return decode_joint_state(vectors_to_cdr(np.array([[0.9 ** k, 0.0, 0.1]]),
                                                     ['x', 'y', 'z'], k * 1_000_000, key,
                                                     step=k))

        def event(**fields):
            return event_msg(run=key, node='plant', **fields)

        def two_states_then_the_end_while_paused():
            monitor._on_event(event(event='start', system='planar', n=2, dim=3, batch=1,
                                    step=1e-3, step_ns=1_000_000, duration=3e-3, steps=3,
                                    mode='sim', t0_ns=0, clock='sim', applied_members=1,
                                    names=['x', 'y', 'z'], initial_state=[1.0, 0.0, 0.1]))
            monitor._on_state(state(0))
            monitor._on_state(state(1))
            monitor._on_event(event(event='flow', paused=True, waiting_for='/bag_recorder'))
            monitor._on_event(event(event='end', t=3e-3, steps=3, applied=0))
        two_states_then_the_end_while_paused()

        def tick(seconds):   # the monitor's 4 Hz watch, on the test's clock
            for _ in range(int(seconds * 4)):
                now[0] += 250_000_000
                monitor._watch()
        # 6 s apart: the last state 12 s after the end event, within 10 s of the one before.
        for k in (2, 3):
            tick(6.0)
            assert 1 not in monitor.summaries, k
            monitor._on_state(state(k))
        assert monitor.summaries[1]['samples'] == 4 and monitor.summaries[1]['complete']
        # The next run: its states stop at step 1 of 3 while the plant stays paused.
        key = RunKey(2, '00000000000000ac')
        two_states_then_the_end_while_paused()
        tick(9.75)
        assert 2 not in monitor.summaries
        tick(0.5)
        summary = monitor.summaries[2]
        assert summary['complete'] is False and summary['samples'] == 2
        assert [(g['from_step'], g['to_step']) for g in summary['gaps']] == [(2, 3)]
        assert summary['verdict'] == {'level': 'WARN', 'message': 'record incomplete: 2 '
                                      'state(s) missing in 1 gap(s)'}
