"""
The node graph as `ros2 run` starts it: a colcon install, four OS processes.

A module fixture builds the package with colcon into a scratch workspace (the
repository is only read), and checks the four executables sit where
``ros2 run delaystab_ros <exe>`` looks for them.  The tests then start the
nodes from that install as separate processes on a reserved DDS domain and
check

* a short run ends with a complete record whose trajectory equals the core's
  sampled-data twin to 1e-12, every applied control is on record, and
  every node exits 0 on SIGINT without touching the completed summary;
* a monitor SIGKILLed in the middle of a long run leaves a readable record:
  every complete row parses, the rows are consecutive steps, they equal the
  twin, and ``replay.recompute_summary`` rebuilds a summary from them;
* a monitor stopped by Ctrl-C (SIGINT) mid-run exits 0 and leaves an
  'interrupted' summary of exactly what it recorded.

Every wait is a bounded poll (no fixed sleeps); an alarm guards each test as a
whole, since no pytest-timeout plugin is installed.
"""
from __future__ import annotations

import contextlib
import glob
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from delaystab_ros.core.sampled import simulate_sampled
from delaystab_ros.core.systems import planar
from delaystab_ros.graph.runner import reserved_domain_id  # noqa: F401 (test_wall imports it here)
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.graph

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'delaystab_ros'
EXECUTABLES = ('plant', 'controller', 'delay_relay', 'monitor')
START_ORDER = ('monitor', 'delay_relay', 'controller', 'plant')  # the plant waits for peers

STEP = 1e-3
DELAY = 0.1
ALPHA = 1.0                      # the controller's and the relay's default
INITIAL_STATE = [1.0, 0.0, 0.3]

BUILD_TIMEOUT = 240.0            # s, colcon build
RUN_TIMEOUT = 60.0               # s, until summary.json / enough rows
STOP_TIMEOUT = 10.0              # s, after SIGINT before SIGKILL
TEST_DEADLINE = 120              # s, hard guard per test (SIGALRM)
POLL = 0.05                      # s
TOL = 1e-12


def _venv_bin() -> Path:
    for candidate in (REPO / '.venv' / 'bin', Path(sys.executable).parent):
        if (candidate / 'colcon').exists():
            return candidate
    return REPO / '.venv' / 'bin'


VENV_BIN = _venv_bin()


# -- guards -----------------------------------------------------------------------
@pytest.fixture(autouse=True)
def hard_deadline():
    """Fail a test that outlives TEST_DEADLINE (its finally blocks still stop the nodes)."""
    def on_alarm(signum, frame):
        raise TimeoutError(f'test exceeded its {TEST_DEADLINE} s deadline')
    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(TEST_DEADLINE)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# -- the colcon install -------------------------------------------------------------
class Install:
    def __init__(self, root: Path):
        self.root = root
        self.prefix = root / PACKAGE
        self.lib = self.prefix / 'lib' / PACKAGE
        found = sorted(glob.glob(str(self.prefix / 'lib' / 'python3*' / 'site-packages')))
        self.site_packages = Path(found[0]) if found else None

    def exe(self, name) -> Path:
        return self.lib / name


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """`colcon build` of the repository into a scratch workspace."""
    colcon = VENV_BIN / 'colcon'
    if not (colcon.is_file() and os.access(colcon, os.X_OK)):
        pytest.fail(f'colcon not found at {colcon}: install requirements.txt into the venv')
    ws = tmp_path_factory.mktemp('colcon_ws')
    build, inst, log = ws / 'build', ws / 'install', ws / 'log'
    env = dict(os.environ, PATH=f'{VENV_BIN}{os.pathsep}{os.environ.get("PATH", "")}',
               PYTHONDONTWRITEBYTECODE='1')
    cmd = [str(colcon), '--log-base', str(log), 'build',
           '--paths', str(REPO),           # exactly this package: no crawl of .venv etc.
           '--build-base', str(build), '--install-base', str(inst),
           '--event-handlers', 'console_direct-', 'console_cohesion-', 'console_stderr-',
           'console_start_end-', 'status-', 'summary-', 'terminal_title-',
           'desktop_notification-']
    try:
        proc = subprocess.run(cmd, cwd=ws, env=env, stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, timeout=BUILD_TIMEOUT)
    except subprocess.TimeoutExpired:
        pytest.fail(f'colcon build did not finish within {BUILD_TIMEOUT} s')
    if proc.returncode != 0:
        logs = '\n'.join(_tail(p) for p in sorted(log.glob('latest_build/*/stdout_stderr.log')))
        pytest.fail(f'colcon build failed (rc {proc.returncode}):\n{proc.stdout[-3000:]}\n'
                    f'{proc.stderr[-3000:]}\n{logs}')
    result = Install(inst)
    for name in EXECUTABLES:
        path = result.exe(name)
        assert path.is_file(), f'{path} missing: `ros2 run {PACKAGE} {name}` would not find it'
        assert os.access(path, os.X_OK), f'{path} is not executable'
    assert result.site_packages is not None and \
        (result.site_packages / PACKAGE / '__init__.py').is_file(), \
        f'no installed {PACKAGE} under {result.prefix}/lib/python3*/site-packages'
    return result


