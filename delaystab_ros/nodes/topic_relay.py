"""
topic_relay: holds every message of one topic, of any type, for ``delay`` and passes it on.

It relays ``input_topic`` to ``output_topic`` as serialized bytes (a raw
subscription, a raw publication): it never builds a message, so it carries
any type, also one it has never seen, byte for byte.  ``type`` names the
type (``pkg/msg/Name``), or is empty: then the relay waits until the input
topic has publishers and takes their one type (several types: an ERROR that
names them, and nothing is relayed while they last).  It subscribes with the
publishers' reliability and durability (reliable unless one is best effort,
transient-local only if all are) and publishes with the same.  It subscribes
once its own output has a subscriber, so that the first messages are not
released to no one (a lockstep peer would wait for them forever).

Two modes (``mode``, read-only):

``sim`` (the graph's clock is the messages' stamps)
    The type must begin with a ``std_msgs/Header``; its stamp is read from
    the CDR bytes (4 bytes of encapsulation, int32 sec, uint32 nanosec,
    then the frame_id's length) and checked.  An input stamped ``s``
    releases, in order, every held message stamped ``<= s - delay``.  If
    that is none and nothing was ever released, the first message goes out
    again: the constant pre-history phi(-tau .. 0) = phi(0).  So a uniformly
    stamped stream (``k h``) gets one message out per message in, message
    ``k - d`` for input ``k``, ``d = ceil(delay / h)``, and message 0 for
    ``k < d``.  Beyond that rule (it never applies to a uniform stream at a
    constant delay): if a later input releases nothing (uneven stamps),
    the newest message at least ``delay`` old goes
    out again, the value at ``t - tau``, so there is still one message out
    per message in; the relay keeps ``max_delay`` of released messages for
    that.  The stamps are the clock: a stamp not after the previous one is
    refused, one more than ``max_stamp_jump`` after it too; a stamp at or
    before the stream's first one begins a new stream (a restarted
    publisher), with a new pre-history.

``wall``
    Each message is held from its arrival for ``delay`` (+ ``jitter``) on
    the steady clock, released by a one-shot timer at its due time, and
    published as the same bytes; ``jitter``, ``jitter_scale`` and
    ``drop_rate`` are the typed relay's link model (its own specs), drawn
    from a generator seeded by ``seed``.  No pre-history: nothing goes out
    before tau has passed.

In wall mode ``delay`` can change at runtime, in [0, max_delay]; it holds
for the messages that arrive after the change.  In sim mode it is fixed
while the relay runs: the lockstep takes one message per message, and a
longer delay would send older stamps again (their reader refuses stamps
going back), a shorter one a burst the loop takes a step at a time.  The
input comes from one publisher (:meth:`GraphMember.sole_source`): a second
one stops the stream while it lasts, since a message of its stamped 0 would
begin a new stream with its pose as the pre-history.  What is held is
bounded by ``max_buffer_bytes``, counting each message's bytes and its
overhead (``held_size``): a message beyond it is dropped with a WARN and
counted (in sim mode its input is still answered by the rule).  Counts
(received, released, pre-history, repeats, dropped, overflowed, rejected,
restarts, the output's subscribers) go out on /diagnostics every second.
"""
from __future__ import annotations

from collections import deque
import functools
import heapq
import importlib
import os
import re
import struct
import sys

import numpy as np
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.validate_topic_name import validate_topic_name
from std_msgs.msg import Empty

from .delay_relay import DelayRelay
from ..ros import topics
from ..ros.common import (destroyed_on_error, GraphMember, node_name, run_node, steady_ns,
                          type_name)
from ..ros.conversions import MessageError, NS
from ..ros.parameters import node_specs, ParameterError, ParameterSet, Spec

MODES = ('sim', 'wall')
TYPE_NAME = re.compile(r'([A-Za-z][A-Za-z0-9_]*)/msg/([A-Za-z][A-Za-z0-9_]*)\Z')
HEADER = 'std_msgs/Header'
LINK_MODEL = ('jitter', 'jitter_scale', 'drop_rate')   # wall mode, as delay_relay has them
DISCOVERY_PERIOD_S = 0.1
STATS_PERIOD_S = 1.0

