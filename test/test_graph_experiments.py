"""Experiments through the node graph agree with the continuous reference engine."""
import json
import subprocess
import sys

from delaystab_ros.core.dde import solve_dde
from delaystab_ros.core.systems import planar
import numpy as np
import pytest

pytestmark = pytest.mark.graph


def test_basin_through_the_graph_matches_the_reference_engine():
    out = subprocess.run([sys.executable, '-m', 'delaystab_ros.cli', 'basin', '--engine', 'ros',
                          '--alpha', '1', '--delay', '0.1', '--json'],
                         capture_output=True, text=True, timeout=300, check=True)
    ros = json.loads(out.stdout)
    # Reference: the same no-switch construction on the continuous DDE.
    z0 = 10.0
    ref = solve_dde(planar(), 1.0, 0.1, np.array([[1.0, 0.0, z0]]), 30.0, history='iota+')
    c_ref = z0 - ref.y[0, 2, -1]
    assert abs(ros['boundary_coefficient'] - c_ref) <= 0.003 * c_ref
    assert ros['boundary_coefficient'] > ros['undelayed_coefficient'] == 0.5
    assert ros['verified'] and ros['z_kept_sign']
    assert ros['engine'] == 'ros' and ros['step'] == 0.001
    for key in ('alpha', 'delay', 'boundary_coefficient', 'first_order_coefficient',
                'undelayed_coefficient'):
        assert isinstance(ros[key], float)
