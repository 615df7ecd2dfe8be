"""
The basin boundary |z0| = C (x0^2 + y0^2) of R^{iota+}_{alpha,tau}, on any engine.

Two methods, each written once over the engine table:

* :func:`basin_boundary` (drift): one run far above the boundary, where z
  keeps its sign, gives C = z0 - z(T); two members at C (1 -+ eps) verify it.
* :func:`basin_bracket` (bracket): an ensemble of z0 across the boundary,
  bisected by who converged (two runs).

Both sit beside the first-order coefficient alpha / (2 (1 - tau - alpha^2 tau))
(docs/ERRATA.md, item 3), the dominant-mode coefficient and the undelayed
alpha / 2 (item 1); :func:`basin_sweep` runs either over tau.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .executor import map_cells
from .rate import effective_delay, reference_options
from ..core import theory
from ..core.engines import get_engine, Problem, simulate
from ..core.systems import planar
from ..graph.ensembles import DEFAULT_STEP, graph_sessions
from ..record.jsonfile import to_jsonable

METHODS = ('drift', 'bracket')


def basin_boundary(alpha, delay, history='iota+', engine='reference', *, eps=1e-6, tail=1e-14,
                   z0=None, verify=True, step=None, order='consistent', **options) -> dict:
    """
    Coefficient C of the basin boundary |z| = C (x^2 + y^2) for history iota+.

    Method.  By rotation equivariance (Prop. equivariant) take y0 = 0, and by
    the scaling (x, y, z, t) -> (l x, l y, l^2 z, t) take x0 = 1.  For z0 large
    z keeps its sign, the (x, y) dynamics are the linear DDE
    dw/dt = -(1 + i alpha) w(t - tau), independent of z0, and z(inf) = z0 - C:
    one run gives C = z0 - z(T).  T is such that exp(-2 rho_tau T) = ``tail``
    (rho_tau from Lambert W), so r(T)^2 is negligible RELATIVE to C; the run
    checks that z kept its sign (no zero crossing).

    Verification.  Two runs at z0 = C (1 - eps) and C (1 + eps), to 2 T: the
    first must converge (z -> 0), the second must not (z -> C eps), by the
    monitor's rule (the engine's ``Solution.converged``): at 2 T, r^2 is
    ``tail`` squared relative to C, far below the non-converged limit C eps,
    so the rule's band 100 r^2 separates them.  With eps = 1e-6 this brackets
    C to six significant digits independently of the single-run value.  Any
    engine of the table runs it ('ros': the graph records every step).

    Returns
    -------
    dict with alpha, delay, history, engine, step, boundary_coefficient,
    first_order_coefficient, undelayed_coefficient, bracket [lo, hi], eps,
    lo_converged, hi_converged, verified, exceeds_first_order,
    exceeds_undelayed, z0_run, t_final, z_kept_sign, tail_relative
    (r(T)^2 / C), rho_delay, z_final_lo, z_final_hi.

    """
    system = planar()
    alpha = float(alpha)
    tau = float(delay)
    rho = float(theory.rho_delay(alpha, tau))
    c1 = float(theory.predicted_basin_coefficient(alpha, tau))
    out = {'alpha': alpha, 'delay': tau, 'history': history, 'engine': engine,
           'first_order_coefficient': c1, 'undelayed_coefficient': alpha / 2.0, 'rho_delay': rho,
           'eps': float(eps)}
    if not rho > 0:
        # The (x, y) part does not decay: no basin boundary of this form.
        out.update(boundary_coefficient=math.nan, bracket=[math.nan, math.nan], verified=False,
                   lo_converged=False, hi_converged=False, exceeds_first_order=False,
                   exceeds_undelayed=False, step=step, message='linear part not decaying')
        return out
    T = math.log(1.0 / tail) / (2.0 * rho)
    # Through the graph z's path is read every 100 steps, the check only by the monitor.
    record = {'record_members': 1, 'record_every': 100} if engine == 'ros' else {}
    verify_record = {'record_members': 1, 'record_every': 1000, 'read': False} \
        if engine == 'ros' else {}
    guess = max(alpha / 2.0, c1 if math.isfinite(c1) else 0.0)
    z_start = 2.0 * guess + 1.0 if z0 is None else float(z0)
    for _ in range(6):
        run = simulate(Problem(system, [1.0, 0.0, z_start], alpha, tau, T, history=history,
                               order=order, step=step, t_eval=np.linspace(0.0, T, 2001),
                               options={**record, **options}), engine)
        z = run.y[0, 2]
        kept = bool(np.all(z > 0) and run.n_switches[0] == 0)
        if kept:
            break
        z_start *= 2.0
    fs = run.final_state[0]
    C = float(z_start - fs[2])
    out.update(boundary_coefficient=C, step=run.step, z0_run=z_start, t_final=T,
               z_kept_sign=kept, tail_relative=float((fs[0] ** 2 + fs[1] ** 2) / C),
               exceeds_first_order=bool(C > c1), exceeds_undelayed=bool(C > alpha / 2.0))
    lo, hi = C * (1.0 - eps), C * (1.0 + eps)
    out['bracket'] = [lo, hi]
    if verify:
        pair = simulate(Problem(system, [[1.0, 0.0, lo], [1.0, 0.0, hi]], alpha, tau, 2 * T,
                                history=history, order=order, step=step,
                                options={**verify_record, **options}), engine)
        zf = pair.final_state[:, 2]
        converged = pair.converged
        out.update(lo_converged=bool(converged[0]), hi_converged=bool(converged[1]),
                   z_final_lo=float(zf[0]), z_final_hi=float(zf[1]),
                   verified=bool(converged[0] and not converged[1]))
    return out


def basin_duration(alpha, delay, tail=1e-7, t_min=6.0, t_max=40.0):
    """T with r(T)^2 = tail: r decays at rho_tau while z keeps its sign (linear DDE)."""
    rho = float(theory.rho_delay(alpha, delay))
    if not rho > 0:
        return t_max
    return float(min(t_max, max(t_min, math.log(1.0 / tail) / (2.0 * rho))))


def basin_bracket(alpha, delay, *, engine='ros', step=DEFAULT_STEP, history='iota+', members=41,
                  span=(0.8, 1.3), duration=None, refine=True, max_widen=3) -> dict:
    """
    Basin-boundary coefficient by ensemble bisection (one run carries every member).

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
    T = basin_duration(alpha, delay) if duration is None else float(duration)
    lo_f, hi_f = map(float, span)
    runs = []
    wall = 0.0
    bracket = None
    with graph_sessions():  # one graph for every tau (reset service)
        for attempt in range(max_widen + 1):
            z0 = np.linspace(lo_f * guess, hi_f * guess, int(members))
            run = bracket_run(alpha, delay, z0, step, history, T, engine)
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
            run = bracket_run(alpha, delay, z0, step, history, T, engine)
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
    return to_jsonable({
        'alpha': alpha, 'delay': delay, 'history': history, 'engine': engine, 'step': float(step),
        'duration': T, 'members': int(members), 'runs': len(runs),
        'boundary_coefficient': 0.5 * (bracket[0] + bracket[1]), 'bracket': bracket,
        'bracket_halfwidth': 0.5 * (bracket[1] - bracket[0]), 'coarse_bracket': coarse,
        'boundary_direct': float(np.median(direct)) if direct.size else math.nan,
        'boundary_direct_spread': float(np.ptp(direct)) if direct.size else math.nan,
        'monotone': monotone,
        'first_order_coefficient': float(theory.predicted_basin_coefficient(alpha, delay)),
        'dominant_mode_coefficient': guess,
        'undelayed_coefficient': float(theory.undelayed_basin_coefficient(alpha)),
        'exceeds_undelayed': bool(bracket[0] > alpha / 2.0),
        'switch_times_member0': runs[0]['switch_times_member0'],
        'z0_member0': runs[0]['z0'][0], 'wall_time': wall,
        'effective_delay': runs[0]['effective_delay']})


