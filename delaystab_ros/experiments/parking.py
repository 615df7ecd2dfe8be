"""
Parking a unicycle under delay: its basin and rate beside the delayed Brockett DDE.

The robot loop (:mod:`delaystab_ros.core.unicycle`) and the delayed Brockett
integrator of the other engines start from the same point: the Brockett state
of the initial pose in the goal frame is phi(0), with the constant history
(the robot has been standing there) on both sides, at the same tau and alpha.
They differ only in how the law's u reaches the robot: the controller turns
u into (v, omega) with the q of the tau-old pose it was sent, and the robot
applies them now (:mod:`.core.unicycle` docstring: a change of third order in
the distance), and in the heading error the law wraps into (-pi, pi].

* :func:`parking_basin`: which poses of an (x, y, theta) grid park, for each
  tau, by the package's one convergence rule (:func:`.core.convergence.converged`
  on the Brockett states), unicycle loop beside Brockett DDE, one cell per
  (tau, theta) through :func:`.executor.map_cells`;
* :func:`parking_rates`: decay rates of ||Brockett state|| fitted on a
  window (:func:`.fitting.fit_rates`, as :mod:`.rate` fits them), both loops;
* :func:`park_scenario`: one pose to one goal, the summary the ``delaystab
  park`` command prints (:func:`summarize_parking`, any engine's result) and
  its figure (:func:`plot_parking`).

Engines: 'twin' (the sampled robot graph, step h) against the Brockett
'sampled' engine at the same h, and 'reference' (the continuous loop) against
the Brockett 'reference' engine.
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
from ..core.unicycle import (check_poses, goal_error, Limits, ParkingLaw,
                             simulate_parking_reference, simulate_parking_sampled, to_brockett)
from ..record.jsonfile import to_jsonable

ENGINES = ('twin', 'reference')
#: the Brockett engine each unicycle engine is compared with
BROCKETT_ENGINE = {'twin': 'sampled', 'reference': 'reference'}
DEFAULT_STEP = 0.01
OUTPUT_DT = 0.02
POSITION_TOL = 0.01      # m
HEADING_TOL_DEG = 2.0


def check_engine(engine):
    """Return ``engine``; ValueError listing :data:`ENGINES` otherwise."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    return engine


def every(step, dt):
    """Return the steps between recorded samples for an output spacing ``dt``."""
    return max(1, int(round(dt / step)))


def run_parking(poses, law, delay, t_final, *, engine='twin', step=DEFAULT_STEP, dt=OUTPUT_DT):
    """
    Run the parking loop on ``engine`` with an output every ``dt`` (about).

    Returns the engine's :class:`~delaystab_ros.core.unicycle.ParkingResult`.
    """
    check_engine(engine)
    if engine == 'twin':
        return simulate_parking_sampled(poses, law, delay, t_final, step,
                                        record_every=every(step, dt))
    n = int(round(float(t_final) / dt)) + 1
    return simulate_parking_reference(poses, law, delay, t_final,
                                      t_eval=np.linspace(0.0, float(t_final), n))


def brockett_run(states, alpha, delay, t_final, *, engine='twin', step=DEFAULT_STEP,
                 dt=OUTPUT_DT, order='consistent'):
    """
    Run the delayed Brockett DDE from ``states`` (constant history) on the matching engine.

    Returns the engine table's Solution (:func:`.core.engines.simulate`).
    """
    check_engine(engine)
    which = BROCKETT_ENGINE[engine]
    n = int(round(float(t_final) / dt)) + 1
    options = {'record_every': every(step, dt)} if which == 'sampled' else {}
    problem = Problem(planar(), states, alpha, delay, t_final, history='constant', order=order,
                      step=step, t_eval=np.linspace(0.0, float(t_final), n)
                      if which == 'reference' else None, options=options)
    return simulate(problem, which)


