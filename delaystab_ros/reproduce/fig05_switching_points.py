"""
Figure 5: predicted switching curve vs the switching points of the DDE and the graph.

Uses figure 3's batch (members 2 on: x0, z0 uniform in (0, 1)).
"""
from __future__ import annotations

import math
import os

import numpy as np

from . import fig03_delayed_trajectories
from .common import dominant_switch_ratio, guard_coefficient, pyplot, save, section, table
from ..experiments.switching import switch_states

KEY = 5
PNG = 'fig05_switching_points.png'
TITLE = 'Predicted switching curve vs switching points of the DDE'
CAPTION = ('A comparison between the predicted switching curve (eq:positive_zone) and the '
           'location of switching by the actual delay system (eq:delayed_feedback_dynamics). The '
           'initial conditions are uniformly sampled with 0 < x0, z0 < 1.')


def _graph_switch_points(g):
    """(member, t_s, x, y, z, sign) at control switches of the fig-5 members in the graph run."""
    rows = g['switch_rows']
    pts = []
    d = g['effective_delay']
    for m in range(2, len(g['states'])):
        sel = (rows[:, 1] == m) & (rows[:, 2] == 0) if rows.size else np.zeros(0, bool)
        if not np.any(sel):
            continue
        ts, st = switch_states(g['t'], g['traj'][m], rows[sel, 0], d)
        sg = rows[sel, 3][:len(ts)]
        for a, b, c in zip(ts, st, sg):
            pts.append([m, a, b[0], b[1], b[2], c])
    return np.asarray(pts).reshape(-1, 6)


def tasks(cfg):
    return [fig03_delayed_trajectories.graph_f35_task(cfg),
            fig03_delayed_trajectories.ref_f35_task(cfg)]


def make(R, cfg, out):
    alpha, tau = 1.0, 0.1
    k = guard_coefficient(alpha, tau)
    dm = dominant_switch_ratio(alpha, tau)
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
    plt = pyplot()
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
    png = PNG
    save(fig, os.path.join(out, png))

    def q(v, p):
        return float(np.percentile(v, p)) if len(v) else math.nan
    med_r, med_g = q(rr_, 50), q(rg_, 50)
    holds = bool(len(rr_) > 10 and abs(med_r - 1) < 0.2 and sr > 0.99)
    computed = (f'{len(r["states"]) - 2} initial states (x0, 0, z0), x0 and z0 uniform in (0, 1) '
                '(seeded), as ONE batch: one reference-engine call and one graph run (alpha = 1, '
                'tau = 0.1, iota+, T = 10 s). A switch is the instant the control changes sign, '
                'i.e. z(t - tau) = 0 (for the graph: the step at which the sample the controller '
                'gets, d steps old, has changed sign); z has a kink there, so the state is '
                'extrapolated from the samples just before it '
                '(experiments.switching.switch_states). The '
                'curves are z = -+alpha tau V/kappa; the dotted one is the level a pure dominant '
                'mode of the linear DDE would switch at.')
    numbers = table(['quantity', 'reference', 'graph'], [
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
    return section(5, png, computed, numbers, verdict, holds,
                   {'median_ratio_reference': med_r, 'median_ratio_graph': med_g,
                    'sign_agreement_reference': sr, 'dominant_ratio': dm / k,
                    'points_reference': int(len(rr_)), 'points_graph': int(len(rg_))})
