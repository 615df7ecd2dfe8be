"""
delaystab_ros.core must import without any ROS 2 Python package.

A subprocess installs a meta path finder that refuses rclpy, rosidl and the
message packages before anything else is imported, then imports every module
found under delaystab_ros/core with pkgutil (so new modules are covered).  The
finder also records attempts: a module that swallowed the ImportError
(``try: import rclpy``) would still fail the test.
"""
import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

pytestmark = pytest.mark.graph

REPO = Path(__file__).resolve().parents[1]

CHILD = r"""
import importlib, importlib.abc, json, pkgutil, sys

BLOCKED_PREFIXES = ('rclpy', 'rosidl', 'rcl_interfaces', 'builtin_interfaces', 'rosbags',
                    'rmw', 'ament_index_python', 'launch', 'launch_ros')
attempts = []

def blocked(name):
    top = name.split('.')[0]
    return top in BLOCKED_PREFIXES or top.startswith('rosidl') or top.endswith('_msgs') \
        or top.endswith('_srvs') or top.endswith('_interfaces')

class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if blocked(name):
            attempts.append(name)
            raise ImportError(f'{name} is blocked in this test')
        return None

for mod in list(sys.modules):
    if blocked(mod):
        del sys.modules[mod]
sys.meta_path.insert(0, Blocker())

# The blocker works:
for probe in ('rclpy', 'rclpy.node', 'std_msgs.msg', 'sensor_msgs'):
    try:
        importlib.import_module(probe)
    except ImportError:
        pass
    else:
        raise SystemExit(f'blocker failed for {probe}')
attempts.clear()

import delaystab_ros.core as core
names = [core.__name__]
for info in pkgutil.walk_packages(core.__path__, prefix=core.__name__ + '.'):
    names.append(info.name)
for name in names:
    importlib.import_module(name)
print(json.dumps({'modules': names, 'attempts': attempts,
                  'ros_loaded': sorted(m for m in sys.modules if blocked(m))}))
"""


def test_core_imports_without_rclpy():
    env = dict(os.environ)
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    proc = subprocess.run([sys.executable, '-c', CHILD], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report['attempts'] == [], report
    assert report['ros_loaded'] == [], report
    modules = set(report['modules'])
    # The discovery really walked the package.
    expected = {'delaystab_ros.core.' + p.stem
                for p in (REPO / 'delaystab_ros' / 'core').glob('*.py') if p.stem != '__init__'}
    assert expected <= modules, (expected, modules)
    assert 'delaystab_ros.core.theory' in modules
