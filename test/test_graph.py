"""The node graph in one process, on a real executor: twin equality, determinism, parameters."""
import json
import os
import subprocess
import sys

from delaystab_ros.core.sampled import simulate_sampled
from delaystab_ros.core.systems import planar, so3, so3_to_state
from delaystab_ros.graph.params import graph_params
from delaystab_ros.graph.runner import GraphSession, run_graph, RunError
from delaystab_ros.graph.scenario import load_params_file
from delaystab_ros.ros import topics
from delaystab_ros.ros.params_file import ParamsFileError
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.graph


def twin_trajectory(system, alpha, delay, init, duration, step, history):
    res = simulate_sampled(system, alpha, delay, np.reshape(init, (-1, system.dim)), duration,
                           step, history=history)
    return res.t, np.moveaxis(res.y, -1, 0)  # (n_points, batch, dim)


def graph_trajectory(result, batch):
    data = np.loadtxt(os.path.join(result.directory, 'trajectory.csv'), delimiter=',',
                      skiprows=1, ndmin=2)
    t = data[::batch, 0]
    return t, data[:, 2:].reshape(len(t), batch, -1)


@pytest.mark.parametrize('history', ['iota+', 'constant'])
def test_planar_graph_equals_sampled_twin(tmp_path, history):
    init = [1.0, 0.0, 0.3, 0.5, -0.4, -0.2]
    params = graph_params(1.0, 0.1, init, step=1e-3, duration=1.0, history=history,
                          out_dir=str(tmp_path))
    result = run_graph(params)
    t, y = graph_trajectory(result, 2)
    tt, ty = twin_trajectory(planar(), 1.0, 0.1, init, 1.0, 1e-3, history)
    assert len(t) == len(tt) == 1001
    np.testing.assert_allclose(t, tt, rtol=0, atol=1e-12)
    assert np.max(np.abs(y - ty)) <= 1e-12
    # The run switched and the histories differ, so the comparison had teeth.
    assert result.summary['switches'][1] > 0
    assert result.summary['carried_delay']['mean'] == pytest.approx(0.1, abs=1e-12)


def test_so3_graph_equals_sampled_twin(tmp_path):
    init = so3_to_state([0.2, 1.1, 1.1], [3.0, -0.2, 0.1])
    params = graph_params(0.8, 0.05, init, step=2e-3, duration=1.0, history='iota',
                          system='so3', n=3, out_dir=str(tmp_path))
    result = run_graph(params)
    t, y = graph_trajectory(result, 1)
    tt, ty = twin_trajectory(so3(), 0.8, 0.05, init, 1.0, 2e-3, 'iota')
    np.testing.assert_allclose(t, tt, rtol=0, atol=1e-12)
    assert np.max(np.abs(y - ty)) <= 1e-12
    assert y.shape[-1] == 6


def test_successive_runs_over_the_reset_service_each_equal_their_twin(tmp_path):
    # A tau sweep in one graph: the relay's delay and the gains change between runs.
    init = [1.0, 0.0, 0.3, 0.5, -0.4, -0.2]
    params = graph_params(1.0, 0.1, init, step=1e-3, duration=0.6, out_dir=str(tmp_path))
    cases = [(1.0, 0.1), (1.0, 0.03), (0.7, 0.25)]
    with GraphSession(params) as session:
        results = [session.run({'delay_relay': {'delay': tau, 'alpha': alpha},
                                'controller': {'alpha': alpha}}) for alpha, tau in cases]
        with pytest.raises(RunError, match='delay'):
            session.run({'delay_relay': {'delay': 5.0}})   # beyond max_delay: refused
        with pytest.raises(RunError, match='read-only'):
            session.run({'plant': {'step': 2e-3}})
        with pytest.raises(RunError, match='max_delay'):   # checked before anything is set
            session.run({'controller': {'alpha': 0.3}, 'delay_relay': {'delay': 5.0}})
        again = session.run()                               # the last values stay
    assert again.parameters['delay_relay']['delay'] == 0.25
    assert again.parameters['controller']['alpha'] == 0.7
    assert again.summary['final_state'] == results[2].summary['final_state']
    assert all(r.summary['late_controls'] == 0 for r in results + [again])
    # A change between runs is on the record of the run it belongs to, from t = 0.
    changes = [(e['node'], e['name'], e['value'], e['t']) for e in results[2].events()
               if e['event'] == 'parameter']
    assert ('controller', 'alpha', 0.7, 0.0) in changes
    assert ('delay_relay', 'delay', 0.25, 0.0) in changes
    assert not [e for e in results[1].events() if e['event'] == 'parameter'
                and e.get('value') in (0.7, 0.25)]
    for (alpha, tau), result in zip(cases, results):
        t, y = graph_trajectory(result, 2)
        tt, ty = twin_trajectory(planar(), alpha, tau, init, 0.6, 1e-3, 'iota+')
        assert len(t) == 601 and np.max(np.abs(y - ty)) <= 1e-12, (alpha, tau)
        assert result.summary['carried_delay']['mean'] == pytest.approx(tau, abs=1e-12)
    assert [r.summary['run'] for r in results] == [1, 2, 3]
    assert [os.path.basename(r.directory) for r in results] == ['run1', 'run2', 'run3']
    # The runs differ (a test that could not tell them apart would prove nothing).
    assert results[0].summary['final_state'] != results[1].summary['final_state']