# The Header's stamp in CDR, after the 4-byte encapsulation: int32 sec, uint32 nanosec;
# then the frame_id string's uint32 length.  By the encapsulation's representation id:
# plain CDR and plain CDR2, big and little endian (the stamp sits at the same offset).
_STAMP = {b'\x00\x00': struct.Struct('>iII'), b'\x00\x01': struct.Struct('<iII'),
          b'\x00\x06': struct.Struct('>iII'), b'\x00\x07': struct.Struct('<iII')}
HEADER_BYTES = 16


def interface_listed(package: str, name: str) -> bool:
    """
    Tell whether the ament index lists ``msg/<name>`` of the interface package ``package``.

    Looked up before anything is imported: a type name comes from a parameter or
    from the graph, and importing ``<package>.msg`` runs ``<package>`` first, any
    Python package at all.  The index is under every prefix of AMENT_PREFIX_PATH
    (an apt install's setup.bash sets it), then this Python's prefix (a venv's
    ROS wheels install their index there).
    """
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in [*prefixes, sys.prefix]:
        path = os.path.join(prefix, 'share', 'ament_index', 'resource_index',
                            'rosidl_interfaces', package)
        try:
            with open(path, encoding='utf-8') as f:
                listed = set(f.read().split())
        except OSError:
            continue
        if f'msg/{name}.idl' in listed or f'msg/{name}.msg' in listed:
            return True
    return False


@functools.lru_cache(maxsize=64)
def message_class(spelled: str):
    """
    Import the message class of ``spelled`` (``pkg/msg/Name``).

    Raises
    ------
    ValueError
        Naming why: not of that form, no such package or message here.

    """
    match = TYPE_NAME.match(spelled)
    if match is None:
        raise ValueError(f'{spelled!r} is not a message type of the form pkg/msg/Name')
    package, name = match.groups()
    if not interface_listed(package, name):
        raise ValueError(f'{spelled}: no message {name!r} of an interface package '
                         f'{package!r} in the ament index here')
    try:
        module = importlib.import_module(f'{package}.msg')
    except ImportError as exc:
        raise ValueError(f'{spelled}: no message package {package!r} here ({exc})') from None
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(cls, 'get_fields_and_field_types'):
        raise ValueError(f'{spelled}: {package}.msg has no message {name!r}')
    return cls


# What holding a message costs beside its bytes (the bytes object, its tuple, the slot
# in the queue): measured ~170 bytes; small messages would otherwise overrun the bound.
ENTRY_OVERHEAD = 200


def held_size(data: bytes) -> int:
    """Bytes of memory holding ``data`` costs, as ``max_buffer_bytes`` counts them."""
    return len(data) + ENTRY_OVERHEAD


def stamped(cls) -> bool:
    """Tell whether messages of ``cls`` begin with a std_msgs/Header (sim mode reads its stamp)."""
    fields = iter(cls.get_fields_and_field_types().values())
    return next(fields, None) == HEADER


def header_stamp_ns(data: bytes) -> int:
    """
    Read the stamp of the std_msgs/Header a serialized (CDR) message begins with, in ns.

    Raises
    ------
    MessageError
        A message too short for a Header, of an unknown encapsulation, with
        a negative stamp, nanoseconds past a second, or a frame_id that runs
        past its end.

    """
    if len(data) < HEADER_BYTES:
        raise MessageError(f'{len(data)} bytes: too short for a message that begins with a '
                           f'std_msgs/Header (at least {HEADER_BYTES})')
    layout = _STAMP.get(bytes(data[:2]))
    if layout is None:
        raise MessageError(f'unknown CDR encapsulation 0x{bytes(data[:2]).hex()}')
    sec, nanosec, frame_len = layout.unpack_from(data, 4)
    if sec < 0:
        raise MessageError(f'negative stamp ({sec} s)')
    if nanosec >= NS:
        raise MessageError(f'stamp nanosec {nanosec} is not below one second')
    if frame_len > len(data) - HEADER_BYTES:
        raise MessageError(f'the frame_id of {frame_len} bytes runs past the end of the '
                           f'{len(data)}-byte message')
    return sec * NS + nanosec


