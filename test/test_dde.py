"""
The continuous reference DDE engine.

Closed form at tau = 0, order, batching, and an independent check against jitcdde
(a third-party adaptive DDE solver).
"""
from delaystab_ros.core.dde import solve_dde, undelayed_planar_state
from delaystab_ros.core.feedback import feedback, law_gain, switching_law
from delaystab_ros.core.history import make_history
from delaystab_ros.core.systems import planar, sln, so3, so3_to_state, son
import numpy as np
import pytest
from scipy.integrate import solve_ivp

SP = planar()
ALPHA, TAU = 1.0, 0.1
SWITCH_CASE = (1.0, 0.0, 0.3)      # z0 < C: z crosses zero about every 0.24


# --------------------------------------------------------------------------
# tau = 0: closed-form Filippov solution
# --------------------------------------------------------------------------

def planar_ode(alpha, sigma):
    def f(t, s):
        x, y, _ = s
        u = -x + alpha * y * sigma
        v = -y - alpha * x * sigma
        return [u, v, x * v - y * u]
    return f


@pytest.mark.parametrize('alpha,p', [(1.0, (1.0, 0.0, 0.3)), (0.5, (0.3, -0.8, -0.1)),
                                     (1.0, (1.0, 0.0, 0.8))])
def test_tau0_closed_form_against_solve_ivp(alpha, p):
    """Before z reaches 0 the undelayed system is a smooth ODE with sign(z0)."""
    t = np.linspace(0, 3, 31)
    res = solve_dde(SP, alpha, 0.0, p, 3.0, t_eval=t)
    V0 = p[0] ** 2 + p[1] ** 2
    hits = abs(p[2]) < alpha * V0 / 2
    t_hit = -0.5 * np.log(1 - 2 * abs(p[2]) / (alpha * V0)) if hits else np.inf
    smooth = t < t_hit
    sol = solve_ivp(planar_ode(alpha, np.sign(p[2])), (0, 3), p, t_eval=t[smooth],
                    rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(res.y[0][:, smooth], sol.y, atol=1e-10)
    if hits:
        assert len(res.zero_times[0]) == 1 and res.zero_times[0][0] == pytest.approx(t_hit)
        # Sliding: z = 0 and r = r(t_hit) e^{-(t - t_hit)}.
        after = ~smooth
        assert np.all(res.y[0, 2, after] == 0)
        r = np.hypot(res.y[0, 0, after], res.y[0, 1, after])
        np.testing.assert_allclose(r, np.sqrt(V0) * np.exp(-t[after]), rtol=1e-12)
    else:
        assert len(res.zero_times[0]) == 0


def test_tau0_limit_of_z_is_z0_minus_half_alpha_V0():
    alpha = np.array([1.0, 0.5])
    p = np.array([[1.0, 0.0, 2.0], [0.6, 0.8, 2.0]])
    y, t_hit = undelayed_planar_state(alpha, p, np.array([40.0]))
    np.testing.assert_allclose(y[:, 2, 0], 2.0 - alpha / 2, rtol=0, atol=1e-15)
    assert np.all(np.isinf(t_hit))


def test_so3_at_tau0_points_to_the_sampled_twin():
    state = so3_to_state(np.array([0.2, 1.1, 1.1]), np.array([3.0, -0.2, 0.1]))
    with pytest.raises(ValueError, match='simulate_sampled'):
        solve_dde(so3(), 1.0, 0.0, state, 1.0)


# --------------------------------------------------------------------------
# Switching at the true zero times
# --------------------------------------------------------------------------

def test_zero_times_are_zeros_of_z_relative_to_r2():
    res = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0)
    zt = res.zero_times[0]
    assert len(zt) >= 10
    np.testing.assert_allclose(res.switch_times[0], zt + TAU)
    at = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, t_eval=zt)
    r2 = at.y[0, 0] ** 2 + at.y[0, 1] ** 2
    # z scales like r^2: the zero is judged relative to r^2 (|dz/dt| ~ r^2).
    assert np.all(np.abs(at.y[0, 2]) < 1e-12 * r2)
    # and z really changes sign there
    before = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, t_eval=zt - 1e-6).y[0, 2]
    after = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, t_eval=zt + 1e-6).y[0, 2]
    assert np.all(np.sign(before) == -np.sign(after))


def test_late_switches_are_found_at_tiny_scale():
    """
    By t = 20 r^2 is ~1e-18; the switching times stay regularly spaced.

    Hybrid-model intervals do not depend on the scale.
    """
    res = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 20.0)
    zt = res.zero_times[0]
    assert zt[-1] > 19.0
    gaps = np.diff(zt[5:])
    assert np.ptp(gaps) < 1e-6 * gaps.mean()
    r2_end = res.final_state[0, 0] ** 2 + res.final_state[0, 1] ** 2
    assert r2_end < 1e-15


