"""
Figure 1: the undelayed basin R_1, between the two paraboloids (ERRATA 1).

One graph run at tau = 0 (``graph_undelayed``, shared with figure 2: members 0-1 are
figure 2's trajectories, the rest random states) classified against the corrected and
the printed inequality.
"""
from __future__ import annotations

import os

import numpy as np

from .common import every, FIG2_IN, FIG2_OUT, graph_run_cost, pyplot, save, section, table, Task
from ..core import theory
from ..graph.ensembles import run_ensemble

KEY = 1
PNG = 'fig01_undelayed_basin.png'
TITLE = 'Undelayed basin: the two paraboloids (alpha = 1)'
CAPTION = ('Region of initial conditions stabilized by (eq:no_delay_control) for alpha = 1. '
           'Initial conditions between the two paraboloids are driven to the origin '
           '(eq:region_no_delay). No matter how large of a value of alpha is chosen, the z-axis '
           'will never lie within R_alpha.')


def _fig1_states(cfg):
    rng = np.random.default_rng(1)
    rand = rng.uniform(-1.5, 1.5, (int(cfg['f1_random']), 3))
    return np.vstack([FIG2_IN, FIG2_OUT, rand])


def task_graph_undelayed(cfg):
    """
    Figs 1-2 through the graph.

    tau = 0, members 0-1 the two trajectories, then random points.
    """
    P = _fig1_states(cfg)
    h = cfg['h']
    run = run_ensemble(P, delay=0.0, alpha=1.0, step=h, duration=cfg['f1_T'],
                       history='constant', record_members=2,
                       record_every=every(h, 0.01))
    s = run.summary
    return {'states': P, 'converged': np.asarray(s['converged']),
            'z_final': np.asarray(s['z_final']), 'final_state': np.asarray(s['final_state']),
            't': run.t, 'traj': run.trajectories, 'wall_time': run.wall_time, 'steps': run.steps}


def undelayed_tasks(cfg):
    """List the graph run at tau = 0 that figures 1 and 2 share."""
    return [Task('graph_undelayed', task_graph_undelayed, (cfg,),
                 graph_run_cost(cfg, cfg['f1_T'], 0.0) * 1.3)]


def tasks(cfg):
    return undelayed_tasks(cfg)


