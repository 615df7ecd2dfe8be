"""Ensemble experiments through the node graph and the reference engine.

Three sweeps, each callable from Python and from the command line
(``delaystab rate``, ``delaystab heatmap``, ``delaystab basin-sweep``), each
returning a dict of plain JSON numbers, booleans and lists, and optionally
writing a PNG:

* :func:`rate` -- the measured decay rate of ||T_t(phi)|| for one
  (alpha, tau), fitted on a window, beside the Lambert-W rate rho_tau of
  Theorem IV.1 and rho_0 (ERRATA 8: side by side, never one in place of the
  other).  :func:`rate_grid` is the same over an (alpha, tau) grid (Figure
  exponential_contour).
* :func:`heatmap` -- log ||y(T)|| of the so(3) example of Section VI-A over
  an (alpha, tau) grid (Figure so_3_heatmap), in the consistent or the
  printed order of eq:so3_control or both (ERRATA 7).
* :func:`basin_sweep` -- the basin-boundary coefficient C (|z0| = C r0^2) of
  R^{iota+}_{alpha,tau} against tau (Figures convergence_boundary,
  more_boundaries), beside the first-order (ERRATA 3), dominant-mode and
  undelayed (ERRATA 1) coefficients.

Engines
-------
``'reference'`` is the continuous DDE engine (:func:`core.dde.solve_dde`);
``'ros'`` is the whole node graph in sim mode (:func:`runner.run_graph`),
which computes the sampled-data twin with a zero-order hold of step ``step``.

Through the graph an ensemble costs about as much as one member (one
JointState carries the whole batch), so every sweep puts what it can into one
run: initial states are plant batch members, gains are the controller's
per-member ``alphas``.  The relay has ONE delay (one link: a message carries
one stamp, the time its samples were taken), so a tau sweep is successive
runs of ONE graph (:func:`graph_sessions`): the delay is set on the relay and
the plant is reset over its service, without building the graph again.  The
relay also builds the iota slopes of the pre-history with ONE
alpha: an alpha ensemble with an iota history would give every member whose
alpha differs from the relay's a history that is not its own iota.  Alpha
ensembles through the graph therefore use the ``'constant'`` history (which
does not depend on alpha); the reference engine is run with the same history
when the two are compared.

Convergence is decided for both engines by the monitor's rule
(:class:`core.record.ConvergenceTracker`): ||x(T)|| <= 0.01 ||x(0)|| and
||Y(T)|| <= 100 ||x(T)||^2 (+ 1e-14 max ||state||), relative to r^2 because z
scales like r^2.  Rates are least-squares slopes of log ||state|| over every
sample in the window, as the monitor fits them.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from ..core import theory
from ..record.jsonfile import to_jsonable
from ..core.systems import planar, so3, so3_to_state
from ..graph.ensembles import DEFAULT_STEP, GraphRun, graph_sessions, run_ensemble

ENGINES = ('ros', 'reference')
SO3_X = (0.2, 1.1, 1.1)
SO3_Y = (3.0, -0.2, 0.1)
X_TOL, Y_FACTOR = 1e-2, 100.0      # the monitor's convergence rule (core.record)

__all__ = ['rate', 'rate_grid', 'heatmap', 'basin_sweep', 'basin_bracket_ros',
           'run_ensemble', 'GraphRun', 'fit_rate', 'fit_rates', 'monitor_converged',
           'switch_states', 'add_subcommands', 'ENGINES']


# --------------------------------------------------------------------------
# Small shared pieces
# --------------------------------------------------------------------------

def _check_engine(engine):
    if engine not in ENGINES:
        raise ValueError(f'engine must be one of {ENGINES}, got {engine!r}')
    return engine


def fit_rates(t, norms, window):
    """Minus the least-squares slope of log ||state|| on lo <= t <= hi, per member.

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


def monitor_converged(system, initial, final, max_norm=None):
    """The monitor's convergence rule for a batch (see the module docstring)."""
    initial = np.atleast_2d(np.asarray(initial, dtype=float))
    final = np.atleast_2d(np.asarray(final, dtype=float))
    x = np.linalg.norm(system.x_part(final), axis=-1)
    Y = np.linalg.norm(system.y_part(final), axis=-1)
    x0 = np.linalg.norm(system.x_part(initial), axis=-1)
    scale = system.norm(initial) if max_norm is None else np.asarray(max_norm, dtype=float)
    scale = np.maximum(np.maximum(scale, system.norm(final)), 1e-300)
    with np.errstate(invalid='ignore'):
        return (x <= X_TOL * x0) & (Y <= Y_FACTOR * x * x + 1e-14 * scale)


