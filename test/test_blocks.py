"""Sim mode's blocks: the same numbers at every block size, in the core and through the graph."""
import json
import os

from delaystab_ros.core.convergence import ConvergenceTracker
from delaystab_ros.core.sampled import SampledTwin, simulate_sampled
from delaystab_ros.core.systems import planar, sln, so3, son
from delaystab_ros.graph.params import graph_params
from delaystab_ros.graph.runner import GraphSession
from delaystab_ros.ros import topics
from delaystab_ros.ros.conversions import MessageError, msg_to_block, vectors_to_msg
import numpy as np
import pytest

SYSTEMS = [planar(), so3(), son(4), sln(3)]


@pytest.mark.parametrize('batch', [4, 300])   # running sums by accumulate / by rows
@pytest.mark.parametrize('system', SYSTEMS, ids=lambda s: s.name)
def test_a_block_of_held_controls_is_bitwise_the_steps_one_by_one(system, batch):
    rng = np.random.default_rng(7)
    state = rng.normal(size=(batch, system.dim))
    controls = rng.normal(size=(53, batch, system.n_x))
    one_by_one, s = [], state
    for u in controls:
        s = system.step_held(s, u, 1e-3)
        one_by_one.append(s)
    assert np.array_equal(system.step_held_block(state, controls, 1e-3), np.array(one_by_one))
    # Not a tautology: a running sum started from zero and added to the state after
    # (the obvious vectorisation) rounds differently.
    naive = state[..., :system.n_x] + np.cumsum(1e-3 * controls, axis=0)
    assert not np.array_equal(naive, np.array(one_by_one)[..., :system.n_x])


