"""Experiments over the engine table: basin boundary, convergence rate, so(3) heatmap cell."""
import math

from delaystab_ros.core.engines import ENGINES, Problem, simulate
from delaystab_ros.core.systems import planar
from delaystab_ros.core.theory import predicted_basin_coefficient, rho_delay
from delaystab_ros.experiments.basin import basin_boundary
from delaystab_ros.experiments.heatmap import heatmap
from delaystab_ros.experiments.rate import rate
import numpy as np
import pytest
from scipy.optimize import fsolve


@pytest.fixture(scope='module')
def boundary_alpha1_tau01():
    return basin_boundary(1.0, 0.1)


@pytest.mark.parametrize('alpha', [1.0, 0.5])
def test_undelayed_boundary_is_half_alpha(alpha):
    """ERRATA 1: |z0| < (alpha/2)(x0^2 + y0^2) at tau = 0."""
    r = basin_boundary(alpha, 0.0)
    assert abs(r['boundary_coefficient'] - alpha / 2) < 1e-12
    assert r['undelayed_coefficient'] == alpha / 2
    assert r['verified'] and r['lo_converged'] and not r['hi_converged']


def test_delayed_boundary_alpha1_tau01(boundary_alpha1_tau01):
    r = boundary_alpha1_tau01
    c = r['boundary_coefficient']
    assert f'{c:.5g}' == '0.63961'
    # Observation 1 with ERRATA 3: the basin grows with the delay, beyond the
    # first-order prediction alpha / (2 (1 - tau - alpha^2 tau)) = 0.625.
    assert r['first_order_coefficient'] == pytest.approx(0.625, abs=1e-15)
    assert c > r['first_order_coefficient'] > r['undelayed_coefficient'] == 0.5
    assert r['exceeds_first_order'] and r['exceeds_undelayed']
    assert r['z_kept_sign'] and r['tail_relative'] < 1e-12


def test_bracket_is_verified_by_runs_on_both_sides(boundary_alpha1_tau01):
    r = boundary_alpha1_tau01
    lo, hi = r['bracket']
    assert lo < r['boundary_coefficient'] < hi
    assert (hi - lo) / r['boundary_coefficient'] == pytest.approx(2 * r['eps'])
    assert r['lo_converged'] and not r['hi_converged'] and r['verified']
    # The side that does not converge keeps z = z0 - C = C eps.
    assert r['z_final_hi'] == pytest.approx(r['boundary_coefficient'] * r['eps'], rel=1e-3)


def test_sampled_engine_boundary_is_close_at_first_order(boundary_alpha1_tau01):
    c_ref = boundary_alpha1_tau01['boundary_coefficient']
    cs = []
    for h in (4e-3, 2e-3):
        r = basin_boundary(1.0, 0.1, engine='sampled', step=h, verify=False)
        assert r['engine'] == 'sampled' and r['step'] == h
        cs.append(r['boundary_coefficient'])
    errs = [abs(c - c_ref) for c in cs]
    assert errs[1] < 3e-3
    assert 1.6 < errs[0] / errs[1] < 2.4


def test_first_order_coefficient():
    """Check alpha / (2 (1 - tau - alpha^2 tau)), inf where the denominator is not positive."""
    assert predicted_basin_coefficient(0.5, 0.1) == pytest.approx(0.5 / (2 * (0.9 - 0.025)))
    assert predicted_basin_coefficient(1.0, 0.5) == math.inf       # 1 - tau - alpha^2 tau = 0
    assert predicted_basin_coefficient(1.0, 0.0) == 0.5


@pytest.mark.parametrize('alpha,tau', [(0.5, 0.1), (1.0, 0.1), (2.0, 0.3), (0.5, 0.8)])
def test_lambert_rate_solves_the_characteristic_equation(alpha, tau):
    """
    Rate rho = -Re s of the rightmost root of s = lambda e^{-s tau}.

    Found here by fsolve from the undelayed root lambda (the principal branch
    continues it).
    """
    lam = -1 + 1j * alpha

    def f(v):
        s = v[0] + 1j * v[1]
        g = s - lam * np.exp(-s * tau)
        return [g.real, g.imag]

    sr, si = fsolve(f, [lam.real, lam.imag], xtol=1e-14)
    assert rho_delay(alpha, tau) == pytest.approx(-sr, rel=1e-9)


