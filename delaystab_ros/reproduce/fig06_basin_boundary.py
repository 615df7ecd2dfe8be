"""
Figure 6: the computed basin boundary C(tau) of R^{iota+}_{1,tau} vs the first-order one.

Owns the basin tasks (graph bisection and reference checks at the graph taus, the
reference coefficient over the tau grid) that figures 3, 7 and both extras reuse
(:func:`basin_data`), and the top-level report.json keys of the boundary comparison.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

from .common import fmt, graph_run_cost, pyplot, ref_opts, ref_run_cost, save, section, table, Task
from ..core import theory
from ..experiments.basin import basin_boundary, basin_bracket, basin_duration

KEY = 6
PNG = 'fig06_basin_boundary.png'
TITLE = 'Computed basin boundary (iota+) vs the first-order prediction'
CAPTION = ('The computed boundary of R^{iota+}_{alpha,tau} versus the predicted boundary arising '
           'from the approximation (eq:predicted_boundary).')


def task_graph_basin(cfg, tau):
    return basin_bracket(1.0, tau, engine='ros', step=cfg['h'], members=cfg['basin_members'])


def task_ref_basin(cfg, taus):
    out = []
    for tau in taus:
        t0 = time.perf_counter()
        if tau == 0.0:
            out.append({'delay': 0.0, 'C': 0.5, 'wall': 0.0})
            continue
        r = basin_boundary(1.0, tau, verify=False, **ref_opts(cfg, tau))
        out.append({'delay': tau, 'C': r['boundary_coefficient'], 'wall': time.perf_counter() - t0,
                    'z_kept_sign': r['z_kept_sign']})
    return out


def task_ref_basin_check(cfg, tau, dtau=0.005):
    """At a graph tau: the verified coefficient and dC/dtau (central difference)."""
    r = basin_boundary(1.0, tau, verify=cfg['verify'], **ref_opts(cfg, tau))
    up = basin_boundary(1.0, tau + dtau, verify=False, **ref_opts(cfg, tau + dtau))
    dn = basin_boundary(1.0, tau - dtau, verify=False, **ref_opts(cfg, tau - dtau))
    h = cfg['h']
    half = basin_boundary(1.0, tau + h / 2, verify=False,
                          **ref_opts(cfg, tau + h / 2))
    return {'delay': tau, 'C': r['boundary_coefficient'], 'verified': r.get('verified'),
            'bracket': r['bracket'],
            'dCdtau': (up['boundary_coefficient'] - dn['boundary_coefficient']) / (2 * dtau),
            'C_half_step': half['boundary_coefficient']}


def graph_basin_task(cfg, tau):
    T = basin_duration(1.0, tau)
    return Task(f'graph_basin_{tau:g}', task_graph_basin, (cfg, tau),
                graph_run_cost(cfg, T, tau, runs=2))


def graph_basin_tasks(cfg):
    """List the graph bisections alone (the switching-interval extra reads their switch times)."""
    return [graph_basin_task(cfg, tau) for tau in cfg['basin_taus_graph']]


def basin_tasks(cfg):
    """List every task :func:`basin_data` reads."""
    tasks = []
    for tau in cfg['basin_taus_graph']:
        tasks.append(graph_basin_task(cfg, tau))
        tasks.append(Task(f'ref_basin_check_{tau:g}', task_ref_basin_check, (cfg, tau),
                          ref_run_cost(cfg, 20.0, tau, runs=5)))
    taus = list(cfg['basin_taus_ref'])
    for k in range(0, len(taus), 4):
        chunk = taus[k:k + 4]
        tasks.append(Task(f'ref_basin_{k // 4}', task_ref_basin, (cfg, chunk),
                          ref_run_cost(cfg, 20.0, 0.1, runs=len(chunk))))
    return tasks


def tasks(cfg):
    return basin_tasks(cfg)


def basin_data(R, cfg):
    ref = []
    for name in sorted(n for n in R if n.startswith('ref_basin_') and 'check' not in n):
        ref.extend(R[name])
    ref.sort(key=lambda d: d['delay'])
    checks = {float(R[n]['delay']): R[n] for n in R if n.startswith('ref_basin_check')}
    graph = {float(R[n]['delay']): R[n] for n in R if n.startswith('graph_basin')}
    return ref, checks, graph


def make(R, cfg, out):
    ref, checks, graph = basin_data(R, cfg)
    taus = np.array([d['delay'] for d in ref])
    C = np.array([d['C'] for d in ref])
    h = cfg['h']
    plt = pyplot()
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
    png = PNG
    save(fig, os.path.join(out, png))
    rows = []
    agree_all = True
    # the top-level keys of report.json this figure owns (order as in report.json)
    own = {'engine_boundary': {}, 'engine_boundary_verified': {}, 'engine_boundary_derivative': {},
           'engine_boundary_half_step': {}, 'graph_boundary': {}, 'graph_bracket': {},
           'graph_bracket_halfwidth': {}, 'graph_boundary_direct': {}, 'graph_monotone': {},
           'sampled_data_error_bound': {}, 'predicted_sampled_offset': {},
           'basin_contains_undelayed': {}, 'boundaries_agree_within_bound': None}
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
        own['engine_boundary'][key] = ck['C']
        own['engine_boundary_verified'][key] = bool(ck['verified'])
        own['engine_boundary_derivative'][key] = ck['dCdtau']
        own['engine_boundary_half_step'][key] = ck['C_half_step']
        own['graph_boundary'][key] = gr['boundary_coefficient']
        own['graph_bracket'][key] = gr['bracket']
        own['graph_bracket_halfwidth'][key] = gr['bracket_halfwidth']
        own['graph_boundary_direct'][key] = gr['boundary_direct']
        own['graph_monotone'][key] = bool(gr['monotone'])
        own['sampled_data_error_bound'][key] = bound
        own['predicted_sampled_offset'][key] = offset
        own['basin_contains_undelayed'][key] = {
            'graph': bool(gr['bracket'][0] > 0.5), 'engine': bool(ck['C'] > 0.5)}
    own['boundaries_agree_within_bound'] = bool(agree_all)
    small = taus[(taus > 0) & (taus <= 0.1)]
    e_small = float(np.max(np.abs(e1[(taus > 0) & (taus <= 0.1)]))) if small.size else math.nan
    computed = ('C(tau) of R^{iota+}_{1,tau} by the reference engine '
                '(experiments.basin.basin_boundary: one run far above the boundary, '
                'C = z0 - z(T)) on a tau grid, and through the node graph by ensemble bisection '
                f'(experiments.basin.basin_bracket: {cfg["basin_members"]} members (1, 0, z0_i) '
                'in one run, boundary between the last converging and the first non-converging '
                'member, refined by a second run over that bracket). Theory: first-order '
                'coefficient (corrected direction, ERRATA 3) and the dominant-mode estimate.\n\n'
                '**Sampled-data error.** The graph is a zero-order-hold loop with step h: the '
                'held control is on average h/2 older than the continuous one, so to leading '
                'order the graph computes the DDE with delay tau + h/2, i.e. C_graph - C_ref = '
                '(h/2) dC/dtau + O(h^2) (column "C_ref(tau + h/2)" checks this). The stated bound '
                'is **h |dC/dtau|** (twice the leading term), dC/dtau by central differences of '
                'the reference engine (tau +- 0.005); graph and engine must agree within bound + '
                'bracket half-width.')
    numbers = table(['tau', 'C reference', 'C graph (bracket mid)', 'bracket half-width',
                     'graph z0 - z(T)', 'graph - ref', '(h/2) dC/dtau', 'bound h|dC/dtau|',
                     'C_ref(tau + h/2)', 'first order', 'dominant mode'], rows)
    numbers += '\n\nReference engine over the whole grid:\n\n' + table(
        ['tau', 'C reference', 'first order', 'rel. err. first order', 'dominant mode',
         'rel. err. dominant'],
        [[f'{t:g}', c, float(theory.predicted_basin_coefficient(1.0, t)), a,
          float(theory.dominant_mode_coefficient(1.0, t)), b]
         for t, c, a, b in zip(taus, C, e1, ed)])
    holds = bool(agree_all and e_small < 0.05)
    verdict = (f'**Holds for small tau, as a first-order statement (with ERRATA 3).** The '
               f'prediction alpha/(2(1 - tau - alpha^2 tau)) matches the computed boundary to '
               f'{100 * e_small:.1f}% for tau <= 0.1 and always under-estimates it; the error '
               f'grows like tau^2 (about {100 * abs(e1[np.argmin(np.abs(taus - 0.3))]):.0f}% at '
               f'tau = {taus[np.argmin(np.abs(taus - 0.3))]:g}). The printed inequality of '
               '(eq:predicted_boundary) is reversed (ERRATA 3): it would put the basin OUTSIDE '
               'the curve. Graph and reference agree within the stated sampled-data bound at '
               'every graph tau' + ('' if agree_all else ' -- NOT: see the table') + '. '
               'The dominant-mode estimate is closer than the first-order one at every tau.')
    key_numbers = [
        ['basin coefficient, reference, tau = 0.05 / 0.1',
         f"{fmt(own['engine_boundary'].get('0.05'), 6)} / "
         f"{fmt(own['engine_boundary'].get('0.1'), 6)}"],
        ['basin coefficient, graph, tau = 0.05 / 0.1',
         f"{fmt(own['graph_boundary'].get('0.05'), 6)} / "
         f"{fmt(own['graph_boundary'].get('0.1'), 6)}"],
        ['sampled-data error bound h|dC/dtau|, tau = 0.05 / 0.1',
         f"{fmt(own['sampled_data_error_bound'].get('0.05'))} / "
         f"{fmt(own['sampled_data_error_bound'].get('0.1'))}"],
        ['graph and reference boundaries agree within the bound',
         own['boundaries_agree_within_bound']],
    ]
    return section(6, png, computed, numbers, verdict, holds,
                   {'max_rel_err_first_order_small_tau': e_small}, summary=own,
                   key_numbers=key_numbers)
