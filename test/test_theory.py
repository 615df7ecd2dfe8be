"""
The first-order theory (delaystab_ros.core.theory) against independent computations.

Expected values come from somewhere else than the formulas under test: the
implicit system (eq:coupled_uv) solved numerically, scipy's solve_ivp on the
flow, finite differences, Newton on the characteristic equation, and a
hand-rolled integration of the linear DDE.
"""
import cmath
import json
import math

from delaystab_ros.core import theory as T
from first_order_reference import first_order_flow, solve_coupled_uv
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import newton

RNG = np.random.default_rng(20240611)


PARAMS = [(1.0, 0.1), (0.5, 0.1), (2.0, 0.05), (0.3, 0.3), (1.0, 0.0)]


# -- constants and controls -------------------------------------------------

@pytest.mark.parametrize('alpha,tau', PARAMS)
def test_kappa_is_determinant_and_rate_constant_is_real_part(alpha, tau):
    # Matrix G with (u, v) = G (x, y), built from the numerical solution.
    for sign in (1.0, -1.0):
        G = np.column_stack([solve_coupled_uv(1.0, 0.0, alpha, tau, sign),
                             solve_coupled_uv(0.0, 1.0, alpha, tau, sign)])
        ev = np.linalg.eigvals(G)
        # Eigenvalues of G are (c -+ i q alpha) / kappa; |ev|^2 = (c^2 + alpha^2)/kappa^2.
        k = T.kappa(alpha, tau)
        c = T.rate_constant(alpha, tau)
        assert np.allclose(sorted(ev.real), [c / k, c / k], rtol=1e-12)
        assert np.allclose(sorted(np.abs(ev.imag)), [abs(alpha) / k] * 2, rtol=1e-12)
    probe = np.array([[1 - tau, alpha * tau], [-alpha * tau, 1 - tau]])
    assert T.kappa(alpha, tau) == pytest.approx(np.linalg.det(probe), rel=1e-12)


