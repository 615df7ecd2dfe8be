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
    # the twins at h = 0.01: the same rates to 1e-3 (measured 1.6e-4 and 8.9e-4), the same
    # classification
    twin = pk.parking_rates([PARKS, LATERAL], 1.0, [0.1], engine='twin', step=0.01,
                            window=(3.0, 8.0))
    assert twin['engine'] == 'twin' and twin['brockett_engine'] == 'sampled'
    w = twin['per_delay'][0]
    assert w['converged_unicycle'] == [True, False] == w['converged_brockett']
    for key in ('rate_unicycle', 'rate_brockett'):
        assert w[key][0] == pytest.approx(row[key][0], rel=1e-3)
        assert w[key][0] != row[key][0]


def test_basin_edges_and_grow_on_the_x_y_grid_only():
    c = np.zeros((2, 3, 3), dtype=bool)
    c[0, 1:, 1:] = True
    c[1] = True                    # one heading all parked: no edge, whatever the other does
    assert pk.basin_edges(c).astype(int).tolist() == [
        [[0, 1, 1], [1, 1, 1], [1, 1, 0]], [[0, 0, 0], [0, 0, 0], [0, 0, 0]]]
    m = np.zeros((1, 3, 4), dtype=bool)
    m[0, 0, 0] = m[0, 2, 2] = True
    assert pk.grow(m).astype(int).tolist() == [[[1, 1, 0, 0], [1, 0, 1, 0], [0, 1, 1, 1]]]


def test_check_sample_draws_next_to_the_disagreement_then_the_edges_then_the_rest():
    cu = np.zeros((1, 5, 5), dtype=bool)
    cu[..., 3:] = True
    cb = cu.copy()
    cb[0, 2, 2] = True             # the two loops split at the centre only
    flat = lambda pts: {np.ravel_multi_index((0, y, x), cu.shape) for y, x in pts}  # noqa: E731
    split = flat([(2, 2), (1, 2), (3, 2), (2, 1), (2, 3)])
    edges = set(np.flatnonzero(pk.basin_edges(cu) | pk.basin_edges(cb)))
    idx, near = pk.check_sample(cu, cb, 3, 2, seed=1)
    assert len(idx) == 5 and list(idx) == sorted(set(idx)) and len(set(idx) & split) >= 3
    # near: next to the boundary, whichever group drew the pose
    assert [i in split | edges for i in idx] == list(near) and near.sum() >= 3
    again, near2 = pk.check_sample(cu, cb, 3, 2, seed=1)
    assert list(again) == list(idx) and list(near2) == list(near)
    # more than the split and its neighbours: all of them, topped up from the basin edges
    idx, near = pk.check_sample(cu, cb, 8, 0, seed=1)
    assert near.all() and split <= set(idx) and set(idx) - split <= edges and len(idx) == 8
    # more than the grid: the grid, near-boundary poses flagged as such
    idx, near = pk.check_sample(cu, cb, 100, 100)
    assert list(idx) == list(range(25)) and set(idx[near]) == split | edges
    with pytest.raises(ValueError, match='differ in shape'):
        pk.check_sample(cu, cb[0], 1, 1)


def test_reference_check_counts_against_a_basin_with_planted_errors():
    goal = (0.2, -0.1, 0.3)
    xs = np.linspace(-1.2, 1.2, 4)
    basin = pk.parking_basin(1.0, [0.0, 0.3], xs, xs, [0.0, math.pi / 2], goal=goal, step=0.02,
                             t_final=8.0)
    size = 2 * 4 * 4
    # tau = 0 alone (a closed form, cheap), every pose: the draw does not matter
    at0 = dict(basin, delays=[0.0], converged_unicycle=basin['converged_unicycle'][:1],
               converged_brockett=basin['converged_brockett'][:1])
    whole = pk.reference_check(at0, size, size)
    r0 = whole['per_delay'][0]
    assert len(whole['per_delay']) == 1
    assert r0['checked'] == size and r0['indices'][5] == [0, 1, 1]
    # at tau = 0 the two loops are one system: the same closed form, the same verdicts
    assert r0['reference_unicycle'] == r0['reference_brockett'] and r0['reference_differ'] == 0
    for k, (it, iy, ix) in enumerate(r0['indices']):
        np.testing.assert_array_equal(
            r0['poses'][k], pk.pose_grid(xs, xs, basin['thetas'][it], goal)[iy * 4 + ix])
        assert r0['basin_unicycle'][k] == basin['converged_unicycle'][0][it][iy][ix]
    assert r0['agree_unicycle'] == sum(a == b for a, b in zip(r0['basin_unicycle'],
                                                              r0['reference_unicycle']))
    # plant an error in the basin: the count moves by one, the reference does not
    planted = json.loads(json.dumps(at0))
    it, iy, ix = r0['indices'][7]
    planted['converged_brockett'][0][it][iy][ix] ^= True
    p0 = pk.reference_check(planted, size, size)['per_delay'][0]
    assert p0['reference_brockett'] == r0['reference_brockett']
    assert p0['agree_brockett'] == r0['agree_brockett'] + (-1 if r0['basin_brockett'][7] ==
                                                           r0['reference_brockett'][7] else 1)
    assert p0['basin_differ'] == r0['basin_differ'] + (
        1 if r0['basin_unicycle'][7] == r0['basin_brockett'][7] else -1)
    # at tau = 0.3, a few poses: the engines' own verdicts, the basin's goal and T
    small = pk.reference_check(basin, 2, 1, seed=4)
    r3 = small['per_delay'][1]
    assert r3['delay'] == 0.3 and r3['checked'] == 3 and sum(r3['near_boundary']) >= 2
    uni = simulate_parking_reference(r3['poses'], ParkingLaw(1.0, goal), 0.3, 8.0)
    bro = pk.brockett_run(to_brockett(r3['poses'], goal), 1.0, 0.3, 8.0, engine='reference')
    assert r3['reference_unicycle'] == uni.converged().tolist()
    assert r3['reference_brockett'] == bro.converged.tolist()
    assert r3['reference_only_brockett'] == sum(b and not u for u, b in zip(
        r3['reference_unicycle'], r3['reference_brockett']))
    json.dumps(small, allow_nan=False)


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
    # the reference check and the twins' rates: new keys, the verdict's numbers
    checks, tot = s['json']['reference_check'], s['json']['reference_check_totals']
    assert [c['delay'] for c in checks] == list(sec.TAUS)
    assert [c['checked'] for c in checks] == [sum(n) for n in sec.settings(cfg)['check']]
    assert tot['checked'] == sum(c['checked'] for c in checks)
    assert tot['agree_unicycle'] == sum(c['agree_unicycle'] for c in checks) <= tot['checked']
    assert (f"the reference classifies {tot['agree_unicycle']} as the unicycle twin does and "
            f"{tot['agree_brockett']} as the Brockett twin does") in s['verdict']
    assert checks[0]['reference_differ'] == 0          # tau = 0: one system
    twin = s['json']['rates_twin']
    assert [r['delay'] for r in twin] == list(sec.TAUS)
    assert 0 < s['json']['largest_relative_twin_rate_difference'] < 0.05
    assert f"{100 * s['json']['largest_relative_twin_rate_difference']:.2g}%" in s['verdict']