@pytest.mark.parametrize('b', [1, 3, 10])
def test_the_twin_in_blocks_is_bitwise_the_twin_step_by_step(b):
    p = [[1.0, 0.0, 0.3], [0.5, -0.4, -0.2]]
    steps, blocks = (SampledTwin(planar(), 1.0, 0.01, p, 1e-3) for _ in range(2))
    assert blocks.max_block == 10
    for _ in range(900 // b):
        states = blocks.step_block(b)
        for i in range(b):
            assert np.array_equal(states[i], steps.step())
    assert np.array_equal(blocks.switches.counts, steps.switches.counts)
    for a, c in zip(blocks.switches.per_member(), steps.switches.per_member()):
        assert np.array_equal(a, c)
    assert blocks.switches.counts.sum() > 0
    with pytest.raises(ValueError, match='1 to 10 steps'):
        blocks.step_block(11)


def test_the_tracker_sums_in_sample_order_so_blocks_change_no_number():
    rng = np.random.default_rng(3)
    states = rng.normal(size=(500, 3, 3)) * np.exp(-np.linspace(0, 5, 500))[:, None, None]
    ts = np.arange(500) * 0.01
    one, blocked = (ConvergenceTracker(planar(), states[0], (0.5, 4.0)) for _ in range(2))
    for t, s in zip(ts, states):
        one.update(t, s)
    for lo in range(0, 500, 37):
        blocked.update_block(ts[lo:lo + 37], states[lo:lo + 37])
    assert one.summary() == blocked.summary()
    assert one.summary()['switches'] != [0, 0, 0]


def test_a_block_message_is_whole_samples_of_the_batch():
    names = ['x', 'y', 'z']
    msg = vectors_to_msg(np.arange(18.0).reshape(6, 3), names, 0, 1, step=0)
    block, _, tag = msg_to_block(msg, names, 'position', 2)
    assert block.shape == (3, 2, 3) and block[1, 0].tolist() == [6.0, 7.0, 8.0]
    with pytest.raises(MessageError, match='not whole samples of 4'):
        msg_to_block(msg, names, 'position', 4)
    with pytest.raises(MessageError, match='more than the 2'):
        msg_to_block(msg, names, 'position', 2, most=2)


def test_the_release_count_is_the_delay_in_steps_within_the_byte_budget():
    assert topics.release_count(0, 1 << 20, 100, 1, 3) == 100
    assert topics.release_count(0, 1 << 20, 100, 10_000, 3) == 4      # 240 kB a sample
    assert topics.release_count(0, 1 << 20, 100, 100_000, 3) == 1     # never 0
    assert topics.release_count(7, 1 << 20, 100, 1, 3) == 7
    assert topics.release_count(500, 1 << 20, 100, 1, 3) == 100
    assert topics.release_count(0, 1 << 20, 0, 1, 3) == 1             # tau = 0
    every = topics.PROGRESS_EVERY
    assert [topics.reports_progress(f, c) for f, c in
            ((0, 1), (1, every - 1), (1, every), (every + every // 2, 7), (2 * every - 1, 1),
             (2 * every, 1), (every - 3, 7))] == \
        [True, False, True, False, False, True, True]


def _trajectory(result):
    data = np.loadtxt(os.path.join(result.directory, 'trajectory.csv'), delimiter=',',
                      skiprows=1, ndmin=2)
    return data


def _controls(result):
    return np.loadtxt(os.path.join(result.directory, 'controls.csv'), delimiter=',',
                      skiprows=1, ndmin=2)


@pytest.mark.graph
def test_the_graph_equals_the_twin_bitwise_at_every_block_size(tmp_path):
    init = [1.0, 0.0, 0.3, 0.5, -0.4, -0.2]
    N = 1000
    params = graph_params(1.0, 0.1, init, step=1e-3, duration=N * 1e-3, out_dir=str(tmp_path))
    # The relay's ring just holds the delay (102 slots): blocks wrap around its end.
    params['delay_relay']['max_delay'] = 0.1
    twin = simulate_sampled(planar(), 1.0, 0.1, np.reshape(init, (2, 3)), 1.0, 1e-3)
    expected = np.moveaxis(twin.y, -1, 0).reshape(-1, 3)
    records = {}
    with GraphSession(params) as session:
        for block, messages in ((1, 1 + N), (7, 1 + -(-N // 7)), (0, 1 + N // 100)):
            result = session.run({'plant': {'block': block}})
            data = _trajectory(result)
            assert np.array_equal(data[:, 2:], expected), block      # bitwise, not 1e-12
            # Each sample's time from its own stamp, as if it had come alone.
            assert np.array_equal(data[::2, 0], np.arange(N + 1) * 1_000_000 / 1e9)
            assert result.summary['state_messages'] == messages
            assert result.summary['complete'] is True
            records[block] = (result.summary, _controls(result))
    per_run = ('run', 'record', 'wall_time', 'steps_per_second', 'state_messages')
    summaries = {b: {k: v for k, v in s.items() if k not in per_run}
                 for b, (s, _) in records.items()}
    assert summaries[1] == summaries[7] == summaries[0]
    assert np.array_equal(records[1][1], records[0][1]) and len(records[0][1]) == 2 * N
    assert summaries[0]['switches'][1] > 0


@pytest.mark.graph
def test_a_scheduled_change_splits_the_block_where_it_takes_effect(tmp_path):
    # Step 237 is inside a block of 100: the plant stops there, the change is made,
    # and the run is the one-sample-a-message run bit for bit.
    params = graph_params(1.0, 0.1, [1.0, 0.0, 0.3], step=1e-3, duration=0.5,
                          out_dir=str(tmp_path))
    runs = {}
    with GraphSession(params) as session:
        for block in (1, 0):
            result = session.run({'plant': {'block': block}},
                                 schedule=[(0.237, 'controller', 'alpha', 0.8),
                                           (0.3107, 'delay_relay', 'delay', 0.05)])
            changes = [(e['name'], e['value'], e['step']) for e in result.events()
                       if e['event'] == 'parameter']
            runs[block] = (_trajectory(result), _controls(result), changes, result.summary)
            session.run({'controller': {'alpha': 1.0}, 'delay_relay': {'delay': 0.1}})
    assert np.array_equal(runs[1][0], runs[0][0]) and np.array_equal(runs[1][1], runs[0][1])
    assert runs[1][2] == runs[0][2] == [('alpha', 0.8, 237), ('delay', 0.05, 311)]
    assert runs[0][3]['state_messages'] < runs[1][3]['state_messages'] // 20


@pytest.mark.graph
def test_the_monitor_taking_states_together_writes_what_it_writes_one_by_one(
        tmp_path, monkeypatch):
    from delaystab_ros.nodes import monitor
    # Two members (switches of each), every 3rd state written, then every 2nd from a
    # change mid-run: which rows a gathered block writes depends on where it starts.
    params = graph_params(1.0, 0.1, [1.0, 0.0, 0.3, -0.5, 0.4, 0.6], step=1e-3,
                          duration=0.9, out_dir=str(tmp_path), record_every=3)
    from delaystab_ros.record.ingest import RunIngest
    files = ('trajectory.csv', 'controls.csv', 'switches.csv', 'events.jsonl')
    runs, takes = {}, []
    taking = RunIngest.states

    def counted(self, *args, **kwargs):
        takes[-1] += 1
        return taking(self, *args, **kwargs)
    monkeypatch.setattr(RunIngest, 'states', counted)
    with GraphSession(params) as session:
        for gather in (monitor.GATHER_SAMPLES, 1):
            monkeypatch.setattr(monitor, 'GATHER_SAMPLES', gather)
            takes.append(0)
            result = session.run({'plant': {'block': 1}, 'monitor': {'record_every': 3}},
                                 schedule=[(0.4213, 'monitor', 'record_every', 2)])
            texts = {}
            for name in files:
                with open(os.path.join(result.directory, name)) as f:
                    texts[name] = f.read()
            texts['events.jsonl'] = [json.loads(line)['event'] for line in
                                     texts['events.jsonl'].splitlines()]
            runs[gather] = (texts, {k: v for k, v in result.summary.items()
                                    if k not in ('run', 'record', 'wall_time',
                                                 'steps_per_second')})
    gathered, alone = runs[monitor.GATHER_SAMPLES], runs[1]
    assert gathered == alone
    # 901 states: taken one by one, and (a block at each 200th step, the change, the end)
    # in a handful of blocks.
    assert takes[1] == 901 and takes[0] <= 10
    rows = gathered[0]['trajectory.csv'].splitlines()[1:]
    assert len(rows) == 2 * (len(range(0, 421, 3)) + len(range(422, 901, 2)))
    assert gathered[1]['complete'] is True and sum(gathered[1]['switches']) > 0
    assert len(gathered[0]['switches.csv'].splitlines()) > 3


def test_a_block_offered_again_must_be_the_same_block_whole():
    from delaystab_ros.record.ingest import CONFLICT, REFUSED, REPEAT, RunIngest, TAKEN
    from delaystab_ros.ros.conversions import Tag
    cfg = {'system': 'planar', 'n': 2, 'batch': 1, 'run': 1, 'key': '0' * 16, 'step': 1e-3,
           'step_ns': 1_000_000, 'mode': 'sim', 'initial_state': [1.0, 0.0, 0.3], 'dim': 3,
           'applied_members': 1, 'duration': 1.0, 'steps': 1000}
    ingest = RunIngest(cfg)
    block = np.random.default_rng(1).normal(size=(9, 1, 3))

    def offer(k, states):
        return ingest.states(Tag(1, '0' * 16, k), states, k * 1_000_000).verdict
    assert offer(0, block[:1]) == TAKEN and offer(1, block[1:]) == TAKEN
    assert offer(1, block[1:].copy()) == REPEAT
    assert offer(5, block[5:].copy()) == REPEAT        # its tail, unchanged
    forged = block[1:].copy()
    forged[2] += 1e-9                                  # the last sample still the real one
    assert offer(1, forged) == CONFLICT and ingest.conflicts == 1
    assert offer(0, block) == REFUSED                  # starts before the block taken last


def test_a_state_claiming_more_values_than_its_bytes_is_not_counted():
    from rclpy.serialization import serialize_message
    from delaystab_ros.nodes.bag_recorder import position_count
    from sensor_msgs.msg import JointState
    raw = bytearray(serialize_message(JointState(name=['x', 'y', 'z'],
                                                 position=[0.0, 1.0, 2.0])))
    assert position_count(bytes(raw)) == 3
    # The position count: the last 3 before the doubles (velocity and effort are empty).
    at = raw.rfind((3).to_bytes(4, 'little'), 0, len(raw) - 3 * 8 - 8)
    raw[at:at + 4] = (10 ** 9).to_bytes(4, 'little')
    with pytest.raises(ValueError, match='claims 1000000000 values'):
        position_count(bytes(raw))


@pytest.mark.graph
@pytest.mark.parametrize('placement', ['actuator', 'split'])
def test_blocks_through_an_actuator_side_relay_change_no_number(tmp_path, placement):
    from delaystab_ros.graph.runner import run_graph
    params = graph_params(1.0, 0.1, [1.0, 0.0, 0.3], step=1e-3, duration=0.6,
                          out_dir=str(tmp_path))
    runs = {}
    for block in (1, 0):
        params['plant']['block'] = block
        result = run_graph(params, placement=placement)
        assert result.summary['complete'] is True, result.summary
        runs[block] = (_trajectory(result), result.summary['state_messages'])
    assert np.array_equal(runs[1][0], runs[0][0])
    if placement == 'split':    # blocks of the sensor side's 50 steps
        assert runs[0][1] < runs[1][1] // 10
    else:   # no delay before the controller: no slack to send ahead, one sample a message
        assert runs[0][1] == runs[1][1]