def input_qos(infos, depth: int) -> QoSProfile:
    """Make the QoS that matches every publisher in ``infos``: their reliability, durability."""
    best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
    latched = bool(infos) and all(
        i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=int(depth),
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _policies(qos):
    return None if qos is None else (qos.reliability, qos.durability)


# Wall mode's extra hold per message [s], like the typed relay's jitter parameter.
_DRAWS = {
    'uniform': lambda rng, scale: rng.uniform(0.0, scale),
    'normal': lambda rng, scale: abs(rng.normal(0.0, scale)),
    'exponential': lambda rng, scale: rng.exponential(scale),
}


class TopicRelay(GraphMember, Node):
    """The any-topic delay relay; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('topic_relay', **kwargs)
        with destroyed_on_error(self):
            self._init_member()
            self.params = ParameterSet(self, [
                Spec('input_topic', 'string', '', 'topic whose messages are delayed (required)',
                     read_only=True, check=self._check_input),
                Spec('output_topic', 'string', '',
                     'topic the delayed messages go out on (not the input topic)',
                     read_only=True, check=self._check_output),
                Spec('type', 'string', '',
                     "message type pkg/msg/Name; '': the one type of the input topic's "
                     'publishers', read_only=True, check=self._check_type),
                Spec('mode', 'string', 'sim',
                     "sim: release by the messages' header stamps (pre-history: the first "
                     'message); wall: hold each message from its arrival on the steady clock',
                     choices=MODES, read_only=True),
                Spec('max_delay', 'double', 1.0, 'largest delay the relay can be set to [s]',
                     range=(0.0, 100.0), read_only=True),
                Spec('delay', 'double', 0.1,
                     'delay tau [s], at most max_delay; wall mode: holds for messages '
                     'arriving after a change; sim mode: fixed while the node runs',
                     range=(0.0, 'max_delay'), check=self._check_delay_change),
                # The typed relay's link model, its specs as it declares them.
                *(s for s in node_specs(DelayRelay)[1] if s.name in LINK_MODEL),
                Spec('seed', 'integer', 0, 'wall mode: seed of jitter and drops',
                     range=(0, 2 ** 31 - 1), read_only=True),
                Spec('max_buffer_bytes', 'integer', 1 << 28,
                     'most bytes of messages held (a message beyond it is dropped with a WARN)',
                     range=(1 << 12, 1 << 40), read_only=True),
                Spec('max_stamp_jump', 'double', 60.0,
                     'sim mode: a stamp more than this after the previous one is refused [s]',
                     range=(1e-9, 1e9), read_only=True),
                Spec('qos_depth', 'integer', 100,
                     'keep-last depth of the subscription and the publication',
                     range=(1, 10000), read_only=True),
            ], on_change=self._on_param)
            self.mode = self.params['mode']
            self.input = self.resolve_topic_name(self.params['input_topic'])
            self.output = self.resolve_topic_name(self.params['output_topic'])
            if self.input == self.output:
                self._refuse(f'output_topic: {self.params["output_topic"]!r} resolves to the '
                             f'input topic {self.input}: the relay would feed itself')
            self.given = self.msg_class = self.qos = None   # the type given; the one relayed
            if self.params['type']:
                self.given = message_class(self.params['type'])
                reason = self._unfit(self.given)
                if reason:
                    self._refuse(f'type: {reason}')
            self.delay_ns = int(round(self.params['delay'] * NS))
            # Read per message: kept here (rclpy's get_parameter costs microseconds a call).
            self.live = {n: self.params[n] for n in LINK_MODEL}
            self.max_bytes = self.params['max_buffer_bytes']
            self.max_delay_ns = int(round(self.params['max_delay'] * NS))
            self.max_jump_ns = int(round(self.params['max_stamp_jump'] * NS))
            self.rng = np.random.default_rng(self.params['seed'])
            self.stats = dict.fromkeys(('received', 'released', 'prehistory', 'repeats',
                                        'dropped', 'overflowed', 'restarts'), 0)
            self.held_bytes = 0
            # wall mode: (due steady ns, sequence, bytes), a heap; the one-shot timer's due time
            self.queue, self.sequence, self.next_due = [], 0, None
            # sim mode: messages not yet released, and released ones kept for max_delay,
            # each (stamp ns, bytes), oldest first; the stream's first message and last stamp
            self.waiting, self.kept = deque(), deque()
            self.first = self.last_stamp = None
            self.problem = None       # why nothing is relayed (said as an ERROR), or None
            self.said_problem = None
            self.pub = self.sub = self.sentinel = None
            self.release_timer = self.wall_timer(1.0, self._release_due)
            self.release_timer.cancel()
            self.discovery = self.wall_timer(DISCOVERY_PERIOD_S, self._discover)
            self.wall_timer(STATS_PERIOD_S, self._publish_stats)
            self.watch_types()
            self.get_logger().info(
                f'relaying {self.input} -> {self.output}, mode {self.mode}, delay '
                f'{self.params["delay"]:g} s, type {self.params["type"] or "(from the graph)"}')

    # -- parameters ---------------------------------------------------------
    def _refuse(self, reason):
        raise ParameterError(f'invalid parameters for node {self.get_name()!r}: {reason}')

    def _check_input(self, value):
        return self._topic_problem(value)

    def _check_output(self, value):
        problem = self._topic_problem(value)
        if problem is None and self.has_parameter('input_topic'):
            given = self.get_parameter('input_topic').value
            if self._absolute(value) == self._absolute(given):
                problem = (f'must differ from input_topic: {value!r} and {given!r} are both '
                           f'{self._absolute(value)}')
        return problem

    def _check_type(self, value):
        if not value:
            return None
        try:
            message_class(value)
        except ValueError as exc:
            return str(exc)
        return None

    @staticmethod
    def _topic_problem(value):
        if not value:
            return 'required: a topic name, got none'
        try:
            validate_topic_name(value)
        except InvalidTopicNameException as exc:
            return f'{value!r} is not a topic name: ' + ' '.join(str(exc).split())
        return None

    def _absolute(self, name):
        """``name`` expanded against the node's namespace (without remapping)."""
        if name.startswith('/'):
            return name
        fqn = self.get_fully_qualified_name()
        if name.startswith('~'):
            return fqn + name[1:]
        namespace = fqn.rsplit('/', 1)[0]
        return f'{namespace}/{name}'

    def _on_param(self, name, value):
        if name in self.live:
            self.live[name] = value
        if name == 'delay':
            self.delay_ns = int(round(value * NS))
            self.get_logger().info(f'delay {value:g} s from the next message on')
        return None

    def _check_delay_change(self, value):
        # Checked for runtime changes only.  In sim mode the lockstep answers one
        # message per message: a longer delay would send an older stamp again (its
        # reader refuses stamps going back), a shorter one a burst the loop takes a
        # step at a time, so the delay it applies would not be the one set.
        if getattr(self, 'mode', None) == 'sim':
            return ('delay: fixed in sim mode while the relay runs (the lockstep takes one '
                    'message per message; a change would repeat or skip stamps): start the '
                    'relay with the delay wanted')
        return None

    def _unfit(self, cls):
        """Why this relay cannot carry ``cls`` in its mode, or None."""
        if self.mode == 'sim' and not stamped(cls):
            return (f'{type_name(cls)} does not begin with a {HEADER}: sim mode releases by '
                    "the header's stamp (mode: wall holds any type from its arrival)")
        return None

    # -- finding the type and QoS, then subscribing --------------------------------
    def _discover(self):
        # Until it subscribes the relay follows the graph: a publisher of another type or
        # QoS that appears (discovery reaches it later) changes its mind, not the stream.
        infos = self.get_publishers_info_by_topic(self.input)
        cls, problem = self._type_of(infos)
        self._say_problem(problem)
        qos = None if cls is None else input_qos(
            [i for i in infos if i.topic_type == type_name(cls)], self.params['qos_depth'])
        if self.pub is not None and (cls is not self.msg_class or
                                     _policies(qos) != _policies(self.qos)):
            self._sentinels.remove(self.sentinel)
            self.destroy_publisher(self.sentinel)
            self.destroy_publisher(self.pub)
            self.pub = None
        if cls is None:
            return
        if self.pub is None:
            self.msg_class, self.qos = cls, qos
            self.pub = self.create_publisher(cls, self.output, qos)
            # The typed nodes' readers tell a killed publisher from a live one by this.
            self.sentinel = self.create_publisher(Empty, topics.sentinel(self.pub.topic_name),
                                                  topics.SENTINEL_QOS)
            self._sentinels.append(self.sentinel)
        if self.pub.get_subscription_count() == 0:
            return
        # One publisher feeds the stream: a second one (a forged odometry stamped 0
        # would restart the stream with its pose as the pre-history) stops it instead.
        self.sub = self.subscribe(self.msg_class, self.input, self._on_input, self.qos,
                                  sole_source=True, raw=True)
        self.discovery.cancel()
        self.destroy_timer(self.discovery)
        self.get_logger().info(
            f'relaying {type_name(self.msg_class)} from {self.input} to {self.output} '
            f'({self.qos.reliability.name.lower()}, {self.qos.durability.name.lower()}, '
            f'depth {self.qos.depth})')

    def _type_of(self, infos):
        """``(message class, None)`` to relay, or ``(None, why not yet)`` (None: just waiting)."""
        if self.given is not None:
            own = type_name(self.given)
            if any(i.topic_type == own for i in infos):
                return self.given, None
            others = sorted({i.topic_type for i in infos})
            return None, (f'{self.input} has publishers of {", ".join(others)} only, not of '
                          f'{own}: waiting for one') if others else None
        types = {}
        for i in infos:
            types.setdefault(i.topic_type, []).append(node_name(i))
        if not types:
            return None, None
        if len(types) > 1:
            named = '; '.join(f'{t} (from {", ".join(sorted(set(n)))})'
                              for t, n in sorted(types.items()))
            return None, (f'{self.input} has publishers of {len(types)} types: {named}; '
                          'relaying nothing until it has one (or set the parameter type)')
        (found,) = types
        try:
            cls = message_class(found)
        except ValueError as exc:
            return None, f'the publishers of {self.input} publish a type not relayable here: {exc}'
        problem = self._unfit(cls)
        return (None, problem) if problem else (cls, None)

    def _say_problem(self, problem):
        self.problem = problem
        if problem is not None and problem != self.said_problem:
            self.get_logger().error(problem)
            self.diagnose('ERROR', problem)
        elif problem is None and self.said_problem is not None:
            self.get_logger().info(f'{self.input}: resolved ({self.said_problem[:60]}...)')
        self.said_problem = problem

    # -- the data ---------------------------------------------------------------
    def _on_input(self, data):
        if not self.sole_source(self.sub):
            return   # counted, and every publisher named, by sole_source
        self.stats['received'] += 1
        if self.mode == 'sim':
            self._sim_input(data)
            return
        live = self.live
        if live['drop_rate'] > 0 and self.rng.random() < live['drop_rate']:
            self.stats['dropped'] += 1
            return
        if not self._room(held_size(data)):
            return
        hold = self.delay_ns
        draw = _DRAWS.get(live['jitter'])
        if draw is not None and live['jitter_scale'] > 0:
            hold += int(round(float(draw(self.rng, live['jitter_scale'])) * NS))
        self.sequence += 1
        due = steady_ns() + hold
        heapq.heappush(self.queue, (due, self.sequence, data))
        self.held_bytes += held_size(data)
        if hold <= 0:
            self._release_due()
        elif self.next_due is None or due < self.next_due:
            self._schedule()

    def _room(self, size) -> bool:
        """Tell whether ``size`` more bytes may be held; if not, drop the message (a WARN)."""
        limit = self.max_bytes
        while self.kept and self.held_bytes + size > limit:
            # Released messages kept for a grown delay go first, the oldest first.
            self.held_bytes -= held_size(self.kept.popleft()[1])
        if self.held_bytes + size <= limit:
            return True
        self.stats['overflowed'] += 1
        held = len(self.queue) + len(self.waiting) + len(self.kept)
        self.reject('buffer', f'a message of {size} bytes does not fit beside the {held} held '
                              f'({self.held_bytes} bytes) in max_buffer_bytes = '
                              f'{self.max_bytes}: dropped')
        return False

    def _release_due(self):
        now = steady_ns()
        while self.queue and self.queue[0][0] <= now:
            data = heapq.heappop(self.queue)[2]
            self.held_bytes -= held_size(data)
            self.pub.publish(data)
            self.stats['released'] += 1
        self.next_due = None
        self._schedule()

    def _schedule(self):
        """Set the one-shot release timer to the earliest due message (or stop it)."""
        if not self.queue:
            self.release_timer.cancel()
            self.next_due = None
            return
        self.next_due = self.queue[0][0]
        self.release_timer.timer_period_ns = max(self.next_due - steady_ns(), 1000)
        self.release_timer.reset()

    def _sim_input(self, data):
        try:
            stamp = header_stamp_ns(data)
        except MessageError as exc:
            self.reject('input', str(exc))
            return
        if self.first is not None:
            first_stamp = self.first[0]
            if stamp <= first_stamp:
                self._restart(stamp)
            elif stamp <= self.last_stamp:
                what = 'repeats' if stamp == self.last_stamp else 'is before'
                self.reject('input', f'stamp {stamp / NS:.9f} s {what} the previous one '
                                     f'({self.last_stamp / NS:.9f} s): sim mode needs rising '
                                     'stamps')
                return
            elif stamp - self.last_stamp > self.max_jump_ns:
                self.reject('input', f'stamp {stamp / NS:.9f} s jumps more than max_stamp_jump '
                                     f'= {self.params["max_stamp_jump"]:g} s past the previous '
                                     f'one ({self.last_stamp / NS:.9f} s)')
                return
        self._forget(stamp)
        if self._room(held_size(data)):
            entry = (stamp, data)
            if self.first is None:
                self.first = entry
            self.last_stamp = stamp
            self.waiting.append(entry)
            self.held_bytes += held_size(data)
        elif self.first is None:
            return
        # Dropped for room or not, the input is answered: a lockstep peer waits for it.
        due = stamp - self.delay_ns
        released = 0
        while self.waiting and self.waiting[0][0] <= due:
            entry = self.waiting.popleft()
            self.pub.publish(entry[1])
            self.kept.append(entry)
            released += 1
        self.stats['released'] += released
        if released:
            return
        # Nothing is delay old yet: the newest message that is (after a delay grew),
        # else the pre-history, phi = the first message.
        again = next((e for e in reversed(self.kept) if e[0] <= due), None)
        self.stats['prehistory' if again is None else 'repeats'] += 1
        self.stats['released'] += 1
        self.pub.publish(self.first[1] if again is None else again[1])

    def _forget(self, stamp):
        """Let go of released messages older than max_delay before ``stamp`` (the newest stays)."""
        horizon = stamp - self.max_delay_ns
        while len(self.kept) > 1 and self.kept[1][0] <= horizon:
            self.held_bytes -= held_size(self.kept.popleft()[1])

    def _restart(self, stamp):
        self.stats['restarts'] += 1
        self.get_logger().warning(
            f'stamp {stamp / NS:.9f} s is at or before the first one '
            f'({self.first[0] / NS:.9f} s): a new stream (its publisher restarted?); '
            f'{len(self.waiting)} held messages let go, a new pre-history')
        self.waiting.clear()
        self.kept.clear()
        self.held_bytes = 0
        self.first = self.last_stamp = None

    # -- reporting ----------------------------------------------------------------
    def counts(self) -> dict:
        """Count what the relay has done so far (also on /diagnostics)."""
        out = dict(self.stats)
        out['rejected'] = self.rejected.get('input', 0)
        out['foreign_publishers'] = self.rejected.get('foreign publisher', 0)
        out['internal_errors'] = self.internal_errors
        out['held'] = len(self.queue) + len(self.waiting)
        out['held_bytes'] = self.held_bytes
        return out

    def _publish_stats(self):
        values = dict(self.counts(), input=self.input, output=self.output, mode=self.mode,
                      subscribers=self.pub.get_subscription_count() if self.pub else 0,
                      delay=self.params['delay'],
                      type=type_name(self.msg_class) if self.msg_class else '')
        if self.problem is not None:
            self.diagnose('ERROR', self.problem, **values)
        elif self.sub is None:
            self.diagnose('OK', f'waiting for a publisher on {self.input} and a subscriber on '
                                f'{self.output}', **values)
        else:
            self.diagnose('OK', f'relaying {self.input} -> {self.output}', **values)

    def close(self):
        """Say the final counts (run_node calls this before the node is destroyed)."""
        counts = self.counts()
        self.get_logger().info('stopped: ' + ', '.join(f'{k} {v}' for k, v in counts.items()))


def main(args=None):
    return run_node(TopicRelay, args)


if __name__ == '__main__':
    raise SystemExit(main())
