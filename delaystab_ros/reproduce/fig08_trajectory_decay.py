"""
Figure 8: log ||state|| against t for alpha = 0.5 from (1, 0, 0.25), several tau.

Owns the top-level report.json keys ``rate_alpha05_tau01`` and ``rho_0``.
"""
from __future__ import annotations

import os

import numpy as np

from . import fig09_rate_contour
from .common import (fmt, graph_run_cost, pyplot, RATE_P, RATE_WINDOW, ref_run_cost, save,
                     section, table, Task)
from ..core import theory
from ..core.systems import planar
from ..experiments.fitting import fit_rate
from ..experiments.rate import rate

KEY = 8
PNG = 'fig08_trajectory_decay.png'
TITLE = 'log ||state|| vs t for alpha = 0.5 from (1, 0, 0.25), several tau'
CAPTION = ('A log plot of ||T_t(iota+(p))|| versus time. As |alpha| < 1, the rate of convergence '
           'is expected to increase by Theorem IV.1. This is true for small enough values of tau. '
           'However, when tau becomes too large, convergence fails altogether. The initial '
           'condition is (x0, z0) = (1.0, 0.25).')


def task_graph_f8(cfg, tau):
    return rate(alpha=fig09_rate_contour.F8_ALPHA, delay=tau, initial=RATE_P, window=RATE_WINDOW,
                engine='ros', step=cfg['h'], trajectory=True)


def task_ref_f8(cfg):
    from ..core.sampled import simulate_sampled
    out = [rate(alpha=0.5, delay=tau, initial=RATE_P, window=RATE_WINDOW,
                engine='reference', trajectory=True, max_step=cfg['ref_max_step'])
           for tau in cfg['f8_taus_ref']]
    # The sampled-data twin at tau = 0.1 with the graph's step: what the graph must equal.
    h = cfg['h']
    tw = simulate_sampled(planar(), 0.5, 0.1, np.asarray(RATE_P), RATE_WINDOW[1], h,
                          history='iota+')
    norms = np.linalg.norm(tw.y[0], axis=0)
    twin_rate = fit_rate(tw.t, norms, RATE_WINDOW)[0]
    return {'rates': out, 'twin_rate': twin_rate, 'twin_final': tw.final_state[0]}


def tasks(cfg):
    T = RATE_WINDOW[1]
    # tau = 0 rides in figure 9's tau = 0 graph run (graph_rates_tau0)
    out = [Task(f'graph_f8_{tau:g}', task_graph_f8, (cfg, tau), graph_run_cost(cfg, T, tau))
           for tau in cfg['f8_taus_graph'] if tau != 0.0]
    if 0.0 in cfg['f8_taus_graph']:
        out.append(fig09_rate_contour.graph_rates_tau0_task(cfg))
    out.append(Task('ref_f8', task_ref_f8, (cfg,),
                    sum(ref_run_cost(cfg, T, tau) for tau in cfg['f8_taus_ref'])
                    + T / cfg['h'] * 2e-5))
    return out


