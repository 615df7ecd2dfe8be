"""The experiment runner: the whole graph in one process, one run, its record.

``run_graph`` builds plant, controller, delay relay(s) and monitor in one
rclpy Context (its own domain id), spins them on the chosen executor until the
plant's run is over and the monitor has written its summary, and returns the
record.  A schedule of parameter changes ``(time, node, parameter, value)`` is
applied at step boundaries by holding the plant there, through the nodes' own
parameter validation: replaying the schedule the monitor recorded gives the
same run bit for bit.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.task import Future
from rclpy.parameter import Parameter

from .nodes.controller import Controller
from .nodes.delay_relay import DelayRelay
from .nodes.monitor import Monitor
from .nodes.plant import Plant
from .ros import topics
from .ros.common import EXECUTORS, keep_large_buffers, make_executor  # noqa: F401

PLACEMENTS = ('sensor', 'actuator', 'split')


class RunError(RuntimeError):
    pass


@dataclass
class RunResult:
    summary: dict
    directory: str
    wall_time: float
    steps: int
    parameters: dict = field(default_factory=dict)

    def trajectory(self, member=0):
        """(t, states) of one recorded member, read back from trajectory.csv."""
        return read_trajectory(self.directory, member)

    def events(self):
        return read_events(self.directory)


def read_trajectory(directory, member=0):
    data = np.loadtxt(os.path.join(directory, 'trajectory.csv'), delimiter=',', skiprows=1,
                      ndmin=2)
    rows = data[data[:, 1] == member]
    return rows[:, 0], rows[:, 2:]


def read_events(directory):
    import json
    path = os.path.join(directory, 'events.jsonl')
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def _overrides(values: dict):
    return [Parameter(k, value=v) for k, v in values.items()]


def reserve_domain_id(stack):
    """A DDS domain id no other run on this machine holds, kept until ``stack`` closes."""
    from domain_coordinator import domain_id
    return stack.enter_context(domain_id())


def run_graph(params: dict, *, executor='events', placement='sensor', split=0.5,
              schedule=(), domain_id=None, progress=False, timeout=600.0,
              extra_nodes=()) -> RunResult:
    """Run the graph once.

    Parameters
    ----------
    params : dict
        ``{node: {parameter: value}}`` for ``plant``, ``controller``,
        ``delay_relay``, ``monitor`` (as from a params file).
    placement : {'sensor', 'actuator', 'split'}
        Where the delay sits; ``split`` puts ``split * delay`` on the sensor
        side and the rest on the actuator side.
    schedule : sequence of (time, node, parameter, value)
        Parameter changes applied when the plant reaches ``time`` (rounded to
        a step).
    extra_nodes : sequence of callables ``context -> Node``
        More nodes spun with the graph (a parameter client, a recorder).
    """
    if placement not in PLACEMENTS:
        raise ValueError(f'placement must be one of {PLACEMENTS}, got {placement!r}')
    params = {k: dict(v) for k, v in params.items()}
    wall = params.get('plant', {}).get('mode', 'sim') == 'wall'
    for name in ('plant', 'controller', 'delay_relay', 'monitor'):
        params.setdefault(name, {})
        # Sim mode: every node on the plant's /clock. Wall mode: ROS time is system time.
        params[name].setdefault('use_sim_time', not wall)
        if name in ('plant', 'delay_relay'):
            params[name].setdefault('mode', 'wall' if wall else 'sim')
    keep_large_buffers()  # an ensemble's messages are large: see ros.common
    stack = contextlib.ExitStack()
    ctx = Context()
    rclpy.init(context=ctx,
               domain_id=reserve_domain_id(stack) if domain_id is None else domain_id)
    nodes = []
    try:
        relay_p = params['delay_relay']
        delay = float(relay_p.get('delay', 0.1))
        relays = []
        plant_args = []
        ctrl_args = []
        if placement == 'sensor':
            relays.append(('delay_relay', dict(relay_p, side='sensor')))
        elif placement == 'actuator':
            relays.append(('delay_relay', dict(relay_p, side='actuator')))
            ctrl_args += ['-r', f'{topics.DELAYED_STATE}:={topics.STATE}']
            plant_args += ['-r', f'{topics.CONTROL}:={topics.DELAYED_CONTROL}']
        else:
            d1 = split * delay
            relays.append(('delay_relay_sensor', dict(relay_p, side='sensor', delay=d1,
                                                      history_delay=delay)))
            relays.append(('delay_relay_actuator', dict(relay_p, side='actuator',
                                                        delay=delay - d1, history_delay=delay)))
            plant_args += ['-r', f'{topics.CONTROL}:={topics.DELAYED_CONTROL}']
        plant_p = dict(params['plant'], autostart=False)
        # The plant repeats the applied controls the monitor is asked to write.
        plant_p.setdefault('applied_members', int(params['monitor'].get('record_members', 16)))
        monitor = Monitor(context=ctx, parameter_overrides=_overrides(params['monitor']))
        nodes.append(monitor)
        for name, p in relays:
            nodes.append(DelayRelay(context=ctx, parameter_overrides=_overrides(p),
                                    cli_args=['--ros-args', '-r', f'__node:={name}']))
        ctrl = Controller(context=ctx, parameter_overrides=_overrides(params['controller']),
                          cli_args=['--ros-args', *ctrl_args] if ctrl_args else None)
        nodes.append(ctrl)
        plant = Plant(context=ctx, parameter_overrides=_overrides(plant_p),
                      cli_args=['--ros-args', *plant_args] if plant_args else None)
        nodes.append(plant)
        by_name = {n.get_name(): n for n in nodes}
        nodes.extend(factory(ctx) for factory in extra_nodes)
        ex = make_executor(executor, ctx)
        for n in nodes:
            ex.add_node(n)
        done = {}
        wake = [Future()]

        def note(key):
            def hook(value):
                done.setdefault(key, value)
                wake[0].set_result(key)
            return hook
        monitor.on_finish = note('summary')
        plant.on_hold = note('held')
        h = plant.h
        pending = sorted(((int(round(t / h)), node, name, value)
                          for t, node, name, value in schedule), key=lambda c: c[0])
        plant.hold_at = pending[0][0] if pending else None
        t0 = time.perf_counter()
        plant.new_run()
        last_print, shown = 0.0, None
        while 'summary' not in done:
            # Spin until a hook fires (or for a progress tick): far cheaper per
            # message than returning to Python after every callback.
            ex.spin_until_future_complete(wake[0], timeout_sec=0.5 if progress else 5.0)
            if wake[0].done():
                wake[0] = Future()
            if 'held' in done:
                k = done.pop('held')
                while pending and pending[0][0] <= k:
                    _, node, name, value = pending.pop(0)
                    target = by_name.get(node)
                    if target is None:
                        raise RunError(f'schedule names node {node!r}; the graph has '
                                       f'{sorted(by_name)}')
                    result = target.set_parameters([Parameter(name, value=value)])[0]
                    if not result.successful:
                        raise RunError(f'schedule change {node}.{name} = {value!r} at step {k} '
                                       f'rejected: {result.reason}')
                plant.hold_at = pending[0][0] if pending else None
                plant.release()
            now = time.perf_counter()
            if progress and now - last_print > 0.5:
                last_print, shown = now, plant.k
                _progress(plant.k, plant.n_steps)
            if now - t0 > timeout:
                raise RunError(f'run did not finish within {timeout} s (at step {plant.k} of '
                               f'{plant.n_steps}); missing: {plant.peers_missing()}')
        if progress:
            if shown != plant.n_steps:  # close the bar at 100 %
                _progress(plant.n_steps, plant.n_steps)
            sys.stderr.write('\n')
        wall = time.perf_counter() - t0
        summary = done['summary']
        directory = summary['record']  # run<id>, or run<id>_part<n> if that folder existed
        return RunResult(summary, directory, wall, plant.n_steps, params)
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.shutdown(context=ctx)
        stack.close()


def _progress(k, n):
    width = 40
    frac = k / n if n else 1.0
    sys.stderr.write(f'\r[{"#" * int(width * frac):<{width}}] step {k}/{n} ({100 * frac:5.1f}%)')
    sys.stderr.flush()
