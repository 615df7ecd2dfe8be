"""
ros.events: the run-event schema refuses what does not fit, and names the field.

Also the bounded holding of messages that came before their run (ros.common).
"""
import json
import time

from delaystab_ros.ros.common import Announcements, EarlyBuffer
from delaystab_ros.ros.conversions import MessageError, parse_tag, RUN_ID_MAX, RunKey
from delaystab_ros.ros.events import (check_event, event_msg, parse_event, parse_progress,
                                      progress_msg)
import pytest
from std_msgs.msg import String

KEY = '0123456789abcdef'
START = {'event': 'start', 'run': 3, 'key': KEY, 'node': 'plant', 'system': 'planar', 'n': 2,
         'dim': 3, 'batch': 2, 'step': 1e-3, 'step_ns': 1_000_000, 'duration': 1.0,
         'steps': 1000, 'mode': 'sim', 'clock': 'sim', 'applied_members': 2,
         'names': ['x', 'y', 'z'], 'initial_state': [1.0, 0.0, 0.3, 0.5, 0.5, 0.1], 't0_ns': 0}


def test_a_start_event_round_trips_with_its_run_key():
    msg = event_msg(**dict(START, run=RunKey(3, KEY), key=None))
    assert parse_event(msg) == START


@pytest.mark.parametrize('text, why', [
    ('not json', 'not JSON'),
    ('[1, 2]', 'not a JSON object'),
    ('{"event":"start","run":[1]}', "'run' must be an integer"),
    ('{"event":"start","run":2}', "lacks 'key'"),
    ('{"event":"explode","run":1,"key":"%s","node":"x"}' % KEY, 'is not one of'),
    ('{"event":"end","run":1,"key":"%s","node":"p","t":1e999,"steps":5}' % KEY, "'t' must be"),
    ('{"event":"end","run":true,"key":"%s","node":"p","t":1,"steps":5}' % KEY, "'run' must be"),
    ('{"event":"end","run":1,"key":"0123","node":"p","t":1,"steps":5}', "'key' must be"),
    ('{"event":"end","run":%d,"key":"%s","node":"p","t":1,"steps":5}' % (RUN_ID_MAX + 1, KEY),
     "'run' must be"),
    ('{"event":"end","run":1,"key":"%s","node":"p","t":1,"steps":-5}' % KEY, "'steps' must"),
    ('{"event":"end","run":1,"key":"%s","node":"p","t":1,"steps":5,"error":7}' % KEY,
     "'error' must"),
])
def test_malformed_events_are_refused_naming_the_field(text, why):
    with pytest.raises(MessageError, match=why):
        parse_event(String(data=text))


@pytest.mark.parametrize('change, why', [
    ({'initial_state': [1.0, 0.0, 0.3]}, 'expected batch 2 x dim 3'),
    ({'dim': 6}, 'are not those of planar'),
    ({'names': ['x', 'z', 'y']}, 'are not those of planar'),
    ({'system': 'sl3', 'n': 3}, 'are not those of sl3'),
    ({'system': 'rk4'}, 'unknown system'),
    ({'system': 'sl12'}, 'has n = 12, not 2'),          # a name's n must agree with n
    ({'system': 'sln', 'n': 64}, 'from 2 to 16'),        # n the schema allows, no system has
    ({'system': 'so100000', 'n': 100000}, "'n' must be"),
    ({'step_ns': 2_000_000}, 'step and step_ns disagree'),
    ({'applied_members': 3}, 'applied_members'),
    ({'mode': 'fast'}, "'mode' must be one of"),
    ({'names': ['x', 'y', 7]}, "'names' must be"),
])
def test_a_start_event_whose_fields_disagree_is_refused(change, why):
    with pytest.raises(MessageError, match=why):
        check_event(dict(START, **change))


def test_a_tag_and_an_event_share_the_run_id_bound():
    assert parse_tag(f'run{RUN_ID_MAX}.{KEY}@0').run == RUN_ID_MAX
    with pytest.raises(MessageError):
        parse_tag(f'run{RUN_ID_MAX + 1}.{KEY}@0')
    check_event(dict(START, run=RUN_ID_MAX))


def test_progress_messages_round_trip_and_refuse_garbage():
    node, run, step = parse_progress(progress_msg('/monitor', RunKey(4, KEY), 1200))
    assert (node, run, step) == ('/monitor', RunKey(4, KEY), 1200)
    for bad in ('{}', 'x', json.dumps({'node': '/m', 'run': 4, 'key': KEY, 'step': 'a'})):
        with pytest.raises(MessageError):
            parse_progress(String(data=bad))


@pytest.mark.graph   # its entries age out in wall time
def test_early_buffer_is_bounded_in_count_bytes_and_age_oldest_first():
    buf = EarlyBuffer(max_count=3, max_bytes=100, max_age_s=0.05)
    a, b = RunKey(1, KEY), RunKey(2, KEY)
    assert buf.hold(a, 'a1', 40) is None and buf.hold(b, 'b1', 40) is None
    assert 'dropped' in buf.hold(b, 'b2', 40)        # 120 > 100 bytes: a1 makes room
    assert buf.take(a) == [] and buf.dropped == 1 and buf.bytes == 80
    assert 'larger' in buf.hold(a, 'huge', 101)      # never fits: refused itself
    time.sleep(0.06)
    assert buf.hold(a, 'a2', 10) is None             # b1, b2 aged out on the way in
    assert buf.take(b) == [] and buf.take(a) == ['a2'] and buf.dropped == 4


def test_announcements_keep_the_newest():
    seen = Announcements(limit=2)
    for run in (5, 1, 9):
        seen.announce(RunKey(run, KEY), run)
    assert list(seen) == [RunKey(1, KEY), RunKey(9, KEY)]


def test_hostile_system_names_are_refused_without_building_anything():
    """An event or a state naming a huge system costs a name check, not a Lie algebra."""
    import time
    from delaystab_ros.ros.conversions import system_of
    t0 = time.perf_counter()
    for system, n in (('sl12', 2), ('sln', 64), ('so100000', 3), ('sl16', 15), ('so7', 4)):
        with pytest.raises(MessageError):
            check_event(dict(START, system=system, n=n))
    with pytest.raises(MessageError, match='not the state of any system'):
        system_of([f'q{i}' for i in range(255)])           # sl(16)'s size, not its names
    assert time.perf_counter() - t0 < 0.5
