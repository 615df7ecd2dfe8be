"""
Figure 4: the hybrid-system schematic, from the computed switching curves.

Closed-form hybrid model H beside the DDE trajectory of figure 3's ``ref_f35``.
"""
from __future__ import annotations

import os

import numpy as np

from . import extra_switching_interval, fig03_delayed_trajectories
from .common import FIG3_OUT, guard_coefficient, pyplot, save, section, table
from ..core import theory

KEY = 4
PNG = 'fig04_hybrid_schematic.png'
TITLE = 'Hybrid-system schematic from the computed switching curves'
CAPTION = ('A hybrid systems schematic of the approximation (eq:coupled_uv). In the region P+, '
           'the control law (eq:positive_controls) is implemented while P- uses '
           '(eq:negative_controls). The control laws switch when the state hits the sets Sigma.')


def tasks(cfg):
    # ref_e1 is not read here: figure 4 waited for it before the split (FIGURE_NEEDS),
    # kept so that the figures are drawn in the same order as before.
    return [fig03_delayed_trajectories.ref_f35_task(cfg), extra_switching_interval.e1_task(cfg)]


def make(R, cfg, out):
    alpha, tau = 1.0, 0.1
    k = guard_coefficient(alpha, tau)
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3),
                             gridspec_kw={'width_ratios': [1, 1, 1.4], 'wspace': 0.45})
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
                textcoords=a0.transData, arrowprops={'arrowstyle': '->', 'color': 'b', 'lw': 2})
    a0.annotate(r'$\Delta_-^+$', xy=(1.62, 0.29), xycoords=a0.transData, color='b',
                fontsize=11, annotation_clip=False)
    a0.annotate('', xy=(1.55, -0.25), xycoords=a0.transData, xytext=(-1.75, -0.25),
                textcoords=a1.transData, arrowprops={'arrowstyle': '->', 'color': 'r', 'lw': 2})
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
    png = PNG
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.13, top=0.9, wspace=0.45)
    save(fig, os.path.join(out, png), tight=False)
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
    numbers = table(['quantity', 'value'], [
        ['guard coefficient alpha tau / kappa', k],
        ['H: number of jumps in [0, 10]', len(res.switch_times)],
        ['H: guard-to-guard interval (all after the first)',
         float(np.median(iv[1:])) if len(iv) > 1 else None],
        ['theory.switching_time (ERRATA 6)', ts],
        ['DDE: median switching interval',
         float(np.median(dde_iv[2:])) if len(dde_iv) > 2 else None],
    ])
    verdict = ('**Holds (schematic).** The flow sets overlap in the band between the two guards, '
               'H switches exactly when the state reaches a guard, and after the first jump every '
               f'guard-to-guard interval equals switching_time = {ts:.5f} (the corrected ERRATA 6 '
               'formula). The DDE bounces the same way with a somewhat longer interval (see the '
               'extra figure on switching intervals).' if holds else
               '**Does not hold as computed** (see numbers).')
    return section(4, png, computed, numbers, verdict, holds,
                   {'hybrid_interval': float(np.median(iv[1:])) if len(iv) > 1 else None,
                    'switching_time': ts})
