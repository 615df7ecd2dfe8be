"""
The unicycle as the Brockett integrator, its parking law, the sampled twin and the reference.

The coordinates are checked along exact unicycle motions (and a wrong sign is shown to
fail the same check), the arcs against a tight integration, the twin against its
definition and against the reference at first order, the reference against its own tight
run and against jitcdde (a third-party adaptive DDE solver) written from the pose equations.
"""
import math

from delaystab_ros.core import unicycle as uni
from delaystab_ros.core.feedback import feedback
from delaystab_ros.core.systems import planar
from delaystab_ros.core.unicycle import (arc_step, brockett_to_inputs, from_brockett, goal_error,
                                         inputs_to_brockett, Limits, ParkingLaw,
                                         quaternion_to_yaw, read_back,
                                         simulate_parking_reference, simulate_parking_sampled,
                                         to_brockett, wrap_angle, yaw_to_quaternion)
import numpy as np
import pytest
from scipy.integrate import solve_ivp

GOAL = (0.3, -0.2, 0.4)
LAW = ParkingLaw(1.0)
# Brockett state (1, 0, 0.3) of the planar tests (z crosses 0 about every 0.24 s at tau 0.1)
SWITCHING_POSE = from_brockett(np.array([1.0, 0.0, 0.3]))
TAU = 0.1


# --------------------------------------------------------------------------
# Coordinates
# --------------------------------------------------------------------------

