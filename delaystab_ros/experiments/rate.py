"""
The measured decay rate of ||T_t(phi)|| beside the Lambert-W rate of Theorem IV.1.

:func:`rate` runs one member on any engine of the table, :func:`rate_grid`
an (alpha, tau) grid with the alphas as one ensemble per tau.  The graph's
monitor fits the rate in flight over every step of the window
(``Solution.fitted_rate``); for the other engines the same least-squares fit
is made on their output (:func:`.fitting.fit_rates`).  rho_tau (Lambert W,
:func:`core.theory.rho_delay`) is reported next to the measurement, never in
its place (docs/ERRATA.md, item 8).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .executor import map_cells
from .fitting import fit_rates
from ..core import theory
from ..core.engines import Problem, simulate
from ..core.systems import planar
from ..graph.ensembles import DEFAULT_STEP
from ..record.jsonfile import to_jsonable


def reference_options(delay, max_step=None):
    """solve_dde options: the engine's default grid, or a coarser one (h <= max_step)."""
    if max_step is None or delay <= 0:
        return {}
    return {'steps_per_delay': max(1, int(math.ceil(float(delay) / float(max_step) - 1e-9)))}


def rate_problem(system, states, alpha, delay, window, *, engine, history, step, max_step=None,
                 dt=0.01, n_points=None, record=True):
    """
    Return the Problem that measures a rate on ``window`` with ``engine``.

    The graph fits in flight (its monitor's ``fit_window``) and records every
    ``dt``; the other engines output on a grid of spacing ``dt`` (or
    ``n_points`` points) that the fit reads.
    """
    t0, t1 = map(float, window)
    if engine == 'ros':
        options = {'fit_window': (t0, t1), 'record_members': 1,
                   'record_every': max(1, int(round(dt / step))) if record else 1000,
                   'read': record}
        return Problem(system, states, alpha, delay, t1, history=history, step=step,
                       options=options)
    n = int(n_points) if n_points else int(round(t1 / dt)) + 1
    options = reference_options(delay, max_step) if engine == 'reference' else {}
    return Problem(system, states, alpha, delay, t1, history=history, step=step,
                   t_eval=np.linspace(0.0, t1, n), options=options)


def measured_rates(solution, window):
    """Per-member rates and fit residuals: the engine's in-flight fit, else a fit of y."""
    if solution.fitted_rate is not None:
        return solution.fitted_rate, None
    norms = np.linalg.norm(solution.y, axis=1)
    return fit_rates(solution.t, norms, window)


def rate(alpha=0.5, delay=0.1, initial=(1.0, 0.0, 0.25), history='iota+', window=(5.0, 20.0),
         engine='ros', step=DEFAULT_STEP, png=None, max_step=None, n_points=None,
         trajectory=False) -> dict:
    """
    Measured decay rate of ||T_t(phi)|| on ``window`` beside rho_tau and rho_0.

    ``engine='ros'``: one graph run to t = window[1] with the monitor's
    ``fit_window`` = window (its fit over every step in the window).  Other
    engines: output on a grid of spacing 0.01 (or ``n_points`` points), fitted
    the same way.  ``trajectory=True`` adds ``t`` and ``norm`` (||state||
    every 0.01 s) to the result.

    Returns
    -------
    dict with rate, fit_rms, converged (the monitor's rule), final_state,
    final_norm, n_switches, rho_delay (Lambert W, theory.rho_delay), rho_0,
    speedup_measured (rate > rho_0), speedup_spectral (rho_delay > rho_0),
    engine, step (h of the sampled loop, the engine's step for 'reference'),
    effective_delay, alpha, delay, initial, window, history, wall_time.

    """
    system = planar()
    alpha, delay = float(alpha), float(delay)
    p = np.asarray(initial, dtype=float).reshape(3)
    wall0 = time.perf_counter()
    problem = rate_problem(system, [p], alpha, delay, window, engine=engine, history=history,
                           step=step, max_step=max_step, n_points=n_points,
                           record=png is not None or trajectory)
    sol = simulate(problem, engine)
    out = member_rate(sol, 0, alpha, delay, p, window, history, engine,
                      measured_rates(sol, window))
    out['wall_time'] = time.perf_counter() - wall0
    norms = None if sol.t is None else np.linalg.norm(sol.y[0], axis=0)
    if png is not None and norms is not None:
        plot_rate(sol.t, norms, out, png)
        out['png'] = png
    if trajectory and norms is not None:
        out['t'], out['norm'] = np.asarray(sol.t).tolist(), np.asarray(norms).tolist()
    return to_jsonable(out)


def member_rate(sol, k, alpha, delay, initial, window, history, engine, fitted):
    """
    :func:`rate`'s numbers for member ``k`` of the Solution ``sol`` (no wall time).

    ``fitted`` is ``measured_rates(sol, window)``, fitted once for all the members.
    """
    rates, rms = fitted
    fs = sol.final_state[k]
    out = {'rate': float(rates[k]), 'fit_rms': None if rms is None else float(rms[k]),
           'converged': bool(sol.converged[k]), 'final_state': fs.tolist(),
           'final_norm': float(np.linalg.norm(fs)), 'n_switches': int(sol.n_switches[k]),
           'step': None if sol.step is None else float(sol.step),
           'effective_delay': effective_delay(sol, delay)}
    rho = float(theory.rho_delay(alpha, delay))
    rho0 = float(theory.rho_0(alpha))
    out.update(alpha=float(alpha), delay=float(delay),
               initial=np.asarray(initial, dtype=float).tolist(),
               window=[float(window[0]), float(window[1])], history=history, engine=engine,
               rho_delay=rho, rho_0=rho0, speedup_measured=bool(out['rate'] > rho0),
               speedup_spectral=bool(rho > rho0))
    return out


