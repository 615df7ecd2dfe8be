"""
Figure 10: heatmap of log ||y(20)|| over (alpha, tau), so(3) example, both law orders.

Reference engine over the grid (both orders as one batch, one task per tau), the node
graph at every tau.
"""
from __future__ import annotations

import os

import numpy as np

from .common import graph_run_cost, pyplot, ref_run_cost, save, section, table, Task
from ..experiments.heatmap import cell_edges, heatmap, heatmap_stats, SO3_Y

KEY = 10
PNG = 'fig10_so3_heatmap.png'
TITLE = 'so(3) heatmap of log ||y(20)|| over (alpha, tau), both law orders'
CAPTION = ('A heatmap of log ||y(20)|| against (alpha, tau) for the example in Section VI-A. '
           'While the state y fails to be driven to the origin when tau = 0, there are certain '
           'values of tau > 0 where y -> 0.')


def task_graph_f10(cfg, tau):
    return heatmap(cfg['f10_alphas'], [tau], order='both', engine='ros', step=cfg['h'])


def task_ref_f10(cfg, taus):
    return heatmap(cfg['f10_alphas'], taus, order='both', engine='reference',
                   step=cfg['tau0_step'], max_step=cfg['ref_max_step'])


def tasks(cfg):
    out = [Task(f'graph_f10_{tau:g}', task_graph_f10, (cfg, tau), graph_run_cost(cfg, 20.0, tau))
           for tau in cfg['f10_graph_taus']]
    # one task a tau: a row costs about the same at every tau > 0 (~1 s), and small tasks
    # keep both workers busy to the end
    out += [Task(f'ref_f10_row_{tau:g}', task_ref_f10, (cfg, [tau]),
                 ref_run_cost(cfg, 20.0, tau, 'so3'))
            for tau in cfg['f10_taus']]
    return out