def _ref_options(delay, max_step=None):
    """solve_dde options: the engine's default grid, or a coarser one (h <= max_step)."""
    if max_step is None or delay <= 0:
        return {}
    return {'steps_per_delay': max(1, int(math.ceil(float(delay) / float(max_step) - 1e-9)))}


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


# --------------------------------------------------------------------------
# Convergence rate
# --------------------------------------------------------------------------

def rate(alpha=0.5, delay=0.1, initial=(1.0, 0.0, 0.25), history='iota+', window=(5.0, 20.0),
         engine='ros', step=DEFAULT_STEP, png=None, max_step=None, n_points=None,
         trajectory=False) -> dict:
    """Measured decay rate of ||T_t(phi)|| on ``window`` beside rho_tau and rho_0.

    ``engine='ros'``: one graph run to t = window[1] with the monitor's
    ``fit_window`` = window (its fit over every step in the window).
    ``engine='reference'``: the continuous DDE on a grid of spacing 0.01
    (or ``n_points`` points), fitted the same way.  ``trajectory=True`` adds
    ``t`` and ``norm`` (||state|| every 0.01 s) to the result.

    Returns
    -------
    dict with rate, fit_rms, converged (the monitor's rule), final_state,
    final_norm, n_switches, rho_delay (Lambert W, theory.rho_delay), rho_0,
    speedup_measured (rate > rho_0), speedup_spectral (rho_delay > rho_0),
    engine, step (h for 'ros', the engine's step for 'reference'),
    effective_delay, alpha, delay, initial, window, history, wall_time.
    """
    _check_engine(engine)
    sysobj = planar()
    alpha, delay = float(alpha), float(delay)
    p = np.asarray(initial, dtype=float).reshape(3)
    t0, t1 = map(float, window)
    wall0 = time.perf_counter()
    if engine == 'ros':
        run = run_ensemble([p], delay=delay, alpha=alpha, step=step, duration=t1,
                           history=history, fit_window=(t0, t1), record_members=1,
                           record_every=max(1, int(round(0.01 / step))),
                           read=png is not None or trajectory)
        s = run.summary
        r = s['rate'][0]
        out = dict(rate=float('nan') if r is None else float(r), fit_rms=None,
                   converged=bool(s['converged'][0]), final_state=list(s['final_state'][0]),
                   final_norm=float(s['final_norm'][0]), n_switches=int(s['switches'][0]),
                   step=float(step), effective_delay=run.effective_delay)
        t = run.t
        norms = None if run.trajectories is None else np.linalg.norm(run.trajectories[0], axis=-1)
    else:
        from ..core.dde import solve_dde
        n = int(n_points) if n_points else int(round(t1 / 0.01)) + 1
        t = np.linspace(0.0, t1, n)
        res = solve_dde(sysobj, alpha, delay, p[None], t1, history=history, t_eval=t,
                        **_ref_options(delay, max_step))
        norms = np.linalg.norm(res.y[0], axis=0)
        rr, rms = fit_rate(t, norms, (t0, t1))
        fs = res.final_state[0]
        out = dict(rate=rr, fit_rms=rms,
                   converged=bool(monitor_converged(sysobj, p, fs, norms.max())[0]),
                   final_state=fs.tolist(), final_norm=float(np.linalg.norm(fs)),
                   n_switches=int(len(res.switch_times[0])),
                   step=None if res.step is None else float(res.step), effective_delay=delay)
    rho = float(theory.rho_delay(alpha, delay))
    rho0 = float(theory.rho_0(alpha))
    out.update(alpha=alpha, delay=delay, initial=p.tolist(), window=[t0, t1], history=history,
               engine=engine, rho_delay=rho, rho_0=rho0,
               speedup_measured=bool(out['rate'] > rho0),
               speedup_spectral=bool(rho > rho0),
               wall_time=time.perf_counter() - wall0)
    if png is not None and norms is not None:
        _plot_rate(t, norms, out, png)
        out['png'] = png
    if trajectory and norms is not None:
        out['t'], out['norm'] = np.asarray(t).tolist(), np.asarray(norms).tolist()
    return to_jsonable(out)


