"""The one place :mod:`delaystab_ros.reproduce` reaches into private names of another module.

Every entry below forwards, unchanged, to a name of
:mod:`delaystab_ros.experiments.sweeps` that starts with ``_`` (the figures
call these functions and nothing else private).  When ``sweeps`` gets public
equivalents, change them here only.

* ``ref_options(delay, max_step)`` -> ``sweeps._ref_options``: the options of every
  reference-engine task (through ``common.ref_opts``);
* ``basin_duration(alpha, delay)`` -> ``sweeps._basin_duration``: the cost estimate of
  the graph basin task (figure 6);
* ``heatmap_stats(alphas, delays, L, C)`` -> ``sweeps._heatmap_stats``: figure 10;
* ``edges(v)`` -> ``sweeps._edges``: figure 10's pcolormesh cells.
"""
from __future__ import annotations

from ..experiments import sweeps

#: The private names of other modules this package uses, for the record.
PRIVATE_NAMES = ('sweeps._ref_options', 'sweeps._basin_duration', 'sweeps._heatmap_stats',
                 'sweeps._edges')


def ref_options(delay, max_step=None):
    """Return the reference engine's keyword options at ``delay`` (``sweeps._ref_options``)."""
    return sweeps._ref_options(delay, max_step)


def basin_duration(alpha, delay):
    """Return the simulated time a graph basin bisection runs (``sweeps._basin_duration``)."""
    return sweeps._basin_duration(alpha, delay)


def heatmap_stats(alphas, delays, L, C):
    """Return the summary numbers of an so(3) heatmap (``sweeps._heatmap_stats``)."""
    return sweeps._heatmap_stats(alphas, delays, L, C)


def edges(v):
    """Return the cell edges around grid values ``v`` for pcolormesh (``sweeps._edges``)."""
    return sweeps._edges(v)