def test_observed_order_with_switches():
    """Sup-norm error of the dense output vs a tight solve, degree 2 (claimed order 3)."""
    te = np.linspace(0, 3, 601)
    tight = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, steps_per_delay=64, degree=7, t_eval=te)
    assert len(tight.zero_times[0]) >= 10
    ms, errs = (4, 8, 16), []
    for m in ms:
        r = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, steps_per_delay=m, degree=2, t_eval=te)
        assert len(r.zero_times[0]) == len(tight.zero_times[0])
        errs.append(np.abs(r.y - tight.y).max())
    h = TAU / np.array(ms)
    order = np.polyfit(np.log(h), np.log(errs), 1)[0]
    print('\n  m      h       error   (degree 2, claimed order 3)')
    for m, hh, e in zip(ms, h, errs):
        print(f'{m:3d} {hh:8.5f}  {e:.3e}')
    print(f'observed order {order:.2f}')
    assert r.order_claimed == 3
    assert order >= r.order_claimed - 0.5


def test_default_accuracy_with_switches():
    te = np.linspace(0, 5, 501)
    tight = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 5.0, steps_per_delay=32, degree=7, t_eval=te)
    r = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 5.0, t_eval=te)
    assert np.abs(r.y - tight.y).max() < 1e-10


# --------------------------------------------------------------------------
# Batching, per-member alpha, the law, histories
# --------------------------------------------------------------------------

@pytest.mark.slow
def test_batch_of_1000_equals_per_member_solves():
    rng = np.random.default_rng(7)
    p = rng.uniform(-1, 1, (1000, 3))
    te = np.linspace(0, 2, 41)
    batch = solve_dde(SP, ALPHA, TAU, p, 2.0, t_eval=te)
    assert batch.success
    n_switching = sum(len(z) > 0 for z in batch.zero_times)
    assert n_switching > 300
    for b in rng.choice(1000, 20, replace=False):
        one = solve_dde(SP, ALPHA, TAU, p[b], 2.0, t_eval=te)
        np.testing.assert_allclose(batch.y[b], one.y[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.zero_times[b], one.zero_times[0], rtol=0, atol=1e-12)


def test_per_member_alpha():
    alpha = np.array([0.5, 1.0, 1.5])
    p = np.array([[1.0, 0.0, 0.3], [0.5, 0.5, 0.1], [1.0, -0.2, 0.6]])
    batch = solve_dde(SP, alpha, TAU, p, 2.0)
    for b in range(3):
        one = solve_dde(SP, alpha[b], TAU, p[b], 2.0)
        np.testing.assert_allclose(batch.y[b], one.y[0], rtol=0, atol=1e-13)


def test_one_delay_per_call():
    with pytest.raises(ValueError, match='one delay per call'):
        solve_dde(SP, 1.0, [0.1, 0.2], [[1, 0, 0.3], [1, 0, 0.3]], 1.0)
    ok = solve_dde(SP, 1.0, [0.1, 0.1], [[1, 0, 0.3], [1, 0, 0.3]], 1.0)
    assert ok.success


@pytest.mark.parametrize('system', [son(2), son(3), son(4), sln(3)], ids=str)
def test_the_engines_layout_of_the_law_is_the_feedback_law(system):
    """The engine applies the law on (member, piece, component, node) arrays: same numbers."""
    rng = np.random.default_rng(system.dim)
    n = system.n_x
    x = rng.normal(size=(5, 2, n, 4))
    signs = np.sign(rng.normal(size=(5, 2, system.n_y)))
    alpha = rng.uniform(0.5, 2, 5)
    inner = switching_law(system, x, signs, law_gain(system, alpha)[:, None], axis=-2)
    # feedback() on the states at each node, with Y carrying the same signs
    states = np.concatenate([np.swapaxes(x, -1, -2),
                             np.broadcast_to(signs[:, :, None, :], (5, 2, 4, system.n_y))], -1)
    expected = feedback(system, states, alpha[:, None, None])
    np.testing.assert_array_equal(inner, np.swapaxes(expected, -1, -2))


def test_printed_order_is_the_law_with_minus_alpha():
    state = so3_to_state(np.array([0.2, 1.1, 1.1]), np.array([3.0, -0.2, 0.1]))
    hp = make_history(so3(), state, 'iota', alpha=1.0, delay=0.1, order='printed')
    printed = solve_dde(so3(), 1.0, 0.1, state, 2.0, history=hp, order='printed')
    minus = solve_dde(so3(), -1.0, 0.1, state, 2.0, history=hp)
    np.testing.assert_allclose(printed.y, minus.y, atol=1e-14)


def test_callable_history_equals_linear_history():
    hist = make_history(SP, [SWITCH_CASE], 'iota+', alpha=ALPHA, delay=TAU)
    a = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 2.0, history='iota+')
    b = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 2.0,
                  history=lambda s: hist.initial_states + s * hist.slope)
    np.testing.assert_allclose(a.y, b.y, atol=1e-14)


