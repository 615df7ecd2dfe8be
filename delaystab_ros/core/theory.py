"""
First-order theory of the delayed planar law (Sections IV and V), corrected.

For a small delay tau the paper replaces the delayed state by its first-order
Taylor expansion (eq:first_order_taylor), which turns the delayed law
(eq:delayed_controls) into the implicit, discontinuous system
(eq:coupled_uv).  Wherever the sign of z - tau (x v - y u) is constant that
system is linear, with the solutions (eq:positive_controls) on P+ and
(eq:negative_controls) on P-.  Everything below follows from two constants,

    kappa = (1 - tau)^2 + alpha^2 tau^2,    c = tau alpha^2 + tau - 1,

(``kappa`` and ``rate_constant``) and from the complex form of the controls:
with w = x + i y and q = +1 on P+, q = -1 on P-,

    u_q + i v_q = (c - i q alpha) w / kappa,

so dV/dt = 2 c V / kappa (eq:V_dynamics) and dz/dt = Im(conj(w) dw/dt) =
-q alpha V / kappa (eq:z_dynamics as corrected by ERRATA 2).

The printed paper contradicts itself in several places (ERRATA.md).  The
functions here implement the consistent form; each contradicted formula is
also given under a ``printed_`` name so tests and reports can show the
contradiction instead of silently hiding it:

* ERRATA 1  -- :func:`in_undelayed_basin` vs :func:`printed_in_undelayed_basin`
* ERRATA 2  -- :func:`z_rate` vs :func:`printed_z_rate`
* ERRATA 3  -- :func:`in_predicted_basin` vs :func:`printed_in_predicted_basin`
* ERRATA 6  -- :func:`switching_time` vs :func:`printed_switching_time`
* ERRATA 8  -- :func:`rho_delay` (spectral rate of the linear DDE; the
  measured rate of the nonlinear DDE is a different number, computed
  elsewhere and reported next to this one, never in its place).

Section V (Theorem IV.1 of Moradian et al.) is covered by :func:`eigenvalues`,
:func:`rho_delay`, :func:`rho_0`, :func:`tau_bar` and
:func:`argument_condition`; :func:`dominant_mode_coefficient` is a
delay-exact companion of the first-order basin coefficient.

Conventions: ``alpha`` and ``delay`` (the paper's tau) broadcast against the
other arguments; a planar ``state`` is an array of shape ``(..., 3)`` holding
(x, y, z) as in :mod:`delaystab_ros.core.systems`.  Nothing here imports
rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import lambertw

from .feedback import first_order_controls, law_gain
from .systems import planar

__all__ = [
    'kappa', 'rate_constant',
    'positive_controls', 'negative_controls', 'mode_controls',
    'positive_zone_boundary', 'negative_zone_boundary',
    'in_positive_zone', 'in_negative_zone',
    'positive_zone_first_form', 'negative_zone_first_form', 'zone_forms_agree',
    'V_rate', 'z_rate', 'printed_z_rate',
    'undelayed_basin_coefficient', 'predicted_basin_coefficient',
    'in_undelayed_basin', 'in_predicted_basin',
    'printed_in_undelayed_basin', 'printed_in_predicted_basin',
    'HybridModel', 'HybridResult',
    'switching_time', 'printed_switching_time',
    'eigenvalues', 'rho_delay', 'rho_0', 'tau_bar', 'argument_condition',
    'dominant_mode_exponent', 'dominant_mode_coefficient',
    'summary',
]

MODES = (1, -1)


# ---------------------------------------------------------------------------
# Constants
# ---------------------------------------------------------------------------

def kappa(alpha, delay):
    """
    Return kappa = (1 - tau)^2 + alpha^2 tau^2.

    The determinant of the linear system (eq:coupled_uv) at constant sign,
    i.e. the common denominator of (eq:positive_controls) and
    (eq:negative_controls).  It is > 0 unless alpha = 0 and tau = 1, so the
    first-order controls are always uniquely defined.

    Parameters
    ----------
    alpha : float or array_like
        Gain of the switching term of (eq:no_delay_control).
    delay : float or array_like
        The delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    alpha = np.asarray(alpha, dtype=float)
    tau = np.asarray(delay, dtype=float)
    return (1.0 - tau) ** 2 + alpha ** 2 * tau ** 2


