"""
One test group per item of docs/ERRATA.md, each pinned with numbers.

Every expected value is derived here independently of the formula under test
(numerical solution of eq:coupled_uv, solve_ivp, sample-and-hold integration,
Newton on the characteristic equation) or is the number stated in docs/ERRATA.md.
"""
import cmath

from delaystab_ros.core import theory as T
from delaystab_ros.core.feedback import feedback
from delaystab_ros.core.history import is_consistent, make_history
from delaystab_ros.core.systems import planar, so3, so3_to_state, state_to_so3
from first_order_reference import coupled_uv_residual, first_order_flow, solve_coupled_uv
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import newton

RNG = np.random.default_rng(7)


def run_undelayed(system, states, alpha, T_end=8.0, h=1e-3, order='consistent'):
    """Sample-and-hold integration of the undelayed law (exact between samples)."""
    p = np.array(states, dtype=float)
    for _ in range(int(T_end / h)):
        p = system.step_held(p, feedback(system, p, alpha, order), h)
    return p


# -- ERRATA 1: undelayed basin direction -------------------------------------

def test_errata1_undelayed_basin_direction():
    alpha = 1.0
    inside = [1.0, 0.0, 0.3]       # |z0| = 0.3 < (alpha/2) V0 = 0.5
    outside = [1.0, 0.0, 0.8]      # |z0| = 0.8 > 0.5
    final = run_undelayed(planar(), [inside, outside], alpha)
    # x, y decay like e^{-t} either way (dV/dt = -2V); z decides.
    assert np.all(np.hypot(final[:, 0], final[:, 1]) < 2 * np.exp(-8.0))
    # Inside: z reaches the sliding plane and stays (chatter of size alpha V h).
    assert abs(final[0, 2]) < 1e-6
    # Outside: |z| falls by alpha V0 / 2 = 0.5 only, to z* = 0.3 != 0.
    assert final[1, 2] == pytest.approx(0.3, abs=2e-3)

    pts = np.array([inside, outside])
    assert list(T.in_undelayed_basin(pts, alpha)) == [True, False]
    assert list(T.printed_in_undelayed_basin(pts, alpha)) == [False, True]


def test_errata1_caption_z_axis_never_inside():
    # "No matter how large alpha, the z-axis is never inside R_alpha."
    z_axis = np.array([[0.0, 0.0, z] for z in (-2.0, -0.1, 0.1, 3.0)])
    for alpha in (0.5, 10.0, 1e6):
        assert not np.any(T.in_undelayed_basin(z_axis, alpha))
        assert np.all(T.printed_in_undelayed_basin(z_axis, alpha))   # printed: contradiction


# -- ERRATA 2: z-dynamics without the factor 2 -------------------------------

@pytest.mark.parametrize('alpha,tau', [(1.0, 0.1), (0.5, 0.2), (2.0, 0.05)])
def test_errata2_z_rate(alpha, tau):
    k = (1 - tau) ** 2 + alpha ** 2 * tau ** 2
    for x, y in RNG.normal(size=(10, 2)):
        V = x * x + y * y
        for q in (1, -1):
            u, v = solve_coupled_uv(x, y, alpha, tau, float(q))
            zdot = x * v - y * u
            assert zdot == pytest.approx(-q * alpha * V / k, rel=1e-12)
            assert T.z_rate(V, alpha, tau, q) == pytest.approx(zdot, rel=1e-12)
            assert T.printed_z_rate(V, alpha, tau, q) == pytest.approx(2 * zdot, rel=1e-12)
            # The same expression in (eq:positive_zone): tau (x v+ - y u+) = -alpha tau V / kappa,
            # which the printed factor 2 would contradict.
            if q == 1:
                assert tau * zdot == pytest.approx(
                    float(T.positive_zone_boundary(x, y, alpha, tau)), rel=1e-12)
                assert tau * T.printed_z_rate(V, alpha, tau) != pytest.approx(
                    float(T.positive_zone_boundary(x, y, alpha, tau)), rel=1e-3)


