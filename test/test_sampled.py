"""The sampled-data twin: rounding of the delay, exact loop semantics, first-order convergence."""
from delaystab_ros.core.dde import solve_dde
from delaystab_ros.core.history import make_history
from delaystab_ros.core.sampled import delay_steps, SampledTwin, simulate_sampled
from delaystab_ros.core.systems import planar, so3, so3_to_state
import numpy as np
import pytest

SP = planar()


def naive_loop(alpha, tau, p, t_final, h):
    """
    Write the documented semantics out for ONE member, with scalars only.

    Independent of the module: its own rounding, its own history formula
    (the iota+ slope written from the paper's mu+, nu+, xi+) and its own
    planar law and held-control flow.
    """
    d = int(np.floor(tau / h + 0.5 + 1e-9))
    N = int(np.floor(t_final / h + 0.5 + 1e-9))
    x0, y0, z0 = p
    kap = (1 - tau) ** 2 + alpha ** 2 * tau ** 2
    mu = ((tau * alpha ** 2 - 1 + tau) * x0 + alpha * y0) / kap
    nu = (-alpha * x0 + (tau * alpha ** 2 - 1 + tau) * y0) / kap
    xi = x0 * nu - y0 * mu
    states = [np.array(p, dtype=float)]
    for k in range(N):
        j = k - d
        if j >= 0:
            sx, sy, sz = states[j]
        else:
            s = j * h
            sx, sy, sz = x0 + s * mu, y0 + s * nu, z0 + s * xi
        sg = np.sign(sz)
        u = -sx + alpha * sy * sg
        v = -sy - alpha * sx * sg
        x, y, z = states[-1]
        states.append(np.array([x + h * u, y + h * v, z + h * (x * v - y * u)]))
    return d, np.array(states)


@pytest.mark.parametrize('delay,step,expected', [
    (0.1, 0.01, 10),        # 0.1 / 0.01 = 10.000000000000002
    (0.0149, 0.01, 1),
    (0.015, 0.01, 2),       # exact tie: rounded up
    (0.0151, 0.01, 2),
    (0.15, 0.1, 2),         # a tie that is 1.4999999999999998 in binary
    (0.25, 0.1, 3),         # 2.5 -> 3
    (0.0, 0.01, 0),
    (0.3, 0.1, 3),          # 2.9999999999999996 in binary
])
def test_delay_rounding(delay, step, expected):
    assert delay_steps(delay, step) == expected


def test_delay_not_multiple_of_step_is_rounded_and_reported():
    h = 0.01
    res = simulate_sampled(SP, 1.0, [0.0149, 0.015, 0.0151, 0.1], [[1, 0, 0.3]] * 4, 0.5, h)
    assert res.delay_steps.tolist() == [1, 2, 2, 10]
    np.testing.assert_allclose(res.effective_delay, [0.01, 0.02, 0.02, 0.1], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(res.delay, [0.0149, 0.015, 0.0151, 0.1])
    # The history is built with the REQUESTED delay, sampled at j*h: compare
    # with a member whose history comes from delay 0.0149 but d = 1.
    hist = make_history(SP, [[1, 0, 0.3]], 'iota+', alpha=1.0, delay=0.0149)
    phi = hist(-0.01)[0]
    u0 = -phi[0] + phi[1] * np.sign(phi[2])
    assert res.y[0, 0, 1] == pytest.approx(1 + h * u0, abs=1e-15)


@pytest.mark.parametrize('alpha,tau,p', [(1.0, 0.1, (1.0, 0.0, 0.3)),
                                         (0.5, 0.037, (0.4, -0.7, 0.05)),
                                         (1.3, 0.0, (1.0, 0.2, 0.1))])
def test_twin_matches_documented_semantics(alpha, tau, p):
    h = 0.005
    d, ref = naive_loop(alpha, tau, p, 1.0, h)
    res = simulate_sampled(SP, alpha, tau, p, 1.0, h)
    assert res.delay_steps[0] == d
    assert res.y.shape == (1, 3, ref.shape[0])
    np.testing.assert_allclose(res.y[0].T, ref, rtol=0, atol=1e-12)


def test_per_member_alpha_and_delay_equal_separate_runs():
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (6, 3))
    alpha = np.array([0.5, 1.0, 1.5, 0.8, 2.0, 1.0])
    delay = np.array([0.1, 0.05, 0.0, 0.2, 0.1, 0.033])
    batch = simulate_sampled(SP, alpha, delay, p, 1.5, 0.01, record_every=7)
    for b in range(6):
        one = simulate_sampled(SP, alpha[b], delay[b], p[b], 1.5, 0.01, record_every=7)
        np.testing.assert_allclose(batch.y[b], one.y[0], rtol=0, atol=1e-14)
        np.testing.assert_array_equal(batch.switch_times[b], one.switch_times[0])
    # The ring buffer holds max(d) + 1 states, not the whole run.
    twin = SampledTwin(SP, alpha, delay, p, 0.01)
    assert twin._ring.shape == (int(delay_steps(delay, 0.01).max()) + 1, 6, 3)


