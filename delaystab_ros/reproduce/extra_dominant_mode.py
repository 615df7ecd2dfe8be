"""
Beyond the paper: the dominant-mode boundary estimate beside the first-order one.

Reads figure 6's basin tasks only (:func:`.fig06_basin_boundary.basin_data`).
"""
from __future__ import annotations

import os

import numpy as np

from . import fig06_basin_boundary
from .common import pyplot, save, section, table
from .fig06_basin_boundary import basin_data
from ..core import theory

KEY = 'dominant_mode'
PNG = 'extra_dominant_mode.png'
TITLE = ('Beyond the paper: dominant-mode boundary estimate beside the first-order '
         'one')
CAPTION = None


def tasks(cfg):
    return fig06_basin_boundary.basin_tasks(cfg)


def make(R, cfg, out):
    ref, checks, graph = basin_data(R, cfg)
    taus = np.array([d['delay'] for d in ref])
    C = np.array([d['C'] for d in ref])
    fo = theory.predicted_basin_coefficient(1.0, taus)
    dm = theory.dominant_mode_coefficient(1.0, taus)
    plt = pyplot()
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
    png = PNG
    save(fig, os.path.join(out, png))
    with np.errstate(invalid='ignore', divide='ignore'):
        tab = table(['tau', 'computed C', 'first order', 'dominant mode',
                     'growth ratio first/computed', 'growth ratio dominant/computed'],
                    [[f'{t:g}', c, a, b, (a - 0.5) / (c - 0.5) if t > 0 else '-',
                      (b - 0.5) / (c - 0.5) if t > 0 else '-']
                     for t, c, a, b in zip(taus, C, fo, dm)])
    pos = taus > 0
    better = bool(np.all(np.abs(dm[pos] - C[pos]) <= np.abs(fo[pos] - C[pos])))
    verdict = ('The dominant-mode estimate |Im s|/(2|Re s|) (s = W0(lambda tau)/tau, the '
               'rightmost root of the linear DDE on P+) is '
               + ('closer to the computed boundary than the first-order one at every tau > 0'
                  if better else 'not uniformly closer than the first-order one')
               + '. Both are exact to first order in tau; the first-order formula captures only '
               'part of the growth of the basin for larger tau.')
    return section('dominant_mode', png,
                   'Basin growth C - alpha/2 of the computed boundary (reference engine) against '
                   'the first-order coefficient and the dominant-mode coefficient '
                   '(theory.dominant_mode_coefficient).', tab, verdict, better,
                   {'dominant_closer_everywhere': better},
                   note=('dominant-mode estimate ' + ('closer than' if better else
                                                      'not always closer than')
                         + ' the first-order one at every tau > 0'))
