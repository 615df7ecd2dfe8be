"""
What every figure module of :mod:`delaystab_ros.reproduce` shares.

The run configurations (:data:`CONFIGS`: ``full`` and ``--quick``), the
initial states and fit window several figures use, the :class:`Task` record a
figure module lists its work with, and the helpers to draw and to write a
report section (:func:`pyplot`, :func:`save`, :func:`fmt`, :func:`table`,
:func:`section`).  Nothing here knows which figures exist: that is
:mod:`.registry`.
"""
from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import numpy as np

from ..core import theory
from ..experiments.rate import reference_options

FIG2_IN = (1.0, 0.5, 0.4)     # V0 = 1.25: |z0| < alpha V0 / 2 = 0.625
FIG2_OUT = (-0.8, 0.6, 0.8)   # V0 = 1:    |z0| > 0.5, z -> z* = 0.3
FIG3_IN = (1.0, 0.0, 0.3)     # inside R_alpha (0.3 < 0.5)
FIG3_OUT = (1.0, 0.0, 0.55)   # outside R_alpha, inside R^{iota+}_{1,0.1} (C = 0.6396)
RATE_P = (1.0, 0.0, 0.25)
RATE_WINDOW = (5.0, 20.0)

# Full: the graph runs every tau of each figure's grid beside the engine (the basin's
# tau = 0 is the closed form alpha/2 on both sides; figure 7's z0 sweep is at one tau on
# both sides).
CONFIGS = {
    'full': {
        'h': 1e-3, 'ref_max_step': None, 'tau0_step': 1e-3, 'verify': True,
        'f1_random': 300, 'f1_T': 8.0,
        'f35_members': 150, 'f35_T': 10.0,
        'basin_taus_ref': [round(v, 4) for v in np.arange(0.0, 0.4001, 0.025)],
        'basin_taus_graph': [round(v, 4) for v in np.arange(0.025, 0.4001, 0.025)],
        'basin_members': 41,
        'f7_taus': [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1],
        'f7_graph_tau': 1.0, 'f7_z0': [0.0, 0.3, 0.6, 1.0, 2.0],
        'f8_taus_ref': [0.0, 0.05, 0.1, 0.2, 0.3], 'f8_taus_graph': [0.0, 0.05, 0.1, 0.2, 0.3],
        'f9_alphas': [round(v, 4) for v in np.linspace(0.3, 2.0, 18)],
        'f9_taus': [round(v, 4) for v in np.linspace(0.0, 0.4, 17)],
        'f9_graph_taus': [round(v, 4) for v in np.linspace(0.0, 0.4, 17)],
        'f10_alphas': [round(v, 4) for v in np.linspace(0.25, 3.0, 23)],
        'f10_taus': [round(v, 4) for v in np.linspace(0.0, 0.4, 21)],
        'f10_graph_taus': [round(v, 4) for v in np.linspace(0.0, 0.4, 21)],
        'e1_taus': [0.02, 0.05, 0.1, 0.15, 0.2, 0.3],
    },
    'quick': {
        'h': 1e-2, 'ref_max_step': 0.05, 'tau0_step': 1e-2, 'verify': False,
        'f1_random': 100, 'f1_T': 8.0,
        'f35_members': 40, 'f35_T': 10.0,
        'basin_taus_ref': [0.0, 0.05, 0.1, 0.2, 0.3],
        'basin_taus_graph': [0.05, 0.1], 'basin_members': 41,
        'f7_taus': [0.0, 0.3, 0.6, 1.0],
        'f7_graph_tau': 1.0, 'f7_z0': [0.0, 0.3, 1.0],
        'f8_taus_ref': [0.0, 0.05, 0.1, 0.2, 0.3], 'f8_taus_graph': [0.1, 0.3],
        'f9_alphas': [0.3, 0.6, 0.9, 1.1, 1.5, 2.0],
        'f9_taus': [0.0, 0.05, 0.1, 0.2, 0.3], 'f9_graph_taus': [0.1],
        'f10_alphas': [0.5, 1.0, 1.5, 2.0, 2.5, 3.0],
        'f10_taus': [0.0, 0.1, 0.2, 0.3], 'f10_graph_taus': [0.2],
        'e1_taus': [0.05, 0.1, 0.2],
    },
}


