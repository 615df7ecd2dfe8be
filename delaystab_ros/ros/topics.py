"""Topic names and QoS of the graph (the README's table is generated from the same facts)."""
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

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
# A late joiner must still learn which run is on and with what parameters.
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE)
