"""The paper's numerical experiments, as plain functions on an engine.

Every function returns a dict of plain floats / bools / lists so results can
be written to YAML/JSON or compared across engines.  The engine is picked by
name in ONE place, :func:`run_engine`:

* ``'reference'``: the continuous DDE engine (:func:`dde.solve_dde`);
* ``'sampled'``: the sampled-data twin (:func:`sampled.simulate_sampled`,
  with a sampling ``step``), i.e. what the ROS node graph computes.

Experiments
-----------
* :func:`basin_boundary_coefficient`: the boundary |z| = C (x^2 + y^2) of
  R^{iota+}_{alpha,tau} (Figures "convergence_boundary", "more_boundaries"),
  against the first-order prediction alpha / (2 (1 - tau - alpha^2 tau))
  (ERRATA 3) and the undelayed alpha / 2 (ERRATA 1).
* :func:`convergence_rate`: measured decay rate of ||T_t(iota+(p))|| next to
  the Lambert-W rate rho_tau of Theorem IV.1 (ERRATA 8: side by side, never one
  in place of the other).
* :func:`so3_final_log_norm`: log ||y(T)|| of the so(3) example (Section VI-A).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.special import lambertw

from .dde import solve_dde
from .sampled import simulate_sampled
from .systems import planar, so3, so3_to_state

ENGINES = ('reference', 'sampled')
DEFAULT_SAMPLED_STEP = 1e-3


# --------------------------------------------------------------------------
# Engine dispatch: the only place that knows the engines
# --------------------------------------------------------------------------

def run_engine(engine, system, alpha, delay, initial_states, t_final, *, history='iota+',
               order='consistent', t_eval=None, step=None, **options) -> dict:
    """Run one engine on a batch and return a common dict.

    Parameters
    ----------
    engine : {'reference', 'sampled'}
    step : float, optional
        Sampling step of the 'sampled' engine (default 1e-3); ignored by the
        reference engine, whose accuracy is set by ``steps_per_delay`` and
        ``degree`` in ``options``.
    t_eval : array_like, optional
        Output times for the reference engine; the sampled engine records its
        own grid (every ``record_every`` steps, an option) instead.

    Returns
    -------
    dict with ``t`` (n,), ``y`` (batch, dim, n), ``final_state`` (batch, dim),
    ``n_switches`` (batch,), ``step`` (float), ``engine``, ``success``.
    """
    if engine == 'reference':
        res = solve_dde(system, alpha, delay, initial_states, t_final, history=history,
                        order=order, t_eval=t_eval, **options)
        return dict(t=res.t, y=res.y, final_state=res.final_state,
                    # switches in [0, t_final], as the sampled engine counts them
                    n_switches=np.array([int(np.sum(s <= t_final)) for s in res.switch_times]),
                    step=res.step, engine=engine, success=res.success)
    if engine == 'sampled':
        h = DEFAULT_SAMPLED_STEP if step is None else float(step)
        res = simulate_sampled(system, alpha, delay, initial_states, t_final, h,
                               history=history, order=order, **options)
        return dict(t=res.t, y=res.y, final_state=res.final_state, n_switches=res.switch_counts,
                    step=h, engine=engine, success=res.success)
    raise ValueError(f'unknown engine {engine!r}; expected one of {ENGINES}')


# --------------------------------------------------------------------------
# Theory next to the measurements
# --------------------------------------------------------------------------

def first_order_coefficient(alpha, delay) -> float:
    """alpha / (2 (1 - tau - alpha^2 tau)) (eq:predicted_boundary, ERRATA 3); inf if <= 0."""
    den = 2.0 * (1.0 - delay - alpha ** 2 * delay)
    return float(alpha / den) if den > 0 else math.inf


def lambert_rate(alpha, delay) -> float:
    """rho_tau = min_i -(1/tau) Re W0(lambda_i tau), lambda = -1 +- i alpha (Theorem IV.1).

    The decay rate of dx/dt = A x(t - tau) with constant sign of z; the
    tau -> 0 limit is |Re lambda| = 1.
    """
    tau = float(delay)
    if tau == 0.0:
        return 1.0
    lams = (-1.0 + 1j * alpha, -1.0 - 1j * alpha)
    return float(min(-(lambertw(lam * tau, 0)).real / tau for lam in lams))


# --------------------------------------------------------------------------
# Basin boundary
# --------------------------------------------------------------------------

def basin_boundary_coefficient(alpha, delay, history='iota+', engine='reference', *,
                               eps=1e-6, tail=1e-14, z0=None, verify=True, step=None,
                               order='consistent', **options) -> dict:
    """Coefficient C of the basin boundary |z| = C (x^2 + y^2) for history iota+.

    Method.  By rotation equivariance (Prop. equivariant) take y0 = 0, and by
    the scaling (x, y, z, t) -> (l x, l y, l^2 z, t) take x0 = 1.  For z0 large
    z keeps its sign, the (x, y) dynamics are the linear DDE
    dw/dt = -(1 + i alpha) w(t - tau), independent of z0, and z(inf) = z0 - C:
    one run gives C = z0 - z(T).  T is such that exp(-2 rho_tau T) = ``tail``
    (rho_tau from Lambert W), so r(T)^2 is negligible RELATIVE to C; the run
    checks that z kept its sign (no zero crossing).

    Verification.  Two runs at z0 = C (1 - eps) and C (1 + eps), to 2 T: the
    first must converge (z -> 0), the second must not (z -> C eps).  A run
    counts as converged when |z(2T)| < 1e-2 C eps, i.e. the decision is made
    relative to the size of the non-converged limit, not by an absolute
    tolerance (z scales like r^2).  With eps = 1e-6 this brackets C to six
    significant digits independently of the single-run value.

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
    rho = lambert_rate(alpha, tau)
    c1 = first_order_coefficient(alpha, tau)
    out = dict(alpha=alpha, delay=tau, history=history, engine=engine,
               first_order_coefficient=c1, undelayed_coefficient=alpha / 2.0, rho_delay=rho,
               eps=float(eps))
    if not rho > 0:
        # The (x, y) part does not decay: no basin boundary of this form.
        out.update(boundary_coefficient=math.nan, bracket=[math.nan, math.nan], verified=False,
                   lo_converged=False, hi_converged=False, exceeds_first_order=False,
                   exceeds_undelayed=False, step=step, message='linear part not decaying')
        return out
    T = math.log(1.0 / tail) / (2.0 * rho)
    guess = max(alpha / 2.0, c1 if math.isfinite(c1) else 0.0)
    z_start = 2.0 * guess + 1.0 if z0 is None else float(z0)
    for _ in range(6):
        run = run_engine(engine, system, alpha, tau, [1.0, 0.0, z_start], T, history=history,
                         order=order, t_eval=np.linspace(0.0, T, 2001), step=step, **options)
        z = run['y'][0, 2]
        kept = bool(np.all(z > 0) and run['n_switches'][0] == 0)
        if kept:
            break
        z_start *= 2.0
    fs = run['final_state'][0]
    C = float(z_start - fs[2])
    out.update(boundary_coefficient=C, step=run['step'], z0_run=z_start, t_final=T,
               z_kept_sign=kept, tail_relative=float((fs[0] ** 2 + fs[1] ** 2) / C),
               exceeds_first_order=bool(C > c1), exceeds_undelayed=bool(C > alpha / 2.0))
    lo, hi = C * (1.0 - eps), C * (1.0 + eps)
    out['bracket'] = [lo, hi]
    if verify:
        pair = run_engine(engine, system, alpha, tau, [[1.0, 0.0, lo], [1.0, 0.0, hi]], 2 * T,
                          history=history, order=order, step=step, **options)
        zf = pair['final_state'][:, 2]
        converged = np.abs(zf) < 1e-2 * C * eps
        out.update(lo_converged=bool(converged[0]), hi_converged=bool(converged[1]),
                   z_final_lo=float(zf[0]), z_final_hi=float(zf[1]),
                   verified=bool(converged[0] and not converged[1]))
    return out


