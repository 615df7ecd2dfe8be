"""``delaystab reproduce --out DIR [--quick]``: every figure of the paper, recomputed.

Each of the paper's ten figures is regenerated as a PNG through the node
graph (sim mode, :mod:`delaystab_ros.graph.runner`) and through the continuous
reference DDE engine (:mod:`delaystab_ros.core.dde`) where that makes sense,
with the first-order theory (:mod:`delaystab_ros.core.theory`) drawn where the
paper has one.  Two more figures go beyond the paper: the switching interval
of the hybrid model against the DDE's (ERRATA 6), and the dominant-mode
boundary estimate beside the first-order one.

``DIR/REPORT.md`` has one section per figure: the picture, the paper's
caption, the numbers we get, and whether the caption's claim holds (naming
the ERRATA item where it does not, or holds only once corrected).
``DIR/report.json`` holds the key numbers for tests.

The work is a list of independent tasks (graph runs, reference-engine
sweeps) run on ``--jobs`` worker processes (default 2); figures are drawn in
the main process as soon as their tasks are done, with a progress line per
task and per figure on stderr.  ``--quick`` is a coarse version (graph step
h = 10 ms, coarse grids) for CI.
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
import shutil
import sys
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

import numpy as np

from .core import theory
from .core.systems import planar
from .experiments import sweeps
from .record.jsonfile import to_jsonable

FIGURE_FILES = {
    1: 'fig01_undelayed_basin.png',
    2: 'fig02_undelayed_trajectories.png',
    3: 'fig03_delayed_trajectories.png',
    4: 'fig04_hybrid_schematic.png',
    5: 'fig05_switching_points.png',
    6: 'fig06_basin_boundary.png',
    7: 'fig07_boundaries_vs_tau.png',
    8: 'fig08_trajectory_decay.png',
    9: 'fig09_rate_contour.png',
    10: 'fig10_so3_heatmap.png',
}
EXTRA_FILES = {
    'switching_interval': 'extra_switching_interval.png',
    'dominant_mode': 'extra_dominant_mode.png',
}

CAPTIONS = {
    1: 'Region of initial conditions stabilized by (eq:no_delay_control) for alpha = 1. '
       'Initial conditions between the two paraboloids are driven to the origin '
       '(eq:region_no_delay). No matter how large of a value of alpha is chosen, the z-axis '
       'will never lie within R_alpha.',
    2: 'One trajectory within the envelope and one outside. The (green) vector field '
       'indicates the control input. The plane {z = 0} is a sliding mode.',
    3: 'A plot of two trajectories of (eq:delayed_feedback_dynamics) with one outside of '
       'R_alpha which indicates that R_alpha is a subset of R^{iota+}_{alpha,tau}. The two red '
       'curves are the boundaries of P+- from (eq:positive_zone) and (eq:negative_zone). The '
       'region between the two red curves is P+ cap P- where hysteresis is observed.',
    4: 'A hybrid systems schematic of the approximation (eq:coupled_uv). In the region P+, the '
       'control law (eq:positive_controls) is implemented while P- uses '
       '(eq:negative_controls). The control laws switch when the state hits the sets Sigma.',
    5: 'A comparison between the predicted switching curve (eq:positive_zone) and the location '
       'of switching by the actual delay system (eq:delayed_feedback_dynamics). The initial '
       'conditions are uniformly sampled with 0 < x0, z0 < 1.',
    6: 'The computed boundary of R^{iota+}_{alpha,tau} versus the predicted boundary arising '
       'from the approximation (eq:predicted_boundary).',
    7: 'The boundary of R^{iota+}_{alpha,tau} for various values of tau against R_alpha. '
       'Notice that the regions grow with tau, R_alpha in R_{alpha,tau1} in R_{alpha,tau2} for '
       '(small) tau1 < tau2. When tau becomes large, the oscillations become large and '
       'convergence fails.',
    8: 'A log plot of ||T_t(iota+(p))|| versus time. As |alpha| < 1, the rate of convergence '
       'is expected to increase by Theorem IV.1. This is true for small enough values of tau. '
       'However, when tau becomes too large, convergence fails altogether. The initial '
       'condition is (x0, z0) = (1.0, 0.25).',
    9: 'A contour plot of the convergence rate as a function of tau and alpha. As the initial '
       'condition is (x0, z0) = (1.0, 0.25), alpha > 0.5 by (eq:region_no_delay). Notice that '
       'there is still an increase in convergence rate for small delays for some alpha > 1.',
    10: 'A heatmap of log ||y(20)|| against (alpha, tau) for the example in Section VI-A. '
        'While the state y fails to be driven to the origin when tau = 0, there are certain '
        'values of tau > 0 where y -> 0.',
}

TITLES = {
    1: 'Undelayed basin: the two paraboloids (alpha = 1)',
    2: 'Two undelayed trajectories and the control field; sliding on z = 0',
    3: 'Two delayed trajectories (alpha = 1, tau = 0.1), switching curves and hysteresis band',
    4: 'Hybrid-system schematic from the computed switching curves',
    5: 'Predicted switching curve vs switching points of the DDE',
    6: 'Computed basin boundary (iota+) vs the first-order prediction',
    7: 'Basin boundaries for several tau; failure for large tau',
    8: 'log ||state|| vs t for alpha = 0.5 from (1, 0, 0.25), several tau',
    9: 'Convergence-rate contour over (tau, alpha) from (1, 0, 0.25)',
    10: 'so(3) heatmap of log ||y(20)|| over (alpha, tau), both law orders',
}

FIG2_IN = (1.0, 0.5, 0.4)     # V0 = 1.25: |z0| < alpha V0 / 2 = 0.625
FIG2_OUT = (-0.8, 0.6, 0.8)   # V0 = 1:    |z0| > 0.5, z -> z* = 0.3
FIG3_IN = (1.0, 0.0, 0.3)     # inside R_alpha (0.3 < 0.5)
FIG3_OUT = (1.0, 0.0, 0.55)   # outside R_alpha, inside R^{iota+}_{1,0.1} (C = 0.6396)
RATE_P = (1.0, 0.0, 0.25)
RATE_WINDOW = (5.0, 20.0)

CONFIGS = {
    'full': dict(
        h=1e-3, ref_max_step=None, tau0_step=1e-3, verify=True,
        f1_random=300, f1_T=8.0,
        f35_members=150, f35_T=10.0,
        basin_taus_ref=[round(v, 4) for v in np.arange(0.0, 0.4001, 0.025)],
        basin_taus_graph=[0.05, 0.1, 0.2, 0.3], basin_members=41,
        f7_taus=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1],
        f7_graph_tau=1.0, f7_z0=[0.0, 0.3, 0.6, 1.0, 2.0],
        f8_taus_ref=[0.0, 0.05, 0.1, 0.2, 0.3], f8_taus_graph=[0.05, 0.1, 0.2, 0.3],
        f9_alphas=[round(v, 4) for v in np.linspace(0.3, 2.0, 18)],
        f9_taus=[round(v, 4) for v in np.linspace(0.0, 0.4, 17)], f9_graph_taus=[0.1, 0.2],
        f10_alphas=[round(v, 4) for v in np.linspace(0.25, 3.0, 23)],
        f10_taus=[round(v, 4) for v in np.linspace(0.0, 0.4, 21)],
        f10_graph_taus=[0.0, 0.16, 0.3],
        e1_taus=[0.02, 0.05, 0.1, 0.15, 0.2, 0.3],
    ),
    'quick': dict(
        h=1e-2, ref_max_step=0.05, tau0_step=1e-2, verify=False,
        f1_random=100, f1_T=8.0,
        f35_members=40, f35_T=10.0,
        basin_taus_ref=[0.0, 0.05, 0.1, 0.2, 0.3],
        basin_taus_graph=[0.05, 0.1], basin_members=41,
        f7_taus=[0.0, 0.3, 0.6, 1.0],
        f7_graph_tau=1.0, f7_z0=[0.0, 0.3, 1.0],
        f8_taus_ref=[0.0, 0.05, 0.1, 0.2, 0.3], f8_taus_graph=[0.1, 0.3],
        f9_alphas=[0.3, 0.6, 0.9, 1.1, 1.5, 2.0],
        f9_taus=[0.0, 0.05, 0.1, 0.2, 0.3], f9_graph_taus=[0.1],
        f10_alphas=[0.5, 1.0, 1.5, 2.0, 2.5, 3.0],
        f10_taus=[0.0, 0.1, 0.2, 0.3], f10_graph_taus=[0.2],
        e1_taus=[0.05, 0.1, 0.2],
    ),
}


def _every(h, dt):
    return max(1, int(round(dt / h)))


def _ref_opts(cfg, tau):
    return sweeps._ref_options(tau, cfg['ref_max_step'])


# ===========================================================================
# Tasks (run in worker processes; every return value is picklable)
# ===========================================================================

def _fig1_states(cfg):
    rng = np.random.default_rng(1)
    rand = rng.uniform(-1.5, 1.5, (int(cfg['f1_random']), 3))
    return np.vstack([FIG2_IN, FIG2_OUT, rand])


def _fig5_states(cfg):
    rng = np.random.default_rng(5)
    n = int(cfg['f35_members'])
    x0, z0 = rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 1.0, n)
    return np.stack([x0, np.zeros(n), z0], axis=1)


def task_graph_undelayed(cfg):
    """Figs 1-2 through the graph: tau = 0, members 0-1 the two trajectories, then random points."""
    P = _fig1_states(cfg)
    h = cfg['h']
    run = sweeps.run_ensemble(P, delay=0.0, alpha=1.0, step=h, duration=cfg['f1_T'],
                              history='constant', record_members=2,
                              record_every=_every(h, 0.01))
    s = run.summary
    return dict(states=P, converged=np.asarray(s['converged']),
                z_final=np.asarray(s['z_final']), final_state=np.asarray(s['final_state']),
                t=run.t, traj=run.trajectories, wall_time=run.wall_time, steps=run.steps)


def task_graph_f35(cfg):
    """Figs 3-5 through the graph: alpha = 1, tau = 0.1, iota+; fig 3 members, then fig 5's."""
    P = np.vstack([FIG3_IN, FIG3_OUT, _fig5_states(cfg)])
    h = cfg['h']
    run = sweeps.run_ensemble(P, delay=0.1, alpha=1.0, step=h, duration=cfg['f35_T'],
                              history='iota+', record_members=P.shape[0],
                              record_every=_every(h, 0.02))
    s = run.summary
    return dict(states=P, converged=np.asarray(s['converged']),
                switches=np.asarray(s['switches']), t=run.t, traj=run.trajectories,
                switch_rows=run.switch_rows, effective_delay=run.effective_delay,
                wall_time=run.wall_time, steps=run.steps)