def rate_constant(alpha, delay):
    """
    Return c = tau alpha^2 + tau - 1, the numerator of (eq:V_dynamics).

    dV/dt = 2 c V / kappa, so the first-order model predicts decay of
    x^2 + y^2 iff c < 0, i.e. iff tau < 1 / (1 + alpha^2).  c = -1 at tau = 0.

    Parameters
    ----------
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    alpha = np.asarray(alpha, dtype=float)
    tau = np.asarray(delay, dtype=float)
    return tau * alpha ** 2 + tau - 1.0


def _V(x, y):
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    return x ** 2 + y ** 2


def _check_mode(mode):
    mode = np.asarray(mode)
    if not np.all(np.isin(mode, MODES)):
        raise ValueError(f'mode must be +1 or -1, got {mode}')
    return mode.astype(float)


def _split_state(state):
    state = np.asarray(state, dtype=float)
    if state.shape[-1:] != (3,):
        raise ValueError(f'planar state must have length 3 (x, y, z), got shape {state.shape}')
    return state[..., 0], state[..., 1], state[..., 2]


# ---------------------------------------------------------------------------
# Controls of the first-order model (eq:coupled_uv)
# ---------------------------------------------------------------------------

def mode_controls(x, y, alpha, delay, mode):
    """
    Solution (u_q, v_q) of (eq:coupled_uv) when the sign there is ``mode``.

    With the sign of z - tau (x v - y u) fixed to q, (eq:coupled_uv) is the
    linear system

        (1 - tau) u + q alpha tau v = -x + q alpha y,
        -q alpha tau u + (1 - tau) v = -y - q alpha x,

    of determinant kappa, whose solution is u + i v = (c - i q alpha) w / kappa
    with w = x + i y.  q = +1 gives (eq:positive_controls), q = -1 gives
    (eq:negative_controls).

    Parameters
    ----------
    x, y : float or array_like
        The current (not delayed) planar coordinates.
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.
    mode : {+1, -1} or array_like of them
        The sign q assumed in (eq:coupled_uv).

    Returns
    -------
    u, v : ndarray or float

    """
    q = _check_mode(mode)
    x, y, alpha, delay, q = np.broadcast_arrays(*(np.asarray(v, dtype=float)
                                                  for v in (x, y, alpha, delay, q)))
    # The package's one law, first order in tau (feedback.first_order_controls);
    # the closed form above is what it evaluates to (test_theory.py).
    system = planar()
    u = first_order_controls(system, np.stack([x, y], axis=-1), q[..., None],
                             law_gain(system, alpha), delay)
    return u[..., 0], u[..., 1]


def positive_controls(x, y, alpha, delay):
    """
    (u+, v+) of (eq:positive_controls), valid on P+ (eq:positive_zone).

    u+ = ((tau alpha^2 - 1 + tau) x + alpha y) / kappa,
    v+ = (-alpha x + (tau alpha^2 - 1 + tau) y) / kappa.

    These are also the slopes mu+, nu+ of the history embedding iota+
    (ERRATA 5).

    Parameters
    ----------
    x, y, alpha, delay : float or array_like
        Planar coordinates x, y, gain of the switching term, delay tau >= 0.

    Returns
    -------
    u_plus, v_plus : ndarray or float

    """
    return mode_controls(x, y, alpha, delay, 1)


def negative_controls(x, y, alpha, delay):
    """
    (u-, v-) of (eq:negative_controls), valid on P- (eq:negative_zone).

    u- = ((tau alpha^2 - 1 + tau) x - alpha y) / kappa,
    v- = (alpha x + (tau alpha^2 - 1 + tau) y) / kappa.

    They solve (eq:coupled_uv) where z < tau (x v - y u); the paper's second
    bullet prints "z > tau(xv - yu)" (ERRATA 4), the region it then states,
    (eq:negative_zone), is the right one.

    Parameters
    ----------
    x, y, alpha, delay : float or array_like
        Planar coordinates x, y, gain of the switching term, delay tau >= 0.

    Returns
    -------
    u_minus, v_minus : ndarray or float

    """
    return mode_controls(x, y, alpha, delay, -1)


# ---------------------------------------------------------------------------
# Switching curves (eq:positive_zone, eq:negative_zone)
# ---------------------------------------------------------------------------

def positive_zone_boundary(x, y, alpha, delay):
    """
    Return z on the boundary of P+: z = -alpha tau V / kappa (eq:positive_zone).

    P+ = {z > boundary}.  This is also the guard Sigma_+^- of the hybrid
    model (mode +1 jumps to -1 on it).

    Parameters
    ----------
    x, y, alpha, delay : float or array_like
        Planar coordinates x, y, gain of the switching term, delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    alpha = np.asarray(alpha, dtype=float)
    tau = np.asarray(delay, dtype=float)
    return -alpha * tau * _V(x, y) / kappa(alpha, tau)


def negative_zone_boundary(x, y, alpha, delay):
    """
    Return z on the boundary of P-: z = +alpha tau V / kappa (eq:negative_zone).

    P- = {z < boundary}; the guard Sigma_-^+ (mode -1 jumps to +1 on it).
    For alpha tau > 0, P+ and P- overlap in the band between the two curves,
    the hysteresis region of Fig. fig:delay_phase.

    Parameters
    ----------
    x, y, alpha, delay : float or array_like
        Planar coordinates x, y, gain of the switching term, delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    return -positive_zone_boundary(x, y, alpha, delay)


def in_positive_zone(state, alpha, delay):
    """
    Whether ``state`` lies in P+ (eq:positive_zone, second form).

    Parameters
    ----------
    state : array_like, shape (..., 3)
        Planar states (x, y, z).
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray of bool, shape (...)

    """
    x, y, z = _split_state(state)
    return z > positive_zone_boundary(x, y, alpha, delay)


def in_negative_zone(state, alpha, delay):
    """
    Whether ``state`` lies in P- (eq:negative_zone).

    Parameters
    ----------
    state : array_like, shape (..., 3)
        Planar states (x, y, z).
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray of bool, shape (...)

    """
    x, y, z = _split_state(state)
    return z < negative_zone_boundary(x, y, alpha, delay)


def positive_zone_first_form(x, y, alpha, delay):
    """
    Return tau (x v+ - y u+): the threshold of the first form of (eq:positive_zone).

    P+ = {z > tau (x v+ - y u+)}: the sign assumed in (eq:coupled_uv) is the
    sign actually produced by the controls.  :func:`zone_forms_agree` checks
    that it equals :func:`positive_zone_boundary` (the second form).

    Parameters
    ----------
    x, y, alpha, delay : float or array_like
        Planar coordinates x, y, gain of the switching term, delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    u, v = positive_controls(x, y, alpha, delay)
    return np.asarray(delay, dtype=float) * (x * v - y * u)


