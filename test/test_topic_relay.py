"""
The any-topic relay (nodes/topic_relay.py) as an OS process, with peers on its domain.

The relay runs as the installed console script ``topic_relay`` (what
``pip install`` puts beside the venv's Python), or, before that entry point
is installed, as ``python -m delaystab_ros.nodes.topic_relay``.  The test
process is its peer: it publishes on the input topic and takes the output
raw (the bytes as they came), on a reserved DDS domain.  Other publishers
(an intruder of another type, a publisher to be killed) are scripts of
their own (redteam_graph's prelude).  Every wait is a bounded poll on
matched endpoints, a message or a diagnostics count; nothing sleeps hoping
a message arrived.

* wall mode delays Odometry (carried delay: arrival at the output minus the
  header stamp, as the monitor measures it), Twist (no header: against the
  send time carried in it) and an Image of a type it has never seen, by tau,
  byte for byte; a seeded drop_rate drops exactly the messages the seed says;
* sim mode gives exactly the outputs of the stamp rule, message by message,
  through runtime delay changes (a refused one keeps the old value);
* attacks: bad parameters at start (exit 2, one line naming the parameter),
  a second type on the input topic (at start: ERROR, nothing relayed until
  it leaves; mid-stream: named, the stream goes on), malformed or
  out-of-range CDR stamps in sim mode, a buffer bound, a killed input
  publisher and a stopped output subscriber.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
import signal
import statistics
import subprocess
import sys
import time

from delaystab_ros.graph.runner import reserved_domain_id
from delaystab_ros.ros import topics
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from redteam_graph import ATTACK_EPILOGUE, ATTACK_PRELUDE, no_traceback, node_env, wait_for
from sensor_msgs.msg import Image

pytestmark = pytest.mark.graph

BIN = Path(sys.executable).parent
NS = 1_000_000_000
TAU = 0.1
RATE_HZ = 100.0
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                 reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
ERROR = DiagnosticStatus.ERROR
START_TIMEOUT = 30.0     # s: relay process up, type found, endpoints matched
STOP_TIMEOUT = 10.0


def relay_command():
    exe = BIN / 'topic_relay'
    if exe.is_file():
        return [str(exe)]
    return [sys.executable, '-m', 'delaystab_ros.nodes.topic_relay']


def ros_args(params: dict):
    args = ['--ros-args']
    for name, value in params.items():
        if value is None:    # not given at all
            continue
        args += ['-p', f'{name}:={value!r}' if isinstance(value, float) else f'{name}:={value}']
    return args


class Relay:
    """A topic_relay process; a context manager that always stops it."""

    def __init__(self, tmp: Path, domain: int, **params):
        self.log_path = tmp / 'topic_relay.log'
        with open(self.log_path, 'w') as f:
            self.proc = subprocess.Popen(
                relay_command() + ros_args(params), cwd=tmp, env=node_env(domain, tmp),
                stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                start_new_session=True)
        self.code = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def log(self) -> str:
        return self.log_path.read_text(errors='replace')

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self):
        """SIGINT, then SIGKILL after STOP_TIMEOUT; the exit code."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGCONT)
                self.proc.send_signal(signal.SIGINT)
            try:
                self.code = self.proc.wait(timeout=STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.code = f'killed ({self.proc.wait()})'
        elif self.code is None:
            self.code = self.proc.returncode
        return self.code


class Peer:
    """The test's own node on the relay's domain: publishes its input, takes its output raw."""

    def __init__(self, stack, domain, msg_type, input_topic='/in', output_topic='/out',
                 qos=QOS, publish=True):
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        stack.callback(rclpy.shutdown, context=self.ctx)
        self.node = Node('relay_peer', context=self.ctx)
        stack.callback(self.node.destroy_node)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.msg_type = msg_type
        self.input_topic, self.qos = input_topic, qos
        self.pub = self.open_input() if publish else None
        self.got = []            # (steady ns, system ns, bytes) per output message
        self.sub = self.node.create_subscription(msg_type, output_topic, self._on_output, qos,
                                                 raw=True)
        self.statuses = []       # (level, message) of every relay status
        self.counts = {}         # the newest counts the relay said
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                      topics.DIAGNOSTICS_QOS)
        self.params = AsyncParameterClient(self.node, 'topic_relay')

    def open_input(self):
        self.pub = self.node.create_publisher(self.msg_type, self.input_topic, self.qos)
        return self.pub

    def _on_output(self, data):
        self.got.append((time.monotonic_ns(), self.node.get_clock().now().nanoseconds, data))

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name != 'delaystab/topic_relay':
                continue
            self.statuses.append((status.level, status.message))
            values = {kv.key: kv.value for kv in status.values}
            if 'released' in values:
                self.counts = values

    def spin_until(self, cond, seconds, what, relay=None):
        deadline = time.monotonic() + seconds
        while not cond():
            if relay is not None and not relay.alive():
                raise AssertionError(f'the relay exited ({relay.proc.returncode}) while '
                                     f'waiting for {what}:\n{relay.log()[-3000:]}')
            if time.monotonic() > deadline:
                log = relay.log()[-3000:] if relay is not None else ''
                raise AssertionError(f'timed out after {seconds} s waiting for {what}; the '
                                     f'relay counts {self.counts}\n{log}')
            self.ex.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds):
        """Spin (handling callbacks) for ``seconds``: the publishing rate, not a wait for data."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.ex.spin_once(timeout_sec=min(left, 0.005))

    def matched(self, relay):
        """Wait until the relay subscribes to our input and publishes our output."""
        self.spin_until(lambda: self.pub.get_subscription_count() >= 1 and
                        self.sub.get_publisher_count() >= 1, START_TIMEOUT,
                        'the relay matched on both topics', relay)

    def count(self, key):
        return int(self.counts.get(key, -1))

    def set_delay(self, value):
        """Set the relay's delay through its parameter service; (successful, reason)."""
        self.params.wait_for_services(timeout_sec=START_TIMEOUT)
        future = self.params.set_parameters([Parameter('delay', value=value)])
        self.spin_until(future.done, 10, 'the set_parameters answer')
        result = future.result().results[0]
        return result.successful, result.reason

    def get_delay(self):
        future = self.params.get_parameters(['delay'])
        self.spin_until(future.done, 10, 'the get_parameters answer')
        value = future.result().values[0]
        assert value.type == ParameterType.PARAMETER_DOUBLE
        return value.double_value