def task_ref_f35(cfg):
    """Figs 3-5 with the reference engine: the same members, switch points interpolated."""
    from .core.dde import solve_dde
    P = np.vstack([FIG3_IN, FIG3_OUT, _fig5_states(cfg)])
    T = cfg['f35_T']
    t = np.linspace(0.0, T, int(round(T / 0.002)) + 1)
    res = solve_dde(planar(), 1.0, 0.1, P, T, history='iota+', t_eval=t, **_ref_opts(cfg, 0.1))
    norms = np.linalg.norm(res.y, axis=1)
    conv = sweeps.monitor_converged(planar(), P, res.final_state, norms.max(axis=1))
    pts = []
    for m in range(2, P.shape[0]):
        zt = res.zero_times[m]
        zt = zt[(zt >= 0) & (zt + 0.1 <= T)]
        ts, st = sweeps.switch_states(t, res.y[m].T, zt, 0.1)
        for t_zero, t_s, x in zip(zt, ts, st):
            after = np.interp(min(t_zero + 0.01, T), t, res.y[m, 2])
            pts.append([m, t_s, x[0], x[1], x[2], np.sign(after)])
    return dict(states=P, converged=conv, t=t, traj=np.moveaxis(res.y[:2], 1, 2),
                switch_times=[np.asarray(s) for s in res.switch_times[:2]],
                points=np.asarray(pts).reshape(-1, 6), wall_time=res.wall_time)


def task_graph_basin(cfg, tau):
    return sweeps.basin_bracket_ros(1.0, tau, step=cfg['h'], members=cfg['basin_members'])


def task_ref_basin(cfg, taus):
    from .core.experiments import basin_boundary_coefficient
    out = []
    for tau in taus:
        t0 = time.perf_counter()
        if tau == 0.0:
            out.append(dict(delay=0.0, C=0.5, wall=0.0))
            continue
        r = basin_boundary_coefficient(1.0, tau, verify=False, **_ref_opts(cfg, tau))
        out.append(dict(delay=tau, C=r['boundary_coefficient'], wall=time.perf_counter() - t0,
                        z_kept_sign=r['z_kept_sign']))
    return out


def task_ref_basin_check(cfg, tau, dtau=0.005):
    """At a graph tau: the verified coefficient and dC/dtau (central difference)."""
    from .core.experiments import basin_boundary_coefficient
    r = basin_boundary_coefficient(1.0, tau, verify=cfg['verify'], **_ref_opts(cfg, tau))
    up = basin_boundary_coefficient(1.0, tau + dtau, verify=False, **_ref_opts(cfg, tau + dtau))
    dn = basin_boundary_coefficient(1.0, tau - dtau, verify=False, **_ref_opts(cfg, tau - dtau))
    h = cfg['h']
    half = basin_boundary_coefficient(1.0, tau + h / 2, verify=False,
                                      **_ref_opts(cfg, tau + h / 2))
    return dict(delay=tau, C=r['boundary_coefficient'], verified=r.get('verified'),
                bracket=r['bracket'],
                dCdtau=(up['boundary_coefficient'] - dn['boundary_coefficient']) / (2 * dtau),
                C_half_step=half['boundary_coefficient'])


def task_graph_f7(cfg):
    tau = cfg['f7_graph_tau']
    z0 = np.asarray(cfg['f7_z0'], dtype=float)
    P = np.stack([np.ones_like(z0), np.zeros_like(z0), z0], axis=1)
    h = cfg['h']
    run = sweeps.run_ensemble(P, delay=tau, alpha=1.0, step=h, duration=20.0, history='iota+',
                              fit_window=RATE_WINDOW, record_members=P.shape[0],
                              record_every=_every(h, 0.02))
    s = run.summary
    return dict(z0=z0, t=run.t, traj=run.trajectories, converged=np.asarray(s['converged']),
                rate=np.array([np.nan if v is None else v for v in s['rate']], dtype=float),
                wall_time=run.wall_time, steps=run.steps)


def task_ref_f7(cfg):
    from .core.dde import solve_dde
    rates = [sweeps.rate(alpha=1.0, delay=tau, initial=(1.0, 0.0, 0.3), engine='reference',
                         max_step=cfg['ref_max_step']) for tau in cfg['f7_taus']]
    tau = cfg['f7_graph_tau']
    z0 = np.asarray(cfg['f7_z0'], dtype=float)
    P = np.stack([np.ones_like(z0), np.zeros_like(z0), z0], axis=1)
    t = np.linspace(0.0, 20.0, 1001)
    res = solve_dde(planar(), 1.0, tau, P, 20.0, history='iota+', t_eval=t,
                    **_ref_opts(cfg, tau))
    norms = np.linalg.norm(res.y, axis=1)
    return dict(rates=rates, t=t, norms=norms,
                large_rates=sweeps.fit_rates(t, norms, RATE_WINDOW)[0],
                large_converged=sweeps.monitor_converged(planar(), P, res.final_state,
                                                         norms.max(axis=1)))


def task_graph_f8(cfg, tau):
    return sweeps.rate(alpha=0.5, delay=tau, initial=RATE_P, window=RATE_WINDOW, engine='ros',
                       step=cfg['h'], trajectory=True)


def task_ref_f8(cfg):
    from .core.sampled import simulate_sampled
    out = [sweeps.rate(alpha=0.5, delay=tau, initial=RATE_P, window=RATE_WINDOW,
                       engine='reference', trajectory=True, max_step=cfg['ref_max_step'])
           for tau in cfg['f8_taus_ref']]
    # The sampled-data twin at tau = 0.1 with the graph's step: what the graph must equal.
    h = cfg['h']
    tw = simulate_sampled(planar(), 0.5, 0.1, np.asarray(RATE_P), RATE_WINDOW[1], h,
                          history='iota+')
    norms = np.linalg.norm(tw.y[0], axis=0)
    twin_rate = sweeps.fit_rate(tw.t, norms, RATE_WINDOW)[0]
    return dict(rates=out, twin_rate=twin_rate, twin_final=tw.final_state[0])


def task_graph_f9(cfg, tau):
    return sweeps.rate_grid(cfg['f9_alphas'], [tau], RATE_P, RATE_WINDOW, history='constant',
                            engine='ros', step=cfg['h'])


def task_ref_f9(cfg, taus, history):
    return sweeps.rate_grid(cfg['f9_alphas'], taus, RATE_P, RATE_WINDOW, history=history,
                            engine='reference', max_step=cfg['ref_max_step'])


def task_graph_f10(cfg, tau):
    return sweeps.heatmap(cfg['f10_alphas'], [tau], order='both', engine='ros', step=cfg['h'])


def task_ref_f10(cfg, taus):
    return sweeps.heatmap(cfg['f10_alphas'], taus, order='both', engine='reference',
                          step=cfg['tau0_step'], max_step=cfg['ref_max_step'])


def task_ref_e1(cfg):
    from .core.dde import solve_dde
    rows = []
    for tau in cfg['e1_taus']:
        res = solve_dde(planar(), 1.0, tau, np.array([[1.0, 0.0, 0.3]]), 10.0, history='iota+',
                        record_every=10 ** 9, **_ref_opts(cfg, tau))
        sw = np.asarray(res.zero_times[0])
        sw = sw[sw >= 0]
        H = theory.HybridModel(1.0, tau).simulate((1.0, 0.0, 0.3), t_final=10.0)
        rows.append(dict(delay=tau, dde_intervals=np.diff(sw), hybrid_intervals=H.switch_intervals))
    return rows


def _build_tasks(cfg):
    """(name, function, args, rough cost in seconds for the scheduler)."""
    h = cfg['h']
    gcost = 1.1e-3 / h        # graph: ~1 ms per step, per simulated second
    tasks = [
        ('graph_undelayed', task_graph_undelayed, (cfg,), cfg['f1_T'] * gcost),
        ('graph_f35', task_graph_f35, (cfg,), cfg['f35_T'] * gcost * 1.5),
        ('ref_f35', task_ref_f35, (cfg,), 4.0),
        ('graph_f7', task_graph_f7, (cfg,), 20 * gcost),
        ('ref_f7', task_ref_f7, (cfg,), 1.5 * len(cfg['f7_taus']) + 2),
        ('ref_f8', task_ref_f8, (cfg,), 1.5 * len(cfg['f8_taus_ref']) + 20 * 0.1 / h * 1e-3),
        ('ref_e1', task_ref_e1, (cfg,), 1.0 * len(cfg['e1_taus'])),
    ]
    for tau in cfg['basin_taus_graph']:
        T = sweeps._basin_duration(1.0, tau)
        tasks.append((f'graph_basin_{tau:g}', task_graph_basin, (cfg, tau), 2 * T * gcost))
        tasks.append((f'ref_basin_check_{tau:g}', task_ref_basin_check, (cfg, tau), 6.0))
    taus = [t for t in cfg['basin_taus_ref']]
    for k in range(0, len(taus), 4):
        chunk = taus[k:k + 4]
        tasks.append((f'ref_basin_{k // 4}', task_ref_basin, (cfg, chunk), 1.5 * len(chunk)))
    for tau in cfg['f8_taus_graph']:
        tasks.append((f'graph_f8_{tau:g}', task_graph_f8, (cfg, tau), 20 * gcost))
    for tau in cfg['f9_graph_taus']:
        tasks.append((f'graph_f9_{tau:g}', task_graph_f9, (cfg, tau), 20 * gcost * 1.1))
    ft = cfg['f9_taus']
    for k in range(0, len(ft), 4):
        tasks.append((f'ref_f9_{k // 4}', task_ref_f9, (cfg, ft[k:k + 4], 'iota+'),
                      2.0 * len(ft[k:k + 4])))
    tasks.append(('ref_f9_constant', task_ref_f9, (cfg, cfg['f9_graph_taus'], 'constant'),
                  2.0 * len(cfg['f9_graph_taus'])))
    for tau in cfg['f10_graph_taus']:
        tasks.append((f'graph_f10_{tau:g}', task_graph_f10, (cfg, tau), 20 * gcost * 1.2))
    tt = cfg['f10_taus']
    for k in range(0, len(tt), 4):
        tasks.append((f'ref_f10_{k // 4}', task_ref_f10, (cfg, tt[k:k + 4]),
                      3.0 * len(tt[k:k + 4])))
    return tasks


