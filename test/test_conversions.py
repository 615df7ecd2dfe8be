"""ros.conversions: the message layouts of the README, both ways, and what they refuse."""
from delaystab_ros.ros.conversions import (applied_to_msg, MessageError, msg_to_applied,
                                           msg_to_vectors, NS, parse_tag, PRIME, retag, RunKey,
                                           time_to_ns, vectors_to_msg)
import numpy as np
import pytest

NAMES = ['x', 'y', 'z']


def test_batch_round_trip_is_exact():
    states = np.random.default_rng(3).normal(size=(7, 3))
    msg = vectors_to_msg(states, NAMES, -12_345_678_901, 4, step=17)
    back, stamp, tag = msg_to_vectors(msg, NAMES, batch=7)
    assert np.array_equal(back, states) and stamp == -12_345_678_901 and tag.run == 4
    assert parse_tag(msg.header.frame_id) == (4, None, 17)


def test_a_run_key_travels_in_the_tag_and_bad_tags_are_refused():
    run = RunKey(12, '0123456789abcdef')
    msg = vectors_to_msg(np.zeros((1, 3)), NAMES, 0, run, step=5)
    assert msg.header.frame_id == 'run12.0123456789abcdef@5'
    tag = msg_to_vectors(msg, NAMES)[2]
    assert tag.run_key == run and tag.step == 5
    assert parse_tag('run12.0123456789abcdef@prime').step == PRIME
    for bad in ('run12.0123@5', 'run12.0123456789ABCDEF', 'run.0123456789abcdef', 'run1@x',
                'run1@' + '9' * 19, 'x' * 65, 'run1.0123456789abcdef.0@1'):
        with pytest.raises(MessageError):
            parse_tag(bad)


@pytest.mark.parametrize('values, names, why', [
    ([[np.nan, 0.0, 1.0]], NAMES, 'NaN'),
    ([[1.0, 0.0]], ['x', 'y'], 'do not match'),
    ([[1.0, 0.0, np.inf]], NAMES, 'NaN or infinite'),
])
def test_bad_states_are_refused_with_the_reason(values, names, why):
    msg = vectors_to_msg(np.array(values), names, 0, 1)
    with pytest.raises(MessageError, match=why):
        msg_to_vectors(msg, NAMES)


def test_retag_shares_the_values_and_leaves_the_original_alone():
    msg = vectors_to_msg(np.arange(6.0).reshape(2, 3), NAMES, 5_000_000, 2, step=5)
    out = retag(msg, 2, step=105)
    assert out.position is msg.position            # no copy of a large batch
    assert out.header.frame_id == 'run2@105' and msg.header.frame_id == 'run2@5'
    assert time_to_ns(out.header.stamp) == 5_000_000 and list(out.effort) == []


def test_applied_records_round_trip():
    times = np.array([[0.1, 0.0, 0.1], [0.2, 0.1, 0.2], [0.3, 0.2, 0.3]])
    controls = np.random.default_rng(5).normal(size=(3, 4, 2))   # 3 records x 4 members
    msg = applied_to_msg(times, controls, ['u', 'v'], 7, step=300)
    assert time_to_ns(msg.header.stamp) == round(0.3 * NS)       # the last record's t_applied
    got_t, got_u, tag = msg_to_applied(msg, ['u', 'v'], 4)
    assert np.array_equal(got_t, times) and np.array_equal(got_u, controls) and tag.run == 7


def test_an_applied_record_of_the_older_layout_is_still_read():
    msg = vectors_to_msg(np.array([[0.5, -0.5]]), ['u', 'v'], 2 * NS, 1, field='effort',
                         extra_position=[1.9, 2.0])
    times, controls, _ = msg_to_applied(msg, ['u', 'v'], 1)
    assert times.tolist() == [[2.0, 1.9, 2.0]] and controls.tolist() == [[[0.5, -0.5]]]


def test_bad_applied_records_are_refused_with_the_reason():
    torn = vectors_to_msg(np.zeros((1, 2)), ['u', 'v'], 0, 1, field='effort',
                          extra_position=[0.1, 0.0, 0.1, 0.2])
    with pytest.raises(MessageError, match='got 4 values'):
        msg_to_applied(torn, ['u', 'v'], 1)
    short = applied_to_msg([[0.1, 0.0, 0.1], [0.2, 0.1, 0.2]], np.zeros((1, 1, 2)),
                           ['u', 'v'], 1)
    with pytest.raises(MessageError, match=r'expected 2 record\(s\) x 1 member\(s\) x 2'):
        msg_to_applied(short, ['u', 'v'], 1)
    late = applied_to_msg([0.1, np.nan, 0.1], np.zeros((1, 1, 2)), ['u', 'v'], 1)
    with pytest.raises(MessageError, match='times contain NaN'):
        msg_to_applied(late, ['u', 'v'], 1)
