"""
The plant as a shell around a driver: one run's state in a PlantRun a reset replaces.

Unit tests of ros.plant_run.PlantRun, and node tests on real rclpy (no peers,
so a run is started but never stepped): the driver of each mode, what a new run
starts afresh, and the end event a reset sends for the run it supersedes.
"""
import ast
import contextlib
import json
from pathlib import Path

from delaystab_ros.nodes.plant import Plant
from delaystab_ros.ros import topics
from delaystab_ros.ros.conversions import new_key, RunKey, vectors_to_msg
from delaystab_ros.ros.lockstep import LockstepDriver
from delaystab_ros.ros.plant_run import PlantRun
from delaystab_ros.ros.wallclock import WallClockDriver
from graph_helpers import new_context, spin_until
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String

pytestmark = pytest.mark.graph

PACKAGE = Path(__file__).resolve().parents[1] / 'delaystab_ros'
PLANT_FILES = ('nodes/plant.py', 'ros/plant_run.py', 'ros/lockstep.py', 'ros/wallclock.py')


def _run(previous=None, run_id=1, batch=3, members=2):
    init = np.arange(3.0 * batch).reshape(batch, 3)
    return PlantRun.after(previous, RunKey(run_id, new_key()), init, n_steps=10,
                          applied_members=members, sent_ns=5)


# -- PlantRun ------------------------------------------------------------------------
def test_a_run_starts_afresh_and_knows_the_keys_before_it():
    first = _run()
    assert first.earlier_keys == frozenset() and first.run_id == 1
    assert first.state is not first.initial and np.array_equal(first.state, first.initial)
    first.k, first.late_controls, first.reoffers = 4, 2, 1
    first.rejected['control'] = 3
    second = _run(first, 2)
    third = _run(second, 3)
    assert second.earlier_keys == {first.key.key}
    assert third.earlier_keys == {first.key.key, second.key.key}
    assert (second.k, second.late_controls, second.reoffers, second.applied_sent) == (0, 0, 0, 0)
    assert second.rejected == {} and first.rejected == {'control': 3}
    assert second.running and not second.finished and not second.closing_answered


def test_applied_records_repeat_the_first_members_and_count_once_sent():
    run = _run(members=2)
    u = np.arange(6.0).reshape(3, 2)
    run.hold_applied((0.0, -0.1, 0.0), u, now_ns=100)
    u[:] = -1.0                                   # a copy was held, not the caller's array
    run.k = 1
    run.hold_applied((0.001, -0.099, 0.001), u, now_ns=200)
    assert run.applied_since_ns == 100            # dated by the oldest record held
    sent = []
    run.flush_applied(lambda times, controls, step: sent.append((times, controls, step)))
    (times, controls, step), = sent
    assert times == [(0.0, -0.1, 0.0), (0.001, -0.099, 0.001)] and step == 1
    assert controls.shape == (2, 2, 2) and np.array_equal(controls[0], [[0.0, 1.0], [2.0, 3.0]])
    assert run.applied_sent == 2 and run.applied_times == [] and run.applied_controls == []
    run.flush_applied(lambda *a: sent.append(a))  # nothing held: nothing sent
    assert len(sent) == 1


def test_records_a_failed_send_did_not_take_are_still_held():
    run = _run()
    run.hold_applied((0.0, 0.0, 0.0), np.zeros((3, 2)))

    def broken(*args):
        raise RuntimeError('publisher gone')
    with pytest.raises(RuntimeError):
        run.flush_applied(broken)
    assert run.applied_sent == 0 and len(run.applied_times) == 1


# -- the structure ---------------------------------------------------------------------
def test_the_mode_is_looked_at_in_one_place_and_no_private_name_crosses_a_module():
    for name in PLANT_FILES:
        text = (PACKAGE / name).read_text()
        assert 'mode ==' not in text and "== 'wall'" not in text and "== 'sim'" not in text, name
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ImportFrom):
                private = [a.name for a in node.names if a.name.startswith('_')]
                assert not private, (name, node.module, private)


