"""
Wall mode: the DDE through real message latency, four OS processes, steady clock.

The nodes run from the colcon install (the ``install`` fixture of
test_processes), as `ros2 run` would start them, with a bag recorder beside
them.  Waits are bounded polls on files the monitor writes.
"""
from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
import shutil
import subprocess
import time

from delaystab_ros.graph.params import compare_with_reference
from delaystab_ros.graph.runner import read_trajectory
from delaystab_ros.ros import topics
from delaystab_ros.ros.conversions import time_to_ns
from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
import test_processes
from test_processes import NodeGraph, reserved_domain_id
import yaml

# The module-scoped ``install`` fixture of test_processes, requested by name below.
install = test_processes.install

pytestmark = pytest.mark.graph

DELAY = 0.1
LOOP = ('monitor', 'delay_relay', 'controller', 'plant')
# Each node costs ~0.3-0.5 of a core at 1 kHz (rclpy's per-message cost), so
# the recorder joins only the run that checks the bag: five nodes at 1 kHz
# would saturate this 2-core machine and the latency measured would be the
# machine's, not the loop's.
WALL_NODES = ('monitor', 'bag_recorder', 'delay_relay', 'controller', 'plant')


def wall_params(tmp: Path, out: Path, duration=8.0, relay=None, plant=None,
                monitor=None) -> Path:
    params = {
        '/**': {'ros__parameters': {'use_sim_time': False}},
        'plant': {'ros__parameters': {'mode': 'wall', 'duration': duration, 'step': 1e-3,
                                      'initial_state': [1.0, 0.0, 0.3], 'peer_timeout': 1.0,
                                      **(plant or {})}},
        'delay_relay': {'ros__parameters': {'mode': 'wall', 'delay': DELAY, **(relay or {})}},
        'monitor': {'ros__parameters': {'out_dir': str(out), 'peer_timeout': 1.0,
                                        **(monitor or {})}},
        'bag_recorder': {'ros__parameters': {'out_dir': str(out / 'bags')}},
    }
    path = tmp / 'wall.yaml'
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def summary_of(graph, out: Path, run=1, timeout=60.0):
    path = out / f'run{run}' / 'summary.json'
    graph.wait_for(path.exists, f'run{run}/summary.json', timeout=timeout)
    return json.loads(path.read_text())


def test_wall_run_matches_the_dde_at_the_measured_delay(install, tmp_path):
    """
    Match the DDE at the measured delay in a wall-clock run.

    The 2 % match assumes what the DDE assumes, one constant delay. A scheduling stall
    on this 2-core machine (four Python nodes at 1 kHz use ~1.6 cores) can hold a
    message 40 ms near a switch; such a run is reported, not judged, and run again
    (at most three times). Every run must still converge with the delay accounted for.
    """
    clean = None
    for attempt in range(3):
        out = tmp_path / f'out{attempt}'
        # h = 2 ms: at 1 ms four Python nodes take ~1.7 of this machine's 2 cores and
        # the tail of the delay is the machine's, not the loop's (README, "Wall mode
        # under load": p99 106-590 ms at 1 ms, 103-108 ms at 2 ms). Every 2nd state on
        # disk (250 Hz resolves z(t)): CPU the loop keeps.
        params = wall_params(tmp_path, out, plant={'step': 2e-3},
                             monitor={'record_every': 2})
        logs = tmp_path / f'a{attempt}'
        logs.mkdir()
        with reserved_domain_id() as domain, NodeGraph(install, params, domain, logs) as graph:
            graph.start(LOOP)
            s = summary_of(graph, out)
        why = json.dumps(s)
        assert s['status'] == 'completed' and s['mode'] == 'wall', why
        assert s['converged'], why
        eff, transport = s['carried_delay'], s['transport_latency']
        assert eff['count'] > 1000, why
        # Effective delay = the relay's hold + transport + the wait for the next tick.
        assert abs(eff['mean'] - (DELAY + transport['mean'])) < 2e-3, why
        # (stamps are float seconds near 1.8e9 in the record: 1e-6 s of slack)
        assert eff['p50'] <= eff['p99'] <= eff['max'] and eff['min'] >= DELAY - 1e-6, why
        for key in ('missed_ticks', 'late_ticks', 'stale_ticks'):
            assert key in s, key
        if eff['p99'] <= DELAY + 0.01:
            clean = (out, s)
            break
        print(f'attempt {attempt}: loop stalled by the machine (p99 delay {eff["p99"]:.4f} s)')
    assert clean is not None, 'three runs in a row had delay spikes over 10 ms'
    out, s = clean
    cmp = compare_with_reference(str(out / 'run1'), s, 1.0)
    assert cmp['reference_converged'] and cmp['graph_converged']
    assert cmp['max_z_deviation_relative'] < 0.02, cmp


