"""
delay_relay: holds each message for ``delay`` (tau) and passes it on.

Sensor side (default) it delays states (``/delaystab/state`` ->
``/delaystab/delayed_state``); actuator side it delays controls
(``/delaystab/control`` -> ``/delaystab/delayed_control``).  A delayed message
keeps the stamp of the sample it carries.  Before t = tau there is nothing to
pass on: the relay serves the DDE's pre-history phi on [-tau, 0] (constant,
iota+, iota-, iota; built by the core from the run's initial state, with
``alpha`` and the loop's total delay, because the derivative-consistent
slopes depend on both).  An actuator-side relay serves the law applied to
the pre-history, so all placements give the same dynamics.

In ``sim`` mode the delay is a whole number of steps: tau is rounded to the
nearest multiple of h (``core.sampled.delay_steps``) and the effective value
is published with every change.  It keeps ``max_delay`` worth of samples, so
``delay`` can change at runtime anywhere in [0, max_delay].
"""
from __future__ import annotations

import heapq

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..core.feedback import feedback, ORDERS
from ..core.history import KINDS, make_history
from ..core.sampled import delay_steps
from ..core.systems import system_from_config
from ..ros import topics
from ..ros.common import (Announcements, clock_name, destroyed_on_error, EarlyBuffer, GraphMember,
                          run_node, steady_ns)
from ..ros.conversions import (held_bytes, MessageError, msg_to_block, msg_to_vectors, NS,
                               parse_tag, PRIME, retag_cdr, RunKey, vectors_to_cdr)
from ..ros.parameters import ParameterSet, Spec

MAX_PENDING = 64
JITTERS = ('none', 'uniform', 'normal', 'exponential')


