"""sl(n) through every engine and the graph: the proof that the Cartan-pair seams are real."""
from delaystab_ros.core import feedback
from delaystab_ros.core.engines import ENGINES, Problem, simulate
from delaystab_ros.core.history import make_history
from delaystab_ros.core.systems import planar, sln
import numpy as np
import pytest

SL3 = sln(3)
# Documented initial state (x in the basis of sym_0(3), then Y12, Y13, Y23): every
# entry of Y changes sign before t = 3 (the reference engine locates 38 zeros, 12-13 each).
SL3_STATE = np.array([-0.64, 2.0, 0.76, -1.2, 0.07, 0.58, -0.19, 0.68])
ALPHA, TAU = 1.0, 0.1


def test_sl3_dimensions_and_names():
    assert (SL3.n_x, SL3.n_y, SL3.dim) == (5, 3, 8)
    assert SL3.component_names == ['d1', 'd2', 'X12', 'X13', 'X23', 'Y12', 'Y13', 'Y23']


@pytest.mark.graph
def test_sl3_graph_equals_the_sampled_twin():
    """system: sln, n: 3 through plant, relay, controller and monitor: the twin to 1e-12."""
    states = np.stack([SL3_STATE, -0.5 * SL3_STATE[::-1]])
    problem = Problem(SL3, states, ALPHA, TAU, 1.0, history='iota', step=2e-3)
    graph = ENGINES['ros'].simulate(problem)
    twin = ENGINES['sampled'].simulate(problem)
    assert graph.success, graph.message
    assert graph.y.shape == twin.y.shape == (2, 8, 501)
    np.testing.assert_allclose(graph.t, twin.t, rtol=0, atol=1e-12)
    assert np.max(np.abs(graph.y - twin.y)) <= 1e-12
    # the run switched (an entry of Y changed sign in the delayed samples): the test has teeth
    assert graph.n_switches[0] > 10


def test_engines_declare_what_they_cannot_do():
    two = np.stack([SL3_STATE, SL3_STATE])
    per_member_delay = Problem(SL3, two, ALPHA, [0.1, 0.2], 1.0, history='constant')
    assert ENGINES['reference'].limits(per_member_delay)
    assert not ENGINES['sampled'].limits(per_member_delay)
    undelayed = Problem(SL3, SL3_STATE, ALPHA, 0.0, 1.0, history='constant')
    assert any('tau = 0' in why for why in ENGINES['reference'].limits(undelayed))
    with pytest.raises(ValueError, match="engine 'reference' cannot run this problem"):
        simulate(undelayed, 'reference')
    gains = Problem(SL3, two, [1.0, 2.0], 0.1, 1.0, history='iota')
    assert any('per-member alphas' in why for why in ENGINES['ros'].limits(gains))
    with pytest.raises(ValueError, match='unknown engine'):
        simulate(undelayed, 'rk4')


def test_sl3_sampled_twin_converges_to_the_reference_engine_at_first_order():
    problem = Problem(SL3, SL3_STATE, ALPHA, TAU, 2.0, history='iota')
    ref = simulate(problem, 'reference').final_state
    steps = np.array([1e-3, 5e-4, 2.5e-4, 1.25e-4])
    errors = np.array([np.max(np.abs(simulate(problem.with_options(step=h), 'sampled')
                                     .final_state - ref)) for h in steps])
    assert np.all(np.diff(errors) < 0)
    # a zero-order hold is first order (the switch times make single ratios irregular)
    order = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert 0.7 < order < 1.6, (order, errors)