def stamp_ns(msg):
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def set_stamp(msg, ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), NS)


# -- wall mode: three types ------------------------------------------------------------
def odometry(k, peer):
    msg = Odometry()
    msg.header.stamp = peer.node.get_clock().now().to_msg()
    msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
    msg.pose.pose.position.x, msg.pose.pose.orientation.w = float(k), 1.0
    msg.twist.twist.angular.z = 0.25 * k
    return msg


def twist(k, peer):
    # No header: the send time rides in the message, on the steady clock of this process.
    msg = Twist()
    msg.linear.x, msg.linear.y = time.monotonic_ns() / NS, float(k)
    return msg


IMAGE_RNG = np.random.default_rng(12)


def image(k, peer):
    msg = Image()
    msg.header.stamp = peer.node.get_clock().now().to_msg()
    msg.header.frame_id = f'camera{k}'
    msg.height, msg.width, msg.encoding, msg.step = 48, 64, 'rgb8', 64 * 3
    msg.data = IMAGE_RNG.integers(0, 256, 48 * 64 * 3, dtype=np.uint8).tobytes()
    return msg


def carried_by_stamp(received, msg):
    """Measure what the monitor calls carried delay: arrival (system clock) minus the stamp."""
    return (received[1] - stamp_ns(msg)) / NS


def carried_by_send_time(received, msg):
    return received[0] / NS - msg.linear.x


WALL_CASES = {
    # type given / found on the graph; the carried delay of a received message
    'odometry': (Odometry, odometry, 'nav_msgs/msg/Odometry', carried_by_stamp),
    'twist': (Twist, twist, '', carried_by_send_time),
    'image': (Image, image, '', carried_by_stamp),
}
WALL_MESSAGES = 100