# --------------------------------------------------------------------------
# Convergence rate
# --------------------------------------------------------------------------

def convergence_rate(alpha, delay, initial_state=(1.0, 0.0, 0.25), window=(5.0, 20.0), *,
                     history='iota+', engine='reference', step=None, order='consistent',
                     min_rate=0.05, z_ratio=10.0, n_points=301, **options) -> dict:
    """Measured decay rate of ||T_t(iota+(p))|| next to the Lambert-W rate.

    ``rate`` is minus the least-squares slope of log ||state(t)|| on
    ``window`` (Figures trajectory_decay, exponential_contour).  ``converged``
    is True when rate > ``min_rate`` (||state|| decaying) and
    |z(t_end)| <= ``z_ratio`` (x^2 + y^2)(t_end): z -> 0 at the pace of r^2, as
    in the hysteresis band, rather than to a nonzero limit z* (then
    |z| / r^2 -> inf).  The test is relative to r^2 because z scales like r^2
    (no absolute tolerance).  ``rho_delay`` is the Lambert-W rate of the linear part
    (Theorem IV.1) -- reported beside the measurement, never in its place
    (ERRATA 8: the sign of z chatters, so they differ).
    """
    system = planar()
    t0, t1 = map(float, window)
    p = np.asarray(initial_state, dtype=float)
    run = run_engine(engine, system, alpha, delay, p, t1, history=history, order=order,
                     t_eval=np.linspace(0.0, t1, max(n_points, 2)), step=step, **options)
    t = run['t']
    y = run['y'][0]
    sel = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    norms = np.linalg.norm(y[:, sel], axis=0)
    tw = t[sel]
    with np.errstate(divide='ignore'):
        logn = np.log(norms)
    finite = np.isfinite(logn)
    if finite.sum() >= 2:
        slope, icept = np.polyfit(tw[finite], logn[finite], 1)
        resid = float(np.sqrt(np.mean((logn[finite] - (slope * tw[finite] + icept)) ** 2)))
    else:
        slope, resid = math.nan, math.nan
    rate = float(-slope)
    fs = run['final_state'][0]
    z_final = float(fs[2])
    V_final = float(fs[0] ** 2 + fs[1] ** 2)
    converged = bool(rate > min_rate and abs(z_final) <= z_ratio * V_final)
    return dict(alpha=float(alpha), delay=float(delay), initial_state=p.tolist(),
                window=[t0, t1], rate=rate, fit_rms=resid, converged=converged,
                final_state=fs.tolist(), z_final=z_final, V_final=V_final,
                rho_delay=lambert_rate(alpha, delay), rho_undelayed=1.0, engine=engine,
                step=run['step'], n_switches=int(run['n_switches'][0]))