def bracket_run(alpha, delay, z0, step, history, T, engine='ros'):
    """One ensemble from (1, 0, z0_i): who converged, z(T), switches, direct estimates."""
    P = np.stack([np.ones_like(z0), np.zeros_like(z0), z0], axis=1)
    # The graph records one member (member 0's switch times are reported).
    options = {'record_members': 1, 'record_every': 100} if engine == 'ros' else {}
    wall0 = time.perf_counter()
    run = simulate(Problem(planar(), P, alpha, delay, T, history=history, step=step,
                           options=options), engine)
    conv = np.asarray(run.converged, dtype=bool)
    zf = np.asarray(run.final_state[:, 2], dtype=float)
    sw = np.asarray(run.n_switches)
    direct = np.where(~conv & (sw == 0) & (zf > 0), z0 - zf, np.nan)
    wall = getattr(run.raw, 'wall_time', None)
    return {'z0': z0.tolist(), 'converged': conv.tolist(), 'z_final': zf.tolist(),
            'switches': sw.tolist(), 'direct': direct.tolist(),
            'wall_time': time.perf_counter() - wall0 if wall is None else float(wall),
            'switch_times_member0': np.asarray(run.switch_times[0]).tolist(),
            'effective_delay': effective_delay(run, delay)}


def basin_cell(alpha, tau, method, engine, history, members, step, refine, verify, max_step):
    """One delay of :func:`basin_sweep`: the row of its ``details``."""
    if method == 'bracket':
        return basin_bracket(alpha, tau, engine=engine, step=step, history=history,
                             members=members, refine=refine)
    if tau == 0.0:
        return {'boundary_coefficient': alpha / 2.0, 'verified': True, 'exact': True}
    options = reference_options(tau, max_step) if engine == 'reference' else {}
    return basin_boundary(alpha, tau, history=history, engine=engine, verify=verify, step=step,
                          **options)