def publish_stream(peer, make, n, rate=RATE_HZ):
    """
    Publish ``n`` messages at ``rate``; return their bytes in order.

    Published as those bytes (raw): a publisher's own serialization leaves its
    CDR padding as its buffer had it, so only raw bytes are known on the wire.
    """
    sent = []
    period = 1.0 / rate
    start = time.monotonic()
    for k in range(n):
        sent.append(serialize_message(make(k, peer)))
        peer.pub.publish(sent[-1])
        peer.spin_for(start + (k + 1) * period - time.monotonic())
    return sent


@pytest.mark.parametrize('case', sorted(WALL_CASES))
def test_wall_mode_delays_any_type_by_tau_byte_for_byte(tmp_path, case):
    msg_type, make, type_param, carried = WALL_CASES[case]
    params = {'input_topic': '/in', 'output_topic': '/out', 'mode': 'wall', 'delay': TAU}
    if type_param:
        params['type'] = type_param
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        peer = Peer(stack, domain, msg_type)
        relay = stack.enter_context(Relay(tmp_path, domain, **params))
        peer.matched(relay)
        sent = publish_stream(peer, make, WALL_MESSAGES)
        peer.spin_until(lambda: len(peer.got) >= WALL_MESSAGES, 10, 'every message out', relay)
        peer.spin_until(lambda: peer.count('released') == WALL_MESSAGES, 5,
                        'the counts on /diagnostics', relay)
        counts = dict(peer.counts)
        code = relay.stop()
        log = relay.log()
    assert len(peer.got) == WALL_MESSAGES
    assert [g[2] for g in peer.got] == sent, 'the relay changed or reordered bytes'
    delays = np.array([carried(g, deserialize_message(g[2], msg_type)) for g in peer.got])
    median = statistics.median(delays)
    # Never early: each message is held tau from its arrival, which is after its stamp.
    assert delays.min() >= TAU, f'a message came {TAU - delays.min():.6f} s early'
    # ~1 ms over tau on an idle machine (two DDS hops, the timer's wake-up); the margin is
    # for a machine busy with other tests.  A hold of a poll period or a second tau fails.
    assert median - TAU < 0.02, f'median carried delay {median:.6f} s for tau {TAU}'
    assert counts['type'] == f'{msg_type.__module__.split(".")[0]}/msg/{msg_type.__name__}'
    assert (int(counts['received']), int(counts['dropped']), int(counts['overflowed']),
            int(counts['rejected']), int(counts['prehistory'])) == (WALL_MESSAGES, 0, 0, 0, 0)
    assert code == 0, log
    assert no_traceback(log), log
    print(f'{case}: carried delay median {median:.6f} s, min {delays.min():.6f} s, '
          f'max {delays.max():.6f} s (tau {TAU})')


def test_seeded_drop_rate_drops_exactly_the_messages_the_seed_says(tmp_path):
    n, seed, rate = 60, 7, 0.4
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        peer = Peer(stack, domain, Odometry)
        relay = stack.enter_context(Relay(
            tmp_path, domain, input_topic='/in', output_topic='/out', mode='wall', delay=0.02,
            drop_rate=rate, seed=seed))
        peer.matched(relay)
        publish_stream(peer, odometry, n, rate=200.0)
        peer.spin_until(lambda: peer.count('received') == n and peer.count('held') == 0, 10,
                        'every message taken and the queue empty', relay)
        counts = dict(peer.counts)
    kept = [k for k, r in enumerate(np.random.default_rng(seed).random(n)) if r >= rate]
    got = [int(deserialize_message(g[2], Odometry).pose.pose.position.x) for g in peer.got]
    assert got == kept
    assert int(counts['dropped']) == n - len(kept) and int(counts['released']) == len(kept)


# -- sim mode: the stamp rule, message by message ----------------------------------------
H_NS = 10_000_000       # 10 ms steps


def stamp_rule(stamps, delays_ns, kinds=None):
    """
    Give the outputs of the stamp rule: for each input, the indices of the messages released.

    Written from the rule itself (one list, no queues): input k releases the
    messages not yet released stamped <= s_k - delay; none, and none ever: the
    first (``kinds`` gets 'prehistory'); none after some: the newest one
    stamped <= s_k - delay ('repeat').
    """
    out, released = [], -1
    kinds = [] if kinds is None else kinds
    for k, (s, delay) in enumerate(zip(stamps, delays_ns)):
        due = [j for j in range(released + 1, k + 1) if stamps[j] <= s - delay]
        if due:
            released = due[-1]
            kinds.append('new')
        elif released < 0:
            due = [0]
            kinds.append('prehistory')
        else:
            due = [max(j for j in range(k + 1) if stamps[j] <= s - delay)]
            kinds.append('repeat')
        out.append(due)
    return out


