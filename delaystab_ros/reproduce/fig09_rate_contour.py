"""
Figure 9: contour of the measured convergence rate over (tau, alpha) from (1, 0, 0.25).

Reference engine over the grid (iota+ history), and the graph at every tau beside the
reference engine under the same (constant) history.  Owns ``graph_rates_tau0``: the
planar graph run at tau = 0 that carries this grid's row and the tau = 0 members of
figures 7 and 8 (:func:`task_graph_rates_tau0`).
"""
from __future__ import annotations

import os

import numpy as np

from .common import (fmt, graph_run_cost, pyplot, RATE_P, RATE_WINDOW, ref_run_cost, save,
                     section, table, Task)
from ..core import theory
from ..experiments.rate import rate_grid, rate_members

#: figure 7's rate experiment: alpha = 1 from (1, 0, 0.3) (its graph_f7_rates, ref_f7)
F7_ALPHA, F7_P = 1.0, (1.0, 0.0, 0.3)
#: figure 8's: alpha = 0.5 from RATE_P (its graph_f8_<tau>, ref_f8)
F8_ALPHA = 0.5

KEY = 9
PNG = 'fig09_rate_contour.png'
TITLE = 'Convergence-rate contour over (tau, alpha) from (1, 0, 0.25)'
CAPTION = ('A contour plot of the convergence rate as a function of tau and alpha. As the initial '
           'condition is (x0, z0) = (1.0, 0.25), alpha > 0.5 by (eq:region_no_delay). Notice that '
           'there is still an increase in convergence rate for small delays for some alpha > 1.')


def task_graph_f9(cfg, tau):
    return rate_grid(cfg['f9_alphas'], [tau], RATE_P, RATE_WINDOW, history='constant',
                     engine='ros', step=cfg['h'])


def _tau0_members(cfg):
    """(figure, alpha, initial state) of the tau = 0 graph members, figure 8's first."""
    m = []
    if 0.0 in cfg['f8_taus_graph']:
        m.append(('f8', F8_ALPHA, RATE_P))
    if 0.0 in cfg['f7_taus']:
        m.append(('f7', F7_ALPHA, F7_P))
    if 0.0 in cfg['f9_graph_taus']:
        m += [('f9', a, RATE_P) for a in cfg['f9_alphas']]
    return m


def task_graph_rates_tau0(cfg):
    """
    Run the tau = 0 graph runs of figures 7, 8 and 9 as ONE: {'f7', 'f8': rates, 'f9'}.

    At tau = 0 the graph exchanges one message a step (no delay to fill a block),
    so a run costs its 20 000 steps whatever its members: the members of the three
    figures (same h, T = 20 and fit window; each its own alpha and initial state)
    share one.  Members do not interact, so each gets the numbers of a run of its
    own (:func:`~..experiments.rate.rate_members`); with no delay no history is
    read, so figures 7 and 8 (iota+ elsewhere) share the constant history of the
    alpha ensemble.  'f9' has the shape of :func:`task_graph_f9`'s result.
    """
    members = _tau0_members(cfg)
    res = rate_members([a for _, a, _ in members], 0.0, [p for _, _, p in members],
                       RATE_WINDOW, history='constant', engine='ros', step=cfg['h'],
                       trajectories=1 if members[0][0] == 'f8' else 0)
    out = {who: r for (who, _, _), r in zip(members, res) if who != 'f9'}
    f9 = [r for (who, _, _), r in zip(members, res) if who == 'f9']
    if f9:
        alphas = np.asarray(cfg['f9_alphas'], dtype=float)
        out['f9'] = {'alphas': alphas.tolist(), 'delays': [0.0], 'initial': list(RATE_P),
                     'window': list(RATE_WINDOW), 'history': 'constant', 'engine': 'ros',
                     'rate': [[r['rate'] for r in f9]],
                     'converged': [[r['converged'] for r in f9]],
                     'rho_delay': theory.rho_delay(alphas[None, :], np.zeros((1, 1))).tolist(),
                     'step': cfg['h'], 'wall_time': f9[0]['wall_time']}
    return out


def graph_rates_tau0_task(cfg):
    """Return the shared tau = 0 run's Task (None when no figure has tau = 0 on its grid)."""
    if not _tau0_members(cfg):
        return None
    return Task('graph_rates_tau0', task_graph_rates_tau0, (cfg,),
                graph_run_cost(cfg, RATE_WINDOW[1], 0.0))