def _spinner(seconds):
    return subprocess.Popen([sys.executable, '-c',
                             f'import time\nt=time.time()\nwhile time.time()-t<{seconds}: pass'])


def test_runs_are_bitwise_identical_also_under_load(tmp_path):
    init = [1.0, 0.0, 0.6]
    runs = []
    for i, load in enumerate([False, False, True]):
        spin = [_spinner(60), _spinner(60)] if load else []
        try:
            params = graph_params(1.0, 0.1, init, step=1e-3, duration=1.5,
                                  out_dir=str(tmp_path / f'r{i}'))
            result = run_graph(params, executor='events' if i != 1 else 'single')
        finally:
            for p in spin:
                p.kill()
                p.wait()
        with open(os.path.join(result.directory, 'trajectory.csv'), 'rb') as f:
            runs.append(f.read())
    assert runs[0] == runs[1] == runs[2]
    assert len(runs[0].splitlines()) == 1502


@pytest.mark.parametrize('placement', ['actuator', 'split'])
def test_delay_placement_gives_the_same_dynamics(tmp_path, placement):
    init = [1.0, 0.0, 0.3]
    params = graph_params(1.0, 0.1, init, step=1e-3, duration=1.0, out_dir=str(tmp_path))
    result = run_graph(params, placement=placement)
    t, y = graph_trajectory(result, 1)
    tt, ty = twin_trajectory(planar(), 1.0, 0.1, init, 1.0, 1e-3, 'iota+')
    assert np.max(np.abs(y - ty)) <= 1e-12
    assert result.summary['switches'] > 0


class ParamSetter(Node):
    """Sets parameters through the parameter services (as `ros2 param set`) once t >= at."""

    def __init__(self, context, at, changes):
        super().__init__('param_setter', context=context)
        self.at, self.changes, self.results = at, changes, {}
        self.param_clients = {n: AsyncParameterClient(self, n) for n, _, _ in changes}
        self.sub = self.create_subscription(JointState, topics.STATE, self._on_state,
                                            topics.DATA_QOS)
        self.sent = False

    def _on_state(self, msg):
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if self.sent or t < self.at:
            return
        self.sent = True
        for node, name, value in self.changes:
            future = self.param_clients[node].set_parameters([Parameter(name, value=value)])
            future.add_done_callback(
                lambda f, key=(node, name, repr(value)): self.results.__setitem__(key, f.result()))


