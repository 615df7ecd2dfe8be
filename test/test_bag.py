"""
The bag_recorder writes each run as a real rosbag2 bag (MCAP), read back independently.

One in-process run of the graph with a BagRecorder beside it; the bag is then
opened with the ``mcap`` library (not rosbags, which wrote it) and the
messages deserialized with rclpy's own CDR deserializer, and compared with the
monitor's CSV record.  The recorder has closed its bag when run_graph returns:
it closes on the run's end event once the last state is in, and run_graph's
teardown (destroy_node) closes whatever is still open after taking what was
already delivered, so no waiting is involved.
"""
from collections import Counter
import json
import os
import shutil
import subprocess
import sys

from delaystab_ros.graph.params import graph_params
from delaystab_ros.graph.runner import read_trajectory, run_graph
from delaystab_ros.nodes.bag_recorder import BagRecorder, DEFAULT_TOPICS, header_of
from delaystab_ros.record import bag as bagmod
from delaystab_ros.ros import topics
from delaystab_ros.ros.conversions import NS, time_to_ns
from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
import yaml

pytestmark = pytest.mark.graph

STEPS = 1000


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """One run: alpha 1, delay 0.1, h 1e-3, 1 s from (1, 0, 0.3), monitor record_every 1."""
    root = tmp_path_factory.mktemp('bagrun')
    recorders = []

    def recorder(ctx):
        node = BagRecorder(context=ctx, parameter_overrides=[
            Parameter('out_dir', value=str(root / 'bags')),
            Parameter('use_sim_time', value=True)])
        recorders.append(node)
        return node
    params = graph_params(1.0, 0.1, [1.0, 0.0, 0.3], step=1e-3, duration=1.0,
                          out_dir=str(root / 'monitor'), record_every=1)
    result = run_graph(params, extra_nodes=[recorder])
    (rec,) = recorders
    bag_dir = str(root / 'bags' / f"run{result.summary['run']}_bag")
    return result, rec, bag_dir


def _mcap_messages(bag_dir):
    """(topic, schema name, schema encoding, message encoding, log time, data) in file order."""
    (mcap_file,) = [f for f in os.listdir(bag_dir) if f.endswith('.mcap')]
    out = []
    with open(os.path.join(bag_dir, mcap_file), 'rb') as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.append((channel.topic, schema.name, schema.encoding, channel.message_encoding,
                        message.log_time, message.data))
    return out


def test_bag_is_closed_when_run_graph_returns(recorded):
    result, rec, bag_dir = recorded
    run = result.summary['run']
    assert rec.bags[run]['status'] == 'completed'
    assert rec.bags[run]['path'] == bag_dir
    assert rec.bag is None