def test_lambert_rate_limits():
    assert rho_delay(1.0, 0.0) == 1.0
    assert rho_delay(1.0, 1e-9) == pytest.approx(1.0, abs=1e-8)


def _z_and_V(r):
    x, y, z = r['final_state']
    return z, x * x + y * y


def test_convergence_rate_reports_measurement_and_theory_side_by_side():
    r = rate(0.5, 0.1, engine='reference')
    assert r['converged']
    assert r['n_switches'] > 10
    # Theorem IV.1 predicts a speed-up for |alpha| < 1: rho_tau > 1 = rho_0.
    assert r['rho_delay'] > r['rho_0'] == 1.0
    # Both are kept: the measured rate is a fit of log||state||, not rho_tau.
    assert r['rate'] != r['rho_delay']
    assert 0.8 < r['rate'] < 1.5
    z, V = _z_and_V(r)
    assert abs(z) <= 10 * V


def test_convergence_rate_undelayed_sliding_is_one():
    # z0 = 0.25 < (alpha / 2) V0 = 0.5: z reaches the sliding plane, then r = e^{-t}.
    r = rate(1.0, 0.0, initial=(1.0, 0.0, 0.25), engine='reference')
    assert r['converged'] and _z_and_V(r)[0] == 0.0
    assert r['rate'] == pytest.approx(1.0, abs=1e-6)


def test_convergence_fails_for_a_large_delay():
    """Figure trajectory_decay: when tau is too large convergence fails (z -> z* != 0)."""
    r = rate(0.5, 0.8, engine='reference')
    assert not r['converged']
    assert abs(_z_and_V(r)[0]) > 0.1


def so3_log_norm(alpha, tau, **kwargs):
    return heatmap([alpha], [tau], T=20.0, **kwargs)


@pytest.mark.slow
def test_so3_log_norm_consistent_vs_printed_order():
    """docs/ERRATA.md, item 7: with the printed order y is pushed away from the origin."""
    cons = so3_log_norm(1.0, 0.1, order='consistent')['log_norm_y']['consistent'][0][0]
    printed = so3_log_norm(1.0, 0.1, order='printed')['log_norm_y']['printed'][0][0]
    assert printed > cons + 0.5
    # The twin agrees at first order in its step.
    twin = so3_log_norm(1.0, 0.1, engine='sampled', step=2e-3)['log_norm_y']['consistent'][0][0]
    assert abs(twin - cons) < 1e-2


def test_so3_tau0_is_computed_by_the_engine_that_can():
    """The reference engine declares tau = 0 beyond the planar system; the heatmap asks it."""
    r = so3_log_norm(1.0, 0.0, engine='reference', step=2e-3)
    assert r['sampled_cells_delays'] == [0.0]
    assert math.isfinite(r['log_norm_y']['consistent'][0][0])
    same = so3_log_norm(1.0, 0.0, engine='sampled', step=2e-3)
    assert same['log_norm_y'] == r['log_norm_y']


def test_engine_dispatch():
    with pytest.raises(ValueError, match='unknown engine'):
        simulate(Problem(planar(), [1, 0, 0.3], 1.0, 0.1, 1.0), 'ros2')
    problem = Problem(planar(), [1, 0, 0.3], 1.0, 0.1, 1.0, step=1e-3)
    a = simulate(problem, 'reference')
    b = simulate(problem, 'sampled')
    assert a.engine == 'reference' and b.engine == 'sampled' and set(ENGINES) >= {'ros'}
    np.testing.assert_allclose(a.final_state, b.final_state, atol=5e-3)
    assert a.converged.shape == b.converged.shape == (1,)
    assert a.n_switches[0] == b.n_switches[0] > 0