def test_stamp_rule_reference_is_the_spec_for_a_uniform_stream():
    # d = ceil(35 / 10) = 4: message 0 for inputs 0..3 (pre-history), then k - 4.
    outs = stamp_rule([k * H_NS for k in range(10)], [35_000_000] * 10)
    assert outs == [[0], [0], [0], [0], [0], [1], [2], [3], [4], [5]]


def sim_odometry(k, x=None):
    msg = Odometry()
    set_stamp(msg, k * H_NS)
    msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
    msg.pose.pose.position.x = float(k if x is None else x)
    return msg


def lockstep(peer, relay, sent, k, expected_outputs):
    """Publish step ``k``; wait for exactly as many outputs as the rule gives so far."""
    sent.append(serialize_message(sim_odometry(k)))
    peer.pub.publish(sent[-1])
    peer.spin_until(lambda: len(peer.got) >= expected_outputs, 10, f'the answer to step {k}',
                    relay)


def test_sim_mode_releases_exactly_the_stamp_rule_and_keeps_its_delay(tmp_path):
    n = 30
    delays = [35_000_000] * n       # d = 4: message 0 four times (pre-history), then k - 4
    kinds = []
    rule = stamp_rule([k * H_NS for k in range(n)], delays, kinds)
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        peer = Peer(stack, domain, Odometry)
        relay = stack.enter_context(Relay(
            tmp_path, domain, input_topic='/in', output_topic='/out', mode='sim', delay=0.035,
            type='nav_msgs/msg/Odometry'))
        peer.matched(relay)
        sent, total = [], 0
        for k in range(n):
            if k == 15:
                # Fixed in sim mode: one message out per message in, so a longer delay
                # would repeat stamps and a shorter one burst (the loop takes a step at a
                # time): refused, and the rule goes on at 35 ms.
                for value in (0.015, 0.055):
                    ok, reason = peer.set_delay(value)
                    assert not ok and 'fixed in sim mode' in reason, reason
            total += len(rule[k])
            lockstep(peer, relay, sent, k, total)
        # Refused at runtime as well: over max_delay, a wrong type, a read-only parameter.
        ok, reason = peer.set_delay(2.5)
        assert not ok and 'delay' in reason and 'max_delay = 1.0' in reason, reason
        ok, reason = peer.set_delay('long')
        assert not ok and 'delay' in reason, reason
        assert peer.get_delay() == 0.035
        future = peer.params.set_parameters([Parameter('mode', value='wall')])
        peer.spin_until(future.done, 10, 'the set_parameters answer')
        assert not future.result().results[0].successful
        peer.spin_until(lambda: peer.count('released') == total, 5, 'the counts', relay)
        counts = dict(peer.counts)
        log = relay.log()
    got = [g[2] for g in peer.got]
    want = [sent[j] for outs in rule for j in outs]
    assert len(got) == len(want) == total == n
    x = lambda data: deserialize_message(data, Odometry).pose.pose.position.x  # noqa: E731
    for i, (g, w) in enumerate(zip(got, want)):
        assert g == w, f'output {i}: message {x(g)}, the rule says {x(w)}'
    assert kinds.count('prehistory') == int(counts['prehistory']) == 4
    assert int(counts['repeats']) == 0
    assert int(counts['received']) == n and int(counts['rejected']) == 0
    assert 'rejected parameter change' in log and no_traceback(log), log


def test_wall_mode_takes_a_delay_change_from_the_next_message(tmp_path):
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        peer = Peer(stack, domain, Odometry)
        relay = stack.enter_context(Relay(
            tmp_path, domain, input_topic='/in', output_topic='/out', mode='wall', delay=0.05))
        peer.matched(relay)
        assert peer.set_delay(0.2) == (True, '')
        sent_ns = time.monotonic_ns()
        peer.pub.publish(sim_odometry(1))
        peer.spin_until(lambda: len(peer.got) == 1, 10, 'the delayed message', relay)
    carried = (peer.got[0][0] - sent_ns) / NS
    assert 0.2 <= carried < 0.3, carried