def rate_members(alphas, delay, initials, window=(5.0, 20.0), *, history='iota+',
                 engine='ros', step=DEFAULT_STEP, max_step=None, trajectories=0) -> list:
    """
    :func:`rate` of several (alpha, initial state) members, from ONE run of ``engine``.

    The members of a run do not interact, so member k's result is the one
    :func:`rate` gives for it alone (the same numbers), for the cost of one run:
    where a run's cost is its steps or messages, not its members (the graph at
    tau = 0: one message a step), several figures' members share it.  The
    first ``trajectories`` members also get ``t`` and ``norm`` (every 0.01 s,
    as :func:`rate` with ``trajectory=True``).  Through the graph distinct
    alphas need history 'constant' (the engine table says why); at tau = 0 no
    history is read.
    """
    alphas = np.asarray(alphas, dtype=float).ravel()
    P = np.asarray(initials, dtype=float).reshape(-1, 3)
    if alphas.size != P.shape[0]:
        raise ValueError(f'{alphas.size} alphas for {P.shape[0]} initial states')
    wall0 = time.perf_counter()
    problem = rate_problem(planar(), P, alphas, float(delay), window, engine=engine,
                           history=history, step=step, max_step=max_step,
                           record=trajectories > 0)
    if engine == 'ros' and trajectories > 0:
        problem = problem.with_options(options={**problem.options,
                                                'record_members': int(trajectories)})
    sol = simulate(problem, engine)
    wall = time.perf_counter() - wall0
    out, fitted = [], measured_rates(sol, window)
    for k in range(P.shape[0]):
        r = member_rate(sol, k, alphas[k], delay, P[k], window, history, engine, fitted)
        r['wall_time'] = wall
        if k < trajectories and sol.t is not None:
            r['t'] = np.asarray(sol.t).tolist()
            r['norm'] = np.linalg.norm(sol.y[k], axis=0).tolist()
        out.append(to_jsonable(r))
    return out


def effective_delay(solution, delay):
    """Return the delay the loop applied: a whole number of sampling steps, or tau itself."""
    raw = solution.raw
    value = getattr(raw, 'effective_delay', None)
    if value is None:
        return float(delay)
    return float(np.ravel(value)[0])


def plot_rate(t, norms, out, png):
    """||state(t)|| with the fitted rate and rho_tau over the window, as a PNG."""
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


def rate_row(P, alphas, tau, window, engine, history, step, max_step, dt):
    """One delay of :func:`rate_grid`: (rate per alpha, converged per alpha)."""
    problem = rate_problem(planar(), P, alphas, tau, window, engine=engine, history=history,
                           step=step, max_step=max_step, dt=dt, record=False)
    sol = simulate(problem, engine)
    return measured_rates(sol, window)[0], sol.converged


def rate_grid(alphas, delays, initial=(1.0, 0.0, 0.25), window=(5.0, 20.0), *,
              history='iota+', engine='reference', step=DEFAULT_STEP, max_step=None,
              dt=0.02, jobs=None, scheduler=None) -> dict:
    """
    Measured rates over an (alpha, tau) grid: one run per tau, alphas as an ensemble.

    The engine table says whether an ensemble of gains fits the history (the
    graph's relay builds iota slopes with one alpha, so there only 'constant'
    or equal alphas).  Returns rate[tau][alpha], converged[tau][alpha],
    rho_delay[tau][alpha] and the grids.

    Each tau's run is one cell (:func:`rate_row`: the alphas stay one
    ensemble, as through the graph one run carries them all); with ``jobs`` > 1
    or a dask ``scheduler`` address the cells run on workers
    (:func:`.executor.map_cells`), with the same numbers as in this process.
    """
    alphas = np.asarray(alphas, dtype=float).ravel()
    delays = np.asarray(delays, dtype=float).ravel()
    p = np.asarray(initial, dtype=float).reshape(3)
    P = np.tile(p, (alphas.size, 1))
    t0, t1 = map(float, window)
    R = np.full((delays.size, alphas.size), np.nan)
    C = np.zeros((delays.size, alphas.size), dtype=bool)
    wall0 = time.perf_counter()
    rows = map_cells(rate_row, [(P, alphas, tau, window, engine, history, step, max_step, dt)
                                for tau in delays], jobs=jobs, scheduler=scheduler)
    for i, (rates, converged) in enumerate(rows):
        R[i], C[i] = rates, converged
    rho = theory.rho_delay(alphas[None, :], delays[:, None])
    return to_jsonable({'alphas': alphas, 'delays': delays, 'initial': p, 'window': [t0, t1],
                        'history': history, 'engine': engine, 'rate': R, 'converged': C,
                        'rho_delay': rho, 'step': step if engine == 'ros' else None,
                        'wall_time': time.perf_counter() - wall0})
