"""
Re-plot a recorded run and recompute its summary from what is on disk (its run folder).

Works on a complete record and on one cut short by a killed monitor or a
full disk: the summary is rebuilt from ``run.json`` and ``trajectory.csv``
alone (whole lines only), and ``summary.json``, when there is one, only says
whether the record is complete and where its gaps are.  Given a
bag folder written by the bag_recorder (``run<id>_bag/``), it replays the
bag instead (``delaystab_ros.record.bag.replay_bag``).
"""
from __future__ import annotations

import os

import numpy as np

from .folder import read_config, read_summary, read_trajectory
from ..core.convergence import ConvergenceTracker
from ..core.systems import system_from_config


def derive_gaps(times, step=None):
    """
    Find the gaps in the recorded times: a spacing above 1.5 times the median one.

    The entries have the monitor's layout.  Given ``step`` (sim mode, times are
    steps * step): ``from_step``..``to_step`` the steps between the recorded
    samples either side (none of them on record), ``t_from``/``t_to`` their times.
    Without (wall mode): ``t_from``/``t_to`` the recorded samples either side, the
    steps None.
    """
    times = np.asarray(times, dtype=float)
    if len(times) < 3:
        return []
    diffs = np.diff(times)
    spacing = float(np.median(diffs))
    gaps = []
    for i in np.flatnonzero(diffs > 1.5 * spacing).tolist():
        if step:
            first = int(round(times[i] / step)) + 1
            last = int(round(times[i + 1] / step)) - 1
            gaps.append({'from_step': first, 'to_step': last, 't_from': first * step,
                         't_to': last * step})
        else:
            gaps.append({'from_step': None, 'to_step': None, 't_from': float(times[i]),
                         't_to': float(times[i + 1])})
    return gaps


def recompute_summary(directory):
    """
    Rebuild the run's summary from ``run.json`` and ``trajectory.csv``.

    ``complete`` is True only when summary.json is there, readable, says
    ``complete: true`` (a summary from before that field: its status is
    'completed') and, when it has ``rows_written``, trajectory.csv holds that many
    rows.  ``gaps``: summary.json's, else derived from the recorded times
    (:func:`derive_gaps`).  ``summary_error``: why summary.json could not be read.
    """
    cfg = read_config(directory)
    system = system_from_config(cfg)
    _, data = read_trajectory(directory)
    if data.size == 0:
        raise ValueError(f'{directory}: trajectory.csv holds no rows')
    rows = len(data)
    members = int(data[:, 1].max()) + 1
    # One sort by (t, member), then whole groups: a group cut short is left
    # out, not guessed.
    data = data[np.lexsort((data[:, 1], data[:, 0]))]
    times, start, count = np.unique(data[:, 0], return_index=True, return_counts=True)
    initial = np.reshape(cfg['initial_state'], (-1, system.dim))[:members]
    window = cfg.get('fit_window') or (0.5 * cfg['duration'], cfg['duration'])
    tracker = ConvergenceTracker(system, initial, window)
    for t, i, c in zip(times, start, count):
        if c == members:
            tracker.update(float(t), data[i:i + c, 2:])
    summary, error = read_summary(directory)
    complete = False
    if summary is not None:
        said = summary.get('complete')
        if said is None:
            said = str(summary.get('status', '')).startswith('completed')
        complete = said is True
        if 'rows_written' in summary and summary['rows_written'] != rows:
            complete = False
    out = {'run': cfg['run'], 'system': cfg['system'], 'step': cfg['step'],
           'duration_planned': cfg['duration'], 'recorded_members': members,
           'complete': complete}
    out.update(tracker.summary())
    out['rows'] = rows
    if summary is not None and 'rows_written' in summary:
        out['rows_written'] = summary['rows_written']
    if summary is not None and isinstance(summary.get('gaps'), list):
        out['gaps'] = summary['gaps']
    else:
        sim = cfg.get('mode', 'sim') == 'sim'
        out['gaps'] = derive_gaps(times, float(cfg['step']) if sim else None)
    if error is not None:
        out['summary_error'] = error
    return out


def replay(directory, png=None):
    """Re-plot and re-summarize a monitor record folder or a rosbag2 bag of a run."""
    from .bag import is_bag, replay_bag
    if is_bag(directory):
        return replay_bag(directory, png)
    from ..plots import plot_run
    summary = recompute_summary(directory)
    png = png or os.path.join(directory, 'replay.png')
    try:
        plot_run(directory, png, title=f"replay of run {summary['run']}")
    except OSError as exc:
        # The figure cannot be written (a record folder on a full disk): the
        # summary still stands; no half-written PNG is left behind.
        try:
            os.unlink(png)
        except OSError:
            pass
        summary['figure'] = None
        summary['figure_error'] = f'{png}: {exc}'
        return summary
    summary['figure'] = png
    return summary
