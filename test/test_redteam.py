"""
Attacks on the graph, each replayed against the four nodes started as OS processes.

Each test replays one finding of the issue "A record you can trust" the way a
careless or hostile user would: the attack itself, from a process of its own
on the graph's domain.  Every node must stay up, the reason must be logged
and counted, and the sim-mode record must be byte-identical to a clean run
of the same parameters (or, where nothing can be saved, say exactly what it
lacks).
"""
from __future__ import annotations

from pathlib import Path
import signal
import subprocess
import time

from delaystab_ros.graph.runner import reserved_domain_id
from delaystab_ros.record.replay import recompute_summary
import pytest
from redteam_graph import Graph, no_traceback, NODES, read_summary, rss_mb, wait_for, write_params

pytestmark = pytest.mark.graph

DURATION = 3.0           # s of sim time: 3,000 steps, long enough to attack mid-run
STEPS = 3000
RUN_TIMEOUT = 90.0       # s of wall time for one run


def run_dir(out: Path) -> Path:
    return out / 'run1'


def finish(graph: Graph, out: Path, timeout=RUN_TIMEOUT):
    summary = wait_for(lambda: read_summary(run_dir(out) / 'summary.json'), timeout,
                       'the monitor summary')
    return summary


def assert_all_alive(graph: Graph, names=NODES):
    dead = {n: graph.procs[n].poll() for n in names if not graph.alive(n)}
    assert not dead, f'nodes died: {dead}\n' + '\n'.join(graph.log(n)[-1500:] for n in dead)


def assert_clean_logs(graph: Graph, names=NODES):
    for n in names:
        assert no_traceback(graph.log(n)), f'{n} printed a traceback:\n{graph.log(n)[-3000:]}'


@pytest.fixture(scope='module')
def clean_run(tmp_path_factory):
    """trajectory.csv and controls.csv of an undisturbed run of the same parameters."""
    tmp = tmp_path_factory.mktemp('clean')
    out = tmp / 'out'
    with reserved_domain_id() as d, Graph(
            d, tmp, write_params(tmp / 'p.yaml', out, DURATION)) as g:
        g.start(*NODES)
        summary = finish(g, out)
        assert summary['status'] == 'completed' and summary['complete'], summary
        assert_all_alive(g)
        codes = g.stop()
    assert all(c == 0 for c in codes.values()), codes
    # Each node says in one INFO line that the run began and how it ended.
    # (3 s is too short to converge, ln(100) ~ 4.6 s: the verdict says 'stalled')
    assert 'run 1 completed: 0 of 1 converged' in g.log('monitor') and \
        ', complete; WARN: stalled' in g.log('monitor')
    for node in ('plant', 'delay_relay', 'controller'):
        assert 'run 1 ended' in g.log(node), g.log(node)
    assert 'run 1 started' in g.log('plant') and 'run 1: relaying' in g.log('delay_relay')
    traj = (run_dir(out) / 'trajectory.csv').read_bytes()
    assert traj.count(b'\n') == STEPS + 2  # header + states 0..N
    return {'trajectory': traj, 'controls': (run_dir(out) / 'controls.csv').read_bytes(),
            'summary': summary}


def assert_same_record(out: Path, clean, summary):
    assert summary['status'] == 'completed', summary
    assert summary['complete'] is True and summary['gaps'] == [], summary
    assert (run_dir(out) / 'trajectory.csv').read_bytes() == clean['trajectory']
    assert (run_dir(out) / 'controls.csv').read_bytes() == clean['controls']
    assert summary['final_norm'] == clean['summary']['final_norm']