def make(R, cfg, out):
    rf = R['ref_f8']
    ref = {float(d['delay']): d for d in rf['rates']}
    graph = {float(R[n]['delay']): R[n] for n in R if n.startswith('graph_f8')}
    if 'f8' in R.get('graph_rates_tau0', {}):
        graph[0.0] = R['graph_rates_tau0']['f8']
    plt = pyplot()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw={'width_ratios': [1.6, 1]})
    for i, t in enumerate(sorted(ref)):
        d = ref[t]
        ax.semilogy(d['t'], d['norm'], color=f'C{i}', lw=1.5,
                    label=f'tau = {t:g}: rate {d["rate"]:.4f} (rho_tau {d["rho_delay"]:.4f})')
        if t in graph:
            ax.semilogy(graph[t]['t'], graph[t]['norm'], '--', color=f'C{i}', lw=1)
    ax.plot([], [], 'k--', label=f'graph (h = {cfg["h"]:g})')
    tt = np.linspace(0, 20, 50)
    ax.semilogy(tt, np.exp(-tt), 'k:', lw=0.8, label='exp(-rho_0 t), rho_0 = 1')
    ax.axvspan(*RATE_WINDOW, color='0.92', zorder=0)
    ax.set_xlabel('t [s]')
    ax.set_ylabel('||T_t(iota+(p))||')
    ax.set_ylim(1e-12, 3)
    ax.set_title('alpha = 0.5, p = (1, 0, 0.25); grey: fit window', fontsize=9)
    ax.legend(fontsize=7, loc='lower left')
    taus = sorted(ref)
    ax2.plot(taus, [ref[t]['rate'] if ref[t]['converged'] else np.nan for t in taus], 'ko-',
             label='measured (reference), converged')
    ax2.plot([t for t in taus if not ref[t]['converged']],
             [ref[t]['rate'] for t in taus if not ref[t]['converged']], 'rx', ms=9,
             label='measured, NOT converged')
    gt = sorted(graph)
    ax2.plot(gt, [graph[t]['rate'] for t in gt], 'C0s', mfc='none', label='measured (graph)')
    ts = np.linspace(0, max(taus), 200)
    ax2.plot(ts, theory.rho_delay(0.5, ts), 'C3-', label='rho_tau (Thm IV.1, Lambert W)')
    ax2.axhline(1.0, color='k', lw=0.6, ls=':')
    ax2.set_xlabel('tau')
    ax2.set_ylabel('rate')
    ax2.set_title('measured vs spectral rate (ERRATA 8: side by side)', fontsize=9)
    ax2.legend(fontsize=7)
    png = PNG
    save(fig, os.path.join(out, png))
    r01 = ref.get(0.1)
    g01 = graph.get(0.1)
    rate01 = {
        'engine': r01['rate'] if r01 else None, 'graph': g01['rate'] if g01 else None,
        'twin': rf['twin_rate'], 'rho_delay': float(theory.rho_delay(0.5, 0.1)),
        'graph_minus_twin': (g01['rate'] - rf['twin_rate']) if g01 else None,
        'graph_final_minus_twin': float(np.max(np.abs(np.asarray(g01['final_state'])
                                                      - rf['twin_final']))) if g01 else None}
    rho_0 = float(theory.rho_0(0.5))
    small = [t for t in taus if 0 < t <= 0.2]
    speed = all(ref[t]['converged'] and ref[t]['rate'] > 1.0 for t in small)
    fails = [t for t in taus if not ref[t]['converged']]
    holds = bool(speed and fails)
    rows = []
    for t in taus:
        g = graph.get(t)
        rows.append([f'{t:g}', ref[t]['rate'], ref[t]['converged'],
                     g['rate'] if g else '-', g['converged'] if g else '-',
                     ref[t]['rho_delay'], ref[t]['rate'] > 1.0])
    computed = ('||T_t(iota+(p))|| for alpha = 0.5, p = (1, 0, 0.25) and several tau: reference '
                f'engine (solid) and node graph (dashed, h = {cfg["h"]:g}); rate = minus the '
                'least-squares slope of log||state|| on [5, 20] (the monitor fits every step in '
                'the window). Beside it, rho_tau of Theorem IV.1 (theory.rho_delay). The sampled-'
                f'data twin at tau = 0.1 gives rate {rf["twin_rate"]:.12f}'
                + (f' (graph - twin = {rate01["graph_minus_twin"]:.2e}, '
                   f'final states equal to {rate01["graph_final_minus_twin"]:.1e})'
                   if g01 else '') + '.')
    numbers = table(['tau', 'rate (reference)', 'converged', 'rate (graph)', 'graph converged',
                     'rho_tau (Lambert W)', 'rate > rho_0 = 1'], rows)
    verdict = ('**Holds.** For small tau the measured rate exceeds rho_0 = 1 '
               '(' + ', '.join(f"tau = {t:g}: {ref[t]['rate']:.4f}" for t in small) + '), and at '
               f'tau = {fails[0] if fails else "-"} convergence fails altogether (z stops at a '
               'nonzero value). Measured and spectral rates are close but not equal (ERRATA 8): '
               'the nonlinear loop converges slightly faster than rho_tau at tau = 0.1 '
               f'({ref[0.1]["rate"]:.4f} vs {ref[0.1]["rho_delay"]:.4f}). At tau = 0 the state '
               'lies exactly on the boundary of R_0.5 (z0 = alpha/2), the marginal case: z -> 0 '
               'only asymptotically, rate 1.' if holds else '**Partly holds** (see numbers).')
    key_numbers = [
        ['fitted rate, alpha = 0.5, tau = 0.1: reference / graph',
         f"{fmt(rate01['engine'], 6)} / {fmt(rate01['graph'], 6)}"],
        ['rho_0 / rho_tau (Lambert W) at alpha = 0.5, tau = 0.1',
         f"{fmt(rho_0)} / {fmt(rate01['rho_delay'], 6)}"],
    ]
    return section(8, png, computed, numbers, verdict, holds,
                   summary={'rate_alpha05_tau01': rate01, 'rho_0': rho_0},
                   key_numbers=key_numbers)
