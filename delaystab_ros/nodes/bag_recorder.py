"""
bag_recorder: writes every run as a rosbag2 bag (MCAP storage) that ROS tools open.

One bag folder per run, ``out_dir/run<id>_bag/`` (``metadata.yaml`` and
``run<id>_bag.mcap``), written with the ``rosbags`` library in rosbag2
format version 8 (Jazzy), so ``ros2 bag info``/``ros2 bag play`` and
Foxglove open it.  Messages are taken raw (the CDR bytes rclpy received,
which is what rosbag2 stores) and written as they arrive; the MCAP writer
holds at most one chunk (1 MiB) in memory.  Each topic is recorded with its
ROS type name and the Jazzy message definition and type hash (rosbags'
``Stores.ROS2_JAZZY`` typestore), and with the QoS the graph publishes it
with (``ros/topics.py``) as the offered profile, so ``ros2 bag play``
replays ``run_event`` transient-local.

Which run a message belongs to: data topics carry the run tag in
``header.frame_id``, run events carry ``run``; ``/clock`` and
``/diagnostics`` have none and go to the bag open when they arrive (between
two runs the last few ``/clock`` ticks are kept for the next run's bag, since
one can overtake its start event; diagnostics between runs belong to no
run and are not recorded).  A run's
bag is created on the run's start event, as soon as the run has data (a late
joiner that receives the transient-local history of old runs' events creates
no empty bags for them, and never overwrites their bags); messages that
overtake their run's start event are held (at most ``MAX_EARLY``), as the
monitor does.  The bag is closed when the run's end event has arrived and
the state stamped with the end event's ``t`` has too (the plant publishes
everything of a run before that state), after taking whatever has already
been delivered on the other topics; on a new run's start event (status
``superseded``); and on shutdown (``close()``, also called by
``destroy_node``; status ``interrupted`` unless the run was complete).  The
status is in the bag's ``custom_data`` (``delaystab.status``).

Log time: the receive time on the node's clock, i.e. sim time when the node
runs with ``use_sim_time`` (the plant's ``/clock``, throttled to 1 kHz of
wall time, so several messages share a log time) and system time otherwise.
Header stamps are not used: ``/clock``, the run events and the pre-history
states (negative stamps) have none that fits, and a log time must be one
clock.  Log times are made non-decreasing within a bag (a message never gets
an earlier log time than the one written before it); the exact sample time
of every state is its header stamp, which ``delaystab_ros.record.bag`` reads.
"""
from __future__ import annotations

from collections import deque
import os
import shutil
import struct

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..ros import topics
from ..ros.common import (Announcements, destroyed_on_error, EarlyBuffer, GraphMember, run_node,
                          steady_ns, type_name)
from ..ros.conversions import MessageError, NS, parse_tag, RunKey, time_to_ns
from ..ros.events import parse_event, progress_msg
from ..ros.parameters import ParameterSet, Spec

CLOCK = '/clock'
MAX_EARLY = 10_000        # messages held for a run whose start event has not arrived
MAX_PENDING = 10_000      # messages of a started run held until its bag opens
MAX_IDLE_CLOCK = 10       # /clock ticks held between runs (one can overtake a start event)
MAX_DRAIN = 1_000_000     # messages taken in one drain (a live graph never stops)
LOST_NS = 2_000_000_000   # a run whose states stopped this long gives way to a new one
SIM_END_GRACE_NS = int(topics.SIM_END_GRACE_S * NS)   # (topics.SIM_END_GRACE_S: why)