def attacked_run(tmp, clean, script, *args, before=False, extra=None, expect=None,
                 observers=()):
    """One run with the attacker ``script`` beside it; the record must equal the clean one."""
    out = tmp / 'out'
    with reserved_domain_id() as d, Graph(
            d, tmp, write_params(tmp / 'p.yaml', out, DURATION, extra=extra)) as g:
        if before:
            g.attack('intruder', script, *args)
            wait_for(lambda: 'intruder up' in g.log('intruder'), 30, 'the intruder')
        g.start(*observers, *NODES)
        if not before:
            g.attack('intruder', script, *args)
        summary = finish(g, out)
        assert_all_alive(g, (*NODES, *observers))
        for node, text in ([] if expect is None else
                           [expect] if isinstance(expect[0], str) else expect):
            try:
                wait_for(lambda: text in g.log(node), 10, f'{text!r} in the log of {node}')
            except AssertionError:
                raise AssertionError({n: g.log(n)[-3000:] for n in g.logs}) from None
        g.stop()
        assert_clean_logs(g, (*NODES, *observers))
        assert_same_record(out, clean, summary)
        return summary, g


# -- 1. malformed run events -------------------------------------------------------
MALFORMED_EVENTS = """
pub = node.create_publisher(String, '/delaystab/run_event', EVENTS)
for text in ['{"event":"start","run":[1]}', '{"event":"start","run":2}', 'not json',
             '{"event":"end"}', '[1, 2]', '{"event":"start","run":1,"key":"00","step":1e999}']:
    pub.publish(String(data=text))
spin(float(sys.argv[1]))
"""


def test_malformed_run_events_kill_no_node_and_a_restarted_monitor_survives_them(
        tmp_path, clean_run):
    # Refused whenever they come (discovery may bring them after a short run is over).
    attacked_run(tmp_path, clean_run, MALFORMED_EVENTS, 120, before=True,
                 expect=('monitor', 'rejected run event'))
    # The topic is transient-local: a monitor started now gets the same events at once.
    out2 = tmp_path / 'out2'
    with reserved_domain_id() as d, Graph(
            d, tmp_path, write_params(tmp_path / 'p2.yaml', out2)) as g:
        g.attack('intruder', MALFORMED_EVENTS, 60)
        wait_for(lambda: 'intruder up' in g.log('intruder'), 30, 'the intruder')
        g.start('monitor')
        wait_for(lambda: 'rejected run event' in g.log('monitor'), 30, 'the rejection')
        assert g.alive('monitor')
        assert g.stop('monitor')['monitor'] == 0
        assert no_traceback(g.log('monitor'))


# -- 2. forged end, relay and start events -----------------------------------------
FORGED_EVENTS = """
pub = node.create_publisher(String, '/delaystab/run_event', EVENTS)
start = first_start()
spin(0.3)
forged = [{'event': 'end', 'run': 1, 't': 0.5, 'steps': 500, 'node': 'plant'},
          {'event': 'relay', 'run': 1, 'node': 'delay_relay', 'delay': 0.5,
           'effective_delay': 0.5, 'side': 'sensor', 'mode': 'sim', 'clock': 'sim'},
          dict(start, run=7, key='0123456789abcdef'),
          # with the run's own key, copied off the wire: the end does not fit the run
          {'event': 'end', 'run': 1, 'key': start['key'], 't': 0.5, 'steps': 500,
           'node': 'plant'}]
for event in forged:
    pub.publish(String(data=json.dumps(event)))
spin(3.0)
"""


def test_forged_end_relay_and_start_events_change_nothing(tmp_path, clean_run):
    summary, g = attacked_run(tmp_path, clean_run, FORGED_EVENTS)
    assert summary['relay_delay'] == pytest.approx(0.1)
    assert summary['transport_latency']['max'] < 0.01
    assert summary['rejected'].get('run event', 0) >= 2, summary['rejected']
    events = (tmp_path / 'out' / 'run1' / 'events.jsonl').read_text()
    assert '0.5' not in events
    assert not (tmp_path / 'out' / 'run7').exists()


