"""
Ensemble sweeps (delaystab rate / heatmap / basin-sweep) against independent computations.

Graph runs here are short (h = 10 ms, a few hundred steps); the graph in sim
mode is the sampled-data twin, so graph numbers are checked against
``core.sampled.simulate_sampled`` to round-off, and reference-engine numbers
against direct calls of ``core.dde.solve_dde``.
"""
import json

from delaystab_ros import cli
from delaystab_ros.core import theory
from delaystab_ros.core.dde import solve_dde
from delaystab_ros.core.sampled import simulate_sampled
from delaystab_ros.core.systems import planar, so3, so3_to_state
from delaystab_ros.experiments import basin, fitting
from delaystab_ros.experiments.heatmap import heatmap, SO3_X, SO3_Y
from delaystab_ros.experiments.rate import rate, rate_grid
from delaystab_ros.graph.ensembles import run_ensemble
import numpy as np
import pytest

H = 1e-2


@pytest.mark.graph
def test_graph_rate_equals_the_sampled_twin_rate_on_the_same_window():
    window = (1.0, 4.0)
    g = rate(alpha=0.5, delay=0.1, initial=(1.0, 0.0, 0.25), window=window,
             engine='ros', step=H)
    tw = simulate_sampled(planar(), 0.5, 0.1, np.array([1.0, 0.0, 0.25]), window[1], H,
                          history='iota+')
    twin_rate, _ = fitting.fit_rate(tw.t, np.linalg.norm(tw.y[0], axis=0), window)
    assert abs(g['rate'] - twin_rate) < 1e-9
    assert np.max(np.abs(np.asarray(g['final_state']) - tw.final_state[0])) < 1e-12
    assert g['engine'] == 'ros' and g['step'] == H and g['effective_delay'] == pytest.approx(0.1)
    assert g['rho_delay'] == pytest.approx(float(theory.rho_delay(0.5, 0.1)))
    assert g['rho_0'] == 1.0
    json.dumps(g, allow_nan=False)


def test_reference_rate_is_the_fit_of_the_reference_trajectory():
    window = (2.0, 6.0)
    r = rate(alpha=0.5, delay=0.1, window=window, engine='reference', n_points=301)
    t = np.linspace(0.0, 6.0, 301)
    res = solve_dde(planar(), 0.5, 0.1, [1.0, 0.0, 0.25], 6.0, history='iota+', t_eval=t)
    slope = np.polyfit(t[t >= 2.0], np.log(np.linalg.norm(res.y[0][:, t >= 2.0], axis=0)), 1)[0]
    assert r['rate'] == pytest.approx(-slope, abs=1e-12)
    assert r['final_state'] == pytest.approx(res.final_state[0].tolist(), abs=1e-15)
    assert r['rho_delay'] == pytest.approx(float(theory.rho_delay(0.5, 0.1)), rel=1e-12)


@pytest.mark.graph
def test_rate_grid_through_the_graph_equals_the_twin_per_member():
    alphas, window = [0.6, 1.2], (1.0, 3.0)
    g = rate_grid(alphas, [0.1], (1.0, 0.0, 0.25), window, history='constant',
                  engine='ros', step=H)
    tw = simulate_sampled(planar(), np.array(alphas), 0.1, np.tile([1.0, 0.0, 0.25], (2, 1)),
                          window[1], H, history='constant')
    rates, _ = fitting.fit_rates(tw.t, np.linalg.norm(tw.y, axis=1), window)
    assert np.allclose(g['rate'][0], rates, atol=1e-9)
    ref = rate_grid(alphas, [0.1], (1.0, 0.0, 0.25), window, history='constant',
                    engine='reference')
    # the twin acts like the DDE with delay tau + h/2: close, not equal
    assert np.allclose(g['rate'][0], ref['rate'][0], atol=0.05)