def test_runtime_changes_take_effect_at_a_recorded_step_and_replay_bitwise(tmp_path):
    init = [1.0, 0.0, 0.3]
    changes = [('controller', 'alpha', 0.7), ('delay_relay', 'delay', 0.05),
               ('delay_relay', 'delay', -0.1), ('delay_relay', 'delay', 1.5),
               ('controller', 'alpha', float('nan')), ('controller', 'alpha', 2),
               ('plant', 'initial_state', [1.0, 0.0])]
    setters = []

    def make(ctx):
        setters.append(ParamSetter(ctx, 0.3, changes))
        return setters[0]
    live = run_graph(graph_params(1.0, 0.1, init, step=1e-3, duration=2.0,
                                  out_dir=str(tmp_path / 'live')), extra_nodes=[make])
    results = setters[0].results
    assert len(results) == len(changes)
    ok = {k: r.results[0].successful for k, r in results.items()}
    reasons = {k: r.results[0].reason for k, r in results.items()}
    assert ok[('controller', 'alpha', '0.7')] and ok[('delay_relay', 'delay', '0.05')]
    for key in [('delay_relay', 'delay', '-0.1'), ('delay_relay', 'delay', '1.5'),
                ('controller', 'alpha', 'nan'), ('controller', 'alpha', '2'),
                ('plant', 'initial_state', '[1.0, 0.0]')]:
        assert not ok[key], key
        assert key[1] in reasons[key]
    assert 'max_delay' in reasons[('delay_relay', 'delay', '1.5')]
    # Our reason, not rclpy's range check: it names the limit max_delay sets.
    assert 'max_delay = 1.0' in reasons[('delay_relay', 'delay', '-0.1')]
    assert 'integer' in reasons[('controller', 'alpha', '2')]
    events = [e for e in live.events() if e['event'] == 'parameter']
    by_name = {e['name']: e for e in events}
    assert set(by_name) == {'alpha', 'delay'}
    t_alpha, t_delay = by_name['alpha']['t'], by_name['delay']['t']
    assert 0.3 <= t_alpha < 2.0 and 0.3 <= t_delay < 2.0
    # Sim mode has no transport: what a control carried beyond the relay's hold is 0,
    # also for records sent after the change in one message with earlier ones.
    latency = live.summary['transport_latency']
    assert max(abs(latency['min']), abs(latency['max'])) < 1e-9, latency
    assert live.summary['carried_delay']['min'] == pytest.approx(0.05, abs=1e-9)
    assert live.summary['carried_delay']['max'] == pytest.approx(0.1, abs=1e-9)
    # The live run differs from an unchanged run after the changes ...
    t, y_live = graph_trajectory(live, 1)
    _, y_plain = twin_trajectory(planar(), 1.0, 0.1, init, 2.0, 1e-3, 'iota+')
    first = min(t_alpha, t_delay)
    k = int(round(first / 1e-3))
    np.testing.assert_array_equal(y_live[:k + 1], y_plain[:k + 1])
    assert np.max(np.abs(y_live[k + 2:] - y_plain[k + 2:])) > 1e-6
    # ... and replaying the recorded schedule reproduces it bit for bit.
    schedule = [(e['t'], e['node'], e['name'], e['value']) for e in events]
    replay = run_graph(graph_params(1.0, 0.1, init, step=1e-3, duration=2.0,
                                    out_dir=str(tmp_path / 'replay')), schedule=schedule)
    _, y_replay = graph_trajectory(replay, 1)
    np.testing.assert_array_equal(y_replay, y_live)


def test_every_change_of_a_schedule_takes_effect_at_its_own_step(tmp_path):
    """Three changes at three times: each on record at its step, the run as a twin says."""
    init = [1.0, 0.0, 0.3]
    schedule = [(0.1, 'controller', 'alpha', 0.8), (0.25, 'delay_relay', 'delay', 0.05),
                (0.4, 'controller', 'alpha', 1.3)]
    run = run_graph(graph_params(1.0, 0.1, init, step=1e-3, duration=0.6,
                                 out_dir=str(tmp_path)), schedule=schedule)
    events = [(e['t'], e['node'], e['name'], e['value']) for e in run.events()
              if e['event'] == 'parameter']
    assert [(round(t, 9), node, name, value) for t, node, name, value in events] == \
        [(0.1, 'controller', 'alpha', 0.8), (0.25, 'delay_relay', 'delay', 0.05),
         (0.4, 'controller', 'alpha', 1.3)]
    # The twin with the same gains piecewise: equal up to the first change, then the
    # recorded run differs from a run that kept alpha = 0.8 after t = 0.4.
    t, y = graph_trajectory(run, 1)
    kept = run_graph(graph_params(1.0, 0.1, init, step=1e-3, duration=0.6,
                                  out_dir=str(tmp_path / 'kept')), schedule=schedule[:2])
    _, y_kept = graph_trajectory(kept, 1)
    k = int(round(0.4 / 1e-3))
    np.testing.assert_array_equal(y[:k + 1], y_kept[:k + 1])
    assert np.max(np.abs(y[k + 2:] - y_kept[k + 2:])) > 1e-6