FIGURE_NEEDS = {
    1: lambda names: ['graph_undelayed'],
    2: lambda names: ['graph_undelayed'],
    3: lambda names: ['graph_f35', 'ref_f35'],
    4: lambda names: ['ref_f35', 'ref_e1'],
    5: lambda names: ['graph_f35', 'ref_f35'],
    6: lambda names: [n for n in names if n.startswith(('graph_basin', 'ref_basin'))],
    7: lambda names: [n for n in names if n.startswith(('graph_basin', 'ref_basin'))]
    + ['graph_f7', 'ref_f7'],
    8: lambda names: [n for n in names if n.startswith('graph_f8')] + ['ref_f8'],
    9: lambda names: [n for n in names if n.startswith(('graph_f9', 'ref_f9'))],
    10: lambda names: [n for n in names if n.startswith(('graph_f10', 'ref_f10'))],
    'switching_interval': lambda names: ['ref_e1', 'graph_f35', 'ref_f35']
    + [n for n in names if n.startswith('graph_basin')],
    'dominant_mode': lambda names: [n for n in names if n.startswith(('graph_basin',
                                                                       'ref_basin'))],
}


# ===========================================================================
# Worker plumbing
# ===========================================================================

def _worker_init(log_dir):
    """Send the worker's stdout/stderr (rclpy's node logs) to a log file."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('MPLBACKEND', 'Agg')
    path = os.path.join(log_dir, f'worker-{os.getpid()}.log')
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)


def _timed(func, args):
    t0 = time.perf_counter()
    out = func(*args)
    return out, time.perf_counter() - t0


class _Progress:
    def __init__(self, enabled):
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def elapsed(self):
        return time.perf_counter() - self.t0

    def __call__(self, text):
        if self.enabled:
            sys.stderr.write(f'[reproduce {self.elapsed():7.1f} s] {text}\n')
            sys.stderr.flush()


# ===========================================================================
# Plot helpers
# ===========================================================================

def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, tight=True):
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)


def _fmt(v, digits=4):
    if v is None:
        return 'n/a'
    if isinstance(v, (bool, np.bool_)):
        return 'yes' if v else 'no'
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if not math.isfinite(v):
        return 'inf' if v > 0 else ('-inf' if v < 0 else 'nan')
    if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
        return f'{v:.{digits - 1}e}'
    return f'{v:.{digits}g}'


def _cell(c):
    return (c if isinstance(c, str) else _fmt(c)).replace('|', '\\|')


def _table(header, rows):
    lines = ['| ' + ' | '.join(_cell(h) for h in header) + ' |', '|' + '---|' * len(header)]
    for r in rows:
        lines.append('| ' + ' | '.join(_cell(c) for c in r) + ' |')
    return '\n'.join(lines)


def _section(key, png, computed, numbers, verdict, holds, extra=None, note=None):
    return dict(key=key, png=png, computed=computed, numbers=numbers, verdict=verdict,
                holds=holds, json=extra or {}, note=note)


def _summary_row(s):
    if not isinstance(s['key'], int):
        return [s['key'], 'n/a (beyond the paper)', s['note'] or '']
    note = s['verdict'].split('**')[1] if '**' in s['verdict'] else ''
    return [str(s['key']), 'yes' if s['holds'] else 'no / partly', note]


# ===========================================================================
# Figures
# ===========================================================================

def figure_1(R, cfg, out, summary):
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401
    g = R['graph_undelayed']
    P = g['states'][2:]
    conv = np.asarray(g['converged'][2:], dtype=bool)
    corrected = theory.in_undelayed_basin(P, 1.0)
    printed = theory.printed_in_undelayed_basin(P, 1.0)
    from .core.dde import undelayed_planar_state
    _, t_hit = undelayed_planar_state(np.ones(len(P)), P, np.array([cfg['f1_T']]))
    ref_conv = np.isfinite(t_hit)
    V = P[:, 0] ** 2 + P[:, 1] ** 2
    margin = np.abs(np.abs(P[:, 2]) / np.maximum(V, 1e-300) - 0.5)
    mism = conv != corrected
    plt = _plt()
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
    png = FIGURE_FILES[1]
    _save(fig, os.path.join(out, png))
    agree = float(np.mean(conv == corrected))
    agree_printed = float(np.mean(conv == printed))
    max_margin = float(margin[mism].max()) if mism.any() else 0.0
    holds = agree >= 0.98 and (not mism.any() or max_margin < 0.02)
    computed = (f'The two surfaces z = +-(alpha/2)(x^2 + y^2), alpha = 1, and {len(P)} random '
                f'initial states in [-1.5, 1.5]^3 run through the node graph at tau = 0 '
                f'(sim mode, h = {cfg["h"]:g} s, T = {cfg["f1_T"]:g} s; convergence by the '
                f"monitor's rule). The closed-form Filippov solution of the reference engine "
                f'(dde.undelayed_planar_state) classifies the same points.')
    numbers = _table(['quantity', 'value'], [
        ['points', len(P)],
        ['graph converged', int(conv.sum())],
        ['graph agrees with corrected rule |z0| < (alpha/2) V0 (ERRATA 1)', agree],
        ['graph agrees with printed rule (alpha/2) V0 < |z0|', agree_printed],
        ['reference (closed form) agrees with corrected rule', float(np.mean(ref_conv == corrected))],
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
    return _section(1, png, computed, numbers, verdict, holds,
                    dict(agreement_corrected=agree, agreement_printed=agree_printed,
                         disagreements=int(mism.sum()), max_margin=max_margin))


def figure_2(R, cfg, out, summary):
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401
    from .core.dde import undelayed_planar_state
    g = R['graph_undelayed']
    P = np.array([FIG2_IN, FIG2_OUT])
    t = np.linspace(0.0, 6.0, 1201)
    ys, t_hit = undelayed_planar_state(np.ones(2), P, t)
    V0 = P[:, 0] ** 2 + P[:, 1] ** 2
    zstar = P[1, 2] - 0.5 * V0[1]
    gt, gtraj = g['t'], g['traj']
    gz_final = np.asarray(g['z_final'][:2])
    # sliding in the graph: |z| / r^2 after the hit time
    r2g = gtraj[0, :, 0] ** 2 + gtraj[0, :, 1] ** 2
    after = gt > t_hit[0] + 0.05
    slide_ratio = float(np.max(np.abs(gtraj[0, after, 2]) / np.maximum(r2g[after], 1e-300)))
    plt = _plt()
    fig = plt.figure(figsize=(12, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection='3d')
    g1 = np.linspace(-1.2, 1.2, 5)
    gx, gy, gz = np.meshgrid(g1, g1, [-0.8, -0.4, 0.4, 0.8])
    sz = np.sign(gz)
    u = -gx + gy * sz
    v = -gy - gx * sz
    w = gx * v - gy * u
    ax.quiver(gx, gy, gz, u, v, w, length=0.18, normalize=True, color='g', lw=0.6,
              label='closed-loop field (u, v, xv - yu)')
    xx, yy = np.meshgrid([-1.3, 1.3], [-1.3, 1.3])
    ax.plot_surface(xx, yy, 0 * xx, alpha=0.15, color='b')
    ax.plot(*ys[0], 'b-', lw=2, label=f'inside {FIG2_IN} (reference)')
    ax.plot(*ys[1], 'r-', lw=2, label=f'outside {FIG2_OUT} (reference)')
    ax.plot(*gtraj[0].T, 'c--', lw=1, label='inside, graph (tau = 0)')
    ax.plot(*gtraj[1].T, 'm--', lw=1, label='outside, graph (tau = 0)')
    ax.set_xlabel('x')
    ax.set_ylabel('y')
    ax.set_zlabel('z')
    ax.legend(fontsize=6, loc='upper left')
    ax.set_title('alpha = 1, no delay: the plane z = 0 (blue) is a sliding mode', fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    rg = np.linspace(0.02, 1.4, 12)
    zg = np.linspace(-0.1, 0.95, 12)
    RG, ZG = np.meshgrid(rg, zg)
    dr, dz = -RG, -np.sign(ZG) * RG ** 2
    nrm = np.hypot(dr, dz)
    ax2.quiver(RG, ZG, dr / nrm, dz / nrm, color='g', alpha=0.6, width=0.003)
    rr = np.linspace(0, 1.4, 100)
    ax2.plot(rr, 0.5 * rr ** 2, 'k:', label='|z| = (alpha/2) r^2 (basin boundary)')
    for k, (c, name) in enumerate((('b', 'inside'), ('r', 'outside'))):
        r = np.hypot(ys[k, 0], ys[k, 1])
        ax2.plot(r, ys[k, 2], c + '-', lw=2, label=f'{name} (reference, closed form)')
        ax2.plot(np.hypot(gtraj[k, :, 0], gtraj[k, :, 1]), gtraj[k, :, 2], c + '--', lw=1,
                 label=f'{name} (graph, tau = 0)')
    ax2.axhline(0, color='b', lw=0.6)
    ax2.set_xlabel('r = sqrt(x^2 + y^2)')
    ax2.set_ylabel('z')
    ax2.set_title('(r, z) view: green = direction of the closed-loop field', fontsize=9)
    ax2.legend(fontsize=7)
    png = FIGURE_FILES[2]
    _save(fig, os.path.join(out, png))
    conv_g = np.asarray(g['converged'][:2], dtype=bool)
    holds = bool(np.isfinite(t_hit[0]) and not np.isfinite(t_hit[1]) and conv_g[0]
                 and not conv_g[1] and abs(gz_final[1] - zstar) < 0.01)
    computed = ('Closed-form Filippov solution (dde.solve_dde with delay 0 uses it) for one '
                'state inside and one outside R_1, the closed-loop field in green (3D and in the '
                '(r, z) half-plane, where dr/dt = -r, dz/dt = -alpha sign(z) r^2), and the same '
                f'two states through the node graph at tau = 0 (h = {cfg["h"]:g} s, where the '
                'sliding mode becomes a chatter of size O(h r^2)).')
    numbers = _table(['quantity', 'inside ' + str(FIG2_IN), 'outside ' + str(FIG2_OUT)], [
        ['(alpha/2) V0 vs |z0|', f'{0.5 * V0[0]:.3g} > {P[0, 2]:g}',
         f'{0.5 * V0[1]:.3g} < {P[1, 2]:g}'],
        ['time z reaches 0 (closed form)', float(t_hit[0]), 'never'],
        ['z(inf) (closed form)', 0.0, zstar],
        ['graph z(T)', float(gz_final[0]), float(gz_final[1])],
        ['graph converged (monitor rule)', bool(conv_g[0]), bool(conv_g[1])],
        ['graph: max |z|/r^2 after reaching z = 0 (sliding chatter)', slide_ratio, '-'],
    ])
    verdict = ('**Holds.** The inside trajectory reaches z = 0 at t = '
               f'{t_hit[0]:.3f} and slides along it to the origin (in the graph z stays within '
               f'{slide_ratio:.2g} r^2 of the plane); the outside one never reaches the plane and '
               f'stops at z* = z0 - (alpha/2) V0 = {zstar:.3g} (graph: {gz_final[1]:.4g}).'
               if holds else '**Does not hold as computed** (see numbers).')
    return _section(2, png, computed, numbers, verdict, holds,
                    dict(t_hit_inside=float(t_hit[0]), z_star_outside=float(zstar),
                         graph_z_final=gz_final.tolist(), slide_ratio=slide_ratio))


def _band(alpha, tau):
    return alpha * tau / float(theory.kappa(alpha, tau))


def _dominant_switch_ratio(alpha, tau):
    """|z|/V at a switch if only the dominant DDE mode were present (see figure 5)."""
    s = complex(theory.dominant_mode_exponent(alpha, tau))
    return abs(s.imag) * math.expm1(2 * abs(s.real) * tau) / (2 * abs(s.real))


def figure_3(R, cfg, out, summary):
    g, r = R['graph_f35'], R['ref_f35']
    _, checks, _ = _basin_data(R, cfg)
    engine_C = checks[0.1]['C'] if 0.1 in checks else None
    alpha, tau = 1.0, 0.1
    band = _band(alpha, tau)
    c1 = float(theory.predicted_basin_coefficient(alpha, tau))
    plt = _plt()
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
    dm = _dominant_switch_ratio(alpha, tau)
    ax2.axhline(dm, color='m', ls=':', lw=1, label=f'dominant-mode switch level +-{dm:.4f}')
    ax2.axhline(-dm, color='m', ls=':', lw=1)
    ax2.set_ylim(-0.25, 0.6)
    ax2.set_xlim(0, cfg['f35_T'])
    ax2.set_xlabel('t [s]')
    ax2.set_ylabel('z / r^2')
    ax2.set_title(f'z/r^2 bounces in the band +-alpha tau/kappa = +-{band:.4f}', fontsize=9)
    ax2.legend(fontsize=7, loc='upper right')
    png = FIGURE_FILES[3]
    _save(fig, os.path.join(out, png))
    conv_r = np.asarray(r['converged'][:2], dtype=bool)
    conv_g = np.asarray(g['converged'][:2], dtype=bool)
    outside = FIG3_OUT[2] > 0.5
    holds = bool(conv_r.all() and conv_g.all() and outside)
    computed = ('Two trajectories from (1, 0, 0.3) (inside R_1) and (1, 0, 0.55) (outside R_1) '
                'with history iota+, by the reference engine (solid) and through the node graph '
                f'(dashed, h = {cfg["h"]:g} s), in the (r, z) half-plane, with the P+- boundaries '
                '(theory.positive/negative_zone_boundary) and the band between them; right: '
                'z/r^2 against time.')
    numbers = _table(['quantity', str(FIG3_IN), str(FIG3_OUT)], [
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
    return _section(3, png, computed, numbers, verdict, holds,
                    dict(band=band, late_ratio_outside=list(ratios[1]),
                         converged_reference=conv_r.tolist(), converged_graph=conv_g.tolist()))


def figure_4(R, cfg, out, summary):
    alpha, tau = 1.0, 0.1
    k = _band(alpha, tau)
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3),
                             gridspec_kw=dict(width_ratios=[1, 1, 1.4], wspace=0.45))
    x = np.linspace(-1.5, 1.5, 200)
    top = 0.5
    a0, a1 = axes[0], axes[1]
    sig_m = theory.negative_zone_boundary(x, 0 * x, alpha, tau)
    sig_p = theory.positive_zone_boundary(x, 0 * x, alpha, tau)
    a0.fill_between(x, -top, sig_m, hatch='///', facecolor='none', edgecolor='0.6', lw=0)
    a0.plot(x, sig_m, 'b-', lw=2)
    a0.text(-1.3, -0.33, r'$P_-$: controls $(u_-, v_-)$', fontsize=10, backgroundcolor='w')
    a0.text(-1.35, 0.36, r'$\Sigma_-^+$: $z = +\alpha\tau V/\kappa$', color='b', fontsize=10)
    a1.fill_between(x, sig_p, top, hatch='\\\\\\', facecolor='none', edgecolor='0.6', lw=0)
    a1.plot(x, sig_p, 'r-', lw=2)
    a1.text(-0.2, 0.33, r'$P_+$: controls $(u_+, v_+)$', fontsize=10, backgroundcolor='w')
    a1.text(-1.35, -0.42, r'$\Sigma_+^-$: $z = -\alpha\tau V/\kappa$', color='r', fontsize=10)
    for a, q in ((a0, -1), (a1, +1)):
        a.axhline(0, color='k', lw=0.8)
        a.axvline(0, color='k', lw=0.8)
        a.set_xlim(-1.5, 1.5)
        a.set_ylim(-top, top)
        a.set_xlabel('x (y = 0)')
        a.set_ylabel('z')
        a.set_title(f'mode q = {q:+d} (alpha = 1, tau = 0.1, computed curves)', fontsize=9)
    # the jumps between the modes, drawn between the two panels as in the paper's schematic
    a0.annotate('', xy=(-1.75, 0.25), xycoords=a1.transData, xytext=(1.55, 0.25),
                textcoords=a0.transData, arrowprops=dict(arrowstyle='->', color='b', lw=2))
    a0.annotate(r'$\Delta_-^+$', xy=(1.62, 0.29), xycoords=a0.transData, color='b',
                fontsize=11, annotation_clip=False)
    a0.annotate('', xy=(1.55, -0.25), xycoords=a0.transData, xytext=(-1.75, -0.25),
                textcoords=a1.transData, arrowprops=dict(arrowstyle='->', color='r', lw=2))
    a0.annotate(r'$\Delta_+^-$', xy=(1.62, -0.36), xycoords=a0.transData, color='r',
                fontsize=11, annotation_clip=False)
    H = theory.HybridModel(alpha, tau)
    tt = np.linspace(0, cfg['f35_T'], 2001)
    res = H.simulate(FIG3_OUT, t_final=cfg['f35_T'], t_eval=tt)
    a2 = axes[2]
    Vh = res.states[:, 0] ** 2 + res.states[:, 1] ** 2
    a2.plot(tt, res.states[:, 2] / Vh, 'g-', lw=1.5, label='hybrid model H (first order)')
    r = R['ref_f35']
    y = r['traj'][1]
    a2.plot(r['t'], y[:, 2] / (y[:, 0] ** 2 + y[:, 1] ** 2), 'C1-', lw=1, alpha=0.8,
            label='DDE (reference)')
    a2.axhline(k, color='b', lw=0.8)
    a2.axhline(-k, color='r', lw=0.8)
    a2.set_ylim(-0.25, 0.6)
    a2.set_xlabel('t [s]')
    a2.set_ylabel('z / V')
    a2.set_title(f'from {FIG3_OUT}: H jumps on the guards (blue/red)', fontsize=9)
    a2.legend(fontsize=7)
    png = FIGURE_FILES[4]
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.13, top=0.9, wspace=0.45)
    _save(fig, os.path.join(out, png), tight=False)
    ts = float(theory.switching_time(alpha, tau))
    iv = res.switch_intervals
    sw = r['switch_times'][1]
    dde_iv = np.diff(sw[sw <= cfg['f35_T']])
    holds = bool(len(iv) > 2 and np.allclose(iv[1:], ts, rtol=1e-9))
    computed = ('The two zones of the first-order model drawn from theory.negative_zone_boundary '
                'and theory.positive_zone_boundary (alpha = 1, tau = 0.1, y = 0): P- below '
                'Sigma_-^+ (blue), P+ above Sigma_+^- (red), the jumps Delta between the modes; '
                'right: the hybrid model H (theory.HybridModel, closed form) from (1, 0, 0.55) '
                'next to the DDE.')
    numbers = _table(['quantity', 'value'], [
        ['guard coefficient alpha tau / kappa', k],
        ['H: number of jumps in [0, 10]', len(res.switch_times)],
        ['H: guard-to-guard interval (all after the first)', float(np.median(iv[1:])) if len(iv) > 1 else None],
        ['theory.switching_time (ERRATA 6)', ts],
        ['DDE: median switching interval', float(np.median(dde_iv[2:])) if len(dde_iv) > 2 else None],
    ])
    verdict = ('**Holds (schematic).** The flow sets overlap in the band between the two guards, '
               'H switches exactly when the state reaches a guard, and after the first jump every '
               f'guard-to-guard interval equals switching_time = {ts:.5f} (the corrected ERRATA 6 '
               'formula). The DDE bounces the same way with a somewhat longer interval (see the '
               'extra figure on switching intervals).' if holds else
               '**Does not hold as computed** (see numbers).')
    return _section(4, png, computed, numbers, verdict, holds,
                    dict(hybrid_interval=float(np.median(iv[1:])) if len(iv) > 1 else None,
                         switching_time=ts))


def _graph_switch_points(g):
    """(member, t_s, x, y, z, sign) at control switches of the fig-5 members in the graph run."""
    rows = g['switch_rows']
    pts = []
    d = g['effective_delay']
    for m in range(2, len(g['states'])):
        sel = (rows[:, 1] == m) & (rows[:, 2] == 0) if rows.size else np.zeros(0, bool)
        if not np.any(sel):
            continue
        ts, st = sweeps.switch_states(g['t'], g['traj'][m], rows[sel, 0], d)
        sg = rows[sel, 3][:len(ts)]
        for a, b, c in zip(ts, st, sg):
            pts.append([m, a, b[0], b[1], b[2], c])
    return np.asarray(pts).reshape(-1, 6)


def figure_5(R, cfg, out, summary):
    alpha, tau = 1.0, 0.1
    k = _band(alpha, tau)
    dm = _dominant_switch_ratio(alpha, tau)
    r, g = R['ref_f35'], R['graph_f35']
    pr = r['points']
    pg = _graph_switch_points(g)

    def stats(p):
        V = p[:, 2] ** 2 + p[:, 3] ** 2
        ok = V > 1e-8
        ratio = np.abs(p[ok, 4]) / (k * V[ok])
        sign_ok = float(np.mean(np.sign(p[ok, 4]) == p[ok, 5])) if ok.any() else math.nan
        return ratio, V, sign_ok
    rr_, Vr, sr = stats(pr)
    rg_, Vg, sg = stats(pg)
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    rad = np.linspace(0, 1.45, 200)
    ax.plot(rad, -k * rad ** 2, 'r-', lw=2, label='predicted: boundary of P+ (eq:positive_zone)')
    ax.plot(rad, k * rad ** 2, 'b-', lw=2, label='predicted: boundary of P- (eq:negative_zone)')
    ax.plot(rad, -dm * rad ** 2, 'm:', lw=1, label='dominant DDE mode')
    ax.plot(rad, dm * rad ** 2, 'm:', lw=1)
    ax.plot(np.sqrt(Vr), pr[:, 4], 'k.', ms=3, label=f'DDE switches (reference), {len(pr)}')
    ax.plot(np.sqrt(Vg), pg[:, 4], 'x', color='C1', ms=3,
            label=f'switches through the graph, {len(pg)}')
    ax.set_xlabel('r = sqrt(x^2 + y^2) at the switch')
    ax.set_ylabel('z at the switch')
    ax.set_xlim(0, 1.45)
    ax.set_title(f'{len(r["states"]) - 2} initial states, x0, z0 uniform in (0, 1), y0 = 0; '
                 'alpha = 1, tau = 0.1', fontsize=9)
    ax.legend(fontsize=7)
    bins = np.linspace(0.8, 1.3, 51)
    ax2.hist(np.clip(rr_, 0.8, 1.3), bins=bins, alpha=0.6, label='reference', color='k')
    ax2.hist(np.clip(rg_, 0.8, 1.3), bins=bins, alpha=0.5, label='graph', color='C1')
    ax2.axvline(1.0, color='r', label='first-order prediction (ratio 1)')
    ax2.axvline(dm / k, color='m', ls=':', label=f'dominant mode ({dm / k:.3f})')
    ax2.set_xlabel('|z_switch| / (alpha tau V_switch / kappa)')
    ax2.set_ylabel('switches')
    ax2.legend(fontsize=7)
    ax2.set_title('switch level relative to the predicted curve', fontsize=9)
    png = FIGURE_FILES[5]
    _save(fig, os.path.join(out, png))

    def q(v, p):
        return float(np.percentile(v, p)) if len(v) else math.nan
    med_r, med_g = q(rr_, 50), q(rg_, 50)
    holds = bool(len(rr_) > 10 and abs(med_r - 1) < 0.2 and sr > 0.99)
    computed = (f'{len(r["states"]) - 2} initial states (x0, 0, z0), x0 and z0 uniform in (0, 1) '
                '(seeded), as ONE batch: one reference-engine call and one graph run (alpha = 1, '
                'tau = 0.1, iota+, T = 10 s). A switch is the instant the control changes sign, '
                'i.e. z(t - tau) = 0 (for the graph: the step at which the sample the controller '
                'gets, d steps old, has changed sign); z has a kink there, so the state is '
                'extrapolated from the samples just before it (sweeps.switch_states). The '
                'curves are z = -+alpha tau V/kappa; the dotted one is the level a pure dominant '
                'mode of the linear DDE would switch at.')
    numbers = _table(['quantity', 'reference', 'graph'], [
        ['switch points', len(rr_), len(rg_)],
        ['median of |z|/(alpha tau V/kappa)', med_r, med_g],
        ['5% / 95% quantiles', f'{q(rr_, 5):.4f} / {q(rr_, 95):.4f}',
         f'{q(rg_, 5):.4f} / {q(rg_, 95):.4f}'],
        ['sign of z at the switch = new control sign', sr, sg],
        ['dominant-mode ratio (theory)', dm / k, dm / k],
    ])
    verdict = (f'**Holds approximately.** Every switch of the DDE happens on the side of z = 0 '
               f'the prediction says ({100 * sr:.0f}% sign agreement), at |z| = {med_r:.3f} x the '
               f'predicted alpha tau V/kappa (median; graph {med_g:.3f}): the switching points '
               'lie on a parabola z = -+c V like the predicted one, about '
               f'{100 * (med_r - 1):.0f}% further from z = 0 - the size of the first-order '
               f'error at tau = 0.1; the dominant DDE mode predicts {dm / k:.3f}.'
               if holds else '**Does not hold as computed** (see numbers).')
    return _section(5, png, computed, numbers, verdict, holds,
                    dict(median_ratio_reference=med_r, median_ratio_graph=med_g,
                         sign_agreement_reference=sr, dominant_ratio=dm / k,
                         points_reference=int(len(rr_)), points_graph=int(len(rg_))))


def _basin_data(R, cfg):
    ref = []
    for name in sorted(n for n in R if n.startswith('ref_basin_') and 'check' not in n):
        ref.extend(R[name])
    ref.sort(key=lambda d: d['delay'])
    checks = {float(R[n]['delay']): R[n] for n in R if n.startswith('ref_basin_check')}
    graph = {float(R[n]['delay']): R[n] for n in R if n.startswith('graph_basin')}
    return ref, checks, graph


def figure_6(R, cfg, out, summary):
    ref, checks, graph = _basin_data(R, cfg)
    taus = np.array([d['delay'] for d in ref])
    C = np.array([d['C'] for d in ref])
    h = cfg['h']
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
    tt = np.linspace(0, taus.max(), 300)
    ax.plot(tt, theory.predicted_basin_coefficient(1.0, tt), 'C1--', lw=1.5,
            label='first order alpha/(2(1 - tau - alpha^2 tau)) (ERRATA 3)')
    ax.plot(tt, theory.dominant_mode_coefficient(1.0, tt), 'C2:', lw=1.5,
            label='dominant DDE mode |Im s|/(2|Re s|)')
    ax.axhline(0.5, color='0.5', lw=0.8, label='undelayed alpha/2 (ERRATA 1)')
    ax.plot(taus, C, 'ko-', ms=4, label='computed, reference engine')
    gt = sorted(graph)
    ax.errorbar(gt, [graph[t]['boundary_coefficient'] for t in gt],
                yerr=[graph[t]['bracket_halfwidth'] for t in gt], fmt='s', color='C0', ms=6,
                mfc='none', label=f'computed, node graph (h = {h:g}, ensemble bisection)')
    ax.set_xlabel('tau')
    ax.set_ylabel('C:  boundary |z0| = C (x0^2 + y0^2)')
    ax.set_title('alpha = 1, history iota+', fontsize=9)
    ax.legend(fontsize=7)
    with np.errstate(invalid='ignore', divide='ignore'):
        e1 = theory.predicted_basin_coefficient(1.0, taus) / C - 1
        ed = theory.dominant_mode_coefficient(1.0, taus) / C - 1
    ax2.plot(taus, 100 * e1, 'C1o-', ms=3, label='first order')
    ax2.plot(taus, 100 * ed, 'C2s-', ms=3, label='dominant mode')
    for t in gt:
        ax2.plot(t, 100 * (graph[t]['boundary_coefficient'] / checks[t]['C'] - 1), 'C0s',
                 mfc='none')
    ax2.plot([], [], 'C0s', mfc='none', label='graph (sampled-data offset)')
    ax2.axhline(0, color='k', lw=0.6)
    ax2.set_xlabel('tau')
    ax2.set_ylabel('relative error vs reference [%]')
    ax2.legend(fontsize=7)
    png = FIGURE_FILES[6]
    _save(fig, os.path.join(out, png))
    rows = []
    agree_all = True
    for t in gt:
        gr, ck = graph[t], checks[t]
        bound = h * abs(ck['dCdtau'])
        offset = 0.5 * h * ck['dCdtau']
        diff = gr['boundary_coefficient'] - ck['C']
        ok = abs(diff) <= bound + gr['bracket_halfwidth']
        agree_all &= ok
        rows.append([f'{t:g}', ck['C'], gr['boundary_coefficient'], gr['bracket_halfwidth'],
                     gr['boundary_direct'], diff, offset, bound, ck['C_half_step'],
                     float(theory.predicted_basin_coefficient(1.0, t)),
                     float(theory.dominant_mode_coefficient(1.0, t))])
        key = f'{t:g}'
        summary['engine_boundary'][key] = ck['C']
        summary['engine_boundary_verified'][key] = bool(ck['verified'])
        summary['engine_boundary_derivative'][key] = ck['dCdtau']
        summary['engine_boundary_half_step'][key] = ck['C_half_step']
        summary['graph_boundary'][key] = gr['boundary_coefficient']
        summary['graph_bracket'][key] = gr['bracket']
        summary['graph_bracket_halfwidth'][key] = gr['bracket_halfwidth']
        summary['graph_boundary_direct'][key] = gr['boundary_direct']
        summary['graph_monotone'][key] = bool(gr['monotone'])
        summary['sampled_data_error_bound'][key] = bound
        summary['predicted_sampled_offset'][key] = offset
        summary['basin_contains_undelayed'][key] = dict(
            graph=bool(gr['bracket'][0] > 0.5), engine=bool(ck['C'] > 0.5))
    summary['boundaries_agree_within_bound'] = bool(agree_all)
    small = taus[(taus > 0) & (taus <= 0.1)]
    e_small = float(np.max(np.abs(e1[(taus > 0) & (taus <= 0.1)]))) if small.size else math.nan
    computed = ('C(tau) of R^{iota+}_{1,tau} by the reference engine '
                '(experiments.basin_boundary_coefficient: one run far above the boundary, '
                'C = z0 - z(T)) on a tau grid, and through the node graph by ensemble bisection '
                f'(sweeps.basin_bracket_ros: {cfg["basin_members"]} members (1, 0, z0_i) in one '
                'run, boundary between the last converging and the first non-converging member, '
                'refined by a second run over that bracket). Theory: first-order coefficient '
                '(corrected direction, ERRATA 3) and the dominant-mode estimate.\n\n'
                '**Sampled-data error.** The graph is a zero-order-hold loop with step h: the held '
                'control is on average h/2 older than the continuous one, so to leading order the '
                'graph computes the DDE with delay tau + h/2, i.e. C_graph - C_ref = (h/2) dC/dtau '
                '+ O(h^2) (column "C_ref(tau + h/2)" checks this). The stated bound is '
                '**h |dC/dtau|** (twice the leading term), dC/dtau by central differences of the '
                'reference engine (tau +- 0.005); graph and engine must agree within bound + '
                'bracket half-width.')
    numbers = _table(['tau', 'C reference', 'C graph (bracket mid)', 'bracket half-width',
                      'graph z0 - z(T)', 'graph - ref', '(h/2) dC/dtau', 'bound h|dC/dtau|',
                      'C_ref(tau + h/2)', 'first order', 'dominant mode'], rows)
    numbers += '\n\nReference engine over the whole grid:\n\n' + _table(
        ['tau', 'C reference', 'first order', 'rel. err. first order', 'dominant mode',
         'rel. err. dominant'],
        [[f'{t:g}', c, float(theory.predicted_basin_coefficient(1.0, t)), a,
          float(theory.dominant_mode_coefficient(1.0, t)), b]
         for t, c, a, b in zip(taus, C, e1, ed)])
    holds = bool(agree_all and e_small < 0.05)
    verdict = (f'**Holds for small tau, as a first-order statement (with ERRATA 3).** The '
               f'prediction alpha/(2(1 - tau - alpha^2 tau)) matches the computed boundary to '
               f'{100 * e_small:.1f}% for tau <= 0.1 and always under-estimates it; the error grows '
               f'like tau^2 (about {100 * abs(e1[np.argmin(np.abs(taus - 0.3))]):.0f}% at tau = '
               f'{taus[np.argmin(np.abs(taus - 0.3))]:g}). The printed inequality of '
               '(eq:predicted_boundary) is reversed (ERRATA 3): it would put the basin OUTSIDE '
               'the curve. Graph and reference agree within the stated sampled-data bound at '
               'every graph tau' + ('' if agree_all else ' -- NOT: see the table') + '. '
               'The dominant-mode estimate is closer than the first-order one at every tau.')
    return _section(6, png, computed, numbers, verdict, holds,
                    dict(max_rel_err_first_order_small_tau=e_small))


def figure_7(R, cfg, out, summary):
    ref, checks, graph = _basin_data(R, cfg)
    taus = np.array([d['delay'] for d in ref])
    C = np.array([d['C'] for d in ref])
    show = [t for t in (0.0, 0.05, 0.1, 0.2, 0.3) if np.any(np.isclose(taus, t))]
    g7, r7 = R['graph_f7'], R['ref_f7']
    plt = _plt()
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
    png = FIGURE_FILES[7]
    _save(fig, os.path.join(out, png))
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
    numbers = _table(['tau', 'C reference', 'C graph'],
                     [[f'{t:g}', c, graph[t]['boundary_coefficient'] if t in graph else '-']
                      for t, c in zip(show, Cs)])
    numbers += '\n\n' + _table(['tau', 'measured rate (reference)', 'converged', 'rho_tau'],
                               [[f'{d["delay"]:g}', d['rate'], d['converged'], d['rho_delay']]
                                for d in rt])
    numbers += '\n\n' + _table(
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
    return _section(7, png, computed, numbers, verdict, holds,
                    dict(nested=nested, first_failing_tau=first_fail, first_slow_tau=first_slow,
                         large_tau_fails=large_fail))


def figure_8(R, cfg, out, summary):
    rf = R['ref_f8']
    ref = {float(d['delay']): d for d in rf['rates']}
    graph = {float(R[n]['delay']): R[n] for n in R if n.startswith('graph_f8')}
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw=dict(width_ratios=[1.6, 1]))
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
    png = FIGURE_FILES[8]
    _save(fig, os.path.join(out, png))
    r01 = ref.get(0.1)
    g01 = graph.get(0.1)
    summary['rate_alpha05_tau01'] = dict(
        engine=r01['rate'] if r01 else None, graph=g01['rate'] if g01 else None,
        twin=rf['twin_rate'], rho_delay=float(theory.rho_delay(0.5, 0.1)),
        graph_minus_twin=(g01['rate'] - rf['twin_rate']) if g01 else None,
        graph_final_minus_twin=float(np.max(np.abs(np.asarray(g01['final_state'])
                                                   - rf['twin_final']))) if g01 else None)
    summary['rho_0'] = float(theory.rho_0(0.5))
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
                + (f' (graph - twin = {summary["rate_alpha05_tau01"]["graph_minus_twin"]:.2e}, '
                   f'final states equal to {summary["rate_alpha05_tau01"]["graph_final_minus_twin"]:.1e})'
                   if g01 else '') + '.')
    numbers = _table(['tau', 'rate (reference)', 'converged', 'rate (graph)', 'graph converged',
                      'rho_tau (Lambert W)', 'rate > rho_0 = 1'], rows)
    verdict = ('**Holds.** For small tau the measured rate exceeds rho_0 = 1 '
               '(' + ', '.join(f"tau = {t:g}: {ref[t]['rate']:.4f}" for t in small) + '), and at '
               f'tau = {fails[0] if fails else "-"} convergence fails altogether (z stops at a '
               'nonzero value). Measured and spectral rates are close but not equal (ERRATA 8): '
               'the nonlinear loop converges slightly faster than rho_tau at tau = 0.1 '
               f'({ref[0.1]["rate"]:.4f} vs {ref[0.1]["rho_delay"]:.4f}). At tau = 0 the state lies '
               'exactly on the boundary of R_0.5 (z0 = alpha/2), the marginal case: z -> 0 only '
               'asymptotically, rate 1.' if holds else '**Partly holds** (see numbers).')
    return _section(8, png, computed, numbers, verdict, holds)


def figure_9(R, cfg, out, summary):
    parts = [R[n] for n in sorted(R) if n.startswith('ref_f9_') and n != 'ref_f9_constant']
    alphas = np.asarray(parts[0]['alphas'], dtype=float)
    delays = np.concatenate([np.asarray(p['delays'], dtype=float) for p in parts])
    order = np.argsort(delays)
    rate = np.vstack([np.asarray(p['rate'], dtype=float) for p in parts])[order]
    conv = np.vstack([np.asarray(p['converged'], dtype=bool) for p in parts])[order]
    delays = delays[order]
    rho = theory.rho_delay(alphas[None, :], delays[:, None])
    const = R['ref_f9_constant']
    graph = [R[n] for n in sorted(R) if n.startswith('graph_f9')]
    plt = _plt()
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
    diffs = []
    for k, g in enumerate(graph):
        t = float(g['delays'][0])
        j = int(np.argmin(np.abs(cd - t)))
        rr = np.asarray(const['rate'], dtype=float)[j]
        cc = np.asarray(const['converged'], dtype=bool)[j]
        gr = np.asarray(g['rate'], dtype=float)[0]
        gc = np.asarray(g['converged'], dtype=bool)[0]
        ax.plot(alphas, np.where(cc, rr, np.nan), '-', color=f'C{k}',
                label=f'tau = {t:g} reference, constant history')
        ax.plot(alphas, np.where(gc, gr, np.nan), 's', mfc='none', color=f'C{k}',
                label=f'tau = {t:g} graph (alphas as one ensemble)')
        ii = np.flatnonzero(np.asarray(np.isin(delays, [t])))
        if ii.size:
            ax.plot(alphas, np.where(conv[ii[0]], rate[ii[0]], np.nan), ':', color=f'C{k}',
                    label=f'tau = {t:g} reference, iota+')
        both = cc & gc
        diffs.append(dict(delay=t, max_abs_diff=float(np.max(np.abs(gr[both] - rr[both])))
                          if both.any() else None, agree_converged=float(np.mean(cc == gc))))
    ax.axhline(1.0, color='k', lw=0.6, ls=':')
    ax.set_xlabel('alpha')
    ax.set_ylabel('measured rate')
    ax.set_title('graph vs reference at fixed tau (constant history)', fontsize=9)
    ax.legend(fontsize=6)
    png = FIGURE_FILES[9]
    _save(fig, os.path.join(out, png))
    i0 = int(np.argmin(np.abs(delays)))
    tau0_conv = conv[i0]
    no_conv_small_alpha = bool(not np.any(tau0_conv[alphas < 0.5]))
    conv_large_alpha = bool(np.all(tau0_conv[alphas > 0.5 + 1e-9]))
    big = alphas > 1.0
    small_tau = (delays > 0) & (delays <= 0.1)
    rate0 = rate[i0]
    gain = conv[small_tau][:, big] & (rate[small_tau][:, big] > rate0[big][None, :] + 1e-6)
    some_big_gain = bool(gain.any())
    alphas_gain = sorted(set(float(a) for a in alphas[big][np.any(gain, axis=0)]))
    holds = bool(no_conv_small_alpha and conv_large_alpha and some_big_gain)
    computed = ('Measured rate over the (tau, alpha) grid, one reference-engine call per tau with '
                'all alphas as one batch (iota+ history, per-member alpha), non-converged cells '
                "(the monitor's rule at T = 20) hatched; beside it rho_tau. Through the graph the "
                'alphas are one ensemble per tau (controller parameter alphas); the relay builds '
                'the iota slopes with a single alpha, so those runs use the constant history and '
                'are compared with the reference engine under the same history (right panel).')
    rows = [[f'{t:g}'] + [_fmt(r) if c else 'x' for r, c in zip(rate[i], conv[i])]
            for i, t in enumerate(delays)]
    numbers = ('Measured rate (x: not converged), rows tau, columns alpha = '
               + ', '.join(f'{a:g}' for a in alphas) + ':\n\n'
               + _table(['tau'] + [f'{a:g}' for a in alphas], rows))
    numbers += '\n\nGraph vs reference (constant history):\n\n' + _table(
        ['tau', 'max |rate graph - rate reference| (both converged)',
         'fraction of alphas with the same converged verdict'],
        [[f'{d["delay"]:g}', d['max_abs_diff'], d['agree_converged']] for d in diffs])
    verdict = ('**Holds.** At tau = 0 the cells with alpha < 0.5 do not converge and those with '
               'alpha > 0.5 do (eq:region_no_delay corrected, ERRATA 1: z0 = 0.25 needs '
               'alpha/2 > 0.25); alpha = 0.5 is the marginal case. For alpha > 1 the measured rate '
               f'still rises above its tau = 0 value (1) at small delays (alpha = '
               f'{", ".join(f"{a:g}" for a in alphas_gain)}), although Theorem IV.1 does not apply '
               'there (|alpha| >= 1 violates eq:argument_bound) and rho_tau < 1 for alpha >= 1: '
               'the speed-up for alpha > 1 is a nonlinear (switching) effect, not the spectral '
               'one (ERRATA 8). Large tau makes convergence fail (hatched).'
               if holds else
               '**Partly holds.** '
               f'Non-convergence for alpha < 0.5 at tau = 0: {no_conv_small_alpha}; convergence '
               f'for alpha > 0.5 at tau = 0: {conv_large_alpha}; some alpha > 1 whose rate rises '
               f'above its tau = 0 value at 0 < tau <= 0.1 on this grid: {some_big_gain}.')
    return _section(9, png, computed, numbers, verdict, holds,
                    dict(graph_vs_reference=diffs, alphas_with_speedup_above_1=alphas_gain))


def figure_10(R, cfg, out, summary):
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
    stats = {o: sweeps._heatmap_stats(alphas, delays, L[o], C[o]) for o in orders}
    graph = sorted((R[n] for n in R if n.startswith('graph_f10')),
                   key=lambda g: g['delays'][0])
    gdel = np.array([g['delays'][0] for g in graph])
    plt = _plt()
    from matplotlib.colors import TwoSlopeNorm
    n_g = max(1, len(graph))
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5 + 0.0 * n_g),
                             gridspec_kw=dict(height_ratios=[3, 0.6 + 0.35 * n_g]))
    center = float(np.log(np.linalg.norm(sweeps.SO3_Y)))
    lim = 8.0
    norm = TwoSlopeNorm(vcenter=center, vmin=-lim, vmax=lim)
    diffs = {}
    for col, o in enumerate(orders):
        ax = axes[0, col]
        im = ax.pcolormesh(sweeps._edges(alphas), sweeps._edges(delays), L[o], cmap='RdBu_r',
                           norm=norm, shading='flat')
        if C[o].any():
            jj, ii = np.nonzero(C[o].T)
            ax.plot(alphas[jj], delays[ii], 'k*', ms=6, label='converged (monitor rule)')
            ax.legend(fontsize=7, loc='upper right')
        fig.colorbar(im, ax=ax, extend='both',
                     label=f'log ||y(20)||  (colour clipped to +-{lim:g}; log||y(0)|| = {center:.2f})')
        ax.set_xlabel('alpha')
        ax.set_ylabel('tau')
        ttl = ('consistent order u = -x + alpha x cross sign(y) (ERRATA 7)' if o == 'consistent'
               else 'printed order u = -x + alpha sign(y) cross x (eq:so3_control)')
        ax.set_title(f'reference engine (tau = 0 row: sampled twin, h = {cfg["tau0_step"]:g})\n'
                     + ttl, fontsize=9)
        ax = axes[1, col]
        if graph:
            Lg = np.vstack([np.asarray(g['log_norm_y'][o], dtype=float) for g in graph])
            im2 = ax.pcolormesh(sweeps._edges(alphas), np.arange(len(gdel) + 1) - 0.5, Lg,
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
            diffs[o] = dict(median_abs_diff=float(np.median(dd)),
                            fraction_within_0_5=float(np.mean(dd < 0.5)))
        ax.set_xlabel('alpha')
        ax.set_ylabel('tau')
        ax.set_title(f'node graph (h = {cfg["h"]:g}): one run per tau, the alphas as one '
                     'ensemble, constant history', fontsize=9)
    png = FIGURE_FILES[10]
    _save(fig, os.path.join(out, png))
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
                "the relay's iota slopes use one alpha (sweeps module docstring). A cell is "
                "'converged' by the monitor's rule (||x(T)|| <= 0.01 ||x0||, ||y|| <= 100 ||x||^2: "
                'with ||x(20)|| ~ 1e-8 that means log||y(20)|| below about -30).')
    numbers = _table(['quantity', 'consistent order', 'printed order'], [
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
                   f"cell converges and y never gets below its tau = 0 values (min log||y(20)|| "
                   f"= {sp['min_positive_tau']:.2f} at tau > 0), so the caption cannot hold for "
                   'the law as printed (ERRATA 7).')
    dc = diffs.get('consistent')
    irregular = ('The map is irregular: where y shrinks depends sensitively on (alpha, tau).'
                 + (f" On its rows the graph (the sampled loop, an extra mean delay h/2) gives "
                    f"log||y(20)|| within a median {dc['median_abs_diff']:.2g} of the reference, "
                    f"{100 * dc['fraction_within_0_5']:.0f}% of the cells within 0.5."
                    if dc else ''))
    if full:
        verdict = (f'**Holds in the consistent order only (ERRATA 7).** Consistent order: at '
                   f"tau = 0 y does not go to 0 for any alpha (min log||y(20)|| = "
                   f"{sc['min_at_tau0']:.2f}), while {conv_c} cells with tau > 0 converge (down to "
                   f"log||y(20)|| = {sc['min_positive_tau']:.1f}). {irregular} {printed_txt}")
    elif partial:
        verdict = (f'**Partly holds, in the consistent order only (ERRATA 7).** Consistent order: '
                   f"at tau = 0 y does not go to 0 for any alpha (min log||y(20)|| = "
                   f"{sc['min_at_tau0']:.2f}); for tau > 0, {below_c} cells end with a smaller "
                   f"y than any tau = 0 cell (down to log||y(20)|| = {sc['min_positive_tau']:.1f} "
                   f"at alpha = {sc['argmin_positive_tau']['alpha']:g}, tau = "
                   f"{sc['argmin_positive_tau']['delay']:g}), but on this grid no cell converges "
                   "by the monitor's rule at T = 20: the delay reduces y by orders of magnitude, "
                   f'it does not drive it to 0 within T = 20. {irregular} {printed_txt}')
    else:
        verdict = ('**Does not hold as computed**: no cell with tau > 0 ends with a smaller y '
                   f'than the tau = 0 row. {printed_txt}')
    return _section(10, png, computed, numbers, verdict, full,
                    dict(stats=stats, graph_vs_reference=diffs, printed_fails=printed_fails,
                         partial=partial))


def extra_switching(R, cfg, out, summary):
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
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    ax.plot(tt, theory.switching_time(1.0, tt), 'C0-', label='hybrid model: K ln((K+tau)/(K-tau)) (ERRATA 6)')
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
    png = EXTRA_FILES['switching_interval']
    _save(fig, os.path.join(out, png))
    ts = theory.switching_time(1.0, taus)
    pr = theory.printed_switching_time(1.0, taus)
    tab = _table(['tau', 'theory.switching_time', 'printed formula', 'HybridModel', 'DDE median',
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
    return _section('switching_interval', png,
                    'Intervals between consecutive switches (after the transient) of the DDE from '
                    '(1, 0, 0.3), of the hybrid model H, and of the graph runs, against '
                    'theory.switching_time and the printed formula.', tab, verdict, True,
                    dict(taus=taus.tolist(), theory=ts.tolist(), printed=pr.tolist(),
                         hybrid=hyb.tolist(), dde=dde_iv.tolist(), dde_spread=spread.tolist(),
                         graph={f'{k:g}': v for k, v in g_iv.items()}),
                    note=(f'ERRATA 6: corrected switching time {ts[i01]:.4f} s = hybrid model; '
                          f'printed formula {pr[i01]:.3f} s (negative); the DDE switches every '
                          f'{dde_iv[i01]:.4f} s (alpha = 1, tau = 0.1).'))


def extra_dominant(R, cfg, out, summary):
    ref, checks, graph = _basin_data(R, cfg)
    taus = np.array([d['delay'] for d in ref])
    C = np.array([d['C'] for d in ref])
    fo = theory.predicted_basin_coefficient(1.0, taus)
    dm = theory.dominant_mode_coefficient(1.0, taus)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    p = taus > 0
    ax.plot(taus[p], C[p] - 0.5, 'ko-', ms=4, label='computed C - alpha/2 (reference)')
    ax.plot(taus[p], fo[p] - 0.5, 'C1--', label='first order - alpha/2')
    ax.plot(taus[p], dm[p] - 0.5, 'C2:', lw=2, label='dominant mode - alpha/2')
    ax.set_yscale('log')
    ax.set_xlabel('tau')
    ax.set_ylabel('growth of the basin coefficient over alpha/2')
    ax.set_title('alpha = 1: how much the basin grows, three estimates', fontsize=9)
    ax.legend(fontsize=8)
    png = EXTRA_FILES['dominant_mode']
    _save(fig, os.path.join(out, png))
    with np.errstate(invalid='ignore', divide='ignore'):
        tab = _table(['tau', 'computed C', 'first order', 'dominant mode', 'growth ratio first/computed',
                      'growth ratio dominant/computed'],
                     [[f'{t:g}', c, a, b, (a - 0.5) / (c - 0.5) if t > 0 else '-',
                       (b - 0.5) / (c - 0.5) if t > 0 else '-'] for t, c, a, b in zip(taus, C, fo, dm)])
    pos = taus > 0
    better = bool(np.all(np.abs(dm[pos] - C[pos]) <= np.abs(fo[pos] - C[pos])))
    verdict = ('The dominant-mode estimate |Im s|/(2|Re s|) (s = W0(lambda tau)/tau, the '
               'rightmost root of the linear DDE on P+) is '
               + ('closer to the computed boundary than the first-order one at every tau > 0'
                  if better else 'not uniformly closer than the first-order one')
               + '. Both are exact to first order in tau; the first-order formula captures only '
               'part of the growth of the basin for larger tau.')
    return _section('dominant_mode', png,
                    'Basin growth C - alpha/2 of the computed boundary (reference engine) against '
                    'the first-order coefficient and the dominant-mode coefficient '
                    '(theory.dominant_mode_coefficient).', tab, verdict, better,
                    dict(dominant_closer_everywhere=better),
                    note=('dominant-mode estimate ' + ('closer than' if better else
                                                       'not always closer than')
                          + ' the first-order one at every tau > 0'))


FIGURE_FUNCS = {
    1: figure_1, 2: figure_2, 3: figure_3, 4: figure_4, 5: figure_5, 6: figure_6,
    7: figure_7, 8: figure_8, 9: figure_9, 10: figure_10,
    'switching_interval': extra_switching, 'dominant_mode': extra_dominant,
}


# ===========================================================================
# Report
# ===========================================================================

def _write_report(out, sections, summary, cfg, mode, wall, jobs, task_times):
    cached = summary.get('cached_compute_wall_time_s')
    how = (f' in **{wall:.1f} s** wall time' if cached is None else
           f' from cached task results (computed in {cached:.1f} s; drawn in {wall:.1f} s)')
    lines = ['# Reproduction of the paper\'s figures', '',
             f'Generated by `delaystab reproduce --out {out}{" --quick" if mode == "quick" else ""}`'
             f'{how} ({mode} mode, {jobs} worker process(es) on a '
             f'{os.cpu_count()}-core machine, Python {platform.python_version()}; the machine '
             'was shared with other jobs, so times vary by up to ~3x).', '',
             'Every figure is computed twice where that makes sense: by the **continuous '
             'reference DDE engine** (`core.dde.solve_dde`, method of steps, switches located at '
             'their true times) and **through the ROS 2 node graph** (plant, delay relay, '
             'controller, monitor in one process, sim mode, deterministic; it computes the '
             f'sampled-data loop with a zero-order hold of step h = {cfg["h"]:g} s). First-order '
             'theory (`core.theory`, corrected per ERRATA.md) is drawn where the paper has one. '
             'Verdicts say plainly whether each caption\'s claim holds, and name the ERRATA item '
             'where it holds only once corrected or does not hold.', '',
             '## Summary', '',
             _table(['figure', 'claim holds?', 'note'], [_summary_row(s) for s in sections]), '',
             'Key numbers (`report.json`):', '',
             _table(['quantity', 'value'], [
                 ['graph step h', cfg['h']],
                 ['basin coefficient, reference, tau = 0.05 / 0.1',
                  f"{_fmt(summary['engine_boundary'].get('0.05'), 6)} / "
                  f"{_fmt(summary['engine_boundary'].get('0.1'), 6)}"],
                 ['basin coefficient, graph, tau = 0.05 / 0.1',
                  f"{_fmt(summary['graph_boundary'].get('0.05'), 6)} / "
                  f"{_fmt(summary['graph_boundary'].get('0.1'), 6)}"],
                 ['sampled-data error bound h|dC/dtau|, tau = 0.05 / 0.1',
                  f"{_fmt(summary['sampled_data_error_bound'].get('0.05'))} / "
                  f"{_fmt(summary['sampled_data_error_bound'].get('0.1'))}"],
                 ['graph and reference boundaries agree within the bound',
                  summary['boundaries_agree_within_bound']],
                 ['fitted rate, alpha = 0.5, tau = 0.1: reference / graph',
                  f"{_fmt(summary['rate_alpha05_tau01']['engine'], 6)} / "
                  f"{_fmt(summary['rate_alpha05_tau01']['graph'], 6)}"],
                 ['rho_0 / rho_tau (Lambert W) at alpha = 0.5, tau = 0.1',
                  f"{_fmt(summary['rho_0'])} / {_fmt(summary['rate_alpha05_tau01']['rho_delay'], 6)}"],
             ]), '']
    for s in sections:
        k = s['key']
        if isinstance(k, int):
            lines += [f'## Figure {k}: {TITLES[k]}', '', f'![figure {k}]({s["png"]})', '',
                      f'**Paper\'s caption.** {CAPTIONS[k]}', '']
        else:
            title = {'switching_interval': 'Beyond the paper: switching interval of the hybrid '
                                           'model vs the DDE (ERRATA 6)',
                     'dominant_mode': 'Beyond the paper: dominant-mode boundary estimate beside '
                                      'the first-order one'}[k]
            lines += [f'## {title}', '', f'![{k}]({s["png"]})', '']
        lines += [f'**What we computed.** {s["computed"]}', '', '**Numbers.**', '', s['numbers'],
                  '', f'**Verdict.** {s["verdict"]}', '']
    lines += ['## Task timings', '',
              _table(['task', 'seconds'], [[n, t] for n, t in sorted(task_times.items(),
                                                                     key=lambda x: -x[1])]), '']
    with open(os.path.join(out, 'REPORT.md'), 'w') as f:
        f.write('\n'.join(lines))


def reproduce(out, quick=False, jobs=None, progress=True, keep_logs=False, cache=None) -> dict:
    """Recompute every figure into ``out``; returns the content of report.json.

    ``cache`` (development aid): a pickle file of the task results; if it exists the
    tasks are not run again, otherwise it is written after they ran.
    """
    mode = 'quick' if quick else 'full'
    cfg = dict(CONFIGS[mode])
    jobs = int(jobs) if jobs else max(1, min(2, os.cpu_count() or 1))
    os.makedirs(out, exist_ok=True)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('MPLBACKEND', 'Agg')
    say = _Progress(progress)
    say(f'{mode} mode, {jobs} worker(s), graph step h = {cfg["h"]:g} s, output {out}')
    tasks = _build_tasks(cfg)
    names = [t[0] for t in tasks]
    needs = {k: set(f(names)) for k, f in FIGURE_NEEDS.items()}
    results, task_times = {}, {}
    sections = {}
    summary = dict(mode=mode, h_graph=cfg['h'], jobs=jobs, engine_boundary={},
                   engine_boundary_verified={}, engine_boundary_derivative={},
                   engine_boundary_half_step={}, graph_boundary={}, graph_bracket={},
                   graph_bracket_halfwidth={}, graph_boundary_direct={}, graph_monotone={},
                   sampled_data_error_bound={}, predicted_sampled_offset={},
                   basin_contains_undelayed={}, boundaries_agree_within_bound=None,
                   rate_alpha05_tau01={}, rho_0=None)
    order = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 'switching_interval', 'dominant_mode']

    def render_ready():
        for k in order:
            if k in sections or not needs[k] <= set(results):
                continue
            t0 = time.perf_counter()
            sec = FIGURE_FUNCS[k](results, cfg, out, summary)
            sections[k] = sec
            label = f'figure {k}' if isinstance(k, int) else f'extra {k}'
            say(f'{label} written: {sec["png"]} ({time.perf_counter() - t0:.1f} s to draw) - '
                f'claim {"holds" if sec["holds"] else "does NOT fully hold"}')

    # figure 3 draws the computed boundary, so it waits for the basin tasks
    needs[3] |= needs[6]
    ordered = sorted(tasks, key=lambda t: -t[3])
    log_dir = tempfile.mkdtemp(prefix='delaystab_reproduce_logs_')
    cached = None
    if cache and os.path.exists(cache):
        import pickle
        with open(cache, 'rb') as f:
            cached = pickle.load(f)
        say(f'task results loaded from {cache}')
    try:
        if cached is not None:
            results.update(cached['results'])
            task_times.update(cached['task_times'])
            summary['cached_compute_wall_time_s'] = cached.get('wall_time')
        elif jobs == 1:
            for name, func, args, _ in ordered:
                res, dt = _timed(func, args)
                results[name], task_times[name] = res, dt
                say(f'task {name} done ({dt:.1f} s)')
                render_ready()
        else:
            ctx = mp.get_context('spawn')
            with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init,
                                     initargs=(log_dir,)) as pool:
                futs = {pool.submit(_timed, func, args): name for name, func, args, _ in ordered}
                pending = set(futs)
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        name = futs[f]
                        try:
                            res, dt = f.result()
                        except Exception as exc:
                            logs = ''.join(open(os.path.join(log_dir, p)).read()[-3000:]
                                           for p in os.listdir(log_dir))
                            raise RuntimeError(f'task {name} failed: {exc!r}\n{logs}') from exc
                        results[name], task_times[name] = res, dt
                        say(f'task {name} done ({dt:.1f} s)')
                    render_ready()
        render_ready()
        if cache and cached is None:
            import pickle
            with open(cache, 'wb') as f:
                pickle.dump(dict(results=results, task_times=task_times,
                                 wall_time=say.elapsed()), f)
    finally:
        if keep_logs:
            say(f'worker logs kept in {log_dir}')
        else:
            shutil.rmtree(log_dir, ignore_errors=True)
    missing = [k for k in order if k not in sections]
    if missing:
        raise RuntimeError(f'figures not drawn: {missing}')
    wall = say.elapsed()
    secs = [sections[k] for k in order]
    summary['wall_time_s'] = wall
    summary['task_times_s'] = task_times
    summary['figures'] = {str(s['key']): dict(png=s['png'], holds=bool(s['holds']), **s['json'])
                          for s in secs}
    summary['figure_files'] = [FIGURE_FILES[k] for k in range(1, 11)]
    summary['extra_files'] = list(EXTRA_FILES.values())
    _write_report(out, secs, summary, cfg, mode, wall, jobs, task_times)
    clean = to_jsonable(summary)
    with open(os.path.join(out, 'report.json'), 'w') as f:
        json.dump(clean, f, indent=1, allow_nan=False)
    say(f'done in {wall:.1f} s: {os.path.join(out, "REPORT.md")}, report.json')
    return clean


# ===========================================================================
# Command line
# ===========================================================================

def cmd_reproduce(args):
    reproduce(args.out, quick=args.quick, jobs=args.jobs, progress=True,
              keep_logs=args.keep_logs, cache=args.cache)


def add_subcommands(subparsers):
    """Add ``reproduce`` to the ``delaystab`` subparsers (arguments checked as parsed)."""
    from . import cli
    p = subparsers.add_parser('reproduce',
                              help="regenerate every figure of the paper with REPORT.md")
    p.add_argument('--out', required=True, type=cli.out_dir,
                   help='output folder (PNGs, REPORT.md, report.json)')
    p.add_argument('--quick', action='store_true',
                   help='coarse version for CI (graph h = 10 ms, coarse grids)')
    p.add_argument('--jobs', type=cli.positive_int, default=None,
                   help='worker processes (default: min(2, CPUs))')
    p.add_argument('--keep-logs', action='store_true', help="keep the workers' node logs")
    p.add_argument('--cache', help=argparse.SUPPRESS)   # development: reuse task results
    p.set_defaults(func=cmd_reproduce, check=cli.check_reproduce)
    return subparsers


def main(argv=None):
    parser = argparse.ArgumentParser(prog='delaystab-reproduce', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command')
    add_subcommands(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] != 'reproduce':
        argv = ['reproduce'] + argv
    args = parser.parse_args(argv)
    args.func(args)
    return 0


if __name__ == '__main__':
    sys.exit(main())