def test_a_wall_run_bag_matches_its_csv_record(install, tmp_path):
    out = tmp_path / 'out'
    params = wall_params(tmp_path, out, duration=2.0)
    with reserved_domain_id() as domain, NodeGraph(install, params, domain, tmp_path) as graph:
        graph.start(WALL_NODES)
        s = summary_of(graph, out)
        bag_dir = out / 'bags' / 'run1_bag'
        graph.wait_for(lambda: (bag_dir / 'metadata.yaml').exists(), 'the closed bag')
        assert s['status'] == 'completed' and s['mode'] == 'wall', json.dumps(s)
        # The bag, read without our reader: its states are the CSV record.
        t_csv, y_csv = read_trajectory(str(out / 'run1'))
        t0 = json.loads((out / 'run1' / 'run.json').read_text()).get('t0_ns')
        states = {}
        with open(next(bag_dir.glob('*.mcap')), 'rb') as f:
            for schema, channel, message in make_reader(f).iter_messages():
                if channel.topic == topics.STATE:
                    msg = deserialize_message(message.data, JointState)
                    if msg.header.frame_id.endswith('@prime'):
                        continue  # the loop check before t = 0
                    states[time_to_ns(msg.header.stamp)] = np.array(msg.position)
        stamps = sorted(states)
        assert len(stamps) == len(t_csv)
        rel = (np.array(stamps) - stamps[0]) / 1e9
        np.testing.assert_allclose(rel, t_csv, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(np.array([states[k] for k in stamps]), y_csv)
        assert t0 is not None


@pytest.mark.parametrize('drop_rate', [0.1, 0.5])
def test_jitter_and_drops_are_recorded_and_heavy_loss_warns(install, tmp_path, drop_rate):
    out = tmp_path / 'out'
    params = wall_params(tmp_path, out, duration=4.0,
                         relay={'jitter': 'uniform', 'jitter_scale': 0.003,
                                'drop_rate': drop_rate, 'seed': 7})
    with reserved_domain_id() as domain, NodeGraph(install, params, domain, tmp_path) as graph:
        graph.start(tuple(reversed(LOOP)))  # any start order: the plant waits for its peers
        s = summary_of(graph, out)
    why = json.dumps(s)
    assert s['status'] == 'completed', why
    sent = s['relay_stats']['delay_relay']
    total = sent['released'] + sent['dropped']
    assert s['dropped'] == sent['dropped'] > 0, why
    assert abs(sent['dropped'] / total - drop_rate) < 0.08, why
    assert s['carried_delay']['max'] > DELAY + 1e-3, why   # the jitter shows
    if drop_rate >= 0.5:
        # Half the controls lost and (in 4 s) not converged: the loop starved, and says so.
        assert not s['converged'] and s['fresh_control_fraction'] < 0.75, why
        assert s['verdict']['level'] == 'WARN' and 'starved' in s['verdict']['message'], why
    else:
        assert s['verdict']['level'] in ('OK', 'WARN'), why


def _events(out: Path, run=1):  # run: the record folder's suffix, 1 or '1_part2'
    path = out / f'run{run}' / 'events.jsonl'
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.mark.parametrize('victim', ['controller', 'delay_relay'])
def test_a_killed_loop_node_is_reported_within_2s_and_the_run_continues(install, tmp_path,
                                                                        victim):
    out = tmp_path / 'out'
    # Zero, not hold, while the loop is broken: a control held through the ~2 s a
    # node takes to restart would push x far off (that is what 'hold' means).
    params = wall_params(tmp_path, out, duration=10.0, plant={'stale_control': 'zero'})
    with reserved_domain_id() as domain, NodeGraph(install, params, domain, tmp_path) as graph:
        graph.start(LOOP)
        traj = out / 'run1' / 'trajectory.csv'
        graph.wait_for(lambda: traj.exists() and traj.stat().st_size > 200_000, 'a running loop')
        graph.kill(victim)

        def reported():
            # The plant names the peer it misses, or says a live one has stalled.
            return [e for e in _events(out) if e['event'] == 'peer_missing'
                    and (victim in e['peer'] or 'stalled' in e['peer'])]
        # Said by the plant's watchdog, not by DDS dropping the killed endpoints (~20 s
        # later): within peer_timeout (1 s) + one watchdog tick of the last answer. The
        # event reaches the file through the monitor, whose queue a loaded machine
        # lengthens, so the promptness is read from the event, not from this clock.
        said = graph.wait_for(reported, 'a peer_missing event', timeout=10.0,
                              expect_exit=(victim,))
        assert 1.0 < said[0]['silent_for'] < 1.0 + 0.5, said
        t_restart = read_trajectory(str(out / 'run1'))[0][-1]
        graph.start([victim])
        s = summary_of(graph, out)
    why = json.dumps(s)
    assert s['status'] == 'completed', why
    # The run went on with the new node: fresh controls were applied again after the
    # restart (a node takes 1-3 s to start here), up to the end of the run.
    applied = np.loadtxt(out / 'run1' / 'controls.csv', delimiter=',', skiprows=1, ndmin=2)
    after = applied[applied[:, 0] > t_restart]
    assert len(after) > 500, (len(after), why)
    assert after[-1, 0] > s['t_end'] - 0.1, why
    assert s['final_norm'] < 0.5, why


def test_a_killed_plant_is_reported_by_the_monitor_and_its_record_kept(install, tmp_path):
    out = tmp_path / 'out'
    params = wall_params(tmp_path, out, duration=30.0)
    with reserved_domain_id() as domain, NodeGraph(install, params, domain, tmp_path) as graph:
        graph.start(LOOP)
        traj = out / 'run1' / 'trajectory.csv'
        graph.wait_for(lambda: traj.exists() and traj.stat().st_size > 100_000, 'a running loop')
        graph.kill('plant')
        said = graph.wait_for(lambda: [e for e in _events(out) if e['event'] == 'peer_missing'
                                       and e['peer'] == 'plant'],
                              'the monitor reporting the plant', timeout=10.0,
                              expect_exit=('plant',))
        # peer_timeout (1 s) after the last state it took, + one watchdog tick (0.25 s).
        assert 1.0 < said[0]['silent_for'] < 1.0 + 0.5, said
        t, y = read_trajectory(str(out / 'run1'))
        assert len(t) > 100 and np.all(np.diff(t) > 0) and np.all(np.isfinite(y))
        # A restarted plant starts a new run with a fresh id; the old record stays.
        graph.start(['plant'])
        graph.wait_for(lambda: (out / 'run2' / 'run.json').exists(), 'run 2', timeout=20.0)
        # Run 1's record is closed, not overwritten: the same rows as at the kill, or more
        # (rows still in flight), and still the consecutive, finite trajectory.
        t_after, y_after = read_trajectory(str(out / 'run1'))
        assert len(t_after) >= len(t) and np.array_equal(t_after[:len(t)], t)
        assert np.array_equal(y_after[:len(t)], y)


@contextlib.contextmanager
def two_hosts():
    """Two network namespaces joined by a veth pair: the loop spread over two 'machines'."""
    if os.geteuid() != 0 or shutil.which('ip') is None:
        pytest.skip('needs root and iproute2 (ip netns) to make two hosts')
    tag = f'{os.getpid() % 10000}'
    a, b = f'dsA{tag}', f'dsB{tag}'
    subnet = f'10.231.{os.getpid() % 250}'
    cmds = [
        ['ip', 'netns', 'add', a], ['ip', 'netns', 'add', b],
        ['ip', 'link', 'add', f'va{tag}', 'type', 'veth', 'peer', 'name', f'vb{tag}'],
        ['ip', 'link', 'set', f'va{tag}', 'netns', a],
        ['ip', 'link', 'set', f'vb{tag}', 'netns', b],
    ]
    for ns, dev, addr in ((a, f'va{tag}', f'{subnet}.1'), (b, f'vb{tag}', f'{subnet}.2')):
        cmds += [['ip', '-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev],
                 ['ip', '-n', ns, 'link', 'set', dev, 'up', 'multicast', 'on'],
                 ['ip', '-n', ns, 'link', 'set', 'lo', 'up'],
                 # DDS discovery multicasts; without a route the send fails.
                 ['ip', '-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev]]
    try:
        for cmd in cmds:
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                pytest.skip(f'cannot make network namespaces here: {" ".join(cmd)}: '
                            f'{done.stderr.strip()}')
        yield {'plant_host': (a, f'va{tag}', f'{subnet}.1'),
               'loop_host': (b, f'vb{tag}', f'{subnet}.2')}
    finally:
        for ns in (a, b):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)


def test_the_loop_across_two_hosts_over_a_veth_pair(install, tmp_path):
    out = tmp_path / 'out'
    # h = 2 ms, as in the DDE match above: the headroom is the machine's (README).
    params = wall_params(tmp_path, out, duration=4.0, plant={'peer_wait': 30.0, 'step': 2e-3})
    with two_hosts() as hosts, reserved_domain_id() as domain, \
            NodeGraph(install, params, domain, tmp_path) as graph:
        placement = {'monitor': 'plant_host', 'plant': 'plant_host',
                     'delay_relay': 'loop_host', 'controller': 'loop_host'}
        for name, host in placement.items():
            ns, _, _ = hosts[host]
            other = hosts['loop_host' if host == 'plant_host' else 'plant_host'][2]
            env = dict(graph.env, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
                       ROS_STATIC_PEERS=other,
                       # UDP only: shared memory would cross between the namespaces
                       # through /dev/shm instead of the wire.
                       FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
            log = tmp_path / f'{name}.log'
            graph.logs[name] = log
            with open(log, 'w') as f:
                graph.procs[name] = subprocess.Popen(
                    ['ip', 'netns', 'exec', ns, str(install.exe(name)), '--ros-args',
                     '--params-file', str(params)],
                    cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=f,
                    stderr=subprocess.STDOUT, start_new_session=True)
        s = summary_of(graph, out, timeout=90.0)
        ns, dev, _ = hosts['plant_host']
        rx = int(subprocess.run(['ip', 'netns', 'exec', ns, 'cat',
                                 f'/sys/class/net/{dev}/statistics/rx_bytes'],
                                capture_output=True, text=True).stdout)
    why = json.dumps(s)
    assert s['status'] == 'completed', why
    assert s['carried_delay']['count'] > 500, why
    assert DELAY <= s['carried_delay']['mean'] < DELAY + 0.05, why
    assert 'transport_latency' in s and s['transport_latency']['count'] > 500, why
    # The controls really came over the wire (a JointState is ~100 bytes).
    assert rx > 100 * s['carried_delay']['count'], (rx, why)


def test_a_killed_monitor_is_reported_by_the_plant_and_a_new_one_records_on(install, tmp_path):
    out = tmp_path / 'out'
    # 12 s: the new monitor must be up before the run ends, and a loaded machine has
    # taken over 5 s to start one (its log stayed empty through an 8 s run).
    params = wall_params(tmp_path, out, duration=12.0)
    with reserved_domain_id() as domain, NodeGraph(install, params, domain, tmp_path) as graph:
        graph.start(LOOP)
        traj = out / 'run1' / 'trajectory.csv'
        graph.wait_for(lambda: traj.exists() and traj.stat().st_size > 100_000, 'a running loop')
        graph.kill('monitor')
        t_kill = read_trajectory(str(out / 'run1'))[0][-1]   # the last row on disk
        graph.start(['monitor'])
        part2 = out / 'run1_part2'
        graph.wait_for((part2 / 'summary.json').exists, "the second monitor's summary",
                       timeout=60.0, expect_exit=('monitor',))
        s = json.loads((part2 / 'summary.json').read_text())
    lost = [e for e in _events(out, run='1_part2') if e['event'] == 'peer_missing'
            and 'monitor' in e['peer']]
    assert lost, 'the plant did not report the monitor'
    assert lost[0]['t'] - t_kill < 2.0, (lost[0], t_kill)
    assert s['status'].startswith('completed') and s['t_end'] > t_kill + 1.0, json.dumps(s)
    # The first monitor's record up to the kill is intact.
    t, y = read_trajectory(str(out / 'run1'))
    assert np.all(np.diff(t) > 0) and np.all(np.isfinite(y)) and len(t) > 100


def test_a_plant_without_peers_ends_its_run_with_an_error_naming_them(tmp_path):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from delaystab_ros.nodes.plant import Plant
    from delaystab_ros.graph.runner import reserve_domain_id
    with contextlib.ExitStack() as stack:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=reserve_domain_id(stack))
        stack.callback(rclpy.shutdown, context=ctx)
        plant = Plant(context=ctx, parameter_overrides=[
            Parameter('mode', value='wall'), Parameter('autostart', value=False),
            Parameter('peer_wait', value=0.5), Parameter('use_sim_time', value=False)])
        ended = []
        plant.on_finish = ended.append
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(plant)
        plant.new_run()
        deadline = time.monotonic() + 10
        while not ended:
            assert time.monotonic() < deadline, 'the plant kept waiting'
            ex.spin_once(timeout_sec=0.05)
        assert plant.k == 0 and plant.finished
        missing = '; '.join(plant.peers_missing(by_name=True))
        for who in ('delay_relay', 'controller', 'monitor'):
            assert who in missing
        plant.destroy_node()


def test_delaystab_run_in_wall_mode_prints_the_reference_at_the_measured_delay(tmp_path):
    import sys
    out = subprocess.run(
        [sys.executable, '-m', 'delaystab_ros.cli', 'run', '--mode', 'wall', '--duration', '2',
         '--step', '0.002', '--alpha', '1', '--delay', '0.1', '--initial-state', '1', '0', '0.3',
         '--out', str(tmp_path), '--json'], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    s = json.loads(out.stdout)
    cmp = s['reference_at_measured_delay']
    assert s['mode'] == 'wall' and s['status'] == 'completed'
    assert abs(cmp['measured_mean_delay'] - s['carried_delay']['mean']) < 1e-12
    assert 0.1 <= cmp['measured_mean_delay'] < 0.15
    for key in ('reference_converged', 'graph_converged', 'reference_final_z', 'graph_final_z',
                'reference_rate', 'graph_rate', 'max_z_deviation'):
        assert key in cmp
    assert (tmp_path / 'run.png').stat().st_size > 10_000