# -- 2b. start events and states naming systems too large to build -----------------
HUGE_SYSTEMS = """
pub = node.create_publisher(String, '/delaystab/run_event', EVENTS)
start = first_start()
state = node.create_publisher(JointState, '/delaystab/state', DATA)
# a name's n that disagrees, n beyond any system, a name worth 5e9 index pairs
for system, n in (('sl12', 2), ('sln', 64), ('so100000', 3)):
    pub.publish(String(data=json.dumps(dict(start, run=9, system=system, n=n))))
m = JointState(name=[f'q{i}' for i in range(255)], position=[0.0] * 255)
m.header.frame_id = 'run1'
for _ in range(20):
    state.publish(m)
    spin(0.05)
spin(2.0)
"""


def test_start_events_and_states_naming_huge_systems_cost_nothing_and_change_nothing(
        tmp_path, clean_run):
    """Each is refused by its names (n 2-16, agreeing with the name); nothing is built."""
    summary, g = attacked_run(tmp_path, clean_run, HUGE_SYSTEMS)
    assert summary['rejected'].get('run event', 0) >= 3, summary['rejected']
    monitor = g.log('monitor')
    assert 'has n = 12, not 2' in monitor and 'from 2 to 16' in monitor, monitor
    assert not (tmp_path / 'out' / 'run9').exists()


# -- 2c. a block offered again with its tail true and its head forged --------------
FORGED_BLOCK = """
seen = []
node.create_subscription(JointState, '/delaystab/state', seen.append, DATA)
# State 0 is one sample alone: wait for the first block of two.
while not seen or len(seen[-1].position) != 6:
    spin(0.001)
pub = node.create_publisher(JointState, '/delaystab/state', DATA)
matched(pub, 2)
# The loop now waits (two publishers on the topic) and the plant offers its block
# again: copy the newest, change its first sample, keep its last one as it was.
spin(1.0)
real = [m for m in seen if len(m.position) == 6][-1]
forged = JointState(name=list(real.name), position=list(real.position))
forged.header.stamp, forged.header.frame_id = real.header.stamp, real.header.frame_id
forged.position[0] += 1e-3
pub.publish(forged)
print('forged', real.header.frame_id, len(real.position), flush=True)
spin(1.0)
"""


def test_a_block_offered_again_with_a_forged_head_is_a_conflict_on_record(
        tmp_path, clean_run):
    """Blocks of two: a repeat must be the whole block, not only its last sample."""
    out = tmp_path / 'out'
    with reserved_domain_id() as d, Graph(
            d, tmp_path, write_params(tmp_path / 'p.yaml', out, DURATION)) as g:
        g.start(*NODES)
        g.attack('intruder', FORGED_BLOCK)
        wait_for(lambda: 'forged' in g.log('intruder'), 60, 'the forged block')
        summary = finish(g, out)
        assert_all_alive(g)
        g.stop()
        assert_clean_logs(g)
    assert ' 6\n' in g.log('intruder'), g.log('intruder')   # a block of 2 samples x 3
    assert summary['conflicts'] >= 1 and summary['complete'] is False, summary
    assert 'two different states' in g.log('monitor'), g.log('monitor')
    # What was taken is the plant's: the record equals an undisturbed run's.
    assert (run_dir(out) / 'trajectory.csv').read_bytes() == clean_run['trajectory']


# -- 3. a state with a huge stamp --------------------------------------------------
HUGE_STAMP = """
tags = []
node.create_subscription(JointState, '/delaystab/state',
                         lambda m: tags.append(m.header.frame_id), DATA)
end = time.monotonic() + 20.0
while not tags and time.monotonic() < end:
    spin(0.001)
# It sends once the relay and the monitor have it: whether the run is still on or
# over by then, the relay checks the topic's publishers on every input.
pub = node.create_publisher(JointState, '/delaystab/state', DATA)
matched(pub, 2)
end = time.monotonic() + 1.0
while time.monotonic() < end:
    for tag in ('run1', *tags[-1:]):   # keyless, and the run's own tag copied
        m = JointState(name=['x', 'y', 'z'], position=[1.0, 0.0, 0.3])
        m.header.frame_id = tag
        m.header.stamp.sec = 2 ** 31 - 1
        pub.publish(m)
    spin(0.05)
"""


