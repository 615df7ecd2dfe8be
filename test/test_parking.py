"""
experiments.parking and the report section beyond_unicycle, on small grids.

The unicycle loop against the delayed Brockett DDE from the same state: the wiring
(same phi(0), constant history, the package's convergence rule), the size of the
difference (third order in the distance), the basin and rate sweeps, one scenario's
summary and figure, and the section's numbers.
"""
import json
import math
import os

from delaystab_ros.core.engines import Problem, simulate
from delaystab_ros.core.systems import planar
from delaystab_ros.core.unicycle import (from_brockett, goal_error, Limits, ParkingLaw,
                                         simulate_parking_reference, to_brockett)
from delaystab_ros.experiments import parking as pk
from delaystab_ros.reproduce import beyond_unicycle as sec
from delaystab_ros.reproduce.common import CONFIGS
import numpy as np
import pytest

XS = np.linspace(-1.2, 1.2, 5)
PARKS = (1.0, 1.0, math.pi / 2)        # parks at tau = 0, 0.1, 0.3 (the section's rate pose)
LATERAL = (0.0, 0.8, 0.0)              # a pure lateral offset: Brockett (0, 0, 1.6), never parks


def test_the_brockett_loop_starts_from_the_poses_brockett_state_with_a_constant_history():
    P = pk.pose_grid(XS, XS, 0.5, goal=(0.2, -0.1, 0.3))
    cell = pk.basin_cell(P, 1.0, 0.2, 6.0, 'twin', 0.01, (0.2, -0.1, 0.3), None)
    direct = simulate(Problem(planar(), to_brockett(P, (0.2, -0.1, 0.3)), 1.0, 0.2, 6.0,
                              history='constant', step=0.01), 'sampled')
    assert cell['converged_brockett'] == direct.converged.tolist()
    assert 0 < sum(cell['converged_unicycle']) < len(P)
    # the grid is in the goal frame: its centre is the goal itself, heading offset 0.5
    np.testing.assert_allclose(goal_error(P[12], (0.2, -0.1, 0.3)), [0.0, 0.0, 0.5], atol=1e-15)


def test_the_two_loops_differ_at_third_order_in_the_distance():
    """Scaling (x1, x2, x3) by (l, l, l^2): the relative difference falls as l^2."""
    X = np.array([1.0, 0.0, 0.3])
    te = np.linspace(0.0, 5.0, 501)
    rel = []
    for scale in (0.5, 0.25, 0.125):
        Xl = X * [scale, scale, scale * scale]
        u = simulate_parking_reference(from_brockett(Xl), ParkingLaw(1.0), 0.3, 5.0, t_eval=te)
        b = pk.brockett_run(Xl, 1.0, 0.3, 5.0, engine='reference', dt=0.01)
        np.testing.assert_allclose(b.t, te, atol=1e-12)
        rel.append(np.max(np.abs(u.brockett()[:, :2] - b.y[0, :2].T)) / scale)
    ratios = np.array(rel[:-1]) / np.array(rel[1:])
    # measured 0.0076, 0.0019, 0.00048: ratios 3.98, 4.0
    assert rel[0] > 1e-3 and np.all(np.abs(ratios - 4.0) < 0.2), rel
    # at tau = 0 the two loops are the same system: the same closed form
    u0 = simulate_parking_reference(from_brockett(X), ParkingLaw(1.0), 0.0, 5.0, t_eval=te)
    b0 = pk.brockett_run(X, 1.0, 0.0, 5.0, engine='reference', dt=0.01)
    assert np.max(np.abs(u0.brockett() - b0.y[0].T)) < 1e-12


def test_parking_basin_counts_and_rings():
    out = pk.parking_basin(1.0, [0.0, 0.3], XS, XS, [0.0, math.pi / 2], step=0.01, t_final=8.0,
                           window=(4.0, 8.0))
    json.dumps(out, allow_nan=False)
    cu = np.asarray(out['converged_unicycle'], dtype=bool)
    cb = np.asarray(out['converged_brockett'], dtype=bool)
    assert cu.shape == cb.shape == (2, 2, 5, 5)
    for i, row in enumerate(out['per_delay']):
        assert row['poses'] == 50
        assert row['fraction_unicycle'] == pytest.approx(cu[i].mean())
        assert row['only_brockett'] == int((cb[i] & ~cu[i]).sum())
        assert row['agreement'] == pytest.approx(np.mean(cu[i] == cb[i]))
        assert len(row['ring_fraction_unicycle']) == len(out['distance_edges']) - 1
    # the goal itself (the grid's centre) parks; a lateral offset (x = 0, theta = 0) never does
    assert cu[:, :, 2, 2].all() and not cu[:, 0, 4, 2].any() and not cb[:, 0, 4, 2].any()
    # the delay enlarges both basins on this grid
    rows = out['per_delay']
    assert rows[1]['fraction_brockett'] > rows[0]['fraction_brockett']
    assert rows[1]['fraction_unicycle'] >= rows[0]['fraction_unicycle']
    # where both park the decay rates agree (the difference lives in the transient)
    assert rows[1]['median_rate_difference'] < 0.01 * rows[1]['median_rate_brockett']


