"""
The wall-mode plant's driver: ticks of the steady clock, on real latencies.

At every tick the plant integrates exactly over the real time elapsed since
the last one, under the control it held, and publishes the state; a control
applies from the tick after it arrived, so the delay around the loop is the
one the machine and the network really have (measured, not assumed).  A tick
that comes late is counted; a control that has not been refreshed for
``stale_after`` is held (or zeroed, ``stale_control``) and counted.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .common import steady_ns
from .conversions import NS, PRIME, vectors_to_cdr
from .events import MAX_TEXT
from .plant_run import PlantRun

WALL_SETTLE_NS = 2_000_000_000
PRIME_RETRY_S = 0.05
WALL_APPLIED_FLUSH_NS = 50_000_000  # applied records wait at most this long


def _no_counts() -> dict:
    """Return zero of each count a wall run keeps."""
    return {'missed_ticks': 0, 'late_ticks': 0, 'stale_ticks': 0, 'out_of_order_controls': 0}


@dataclass(eq=False)
class WallRun:
    """
    What the ticks keep for one run.

    Attributes
    ----------
    control : ndarray, shape (batch, n)
        The newest control received (the primer's answer at t = 0).
    run_ns : int
        Steady time integrated since t = 0.
    started : bool
        The loop answered a priming state and t = 0 has been.
    applied_u : ndarray or None
        The control applied over the interval to the next tick (``control``,
        or zero when stale and ``stale_control`` is zero).
    counts : dict
        missed_ticks, late_ticks, stale_ticks, out_of_order_controls: the end
        event carries them.

    """

    control: np.ndarray
    run_ns: int = 0
    started: bool = False
    last_tick_ns: Optional[int] = None
    control_source_ns: Optional[int] = None   # source stamp of the control held
    control_arrival_ns: Optional[int] = None  # steady time it arrived
    control_arrival_sys: Optional[int] = None
    fresh: bool = False                       # arrived since the last tick
    primer: Optional[np.ndarray] = None       # the loop's answer to the priming state
    applied_u: Optional[np.ndarray] = None
    ticks_reported_ns: int = 0
    ticks_reported: tuple = (0, 0)
    counts: dict = field(default_factory=_no_counts)


class WallClockDriver:
    """
    Ticks the plant's run on the steady clock (``mode: wall``).

    Parameters
    ----------
    plant : Plant
        The node (nodes.plant) whose runs this drives: its topics, its
        parameters and the things both modes share (publishing a state,
        ending a run, reporting a missing peer).

    Raises
    ------
    ValueError
        If the plant runs on sim time: sim time only moves when a sim-mode
        plant steps.

    """

    # Autostart: let DDS finish matching the other endpoints (parameter services,
    # logging, events) too: that burst stalls every process for tens of ms.
    settle_ns = WALL_SETTLE_NS
    most_controls = 1  # a control a message: each is applied at its own tick

    def __init__(self, plant):
        """Drive ``plant``'s runs; its ticker starts now, and waits for a run."""
        if plant.uses_sim_time():
            raise ValueError('mode: wall runs on real time: use_sim_time must be false '
                             '(sim time only moves when a sim-mode plant steps)')
        self.plant = plant
        self.current: Optional[WallRun] = None
        self.offered_ns = 0       # steady time the last priming state went out
        self.monitor_lost = False
        self.ticker = plant.wall_timer(plant.h, self._tick)

    # -- the plant's calls ----------------------------------------------------
    def prepare(self, run: PlantRun):
        """Start ``run``'s ticks afresh: no control yet; t0 is the start's until t = 0 is."""
        run.t0_ns = self.plant.get_clock().now().nanoseconds
        self.current = WallRun(control=np.zeros((run.state.shape[0], self.plant.system.n_x)))

    def start(self):
        """Leave the run just announced to the ticks, which prime the loop and start it."""

    def release(self):
        """Do nothing: wall time does not wait, so there is no runner's hold to lift."""

    def t_now(self) -> float:
        """Run time of the current state [s]: the steady time integrated."""
        return self.current.run_ns / NS

    def end(self, run: PlantRun):
        """Let ``run`` end; no closing state waits for an answer."""
        run.closing_answered = True

    def end_counts(self) -> dict:
        """Return the tick and control counts of the run, for its end event."""
        return self.current.counts

    def refresh_graph(self):
        """Do nothing: there is nothing of the graph to re-read between runs."""

    def on_progress(self, node: str, step: int):
        """Do nothing with an observer's progress: wall time does not wait for it."""

    # -- the ticks ------------------------------------------------------------------
    def on_control(self, u, source_ns: int, step):
        """
        Take a control of this run, from the loop's one publisher.

        The newest sample by source stamp is held for the next tick.  ``u`` is a
        block of one (wall mode has no blocks: :attr:`most_controls`).
        """
        u = u[0]
        plant, run, wall = self.plant, self.plant.run, self.current
        if not run.running:
            run.late_controls += 1
            return
        if step == PRIME:
            if not wall.started and wall.primer is None:
                wall.primer = u
            return
        if source_ns > plant.get_clock().now().nanoseconds:
            plant.reject('control', f'source stamp {source_ns / NS:.9f} s is in the future')
            return
        if wall.control_source_ns is not None and source_ns <= wall.control_source_ns:
            # Jitter reorders messages; the newest sample is the one to apply.
            wall.counts['out_of_order_controls'] += 1
            return
        wall.control = u
        wall.control_source_ns = source_ns
        wall.control_arrival_ns = steady_ns()
        wall.control_arrival_sys = plant.get_clock().now().nanoseconds
        wall.fresh = True
        plant.peer_answered()

    def _tick(self):
        """Integrate over the real elapsed time under the held control, publish."""
        plant = self.plant
        if not plant.running:
            return
        run, wall = plant.run, self.current
        now = steady_ns()
        if not wall.started:
            self.begin(now)
            return
        dt_ns = now - wall.last_tick_ns
        wall.last_tick_ns = now
        ticks = dt_ns / plant.h_ns
        if ticks > 1.5:
            wall.counts['missed_ticks'] += int(round(ticks)) - 1
        if ticks > 1.2:
            wall.counts['late_ticks'] += 1
        # Exact under the control held since the last tick, over the time that really passed.
        run.state = plant.system.step_held(run.state, wall.applied_u, dt_ns / NS)
        wall.run_ns += dt_ns
        run.k += 1
        self.apply_and_publish(now)
        if wall.run_ns >= run.n_steps * plant.h_ns:
            plant.end_run()

    def begin(self, now: int):
        """
        Bring the run to t = 0, at a tick before it.

        Wait for the peers, prime the loop, then start at the first tick that
        has the primer's answer.
        """
        plant, run, wall = self.plant, self.plant.run, self.current
        missing = plant.peers_missing(by_name=True)
        if missing:
            if (now - run.sent_ns) / NS > plant.params['peer_wait']:
                text = '; '.join(missing)
                plant.get_logger().error(f'run {run.run_id} not started: missing {text}')
                plant.diagnose('ERROR', f'missing peer: {text}', run=run.run_id)
                plant.end_run(error=f'peers missing at start: {text}'[:MAX_TEXT])
            return
        if wall.primer is None:
            # Prime the loop before t = 0: the first messages over freshly
            # matched DDS endpoints are slow (tens of ms), and a plant that
            # ticked meanwhile would run open-loop. The relay answers a
            # priming state at once with the pre-history phi(-tau).
            if (now - self.offered_ns) / NS > PRIME_RETRY_S:
                plant.state_pub.publish(vectors_to_cdr(
                    run.state, plant.system.component_names,
                    plant.get_clock().now().nanoseconds, run.key, step=PRIME))
                self.offered_ns = now
            if (now - run.sent_ns) / NS > plant.params['peer_wait']:
                plant.diagnose('ERROR', 'the loop never answered a priming state',
                               run=run.run_id)
                plant.end_run(error='no answer to the priming state within peer_wait')
            return
        wall.started = True
        wall.last_tick_ns = now
        run.t0_ns = plant.get_clock().now().nanoseconds
        # The answer to the primer is the control for t = 0: K(phi(-tau)).
        wall.control = wall.primer
        wall.control_arrival_ns = now
        plant.publish_event(event='wall_start', run=run.key, t0_ns=run.t0_ns)
        self.apply_and_publish(now)

    def apply_and_publish(self, now: int):
        """
        Choose the control to the next tick and publish the state.

        A control new since the last tick is also kept as an applied record.
        """
        plant, run, wall = self.plant, self.plant.run, self.current
        stale = (wall.control_arrival_ns is None or
                 (now - wall.control_arrival_ns) / NS > plant.params['stale_after'])
        if stale:
            wall.counts['stale_ticks'] += 1
        zero = stale and plant.params['stale_control'] == 'zero'
        wall.applied_u = np.zeros_like(wall.control) if zero else wall.control
        t_sys = plant.get_clock().now().nanoseconds
        if wall.fresh:
            wall.fresh = False
            # Batched as in sim mode: a message per tick to the monitor alone cost it
            # a tenth of a core at 1 kHz (benchmarks/bench_wall_load.py).
            run.hold_applied((t_sys / NS, wall.control_source_ns / NS,
                              wall.control_arrival_sys / NS), wall.control, now)
        if run.applied_times and (len(run.applied_times) >= plant.params['applied_every'] or
                                  now - run.applied_since_ns >= WALL_APPLIED_FLUSH_NS):
            plant.flush_applied()
        # Stamped with ROS (system) time, the clock the relay and the monitor read:
        # t0 + the steady time integrated would drift from it by the clock's slew.
        # State 0 is the run's t0 exactly, so every reader agrees on t = 0.
        plant.publish_state(run.t0_ns if run.k == 0 else plant.get_clock().now().nanoseconds)

    # -- the watchdog ---------------------------------------------------------------
    def watch(self):
        """
        Look after the run, at every watchdog tick of a run.

        The plant keeps ticking on the held control; a silent control topic is
        still a lost peer, said once until it answers again.
        """
        plant, wall = self.plant, self.current
        if wall.started:
            plant.report_missing(steady_ns() - (wall.control_arrival_ns or plant.run.sent_ns))
            self.watch_monitor()
            self.report_ticks()

    def report_ticks(self):
        """Say, once a second, the ticks missed or late since the last report."""
        plant, wall = self.plant, self.current
        now = steady_ns()
        if now - wall.ticks_reported_ns < NS:
            return
        wall.ticks_reported_ns = now
        counts = (wall.counts['missed_ticks'], wall.counts['late_ticks'])
        missed, late = (c - r for c, r in zip(counts, wall.ticks_reported))
        wall.ticks_reported = counts
        if missed or late:
            text = f'{missed} tick(s) missed and {late} late in the last second'
            plant.get_logger().warning(f'{text} (run {plant.run_id}, t = {plant.t_now():.3f} '
                                       f's; {counts[0]} missed in all)')
            plant.diagnose('WARN', text, missed_ticks=counts[0], late_ticks=counts[1],
                           t=plant.t_now())

    def watch_monitor(self):
        """
        Say a monitor that has gone silent, and when it is back.

        The monitor sends nothing to the plant but its diagnostics (4 Hz during
        a run); their silence is how a killed monitor shows within
        peer_timeout, long before DDS drops its endpoints.
        """
        plant = self.plant
        if not plant.params['require_monitor'] or plant.monitor_seen_ns is None:
            return
        silent = (steady_ns() - plant.monitor_seen_ns) / NS
        if silent > plant.params['peer_timeout'] and not self.monitor_lost:
            self.monitor_lost = True
            text = f'the monitor (no diagnostics for {silent:.1f} s)'
            plant.get_logger().error(f'wall loop at t = {plant.t_now():.6f}: missing {text}')
            plant.diagnose('ERROR', f'missing peer: {text}', t=plant.t_now(),
                           run=plant.run_id)
            plant.publish_event(event='peer_missing', run=plant.run_key,
                                peer=text[:MAX_TEXT], t=plant.t_now(), silent_for=silent)
        elif silent <= plant.params['peer_timeout'] and self.monitor_lost:
            self.monitor_lost = False
            plant.diagnose('OK', f'the monitor is back; run {plant.run_id} continues')
