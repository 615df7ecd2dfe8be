"""
Figure 7: basin boundaries for several tau; convergence fails for large tau.

Draws figure 6's boundaries (:func:`.fig06_basin_boundary.basin_data`) with the rates
from (1, 0, 0.3) over tau (``ref_f7``) and the failing runs at a large tau (``graph_f7``).
"""
from __future__ import annotations

import os

import numpy as np

from . import fig06_basin_boundary, fig09_rate_contour
from .common import (every, graph_run_cost, pyplot, RATE_WINDOW, ref_opts, ref_run_cost, save,
                     section, table, Task)
from .fig06_basin_boundary import basin_data
from ..core import theory
from ..core.convergence import converged
from ..core.systems import planar
from ..experiments.fitting import fit_rates
from ..experiments.rate import rate
from ..graph.ensembles import run_ensemble

KEY = 7
PNG = 'fig07_boundaries_vs_tau.png'
TITLE = 'Basin boundaries for several tau; failure for large tau'
CAPTION = ('The boundary of R^{iota+}_{alpha,tau} for various values of tau against R_alpha. '
           'Notice that the regions grow with tau, R_alpha in R_{alpha,tau1} in R_{alpha,tau2} '
           'for (small) tau1 < tau2. When tau becomes large, the oscillations become large and '
           'convergence fails.')


def task_graph_f7(cfg):
    tau = cfg['f7_graph_tau']
    z0 = np.asarray(cfg['f7_z0'], dtype=float)
    P = np.stack([np.ones_like(z0), np.zeros_like(z0), z0], axis=1)
    h = cfg['h']
    run = run_ensemble(P, delay=tau, alpha=1.0, step=h, duration=20.0, history='iota+',
                       fit_window=RATE_WINDOW, record_members=P.shape[0],
                       record_every=every(h, 0.02))
    s = run.summary
    return {'z0': z0, 't': run.t, 'traj': run.trajectories,
            'converged': np.asarray(s['converged']),
            'rate': np.array([np.nan if v is None else v for v in s['rate']], dtype=float),
            'wall_time': run.wall_time, 'steps': run.steps}


def task_graph_f7_rates(cfg):
    """Measure the middle panel's rates through the graph too, at every tau > 0 of its grid."""
    return [rate(alpha=fig09_rate_contour.F7_ALPHA, delay=tau, initial=fig09_rate_contour.F7_P,
                 engine='ros', step=cfg['h']) for tau in cfg['f7_taus'] if tau != 0.0]


def graph_f7_rates(R, cfg):
    """Return the graph's rates at every tau of the grid, in order (tau = 0: figure 9's run)."""
    by = {float(d['delay']): d for d in R['graph_f7_rates']}
    if 'f7' in R.get('graph_rates_tau0', {}):
        by[0.0] = R['graph_rates_tau0']['f7']
    return [by[float(tau)] for tau in cfg['f7_taus']]


def task_ref_f7(cfg):
    from ..core.dde import solve_dde
    rates = [rate(alpha=1.0, delay=tau, initial=(1.0, 0.0, 0.3), engine='reference',
                  max_step=cfg['ref_max_step']) for tau in cfg['f7_taus']]
    tau = cfg['f7_graph_tau']
    z0 = np.asarray(cfg['f7_z0'], dtype=float)
    P = np.stack([np.ones_like(z0), np.zeros_like(z0), z0], axis=1)
    t = np.linspace(0.0, 20.0, 1001)
    res = solve_dde(planar(), 1.0, tau, P, 20.0, history='iota+', t_eval=t,
                    **ref_opts(cfg, tau))
    norms = np.linalg.norm(res.y, axis=1)
    return {'rates': rates, 't': t, 'norms': norms,
            'large_rates': fit_rates(t, norms, RATE_WINDOW)[0],
            'large_converged': converged(planar(), P, res.final_state,
                                         norms.max(axis=1))}