# -- ERRATA 3: predicted basin direction and coefficient --------------------

def test_errata3_coefficient_value_and_growth():
    assert T.predicted_basin_coefficient(1.0, 0.1) == pytest.approx(0.625, rel=1e-12)
    for alpha in (0.3, 1.0, 2.0):
        for tau in (1e-3, 0.01, 0.05):
            assert T.predicted_basin_coefficient(alpha, tau) > alpha / 2


def test_errata3_total_z_drop_in_mode_plus():
    alpha, tau = 1.0, 0.1
    p0 = [1.0, 0.0, 5.0]      # far above the switching curve: stays in P+
    sol = solve_ivp(first_order_flow(alpha, tau, 1.0), (0, 25), p0, rtol=1e-11, atol=1e-13)
    drop = p0[2] - sol.y[2, -1]
    assert drop == pytest.approx(0.625, rel=1e-8)
    assert drop == pytest.approx(T.predicted_basin_coefficient(alpha, tau) * 1.0, rel=1e-8)


def guard_plus(alpha, tau):
    def event(t, p):
        x, y, z = p
        u, v = solve_coupled_uv(x, y, alpha, tau, 1.0)
        return z - tau * (x * v - y * u)
    event.terminal = True
    event.direction = -1
    return event


def test_errata3_printed_direction_misclassifies():
    alpha, tau = 1.0, 0.1
    pts = np.array([[1.0, 0.0, 0.6], [1.0, 0.0, 0.7]])   # either side of 0.625 V0
    reached = []
    for p0 in pts:
        sol = solve_ivp(first_order_flow(alpha, tau, 1.0), (0, 25), p0,
                        events=guard_plus(alpha, tau), rtol=1e-11, atol=1e-13)
        reached.append(sol.t_events[0].size > 0)
    # 0.6 reaches the switching curve (then bounces to the origin), 0.7 stalls at z = 0.075.
    assert reached == [True, False]
    assert list(T.in_predicted_basin(pts, alpha, tau)) == reached
    assert list(T.printed_in_predicted_basin(pts, alpha, tau)) == [False, True]
    # ... and the undelayed basin misses the first point: the basin grew (Observation 1).
    assert list(T.in_undelayed_basin(pts, alpha)) == [False, False]


# -- ERRATA 4: negative case of (eq:coupled_uv) -----------------------------

@pytest.mark.parametrize('alpha,tau', [(1.0, 0.1), (0.5, 0.3)])
def test_errata4_negative_controls_consistent_exactly_below(alpha, tau):
    pts = RNG.uniform(-1, 1, size=(400, 3)) * [1.0, 1.0, 0.3]
    for x, y, z in pts:
        um, vm = T.negative_controls(x, y, alpha, tau)
        threshold = tau * (x * vm - y * um)
        # The minus controls solve (eq:coupled_uv) with its own sign() term iff that sign is -.
        consistent = np.allclose(coupled_uv_residual(um, vm, x, y, z, alpha, tau), 0, atol=1e-12)
        assert consistent == (z < threshold)                 # the corrected bullet
        assert consistent == bool(T.in_negative_zone([x, y, z], alpha, tau))   # eq:negative_zone
        if z > threshold:                                    # the printed bullet
            assert not consistent


# -- ERRATA 5: history embedding iota+- ---------------------------------------

