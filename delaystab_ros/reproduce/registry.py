"""
The figures, in report order: the one list of them.

A figure is a module with

* ``KEY``: its number (1-10), or a name for a figure beyond the paper;
* ``PNG``: the file it writes; ``TITLE``: its report heading; ``CAPTION``: the
  paper's caption (None beyond the paper);
* ``tasks(cfg)``: the :class:`~.common.Task` list of the work it needs computed
  (the driver runs them in the worker pool, a task shared by several figures
  once);
* ``make(R, cfg, out)``: draws ``out/PNG`` from ``R`` (task name -> result, the
  tasks it listed) and returns its :func:`~.common.section`: report text, its
  numbers for report.json, and the top-level report.json keys it owns.

To add a figure, write its module and add it below.
"""
from __future__ import annotations

from . import (beyond_sl3, beyond_unicycle, extra_dominant_mode, extra_switching_interval,
               fig01_undelayed_basin, fig02_undelayed_trajectories, fig03_delayed_trajectories,
               fig04_hybrid_schematic, fig05_switching_points, fig06_basin_boundary,
               fig07_boundaries_vs_tau, fig08_trajectory_decay, fig09_rate_contour,
               fig10_so3_heatmap)

FIGURES = [
    fig01_undelayed_basin,
    fig02_undelayed_trajectories,
    fig03_delayed_trajectories,
    fig04_hybrid_schematic,
    fig05_switching_points,
    fig06_basin_boundary,
    fig07_boundaries_vs_tau,
    fig08_trajectory_decay,
    fig09_rate_contour,
    fig10_so3_heatmap,
    extra_switching_interval,
    extra_dominant_mode,
    beyond_sl3,
    beyond_unicycle,
]

BY_KEY = {m.KEY: m for m in FIGURES}
#: the paper's figures, number -> PNG; then those beyond the paper, name -> PNG
FIGURE_FILES = {m.KEY: m.PNG for m in FIGURES if isinstance(m.KEY, int)}
EXTRA_FILES = {m.KEY: m.PNG for m in FIGURES if not isinstance(m.KEY, int)}
CAPTIONS = {m.KEY: m.CAPTION for m in FIGURES if isinstance(m.KEY, int)}
TITLES = {m.KEY: m.TITLE for m in FIGURES if isinstance(m.KEY, int)}
