"""Test-wide setup: ROS discovery stays on this host; each graph reserves its own domain id."""
import os
import subprocess
import sys
import time

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('MPLBACKEND', 'Agg')


@pytest.fixture(autouse=True)
def _math_only_guard(request, monkeypatch):
    """
    Keep a run without the graph tests (``make test-fast``) free of processes and waits.

    There a test not marked ``graph`` that starts a process, inits rclpy or sleeps fails
    at once, naming the marker it lacks (``make test`` runs every test unguarded).
    """
    if 'not graph' not in (request.config.getoption('markexpr') or '') \
            or request.node.get_closest_marker('graph') is not None:
        return

    def refuse(what):
        def call(*args, **kwargs):
            pytest.fail(f'{what} in a test not marked graph: mark the test or its module '
                        '(pytestmark = pytest.mark.graph)', pytrace=False)
        return call

    monkeypatch.setattr(subprocess.Popen, '__init__', refuse('a subprocess'))
    monkeypatch.setattr(time, 'sleep', refuse('time.sleep'))
    if 'rclpy' in sys.modules:
        monkeypatch.setattr(sys.modules['rclpy'], 'init', refuse('rclpy.init'))
