"""Experiments on the engines: basin boundary, convergence rate, so(3) heatmap entry."""
import math

from delaystab_ros.core.experiments import (basin_boundary_coefficient, convergence_rate,
                                            first_order_coefficient, lambert_rate, run_engine,
                                            so3_final_log_norm)
from delaystab_ros.core.systems import planar
import numpy as np
import pytest
from scipy.optimize import fsolve


@pytest.fixture(scope='module')
def boundary_alpha1_tau01():
    return basin_boundary_coefficient(1.0, 0.1)


@pytest.mark.parametrize('alpha', [1.0, 0.5])
def test_undelayed_boundary_is_half_alpha(alpha):
    """ERRATA 1: |z0| < (alpha/2)(x0^2 + y0^2) at tau = 0."""
    r = basin_boundary_coefficient(alpha, 0.0)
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
        r = basin_boundary_coefficient(1.0, 0.1, engine='sampled', step=h, verify=False)
        assert r['engine'] == 'sampled' and r['step'] == h
        cs.append(r['boundary_coefficient'])
    errs = [abs(c - c_ref) for c in cs]
    assert errs[1] < 3e-3
    assert 1.6 < errs[0] / errs[1] < 2.4


def test_first_order_coefficient():
    assert first_order_coefficient(0.5, 0.1) == pytest.approx(0.5 / (2 * (0.9 - 0.025)))
    assert first_order_coefficient(1.0, 0.5) == math.inf       # 1 - tau - alpha^2 tau = 0
    assert first_order_coefficient(1.0, 0.0) == 0.5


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
    assert lambert_rate(alpha, tau) == pytest.approx(-sr, rel=1e-9)


def test_lambert_rate_limits():
    assert lambert_rate(1.0, 0.0) == 1.0
    assert lambert_rate(1.0, 1e-9) == pytest.approx(1.0, abs=1e-8)


def test_convergence_rate_reports_measurement_and_theory_side_by_side():
    r = convergence_rate(0.5, 0.1)
    assert r['converged']
    assert r['n_switches'] > 10
    # Theorem IV.1 predicts a speed-up for |alpha| < 1: rho_tau > 1 = rho_0.
    assert r['rho_delay'] > r['rho_undelayed'] == 1.0
    # Both are kept: the measured rate is a fit of log||state||, not rho_tau.
    assert r['rate'] != r['rho_delay']
    assert 0.8 < r['rate'] < 1.5
    assert abs(r['z_final']) <= 10 * r['V_final']


def test_convergence_rate_undelayed_sliding_is_one():
    # z0 = 0.25 < (alpha / 2) V0 = 0.5: z reaches the sliding plane, then r = e^{-t}.
    r = convergence_rate(1.0, 0.0, initial_state=(1.0, 0.0, 0.25))
    assert r['converged'] and r['z_final'] == 0.0
    assert r['rate'] == pytest.approx(1.0, abs=1e-6)


def test_convergence_fails_for_a_large_delay():
    """Figure trajectory_decay: when tau is too large convergence fails (z -> z* != 0)."""
    r = convergence_rate(0.5, 0.8)
    assert not r['converged']
    assert abs(r['z_final']) > 0.1


@pytest.mark.slow
def test_so3_log_norm_consistent_vs_printed_order():
    """ERRATA 7: with the printed order y is pushed away from the origin."""
    cons = so3_final_log_norm(1.0, 0.1)
    printed = so3_final_log_norm(1.0, 0.1, order='printed')
    assert printed['log_norm_y'] > cons['log_norm_y'] + 0.5
    # The twin agrees at first order in its step.
    twin = so3_final_log_norm(1.0, 0.1, engine='sampled', step=2e-3)
    assert abs(twin['log_norm_y'] - cons['log_norm_y']) < 1e-2


def test_so3_tau0_needs_the_sampled_engine():
    with pytest.raises(ValueError, match='simulate_sampled'):
        so3_final_log_norm(1.0, 0.0)
    r = so3_final_log_norm(1.0, 0.0, engine='sampled', step=2e-3)
    assert math.isfinite(r['log_norm_y'])


def test_engine_dispatch():
    with pytest.raises(ValueError, match='unknown engine'):
        run_engine('ros2', planar(), 1.0, 0.1, [1, 0, 0.3], 1.0)
    a = run_engine('reference', planar(), 1.0, 0.1, [1, 0, 0.3], 1.0)
    b = run_engine('sampled', planar(), 1.0, 0.1, [1, 0, 0.3], 1.0, step=1e-3)
    assert set(a) == set(b)
    np.testing.assert_allclose(a['final_state'], b['final_state'], atol=5e-3)