@pytest.mark.graph   # spawns worker processes
def test_parking_basin_on_workers_gives_the_same_numbers():
    here = pk.parking_basin(1.0, [0.1], XS[::2], XS[::2], [0.0, 1.0], step=0.02, t_final=4.0)
    there = pk.parking_basin(1.0, [0.1], XS[::2], XS[::2], [0.0, 1.0], step=0.02, t_final=4.0,
                             jobs=2)
    for key in ('converged_unicycle', 'converged_brockett', 'per_delay'):
        assert here[key] == there[key]


def test_parking_rates_beside_rho_tau():
    out = pk.parking_rates([PARKS, LATERAL], 1.0, [0.1], engine='reference',
                           window=(3.0, 8.0))
    row = out['per_delay'][0]
    assert row['converged_unicycle'] == [True, False] == row['converged_brockett']
    assert row['rate_unicycle'][0] == pytest.approx(row['rate_brockett'][0], rel=1e-3)
    assert row['rate_unicycle'][0] > 1.0 and row['rho_delay'] == pytest.approx(0.9575, abs=1e-4)
    assert abs(row['rate_unicycle'][1]) < 1e-6       # the lateral offset does not decay
    assert row['max_rate_difference'] == pytest.approx(
        abs(row['rate_unicycle'][0] - row['rate_brockett'][0]))


@pytest.mark.parametrize('engine', pk.ENGINES)
def test_park_scenario_summary_and_figure(engine, tmp_path):
    png = str(tmp_path / f'{engine}.png')
    s = pk.park_scenario((0.0, 2.0, math.pi), goal=(1.0, 1.0, math.pi / 2), delay=0.1,
                         engine=engine, step=0.01, t_final=15.0, png=png)
    json.dumps(s, allow_nan=False)
    assert s['engine'] == engine and s['status'] == 0 and s['converged'] is True
    assert s['final_position_error'] < 1e-4 and s['final_heading_error_deg'] < 1e-2
    assert 1.0 < s['time_to_tolerance'] < 15.0
    assert s['rate'] == pytest.approx(1.029, abs=0.01) and s['n_switches'] > 10
    assert s['effective_delay'] == pytest.approx(0.1)
    assert os.path.getsize(png) > 20000
    with open(png, 'rb') as f:
        assert f.read(8) == b'\x89PNG\r\n\x1a\n'
    stuck = pk.park_scenario((0.2, 1.0, math.pi / 2), goal=(1.0, 1.0, math.pi / 2), delay=0.1,
                             engine=engine, t_final=10.0)
    # a pure lateral offset of 0.8 m: the heading is right, the robot parks 0.8 m to the side
    assert stuck['converged'] is False and stuck['time_to_tolerance'] is None
    assert stuck['final_position_error'] > 0.3


def test_park_scenario_with_limits_and_its_errors():
    s = pk.park_scenario((0.0, 2.0, math.pi), goal=(1.0, 1.0, math.pi / 2), delay=0.1,
                         limits={'v_max': 0.3, 'omega_max': 0.8, 'accel_max': 1.0},
                         t_final=20.0)
    assert s['peak_speed'] <= 0.3 and s['peak_turn_rate'] <= 0.8
    assert s['limits'] == Limits(v_max=0.3, omega_max=0.8, accel_max=1.0).as_dict()
    with pytest.raises(ValueError, match='engine must be one of twin, reference'):
        pk.park_scenario((1.0, 0.0, 0.0), engine='ros')
    with pytest.raises(ValueError, match='initial_pose must be one pose'):
        pk.park_scenario([(1.0, 0.0, 0.0), (2.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match='no acceleration limits'):
        pk.park_scenario((1.0, 0.0, 0.0), engine='reference', limits=Limits(accel_max=1.0))


def test_time_within_needs_the_end_inside_and_reports_the_last_entry():
    t = np.arange(6.0)
    assert pk.time_within(t, [1, 0.001, 1, 0.001, 0.001, 0.001], [0] * 6) == 3.0
    assert pk.time_within(t, [0.001] * 6, [0, 0, 0, 0, 0, 3.0]) is None
    assert pk.time_within(t, [0.001] * 6, [1.0] * 6) == 0.0


@pytest.mark.slow
def test_the_section_reports_what_it_computed(tmp_path):
    cfg = CONFIGS['quick']
    R = {t.name: t.func(*t.args) for t in sec.tasks(cfg)}
    s = sec.make(R, cfg, str(tmp_path))
    assert s['key'] == sec.KEY and os.path.getsize(tmp_path / sec.PNG) > 20000
    json.dumps(s['json'], allow_nan=False)
    rows = s['json']['per_delay']
    assert [r['delay'] for r in rows] == list(sec.TAUS)
    # the verdict's numbers are the computed ones
    last = rows[-1]
    assert f"{100 * last['fraction_unicycle']:.1f}%" in s['verdict']
    assert f"{100 * last['fraction_brockett']:.1f}%" in s['verdict']
    assert s['json']['basin_loss_at_largest_delay'] == pytest.approx(
        last['fraction_brockett'] - last['fraction_unicycle'])
    # what the section claims, checked on its numbers: the unicycle basin grows with tau,
    # the conversion costs basin at tau > 0 but not rate
    assert s['holds'] == s['json']['basin_grows_with_delay'] is True
    assert last['fraction_unicycle'] < last['fraction_brockett']
    assert s['json']['largest_relative_rate_difference'] < 0.01
    assert all(r['only_unicycle'] == 0 for r in rows[1:])
