"""
A bad argument is one line naming it, exit code 2, and nothing on disk.

Every case starts the real executable (``.venv/bin/delaystab ...`` or a node's
console script with ``--ros-args``) in a scratch folder on a reserved DDS
domain, and checks: exit code 2, exactly one stderr line (rclpy's own log
lines aside), that it names the argument, and that no file or folder was
made (the --out folder above all).
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
import re
import signal
import subprocess
import sys

from delaystab_ros.graph.runner import reserve_domain_id
import pytest

pytestmark = pytest.mark.graph

REPO = Path(__file__).resolve().parents[1]
BIN = next(p for p in (REPO / '.venv' / 'bin', Path(sys.executable).parent)
           if (p / 'delaystab').exists())
TIMEOUT = 60.0          # s per process: a refusal comes within a second or two
ROS_LOG = re.compile(r'^\[(DEBUG|INFO|WARN|ERROR|FATAL)\] \[\d+\.\d+\] \[')


def unwritable(tmp: Path) -> str:
    """Return a folder path that cannot be made: permission bits for a user, /proc for root."""
    if os.geteuid() == 0:
        return '/proc/delaystab_out'
    ro = tmp / 'ro'
    ro.mkdir()
    ro.chmod(0o555)
    return str(ro / 'out')


@pytest.fixture(scope='module')
def domain():
    with contextlib.ExitStack() as stack:
        yield reserve_domain_id(stack)


@pytest.fixture
def scratch(tmp_path):
    """Make a scratch folder holding the inputs the cases name."""
    (tmp_path / 'a_file').write_text('not a folder\n')
    (tmp_path / 'typo.yaml').write_text('/**:\n  ros__parameters:\n    alpah: 1.0\n')
    (tmp_path / 'typo_node.yaml').write_text(
        'plant:\n  ros__parameters:\n    initial_stat: [1.0, 0.0, 0.3]\n')
    (tmp_path / 'mixed.yaml').write_text(
        'plant:\n  ros__parameters:\n    initial_state: [1, 0.0, 0.3]\n')
    (tmp_path / 'bad_value.yaml').write_text('controller:\n  ros__parameters:\n    alpha: 1e3\n')
    schedules = {
        'sched_name.json': '[[0.2, "controller", "alpah", 2.0]]',
        'sched_node.json': '[[0.2, "controler", "alpha", 2.0]]',
        'sched_ro.json': '[[0.2, "plant", "step", 0.01]]',
        'sched_value.json': '[[0.2, "delay_relay", "delay", 5.0]]',
        'sched_time.json': '[[50.0, "controller", "alpha", 2.0]]',
        'sched_shape.json': '{"t": 1}',
        'sched_json.json': '[[0.2, "controller"',
    }
    for name, text in schedules.items():
        (tmp_path / name).write_text(text)
    return tmp_path


def run(argv, cwd, domain, timeout=TIMEOUT):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(cwd / '.ros_log'), MPLBACKEND='Agg', PYTHONDONTWRITEBYTECODE='1')
    return subprocess.run(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=timeout)


def entries(folder: Path):
    return sorted(p.name for p in folder.iterdir() if p.name != '.ros_log')


def assert_refused(proc, names, before, folder, out=None):
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ROS_LOG.match(ln)]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1, proc.stderr[-2000:]
    for name in names:
        assert name in lines[0], (name, lines[0])
    assert 'Traceback' not in proc.stderr
    assert entries(folder) == before, 'something was written'
    if out is not None:
        assert not os.path.lexists(out)
    return lines[0]


RUN_CASES = [
    (['--delay', '-1'], ['--delay', 'max_delay']),
    (['--alpha', 'nan'], ['--alpha', '[-100.0, 100.0]']),
    (['--alpha', 'inf'], ['--alpha', '[-100.0, 100.0]']),
    (['--step', '0'], ['--step', '[1e-06, 1.0]']),
    (['--step', '-0.001'], ['--step', '[1e-06, 1.0]']),
    (['--duration', '1e12'], ['--duration', '[0.0, 1000000.0]']),
    (['--record-every', '0'], ['--record-every', '[1, 1000000]']),
    (['--system', 'son', '--n', '1'], ['--n', '[2, 16]']),
    (['--system', 'son', '--n', '3'], ['initial_state', '--initial-state']),
    (['--initial-state', '1', '0'], ['--initial-state', 'length 3']),
    (['--alpha', 'x'], ['--alpha', 'invalid float']),
    (['--params-file', 'typo.yaml'], ['--params-file', "'alpah'", "'alpha'"]),
    (['--params-file', 'typo_node.yaml'], ['--params-file', "'initial_stat'", "'initial_state'"]),
    (['--params-file', 'mixed.yaml'], ['--params-file', 'initial_state', 'one type']),
    (['--params-file', 'bad_value.yaml'], ['--params-file', 'alpha', '[-100.0, 100.0]']),
    (['--params-file', 'missing.yaml'], ['--params-file', 'missing.yaml']),
    (['--schedule', '/nonexistent.json'], ['--schedule', 'nonexistent']),
    (['--schedule', 'sched_name.json'], ['--schedule', "'alpah'", "'alpha'"]),
    (['--schedule', 'sched_node.json'], ['--schedule', "'controller'"]),
    (['--schedule', 'sched_ro.json'], ['--schedule', 'step', 'read-only']),
    (['--schedule', 'sched_value.json'], ['--schedule', 'delay', 'max_delay = 1.0']),
    (['--schedule', 'sched_time.json'], ['--schedule', 'duration']),
    (['--schedule', 'sched_shape.json'], ['--schedule', '[time, node, parameter, value]']),
    (['--schedule', 'sched_json.json'], ['--schedule', 'JSON']),
]


@pytest.mark.parametrize('args,names', RUN_CASES, ids=[' '.join(a) for a, _ in RUN_CASES])
def test_run_refuses_a_bad_argument_before_making_anything(scratch, domain, args, names):
    before = entries(scratch)
    out = scratch / 'out'
    proc = run([str(BIN / 'delaystab'), 'run', '--duration', '0.5', *args, '--out', str(out)],
               scratch, domain)
    assert_refused(proc, names, before, scratch, out)


def test_run_refuses_an_out_that_is_a_file_or_cannot_be_made(scratch, domain):
    before = entries(scratch)
    proc = run([str(BIN / 'delaystab'), 'run', '--out', 'a_file'], scratch, domain)
    assert_refused(proc, ['--out', 'a_file'], before, scratch)
    place = unwritable(scratch)
    before = entries(scratch)
    proc = run([str(BIN / 'delaystab'), 'run', '--out', place], scratch, domain)
    assert_refused(proc, ['--out', 'not writable'], before, scratch, place)


OTHER_CASES = [
    (['theory', '--alpha', 'nan', '--delay', '0.1'], ['--alpha', 'finite']),
    (['theory', '--alpha', '1', '--delay', '-1'], ['--delay', '>= 0']),
    (['basin', '--alpha', '1', '--delay', '-0.1'], ['--delay', '>= 0']),
    (['basin', '--alpha', '0', '--delay', '0.1'], ['--alpha', '> 0']),
    (['basin', '--alpha', 'nan', '--delay', '0.1'], ['--alpha', '> 0']),
    (['basin', '--alpha', '-1', '--delay', '0.1'], ['--alpha', '> 0']),
    (['basin', '--alpha', '1', '--delay', '0.1', '--step', '0'], ['--step', '[1e-06, 1.0]']),
    (['basin', '--alpha', '1000', '--delay', '0.1', '--engine', 'ros'],
     ['--alpha', '[-100.0, 100.0]']),
    (['replay', 'no_such_record'], ['no_such_record']),
    (['replay', 'a_file'], ['a_file']),
    (['replay', '.', '--out', 'a_dir_that_is_missing/x.png'], ['--out', 'does not exist']),
    (['rate', '--window', '5', '2'], ['--window', 'T0 < T1']),
    (['rate', '--window', '5', '2e7'], ['--window', '[0.0, 1000000.0]']),
    (['rate', '--alpha', '200'], ['--alpha', '[-100.0, 100.0]']),
    (['rate', '--step', '-1'], ['--step', '[1e-06, 1.0]']),
    (['rate', '--png', '.'], ['--png', 'folder']),
    (['heatmap', '--T', '0'], ['--T', '> 0']),
    (['heatmap', '--delays', '-1'], ['--delays', '>= 0']),
    (['heatmap', '--alphas', '500', '--engine', 'ros'], ['--alphas', '[-100.0, 100.0]']),
    (['basin-sweep', '--members', '0'], ['--members', '>= 1']),
    (['basin-sweep', '--alpha', '0'], ['--alpha', '> 0']),
    (['basin-sweep', '--delays', 'nan'], ['--delays', '>= 0']),
    (['reproduce', '--out', 'a_file'], ['--out', 'a_file']),
    (['reproduce', '--out', 'new', '--jobs', '0'], ['--jobs', '>= 1']),
    (['park', '--alpha', '0'], ['--alpha', '> 0']),
    (['park', '--pose', '1', 'nan', '0'], ['--pose', 'finite']),
    (['park', '--delay', '-0.1'], ['--delay', '>= 0']),
    (['park', '--delay', '50'], ['--delay', '[0, 10]']),
    (['park', '--v-max', '-1'], ['--v-max', '>= 0']),
    (['park', '--engine', 'reference', '--accel-max', '1'], ['--engine reference', 'accel']),
    (['park', '--step', '5'], ['--step', 'step']),
    (['park', '--png', '.'], ['--png', 'folder']),
    (['park', '--engine', 'twin', '--step', '1e-300'], ['--step', '[1e-06, 1.0]']),
    (['park', '--engine', 'twin', '--duration', '1e6', '--step', '1e-6'],
     ['--duration', '1e+07']),
    (['park', '--engine', 'reference', '--duration', '1e6'], ['--duration', '10000']),
    (['park', '--engine', 'twin', '--pose', '1e300', '0', '0'], ['--pose', '1e+06']),
    (['park', '--step', '1', '--duration', '0.4'], ['--duration', '0 steps']),
    (['park', '--duration', '5000'], ['--duration', '200000']),
]


@pytest.mark.parametrize('args,names', OTHER_CASES, ids=[' '.join(a) for a, _ in OTHER_CASES])
def test_every_subcommand_refuses_a_bad_argument(scratch, domain, args, names):
    before = entries(scratch)
    proc = run([str(BIN / 'delaystab'), *args], scratch, domain)
    assert_refused(proc, names, before, scratch)


def test_reproduce_refuses_an_out_that_cannot_be_made(scratch, domain):
    place = unwritable(scratch)
    before = entries(scratch)
    proc = run([str(BIN / 'delaystab'), 'reproduce', '--out', place], scratch, domain)
    assert_refused(proc, ['--out', 'not writable'], before, scratch, place)


NODE_CASES = [
    ('plant', ['-p', 'step:=0.0'], ['step', '[1e-06, 1.0]']),
    ('controller', ['-p', 'alpha:=nan'], ['alpha', '[-100.0, 100.0]']),
    ('delay_relay', ['-p', 'delay:=-1.0'], ['delay', 'max_delay = 1.0']),
    ('delay_relay', ['-p', 'delay:=2.0'], ['delay', 'max_delay = 1.0']),
    ('monitor', ['-p', 'record_every:=0', '-p', 'out_dir:=out'],
     ['record_every', '[1, 1000000]']),
    ('plant', ['-p', 'system:=son', '-p', 'n:=1'], ['n', '[2, 16]']),
    ('plant', ['-p', 'initial_stat:=[1.0, 0.0, 0.3]'], ["'initial_stat'", "'initial_state'"]),
    ('plant', ['-p', 'initial_state:=[1, 0.0, 0.3]'], ['initial_state', 'one type']),
    ('controller', ['--params-file', 'typo.yaml'], ["'alpah'", "'alpha'"]),
    ('plant', ['--params-file', 'typo.yaml'], ["'alpah'", "'alpha'"]),
    ('plant', ['--params-file', 'mixed.yaml'], ['initial_state', 'one type']),
    ('plant', ['--params-file', 'missing.yaml'], ['missing.yaml']),
    # system unicycle: the same executable runs the robot plant, with its own parameters
    ('plant', ['-p', 'system:=unicycle', '-p', 'initial_pose:=[1.0, 0.0]'], ['initial_pose']),
    ('plant', ['-p', 'system:=unicycle', '-p', 'initial_pos:=[1.0, 0.0, 0.3]'],
     ["'initial_pos'", "'initial_pose'"]),
    ('robot_plant', ['-p', 'step:=0.0'], ['step']),
    ('parking_controller', ['-p', 'alpha:=0.0'], ['alpha']),
    ('parking_controller', ['-p', 'goal_pose:=[0.0, nan, 0.0]'], ['goal_pose']),
    ('topic_relay', ['-p', 'input_topic:=odom', '-p', 'output_topic:=odom'], ['output_topic']),
]


@pytest.mark.parametrize('exe,args,names', NODE_CASES,
                         ids=[f'{e} {" ".join(a)}' for e, a, _ in NODE_CASES])
def test_a_node_refuses_a_bad_parameter_at_start_up(scratch, domain, exe, args, names):
    before = entries(scratch)
    proc = run([str(BIN / exe), '--ros-args', *args], scratch, domain, timeout=30)
    assert_refused(proc, names, before, scratch, scratch / 'out')


def test_a_node_takes_a_wildcard_value_meant_for_another_node(scratch, domain):
    """demo.yaml's /** alpha reaches the plant too, which has no alpha: not an error."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(scratch / '.ros_log'))
    proc = subprocess.Popen([str(BIN / 'plant'), '--ros-args', '--params-file',
                             str(REPO / 'config' / 'demo.yaml'), '-p', 'out_dir:=unused'],
                            cwd=scratch, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            proc.wait(timeout=3.0)      # still up: it is waiting for its peers
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert not [ln for ln in err.splitlines() if ln.strip() and not ROS_LOG.match(ln)], err


def test_a_params_file_double_in_exponent_form_is_a_double(scratch, domain):
    """alpha: 1e-1 is 0.1 for rcl; delaystab run reads it the same way and runs."""
    (scratch / 'exp.yaml').write_text('/**:\n  ros__parameters:\n    alpha: 1e-1\n')
    out = scratch / 'out'
    proc = run([str(BIN / 'delaystab'), 'run', '--params-file', 'exp.yaml', '--duration',
                '0.05', '--out', str(out), '--json'], scratch, domain)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (out / 'summary.json').is_file()