def basin_cell(poses, alpha, delay, t_final, engine, step, goal, window, order='consistent'):
    """
    One cell of :func:`parking_basin`: both loops from ``poses`` (B, 3).

    Returns a dict of per-member lists: converged_unicycle, converged_brockett
    (the package's rule), rate_unicycle, rate_brockett (fitted on ``window``,
    NaN without one), final_position_error, final_heading_error (rad) and
    n_switches of the unicycle loop.
    """
    P = np.atleast_2d(check_poses(poses, 'poses'))
    law = ParkingLaw(alpha, goal, order)
    uni = run_parking(P, law, delay, t_final, engine=engine, step=step)
    bro = brockett_run(to_brockett(P, goal), alpha, delay, t_final, engine=engine, step=step,
                       order=order)
    out = {'converged_unicycle': uni.converged(), 'converged_brockett': bro.converged,
           'n_switches': uni.n_switches}
    if window is not None:
        out['rate_unicycle'] = fit_rates(uni.t, np.linalg.norm(uni.brockett(), axis=-1),
                                         window)[0]
        out['rate_brockett'] = fit_rates(bro.t, np.linalg.norm(bro.y, axis=1), window)[0]
    e = goal_error(uni.final_pose, goal)
    out['final_position_error'] = np.hypot(e[:, 0], e[:, 1])
    out['final_heading_error'] = np.abs(e[:, 2])
    return {k: np.asarray(v).tolist() for k, v in out.items()}


def pose_grid(xs, ys, theta, goal=(0.0, 0.0, 0.0)):
    """Poses (len(ys) * len(xs), 3) on the x-y grid (goal frame offsets) at heading ``theta``."""
    g = np.asarray(goal, dtype=float)
    X, Y = np.meshgrid(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float))
    c, s = math.cos(g[2]), math.sin(g[2])
    return np.stack([g[0] + c * X.ravel() - s * Y.ravel(), g[1] + s * X.ravel() + c * Y.ravel(),
                     np.full(X.size, g[2] + float(theta))], axis=-1)