# topic -> (message class, QoS the recorder subscribes with, QoS the graph offers)
_CLOCK_OFFERED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                            reliability=ReliabilityPolicy.RELIABLE)
_CLOCK_SUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.BEST_EFFORT)
TOPICS = {
    topics.STATE: (JointState, topics.DATA_QOS, topics.DATA_QOS),
    topics.DELAYED_STATE: (JointState, topics.DATA_QOS, topics.DATA_QOS),
    topics.CONTROL: (JointState, topics.DATA_QOS, topics.DATA_QOS),
    topics.DELAYED_CONTROL: (JointState, topics.DATA_QOS, topics.DATA_QOS),
    topics.APPLIED: (JointState, topics.DATA_QOS, topics.DATA_QOS),
    topics.RUN_EVENT: (String, topics.EVENT_QOS, topics.EVENT_QOS),
    CLOCK: (Clock, _CLOCK_SUB, _CLOCK_OFFERED),
    topics.DIAGNOSTICS: (DiagnosticArray, topics.DIAGNOSTICS_QOS, topics.DIAGNOSTICS_QOS),
}
DEFAULT_TOPICS = list(TOPICS)
TAGGED = {t for t, (cls, _, _) in TOPICS.items() if cls is JointState}


def header_of(raw: bytes, msg_class=JointState):
    """
    ``(stamp_ns, frame_id)`` of a serialized message that starts with a std_msgs/Header.

    Plain CDR (the encapsulation rmw uses in Jazzy) is read in place, without
    deserializing the arrays behind the header; any other encapsulation is
    deserialized.
    """
    if len(raw) >= 16 and raw[0] == 0 and raw[1] in (0, 1):
        order = '<' if raw[1] == 1 else '>'
        sec, nanosec, size = struct.unpack_from(order + 'iII', raw, 4)
        if 1 <= size <= len(raw) - 16:
            frame_id = raw[16:16 + size - 1].decode('utf-8', errors='replace')
            return sec * NS + nanosec, frame_id
    msg = deserialize_message(raw, msg_class)
    return time_to_ns(msg.header.stamp), msg.header.frame_id


def position_count(raw: bytes) -> int:
    """
    Return ``len(position)`` of a serialized JointState, read in place where it is plain CDR.

    A block's samples (ros.conversions, "block") are counted without
    deserializing them.
    """
    if len(raw) >= 16 and raw[0] == 0 and raw[1] in (0, 1):
        order = '<' if raw[1] == 1 else '>'
        try:
            # CDR offsets count from after the 4-byte encapsulation header.
            at = 16 + struct.unpack_from(order + 'I', raw, 12)[0]
            at = 4 + (at - 4 + 3) // 4 * 4
            names, = struct.unpack_from(order + 'I', raw, at)
            at += 4
            for _ in range(min(names, len(raw))):
                size, = struct.unpack_from(order + 'I', raw, at)
                at = 4 + (at + 4 + size - 4 + 3) // 4 * 4
            count, = struct.unpack_from(order + 'I', raw, at)
        except struct.error:
            count = None
        if count is not None:
            if 8 * count > len(raw) - at - 4:
                raise ValueError(f'position claims {count} values in a {len(raw)}-byte message')
            return count
    return len(deserialize_message(raw, JointState).position)


