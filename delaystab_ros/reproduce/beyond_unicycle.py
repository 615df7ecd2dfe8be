"""
Beyond the paper: a unicycle (a differential-drive robot) parked by the law under delay.

The unicycle is the Brockett integrator in the coordinates of
:mod:`delaystab_ros.core.unicycle`, but a robot's controller turns u into
(v, omega) with the q of the pose it was sent: under a delay tau that pose is
tau old, and the loop is no longer the delayed Brockett DDE of the paper.  How
much does that change the basin and the rate?  Three experiments
(:mod:`delaystab_ros.experiments.parking`), both loops from the same Brockett
state with the constant history, alpha = 1:

* the basin over an (x, y, theta) grid of initial poses, the sampled twin of
  the robot graph beside the Brockett sampled twin at the same step h, and a
  subsample of the grid (near the boundary, and a few others) classified again
  by the continuous reference engines of both loops
  (:func:`~delaystab_ros.experiments.parking.reference_check`, in the same task
  as the basin: it draws its poses from the basin's classification);
* the decay rate of ||Brockett state|| on [5, 20] from three documented
  poses, the continuous reference engines of both loops and the twins (h as
  in the basin);
* x-y paths with heading arrows at tau = 0 and the largest tau (reference).
"""
from __future__ import annotations

import math
import os

import numpy as np

from .common import fmt, pyplot, RATE_WINDOW, save, section, table, Task
from ..core.unicycle import ParkingLaw, simulate_parking_reference
from ..experiments.parking import draw_path, parking_basin, parking_rates, reference_check

KEY = 'beyond_unicycle'
PNG = 'beyond_unicycle.png'
TITLE = 'Beyond the paper: a unicycle under delay'
CAPTION = None
ALPHA = 1.0
TAUS = (0.0, 0.1, 0.3)
BASIN_T = 12.0
#: poses (x, y, theta) that park at every tau of TAUS: the rate comparison
RATE_POSES = ((1.0, 1.0, math.pi / 2), (-1.5, 0.5, 0.0), (0.0, -1.0, math.pi / 2))
#: the paths of the figure: three park only with the delay, one never (a pure lateral offset
#: is z alone, outside every basin)
PATH_POSES = ((-1.0, 0.5, 0.0), (-0.5, -1.0, math.pi / 4), (0.5, 1.5, -math.pi / 2),
              (1.0, 1.0, math.pi / 2), (1.2, 0.8, math.pi), (-0.3, 1.2, 0.0))
PATH_T = 12.0
#: the seed of the reference check's draw (:func:`~delaystab_ros.experiments.parking.check_sample`)
CHECK_SEED = 0


def settings(cfg):
    """Return this section's grid, coarser in quick mode (derived from the shared config)."""
    quick = cfg['h'] > 1e-3
    return {'xs': np.linspace(-1.5, 1.5, 13 if quick else 21).tolist(),
            'thetas': [0.0, math.pi / 2] if quick else
            [0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4],
            'basin_step': 0.01 if quick else 0.005,
            # (near the boundary, others) re-run by the reference engines, per tau of TAUS:
            # sized by their cost per pose (tau = 0: closed form; about 0.3 s at 0.1, 0.1 s
            # at 0.3, to T = 12)
            'check': [(12, 4), (3, 1), (5, 1)] if quick else [(24, 6), (12, 4), (24, 6)]}


def task_basin(cfg, tau):
    s = settings(cfg)
    out = parking_basin(ALPHA, [tau], s['xs'], s['xs'], s['thetas'], engine='twin',
                        step=s['basin_step'], t_final=BASIN_T, cells='delay')
    n_boundary, n_random = s['check'][TAUS.index(tau)]
    out['reference_check'] = reference_check(out, n_boundary, n_random, seed=CHECK_SEED)
    return out


def task_rates():
    return parking_rates(RATE_POSES, ALPHA, TAUS, engine='reference', window=RATE_WINDOW,
                         trajectories=True)


def task_twin_rates(cfg):
    return parking_rates(RATE_POSES, ALPHA, TAUS, engine='twin', step=settings(cfg)['basin_step'],
                         window=RATE_WINDOW)