def six_steps_through_a_sim_relay(stack, domain, tmp):
    """Start a sim-mode relay (delay 20 ms: d = 2) and take steps 0..5 through it."""
    peer = Peer(stack, domain, Odometry)
    relay = stack.enter_context(Relay(
        tmp, domain, input_topic='/in', output_topic='/out', mode='sim', delay=0.02))
    peer.matched(relay)
    sent = []
    for k in range(6):
        lockstep(peer, relay, sent, k, k + 1)
    return peer, relay


def test_a_second_publisher_on_the_input_is_refused_and_forges_no_restart(tmp_path):
    """A forged odometry stamped 0 would restart the stream with its pose as the history."""
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        peer, relay = six_steps_through_a_sim_relay(stack, domain, tmp_path)
        forger = peer.node.create_publisher(Odometry, '/in', QOS)
        # Written once the relay has it matched (the moment of discovery is the one
        # window, ros/common.sole_source).
        peer.spin_until(lambda: forger.get_subscription_count() >= 1, 10, 'the forger matched')
        peer.spin_for(0.5)
        forger.publish(sim_odometry(0, x=100.0))
        peer.spin_until(lambda: int(peer.counts.get('received', 0)) >= 6 and
                        'live publishers' in relay.log(), 10, 'the refusal', relay)
        peer.spin_for(0.3)
        log = relay.log()
    xs = [deserialize_message(g[2], Odometry).pose.pose.position.x for g in peer.got]
    assert xs == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0], xs   # nothing of the forger's went out
    assert 'a new stream' not in log and no_traceback(log), log


def test_sim_mode_refuses_short_garbage_and_out_of_range_stamps(tmp_path):
    """Bad inputs between good ones: each refused and counted, the good ones exact."""
    n, delay = 20, 0.02    # d = 2
    huge = Odometry()
    huge.header.stamp.sec, huge.header.stamp.nanosec = 2 ** 31 - 1, 0
    bad = {
        4: b'\x00\x01\x00\x00\x07\x00\x00\x00',                          # too short
        7: b'\x00\x01\x00\x00' + b'\xff' * 120,                          # sec = -1
        9: b'\x13\x37\x00\x00' + bytes(120),                             # not CDR
        11: serialize_message(huge),                                     # 2^31 - 1 s
        13: serialize_message(sim_odometry(12, x=-1.0)),                 # stamp repeats
        15: b'\x00\x01\x00\x00' + bytes(8) + b'\xff\xff\xff\x7f' + bytes(4),  # frame_id
    }
    rule = stamp_rule([k * H_NS for k in range(n)], [int(delay * NS)] * n)
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        peer = Peer(stack, domain, Odometry)
        relay = stack.enter_context(Relay(
            tmp_path, domain, input_topic='/in', output_topic='/out', mode='sim', delay=delay,
            max_stamp_jump=10.0))
        peer.matched(relay)
        sent, total = [], 0
        for k in range(n):
            if k in bad:
                peer.pub.publish(bad[k])   # raw bytes on the Odometry topic
            total += len(rule[k])
            lockstep(peer, relay, sent, k, total)
        peer.spin_until(lambda: peer.count('received') == n + len(bad), 5, 'the counts', relay)
        counts = dict(peer.counts)
        alive = relay.alive()
        code = relay.stop()
        log = relay.log()
    assert alive and code == 0, log
    assert [g[2] for g in peer.got] == [sent[j] for outs in rule for j in outs]
    assert int(counts['rejected']) == len(bad), counts
    assert int(counts['released']) == n and int(counts['restarts']) == 0
    for reason in ('too short', 'negative stamp', 'unknown CDR encapsulation 0x1337',
                   'max_stamp_jump', 'repeats the previous one', 'runs past the end'):
        assert reason in log, f'{reason!r} not in the log:\n{log}'
    assert no_traceback(log), log


