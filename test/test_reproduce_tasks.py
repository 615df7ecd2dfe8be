"""
The task list of ``delaystab reproduce``: grids, shared runs and packing, without running it.

The members one run shares among figures (the tau = 0 runs) must get the numbers
of a run of their own; every figure's graph grid must be its reference grid; the
driver starts the dearest task first, by the previous report's times, and the
cheap ones figure by figure.
"""
from delaystab_ros.core.systems import sln
from delaystab_ros.experiments.basin import basin_along_ray, ray_states
from delaystab_ros.experiments.heatmap import heatmap
from delaystab_ros.experiments.parking import parking_basin
from delaystab_ros.experiments.rate import rate, rate_members
from delaystab_ros.reproduce import beyond_sl3
from delaystab_ros.reproduce.common import CONFIGS, Task
from delaystab_ros.reproduce.driver import collect_tasks, task_costs, task_order
import numpy as np
import pytest


class _Fig:
    """A figure module as task_order sees one: its KEY."""

    def __init__(self, key):
        self.KEY = key


def _names(mode):
    return {t.name for t in collect_tasks(dict(CONFIGS[mode]))[0]}


def test_task_costs_prefer_the_measured_times_and_scale_the_estimates():
    tasks = [Task('a', float, (), 2.0), Task('b', float, (), 4.0), Task('c', float, (), 1.0)]
    old = {'mode': 'full', 'task_times_s': {'a': 1.0, 'b': 2.0, 'gone': 9.0}}
    assert task_costs(tasks, old, 'full') == {'a': 1.0, 'b': 2.0, 'c': 0.5}
    assert task_costs(tasks, old, 'quick') == {'a': 2.0, 'b': 4.0, 'c': 1.0}   # other mode
    assert task_costs(tasks, None, 'full') == {'a': 2.0, 'b': 4.0, 'c': 1.0}


def test_task_order_dear_tasks_longest_first_then_the_cheap_ones_figure_by_figure():
    costs = {'big': 20.0, 'mid': 6.0, 'a1': 0.5, 'a2': 0.2, 'b1': 0.9, 'b2': 0.1, 'shared': 0.3}
    tasks = [Task(n, float, (), 1.0) for n in costs]
    figs = [_Fig('A'), _Fig('B'), _Fig('C')]
    needs = {'A': {'a1', 'a2', 'shared', 'big'}, 'B': {'b1', 'b2', 'shared'}, 'C': {'mid'}}
    order = [t.name for t in task_order(tasks, needs, costs, 2, figs)]
    # dear: 0.05 of 28 s over 2 workers = 0.7 s or more; then A (its dearest cheap task is
    # the dearest), the task it shares with B in it, then what B still needs
    assert order == ['big', 'mid', 'b1', 'a1', 'shared', 'a2', 'b2']
    assert sorted(order) == sorted(costs)
    # the real list: every task once, the dear ones first and longest first
    cfg = dict(CONFIGS['full'])
    real, real_needs = collect_tasks(cfg)
    c = task_costs(real, None, 'full')
    got = task_order(real, real_needs, c, 2)
    assert sorted(t.name for t in got) == sorted(t.name for t in real)
    split = 0.05 * sum(c.values()) / 2
    dear = [c[t.name] for t in got if c[t.name] >= split]
    assert [c[t.name] for t in got[:len(dear)]] == sorted(dear, reverse=True)


def test_parking_basin_one_cell_a_delay_gives_the_numbers_of_one_cell_a_heading():
    xs = np.linspace(-1.5, 1.5, 5)
    kw = {'step': 0.02, 't_final': 3.0, 'engine': 'twin'}
    a = parking_basin(1.0, [0.0, 0.2], xs, xs, [0.0, 1.0, 2.5], **kw)
    b = parking_basin(1.0, [0.0, 0.2], xs, xs, [0.0, 1.0, 2.5], cells='delay', **kw)
    a.pop('wall_time'), b.pop('wall_time')
    assert a == b
    with pytest.raises(ValueError, match='cells'):
        parking_basin(1.0, [0.0], xs, xs, [0.0], cells='pose', **kw)


@pytest.mark.parametrize('mode', ['full', 'quick'])
def test_the_sl3_rays_go_through_the_graph_at_every_tau_of_their_grid(mode):
    cfg = dict(CONFIGS[mode])
    names = _names(mode)
    s = beyond_sl3.settings(cfg)

    def covered(prefix, row_taus):
        got = {(a, t) for a in beyond_sl3.RAY_ALPHAS for t in s['ray_taus']
               if f'{prefix}_ray_{a:g}_{t:g}' in names}
        # the rays at tau = 0 ride in the row at tau = 0 when there is one
        got |= {(a, 0.0) for a in beyond_sl3.RAY_ALPHAS
                if 0.0 in row_taus and 0.0 in s['ray_taus']}
        return got

    want = {(a, t) for a in beyond_sl3.RAY_ALPHAS for t in s['ray_taus']}
    assert covered('ref_sl3', cfg['f10_taus']) == want
    assert covered('graph_sl3', cfg['f10_graph_taus']) == want
    assert {n for n in names if n.startswith('ref_sl3_row_')} == \
        {f'ref_sl3_row_{t:g}' for t in cfg['f10_taus']}