def make(R, cfg, out):
    parts = [R[n] for n in sorted(R) if n.startswith('ref_f10_')]
    alphas = np.asarray(parts[0]['alphas'], dtype=float)
    delays = np.concatenate([np.asarray(p['delays'], dtype=float) for p in parts])
    order = np.argsort(delays)
    delays = delays[order]
    orders = ['consistent', 'printed']
    L, C = {}, {}
    for o in orders:
        L[o] = np.vstack([np.asarray(p['log_norm_y'][o], dtype=float) for p in parts])[order]
        C[o] = np.vstack([np.asarray(p['converged'][o], dtype=bool) for p in parts])[order]
    stats = {o: heatmap_stats(alphas, delays, L[o], C[o]) for o in orders}
    graph = sorted((R[n] for n in R if n.startswith('graph_f10')),
                   key=lambda g: g['delays'][0])
    gdel = np.array([g['delays'][0] for g in graph])
    plt = pyplot()
    from matplotlib.colors import TwoSlopeNorm
    n_g = max(1, len(graph))
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5 + 0.0 * n_g),
                             gridspec_kw={'height_ratios': [3, 0.6 + 0.35 * n_g]})
    center = float(np.log(np.linalg.norm(SO3_Y)))
    lim = 8.0
    norm = TwoSlopeNorm(vcenter=center, vmin=-lim, vmax=lim)
    diffs = {}
    for col, o in enumerate(orders):
        ax = axes[0, col]
        im = ax.pcolormesh(cell_edges(alphas), cell_edges(delays), L[o], cmap='RdBu_r',
                           norm=norm, shading='flat')
        if C[o].any():
            jj, ii = np.nonzero(C[o].T)
            ax.plot(alphas[jj], delays[ii], 'k*', ms=6, label='converged (monitor rule)')
            ax.legend(fontsize=7, loc='upper right')
        fig.colorbar(im, ax=ax, extend='both',
                     label=f'log ||y(20)||  (colour clipped to +-{lim:g}; '
                           f'log||y(0)|| = {center:.2f})')
        ax.set_xlabel('alpha')
        ax.set_ylabel('tau')
        ttl = ('consistent order u = -x + alpha x cross sign(y) (ERRATA 7)' if o == 'consistent'
               else 'printed order u = -x + alpha sign(y) cross x (eq:so3_control)')
        ax.set_title(f'reference engine (tau = 0 row: sampled twin, h = {cfg["tau0_step"]:g})\n'
                     + ttl, fontsize=9)
        ax = axes[1, col]
        if graph:
            Lg = np.vstack([np.asarray(g['log_norm_y'][o], dtype=float) for g in graph])
            im2 = ax.pcolormesh(cell_edges(alphas), np.arange(len(gdel) + 1) - 0.5, Lg,
                                cmap='RdBu_r', norm=norm, shading='flat')
            ax.set_yticks(np.arange(len(gdel)))
            ax.set_yticklabels([f'{t:g}' for t in gdel])
            fig.colorbar(im2, ax=ax, extend='both')
            dd = []
            for k, t in enumerate(gdel):
                i = int(np.argmin(np.abs(delays - t)))
                if abs(delays[i] - t) < 1e-9:       # compare only rows both engines have
                    dd.append(np.abs(Lg[k] - L[o][i]))
            dd = np.concatenate(dd) if dd else np.full(1, np.nan)
            diffs[o] = {'median_abs_diff': float(np.median(dd)),
                        'fraction_within_0_5': float(np.mean(dd < 0.5))}
        ax.set_xlabel('alpha')
        ax.set_ylabel('tau')
        ax.set_title(f'node graph (h = {cfg["h"]:g}): one run per tau, the alphas as one '
                     'ensemble, constant history', fontsize=9)
    png = PNG
    save(fig, os.path.join(out, png))
    sc, sp = stats['consistent'], stats['printed']
    conv_c = sc['converged_cells_positive_tau']
    below_c = sc.get('cells_below_tau0_min') or 0
    full = bool(sc['converged_cells_tau0'] == 0 and conv_c > 0)
    partial = bool(sc['converged_cells_tau0'] == 0 and below_c > 0)
    printed_fails = bool(sp['converged_cells_positive_tau'] == 0)
    computed = ('log ||y(20)|| of the so(3) example from x = (0.2, 1.1, 1.1), '
                'y = (3.0, -0.2, 0.1), constant history, over alpha x tau: one reference-engine '
                'call per tau with both orders as ONE batch (the printed law with gain alpha is '
                'the consistent law with -alpha; tau = 0 by the sampled twin since the reference '
                'engine has no tau = 0 solver for so(3)); bottom: the node graph, one run per tau '
                'with the alphas (and -alphas) as ensemble members. History "constant" because '
                "the relay's iota slopes use one alpha (graph engine limits). A cell is "
                "'converged' by the monitor's rule (||x(T)|| <= 0.01 ||x0||, ||y|| <= 100 "
                '||x||^2: with ||x(20)|| ~ 1e-8 that means log||y(20)|| below about -30).')
    numbers = table(['quantity', 'consistent order', 'printed order'], [
        ['min over alpha of log||y(20)|| at tau = 0', sc['min_at_tau0'], sp['min_at_tau0']],
        ['converged cells at tau = 0', sc['converged_cells_tau0'], sp['converged_cells_tau0']],
        ['min of log||y(20)|| over tau > 0', sc['min_positive_tau'], sp['min_positive_tau']],
        ['... at (alpha, tau)', f"({sc['argmin_positive_tau']['alpha']:g}, "
                                f"{sc['argmin_positive_tau']['delay']:g})",
         f"({sp['argmin_positive_tau']['alpha']:g}, {sp['argmin_positive_tau']['delay']:g})"],
        ['cells with tau > 0 below the tau = 0 minimum', sc.get('cells_below_tau0_min'),
         sp.get('cells_below_tau0_min')],
        ['converged cells with tau > 0', f"{conv_c} of {sc['cells_positive_tau']}",
         f"{sp['converged_cells_positive_tau']} of {sp['cells_positive_tau']}"],
        ['graph vs reference: median |delta log||y||| on the graph rows',
         diffs.get('consistent', {}).get('median_abs_diff'),
         diffs.get('printed', {}).get('median_abs_diff')],
    ])
    printed_txt = ('Printed order: dy/dt = +alpha(V sign(y) - <x, sign(y)> x) pushes y away, no '
                   f'cell converges and y never gets below its tau = 0 values (min log||y(20)|| '
                   f"= {sp['min_positive_tau']:.2f} at tau > 0), so the caption cannot hold for "
                   'the law as printed (ERRATA 7).')
    dc = diffs.get('consistent')
    irregular = ('The map is irregular: where y shrinks depends sensitively on (alpha, tau).'
                 + (f' On its rows the graph (the sampled loop, an extra mean delay h/2) gives '
                    f"log||y(20)|| within a median {dc['median_abs_diff']:.2g} of the reference, "
                    f"{100 * dc['fraction_within_0_5']:.0f}% of the cells within 0.5."
                    if dc else ''))
    if full:
        verdict = (f'**Holds in the consistent order only (ERRATA 7).** Consistent order: at '
                   f'tau = 0 y does not go to 0 for any alpha (min log||y(20)|| = '
                   f"{sc['min_at_tau0']:.2f}), while {conv_c} cells with tau > 0 converge (down "
                   f"to log||y(20)|| = {sc['min_positive_tau']:.1f}). {irregular} {printed_txt}")
    elif partial:
        verdict = (f'**Partly holds, in the consistent order only (ERRATA 7).** Consistent order: '
                   f'at tau = 0 y does not go to 0 for any alpha (min log||y(20)|| = '
                   f"{sc['min_at_tau0']:.2f}); for tau > 0, {below_c} cells end with a smaller "
                   f"y than any tau = 0 cell (down to log||y(20)|| = {sc['min_positive_tau']:.1f} "
                   f"at alpha = {sc['argmin_positive_tau']['alpha']:g}, tau = "
                   f"{sc['argmin_positive_tau']['delay']:g}), but on this grid no cell converges "
                   "by the monitor's rule at T = 20: the delay reduces y by orders of magnitude, "
                   f'it does not drive it to 0 within T = 20. {irregular} {printed_txt}')
    else:
        verdict = ('**Does not hold as computed**: no cell with tau > 0 ends with a smaller y '
                   f'than the tau = 0 row. {printed_txt}')
    return section(10, png, computed, numbers, verdict, full,
                   {'stats': stats, 'graph_vs_reference': diffs, 'printed_fails': printed_fails,
                    'partial': partial})