@pytest.mark.parametrize('alpha,tau', [(1.0, 0.1), (0.5, 0.2)])
def test_errata5_iota_slopes(alpha, tau):
    p = np.random.default_rng(5).normal(size=(12, 3))   # has members on both sides of P+
    for kind, q in (('iota+', 1.0), ('iota-', -1.0)):
        h = make_history(planar(), p, kind, alpha=alpha, delay=tau)
        for k, (x0, y0, _) in enumerate(p):
            mu, nu = solve_coupled_uv(x0, y0, alpha, tau, q)
            assert np.allclose(h.slope[k], [mu, nu, x0 * nu - y0 * mu], rtol=1e-12, atol=1e-14)
        # (I2): the first control, the law on phi(-tau), equals the history slope --
        # on the members where the assumed sign of z(-tau) is the real one, and only there.
        u_first = feedback(planar(), h(-tau), alpha)
        match = np.all(np.isclose(u_first, h.slope[:, :2], rtol=1e-12, atol=1e-14), axis=1)
        cons = is_consistent(h, tau)
        assert np.array_equal(match, cons) and cons.any() and not cons.all()
    up, vp = T.positive_controls(p[:, 0], p[:, 1], alpha, tau)
    hp = make_history(planar(), p, 'iota+', alpha=alpha, delay=tau)
    assert np.allclose(hp.slope[:, 0], up) and np.allclose(hp.slope[:, 1], vp)


@pytest.mark.parametrize('alpha,tau', [(1.0, 0.1), (0.5, 0.2), (2.0, 0.05)])
def test_errata5_iota_plus_consistent_exactly_on_P_plus(alpha, tau):
    x0 = np.linspace(0.2, 2.0, 10)
    b = T.positive_zone_boundary(x0, 0.0, alpha, tau)
    for rel in (-1e-6, 1e-6, -0.5, 0.5, -3.0, 3.0):
        z0 = b + rel * np.abs(b)
        p = np.column_stack([x0, np.zeros_like(x0), z0])
        h = make_history(planar(), p, 'iota+', alpha=alpha, delay=tau)
        cons = is_consistent(h, tau)
        # Independently: sign of z(-tau) on the linear history.
        z_past = z0 - tau * h.slope[:, 2]
        assert np.array_equal(cons, z_past > 0)
        assert np.array_equal(cons, T.in_positive_zone(p, alpha, tau))
        assert np.all(cons == (rel > 0))
        hm = make_history(planar(), p * [1, 1, -1], 'iota-', alpha=alpha, delay=tau)
        assert np.array_equal(is_consistent(hm, tau),
                              T.in_negative_zone(p * [1, 1, -1], alpha, tau))


# -- ERRATA 6: switching time -------------------------------------------------

def test_errata6_switching_time():
    alpha, tau = 1.0, 0.1
    assert T.switching_time(alpha, tau) == pytest.approx(0.20260, abs=5e-6)
    # Direct integration from one guard (z = +alpha tau V/kappa, mode +) to the other.
    k = (1 - tau) ** 2 + alpha ** 2 * tau ** 2
    p0 = [1.0, 0.0, alpha * tau / k]
    sol = solve_ivp(first_order_flow(alpha, tau, 1.0), (0, 5), p0,
                    events=guard_plus(alpha, tau), rtol=1e-12, atol=1e-14)
    assert sol.t_events[0][0] == pytest.approx(0.20260, abs=5e-6)
    assert sol.t_events[0][0] == pytest.approx(T.switching_time(alpha, tau), rel=1e-9)
    # The hybrid simulation bounces with that interval from any start.
    res = T.HybridModel(alpha, tau).simulate([0.3, -0.8, 0.2], 1, 3.0)
    assert np.allclose(res.switch_intervals, 0.20260, atol=5e-6)
    # The printed formula is negative here.
    printed = T.printed_switching_time(alpha, tau)
    assert printed < 0
    assert printed == pytest.approx(
        2 * (k / (1 - tau - alpha ** 2 * tau)) * np.log(3 - (2 - 2 * tau) / k))


# -- ERRATA 7: so(3) order ----------------------------------------------------