@pytest.mark.graph
def test_a_tau_sweep_is_successive_runs_of_one_graph_equal_to_fresh_graphs(monkeypatch):
    from delaystab_ros.graph import runner
    built = []
    original = runner.GraphSession.__init__

    def counting(self, *args, **kwargs):
        built.append(1)
        original(self, *args, **kwargs)
    monkeypatch.setattr(runner.GraphSession, '__init__', counting)
    alphas, delays, window = [0.6, 1.2], [0.0, 0.05, 0.2], (1.0, 2.0)
    grid = rate_grid(alphas, delays, (1.0, 0.0, 0.25), window, history='constant',
                     engine='ros', step=H)
    assert len(built) == 1          # one graph, three runs over the plant's reset service
    # each tau's run is exactly the run a graph of its own gives
    for i, tau in enumerate(delays):
        alone = run_ensemble(np.tile([1.0, 0.0, 0.25], (2, 1)), delay=tau,
                             alpha=0.6, alphas=alphas, step=H, duration=window[1],
                             history='constant', fit_window=window, read=False)
        assert grid['rate'][i] == alone.summary['rate']
        assert grid['converged'][i] == alone.summary['converged']
    assert len(built) == 1 + len(delays)
    assert grid['rate'][0] != grid['rate'][2]   # tau changed between the runs


@pytest.mark.graph
def test_a_kept_graph_takes_gains_for_another_member_count_as_a_fresh_graph_would():
    from delaystab_ros.graph.ensembles import graph_sessions
    five, many = np.tile([1.0, 0.0, 0.3], (5, 1)), np.tile([1.0, 0.0, 0.25], (18, 1))
    gains = np.linspace(0.3, 2.0, 18)
    runs = [{'states': five, 'delay': 0.1}, {'states': many, 'delay': 0.05, 'alphas': gains},
            {'states': five, 'delay': 0.05},
            {'states': many, 'delay': 0.05, 'alphas': gains[::-1]}]
    common = {'step': H, 'duration': 1.0, 'history': 'constant', 'fit_window': (0.5, 1.0),
              'read': False}
    # The controller checks gains against the members of the run it knows (5, then
    # 18): a kept graph must not refuse the gains of a run with another count.
    with graph_sessions():
        kept = [run_ensemble(r.pop('states'), **r, **common) for r in [dict(r) for r in runs]]
    for run, got in zip(runs, kept):
        alone = run_ensemble(run['states'], **{k: v for k, v in run.items() if k != 'states'},
                             **common)
        assert got.batch == alone.batch and got.summary['rate'] == alone.summary['rate']
        assert got.summary['final_state'] == alone.summary['final_state']
    assert kept[1].summary['rate'] != kept[3].summary['rate']


def so3_log_norm_y(alpha, tau, T, order, engine='reference', step=None):
    """Return log ||y(T)|| of the so(3) example, computed directly (not through heatmap())."""
    state = so3_to_state(np.array(SO3_X), np.array(SO3_Y))
    if engine == 'sampled':
        final = simulate_sampled(so3(), alpha, tau, state, T, step, history='constant',
                                 order=order).final_state
    else:
        final = solve_dde(so3(), alpha, tau, state, T, history='constant', order=order).final_state
    return float(np.log(np.linalg.norm(final[0, 3:])))


def test_heatmap_cell_equals_a_direct_so3_run():
    h = heatmap([1.5, 2.5], [0.1], T=3.0, order='both', engine='reference')
    for order in ('consistent', 'printed'):
        for j, a in enumerate((1.5, 2.5)):
            e = so3_log_norm_y(a, 0.1, 3.0, order)
            assert h['log_norm_y'][order][0][j] == pytest.approx(e, abs=1e-10)
    single = heatmap([1.5, 2.5], [0.1], T=3.0, order='printed', engine='reference')
    assert single['log_norm_y']['printed'] == h['log_norm_y']['printed']


