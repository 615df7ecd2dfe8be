"""
The one place ROS messages become numpy arrays and back.

Layout (documented in the README, "Topics and messages"):

* A batch of states travels as one ``sensor_msgs/JointState``:
  ``name`` lists the ``dim`` component names once (``x, y, z`` for the planar
  system), ``position`` holds the batch row-major (member 0's components, then
  member 1's, ...), so a batch of one is an ordinary JointState that any ROS
  tool plots.  ``header.stamp`` is the time the state was sampled, kept by the
  relay when it delays the message; ``header.frame_id`` names the run and
  its key (``run<id>.<key>``, the key being 64 random bits the plant draws
  at the run's start) so the nodes notice a reset without a side channel
  and refuse what belongs to another run; it also names the step a message
  belongs to (``run<id>.<key>@<k>``: state k, the delayed sample released
  for step k, the control for step k), so a repeated or late answer is
  never applied to the wrong step and a missing sample is seen as a gap.
* A control travels the same way with the control names (``u, v``) and the
  values in ``effort``: the actuator command.  Its stamp is the stamp of the
  state it was computed from.
* In sim mode a message may carry a block of ``b`` consecutive samples (the
  plant's ``block`` parameter): ``position`` (``effort``) holds ``b x batch``
  rows, sample-major (sample 0's batch, then sample 1's, ...).  The stamp and
  the step tag are those of sample 0; sample i is step ``k + i`` at
  ``stamp + i h``.  The first ``dim`` values are then still sample 0 of
  member 0 at the header's stamp, so a ROS tool that plots the topic sees the
  trajectory, one point per block.  A receiver knows ``batch`` from the run's
  start event, so ``b`` is the number of rows over it.
* The plant's record of the applied controls (``/delaystab/applied``) holds
  one or more records: ``position`` is ``[t_applied, t_source, t_arrival]``
  in seconds per record (application time, the stamp of the state the
  control was computed from, its arrival at the plant), ``effort`` the
  controls of the first ``applied_members`` members per record, and the
  stamp is the last record's application time.  The monitor measures the
  delay each control carried without pairing messages across topics.  (A
  record written before records were batched has ``position = [t_source,
  t_arrival]`` and the application time in its stamp; it is still read.)

Stamps may be negative (the pre-history lives on [-tau, 0]); they are carried
as integer nanoseconds to keep the sim-mode arithmetic exact.

The loop's nodes read these JointStates from their CDR bytes in place
(:func:`decode_joint_state`: every function here that reads a JointState takes
the view it returns) and publish bytes (:func:`vectors_to_cdr`): the same
messages on the wire, without a Python message object per hop.

The robot graph (the unicycle) speaks the common messages instead: a pose as
``nav_msgs/Odometry`` (:func:`odometry_msg`, :func:`msg_to_pose`), a command
as ``geometry_msgs/Twist`` (:func:`twist_msg`, :func:`msg_to_command`); see
the section at the end.
"""
from __future__ import annotations

import array
import functools
import math
import re
import secrets
import struct
from typing import NamedTuple, Optional

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ..core.systems import component_names, make_system, N_RANGE

NS = 1_000_000_000


class MessageError(ValueError):
    """A message that cannot be used; the text says why."""


def ns_to_time(ns: int) -> Time:
    sec, nanosec = divmod(int(ns), NS)
    return Time(sec=sec, nanosec=nanosec)


def time_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def seconds_to_ns(seconds: float) -> int:
    return int(round(float(seconds) * NS))


def clock_msg(ns: int) -> Clock:
    return Clock(clock=ns_to_time(ns))


PRIME = -1  # the 'step' of a wall-mode priming message (run<id>.<key>@prime)
KEY_DIGITS = 16  # a run key: 64 random bits in hex
RUN_ID_MAX = 10 ** 15 - 1   # run ids have at most 15 digits, in tags and events alike
MAX_TAG = 64


