"""Experiments through the node graph (sim mode): the ``engine='ros'`` side of the CLI."""
from __future__ import annotations

import tempfile

import numpy as np

from ..core import theory
from .runner import GraphSession


def graph_params(alpha, delay, initial_state, *, step=1e-3, duration=20.0, history='iota+',
                 system='planar', n=2, order='consistent', out_dir=None, record_every=1,
                 fit_window=()):
    """The ``{node: {parameter: value}}`` of one sim-mode run."""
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


def basin_boundary_ros(alpha, delay, *, step=1e-3, history='iota+', duration=None,
                       eps=0.01, executor='events', progress=False):
    """The basin boundary coefficient c (z* = c r^2) through the graph.

    As in the reference experiment: one member from (1, 0, z0) with z0 far
    above the boundary keeps sign(z) > 0, so the (x, y) dynamics do not see z
    and c = z0 - z(T).  A second run carries two members at c (1 -+ eps) and
    checks that the first converges and the second does not.
    """
    first = theory.predicted_basin_coefficient(alpha, delay)
    z0 = 4.0 * (first if np.isfinite(first) and first > 0 else alpha)
    rate = 2.0 * (1.0 - delay - alpha ** 2 * delay) / theory.kappa(alpha, delay)
    if duration is None:
        # r^2 ~ exp(-rate t): stop when it is 1e-12 of c, far below the digits asked for.
        duration = min(60.0, max(10.0, np.log(1e12) / max(rate, 1e-3)))
    with tempfile.TemporaryDirectory(prefix='delaystab_basin_') as tmp, \
            GraphSession(graph_params(alpha, delay, [1.0, 0.0, z0], step=step,
                                      duration=duration, history=history, out_dir=tmp,
                                      record_every=1000), executor=executor) as session:
        run = session.run(progress=progress)
        z_end = run.summary['z_final']
        c = z0 - z_end
        lo, hi = c * (1 - eps), c * (1 + eps)
        # The same graph again, over the plant's reset service.
        check = session.run({'plant': {'initial_state': [1.0, 0.0, lo, 1.0, 0.0, hi]}},
                            progress=progress)
    conv = check.summary['converged']
    return {
        'alpha': float(alpha), 'delay': float(delay), 'history': history,
        'boundary_coefficient': float(c),
        'first_order_coefficient': float(first),
        'undelayed_coefficient': float(theory.undelayed_basin_coefficient(alpha)),
        'engine': 'ros', 'step': float(step), 'duration': float(duration),
        'z_kept_sign': bool(z_end > 0 and run.summary['switches'] == 0),
        'bracket': [float(lo), float(hi)],
        'lo_converged': bool(conv[0]), 'hi_converged': bool(conv[1]),
        'verified': bool(conv[0] and not conv[1]),
        'exceeds_first_order': bool(c > first),
        'exceeds_undelayed': bool(c > theory.undelayed_basin_coefficient(alpha)),
        'wall_time': float(run.wall_time + check.wall_time),
    }


def compare_with_reference(directory, summary, alpha, history='iota+', order='consistent'):
    """The reference engine's prediction at the measured mean effective delay, beside a run.

    Returns the basin verdict, final z and rate of both, and the largest
    deviation of z(t) relative to max |z| of the reference (planar runs).
    """
    from ..core.dde import solve_dde
    from ..core.convergence import ConvergenceTracker
    from ..core.systems import system_from_config
    from ..record.replay import read_run_config
    from .runner import read_trajectory
    cfg = read_run_config(directory)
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