class DelayRelay(GraphMember, Node):
    """The delay relay node; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('delay_relay', **kwargs)
        with destroyed_on_error(self):
            self._init_member()
            self.params = ParameterSet(self, [
                Spec('max_delay', 'double', 1.0, 'largest delay the relay keeps history for [s]',
                     range=(0.0, 100.0), read_only=True),
                Spec('delay', 'double', 0.1, 'delay tau this relay adds [s], at most max_delay',
                     range=(0.0, 'max_delay'), check=self._check_delay),
                Spec('side', 'string', 'sensor',
                     'sensor: delays states; actuator: delays controls',
                     choices=('sensor', 'actuator'), read_only=True),
                Spec('history', 'string', 'iota+', 'pre-history phi on [-tau, 0]',
                     choices=KINDS),
                Spec('history_delay', 'double', 0.0,
                     "the loop's total delay the history is built for (0: this relay's delay); "
                     'set it when the delay is split between two relays', range=(0.0, 100.0)),
                Spec('alpha', 'double', 1.0,
                     'alpha the iota slopes (and an actuator-side pre-history) are built with; '
                     "must match the controller's", range=(-100.0, 100.0)),
                Spec('order', 'string', 'consistent', 'law order for an actuator-side pre-history',
                     choices=ORDERS),
                Spec('mode', 'string', 'sim', 'sim: release on the step that is delay later; '
                     'wall: release delay (+ jitter) after the source stamp on the steady clock',
                     choices=('sim', 'wall'), read_only=True),
                Spec('jitter', 'string', 'none',
                     'wall mode: extra hold drawn per message: none, uniform [0, jitter_scale], '
                     'normal (|N(0, jitter_scale)|), exponential (mean jitter_scale)',
                     choices=JITTERS),
                Spec('jitter_scale', 'double', 0.0, 'wall mode: jitter scale [s]',
                     range=(0.0, 10.0)),
                Spec('drop_rate', 'double', 0.0, 'wall mode: fraction of messages lost',
                     range=(0.0, 1.0)),
                Spec('seed', 'integer', 0,
                     'wall mode: seed of jitter and drops (per run: seed + run)',
                     range=(0, 2 ** 31 - 1)),
                Spec('release_period', 'double', 5e-4,
                     'wall mode: how often due messages are checked for release [s] (each input '
                     'also releases what is due)', range=(1e-5, 0.1), read_only=True),
                Spec('max_buffer_bytes', 'integer', 1 << 30,
                     'most bytes of messages held for the delay (history, wall-mode queue); a run '
                     'that needs more is refused, a wall-mode message beyond it is dropped',
                     range=(1 << 16, 1 << 40), read_only=True),
                Spec('max_early_bytes', 'integer', 64 << 20,
                     'most bytes of inputs held for a run whose start event has not arrived '
                     '(more are dropped with a WARN)', range=(0, 1 << 36), read_only=True),
            ], on_change=self._on_param)
            self.mode = self.params['mode']
            if self.mode == 'wall' and self.uses_sim_time():
                raise ValueError('mode: wall holds messages on real time: use_sim_time must be '
                                 'false')
            self.queue = []          # wall mode: (due steady ns, sequence, message)
            self.sequence = 0
            self.stats = {'released': 0, 'dropped': 0, 'prehistory': 0}
            if self.mode == 'wall':
                self.wall_timer(self.params['release_period'], self._release_due)
                self.wall_timer(1.0, self._publish_stats)
            self.side = self.params['side']
            in_topic, out_topic = ((topics.STATE, topics.DELAYED_STATE) if self.side == 'sensor'
                                   else (topics.CONTROL, topics.DELAYED_CONTROL))
            self.pub = self.data_publisher(JointState, out_topic)
            self.sub = self.subscribe_joint_states(in_topic, self._on_input, topics.DATA_QOS,
                                                   'input', sole_source=True)
            self.events_sub = self.subscribe(String, topics.RUN_EVENT, self._on_event,
                                             topics.EVENT_QOS)
            self.watch_types()
            self.runs = Announcements()   # RunKey -> start event no input has confirmed yet
            self.run = None          # config of the run being relayed
            self.pending = EarlyBuffer(MAX_PENDING, self.params['max_early_bytes'])
            self.late_inputs = 0
            self.ring = np.empty((1, 1, 1))   # sim mode: the inputs by step (_start)
            self.last = None         # ((k, b), message out): a repeated input is answered again
            self.changed = []

    # -- parameters ---------------------------------------------------------
    def _check_delay(self, value):
        max_delay = self.get_parameter('max_delay').value if self.has_parameter('max_delay') \
            else value
        if value > max_delay:
            return f'must be in [0, max_delay = {max_delay}], got {value!r}'
        return None

    def _on_param(self, name, value):
        self.changed.append((name, value))
        if name == 'delay' and self.run is not None:
            self.run['d'] = delay_steps(value, self.run['h'])
        return None

    # -- runs ---------------------------------------------------------------
    def _on_event(self, msg):
        event = self.read_event(msg)
        if event is None:
            return
        run = RunKey(event['run'], event['key'])
        current = self.run is not None and self.run['key'] == run
        if event['event'] == 'end' and current:
            self._publish_stats()
            if self.mode == 'sim':
                last = self.next_in - 1 if self.last is not None else None
                self.get_logger().info(f'run {run.run} ended: relayed steps 0..{last}')
            else:
                self.get_logger().info(f"run {run.run} ended: {self.stats['released']} "
                                       f"released, {self.stats['dropped']} dropped")
            return
        if event['event'] == 'wall_start':
            # The run's t = 0: a relay (re)started mid-run must not take its first
            # input for t = 0 and serve the pre-history again.
            t0 = int(event['t0_ns'])
            if run in self.runs:
                self.runs[run]['wall_t0_ns'] = t0
            if current and self.run['t0_ns'] is None:
                self.run['t0_ns'] = t0
            return
        if event['event'] != 'start':
            return
        # A start event is only announced here: the run begins when its first
        # input (from the one publisher on the input topic) carries its key, so
        # a start event made up by hand changes nothing.
        self.runs.announce(run, event)
        for m in self.pending.take(run):
            self._on_input(m)

    def _start(self, cfg):
        self.run = dict(cfg)
        self.run['key'] = RunKey(cfg['run'], cfg['key'])
        system = system_from_config(cfg)
        p = np.asarray(cfg['initial_state'], dtype=float).reshape(-1, system.dim)
        self.run['system'] = system
        self.run['h'] = cfg['step_ns'] / NS
        total = self.params['history_delay'] or self.params['delay']
        self.run['phi'] = make_history(system, p, self.params['history'],
                                       alpha=self.params['alpha'], delay=total,
                                       order=self.params['order'])
        self.run['upstream'] = max(total - self.params['delay'], 0.0)
        # Start events from before blocks existed name none: one sample a message.
        self.run['block'] = int(cfg.get('block', 1))
        self.run['block_bytes'] = int(cfg.get('block_bytes', topics.BLOCK_BYTES_DEFAULT))
        keep = delay_steps(self.params['max_delay'], self.run['h']) + 2
        if self.side == 'actuator':
            # Its inputs are the sensor side's blocks: room for the delay and one block
            # beside it, written before the oldest sample it needs is read.
            keep += topics.release_count(self.run['block'], self.run['block_bytes'],
                                         topics.BLOCK_MAX, int(cfg['batch']), system.dim)
        self.run['message_bytes'] = 8 * int(cfg['batch']) * system.dim + 256
        self.run['refused'] = self._refusal(cfg, keep)
        width = system.dim if self.side == 'sensor' else system.n_x
        # The inputs of the last ``keep`` steps by step (slot j mod keep), with stamps.
        self.ring = np.empty((keep if self.mode == 'sim' and not self.run['refused'] else 1,
                              int(cfg['batch']), width))
        self.ring_stamps = np.zeros(len(self.ring), dtype=np.int64)
        self.ring_first = None   # the first step this relay got (> 0 after a restart mid-run)
        self.next_in = 0
        self.run['d'] = delay_steps(self.params['delay'], self.run['h'])
        self.run['d_up'] = delay_steps(self.run['upstream'], self.run['h'])
        self.last = None
        self.queue = []
        self.stats = {'released': 0, 'dropped': 0, 'prehistory': 0}
        self.rng = np.random.default_rng(self.params['seed'] + int(cfg['run']))
        self.run['t0_ns'] = cfg.get('wall_t0_ns') if cfg.get('mode') == 'wall' else 0
        self.last_stamp = None
        clock = clock_name(self)
        if self.run['refused']:
            text = f"run {cfg['run']} refused: {self.run['refused']}"
            self.get_logger().error(text)
            self.diagnose('ERROR', text, run=cfg['run'])
            self.publish_event(event='refuse', run=self.run['key'], reason=self.run['refused'])
        else:
            self.get_logger().info(
                f"run {cfg['run']}: relaying {self.side} side, delay {self.params['delay']:g} s, "
                f"history {self.params['history']}, mode {self.mode}")
        self.publish_event(event='relay', run=self.run['key'], side=self.side, mode=self.mode,
                           clock=clock,
                           delay=self.params['delay'],
                           effective_delay=(self.run['d'] * self.run['h'] if self.mode == 'sim'
                                            else self.params['delay']),
                           jitter=self.params['jitter'], jitter_scale=self.params['jitter_scale'],
                           drop_rate=self.params['drop_rate'])

    def _refusal(self, cfg, keep):
        """Why this relay cannot take part in the run ``cfg``, or None."""
        if cfg['mode'] != self.mode:
            return (f"the plant runs mode {cfg['mode']}, {self.get_name()} mode {self.mode} "
                    '(set mode on both)')
        clock = clock_name(self)
        if cfg['clock'] != clock:
            return (f"the plant reads {cfg['clock']} time, {self.get_name()} {clock} time "
                    '(set use_sim_time alike on every node)')
        need = keep * self.run['message_bytes']
        if need > self.params['max_buffer_bytes']:
            return (f"max_delay history of {keep} samples x {self.run['message_bytes']} bytes "
                    f'= {need} bytes is more than max_buffer_bytes = '
                    f"{self.params['max_buffer_bytes']}")
        return None

    def _on_input(self, msg):
        try:
            tag = parse_tag(msg.header.frame_id)
        except MessageError as exc:
            self.reject('input', str(exc))
            return
        if not self.sole_source(self.sub):
            return
        run = tag.run_key
        if self.run is not None and run.run < self.run['run'] and \
                run not in self.runs:
            self.late_inputs += 1
            return  # a straggler of a finished run must not wipe the current one
        if self.run is None or run != self.run['key']:
            if run not in self.runs:
                self._hold(run, msg)
                return
            self._start(self.runs.pop(run))
        cfg = self.run
        if cfg['refused']:
            return
        names, field = self._names()
        if self.mode == 'wall':
            try:  # checked here, then passed on with its values as they came (retag_cdr)
                _, stamp_ns, _ = msg_to_vectors(msg, names, field, batch=cfg['batch'])
            except MessageError as exc:
                self.reject('input', str(exc))
                return
            if tag.step == PRIME:
                self._answer_primer(stamp_ns)
            else:
                self._wall_input(msg, stamp_ns, tag.step)
            return
        try:
            block, stamp_ns, _ = msg_to_block(msg, names, field, cfg['batch'], len(self.ring) - 1)
        except MessageError as exc:
            self.reject('input', str(exc))
            return
        k, b = tag.step, len(block)
        if k is None:
            self.reject('input', f'sim mode needs the lockstep step in the run tag, got '
                                 f'{msg.header.frame_id!r}')
            return
        if self.side == 'sensor' and stamp_ns != k * cfg['step_ns']:
            self.reject('input', f'stamp {stamp_ns / NS:.9f} s is not the time of step {k}')
            return
        if self.last is not None:
            if (k, b) == self.last[0]:
                self.pub.publish(self.last[1])  # the plant asked again after a peer loss
                return
            if k != self.next_in:
                what = 'went backwards' if k < self.next_in else 'skipped steps'
                self.reject('input', f'stamp {what}: step {k} after step {self.next_in - 1}')
                return
        self._keep(k, block, stamp_ns)
        # The sensor side answers the plant's state k + b - 1 with the controls'
        # samples from that step on; the actuator side shifts the controls it got.
        first = k + b - 1 if self.side == 'sensor' else k
        count = topics.release_count(cfg['block'], cfg['block_bytes'], cfg['d'], cfg['batch'],
                                     cfg['system'].dim) if self.side == 'sensor' else b
        out = self._release(first, count)
        if out is None:
            return
        self.last = ((k, b), out)
        self.pub.publish(out)
        for name, value in self.changed:
            self.publish_event(event='parameter', run=cfg['key'], name=name, value=value,
                               t=first * cfg['h'], step=int(first),
                               effective_delay=cfg['d'] * cfg['h'])
        self.changed.clear()

    def _hold(self, key, msg):
        size = held_bytes(msg)
        refused = self.pending.hold(key, msg, size)
        if refused:
            self.reject('input', refused)

    # -- wall mode --------------------------------------------------------------
    def _wall_input(self, msg, stamp_ns, step):
        cfg = self.run
        if self.last_stamp is not None and stamp_ns <= self.last_stamp:
            self.reject('input', f'stamp went backwards: {stamp_ns / NS:.9f} s after '
                                 f'{self.last_stamp / NS:.9f} s')
            return
        self.last_stamp = stamp_ns
        if cfg['t0_ns'] is None:
            cfg['t0_ns'] = stamp_ns  # the run's first sample is t = 0
        t_run = (stamp_ns - cfg['t0_ns']) / NS
        delay = self.params['delay']
        names, field = self._names()
        if t_run < delay:
            # No sample is delay old yet: the loop runs on the pre-history, due now.
            if self.side == 'sensor':
                pre, pre_t = cfg['phi'](t_run - delay), t_run - delay
            else:
                pre_t = t_run - delay - cfg['upstream']
                pre = feedback(cfg['system'], cfg['phi'](pre_t), self.params['alpha'],
                               self.params['order'])
            self.stats['prehistory'] += 1
            self._enqueue(vectors_to_cdr(pre, names, cfg['t0_ns'] + int(round(pre_t * NS)),
                                         cfg['key'], field=field), stamp_ns)
        self._enqueue(retag_cdr(msg, cfg['key'], field, step=step),
                      stamp_ns + int(round(delay * NS)))
        self._release_due()

    def _answer_primer(self, stamp_ns):
        """
        Answer with the pre-history sample for t = 0, at once (no hold, jitter or loss).

        It only proves the loop is up before the plant starts its clock.
        """
        cfg = self.run
        names, field = self._names()
        if self.side == 'sensor':
            values = cfg['phi'](-self.params['delay'])
        else:
            values = feedback(cfg['system'], cfg['phi'](-self.params['delay'] - cfg['upstream']),
                              self.params['alpha'], self.params['order'])
        self.pub.publish(vectors_to_cdr(values, names, stamp_ns, cfg['key'], field=field,
                                        step=PRIME))

    def _enqueue(self, msg, due_sys_ns):
        if self.params['drop_rate'] > 0 and self.rng.random() < self.params['drop_rate']:
            self.stats['dropped'] += 1
            return
        if (len(self.queue) + 1) * self.run['message_bytes'] > self.params['max_buffer_bytes']:
            self.stats['dropped'] += 1
            self.reject('input', f'{len(self.queue)} messages already held fill '
                                 f"max_buffer_bytes = {self.params['max_buffer_bytes']}: dropped")
            return
        due_sys_ns += int(round(self._jitter() * NS))
        # Stamps are ROS (system) time; the wait itself runs on the steady clock.  The
        # system clock is read first: time passing between the two reads then makes
        # the hold longer, never shorter than the delay.
        now_sys = self.get_clock().now().nanoseconds
        due = steady_ns() + (due_sys_ns - now_sys)
        self.sequence += 1
        heapq.heappush(self.queue, (due, self.sequence, msg))

    def _jitter(self):
        kind, scale = self.params['jitter'], self.params['jitter_scale']
        if kind == 'none' or scale == 0:
            return 0.0
        if kind == 'uniform':
            return float(self.rng.uniform(0.0, scale))
        if kind == 'normal':
            return float(abs(self.rng.normal(0.0, scale)))
        return float(self.rng.exponential(scale))

    def _release_due(self):
        now = steady_ns()
        while self.queue and self.queue[0][0] <= now:
            self.pub.publish(heapq.heappop(self.queue)[2])
            self.stats['released'] += 1

    def _publish_stats(self):
        if self.run is not None and self.mode == 'wall':
            self.publish_event(event='relay_stats', run=self.run['key'], queued=len(self.queue),
                               **self.stats)

    def _names(self):
        system = self.run['system']
        return ((system.component_names, 'position') if self.side == 'sensor'
                else (system.control_names, 'effort'))

    def _keep(self, k, block, stamp_ns):
        """Hold the inputs of steps k .. k + b - 1 (sample i stamped ``stamp_ns + i h``)."""
        b = len(block)
        if b == 1:
            slot = k % len(self.ring)
            self.ring[slot], self.ring_stamps[slot] = block[0], stamp_ns
            self.ring_first = k if self.ring_first is None else self.ring_first
            self.next_in = k + 1
            return
        done = 0
        for lo, hi in self._slots(k, b):
            self.ring[lo:hi] = block[done:done + hi - lo]
            self.ring_stamps[lo:hi] = stamp_ns + (done + np.arange(hi - lo)) * self.run['step_ns']
            done += hi - lo
        if self.ring_first is None:
            self.ring_first = k
        self.next_in = k + b

    def _slots(self, k, b):
        """Ring slots of steps k .. k + b - 1, as one or two (lo, hi) slices."""
        L = len(self.ring)
        lo = k % L
        return [(lo, lo + b)] if lo + b <= L else [(lo, L), (0, lo + b - L)]

    def _release(self, first, count):
        """Make the message of the samples for steps ``first .. first + count - 1`` (or None)."""
        cfg = self.run
        system, h_ns = cfg['system'], cfg['step_ns']
        oldest = max(self.ring_first, self.next_in - len(self.ring))
        if count == 1 and first - cfg['d'] >= oldest:
            # One sample a message, past the pre-history: the arithmetic below without
            # its index arrays, which cost more than the sample.
            slot = (first - cfg['d']) % len(self.ring)
            values = self.ring[slot]
            names, field = self._names()
            return vectors_to_cdr(values, names, int(self.ring_stamps[slot]), cfg['key'],
                                  field=field, step=first)
        j = first + np.arange(count) - cfg['d']
        if np.any((j >= 0) & (j < oldest)):
            # Only after a restart mid-run: the samples the delay needs are gone.
            self.diagnose('ERROR', f'no sample for step {int(j[0])} (relay started mid-run at '
                                   f'step {self.ring_first}); reset the plant for a new run',
                          run=cfg['run'])
            return None
        first_j = int(j[0])
        # Slices, not an index array: an ensemble's block is megabytes.
        slots = self._slots(first_j, count)
        if len(slots) > 1:
            values = np.concatenate([self.ring[lo:hi] for lo, hi in slots])
        else:   # a view: the message below copies it once (a copy only where history goes in)
            values = self.ring[slots[0][0]:slots[0][1]]
            if j[0] < 0:
                values = values.copy()
        stamp_ns = int(self.ring_stamps[first_j % len(self.ring)])
        for i in np.flatnonzero(j < 0):
            if self.side == 'sensor':
                values[i], stamp = cfg['phi'](j[i] * cfg['h']), j[i] * h_ns
            else:
                # The controller's answer to the pre-history, computed here because
                # the controller only ever saw t >= 0.
                source = j[i] - cfg['d_up']
                values[i] = feedback(system, cfg['phi'](source * cfg['h']),
                                     self.params['alpha'], self.params['order'])
                stamp = source * h_ns
            if i == 0:
                stamp_ns = int(stamp)
        names, field = self._names()
        return vectors_to_cdr(values.reshape(-1, values.shape[-1]), names, stamp_ns, cfg['key'],
                              field=field, step=first)


def main(args=None):
    return run_node(DelayRelay, args)


if __name__ == '__main__':
    main()