def graph_f9_rows(R):
    """Return this figure's graph results (task_graph_f9's shape), one a tau, tau = 0 too."""
    rows = [R[n] for n in sorted(R) if n.startswith('graph_f9')]
    if 'f9' in R.get('graph_rates_tau0', {}):
        rows.append(R['graph_rates_tau0']['f9'])
    return rows


def task_ref_f9(cfg, taus, history):
    return rate_grid(cfg['f9_alphas'], taus, RATE_P, RATE_WINDOW, history=history,
                     engine='reference', max_step=cfg['ref_max_step'])


def tasks(cfg):
    T = RATE_WINDOW[1]
    out = [Task(f'graph_f9_{tau:g}', task_graph_f9, (cfg, tau), graph_run_cost(cfg, T, tau))
           for tau in cfg['f9_graph_taus'] if tau != 0.0]
    if 0.0 in cfg['f9_graph_taus']:
        out.append(graph_rates_tau0_task(cfg))
    ft = cfg['f9_taus']
    for k in range(0, len(ft), 4):
        out.append(Task(f'ref_f9_{k // 4}', task_ref_f9, (cfg, ft[k:k + 4], 'iota+'),
                        sum(ref_run_cost(cfg, T, t) for t in ft[k:k + 4])))
    out.append(Task('ref_f9_constant', task_ref_f9, (cfg, cfg['f9_graph_taus'], 'constant'),
                    sum(ref_run_cost(cfg, T, t) for t in cfg['f9_graph_taus'])))
    return out