class Task(NamedTuple):
    """
    One unit of work for the worker pool.

    ``func(*args)`` must be picklable (a module-level function) and return a
    picklable value, stored under ``name``.  ``cost`` is a rough duration in
    seconds: the driver starts the dearest first.  Two figures that list a task of
    the same name share its one result.
    """

    name: str
    func: Callable[..., Any]
    args: tuple
    cost: float


def every(h, dt):
    return max(1, int(round(dt / h)))


# Rough task costs, for the driver's packing only (it prefers the times a previous
# report.json measured, :func:`.driver.task_costs`): seconds on the 2-core machine of
# docs/reproduce, fitted to its task times.
GRAPH_RUN_S = 0.15          # a graph run's fixed part (reset, matching, the record)
GRAPH_STEP_S = 1e-5         # per plant step (the plant's and monitor's arithmetic)
GRAPH_MESSAGE_S = 4e-4      # per control message: one a step at tau = 0, one a tau after
REF_ROW_S = {'planar': 0.1, 'so3': 1.0, 'sl3': 1.2}   # a T = 20 reference row, tau > 0
TWIN_STEP_S = 1.2e-4        # a step of the sampled twin (the tau = 0 rows beyond planar)


def graph_run_cost(cfg, T, tau, runs=1):
    """Rough seconds of ``runs`` graph runs of length ``T`` at delay ``tau``, step h."""
    h = cfg['h']
    return runs * (GRAPH_RUN_S + T / h * GRAPH_STEP_S + T / max(tau, h) * GRAPH_MESSAGE_S)


def ref_run_cost(cfg, T, tau, system='planar', runs=1):
    """Rough seconds of ``runs`` reference rows (beyond planar, tau = 0: the sampled twin)."""
    if tau == 0 and system != 'planar':
        return runs * T / cfg['tau0_step'] * TWIN_STEP_S
    return runs * REF_ROW_S[system] * T / 20.0


def ref_opts(cfg, tau):
    return reference_options(tau, cfg['ref_max_step'])


def guard_coefficient(alpha, tau):
    """Return alpha tau / kappa: the switching curves (guards) are z = +-that V."""
    return alpha * tau / float(theory.kappa(alpha, tau))


def dominant_switch_ratio(alpha, tau):
    """|z|/V at a switch if only the dominant DDE mode were present (see figure 5)."""
    s = complex(theory.dominant_mode_exponent(alpha, tau))
    return abs(s.imag) * math.expm1(2 * abs(s.real) * tau) / (2 * abs(s.real))


# ===========================================================================
# Plot and report helpers
# ===========================================================================

def pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


#: the dots per inch of every figure's PNG
DPI = 110


def save(fig, path, tight=True):
    """
    Write ``fig`` to ``path`` at :data:`DPI`, laid out by ``tight_layout`` unless not ``tight``.

    The figure is set to the PNG's dpi before the layout: ``tight_layout`` then
    measures the text at the size it is drawn, and ``savefig`` finds those
    measurements cached instead of laying out every label again at a second dpi
    (measured: ~10% of the drawing's CPU over the 14 figures).
    """
    fig.set_dpi(DPI)
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    pyplot().close(fig)


def fmt(v, digits=4):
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
    return (c if isinstance(c, str) else fmt(c)).replace('|', '\\|')


def table(header, rows):
    lines = ['| ' + ' | '.join(_cell(h) for h in header) + ' |', '|' + '---|' * len(header)]
    for r in rows:
        lines.append('| ' + ' | '.join(_cell(c) for c in r) + ' |')
    return '\n'.join(lines)


def section(key, png, computed, numbers, verdict, holds, extra=None, note=None, summary=None,
            key_numbers=None):
    """
    Build what a figure's ``make`` returns.

    ``computed``, ``numbers``, ``verdict``: its REPORT.md text; ``holds``: the
    caption's claim holds; ``extra``: its numbers under ``figures.<key>`` of
    report.json; ``note``: the summary-table note of a figure beyond the paper;
    ``summary``: top-level keys of report.json it owns; ``key_numbers``: its rows of
    the report's key-number table.
    """
    return {'key': key, 'png': png, 'computed': computed, 'numbers': numbers, 'verdict': verdict,
            'holds': holds, 'json': extra or {}, 'note': note, 'summary': summary or {},
            'key_numbers': key_numbers or []}
