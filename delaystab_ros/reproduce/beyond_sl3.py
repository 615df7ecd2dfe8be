"""
Beyond the paper: sl(3), the system of eq:sl(n), through the same seams.

Does a delay help sl(3) converge as it helps so(3)?  Three experiments from
documented initial states, the reference engine beside the node graph:

* the heatmap of log ||Y(20)|| over (alpha, tau) (the so(3) figure's
  experiment, :func:`experiments.heatmap.heatmap` with ``system=sln(3)``);
* the basin along a ray x = x_dir, Y0 = c y_dir (the law is homogeneous,
  (x, Y) -> (l x, l^2 Y), so the basin along a ray is an interval of c);
* the first-order switching band of the paper's Section IV carried over:
  entry k of Y flips the control where Y_k = tau [u_S(x), x]_k
  (:func:`core.theory.switching_band`), checked at every switch the
  reference engine locates.
"""
from __future__ import annotations

import os

import numpy as np

from .common import (fmt, graph_run_cost, pyplot, ref_opts, ref_run_cost, save, section, table,
                     Task)
from ..core.systems import sln
from ..experiments.basin import basin_along_ray, ray_result, ray_states
from ..experiments.heatmap import cell_edges, heatmap, heatmap_stats
from ..experiments.switching import band_at_switches

KEY = 'beyond_sl3'
PNG = 'beyond_sl3.png'
TITLE = 'Beyond the paper: sl(3)'
CAPTION = None
#: x in the orthonormal basis of sym_0(3) (d1, d2, X12, X13, X23), then Y12, Y13, Y23: the
#: so(3) example's numbers where they fit (x = (0.2, 1.1, 1.1, ..), Y = (3, -0.2, 0.1)).
X_DIR = (0.2, 1.1, 1.1, 0.4, -0.3)
Y_DIR = (3.0, -0.2, 0.1)
STATE = X_DIR + Y_DIR
#: a second state for the band check (every entry of Y switches before t = 3)
BAND_STATES = (STATE, (-0.64, 2.0, 0.76, -1.2, 0.07, 0.58, -0.19, 0.68))
RAY_ALPHAS = (1.0, 2.0)
T = 20.0


def settings(cfg):
    """Return this figure's grid, coarser in quick mode (derived from the shared config)."""
    quick = cfg['h'] > 1e-3
    return {'ray_taus': [0.0, 0.05, 0.1, 0.2],
            'ray_scales': np.geomspace(0.02, 20.0, 16 if quick else 40).tolist(),
            'band_taus': [0.05, 0.1] if quick else [0.02, 0.05, 0.1, 0.2], 'band_T': 10.0}


def _riders(cfg, tau):
    """
    Return the ray members that ride along in the heatmap row at ``tau`` (None: apart).

    At tau = 0 a run costs its steps (the sampled twin, the graph: one message a
    step) whatever its members, so both rays join the row's run; members do not
    interact, so each gets the numbers of its own run.  At tau > 0 they run apart:
    there the reference engine's cost grows faster than its member count.
    """
    s = settings(cfg)
    if tau != 0.0 or tau not in s['ray_taus']:
        return None
    P = ray_states(X_DIR, Y_DIR, s['ray_scales'])
    return (np.vstack([P] * len(RAY_ALPHAS)),
            np.repeat(np.asarray(RAY_ALPHAS, dtype=float), P.shape[0]))


def _row(cfg, tau, engine):
    """{'row': the heatmap at ``tau`` (one delay), 'rays': the rays riding along, if any}."""
    riders = _riders(cfg, tau)
    if engine == 'ros':
        hm = heatmap(cfg['f10_alphas'], [tau], T=T, engine='ros', step=cfg['h'], system=sln(3),
                     initial_state=STATE, extra_members=riders)
    else:
        hm = heatmap(cfg['f10_alphas'], [tau], T=T, engine='reference', step=cfg['tau0_step'],
                     max_step=cfg['ref_max_step'], system=sln(3), initial_state=STATE,
                     extra_members=riders)
    rays = []
    if riders is not None:
        extra = hm.pop('extra')
        n = len(settings(cfg)['ray_scales'])
        used = 'sampled' if hm['sampled_cells_delays'] else hm['engine']
        for k, a in enumerate(RAY_ALPHAS):
            sl = slice(k * n, (k + 1) * n)
            rays.append(ray_result(sln(3), a, tau, T, used, settings(cfg)['ray_scales'],
                                   np.asarray(extra['converged'][0])[sl],
                                   np.asarray(extra['log_norm_y'][0], dtype=float)[sl]))
    return {'row': hm, 'rays': rays}


