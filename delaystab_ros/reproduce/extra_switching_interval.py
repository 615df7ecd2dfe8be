"""
Beyond the paper: switching interval of the hybrid model vs the DDE (ERRATA 6).

Owns ``ref_e1`` (DDE and hybrid-model switch intervals over a tau grid); also reads
figure 3's graph batch and figure 6's graph bisections for their switch times.
"""
from __future__ import annotations

import os

import numpy as np

from . import fig03_delayed_trajectories, fig06_basin_boundary
from .common import pyplot, ref_opts, save, section, table, Task
from ..core import theory
from ..core.systems import planar

KEY = 'switching_interval'
PNG = 'extra_switching_interval.png'
TITLE = ('Beyond the paper: switching interval of the hybrid model vs the DDE '
         '(ERRATA 6)')
CAPTION = None


def task_ref_e1(cfg):
    from ..core.dde import solve_dde
    rows = []
    for tau in cfg['e1_taus']:
        res = solve_dde(planar(), 1.0, tau, np.array([[1.0, 0.0, 0.3]]), 10.0, history='iota+',
                        record_every=10 ** 9, **ref_opts(cfg, tau))
        sw = np.asarray(res.zero_times[0])
        sw = sw[sw >= 0]
        H = theory.HybridModel(1.0, tau).simulate((1.0, 0.0, 0.3), t_final=10.0)
        rows.append({'delay': tau, 'dde_intervals': np.diff(sw),
                     'hybrid_intervals': H.switch_intervals})
    return rows


def e1_task(cfg):
    return Task('ref_e1', task_ref_e1, (cfg,), 0.05 * len(cfg['e1_taus']))


def tasks(cfg):
    return ([e1_task(cfg), fig03_delayed_trajectories.graph_f35_task(cfg),
             fig03_delayed_trajectories.ref_f35_task(cfg)]
            + fig06_basin_boundary.graph_basin_tasks(cfg))


def make(R, cfg, out):
    rows = R['ref_e1']
    graph = {float(R[n]['delay']): R[n] for n in R if n.startswith('graph_basin')}
    g35 = R['graph_f35']
    taus = np.array([r['delay'] for r in rows])
    dde_iv = np.array([np.median(r['dde_intervals'][3:]) if len(r['dde_intervals']) > 3
                       else np.nan for r in rows])
    # non-Zeno (Observation 3): the late intervals do not shrink as r -> 0
    spread = np.array([(np.ptp(r['dde_intervals'][3:]) / np.median(r['dde_intervals'][3:]))
                       if len(r['dde_intervals']) > 4 else np.nan for r in rows])
    n_sw = np.array([len(r['dde_intervals']) + 1 for r in rows])
    hyb = np.array([np.median(r['hybrid_intervals'][1:]) if len(r['hybrid_intervals']) > 1
                    else np.nan for r in rows])
    g_iv = {}
    for t, gr in graph.items():
        sw = np.asarray(gr['switch_times_member0'])
        if len(sw) > 4:
            g_iv[t] = float(np.median(np.diff(sw)[3:]))
    sw = g35['switch_rows']
    s0 = sw[(sw[:, 1] == 0) & (sw[:, 2] == 0), 0] if sw.size else np.zeros(0)
    if len(s0) > 4:
        g_iv.setdefault(0.1, float(np.median(np.diff(s0)[3:])))
    tt = np.linspace(0.005, max(taus.max(), 0.3), 300)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    ax.plot(tt, theory.switching_time(1.0, tt), 'C0-',
            label='hybrid model: K ln((K+tau)/(K-tau)) (ERRATA 6)')
    ax.plot(tt, theory.printed_switching_time(1.0, tt), 'C3--', label='printed t_switch formula')
    ax.plot(taus, hyb, 'C0o', mfc='none', label='HybridModel.simulate intervals')
    ax.plot(taus, dde_iv, 'ks', label='DDE (reference): median interval between switches')
    if g_iv:
        gk = sorted(g_iv)
        ax.plot(gk, [g_iv[k] for k in gk], 'C1x', ms=9, label=f'node graph (h = {cfg["h"]:g})')
    ax.plot(tt, 2 * tt, 'k:', lw=0.7, label='2 tau')
    ax.axhline(0, color='k', lw=0.5)
    ax.set_xlabel('tau')
    ax.set_ylabel('interval between switches [s]')
    ax.set_title('alpha = 1: switching interval, theory vs DDE', fontsize=9)
    ax.legend(fontsize=7)
    png = PNG
    save(fig, os.path.join(out, png))
    ts = theory.switching_time(1.0, taus)
    pr = theory.printed_switching_time(1.0, taus)
    tab = table(['tau', 'theory.switching_time', 'printed formula', 'HybridModel', 'DDE median',
                 'graph median', 'DDE / theory', 'DDE switches in [0, 10]',
                 'DDE late intervals: (max - min)/median'],
                [[f'{t:g}', a, b, c, d, g_iv.get(float(t), '-'), d / a, int(n), sp]
                 for t, a, b, c, d, n, sp in zip(taus, ts, pr, hyb, dde_iv, n_sw, spread)])
    i01 = int(np.argmin(np.abs(taus - 0.1)))
    verdict = (f'At alpha = 1, tau = 0.1 the corrected formula gives {ts[i01]:.5f} s (the hybrid '
               f'model integrated directly gives the same, {hyb[i01]:.5f}), the printed one '
               f'{pr[i01]:.4f} s (negative: ERRATA 6). The true DDE switches every '
               f'{dde_iv[i01]:.4f} s, {100 * (dde_iv[i01] / ts[i01] - 1):.0f}% longer: the hybrid '
               'model is the first-order picture, and the gap grows with tau (table). The DDE '
               'intervals stay constant while r -> 0 (late-interval spread in the table), so the '
               'DDE is not Zeno either, as Observation 3 says of H.')
    return section('switching_interval', png,
                   'Intervals between consecutive switches (after the transient) of the DDE from '
                   '(1, 0, 0.3), of the hybrid model H, and of the graph runs, against '
                   'theory.switching_time and the printed formula.', tab, verdict, True,
                   {'taus': taus.tolist(), 'theory': ts.tolist(), 'printed': pr.tolist(),
                    'hybrid': hyb.tolist(), 'dde': dde_iv.tolist(), 'dde_spread': spread.tolist(),
                    'graph': {f'{k:g}': v for k, v in g_iv.items()}},
                   note=(f'ERRATA 6: corrected switching time {ts[i01]:.4f} s = hybrid model; '
                         f'printed formula {pr[i01]:.3f} s (negative); the DDE switches every '
                         f'{dde_iv[i01]:.4f} s (alpha = 1, tau = 0.1).'))