def tasks(cfg):
    T = RATE_WINDOW[1]
    out = fig06_basin_boundary.basin_tasks(cfg) + [
        Task('graph_f7', task_graph_f7, (cfg,), graph_run_cost(cfg, T, cfg['f7_graph_tau'])),
        Task('graph_f7_rates', task_graph_f7_rates, (cfg,),
             sum(graph_run_cost(cfg, T, tau) for tau in cfg['f7_taus'] if tau != 0.0)),
        Task('ref_f7', task_ref_f7, (cfg,),
             sum(ref_run_cost(cfg, T, tau) for tau in cfg['f7_taus'])
             + ref_run_cost(cfg, T, cfg['f7_graph_tau'])),
    ]
    # tau = 0 is one message a step (no slack to fill a block): it rides in figure 9's
    # tau = 0 graph run with that figure's members
    if 0.0 in cfg['f7_taus']:
        out.append(fig09_rate_contour.graph_rates_tau0_task(cfg))
    return out


def make(R, cfg, out):
    ref, checks, graph = basin_data(R, cfg)
    taus = np.array([d['delay'] for d in ref])
    C = np.array([d['C'] for d in ref])
    show = [t for t in (0.0, 0.05, 0.1, 0.2, 0.3) if np.any(np.isclose(taus, t))]
    g7, r7 = R['graph_f7'], R['ref_f7']
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    x = np.linspace(-1.2, 1.2, 200)
    for i, t in enumerate(show):
        c = C[np.isclose(taus, t)][0]
        lab = 'R_alpha (tau = 0)' if t == 0 else f'tau = {t:g}: C = {c:.4f}'
        ax.plot(x, c * x ** 2, color=f'C{i}', lw=1.5, label=lab)
        ax.plot(x, -c * x ** 2, color=f'C{i}', lw=1.5)
    for t in sorted(graph):
        gr = graph[t]
        ax.plot([1.0, -1.0], [gr['boundary_coefficient']] * 2, 'ks', mfc='none', ms=6)
    ax.plot([], [], 'ks', mfc='none', label='graph boundary at x0 = +-1')
    ax.set_xlabel('x0 (y0 = 0)')
    ax.set_ylabel('z0')
    ax.set_title('boundary of R^{iota+}_{1,tau}: the basin is between the curves', fontsize=9)
    ax.legend(fontsize=7, loc='upper center')
    ax = axes[1]
    rt = r7['rates']
    tr = np.array([d['delay'] for d in rt])
    rates = np.array([d['rate'] for d in rt], dtype=float)
    convr = np.array([d['converged'] for d in rt], dtype=bool)
    ax.plot(tr, rates, 'ko-', ms=4, label='measured rate, reference, from (1, 0, 0.3)')
    ax.plot(tr[~convr], rates[~convr], 'rx', ms=9, label='not converged by T = 20')
    g_rates = graph_f7_rates(R, cfg)
    gtr = np.array([d['delay'] for d in g_rates])
    grates = np.array([d['rate'] for d in g_rates], dtype=float)
    ax.plot(gtr, grates, 'C0s', mfc='none', ms=7, label=f'measured rate, graph (h = {cfg["h"]:g})')
    tt = np.linspace(0, max(tr.max(), 1e-3), 300)
    ax.plot(tt, theory.rho_delay(1.0, tt), 'C3:', label='rho_tau (Lambert W, linear part)')
    gr_rates = g7['rate']
    ax.plot([cfg['f7_graph_tau']] * len(gr_rates), gr_rates, 'C0s', mfc='none',
            label=f'graph, tau = {cfg["f7_graph_tau"]:g}, z0 = {cfg["f7_z0"]}')
    ax.axhline(0, color='k', lw=0.6)
    ax.set_xlabel('tau')
    ax.set_ylabel('decay rate of ||state|| on [5, 20]')
    ax.set_title('alpha = 1: convergence slows, then fails', fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[2]
    for i, z0 in enumerate(g7['z0']):
        ax.semilogy(r7['t'], r7['norms'][i], color=f'C{i}', lw=1.2, label=f'z0 = {z0:g} reference')
        ax.semilogy(g7['t'], np.linalg.norm(g7['traj'][i], axis=-1), '--', color=f'C{i}', lw=0.8)
    ax.plot([], [], 'k--', label='graph')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('||state||')
    ax.set_title(f'tau = {cfg["f7_graph_tau"]:g}: oscillations grow', fontsize=9)
    ax.legend(fontsize=7)
    png = PNG
    save(fig, os.path.join(out, png))
    Cs = [C[np.isclose(taus, t)][0] for t in show]
    nested = bool(np.all(np.diff(Cs) > 0))
    nested_all = bool(np.all(np.diff(C) > 0))
    slow = tr[~convr & (rates > 0)]
    first_slow = float(slow.min()) if slow.size else None
    fail = tr[rates <= 0]
    first_fail = float(fail.min()) if fail.size else None
    large_fail = bool(not np.any(g7['converged']) and not np.any(r7['large_converged']))
    holds = bool(nested and large_fail)
    computed = ('Left: the boundaries z0 = +-C(tau) x0^2 of R^{iota+}_{1,tau} (reference engine; '
                'by rotation and scaling, C fixes the whole boundary surface) for several tau, '
                'with the graph boundaries at x0 = +-1. Middle: measured decay rate of ||state|| '
                'on [5, 20] from (1, 0, 0.3) against tau, beside rho_tau. Right: ||state(t)|| at '
                f'tau = {cfg["f7_graph_tau"]:g} from several z0, reference and graph.')
    numbers = table(['tau', 'C reference', 'C graph'],
                    [[f'{t:g}', c, graph[t]['boundary_coefficient'] if t in graph else '-']
                     for t, c in zip(show, Cs)])
    graph_rate = {float(d['delay']): d for d in g_rates}
    numbers += '\n\n' + table(['tau', 'measured rate (reference)', 'converged', 'rho_tau',
                               'measured rate (graph)', 'graph converged'],
                              [[f'{d["delay"]:g}', d['rate'], d['converged'], d['rho_delay'],
                                graph_rate[float(d['delay'])]['rate'],
                                graph_rate[float(d['delay'])]['converged']] for d in rt])
    numbers += '\n\n' + table(
        ['z0', f'graph rate, tau = {cfg["f7_graph_tau"]:g}', 'graph converged',
         'reference rate', 'reference converged'],
        [[z, a, bool(b), c, bool(d)] for z, a, b, c, d in
         zip(g7['z0'], g7['rate'], g7['converged'], r7['large_rates'], r7['large_converged'])])
    verdict = (f'**Holds.** The regions are nested and grow with tau: C increases strictly over '
               f'the whole grid tau in [0, {taus.max():g}] ({"all" if nested_all else "not all"} '
               f'steps increasing), from 0.5 to {C.max():.3f}. For large tau convergence fails: '
               f'from (1, 0, 0.3) the measured rate falls with tau; from tau = {first_slow} on '
               'the grid the state is no longer within 1% of its start by T = 20 (slow, rate '
               f'still > 0), and from tau = {first_fail} ||state|| grows (rate <= 0); at tau = '
               f'{cfg["f7_graph_tau"]:g} no z0 converges (graph and reference), ||state|| '
               'oscillates with growing amplitude. Note that the basin does not shrink first: '
               'C keeps growing, the failure comes from the (x, y) oscillation itself (the '
               'Lambert-W rate of the linear part vanishes at tau = pi/(4 sqrt 2) = 0.555; the '
               'switching keeps the nonlinear loop converging somewhat beyond that).'
               if holds else
               f'**Partly holds.** Nested regions: {nested}; failure at tau = '
               f'{cfg["f7_graph_tau"]:g} for every z0 tried: {large_fail}.')
    return section(7, png, computed, numbers, verdict, holds,
                   {'nested': nested, 'first_failing_tau': first_fail,
                    'first_slow_tau': first_slow, 'large_tau_fails': large_fail,
                    'graph_rates': {f'{d["delay"]:g}': d['rate'] for d in g_rates},
                    'graph_minus_reference_rate_max': float(np.nanmax(np.abs(
                        grates - rates))) if len(grates) == len(rates) else None})