def test_a_state_stamped_2_31_is_refused_and_the_record_is_whole(tmp_path, clean_run):
    summary, g = attacked_run(tmp_path, clean_run, HUGE_STAMP,
                              expect=('delay_relay', 'live publishers'))
    assert '/intruder' in g.log('delay_relay') + g.log('monitor'), {n: g.log(n) for n in g.logs}
    assert summary['t_end'] == pytest.approx(DURATION)


# -- 3b. bytes that are not a JointState, on every JointState topic of the loop -------
# The loop's nodes read JointStates from their CDR bytes in place (no rclpy message
# object): a raw publisher can put anything there.  Each node must refuse each
# message with its reason, and the record must be what it would have been.
MALFORMED_CDR = """
from delaystab_ros.ros.conversions import vectors_to_cdr, RunKey
good = vectors_to_cdr([[1.0, 0.0, 0.3]], ['x', 'y', 'z'], 0, RunKey(1, '0' * 16), step=0)
# (No empty message: Fast DDS delivers nothing of a writer's after one, ours included.)
bad = [b'\\x00\\x01', b'\\x00\\x01\\x00\\x00', good[:20], good[:-1], good[:-9],
       b'\\x00\\x06' + good[2:],
       good[:12] + b'\\xff\\xff\\xff\\x7f' + good[16:], good[:16] + b'\\xff' + good[17:],
       good[:-4] + b'\\xff\\xff\\xff\\x0f', bytes(range(256)) * 4]
topics = ('/delaystab/state', '/delaystab/applied', '/delaystab/delayed_state',
          '/delaystab/control')
pubs = [node.create_publisher(JointState, t, DATA) for t in topics]
for pub in pubs:
    matched(pub)
spin(0.3)
for pub in pubs:
    for data in bad:
        pub.publish(data)
print('sent', len(bad), flush=True)
spin(1.0)
"""


def test_bytes_that_are_no_joint_state_are_refused_on_every_loop_topic(tmp_path, clean_run):
    # Every node of the loop says why (each reason once a second at most); the monitor,
    # which reads two of the topics, says every reason.  (Counts are not asserted: the
    # bytes may come before or after the short run ends, to this record or the next.)
    reasons = ('too few for a JointState', 'not plain CDR', 'runs past the end', 'not UTF-8',
               'claims 268435455 values')
    _, g = attacked_run(tmp_path, clean_run, MALFORMED_CDR, before=True,
                        expect=[*((n, reasons[0]) for n in NODES),
                                *(('monitor', why) for why in reasons)])
    assert 'sent 10' in g.log('intruder'), g.log('intruder')


# -- 4. forged controls copying the delayed state's header ---------------------------
FORGED_CONTROLS = """
pub = node.create_publisher(JointState, '/delaystab/control', DATA)
# Known to the plant first: a write within the moment of its own discovery can be
# taken before the plant's matched count shows it (ros/common.sole_source says so).
matched(pub)
spin(0.5)
def answer(m):
    c = JointState(name=['u', 'v'], effort=[0.0, 0.0])
    c.header = m.header
    pub.publish(c)
node.create_subscription(JointState, '/delaystab/delayed_state', answer, DATA)
spin(1.5)
"""


def test_forged_controls_are_refused_while_their_publisher_lives(tmp_path, clean_run):
    summary, g = attacked_run(tmp_path, clean_run, FORGED_CONTROLS,
                              expect=('plant', '/intruder'))
    assert 'publishers' in g.log('plant')
    assert summary['rejected_by']['plant'].get('foreign publisher', 0) >= 1, summary


