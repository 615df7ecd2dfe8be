"""
Measuring a run: decay rates fitted on a window, as the monitor fits them.

Rates are least-squares slopes of log ||state|| over every sample in the
window, as the monitor fits them.  Convergence is the package's one rule,
:func:`delaystab_ros.core.convergence.converged`, called directly.
"""
from __future__ import annotations

import numpy as np


def fit_rates(t, norms, window):
    """
    Minus the least-squares slope of log ||state|| on lo <= t <= hi, per member.

    ``norms`` has shape (batch, n_points).  Returns (rates, rms) of shape
    (batch,), NaN where fewer than two finite points fall in the window.
    """
    t = np.asarray(t, dtype=float)
    norms = np.atleast_2d(np.asarray(norms, dtype=float))
    lo, hi = map(float, window)
    sel = (t >= lo) & (t <= hi)
    rates = np.full(norms.shape[0], np.nan)
    rms = np.full(norms.shape[0], np.nan)
    tw = t[sel]
    with np.errstate(divide='ignore', invalid='ignore'):
        logn = np.log(np.maximum(norms[:, sel], 1e-300))
    for b in range(norms.shape[0]):
        ok = np.isfinite(logn[b])
        if ok.sum() >= 2:
            slope, icept = np.polyfit(tw[ok], logn[b, ok], 1)
            rates[b] = -slope
            rms[b] = float(np.sqrt(np.mean((logn[b, ok] - (slope * tw[ok] + icept)) ** 2)))
    return rates, rms


def fit_rate(t, norms, window):
    """:func:`fit_rates` for one member: (rate, rms)."""
    r, s = fit_rates(t, np.atleast_2d(norms), window)
    return float(r[0]), float(s[0])