def make(R, cfg, out):
    parts = [R[n] for n in sorted(R) if n.startswith('ref_f9_') and n != 'ref_f9_constant']
    alphas = np.asarray(parts[0]['alphas'], dtype=float)
    delays = np.concatenate([np.asarray(p['delays'], dtype=float) for p in parts])
    order = np.argsort(delays)
    rate = np.vstack([np.asarray(p['rate'], dtype=float) for p in parts])[order]
    conv = np.vstack([np.asarray(p['converged'], dtype=bool) for p in parts])[order]
    delays = delays[order]
    rho = theory.rho_delay(alphas[None, :], delays[:, None])
    const = R['ref_f9_constant']
    graph = graph_f9_rows(R)
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    ax = axes[0]
    A, Tm = np.meshgrid(alphas, delays)
    Rm = np.where(conv, rate, np.nan)
    lo_ = np.floor(np.nanmin(Rm) * 20) / 20 if np.isfinite(Rm).any() else 0.0
    hi_ = np.ceil(np.nanmax(Rm) * 20) / 20 if np.isfinite(Rm).any() else 1.0
    levels = np.arange(lo_, hi_ + 1e-9, 0.05)
    cs = ax.contourf(Tm, A, Rm, levels=levels, cmap='viridis')
    fig.colorbar(cs, ax=ax, label='measured rate on [5, 20]')
    if np.isfinite(Rm).any() and np.nanmax(Rm) > 1.0 > np.nanmin(Rm):
        c1 = ax.contour(Tm, A, Rm, levels=[1.0], colors='w', linewidths=1.5)
        ax.clabel(c1, fmt='rate = 1', fontsize=7)
    ax.contourf(Tm, A, (~conv).astype(float), levels=[0.5, 1.5], colors='none', hatches=['xx'])
    ax.plot(Tm[~conv], A[~conv], 'r.', ms=3)
    ax.axhline(0.5, color='w', ls=':', lw=1)
    ax.set_xlabel('tau')
    ax.set_ylabel('alpha')
    ax.set_title('reference, iota+, from (1, 0, 0.25); hatched/red: not converged', fontsize=9)
    ax = axes[1]
    cs2 = ax.contourf(Tm, A, rho, levels=15, cmap='viridis')
    fig.colorbar(cs2, ax=ax, label='rho_tau (Lambert W)')
    c2 = ax.contour(Tm, A, rho, levels=[1.0], colors='w', linewidths=1.5)
    ax.clabel(c2, fmt='rho = 1', fontsize=7)
    ax.set_xlabel('tau')
    ax.set_ylabel('alpha')
    ax.set_title('spectral rate rho_tau (ERRATA 8: not the measured one)', fontsize=9)
    ax = axes[2]
    cd = np.asarray(const['delays'], dtype=float)
    diffs, gt, D = [], [], []
    for g in sorted(graph, key=lambda g: float(g['delays'][0])):
        t = float(g['delays'][0])
        j = int(np.argmin(np.abs(cd - t)))
        rr = np.asarray(const['rate'], dtype=float)[j]
        cc = np.asarray(const['converged'], dtype=bool)[j]
        gr = np.asarray(g['rate'], dtype=float)[0]
        gc = np.asarray(g['converged'], dtype=bool)[0]
        both = cc & gc
        gt.append(t)
        D.append(np.where(both, gr - rr, np.nan))
        diffs.append({'delay': t, 'max_abs_diff': float(np.max(np.abs(gr[both] - rr[both])))
                      if both.any() else None, 'agree_converged': float(np.mean(cc == gc))})
    # Every tau of the grid went through the graph: the difference as a map, not a line each.
    D = np.array(D)
    scale = float(np.nanmax(np.abs(D))) if np.isfinite(D).any() else 1.0
    Gt, Ga = np.meshgrid(gt, alphas, indexing='ij')
    cs3 = ax.pcolormesh(Gt, Ga, D, cmap='RdBu_r', vmin=-scale, vmax=scale, shading='nearest')
    fig.colorbar(cs3, ax=ax, label='rate graph - rate reference')
    ax.set_xlabel('tau')
    ax.set_ylabel('alpha')
    ax.set_title(f'graph - reference, constant history, every cell (max |diff| {scale:.1e}; '
                 'blank: not converged)', fontsize=8)
    png = PNG
    save(fig, os.path.join(out, png))
    i0 = int(np.argmin(np.abs(delays)))
    tau0_conv = conv[i0]
    no_conv_small_alpha = bool(not np.any(tau0_conv[alphas < 0.5]))
    conv_large_alpha = bool(np.all(tau0_conv[alphas > 0.5 + 1e-9]))
    big = alphas > 1.0
    small_tau = (delays > 0) & (delays <= 0.1)
    rate0 = rate[i0]
    gain = conv[small_tau][:, big] & (rate[small_tau][:, big] > rate0[big][None, :] + 1e-6)
    some_big_gain = bool(gain.any())
    alphas_gain = sorted({float(a) for a in alphas[big][np.any(gain, axis=0)]})
    holds = bool(no_conv_small_alpha and conv_large_alpha and some_big_gain)
    computed = ('Measured rate over the (tau, alpha) grid, one reference-engine call per tau with '
                'all alphas as one batch (iota+ history, per-member alpha), non-converged cells '
                "(the monitor's rule at T = 20) hatched; beside it rho_tau. Through the graph the "
                'alphas are one ensemble per tau (controller parameter alphas); the relay builds '
                'the iota slopes with a single alpha, so those runs use the constant history and '
                'are compared with the reference engine under the same history (right panel).')
    rows = [[f'{t:g}'] + [fmt(r) if c else 'x' for r, c in zip(rate[i], conv[i])]
            for i, t in enumerate(delays)]
    numbers = ('Measured rate (x: not converged), rows tau, columns alpha = '
               + ', '.join(f'{a:g}' for a in alphas) + ':\n\n'
               + table(['tau'] + [f'{a:g}' for a in alphas], rows))
    numbers += '\n\nGraph vs reference (constant history):\n\n' + table(
        ['tau', 'max |rate graph - rate reference| (both converged)',
         'fraction of alphas with the same converged verdict'],
        [[f'{d["delay"]:g}', d['max_abs_diff'], d['agree_converged']] for d in diffs])
    verdict = ('**Holds.** At tau = 0 the cells with alpha < 0.5 do not converge and those with '
               'alpha > 0.5 do (eq:region_no_delay corrected, ERRATA 1: z0 = 0.25 needs '
               'alpha/2 > 0.25); alpha = 0.5 is the marginal case. For alpha > 1 the measured '
               f'rate still rises above its tau = 0 value (1) at small delays (alpha = '
               f'{", ".join(f"{a:g}" for a in alphas_gain)}), although Theorem IV.1 does not '
               'apply there (|alpha| >= 1 violates eq:argument_bound) and rho_tau < 1 for alpha '
               '>= 1: the speed-up for alpha > 1 is a nonlinear (switching) effect, not the '
               'spectral one (ERRATA 8). Large tau makes convergence fail (hatched).'
               if holds else
               '**Partly holds.** '
               f'Non-convergence for alpha < 0.5 at tau = 0: {no_conv_small_alpha}; convergence '
               f'for alpha > 0.5 at tau = 0: {conv_large_alpha}; some alpha > 1 whose rate rises '
               f'above its tau = 0 value at 0 < tau <= 0.1 on this grid: {some_big_gain}.')
    return section(9, png, computed, numbers, verdict, holds,
                   {'graph_vs_reference': diffs, 'alphas_with_speedup_above_1': alphas_gain})