def parking_basin(alpha, delays, xs, ys, thetas, *, goal=(0.0, 0.0, 0.0), engine='twin',
                  step=DEFAULT_STEP, t_final=12.0, window=None, order='consistent',
                  distance_bins=None, jobs=None, scheduler=None, cells='heading') -> dict:
    """
    Which poses park, unicycle loop beside the delayed Brockett DDE, for each tau.

    The grid: positions (x, y) in ``xs`` x ``ys`` (offsets from the goal in
    its frame) at each heading error in ``thetas``.  Each (tau, theta) is one
    cell (:func:`basin_cell`), run here or on workers (:func:`.executor.map_cells`);
    ``cells='delay'`` makes each tau one cell, every heading in one batch: the
    same numbers (the engines' arithmetic is member by member; tested equal),
    from a quarter of the loops' Python steps for four headings (measured: 1.0 s
    instead of 1.6 s for 4 headings of 441 poses, tau = 0.1, h = 0.005, T = 12),
    but one worker's work a tau.

    Returns
    -------
    dict with the grid, ``converged_unicycle`` and ``converged_brockett``
    [tau][theta][y][x], per tau the fractions that park (``fraction_unicycle``,
    ``fraction_brockett``), ``only_unicycle``/``only_brockett`` (poses parked
    by one loop only), ``agreement`` (fraction classified alike),
    ``nearest_disagreement`` (the smallest distance to the goal of a pose the
    two classify differently, None if none), and by distance
    (``distance_edges``) the fractions per ring; with a ``window``, the
    median rates over the poses both park and the median and largest
    |rate_unicycle - rate_brockett|.

    """
    check_engine(engine)
    if cells not in ('heading', 'delay'):
        raise ValueError(f"cells must be 'heading' or 'delay', got {cells!r}")
    delays = [float(d) for d in np.ravel(delays)]
    xs, ys = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    thetas = [float(t) for t in np.ravel(thetas)]
    wall0 = time.perf_counter()
    groups = [[th] for th in thetas] if cells == 'heading' else [thetas]
    work = [(np.concatenate([pose_grid(xs, ys, th, goal) for th in g]), alpha, tau, t_final,
             engine, step, tuple(goal), window, order) for tau in delays for g in groups]
    rows = map_cells(basin_cell, work, jobs=jobs, scheduler=scheduler)
    shape = (len(delays), len(thetas), ys.size, xs.size)

    def grid(key):
        return np.array([r[key] for r in rows]).reshape(shape)

    cu, cb = grid('converged_unicycle').astype(bool), grid('converged_brockett').astype(bool)
    X, Y = np.meshgrid(xs, ys)
    dist = np.broadcast_to(np.hypot(X, Y), shape[1:])
    far = float(dist.max())
    edges = np.asarray(distance_bins if distance_bins is not None
                       else np.linspace(0.0, far * (1 + 1e-12), 5), dtype=float)
    out = {'alpha': float(alpha), 'delays': delays, 'xs': xs, 'ys': ys, 'thetas': thetas,
           'goal': list(map(float, goal)), 'engine': engine,
           'brockett_engine': BROCKETT_ENGINE[engine], 'order': order,
           'step': float(step) if engine == 'twin' else None, 't_final': float(t_final),
           'window': None if window is None else list(map(float, window)),
           'converged_unicycle': cu, 'converged_brockett': cb, 'distance_edges': edges,
           'per_delay': []}
    for i, tau in enumerate(delays):
        u, b = cu[i], cb[i]
        differ = u != b
        ring = np.digitize(dist, edges) - 1
        row = {'delay': tau, 'poses': int(u.size),
               'fraction_unicycle': float(u.mean()), 'fraction_brockett': float(b.mean()),
               'only_unicycle': int((u & ~b).sum()), 'only_brockett': int((b & ~u).sum()),
               'agreement': float(1.0 - differ.mean()),
               'nearest_disagreement': float(dist[differ].min()) if differ.any() else None,
               'ring_fraction_unicycle': [float(u[ring == k].mean()) if (ring == k).any()
                                          else None for k in range(len(edges) - 1)],
               'ring_fraction_brockett': [float(b[ring == k].mean()) if (ring == k).any()
                                          else None for k in range(len(edges) - 1)]}
        if window is not None:
            ru, rb = grid('rate_unicycle')[i], grid('rate_brockett')[i]
            both = u & b & np.isfinite(ru) & np.isfinite(rb)
            d = np.abs(ru - rb)[both]
            row.update(median_rate_unicycle=float(np.median(ru[both])) if both.any() else None,
                       median_rate_brockett=float(np.median(rb[both])) if both.any() else None,
                       median_rate_difference=float(np.median(d)) if d.size else None,
                       max_rate_difference=float(d.max()) if d.size else None)
        out['per_delay'].append(row)
    out['wall_time'] = time.perf_counter() - wall0
    return to_jsonable(out)


def _neighbour_pairs(shape):
    """Index pairs (a, b) of an array [..][y][x]: a[k] and b[k] are x-y neighbours."""
    for axis in (-2, -1):
        a, b = [slice(None)] * len(shape), [slice(None)] * len(shape)
        a[axis], b[axis] = slice(1, shape[axis]), slice(0, shape[axis] - 1)
        yield tuple(a), tuple(b)


def basin_edges(converged):
    """
    Poses of a [theta][y][x] classification with an x-y neighbour classified otherwise.

    The 4-neighbourhood in (y, x) at the same heading; a bool array of the same shape.
    """
    c = np.asarray(converged, dtype=bool)
    out = np.zeros_like(c)
    for a, b in _neighbour_pairs(c.shape):
        d = c[a] != c[b]
        out[a] |= d
        out[b] |= d
    return out


def grow(mask):
    """Return ``mask`` [theta][y][x] with its x-y 4-neighbours (same heading) added."""
    m = np.asarray(mask, dtype=bool)
    out = m.copy()
    for a, b in _neighbour_pairs(m.shape):
        out[a] |= m[b]
        out[b] |= m[a]
    return out


