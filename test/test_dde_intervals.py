"""
The reference engine's pass over one delay interval at a time.

What the interval layout adds to the method of steps (test_dde.py checks the
method itself): one pass per delay interval, member chunks, grid outputs read
from the running state, the partial last interval, the fast Newton and its
safeguarded fallback, the breakpoint cap, and a zero on the grid.
"""
from delaystab_ros.core import dde
from delaystab_ros.core.dde import solve_dde
from delaystab_ros.core.systems import planar, so3, so3_to_state
import numpy as np
import pytest

SP = planar()
ALPHA, TAU = 1.0, 0.1
SWITCH_CASE = (1.0, 0.0, 0.3)


def test_one_pass_per_delay_interval(monkeypatch):
    calls = []
    advance = dde.advance_interval

    def counted(*args):
        calls.append(args[1].steps)
        return advance(*args)

    monkeypatch.setattr(dde, 'advance_interval', counted)
    res = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 2.03)
    # 163 steps of h = 0.0125: 20 whole intervals of 8 steps and one of 3.
    assert res.n_steps == 163 and res.steps_per_delay == 8
    assert len(calls) == 21


def test_chunks_of_members_equal_one_pass(monkeypatch):
    rng = np.random.default_rng(11)
    p = rng.uniform(-1, 1, (7, 3))
    te = np.linspace(0, 2, 41)
    whole = solve_dde(SP, ALPHA, TAU, p, 2.0, t_eval=te)
    monkeypatch.setattr(dde, 'CHUNK_ROWS', 16)          # 2 members per chunk
    chunked = solve_dde(SP, ALPHA, TAU, p, 2.0, t_eval=te)
    np.testing.assert_allclose(chunked.y, whole.y, rtol=0, atol=1e-14)
    for a, b in zip(chunked.zero_times, whole.zero_times):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)
    assert chunked.max_pieces == whole.max_pieces


def test_grid_outputs_agree_with_evaluated_ones():
    """A time on the grid is read from the running state; 1e-13 off it, it is evaluated."""
    te = np.arange(1, 30) * 0.1
    on = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, t_eval=te)
    off = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, t_eval=te + 1e-13)
    # |dstate/dt| < 2 here, so the states differ by less than 2e-13.
    np.testing.assert_allclose(on.y, off.y, rtol=0, atol=3e-13)


def test_partial_last_interval_does_not_change_the_solution():
    te = np.linspace(0, 2.03, 59)
    short = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 2.03, t_eval=te)
    long = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 2.5, t_eval=te)
    np.testing.assert_allclose(short.y, long.y, rtol=0, atol=1e-15)
    np.testing.assert_allclose(short.final_state, long.y[:, :, -1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(short.zero_times[0], long.zero_times[0][:len(short.zero_times[0])],
                               rtol=0, atol=1e-15)


@pytest.mark.parametrize('system, state', [
    (SP, SWITCH_CASE),
    (so3(), so3_to_state(np.array([0.2, 1.1, 1.1]), np.array([3.0, -0.2, 0.1])))],
    ids=['planar', 'so3'])
def test_safeguarded_newton_finds_the_same_zeros(monkeypatch, system, state):
    """With the fast Newton's acceptance test switched off, every root is the fallback's."""
    fast = solve_dde(system, ALPHA, TAU, state, 3.0, history='iota')
    assert sum(len(z) for z in fast.zero_times) >= 3
    monkeypatch.setattr(dde, 'NEWTON_TOL', -1.0)
    safe = solve_dde(system, ALPHA, TAU, state, 3.0, history='iota')
    for a, b in zip(fast.zero_times, safe.zero_times):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)
    np.testing.assert_allclose(fast.y, safe.y, rtol=0, atol=1e-14)


def test_breakpoint_cap_drops_kinks_never_zeros():
    te = np.linspace(0, 3, 301)
    tight = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, steps_per_delay=32, degree=7, t_eval=te)
    capped = solve_dde(SP, ALPHA, TAU, SWITCH_CASE, 3.0, steps_per_delay=2, max_breakpoints=1,
                       t_eval=te)
    assert capped.dropped_breakpoints > 0 and capped.max_pieces <= 2
    assert len(capped.zero_times[0]) == len(tight.zero_times[0])
    # Only kinks of generation >= 1 are dropped, so the switches stay; the
    # unresolved kinks cost accuracy (measured 2.7e-8 here, 1.5e-12 uncapped).
    assert np.abs(capped.y - tight.y).max() < 1e-6


def test_zero_on_the_grid_is_counted_once():
    """z0 = 0: z changes sign at t = 0 exactly, a grid point interior to no piece."""
    res = solve_dde(SP, ALPHA, TAU, (1.0, 0.0, 0.0), 1.0)
    zt = res.zero_times[0]
    assert zt[0] == 0.0 and zt[1] > 0.2