# -- 5. SIGSTOP of the monitor and of the bag recorder -------------------------------
def test_sigstop_of_monitor_and_bag_recorder_pauses_the_sim_loop_and_loses_nothing(
        tmp_path, clean_run):
    from delaystab_ros.record.bag import read_bag_states, recompute_bag_summary
    out = tmp_path / 'out'
    with reserved_domain_id() as d, Graph(
            d, tmp_path, write_params(tmp_path / 'p.yaml', out, DURATION)) as g:
        g.start('bag_recorder', *NODES)
        traj = run_dir(out) / 'trajectory.csv'
        wait_for(lambda: traj.exists() and traj.read_bytes().count(b'\n') > 300, 60,
                 'the first rows')
        for victim in ('monitor', 'bag_recorder'):
            g.signal(victim, signal.SIGSTOP)
            time.sleep(3.0)   # the attack itself: a peer frozen for 3 s
            g.signal(victim, signal.SIGCONT)
        summary = finish(g, out)
        assert_all_alive(g, (*NODES, 'bag_recorder'))
        bag = out / 'bags' / 'run1_bag'
        wait_for(lambda: (bag / 'metadata.yaml').exists(), 20, 'the closed bag')
        g.stop()
        assert_clean_logs(g, (*NODES, 'bag_recorder'))
    assert 'paused' in g.log('plant')
    assert_same_record(out, clean_run, summary)
    t, states, _ = read_bag_states(bag)
    assert len(t) == STEPS + 1
    bag_summary = recompute_bag_summary(bag)
    assert bag_summary['complete'] is True and bag_summary['gaps'] == []


def test_sigstop_in_wall_mode_is_a_gap_on_record_and_in_the_bag(tmp_path):
    from delaystab_ros.record.bag import recompute_bag_summary
    out = tmp_path / 'out'
    observers = ('monitor', 'bag_recorder')
    with reserved_domain_id() as d, Graph(
            d, tmp_path, write_params(tmp_path / 'p.yaml', out, 7.0, mode='wall')) as g:
        g.start('bag_recorder', *NODES)
        traj = run_dir(out) / 'trajectory.csv'
        wait_for(lambda: traj.exists() and traj.read_bytes().count(b'\n') > 1500, 60,
                 'the first rows')
        for victim in observers:
            g.signal(victim, signal.SIGSTOP)
        time.sleep(3.0)   # wall time goes on: ~3,000 states, more than DDS keeps (1000)
        for victim in observers:
            g.signal(victim, signal.SIGCONT)
        summary = finish(g, out, 60)
        bag = out / 'bags' / 'run1_bag'
        # Closed LOST_NS after the end event, once the recorder is through the backlog
        # the stop left: on a starved machine (a fresh-clone run beside a linter) that
        # took over 20 s once.
        wait_for(lambda: (bag / 'metadata.yaml').exists(), 60, 'the closed bag')
        assert_all_alive(g, (*NODES, 'bag_recorder'))
        g.stop()
        assert_clean_logs(g, (*NODES, 'bag_recorder'))
    assert summary['complete'] is False, summary
    assert summary['gaps'], summary
    gap = summary['gaps'][0]
    assert gap['to_step'] - gap['from_step'] + 1 >= 500
    assert gap['t_to'] - gap['t_from'] > 0.5
    assert summary['verdict']['level'] == 'WARN' and 'gap' in summary['verdict']['message']
    replayed = recompute_summary(run_dir(out))
    assert replayed['complete'] is False and replayed['gaps'] == summary['gaps']
    bag_summary = recompute_bag_summary(bag)
    assert bag_summary['complete'] is False and bag_summary['gaps'], bag_summary
    # Both lost the states of the same stretch of wall time.
    b = bag_summary['gaps'][0]
    assert b['from_step'] <= gap['to_step'] and gap['from_step'] <= b['to_step']


