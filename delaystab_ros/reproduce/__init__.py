"""
``delaystab reproduce --out DIR [--quick]``: every figure of the paper, recomputed.

Each of the paper's ten figures is regenerated as a PNG through the node
graph (sim mode, :mod:`delaystab_ros.graph.runner`) and through the continuous
reference DDE engine (:mod:`delaystab_ros.core.dde`) where that makes sense,
with the first-order theory (:mod:`delaystab_ros.core.theory`) drawn where the
paper has one.  Three more sections go beyond the paper: the switching
interval of the hybrid model against the DDE's (ERRATA 6), the dominant-mode
boundary estimate beside the first-order one, and sl(3) (``beyond_sl3``).

``DIR/REPORT.md`` has one section per figure: the picture, the paper's
caption, the numbers we get, and whether the caption's claim holds (naming
the ERRATA item where it does not, or holds only once corrected).
``DIR/report.json`` holds the key numbers for tests.

The work is a list of independent tasks (graph runs, reference-engine
sweeps) run on ``--jobs`` worker processes (default 2); figures are drawn in
the main process as soon as their tasks are done, with a progress line per
task and per figure on stderr.  ``--quick`` is a coarse version (graph step
h = 10 ms, coarse grids) for CI.  ``--compare-with FILE`` (default: the
report.json already in DIR) prints how far every new number is from the old.

The package: one module per figure (``fig01_undelayed_basin`` ...
``fig10_so3_heatmap``, ``extra_switching_interval``, ``extra_dominant_mode``),
each with its caption, its tasks and a ``make`` that draws the PNG and returns
its report section and numbers; :mod:`.registry` lists them in order (the one
place that does); :mod:`.common` has the configurations and the drawing and
table helpers; :mod:`.driver` runs the tasks and writes the report;
:mod:`.compare` compares two report.json files.  The command line is in
:mod:`delaystab_ros.cli` with every other subcommand.
"""
from __future__ import annotations

from .common import CONFIGS
from .compare import compare_reports
from .driver import reproduce
from .registry import CAPTIONS, EXTRA_FILES, FIGURE_FILES, FIGURES, TITLES

__all__ = ['CAPTIONS', 'CONFIGS', 'EXTRA_FILES', 'FIGURES', 'FIGURE_FILES', 'TITLES',
           'compare_reports', 'reproduce']