def test_grid_and_t_eval_outputs_agree():
    r_grid = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 1.0, steps_per_delay=4, record_every=2)
    np.testing.assert_allclose(r_grid.t, np.arange(0, 1.0001, 0.05), atol=1e-12)
    r_eval = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 1.0, steps_per_delay=4, t_eval=r_grid.t)
    np.testing.assert_allclose(r_grid.y, r_eval.y, atol=1e-15)


# --------------------------------------------------------------------------
# Independent third-party check: jitcdde (compiled C, adaptive RK with
# Hermite-interpolated past)
# --------------------------------------------------------------------------

@pytest.fixture(scope='module')
def jit_model(tmp_path_factory):
    """
    Planar DDE in jitcdde; sign(z(t - tau)) written as z / |z|.

    jitcdde has no event location; with a tiny min_step its step-size control
    crosses each sign jump by rejecting steps, which is slow but accurate.
    """
    jitcdde_mod = pytest.importorskip('jitcdde')
    symengine = pytest.importorskip('symengine')
    from jitcdde import t, y
    xd, yd, zd = y(0, t - TAU), y(1, t - TAU), y(2, t - TAU)
    sg = zd / symengine.Abs(zd)
    u = -xd + ALPHA * yd * sg
    v = -yd - ALPHA * xd * sg
    dde = jitcdde_mod.jitcdde([u, v, y(0) * v - y(1) * u], max_delay=TAU, verbose=False)
    try:
        # simplify=False: simplification needs sympy, not a dependency here.
        dde.compile_C(simplify=False, verbose=False)
    except Exception as exc:  # pragma: no cover - depends on the host's C compiler
        pytest.skip(f'jitcdde could not compile its C module: {exc}')
    return dde


def run_jitcdde(dde, p, times):
    hist = make_history(SP, [p], 'iota+', alpha=ALPHA, delay=TAU)
    m = hist.slope[0]
    dde.purge_past()
    # The iota+ history is linear: two Hermite anchors with slope m represent it exactly.
    dde.add_past_point(-TAU, np.asarray(p) - TAU * m, m)
    dde.add_past_point(0.0, np.asarray(p, dtype=float), m)
    dde.set_integration_parameters(rtol=1e-12, atol=1e-15, first_step=1e-3, max_step=0.01,
                                   min_step=1e-17)
    # (I2): the history's slope IS the first derivative of the solution at 0.
    dde.initial_discontinuities_handled = True
    return np.array([dde.integrate(tt) for tt in times])


@pytest.mark.graph   # jitcdde compiles its C module: runs the host's compiler
def test_jitcdde_boundary_coefficient(jit_model):
    """No switch: C = z0 - z(T) to 5 significant digits (measured agreement 1e-13)."""
    z0, T = 3.0, 16.0
    zj = run_jitcdde(jit_model, (1.0, 0.0, z0), [T])[0, 2]
    ours = solve_dde(SP, ALPHA, TAU, (1.0, 0.0, z0), T).final_state[0, 2]
    c_jit, c_ours = z0 - zj, z0 - ours
    assert f'{c_jit:.5g}' == f'{c_ours:.5g}' == '0.63961'
    assert abs(c_jit - c_ours) < 1e-10


@pytest.mark.graph   # as above
def test_jitcdde_trajectory_with_switches(jit_model):
    times = np.linspace(0.25, 3.0, 12)
    yj = run_jitcdde(jit_model, SWITCH_CASE, times)
    ours = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, t_eval=times)
    assert len(ours.zero_times[0]) >= 10
    # Measured: 6e-13 (jitcdde crosses the jumps by step rejection, rtol 1e-12).
    np.testing.assert_allclose(ours.y[0].T, yj, rtol=0, atol=1e-10)


# --------------------------------------------------------------------------
# The compiled pass (dde_kernel, numba) against the numpy path it copies
# --------------------------------------------------------------------------

def _both_paths(monkeypatch, *args, **kwargs):
    from delaystab_ros.core import dde
    compiled = solve_dde(*args, **kwargs)
    monkeypatch.setattr(dde, 'USE_KERNEL', False)
    reference = solve_dde(*args, **kwargs)
    monkeypatch.undo()
    return compiled, reference


