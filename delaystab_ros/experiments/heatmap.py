"""
log ||Y(T)|| over an (alpha, tau) grid, for any system of the registry.

The paper's so(3) heatmap (Figure so_3_heatmap) and its sl(3) counterpart
are the same experiment: one initial state, one run per tau with the alphas
(and, for ``order='both'``, their negatives: the printed law with gain alpha
is the consistent law with gain -alpha, :func:`core.feedback.law_gain`) as one
ensemble.  Where the chosen engine cannot run a cell (the reference engine at
tau = 0 beyond the planar system) the engine table says so and the sampled
twin computes it; those delays are listed in ``sampled_cells_delays``.
"""
from __future__ import annotations

import time

import numpy as np

from .executor import map_cells
from .rate import reference_options
from ..core.engines import ENGINES, Problem, simulate
from ..core.systems import make_system, so3, so3_to_state
from ..graph.ensembles import DEFAULT_STEP
from ..record.jsonfile import to_jsonable

SO3_X = (0.2, 1.1, 1.1)
SO3_Y = (3.0, -0.2, 0.1)
ORDERS = ('consistent', 'printed', 'both')


def heatmap(alphas, delays, T=20.0, order='consistent', engine='reference', *,
            history='constant', step=DEFAULT_STEP, x=SO3_X, y=SO3_Y, png=None,
            max_step=None, system=None, initial_state=None, extra_members=None, jobs=None,
            scheduler=None) -> dict:
    """
    Compute log ||Y(T)|| over (alpha, tau) from one initial state.

    Parameters
    ----------
    alphas, delays : sequences
        The grid; alphas are ensemble members of one run per delay.
    T : float
        Final time; the heatmap is of log ||Y(T)||.
    order : {'consistent', 'printed', 'both'}
        Law order (docs/ERRATA.md, item 7); 'both' runs the two orders as one
        ensemble (module docstring).
    engine : {'reference', 'sampled', 'ros'}
        The engine of the cells (where the reference engine cannot run, 'sampled').
    history : str
        'constant' by default: through the graph the alphas are one ensemble
        and the relay's iota slopes use one alpha, so only 'constant' gives
        every member its own history; the other engines use the same history
        so that the heatmaps are the same experiment.
    step : float
        Sampling step h of the sampled twin and the graph.
    x, y : sequences
        Coordinates of the so(3) example (used when ``system`` is None).
    png : str, optional
        Where to write the heatmap(s) (:func:`plot_heatmap`).
    max_step : float, optional
        Largest step of the reference engine's grid; default: its own.
    system, initial_state : optional
        Default: the so(3) example of Section VI-A, from the paper's
        coordinates ``x``, ``y`` (y = (Y_23, -Y_13, Y_12)).
    extra_members : (states, gains), optional
        More members that ride along in every delay's run (law order
        ``order``, or 'consistent' for 'both'): members do not interact, so
        they get the numbers of a run of their own, for what they add to a run
        whose cost is its steps (the sampled twin, the graph at tau = 0).
        Their log ||Y(T)|| and converged flags are under ``extra`` (rows =
        delays); the heatmap's numbers do not change.
    jobs, scheduler : optional
        Each delay's run is one cell (:func:`heatmap_row`); with ``jobs`` > 1
        or a dask scheduler address the cells run on workers
        (:func:`.executor.map_cells`), with the same numbers as in this process.

    Returns
    -------
    dict with alphas, delays, T, engine, history, step, orders, and per order
    ``log_norm_y[order]`` (rows = delays, columns = alphas), ``converged``
    (the monitor's rule), plus ``stats[order]`` (:func:`heatmap_stats`).

    """
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)}, got {order!r}")
    alphas = np.asarray(alphas, dtype=float).ravel()
    delays = np.asarray(delays, dtype=float).ravel()
    if system is None:
        system = so3()
        state = so3_to_state(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    else:
        state = np.asarray(initial_state, dtype=float)
    orders = ('consistent', 'printed') if order == 'both' else (order,)
    gains = np.concatenate([alphas, -alphas]) if order == 'both' else alphas
    run_order = 'consistent' if order == 'both' else order
    P = np.tile(state, (gains.size, 1))
    n_heat = gains.size
    if extra_members is not None:
        xs, xg = extra_members
        xs = np.atleast_2d(np.asarray(xs, dtype=float))
        xg = np.broadcast_to(np.asarray(xg, dtype=float), (xs.shape[0],))
        P, gains = np.vstack([P, xs]), np.concatenate([gains, xg])
    L = np.full((delays.size, gains.size), np.nan)
    conv = np.zeros((delays.size, gains.size), dtype=bool)
    sampled_delays = []
    wall0 = time.perf_counter()
    # The system goes by name: its pair keeps compiled kernels that do not pickle.
    rows = map_cells(heatmap_row, [(system.name, P, gains, float(tau), T, engine, history,
                                    run_order, step, max_step) for tau in delays],
                     jobs=jobs, scheduler=scheduler)
    for i, (tau, (log_norm, converged, used)) in enumerate(zip(delays, rows)):
        L[i], conv[i] = log_norm, converged
        if used != engine:
            sampled_delays.append(float(tau))
    out = {'alphas': alphas, 'delays': delays, 'T': float(T), 'engine': engine, 'history': history,
           'step': float(step) if (engine != 'reference' or sampled_delays) else None}
    if system.name == 'so3':
        out.update(x=list(x), y=list(y))
    else:
        out.update(system=system.name, initial_state=state.tolist())
    out.update(orders=list(orders), sampled_cells_delays=sampled_delays, log_norm_y={},
               converged={}, stats={})
    if extra_members is not None:
        out['extra'] = {'log_norm_y': L[:, n_heat:], 'converged': conv[:, n_heat:]}
    n = alphas.size
    for k, o in enumerate(orders):
        Lk = L[:, k * n:(k + 1) * n]
        Ck = conv[:, k * n:(k + 1) * n]
        out['log_norm_y'][o] = Lk
        out['converged'][o] = Ck
        out['stats'][o] = heatmap_stats(alphas, delays, Lk, Ck)
    out['wall_time'] = time.perf_counter() - wall0
    if png is not None:
        plot_heatmap(out, png, initial_log_norm=float(np.log(np.linalg.norm(
            system.y_part(state)))))
        out['png'] = png
    return to_jsonable(out)


def heatmap_row(system_name, P, gains, tau, T, engine, history, order, step, max_step):
    """One delay of :func:`heatmap`: (log ||Y(T)||, converged, the engine that ran it)."""
    system = make_system(system_name)
    problem, used = cell_problem(system, P, gains, tau, T, engine=engine, history=history,
                                 order=order, step=step, max_step=max_step)
    sol = simulate(problem, used)
    with np.errstate(divide='ignore'):
        log_norm = np.log(np.linalg.norm(system.y_part(sol.final_state), axis=-1))
    return log_norm, sol.converged, used


def cell_problem(system, P, gains, tau, T, *, engine, history, order, step, max_step):
    """One row of the heatmap as a Problem, and the engine that can run it."""
    if engine == 'ros':
        return Problem(system, P, gains, tau, T, history=history, order=order, step=step,
                       options={'record_members': 1, 'record_every': 1000, 'read': False}), engine
    ref = Problem(system, P, gains, tau, T, history=history, order=order, step=step,
                  options=dict(record_every=10 ** 9, **reference_options(tau, max_step)))
    if engine == 'reference' and not ENGINES['reference'].limits(ref):
        return ref, 'reference'
    return ref.with_options(options={'record_every': 10 ** 9}), 'sampled'


def heatmap_stats(alphas, delays, L, C):
    """Min log||Y(T)|| at tau = 0 and over tau > 0 (with where), cells below, converged cells."""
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


def cell_edges(v):
    """Return the edges of pcolormesh cells centred on the grid values ``v``."""
    v = np.asarray(v, dtype=float)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def plot_heatmap(out, png, extra_title='', initial_log_norm=None):
    """Plot the heatmap(s) of :func:`heatmap` as a PNG, centred on log ||Y(0)||."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm
    orders = out['orders']
    fig, axes = plt.subplots(1, len(orders), figsize=(6.2 * len(orders), 4.8), squeeze=False)
    alphas = np.asarray(out['alphas'], dtype=float)
    delays = np.asarray(out['delays'], dtype=float)
    if initial_log_norm is None:
        initial_log_norm = float(np.log(np.linalg.norm(out['y'])))
    name = out.get('system', 'so(3)')
    for ax, o in zip(axes[0], orders):
        L = np.asarray(out['log_norm_y'][o], dtype=float)
        vmin, vmax = min(-6.0, np.nanmin(L)), max(3.0, np.nanmax(L))
        norm = TwoSlopeNorm(vcenter=initial_log_norm, vmin=vmin, vmax=vmax)
        im = ax.pcolormesh(cell_edges(alphas), cell_edges(delays), L, cmap='RdBu_r', norm=norm,
                           shading='flat')
        C = np.asarray(out['converged'][o], dtype=bool)
        if C.any():
            jj, ii = np.nonzero(C.T)
            ax.plot(alphas[jj], delays[ii], 'k*', ms=5, label='converged (monitor rule)')
            ax.legend(fontsize=7, loc='upper right')
        fig.colorbar(im, ax=ax, label=f"log ||Y({out['T']:g})||")
        ax.set_xlabel('alpha')
        ax.set_ylabel('tau')
        ax.set_title(f"{name}, order {o}, {out['engine']}, history {out['history']}{extra_title}",
                     fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