# -- the node, on real rclpy --------------------------------------------------------------
def _node_graph(stack, **params):
    ctx = new_context(stack)
    plant = Plant(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in dict(autostart=False, duration=1.0, **params).items()])
    listener = Node('listener', context=ctx)
    events = []
    listener.create_subscription(String, topics.RUN_EVENT,
                                 lambda m: events.append(json.loads(m.data)), topics.EVENT_QOS)
    control = listener.create_publisher(JointState, topics.CONTROL, topics.DATA_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    for n in (plant, listener):
        ex.add_node(n)
    stack.callback(lambda: [n.destroy_node() for n in (plant, listener)])
    spin_until(ex, lambda: plant.control_sub.get_publisher_count() >= 1, 10)
    return plant, control, events, ex


def _control(plant, key, step=0):
    return vectors_to_msg(np.zeros((1, plant.system.n)), plant.system.control_names, 0, key,
                          field='effort', step=step)


def _ends(events, run):
    return [e for e in events if e['event'] == 'end' and e['run'] == run]


def test_sim_plant_a_reset_replaces_the_run_and_ends_the_old_one_superseded():
    with contextlib.ExitStack() as stack:
        plant, control, events, ex = _node_graph(stack, initial_state=[1.0, 0.0, 0.3])
        assert isinstance(plant.driver, LockstepDriver)
        assert plant.run is None and plant.closing_answered and plant.k == 0
        plant.new_run()
        first = plant.run
        assert first.run_id == plant.run_id == 1 and plant.running and plant.k == 0
        assert plant.rejected is first.rejected   # the node counts into its run
        control.publish(_control(plant, RunKey(1, '0' * 16)))   # a made-up key
        spin_until(ex, lambda: first.rejected.get('control') == 1, 10)
        plant.new_run()
        second = plant.run
        assert second is not first and second.run_id == 2 and not plant.closing_answered
        assert first.finished and not first.running and second.running
        assert second.earlier_keys == {first.key.key} and second.rejected == {}
        # A straggler of run 1 is no one's: not applied, not rejected; a made-up one is.
        control.publish(_control(plant, first.key))
        control.publish(_control(plant, RunKey(2, '0' * 16)))
        spin_until(ex, lambda: second.rejected.get('control') == 1, 10)
        assert second.late_controls == 0 and first.rejected == {'control': 1}
        spin_until(ex, lambda: _ends(events, 1), 10)
        end, = _ends(events, 1)
        assert end['superseded_by'] == 2 and end['steps'] == 0 and end['t'] == 0.0
        assert (end['late_controls'], end['reoffers'], end['applied']) == (0, 0, 0)
        assert end['rejected'] == {'control': 1} and 'missed_ticks' not in end
        spin_until(ex, lambda: len([e for e in events if e['event'] == 'start']) == 2, 10)
        starts = [e for e in events if e['event'] == 'start']
        assert [(s['run'], s['mode'], s['t0_ns']) for s in starts] == \
            [(1, 'sim', 0), (2, 'sim', 0)]
        assert starts[1]['key'] == second.key.key


def test_wall_plant_has_the_wall_driver_and_its_counts_in_the_end_event():
    with contextlib.ExitStack() as stack:
        plant, control, events, ex = _node_graph(stack, mode='wall', use_sim_time=False)
        assert isinstance(plant.driver, WallClockDriver) and plant.driver.ticker is not None
        plant.new_run()
        assert plant.t_now() == 0.0 and not plant.driver.current.started
        first = plant.run
        plant.new_run()     # peer_wait (10 s) has not run out: the reset ends run 1
        assert first.closing_answered and plant.run.run_id == 2
        spin_until(ex, lambda: _ends(events, 1), 10)
        end, = _ends(events, 1)
        assert end['superseded_by'] == 2 and end['steps'] == 0
        assert {k: end[k] for k in ('missed_ticks', 'late_ticks', 'stale_ticks',
                                    'out_of_order_controls')} == dict.fromkeys(
            ('missed_ticks', 'late_ticks', 'stale_ticks', 'out_of_order_controls'), 0)
        spin_until(ex, lambda: [e for e in events if e['event'] == 'start' and e['run'] == 1], 10)
        start, = [e for e in events if e['event'] == 'start' and e['run'] == 1]
        assert start['mode'] == 'wall' and start['t0_ns'] == first.t0_ns > 0


def test_a_wall_plant_on_sim_time_is_refused_and_leaves_no_publisher_behind():
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        with pytest.raises(ValueError, match='use_sim_time must be false') as refused:
            Plant(context=ctx, parameter_overrides=[Parameter('mode', value='wall'),
                                                    Parameter('use_sim_time', value=True)])
        # The half-built node is destroyed though the traceback still references it: its
        # state publisher would be a ghost second plant to the next graph on this domain.
        assert refused.traceback
        watcher = Node('watcher', context=ctx)
        stack.callback(watcher.destroy_node)
        assert watcher.count_publishers(topics.STATE) == 0
        assert watcher.count_subscribers(topics.CONTROL) == 0