def check_sample(converged_unicycle, converged_brockett, n_boundary, n_random, seed=0):
    """
    Pick the poses of a basin grid [theta][y][x] to check: near the boundary, and a few others.

    Near the boundary: the poses the two loops classify differently and their
    x-y neighbours (:func:`grow`); if these are fewer than ``n_boundary``,
    topped up with the poses on either loop's basin edge
    (:func:`basin_edges`).  Then ``n_random`` of the remaining poses.  Each
    group is drawn without replacement by ``numpy.random.default_rng(seed)``.

    Returns
    -------
    (indices, near): the flat indices into the grid, increasing, and whether
    each lies next to the boundary (in either tier; a pose of the others may).

    """
    cu = np.asarray(converged_unicycle, dtype=bool)
    cb = np.asarray(converged_brockett, dtype=bool)
    if cu.shape != cb.shape:
        raise ValueError(f'the two classifications differ in shape: {cu.shape}, {cb.shape}')
    rng = np.random.default_rng(seed)
    chosen = np.zeros(cu.size, dtype=bool)
    tiers = (grow(cu != cb).ravel(), (basin_edges(cu) | basin_edges(cb)).ravel())
    for tier in tiers:
        pool = np.flatnonzero(tier & ~chosen)
        k = min(int(n_boundary) - int(chosen.sum()), pool.size)
        if k > 0:
            chosen[rng.choice(pool, k, replace=False)] = True
    near = tiers[0] | tiers[1]
    pool = np.flatnonzero(~chosen)
    k = min(int(n_random), pool.size)
    if k > 0:
        chosen[rng.choice(pool, k, replace=False)] = True
    idx = np.flatnonzero(chosen)
    return idx, near[idx]


def reference_check(basin, n_boundary=12, n_random=4, seed=0) -> dict:
    """
    Classify a subsample of a :func:`parking_basin` grid again, by the reference engines.

    For each tau of ``basin``: the poses of :func:`check_sample` (near the
    boundary, and a few others; ``seed``), both loops on the continuous
    reference engines (the unicycle loop's and the Brockett DDE's), same
    alpha, goal, order and T as the basin, the package's convergence rule.

    Returns
    -------
    dict with, per tau: the grid ``indices`` ([theta, y, x] each), ``poses``,
    ``near_boundary`` (per pose), the basin's and the reference's
    classifications (``basin_unicycle``, ``reference_unicycle``,
    ``basin_brockett``, ``reference_brockett``), ``agree_unicycle`` and
    ``agree_brockett`` (how many poses the reference classifies as the basin
    does), ``basin_differ`` and ``reference_differ`` (how many the two loops
    classify differently), ``differ_in_both`` (differently in both),
    ``reference_only_unicycle`` and ``reference_only_brockett`` (parked by one
    loop only, on the reference), and ``checked``.

    """
    xs, ys = np.asarray(basin['xs'], dtype=float), np.asarray(basin['ys'], dtype=float)
    thetas, goal = list(basin['thetas']), tuple(basin['goal'])
    grid = np.stack([pose_grid(xs, ys, th, goal) for th in thetas]).reshape(-1, 3)
    shape = (len(thetas), ys.size, xs.size)
    law = ParkingLaw(basin['alpha'], goal, basin['order'])
    wall0 = time.perf_counter()
    rows = []
    for i, tau in enumerate(basin['delays']):
        cu = np.asarray(basin['converged_unicycle'][i], dtype=bool)
        cb = np.asarray(basin['converged_brockett'][i], dtype=bool)
        idx, near = check_sample(cu, cb, n_boundary, n_random, seed)
        P = grid[idx]
        tu, tb = cu.ravel()[idx], cb.ravel()[idx]
        if idx.size:
            ru = np.atleast_1d(run_parking(P, law, tau, basin['t_final'],
                                           engine='reference').converged())
            rb = np.atleast_1d(brockett_run(to_brockett(P, goal), basin['alpha'], tau,
                                            basin['t_final'], engine='reference',
                                            order=basin['order']).converged)
        else:
            ru = rb = np.zeros(0, dtype=bool)
        rows.append({'delay': float(tau), 'checked': int(idx.size),
                     'indices': np.stack(np.unravel_index(idx, shape), axis=-1).reshape(-1, 3),
                     'poses': P, 'near_boundary': near,
                     'basin_unicycle': tu, 'reference_unicycle': ru,
                     'basin_brockett': tb, 'reference_brockett': rb,
                     'agree_unicycle': int((tu == ru).sum()),
                     'agree_brockett': int((tb == rb).sum()),
                     'basin_differ': int((tu != tb).sum()),
                     'reference_differ': int((ru != rb).sum()),
                     'differ_in_both': int(((tu != tb) & (ru != rb)).sum()),
                     'reference_only_unicycle': int((ru & ~rb).sum()),
                     'reference_only_brockett': int((rb & ~ru).sum())})
    return to_jsonable({'basin_engine': basin['engine'], 'seed': int(seed),
                        'n_boundary': int(n_boundary), 'n_random': int(n_random),
                        'per_delay': rows, 'wall_time': time.perf_counter() - wall0})