def test_sim_mode_takes_a_restarted_stream_from_its_new_first_message(tmp_path):
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        peer, relay = six_steps_through_a_sim_relay(stack, domain, tmp_path)
        restart = sim_odometry(0, x=100.0)      # the stream begins again at stamp 0
        peer.pub.publish(restart)
        peer.spin_until(lambda: len(peer.got) == 7, 10, 'the new pre-history', relay)
        log = relay.log()
    xs = [deserialize_message(g[2], Odometry).pose.pose.position.x for g in peer.got]
    assert xs == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 100.0]
    assert 'a new stream' in log


# -- refusals at start ---------------------------------------------------------------
BAD_START = {
    'delay over max_delay': ({'delay': 2.0}, 'delay', 'max_delay = 1.0'),
    'negative delay': ({'delay': -0.1}, 'delay', '[0.0, max_delay'),
    'drop_rate over 1': ({'drop_rate': 1.5}, 'drop_rate', '[0.0, 1.0]'),
    'unknown mode': ({'mode': 'fast'}, 'mode', "['sim', 'wall']"),
    'output is the input': ({'output_topic': 'in'}, 'output_topic', 'must differ'),
    'no input topic': ({'input_topic': None}, 'input_topic', 'required'),
    'type not pkg/msg/Name': ({'type': 'nav_msgs/Odometry'}, 'type', 'pkg/msg/Name'),
    'type not installed': ({'type': 'no_such_msgs/msg/Thing'}, 'type', 'no_such_msgs'),
    # a Python package but no interface package: looked up in the ament index, not run
    'type of a package that is no interface': ({'type': 'this/msg/X'}, 'type', 'ament index'),
    'headerless type in sim mode': ({'type': 'geometry_msgs/msg/Twist', 'mode': 'sim'}, 'type',
                                    'std_msgs/Header'),
    'unknown parameter': ({'dealy': 0.1}, 'dealy', 'delay'),
}