def task_paths(tau):
    law = ParkingLaw(ALPHA)
    t = np.linspace(0.0, PATH_T, int(round(PATH_T / 0.02)) + 1)
    res = simulate_parking_reference(PATH_POSES, law, tau, PATH_T, t_eval=t)
    return {'delay': tau, 'poses': res.poses.tolist(), 'converged': res.converged().tolist()}


def tasks(cfg):
    s = settings(cfg)
    # the twin basin (~4 s), then the reference check: its pieces, hence its cost per pose,
    # go as T / tau (~0.1 s at tau = 0.1; tau = 0 is a closed form)
    out = [Task(f'unicycle_basin_{tau:g}', task_basin, (cfg, tau),
                4.0 + (0.012 / tau * sum(s['check'][i]) if tau > 0 else 0.0))
           for i, tau in enumerate(TAUS)]
    out.append(Task('unicycle_rates', task_rates, (), 3.0))
    out.append(Task('unicycle_rates_twin', task_twin_rates, (cfg,), 2.4))
    out += [Task(f'unicycle_paths_{tau:g}', task_paths, (tau,), 1.0 if tau > 0 else 0.05)
            for tau in (0.0, TAUS[-1])]
    return out


def _basin_rows(R):
    return [R[f'unicycle_basin_{tau:g}'] for tau in TAUS]


def check_summary(checks):
    """
    Sum the reference checks over the taus (``checks``: one row per tau of TAUS, tau = 0 first).

    The poses checked, those next to the boundary, classified by the reference as
    by each twin, classified otherwise by either (and of those, near the
    boundary); at tau > 0 the checked poses the twins split between the loops,
    those the reference splits too, and the reference's unicycle-only poses;
    at tau = 0 the splits of the twins and of the reference.
    """
    on = [c for c in checks if c['delay'] > 0]
    miss = [np.asarray(c['basin_unicycle']) != np.asarray(c['reference_unicycle'])
            for c in checks]
    miss = [m | (np.asarray(c['basin_brockett']) != np.asarray(c['reference_brockett']))
            for m, c in zip(miss, checks)]
    zero = [c for c in checks if c['delay'] == 0]
    return {'checked': sum(c['checked'] for c in checks),
            'near_boundary': int(sum(np.sum(c['near_boundary']) for c in checks)),
            'agree_unicycle': sum(c['agree_unicycle'] for c in checks),
            'agree_brockett': sum(c['agree_brockett'] for c in checks),
            'mismatched': int(sum(m.sum() for m in miss)),
            'mismatched_near_boundary': int(sum((m & np.asarray(c['near_boundary'], bool)).sum()
                                                for m, c in zip(miss, checks))),
            'split_by_twins': sum(c['basin_differ'] for c in on),
            'split_by_both': sum(c['differ_in_both'] for c in on),
            'reference_only_unicycle': sum(c['reference_only_unicycle'] for c in on),
            'split_by_twins_at_0': zero[0]['basin_differ'] if zero else None,
            'split_by_reference_at_0': zero[0]['reference_differ'] if zero else None}


def check_verdict(check):
    """Write the verdict's sentence on the reference check (:func:`check_summary`'s numbers)."""
    n, miss, near = check['checked'], check['mismatched'], check['mismatched_near_boundary']
    text = (f'On the {n} grid poses run again by the reference engines '
            f"({check['near_boundary']} of them next to the boundary) the reference classifies "
            f"{check['agree_unicycle']} as the unicycle twin does and {check['agree_brockett']} "
            'as the Brockett twin does')
    if not miss:
        text += ': the twin basins stand as computed'
    elif near == miss:
        text += (f'; the poses it classifies otherwise (for either loop, {miss}) are all next '
                 "to the boundary, where the twins' step h moves it")
    else:
        text += (f'; of the poses it classifies otherwise (for either loop, {miss}) {near} are '
                 'next to the boundary')
    split, both = check['split_by_twins'], check['split_by_both']
    if split:
        text += (f'. Of the {split} checked poses that the twins split between the loops at '
                 f'tau > 0, the reference splits {both}, '
                 + ('parking none by the unicycle only' if not check['reference_only_unicycle']
                    else f"parking {check['reference_only_unicycle']} by the unicycle only"))
    if check['split_by_twins_at_0'] is not None:
        text += (f'; at tau = 0, where the loops are one system, it splits '
                 f"{check['split_by_reference_at_0']} (the twins "
                 f"{check['split_by_twins_at_0']})")
    return text + '.'