def test_full_mode_graph_grids_are_the_reference_grids():
    cfg = dict(CONFIGS['full'])
    assert cfg['f8_taus_graph'] == cfg['f8_taus_ref']
    assert cfg['f9_graph_taus'] == cfg['f9_taus']
    assert cfg['f10_graph_taus'] == cfg['f10_taus']
    names = _names('full')
    # tau = 0 of figures 7-9 is one shared graph run, not one each
    assert 'graph_rates_tau0' in names
    assert not {'graph_f8_0', 'graph_f9_0'} & names
    assert {f'graph_f10_{t:g}' for t in cfg['f10_graph_taus']} <= names
    assert {f'graph_sl3_{t:g}' for t in cfg['f10_graph_taus']} <= names


def test_rate_members_gives_each_member_the_numbers_of_its_own_run():
    members = [(0.5, (1.0, 0.0, 0.25)), (1.0, (1.0, 0.0, 0.3)), (1.5, (1.0, 0.0, 0.25))]
    both = rate_members([a for a, _ in members], 0.1, [p for _, p in members], (2.0, 6.0),
                        history='constant', engine='sampled', step=0.01, trajectories=1)
    for k, (a, p) in enumerate(members):
        alone = rate(alpha=a, delay=0.1, initial=p, window=(2.0, 6.0), history='constant',
                     engine='sampled', step=0.01, trajectory=k == 0)
        for key in ('rate', 'fit_rms', 'converged', 'final_state', 'n_switches', 'rho_delay',
                    'effective_delay'):
            assert both[k][key] == alone[key], (k, key)
        assert ('norm' in both[k]) == (k == 0)
        if k == 0:
            assert both[0]['t'] == alone['t'] and both[0]['norm'] == alone['norm']


def test_ray_members_riding_in_a_heatmap_row_get_the_numbers_of_their_own_run():
    alphas, scales, T = [1.0, 2.0], np.geomspace(0.1, 3.0, 5), 3.0
    riders = ray_states(beyond_sl3.X_DIR, beyond_sl3.Y_DIR, scales)
    extra = (np.vstack([riders, riders]), np.repeat([1.0, 2.0], scales.size))
    kw = {'T': T, 'engine': 'reference', 'step': 0.01, 'system': sln(3),
          'initial_state': beyond_sl3.STATE}
    plain = heatmap(alphas, [0.0], **kw)
    ride = heatmap(alphas, [0.0], extra_members=extra, **kw)
    assert ride['log_norm_y'] == plain['log_norm_y'] and ride['converged'] == plain['converged']
    for k, a in enumerate((1.0, 2.0)):
        own = basin_along_ray(sln(3), beyond_sl3.X_DIR, beyond_sl3.Y_DIR, scales, a, 0.0, T,
                              step=0.01)
        sl = slice(k * scales.size, (k + 1) * scales.size)
        assert np.asarray(ride['extra']['converged'])[0, sl].tolist() == own['converged']
        got = np.maximum(np.asarray(ride['extra']['log_norm_y'], dtype=float)[0, sl],
                         np.log(1e-300))
        assert got.tolist() == own['final_log_norm_y']


@pytest.mark.graph
def test_through_the_graph_at_tau_0_shared_members_equal_their_own_runs():
    # iota+ alone, constant in the shared alpha ensemble: at tau = 0 no history is read
    shared = rate_members([0.5, 1.0], 0.0, [(1.0, 0.0, 0.25), (1.0, 0.0, 0.3)], (1.0, 3.0),
                          history='constant', engine='ros', step=0.01, trajectories=1)
    for k, (a, p) in enumerate([(0.5, (1.0, 0.0, 0.25)), (1.0, (1.0, 0.0, 0.3))]):
        alone = rate(alpha=a, delay=0.0, initial=p, window=(1.0, 3.0), history='iota+',
                     engine='ros', step=0.01, trajectory=k == 0)
        for key in ('rate', 'converged', 'final_state', 'n_switches', 'effective_delay'):
            assert shared[k][key] == alone[key], (k, key)
        if k == 0:
            assert shared[0]['t'] == alone['t'] and shared[0]['norm'] == alone['norm']
