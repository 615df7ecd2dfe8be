"""
Figure 3: two delayed trajectories, the P+- switching curves and the hysteresis band.

Owns the batch alpha = 1, tau = 0.1, iota+ (``graph_f35``, ``ref_f35``): members 0-1
are this figure's trajectories, the rest figure 5's random states; figures 4, 5 and
the switching-interval extra reuse it.  The computed boundary drawn here is figure
6's, so this figure also waits for the basin tasks.
"""
from __future__ import annotations

import os

import numpy as np

from . import fig06_basin_boundary
from .common import (dominant_switch_ratio, every, FIG3_IN, FIG3_OUT, graph_run_cost,
                     guard_coefficient, pyplot, ref_opts, ref_run_cost, save, section, table,
                     Task)
from .fig06_basin_boundary import basin_data
from ..core import theory
from ..core.convergence import converged
from ..core.systems import planar
from ..experiments.switching import switch_states
from ..graph.ensembles import run_ensemble

KEY = 3
PNG = 'fig03_delayed_trajectories.png'
TITLE = 'Two delayed trajectories (alpha = 1, tau = 0.1), switching curves and hysteresis band'
CAPTION = ('A plot of two trajectories of (eq:delayed_feedback_dynamics) with one outside of '
           'R_alpha which indicates that R_alpha is a subset of R^{iota+}_{alpha,tau}. The two '
           'red curves are the boundaries of P+- from (eq:positive_zone) and (eq:negative_zone). '
           'The region between the two red curves is P+ cap P- where hysteresis is observed.')


def _fig5_states(cfg):
    rng = np.random.default_rng(5)
    n = int(cfg['f35_members'])
    x0, z0 = rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 1.0, n)
    return np.stack([x0, np.zeros(n), z0], axis=1)


def task_graph_f35(cfg):
    """Figs 3-5 through the graph: alpha = 1, tau = 0.1, iota+; fig 3 members, then fig 5's."""
    P = np.vstack([FIG3_IN, FIG3_OUT, _fig5_states(cfg)])
    h = cfg['h']
    run = run_ensemble(P, delay=0.1, alpha=1.0, step=h, duration=cfg['f35_T'],
                       history='iota+', record_members=P.shape[0],
                       record_every=every(h, 0.02))
    s = run.summary
    return {'states': P, 'converged': np.asarray(s['converged']),
            'switches': np.asarray(s['switches']), 't': run.t, 'traj': run.trajectories,
            'switch_rows': run.switch_rows, 'effective_delay': run.effective_delay,
            'wall_time': run.wall_time, 'steps': run.steps}


def task_ref_f35(cfg):
    """Figs 3-5 with the reference engine: the same members, switch points interpolated."""
    from ..core.dde import solve_dde
    P = np.vstack([FIG3_IN, FIG3_OUT, _fig5_states(cfg)])
    T = cfg['f35_T']
    t = np.linspace(0.0, T, int(round(T / 0.002)) + 1)
    res = solve_dde(planar(), 1.0, 0.1, P, T, history='iota+', t_eval=t, **ref_opts(cfg, 0.1))
    norms = np.linalg.norm(res.y, axis=1)
    conv = converged(planar(), P, res.final_state, norms.max(axis=1))
    pts = []
    for m in range(2, P.shape[0]):
        zt = res.zero_times[m]
        zt = zt[(zt >= 0) & (zt + 0.1 <= T)]
        ts, st = switch_states(t, res.y[m].T, zt, 0.1)
        for t_zero, t_s, x in zip(zt, ts, st):
            after = np.interp(min(t_zero + 0.01, T), t, res.y[m, 2])
            pts.append([m, t_s, x[0], x[1], x[2], np.sign(after)])
    return {'states': P, 'converged': conv, 't': t, 'traj': np.moveaxis(res.y[:2], 1, 2),
            'switch_times': [np.asarray(s) for s in res.switch_times[:2]],
            'points': np.asarray(pts).reshape(-1, 6), 'wall_time': res.wall_time}


def graph_f35_task(cfg):
    return Task('graph_f35', task_graph_f35, (cfg,), graph_run_cost(cfg, cfg['f35_T'], 0.1) * 2)


def ref_f35_task(cfg):
    return Task('ref_f35', task_ref_f35, (cfg,), ref_run_cost(cfg, cfg['f35_T'], 0.1, runs=6))


def tasks(cfg):
    # figure 3 draws the computed boundary, so it waits for the basin tasks
    return [graph_f35_task(cfg), ref_f35_task(cfg)] + fig06_basin_boundary.basin_tasks(cfg)