def make(R, cfg, out):
    s = settings(cfg)
    basins = _basin_rows(R)
    rows = [b['per_delay'][0] for b in basins]
    rates = R['unicycle_rates']
    paths = [R[f'unicycle_paths_{tau:g}'] for tau in (0.0, TAUS[-1])]

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(13, 11))
    for ax, p in zip(axes[0], paths):
        for i, (poses, ok) in enumerate(zip(p['poses'], p['converged'])):
            draw_path(ax, np.asarray(poses), arrows=10, color=f'C{i}',
                      label=f'from ({PATH_POSES[i][0]:g}, {PATH_POSES[i][1]:g}, '
                            f'{math.degrees(PATH_POSES[i][2]):.0f} deg): '
                            f"{'parks' if ok else 'does not park'}", scale=0.12)
        ax.plot(0, 0, 'k*', ms=12)
        ax.set_aspect('equal', adjustable='datalim')
        ax.set_xlabel('x [m]')
        ax.set_ylabel('y [m]')
        ax.set_title(f"reference engine, tau = {p['delay']:g} s, alpha = {ALPHA:g}: paths to "
                     f'the goal (0, 0, 0) (arrows: heading)', fontsize=9)
        ax.legend(fontsize=7)
    ax = axes[1, 0]
    last = basins[-1]
    cu = np.asarray(last['converged_unicycle'], dtype=bool)[0, 0]
    cb = np.asarray(last['converged_brockett'], dtype=bool)[0, 0]
    code = np.where(cu & cb, 3, np.where(cb, 2, np.where(cu, 1, 0)))
    from matplotlib.colors import ListedColormap
    xs = np.asarray(s['xs'])
    half = 0.5 * (xs[1] - xs[0])
    ax.imshow(code, origin='lower', cmap=ListedColormap(['0.85', 'C2', 'C1', 'C0']), vmin=-0.5,
              vmax=3.5, extent=(xs[0] - half, xs[-1] + half, xs[0] - half, xs[-1] + half))
    for k, (name, c) in enumerate([('neither', '0.85'), ('unicycle only', 'C2'),
                                   ('Brockett DDE only', 'C1'), ('both', 'C0')]):
        ax.plot([], [], 's', color=c, label=name)
    ax.plot(0, 0, 'k*', ms=10)
    ax.set_xlabel('x(0) [m]')
    ax.set_ylabel('y(0) [m]')
    ax.set_title(f"who parks from (x, y, theta = 0) at tau = {last['delays'][0]:g} "
                 f"(twins, h = {s['basin_step']:g} s, T = {BASIN_T:g} s)", fontsize=9)
    ax.legend(fontsize=7, loc='upper right')
    ax = axes[1, 1]
    for i, r in enumerate(rates['per_delay']):
        for j in range(len(RATE_POSES)):
            ax.semilogy(r['t'], r['norm_unicycle'][j], '-', color=f'C{i}', lw=1,
                        label=f"tau {r['delay']:g}: unicycle (solid), Brockett DDE (dashed)"
                        if j == 0 else None)
            ax.semilogy(r['t_brockett'], r['norm_brockett'][j], '--', color=f'C{i}', lw=1)
    ax.axvspan(*RATE_WINDOW, color='0.93')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('||Brockett state||')
    ax.set_title('decay from the three rate poses (reference engines; shaded: fit window)',
                 fontsize=9)
    ax.legend(fontsize=7)
    save(fig, os.path.join(out, PNG))

    checks = [b['reference_check']['per_delay'][0] for b in basins]
    basin_table = table(
        ['tau', 'poses', 'unicycle parks', 'Brockett DDE parks', 'Brockett only',
         'unicycle only', 'classified alike', 'nearest disagreement [m]',
         'reference check: poses (near boundary)', 'reference = twin, unicycle',
         'reference = twin, Brockett DDE', 'checked poses the loops split (twins; reference)'],
        [[f"{r['delay']:g}", r['poses'], f"{100 * r['fraction_unicycle']:.1f}%",
          f"{100 * r['fraction_brockett']:.1f}%", r['only_brockett'], r['only_unicycle'],
          f"{100 * r['agreement']:.1f}%", r['nearest_disagreement'],
          f"{c['checked']} ({sum(c['near_boundary'])})", f"{c['agree_unicycle']}/{c['checked']}",
          f"{c['agree_brockett']}/{c['checked']}", f"{c['basin_differ']}; {c['reference_differ']}"]
         for r, c in zip(rows, checks)])
    check = check_summary(checks)
    twin_rates = R['unicycle_rates_twin']
    rate_rows, worst, twin_worst = [], [], []
    for r, w in zip(rates['per_delay'], twin_rates['per_delay']):
        both = np.asarray(r['converged_unicycle']) & np.asarray(r['converged_brockett'])
        ru, rb = np.asarray(r['rate_unicycle'], float), np.asarray(r['rate_brockett'], float)
        wu, wb = np.asarray(w['rate_unicycle'], float), np.asarray(w['rate_brockett'], float)
        for j, p in enumerate(RATE_POSES):
            rate_rows.append([f"{r['delay']:g}",
                              f'({p[0]:g}, {p[1]:g}, {math.degrees(p[2]):.0f} deg)',
                              ru[j], rb[j], abs(ru[j] - rb[j]), r['rho_delay'], wu[j], wb[j],
                              abs(wu[j] - ru[j]), abs(wb[j] - rb[j])])
        if both.any():
            worst.append(float(np.max(np.abs(ru - rb)[both] / rb[both])))
        for ok, ref, twin in ((np.asarray(r['converged_unicycle']) &
                               np.asarray(w['converged_unicycle']), ru, wu),
                              (np.asarray(r['converged_brockett']) &
                               np.asarray(w['converged_brockett']), rb, wb)):
            if ok.any():
                twin_worst.append((float(np.max(np.abs(twin - ref)[ok] / ref[ok])), r['delay']))
    rate_table = table(['tau', 'pose', 'rate unicycle', 'rate Brockett DDE', '|difference|',
                        'rho_tau (Lambert W, beside)', 'unicycle twin', 'Brockett DDE twin',
                        '|twin - reference|, unicycle', '|twin - reference|, Brockett DDE'],
                       rate_rows)
    twin_rate = max(twin_worst) if twin_worst else None
    numbers = '\n\n'.join([
        f"Basin: {rows[0]['poses']} poses, (x, y) on a {len(s['xs'])} x {len(s['xs'])} grid "
        f"over [{s['xs'][0]:g}, {s['xs'][-1]:g}]^2 m at headings "
        + ', '.join(f'{math.degrees(t):.0f}' for t in s['thetas'])
        + f" deg; both loops as sampled twins, h = {s['basin_step']:g} s, T = {BASIN_T:g} s, "
        "the package's convergence rule on the Brockett states. The reference check: per tau, "
        'poses of the grid drawn next to the boundary (the poses the twins of the two loops '
        "classify differently and their x-y neighbours, topped up from either basin's edge) "
        f'and a few others (seed {CHECK_SEED}), run again on the continuous reference engines '
        'of both loops (same T and rule); "reference = twin" counts those it classifies as '
        'the twin of the same loop does:\n\n' + basin_table,
        f'Rates of ||Brockett state|| fitted on [{RATE_WINDOW[0]:g}, {RATE_WINDOW[1]:g}] '
        '(reference engines of both loops; then the same poses and taus through the twins, '
        f"h = {s['basin_step']:g} s, and |twin - reference| per loop):\n\n" + rate_table])
    grows_u = all(b['fraction_unicycle'] > a['fraction_unicycle'] for a, b in
                  zip(rows[:-1], rows[1:]))
    grows_b = all(b['fraction_brockett'] > a['fraction_brockett'] for a, b in
                  zip(rows[:-1], rows[1:]))
    only_brockett = all(r['only_unicycle'] == 0 for r in rows[1:])
    rate_same = bool(worst) and max(worst) < 0.01
    near = [r['nearest_disagreement'] for r in rows[1:] if r['nearest_disagreement'] is not None]
    r0, rl = rows[0], rows[-1]
    loss = [r['fraction_brockett'] - r['fraction_unicycle'] for r in rows]
    shrink = loss[-1]
    between = ''.join(f" (at tau = {r['delay']:g}: {100 * d:.1f})"
                      for r, d in zip(rows[1:-1], loss[1:-1]))
    differ0 = r0['only_unicycle'] + r0['only_brockett']
    same0 = 'the same poses' if not differ0 else \
        f'{differ0} poses differ: the two twins hold different things over a step'
    headline = ('The delay still enlarges' if grows_u else 'The delay does not always enlarge')
    verdict = (
        f"**{headline} the unicycle's basin, {'but less' if shrink > 0 else 'and no less'} "
        'than the Brockett DDE predicts.** '
        f'At tau = 0 the two loops are one system and park from '
        f"{100 * r0['fraction_unicycle']:.1f}% and {100 * r0['fraction_brockett']:.1f}% of the "
        f'grid ({same0}). With tau = {rl["delay"]:g} the Brockett DDE parks from '
        f"{100 * rl['fraction_brockett']:.1f}% and the unicycle from "
        f"{100 * rl['fraction_unicycle']:.1f}%: converting u with the tau-old pose costs "
        f'{100 * shrink:.1f} points of the grid{between}'
        + ('; every pose the two classify differently is one the DDE parks and the robot does '
           'not' if only_brockett else '; the differences go both ways')
        + (f', none closer to the goal than {min(near):.2f} m (the change is of third order '
           'in the distance, so near the goal the basins coincide)' if near else '')
        + '. The unicycle basin '
        + ('grows with tau' if grows_u else 'does not grow with every tau')
        + (', as the DDE basin does' if grows_b else ', while the DDE basin does not')
        + '. The rate is the same to '
        + (f'{100 * max(worst):.2g}%' if worst else 'n/a')
        + ' (largest relative difference over the rate poses and taus): the conversion acts '
        'on the transient, not on the decay near the goal. ' + check_verdict(check)
        + (f" Through the twins (h = {s['basin_step']:g} s) the rates are the reference's to "
           f'{100 * twin_rate[0]:.2g}% (largest relative |twin - reference| over both loops, '
           f'the rate poses and the taus, at tau = {twin_rate[1]:g}).' if twin_rate else ''))
    holds = bool(grows_u and rate_same)
    return section(KEY, PNG,
                   "A unicycle (x, y, theta) parked at (0, 0, 0) by the package's law: the "
                   'Brockett state of the pose it was sent, u = the law, (v, omega) = '
                   "(u2 + u1 q, u1) with that pose's q; the robot loop (its sampled twin and "
                   'the continuous reference engine, `core.unicycle`) beside the delayed '
                   'Brockett DDE from the same state, constant histories, alpha = 1.',
                   numbers, verdict, holds,
                   {'per_delay': rows, 'rates': [{k: r[k] for k in (
                       'delay', 'rate_unicycle', 'rate_brockett', 'rho_delay',
                       'max_rate_difference')} for r in rates['per_delay']],
                    'basin_grows_with_delay': grows_u,
                    'largest_relative_rate_difference': max(worst) if worst else None,
                    'basin_loss_at_largest_delay': shrink,
                    'reference_check': [{k: v for k, v in c.items() if k not in (
                        'indices', 'poses', 'near_boundary', 'basin_unicycle',
                        'reference_unicycle', 'basin_brockett', 'reference_brockett')}
                        | {'near_boundary': int(np.sum(c['near_boundary']))} for c in checks],
                    'reference_check_totals': check,
                    'rates_twin': [{k: r[k] for k in (
                        'delay', 'rate_unicycle', 'rate_brockett', 'max_rate_difference')}
                        for r in twin_rates['per_delay']],
                    'twin_rate_step': s['basin_step'],
                    'largest_relative_twin_rate_difference': twin_rate[0] if twin_rate
                    else None},
                   note=(f"basin {100 * rl['fraction_unicycle']:.0f}% vs "
                         f"{100 * rl['fraction_brockett']:.0f}% (DDE) at tau = "
                         f"{rl['delay']:g}; rate within "
                         + (fmt(100 * max(worst), 2) + '%' if worst else 'n/a')
                         + f"; reference = twin on {check['agree_unicycle']} and "
                         f"{check['agree_brockett']} of {check['checked']} checked poses"))