def _to_rosbags_qos(profile: QoSProfile) -> Qos:
    def span(duration):
        sec, nsec = divmod(int(duration.nanoseconds), NS)
        return QosTime(sec, nsec)
    return Qos(history=QosHistory(profile.history.value), depth=int(profile.depth),
               reliability=QosReliability(profile.reliability.value),
               durability=QosDurability(profile.durability.value),
               deadline=span(profile.deadline), lifespan=span(profile.lifespan),
               liveliness=QosLiveliness(profile.liveliness.value),
               liveliness_lease_duration=span(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def connection_specs(topic_names):
    """
    ``{topic: (type name, Jazzy msgdef, RIHS01 hash, [offered Qos])}`` for the Writer.

    Loading the typestore takes a few hundred ms: done once, when the node
    starts, never in a callback (the plant re-offers a state whose answer is
    250 ms late).
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    specs = {}
    for name in topic_names:
        cls, _, offered = TOPICS[name]
        msgtype = type_name(cls)
        msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
        specs[name] = (msgtype, msgdef, store.hash_rihs01(msgtype), [_to_rosbags_qos(offered)])
    return specs


class RunBag:
    """One run's bag: a rosbags rosbag2 Writer (version 8, MCAP) written message by message."""

    def __init__(self, path, run_id, specs):
        self.path = path
        self.run = run_id
        self.writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.connections = {}
        for name, (msgtype, msgdef, rihs01, qos) in specs.items():
            self.connections[name] = self.writer.add_connection(
                name, msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=qos)
        self.last_ns = None
        self.count = 0

    def write(self, topic, raw, recv_ns):
        # rosbag2 log times are unsigned and, here, never go back within a bag.
        ns = max(int(recv_ns), 0)
        if self.last_ns is not None and ns < self.last_ns:
            ns = self.last_ns
        self.writer.write(self.connections[topic], ns, raw)
        self.last_ns = ns
        self.count += 1

    def close(self, status, **custom):
        self.writer.set_custom_data('delaystab.run', str(self.run))
        self.writer.set_custom_data('delaystab.status', status)
        self.writer.set_custom_data('delaystab.log_time', 'receive time on the recorder clock')
        for key, value in custom.items():
            self.writer.set_custom_data(f'delaystab.{key}', str(value))
        self.writer.close()

    def abort(self):
        self.writer.abort()


class BagRecorder(GraphMember, Node):
    """The bag_recorder node; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('bag_recorder', **kwargs)
        self._closed = True   # until the bag state below exists, destroy_node has nothing to close
        with destroyed_on_error(self):
            self._init_member()
            self.params = ParameterSet(self, [
                Spec('out_dir', 'string', 'results/bags',
                     'folder the bags go to, one run<id>_bag/ per run', read_only=True),
                Spec('topics', 'string_array', DEFAULT_TOPICS,
                     'topics to record (a subset of the graph topics)', read_only=True,
                     check=_check_topics),
                Spec('storage', 'string', 'mcap', 'rosbag2 storage plugin (MCAP only)',
                     choices=('mcap',), read_only=True),
                Spec('max_early_bytes', 'integer', 64 << 20,
                     'most bytes of messages held for a run not (yet) started (more are dropped '
                     'with a WARN)', range=(0, 1 << 36), read_only=True),
            ])
            self.topic_names = list(dict.fromkeys(self.params['topics']))
            self.out_dir = self.params['out_dir']
            self.specs = connection_specs(self.topic_names)
            self.subs = []
            for name in self.topic_names:
                cls, qos, _ = TOPICS[name]
                self.subs.append(self.subscribe(cls, name, self._callback(name), qos, raw=True))
            self.watch_types()
            self.run = None             # start event of the latest run
            self.key = None             # its RunKey
            self.announced = Announcements()  # RunKey -> (start event, raw, recv_ns), unconfirmed
            self.taken = None           # (RunKey, step) of the latest state taken off the wire
            self.state_seen_ns = 0      # steady ns of the current run's latest state
            self.paused = False         # the plant said it waits for an observer
            self.next_step = 0          # the state step the bag expects next
            self.gaps = []              # [first, last] state steps the bag never got
            self.progress_pub = self.create_publisher(String, topics.PROGRESS, topics.PROGRESS_QOS)
            self.end_seen_ns = None     # steady ns the current run's end event came
            self.wall_timer(0.25, self._watch)
            self.end = None             # its end event, once seen
            self.h = 0.0
            self.t0_ns = 0
            self.last_state_ns = None   # stamp of the run's latest state
            self.bag = None             # RunBag of self.run, once it has data
            self.pending = []           # (topic, raw, recv_ns) of self.run before its bag opens
            self.early = EarlyBuffer(MAX_EARLY, self.params['max_early_bytes'])  # overtook a start
            self.idle_clock = deque(maxlen=MAX_IDLE_CLOCK)
            self.finished_runs = set()
            self.late = {}              # run -> messages that came after its bag closed
            self.bags = {}              # run -> {'path', 'status', 'messages'} of closed bags
            self.on_bag_closed = None   # in-process hook: called with that dict
            self._draining = False
            self._closed = False

    # -- receiving --------------------------------------------------------------
    def _callback(self, topic):
        if topic == topics.RUN_EVENT:
            return lambda raw: self._on_event(raw, self._now())
        if topic in TAGGED:
            return lambda raw: self._on_tagged(topic, raw, self._now())
        return lambda raw: self._on_untagged(topic, raw, self._now())

    def _now(self):
        return self.get_clock().now().nanoseconds

    def _on_tagged(self, topic, raw, recv_ns):
        if self._closed:
            return
        try:
            stamp_ns, frame_id = header_of(raw)
            tag = parse_tag(frame_id)
        except (MessageError, ValueError, struct.error) as exc:
            self.reject('message', f'{topic}: {exc}')
            self._write_untagged(topic, raw, recv_ns)  # still a message on the topic
            return
        run = tag.run_key
        if topic == topics.STATE and tag.key is not None and tag.step is not None:
            self.taken = (run, tag.step)   # off the wire, whatever becomes of it
            # Rows (>= samples of a block) only decide whether to speak; the word says
            # the first step, never more than was taken.
            if (run != self.key or self.bag is None) and \
                    topics.reports_progress(tag.step, self._rows(raw)):
                self._progress()
        if topic == topics.STATE and run != self.key and run in self.announced and \
                self._may_start():
            self._start(*self.announced.pop(run))   # its first state: the run is real
        count = 1
        if topic == topics.STATE and run == self.key:
            self.state_seen_ns = steady_ns()
            # A block's last sample is its newest (ros.conversions, "block").
            count = self._samples(raw)
            last_ns = stamp_ns + (count - 1) * int(self.run['step_ns'])
            self.last_state_ns = last_ns if self.last_state_ns is None \
                else max(self.last_state_ns, last_ns)
        self._route(run, topic, raw, recv_ns)
        if topic == topics.STATE and run == self.key and tag.step is not None and \
                tag.step >= 0 and self.bag is not None:
            self._note_step(tag.step, count)
        self._maybe_close()

    def _samples(self, raw) -> int:
        """Count the samples in a state message of the run (a block in sim mode), at least 1."""
        try:
            values, width = position_count(raw), int(self.run['batch']) * int(self.run['dim'])
        except (MessageError, ValueError, RuntimeError, struct.error, TypeError, KeyError):
            return 1
        # Not whole samples: the monitor refuses it; here it counts as one, as before blocks.
        return values // width if values and values % width == 0 else 1

    def _rows(self, raw) -> int:
        """Count ``position`` values over 3 (the fewest of any system's state), at least 1."""
        try:
            return max(1, position_count(raw) // 3)
        except (MessageError, ValueError, RuntimeError, struct.error):
            return 1

    def _may_start(self):
        """
        Tell whether a new run's bag may begin.

        It may once the current run has ended (the plant ends a run before it
        starts the next) or its states stopped: states of another run while this
        one goes on are a second plant's.
        """
        return self.run is None or self.end is not None or \
            (not self.paused and steady_ns() - self.state_seen_ns > LOST_NS)

    def _start_held(self):
        for run in list(self.announced):
            if self.early.has(run, lambda item: item[0] == topics.STATE):
                self._start(*self.announced.pop(run))
                return

    def _note_step(self, k, count=1):
        """Note the states of steps ``k .. k + count - 1`` (a block) as in the bag."""
        if k < self.next_step:
            return  # offered again
        if k > self.next_step:
            self.gaps.append([self.next_step, k - 1])
            self.get_logger().warning(f'run {self.key.run}: states {self.next_step}..{k - 1} '
                                      'never reached the bag')
        self.next_step = k + count
        self.taken = (self.key, k + count - 1)
        if topics.reports_progress(k, count):
            self._progress()

    def _watch(self):
        """
        Say the progress word and close a run whose last states never came (4 Hz).

        A run whose end came but whose last states never will (lost to a stalled
        recorder in wall mode) is closed, its gaps said.
        """
        self._progress()
        if self.bag is not None and self.end is not None and self.end_seen_ns is not None \
                and not self._draining and self._end_grace_over():
            key = self.key
            self._drain()
            if self.bag is not None and self.key == key:
                self._close_bag('completed' if self._complete() else 'ended, states missing')

    def _end_grace_over(self) -> bool:
        """Tell whether the states a run's end event announced have stopped coming."""
        if self.run.get('mode') == 'wall':
            return steady_ns() - self.end_seen_ns > LOST_NS
        return steady_ns() - max(self.end_seen_ns, self.state_seen_ns) > SIM_END_GRACE_NS

    def _progress(self):
        """
        Tell the plant which states are off the wire (sim mode: it waits for this).

        Written to the bag, or held, or refused; none is left for DDS to drop.
        """
        if self.taken is not None:
            self.progress_pub.publish(progress_msg(self.get_fully_qualified_name(),
                                                   *self.taken))

    def _on_event(self, raw, recv_ns):
        if self._closed:
            return
        try:
            event = parse_event(deserialize_message(raw, String))
            run = RunKey(event['run'], event['key'])
        except (MessageError, TypeError, ValueError) as exc:
            self.reject('run event', str(exc))
            self._write_untagged(topics.RUN_EVENT, raw, recv_ns)
            return
        if event['event'] == 'start':
            if run == self.key:
                self._route(run, topics.RUN_EVENT, raw, recv_ns)  # a repeat: record it
                return
            if run in self.finished_runs:
                return  # transient-local history of a run already recorded
            if topics.STATE in self.topic_names:
                # Announced only: the bag begins with the run's first state (a start
                # event made up by hand must not close the bag being written).
                self.announced.announce(run, (event, raw, recv_ns))
                if self._may_start() and \
                        self.early.has(run, lambda item: item[0] == topics.STATE):
                    self._start(*self.announced.pop(run))   # its first state came first
                return
            self._start(event, raw, recv_ns)
            return
        if run == self.key:
            self._note_event(event)
        self._route(run, topics.RUN_EVENT, raw, recv_ns)
        if run == self.key and event['event'] == 'end' and 'superseded_by' in event and \
                self.bag is not None and not self._draining:
            self._drain()
            if self.key == run and self.bag is not None:   # the drain may have begun the next
                self._close_bag('superseded')
            return
        self._maybe_close()

    def _on_untagged(self, topic, raw, recv_ns):
        if not self._closed:
            self._write_untagged(topic, raw, recv_ns)

    def _write_untagged(self, topic, raw, recv_ns):
        if self.bag is not None:
            self._write(topic, raw, recv_ns)
        elif self.run is not None:
            self._hold_pending(topic, raw, recv_ns)
        elif topic == CLOCK:
            self.idle_clock.append((topic, raw, recv_ns))
        # between runs a diagnostic belongs to no run's bag

    # -- runs -----------------------------------------------------------------
    def _route(self, run, topic, raw, recv_ns):
        if self.run is not None and run == self.key:
            if self.bag is None:
                if topic == topics.RUN_EVENT:
                    self._hold_pending(topic, raw, recv_ns)
                    return
                self._open_bag()        # the run has data: now it gets its bag
            if self.bag is not None:
                self._write(topic, raw, recv_ns)
            return
        if run in self.finished_runs:
            self.late[run.run] = self.late.get(run.run, 0) + 1
            return
        if self.run is not None and run.run < self.key.run:
            return  # an old run this recorder never saw start: nothing to file it under
        # Topics are not ordered with each other: a run's first messages can
        # overtake its start event. Hold them until it arrives.
        refused = self.early.hold(run, (topic, raw, recv_ns), len(raw))
        if refused:
            self.reject('message', refused)

    def _hold_pending(self, topic, raw, recv_ns):
        if len(self.pending) >= MAX_PENDING:
            self.reject('message', f'run {self.key.run} has no data yet; dropped {topic}')
            return
        self.pending.append((topic, raw, recv_ns))

    def _start(self, event, raw, recv_ns):
        if self.bag is not None:
            self._close_bag('superseded', start_next=False)
        self.run, self.end, self.bag = event, None, None
        self.key = RunKey(event['run'], event['key'])
        self.next_step, self.gaps = 0, []
        self.state_seen_ns, self.end_seen_ns, self.paused = steady_ns(), None, False
        self.h = float(event.get('step', 0.0))
        self.t0_ns = int(event.get('t0_ns', 0))
        self.last_state_ns = None
        self.pending = list(self.idle_clock) + [(topics.RUN_EVENT, raw, recv_ns)]
        self.idle_clock.clear()
        if not TAGGED.intersection(self.topic_names):
            self._open_bag()  # nothing will tell us the run has data
        for topic, r, t in self.early.take(self.key):
            if topic == topics.STATE:
                stamp_ns, _ = header_of(r)
                self.last_state_ns = stamp_ns if self.last_state_ns is None \
                    else max(self.last_state_ns, stamp_ns)
            elif topic == topics.RUN_EVENT:
                self._note_event(parse_event(deserialize_message(r, String)))
            self._route(self.key, topic, r, t)
            if topic == topics.STATE and self.bag is not None:
                step = parse_tag(header_of(r)[1]).step
                if step is not None and step >= 0:
                    self._note_step(step)
        self._maybe_close()

    def _note_event(self, event):
        if event['event'] == 'flow':
            self.paused = event['paused']   # the plant waits for an observer, not lost
            self.state_seen_ns = steady_ns()
        elif event['event'] == 'end':
            self.end = event
            self.end_seen_ns = steady_ns()
        elif event['event'] == 'wall_start' and 't0_ns' in event:
            self.t0_ns = int(event['t0_ns'])  # wall mode: stamps count from here

    def _bag_path(self, run):
        return os.path.join(self.out_dir, f'run{run}_bag')

    def _open_bag(self):
        run = self.key.run
        path = self._bag_path(run)
        try:
            _clear_old_bag(path, run)
            os.makedirs(self.out_dir, exist_ok=True)
            self.bag = RunBag(path, run, self.specs)
        except Exception as exc:  # noqa: BLE001 - a recorder that cannot write says so
            self.bag = None
            self.finished_runs.add(self.key)
            self.run, self.pending = None, []
            self.get_logger().error(f'cannot record run {run} to {path}: {exc}')
            self.diagnose('ERROR', f'cannot record run {run}: {exc}', path=path)
            return
        self.get_logger().info(f'recording run {run} to {path}')
        pending, self.pending = self.pending, []
        for topic, raw, recv_ns in pending:
            self._write(topic, raw, recv_ns)

    def _write(self, topic, raw, recv_ns):
        try:
            self.bag.write(topic, raw, recv_ns)
        except Exception as exc:  # noqa: BLE001
            run, path = self.bag.run, self.bag.path
            self.bag.abort()
            self.bag = None
            self.finished_runs.add(self.key)
            self.run = None
            self.get_logger().error(f'writing {path} failed, run {run} not recorded: {exc}')
            self.diagnose('ERROR', f'bag of run {run} failed: {exc}', path=path)

    def _complete(self):
        if self.run is None or self.end is None:
            return False
        if topics.STATE not in self.topic_names:
            return True
        # The end event's t is run time; stamps are t0_ns + run time (t0 = 0 in sim mode).
        t_end_ns = float(self.end.get('t', 0.0)) * NS
        return self.last_state_ns is not None and \
            self.last_state_ns - self.t0_ns >= t_end_ns - 0.5 * self.h * NS

    def _maybe_close(self):
        if self._draining or self.bag is None or not self._complete():
            return
        # The plant publishes everything of a run before its last state, but
        # topics are not ordered with each other: take what has already been
        # delivered on the other topics before closing.
        self._drain()
        if self.bag is not None and self._complete():
            self._close_bag('completed')

    def _close_bag(self, status, start_next=True):
        bag, run = self.bag, self.key.run
        gaps = list(self.gaps)
        if self.end is not None and self.next_step <= self.end['steps']:
            gaps.append([self.next_step, self.end['steps']])   # never came before the close
        complete = status == 'completed' and not gaps and topics.STATE in self.topic_names \
            and (self.end is None or 'error' not in self.end)
        missing = ' '.join(f'{a}-{b}' for a, b in gaps)
        self.bag = None
        self.finished_runs.add(self.key)
        self.run, self.end, self.pending = None, None, []
        info = {'run': run, 'path': bag.path, 'status': status, 'messages': bag.count,
                'complete': complete, 'missing_steps': gaps}
        if gaps:
            self.get_logger().warning(f'bag of run {run} lacks the states of steps {missing}')
        try:
            bag.close(status, complete=str(complete).lower(), missing_steps=missing or 'none')
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f'closing {bag.path} failed: {exc}')
            info['status'] = f'failed: {exc}'
        self.bags[run] = info
        self.get_logger().info(f'bag of run {run} closed ({status}, {bag.count} messages): '
                               f'{bag.path}')
        if self.on_bag_closed is not None:
            self.on_bag_closed(info)
        if start_next:
            self._start_held()

    def _drain(self):
        """Take and handle every message already delivered to the subscriptions."""
        if self._draining:
            return 0   # already draining further up: that loop takes them
        self._draining = True
        taken = 0
        try:
            progress = True
            while progress and taken < MAX_DRAIN:
                progress = False
                for sub in self.subs:
                    try:
                        with sub.handle:
                            got = sub.handle.take_message(sub.msg_type, sub.raw)
                    except Exception:  # noqa: BLE001 - a shut-down context has nothing left
                        continue
                    if got is not None:
                        sub.callback(got[0])
                        progress = True
                        taken += 1
        finally:
            self._draining = False
        return taken

    # -- shutdown ---------------------------------------------------------------
    def close(self):
        """Close the open bag (after taking what was already delivered); idempotent."""
        if self._closed:
            return
        self._drain()
        if self.bag is None and self.run is not None and self.end is None and self.pending:
            self._open_bag()  # a run that never got data: keep its events and diagnostics
        if self.bag is not None:
            self._close_bag('completed' if self._complete() else 'interrupted')
        self._closed = True
        late = {r: n for r, n in self.late.items() if n}
        if late:
            self.get_logger().warning(f'messages that came after their bag closed: {late}')

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def _check_topics(value):
    unknown = [t for t in value if t not in TOPICS]
    if not value or unknown:
        return f'must be a non-empty subset of {DEFAULT_TOPICS}, got unknown {unknown}' \
            if unknown else f'must name at least one of {DEFAULT_TOPICS}'
    return None


def _clear_old_bag(path, run):
    """Replace an earlier bag of the same run id (as the monitor replaces its record)."""
    if not os.path.lexists(path):
        return
    ours = {'metadata.yaml', f'run{run}_bag.mcap'}
    if not os.path.isdir(path) or not set(os.listdir(path)) <= ours:
        raise FileExistsError(f'{path} exists and is not a bag this recorder wrote')
    shutil.rmtree(path)


def main(args=None):
    return run_node(BagRecorder, args)


if __name__ == '__main__':
    raise SystemExit(main())