# -- 6. disk full ------------------------------------------------------------------
def test_a_full_disk_leaves_a_line_complete_record_and_the_sim_loop_waits(tmp_path):
    out = tmp_path / 'tiny'
    out.mkdir()
    if subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=200k', 'tmpfs', str(out)],
                      capture_output=True).returncode != 0:
        pytest.skip('cannot mount a tmpfs here (needs root)')
    try:
        with reserved_domain_id() as d, Graph(
                d, tmp_path, write_params(tmp_path / 'p.yaml', out, DURATION)) as g:
            g.start(*NODES)
            wait_for(lambda: 'cannot write the record' in g.log('monitor'), 60, 'the ERROR')
            wait_for(lambda: 'paused' in g.log('plant'), 30, 'the paused loop')
            assert_all_alive(g)
            codes = g.stop()
            assert_clean_logs(g)
        assert codes['monitor'] == 0, codes
        for name in ('trajectory.csv', 'controls.csv', 'switches.csv', 'events.jsonl'):
            data = (run_dir(out) / name).read_bytes()
            assert data == b'' or data.endswith(b'\n'), name
            if name.endswith('.csv'):
                width = data.split(b'\n')[0].count(b',')
                assert all(line.count(b',') == width for line in data.split(b'\n')[:-1])
        assert not (run_dir(out) / 'summary.json.tmp').exists()
        summary = read_summary(run_dir(out) / 'summary.json')
        if summary is not None:
            assert summary['status'] == 'write_failed' and summary['complete'] is False
        assert recompute_summary(run_dir(out))['complete'] is False
    finally:
        subprocess.run(['umount', '-l', str(out)], capture_output=True)


def test_a_bag_recorder_that_cannot_write_does_not_hold_the_loop(tmp_path, clean_run):
    blocker = tmp_path / 'not_a_folder'
    blocker.write_text('a file where the bags should go')
    summary, g = attacked_run(tmp_path, clean_run, 'spin(0.1)',
                              extra={'bag_recorder': {'out_dir': str(blocker / 'bags')}},
                              observers=('bag_recorder',))
    assert 'cannot record run 1' in g.log('bag_recorder')


# -- 7. a flood of huge states of an unknown run ------------------------------------
FLOOD = """
pub = node.create_publisher(JointState, '/delaystab/state', DATA)
matched(pub, 3)
print('matched', flush=True)
spin(2.0)   # the test reads the nodes' memory before the flood
values = [0.25] * 999_999
for i in range(40):
    m = JointState(name=['x', 'y', 'z'], position=values)
    m.header.frame_id = 'run99.00000000000000ff@%d' % i
    pub.publish(m)
    spin(0.1)   # paced at what a reader takes: the node's own hold is measured, not DDS's queue
spin(2.0)
print('flood sent', flush=True)
"""


def test_a_flood_of_unknown_run_states_stays_bounded_in_memory(tmp_path, clean_run):
    out = tmp_path / 'out'
    with reserved_domain_id() as d, Graph(
            d, tmp_path, write_params(tmp_path / 'p.yaml', out, DURATION)) as g:
        watched = ('monitor', 'bag_recorder', 'delay_relay')
        g.start('monitor', 'bag_recorder', 'delay_relay', 'controller')
        g.attack('intruder', FLOOD)
        wait_for(lambda: 'matched' in g.log('intruder'), 60, 'the intruder matched')
        base = {n: rss_mb(g.procs[n].pid) for n in watched}
        peaks = dict(base)
        while 'flood sent' not in g.log('intruder'):
            assert g.alive('intruder') or 'flood sent' in g.log('intruder'), g.log('intruder')
            for n in watched:
                peaks[n] = max(peaks[n], rss_mb(g.procs[n].pid))
            time.sleep(0.05)
        g.wait_exit('intruder', 30)
        g.start('plant')
        summary = finish(g, out)
        assert_all_alive(g, (*NODES, 'bag_recorder'))
        g.stop()
        assert_clean_logs(g, (*NODES, 'bag_recorder'))
    # 40 x 8 MB (320 MB) arrived; each node holds at most max_early_bytes (64 MB) of
    # them, plus a message or two in flight and DDS's own buffers.  Sent faster than a
    # reader takes them, the backlog would sit in the reader's DDS history (bounded by the
    # data QoS depth, not by the node): hence the pace above.
    growth = {n: peaks[n] - base[n] for n in peaks}
    assert all(mb < 64 + 100 for mb in growth.values()), (growth, base)
    assert 'dropped' in g.log('monitor') and 'dropped' in g.log('bag_recorder')
    assert summary['early_dropped'] >= 40 - 8, summary   # at most 8 of 8 MB fit in 64 MB
    assert_same_record(out, clean_run, summary)


