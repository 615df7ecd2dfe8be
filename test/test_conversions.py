"""ros.conversions: the message layouts of the README, both ways, and what they refuse."""
from delaystab_ros.ros.conversions import (applied_to_msg, MessageError, msg_to_applied,
                                           msg_to_vectors, NS, parse_tag, PRIME, RunKey,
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


# -- JointState as CDR bytes (the loop's nodes read and write these in place) ------------
def _random_joint_state(rng):
    from sensor_msgs.msg import JointState
    m = JointState()
    m.header.stamp.sec = int(rng.integers(-2 ** 31, 2 ** 31))
    m.header.stamp.nanosec = int(rng.integers(0, NS))
    alphabet = list('abz@.0é')
    m.header.frame_id = ''.join(rng.choice(alphabet, int(rng.integers(0, 30))))
    m.name = [''.join(rng.choice(alphabet, int(rng.integers(0, 7))))
              for _ in range(int(rng.integers(0, 6)))]
    m.position = rng.normal(size=int(rng.integers(0, 8))).tolist()
    m.velocity = rng.normal(size=int(rng.integers(0, 4))).tolist()
    m.effort = rng.normal(size=int(rng.integers(0, 5))).tolist()
    return m


def test_cdr_bytes_are_rclpys_both_ways():
    # rclpy's own serializer is the independent side: every length of every field,
    # every alignment of the sequences after strings of every length.
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from delaystab_ros.ros.conversions import decode_joint_state, encode_joint_state
    rng = np.random.default_rng(11)
    for _ in range(2000):
        m = _random_joint_state(rng)
        ns = m.header.stamp.sec * NS + m.header.stamp.nanosec
        ours = encode_joint_state(ns, m.header.frame_id, m.name, m.position, m.velocity,
                                  m.effort)
        assert deserialize_message(ours, JointState) == m
        view = decode_joint_state(serialize_message(m))
        assert tuple(view.header.stamp) == (m.header.stamp.sec, m.header.stamp.nanosec)
        assert view.header.frame_id == m.header.frame_id and list(view.name) == list(m.name)
        for field in ('position', 'velocity', 'effort'):
            assert getattr(view, field).tolist() == list(getattr(m, field))


def test_cdr_that_is_not_a_whole_joint_state_is_refused_with_the_reason():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from delaystab_ros.ros.conversions import decode_joint_state, vectors_to_cdr
    data = vectors_to_cdr(np.arange(6.0).reshape(2, 3), NAMES, 5, RunKey(3, '0' * 16), step=2)
    for cut in range(len(data)):     # every truncation: refused, or one rclpy reads too
        try:
            decode_joint_state(data[:cut])
        except MessageError:
            continue
        deserialize_message(data[:cut], JointState)
    cases = [
        (b'\x00\x06' + data[2:], 'not plain CDR'),
        (data[:12] + b'\xff\xff\xff\x7f' + data[16:], 'runs past the end'),
        (data[:16] + b'\xff' + data[17:], 'not UTF-8'),
        (data[:-4] + b'\xff\xff\xff\x0f', 'effort claims 268435455 values'),
        (data[:20], 'too few'),
        (data[:40] + b'\x00\x10\x00\x00' + data[44:], '4096 names are more than'),
    ]
    for bad, why in cases:
        with pytest.raises(MessageError, match=why):
            decode_joint_state(bad)
    tag = 'run3.' + '0' * 16 + '@2'
    no_nul = data.replace((tag + '\x00').encode(), (tag + 'x').encode())
    with pytest.raises(MessageError, match='NUL'):
        decode_joint_state(no_nul)


def test_a_state_read_in_place_is_what_was_sent():
    from delaystab_ros.ros.conversions import (applied_to_cdr, decode_joint_state, msg_to_block,
                                               retag_cdr, vectors_to_cdr)
    run = RunKey(7, '0123456789abcdef')
    block = np.random.default_rng(5).normal(size=(4, 3, 3))
    view = decode_joint_state(vectors_to_cdr(block.reshape(-1, 3), NAMES, -3 * NS + 5, run,
                                             step=40))
    back, stamp, tag = msg_to_block(view, NAMES, 'position', 3)
    assert np.array_equal(back, block) and stamp == -3 * NS + 5 and tag == (7, run.key, 40)
    again = decode_joint_state(retag_cdr(view, run, step=41))
    assert again.header.frame_id == 'run7.0123456789abcdef@41'
    assert again.header.stamp == view.header.stamp and np.array_equal(again.position,
                                                                      view.position)
    times = np.array([[0.1, 0.0, 0.1], [0.2, 0.1, 0.2]])
    u = np.random.default_rng(6).normal(size=(2, 3, 2))
    t, controls, _ = msg_to_applied(decode_joint_state(
        applied_to_cdr(times, u, ['u', 'v'], run, step=2)), ['u', 'v'], 3)
    assert np.array_equal(t, times) and np.array_equal(controls, u)
    with pytest.raises(MessageError, match='NaN'):
        msg_to_block(decode_joint_state(vectors_to_cdr(np.full((1, 3), np.nan), NAMES, 0, run)),
                     NAMES, 'position', 1)


def test_big_endian_cdr_is_read_as_big_endian_even_after_the_same_bytes_in_little():
    import struct
    from delaystab_ros.ros.conversions import decode_joint_state, encode_joint_state
    little = encode_joint_state(0, 'a', ['x'])
    assert decode_joint_state(little).name == ('x',)      # its name bytes are remembered
    names_le = struct.pack('<I', 1) + struct.pack('<I', 2) + b'x\x00'
    assert names_le in little
    # A big-endian message carrying those very bytes where its names go: read big-endian
    # they are a count of 16,777,216, not the name just seen.
    big = (b'\x00\x00\x00\x00' + struct.pack('>iII', 0, 0, 2) + b'a\x00\x00\x00' + names_le
           + b'\x00\x00' + b'\x00' * 12)
    with pytest.raises(MessageError, match='16777216 names'):
        decode_joint_state(big)


def test_what_a_held_message_keeps_counts_every_field():
    from delaystab_ros.ros.conversions import decode_joint_state, encode_joint_state, held_bytes
    plain = decode_joint_state(encode_joint_state(0, 'run1', ['x'], position=[1.0]))
    bulky = decode_joint_state(encode_joint_state(0, 'run1', ['x' * 100_000], position=[1.0],
                                                  velocity=np.zeros(125_000)))
    assert held_bytes(plain) < 1000
    # 1 MB of velocity and 100 kB of name: a buffer that counted position alone would
    # take this for a few hundred bytes.
    assert held_bytes(bulky) > 1_100_000