def piecewise_motion(seed=3, pieces=6, length=0.4):
    """Piecewise-constant (v, omega) and the start pose, heading error kept inside (-pi, pi)."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(-1.0, 1.0, pieces)
    omega = rng.uniform(-1.5, 1.5, pieces)
    omega[2] = 0.0                   # a straight piece
    return np.array([0.5, 0.7, 0.9]), v, omega, length


def brockett_mismatch(brockett, inputs, goal=GOAL):
    """
    Largest |X(t) - brockett(pose(t))| along an exact unicycle motion.

    X integrates dx1 = u1, dx2 = u2, dx3 = x1 u2 - x2 u1 (tight DOP853) with
    u(t) = inputs(pose(t), v, omega): u2 = v - omega q(t) changes over a piece even
    though (v, omega) is held, so the pose along the piece is the exact arc from its start.
    """
    pose, v, omega, length = piecewise_motion()
    X = brockett(pose, goal)
    worst = 0.0
    for vk, wk in zip(v, omega):
        start = pose.copy()

        def f(t, x, start=start, vk=vk, wk=wk):
            u1, u2 = inputs(arc_step(start, vk, wk, t), vk, wk, goal)
            return [u1, u2, x[0] * u2 - x[1] * u1]

        sol = solve_ivp(f, (0.0, length), X, method='DOP853', rtol=1e-13, atol=1e-15,
                        dense_output=True)
        for s in np.linspace(0.0, length, 9):
            worst = max(worst, float(np.max(np.abs(sol.sol(s) - brockett(
                arc_step(start, vk, wk, s), goal)))))
        X = sol.y[:, -1]
        pose = arc_step(start, vk, wk, length)
    return worst


def test_a_unicycle_motion_is_an_integrator_motion_under_the_mapped_inputs():
    assert brockett_mismatch(to_brockett, inputs_to_brockett) < 1e-12


def test_a_wrong_sign_in_the_coordinates_fails_the_same_check():
    def x3_plus_2q(pose, goal):
        X = to_brockett(pose, goal)
        q = 0.5 * (X[..., 0] * X[..., 1] - X[..., 2])
        return np.stack([X[..., 0], X[..., 1], X[..., 0] * X[..., 1] + 2.0 * q], axis=-1)

    def u2_plus(pose, v, omega, goal):
        X = to_brockett(pose, goal)
        q = 0.5 * (X[..., 0] * X[..., 1] - X[..., 2])
        return np.stack([np.asarray(omega), v + omega * q], axis=-1)

    assert brockett_mismatch(x3_plus_2q, inputs_to_brockett) > 1e-3
    assert brockett_mismatch(to_brockett, u2_plus) > 1e-3


def test_dx3_dt_is_x1_u2_minus_x2_u1():
    rng = np.random.default_rng(5)
    poses = np.column_stack([rng.uniform(-2, 2, 50), rng.uniform(-2, 2, 50),
                             rng.uniform(-2.5, 2.5, 50)])
    v, omega = rng.uniform(-1, 1, 50), rng.uniform(-1, 1, 50)
    dt = 1e-5
    dX = (to_brockett(arc_step(poses, v, omega, dt), GOAL)
          - to_brockett(arc_step(poses, v, omega, -dt), GOAL)) / (2 * dt)
    X = to_brockett(poses, GOAL)
    u = inputs_to_brockett(poses, v, omega, GOAL)
    np.testing.assert_allclose(dX[:, :2], u, atol=1e-8)
    np.testing.assert_allclose(dX[:, 2], X[:, 0] * u[:, 1] - X[:, 1] * u[:, 0], atol=1e-8)
    # the rhs of the package's planar system is the same expression
    np.testing.assert_allclose(planar().rhs(X, u)[:, 2], X[:, 0] * u[:, 1] - X[:, 1] * u[:, 0],
                               atol=1e-15)


def test_the_maps_invert_each_other():
    rng = np.random.default_rng(8)
    poses = np.column_stack([rng.uniform(-3, 3, 200), rng.uniform(-3, 3, 200),
                             rng.uniform(-3.1, 3.1, 200) + GOAL[2]])
    back = from_brockett(to_brockett(poses, GOAL), GOAL)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-13)
    np.testing.assert_allclose(wrap_angle(back[:, 2] - poses[:, 2]), 0.0, atol=1e-14)
    X = np.column_stack([rng.uniform(-3.1, 3.1, 200), rng.uniform(-3, 3, 200),
                         rng.uniform(-5, 5, 200)])
    np.testing.assert_allclose(to_brockett(from_brockett(X, GOAL), GOAL), X, atol=1e-13)
    v, omega = rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200)
    v2, omega2 = brockett_to_inputs(poses, inputs_to_brockett(poses, v, omega, GOAL), GOAL)
    np.testing.assert_allclose(v2, v, atol=1e-14)
    np.testing.assert_array_equal(omega2, omega)


def test_the_goal_frame_is_the_pose_relative_to_the_goal():
    np.testing.assert_allclose(to_brockett(np.array(GOAL), GOAL), 0.0, atol=1e-16)
    rng = np.random.default_rng(2)
    poses = np.column_stack([rng.uniform(-2, 2, 20), rng.uniform(-2, 2, 20),
                             rng.uniform(-2, 2, 20)])
    # moving pose and goal by one rigid motion leaves the Brockett state alone
    a, shift = 1.1, np.array([0.7, -1.3])
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    moved = np.column_stack([poses[:, :2] @ R.T + shift, poses[:, 2] + a])
    g = np.asarray(GOAL)
    goal_moved = np.concatenate([R @ g[:2] + shift, [g[2] + a]])
    np.testing.assert_allclose(to_brockett(moved, goal_moved), to_brockett(poses, g), atol=1e-13)
    # in the goal frame: the pose relative to the goal, rotated by -thg
    e = goal_error(poses, g)
    np.testing.assert_allclose(to_brockett(e, (0, 0, 0)), to_brockett(poses, g), atol=1e-13)
    ahead = np.concatenate([g[:2] + 0.5 * np.array([math.cos(g[2]), math.sin(g[2])]), [g[2]]])
    np.testing.assert_allclose(goal_error(ahead, g), [0.5, 0.0, 0.0], atol=1e-15)


def test_angles_wrap_into_minus_pi_pi_and_quaternions_round_trip():
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(0.1) == 0.1 and wrap_angle(-3.0) == -3.0      # untouched inside
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi, abs=1e-15)
    th = np.linspace(-20, 20, 4001)
    qz, qw = yaw_to_quaternion(th)
    np.testing.assert_allclose(qz ** 2 + qw ** 2, 1.0, atol=1e-15)
    back = quaternion_to_yaw(qz, qw)
    assert np.all((back > -math.pi) & (back <= math.pi))
    np.testing.assert_allclose(wrap_angle(back - th), 0.0, atol=1e-13)
    inside = np.abs(th) < 3.0
    assert np.max(np.abs(back[inside] - th[inside])) <= 1e-15
    p = np.array([1.5, -0.25, 8.0])
    r = read_back(p)
    assert r[0] == 1.5 and r[1] == -0.25 and r[2] == pytest.approx(8.0 - 2 * math.pi)


# --------------------------------------------------------------------------
# Arcs
# --------------------------------------------------------------------------

@pytest.mark.parametrize('v,omega', [(0.8, 1.3), (-0.5, -2.0), (0.7, 0.0), (0.7, 1e-9),
                                     (0.0, 0.9), (1.0, 40.0)])
def test_arc_step_is_the_exact_held_command_flow(v, omega):
    pose, dt = np.array([0.2, -0.4, 2.5]), 0.37

    def f(t, p):
        return [v * math.cos(p[2]), v * math.sin(p[2]), omega]

    sol = solve_ivp(f, (0, dt), pose, method='DOP853', rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(arc_step(pose, v, omega, dt), sol.y[:, -1], rtol=0, atol=1e-12)


def test_arc_step_is_continuous_through_omega_zero_and_vectorized():
    pose = np.array([0.2, -0.4, 2.5])
    line = arc_step(pose, 0.7, 0.0, 0.1)
    np.testing.assert_allclose(line, [0.2 + 0.07 * math.cos(2.5), -0.4 + 0.07 * math.sin(2.5),
                                      2.5], rtol=0, atol=1e-16)
    for w in (1e-14, 1e-8, 1e-4, 2e-2):
        closed = pose + np.array([0.7 / w * (math.sin(2.5 + 0.1 * w) - math.sin(2.5)),
                                  -0.7 / w * (math.cos(2.5 + 0.1 * w) - math.cos(2.5)),
                                  0.1 * w])
        tol = 1e-16 / w if w < 1e-3 else 1e-15     # the closed form's own cancellation
        np.testing.assert_allclose(arc_step(pose, 0.7, w, 0.1), closed, atol=max(tol, 2e-16))
    P = np.tile(pose, (4, 1))
    v, w = np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.0, 1.0, -1.0, 2.0])
    batch = arc_step(P, v, w, 0.05)
    for i in range(4):
        np.testing.assert_array_equal(batch[i], arc_step(pose, v[i], w[i], 0.05))


# --------------------------------------------------------------------------
# Limits and the law
# --------------------------------------------------------------------------

def test_limits_clip_speeds_then_the_change_from_the_previous_command():
    off = Limits()
    assert not off.active and off.apply(5.0, -7.0, (0.0, 0.0), 0.01) == (5.0, -7.0)
    lim = Limits(v_max=0.5, omega_max=1.0, accel_max=2.0, angular_accel_max=10.0)
    assert lim.apply(3.0, -4.0) == (0.5, -1.0)                      # no previous: speeds only
    v, w = lim.apply(3.0, -4.0, previous=(0.0, 0.0), step=0.1)
    assert v == pytest.approx(0.2) and w == -1.0                     # 2 m/s^2 x 0.1 s
    v, w = lim.apply(np.array([3.0, -3.0]), np.array([0.0, 0.0]),
                     previous=(np.array([0.45, 0.0]), np.array([0.5, -0.95])), step=0.01)
    np.testing.assert_allclose(v, [0.47, -0.02])
    np.testing.assert_allclose(w, [0.4, -0.85])
    assert Limits(v_max=math.inf).apply(9.0, 9.0) == (9.0, 9.0)
    with pytest.raises(ValueError, match='step between commands'):
        lim.apply(1.0, 1.0, previous=(0.0, 0.0))
    for bad in ({'v_max': -1.0}, {'accel_max': math.nan}, {'omega_max': 'fast'},
                {'angular_accel_max': True}):
        name = next(iter(bad))
        with pytest.raises(ValueError, match=f'{name} must be a number >= 0'):
            Limits(**bad)


def test_the_parking_law_is_the_core_law_mapped_with_the_same_pose():
    rng = np.random.default_rng(4)
    poses = np.column_stack([rng.uniform(-2, 2, 30), rng.uniform(-2, 2, 30),
                             rng.uniform(-3, 3, 30)])
    law = ParkingLaw(1.3, GOAL)
    v, w = law.command(poses)
    X = to_brockett(poses, GOAL)
    u = feedback(planar(), X, 1.3)
    v2, w2 = brockett_to_inputs(poses, u, GOAL)
    np.testing.assert_array_equal(w, w2)
    np.testing.assert_allclose(v, v2, rtol=0, atol=1e-15)
    # one pose: floats the Twist message takes
    one = law.command(poses[0])
    assert all(isinstance(c, float) for c in one)
    assert one == pytest.approx((v[0], w[0]), abs=1e-15)
    # with the Brockett state and fixed signs: the same numbers
    vb, wb = law.brockett_command(X, np.sign(X[:, 2]))
    np.testing.assert_allclose(vb, v, atol=1e-13)
    np.testing.assert_allclose(wb, w, atol=1e-13)
    assert law.command(np.asarray(GOAL)) == (0.0, 0.0)


@pytest.mark.parametrize('kwargs,match', [
    ({'alpha': 0.0}, r'alpha must be a number in \(0, 100\]'),
    ({'alpha': math.inf}, 'alpha must be'), ({'alpha': 'one'}, 'alpha must be'),
    ({'goal': (0, 0)}, 'goal must be a pose'), ({'goal': (0, 0, math.nan)}, 'goal must be'),
    ({'order': 'backwards'}, 'law order must be one of'),
    ({'limits': {'v_max': 1}}, 'limits must be a Limits')])
def test_the_law_refuses_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ParkingLaw(**kwargs)


# --------------------------------------------------------------------------
# The sampled twin
# --------------------------------------------------------------------------

def by_definition(pose, law, d, n, h):
    """Run the twin as written in its definition, one step at a time."""
    poses, cmds, prev = [np.asarray(pose, dtype=float)], [], None
    for k in range(n):
        v, w = law.command(read_back(poses[max(k - d, 0)]), previous=prev, step=h)
        cmds.append((v, w))
        poses.append(arc_step(poses[-1], v, w, h))
        prev = (v, w)
    return np.array(poses), np.array(cmds)


@pytest.mark.parametrize('delay,d', [(0.0, 0), (0.1, 10), (0.105, 11), (0.3, 30)])
def test_the_twin_is_its_definition_bit_for_bit(delay, d):
    law = ParkingLaw(1.0, GOAL, limits=Limits(v_max=0.8, accel_max=3.0))
    res = simulate_parking_sampled(SWITCHING_POSE, law, delay, 0.8, 0.01)
    assert res.delay_steps == d and res.effective_delay == pytest.approx(d * 0.01)
    poses, cmds = by_definition(SWITCHING_POSE, law, d, 80, 0.01)
    np.testing.assert_array_equal(res.poses, poses)
    np.testing.assert_array_equal(res.commands, cmds)
    np.testing.assert_array_equal(res.t, np.arange(81) * 10_000_000 / 1e9)   # stamps in ns
    if d:   # the constant pre-history: the first commands answer pose 0 (rate-limited)
        assert np.all(cmds[1:d + 1, 0] - cmds[:d, 0] <= 3.0 * 0.01 + 1e-15)
    assert np.max(np.abs(res.commands[:, 0])) <= 0.8


def test_the_delay_in_steps_is_a_ceiling_in_integer_nanoseconds():
    assert uni.delay_steps_ns(0.3, 0.1)[0] == 3          # 0.3 / 0.1 = 2.9999999999999996
    assert uni.delay_steps_ns(0.15, 0.1)[0] == 2         # ceil, not round
    assert uni.delay_steps_ns(0.1, 0.003)[0] == 34
    assert uni.delay_steps_ns(0.0, 0.01)[0] == 0
    with pytest.raises(ValueError, match='step must be at least 1 ns'):
        uni.delay_steps_ns(0.1, 1e-10)
    with pytest.raises(ValueError, match='delay must be finite and >= 0'):
        uni.delay_steps_ns(-0.1, 0.01)


def test_a_batch_is_its_members():
    rng = np.random.default_rng(6)
    P = np.column_stack([rng.uniform(-1, 1, 5), rng.uniform(-1, 1, 5), rng.uniform(-3, 3, 5)])
    batch = simulate_parking_sampled(P, LAW, 0.05, 1.0, 0.01, record_every=7)
    assert batch.poses.shape == (5, 16, 3) and batch.commands.shape == (5, 15, 2)
    for i in range(5):
        one = simulate_parking_sampled(P[i], LAW, 0.05, 1.0, 0.01, record_every=7)
        np.testing.assert_array_equal(batch.poses[i], one.poses)
        np.testing.assert_array_equal(batch.switch_times[i], one.switch_times)
        assert batch.n_switches[i] == one.n_switches
    assert batch.converged().shape == (5,)


def test_the_twin_converges_to_the_reference_at_first_order():
    ref = simulate_parking_reference(SWITCHING_POSE, LAW, TAU, 3.0, t_eval=[3.0])
    assert ref.n_switches >= 10
    steps = np.array([0.01, 0.005, 0.0025, 0.00125])
    errors = np.array([np.max(np.abs(simulate_parking_sampled(
        SWITCHING_POSE, LAW, TAU, 3.0, h, record_every=10 ** 6).final_pose - ref.final_pose))
        for h in steps])
    order = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert np.all(np.diff(errors) < 0) and 0.8 < order < 1.3, (order, errors)


def test_undelayed_twin_converges_to_the_closed_form_reference():
    """
    At tau = 0 the reference is the Filippov solution (sliding on x3 = 0) mapped to poses.

    The twin chatters about x3 = 0 with an amplitude of order h, so its error is O(h)
    but not regular (measured sup error / h: 0.59, 0.42, 0.17, 0.32).
    """
    te = np.linspace(0.0, 3.0, 301)
    ref = simulate_parking_reference(SWITCHING_POSE, LAW, 0.0, 3.0, t_eval=te)
    assert ref.n_switches == 1 and 0.4 < ref.switch_times[0] < 0.5   # it reached sliding
    steps = (5e-3, 2.5e-3, 1.25e-3, 6.25e-4)
    errors = np.array([np.max(np.abs(simulate_parking_sampled(
        SWITCHING_POSE, LAW, 0.0, 3.0, h, record_every=int(round(0.01 / h))).poses - ref.poses))
        for h in steps])
    assert np.all(errors <= np.array(steps)) and errors[-1] < errors[0] / 5, errors


def test_a_heading_error_sliding_on_pi_is_followed_at_tau_0():
    """
    Far away the wrapped law can hold the heading error on +-pi (Filippov on the wrap).

    The twin chatters across the wrap and follows the slide at first order; at its end
    both sides turn away at once (omega_B = -omega_A), the continuation is not unique
    and the twin's choice depends on h, so the comparison stops there.
    """
    pose = np.array([-4.92908171, 4.54448962, 2.82926883])
    probe = simulate_parking_reference(pose, LAW, 0.0, 1.0, t_eval=[1.0])
    (start, end), = probe.info['wrap_slides']   # one slide
    assert 0.1 < start < end < 0.5
    te = np.linspace(0.0, 0.38, 39)
    assert te[-1] < end
    ref = simulate_parking_reference(pose, LAW, 0.0, te[-1], t_eval=te)
    assert np.all(np.abs(goal_error(ref.poses[te > start + 0.01], (0, 0, 0))[:, 2]) == math.pi)

    def features(p):   # heading through cos and sin: pi and -pi are the same heading
        return np.column_stack([p[:, 0], p[:, 1], np.cos(p[:, 2]), np.sin(p[:, 2])])

    errors = [np.max(np.abs(features(simulate_parking_sampled(
        pose, LAW, 0.0, te[-1], h, record_every=int(round(0.01 / h))).poses)
        - features(ref.poses))) for h in (1e-3, 5e-4, 2.5e-4)]
    # measured 3.2e-3, 1.6e-3, 9.5e-4
    assert errors[2] < errors[1] < errors[0] < 5e-3, errors


# --------------------------------------------------------------------------
# The reference engine
# --------------------------------------------------------------------------

def test_reference_accuracy_against_a_tight_run():
    te = np.linspace(0.25, 5.0, 100)
    tight = simulate_parking_reference(SWITCHING_POSE, LAW, TAU, 5.0, t_eval=te, rtol=1e-13,
                                       breakpoint_generations=8, samples_per_step=16)
    r = simulate_parking_reference(SWITCHING_POSE, LAW, TAU, 5.0, t_eval=te)
    assert r.n_switches == tight.n_switches >= 19
    # measured 1.4e-13 (breakpoint_generations = 0: 7e-12; rtol 1e-8: 4e-13)
    assert np.max(np.abs(r.poses - tight.poses)) < 1e-11
    np.testing.assert_allclose(r.switch_times, tight.switch_times, rtol=0, atol=1e-11)
    # switch times are zeros of the law's x3, one delay earlier
    z = simulate_parking_reference(SWITCHING_POSE, LAW, TAU, 5.0,
                                   t_eval=np.asarray(r.switch_times) - TAU)
    X = z.brockett()
    assert np.all(np.abs(X[:, 2]) < 1e-11 * (X[:, 0] ** 2 + X[:, 1] ** 2))


def test_the_past_read_in_plain_floats_is_scipys_dense_output_bit_for_bit(monkeypatch):
    te = np.linspace(0.0, 5.0, 251)
    plain = simulate_parking_reference(SWITCHING_POSE, LAW, TAU, 5.0, t_eval=te)
    # The past was read in plain floats (checked against this scipy's DOP853 output).
    assert uni.PLAIN_DENSE == [True]
    monkeypatch.setattr(uni, 'PLAIN_DENSE', [False])
    scipys = simulate_parking_reference(SWITCHING_POSE, LAW, TAU, 5.0, t_eval=te)
    assert np.array_equal(plain.poses, scipys.poses) and plain.n_switches >= 19
    assert np.array_equal(plain.switch_times, scipys.switch_times)
    assert np.array_equal(plain.commands, scipys.commands)


def test_reference_refuses_what_it_cannot_do():
    accel = ParkingLaw(1.0, limits=Limits(accel_max=1.0))
    with pytest.raises(ValueError, match='no acceleration limits'):
        simulate_parking_reference(SWITCHING_POSE, accel, TAU, 1.0)
    speed = ParkingLaw(1.0, limits=Limits(v_max=0.2))
    with pytest.raises(ValueError, match='at tau = 0'):
        simulate_parking_reference(SWITCHING_POSE, speed, 0.0, 1.0)
    clipped = simulate_parking_reference(SWITCHING_POSE, speed, TAU, 2.0)
    assert np.max(np.abs(clipped.commands[:, 0])) <= 0.2
    with pytest.raises(ValueError, match='t_eval must be increasing'):
        simulate_parking_reference(SWITCHING_POSE, LAW, TAU, 1.0, t_eval=[0.5, 0.2])
    with pytest.raises(ValueError, match='rtol must be in'):
        simulate_parking_reference(SWITCHING_POSE, LAW, TAU, 1.0, rtol=1e-16)
    with pytest.raises(ValueError, match='initial_pose must have shape'):
        simulate_parking_reference([1.0, 2.0], LAW, TAU, 1.0)


@pytest.fixture(scope='module')
def jit_unicycle():
    """Build the delayed unicycle loop in jitcdde from the pose equations; sign(x3) = x3/|x3|."""
    jitcdde_mod = pytest.importorskip('jitcdde')
    symengine = pytest.importorskip('symengine')
    from jitcdde import t, y
    xd, yd, thd = (y(i, t - TAU) for i in range(3))
    x2 = xd * symengine.cos(thd) + yd * symengine.sin(thd)
    q = xd * symengine.sin(thd) - yd * symengine.cos(thd)
    x3 = thd * x2 - 2 * q
    sg = x3 / symengine.Abs(x3)
    u1 = -thd + LAW.alpha * x2 * sg
    u2 = -x2 - LAW.alpha * thd * sg
    v = u2 + u1 * q
    dde = jitcdde_mod.jitcdde([v * symengine.cos(y(2)), v * symengine.sin(y(2)), u1],
                              max_delay=TAU, verbose=False)
    try:
        dde.compile_C(simplify=False, verbose=False)
    except Exception as exc:  # pragma: no cover - depends on the host's C compiler
        pytest.skip(f'jitcdde could not compile its C module: {exc}')
    return dde


@pytest.mark.graph   # jitcdde compiles its C module: runs the host's compiler
def test_reference_against_jitcdde_on_a_switching_run(jit_unicycle):
    p = SWITCHING_POSE
    jit_unicycle.purge_past()
    # the constant pre-history: two Hermite anchors with zero slope represent it exactly
    jit_unicycle.add_past_point(-TAU, p, np.zeros(3))
    jit_unicycle.add_past_point(0.0, p, np.zeros(3))
    jit_unicycle.set_integration_parameters(rtol=1e-12, atol=1e-15, first_step=1e-3,
                                            max_step=0.01, min_step=1e-17)
    jit_unicycle.initial_discontinuities_handled = True
    times = np.linspace(0.25, 5.0, 20)
    yj = np.array([jit_unicycle.integrate(tt) for tt in times])
    ours = simulate_parking_reference(p, LAW, TAU, 5.0, t_eval=times)
    assert ours.n_switches >= 19
    # measured 2e-12 (jitcdde crosses the jumps by step rejection, rtol 1e-12)
    np.testing.assert_allclose(ours.poses, yj, rtol=0, atol=1e-10)
