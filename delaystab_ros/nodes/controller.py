"""
controller: the sign-switching feedback law on every state it receives.

A message may hold a block of samples (sim mode, ros.conversions "block"):
the law is applied to each, and the controls go out as one block with the
same tag.

It knows nothing of the delay: the delay lives in the relay (sensor side,
actuator side, or both).  The law is the core's one
``u = -x + alpha g [sign(Y), x]`` (:func:`core.feedback.switching_law`; g = 1
for so(n): the paper's planar law, and the consistent so(3) order;
g = -1/2 for sl(n); ``order: printed`` flips the sign of alpha, the so(3)
product as printed in eq:so3_control, ERRATA 7).  The system is read off the message (its
component names), so one controller serves every system.
"""
from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..core.feedback import feedback, ORDERS
from ..ros import topics
from ..ros.common import Announcements, destroyed_on_error, GraphMember, run_node
from ..ros.conversions import MessageError, msg_to_vectors, NS, RunKey, system_of, vectors_to_cdr
from ..ros.parameters import ParameterSet, Spec


class Controller(GraphMember, Node):
    """The controller node; parameters ``alpha``, ``alphas``, ``order``."""

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        with destroyed_on_error(self):
            self._init_member()
            self.batch = None        # members of the current run (its start event), once known
            self.run = None
            self.params = ParameterSet(self, [
                Spec('alpha', 'double', 1.0, 'gain alpha of the switching term',
                     range=(-100.0, 100.0)),
                Spec('alphas', 'double_array', [],
                     'one alpha per batch member (an ensemble sweep); empty: alpha for all',
                     range=(-100.0, 100.0), max_len=1_000_000, check=self._check_alphas_batch),
                Spec('order', 'string', 'consistent',
                     'consistent: u = -x + alpha x cross sign(y) for so(3) (the planar law); '
                     'printed: the order printed in eq:so3_control', choices=ORDERS),
            ], on_change=self._on_param)
            self.announced = Announcements()
            self.sub = self.subscribe_joint_states(topics.DELAYED_STATE, self._on_state,
                                                   topics.DATA_QOS, 'state', sole_source=True)
            self.subscribe(String, topics.RUN_EVENT, self._on_event, topics.EVENT_QOS)
            self.pub = self.data_publisher(JointState, topics.CONTROL)
            self.watch_types()
            self.systems = {}
            self.changed = []        # parameter changes waiting for their first use
            self.computed = 0

    def _check_alphas_batch(self, value):
        if len(value) and self.batch is not None and len(value) != self.batch:
            return (f'needs one alpha per member: the run has {self.batch} member(s), '
                    f'got {len(value)} values (or [] for alpha on all)')
        return None

    def _on_event(self, msg):
        event = self.read_event(msg)
        if event is None:
            return
        key = RunKey(event['run'], event['key'])
        if event['event'] == 'start' and key == self.run:
            self._adopt(key, event)   # its first states overtook it
        elif event['event'] == 'start':
            # Only announced: the run is the one whose states arrive (a start made up
            # by hand must not set the batch the alphas are checked against).
            self.announced.announce(key, event)
        elif event['event'] == 'end' and key == self.run:
            self.get_logger().info(f'run {key.run} ended: {self.computed} controls computed')
            self.computed = 0

    def _begin(self, key):
        """Begin run ``key`` at its first state: its start event, if it came, says the batch."""
        self.run, self.batch = key, None
        event = self.announced.pop(key, None)
        if event is not None:
            self._adopt(key, event)

    def _adopt(self, key, event):
        """Take the batch of run ``key``; refuse alphas that do not fit it."""
        self.batch = event['batch']
        alphas = self.params['alphas']
        if len(alphas) and len(alphas) != self.batch:
            reason = (f'parameter alphas has {len(alphas)} values but run {key.run} has '
                      f'{self.batch} member(s)')
            self.get_logger().error(f'run {key.run} refused: {reason}')
            self.diagnose('ERROR', f'run {key.run} refused: {reason}', run=key.run)
            self.publish_event(event='refuse', run=key, reason=reason)
            return
        gain = f'{len(alphas)} alphas' if len(alphas) else f"alpha = {self.params['alpha']:g}"
        self.get_logger().info(f'run {key.run}: {gain}, order {self.params["order"]}')

    def _on_param(self, name, value):
        self.changed.append((name, list(value) if name == 'alphas' else value))
        return None

    def _gain(self, rows):
        """Alpha of each row: a block's samples (sim mode) repeat the members' alphas."""
        alphas = self.params['alphas']
        if len(alphas) == 0:
            return self.params['alpha']
        # The members are the run's batch (its start event); until it is known, a
        # message is one sample.
        batch = rows if self.batch is None else self.batch
        if len(alphas) != batch or rows % batch:
            raise MessageError(f'parameter alphas has {len(alphas)} values but the run has '
                               f'{batch} member(s) and the state carries {rows} rows')
        return np.tile(np.asarray(alphas, dtype=float), rows // batch)

    def _on_state(self, msg):
        if not self.sole_source(self.sub):
            return
        try:
            names = tuple(msg.name)
            system = self.systems.get(names)
            if system is None:  # found once per set of names: it is not cheap
                system = system_of(names)
                if len(self.systems) < 64:
                    self.systems[names] = system
            states, stamp_ns, tag = msg_to_vectors(msg, system.component_names)
            if tag.key is not None and tag.run_key != self.run:
                self._begin(tag.run_key)
            alpha = self._gain(states.shape[0])
        except MessageError as exc:
            self.reject('state', str(exc))
            return
        u = feedback(system, states, alpha, self.params['order'])
        # Under the tag it answers: the run and the lockstep step.
        self.pub.publish(vectors_to_cdr(u, system.control_names, stamp_ns, tag.run_key,
                                        field='effort', frame_id=msg.header.frame_id))
        self.computed += 1
        for name, value in self.changed:
            # Effective from this control on; the monitor maps the source stamp
            # to the application time through the plant's /delaystab/applied.
            if tag.key is not None:
                self.publish_event(event='parameter', run=tag.run_key, name=name, value=value,
                                   source_t=stamp_ns / NS)
        self.changed.clear()


def main(args=None):
    return run_node(Controller, args)


if __name__ == '__main__':
    main()