@pytest.fixture(scope='module')
def jit_sl3():
    """sl(3) DDE in jitcdde, written from the matrices (not from our structure constants)."""
    jitcdde_mod = pytest.importorskip('jitcdde')
    symengine = pytest.importorskip('symengine')
    from jitcdde import t, y
    pair = SL3.pair
    n = 3
    past = [y(k, t - TAU) for k in range(SL3.dim)]
    now = [y(k) for k in range(SL3.dim)]

    def m_matrix(coords):
        return symengine.Matrix([[sum(c * float(pair.m_basis[a, i, j])
                                      for a, c in enumerate(coords))
                                  for j in range(n)] for i in range(n)])

    def skew(ys):
        Y = symengine.zeros(n, n)
        for k, (i, j) in enumerate([(0, 1), (0, 2), (1, 2)]):
            Y[i, j], Y[j, i] = ys[k], -ys[k]
        return Y

    Xd = m_matrix(past[:5])
    S = skew([v / symengine.Abs(v) for v in past[5:]])
    U = -Xd - 0.5 * ALPHA * (S * Xd - Xd * S)
    u = [sum(float(pair.m_basis[a, i, j]) * U[i, j] for i in range(n) for j in range(n))
         for a in range(5)]
    X = m_matrix(now[:5])
    Um = m_matrix(u)
    C = Um * X - X * Um
    rhs = u + [C[0, 1], C[0, 2], C[1, 2]]
    dde = jitcdde_mod.jitcdde(rhs, max_delay=TAU, verbose=False)
    try:
        dde.compile_C(simplify=False, verbose=False)
    except Exception as exc:  # pragma: no cover - depends on the host's C compiler
        pytest.skip(f'jitcdde could not compile its C module: {exc}')
    return dde


@pytest.mark.slow
def test_sl3_reference_engine_against_jitcdde_on_a_switching_trajectory(jit_sl3):
    hist = make_history(SL3, [SL3_STATE], 'iota', alpha=ALPHA, delay=TAU)
    m = hist.slope[0]
    jit_sl3.purge_past()
    jit_sl3.add_past_point(-TAU, SL3_STATE - TAU * m, m)
    jit_sl3.add_past_point(0.0, SL3_STATE, m)
    jit_sl3.set_integration_parameters(rtol=1e-12, atol=1e-15, first_step=1e-3, max_step=0.01,
                                       min_step=1e-17)
    jit_sl3.initial_discontinuities_handled = True
    times = np.linspace(0.25, 3.0, 12)
    yj = np.array([jit_sl3.integrate(tt) for tt in times])
    ours = simulate(Problem(SL3, SL3_STATE, ALPHA, TAU, 3.0, history=hist, t_eval=times),
                    'reference')
    zeros = ours.raw.zero_entries[0]
    assert len(zeros) >= 10 and set(zeros.tolist()) == {0, 1, 2}  # every entry of Y switched
    np.testing.assert_allclose(ours.y[0].T, yj, rtol=0, atol=1e-9)


@pytest.mark.graph
def test_changing_the_law_in_its_one_place_changes_every_engine_and_the_graph(monkeypatch):
    """A saturation |u_i| <= 0.4 put into feedback.switching_law reaches all three engines."""
    problem = Problem(planar(), [1.0, 0.0, 0.3], 1.0, 0.1, 1.0, history='iota+', step=2e-3,
                      t_eval=np.linspace(0.0, 1.0, 501))
    before = {name: simulate(problem, name) for name in ENGINES}
    law = feedback.switching_law

    def saturated(*args, **kwargs):
        return np.clip(law(*args, **kwargs), -0.4, 0.4)

    monkeypatch.setattr(feedback, 'switching_law', saturated)
    after = {name: simulate(problem, name) for name in ENGINES}
    for name in ENGINES:
        assert np.max(np.abs(after[name].final_state - before[name].final_state)) > 0.05, name
        # x moves no faster than the saturation allows
        dx = np.diff(after[name].y[0, :2], axis=-1) / np.diff(after[name].t)
        assert np.max(np.abs(dx)) <= 0.4 + 1e-3, name
    assert np.max(np.abs(after['ros'].y - after['sampled'].y)) <= 1e-12
    # and the reference engine agrees with the saturated twin at the twin's order
    assert np.max(np.abs(after['reference'].final_state - after['sampled'].final_state)) < 2e-3
