"""What every delaystab node shares: run events, diagnostics, wall clock, main()."""
from __future__ import annotations

from collections import deque
import contextlib
import gc
import os
import re
import signal
import sys
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, String

from . import topics
from .conversions import decode_joint_state, MessageError, NS
from .events import event_msg, parse_event

LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR, 'STALE': DiagnosticStatus.STALE}

SPIN_POLL_S = 0.1   # run_node: longest wait before a Ctrl-C/SIGTERM is acted on
MAX_REASON = 500    # characters of a reason in a log line or a diagnostic
# After an extra publisher leaves, what it sent may still wait in this node's queue
# (taken after the count has dropped): nothing on the topic is used for this long.
QUARANTINE_NS = 500_000_000
_DIGITS = re.compile(r'[0-9a-f]{16}|[-+0-9.e]+')


@contextlib.contextmanager
def destroyed_on_error(node):
    """
    Destroy ``node`` if the block building it raises, then re-raise.

    A node that refuses its parameters half-way through ``__init__`` would
    otherwise keep its publishers on the domain for as long as anything
    references it (a traceback does), after its context is shut down and its
    domain id handed to the next graph: a ghost second publisher there.
    """
    try:
        yield node
    except Exception:
        # (Not BaseException: reading a node's specs stops its __init__ with one.)
        node.destroy_node()
        raise


def steady_ns() -> int:
    return time.monotonic_ns()


# glibc gives a large freed buffer back to the kernel (an mmap above its mmap
# threshold, or the heap top above its trim threshold), so the next one of the
# same size page-faults its way in again: a 240 kB message of a 10,000-member
# ensemble, built or deserialized at every step, then costs ~6x its copy.
# Raised thresholds keep such buffers on the heap, reused from step to step.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
LARGE_BUFFER_BYTES = 32 << 20   # glibc's largest mmap threshold on 64-bit


def keep_large_buffers() -> bool:
    """
    Raise glibc's mmap and trim thresholds for this (whole) process.

    Returns False where that is not glibc or a value was refused.  Freed
    buffers are reused by later allocations; the kernel only gets free heap
    back once more than ``2 * LARGE_BUFFER_BYTES`` of it sits at the top.
    """
    import ctypes
    import platform
    if platform.system() != 'Linux' or platform.libc_ver()[0] != 'glibc':
        return False
    try:
        libc = ctypes.CDLL(None)
        mmap_ok = libc.mallopt(_M_MMAP_THRESHOLD, LARGE_BUFFER_BYTES)
        trim_ok = libc.mallopt(_M_TRIM_THRESHOLD, 2 * LARGE_BUFFER_BYTES)
        return bool(mmap_ok and trim_ok)
    except (OSError, AttributeError):
        return False