def negative_zone_first_form(x, y, alpha, delay):
    """
    Return tau (x v- - y u-): P- = {z < tau (x v- - y u-)} (ERRATA 4).

    Parameters
    ----------
    x, y, alpha, delay : float or array_like
        Planar coordinates x, y, gain of the switching term, delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    u, v = negative_controls(x, y, alpha, delay)
    return np.asarray(delay, dtype=float) * (x * v - y * u)


def zone_forms_agree(x, y, alpha, delay, rtol=1e-12):
    """
    Whether both forms of (eq:positive_zone) and of (eq:negative_zone) agree.

    The thresholds are quadratic in (x, y), so the comparison is relative to
    tau V / kappa (an absolute tolerance would pass trivially near the origin).

    Parameters
    ----------
    x, y, alpha, delay : float or array_like
        Planar coordinates x, y, gain of the switching term, delay tau >= 0.
    rtol : float
        Relative tolerance, relative to tau V / kappa.

    Returns
    -------
    bool

    """
    scale = np.asarray(delay, dtype=float) * _V(x, y) / kappa(alpha, delay)
    scale = np.maximum(np.abs(scale), np.finfo(float).tiny)
    plus = np.abs(positive_zone_first_form(x, y, alpha, delay)
                  - positive_zone_boundary(x, y, alpha, delay)) <= rtol * scale
    minus = np.abs(negative_zone_first_form(x, y, alpha, delay)
                   - negative_zone_boundary(x, y, alpha, delay)) <= rtol * scale
    return bool(np.all(plus) and np.all(minus))


# ---------------------------------------------------------------------------
# Rates (eq:V_dynamics, eq:z_dynamics)
# ---------------------------------------------------------------------------

def V_rate(V, alpha, delay):
    """
    dV/dt = 2 c V / kappa (eq:V_dynamics), in either mode.

    The mode only rotates w = x + i y (the term -i q alpha w / kappa), so V
    evolves the same way on P+ and P-.

    Parameters
    ----------
    V : float or array_like
        x^2 + y^2.
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    return 2.0 * rate_constant(alpha, delay) * np.asarray(V, dtype=float) / kappa(alpha, delay)


def z_rate(V, alpha, delay, mode=1):
    """
    dz/dt = x v_q - y u_q = -q alpha V / kappa (eq:z_dynamics, ERRATA 2).

    The printed (eq:z_dynamics) has an extra factor 2 (see
    :func:`printed_z_rate`); it contradicts (eq:positive_zone), where the same
    expression x v+ - y u+ appears as -alpha V / kappa.

    Parameters
    ----------
    V : float or array_like
        x^2 + y^2.
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.
    mode : {+1, -1}
        +1 on P+ (controls (eq:positive_controls)), -1 on P-.

    Returns
    -------
    ndarray or float

    """
    q = _check_mode(mode)
    alpha = np.asarray(alpha, dtype=float)
    return -q * alpha * np.asarray(V, dtype=float) / kappa(alpha, delay)


def printed_z_rate(V, alpha, delay, mode=1):
    """
    dz/dt as printed in (eq:z_dynamics): -2 q alpha V / kappa (wrong, ERRATA 2).

    Kept only to show the contradiction; use :func:`z_rate`.

    Parameters
    ----------
    V, alpha, delay : float or array_like
        V = x^2 + y^2, gain of the switching term and the delay tau >= 0.
    mode : {+1, -1}
        +1 on P+, -1 on P-.

    Returns
    -------
    ndarray or float

    """
    return 2.0 * z_rate(V, alpha, delay, mode)


# ---------------------------------------------------------------------------
# Basins (eq:region_no_delay, eq:predicted_boundary)
# ---------------------------------------------------------------------------

def undelayed_basin_coefficient(alpha):
    """
    Return alpha / 2: R_alpha = {|z| < (alpha/2)(x^2 + y^2)} (ERRATA 1).

    Under the undelayed law dV/dt = -2V and |dz/dt| = alpha V, so |z| can fall
    by at most the integral of alpha V0 e^{-2t}, i.e. alpha V0 / 2.

    Parameters
    ----------
    alpha : float or array_like
        Gain of the switching term.

    Returns
    -------
    ndarray or float

    """
    return np.asarray(alpha, dtype=float) / 2.0


