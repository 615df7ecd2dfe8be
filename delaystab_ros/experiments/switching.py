"""Switching statistics: the states at the control switches of a recorded run."""
from __future__ import annotations

import numpy as np


def switch_states(t, traj, switch_t, shift):
    """States of one member at the control switches ``switch_t + shift``.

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
