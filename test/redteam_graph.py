"""
The node graph as separate OS processes, with attackers beside it (test/test_redteam.py).

The nodes are the venv's console scripts (what `pip install` puts on PATH);
an attacker is a small rclpy script run with the venv's Python on the same
reserved domain.  Every wait is a bounded poll on a file or a log line.
"""
from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

import yaml

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
NODES = ('monitor', 'delay_relay', 'controller', 'plant')
STOP_TIMEOUT = 10.0
POLL = 0.05


def node_env(domain: int, tmp: Path) -> dict:
    env = dict(os.environ)
    env.pop('ROS_LOCALHOST_ONLY', None)
    log_dir = tmp / 'ros_log'
    log_dir.mkdir(exist_ok=True)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED='1', PYTHONDONTWRITEBYTECODE='1',
               RCUTILS_LOGGING_BUFFERED_STREAM='0')
    return env


def write_params(path: Path, out_dir: Path, duration=1.0, mode='sim', extra=None) -> Path:
    wall = mode == 'wall'
    params = {
        '/**': {'ros__parameters': {'use_sim_time': not wall}},
        # Blocks of two in sim mode: blocks on the wire, more messages than the flow
        # window (500) in a 3 s run, and a run long enough to attack while it goes on.
        'plant': {'ros__parameters': {'duration': float(duration), 'step': 0.001,
                                      'initial_state': [1.0, 0.0, 0.3], 'mode': mode,
                                      'block': 1 if wall else 2}},
        'delay_relay': {'ros__parameters': {'delay': 0.1, 'mode': mode}},
        'monitor': {'ros__parameters': {'out_dir': str(out_dir)}},
        'bag_recorder': {'ros__parameters': {'out_dir': str(out_dir / 'bags')}},
    }
    for node, values in (extra or {}).items():
        params.setdefault(node, {'ros__parameters': {}})['ros__parameters'].update(values)
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


class Graph:
    """Processes on one domain; a context manager that always stops them."""

    def __init__(self, domain: int, tmp: Path, params: Path):
        self.tmp, self.params = tmp, params
        self.env = node_env(domain, tmp)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def start(self, *names, args=(), label=None):
        for name in names:
            label_ = label or name
            log = self.tmp / f'{label_}.log'
            self.logs[label_] = log
            with open(log, 'w') as f:
                self.procs[label_] = subprocess.Popen(
                    [str(BIN / name), '--ros-args', '--params-file', str(self.params), *args],
                    cwd=self.tmp, env=self.env, stdin=subprocess.DEVNULL, stdout=f,
                    stderr=subprocess.STDOUT, start_new_session=True)

    def attack(self, label, script: str, *args):
        """Run ``script`` (rclpy code, see ATTACK_PRELUDE) as process ``label``."""
        log = self.tmp / f'{label}.log'
        self.logs[label] = log
        with open(log, 'w') as f:
            self.procs[label] = subprocess.Popen(
                [sys.executable, '-c',
                 ATTACK_PRELUDE + textwrap.dedent(script) + ATTACK_EPILOGUE, *map(str, args)],
                cwd=self.tmp, env=self.env, stdin=subprocess.DEVNULL, stdout=f,
                stderr=subprocess.STDOUT, start_new_session=True)
        return self.procs[label]

    def log(self, label) -> str:
        return self.logs[label].read_text(errors='replace')

    def alive(self, label) -> bool:
        return self.procs[label].poll() is None

    def signal(self, label, sig):
        self.procs[label].send_signal(sig)

    def wait_exit(self, label, timeout=STOP_TIMEOUT):
        return self.procs[label].wait(timeout=timeout)

    def stop(self, *labels) -> dict:
        """SIGINT the named (default: all live) processes; SIGKILL what outlives the wait."""
        names = labels or [n for n in reversed(list(self.procs)) if self.procs[n].poll() is None]
        for n in names:
            p = self.procs[n]
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGCONT)
                    p.send_signal(signal.SIGINT)
        codes = {}
        deadline = time.monotonic() + STOP_TIMEOUT
        for n in names:
            p = self.procs[n]
            try:
                codes[n] = p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                codes[n] = f'killed ({p.wait()})'
        return codes


def wait_for(cond, seconds, what):
    deadline = time.monotonic() + seconds
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {seconds} s waiting for {what}')
        time.sleep(POLL)


def read_summary(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def rss_mb(pid) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    return float('nan')


def no_traceback(text: str) -> bool:
    return 'Traceback (most recent call last)' not in text


# An attacker script starts with these names: `node`, `spin(seconds)`, `matched(pub)`.
ATTACK_PRELUDE = """
import json, sys, time
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from rclpy.executors import SingleThreadedExecutor
rclpy.init()
node = Node('intruder')
ex = SingleThreadedExecutor()
ex.add_node(node)
from delaystab_ros.ros.topics import DATA_QOS as DATA   # the loop's own QoS, copied
EVENTS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
def spin(seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
def matched(pub, n=1, seconds=20):
    end = time.monotonic() + seconds
    while pub.get_subscription_count() < n and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    return pub.get_subscription_count() >= n
def first_start():
    # The first start event on run_event (its key, for tags copied off the wire).
    starts = []
    node.create_subscription(String, '/delaystab/run_event',
                             lambda m: starts.append(json.loads(m.data))
                             if '"start"' in m.data else None, EVENTS)
    while not starts:
        spin(0.01)
    return starts[0]
print('intruder up', flush=True)
"""
ATTACK_EPILOGUE = """
node.destroy_node()   # leave the graph at once (a vanished participant lingers ~20 s)
rclpy.shutdown()
print('intruder gone', flush=True)
"""