def test_switch_times_are_sign_changes_of_the_sample():
    h, tau, p = 0.01, 0.1, (1.0, 0.0, 0.3)
    d, states = naive_loop(1.0, tau, p, 3.0, h)
    res = simulate_sampled(SP, 1.0, tau, p, 3.0, h)
    hist = make_history(SP, [p], 'iota+', alpha=1.0, delay=tau)
    z_sample = [states[k - d][2] if k >= d else hist((k - d) * h)[0, 2]
                for k in range(len(states) - 1)]
    sg = np.sign(z_sample)
    expected = [k * h for k in range(1, len(sg)) if sg[k] != sg[k - 1]]
    assert len(expected) >= 5
    np.testing.assert_allclose(res.switch_times[0], expected, rtol=0, atol=1e-12)
    assert res.switch_counts[0] == len(expected)


def test_record_every_and_step_class():
    res = simulate_sampled(SP, 1.0, 0.1, [1, 0, 0.3], 1.0, 0.01, record_every=30)
    np.testing.assert_allclose(res.t, [0, 0.3, 0.6, 0.9, 1.0], atol=1e-12)
    twin = SampledTwin(SP, 1.0, 0.1, [1, 0, 0.3], 0.01)
    for _ in range(100):
        twin.step()
    assert twin.k == 100
    np.testing.assert_array_equal(twin.state, res.final_state)


def test_twin_converges_to_the_dde_at_first_order():
    """Table of (h, error, ratio); no switch: the ratio is 2 when h halves."""
    ref = solve_dde(SP, 1.0, 0.1, [1.0, 0.0, 3.0], 3.0, steps_per_delay=16)
    rows = []
    for d in (10, 20, 40, 80):
        h = 0.1 / d
        res = simulate_sampled(SP, 1.0, 0.1, [1.0, 0.0, 3.0], 3.0, h, record_every=10 ** 6)
        rows.append((h, float(np.abs(res.final_state - ref.final_state).max())))
    print('\n   h        error     ratio')
    for i, (h, e) in enumerate(rows):
        ratio = rows[i - 1][1] / e if i else float('nan')
        print(f'{h:8.5f}  {e:.3e}  {ratio:6.3f}')
        if i:
            assert 1.9 < ratio < 2.1
    assert rows[-1][1] < 2e-3


def test_twin_with_switches_is_first_order_on_average():
    """Switches are seen up to one step late, so the error is O(h) but not smooth in h."""
    ref = solve_dde(SP, 1.0, 0.1, [1.0, 0.0, 0.3], 3.0, steps_per_delay=16)
    hs, errs = [], []
    for d in (10, 20, 40, 80, 160):
        h = 0.1 / d
        res = simulate_sampled(SP, 1.0, 0.1, [1.0, 0.0, 0.3], 3.0, h, record_every=10 ** 6)
        hs.append(h)
        errs.append(np.abs(res.final_state - ref.final_state).max())
    errs = np.array(errs)
    assert np.all(errs <= 1.5 * np.array(hs))
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 0.6 < slope < 1.4


def test_so3_twin_runs_at_zero_delay():
    state = so3_to_state(np.array([0.2, 1.1, 1.1]), np.array([3.0, -0.2, 0.1]))
    res = simulate_sampled(so3(), 1.0, 0.0, state, 2.0, 1e-3, history='iota')
    assert res.success and res.delay_steps[0] == 0
    # x decays like e^{-t} whatever the signs: |x|^2 follows dV/dt = -2V up to O(h).
    assert np.linalg.norm(res.final_state[0, :3]) == pytest.approx(
        np.linalg.norm(state[:3]) * np.exp(-2.0), rel=5e-3)