class GraphMember:
    """
    Mixin for the graph's nodes: events, diagnostics, progress, guarded callbacks.

    Everything a node takes from the wire is untrusted: callbacks are wrapped
    by :meth:`subscribe` and :meth:`wall_timer` so that no exception escapes
    one (it is logged, counted and said on /diagnostics as an internal error),
    and a data topic the loop feeds from one publisher is refused while it has
    more (:meth:`sole_source`).
    """

    def _init_member(self):
        self.events_pub = self.create_publisher(String, topics.RUN_EVENT, topics.EVENT_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              topics.DIAGNOSTICS_QOS)
        self.rejected = {}      # reason kind -> count, reported in diagnostics and summaries
        self._said = {}         # reason kind -> steady ns it was last logged
        self._crowded = {}      # topic -> text naming its publishers, while it has too many
        self._cleared = {}      # topic -> when it last came back to one publisher
        self._dead = {}         # topic -> matched publishers whose liveliness lapsed
        self._topics = {}       # subscription -> its resolved topic name
        self._sentinels = []    # liveliness sentinels of this node's data publishers
        self.internal_errors = 0

    def publish_event(self, **fields):
        fields.setdefault('node', self.get_name())
        self.events_pub.publish(event_msg(**fields))

    def diagnose(self, level: str, message: str, **values):
        status = DiagnosticStatus(level=LEVELS[level], name=f'delaystab/{self.get_name()}',
                                  message=message[:MAX_REASON], hardware_id='delaystab')
        status.values = [KeyValue(key=str(k), value=str(v)[:MAX_REASON])
                         for k, v in values.items()]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)

    def read_event(self, msg):
        """Return the run event in ``msg``, or None (rejected with its reason) if malformed."""
        try:
            return parse_event(msg)
        except MessageError as exc:
            self.reject('run event', str(exc))
            return None

    def reject(self, kind: str, reason: str):
        """
        Count bad input; log it and say it on /diagnostics; never use it.

        Logged and said once a second per kind, so a flood of bad messages cannot
        flood the log.
        """
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        now = steady_ns()
        # Each kind of reason once a second: the same reason with other numbers is one.
        said = (kind, _DIGITS.sub('#', reason[:80]))
        if now - self._said.get(said, -NS) < NS:
            return
        if len(self._said) > 1000:
            self._said.clear()
        self._said[said] = now
        text = f'rejected {kind}: {reason}'[:MAX_REASON]
        self.get_logger().warning(f'{text} ({self.rejected[kind]} so far)')
        self.diagnose('WARN', text, count=self.rejected[kind])

    def serve(self, srv_type, name, callback):
        """
        Create a service (``create_service``) whose callback never raises.

        A failure is a refused request (success false, the reason), not an
        exception in the executor.
        """
        def refused(args, text):
            response = args[1]
            response.success, response.message = False, text
            return response
        return self.create_service(srv_type, name, self.guarded(callback, refused))

    def subscribe(self, msg_type, topic, callback, qos, sole_source=False, **kwargs):
        """
        ``create_subscription`` with :meth:`guarded` around the callback.

        ``sole_source``: the node takes this topic of the loop from one publisher
        only (:meth:`sole_source`), so it also follows how many of the topic's
        publishers are alive, by the liveliness of their sentinels (ros.topics).
        """
        sub = self.create_subscription(msg_type, topic, self.guarded(callback), qos, **kwargs)
        resolved = sub.topic_name
        self._topics[sub] = resolved   # sub.topic_name is a pybind call: once per sub
        if sole_source:
            self.create_subscription(
                Empty, topics.sentinel(resolved), lambda msg: None, topics.SENTINEL_QOS,
                event_callbacks=SubscriptionEventCallbacks(
                    liveliness=self.guarded(
                        lambda e: self._dead.__setitem__(resolved, e.not_alive_count))))
        return sub

    def subscribe_joint_states(self, topic, callback, qos, what, sole_source=False):
        """
        Subscribe to a JointState topic of the loop raw, handing ``callback`` a JointStateView.

        Read in place from the CDR bytes (ros.conversions.decode_joint_state):
        no message object per step.  Bytes that are not a JointState are
        refused as ``what``.
        """
        def on_bytes(data):
            try:
                msg = decode_joint_state(data)
            except MessageError as exc:
                self.reject(what, str(exc))
                return
            callback(msg)
        on_bytes.__name__ = getattr(callback, '__name__', 'callback')
        return self.subscribe(JointState, topic, on_bytes, qos, sole_source=sole_source,
                              raw=True)

    def data_publisher(self, msg_type, topic):
        """Create a publisher on a topic of the loop (DATA_QOS) with its liveliness sentinel."""
        pub = self.create_publisher(msg_type, topic, topics.DATA_QOS)
        self._sentinels.append(self.create_publisher(Empty, topics.sentinel(pub.topic_name),
                                                     topics.SENTINEL_QOS))
        return pub

    def guarded(self, callback, on_error=None):
        """
        Wrap ``callback`` so that it never raises.

        An exception is a bug or an input nobody checked, and must not stop the
        node (the record would stop with it).  ``on_error(args, text)`` gives what
        to return instead (a service's response).
        """
        def run(*args):
            try:
                return callback(*args)
            except Exception as exc:  # noqa: BLE001 - the last line of defence
                self.internal_errors += 1
                where = getattr(callback, '__name__', 'callback')
                text = f'internal error in {where}: {type(exc).__name__}: {exc}'[:MAX_REASON]
                self.rejected['internal error'] = self.rejected.get('internal error', 0) + 1
                self.get_logger().error(text)
                try:
                    self.diagnose('ERROR', text, count=self.internal_errors)
                except Exception:  # noqa: BLE001 - a context shutting down
                    pass
                return None if on_error is None else on_error(args, text)
        run.__name__ = getattr(callback, '__name__', 'callback')
        return run

    def live_publishers(self, sub) -> int:
        """Count the publishers of ``sub``'s topic that are alive (as sole_source counts)."""
        # Matched minus lapsed: a killed publisher stays matched until DDS drops its
        # participant (~20 s), but its sentinel's liveliness lapses within a second.
        return sub.get_publisher_count() - self._dead.get(self._topics[sub], 0)

    def sole_source(self, sub, exempt=False) -> bool:
        """
        Tell whether ``sub``'s topic has at most one matched publisher (True while so).

        The loop feeds every data topic from one node (the plant, the relay,
        the controller).  A second publisher of the same type is a second
        graph, a second plant, or someone writing into the loop: its messages
        can carry the run's own tags (copied off the wire), so while it is
        there nothing on the topic is used, an ERROR names every publisher,
        and the sim-mode loop waits; it goes on when the topic is back to one,
        QUARANTINE_NS later (messages the extra one sent may still be queued here).

        The count is DDS's matched publishers: a publisher that writes within the
        moment of its discovery can have a message taken before the count shows it
        (rclpy's EventsExecutor gives no publisher identity with a message).

        ``exempt``: the caller knows this message is its own loop peer's (the robot
        plant tells its controller by DDS sequence numbers): the topic's state is
        followed and said as always, but the message is used and not counted.
        """
        topic = self._topics[sub]
        alive = self.live_publishers(sub)
        if alive <= 1:
            if self._crowded and topic in self._crowded:
                del self._crowded[topic]
                self._cleared[topic] = steady_ns()
                self.get_logger().info(f'{topic} has one publisher again')
                self.diagnose('OK', f'{topic} has one publisher again')
            if self._cleared and topic in self._cleared:
                if steady_ns() - self._cleared[topic] < QUARANTINE_NS:
                    if exempt:
                        return True
                    self.rejected['quarantine'] = self.rejected.get('quarantine', 0) + 1
                    return False
                del self._cleared[topic]
            return True
        if not exempt:
            self.rejected['foreign publisher'] = self.rejected.get('foreign publisher', 0) + 1
        said = self._crowded.get(topic)
        # A publisher seen before its node's name is said again once the name is known
        # (graph queries cost: at most every half second while the topic is crowded).
        if said is None or (UNKNOWN_NODE in said[0] and steady_ns() - said[1] > NS // 2):
            names = publisher_names(self, topic, sub.msg_type)
            text = (f'{topic} has {alive} live publishers (of '
                    f'{", ".join(names)}); the loop has one: nothing on it is used until the '
                    'extra one is gone (a second graph needs its own ROS_DOMAIN_ID)')
            if said is None or text != said[0]:
                self.get_logger().error(text)
                self.diagnose('ERROR', text, topic=topic)
            self._crowded[topic] = (text, steady_ns())
        return exempt

    def watch_types(self, period_s: float = 1.0):
        """
        Report publishers of another message type on the topics this node reads.

        DDS never delivers such messages (the types do not match), so without
        this check a foreign publisher would be a silent no-op.
        """
        self._foreign_seen = set()
        self.wall_timer(period_s, self._check_types)

    def _check_types(self):
        for sub in self.subscriptions:
            expected = type_name(sub.msg_type)
            for info in self.get_publishers_info_by_topic(sub.topic_name):
                key = (sub.topic_name, info.node_namespace, info.node_name, info.topic_type)
                if info.topic_type != expected and key not in self._foreign_seen:
                    self._foreign_seen.add(key)
                    self.reject('foreign publisher',
                                f'{info.node_namespace.rstrip("/")}/{info.node_name} publishes '
                                f'{info.topic_type} on {sub.topic_name}, which carries {expected}')

    def wall_timer(self, period_s: float, callback):
        # Steady time: with use_sim_time a default timer would follow /clock,
        # which only moves when the plant steps, so a watchdog would never fire.
        # A clock of its own: EventsExecutor warns (on stdout) when many timers share one.
        return self.create_timer(period_s, self.guarded(callback),
                                 clock=Clock(clock_type=ClockType.STEADY_TIME))

    def uses_sim_time(self) -> bool:
        return clock_name(self) == 'sim'


UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'   # rmw's name of a node whose name has not arrived yet


def node_name(info) -> str:
    """Return ``/ns/name`` of a graph endpoint's node."""
    return f'{info.node_namespace.rstrip("/")}/{info.node_name}'


def publisher_names(node, topic, msg_type=None):
    """``/ns/name`` of every publisher on ``topic`` (of ``msg_type`` only, if given)."""
    wanted = None if msg_type is None else type_name(msg_type)
    return [node_name(i) for i in node.get_publishers_info_by_topic(topic)
            if wanted is None or i.topic_type == wanted]


def type_name(msg_type) -> str:
    """``sensor_msgs.msg.JointState`` -> ``'sensor_msgs/msg/JointState'`` (ROS's spelling)."""
    module = msg_type.__module__.split('.')
    return f'{module[0]}/{module[1]}/{msg_type.__name__}'


def run_node(node_class, args=None):
    """
    Spin one node as the main() body for ``ros2 run``; shut down cleanly on Ctrl-C/SIGTERM.

    rclpy's own SIGINT handler would shut the context down before the node
    could finish its record, and a KeyboardInterrupt raised from a handler
    lands at an arbitrary bytecode (a row written but not counted, or inside
    rclpy's C++ take).  So the signals only set a flag; the spin loop checks
    it between callbacks (at most SPIN_POLL_S later), and ``close()`` runs on
    a live context with every callback run to its end.

    The executor is rclpy's EventsExecutor (several times cheaper per message
    than SingleThreadedExecutor here; wall mode needs the headroom), or the
    one named by the environment variable DELAYSTAB_EXECUTOR (events|single).
    """
    from rclpy.exceptions import ParameterException
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    from .parameters import use_command_line
    from .params_file import command_line_entries, ParamsFileError

    argv = list(args if args is not None else sys.argv)
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else node_class.__name__
    # Read the params files and -p rules as rcl will, first: a bad one is
    # refused with its line and reason (rcl only says it could not parse it),
    # and ParameterSet learns which overrides came from a /** entry.
    try:
        use_command_line(command_line_entries(argv))
    except ParamsFileError as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        return 2
    stopping = []

    def stop(signum, frame):
        stopping.append(signum)

    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as exc:
        print(f'{prog}: rcl refused the arguments: ' + ' '.join(str(exc).split()),
              file=sys.stderr)
        return 2
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    code = 0
    try:
        node = node_class()
        # Everything built so far (modules, rclpy, numpy) lives for the whole run:
        # keep it out of the collector, whose full passes over it stall a 1 kHz loop
        # for tens of milliseconds.
        gc.collect()
        gc.freeze()
        keep_large_buffers()
        executor = make_executor(os.environ.get('DELAYSTAB_EXECUTOR', 'events'),
                                 node.context)
        executor.add_node(node)
        never = Future()
        while not stopping and rclpy.ok():
            executor.spin_until_future_complete(never, timeout_sec=SPIN_POLL_S)
    except ExternalShutdownException:
        pass
    except (ValueError, ParameterException) as exc:  # invalid parameters: one line, exit 2
        print(f'{prog}: ' + ' '.join(str(exc).split()), file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code


EXECUTORS = ('events', 'single')


def make_executor(kind, context):
    """Make rclpy's EventsExecutor (``'events'``) or SingleThreadedExecutor (``'single'``)."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    raise ValueError(f'executor must be one of {EXECUTORS}, got {kind!r}')


class EarlyBuffer:
    """
    Messages that came before their run began, held until it does.

    Topics are not ordered with each other, so a run's first messages can
    overtake its start event.  Anyone can also send messages tagged for a run
    that never comes, so what is held is bounded in count, in bytes and in
    age: past ``max_age_s`` a message is dropped (its run would have started
    by then), and to make room for a new one the oldest go first (a flood of
    made-up tags then pushes out its own messages, not the real run's next
    ones).  Each entry is ``(key, item)``; the caller says what a message
    weighs.  ``dropped`` counts what was let go.
    """

    def __init__(self, max_count, max_bytes, max_age_s=5.0):
        self.max_count, self.max_bytes = int(max_count), int(max_bytes)
        self.max_age_ns = int(max_age_s * NS)
        self.entries = deque()     # (steady ns, key, item, bytes)
        self.counts = {}           # key -> entries held (a key not here costs no scan)
        self.bytes = 0
        self.dropped = 0

    def __len__(self):
        return len(self.entries)

    def hold(self, key, item, size) -> Optional[str]:
        """
        Keep ``item``; return a reason if that let something go, else None.

        What goes may be ``item`` itself, if it alone is larger than the whole budget.
        """
        now = steady_ns()
        before = self.dropped
        self.expire(now)
        aged = self.dropped - before
        if size > self.max_bytes:
            self.dropped += 1
            return (f'a message of {size} bytes for run {getattr(key, "run", key)} is larger '
                    f'than the {self.max_bytes} bytes held for runs not (yet) started: dropped')
        while self.entries and (len(self.entries) >= self.max_count or
                                self.bytes + size > self.max_bytes):
            self._drop_oldest()
        self.entries.append((now, key, item, size))
        self.counts[key] = self.counts.get(key, 0) + 1
        self.bytes += size
        full = self.dropped - before - aged
        if full:
            return (f'{full} message(s) of runs not (yet) started dropped to make room '
                    f'({len(self.entries)} held, {self.bytes} bytes)')
        return None

    def expire(self, now=None):
        """Let go of what has been held longer than ``max_age_s``."""
        limit = (steady_ns() if now is None else now) - self.max_age_ns
        while self.entries and self.entries[0][0] < limit:
            self._drop_oldest()

    def _drop_oldest(self):
        _, key, _, size = self.entries.popleft()
        self._uncount(key)
        self.bytes -= size
        self.dropped += 1

    def _uncount(self, key):
        left = self.counts[key] - 1
        if left:
            self.counts[key] = left
        else:
            del self.counts[key]

    def take(self, key) -> list:
        """Take the items held for ``key`` (not too old), in arrival order; no longer held."""
        self.expire()
        if key not in self.counts:
            return []
        mine, rest = [], deque()
        for entry in self.entries:
            (mine if entry[1] == key else rest).append(entry)
        self.entries = rest
        del self.counts[key]
        self.bytes -= sum(e[3] for e in mine)
        return [e[2] for e in mine]

    def has(self, key, test=lambda item: True) -> bool:
        """Tell whether anything (not too old) held for ``key`` passes ``test``."""
        self.expire()
        return key in self.counts and any(e[1] == key and test(e[2]) for e in self.entries)


class Announcements(dict):
    """
    Start events not yet confirmed by a state of their run (RunKey -> event).

    The newest ``limit`` of them (a real start is confirmed by its first state within
    milliseconds; only a flood of made-up ones within those could push it out).
    """

    def __init__(self, limit=8):
        super().__init__()
        self.limit = limit

    def announce(self, key, event):
        self.pop(key, None)
        self[key] = event
        while len(self) > self.limit:
            self.pop(next(iter(self)))


def clock_name(node) -> str:
    """Name the clock a node's ROS time follows: 'sim' (/clock) or 'system'."""
    return 'sim' if node.get_parameter('use_sim_time').value else 'system'