def test_schedule_with_a_bad_value_is_refused_with_its_reason(tmp_path):
    params = graph_params(1.0, 0.1, [1.0, 0.0, 0.3], duration=0.2, out_dir=str(tmp_path))
    with pytest.raises(RunError, match=r'delay.*max_delay'):
        run_graph(params, schedule=[(0.05, 'delay_relay', 'delay', 5.0)])


def test_bad_start_parameters_fail_loudly(tmp_path):
    params = graph_params(1.0, 0.1, [1.0, 0.0, 0.3], duration=0.2, out_dir=str(tmp_path))
    params['plant']['initial_state'] = [1.0, 0.0]
    with pytest.raises(ValueError, match=r'initial_state.*length 3'):
        run_graph(params)
    params = graph_params(1.0, 0.1, [1.0, 0.0, 0.3], duration=0.2, out_dir=str(tmp_path))
    params['controller']['alpha'] = 1
    with pytest.raises(ValueError, match=r'alpha: expected a double'):
        run_graph(params)


def test_params_file_errors_name_the_problem(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('plant: [1, 2\n')
    with pytest.raises(ParamsFileError, match='not valid YAML'):
        load_params_file(bad)
    bad.write_text('plant:\n  step: 0.1\n')
    with pytest.raises(ParamsFileError, match='ros__parameters'):
        load_params_file(bad)
    good = tmp_path / 'good.yaml'
    good.write_text('/**:\n  ros__parameters:\n    alpha: 0.5\n'
                    'controller:\n  ros__parameters:\n    alpha: 0.7\n')
    p = load_params_file(good)
    assert p['controller']['alpha'] == 0.7 and p['delay_relay']['alpha'] == 0.5


def test_demo_config_is_a_valid_scenario(tmp_path):
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = load_params_file(os.path.join(repo, 'config', 'demo.yaml'))
    p['plant']['duration'] = 0.5
    p['monitor']['out_dir'] = str(tmp_path)
    result = run_graph(p)
    assert result.summary['status'] == 'completed'
    assert result.summary['states_received'] == 501
    with open(os.path.join(result.directory, 'run.json')) as f:
        assert json.load(f)['initial_state'] == [1.0, 0.0, 0.55]


def test_a_second_run_into_the_same_folder_gets_its_own_record(tmp_path):
    first = run_graph(graph_params(1.0, 0.1, [1.0, 0.0, 0.3], duration=0.2,
                                   out_dir=str(tmp_path)))
    second = run_graph(graph_params(1.0, 0.1, [1.0, 0.0, 0.7], duration=0.2,
                                    out_dir=str(tmp_path)))
    assert first.directory != second.directory
    assert second.directory.endswith('run1_part2')
    t, y = graph_trajectory(second, 1)
    assert y[0, 0, 2] == 0.7 and graph_trajectory(first, 1)[1][0, 0, 2] == 0.3


def test_an_atomic_set_with_one_bad_value_changes_nothing(tmp_path):
    from delaystab_ros.nodes.delay_relay import DelayRelay
    import contextlib
    from graph_helpers import new_context
    with contextlib.ExitStack() as stack:
        ctx = new_context(stack)
        relay = DelayRelay(context=ctx)
        result = relay.set_parameters_atomically([Parameter('delay', value=0.05),
                                                  Parameter('alpha', value=float('nan'))])
        assert not result.successful and 'alpha' in result.reason
        assert relay.get_parameter('delay').value == 0.1
        assert relay.changed == []      # no event will claim a change that never happened
        relay.destroy_node()