def make(R, cfg, out):
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401
    g = R['graph_undelayed']
    P = g['states'][2:]
    conv = np.asarray(g['converged'][2:], dtype=bool)
    corrected = theory.in_undelayed_basin(P, 1.0)
    printed = theory.printed_in_undelayed_basin(P, 1.0)
    from ..core.dde import undelayed_planar_state
    _, t_hit = undelayed_planar_state(np.ones(len(P)), P, np.array([cfg['f1_T']]))
    ref_conv = np.isfinite(t_hit)
    V = P[:, 0] ** 2 + P[:, 1] ** 2
    margin = np.abs(np.abs(P[:, 2]) / np.maximum(V, 1e-300) - 0.5)
    mism = conv != corrected
    plt = pyplot()
    fig = plt.figure(figsize=(11, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection='3d')
    xs = np.linspace(-2, 2, 25)
    X, Y = np.meshgrid(xs, xs)
    Z = 0.5 * (X ** 2 + Y ** 2)
    ax.plot_surface(X, Y, Z, alpha=0.35, cmap='viridis', linewidth=0)
    ax.plot_surface(X, Y, -Z, alpha=0.35, cmap='viridis', linewidth=0)
    ax.plot([0, 0], [0, 0], [-4, 4], 'k-', lw=2.5, label='z-axis (never inside)')
    ax.set_xlabel('x')
    ax.set_ylabel('y')
    ax.set_zlabel('z')
    ax.set_title('z = +-(alpha/2)(x^2+y^2), alpha = 1\n(ERRATA 1: basin is BETWEEN them)',
                 fontsize=9)
    ax.legend(fontsize=7, loc='upper left')
    ax2 = fig.add_subplot(1, 2, 2)
    r0 = np.sqrt(V)
    rr = np.linspace(0, r0.max() * 1.02, 200)
    ax2.fill_between(rr, -0.5 * rr ** 2, 0.5 * rr ** 2, color='g', alpha=0.08,
                     label='R_1: |z| < (alpha/2) r^2 (corrected, ERRATA 1)')
    ax2.plot(rr, 0.5 * rr ** 2, 'k-', lw=1)
    ax2.plot(rr, -0.5 * rr ** 2, 'k-', lw=1)
    ax2.plot(r0[conv], P[conv, 2], 'g.', ms=6, label=f'graph (tau = 0): converged ({conv.sum()})')
    ax2.plot(r0[~conv], P[~conv, 2], 'rx', ms=4,
             label=f'graph (tau = 0): not converged ({(~conv).sum()})')
    ax2.axvline(0, color='k', lw=2.5)
    ax2.text(0.02, -1.45, 'z-axis: r = 0', fontsize=8)
    ax2.set_xlim(0, r0.max() * 1.02)
    ax2.set_ylim(-1.55, 1.55)
    ax2.set_xlabel('r0 = sqrt(x0^2 + y0^2)  (the law is rotation-equivariant)')
    ax2.set_ylabel('z0')
    ax2.set_title(f'{len(P)} random initial states in [-1.5, 1.5]^3 through the node graph\n'
                  f'(tau = 0, h = {cfg["h"]:g} s, T = {cfg["f1_T"]:g} s)', fontsize=9)
    ax2.legend(fontsize=7, loc='upper left')
    png = PNG
    save(fig, os.path.join(out, png))
    agree = float(np.mean(conv == corrected))
    agree_printed = float(np.mean(conv == printed))
    max_margin = float(margin[mism].max()) if mism.any() else 0.0
    holds = agree >= 0.98 and (not mism.any() or max_margin < 0.02)
    computed = (f'The two surfaces z = +-(alpha/2)(x^2 + y^2), alpha = 1, and {len(P)} random '
                f'initial states in [-1.5, 1.5]^3 run through the node graph at tau = 0 '
                f'(sim mode, h = {cfg["h"]:g} s, T = {cfg["f1_T"]:g} s; convergence by the '
                f"monitor's rule). The closed-form Filippov solution of the reference engine "
                f'(dde.undelayed_planar_state) classifies the same points.')
    numbers = table(['quantity', 'value'], [
        ['points', len(P)],
        ['graph converged', int(conv.sum())],
        ['graph agrees with corrected rule |z0| < (alpha/2) V0 (ERRATA 1)', agree],
        ['graph agrees with printed rule (alpha/2) V0 < |z0|', agree_printed],
        ['reference (closed form) agrees with corrected rule',
         float(np.mean(ref_conv == corrected))],
        ['disagreements graph vs corrected rule', int(mism.sum())],
        ['largest | |z0|/V0 - 1/2 | among disagreements', max_margin],
        ['points on the z-axis (V0 = 0) that converge', 'none: |z0| < 0 is impossible'],
    ])
    rest = ('' if not mism.any() else
            f' (the rest lie within {max_margin:.3g} of the boundary in |z0|/V0: the O(h) shift '
            'of a sampled loop)')
    verdict = ((f'**Holds, with the corrected inequality (ERRATA 1).** The states that converge '
                f'are those between the paraboloids: the graph agrees with |z0| < (alpha/2) V0 on '
                f'{100 * agree:.1f}% of the points{rest}, and with the printed '
                f'(reversed) inequality on only {100 * agree_printed:.1f}%. On the z-axis V0 = 0, '
                f'so no alpha puts it inside.') if holds else
               f'**Does not hold as computed**: graph agreement {agree:.3f}.')
    return section(1, png, computed, numbers, verdict, holds,
                   {'agreement_corrected': agree, 'agreement_printed': agree_printed,
                    'disagreements': int(mism.sum()), 'max_margin': max_margin})
