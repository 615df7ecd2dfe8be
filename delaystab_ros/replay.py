"""Re-plot a recorded run and recompute its summary from what is on disk.

Works on a complete record and on one cut short by a killed monitor: the
summary is rebuilt from ``run.json`` and ``trajectory.csv`` alone.  Given a
bag folder written by the bag_recorder (``run<id>_bag/``), it replays the
bag instead (``delaystab_ros.bag.replay_bag``).
"""
from __future__ import annotations

import json
import os

import numpy as np

from .core.record import ConvergenceTracker
from .core.systems import LieSystem


def read_run_config(directory):
    """The run's start event as the monitor saved it (run.json)."""
    with open(os.path.join(directory, 'run.json')) as f:
        return json.load(f)


def recompute_summary(directory):
    cfg = read_run_config(directory)
    system = LieSystem(int(cfg['n']))
    data = np.loadtxt(os.path.join(directory, 'trajectory.csv'), delimiter=',', skiprows=1,
                      ndmin=2)
    if data.size == 0:
        raise ValueError(f'{directory}: trajectory.csv holds no rows')
    members = int(data[:, 1].max()) + 1
    # One sort by (t, member), then whole groups: a row cut by the kill is left
    # out, not guessed.
    data = data[np.lexsort((data[:, 1], data[:, 0]))]
    times, start, count = np.unique(data[:, 0], return_index=True, return_counts=True)
    initial = np.reshape(cfg['initial_state'], (-1, system.dim))[:members]
    window = cfg.get('fit_window') or (0.5 * cfg['duration'], cfg['duration'])
    tracker = ConvergenceTracker(system, initial, window)
    for t, i, c in zip(times, start, count):
        if c == members:
            tracker.update(float(t), data[i:i + c, 2:])
    out = {'run': cfg['run'], 'system': cfg['system'], 'step': cfg['step'],
           'duration_planned': cfg['duration'], 'recorded_members': members,
           'complete': bool(os.path.exists(os.path.join(directory, 'summary.json')))}
    out.update(tracker.summary())
    return out


def replay(directory, png=None):
    """Re-plot and re-summarize a monitor record folder or a rosbag2 bag of a run."""
    from .bag import is_bag, replay_bag
    if is_bag(directory):
        return replay_bag(directory, png)
    from .plots import plot_run
    summary = recompute_summary(directory)
    png = png or os.path.join(directory, 'replay.png')
    plot_run(directory, png, title=f"replay of run {summary['run']}")
    summary['figure'] = png
    return summary