# --------------------------------------------------------------------------
# so(3) heatmap entry
# --------------------------------------------------------------------------

def so3_final_log_norm(alpha, delay, x=(0.2, 1.1, 1.1), y=(3.0, -0.2, 0.1), T=20.0, *,
                       order='consistent', history='iota', engine='reference', step=None,
                       **options) -> dict:
    """log ||y(T)|| for the so(3) example of Section VI-A (Figure so_3_heatmap).

    ``history='iota'`` is the derivative-consistent linear history whose
    assumed sign pattern is that of y(0).  ``order`` selects the law
    (ERRATA 7: 'consistent' is u = -x + alpha x cross sign(y)).  With
    ``engine='reference'`` and delay 0 this raises ValueError (no closed form
    for so(3)); use ``engine='sampled'``.
    """
    system = so3()
    state = so3_to_state(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    run = run_engine(engine, system, alpha, delay, state, float(T), history=history, order=order,
                     step=step, **options)
    fs = run['final_state'][0]
    norm_y = float(np.linalg.norm(system.y_part(fs)))
    return dict(alpha=float(alpha), delay=float(delay), T=float(T), order=order, history=history,
                engine=engine, step=run['step'], log_norm_y=math.log(norm_y) if norm_y > 0
                else -math.inf, norm_y=norm_y, final_x=fs[:3].tolist(),
                n_switches=int(run['n_switches'][0]))
