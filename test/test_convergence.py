"""core.convergence: the tracker's switch indices."""
from delaystab_ros.core.convergence import ConvergenceTracker, nonzero_indices
from delaystab_ros.core.systems import so3
import numpy as np
import pytest


@pytest.mark.parametrize('shape', [(4, 1000, 1), (3, 5, 3), (7, 2), (1, 1, 1), (2, 0, 3)])
def test_the_switch_indices_are_those_of_nonzero_in_its_order(shape):
    mask = np.random.default_rng(1).random(shape) < 0.3
    fast, slow = nonzero_indices(mask), np.nonzero(mask)
    assert len(fast) == len(slow) == len(shape)
    for a, b in zip(fast, slow):
        assert a.dtype == b.dtype and np.array_equal(a, b)


def test_a_block_reports_each_switch_at_its_sample_member_and_entry():
    tracker = ConvergenceTracker(so3(), np.ones((2, 6)), (0.0, 1.0))
    states = np.ones((3, 2, 6))
    states[1, 1, 4] = -1.0    # sample 1, member 1, entry 1 of Y
    states[2, 0, 3:] = -1.0   # sample 2, member 0, every entry of Y
    states[2, 1, 4] = -1.0    # held: no switch
    i, m, e, s = tracker.update_block(np.array([0.1, 0.2, 0.3]), states)
    assert i.tolist() == [1, 2, 2, 2] and m.tolist() == [1, 0, 0, 0]
    assert e.tolist() == [1, 0, 1, 2] and s.tolist() == [-1.0] * 4
    assert tracker.switch_count.tolist() == [3, 1]