@pytest.mark.parametrize('system', [son(2), son(3), son(4), sln(3)], ids=str)
def test_the_compiled_law_is_the_feedback_law_to_the_last_bit(system):
    kernel = pytest.importorskip('delaystab_ros.core.dde_kernel')
    if not kernel.AVAILABLE:
        pytest.skip('numba not available')
    rng = np.random.default_rng(system.dim + 1)
    x = rng.normal(size=(7, system.n_x, 6))
    signs = np.sign(rng.normal(size=(7, system.n_y)))
    signs[0, 0] = 0.0
    gain = law_gain(system, rng.uniform(-2, 2, 7))
    expected = switching_law(system, x, signs, gain, axis=-2)
    np.testing.assert_array_equal(kernel.switching_law(system, x, signs, gain), expected)


@pytest.mark.parametrize('case', ['planar T=20', 'planar batch', 'so3', 'sl3', 'z0=0', 'capped'])
def test_compiled_pass_agrees_with_the_numpy_path(monkeypatch, case):
    """
    The compiled pass sums its products in index order (numpy's BLAS and einsum do not).

    So the two agree to rounding, not to the last bit: states within 1e-15
    of the trajectory's scale, the same zeros within a few ulp of t.  (One
    ulp in z0 moves this T = 20 run by 4e-14 relative to r(t)^2 late on: the
    differences are the problem's own sensitivity to rounding.)
    """
    from delaystab_ros.core import dde
    if not dde.USE_KERNEL:
        pytest.skip('numba not available')
    rng = np.random.default_rng(3)
    if case == 'planar T=20':
        args = (SP, ALPHA, TAU, SWITCH_CASE, 20.0)
        kw = {'t_eval': np.linspace(0, 20, 201)}
    elif case == 'planar batch':
        args = (SP, rng.uniform(0.5, 1.5, 12), TAU, rng.uniform(-1, 1, (12, 3)), 3.03)
        kw = {}
    elif case == 'so3':
        state = so3_to_state(np.array([0.2, 1.1, 1.1]), np.array([3.0, -0.2, 0.1]))
        args, kw = (so3(), ALPHA, TAU, state, 3.0), {'history': 'iota'}
    elif case == 'sl3':
        system = sln(3)
        args = (system, ALPHA, TAU, rng.normal(size=(3, system.dim)) * 0.5, 2.0)
        kw = {'history': 'constant', 't_eval': np.linspace(0, 2, 57)}
    elif case == 'capped':
        args, kw = (SP, ALPHA, TAU, SWITCH_CASE, 3.0), {'steps_per_delay': 2, 'max_breakpoints': 1}
    else:
        args, kw = (SP, ALPHA, TAU, (1.0, 0.0, 0.0), 1.0), {}
    compiled, reference = _both_paths(monkeypatch, *args, **kw)
    assert (compiled.info['interval_pass'], reference.info['interval_pass']) == \
        ('compiled', 'numpy')
    scale = np.abs(reference.y).max()
    assert np.abs(compiled.y - reference.y).max() <= 1e-15 * scale
    np.testing.assert_allclose(compiled.final_state, reference.final_state, rtol=0,
                               atol=1e-15 * scale)
    assert compiled.max_pieces == reference.max_pieces
    assert compiled.dropped_breakpoints == reference.dropped_breakpoints
    for a, b, ea, eb in zip(compiled.zero_times, reference.zero_times, compiled.zero_entries,
                            reference.zero_entries):
        assert len(a) == len(b)
        np.testing.assert_array_equal(ea, eb)
        np.testing.assert_allclose(a, b, rtol=0, atol=16 * np.spacing(args[4]))
    if case == 'planar T=20':
        assert len(reference.zero_times[0]) >= 80
    if case == 'z0=0':                     # a zero on the grid, found from Y(t_k) = 0
        assert compiled.zero_times[0][0] == reference.zero_times[0][0] == 0.0
    if case == 'capped':
        assert reference.dropped_breakpoints > 0


def test_a_patched_law_runs_the_numpy_path(monkeypatch):
    """The compiled pass carries a copy of the law: a law patched in feedback is not it."""
    from delaystab_ros.core import feedback as fb
    calls = []
    law = fb.switching_law

    def counted(*args, **kwargs):
        calls.append(kwargs.get('axis'))
        return law(*args, **kwargs)

    monkeypatch.setattr(fb, 'switching_law', counted)
    assert solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 0.5).info['interval_pass'] == 'numpy'
    assert calls.count(-2) == 5            # the engine's layout, once per delay interval