def make(R, cfg, out):
    g, r = R['graph_f35'], R['ref_f35']
    _, checks, _ = basin_data(R, cfg)
    engine_C = checks[0.1]['C'] if 0.1 in checks else None
    alpha, tau = 1.0, 0.1
    band = guard_coefficient(alpha, tau)
    c1 = float(theory.predicted_basin_coefficient(alpha, tau))
    plt = pyplot()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    rr = np.linspace(0, 1.05, 200)
    ax.fill_between(rr, -band * rr ** 2, band * rr ** 2, color='r', alpha=0.12,
                    label='P+ cap P- (hysteresis band)')
    ax.plot(rr, -band * rr ** 2, 'r-', lw=1.5, label='boundary of P+: z = -alpha tau r^2/kappa')
    ax.plot(rr, band * rr ** 2, 'r-', lw=1.5)
    ax.plot(rr, 0.5 * rr ** 2, 'k:', label='R_alpha boundary z = r^2/2')
    ax.plot(rr, c1 * rr ** 2, 'k--', lw=0.8, label=f'first-order boundary z = {c1:.3f} r^2')
    if engine_C is not None:
        ax.plot(rr, engine_C * rr ** 2, color='0.4', lw=0.8,
                label=f'computed boundary z = {engine_C:.4f} r^2')
    ratios = {}
    for k, (c, p) in enumerate((('b', FIG3_IN), ('C1', FIG3_OUT))):
        y = r['traj'][k]
        rad = np.hypot(y[:, 0], y[:, 1])
        ax.plot(rad, y[:, 2], color=c, lw=1.8, label=f'{p} reference')
        gy = g['traj'][k]
        ax.plot(np.hypot(gy[:, 0], gy[:, 1]), gy[:, 2], '--', color=c, lw=1,
                label=f'{p} graph (h = {cfg["h"]:g})')
        with np.errstate(invalid='ignore', divide='ignore'):
            q = y[:, 2] / rad ** 2
        late = r['t'] > 3.0
        ratios[k] = (float(np.nanmin(q[late])), float(np.nanmax(q[late])))
        ax2.plot(r['t'], q, color=c, lw=1.2, label=f'{p} reference')
        gq = gy[:, 2] / (gy[:, 0] ** 2 + gy[:, 1] ** 2)
        ax2.plot(g['t'], gq, '--', color=c, lw=0.8, label=f'{p} graph')
    ax.set_xlim(0, 1.05)
    ax.set_ylim(-0.2, 0.62)
    ax.set_xlabel('r = sqrt(x^2 + y^2)')
    ax.set_ylabel('z')
    ax.legend(fontsize=7, loc='upper left')
    ax.set_title('alpha = 1, tau = 0.1, history iota+', fontsize=9)
    ax2.axhspan(-band, band, color='r', alpha=0.12)
    ax2.axhline(band, color='r')
    ax2.axhline(-band, color='r')
    dm = dominant_switch_ratio(alpha, tau)
    ax2.axhline(dm, color='m', ls=':', lw=1, label=f'dominant-mode switch level +-{dm:.4f}')
    ax2.axhline(-dm, color='m', ls=':', lw=1)
    ax2.set_ylim(-0.25, 0.6)
    ax2.set_xlim(0, cfg['f35_T'])
    ax2.set_xlabel('t [s]')
    ax2.set_ylabel('z / r^2')
    ax2.set_title(f'z/r^2 bounces in the band +-alpha tau/kappa = +-{band:.4f}', fontsize=9)
    ax2.legend(fontsize=7, loc='upper right')
    png = PNG
    save(fig, os.path.join(out, png))
    conv_r = np.asarray(r['converged'][:2], dtype=bool)
    conv_g = np.asarray(g['converged'][:2], dtype=bool)
    outside = FIG3_OUT[2] > 0.5
    holds = bool(conv_r.all() and conv_g.all() and outside)
    computed = ('Two trajectories from (1, 0, 0.3) (inside R_1) and (1, 0, 0.55) (outside R_1) '
                'with history iota+, by the reference engine (solid) and through the node graph '
                f'(dashed, h = {cfg["h"]:g} s), in the (r, z) half-plane, with the P+- boundaries '
                '(theory.positive/negative_zone_boundary) and the band between them; right: '
                'z/r^2 against time.')
    numbers = table(['quantity', str(FIG3_IN), str(FIG3_OUT)], [
        ['in R_alpha (|z0| < r0^2/2)?', True, False],
        ['reference converged', bool(conv_r[0]), bool(conv_r[1])],
        ['graph converged', bool(conv_g[0]), bool(conv_g[1])],
        ['z/r^2 range for t > 3 (reference)', f'[{ratios[0][0]:.4f}, {ratios[0][1]:.4f}]',
         f'[{ratios[1][0]:.4f}, {ratios[1][1]:.4f}]'],
        ['band +-alpha tau/kappa (first order)', f'+-{band:.4f}', f'+-{band:.4f}'],
        ['dominant-mode switch level', f'+-{dm:.4f}', f'+-{dm:.4f}'],
    ])
    verdict = ((f'**Holds.** (1, 0, 0.55) lies outside R_1 (0.55 > 0.5) and still converges, '
                'by both engines: R_alpha is strictly inside R^{iota+}_{alpha,tau}. z does not '
                'slide on z = 0 any more; it oscillates, z/r^2 bouncing between levels close to '
                f'the two red curves (measured turning levels {ratios[1][0]:.4f} / '
                f'{ratios[1][1]:.4f} vs +-{band:.4f} first order and +-{dm:.4f} for the '
                'dominant DDE mode: the first-order curves are right to about 10%).')
               if holds else '**Does not hold as computed** (see numbers).')
    return section(3, png, computed, numbers, verdict, holds,
                   {'band': band, 'late_ratio_outside': list(ratios[1]),
                    'converged_reference': conv_r.tolist(), 'converged_graph': conv_g.tolist()})