def parking_rates(poses, alpha, delays, *, goal=(0.0, 0.0, 0.0), engine='reference',
                  step=DEFAULT_STEP, window=(5.0, 20.0), order='consistent',
                  trajectories=False) -> dict:
    """
    Decay rates of ||Brockett state|| on ``window``: unicycle loop and Brockett DDE, per tau.

    Both runs last ``window[1]``; the fit is :func:`.fitting.fit_rates` (as in
    :mod:`.rate`), rho_tau (Lambert W) beside it, never in its place.
    ``trajectories=True`` adds t and the two norms.

    Returns
    -------
    dict with poses, delays, per tau: rate_unicycle, rate_brockett (per pose),
    converged_unicycle, converged_brockett, rho_delay, and the largest
    |rate difference| over the poses both loops park.

    """
    check_engine(engine)
    P = np.atleast_2d(check_poses(poses, 'poses'))
    t1 = float(window[1])
    law = ParkingLaw(alpha, goal, order)
    rows = []
    for tau in np.ravel(delays).astype(float):
        uni = run_parking(P, law, tau, t1, engine=engine, step=step)
        bro = brockett_run(to_brockett(P, goal), alpha, tau, t1, engine=engine, step=step,
                           order=order)
        nu = np.linalg.norm(uni.brockett(), axis=-1)
        nb = np.linalg.norm(bro.y, axis=1)
        ru, rb = fit_rates(uni.t, nu, window)[0], fit_rates(bro.t, nb, window)[0]
        cu, cb = uni.converged(), bro.converged
        both = cu & cb
        row = {'delay': float(tau), 'rate_unicycle': ru, 'rate_brockett': rb,
               'converged_unicycle': cu, 'converged_brockett': cb,
               'rho_delay': float(theory.rho_delay(alpha, tau)) if tau > 0
               else float(theory.rho_0(alpha)),
               'max_rate_difference': float(np.max(np.abs(ru - rb)[both])) if both.any()
               else None, 'n_switches': uni.n_switches}
        if trajectories:
            row.update(t=uni.t, norm_unicycle=nu, t_brockett=bro.t, norm_brockett=nb)
        rows.append(row)
    return to_jsonable({'poses': P, 'alpha': float(alpha), 'goal': list(map(float, goal)),
                        'engine': engine, 'brockett_engine': BROCKETT_ENGINE[engine],
                        'window': list(map(float, window)), 'per_delay': rows})


# --------------------------------------------------------------------------
# One scenario: the summary of `delaystab park`
# --------------------------------------------------------------------------

def time_within(t, position_error, heading_error_deg, position_tol=POSITION_TOL,
                heading_tol_deg=HEADING_TOL_DEG):
    """
    First output time from which the robot stays within both tolerances, None if never.

    Judged on the recorded samples (the last one must be within).
    """
    inside = (np.asarray(position_error) <= position_tol) & \
        (np.asarray(heading_error_deg) <= heading_tol_deg)
    if not inside.size or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0] if not outside.size else t[outside[-1] + 1])