def task_ref_row(cfg, tau):
    return _row(cfg, tau, 'reference')


def task_graph_row(cfg, tau):
    return _row(cfg, tau, 'ros')


def task_ref_ray(cfg, alpha, tau):
    return basin_along_ray(sln(3), X_DIR, Y_DIR, settings(cfg)['ray_scales'], alpha, tau, T,
                           step=cfg['tau0_step'])


def task_graph_ray(cfg, alpha, tau):
    return basin_along_ray(sln(3), X_DIR, Y_DIR, settings(cfg)['ray_scales'], alpha, tau, T,
                           engine='ros', step=cfg['h'])


def task_ref_band(cfg):
    s = settings(cfg)
    return [dict(delay=tau, **band_at_switches(sln(3), 1.0, tau, BAND_STATES, s['band_T'],
                                               **ref_opts(cfg, tau)))
            for tau in s['band_taus']]


def tasks(cfg):
    """
    One task per heatmap row and per ray (alpha, tau), on each engine.

    Every tau of the heatmap grid and of the ray grid goes through the graph as well
    as the reference engine; the rays at tau = 0 ride along in the row at tau = 0
    (:func:`_riders`).
    """
    s = settings(cfg)
    n_ray = len(s['ray_scales'])
    out = []
    for tau in cfg['f10_graph_taus']:
        riders = 1 + (_riders(cfg, tau) is not None) * len(RAY_ALPHAS) * n_ray * 2e-3
        out.append(Task(f'graph_sl3_{tau:g}', task_graph_row, (cfg, tau),
                        graph_run_cost(cfg, T, tau) * riders))
    for tau in cfg['f10_taus']:
        out.append(Task(f'ref_sl3_row_{tau:g}', task_ref_row, (cfg, tau),
                        ref_run_cost(cfg, T, tau, 'sl3') * (1.2 if tau == 0 else 1.0)))
    for a in RAY_ALPHAS:
        for tau in s['ray_taus']:
            if _riders(cfg, tau) is None or tau not in cfg['f10_taus']:
                out.append(Task(f'ref_sl3_ray_{a:g}_{tau:g}', task_ref_ray, (cfg, a, tau),
                                ref_run_cost(cfg, T, tau, 'sl3')))
            if _riders(cfg, tau) is None or tau not in cfg['f10_graph_taus']:
                out.append(Task(f'graph_sl3_ray_{a:g}_{tau:g}', task_graph_ray, (cfg, a, tau),
                                graph_run_cost(cfg, T, tau) * 1.5))
    out.append(Task('ref_sl3_band', task_ref_band, (cfg,),
                    ref_run_cost(cfg, s['band_T'], 0.1, 'sl3', runs=len(s['band_taus']))))
    return out


def _collect(R):
    """Return (reference rows, graph rows, reference rays, graph rays) of the task results."""
    ref = [R[n]['row'] for n in R if n.startswith('ref_sl3_row_')]
    graph = [R[n]['row'] for n in R if n.startswith('graph_sl3_') and 'ray' not in n]
    rays = [r for n in R if n.startswith('ref_sl3_row_') for r in R[n]['rays']]
    rays += [R[n] for n in R if n.startswith('ref_sl3_ray_')]
    graph_rays = [r for n in R if n.startswith('graph_sl3_') and 'ray' not in n
                  for r in R[n]['rays']]
    graph_rays += [R[n] for n in R if n.startswith('graph_sl3_ray_')]
    order = (lambda r: (RAY_ALPHAS.index(r['alpha']), r['delay']))
    return (sorted(ref, key=lambda g: g['delays'][0]), sorted(graph, key=lambda g: g['delays'][0]),
            sorted(rays, key=order), sorted(graph_rays, key=order))