class RunKey(NamedTuple):
    """
    Who a message belongs to: the run id and the run's key.

    The plant draws the key (64 random bits) at every run start and sends it
    in the start event and in every tag of the run, so a message of another
    graph, of an old run or made up by hand is told apart from the run's own
    (README, "Threat model").  ``key`` is None only for a keyless tag
    (``run<id>``), which no node of the graph takes as its run's.
    """

    run: int
    key: Optional[str] = None

    def __str__(self):
        return f'run{self.run}' if self.key is None else f'run{self.run}.{self.key}'


class Tag(NamedTuple):
    """A parsed ``header.frame_id``: the run it belongs to and its step (None, a step, PRIME)."""

    run: int
    key: Optional[str]
    step: Optional[int]

    @property
    def run_key(self) -> RunKey:
        return RunKey(self.run, self.key)


def new_key() -> str:
    return secrets.token_hex(KEY_DIGITS // 2)


def run_tag(run, step: int | None = None) -> str:
    """
    Make the run tag ``run<id>.<key>``, ``...@<k>`` or ``...@prime``.

    ``run`` is a :class:`RunKey` (an int gives the keyless ``run<id>``); ``...@<k>``
    for a message of step k; ``...@prime`` for the wall-mode message that primes the
    loop before t = 0.
    """
    base = str(run) if isinstance(run, RunKey) else f'run{int(run)}'
    if step is None:
        return base
    return base + '@' + ('prime' if step == PRIME else str(int(step)))


# One match per message: run id (no leading zero, at most 15 digits), key, step.
_TAG = re.compile(r'run([1-9][0-9]{0,14})(?:\.([0-9a-f]{16}))?(?:@([0-9]{1,18}|prime))?')


_RUN_PARTS: dict = {}   # 'run<id>.<key>' -> (run, key), of tags already parsed
_STEP = re.compile(r'[0-9]{1,18}')


def parse_tag(frame_id: str) -> Tag:
    """Parse the :class:`Tag` of a ``frame_id``; MessageError if it is not a run tag."""
    # A run's tags differ in their step only: its run part is looked up, the step
    # matched alone (what the full pattern would take, and nothing else).
    head, at, step = frame_id.partition('@')
    known = _RUN_PARTS.get(head) if at else None
    if known is not None and _STEP.fullmatch(step) is not None:
        return Tag(known[0], known[1], int(step))
    m = _TAG.fullmatch(frame_id) if len(frame_id) <= MAX_TAG else None
    if m is None:
        raise MessageError(f'frame_id {frame_id[:MAX_TAG]!r} is not a run tag '
                           "'run<id>.<key>[@<step>|@prime]'")
    run, key, step = m.groups()
    if step is not None and step != 'prime':
        if len(_RUN_PARTS) > 256:
            _RUN_PARTS.clear()
        _RUN_PARTS[head] = (int(run), key)
    return Tag(int(run), key, None if step is None else PRIME if step == 'prime' else int(step))


def vectors_to_msg(values, names, stamp_ns: int, run_id: int, field: str = 'position',
                   extra_position=None, step: int | None = None) -> JointState:
    """
    Turn a (batch, k) array into a JointState with the values in ``field``.

    The loop's nodes publish :func:`vectors_to_cdr`'s bytes instead (the same
    message, without the object); this is for publishers that want one.
    """
    msg = JointState()
    sec, nanosec = divmod(int(stamp_ns), NS)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = run_tag(run_id, step)
    msg.name = list(names)
    setattr(msg, field, _as_array(values))
    if extra_position is not None:
        msg.position = _as_array(extra_position)
    return msg


def _as_array(values) -> array.array:
    # The generated setter checks a plain sequence element by element; an
    # array.array('d') is taken as it is, which keeps a 10,000-member batch cheap.
    # Copied through a memoryview: a bytes temporary of a large batch is a fresh
    # mmap (page faults) on every call, ~15x the cost of the copy itself.
    out = array.array('d')
    out.frombytes(memoryview(np.ascontiguousarray(values, dtype=np.float64)).cast('B'))
    return out


def msg_to_vectors(msg: JointState, names, field: str = 'position', batch: int | None = None):
    """
    Inverse of :func:`vectors_to_msg`; validates and returns ``(values, stamp_ns, tag)``.

    Raises
    ------
    MessageError
        Wrong names, a length that is not a whole number of members (or not
        the expected batch), or a non-finite value.

    """
    k = len(names)
    if msg.name != names and tuple(msg.name) != tuple(names):
        raise MessageError(f'names {list(msg.name)} do not match the expected {list(names)}')
    raw = getattr(msg, field)
    flat = np.frombuffer(raw, dtype=np.float64) if isinstance(raw, array.array) \
        else np.asarray(raw, dtype=np.float64)
    size = flat.size
    if size == 0 or size % k:
        raise MessageError(f'{field} has {size} values, not a positive multiple of {k}')
    if batch is not None and size != batch * k:
        raise MessageError(f'{field} has {size} values, expected {batch} members x {k}')
    # A few values (a message a step): plain floats check faster than an array pass.
    if not (all(map(math.isfinite, flat.tolist())) if size <= 16 else np.isfinite(flat).all()):
        bad = int(np.count_nonzero(~np.isfinite(flat)))
        raise MessageError(f'{field} contains {bad} NaN or infinite value(s)')
    stamp = msg.header.stamp
    return (flat.reshape(-1, k), stamp.sec * NS + stamp.nanosec,
            parse_tag(msg.header.frame_id))


def msg_to_block(msg: JointState, names, field: str, batch: int, most: int | None = None):
    """
    Read a block of samples (module docstring): ``(values (b, batch, k), stamp_ns, tag)``.

    Raises
    ------
    MessageError
        What :func:`msg_to_vectors` refuses, rows that are not whole samples of
        ``batch`` members, or more than ``most`` samples.

    """
    values, stamp_ns, tag = msg_to_vectors(msg, names, field)
    rows = values.shape[0]
    if rows % batch:
        raise MessageError(f'{field} has {rows} rows of {len(names)}, not whole samples of '
                           f'{batch} member(s)')
    b = rows // batch
    if most is not None and b > most:
        raise MessageError(f'a block of {b} samples is more than the {most} this run takes')
    return values.reshape(b, batch, len(names)), stamp_ns, tag


def applied_to_msg(times, controls, names, run_id: int, step: int | None = None) -> JointState:
    """
    Applied-control records to one message (layout in the module docstring).

    ``times`` is (m, 3) ``[t_applied, t_source, t_arrival]`` in seconds,
    ``controls`` (m, members, n); the stamp is the last record's application time.
    """
    times = np.asarray(times, dtype=np.float64).reshape(-1, 3)
    msg = vectors_to_msg(np.asarray(controls, dtype=np.float64).reshape(-1, len(names)), names,
                         seconds_to_ns(times[-1, 0]), run_id, field='effort',
                         extra_position=times, step=step)
    return msg


def msg_to_applied(msg: JointState, names, members: int):
    """
    Inverse of :func:`applied_to_msg`: ``(times (m, 3), controls (m, members, n), run_id)``.

    Raises
    ------
    MessageError
        A ``position`` that is not whole records, controls that do not match
        them, or a non-finite value.

    """
    pos = np.frombuffer(msg.position, dtype=np.float64) if isinstance(msg.position, array.array) \
        else np.asarray(msg.position, dtype=np.float64)
    if pos.size == 2:  # one record from before records were batched
        pos = np.array([time_to_ns(msg.header.stamp) / NS, pos[0], pos[1]])
    if pos.size == 0 or pos.size % 3:
        raise MessageError(f'applied record needs position = [t_applied, t_source, t_arrival] '
                           f'per record, got {pos.size} values')
    if not np.isfinite(pos).all():
        raise MessageError('applied record times contain NaN or infinite values')
    m, k = pos.size // 3, len(names)
    if len(msg.effort) != m * members * k:
        raise MessageError(f'applied record has {len(msg.effort)} control values, expected '
                           f'{m} record(s) x {members} member(s) x {k}')
    u, _, run = msg_to_vectors(msg, names, 'effort')
    return pos.reshape(m, 3), u.reshape(m, members, len(names)), run


# -- JointState as CDR bytes, read and written in place -------------------------------------
#
# The loop's nodes subscribe raw and publish bytes: rclpy's typed path builds a
# Python object per message (Header, Time, lists) and converts it back on publish,
# the larger part of a hop's cost for a message a step.  The bytes are the ones
# rclpy writes (plain CDR, XCDR1: what every ROS 2 RMW puts on the wire), so
# ROS tools, bags and typed subscribers read the topics as before.  Layout after
# the 4-byte encapsulation header, aligned from the byte after it: int32 sec,
# uint32 nanosec, frame_id as uint32 length (with its NUL) and bytes; name as
# uint32 count and strings, each 4-aligned; position, velocity, effort as uint32
# count, 8-aligned doubles (no padding for an empty sequence).
_ENDIAN = {b'\x00\x01': '<', b'\x00\x00': '>'}   # CDR_LE, CDR_BE
_ENCAPSULATION_LE = b'\x00\x01\x00\x00'
_HEAD = {e: struct.Struct(e + 'iII') for e in '<>'}
_U32 = {e: struct.Struct(e + 'I') for e in '<>'}
_F8 = {'<': np.dtype('<f8'), '>': np.dtype('>f8')}
_INT32 = (-(1 << 31), (1 << 31) - 1)
_EMPTY = np.zeros(0)
_EMPTY.flags.writeable = False
MAX_NAMES = 1024           # sl(16), the largest system, has 255 state components
_NAMES_SEEN: list = []    # (reader, CDR bytes of a name sequence, names): most recent first
_NAMES_KEPT = 8


class Stamp(NamedTuple):
    sec: int
    nanosec: int


class HeaderView(NamedTuple):
    stamp: Stamp
    frame_id: str


class JointStateView(NamedTuple):
    """
    A JointState read from its CDR bytes (:func:`decode_joint_state`), as the nodes read one.

    ``position``, ``velocity`` and ``effort`` are read-only float64 arrays over
    the message's own bytes (no copy); ``name`` is a tuple.  Every function of
    this module that reads a JointState takes one.
    """

    header: HeaderView
    name: tuple
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def _cdr_string(data: bytes, off: int, u32) -> tuple:
    if off + 4 > len(data):
        raise MessageError(f'the message ends at byte {len(data)}, inside a string length')
    length, = u32.unpack_from(data, off)
    off += 4
    if length == 0:     # some writers send an empty string without its NUL
        return '', off
    if length > len(data) - off:
        raise MessageError(f'a string of {length} bytes at byte {off} runs past the end of the '
                           f'{len(data)}-byte message')
    if data[off + length - 1] != 0:
        raise MessageError(f'the string at byte {off} does not end with a NUL')
    try:
        text = data[off:off + length - 1].decode('utf-8')
    except UnicodeDecodeError as exc:
        raise MessageError(f'the string at byte {off} is not UTF-8 ({exc.reason})') from None
    return text, off + length


def _cdr_names(data: bytes, off: int, u32) -> tuple:
    for seen_u32, blob, names in _NAMES_SEEN:
        # The same bytes at the same alignment, read the same way: the same names.
        if seen_u32 is u32 and data.startswith(blob, off):
            return names, off + len(blob)
    start = off
    if off + 4 > len(data):
        raise MessageError(f'the message ends at byte {len(data)}, before the name count')
    count, = u32.unpack_from(data, off)
    off += 4
    if count > MAX_NAMES:   # read one by one: a forged count must not cost seconds
        raise MessageError(f'{count} names are more than the {MAX_NAMES} a state or control of '
                           'any system here has')
    if count * 4 > len(data) - off:
        raise MessageError(f'{count} names do not fit in the {len(data)}-byte message')
    names = []
    for _ in range(count):
        off = (off + 3) & ~3
        text, off = _cdr_string(data, off, u32)
        names.append(text)
    names = tuple(names)
    if count <= 64 and off - start <= 4096:   # the loop's names: worth remembering
        _NAMES_SEEN.insert(0, (u32, data[start:off], names))
        del _NAMES_SEEN[_NAMES_KEPT:]
    return names, off


_SEQUENCES = ('position', 'velocity', 'effort')


def decode_joint_state(data) -> JointStateView:
    """
    Read a serialized ``sensor_msgs/JointState`` (the bytes of a raw subscription).

    Raises
    ------
    MessageError
        Bytes that are not a whole JointState in plain CDR: an unknown
        encapsulation, a length or count past the end, a string without its
        NUL or not UTF-8.  Bytes after the message are ignored, as the RMW does.

    """
    if type(data) is not bytes:
        data = bytes(data)
    n = len(data)
    if n < 36:   # encapsulation, stamp, an empty frame_id, four empty sequences
        raise MessageError(f'{n} bytes are too few for a JointState')
    e = _ENDIAN.get(data[:2])
    if e is None:
        raise MessageError(f'CDR encapsulation 0x{data[:2].hex()} is not plain CDR '
                           '(0x0001 little endian or 0x0000 big endian)')
    u32 = _U32[e]
    sec, nanosec, _ = _HEAD[e].unpack_from(data, 4)
    frame_id, off = _cdr_string(data, 12, u32)
    names, off = _cdr_names(data, (off + 3) & ~3, u32)
    arrays = []
    for what in _SEQUENCES:
        off = (off + 3) & ~3
        if off + 4 > n:
            raise MessageError(f'the message ends at byte {n}, before the {what} count')
        count, = u32.unpack_from(data, off)
        off += 4
        if not count:
            arrays.append(_EMPTY)
            continue
        if off & 7 == 0:    # doubles align to 8 from the byte after the encapsulation
            off += 4
        if count > (n - off) >> 3:
            raise MessageError(f'{what} claims {count} values; the {n}-byte message holds '
                               f'at most {max(n - off, 0) // 8} from byte {off}')
        arrays.append(np.frombuffer(data, dtype=_F8[e], count=count, offset=off))
        off += count << 3
    return JointStateView(HeaderView(Stamp(sec, nanosec), frame_id), names, *arrays)


def held_bytes(msg) -> int:
    """Bytes a JointState (object or view) keeps in memory, for the buffers that hold one."""
    # Every field counted: a forged message can put its bulk in velocity or in its names.
    return (8 * (len(msg.position) + len(msg.velocity) + len(msg.effort))
            + sum(len(name) + 64 for name in msg.name) + len(msg.header.frame_id) + 256)


def _pad4(b: bytes) -> bytes:
    return b + b'\x00' * (-len(b) % 4)


@functools.lru_cache(maxsize=64)
def _names_cdr(names: tuple) -> bytes:
    # Starts 4-aligned and every string length is 4-aligned within it, so it is the
    # same bytes wherever in a message it goes.
    parts = [struct.pack('<I', len(names))]
    for i, name in enumerate(names):
        text = name.encode('utf-8') + b'\x00'
        last = i == len(names) - 1
        parts.append(struct.pack('<I', len(text)) + (text if last else _pad4(text)))
    return b''.join(parts)


def encode_joint_state(stamp_ns: int, frame_id: str, names, position=None, velocity=None,
                       effort=None) -> bytes:
    """
    Serialize a ``sensor_msgs/JointState`` (little-endian plain CDR, as rclpy does).

    ``names`` a sequence of str; ``position``, ``velocity``, ``effort`` anything
    numpy reads as float64 (None: empty).  The bytes publish as they are
    (``Publisher.publish(bytes)``).
    """
    sec, nanosec = divmod(int(stamp_ns), NS)
    if not _INT32[0] <= sec <= _INT32[1]:
        raise MessageError(f'stamp {stamp_ns} ns is outside the int32 seconds of a ROS Time')
    text = frame_id.encode('utf-8') + b'\x00'
    parts = [_ENCAPSULATION_LE, struct.pack('<iII', sec, nanosec, len(text)), _pad4(text),
             _names_cdr(tuple(names))]
    off = 12 + len(parts[2]) + len(parts[3])   # from the byte after the encapsulation
    for values in (position, velocity, effort):
        pad = -off % 4
        if values is None or not len(values):
            parts.append(b'\x00' * (pad + 4))
            off += pad + 4
            continue
        a = np.ascontiguousarray(values, dtype='<f8').reshape(-1)
        head = b'\x00' * pad + struct.pack('<I', a.size)
        off += pad + 4
        if off % 8:
            head += b'\x00\x00\x00\x00'
            off += 4
        parts += [head, memoryview(a).cast('B')]
        off += a.nbytes
    return b''.join(parts)


def vectors_to_cdr(values, names, stamp_ns: int, run_id, field: str = 'position',
                   extra_position=None, step: int | None = None, frame_id: str | None = None
                   ) -> bytes:
    """
    :func:`vectors_to_msg` as CDR bytes, to publish raw.

    ``frame_id``: the tag as it is (the controller answers with the tag it was
    sent) instead of ``run_tag(run_id, step)``.
    """
    tag = run_tag(run_id, step) if frame_id is None else frame_id
    if field == 'position':
        return encode_joint_state(stamp_ns, tag, names, position=values)
    return encode_joint_state(stamp_ns, tag, names, position=extra_position, effort=values)


def retag_cdr(msg: JointStateView, run_id, field: str = 'position',
              step: int | None = None) -> bytes:
    """Pass on a checked message under a new run tag: the same stamp, names, ``field`` values."""
    stamp = msg.header.stamp
    return vectors_to_cdr(getattr(msg, field), msg.name, stamp.sec * NS + stamp.nanosec, run_id,
                          field, step=step)


def applied_to_cdr(times, controls, names, run_id, step: int | None = None) -> bytes:
    """:func:`applied_to_msg` as CDR bytes."""
    times = np.asarray(times, dtype=np.float64).reshape(-1, 3)
    return vectors_to_cdr(np.asarray(controls, dtype=np.float64).reshape(-1), names,
                          seconds_to_ns(times[-1, 0]), run_id, field='effort',
                          extra_position=times, step=step)


def system_of(names):
    """
    Return the system whose state components are ``names`` (a state message's names).

    The names tell the systems apart (planar x, y, z; so(n) x1.., Y..; sl(n)
    d1.., X.., Y..), so a state message says what it is a state of.
    """
    names = tuple(names)
    dim = len(names)
    candidates = []
    n = int(round((math.sqrt(8 * dim + 1) - 1) / 2))
    if n >= 2 and n * (n + 1) // 2 == dim:
        candidates.append(('son', n))
    n = int(round(math.sqrt(dim + 1)))
    if n >= 3 and n * n - 1 == dim:
        candidates.append(('sln', n))
    for name, n in candidates:
        # Compared by name first: a hostile message builds nothing.
        if n <= N_RANGE[1] and component_names(name, n) == list(names):
            return make_system(name, n)
    raise MessageError(f'{dim} state components named {", ".join(names[:12])} are not the state '
                       'of any system this package knows (planar, so3, son, sln)')


# -- the robot graph: nav_msgs/Odometry and geometry_msgs/Twist ---------------------------
#
# A pose (x, y, theta) travels as an Odometry message: position (x, y, 0), orientation the
# quaternion (0, 0, sin(theta/2), cos(theta/2)) of core.unicycle.yaw_to_quaternion, twist
# (v, 0, 0; 0, 0, omega) in the child frame.  A reader gets theta back wrapped into
# (-pi, pi] by core.unicycle.quaternion_to_yaw, the functions the sampled twin reads its
# poses with (core.unicycle.read_back), so the graph and the twin see the same numbers.
ODOM_FRAME = 'odom'
BASE_FRAME = 'base_link'
# A planar pose's quaternion is (0, 0, qz, qw) of norm 1 up to rounding; a driver that
# keeps it in float32 is off by ~1e-7, one far from 1 is not an orientation at all.
QUATERNION_TOLERANCE = 1e-3
# A real base on a ramp or an uneven floor reports some roll and pitch; its heading
# is still its yaw.  Tilted further it is not a robot on the plane.
MAX_TILT = 0.2      # rad
POSE_BOUND = 1e6    # m: a position beyond it is garbage, and the law would overflow on it


def _unicycle():
    # Imported on first use: it brings scipy, which the nodes that never see a pose
    # (plant, relay, monitor, ...) would otherwise load at every start.
    from ..core import unicycle
    return unicycle


def odometry_msg(pose, twist, stamp_ns: int, frame_id: str = ODOM_FRAME,
                 child_frame_id: str = BASE_FRAME, out=None):
    """
    Make the Odometry of ``pose`` (x, y, theta) moving at ``twist`` (v, omega), stamped.

    ``out``: an Odometry to fill in place (a node publishing at every step keeps one).
    """
    msg = Odometry() if out is None else out
    sec, nanosec = divmod(int(stamp_ns), NS)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id, msg.child_frame_id = frame_id, child_frame_id
    x, y, theta = (float(a) for a in pose)
    qz, qw = _unicycle().yaw_to_quaternion(theta)
    position, orientation = msg.pose.pose.position, msg.pose.pose.orientation
    position.x, position.y, position.z = x, y, 0.0
    orientation.x, orientation.y = 0.0, 0.0
    orientation.z, orientation.w = float(qz), float(qw)
    v, omega = (float(a) for a in twist)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, omega
    return msg


def _vector(v):
    return (v.x, v.y, v.z)


def msg_to_pose(msg):
    """
    Read ``(pose, stamp_ns)`` from an Odometry: pose = [x, y, theta], theta in (-pi, pi].

    Raises
    ------
    MessageError
        A NaN or infinite value anywhere in the pose or twist, a position
        beyond POSE_BOUND, a quaternion whose norm is not 1 (within
        QUATERNION_TOLERANCE), or one tilted by more than MAX_TILT (roll and
        pitch: not a robot on the plane; below it the heading is the yaw).

    """
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    t = msg.twist.twist
    values = (*_vector(p), q.x, q.y, q.z, q.w, *_vector(t.linear), *_vector(t.angular))
    if not all(math.isfinite(a) for a in values):
        raise MessageError('odometry contains NaN or infinite values: position '
                           f'{_vector(p)}, orientation {(q.x, q.y, q.z, q.w)}, twist '
                           f'{_vector(t.linear)} {_vector(t.angular)}')
    if max(abs(p.x), abs(p.y)) > POSE_BOUND:
        raise MessageError(f'position ({p.x!r}, {p.y!r}) is more than {POSE_BOUND:g} m from '
                           'the origin of the odometry frame')
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise MessageError(f'orientation {(q.x, q.y, q.z, q.w)} is not a unit quaternion '
                           f'(norm {norm!r})')
    x, y, z, w = (a / norm for a in (q.x, q.y, q.z, q.w))
    if x == 0.0 and y == 0.0:
        # A pose on the plane, the robot plant's: read as the twin reads it.
        theta = float(_unicycle().quaternion_to_yaw(q.z, q.w))
    else:
        tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))
        if tilt > MAX_TILT:
            raise MessageError(f'orientation {(q.x, q.y, q.z, q.w)} is tilted by '
                               f'{math.degrees(tilt):.3g} deg (at most '
                               f'{math.degrees(MAX_TILT):.3g} deg of roll and pitch): not a '
                               'robot on the plane')
        theta = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([p.x, p.y, theta]), time_to_ns(msg.header.stamp)


def twist_msg(v, omega, out=None):
    """Make the Twist of a unicycle command: linear.x = v, angular.z = omega, the rest 0."""
    msg = Twist() if out is None else out
    msg.linear.x, msg.angular.z = float(v), float(omega)
    return msg


def msg_to_command(msg):
    """
    Read the command ``(v, omega)`` of a Twist.

    Raises
    ------
    MessageError
        A NaN or infinite value, or a motion a differential drive cannot make
        (linear.y, linear.z, angular.x or angular.y not 0).

    """
    values = (*_vector(msg.linear), *_vector(msg.angular))
    if not all(math.isfinite(a) for a in values):
        raise MessageError(f'twist contains NaN or infinite values: linear '
                           f'{_vector(msg.linear)}, angular {_vector(msg.angular)}')
    if msg.linear.y or msg.linear.z or msg.angular.x or msg.angular.y:
        raise MessageError(f'twist linear {_vector(msg.linear)}, angular '
                           f'{_vector(msg.angular)}: a differential drive moves along x and '
                           'turns about z only (the others must be 0)')
    return float(msg.linear.x), float(msg.angular.z)