def summarize_parking(result, *, window=None, png=None, position_tol=POSITION_TOL,
                      heading_tol_deg=HEADING_TOL_DEG, title=None) -> dict:
    """
    Plain-JSON summary of one parking run (any result with ``t``, ``poses``, ``law``, ...).

    ``result`` is a single-pose :class:`~delaystab_ros.core.unicycle.ParkingResult`
    (or any object with its fields: t, initial_pose, poses, final_pose,
    commands, n_switches, law, delay, effective_delay, step, engine,
    max_norm, status, message).  ``window`` (default: the last three
    quarters of the run) is where the rate of ||Brockett state|| is fitted.

    Returns
    -------
    dict with engine, initial_pose, goal, final_pose, final_position_error (m),
    final_heading_error_deg, converged (the package's rule on the Brockett
    states), rate and fit_rms, rho_delay (Lambert W, beside it),
    time_to_tolerance (first time from which the error stays within
    ``position_tol`` m and ``heading_tol_deg`` degrees, None if never),
    n_switches, peak |v| and |omega|, final Brockett state, and ``png``.

    """
    if np.ndim(result.final_pose) != 1:
        raise ValueError('summarize_parking takes a run of one pose, got a batch')
    law = result.law
    t = np.asarray(result.t, dtype=float)
    e = goal_error(result.poses, law.goal)
    pos = np.hypot(e[:, 0], e[:, 1])
    head = np.degrees(np.abs(e[:, 2]))
    ef = goal_error(result.final_pose, law.goal)
    t_end = float(t[-1]) if t.size else 0.0
    win = (0.25 * t_end, t_end) if window is None else tuple(map(float, window))
    rate, rms = fit_rates(t, np.linalg.norm(to_brockett(result.poses, law.goal), axis=-1)[None],
                          win)
    cmd = np.asarray(result.commands, dtype=float).reshape(-1, 2)
    tau = float(result.delay)
    out = {
        'engine': result.engine, 'status': int(result.status), 'message': result.message,
        'initial_pose': result.initial_pose, 'goal': law.goal, 'alpha': law.alpha,
        'order': law.order, 'limits': law.limits.as_dict(), 'delay': tau,
        'effective_delay': float(result.effective_delay),
        'step': None if result.step is None else float(result.step), 't_final': t_end,
        'final_pose': result.final_pose,
        'final_position_error': float(math.hypot(ef[0], ef[1])),
        'final_heading_error_deg': float(math.degrees(abs(ef[2]))),
        'converged': bool(result.converged()),
        'rate': float(rate[0]), 'fit_rms': float(rms[0]), 'rate_window': list(win),
        'rho_delay': float(theory.rho_delay(law.alpha, tau)) if tau > 0
        else float(theory.rho_0(law.alpha)),
        'position_tolerance': position_tol, 'heading_tolerance_deg': heading_tol_deg,
        'time_to_tolerance': time_within(t, pos, head, position_tol, heading_tol_deg),
        'n_switches': int(result.n_switches),
        'peak_speed': float(np.max(np.abs(cmd[:, 0]), initial=0.0)),
        'peak_turn_rate': float(np.max(np.abs(cmd[:, 1]), initial=0.0)),
        'final_brockett_state': to_brockett(result.final_pose, law.goal),
    }
    if png is not None:
        plot_parking(result, out, png, title=title)
        out['png'] = png
    return to_jsonable(out)


