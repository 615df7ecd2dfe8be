"""Topic names and QoS of the graph (the README's table is generated from the same facts)."""
from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

STATE = '/delaystab/state'
DELAYED_STATE = '/delaystab/delayed_state'
CONTROL = '/delaystab/control'
DELAYED_CONTROL = '/delaystab/delayed_control'
APPLIED = '/delaystab/applied'
RUN_EVENT = '/delaystab/run_event'
DIAGNOSTICS = '/diagnostics'

# Lockstep has one message in flight per topic; wall mode at 1 kHz needs room
# for a slow subscriber, and reliable delivery keeps the record complete.
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# Each data publisher of the loop has a sentinel beside it, a publisher on
# '<topic>/alive' that never sends, with liveliness AUTOMATIC and a 1 s lease:
# a publisher killed with SIGKILL stays matched until DDS drops its
# participant (~20 s), but its sentinel's liveliness lapses within a second,
# which is how a reader tells a second live publisher on a topic of the loop
# from a dead one (GraphMember.sole_source).  Liveliness on the data topics
# themselves would do the same, but costs Fast DDS ~40 us on every write.
LIVELINESS_LEASE = Duration(seconds=1)
SENTINEL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          liveliness=LivelinessPolicy.AUTOMATIC,
                          liveliness_lease_duration=LIVELINESS_LEASE)


def sentinel(topic: str) -> str:
    """Name the liveliness sentinel's topic of the (resolved) data topic ``topic``."""
    return topic.rstrip('/') + '/alive'


# A late joiner must still learn which run is on and with what parameters.
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE)

# The observers' (monitor, bag_recorder) word of what they have taken: the
# sim-mode plant never runs more than FLOW_WINDOW messages ahead of it, so a
# stalled observer pauses the loop instead of losing the states DATA_QOS
# cannot keep (its depth bounds the messages a reliable writer holds for a
# slow reader).  An observer speaks at every message that holds a step that
# is a multiple of PROGRESS_EVERY: at least every PROGRESS_EVERY messages.
PROGRESS = '/delaystab/progress'
PROGRESS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE)
FLOW_WINDOW = 500
# After a sim run's end event the observers wait for its last states until none has
# come for this long: the plant does not wait for them over the last flow window, and
# a state a stopped or starved reader missed comes again only at the writer's next
# heartbeat once the plant sends nothing more (3 s in Fast DDS); 2 s after the end
# event once closed a SIGSTOPped recorder's bag without its last ~550 states.
SIM_END_GRACE_S = 10.0
# Each word costs the observer and the plant ~80 us (JSON, a message, a callback):
# every 200 steps keeps that under 0.5 us a step, well inside the window.
PROGRESS_EVERY = 200
assert FLOW_WINDOW + PROGRESS_EVERY < DATA_QOS.depth

# Sim mode's blocks (ros.conversions, "block"): 0 = automatic, the largest block
# the delay allows within BLOCK_BYTES_DEFAULT bytes of samples per message.
BLOCK_AUTO = 0
BLOCK_BYTES_DEFAULT = 1 << 20
BLOCK_MAX = 1_000_000


def release_count(block: int, block_bytes: int, d: int, batch: int, width: int) -> int:
    """
    Count the samples the sensor-side relay releases per answer: the next controls' block.

    The controls of steps K .. K + b - 1 need the samples K - d .. K + b - 1 - d,
    all published once state K is, for b <= d; with d = 0 a control needs its
    own step's state (b = 1).  ``block`` 0 takes the most that fit in
    ``block_bytes`` (``batch x width`` doubles a sample), at least 1.
    """
    most = max(int(d), 1)
    if block == BLOCK_AUTO:
        return max(1, min(most, int(block_bytes) // (8 * int(batch) * int(width))))
    return max(1, min(most, int(block)))


def reports_progress(first: int, count: int) -> bool:
    """Tell whether a message of steps ``first .. first + count - 1`` is one to say progress at."""
    return (first + count - 1) // PROGRESS_EVERY > (first - 1) // PROGRESS_EVERY