def predicted_basin_coefficient(alpha, delay):
    """
    Return alpha / (2 (1 - tau - alpha^2 tau)), the first-order basin (ERRATA 3).

    In a fixed mode dz/dt = -q alpha V/kappa and V = V0 exp(2 c t / kappa)
    (eq:V_dynamics, eq:z_dynamics corrected by ERRATA 2), so the total fall
    of |z| is alpha V0 / (2 |c|) = alpha V0 / (2 (1 - tau - alpha^2 tau)) when
    c < 0.  It exceeds alpha / 2 for small tau > 0: the basin grows with the
    delay (Observation 1).  The coefficient equals the printed one of
    (eq:predicted_boundary), -(1/2) alpha / (alpha^2 tau + tau - 1); only the
    printed inequality is reversed.

    Where 1 - tau - alpha^2 tau <= 0 (c >= 0) the integral of |dz/dt|
    diverges -- V no longer decays -- so z reaches the switching curve from
    any z0 and the coefficient is returned as ``inf``.  That is not a
    statement that everything converges: with c >= 0 the first-order model
    predicts that x^2 + y^2 does not decay, see :func:`in_predicted_basin`.

    Parameters
    ----------
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    alpha = np.asarray(alpha, dtype=float)
    denom = -rate_constant(alpha, delay)
    safe = np.where(denom > 0, denom, 1.0)
    return np.where(denom > 0, alpha / (2.0 * safe), np.inf)


def in_undelayed_basin(state, alpha):
    """
    |z0| < (alpha/2)(x0^2 + y0^2): the corrected (eq:region_no_delay), ERRATA 1.

    The caption of Fig. fig:no_delay_region ("between the two paraboloids",
    "the z-axis is never inside") agrees with this direction; the printed
    inequality (:func:`printed_in_undelayed_basin`) is reversed.

    Parameters
    ----------
    state : array_like, shape (..., 3)
        Planar states (x, y, z).
    alpha : float or array_like
        Gain of the switching term.

    Returns
    -------
    ndarray of bool, shape (...)

    """
    x, y, z = _split_state(state)
    return np.abs(z) < undelayed_basin_coefficient(alpha) * _V(x, y)


def in_predicted_basin(state, alpha, delay):
    """
    First-order basin |z0| < alpha V0 / (2 (1 - tau - alpha^2 tau)) (ERRATA 3).

    From z0 above the hysteresis band the hybrid model reaches the guard
    iff z0 < alpha V0 / (2 |c|); once there it bounces between the two
    switching curves, which shrink to zero with V.  Where c >= 0 the
    first-order model has V non-decreasing, so no state converges and the
    predicate is False (although :func:`predicted_basin_coefficient` is
    ``inf`` there).

    Parameters
    ----------
    state : array_like, shape (..., 3)
        Planar states (x, y, z).
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray of bool, shape (...)

    """
    x, y, z = _split_state(state)
    decays = rate_constant(alpha, delay) < 0
    return decays & (np.abs(z) < predicted_basin_coefficient(alpha, delay) * _V(x, y))


def printed_in_undelayed_basin(state, alpha):
    """
    Evaluate the printed (eq:region_no_delay): (alpha/2)(x^2 + y^2) < |z| (reversed, ERRATA 1).

    Parameters
    ----------
    state : array_like, shape (..., 3)
        Planar states (x, y, z).
    alpha : float or array_like
        Gain of the switching term.

    Returns
    -------
    ndarray of bool

    """
    x, y, z = _split_state(state)
    return undelayed_basin_coefficient(alpha) * _V(x, y) < np.abs(z)


def printed_in_predicted_basin(state, alpha, delay):
    """
    Evaluate the printed (eq:predicted_boundary): -(1/2) alpha/(c) (x^2 + y^2) < |z| (ERRATA 3).

    Evaluated literally (c = alpha^2 tau + tau - 1), including its reversed
    direction; for c = 0 the division gives +-inf as printed.

    Parameters
    ----------
    state : array_like, shape (..., 3)
        Planar states (x, y, z).
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray of bool

    """
    x, y, z = _split_state(state)
    alpha = np.asarray(alpha, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        coefficient = -0.5 * alpha / rate_constant(alpha, delay)
    return coefficient * _V(x, y) < np.abs(z)


# ---------------------------------------------------------------------------
# Hybrid model H (Section IV-A)
# ---------------------------------------------------------------------------

@dataclass
class HybridResult:
    """
    Output of :meth:`HybridModel.simulate`.

    Attributes
    ----------
    switch_times : ndarray, shape (k,)
        Times of the jumps G(p, q) = (p, -q).  A jump at t = 0 means the
        initial state was not in the flow set of ``mode0``.
    switch_states : ndarray, shape (k, 3)
        The state (x, y, z) at each jump (it is continuous across jumps).
    modes : ndarray of int, shape (k + 1,)
        ``modes[0]`` is the initial mode, ``modes[j]`` the mode after jump j.
    t : ndarray, shape (m,)
        The requested time grid.
    states : ndarray, shape (m, 3)
        The state on ``t``; NaN after ``t_end`` if the run was truncated.
    mode_on_grid : ndarray of int, shape (m,)
        The mode in force at each grid time (0 where undefined).
    t_end : float
        Time up to which the trajectory is known (``t_final`` unless
        truncated).
    truncated : bool
        True if ``max_switches`` jumps were reached before ``t_final``.
    blocked : bool
        True if the state reached a point of G(D) cap D with nowhere to flow
        (the origin, where both guards meet).

    """

    switch_times: np.ndarray
    switch_states: np.ndarray
    modes: np.ndarray
    t: np.ndarray
    states: np.ndarray
    mode_on_grid: np.ndarray
    t_end: float
    truncated: bool
    blocked: bool

    @property
    def switch_intervals(self) -> np.ndarray:
        """Differences of consecutive jump times (compare :func:`switching_time`)."""
        return np.diff(self.switch_times)


class HybridModel:
    """
    The hybrid system H of Section IV-A, solved in closed form.

    Flow sets C = (P+ x {1}) u (P- x {-1}), jump sets
    D = (Sigma_+^- x {1}) u (Sigma_-^+ x {-1}), flow F = (eq:nh_integrator)
    with (eq:positive_controls) for q = 1 and (eq:negative_controls) for
    q = -1, jump G(p, q) = (p, -q).  Mode +1 jumps when z falls to
    -alpha tau V / kappa; mode -1 jumps when z rises to +alpha tau V / kappa.

    In mode q, with w = x + i y, dw/dt = (c - i q alpha) w / kappa, hence

        w(t) = w0 exp((c - i q alpha) t / kappa),
        V(t) = V0 E,  E = exp(2 c t / kappa),
        z(t) = z0 - q alpha V0 (E - 1) / (2 c)       (t V0 alpha q / kappa at c = 0).

    The guard condition is linear in E, so jump times are exact (no event
    location).

    Parameters
    ----------
    alpha : float
        Must be > 0: for alpha tau < 0 the zones P+- do not cover the plane
        and the model is not defined everywhere.
    delay : float
        Must be > 0: at tau = 0 both guards are the plane z = 0 and H
        degenerates into the Filippov sliding mode (Zeno).

    """

    def __init__(self, alpha: float, delay: float):
        alpha = float(alpha)
        delay = float(delay)
        if not np.isfinite(alpha) or alpha <= 0:
            raise ValueError(f'HybridModel needs alpha > 0, got {alpha}')
        if not np.isfinite(delay) or delay <= 0:
            raise ValueError(f'HybridModel needs delay > 0 (tau = 0 is the sliding mode), '
                             f'got {delay}')
        self.alpha = alpha
        self.delay = delay
        self.kappa = float(kappa(alpha, delay))
        self.c = float(rate_constant(alpha, delay))

    # -- data of H --------------------------------------------------------
    def flow(self, state, mode):
        """F(p, q): d(x, y, z)/dt in mode q, shape like ``state``."""
        x, y, _ = _split_state(state)
        u, v = mode_controls(x, y, self.alpha, self.delay, mode)
        return np.stack([u, v, x * v - y * u], axis=-1)

    def guard_margin(self, state, mode):
        """Return q z + alpha tau V / kappa: > 0 inside the flow set of mode q, 0 on its guard."""
        x, y, z = _split_state(state)
        q = _check_mode(mode)
        return q * z + self.alpha * self.delay * _V(x, y) / self.kappa

    def in_flow_set(self, state, mode):
        """Whether (state, mode) is in C."""
        return self.guard_margin(state, mode) > 0

    # -- closed form ------------------------------------------------------
    def _phi(self, t):
        """(E - 1) / (2c) = integral_0^t exp(2 c s / kappa) ds / kappa."""
        t = np.asarray(t, dtype=float)
        if self.c == 0.0:
            return t / self.kappa
        return np.expm1(2.0 * self.c * t / self.kappa) / (2.0 * self.c)

    def flow_map(self, state0, mode, t):
        """
        Return the state after flowing for time ``t`` in ``mode`` from ``state0`` (no jumps).

        ``state0`` (..., 3), ``mode`` and ``t`` broadcast against its leading axes.
        """
        x0, y0, z0 = _split_state(state0)
        q = _check_mode(mode)
        t = np.asarray(t, dtype=float)
        w0 = x0 + 1j * y0
        w = w0 * np.exp((self.c - 1j * q * self.alpha) * t / self.kappa)
        z = z0 - q * self.alpha * (x0 ** 2 + y0 ** 2) * self._phi(t)
        return np.stack(np.broadcast_arrays(w.real, w.imag, z), axis=-1)

    def time_to_guard(self, state0, mode) -> float:
        """
        Time until (state0, mode) reaches its guard; 0 if already in D, inf if never.

        Along the flow the margin is m(t) = m0 - alpha V0 (1 - 2 c tau / kappa) phi(t),
        phi(t) = (E - 1) / (2c), so the guard time solves a linear equation in E.
        """
        x0, y0, _ = _split_state(state0)
        m0 = float(self.guard_margin(state0, mode))
        if m0 <= 0:
            return 0.0
        V0 = float(x0 ** 2 + y0 ** 2)
        beta = 1.0 - 2.0 * self.c * self.delay / self.kappa
        if V0 == 0.0 or beta <= 0:
            return np.inf
        phi_star = m0 / (self.alpha * V0 * beta)
        if self.c == 0.0:
            return self.kappa * phi_star
        arg = 2.0 * self.c * phi_star
        if arg <= -1.0:
            # c < 0 and phi is bounded by -1/(2c): the remaining fall of z is too
            # small to reach the guard, the state stays in this mode forever.
            return np.inf
        return float(self.kappa * np.log1p(arg) / (2.0 * self.c))

    def simulate(self, state0, mode0=None, t_final=10.0, t_eval=None,
                 max_switches=100000) -> HybridResult:
        """
        Run H from (state0, mode0) up to ``t_final``.

        Parameters
        ----------
        state0 : array_like, shape (3,)
            Initial state (x, y, z).
        mode0 : {+1, -1} or None
            None picks +1 if z0 >= 0 else -1 (then jumps at once if that
            mode's flow set does not contain state0).
        t_final : float
            End time of the run.
        t_eval : array_like, optional
            Grid for the dense trajectory (default 201 points on [0, t_final]).
        max_switches : int
            The switching interval from guard to guard is the constant
            :func:`switching_time`, so H is not Zeno for tau > 0; the cap only
            protects against degenerate parameters.

        Returns
        -------
        HybridResult

        """
        state = np.asarray(state0, dtype=float).reshape(3).copy()
        if not np.all(np.isfinite(state)):
            raise ValueError(f'initial state must be finite, got {state}')
        if mode0 is None:
            mode0 = 1 if state[2] >= 0 else -1
        mode = int(_check_mode(mode0))
        t_final = float(t_final)
        if t_eval is None:
            t_eval = np.linspace(0.0, t_final, 201)
        t_eval = np.asarray(t_eval, dtype=float)

        starts, start_states, modes = [0.0], [state.copy()], [mode]
        switch_times, switch_states = [], []
        t_now, truncated, blocked = 0.0, False, False
        while True:
            dt = self.time_to_guard(state, mode)
            if t_now + dt > t_final:
                break
            if len(switch_times) >= max_switches:
                truncated = True
                break
            t_now += dt
            state = self.flow_map(state, mode, dt)
            # Put z exactly on the guard: the closed form is exact, so this only
            # removes rounding, and keeps it from accumulating over many jumps.
            state[2] = (-mode * self.alpha * self.delay * (state[0] ** 2 + state[1] ** 2)
                        / self.kappa)
            switch_times.append(t_now)
            switch_states.append(state.copy())
            mode = -mode
            if self.guard_margin(state, mode) <= 0:
                # Both guards at once: only at V = 0, z = 0 (the blocking state).
                blocked = True
                starts.append(t_now)
                start_states.append(state.copy())
                modes.append(mode)
                break
            starts.append(t_now)
            start_states.append(state.copy())
            modes.append(mode)
        t_end = t_now if truncated else t_final

        starts_a = np.asarray(starts)
        idx = np.clip(np.searchsorted(starts_a, t_eval, side='right') - 1, 0, len(starts) - 1)
        seg_states = np.asarray(start_states)[idx]
        seg_modes = np.asarray(modes)[idx]
        dts = np.maximum(t_eval - starts_a[idx], 0.0)
        if blocked:
            # At the origin the state is at rest.
            dts = np.where(idx == len(starts) - 1, 0.0, dts)
        states = self.flow_map(seg_states, seg_modes, dts)
        mode_on_grid = seg_modes.astype(int)
        if truncated:
            late = t_eval > t_end
            states[late] = np.nan
            mode_on_grid[late] = 0
        return HybridResult(
            switch_times=np.asarray(switch_times, dtype=float),
            switch_states=np.asarray(switch_states, dtype=float).reshape(-1, 3),
            modes=np.asarray(modes, dtype=int),
            t=t_eval, states=states, mode_on_grid=mode_on_grid,
            t_end=float(t_end), truncated=truncated, blocked=blocked)


def switching_time(alpha, delay):
    """
    Guard-to-guard time of H: K ln((K + tau)/(K - tau)), K = kappa/(2(1 - tau - alpha^2 tau)).

    Starting on Sigma_-^+ (z = +alpha tau V / kappa) in mode +1, the time to
    reach Sigma_+^- (z = -alpha tau V / kappa); by symmetry also the time
    from Sigma_+^- to Sigma_-^+ in mode -1 (ERRATA 6; alpha = 1, tau = 0.1
    gives 0.20260).  It does not depend on V, so every interval between
    jumps is the same and H is not Zeno (Observation 3).

    Computed as (kappa / D) artanh(2 D tau / kappa), D = 1 - tau - alpha^2 tau,
    which is the same number and stays finite through D = 0 (limit 2 tau).
    Returns ``inf`` where |K| <= tau (the guard is never reached: the fall
    of z, bounded by alpha V0 K / kappa, is smaller than the band width) and
    0 at tau = 0 (the sliding mode).

    Parameters
    ----------
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    tau = np.asarray(delay, dtype=float)
    k = kappa(alpha, tau)
    ratio = -2.0 * rate_constant(alpha, tau) * tau / k   # = tau / K
    small = np.abs(ratio) < 1e-8
    with np.errstate(divide='ignore', invalid='ignore'):
        factor = np.where(small, 1.0 + ratio ** 2 / 3.0,
                          np.arctanh(np.clip(ratio, -1.0, 1.0)) / np.where(small, 1.0, ratio))
    return np.where(np.abs(ratio) < 1.0, 2.0 * tau * factor, np.inf)


def printed_switching_time(alpha, delay):
    """
    Return the printed t_switch = 2 (kappa/(1 - tau - alpha^2 tau)) ln(3 - (2 - 2 tau)/kappa).

    Wrong (ERRATA 6): negative for alpha = 1, tau = 0.1.  Evaluated literally;
    NaN where the logarithm's argument is <= 0.

    Parameters
    ----------
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    tau = np.asarray(delay, dtype=float)
    k = kappa(alpha, tau)
    with np.errstate(divide='ignore', invalid='ignore'):
        return 2.0 * (k / -rate_constant(alpha, tau)) * np.log(3.0 - (2.0 - 2.0 * tau) / k)


# ---------------------------------------------------------------------------
# Section V: Theorem IV.1 of Moradian et al.
# ---------------------------------------------------------------------------

def eigenvalues(alpha):
    """
    lambda_{1,2} = -1 +- i alpha of A = [[-1, +-alpha], [-+alpha, -1]], shape (..., 2).

    At constant sign of z the delayed (x, y) dynamics are the linear DDE
    dx/dt = A x(t - tau); both signs of the switching term give the same
    pair of eigenvalues.
    """
    alpha = np.asarray(alpha, dtype=float)
    return np.stack([-1.0 + 1j * alpha, -1.0 - 1j * alpha], axis=-1)


def rho_delay(alpha, delay):
    """
    rho_tau = min_i -(1/tau) Re W0(lambda_i tau) (Theorem IV.1, ERRATA 8).

    The exponential rate of the linear DDE dx/dt = A x(t - tau): its
    characteristic equation s = lambda e^{-s tau} has the rightmost root
    s = W0(lambda tau) / tau.  The limit tau -> 0 is min_i -Re lambda_i = 1,
    returned at tau = 0.  This is a spectral rate; the measured rate of the
    nonlinear DDE, whose z chatters, can differ and must be reported next to
    it, not replaced by it.

    Parameters
    ----------
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    lam = eigenvalues(alpha)
    tau = np.asarray(delay, dtype=float)[..., None]
    safe = np.where(tau > 0, tau, 1.0)
    rates = np.where(tau > 0, -np.real(lambertw(lam * safe, 0)) / safe, -np.real(lam))
    return np.min(rates, axis=-1)


def rho_0(alpha):
    """
    rho_0 = |Re lambda_1| = 1, the undelayed rate (Theorem IV.1).

    Parameters
    ----------
    alpha : float or array_like
        Gain of the switching term.

    Returns
    -------
    ndarray or float

    """
    return np.min(np.abs(np.real(eigenvalues(alpha))), axis=-1)


def tau_bar(alpha):
    """
    tau_bar = min_i |arctan(Re lambda_i / Im lambda_i)| / |lambda_i| (Theorem IV.1).

    Theorem IV.1 guarantees a delay in (0, tau_bar) with rho_tau > rho_0 when
    :func:`argument_condition` holds.  |arctan(a/b)| is computed as
    arctan2(|a|, |b|) so that alpha = 0 (Im lambda = 0) gives pi/2 without a
    division by zero.

    Parameters
    ----------
    alpha : float or array_like
        Gain of the switching term.

    Returns
    -------
    ndarray or float

    """
    lam = eigenvalues(alpha)
    angle = np.arctan2(np.abs(lam.real), np.abs(lam.imag))
    return np.min(angle / np.abs(lam), axis=-1)


def argument_condition(alpha):
    """
    Whether all arg(lambda_i) lie in (3 pi/4, 5 pi/4) (eq:argument_bound).

    Both eigenvalues share the real part -1, so all of them are the ones with
    Re lambda_k = Re lambda_1 in the theorem.  arg is taken in [0, 2 pi) so
    that -1 - i alpha is near 5 pi/4, not -3 pi/4.  True iff |alpha| < 1
    (alpha = 0 gives the double eigenvalue -1, argument pi).

    Parameters
    ----------
    alpha : float or array_like
        Gain of the switching term.

    Returns
    -------
    ndarray of bool

    """
    arg = np.mod(np.angle(eigenvalues(alpha)), 2.0 * np.pi)
    return np.all((arg > 0.75 * np.pi) & (arg < 1.25 * np.pi), axis=-1)


def dominant_mode_exponent(alpha, delay):
    """
    Return s = W0(lambda tau)/tau for lambda = -1 - i alpha (the mode on P+).

    On P+ the undelayed law is dw/dt = (-1 - i alpha) w with w = x + i y, so
    the delayed law at constant sign is dw/dt = lambda w(t - tau); s is the
    rightmost root of s = lambda e^{-s tau}.  At tau = 0, s = lambda.

    Parameters
    ----------
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray of complex

    """
    alpha = np.asarray(alpha, dtype=float)
    lam = -1.0 - 1j * alpha
    tau = np.asarray(delay, dtype=float)
    safe = np.where(tau > 0, tau, 1.0)
    return np.where(tau > 0, lambertw(lam * safe, 0) / safe, lam)


def dominant_mode_coefficient(alpha, delay):
    """
    |Im s| / (2 |Re s|): basin-boundary coefficient of the dominant DDE mode.

    For the linear DDE dw/dt = lambda w(t - tau) restricted to its dominant
    mode w = w0 e^{s t}: dz/dt = Im(conj(w) dw/dt) = Im(s) V and
    dV/dt = 2 Re(s) V, so |z| falls in total by |Im s| V0 / (2 |Re s|).  It
    tends to alpha/2 as tau -> 0 and agrees with
    :func:`predicted_basin_coefficient` to first order in tau (the
    first-order exponent (c - i alpha)/kappa is the Taylor expansion of s).
    ``inf`` where Re s >= 0 (the mode does not decay).

    Parameters
    ----------
    alpha, delay : float or array_like
        Gain of the switching term and the delay tau >= 0.

    Returns
    -------
    ndarray or float

    """
    s = dominant_mode_exponent(alpha, delay)
    decays = s.real < 0
    safe = np.where(decays, s.real, -1.0)
    return np.where(decays, np.abs(s.imag) / (2.0 * np.abs(safe)), np.inf)


# ---------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------

def summary(alpha, delay) -> dict:
    """
    All scalar predictions of the theory for one (alpha, tau), as plain Python values.

    Keys: alpha, delay, kappa, rate_constant, V_rate_coefficient (2c/kappa),
    z_rate_coefficient (alpha/kappa, ERRATA 2), printed_z_rate_coefficient,
    switching_curve_coefficient (alpha tau / kappa: P+- boundaries are
    z = -+ coefficient * V), undelayed_coefficient, first_order_coefficient
    (ERRATA 3), dominant_mode_coefficient, rho_delay, rho_0, speedup
    (rho_delay > rho_0), tau_bar, argument_condition, switching_time
    (ERRATA 6), printed_switching_time.  Values may be inf or nan (see the
    individual functions); ``json.dumps`` writes those as Infinity/NaN.

    Parameters
    ----------
    alpha : float
        Gain of the switching term.
    delay : float, >= 0
        The delay tau.

    Returns
    -------
    dict

    """
    alpha = float(alpha)
    delay = float(delay)
    if not np.isfinite(alpha):
        raise ValueError(f'alpha must be finite, got {alpha}')
    if not np.isfinite(delay) or delay < 0:
        raise ValueError(f'delay must be finite and >= 0, got {delay}')
    k = float(kappa(alpha, delay))
    rd = float(rho_delay(alpha, delay))
    r0 = float(rho_0(alpha))
    return {
        'alpha': alpha,
        'delay': delay,
        'kappa': k,
        'rate_constant': float(rate_constant(alpha, delay)),
        'V_rate_coefficient': float(V_rate(1.0, alpha, delay)),
        'z_rate_coefficient': alpha / k,
        'printed_z_rate_coefficient': 2.0 * alpha / k,
        'switching_curve_coefficient': alpha * delay / k,
        'undelayed_coefficient': float(undelayed_basin_coefficient(alpha)),
        'first_order_coefficient': float(predicted_basin_coefficient(alpha, delay)),
        'dominant_mode_coefficient': float(dominant_mode_coefficient(alpha, delay)),
        'rho_delay': rd,
        'rho_0': r0,
        'speedup': bool(rd > r0),
        'tau_bar': float(tau_bar(alpha)),
        'argument_condition': bool(argument_condition(alpha)),
        'switching_time': float(switching_time(alpha, delay)),
        'printed_switching_time': float(printed_switching_time(alpha, delay)),
    }


# ---------------------------------------------------------------------------
# Beyond the plane: the first-order switching band of any Cartan pair
# ---------------------------------------------------------------------------

def switching_band(system, state, signs, alpha, delay, order='consistent'):
    """
    Return the first-order value of Y at which the delayed law switches, entry by entry.

    The control at t uses sign(Y(t - tau)), and to first order
    Y(t - tau) = Y(t) - tau dY/dt = Y(t) - tau [u, x].  Entry k of the
    pattern therefore flips where Y_k = tau [u_S(x), x]_k, with u_S the
    first-order controls of the pattern S in force before the flip
    (:func:`feedback.first_order_controls`).  For the planar system and
    S = +1 this is the boundary z = -alpha tau V / kappa of P+
    (eq:positive_zone); the construction uses nothing but the pair's brackets,
    so it carries over to so(n) and sl(n) unchanged.

    Parameters
    ----------
    system : CartanSystem
        The system of the loop.
    state : array_like (..., dim)
        The state (x, Y) the band is computed at.
    signs : array_like (..., n_y)
        The pattern S in force (entries +-1).
    alpha, delay : float or array_like (...,)
        Gain and delay tau >= 0, per member allowed.
    order : {'consistent', 'printed'}
        Order of the law (:func:`feedback.law_gain`).

    Returns
    -------
    ndarray (..., n_y)
        tau [u_S(x), x]: the band's value for every entry of Y.

    """
    state = np.asarray(state, dtype=float)
    x = system.x_part(state)
    tau = np.broadcast_to(np.asarray(delay, dtype=float), x.shape[:-1])
    gain = np.broadcast_to(law_gain(system, alpha, order), x.shape[:-1])
    u = first_order_controls(system, x, signs, gain, tau)
    return tau[..., None] * system.pair.bracket(u, x)