def test_metadata_names_mcap_storage_and_the_topic_types(recorded):
    _, _, bag_dir = recorded
    with open(os.path.join(bag_dir, 'metadata.yaml')) as f:
        meta = yaml.safe_load(f)['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'mcap'
    assert meta['version'] == 8
    assert meta['custom_data']['delaystab.status'] == 'completed'
    (path,) = meta['relative_file_paths']
    assert os.path.isfile(os.path.join(bag_dir, path)) and path.endswith('.mcap')
    types = {t['topic_metadata']['name']: t['topic_metadata']['type']
             for t in meta['topics_with_message_count']}
    assert types == {
        topics.STATE: 'sensor_msgs/msg/JointState',
        topics.DELAYED_STATE: 'sensor_msgs/msg/JointState',
        topics.CONTROL: 'sensor_msgs/msg/JointState',
        topics.DELAYED_CONTROL: 'sensor_msgs/msg/JointState',
        topics.APPLIED: 'sensor_msgs/msg/JointState',
        topics.RUN_EVENT: 'std_msgs/msg/String',
        '/clock': 'rosgraph_msgs/msg/Clock',
        topics.DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    }
    assert set(types) == set(DEFAULT_TOPICS)
    for t in meta['topics_with_message_count']:
        assert t['topic_metadata']['serialization_format'] == 'cdr'
        assert t['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    qos = {t['topic_metadata']['name']: yaml.safe_load(t['topic_metadata']['offered_qos_profiles'])
           for t in meta['topics_with_message_count']}
    assert qos[topics.RUN_EVENT][0]['durability'] == 1      # transient local, replayed as such
    assert qos[topics.STATE][0]['depth'] == 1000


def test_independent_reader_sees_the_csv_record_exactly(recorded):
    result, _, bag_dir = recorded
    messages = _mcap_messages(bag_dir)
    # Schemas and channels are what ROS tools need to decode the bag.
    for topic, schema_name, schema_enc, msg_enc, _, _ in messages:
        assert msg_enc == 'cdr' and schema_enc == 'ros2msg'
        if topic in (topics.STATE, topics.CONTROL, topics.APPLIED):
            assert schema_name == 'sensor_msgs/msg/JointState'
    log_times = [m[4] for m in messages]
    assert log_times == sorted(log_times), 'log times go back within the bag'
    counts = Counter(m[0] for m in messages)
    events = [json.loads(deserialize_message(m[5], String).data) for m in messages
              if m[0] == topics.RUN_EVENT]
    end = [e for e in events if e['event'] == 'end'][0]
    assert events[0]['event'] == 'start' and events[0]['run'] == result.summary['run']
    states = [deserialize_message(m[5], JointState) for m in messages if m[0] == topics.STATE]
    # What went over the wire: state 0, then blocks of d = tau / h = 100 samples (the
    # README's layout: sample i of a block is stamp + i h), plus any the plant offered again.
    assert counts[topics.STATE] == 1 + STEPS // 100 + end.get('reoffers', 0)
    seen, t_bag, y_bag = set(), [], []
    for msg in states:
        stamp = time_to_ns(msg.header.stamp)
        if stamp in seen:
            continue
        seen.add(stamp)
        assert list(msg.name) == ['x', 'y', 'z']
        samples = np.reshape(msg.position, (-1, 3))
        assert len(samples) == (1 if stamp == 0 else 100)
        t_bag.extend((stamp + i * 1_000_000) / NS for i in range(len(samples)))
        y_bag.extend(samples.tolist())
    assert len(t_bag) == STEPS + 1
    t_csv, y_csv = read_trajectory(result.directory)
    assert np.array_equal(np.asarray(t_bag), t_csv)     # exactly, not to a tolerance
    assert np.array_equal(np.asarray(y_bag), y_csv)
    # One applied-control record per step, sent at least applied_every (50) to a message
    # (a block's 100 go out together), each [t_applied, t_source, t_arrival] at
    # consecutive steps; /clock was recorded.
    applied = [deserialize_message(m[5], JointState) for m in messages
               if m[0] == topics.APPLIED]
    assert counts[topics.APPLIED] == STEPS // 100
    records = np.concatenate([np.reshape(msg.position, (-1, 3)) for msg in applied])
    assert len(records) == STEPS == result.summary['controls_applied']
    k = np.arange(STEPS)
    assert np.array_equal(records[:, 0], k * 1_000_000 / NS)          # applied at t_k,
    assert np.array_equal(records[:, 2], records[:, 0])                # arriving then (sim),
    assert np.array_equal(records[:, 1], (k - 100) * 1_000_000 / NS)  # from t_k - tau
    assert all(len(msg.effort) == 2 * len(msg.position) // 3 for msg in applied)  # 1 member
    assert counts[topics.CONTROL] == STEPS // 100
    assert counts['/clock'] >= 1
    clocks = [time_to_ns(deserialize_message(m[5], Clock).clock) for m in messages
              if m[0] == '/clock']
    assert clocks[-1] == STEPS * 1_000_000 and clocks == sorted(clocks)


def test_header_peek_matches_deserialization(recorded):
    _, _, bag_dir = recorded
    for topic, _, _, _, _, data in _mcap_messages(bag_dir)[:200]:
        if topic in (topics.STATE, topics.APPLIED, topics.CONTROL):
            msg = deserialize_message(data, JointState)
            assert header_of(data) == (time_to_ns(msg.header.stamp), msg.header.frame_id)


def test_package_reader_and_replay_reproduce_the_monitor_summary(recorded, tmp_path):
    result, _, bag_dir = recorded
    t, states, names = bagmod.read_bag_states(bag_dir)
    t_csv, y_csv = read_trajectory(result.directory)
    assert names == ['x', 'y', 'z'] and states.shape == (STEPS + 1, 1, 3)
    assert np.array_equal(t, t_csv) and np.array_equal(states[:, 0], y_csv)
    info = bagmod.bag_info(bag_dir)
    assert info['storage'] == 'mcap'
    assert info['topics'][topics.STATE]['type'] == 'sensor_msgs/msg/JointState'
    with open(os.path.join(result.directory, 'summary.json')) as f:
        monitor = json.load(f)
    png = str(tmp_path / 'bag.png')
    out = subprocess.run([sys.executable, '-m', 'delaystab_ros.cli', 'replay', bag_dir,
                          '--out', png, '--json'], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    replayed = json.loads(out.stdout)
    assert os.path.getsize(png) > 10_000
    assert replayed['complete'] is True and replayed['bag_status'] == 'completed'
    for key in ('final_norm', 'z_final', 'rate', 't_end'):
        assert replayed[key] == pytest.approx(monitor[key], abs=1e-12, rel=0), key
    for key in ('switches', 'converged', 'samples', 'batch', 'converged_count'):
        assert replayed[key] == monitor[key], key
    np.testing.assert_allclose(replayed['final_state'], monitor['final_state'], rtol=0,
                               atol=1e-12)
    # The bag left untouched by the replay (the figure goes next to it).
    assert sorted(os.listdir(bag_dir)) == \
        sorted(['metadata.yaml', f'{os.path.basename(bag_dir)}.mcap'])
    # Exported as a monitor record, the existing record replay agrees too.
    record = tmp_path / 'record'
    bagmod.bag_to_record(bag_dir, str(record))
    from delaystab_ros.record.replay import recompute_summary
    again = recompute_summary(str(record))
    assert again['final_norm'] == monitor['final_norm'] and again['switches'] == \
        monitor['switches']
    t_rec, y_rec = read_trajectory(str(record))
    assert np.array_equal(t_rec, t_csv) and np.array_equal(y_rec, y_csv)


def _replay_cli(path):
    return subprocess.run([sys.executable, '-m', 'delaystab_ros.cli', 'replay', str(path),
                           '--json'], capture_output=True, text=True, timeout=120)


def test_truncated_or_garbage_bag_gives_a_clear_error(recorded, tmp_path):
    _, _, bag_dir = recorded
    name = os.path.basename(bag_dir)
    # A truncated storage file behind valid metadata.
    cut = tmp_path / 'cut'
    shutil.copytree(bag_dir, cut)
    mcap_path = cut / f'{name}.mcap'
    data = mcap_path.read_bytes()
    mcap_path.write_bytes(data[:len(data) // 2])
    # Garbage everywhere.
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, mapping\n')
    (junk / 'x.mcap').write_bytes(b'\x89MCAP0\r\n' + os.urandom(64))
    # A recorder killed before closing: no metadata.yaml, an unfinished .mcap.
    killed = tmp_path / 'killed'
    killed.mkdir()
    (killed / f'{name}.mcap').write_bytes(data[:len(data) // 3])
    for path, words in ((cut, 'truncated or corrupt'), (junk, 'metadata.yaml is not readable'),
                        (killed, 'metadata.yaml is missing')):
        with pytest.raises(bagmod.BagError, match=words):
            bagmod.recompute_bag_summary(path)
        out = _replay_cli(path)
        assert out.returncode != 0
        assert 'Traceback' not in out.stderr, out.stderr
        assert out.stderr.startswith('delaystab replay: ') and str(path) in out.stderr
        assert words in out.stderr


@pytest.fixture
def lone_recorder(tmp_path):
    """Make a BagRecorder in its own context, fed serialized messages by hand (no graph)."""
    import contextlib

    import rclpy
    from rclpy.context import Context

    from delaystab_ros.graph.runner import reserve_domain_id
    stack = contextlib.ExitStack()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=reserve_domain_id(stack))
    node = BagRecorder(context=ctx, parameter_overrides=[
        Parameter('out_dir', value=str(tmp_path / 'bags'))])
    try:
        yield node, ctx, tmp_path / 'bags'
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        stack.close()


def _raw(msg):
    """
    Serialize ``msg`` to the bytes a raw subscription receives for it.

    rclpy's serialize_message returns the CDR stream followed by trailing
    alignment padding that DDS does not send (a 92-byte state comes out as
    100 bytes); trimmed to the serialized length, it is what goes over the
    wire (rosbags, which reads the bag, is strict about the length).
    """
    from rclpy.serialization import serialize_message

    from delaystab_ros.ros.common import type_name
    raw = serialize_message(msg)
    store = _store()
    msgdef = store.get_msgdef(type_name(type(msg)))
    _, pos = msgdef.deserialize_cdr_le(raw[4:], 0, msgdef.cls, store)
    return raw[:4 + pos]


def _store():
    from rosbags.typesys import Stores, get_typestore
    global _STORE
    if _STORE is None:
        _STORE = get_typestore(Stores.ROS2_JAZZY)
    return _STORE


_STORE = None


def _key(run):
    from delaystab_ros.ros.conversions import RunKey
    return RunKey(run, f'{run:016x}')


def _state(run, k, h_ns=1_000_000):
    from delaystab_ros.ros.conversions import vectors_to_msg
    return _raw(vectors_to_msg(np.array([[1.0 / (k + 1), 0.0, 0.1]]), ['x', 'y', 'z'],
                               k * h_ns, _key(run), step=k))


def _event(**fields):
    from delaystab_ros.ros.events import event_msg
    fields['run'] = _key(fields['run'])
    fields.setdefault('node', 'plant')
    return _raw(event_msg(**fields))


def _start(run, steps=3):
    return _event(event='start', run=run, system='planar', n=2, dim=3, batch=1, step=1e-3,
                  step_ns=1_000_000, duration=steps * 1e-3, steps=steps, mode='sim', t0_ns=0,
                  clock='sim', applied_members=1,
                  names=['x', 'y', 'z'], initial_state=[1.0, 0.0, 0.1], node='plant')


def test_recorder_lifecycle_early_messages_history_supersede_interrupt(lone_recorder):
    rec, _, out = lone_recorder
    closed = []
    rec.on_bag_closed = closed.append
    # A late joiner receives old runs' events (transient local): no bag for them.
    rec._on_event(_start(1), 5)
    rec._on_event(_event(event='end', run=1, t=3e-3, steps=3), 6)
    # Run 2: its first state overtakes the start event; log times offered out of order.
    rec._on_tagged(topics.STATE, _state(2, 0), 100)
    rec._on_event(_start(2), 90)
    for k in (1, 2):
        rec._on_tagged(topics.STATE, _state(2, k), 100 + k)
    rec._on_untagged('/clock', _raw(Clock()), 50)       # a clock behind: clamped
    rec._on_event(_event(event='end', run=2, t=3e-3, steps=3, applied=0), 110)
    assert rec.bag is not None                          # the last state is not in yet
    rec._on_tagged(topics.STATE, _state(2, 3), 120)
    assert [c['run'] for c in closed] == [2] and closed[0]['status'] == 'completed'
    rec._on_tagged(topics.APPLIED, _state(2, 3), 130)   # after its bag closed
    assert rec.late == {2: 1}
    # Run 3 is superseded by run 4 (a reset: the plant ends run 3 first), which the
    # shutdown interrupts.
    rec._on_event(_start(3), 200)
    rec._on_tagged(topics.STATE, _state(3, 0), 201)
    rec._on_event(_start(4), 300)
    rec._on_tagged(topics.STATE, _state(4, 0), 301)    # run 3 still on: held, not a reset
    assert rec.key.run == 3
    rec._on_event(_event(event='end', run=3, t=1e-3, steps=1, superseded_by=4), 302)
    assert rec.key.run == 4                            # its held state begins run 4
    rec.close()
    assert [(c['run'], c['status']) for c in closed] == [(2, 'completed'), (3, 'superseded'),
                                                         (4, 'interrupted')]
    assert sorted(os.listdir(out)) == ['run2_bag', 'run3_bag', 'run4_bag']
    messages = _mcap_messages(str(out / 'run2_bag'))
    assert [m[0] for m in messages] == [topics.RUN_EVENT, topics.STATE, topics.STATE,
                                        topics.STATE, '/clock', topics.RUN_EVENT, topics.STATE]
    assert [m[4] for m in messages] == [90, 100, 101, 102, 102, 110, 120]
    stamps = [header_of(m[5])[0] for m in messages if m[0] == topics.STATE]
    assert stamps == [0, 1_000_000, 2_000_000, 3_000_000]
    assert bagmod.bag_info(str(out / 'run4_bag'))['custom']['delaystab.status'] == 'interrupted'
    summary = bagmod.recompute_bag_summary(str(out / 'run2_bag'))
    assert summary['complete'] and summary['samples'] == 4 and summary['run'] == 2
    assert not bagmod.recompute_bag_summary(str(out / 'run3_bag'))['complete']
    rec.close()                                         # idempotent


def test_after_its_end_a_sim_run_bag_waits_while_its_last_states_still_come(
        lone_recorder, monkeypatch):
    from delaystab_ros.nodes import bag_recorder
    rec, _, out = lone_recorder
    now = [10 ** 12]
    monkeypatch.setattr(bag_recorder, 'steady_ns', lambda: now[0])
    closed = []
    rec.on_bag_closed = closed.append
    rec._on_event(_start(5), 1)
    rec._on_tagged(topics.STATE, _state(5, 0), 2)
    rec._on_event(_event(event='end', run=5, t=3e-3, steps=3, applied=0), 3)
    # States a stopped recorder missed come again by the writer's heartbeat: 4 s
    # apart, the last 12 s after the end event, more than the grace after it alone.
    for k in (1, 2, 3):
        now[0] += 4_000_000_000
        rec._watch()
        assert closed == [], k
        rec._on_tagged(topics.STATE, _state(5, k), 3 + k)
    assert [(c['run'], c['status'], c['complete']) for c in closed] == [(5, 'completed', True)]
    # States that stop coming: the bag closes the grace after the newest, their gap said.
    rec._on_event(_start(6), 10)
    rec._on_tagged(topics.STATE, _state(6, 0), 11)
    rec._on_event(_event(event='end', run=6, t=3e-3, steps=3, applied=0), 12)
    now[0] += bag_recorder.SIM_END_GRACE_NS
    rec._watch()
    assert len(closed) == 1
    now[0] += 1
    rec._watch()
    assert (closed[1]['run'], closed[1]['status'], closed[1]['complete'],
            closed[1]['missing_steps']) == (6, 'ended, states missing', False, [[1, 3]])


def test_recorded_type_hashes_are_the_ones_rclpy_advertises(lone_recorder):
    from delaystab_ros.nodes.bag_recorder import TOPICS
    rec, ctx, _ = lone_recorder
    for name in DEFAULT_TOPICS:
        pub = rec.create_publisher(TOPICS[name][0], name, 10)
        infos = rec.get_publishers_info_by_topic(name)
        assert infos and {str(i.topic_type_hash) for i in infos} == {rec.specs[name][2]}, name
        rec.destroy_publisher(pub)


def test_bad_topics_parameter_is_refused_with_a_reason(lone_recorder):
    _, ctx, tmp = lone_recorder
    with pytest.raises(ValueError,
                       match=r"topics: must be a non-empty subset .*unknown \['/tf'\]"):
        BagRecorder(context=ctx, parameter_overrides=[
            Parameter('out_dir', value=str(tmp)),
            Parameter('topics', value=[topics.STATE, '/tf'])])
    with pytest.raises(ValueError, match='storage: expected one of'):
        BagRecorder(context=ctx, parameter_overrides=[Parameter('storage', value='sqlite3')])


def test_a_parameter_change_in_a_bag_takes_effect_where_the_monitor_put_it(tmp_path):
    # The controller says when it changed alpha by the stamp of the first state it used
    # it on; the plant's applied records (50 to a message) say when that control was
    # applied. Rebuilt from the bag, the change lands at the monitor's step exactly.
    recorders = []

    def recorder(ctx):
        recorders.append(BagRecorder(context=ctx, parameter_overrides=[
            Parameter('out_dir', value=str(tmp_path / 'bags')),
            Parameter('use_sim_time', value=True)]))
        return recorders[-1]
    params = graph_params(1.0, 0.1, [1.0, 0.0, 0.3], step=1e-3, duration=0.5,
                          out_dir=str(tmp_path / 'monitor'))
    result = run_graph(params, schedule=[(0.237, 'controller', 'alpha', 0.8)],
                       extra_nodes=[recorder])
    monitor = [e for e in result.events() if e['event'] == 'parameter']
    assert [(e['name'], e['value'], e['step']) for e in monitor] == [('alpha', 0.8, 237)]
    record = tmp_path / 'record'
    bagmod.bag_to_record(str(tmp_path / 'bags' / 'run1_bag'), str(record))
    rebuilt = [json.loads(line) for line in open(record / 'events.jsonl')]
    rebuilt = [e for e in rebuilt if e['event'] == 'parameter']
    assert [(e['name'], e['value'], e['step'], e['t']) for e in rebuilt] == \
        [(e['name'], e['value'], e['step'], e['t']) for e in monitor]


def test_bag_summary_follows_the_monitor_rules_for_gaps_repeats_and_conflicts(lone_recorder):
    # The bag replay drives the monitor's ingestion: a state offered again is a
    # repeat, a second different state of a step is a conflict (incomplete), a
    # missing step is a gap with the monitor's times.
    from delaystab_ros.ros.conversions import vectors_to_msg
    rec, _, out = lone_recorder
    rec._on_event(_start(5, steps=4), 10)
    for i, k in enumerate((0, 1, 1)):
        rec._on_tagged(topics.STATE, _state(5, k), 11 + i)
    other = _raw(vectors_to_msg(np.array([[0.25, 0.0, 0.1]]), ['x', 'y', 'z'], 1_000_000,
                                _key(5), step=1))
    rec._on_tagged(topics.STATE, other, 14)              # step 1 again, different
    for i, k in enumerate((3, 4)):                        # step 2 never comes
        rec._on_tagged(topics.STATE, _state(5, k), 15 + i)
    rec._on_event(_event(event='end', run=5, t=4e-3, steps=4, applied=0), 20)
    rec.close()
    summary = bagmod.recompute_bag_summary(str(out / 'run5_bag'))
    assert summary['complete'] is False and summary['conflicts'] == 1
    assert summary['gaps'] == [{'from_step': 2, 'to_step': 2, 't_from': 2e-3, 't_to': 2e-3}]
    assert (summary['states_in_bag'], summary['states_repeated'], summary['samples']) == \
        (6, 2, 4)
    assert summary['final_state'] == pytest.approx([1 / 5, 0.0, 0.1], abs=0)
    t, _, _ = bagmod.read_bag_states(str(out / 'run5_bag'))
    assert t.tolist() == [0.0, 1e-3, 3e-3, 4e-3]