def _plot_rate(t, norms, out, png):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.semilogy(t, norms, label=f"{out['engine']}: ||state||")
    t0, t1 = out['window']
    sel = (t >= t0) & (t <= t1)
    if sel.any() and math.isfinite(out['rate']):
        k = np.argmax(sel)
        ax.semilogy(t[sel], norms[k] * np.exp(-out['rate'] * (t[sel] - t[k])), 'k--',
                    label=f"fit on [{t0:g}, {t1:g}]: rate {out['rate']:.4f}")
        ax.semilogy(t[sel], norms[k] * np.exp(-out['rho_delay'] * (t[sel] - t[k])), ':',
                    color='C3', label=f"rho_tau (Lambert W) {out['rho_delay']:.4f}")
    ax.set_xlabel('t [s]')
    ax.set_ylabel('||state||')
    ax.set_title(f"alpha = {out['alpha']:g}, tau = {out['delay']:g}, from {out['initial']}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def rate_grid(alphas, delays, initial=(1.0, 0.0, 0.25), window=(5.0, 20.0), *,
              history='iota+', engine='reference', step=DEFAULT_STEP, max_step=None,
              dt=0.02) -> dict:
    """Measured rates over an (alpha, tau) grid: one run per tau, alphas as an ensemble.

    Reference engine: one solve_dde call per tau with per-member alpha
    (any history).  Graph: one run per tau with the controller's ``alphas``
    (history 'constant' unless all alphas are equal, see the module
    docstring).  Returns rate[tau][alpha], converged[tau][alpha],
    rho_delay[tau][alpha] and the grids.
    """
    _check_engine(engine)
    sysobj = planar()
    alphas = np.asarray(alphas, dtype=float).ravel()
    delays = np.asarray(delays, dtype=float).ravel()
    p = np.asarray(initial, dtype=float).reshape(3)
    P = np.tile(p, (alphas.size, 1))
    t0, t1 = map(float, window)
    R = np.full((delays.size, alphas.size), np.nan)
    C = np.zeros((delays.size, alphas.size), dtype=bool)
    wall0 = time.perf_counter()
    with graph_sessions():  # one graph for every tau (reset service)
        for i, tau in enumerate(delays):
            if engine == 'ros':
                run = run_ensemble(P, delay=tau, alpha=float(alphas[0]), alphas=alphas, step=step,
                                   duration=t1, history=history, fit_window=(t0, t1), read=False,
                                   record_members=1, record_every=1000)
                R[i] = [np.nan if v is None else v for v in run.summary['rate']]
                C[i] = run.summary['converged']
            else:
                from ..core.dde import solve_dde
                t = np.linspace(0.0, t1, int(round(t1 / dt)) + 1)
                res = solve_dde(sysobj, alphas, tau, P, t1, history=history, t_eval=t,
                                **_ref_options(tau, max_step))
                norms = np.linalg.norm(res.y, axis=1)
                R[i] = fit_rates(t, norms, (t0, t1))[0]
                C[i] = monitor_converged(sysobj, P, res.final_state, norms.max(axis=1))
    rho = theory.rho_delay(alphas[None, :], delays[:, None])
    return to_jsonable(dict(alphas=alphas, delays=delays, initial=p, window=[t0, t1],
                          history=history, engine=engine, rate=R, converged=C, rho_delay=rho,
                          step=step if engine == 'ros' else None,
                          wall_time=time.perf_counter() - wall0))


# --------------------------------------------------------------------------
# so(3) heatmap
# --------------------------------------------------------------------------

