"""controller: the sign-switching feedback law on every state it receives.

It knows nothing of the delay: the delay lives in the relay (sensor side,
actuator side, or both).  The law is the core's
``u = -x + alpha sign(Y) x`` (the paper's planar law for n = 2, the consistent
so(3) order for n = 3; ``order: printed`` flips the so(3) product as printed
in eq:so3_control, ERRATA 7).  The system is read off the message (its
component names), so one controller serves every system.
"""
from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ..core.feedback import ORDERS, feedback
from ..core.systems import LieSystem
from ..ros import topics
from ..ros.common import GraphMember, run_node
from ..ros.conversions import (NS, MessageError, infer_dimension, msg_to_vectors, outgoing,
                               vectors_to_msg)
from ..ros.parameters import ParameterSet, Spec


class Controller(GraphMember, Node):
    """The controller node; parameters ``alpha``, ``alphas``, ``order``."""

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        self._init_member()
        self.params = ParameterSet(self, [
            Spec('alpha', 'double', 1.0, 'gain alpha of the switching term',
                 range=(-100.0, 100.0)),
            Spec('alphas', 'double_array', [],
                 'one alpha per batch member (an ensemble sweep); empty: alpha for all'),
            Spec('order', 'string', 'consistent',
                 'consistent: u = -x + alpha x cross sign(y) for so(3) (the planar law); '
                 'printed: the order printed in eq:so3_control', choices=ORDERS),
        ], on_change=self._on_param)
        self.sub = self.create_subscription(JointState, topics.DELAYED_STATE,
                                            self._on_state, topics.DATA_QOS)
        self.pub = self.create_publisher(JointState, topics.CONTROL, topics.DATA_QOS)
        self.control_msg = outgoing()
        self.watch_types()
        self.systems = {}
        self.changed = []        # parameter changes waiting for their first use
        self.computed = 0

    def _on_param(self, name, value):
        self.changed.append((name, list(value) if name == 'alphas' else value))
        return None

    def _gain(self, batch):
        alphas = self.params['alphas']
        if len(alphas) == 0:
            return self.params['alpha']
        if len(alphas) != batch:
            raise MessageError(f"parameter alphas has {len(alphas)} values but the state "
                               f"carries {batch} members")
        return np.asarray(alphas, dtype=float)

    def _on_state(self, msg):
        try:
            n = infer_dimension(msg.name)
            system = self.systems.get(n)
            if system is None:  # built once per dimension: it is not cheap
                system = self.systems[n] = LieSystem(n)
            states, stamp_ns, run = msg_to_vectors(msg, system.component_names)
            alpha = self._gain(states.shape[0])
        except MessageError as exc:
            self.reject('state', str(exc))
            return
        u = feedback(system, states, alpha, self.params['order'])
        out = vectors_to_msg(u, system.control_names, stamp_ns, run, field='effort',
                             out=self.control_msg)
        out.header.frame_id = msg.header.frame_id  # the run tag (and lockstep step) it answers
        self.pub.publish(out)
        self.computed += 1
        for name, value in self.changed:
            # Effective from this control on; the monitor maps the source stamp
            # to the application time through the plant's /delaystab/applied.
            self.publish_event(event='parameter', run=run, name=name, value=value,
                               source_t=stamp_ns / NS)
        self.changed.clear()


def main(args=None):
    return run_node(Controller, args)


if __name__ == '__main__':
    main()