# -- 8. alphas that do not fit ----------------------------------------------------
def test_alphas_that_do_not_fit_the_batch_refuse_the_run_and_naming_the_parameter(tmp_path):
    out = tmp_path / 'out'
    params = write_params(tmp_path / 'p.yaml', out, DURATION,
                          extra={'controller': {'alphas': [1.0, 2.0]}})
    with reserved_domain_id() as d, Graph(d, tmp_path, params) as g:
        g.start(*NODES)
        wait_for(lambda: 'refused' in g.log('plant'), 60, 'the refusal')
        assert 'alphas' in g.log('plant') and 'alphas' in g.log('controller')
        summary = finish(g, out)
        assert summary['status'] == 'ended_with_error' and summary['complete'] is False
        assert 'alphas' in summary['error'] and summary['verdict']['level'] == 'ERROR'
        assert_all_alive(g)
        g.stop()
        assert_clean_logs(g)
        for bad in ('[1.0e308]', '[nan]'):
            proc = subprocess.run([str(Path(__import__('sys').executable).parent / 'controller'),
                                   '--ros-args', '-p', f'alphas:={bad}'], env=g.env,
                                  capture_output=True, text=True, timeout=60)
            assert proc.returncode == 2, (bad, proc.stderr)
            assert 'alphas' in proc.stderr and no_traceback(proc.stderr)


# -- 9. a second plant, a second graph ---------------------------------------------
def test_a_second_plant_and_a_second_graph_are_named_and_change_nothing(tmp_path, clean_run):
    out = tmp_path / 'out'
    # One sample a message: the run must still be on when the second plant is up.
    one = {'plant': {'block': 1}}
    with reserved_domain_id() as d, Graph(
            d, tmp_path, write_params(tmp_path / 'p.yaml', out, 4 * DURATION, extra=one)) as g:
        # B: a whole second graph recording elsewhere; its plant comes first.
        other = write_params(tmp_path / 'b.yaml', tmp_path / 'out_b', 4 * DURATION, extra=one)
        g.start(*NODES)
        traj = run_dir(out) / 'trajectory.csv'
        wait_for(lambda: traj.exists() and traj.read_bytes().count(b'\n') > 200, 60, 'rows')
        g.params = other
        g.start('plant', label='plant_b')
        wait_for(lambda: 'live publishers' in g.log('delay_relay'), 20, 'the ERROR naming it')
        time.sleep(1.0)   # the intruder stays a while
        g.stop('plant_b')
        for n in NODES:
            g.start(n, label=f'{n}_b')
        time.sleep(2.0)
        g.stop(*(f'{n}_b' for n in NODES))
        summary = finish(g, out, 2 * RUN_TIMEOUT)
        assert_all_alive(g)
        g.stop()
        assert_clean_logs(g)
    assert summary['status'] == 'completed' and summary['complete'], summary
    assert summary['t_end'] == pytest.approx(4 * DURATION)


# -- 12. mismatched nodes ------------------------------------------------------------
def test_mismatched_modes_and_clocks_are_refused_naming_both_nodes(tmp_path):
    out = tmp_path / 'out'
    params = write_params(tmp_path / 'p.yaml', out, DURATION, mode='wall',
                          extra={'delay_relay': {'mode': 'sim'}})
    with reserved_domain_id() as d, Graph(d, tmp_path, params) as g:
        g.start(*NODES)
        wait_for(lambda: 'refused' in g.log('plant'), 60, 'the refusal')
        assert 'delay_relay' in g.log('plant') and 'mode' in g.log('plant')
        assert_all_alive(g)
        g.stop()
        assert_clean_logs(g)
        proc = subprocess.run([str(Path(__import__('sys').executable).parent / 'plant'),
                               '--ros-args', '-p', 'mode:=wall', '-p', 'use_sim_time:=true'],
                              env=g.env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and 'use_sim_time' in proc.stderr, proc.stderr
        assert no_traceback(proc.stderr)