def heatmap(alphas, delays, T=20.0, order='consistent', engine='reference', *,
            history='constant', step=DEFAULT_STEP, x=SO3_X, y=SO3_Y, png=None,
            max_step=None) -> dict:
    """log ||y(T)|| of the so(3) example over (alpha, tau) (Figure so_3_heatmap).

    Parameters
    ----------
    alphas, delays : sequences
        The grid; alphas are ensemble members of one run per delay.
    order : {'consistent', 'printed', 'both'}
        Law order (ERRATA 7).  'both' runs the two orders as ONE ensemble:
        the printed law with gain alpha is the consistent law with gain
        -alpha (core.feedback.law_gain), so members
        [alphas, -alphas] give both heatmaps from one run per delay.
    engine : {'reference', 'ros'}
        'reference' at tau = 0 uses the sampled twin with ``step`` (the
        reference engine has no tau = 0 solver for so(3)); the cells it
        computed are listed in ``sampled_cells_delays``.
    history : str
        'constant' by default for both engines: through the graph the alphas
        are one ensemble, and the relay's iota slopes use a single alpha
        (see the module docstring), so only 'constant' gives every member its
        own history; the reference engine uses the same history so that the
        two heatmaps are the same experiment.  'iota' is accepted by the
        reference engine only.

    Returns
    -------
    dict with alphas, delays, T, engine, history, step, orders, and per order
    ``log_norm_y[order]`` (rows = delays, columns = alphas), ``converged``
    (the monitor's rule), plus ``stats[order]``: min over alpha at tau = 0,
    min over tau > 0 with its (alpha, tau), number of cells with
    log||y(T)|| below the tau = 0 minimum, number of converged cells at
    tau = 0 and at tau > 0.
    """
    _check_engine(engine)
    if order not in ('consistent', 'printed', 'both'):
        raise ValueError(f"order must be 'consistent', 'printed' or 'both', got {order!r}")
    alphas = np.asarray(alphas, dtype=float).ravel()
    delays = np.asarray(delays, dtype=float).ravel()
    if engine == 'ros' and history != 'constant' and alphas.size > 1:
        raise ValueError("through the graph an alpha ensemble needs history 'constant' "
                         "(the relay's iota slopes use one alpha)")
    sysobj = so3()
    st = so3_to_state(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    orders = ('consistent', 'printed') if order == 'both' else (order,)
    if order == 'both':
        gains = np.concatenate([alphas, -alphas])
        run_order = 'consistent'
    else:
        gains = alphas
        run_order = order
    P = np.tile(st, (gains.size, 1))
    L = np.full((delays.size, gains.size), np.nan)
    conv = np.zeros((delays.size, gains.size), dtype=bool)
    sampled_delays = []
    wall0 = time.perf_counter()
    with graph_sessions():  # one graph for every tau (reset service)
        for i, tau in enumerate(delays):
            if engine == 'ros':
                run = run_ensemble(P, delay=tau, alpha=float(gains[0]), alphas=gains, step=step,
                                   duration=T, system='so3', history=history, order=run_order,
                                   read=False, record_members=1, record_every=1000)
                Y = np.asarray(run.summary['Y_final'], dtype=float)
                fs = np.asarray(run.summary['final_state'], dtype=float)
                conv[i] = run.summary['converged']
            elif tau == 0.0:
                from ..core.sampled import simulate_sampled
                res = simulate_sampled(sysobj, gains, 0.0, P, T, step, history=history,
                                       order=run_order, record_every=10 ** 9)
                fs = res.final_state
                Y = sysobj.y_part(fs)
                conv[i] = monitor_converged(sysobj, P, fs)
                sampled_delays.append(float(tau))
            else:
                from ..core.dde import solve_dde
                res = solve_dde(sysobj, gains, tau, P, T, history=history, order=run_order,
                                record_every=10 ** 9, **_ref_options(tau, max_step))
                fs = res.final_state
                Y = sysobj.y_part(fs)
                conv[i] = monitor_converged(sysobj, P, fs)
            with np.errstate(divide='ignore'):
                L[i] = np.log(np.linalg.norm(Y, axis=-1))
    out = dict(alphas=alphas, delays=delays, T=float(T), engine=engine, history=history,
               step=float(step) if (engine == 'ros' or sampled_delays) else None,
               x=list(x), y=list(y), orders=list(orders), sampled_cells_delays=sampled_delays,
               log_norm_y={}, converged={}, stats={})
    n = alphas.size
    for k, o in enumerate(orders):
        Lk = L[:, k * n:(k + 1) * n]
        Ck = conv[:, k * n:(k + 1) * n]
        out['log_norm_y'][o] = Lk
        out['converged'][o] = Ck
        out['stats'][o] = _heatmap_stats(alphas, delays, Lk, Ck)
    out['wall_time'] = time.perf_counter() - wall0
    if png is not None:
        plot_heatmap(out, png)
        out['png'] = png
    return to_jsonable(out)


def _heatmap_stats(alphas, delays, L, C):
    zero = delays == 0
    pos = delays > 0
    s = {}
    s['min_at_tau0'] = float(np.nanmin(L[zero])) if zero.any() else None
    if pos.any():
        Lp = np.where(np.isfinite(L[pos]), L[pos], np.inf)
        i, j = np.unravel_index(np.argmin(Lp), Lp.shape)
        s['min_positive_tau'] = float(Lp[i, j])
        s['argmin_positive_tau'] = {'alpha': float(alphas[j]), 'delay': float(delays[pos][i])}
        if s['min_at_tau0'] is not None:
            s['cells_below_tau0_min'] = int(np.sum(L[pos] < s['min_at_tau0']))
    s['converged_cells_tau0'] = int(C[zero].sum()) if zero.any() else None
    s['converged_cells_positive_tau'] = int(C[pos].sum()) if pos.any() else 0
    s['cells_positive_tau'] = int(pos.sum() * alphas.size)
    return s


def plot_heatmap(out, png, extra_title=''):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm
    orders = out['orders']
    fig, axes = plt.subplots(1, len(orders), figsize=(6.2 * len(orders), 4.8), squeeze=False)
    alphas = np.asarray(out['alphas'], dtype=float)
    delays = np.asarray(out['delays'], dtype=float)
    for ax, o in zip(axes[0], orders):
        L = np.asarray(out['log_norm_y'][o], dtype=float)
        vmin, vmax = min(-6.0, np.nanmin(L)), max(3.0, np.nanmax(L))
        norm = TwoSlopeNorm(vcenter=float(np.log(np.linalg.norm(out['y']))), vmin=vmin,
                            vmax=vmax)
        im = ax.pcolormesh(_edges(alphas), _edges(delays), L, cmap='RdBu_r', norm=norm,
                           shading='flat')
        C = np.asarray(out['converged'][o], dtype=bool)
        if C.any():
            jj, ii = np.nonzero(C.T)
            ax.plot(alphas[jj], delays[ii], 'k*', ms=5, label='converged (monitor rule)')
            ax.legend(fontsize=7, loc='upper right')
        fig.colorbar(im, ax=ax, label=f"log ||y({out['T']:g})||")
        ax.set_xlabel('alpha')
        ax.set_ylabel('tau')
        ax.set_title(f"so(3), order {o}, {out['engine']}, history {out['history']}{extra_title}",
                     fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def _edges(v):
    v = np.asarray(v, dtype=float)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


# --------------------------------------------------------------------------
# Basin boundary sweeps
# --------------------------------------------------------------------------

def _basin_duration(alpha, delay, tail=1e-7, t_min=6.0, t_max=40.0):
    """T with r(T)^2 = tail: r decays at rho_tau while z keeps its sign (linear DDE)."""
    rho = float(theory.rho_delay(alpha, delay))
    if not rho > 0:
        return t_max
    return float(min(t_max, max(t_min, math.log(1.0 / tail) / (2.0 * rho))))


def basin_bracket_ros(alpha, delay, *, step=DEFAULT_STEP, history='iota+', members=41,
                      span=(0.8, 1.3), duration=None, refine=True, max_widen=3) -> dict:
    """Basin-boundary coefficient through the graph by ensemble bisection.

    Run 1: members (1, 0, z0_i), z0_i spread evenly over
    span x (dominant-mode estimate); the boundary lies between the last
    converging and the first non-converging member (the monitor's rule).
    Run 2 (``refine``): the same number of members spread over that bracket.
    ``boundary_coefficient`` is the midpoint of the final bracket.

    Each non-converging member above the boundary never switches and keeps
    z > 0, so z0 - z(T) is a direct estimate of the coefficient as well
    (``boundary_direct``: median over those members of the last run).

    ``duration`` (default: r(T)^2 = 1e-7 at the Lambert-W rate) makes the
    misclassification width of the monitor's rule, 100 r(T)^2, small against
    the member spacing.
    """
    alpha, delay = float(alpha), float(delay)
    guess = float(theory.dominant_mode_coefficient(alpha, delay))
    if not math.isfinite(guess):
        guess = float(theory.undelayed_basin_coefficient(alpha))
    T = _basin_duration(alpha, delay) if duration is None else float(duration)
    lo_f, hi_f = map(float, span)
    runs = []
    wall = 0.0
    bracket = None
    with graph_sessions():  # one graph for every tau (reset service)
        for attempt in range(max_widen + 1):
            z0 = np.linspace(lo_f * guess, hi_f * guess, int(members))
            run = _bracket_run(alpha, delay, z0, step, history, T)
            runs.append(run)
            wall += run['wall_time']
            conv = np.asarray(run['converged'])
            if conv[0] and not conv[-1]:
                first_non = int(np.flatnonzero(~conv)[0])     # > 0 since conv[0]
                bracket = [float(z0[first_non - 1]), float(z0[first_non])]
                break
            # widen the span the way the boundary missed it
            if not conv[0]:
                lo_f *= 0.6
            if conv[-1]:
                hi_f *= 1.8
        if bracket is None:
            raise RuntimeError(f'no converging/non-converging pair found for alpha={alpha}, '
                               f'tau={delay} over z0 in [{lo_f * guess}, {hi_f * guess}]')
        coarse = list(bracket)
        if refine:
            z0 = np.linspace(bracket[0], bracket[1], int(members))
            run = _bracket_run(alpha, delay, z0, step, history, T)
            runs.append(run)
            wall += run['wall_time']
            conv = np.asarray(run['converged'])
            first_non = np.flatnonzero(~conv)
            if first_non.size and first_non[0] > 0:
                bracket = [float(z0[first_non[0] - 1]), float(z0[first_non[0]])]
    last = runs[-1]
    direct = np.asarray(last['direct'], dtype=float)
    direct = direct[np.isfinite(direct)]
    # monotone: converged members form a prefix in every run
    monotone = all(bool(np.all(np.diff(np.asarray(r['converged']).astype(int)) <= 0))
                   for r in runs)
    return to_jsonable(dict(
        alpha=alpha, delay=delay, history=history, engine='ros', step=float(step),
        duration=T, members=int(members), runs=len(runs),
        boundary_coefficient=0.5 * (bracket[0] + bracket[1]), bracket=bracket,
        bracket_halfwidth=0.5 * (bracket[1] - bracket[0]), coarse_bracket=coarse,
        boundary_direct=float(np.median(direct)) if direct.size else math.nan,
        boundary_direct_spread=float(np.ptp(direct)) if direct.size else math.nan,
        monotone=monotone,
        first_order_coefficient=float(theory.predicted_basin_coefficient(alpha, delay)),
        dominant_mode_coefficient=guess,
        undelayed_coefficient=float(theory.undelayed_basin_coefficient(alpha)),
        exceeds_undelayed=bool(bracket[0] > alpha / 2.0),
        switch_times_member0=runs[0]['switch_times_member0'],
        z0_member0=runs[0]['z0'][0], wall_time=wall,
        effective_delay=runs[0]['effective_delay']))


def _bracket_run(alpha, delay, z0, step, history, T):
    P = np.stack([np.ones_like(z0), np.zeros_like(z0), z0], axis=1)
    run = run_ensemble(P, delay=delay, alpha=alpha, step=step, duration=T, history=history,
                       record_members=1, record_every=100, read=True)
    s = run.summary
    conv = np.asarray(s['converged'], dtype=bool)
    zf = np.asarray(s['z_final'], dtype=float)
    sw = np.asarray(s['switches'])
    direct = np.where(~conv & (sw == 0) & (zf > 0), z0 - zf, np.nan)
    return dict(z0=z0.tolist(), converged=conv.tolist(), z_final=zf.tolist(),
                switches=sw.tolist(), direct=direct.tolist(), wall_time=run.wall_time,
                switch_times_member0=run.member_switch_times(0).tolist(),
                effective_delay=run.effective_delay)


def basin_sweep(alpha, delays, engine='reference', *, history='iota+', members=41,
                step=DEFAULT_STEP, refine=True, verify=False, png=None, max_step=None) -> dict:
    """Basin-boundary coefficient C(tau) of R^{iota+}_{alpha,tau} against theory.

    ``engine='reference'``: experiments.basin_boundary_coefficient per tau
    (one run far above the boundary: C = z0 - z(T); ``verify`` adds its
    two-member bracket check).  ``engine='ros'``: :func:`basin_bracket_ros`
    per tau (ensemble bisection, two runs per tau).
    """
    _check_engine(engine)
    alpha = float(alpha)
    delays = [float(d) for d in np.ravel(delays)]
    rows = []
    wall0 = time.perf_counter()
    with graph_sessions():  # one graph for every tau (reset service)
        for tau in delays:
            if engine == 'ros':
                r = basin_bracket_ros(alpha, tau, step=step, history=history, members=members,
                                      refine=refine)
            elif tau == 0.0:
                r = dict(boundary_coefficient=alpha / 2.0, verified=True, exact=True)
            else:
                from ..core.experiments import basin_boundary_coefficient
                r = basin_boundary_coefficient(alpha, tau, history=history, verify=verify,
                                               **_ref_options(tau, max_step))
            rows.append(r)
    C = np.array([r['boundary_coefficient'] for r in rows], dtype=float)
    d = np.array(delays)
    out = dict(alpha=alpha, delays=delays, engine=engine, history=history,
               boundary_coefficient=C,
               first_order_coefficient=theory.predicted_basin_coefficient(alpha, d),
               dominant_mode_coefficient=theory.dominant_mode_coefficient(alpha, d),
               undelayed_coefficient=alpha / 2.0,
               exceeds_undelayed=[bool(c > alpha / 2.0) for c in C],
               step=float(step) if engine == 'ros' else None,
               details=rows, wall_time=time.perf_counter() - wall0)
    if engine == 'ros':
        out['bracket'] = [r['bracket'] for r in rows]
        out['boundary_direct'] = [r['boundary_direct'] for r in rows]
    if png is not None:
        _plot_basin_sweep(out, png)
        out['png'] = png
    return to_jsonable(out)


def _plot_basin_sweep(out, png):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    d = np.asarray(out['delays'], dtype=float)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    tt = np.linspace(0, max(d.max(), 0.01), 200)
    a = out['alpha']
    ax.plot(tt, theory.predicted_basin_coefficient(a, tt), 'C1--',
            label='first order a/(2(1-tau-a^2 tau)) (ERRATA 3)')
    ax.plot(tt, theory.dominant_mode_coefficient(a, tt), 'C2:', label='dominant mode')
    ax.axhline(a / 2, color='0.5', lw=0.8, label='undelayed a/2')
    ax.plot(d, out['boundary_coefficient'], 'ko-', label=f"computed ({out['engine']})")
    ax.set_xlabel('tau')
    ax.set_ylabel('C: boundary |z0| = C (x0^2 + y0^2)')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------
# Command line: delaystab rate | heatmap | basin-sweep
# --------------------------------------------------------------------------

def _emit(result, as_json, title):
    result = to_jsonable(result)
    if as_json:
        print(json.dumps(result, indent=1, allow_nan=False))
        return
    print(title)
    for k, v in result.items():
        if isinstance(v, float):
            v = f'{v:.6g}'
        elif isinstance(v, (list, dict)):
            v = json.dumps(v)
            if len(v) > 160:
                v = v[:157] + '...'
        print(f'  {k:<22}  {v}')


def cmd_rate(args):
    result = rate(alpha=args.alpha, delay=args.delay, initial=tuple(args.initial),
                  history=args.history, window=tuple(args.window), engine=args.engine,
                  step=args.step, png=args.png)
    _emit(result, args.json, f'Convergence rate, engine {args.engine}')


def cmd_heatmap(args):
    result = heatmap(args.alphas, args.delays, T=args.T, order=args.order, engine=args.engine,
                     history=args.history, step=args.step, png=args.png)
    if not args.json:
        print(f"so(3) log||y({args.T:g})||, engine {args.engine}, history {args.history}")
        for o in result['orders']:
            print(f'  order {o}:  rows tau = {result["delays"]}, columns alpha = '
                  f'{result["alphas"]}')
            for tau, row in zip(result['delays'], result['log_norm_y'][o]):
                print(f'    tau {tau:<6g} ' + ' '.join(f'{v:7.2f}' for v in row))
            print('    ' + json.dumps(result['stats'][o]))
        return
    _emit(result, True, '')


def cmd_basin_sweep(args):
    result = basin_sweep(args.alpha, args.delays, engine=args.engine, history=args.history,
                         members=args.members, step=args.step, verify=args.verify,
                         png=args.png)
    if not args.json:
        result = {k: v for k, v in result.items() if k != 'details'}
    _emit(result, args.json, f'Basin boundary coefficient vs tau, engine {args.engine}')


def add_subcommands(subparsers):
    """Add ``rate``, ``heatmap`` and ``basin-sweep`` to the ``delaystab`` subparsers.

    Every number is checked as it is parsed, and the graph parameters of
    ``--engine ros`` by the nodes' own specs before anything runs
    (``check`` of each subcommand, called by ``delaystab_ros.cli.main``).
    """
    from .. import cli
    step = cli.node_value('plant', 'step')
    p = subparsers.add_parser('rate', help='measured convergence rate beside rho_tau (Thm IV.1)')
    p.add_argument('--alpha', type=cli.finite, default=0.5)
    p.add_argument('--delay', type=cli.nonnegative, default=0.1)
    p.add_argument('--initial', type=cli.finite, nargs=3, default=[1.0, 0.0, 0.25],
                   metavar=('X', 'Y', 'Z'))
    p.add_argument('--history', default='iota+', choices=('constant', 'iota+', 'iota-'))
    p.add_argument('--window', type=cli.nonnegative, nargs=2, default=[5.0, 20.0],
                   metavar=('T0', 'T1'), help='fit window of log||state||, 0 <= T0 < T1; the '
                                              'run lasts T1')
    p.add_argument('--engine', choices=ENGINES, default='ros')
    p.add_argument('--step', type=step, default=DEFAULT_STEP, help='h for --engine ros')
    p.add_argument('--png', type=cli.out_file, help='write a figure of log||state|| with the fit')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_rate, check=cli.check_rate)

    p = subparsers.add_parser('heatmap', help='so(3) heatmap of log||y(T)|| over (alpha, tau)')
    p.add_argument('--alphas', type=cli.finite, nargs='+',
                   default=[0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    p.add_argument('--delays', type=cli.nonnegative, nargs='+', default=[0.0, 0.1, 0.2, 0.3])
    p.add_argument('--T', type=cli.positive, default=20.0)
    p.add_argument('--order', choices=('consistent', 'printed', 'both'), default='consistent',
                   help='so(3) law order (ERRATA 7); both: one ensemble with +-alpha')
    p.add_argument('--engine', choices=ENGINES, default='reference')
    p.add_argument('--history', choices=('constant', 'iota'), default='constant',
                   help="'constant' (default; the only one for alpha ensembles through the "
                        "graph)")
    p.add_argument('--step', type=step, default=DEFAULT_STEP,
                   help='h for --engine ros (and the tau = 0 row of the reference heatmap)')
    p.add_argument('--png', type=cli.out_file)
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_heatmap, check=cli.check_heatmap)

    p = subparsers.add_parser('basin-sweep',
                              help='basin boundary coefficient against tau (Figs 6, 7)')
    p.add_argument('--alpha', type=cli.positive, default=1.0,
                   help='alpha > 0 (the basin z* = c r^2 exists for a positive gain)')
    p.add_argument('--delays', type=cli.nonnegative, nargs='+', default=[0.05, 0.1, 0.2])
    p.add_argument('--engine', choices=ENGINES, default='reference')
    p.add_argument('--history', default='iota+', choices=('constant', 'iota+', 'iota-'))
    p.add_argument('--members', type=cli.positive_int, default=41,
                   help='ensemble size per graph run')
    p.add_argument('--step', type=step, default=DEFAULT_STEP)
    p.add_argument('--verify', action='store_true', help='reference: bracket check per tau')
    p.add_argument('--png', type=cli.out_file)
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_basin_sweep, check=cli.check_basin_sweep)
    return subparsers


def main(argv=None):
    """Standalone entry (``python -m delaystab_ros.experiments.sweeps rate ...``) until the CLI is wired."""
    import argparse
    parser = argparse.ArgumentParser(prog='delaystab-sweeps')
    add_subcommands(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(argv)
    args.func(args)
    return 0


if __name__ == '__main__':
    sys.exit(main())