def test_install_layout(install, tmp_path):
    """The installed share files, and the installed (not the repository's) package is imported."""
    share = install.prefix / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PACKAGE).is_file()
    assert (share / PACKAGE / 'package.xml').is_file()
    assert (share / PACKAGE / 'config' / 'demo.yaml').is_file()
    probe = subprocess.run(
        [str(VENV_BIN / 'python'), '-c',
         'import delaystab_ros.nodes.plant as m, importlib.metadata as md; '
         'print(m.__file__); print(md.distribution("delaystab-ros")._path)'],
        cwd=tmp_path, env=node_env(install, 0, tmp_path), capture_output=True, text=True,
        timeout=60)
    assert probe.returncode == 0, probe.stderr
    module, dist = probe.stdout.split()
    assert Path(module).is_relative_to(install.site_packages), module
    assert Path(dist).is_relative_to(install.site_packages), dist


# -- processes ----------------------------------------------------------------------
def node_env(install: Install, domain: int, tmp: Path) -> dict:
    env = dict(os.environ)
    for var in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):
        env.pop(var, None)
    python_path = [str(install.site_packages), str(REPO)]
    if env.get('PYTHONPATH'):
        python_path.append(env['PYTHONPATH'])
    log_dir = tmp / 'ros_log'
    log_dir.mkdir(exist_ok=True)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join(python_path),
               PATH=f'{VENV_BIN}{os.pathsep}{env.get("PATH", "")}',
               ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED='1', PYTHONDONTWRITEBYTECODE='1',
               RCUTILS_LOGGING_BUFFERED_STREAM='0')
    return env


def write_params(tmp: Path, out_dir: Path, duration: float, block: int = 0) -> Path:
    params = {
        '/**': {'ros__parameters': {'use_sim_time': True}},
        'plant': {'ros__parameters': {'duration': float(duration), 'step': STEP,
                                      'initial_state': list(INITIAL_STATE), 'block': block}},
        'delay_relay': {'ros__parameters': {'delay': DELAY}},
        'monitor': {'ros__parameters': {'out_dir': str(out_dir)}},
    }
    path = tmp / 'params.yaml'
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def _tail(path: Path, chars=2000) -> str:
    try:
        text = Path(path).read_text(errors='replace')
    except OSError as exc:
        return f'--- {path}: {exc}'
    return f'--- {path}:\n{text[-chars:]}'