def basin_sweep(alpha, delays, engine='reference', *, method='auto', history='iota+',
                members=41, step=DEFAULT_STEP, refine=True, verify=False, png=None,
                max_step=None, jobs=None, scheduler=None) -> dict:
    """
    Basin-boundary coefficient C(tau) of R^{iota+}_{alpha,tau} against theory.

    ``method='drift'``: :func:`basin_boundary` per tau (one run far above the
    boundary: C = z0 - z(T); ``verify`` adds its two-member bracket check).
    ``method='bracket'``: :func:`basin_bracket` per tau (ensemble bisection,
    two runs per tau).  'auto' brackets through the graph (one graph run
    carries the whole ensemble at the cost of one member, while the drift
    method reads z's whole path) and drifts on the other engines.

    Each tau is one cell (:func:`basin_cell`); with ``jobs`` > 1 or a dask
    ``scheduler`` address the cells run on workers (:func:`.executor.map_cells`),
    with the same numbers as in this process.
    """
    get_engine(engine)
    if method == 'auto':
        method = 'bracket' if engine == 'ros' else 'drift'
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)} or 'auto', got {method!r}")
    alpha = float(alpha)
    delays = [float(d) for d in np.ravel(delays)]
    wall0 = time.perf_counter()
    rows = map_cells(basin_cell, [(alpha, tau, method, engine, history, members, step, refine,
                                   verify, max_step) for tau in delays],
                     jobs=jobs, scheduler=scheduler)
    C = np.array([r['boundary_coefficient'] for r in rows], dtype=float)
    d = np.array(delays)
    out = {'alpha': alpha, 'delays': delays, 'engine': engine, 'method': method,
           'history': history, 'boundary_coefficient': C,
           'first_order_coefficient': theory.predicted_basin_coefficient(alpha, d),
           'dominant_mode_coefficient': theory.dominant_mode_coefficient(alpha, d),
           'undelayed_coefficient': alpha / 2.0,
           'exceeds_undelayed': [bool(c > alpha / 2.0) for c in C],
           'step': float(step) if engine != 'reference' else None,
           'details': rows, 'wall_time': time.perf_counter() - wall0}
    if method == 'bracket':
        out['bracket'] = [r['bracket'] for r in rows]
        out['boundary_direct'] = [r['boundary_direct'] for r in rows]
    if png is not None:
        plot_basin_sweep(out, png)
        out['png'] = png
    return to_jsonable(out)