@pytest.mark.graph
def test_heatmap_through_the_graph_equals_the_twin_and_orders_as_one_ensemble():
    both = heatmap([1.0, 2.0], [0.0, 0.1], T=2.0, order='both', engine='ros', step=H)
    printed = heatmap([1.0, 2.0], [0.1], T=2.0, order='printed', engine='ros', step=H)
    # the printed law with alpha is the consistent law with -alpha: bit for bit
    assert printed['log_norm_y']['printed'][0] == both['log_norm_y']['printed'][1]
    for i, tau in enumerate((0.0, 0.1)):
        for order in ('consistent', 'printed'):
            for j, a in enumerate((1.0, 2.0)):
                e = so3_log_norm_y(a, tau, 2.0, order, engine='sampled', step=H)
                assert both['log_norm_y'][order][i][j] == pytest.approx(e, abs=1e-9)
    assert both['history'] == 'constant' and both['orders'] == ['consistent', 'printed']
    json.dumps(both, allow_nan=False)


@pytest.mark.graph
def test_alpha_ensemble_through_the_graph_refuses_an_iota_history():
    with pytest.raises(ValueError, match='constant'):
        heatmap([1.0, 2.0], [0.1], T=1.0, engine='ros', history='iota', step=H)
    with pytest.raises(ValueError, match='ONE alpha'):
        run_ensemble(np.tile([1.0, 0.0, 0.25], (2, 1)), delay=0.1, alphas=[0.5, 1.0],
                     step=H, duration=0.1, history='iota+')


@pytest.mark.graph
def test_basin_bracket_through_the_graph_brackets_the_twin_boundary():
    g = basin.basin_bracket(1.0, 0.1, engine='ros', step=H, members=11)
    twin = basin.basin_boundary(1.0, 0.1, engine='sampled', step=H,
                                verify=False)['boundary_coefficient']
    lo, hi = g['bracket']
    assert lo <= twin <= hi
    # z0 - z(T) misses only the fall of z after T, of order r(T)^2 ~ 1e-7
    assert g['boundary_direct'] == pytest.approx(twin, abs=1e-6)
    assert g['runs'] == 2 and g['monotone'] and g['exceeds_undelayed']
    assert hi - lo <= (g['coarse_bracket'][1] - g['coarse_bracket'][0]) / 9


def test_monitor_rule_in_numpy_matches_the_tracker():
    from delaystab_ros.core.convergence import converged, ConvergenceTracker
    s = so3()
    init = np.array([[0.2, 1.1, 1.1, 0.1, 0.2, 3.0], [1.0, 0.0, 0.0, 0.0, 0.0, 0.5]])
    final = np.array([[1e-3, 0, 0, 1e-5, 0, 0], [1e-3, 0, 0, 0, 0, 0.4]])
    tr = ConvergenceTracker(s, init, (0, 1))
    tr.update(1.0, final)
    assert converged(s, init, final).tolist() == tr.converged().tolist()


def test_cli_subcommands(capsys, tmp_path):
    parser = cli.build_parser()
    args = parser.parse_args(['rate', '--engine', 'reference', '--window', '1', '3', '--json',
                              '--png', str(tmp_path / 'rate.png')])
    args.func(args)
    out = json.loads(capsys.readouterr().out)
    assert out['engine'] == 'reference' and out['rate'] > 0 and out['rho_0'] == 1.0
    assert (tmp_path / 'rate.png').stat().st_size > 10000
    args = parser.parse_args(['heatmap', '--alphas', '1', '2', '--delays', '0.1', '--T', '1',
                              '--order', 'both', '--json'])
    args.func(args)
    out = json.loads(capsys.readouterr().out)
    assert set(out['log_norm_y']) == {'consistent', 'printed'}
    assert len(out['log_norm_y']['printed'][0]) == 2
    args = parser.parse_args(['reproduce', '--out', str(tmp_path), '--quick'])
    assert args.quick and args.out == str(tmp_path) and args.func is cli.cmd_reproduce
    args = parser.parse_args(['basin-sweep', '--delays', '0.05', '--json'])
    assert args.func is cli.cmd_basin_sweep and args.method == 'auto'
    args = parser.parse_args(['basin-sweep', '--delays', '0.05', '--engine', 'sampled',
                              '--step', '0.004', '--json'])
    args.func(args)
    out = json.loads(capsys.readouterr().out)
    assert out['method'] == 'drift' and out['engine'] == 'sampled'
    assert 0.5 < out['boundary_coefficient'][0] < 0.6