@pytest.mark.parametrize('alpha,tau', PARAMS)
def test_positive_and_negative_controls_solve_coupled_uv(alpha, tau):
    pts = RNG.normal(size=(20, 2))
    up, vp = T.positive_controls(pts[:, 0], pts[:, 1], alpha, tau)
    um, vm = T.negative_controls(pts[:, 0], pts[:, 1], alpha, tau)
    for k, (x, y) in enumerate(pts):
        assert np.allclose(solve_coupled_uv(x, y, alpha, tau, 1.0), [up[k], vp[k]],
                           rtol=1e-12, atol=1e-14)
        assert np.allclose(solve_coupled_uv(x, y, alpha, tau, -1.0), [um[k], vm[k]],
                           rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize('alpha,tau', PARAMS)
def test_controls_are_the_closed_forms_of_the_papers_equations(alpha, tau):
    """The one law, first order in tau, evaluates to u + i v = (c - i q alpha) w / kappa."""
    x, y = RNG.normal(size=(2, 50))
    w = x + 1j * y
    for q, controls in ((1.0, T.positive_controls), (-1.0, T.negative_controls)):
        closed = (T.rate_constant(alpha, tau) - 1j * q * alpha) * w / T.kappa(alpha, tau)
        u, v = controls(x, y, alpha, tau)
        np.testing.assert_allclose(u, closed.real, rtol=0, atol=1e-14)
        np.testing.assert_allclose(v, closed.imag, rtol=0, atol=1e-14)


def test_controls_at_zero_delay_are_the_undelayed_law():
    x, y, alpha = 0.7, -1.3, 0.8
    assert np.allclose(T.positive_controls(x, y, alpha, 0.0), (-x + alpha * y, -y - alpha * x))
    assert np.allclose(T.negative_controls(x, y, alpha, 0.0), (-x - alpha * y, -y + alpha * x))


def test_controls_broadcast_over_alpha_and_delay():
    alpha = np.array([[0.5], [1.0]])
    tau = np.array([0.0, 0.1, 0.2])
    u, v = T.positive_controls(1.0, 0.5, alpha, tau)
    assert u.shape == v.shape == (2, 3)
    assert u[1, 1] == pytest.approx(solve_coupled_uv(1.0, 0.5, 1.0, 0.1, 1.0)[0])


# -- switching curves -------------------------------------------------------

@pytest.mark.parametrize('alpha,tau', PARAMS)
def test_zone_forms_agree_and_predicates(alpha, tau):
    pts = RNG.normal(size=(200, 3))
    assert T.zone_forms_agree(pts[:, 0], pts[:, 1], alpha, tau)
    # P+ is where the + controls reproduce their own sign in (eq:coupled_uv).
    up, vp = T.positive_controls(pts[:, 0], pts[:, 1], alpha, tau)
    self_consistent = np.sign(pts[:, 2] - tau * (pts[:, 0] * vp - pts[:, 1] * up)) > 0
    assert np.array_equal(T.in_positive_zone(pts, alpha, tau), self_consistent)
    b = T.positive_zone_boundary(pts[:, 0], pts[:, 1], alpha, tau)
    assert np.allclose(b, -alpha * tau * (pts[:, 0] ** 2 + pts[:, 1] ** 2)
                       / ((1 - tau) ** 2 + alpha ** 2 * tau ** 2))
    assert np.allclose(T.negative_zone_boundary(pts[:, 0], pts[:, 1], alpha, tau), -b)


def test_zone_forms_agree_detects_a_wrong_form(monkeypatch):
    monkeypatch.setattr(T, 'positive_zone_boundary',
                        lambda x, y, a, d: -2 * a * d * (x ** 2 + y ** 2) / T.kappa(a, d))
    assert not T.zone_forms_agree(1.0, 0.5, 1.0, 0.1)


def test_hysteresis_band_is_in_both_zones():
    # z = 0 with tau > 0 is strictly between the curves; at tau = 0 it is in neither.
    p = np.array([1.0, 0.0, 0.0])
    assert T.in_positive_zone(p, 1.0, 0.1) and T.in_negative_zone(p, 1.0, 0.1)
    assert not T.in_positive_zone(p, 1.0, 0.0) and not T.in_negative_zone(p, 1.0, 0.0)


# -- rates ------------------------------------------------------------------

@pytest.mark.parametrize('alpha,tau', PARAMS)
def test_rates_by_finite_differences_of_the_flow(alpha, tau):
    p0 = np.array([0.8, -0.4, 0.3])
    V0 = p0[0] ** 2 + p0[1] ** 2
    for q in (1, -1):
        h = 1e-5
        sol = solve_ivp(first_order_flow(alpha, tau, float(q)), (0, h), p0, rtol=1e-12, atol=1e-14,
                        dense_output=True)
        pm = sol.sol(h)
        sol_b = solve_ivp(first_order_flow(alpha, tau, float(q)), (0, -h), p0, rtol=1e-12,
                          atol=1e-14)
        pb = sol_b.y[:, -1]
        dV = ((pm[0] ** 2 + pm[1] ** 2) - (pb[0] ** 2 + pb[1] ** 2)) / (2 * h)
        dz = (pm[2] - pb[2]) / (2 * h)
        assert T.V_rate(V0, alpha, tau) == pytest.approx(dV, rel=1e-6)
        assert T.z_rate(V0, alpha, tau, q) == pytest.approx(dz, rel=1e-6, abs=1e-12)


def test_rates_reject_bad_mode():
    with pytest.raises(ValueError):
        T.z_rate(1.0, 1.0, 0.1, 0)
    with pytest.raises(ValueError):
        T.in_positive_zone([1.0, 2.0], 1.0, 0.1)


# -- basin coefficients ------------------------------------------------------

def test_predicted_coefficient_limits_and_inf():
    assert T.predicted_basin_coefficient(0.7, 0.0) == pytest.approx(0.35)
    # Denominator 1 - tau - alpha^2 tau = 0 at tau = 1/(1 + alpha^2) and < 0 beyond.
    assert np.isinf(T.predicted_basin_coefficient(1.0, 0.5))
    assert np.isinf(T.predicted_basin_coefficient(1.0, 0.7))
    # ... where V no longer decays, so nothing is predicted to converge.
    assert not T.in_predicted_basin([1.0, 0.0, 0.0], 1.0, 0.7)
    vec = T.predicted_basin_coefficient(1.0, np.array([0.0, 0.1, 0.6]))
    assert vec.shape == (3,) and np.isinf(vec[2])


# -- hybrid model: closed form vs solve_ivp ----------------------------------

@pytest.mark.parametrize('alpha,tau', [(1.0, 0.1), (0.5, 0.2), (3.0, 0.1)])
def test_closed_form_flow_matches_solve_ivp(alpha, tau):
    m = T.HybridModel(alpha, tau)
    p0 = np.array([0.9, 0.4, 0.2])
    t = np.linspace(0, 2.0, 9)
    for q in (1, -1):
        sol = solve_ivp(first_order_flow(alpha, tau, float(q)), (0, 2.0), p0, t_eval=t,
                        rtol=1e-11, atol=1e-13)
        assert np.allclose(m.flow_map(p0, q, t), sol.y.T, rtol=1e-8, atol=1e-10)
        assert np.allclose(m.flow(p0, q), first_order_flow(alpha, tau, float(q))(0, p0))


def guard_event(alpha, tau, q):
    # Guard from the first form of the zones: z = tau (x v_q - y u_q).
    def event(t, p):
        x, y, z = p
        u, v = solve_coupled_uv(x, y, alpha, tau, float(q))
        return q * (z - tau * (x * v - y * u))
    event.terminal = True
    event.direction = -1
    return event


@pytest.mark.parametrize('z0', [0.3, 0.05, -0.05])
def test_time_to_guard_matches_event_location(z0):
    alpha, tau = 1.0, 0.1
    m = T.HybridModel(alpha, tau)
    p0 = np.array([1.0, 0.2, z0])
    sol = solve_ivp(first_order_flow(alpha, tau, 1.0), (0, 20), p0,
                    events=guard_event(alpha, tau, 1), rtol=1e-12, atol=1e-14)
    assert m.time_to_guard(p0, 1) == pytest.approx(sol.t_events[0][0], rel=1e-8)


def test_simulate_switches_on_guards_with_constant_interval():
    alpha, tau = 1.0, 0.1
    m = T.HybridModel(alpha, tau)
    res = m.simulate([1.0, 0.0, 0.4], 1, 3.0, t_eval=np.linspace(0, 3, 301))
    assert len(res.switch_times) >= 5 and not res.truncated and not res.blocked
    k = T.kappa(alpha, tau)
    for ts, ps, q_before in zip(res.switch_times, res.switch_states, res.modes[:-1]):
        V = ps[0] ** 2 + ps[1] ** 2
        assert ps[2] == pytest.approx(-q_before * alpha * tau * V / k, rel=1e-9)
    assert np.all(res.modes[1:] == -res.modes[:-1])
    # Guard-to-guard intervals from an independent event-located integration.
    p = res.switch_states[0]
    q = int(res.modes[1])
    sol = solve_ivp(first_order_flow(alpha, tau, float(q)), (0, 5), p,
                    events=guard_event(alpha, tau, q), rtol=1e-12, atol=1e-14)
    assert np.allclose(res.switch_intervals, sol.t_events[0][0], rtol=1e-8)
    # The dense trajectory is continuous and matches the closed form between jumps.
    assert np.all(np.abs(np.diff(res.states, axis=0)) < 0.05)
    assert np.allclose(res.states[0], [1.0, 0.0, 0.4])
    first = res.t < res.switch_times[0]
    assert np.all(res.mode_on_grid[first] == 1)
    # z is trapped between the switching curves after the first jump.
    after = res.t > res.switch_times[0]
    x, y, z = res.states[after].T
    band = alpha * tau * (x ** 2 + y ** 2) / k
    assert np.all(np.abs(z) <= band * (1 + 1e-9))


def test_simulate_outside_basin_never_switches_and_starts_with_jump_outside_flow_set():
    m = T.HybridModel(1.0, 0.1)
    res = m.simulate([1.0, 0.0, 0.7], 1, 10.0)
    assert res.switch_times.size == 0
    assert res.states[-1, 2] == pytest.approx(0.7 - 0.625, rel=1e-6)
    # z0 below the P+ boundary in mode +1: a jump at t = 0 into mode -1.
    res = m.simulate([1.0, 0.0, -0.5], 1, 1.0)
    assert res.switch_times[0] == 0.0 and res.modes[1] == -1
    res = m.simulate([1.0, 0.0, -0.5], None, 1.0)
    assert res.modes[0] == -1


def test_simulate_truncation_and_blocking():
    m = T.HybridModel(1.0, 0.1)
    res = m.simulate([1.0, 0.0, 0.1], 1, 5.0, max_switches=3)
    assert res.truncated and len(res.switch_times) == 3
    assert np.all(np.isnan(res.states[res.t > res.t_end]))
    res = m.simulate([0.0, 0.0, 0.0], 1, 1.0)
    assert res.blocked and np.all(res.states == 0)
    with pytest.raises(ValueError):
        T.HybridModel(1.0, 0.0)
    with pytest.raises(ValueError):
        T.HybridModel(-1.0, 0.1)


@pytest.mark.parametrize('alpha,tau', [(1.0, 0.1), (0.5, 0.3), (3.0, 0.1), (1.0, 0.6)])
def test_switching_time_matches_hybrid_simulation(alpha, tau):
    # (3, 0.1) has 1 - tau - alpha^2 tau = 0 (limit 2 tau); (1, 0.6) has it < 0.
    m = T.HybridModel(alpha, tau)
    k = T.kappa(alpha, tau)
    p0 = np.array([1.0, 0.0, alpha * tau / k])
    sol = solve_ivp(first_order_flow(alpha, tau, 1.0), (0, 10), p0,
                    events=guard_event(alpha, tau, 1), rtol=1e-12, atol=1e-14)
    assert T.switching_time(alpha, tau) == pytest.approx(sol.t_events[0][0], rel=1e-8)
    assert m.time_to_guard(p0, 1) == pytest.approx(sol.t_events[0][0], rel=1e-8)


def test_switching_time_infinite_when_guard_unreachable():
    alpha, tau = 0.1, 0.6   # K = kappa / (2 (1 - tau - alpha^2 tau)) < tau
    k = T.kappa(alpha, tau)
    K = k / (2 * (1 - tau - alpha ** 2 * tau))
    assert K < tau
    assert np.isinf(T.switching_time(alpha, tau))
    p0 = np.array([1.0, 0.0, alpha * tau / k])
    sol = solve_ivp(first_order_flow(alpha, tau, 1.0), (0, 40), p0,
                    events=guard_event(alpha, tau, 1), rtol=1e-10, atol=1e-12)
    assert sol.t_events[0].size == 0
    assert T.switching_time(1.0, 0.0) == 0.0


# -- Section V ---------------------------------------------------------------

def rightmost_root(lam, tau):
    def f(s):
        return s - lam * cmath.exp(-s * tau)

    def fp(s):
        return 1 + lam * tau * cmath.exp(-s * tau)

    return newton(f, lam, fprime=fp, tol=1e-14, maxiter=100)


@pytest.mark.parametrize('alpha', [0.0, 0.3, 0.5, 1.0, 2.0])
@pytest.mark.parametrize('tau', [0.05, 0.1, 0.3])
def test_rho_delay_against_newton(alpha, tau):
    roots = [rightmost_root(complex(-1, s * alpha), tau) for s in (1, -1)]
    assert T.rho_delay(alpha, tau) == pytest.approx(min(-r.real for r in roots), rel=1e-10)


def test_rho_delay_is_rate_of_linear_dde():
    # Trapezoidal integration of dw/dt = lam w(t - tau) on a grid that contains the delay.
    alpha, tau = 0.5, 0.1
    lam = -1 - 1j * alpha
    h = tau / 200
    N = 200
    n = int(16 / h)
    w = np.ones(n + N + 1, dtype=complex)     # constant history
    for i in range(N, n + N):
        w[i + 1] = w[i] + 0.5 * h * lam * (w[i - N] + w[i + 1 - N])
    t = np.arange(-N, n + 1) * h
    sel = (t > 8) & (t < 16)
    slope = np.polyfit(t[sel], np.log(np.abs(w[sel])), 1)[0]
    assert -slope == pytest.approx(T.rho_delay(alpha, tau), rel=1e-4)


def test_rho_limits_and_vectorisation():
    assert T.rho_delay(0.5, 0.0) == 1.0
    assert T.rho_delay(0.5, 1e-9) == pytest.approx(1.0, rel=1e-8)
    assert np.all(T.rho_0(np.array([0.0, 0.5, 3.0])) == 1.0)
    r = T.rho_delay(np.array([0.5, 1.0]), np.array([[0.0], [0.1]]))
    assert r.shape == (2, 2)


@pytest.mark.parametrize('alpha', [0.0, 0.5, 0.99, 1.0, 1.5, -0.5])
def test_tau_bar_and_argument_condition(alpha):
    lams = [complex(-1, alpha), complex(-1, -alpha)]
    expected_bar = min(abs(math.atan(lam.real / lam.imag)) / abs(lam) if lam.imag else
                       (math.pi / 2) / abs(lam) for lam in lams)
    assert T.tau_bar(alpha) == pytest.approx(expected_bar, rel=1e-12)
    args = [cmath.phase(lam) % (2 * math.pi) for lam in lams]
    expected = all(3 * math.pi / 4 < a < 5 * math.pi / 4 for a in args)
    assert bool(T.argument_condition(alpha)) == expected == (abs(alpha) < 1)


def test_theorem_speedup_exists_below_tau_bar():
    # Theorem IV.1: for |alpha| < 1 some tau in (0, tau_bar) has rho_tau > rho_0.
    for alpha in (0.2, 0.5, 0.9):
        taus = np.linspace(1e-3, T.tau_bar(alpha), 200, endpoint=False)
        assert np.max(T.rho_delay(alpha, taus)) > T.rho_0(alpha)


def test_no_spectral_speedup_for_alpha_at_least_one():
    # rho_tau = 1 + (1 - alpha^2) tau + O(tau^2): for alpha >= 1 the linear rate never
    # beats rho_0, so the paper's "still possible when alpha > 1" can only be about the
    # measured rate of the nonlinear DDE (ERRATA 8: report both, never one for the other).
    taus = np.linspace(1e-4, 1.5, 3000)
    for alpha in (1.0, 1.2, 2.0):
        assert np.all(T.rho_delay(alpha, taus) <= T.rho_0(alpha) + 1e-12)
    small = 1e-3
    for alpha in (0.5, 2.0):
        assert T.rho_delay(alpha, small) - 1 == pytest.approx((1 - alpha ** 2) * small, rel=1e-2)


def test_dominant_mode_coefficient_from_dde_on_its_mode():
    # Start the DDE exactly on its dominant mode; the total fall of z is c_dom V0.
    alpha, tau = 1.0, 0.1
    s = complex(T.dominant_mode_exponent(alpha, tau))
    lam = -1 - 1j * alpha
    assert rightmost_root(lam, tau) == pytest.approx(s, rel=1e-10)
    N = 400
    h = tau / N
    n = int(12 / h)
    t = np.arange(-N, n + 1) * h
    w = np.exp(s * t[:N + 1]).astype(complex)
    w = np.concatenate([w, np.zeros(n, dtype=complex)])
    for i in range(N, n + N):
        w[i + 1] = w[i] + 0.5 * h * lam * (w[i - N] + w[i + 1 - N])
    wd = np.empty_like(w)
    wd[N:] = lam * w[:n + 1]
    zdot = np.imag(np.conj(w[N:]) * wd[N:])
    drop = -np.trapezoid(zdot, dx=h) if hasattr(np, 'trapezoid') else -np.trapz(zdot, dx=h)
    assert drop == pytest.approx(T.dominant_mode_coefficient(alpha, tau), rel=1e-5)


def test_dominant_mode_agrees_with_first_order_to_first_order():
    alpha = 0.8
    assert T.dominant_mode_coefficient(alpha, 0.0) == pytest.approx(alpha / 2)
    gaps = [abs(T.dominant_mode_coefficient(alpha, t) - T.predicted_basin_coefficient(alpha, t))
            for t in (0.02, 0.01, 0.005)]
    # O(tau^2): halving tau divides the gap by about 4.
    assert gaps[0] / gaps[1] == pytest.approx(4, rel=0.1)
    assert gaps[1] / gaps[2] == pytest.approx(4, rel=0.1)


# -- summary -------------------------------------------------------------------

def test_summary_plain_values():
    s = T.summary(0.5, 0.1)
    for key in ('alpha', 'delay', 'kappa', 'rate_constant', 'undelayed_coefficient',
                'first_order_coefficient', 'dominant_mode_coefficient', 'rho_delay', 'rho_0',
                'tau_bar', 'argument_condition', 'switching_time', 'printed_switching_time'):
        assert key in s
    for v in s.values():
        assert type(v) in (float, bool)
    json.loads(json.dumps(s))
    assert s['kappa'] == pytest.approx(0.9 ** 2 + 0.25 * 0.01)
    assert s['argument_condition'] is True
    with pytest.raises(ValueError):
        T.summary(1.0, -0.1)
    with pytest.raises(ValueError):
        T.summary(float('nan'), 0.1)