def park_scenario(initial_pose, goal=(0.0, 0.0, 0.0), *, delay=0.1, alpha=1.0, limits=None,
                  engine='twin', step=DEFAULT_STEP, t_final=20.0, order='consistent',
                  window=None, png=None, position_tol=POSITION_TOL,
                  heading_tol_deg=HEADING_TOL_DEG) -> dict:
    """
    Park one pose at ``goal`` on the 'twin' or 'reference' engine: :func:`summarize_parking`.

    ``limits`` is a :class:`~delaystab_ros.core.unicycle.Limits` or a dict of
    its fields (0 = no limit).  The twin records every step (h = ``step``);
    the reference outputs every 0.01 s.
    """
    check_engine(engine)
    if isinstance(limits, dict):
        limits = Limits(**limits)
    law = ParkingLaw(alpha, goal, order, limits)
    pose = check_poses(initial_pose, 'initial_pose')
    if pose.shape != (3,):
        raise ValueError(f'initial_pose must be one pose (x, y, theta), got shape {pose.shape}')
    wall0 = time.perf_counter()
    if engine == 'twin':
        res = simulate_parking_sampled(pose, law, delay, t_final, step)
    else:
        res = simulate_parking_reference(pose, law, delay, t_final)
    out = summarize_parking(res, window=window, png=png, position_tol=position_tol,
                            heading_tol_deg=heading_tol_deg)
    out['wall_time'] = time.perf_counter() - wall0
    return out


def draw_path(ax, poses, *, arrows=12, color=None, label=None, scale=None):
    """Draw an x-y path with heading arrows (``arrows`` along it) on a matplotlib axis."""
    p = np.asarray(poses, dtype=float)
    line, = ax.plot(p[:, 0], p[:, 1], '-', lw=1.2, color=color, label=label)
    c = line.get_color()
    span = max(float(np.ptp(p[:, 0])), float(np.ptp(p[:, 1])), 1e-3)
    length = 0.06 * span if scale is None else scale
    # arrows evenly spaced along the arc length, where the robot actually moves
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1])))])
    idx = np.unique(np.searchsorted(s, np.linspace(0.0, s[-1], arrows)).clip(0, len(p) - 1))
    ax.quiver(p[idx, 0], p[idx, 1], np.cos(p[idx, 2]) * length, np.sin(p[idx, 2]) * length,
              angles='xy', scale_units='xy', scale=1.0, color=c, width=0.004)
    ax.plot(p[0, 0], p[0, 1], 'o', color=c, ms=5)
    return c


def plot_parking(result, summary, png, title=None):
    """Draw the x-y path with heading arrows, and the errors against time, as a PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    law = result.law
    g = law.goal
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5))
    draw_path(ax, result.poses, label='path (arrows: heading)')
    span = max(float(np.ptp(np.append(result.poses[:, 0], g[0]))),
               float(np.ptp(np.append(result.poses[:, 1], g[1]))), 0.1)
    ax.quiver([g[0]], [g[1]], [math.cos(g[2]) * 0.1 * span], [math.sin(g[2]) * 0.1 * span],
              angles='xy', scale_units='xy', scale=1.0, color='k', width=0.006)
    ax.plot(g[0], g[1], 'k*', ms=12, label='goal')
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.legend(fontsize=8)
    ax.set_title(title or (f"{summary['engine']}: tau = {summary['delay']:g} s, "
                           f"alpha = {summary['alpha']:g}"
                           + (f", h = {summary['step']:g} s" if summary['step'] else '')),
                 fontsize=10)
    e = goal_error(result.poses, g)
    t = np.asarray(result.t)
    bx.semilogy(t, np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-16), label='position error [m]')
    bx.semilogy(t, np.maximum(np.degrees(np.abs(e[:, 2])), 1e-16),
                label='heading error [deg]')
    bx.axhline(summary['position_tolerance'], color='C0', ls=':', lw=0.8)
    bx.axhline(summary['heading_tolerance_deg'], color='C1', ls=':', lw=0.8)
    if summary['time_to_tolerance'] is not None:
        bx.axvline(summary['time_to_tolerance'], color='k', ls='--', lw=0.8,
                   label=f"within {summary['position_tolerance']:g} m / "
                         f"{summary['heading_tolerance_deg']:g} deg from "
                         f"t = {summary['time_to_tolerance']:.2f} s")
    bx.set_xlabel('t [s]')
    bx.set_title(f"final error {summary['final_position_error']:.3g} m, "
                 f"{summary['final_heading_error_deg']:.3g} deg; rate {summary['rate']:.3f}; "
                 f"{'parked' if summary['converged'] else 'not parked'}", fontsize=10)
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
