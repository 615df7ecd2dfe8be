"""Bad input on the wire is rejected with a reason, counted, and leaves the record intact."""
import contextlib
import time

from delaystab_ros.core.sampled import simulate_sampled
from delaystab_ros.core.systems import planar
from delaystab_ros.graph.runner import read_trajectory, reserve_domain_id
from delaystab_ros.nodes.controller import Controller
from delaystab_ros.nodes.delay_relay import DelayRelay
from delaystab_ros.nodes.monitor import Monitor
from delaystab_ros.nodes.plant import Plant
from delaystab_ros.ros import topics
from delaystab_ros.ros.conversions import applied_to_msg, seconds_to_ns, vectors_to_msg
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import new_context, spin_until
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

pytestmark = pytest.mark.graph


def test_nan_wrong_length_backwards_stamp_and_foreign_type_are_rejected(tmp_path):
    with contextlib.ExitStack() as stack:
        domain = reserve_domain_id(stack)
        ctx = new_context(stack, domain)
        # A foreign participant: a publisher of another type on the state topic.
        other = new_context(stack, domain)
        foreign = Node('foreign', context=other)
        foreign_pub = foreign.create_publisher(String, topics.STATE, 10)
        init = [1.0, 0.0, 0.3]
        plant = Plant(context=ctx, parameter_overrides=[
            Parameter('autostart', value=False), Parameter('initial_state', value=init),
            Parameter('duration', value=1.0)])
        relay = DelayRelay(context=ctx)
        monitor = Monitor(context=ctx, parameter_overrides=[
            Parameter('out_dir', value=str(tmp_path))])
        nodes = [plant, relay, Controller(context=ctx), monitor]
        # Bad messages on the loop's own publishers, under the run's own tags: what a
        # bug in the plant would send (a foreign publisher is refused as a whole, see
        # test_redteam.py).
        injector = Node('injector', context=ctx)
        bad_pub, bad_applied_pub = plant.state_pub, plant.applied_pub
        diags = []
        injector.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                     lambda m: diags.extend(m.status), topics.DIAGNOSTICS_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        for n in nodes + [injector]:
            ex.add_node(n)
        plant.new_run()
        spin_until(ex, lambda: plant.k >= 200, 30)
        names = planar().component_names
        run, k = plant.run_key, plant.k
        nan = vectors_to_msg(np.array([[np.nan, 0.0, 0.1]]), names, k * 1_000_000, run, step=k)
        short = vectors_to_msg(np.array([[1.0, 0.0]]), ['x', 'y'], k * 1_000_000, run, step=k)
        back = vectors_to_msg(np.array([[1.0, 0.0, 0.1]]), names, seconds_to_ns(0.05), run,
                              step=50)
        for msg in (nan, short, back):
            bad_pub.publish(msg)
        # Applied records: times that are not whole records, and a NaN control.
        torn = vectors_to_msg(np.zeros((1, 2)), ['u', 'v'], seconds_to_ns(0.5), run,
                              field='effort', extra_position=[0.5, 0.4, 0.5, 0.6])
        nan_u = applied_to_msg([0.5, 0.4, 0.5], np.array([[[np.nan, 0.0]]]), ['u', 'v'], run)
        for msg in (torn, nan_u):
            bad_applied_pub.publish(msg)
        foreign_pub.publish(String(data='not a state'))
        spin_until(ex, lambda: 1 in monitor.summaries, 60)
        summary = monitor.summaries[1]
        assert summary['status'] == 'completed'
        assert summary['rejected'].get('state', 0) == 3
        assert summary['rejected'].get('applied control', 0) == 2
        assert summary['controls_applied'] == 1000   # every real record, none of the bad
        assert relay.rejected.get('input', 0) == 3
        spin_until(ex, lambda: relay.rejected.get('foreign publisher', 0) >= 1, 5)
        # The type check runs on the nodes' own timer; the run itself may be over first.
        spin_until(ex, lambda: any('std_msgs/msg/String' in d.message for d in diags), 10)
        texts = [d.message for d in diags]
        assert any('NaN' in t for t in texts)
        assert any('not a positive multiple' in t or 'do not match' in t for t in texts)
        assert any('backwards' in t or 'not after' in t for t in texts)
        assert any('[t_applied, t_source, t_arrival] per record, got 4 values' in t
                   for t in texts)
        assert any('std_msgs/msg/String' in t and topics.STATE in t for t in texts)
        # Nothing bad reached the record: it is still the sampled-data twin.
        t, y = read_trajectory(str(tmp_path / 'run1'))
        twin = simulate_sampled(planar(), 1.0, 0.1, np.array([init]), 1.0, 1e-3)
        assert len(t) == 1001 and np.max(np.abs(y - twin.y[0].T)) <= 1e-12
        for n in nodes + [injector]:
            n.destroy_node()
        foreign.destroy_node()


def test_an_exception_in_a_callback_is_logged_counted_and_the_node_goes_on(tmp_path):
    # A bug a check missed must not stop the node (the record would stop with it).
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        controller = Controller(context=ctx)
        listener = Node('listener', context=ctx)
        diags = []
        listener.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                     lambda m: diags.extend(m.status), topics.DIAGNOSTICS_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (controller, listener):
            ex.add_node(n)

        def broken(msg):
            raise KeyError('step')
        assert controller.guarded(broken)(None) is None
        assert controller.internal_errors == 1
        assert controller.rejected['internal error'] == 1
        spin_until(ex, lambda: any("internal error in broken: KeyError: 'step'" in d.message
                                   for d in diags), 10)
        assert controller.guarded(lambda m: 2 * m)(21) == 42   # and it still works
        for n in (controller, listener):
            n.destroy_node()


def test_a_topic_back_to_one_publisher_is_not_used_until_the_quarantine_is_over():
    """What an extra publisher sent may still be queued when it leaves: wait it out."""
    from delaystab_ros.ros.common import QUARANTINE_NS
    from sensor_msgs.msg import JointState
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        controller = Controller(context=ctx)
        loop, extra = (Node(name, context=ctx) for name in ('relay_like', 'intruder'))
        loop.create_publisher(JointState, topics.DELAYED_STATE, topics.DATA_QOS)
        extra_pub = extra.create_publisher(JointState, topics.DELAYED_STATE, topics.DATA_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (controller, loop, extra):
            ex.add_node(n)
            # Gone with the test: a node left to the collector keeps its DDS participant
            # (a second /controller on the next test that gets this domain id).
            stack.callback(n.destroy_node)
        spin_until(ex, lambda: controller.sub.get_publisher_count() == 2, 10)
        assert not controller.sole_source(controller.sub)
        extra.destroy_publisher(extra_pub)
        spin_until(ex, lambda: controller.sub.get_publisher_count() == 1, 10)
        cleared = time.monotonic()
        assert not controller.sole_source(controller.sub)   # one again, but in quarantine
        assert controller.rejected['quarantine'] >= 1
        spin_until(ex, lambda: controller.sole_source(controller.sub), 5)
        assert time.monotonic() - cleared >= QUARANTINE_NS / 1e9 - 0.05
        assert controller.sole_source(controller.sub)       # and it stays usable
