"""Switching statistics: the states at the control switches of a recorded run."""
from __future__ import annotations

import numpy as np


def switch_states(t, traj, switch_t, shift):
    """
    States of one member at the control switches ``switch_t + shift``.

    The monitor logs the state time at which z changed sign; the control
    sees it ``shift`` (the effective delay) later, and the state there is a
    turning point of z (dz/dt changes sign with the control).  A chord across
    that kink would cut the peak off, so the state is extrapolated from the
    LEFT only: a quadratic through the last three samples at or before the
    switch (exact if the switch time is a sample).  Returns (times, states)
    for the switches that fall inside the record.
    """
    t = np.asarray(t, dtype=float)
    traj = np.asarray(traj, dtype=float)
    ts = np.asarray(switch_t, dtype=float) + shift
    ts = ts[(ts >= t[0]) & (ts <= t[-1])]
    out = np.empty((ts.size, traj.shape[1]))
    for k, tk in enumerate(ts):
        i = int(np.searchsorted(t, tk, side='right')) - 1
        if t[i] == tk or i < 2:
            out[k] = traj[i] if t[i] == tk else np.array(
                [np.interp(tk, t, traj[:, j]) for j in range(traj.shape[1])])
            continue
        t0, t1, t2 = t[i - 2], t[i - 1], t[i]
        l0 = (tk - t1) * (tk - t2) / ((t0 - t1) * (t0 - t2))
        l1 = (tk - t0) * (tk - t2) / ((t1 - t0) * (t1 - t2))
        l2 = (tk - t0) * (tk - t1) / ((t2 - t0) * (t2 - t1))
        out[k] = l0 * traj[i - 2] + l1 * traj[i - 1] + l2 * traj[i]
    return ts, out


def band_at_switches(system, alpha, delay, initial_states, T, *, history='iota', eps=1e-7,
                     **options):
    """
    Y at every control switch of the reference engine beside the first-order band.

    The reference engine locates every zero t0 of every entry k of Y; the
    control switches at t0 + tau.  There the first-order construction
    (:func:`core.theory.switching_band`) predicts Y_k = tau [u_S(x), x]_k,
    with S the pattern in force just before (the sign of Y at t0 - eps).

    Returns
    -------
    dict with ``entry``, ``member``, ``t_switch``, ``actual`` (Y_k at the
    switch), ``predicted`` (the band) per switch, and ``relative_deviation``
    |actual - predicted| / |predicted| with its median and the fraction of
    switches within 10 %, over all switches and over the ``isolated`` ones (no
    other switch of the control in the tau before, the construction's premise).

    """
    from ..core import theory
    from ..core.engines import Problem, simulate
    P = np.atleast_2d(np.asarray(initial_states, dtype=float))
    first = simulate(Problem(system, P, alpha, delay, T, history=history,
                             options=dict(record_every=10 ** 9, **options)), 'reference')
    rows = []
    for m, (zt, ze) in enumerate(zip(first.raw.zero_times, first.raw.zero_entries)):
        keep = (zt > eps) & (zt + delay < T)
        rows += [(m, float(t0), int(k)) for t0, k in zip(zt[keep], ze[keep])]
    if not rows:
        return {'count': 0}
    member = np.array([r[0] for r in rows])
    t0 = np.array([r[1] for r in rows])
    entry = np.array([r[2] for r in rows])
    actual = np.empty(len(rows))
    predicted = np.empty(len(rows))
    for m in np.unique(member):
        sel = np.flatnonzero(member == m)
        times = np.concatenate([t0[sel] - eps, t0[sel] + delay])
        order = np.argsort(times)
        res = simulate(Problem(system, P[m], alpha, delay, T, history=history,
                               t_eval=times[order], options=options), 'reference')
        states = np.empty((times.size, system.dim))
        states[order] = res.y[0].T
        before, at = states[:sel.size], states[sel.size:]
        signs = np.where(system.y_part(before) < 0, -1.0, 1.0)
        band = theory.switching_band(system, at, signs, alpha, delay)
        actual[sel] = system.y_part(at)[np.arange(sel.size), entry[sel]]
        predicted[sel] = band[np.arange(sel.size), entry[sel]]
    with np.errstate(divide='ignore', invalid='ignore'):
        dev = np.abs(actual - predicted) / np.abs(predicted)
    # The construction assumes u = u_S over the last tau: true unless another
    # entry switched the control in (t_s - tau, t_s) (never for one entry of Y).
    t_switch = t0 + delay
    isolated = np.array([not np.any((member == member[i]) & (t_switch < t_switch[i])
                                    & (t_switch > t_switch[i] - delay))
                         for i in range(len(rows))])
    return {'count': len(rows), 'member': member.tolist(), 'entry': entry.tolist(),
            't_switch': t_switch.tolist(), 'actual': actual.tolist(),
            'predicted': predicted.tolist(), 'relative_deviation': dev.tolist(),
            'isolated': isolated.tolist(), 'isolated_count': int(isolated.sum()),
            'median_relative_deviation': float(np.nanmedian(dev)),
            'median_relative_deviation_isolated': float(np.nanmedian(dev[isolated]))
            if isolated.any() else None,
            'median_relative_deviation_not_isolated': float(np.nanmedian(dev[~isolated]))
            if (~isolated).any() else None,
            'within_10_percent': float(np.mean(dev <= 0.1))}
