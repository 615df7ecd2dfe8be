"""
The experiment runner: the whole graph in one process, its runs, their records.

``run_graph`` builds plant, controller, delay relay(s) and monitor in one
rclpy Context (its own domain id), spins them on the chosen executor until the
plant's run is over and the monitor has written its summary, and returns the
record.  ``GraphSession`` keeps one graph for successive runs, each started
over the plant's reset service after its parameter changes (a tau sweep).
A schedule of parameter changes ``(time, node, parameter, value)`` is applied
at step boundaries by holding the plant there, through the nodes' own
parameter validation: replaying the schedule the monitor recorded gives the
same run bit for bit.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
import sys
import time

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_srvs.srv import Trigger

from ..nodes.controller import Controller
from ..nodes.delay_relay import DelayRelay
from ..nodes.monitor import Monitor
from ..nodes.plant import Plant
from ..record import folder
from ..ros import topics
from ..ros.common import EXECUTORS, keep_large_buffers, make_executor  # noqa: F401

PLACEMENTS = ('sensor', 'actuator', 'split')
CLOSING_WAIT_S = 2.0  # GraphSession.run: longest wait for the last run's loop to drain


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
    """Read (t, states) of one member of the run folder ``directory`` (``record.folder``)."""
    _, t, states = folder.read_member(directory, member)
    return t, states


def read_events(directory):
    """Read the run events of the run folder ``directory`` (``record.folder``)."""
    return folder.read_events(directory)


def _same(current, value):
    if isinstance(current, bool) or isinstance(value, bool):
        return current is value
    if isinstance(current, (int, float)) and isinstance(value, (int, float)):
        return current == value  # 1 and 1.0 alike: nothing to set (the node checks types)
    if isinstance(current, str) or current is None:
        return type(current) is type(value) and current == value
    try:
        return list(current) == list(value)
    except TypeError:
        return False


def _overrides(values: dict):
    return [Parameter(k, value=v) for k, v in values.items()]


def reserve_domain_id(stack):
    """Reserve a DDS domain id no other run on this machine holds, kept until ``stack`` closes."""
    return stack.enter_context(reserved_domain_id())


@contextlib.contextmanager
def reserved_domain_id():
    """
    domain_coordinator.domain_id(), held for the block.

    Released without throwing the block's exception into it: domain_id()'s
    generator catches OSError around its ``yield`` (to try the next id), so a
    FileNotFoundError in the block would otherwise surface as "generator didn't
    stop after throw()".
    """
    from domain_coordinator import domain_id
    cm = domain_id()
    value = cm.__enter__()
    try:
        yield value
    finally:
        cm.__exit__(None, None, None)


def run_graph(params: dict, *, executor='events', placement='sensor', split=0.5,
              schedule=(), domain_id=None, progress=False, timeout=600.0,
              extra_nodes=()) -> RunResult:
    """
    Run the graph once.

    Parameters
    ----------
    params : dict
        ``{node: {parameter: value}}`` for ``plant``, ``controller``,
        ``delay_relay``, ``monitor`` (as from a params file).
    executor : {'events', 'single'}
        The rclpy executor the graph spins on.
    placement : {'sensor', 'actuator', 'split'}
        Where the delay sits; ``split`` puts ``split * delay`` on the sensor
        side and the rest on the actuator side.
    split : float
        The sensor side's share of the delay with ``placement='split'``.
    schedule : sequence of (time, node, parameter, value)
        Parameter changes applied when the plant reaches ``time`` (rounded to
        a step).
    domain_id : int, optional
        DDS domain id; default: one reserved for the run (:func:`reserve_domain_id`).
    progress : bool
        Draw a progress bar on stderr.
    timeout : float
        Seconds the run may take before a RunError.
    extra_nodes : sequence of callables ``context -> Node``
        More nodes spun with the graph (a parameter client, a recorder).

    """
    with GraphSession(params, executor=executor, placement=placement, split=split,
                      domain_id=domain_id, extra_nodes=extra_nodes) as session:
        return session.run(schedule=schedule, progress=progress, timeout=timeout)


class GraphSession:
    """
    One graph for successive runs, each started over the plant's reset service.

    What changes between runs (a delay, gains, initial states, a fit window)
    is set through the nodes' parameters, validated as any other change, before
    the reset; read-only parameters (``step``, ``system``, ``max_delay``,
    ``out_dir``) hold for the whole session.  A value stays until it is set
    again, a schedule's changes included.  Changes are keyed by node name
    (with ``placement='split'`` the relays are ``delay_relay_sensor`` and
    ``delay_relay_actuator``).  Each run is recorded by the monitor as
    ``run<id>`` in its ``out_dir``; :attr:`RunResult.parameters` holds the
    values it started with.  Building the graph (DDS discovery, matching) is
    paid once, not per run.

    Use as a context manager; :func:`run_graph` is a session of one run.
    """

    def __init__(self, params: dict, *, executor='events', placement='sensor', split=0.5,
                 domain_id=None, extra_nodes=()):
        if placement not in PLACEMENTS:
            raise ValueError(f'placement must be one of {PLACEMENTS}, got {placement!r}')
        keep_large_buffers()  # an ensemble's messages are large: see ros.common
        params = {k: dict(v) for k, v in params.items()}
        wall = params.get('plant', {}).get('mode', 'sim') == 'wall'
        for name in ('plant', 'controller', 'delay_relay', 'monitor'):
            params.setdefault(name, {})
            # Sim mode: every node on the plant's /clock. Wall mode: ROS time is system time.
            params[name].setdefault('use_sim_time', not wall)
            if name in ('plant', 'delay_relay'):
                params[name].setdefault('mode', 'wall' if wall else 'sim')
        self.params = params
        self._stack = contextlib.ExitStack()
        self.ctx = ctx = Context()
        rclpy.init(context=ctx, domain_id=reserve_domain_id(self._stack)
                   if domain_id is None else domain_id)
        self.nodes = []
        try:
            self._build(params, placement, split, executor, extra_nodes)
        except BaseException:
            self.close()
            raise

    def _build(self, params, placement, split, executor, extra_nodes):
        ctx = self.ctx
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
        self.monitor = Monitor(context=ctx, parameter_overrides=_overrides(params['monitor']))
        self.nodes.append(self.monitor)
        for name, p in relays:
            self.nodes.append(DelayRelay(context=ctx, parameter_overrides=_overrides(p),
                                         cli_args=['--ros-args', '-r', f'__node:={name}']))
        self.nodes.append(Controller(context=ctx,
                                     parameter_overrides=_overrides(params['controller']),
                                     cli_args=['--ros-args', *ctrl_args] if ctrl_args else None))
        self.plant = Plant(context=ctx, parameter_overrides=_overrides(plant_p),
                           cli_args=['--ros-args', *plant_args] if plant_args else None)
        self.nodes.append(self.plant)
        self.by_name = {n.get_name(): n for n in self.nodes}
        self._client_node = Node('runner', context=ctx)
        self.nodes.append(self._client_node)
        self._reset = self._client_node.create_client(
            Trigger, f'{self.plant.get_fully_qualified_name()}/reset')
        self.nodes.extend(factory(ctx) for factory in extra_nodes)
        self.ex = make_executor(executor, ctx)
        for n in self.nodes:
            self.ex.add_node(n)
        self._done = {}
        self._wake = [Future()]
        self.monitor.on_finish = self._note('summary')
        self.plant.on_hold = self._note('held')

    def _note(self, key):
        def hook(value):
            self._done.setdefault(key, value)
            self._wake[0].set_result(key)
        return hook

    def _spin(self, future, timeout):
        deadline = time.perf_counter() + timeout
        while not future.done() and time.perf_counter() < deadline:
            self.ex.spin_until_future_complete(future, timeout_sec=min(1.0, timeout))
        return future.done()

    def _check(self, node, values):
        """Raise RunError with the node's own reason if ``values`` would be refused."""
        target = self.by_name.get(node)
        if target is None:
            raise RunError(f'no node {node!r} in the graph; it has {sorted(self.by_name)}')
        specs = getattr(getattr(target, 'params', None), 'specs', {})
        for name, value in values.items():
            if target.has_parameter(name) and _same(target.get_parameter(name).value, value):
                continue
            if target.has_parameter(name) and target.describe_parameter(name).read_only:
                raise RunError(f'{node}.{name} is read-only: it holds for the whole session '
                               f'(now {target.get_parameter(name).value!r}, asked {value!r})')
            if name in specs:
                reason = specs[name].validate(Parameter(name, value=value))
                if reason:
                    raise RunError(f'{node}: refused: {reason}')

    def set(self, node, **values):  # noqa: A003
        """
        Set parameters of ``node`` (through its validation); RunError with the reason.

        Values equal to the current ones are left alone; a read-only one that
        differs cannot change within a session.
        """
        self._check(node, values)
        target = self.by_name[node]
        changed = {name: value for name, value in values.items()
                   if not (target.has_parameter(name) and
                           _same(target.get_parameter(name).value, value))}
        if changed:
            results = target.set_parameters_atomically(_overrides(changed))
            if not results.successful:
                raise RunError(f'{node}: {changed!r} refused: {results.reason}')
            self.params.setdefault(node, {}).update(changed)

    def run(self, changes=None, *, schedule=(), progress=False, timeout=600.0) -> RunResult:
        """
        Do one run and return its result.

        Apply ``changes`` (``{node: {parameter: value}}``), reset the plant
        over its service, spin until the monitor has the run's summary.
        """
        changes = {k: dict(v) for k, v in (changes or {}).items()}
        # The last run's closing state is still going round the loop right after
        # its summary; a change made before its answer is back would be announced
        # (and timed) under that run.
        deadline = time.perf_counter() + CLOSING_WAIT_S
        while not self.plant.closing_answered and time.perf_counter() < deadline:
            self.ex.spin_once(timeout_sec=0.01)
        if 'record_members' in changes.get('monitor', {}) and \
                'applied_members' not in changes.get('plant', {}):
            changes.setdefault('plant', {})['applied_members'] = \
                int(changes['monitor']['record_members'])
        for node, values in changes.items():   # refuse a bad set before changing anything
            self._check(node, values)
        for node, values in changes.items():
            self.set(node, **values)
        plant, done = self.plant, self._done
        done.clear()
        h = plant.h
        pending = sorted(((int(round(t / h)), node, name, value)
                          for t, node, name, value in schedule), key=lambda c: c[0])
        plant.hold_at = pending[0][0] if pending else None
        wait = min(timeout, 30.0)
        if not self._spin_until_ready(wait):
            raise RunError(f'the plant reset service did not come up within {wait:g} s')
        started = {k: dict(v) for k, v in self.params.items()}  # what this run starts with
        t0 = time.perf_counter()
        answer = self._reset.call_async(Trigger.Request())
        if not self._spin(answer, wait):
            raise RunError(f'the plant did not answer its reset service within {wait:g} s')
        if not answer.result().success:
            raise RunError(f'plant reset refused: {answer.result().message}')
        run_id = plant.run_id
        last_print, shown = 0.0, None
        while done.get('summary', {}).get('run') != run_id:
            # Spin until a hook fires (or for a progress tick): far cheaper per
            # message than returning to Python after every callback.
            self.ex.spin_until_future_complete(self._wake[0],
                                               timeout_sec=0.5 if progress else 5.0)
            if self._wake[0].done():
                self._wake[0] = Future()
            if done.get('summary', {}).get('run', run_id) != run_id:
                done.pop('summary')  # a straggler of an earlier run
            if 'held' in done:
                k = done.pop('held')
                while pending and pending[0][0] <= k:
                    _, node, name, value = pending.pop(0)
                    target = self.by_name.get(node)
                    if target is None:
                        raise RunError(f'schedule names node {node!r}; the graph has '
                                       f'{sorted(self.by_name)}')
                    result = target.set_parameters([Parameter(name, value=value)])[0]
                    if not result.successful:
                        raise RunError(f'schedule change {node}.{name} = {value!r} at step {k} '
                                       f'rejected: {result.reason}')
                    self.params.setdefault(node, {})[name] = value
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
        summary = done.pop('summary')
        directory = summary['record']  # run<id>, or run<id>_part<n> if that folder existed
        return RunResult(summary, directory, wall, plant.n_steps, started)

    def _spin_until_ready(self, timeout):
        deadline = time.perf_counter() + timeout
        while not self._reset.service_is_ready():
            if time.perf_counter() > deadline:
                return False
            self.ex.spin_once(timeout_sec=0.01)
        return True

    def close(self):
        ex = getattr(self, 'ex', None)
        if ex is not None:
            ex.shutdown()
        for n in self.nodes:
            n.destroy_node()
        self.nodes = []
        if self.ctx.ok():
            rclpy.shutdown(context=self.ctx)
        self._stack.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _progress(k, n):
    width = 40
    frac = k / n if n else 1.0
    sys.stderr.write(f'\r[{"#" * int(width * frac):<{width}}] step {k}/{n} ({100 * frac:5.1f}%)')
    sys.stderr.flush()
