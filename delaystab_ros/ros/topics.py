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
# Liveliness with a 1 s lease: a publisher killed with SIGKILL is 'not alive'
# within a second (DDS keeps listing it until its participant's lease, ~20 s),
# which is what lets a node tell a second live publisher on a topic of the
# loop from a dead one (GraphMember.sole_source).  A publisher offering less
# (the default, an infinite lease) does not match and its messages never arrive.
LIVELINESS_LEASE = Duration(seconds=1)
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE,
                      liveliness=LivelinessPolicy.AUTOMATIC,
                      liveliness_lease_duration=LIVELINESS_LEASE)
# A late joiner must still learn which run is on and with what parameters.
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE)

# The observers' (monitor, bag_recorder) word of what they have taken: the
# sim-mode plant never runs more than FLOW_WINDOW steps ahead of it, so a
# stalled observer pauses the loop instead of losing the states DATA_QOS
# cannot keep (its depth bounds what a reliable writer holds for a slow reader).
PROGRESS = '/delaystab/progress'
PROGRESS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE)
FLOW_WINDOW = 500
PROGRESS_EVERY = 100
assert FLOW_WINDOW + PROGRESS_EVERY < DATA_QOS.depth
