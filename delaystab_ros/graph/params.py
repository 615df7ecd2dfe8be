"""The parameters of one graph run, and a wall-mode run beside the reference engine."""
from __future__ import annotations

import tempfile

import numpy as np


def graph_params(alpha, delay, initial_state, *, step=1e-3, duration=20.0, history='iota+',
                 system='planar', n=2, order='consistent', out_dir=None, record_every=1,
                 fit_window=()):
    """Return the ``{node: {parameter: value}}`` of one sim-mode run."""
    max_delay = max(1.0, float(delay))
    return {
        'plant': {'system': system, 'n': n, 'initial_state': [float(v) for v in
                                                              np.ravel(initial_state)],
                  'step': float(step), 'duration': float(duration)},
        'controller': {'alpha': float(alpha), 'order': order},
        'delay_relay': {'delay': float(delay), 'max_delay': max_delay, 'history': history,
                        'alpha': float(alpha), 'order': order},
        'monitor': {'out_dir': out_dir or tempfile.mkdtemp(prefix='delaystab_'),
                    'record_every': int(record_every),
                    'fit_window': [float(v) for v in fit_window]},
    }


def compare_with_reference(directory, summary, alpha, history='iota+', order='consistent'):
    """
    Return the reference engine's prediction at the measured mean effective delay, beside a run.

    Returns the basin verdict, final z and rate of both, and the largest
    deviation of z(t) relative to max |z| of the reference (planar runs).
    """
    from ..core.dde import solve_dde
    from ..core.convergence import ConvergenceTracker
    from ..core.systems import system_from_config
    from ..record.folder import read_config
    from .runner import read_trajectory
    cfg = read_config(directory)
    system = system_from_config(cfg)
    t, y = read_trajectory(directory, 0)
    delay = float(summary['carried_delay']['mean'])
    p = np.reshape(cfg['initial_state'], (-1, system.dim))[:1]
    ref = solve_dde(system, alpha, delay, p, float(t[-1]), history=history, order=order,
                    t_eval=t)
    y_ref = ref.y[0].T
    window = (0.5 * t[-1], t[-1])
    tracker = ConvergenceTracker(system, p, window)
    for ti, yi in zip(t, y_ref):
        tracker.update(float(ti), yi[None, :])
    ref_summary = tracker.summary()
    n = system.n_x
    z_dev = np.max(np.abs(y[:, n:] - y_ref[:, n:]))
    z_scale = np.max(np.abs(y_ref[:, n:]))
    return {
        'measured_mean_delay': delay,
        'reference_converged': bool(ref_summary['converged']),
        'graph_converged': bool(summary['converged'] if summary['batch'] == 1
                                else summary['converged'][0]),
        'reference_final_z': ref_summary.get('z_final'),
        'graph_final_z': summary.get('z_final'),
        'reference_rate': ref_summary['rate'],
        'graph_rate': summary['rate'],
        'max_z_deviation': float(z_dev),
        'max_z_deviation_relative': float(z_dev / z_scale) if z_scale > 0 else None,
    }