def plot_basin_sweep(out, png):
    """C(tau) of :func:`basin_sweep` against the first-order and dominant-mode curves."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    d = np.asarray(out['delays'], dtype=float)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    tt = np.linspace(0, max(d.max(), 0.01), 200)
    a = out['alpha']
    ax.plot(tt, theory.predicted_basin_coefficient(a, tt), 'C1--',
            label='first order a/(2(1-tau-a^2 tau)) (docs/ERRATA.md, item 3)')
    ax.plot(tt, theory.dominant_mode_coefficient(a, tt), 'C2:', label='dominant mode')
    ax.axhline(a / 2, color='0.5', lw=0.8, label='undelayed a/2')
    ax.plot(d, out['boundary_coefficient'], 'ko-', label=f"computed ({out['engine']})")
    ax.set_xlabel('tau')
    ax.set_ylabel('C: boundary |z0| = C (x0^2 + y0^2)')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def basin_along_ray(system, x_direction, y_direction, scales, alpha, delay, T, *,
                    engine='reference', step=DEFAULT_STEP, history='constant') -> dict:
    """
    Which members of the ray (x_dir, c y_dir), c in ``scales``, converge.

    The law is homogeneous: (x, Y, t) -> (l x, l^2 Y, t) maps solutions to
    solutions, so along x = x_dir (unit) the basin is an interval of c = |Y0|
    and one ensemble of c values finds its edge.  ``boundary`` is the bracket
    [last c of the converged prefix, next c] (None when no prefix converges
    or every member does); ``monotone`` says the converged members form a
    prefix.  Where ``engine`` cannot run the problem (the reference engine at
    tau = 0 beyond the planar system) the sampled twin runs it.
    """
    c = np.asarray(scales, dtype=float)
    P = ray_states(x_direction, y_direction, c)
    options = {'record_members': 1, 'record_every': 1000, 'read': False} if engine == 'ros' \
        else {'record_every': 10 ** 9}
    problem = Problem(system, P, alpha, delay, T, history=history, step=step, options=options)
    used = engine if not get_engine(engine).limits(problem) else 'sampled'
    sol = simulate(problem, used)
    with np.errstate(divide='ignore'):
        log_norm = np.log(np.linalg.norm(system.y_part(sol.final_state), axis=-1))
    return ray_result(system, alpha, delay, T, used, c, sol.converged, log_norm)


def ray_states(x_direction, y_direction, scales):
    """Return the members (x_dir, c y_dir) of :func:`basin_along_ray`, directions made unit."""
    x = np.asarray(x_direction, dtype=float)
    x = x / np.linalg.norm(x)
    y = np.asarray(y_direction, dtype=float)
    y = y / np.linalg.norm(y)
    c = np.asarray(scales, dtype=float)
    return np.concatenate([np.tile(x, (c.size, 1)), c[:, None] * y], axis=1)


def ray_result(system, alpha, delay, T, engine, scales, converged, log_norm_y):
    """
    :func:`basin_along_ray`'s result from its members' converged flags and log ||Y(T)||.

    So that members of the ray run along in another run (``heatmap``'s
    ``extra_members``) give the same result as a run of their own.
    """
    c = np.asarray(scales, dtype=float)
    conv = np.asarray(converged, dtype=bool)
    prefix = int(np.argmin(conv)) if not conv.all() else c.size
    boundary = [float(c[prefix - 1]), float(c[prefix])] if 0 < prefix < c.size else None
    return to_jsonable({
        'system': system.name, 'alpha': float(alpha), 'delay': float(delay), 'T': float(T),
        'engine': engine, 'scales': c, 'converged': conv, 'boundary': boundary,
        'monotone': bool(np.all(np.diff(conv.astype(int)) <= 0)),
        'final_log_norm_y': np.maximum(np.asarray(log_norm_y, dtype=float), np.log(1e-300))})