def test_errata7_so3_restricted_to_planar_embedding():
    alpha = 1.3
    pts = RNG.normal(size=(20, 3))
    sys3, sys2 = so3(), planar()
    X = np.column_stack([pts[:, 0], pts[:, 1], np.zeros(20)])
    Yv = np.column_stack([np.zeros(20), np.zeros(20), pts[:, 2]])
    s3 = so3_to_state(X, Yv)
    u_cons = feedback(sys3, s3, alpha)
    u_print = feedback(sys3, s3, alpha, order='printed')
    u_planar = feedback(sys2, pts, alpha)
    # The planar law by hand, independent of the feedback module.
    sz = np.sign(pts[:, 2])
    by_hand = np.column_stack([-pts[:, 0] + alpha * pts[:, 1] * sz,
                               -pts[:, 1] - alpha * pts[:, 0] * sz])
    assert np.allclose(u_planar, by_hand)
    assert np.allclose(u_cons[:, :2], by_hand) and np.allclose(u_cons[:, 2], 0)
    assert not np.allclose(u_print[:, :2], by_hand)
    # dy/dt = x cross u: the consistent order moves y3 = z toward 0, the printed one away.
    for u, sign in ((u_cons, -1), (u_print, +1)):
        _, dy = state_to_so3(sys3.rhs(s3, u))
        assert np.allclose(dy[:, :2], 0)
        V = pts[:, 0] ** 2 + pts[:, 1] ** 2
        assert np.allclose(dy[:, 2], sign * alpha * V * sz)
        assert np.all(np.sign(dy[:, 2] * pts[:, 2]) == sign)


def test_errata7_so3_ydot_formula():
    alpha = 0.7
    x = RNG.normal(size=(20, 3))
    y = RNG.normal(size=(20, 3))
    ys = np.sign(y)
    V = np.sum(x * x, axis=1)
    push = V[:, None] * ys - np.sum(x * ys, axis=1)[:, None] * x
    s3 = so3_to_state(x, y)
    for order, sign in (('consistent', -1), ('printed', +1)):
        _, dy = state_to_so3(so3().rhs(s3, feedback(so3(), s3, alpha, order)))
        assert np.allclose(dy, sign * alpha * push)
    # <y~, push> = V |y~|^2 - <x, y~>^2 >= 0 (Cauchy-Schwarz): printed order pushes y
    # against its sign pattern, i.e. away from the origin.
    assert np.all(np.sum(ys * push, axis=1) >= -1e-12)


def test_errata7_undelayed_so3_in_embedding_converges_only_consistent():
    alpha = 1.0
    x0 = so3_to_state([1.0, 0.0, 0.0], [0.0, 0.0, 0.3])   # inside R_alpha
    cons = run_undelayed(so3(), x0, alpha, T_end=6.0, h=2e-3)
    prnt = run_undelayed(so3(), x0, alpha, T_end=6.0, h=2e-3, order='printed')
    xc, yc = state_to_so3(cons)
    xp, yp = state_to_so3(prnt)
    assert np.linalg.norm(xc) < 2 * np.exp(-6.0) and np.linalg.norm(xp) < 2 * np.exp(-6.0)
    assert np.linalg.norm(yc) < 1e-6                       # planar law: z -> 0
    assert yp[2] == pytest.approx(0.3 + 0.5, abs=2e-3)     # printed: |z| grows by alpha V0/2


# -- ERRATA 8: Theorem IV.1 rates ---------------------------------------------

def test_errata8_rho_delay_speedup_and_newton():
    alpha, tau = 0.5, 0.1
    rho = T.rho_delay(alpha, tau)
    assert rho > 1.0 == T.rho_0(alpha)
    rates = []
    for lam in (complex(-1, alpha), complex(-1, -alpha)):
        s = newton(lambda s: s - lam * cmath.exp(-s * tau), lam,
                   fprime=lambda s: 1 + lam * tau * cmath.exp(-s * tau), tol=1e-14)
        assert abs(s - lam * cmath.exp(-s * tau)) < 1e-12
        rates.append(-s.real)
    assert rho == pytest.approx(min(rates), rel=1e-10)
    # alpha > 1 breaks the argument condition; at alpha = 1 the rate drops below rho_0.
    assert not T.argument_condition(1.5)
    assert T.rho_delay(1.0, 0.1) < 1.0