class NodeGraph:
    """The four nodes as OS processes; a context manager that always stops them."""

    def __init__(self, install: Install, params: Path, domain: int, tmp: Path):
        self.install, self.params, self.tmp = install, params, tmp
        self.env = node_env(install, domain, tmp)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.returncodes: dict[str, int] = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def start(self, names=START_ORDER):
        for name in names:
            log = self.tmp / f'{name}.log'
            self.logs[name] = log
            with open(log, 'w') as f:
                self.procs[name] = subprocess.Popen(
                    [str(self.install.exe(name)), '--ros-args', '--params-file',
                     str(self.params)],
                    cwd=self.tmp, env=self.env, stdin=subprocess.DEVNULL, stdout=f,
                    stderr=subprocess.STDOUT, start_new_session=True)

    def kill(self, name):
        """SIGKILL one node and reap it."""
        proc = self.procs[name]
        proc.kill()
        self.returncodes[name] = proc.wait(timeout=STOP_TIMEOUT)

    def interrupt(self, name):
        """SIGINT (Ctrl-C) one node; its exit code, or None if it outlived STOP_TIMEOUT."""
        proc = self.procs[name]
        proc.send_signal(signal.SIGINT)
        try:
            self.returncodes[name] = proc.wait(timeout=STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            return None
        return self.returncodes[name]

    def stop(self) -> dict:
        """SIGINT every live node (plant first), SIGKILL what is left after STOP_TIMEOUT."""
        live = [(n, p) for n, p in reversed(self.procs.items()) if p.poll() is None]
        for _, p in live:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_TIMEOUT
        for name, p in live:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                self.returncodes.setdefault(name, 'killed after SIGINT timeout')
        for name, p in self.procs.items():
            self.returncodes.setdefault(name, p.returncode)
        return dict(self.returncodes)

    def report(self) -> str:
        state = {n: p.poll() for n, p in self.procs.items()}
        return f'process exit codes (None: running): {state}\n' + \
            '\n'.join(_tail(p) for p in self.logs.values())

    def wait_for(self, predicate, what, timeout=RUN_TIMEOUT, expect_exit=()):
        """Poll ``predicate`` until true; fail early if a node dies, or at the deadline."""
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value:
                return value
            dead = [n for n, p in self.procs.items()
                    if p.poll() is not None and n not in expect_exit and
                    n not in self.returncodes]
            if dead:
                pytest.fail(f'{dead} exited while waiting for {what}\n{self.report()}')
            if time.monotonic() > deadline:
                pytest.fail(f'no {what} within {timeout} s\n{self.report()}')
            time.sleep(POLL)


# -- the record on disk ---------------------------------------------------------------
def complete_rows(path: Path, columns: int):
    """Return the rows of a flushed CSV a kill may have cut: header, then complete lines only."""
    text = path.read_text()
    lines = text.split('\n')
    header, body = lines[0], lines[1:]
    # split() leaves '' after a final newline; anything else there is a cut row.
    body = body[:-1]
    rows = []
    for i, line in enumerate(body, start=2):
        fields = line.split(',')
        assert len(fields) == columns, f'{path.name} line {i} has {len(fields)} fields: {line!r}'
        rows.append([float(v) for v in fields])    # raises on anything unparsable
    return header.split(','), np.array(rows, dtype=float).reshape(-1, columns)


def count_rows(path: Path) -> int:
    try:
        with open(path, 'rb') as f:
            return max(f.read().count(b'\n') - 1, 0)
    except FileNotFoundError:
        return 0


def twin(t_final):
    return simulate_sampled(planar(), ALPHA, DELAY, INITIAL_STATE, t_final, STEP,
                            history='iota+', order='consistent', record_every=1)


def check_against_twin(rows):
    """Rows (t, member, x, y, z) are the consecutive steps 0..K-1 and equal the twin's."""
    t, member, values = rows[:, 0], rows[:, 1], rows[:, 2:]
    assert np.all(member == 0)
    k = np.rint(t / STEP).astype(np.int64)
    assert np.array_equal(k, np.arange(len(rows))), 'rows are not the consecutive steps from 0'
    assert np.all(np.diff(t) > 0), 'times are not strictly increasing'
    assert np.max(np.abs(np.diff(t) - STEP)) < TOL, 'time steps differ from h'
    ref = twin(k[-1] * STEP)
    assert ref.n_steps == k[-1]
    assert np.max(np.abs(t - ref.t)) < TOL
    err = np.max(np.abs(values - ref.y[0].T))
    assert err < TOL, f'trajectory differs from the sampled twin by {err:.3e}'
    return ref


# -- tests ------------------------------------------------------------------------
SHORT_STEPS = 500   # duration 0.5 s at h = 1e-3


@pytest.fixture(scope='module')
def short_run(install, tmp_path_factory):
    """One complete 0.5 s run of the four processes, stopped by SIGINT afterwards."""
    tmp = tmp_path_factory.mktemp('short_run')
    out = tmp / 'out'
    params = write_params(tmp, out, duration=SHORT_STEPS * STEP)
    summary_path = out / 'run1' / 'summary.json'
    with reserved_domain_id() as domain, NodeGraph(install, params, domain, tmp) as graph:
        graph.start()
        graph.wait_for(summary_path.exists, 'run1/summary.json')
        summary = json.loads(summary_path.read_text())
        codes = graph.stop()
        report = graph.report()
    return {'summary': summary, 'codes': codes, 'dir': out / 'run1',
            'after_stop': json.loads(summary_path.read_text()),
            'why': f'{json.dumps(summary)}\n{report}'}


def test_four_processes_match_sampled_twin(short_run):
    summary, why = short_run['summary'], short_run['why']
    assert summary['status'] == 'completed', why
    assert summary['states_received'] == SHORT_STEPS + 1, why   # states 0..500
    assert summary['samples'] == SHORT_STEPS + 1, why
    assert summary['t_end'] == pytest.approx(SHORT_STEPS * STEP, abs=TOL), why
    codes = short_run['codes']
    assert all(code == 0 for code in codes.values()), f'exit codes after SIGINT: {codes}\n{why}'
    # SIGINT right after summary.json appeared must not turn 'completed' into 'interrupted'.
    assert short_run['after_stop'] == summary, short_run['after_stop']['status']

    _, rows = complete_rows(short_run['dir'] / 'trajectory.csv', 5)
    assert len(rows) == SHORT_STEPS + 1
    ref = check_against_twin(rows)
    assert np.max(np.abs(np.asarray(summary['final_state']) - ref.final_state[0])) < TOL
    run = json.loads((short_run['dir'] / 'run.json').read_text())
    assert run['steps'] == SHORT_STEPS and run['initial_state'] == INITIAL_STATE


def test_four_processes_record_is_exact(short_run):
    """
    Every applied control is on record and nothing was rejected.

    Across processes the first answers can be lost while the relay->controller
    link is still matching; the plant then re-offers the state (the monitor
    counts it as a repeat, the plant an answer to an old step as a late
    control), and the monitor must still wait for the last applied control,
    which travels on another topic than the final state and the end event.
    """
    summary, why = short_run['summary'], short_run['why']
    assert summary['status'] == 'completed', why
    assert summary['rejected'] == {}, why
    assert summary.get('late_controls', 0) <= summary.get('reoffers', 0), why
    assert summary['controls_applied'] == SHORT_STEPS, why
    assert summary['carried_delay']['count'] == SHORT_STEPS, why
    assert abs(summary['carried_delay']['max'] - DELAY) < 1e-9, why
    assert abs(summary['carried_delay']['min'] - DELAY) < 1e-9, why
    _, ctrl = complete_rows(short_run['dir'] / 'controls.csv', 7)
    assert np.array_equal(np.rint(ctrl[:, 0] / STEP), np.arange(SHORT_STEPS)), why
    assert np.array_equal(np.rint(ctrl[:, 1] / STEP), np.arange(SHORT_STEPS) - 100), why


def test_monitor_killed_mid_run_leaves_readable_record(install, tmp_path):
    out = tmp_path / 'out'
    # One sample a message: the 60 s run lasts ~20 s of wall time, to be cut mid-run.
    params = write_params(tmp_path, out, duration=60.0, block=1)
    run_dir = out / 'run1'
    traj = run_dir / 'trajectory.csv'
    with reserved_domain_id() as domain, NodeGraph(install, params, domain, tmp_path) as graph:
        graph.start()
        graph.wait_for(lambda: count_rows(traj) >= 300, '300 trajectory rows')
        graph.kill('monitor')
        assert graph.procs['plant'].poll() is None, 'the plant ended a 60 s run already?'
        # The record is what the dead monitor left; the other nodes may keep running.
        assert not (run_dir / 'summary.json').exists()
        header, rows = complete_rows(traj, 5)
        ctrl_header, ctrl = complete_rows(run_dir / 'controls.csv', 7)
        from delaystab_ros.record.replay import recompute_summary
        recomputed = recompute_summary(str(run_dir))
    assert header == ['t', 'member', 'x', 'y', 'z']
    assert len(rows) >= 300
    assert rows[-1, 0] < 60.0 - 1.0, 'the run was not cut short'
    ref = check_against_twin(rows)

    # controls: applied at consecutive steps, each carrying the delay
    assert ctrl_header[:5] == ['t_applied', 't_source', 'carried_delay', 't_arrival', 'member']
    assert len(ctrl) > 0
    assert np.array_equal(np.rint(ctrl[:, 0] / STEP), np.arange(len(ctrl)))
    assert np.max(np.abs(ctrl[:, 2] - DELAY)) < 1e-9

    assert recomputed['complete'] is False
    assert recomputed['run'] == 1 and recomputed['recorded_members'] == 1
    assert recomputed['samples'] == len(rows)
    assert recomputed['t_end'] == pytest.approx(rows[-1, 0], abs=TOL)
    assert np.max(np.abs(np.asarray(recomputed['final_state']) - ref.final_state[0])) < TOL


def test_monitor_ctrl_c(install, tmp_path):
    """Ctrl-C on a monitor mid-run: exit 0, an 'interrupted' summary of what it recorded."""
    out = tmp_path / 'out'
    # One sample a message: the 60 s run lasts ~20 s of wall time, to be cut mid-run.
    params = write_params(tmp_path, out, duration=60.0, block=1)
    run_dir = out / 'run1'
    with reserved_domain_id() as domain, NodeGraph(install, params, domain, tmp_path) as graph:
        graph.start()
        graph.wait_for(lambda: count_rows(run_dir / 'trajectory.csv') >= 300, '300 rows')
        code = graph.interrupt('monitor')
        report = graph.report()
    assert code == 0, f'monitor exit code after SIGINT: {code}\n{report}'
    summary = json.loads((run_dir / 'summary.json').read_text())
    _, rows = complete_rows(run_dir / 'trajectory.csv', 5)
    assert summary['status'] == 'interrupted', summary
    assert summary['states_received'] == len(rows)
    check_against_twin(rows)