def _heatmap_rows(parts):
    alphas = np.asarray(parts[0]['alphas'], dtype=float)
    delays = np.concatenate([np.asarray(p['delays'], dtype=float) for p in parts])
    order = np.argsort(delays)
    L = np.vstack([np.asarray(p['log_norm_y']['consistent'], dtype=float) for p in parts])[order]
    C = np.vstack([np.asarray(p['converged']['consistent'], dtype=bool) for p in parts])[order]
    return alphas, delays[order], L, C


def _graph_vs_reference(graph, delays, L):
    diffs = []
    for g in graph:
        i = np.flatnonzero(np.abs(delays - g['delays'][0]) < 1e-9)
        if i.size:
            diffs.append(np.abs(np.asarray(g['log_norm_y']['consistent'][0]) - L[i[0]]))
    d = np.concatenate(diffs) if diffs else np.full(1, np.nan)
    return {'median_abs_diff': float(np.median(d)), 'fraction_within_0_5': float(np.mean(d < 0.5)),
            'rows': len(diffs)}


def make(R, cfg, out):
    s = settings(cfg)
    ref, graph, rays, graph_rays = _collect(R)
    alphas, delays, L, C = _heatmap_rows(ref)
    stats = heatmap_stats(alphas, delays, L, C)
    versus = _graph_vs_reference(graph, delays, L)
    bands = R['ref_sl3_band']
    log_y0 = float(np.log(np.linalg.norm(Y_DIR)))

    plt = pyplot()
    from matplotlib.colors import TwoSlopeNorm
    fig, axes = plt.subplots(2, 2, figsize=(13, 9))
    ax = axes[0, 0]
    norm = TwoSlopeNorm(vcenter=log_y0, vmin=min(-6.0, np.nanmin(L)), vmax=max(3.0, np.nanmax(L)))
    im = ax.pcolormesh(cell_edges(alphas), cell_edges(delays), L, cmap='RdBu_r', norm=norm,
                       shading='flat')
    if C.any():
        jj, ii = np.nonzero(C.T)
        ax.plot(alphas[jj], delays[ii], 'k*', ms=5, label='converged (monitor rule)')
        ax.legend(fontsize=7, loc='upper right')
    fig.colorbar(im, ax=ax, label='log ||Y(20)||')
    ax.set_xlabel('alpha')
    ax.set_ylabel('tau')
    ax.set_title('sl(3), reference engine (tau = 0: sampled twin), constant history', fontsize=9)
    ax = axes[0, 1]
    # Every tau of the grid went through the graph: its map on the same colour scale,
    # beside the reference's (the numbers: "graph vs reference" in the report).
    gd = np.array([g['delays'][0] for g in graph], dtype=float)
    GL = np.array([g['log_norm_y']['consistent'][0] for g in graph], dtype=float)
    im2 = ax.pcolormesh(cell_edges(alphas), cell_edges(gd), GL, cmap='RdBu_r', norm=norm,
                        shading='flat')
    fig.colorbar(im2, ax=ax, label='log ||Y(20)||')
    ax.set_xlabel('alpha')
    ax.set_ylabel('tau')
    ax.set_title(f"node graph, every tau (h = {cfg['h']:g}), the alphas as one ensemble; "
                 f"median |graph - reference| {versus['median_abs_diff']:.2g}", fontsize=8)
    ax = axes[1, 0]
    colour = {}
    for i, r in enumerate(rays):
        colour[(r['alpha'], r['delay'])] = f'C{i % 10}'
        ax.semilogx(r['scales'], r['final_log_norm_y'], '-', color=f'C{i % 10}',
                    label=f"alpha {r['alpha']:g}, tau {r['delay']:g} ({r['engine']})")
    for g in graph_rays:
        ax.semilogx(g['scales'], g['final_log_norm_y'], '.', ms=4,
                    color=colour.get((g['alpha'], g['delay']), 'k'))
    ax.set_xlabel('c = |Y(0)| along the ray (x(0) = x_dir, unit)')
    ax.set_ylabel('log ||Y(20)||')
    ax.set_title('basin along a ray (lines: reference; dots: graph, every tau, same colour)',
                 fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    ax = axes[1, 1]
    for b in bands:
        if not b.get('count'):
            continue
        a, p, iso = (np.asarray(b[k]) for k in ('actual', 'predicted', 'isolated'))
        ax.loglog(np.abs(p[iso]), np.abs(a[iso]), '.', ms=3, label=f"tau {b['delay']:g}")
        ax.loglog(np.abs(p[~iso]), np.abs(a[~iso]), 'x', ms=3, color=ax.lines[-1].get_color())
    lim = ax.get_xlim()
    ax.plot(lim, lim, 'k-', lw=0.8)
    ax.set_xlabel('|tau [u_S(x), x]_k| (first-order band)')
    ax.set_ylabel('|Y_k| at the switch (reference engine)')
    ax.set_title('switching band: dots isolated switches, crosses another switch within tau',
                 fontsize=9)
    ax.legend(fontsize=7)
    save(fig, os.path.join(out, PNG))

    below = stats.get('cells_below_tau0_min') or 0
    helps_heatmap = bool(stats['converged_cells_positive_tau']
                         > (stats['converged_cells_tau0'] or 0) or below > 0)
    ray_rows, grows = [], []
    for a in RAY_ALPHAS:
        mine = [r for r in rays if r['alpha'] == a]
        base = next(r for r in mine if r['delay'] == 0.0)
        for r in mine:
            edge = r['boundary'][0] if r['boundary'] else None
            ray_rows.append([f'{a:g}', f"{r['delay']:g}", r['engine'], sum(r['converged']),
                             'n/a' if r['boundary'] is None else
                             f"[{r['boundary'][0]:.3g}, {r['boundary'][1]:.3g}]",
                             fmt(r['monotone'])])
            if r['delay'] > 0 and edge is not None and base['boundary']:
                grows.append(edge > base['boundary'][0])
        for g in graph_rays:
            if g['alpha'] == a:
                ray_rows.append([f'{a:g}', f"{g['delay']:g}", 'ros', sum(g['converged']),
                                 'n/a' if g['boundary'] is None else
                                 f"[{g['boundary'][0]:.3g}, {g['boundary'][1]:.3g}]",
                                 fmt(g['monotone'])])
    ref_ray = {(r['alpha'], r['delay']): r for r in rays}
    # (alpha, tau, members whose verdict differs) where graph and reference disagree
    ray_mismatch = [(g['alpha'], g['delay'],
                     int(np.sum(np.asarray(g['converged']) != np.asarray(r['converged']))))
                    for g in graph_rays for r in [ref_ray.get((g['alpha'], g['delay']))]
                    if r is not None and g['converged'] != r['converged']]
    ray_match = not ray_mismatch
    band_rows = [[f"{b['delay']:g}", b.get('count', 0), b.get('isolated_count', 0),
                  b.get('median_relative_deviation_isolated'),
                  b.get('median_relative_deviation_not_isolated'),
                  b.get('median_relative_deviation')] for b in bands]
    iso_dev = [b['median_relative_deviation_isolated'] for b in bands
               if b.get('median_relative_deviation_isolated') is not None]
    band_first_order = bool(iso_dev and all(d <= 2.0 * b['delay'] + 0.01 for d, b in
                                            zip(iso_dev, bands)))
    numbers = '\n\n'.join([
        table(['quantity', 'value'], [
            ['min log||Y(20)|| at tau = 0 (over alpha)', stats['min_at_tau0']],
            ['min log||Y(20)|| over tau > 0', stats.get('min_positive_tau')],
            ['... at (alpha, tau)', f"({stats['argmin_positive_tau']['alpha']:g}, "
                                    f"{stats['argmin_positive_tau']['delay']:g})"],
            ['cells with tau > 0 below the tau = 0 minimum', below],
            ['converged cells at tau = 0', f"{stats['converged_cells_tau0']} of {alphas.size}"],
            ['converged cells with tau > 0',
             f"{stats['converged_cells_positive_tau']} of {stats['cells_positive_tau']}"],
            ['graph vs reference: median |delta log||Y(20)||| on the graph rows',
             versus['median_abs_diff']],
            ['graph vs reference: cells within 0.5', versus['fraction_within_0_5']],
        ]),
        'Basin along the ray x(0) = x_dir, Y(0) = c y_dir (c from '
        f"{s['ray_scales'][0]:.3g} to {s['ray_scales'][-1]:.3g}):\n\n"
        + table(['alpha', 'tau', 'engine', 'members converged', 'edge of the converged prefix',
                 'converged set is a prefix'], ray_rows),
        'First-order switching band (two documented states, alpha = 1, t <= '
        f"{s['band_T']:g}):\n\n"
        + table(['tau', 'switches', 'isolated', 'median rel. deviation (isolated)',
                 'median rel. deviation (another switch within tau)', 'median (all)'],
                band_rows),
    ])
    grew = sum(1 for g in grows if g)
    verdict = (
        f"**{'A delay helps only in part' if helps_heatmap else 'A delay does not help'}.** "
        f"From Y(0) = {Y_DIR} (the so(3) example's y), at tau = 0 "
        f"{stats['converged_cells_tau0']} of {alphas.size} gains converge and the smallest "
        f"log||Y(20)|| is {stats['min_at_tau0']:.2f}; with tau > 0, {below} cells end below that "
        f"(down to {stats.get('min_positive_tau', float('nan')):.2f} at alpha = "
        f"{stats['argmin_positive_tau']['alpha']:g}, tau = "
        f"{stats['argmin_positive_tau']['delay']:g}) and "
        f"{stats['converged_cells_positive_tau']} converge by the monitor's rule. Along the ray "
        f'the edge of the converged prefix grows with the delay in {grew} of {len(grows)} '
        '(alpha, tau > 0) cases where both edges exist'
        + (', unlike the planar basin, which grows with every small tau (Observation 1, '
           'figure 6)' if grew < len(grows) else ', as the planar basin does')
        + '; the converged set is not always an interval (see the table). The first-order band '
        'carries over: at switches with no other switch in the '
        'tau before (the premise of the Taylor step) it predicts Y_k at the switch to a median '
        + ', '.join(f'{100 * d:.1f}%' for d in iso_dev) + ' at tau = '
        + ', '.join(f"{b['delay']:g}" for b in bands if b.get('count'))
        + " (errors of the size of the planar band's first-order error), while switches "
        'that follow another within tau -- '
        'impossible with the one entry of the planar z -- break it. '
        f"The graph reproduces the reference rows to a median {versus['median_abs_diff']:.2g} "
        '(it is the sampled loop, delay tau + h/2 on average)'
        + ('' if ray_match else '; on the ray (every tau of its grid through both) the graph '
           'and the reference differ in which members converge at '
           + ', '.join(f'alpha = {a:g}, tau = {t:g} ({k} of {len(s["ray_scales"])} members)'
                       for a, t, k in ray_mismatch)
           + ' (the sampled loop, delay tau + h/2 on average, where the converged set is not '
           'an interval)') + '.')
    return section(KEY, PNG,
                   'sl(3) (X traceless symmetric in an orthonormal basis, Y in so(3), the law '
                   'U = -X - (alpha/2)[sign(Y), X]): the so(3) heatmap experiment, the basin '
                   'along a ray and the first-order switching band, reference engine and node '
                   'graph (`system: sln`, `n: 3`).', numbers, verdict, helps_heatmap,
                   {'stats': stats, 'graph_vs_reference': versus, 'helps': helps_heatmap,
                    'ray_edges': {f"{r['alpha']:g}/{r['delay']:g}": r['boundary'] for r in rays},
                    'ray_graph_matches_reference': bool(ray_match),
                    'ray_graph_mismatches': [{'alpha': a, 'delay': t, 'members': k}
                                             for a, t, k in ray_mismatch],
                    'band_isolated_median': iso_dev, 'band_first_order': band_first_order},
                   note=('delay ' + ('helps in part' if helps_heatmap else 'does not help')
                         + '; first-order band ' + ('carries over' if band_first_order
                                                    else 'does not carry over')
                         + ' for isolated switches'))