@pytest.mark.parametrize('case', sorted(BAD_START))
def test_bad_parameters_at_start_exit_2_with_one_line_naming_them(tmp_path, case):
    given, name, words = BAD_START[case]
    params = dict({'input_topic': '/in', 'output_topic': '/out', 'mode': 'wall'}, **given)
    with reserved_domain_id() as domain:
        proc = subprocess.run(relay_command() + ros_args(params), cwd=tmp_path,
                              env=node_env(domain, tmp_path), stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert name in lines[0] and words in lines[0], lines[0]
    assert no_traceback(proc.stdout + proc.stderr)


# -- a second type on the input topic ----------------------------------------------------
PUBLISH_STRINGS = """
pub = node.create_publisher(String, sys.argv[1], 10)
while not os.path.exists(sys.argv[2]):
    pub.publish(String(data='not odometry'))
    spin(0.02)
"""

PUBLISH_ODOMETRY = """
from nav_msgs.msg import Odometry
from std_msgs.msg import Empty
from delaystab_ros.ros import topics
pub = node.create_publisher(Odometry, sys.argv[1], DATA)
# As the package's publishers have: its liveliness lapses within a second of a kill, so
# the relay (one publisher per input) takes the next one without waiting for DDS.
alive = node.create_publisher(Empty, topics.sentinel(sys.argv[1]), topics.SENTINEL_QOS)
matched(pub)
while len(sys.argv) > 2 and not os.path.exists(sys.argv[2]):
    spin(0.01)   # until the test says go
k = 0
while True:
    m = Odometry()
    m.header.stamp = node.get_clock().now().to_msg()
    m.pose.pose.position.x = float(k)
    pub.publish(m)
    print('sent', k, flush=True)
    k += 1
    spin(0.01)
"""


class Scripts:
    """Publisher scripts (redteam_graph's prelude) on the domain; stopped at the end."""

    def __init__(self, domain, tmp):
        self.env, self.tmp, self.procs = node_env(domain, tmp), tmp, {}

    def start(self, label, script, *args):
        log = open(self.tmp / f'{label}.log', 'w')
        self.procs[label] = subprocess.Popen(
            [sys.executable, '-c', 'import os\n' + ATTACK_PRELUDE + script + ATTACK_EPILOGUE,
             *map(str, args)], cwd=self.tmp, env=self.env, stdin=subprocess.DEVNULL,
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        log.close()
        return self.procs[label]

    def log(self, label):
        return (self.tmp / f'{label}.log').read_text(errors='replace')

    def close(self):
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


def relay_subscribed(peer, topic='/in'):
    return any(i.node_name == 'topic_relay'
               for i in peer.node.get_subscriptions_info_by_topic(topic))


def test_two_types_at_start_relay_nothing_until_one_leaves(tmp_path):
    stop = tmp_path / 'stop_strings'
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        scripts = Scripts(domain, tmp_path)
        stack.callback(scripts.close)
        peer = Peer(stack, domain, Odometry, publish=False)
        intruder = scripts.start('strings', PUBLISH_STRINGS, '/in', stop)
        wait_for(lambda: 'intruder up' in scripts.log('strings'), START_TIMEOUT, 'the intruder')
        relay = stack.enter_context(Relay(tmp_path, domain, input_topic='/in',
                                          output_topic='/out', mode='wall', delay=TAU))
        # The relay takes the String for the topic's type: it offers String on /out, where
        # nobody takes String, so it does not subscribe.  (Discovery is not ordered: a
        # relay that has seen one type alone takes it, and the test makes sure it has.)
        peer.spin_until(lambda: [i.topic_type for i in
                                 peer.node.get_publishers_info_by_topic('/out')] ==
                        ['std_msgs/msg/String'], START_TIMEOUT, 'the relay offering String',
                        relay)
        peer.open_input()    # now a second type: Odometry
        # (Said again once rmw knows the publishers' node names.)
        named = lambda m: '/relay_peer' in m and '/intruder' in m  # noqa: E731
        peer.spin_until(lambda: any(level == ERROR and 'relaying nothing' in m and named(m)
                                    for level, m in peer.statuses), START_TIMEOUT,
                        'the ERROR on /diagnostics', relay)
        error = next(m for level, m in peer.statuses if level == ERROR and named(m))
        # Two counts a second apart, both while the intruder is there: nothing relayed.
        peer.spin_until(lambda: sum(1 for lv, m in peer.statuses if lv == ERROR) >= 3, 10,
                        'two more ERROR statuses', relay)
        assert not relay_subscribed(peer) and peer.count('received') in (-1, 0)
        assert peer.node.get_publishers_info_by_topic('/out') == [], 'it still offers String'
        stop.touch()
        assert intruder.wait(timeout=STOP_TIMEOUT) == 0, scripts.log('strings')
        peer.matched(relay)
        sent = publish_stream(peer, odometry, 20)
        peer.spin_until(lambda: len(peer.got) == 20, 10, 'the stream once one type is left',
                        relay)
        log = relay.log()
    assert 'nav_msgs/msg/Odometry (from /relay_peer)' in error, error
    assert 'std_msgs/msg/String (from /intruder)' in error, error
    assert [g[2] for g in peer.got] == sent
    assert no_traceback(log), log


def test_a_second_type_mid_stream_is_named_and_the_stream_goes_on(tmp_path):
    stop = tmp_path / 'stop_strings'
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        scripts = Scripts(domain, tmp_path)
        stack.callback(scripts.close)
        peer = Peer(stack, domain, Odometry)
        relay = stack.enter_context(Relay(tmp_path, domain, input_topic='/in',
                                          output_topic='/out', mode='wall', delay=TAU))
        peer.matched(relay)
        sent = publish_stream(peer, odometry, 30)
        scripts.start('strings', PUBLISH_STRINGS, '/in', stop)
        wait_for(lambda: 'intruder up' in scripts.log('strings'), START_TIMEOUT, 'the intruder')
        # (Named once its node's name is known: rmw may see the endpoint first.)
        peer.spin_until(lambda: '/intruder publishes std_msgs/msg/String on /in' in relay.log(),
                        10, 'the relay naming the intruder', relay)
        sent += publish_stream(peer, odometry, 30)
        peer.spin_until(lambda: len(peer.got) == 60, 10, 'the whole stream', relay)
        peer.spin_until(lambda: peer.count('released') == 60, 5, 'the counts', relay)
        counts = dict(peer.counts)
        stop.touch()
        log = relay.log()
    assert [g[2] for g in peer.got] == sent
    assert 'which carries nav_msgs/msg/Odometry' in log, log
    assert int(counts['foreign_publishers']) >= 1 and int(counts['rejected']) == 0, counts
    assert int(counts['internal_errors']) == 0, counts
    assert no_traceback(log), log


# -- bounds, killed and stopped peers -------------------------------------------------
def test_held_bytes_are_bounded_by_max_buffer_bytes(tmp_path):
    n, bound = 50, 1 << 15          # a 64x48 rgb8 Image is 9,265 bytes: three fit
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        peer = Peer(stack, domain, Image)
        relay = stack.enter_context(Relay(tmp_path, domain, input_topic='/in',
                                          output_topic='/out', mode='wall', delay=TAU,
                                          max_buffer_bytes=bound))
        peer.matched(relay)
        sent = publish_stream(peer, image, n)
        peer.spin_until(lambda: peer.count('received') == n and peer.count('held') == 0, 10,
                        'the queue drained', relay)
        counts = dict(peer.counts)
        log = relay.log()
    size = len(sent[0])
    assert 3 * size <= bound < 4 * size
    released, overflowed = int(counts['released']), int(counts['overflowed'])
    assert released + overflowed == n and len(peer.got) == released
    assert int(counts['rejected']) == 0, counts     # a full buffer is no bad input
    # At 100 Hz with tau = 0.1 s ten would be held; three fit: most of each ten are dropped.
    assert 2 * n // 10 <= released <= 5 * n // 10, counts
    outs = {g[2] for g in peer.got}
    assert outs <= set(sent)
    assert 'max_buffer_bytes = 32768: dropped' in log and no_traceback(log), log


def test_killed_input_publisher_and_stopped_subscriber_leave_the_relay_whole(tmp_path):
    with reserved_domain_id() as domain, contextlib.ExitStack() as stack:
        scripts = Scripts(domain, tmp_path)
        stack.callback(scripts.close)
        peer = Peer(stack, domain, Odometry, input_topic='/unused')
        relay = stack.enter_context(Relay(tmp_path, domain, input_topic='/in',
                                          output_topic='/out', mode='wall', delay=0.2))
        # A second reader of the output, stopped (SIGSTOP) while the stream goes on.
        stalled = scripts.start('stalled', """
from nav_msgs.msg import Odometry
node.create_subscription(Odometry, '/out', lambda m: None, DATA)
while True:
    spin(0.1)
""")
        wait_for(lambda: 'intruder up' in scripts.log('stalled'), START_TIMEOUT, 'the reader')
        go = tmp_path / 'go'
        source = scripts.start('source', PUBLISH_ODOMETRY, '/in', go)
        # The stalled reader alone would do for the relay to subscribe: we wait until the
        # relay has ours too, as it says.
        peer.spin_until(lambda: relay_subscribed(peer) and peer.count('subscribers') == 2,
                        START_TIMEOUT, 'the relay on both topics', relay)
        go.touch()
        peer.spin_until(lambda: len(peer.got) >= 20, START_TIMEOUT, 'the stream', relay)
        stalled.send_signal(signal.SIGSTOP)
        peer.spin_until(lambda: len(peer.got) >= 60, 10, 'the stream past a stopped reader',
                        relay)
        source.kill()
        source.wait()
        # Everything it took before the kill still goes out, tau later.
        peer.spin_until(lambda: peer.count('held') == 0 and
                        peer.count('released') == peer.count('received') == len(peer.got), 10,
                        f'the held messages released ({len(peer.got)} out)', relay)
        first_run = len(peer.got)
        sent = scripts.log('source').count('\nsent ')
        scripts.start('source2', PUBLISH_ODOMETRY, '/in')
        peer.spin_until(lambda: len(peer.got) >= first_run + 20, START_TIMEOUT,
                        'a new publisher relayed', relay)
        stalled.send_signal(signal.SIGCONT)
        alive = relay.alive()
        code = relay.stop()
        log = relay.log()
    xs = [deserialize_message(g[2], Odometry).pose.pose.position.x for g in peer.got]
    assert alive and code == 0, log
    assert xs[:first_run] == [float(k) for k in range(first_run)], 'lost or reordered'
    # All it took went out (above); what the killed source said it sent, give or take the
    # message on the wire at the kill and the line it had no time to print.
    assert sent - 2 <= first_run <= sent + 1 and first_run >= 60, (first_run, sent)
    assert xs[first_run] == 0.0          # the second publisher's first message
    assert no_traceback(log), log
