"""
``delaystab``: the command line of the package.

    delaystab theory --alpha A --delay T [--json]
    delaystab basin  --alpha A --delay T [--engine reference|ros] [--json]
    delaystab run    [--params-file F] [--out DIR] [flags] [--json]
    delaystab replay RECORD_DIR|BAG_DIR [--out PNG] [--json]
    delaystab heatmap|basin-sweep [...] [--jobs N | --scheduler ADDRESS]
    delaystab reproduce --out DIR [--jobs N | --scheduler ADDRESS]
    delaystab park   [--pose X Y TH] [--goal X Y TH] [--delay T] [--engine ros|twin|reference]

Every number printed with ``--json`` is a plain JSON number or boolean.

A bad argument of any subcommand ends with one line on stderr naming the
argument and what it accepts, exit code 2, and nothing written: the whole
request (numbers, the scenario through the nodes' own parameter specs, the
schedule, the output folder) is checked before the first folder is made.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys


from .core.engines import ENGINES
from .core.feedback import ORDERS
from .core.history import KINDS
from .core.systems import SYSTEMS
from .experiments.basin import METHODS as BASIN_METHODS
# No dask here: the seam imports it only when a run is given a scheduler.
from .experiments.executor import check_scheduler, parse_address, SchedulerError
from .record import jsonfile

# The histories the planar experiments take (the generic 'iota' is its sign-pattern form).
PLANAR_KINDS = tuple(k for k in KINDS if k != 'iota')


class UsageError(Exception):
    """A bad argument: the message is one line naming it."""


class Parser(argparse.ArgumentParser):
    """argparse with its error as one line (no usage block) and exit code 2."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {" ".join(message.split())}\n')


def _emit(result, as_json, title=None):
    result = jsonfile.to_jsonable(result)
    if as_json:
        print(json.dumps(result, indent=1, allow_nan=False))
        return
    if title:
        print(title)
    width = max(len(k) for k in result)
    for k, v in result.items():
        if isinstance(v, float):
            v = f'{v:.6g}'
        print(f'  {k:<{width}}  {v}')


# --------------------------------------------------------------------------
# Argument types (argparse names the argument in its message)
# --------------------------------------------------------------------------

def _number(text, what, ok):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected {what}, got {text!r}') from None
    if not math.isfinite(value) or not ok(value):
        raise argparse.ArgumentTypeError(f'expected {what}, got {text!r}')
    return value


def finite(text):
    """Parse a finite number."""
    return _number(text, 'a finite number', lambda v: True)


def nonnegative(text):
    """Parse a finite number >= 0."""
    return _number(text, 'a finite number >= 0', lambda v: v >= 0)


def positive(text):
    """Parse a finite number > 0."""
    return _number(text, 'a finite number > 0', lambda v: v > 0)


def positive_int(text):
    """Parse a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a whole number >= 1, got {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'expected a whole number >= 1, got {text!r}')
    return value


def node_value(node, name, parse=float):
    """
    Make an argparse type: a value the node ``node`` accepts for its parameter ``name``.

    Checked by the node's own Spec (with the node's defaults for the other
    parameters), so the range quoted is the node's.
    """
    def convert(text):
        try:
            value = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected a {parse.__name__}, got {text!r}') \
                from None
        reasons = [r for n, r in _node_problems(node, {name: value}) if n == name]
        if reasons:
            raise argparse.ArgumentTypeError(f'{node} parameter {reasons[0]}')
        return value
    convert.__name__ = f'{node}.{name}'
    return convert


def checked_text(check, text):
    """Return ``text`` if ``check(text)`` passes; its ValueError becomes argparse's message."""
    try:
        check(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def scheduler_address(text):
    """Check (argparse type) the form of a dask scheduler address (reachability: later)."""
    return checked_text(parse_address, text)


@contextlib.contextmanager
def scheduler_refusal():
    """Turn a scheduler that cannot be used (:class:`SchedulerError`) into a UsageError."""
    try:
        yield
    except SchedulerError as exc:
        raise UsageError(f'--scheduler {exc}') from None


def check_scheduler_flag(args):
    """Refuse (UsageError) a ``--scheduler`` that cannot be used: before anything is made."""
    if getattr(args, 'scheduler', None) is not None:
        with scheduler_refusal():
            check_scheduler(args.scheduler)


def out_dir(path):
    """Check (argparse type) a folder that exists and is writable, or can be made."""
    reason = folder_problem(path)
    if reason:
        raise argparse.ArgumentTypeError(reason)
    return path


def out_file(path):
    """Check (argparse type) a file that can be written (its folder exists, is writable)."""
    reason = file_problem(path)
    if reason:
        raise argparse.ArgumentTypeError(reason)
    return path


def _cannot_write_in(folder):
    """
    None if a file can be made in ``folder``, else why not.

    A real try (removed at once): permission bits say nothing for root, and
    nothing of a read-only mount or a pseudo file system such as /proc.
    """
    import tempfile
    if not os.access(folder, os.W_OK | os.X_OK):
        return f'{folder} is not writable'
    try:
        fd, probe = tempfile.mkstemp(prefix='.delaystab-write-check-', dir=folder)
    except OSError as exc:
        return f'{folder} is not writable ({exc.strerror or exc})'
    os.close(fd)
    os.unlink(probe)
    return None


def folder_problem(path):
    """None if ``path`` is a writable folder or can be made one, else why not."""
    if not path:
        return 'expected a folder, got an empty path'
    if os.path.isdir(path):
        return _cannot_write_in(path)
    if os.path.lexists(path):
        return f'{path} exists and is not a folder'
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.lexists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        return f'{path} cannot be made: {parent} is not a folder'
    reason = _cannot_write_in(parent)
    return f'{path} cannot be made: {reason}' if reason else None


def file_problem(path):
    """None if ``path`` can be written as a file, else why not."""
    if not path:
        return 'expected a file name, got an empty path'
    if os.path.isdir(path):
        return f'{path} is a folder, not a file'
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        return f'{path}: folder {parent} does not exist'
    if os.path.exists(path) and not os.access(path, os.W_OK):
        return f'{path} is not writable'
    return _cannot_write_in(parent)


def _make_folder(path):
    """``os.makedirs``; returns the topmost folder it made (None if it existed)."""
    top, probe = None, os.path.abspath(path)
    while not os.path.lexists(probe):
        top, probe = probe, os.path.dirname(probe)
    os.makedirs(path, exist_ok=True)
    return top


def _remove_if_empty(top, path):
    """Undo :func:`_make_folder` as far as the folders are still empty."""
    if top is None:
        return
    probe = os.path.abspath(path)
    while True:
        try:
            os.rmdir(probe)
        except OSError:
            return
        if probe == top:
            return
        probe = os.path.dirname(probe)


# --------------------------------------------------------------------------
# The nodes' parameters
# --------------------------------------------------------------------------

def _node_problems(node, values):
    from .ros.parameters import check_values
    from .nodes import node_classes
    return check_values(node_classes()[node], values)


def _default(node, name):
    from .ros.parameters import node_specs
    from .nodes import node_classes
    return next(s.default for s in node_specs(node_classes()[node])[1] if s.name == name)


def _value(params, node, name):
    """Return the value ``node`` starts with: the scenario's, else the node's default."""
    return params.get(node, {}).get(name, _default(node, name))


def check_graph_params(params, source=None):
    """
    Refuse (UsageError) a ``{node: {parameter: value}}`` a node would refuse.

    ``source(node, name)`` names where a value came from (a flag), or None
    for a node default.
    """
    for node, values in params.items():
        for name, reason in _node_problems(node, values):
            where = source(node, name) if source is not None else None
            if where is None:
                where = f'{node} default' if name not in values else f'{node}'
            raise UsageError(f'{where}: {reason}')


# --------------------------------------------------------------------------
# theory, basin
# --------------------------------------------------------------------------

def cmd_theory(args):
    from .core import theory
    _emit(theory.summary(args.alpha, args.delay), args.json,
          f'First-order theory, alpha = {args.alpha}, delay = {args.delay}')


def _graph_flags(**flags):
    """``source`` for :func:`check_graph_params`: the flag a graph parameter came from."""
    def source(node, name):
        return flags.get(name)
    return source


def _check_ros_engine(alphas, delays, *, step, duration=None, history='iota+',
                      fit_window=(), initial=(1.0, 0.0, 0.3), delay_flag='--delay',
                      alpha_flag='--alpha', duration_flag=None):
    """Check, by the nodes, the graph parameters an ``--engine ros`` experiment would start."""
    from .graph.params import graph_params
    for alpha in alphas:
        for delay in delays:
            params = graph_params(alpha, delay, list(initial), step=step,
                                  duration=_default('plant', 'duration') if duration is None
                                  else duration, history=history, out_dir='<unused>',
                                  fit_window=fit_window)
            check_graph_params(params, _graph_flags(
                alpha=f'{alpha_flag} {alpha!r}', delay=f'{delay_flag} {delay!r}',
                max_delay=f'{delay_flag} {delay!r}', step=f'--step {step!r}',
                duration=duration_flag, fit_window='--window',
                initial_state='--initial'))


def check_basin(args):
    if args.engine == 'ros':
        _check_ros_engine([args.alpha], [args.delay], step=args.step, history=args.history)


def cmd_basin(args):
    from .experiments.basin import basin_boundary
    result = basin_boundary(args.alpha, args.delay, history=args.history, engine=args.engine,
                            step=args.step)
    _emit(result, args.json, f'Basin boundary z* = c (x0^2 + y0^2), engine {args.engine}')


# --------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------

# flag -> the (node, parameter) pairs it sets
SCENARIO_FLAGS = {
    'system': (('plant', 'system'),), 'n': (('plant', 'n'),),
    'initial_state': (('plant', 'initial_state'),), 'step': (('plant', 'step'),),
    'duration': (('plant', 'duration'),),
    'alpha': (('controller', 'alpha'), ('delay_relay', 'alpha')),
    'delay': (('delay_relay', 'delay'),), 'history': (('delay_relay', 'history'),),
    'order': (('controller', 'order'), ('delay_relay', 'order')),
    'record_every': (('monitor', 'record_every'),),
    'mode': (('plant', 'mode'), ('delay_relay', 'mode')),
}


def _flag(dest):
    return '--' + dest.replace('_', '-')


def _scenario(args):
    """``(params, source)``: the run's ``{node: {parameter: value}}`` and where each came from."""
    from .ros.parameters import show
    from .graph.scenario import load_params_file, NODES
    from .ros.params_file import ParamsFileError
    origin = {}
    if args.params_file:
        try:
            params = load_params_file(args.params_file)
        except ParamsFileError as exc:
            raise UsageError(f'--params-file {exc}') from None
        for node, values in params.items():
            for name in values:
                origin[(node, name)] = f'--params-file {args.params_file} ({node}: {name})'
    else:
        params = {n: {} for n in NODES}
    for dest, targets in SCENARIO_FLAGS.items():
        value = getattr(args, dest)
        if value is None:
            continue
        for node, name in targets:
            params[node][name] = value
            origin[(node, name)] = f'{_flag(dest)} {show(value)}'
    out = args.out if args.out is not None else params['monitor'].get('out_dir', 'results/run')
    params['monitor']['out_dir'] = out
    origin[('monitor', 'out_dir')] = f'--out {out}' if args.out is not None else \
        origin.get(('monitor', 'out_dir'), f'--out (default {out})')
    hint = {name: _flag(dest) for dest, targets in SCENARIO_FLAGS.items() for _, name in targets}

    def source(node, name):
        if (node, name) in origin:
            return origin[(node, name)]
        return f'{node} default {name} (set it with {hint[name]})' if name in hint else None
    return params, source, out


def _graph_nodes(placement):
    relays = ('delay_relay_sensor', 'delay_relay_actuator') if placement == 'split' \
        else ('delay_relay',)
    return {'plant': 'plant', 'controller': 'controller', 'monitor': 'monitor',
            **{r: 'delay_relay' for r in relays}}


def load_schedule(path, params, placement):
    """
    Read the schedule file as ``[(time, node, parameter, value)]``, every change checked.

    Times are in [0, duration) of the plant (the duration in effect then);
    each change is checked by the node's spec against the scenario's values
    and the changes before it; read-only parameters cannot change.
    """
    from .ros.parameters import node_specs, show
    from .nodes import node_classes
    from .ros.params_file import closest
    where = f'--schedule {path}'
    try:
        with open(path, encoding='utf-8') as f:
            data = json.load(f)
    except OSError as exc:
        raise UsageError(f'{where}: cannot read it: {exc.strerror or exc}') from None
    except UnicodeDecodeError as exc:
        raise UsageError(f'{where}: not UTF-8 text: {exc.reason}') from None
    except ValueError as exc:
        raise UsageError(f'{where}: not valid JSON: {exc}') from None
    shape = 'a JSON list of [time, node, parameter, value]'
    if not isinstance(data, list):
        raise UsageError(f'{where}: expected {shape}, got {type(data).__name__}')
    nodes = _graph_nodes(placement)
    changes = []
    for i, item in enumerate(data):
        at = f'{where}, entry {i}'
        if not isinstance(item, list) or len(item) != 4:
            raise UsageError(f'{at}: expected [time, node, parameter, value], got {show(item)}')
        t, node, name, value = item
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) \
                or t < 0:
            raise UsageError(f'{at}: time must be a finite number >= 0 [s], got {show(t)}')
        if node not in nodes:
            raise UsageError(f'{at}: node must be one of {sorted(nodes)} (placement '
                             f'{placement}), got {show(node)}{closest(node, nodes)}')
        specs = {s.name: s for s in node_specs(node_classes()[nodes[node]])[1]}
        if name not in specs:
            raise UsageError(f'{at}: {name!r} is not a parameter of {nodes[node]}'
                             f'{closest(name, specs)}')
        if specs[name].read_only:
            raise UsageError(f'{at}: {nodes[node]} parameter {name} is read-only (fixed when '
                             'the node starts); set it in the params file or by a flag')
        changes.append((float(t), i, node, name, value))
    current = {n: dict(params[kind]) for n, kind in nodes.items()}
    for t, i, node, name, value in sorted(changes):
        at = f'{where}, entry {i}'
        duration = current['plant'].get('duration', _default('plant', 'duration'))
        if t >= duration:
            raise UsageError(f'{at}: time {t!r} is not within the run (duration {duration!r} s)')
        trial = dict(current[node], **{name: value})
        reasons = [r for n, r in _node_problems(nodes[node], trial) if n == name]
        if reasons:
            raise UsageError(f'{at}: {reasons[0]}')
        current[node] = trial
    return [(t, node, name, value) for t, _, node, name, value in sorted(changes)]


def check_run(args):
    params, source, out = _scenario(args)
    check_graph_params(params, source)
    args.params, args.out = params, out
    args.schedule_changes = load_schedule(args.schedule, params, args.placement) \
        if args.schedule else []
    reason = folder_problem(out)
    if reason:
        raise UsageError(f'--out: {reason}')


def cmd_run(args):
    from .graph.runner import GraphSession, RunError
    from .plots import plot_run
    params = args.params
    try:
        # Built before the folder is made: a node refusing the scenario for a
        # rule of its own (beyond its specs) is then a bad argument like any other.
        session = GraphSession(params, executor=args.executor, placement=args.placement)
    except ValueError as exc:
        raise UsageError(f'a node refused the scenario: {exc}') from None
    with session:
        made = _make_folder(args.out)
        try:
            result = session.run(schedule=args.schedule_changes, progress=not args.json)
        except (RunError, ValueError) as exc:
            _remove_if_empty(made, args.out)
            raise SystemExit('delaystab run: the run failed: ' + ' '.join(str(exc).split()))
    png = os.path.join(args.out, 'run.png')
    alpha = _value(params, 'controller', 'alpha')
    history = _value(params, 'delay_relay', 'history')
    try:
        plot_run(result.directory, png,
                 title=f"alpha = {alpha}, delay = {_value(params, 'delay_relay', 'delay')}, "
                       f"h = {_value(params, 'plant', 'step')}, history = {history}")
    except (OSError, ValueError) as exc:   # a full disk, a record cut short
        print(f'delaystab run: no figure: {exc}', file=sys.stderr)
        png = None
    summary = dict(result.summary, record=result.directory, figure=png,
                   wall_time=result.wall_time, steps_per_second=result.steps / result.wall_time)
    if _value(params, 'plant', 'mode') == 'wall':
        from .graph.params import compare_with_reference
        summary['reference_at_measured_delay'] = compare_with_reference(
            result.directory, result.summary, alpha, history=history,
            order=_value(params, 'controller', 'order'))
    try:
        jsonfile.write_atomic(os.path.join(args.out, 'summary.json'),
                              jsonfile.to_jsonable(summary))
    except OSError as exc:
        raise SystemExit(f'delaystab run: cannot write {args.out}/summary.json: '
                         f'{exc.strerror or exc} (the record is in {result.directory})')
    if args.json:
        _emit(summary, True)
    else:
        keys = ('run', 'status', 'system', 'batch', 't_end', 'converged', 'converged_count',
                'final_norm', 'rate', 'z_final', 'switches', 'steps_per_second')
        _emit({k: summary[k] for k in keys if k in summary}, False,
              f'Run recorded in {result.directory}; figure {png}')
        if 'reference_at_measured_delay' in summary:
            _emit(summary['reference_at_measured_delay'], False,
                  'Reference DDE engine at the measured mean effective delay:')


# --------------------------------------------------------------------------
# replay
# --------------------------------------------------------------------------

def check_replay(args):
    if not os.path.exists(args.record):
        raise UsageError(f'{args.record}: no such record or bag')
    if not os.path.isdir(args.record):
        raise UsageError(f'{args.record}: expected a record or bag folder, got a file')


def cmd_replay(args):
    from .record.bag import BagError
    from .record.replay import replay
    try:
        result = replay(args.record, png=args.out)
    except BagError as exc:
        raise UsageError(str(exc)) from None
    except (OSError, ValueError, KeyError) as exc:
        raise UsageError(f'{args.record} is not a readable monitor record or bag: '
                         f'{type(exc).__name__}: {exc}') from None
    _emit(result, args.json, f'Replay of {args.record}')


# --------------------------------------------------------------------------
# rate, heatmap, basin-sweep, reproduce
# --------------------------------------------------------------------------

def check_rate(args):
    t0, t1 = args.window
    if not 0 <= t0 < t1:
        raise UsageError(f'--window: expected 0 <= T0 < T1, got {t0!r} {t1!r}')
    if args.engine == 'ros':
        _check_ros_engine([args.alpha], [args.delay], step=args.step, duration=t1,
                          history=args.history, fit_window=list(args.window),
                          initial=args.initial, duration_flag='--window (T1)')


def check_heatmap(args):
    check_scheduler_flag(args)
    if args.engine == 'ros':
        _check_ros_engine(args.alphas, args.delays, step=args.step, duration=args.T,
                          history='constant', delay_flag='--delays', alpha_flag='--alphas',
                          duration_flag='--T')


def check_basin_sweep(args):
    check_scheduler_flag(args)
    if args.engine == 'ros':
        _check_ros_engine([args.alpha], args.delays, step=args.step, history=args.history,
                          delay_flag='--delays')


def check_reproduce(args):
    if args.cache and not os.path.isfile(args.cache):
        reason = file_problem(args.cache)
        if reason:
            raise UsageError(f'--cache: {reason}')
    check_scheduler_flag(args)


def cmd_rate(args):
    from .experiments.rate import rate
    result = rate(alpha=args.alpha, delay=args.delay, initial=tuple(args.initial),
                  history=args.history, window=tuple(args.window), engine=args.engine,
                  step=args.step, png=args.png)
    _emit(result, args.json, f'Convergence rate, engine {args.engine}')


def cmd_heatmap(args):
    from .experiments.heatmap import heatmap
    with scheduler_refusal():
        result = heatmap(args.alphas, args.delays, T=args.T, order=args.order,
                         engine=args.engine, history=args.history, step=args.step,
                         png=args.png, jobs=args.jobs, scheduler=args.scheduler)
    if not args.json:
        print(f'so(3) log||y({args.T:g})||, engine {args.engine}, history {args.history}')
        for o in result['orders']:
            print(f'  order {o}:  rows tau = {result["delays"]}, columns alpha = '
                  f'{result["alphas"]}')
            for tau, row in zip(result['delays'], result['log_norm_y'][o]):
                print(f'    tau {tau:<6g} ' + ' '.join(f'{v:7.2f}' for v in row))
            print('    ' + json.dumps(result['stats'][o]))
        return
    _emit(result, True, '')


def cmd_basin_sweep(args):
    from .experiments.basin import basin_sweep
    with scheduler_refusal():
        result = basin_sweep(args.alpha, args.delays, engine=args.engine, method=args.method,
                             history=args.history, members=args.members, step=args.step,
                             verify=args.verify, png=args.png, jobs=args.jobs,
                             scheduler=args.scheduler)
    if not args.json:
        result = {k: v for k, v in result.items() if k != 'details'}
    _emit(result, args.json, f'Basin boundary coefficient vs tau, engine {args.engine}')


def report_file(path):
    """Check (argparse type) a report.json to compare with: a readable JSON object."""
    from .reproduce.driver import read_report
    return checked_text(read_report, path)


def cmd_reproduce(args):
    from .reproduce import reproduce
    with scheduler_refusal():
        reproduce(args.out, quick=args.quick, jobs=args.jobs, progress=True,
                  keep_logs=args.keep_logs, cache=args.cache,
                  compare_with=getattr(args, 'compare_with', None), scheduler=args.scheduler)


def _add_scenario_flags(p):
    p.add_argument('--params-file', help="scenario YAML (ROS 'node: ros__parameters:' format, "
                                         'read as rcl reads it)')
    p.add_argument('--system', choices=tuple(SYSTEMS))
    p.add_argument('--n', type=int, help='dimension n for --system son or sln')
    p.add_argument('--initial-state', type=float, nargs='+', metavar='V',
                   help='initial state(s), batch x dim values')
    p.add_argument('--alpha', type=float)
    p.add_argument('--delay', type=float)
    p.add_argument('--step', type=float, help='sampling step h')
    p.add_argument('--duration', type=float)
    p.add_argument('--history', choices=KINDS)
    p.add_argument('--order', choices=ORDERS)
    p.add_argument('--record-every', type=int)
    p.add_argument('--mode', choices=('sim', 'wall'),
                   help='sim: deterministic lockstep (default); wall: real latency on the '
                        'steady clock')


# --------------------------------------------------------------------------
# park (issue 12: a unicycle parked through cmd_vel and odom under delay)
# --------------------------------------------------------------------------

PARK_ENGINES = ('ros', 'twin', 'reference')
POSE_LIMIT = 1e6
# The graph takes ~500 steps/s in one process (its runner gives up after 600 s); the
# twin holds every step in memory.
PARK_MOST_STEPS = {'ros': 200_000, 'twin': 10_000_000}
PARK_REFERENCE_HORIZON = 10_000.0
LIMIT_FLAGS = ('v_max', 'omega_max', 'accel_max', 'angular_accel_max')


def _park_request(args):
    """``(law, graph params)`` of the park request, every value checked; UsageError if not."""
    from .core.unicycle import Limits, ParkingLaw
    try:
        limits = Limits(**{k: getattr(args, k) for k in LIMIT_FLAGS})
        law = ParkingLaw(args.alpha, tuple(args.goal), args.order, limits)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    for flag in ('pose', 'goal'):
        if max(abs(a) for a in getattr(args, flag)) > POSE_LIMIT:
            raise UsageError(f'--{flag}: expected coordinates within +-{POSE_LIMIT:g} (m, m, '
                             f'rad), got {getattr(args, flag)}')
    if not 1e-6 <= args.step <= 1.0:
        raise UsageError(f'--step: expected a step in [1e-06, 1.0] s, got {args.step:g}')
    from .core.sampled import round_half_up
    steps = int(round_half_up(args.duration / args.step))
    most = PARK_MOST_STEPS.get(args.engine)
    if most is not None and not 1 <= steps <= most:
        raise UsageError(f'--duration: {args.duration:g} s is {steps:g} steps of '
                         f'{args.step:g} s; --engine {args.engine} takes 1 to {most:g}')
    if args.engine == 'reference' and args.duration > PARK_REFERENCE_HORIZON:
        raise UsageError(f'--duration: the reference engine keeps its whole solution: at most '
                         f'{PARK_REFERENCE_HORIZON:g} s, got {args.duration:g}')
    if args.engine == 'reference' and limits.accelerations:
        raise UsageError('--engine reference has no acceleration limits (they act on the '
                         'sampled commands): use --engine twin or ros')
    if args.engine != 'ros':
        return law, None
    from .graph.parking import RELAY_DEFAULTS, robot_params, ROBOT_NODES
    from .ros.parameters import check_values
    params = robot_params(args.pose, args.goal, alpha=args.alpha, delay=args.delay,
                          step=args.step, duration=args.duration, order=args.order,
                          **{k: getattr(args, k) for k in LIMIT_FLAGS})
    params['topic_relay'] = {**RELAY_DEFAULTS, **params['topic_relay']}
    for node, values in params.items():
        for name, reason in check_values(ROBOT_NODES[node], values):
            flag = {'initial_pose': 'pose', 'goal_pose': 'goal'}.get(name, name)
            raise UsageError(f'{_flag(flag)}: {node} parameter {reason}')
    return law, params


def check_park(args):
    if args.delay > 10.0:
        raise UsageError(f'--delay: expected a delay in [0, 10] s, got {args.delay:g}')
    _park_request(args)


def cmd_park(args):
    from .experiments.parking import park_scenario
    law, params = _park_request(args)
    if args.engine != 'ros':
        result = park_scenario(args.pose, args.goal, delay=args.delay, alpha=args.alpha,
                               limits=law.limits, engine=args.engine, step=args.step,
                               t_final=args.duration, order=args.order, png=args.png)
    else:
        result = _park_through_graph(params, args.png)
    _emit(result, args.json, f'Parking from {args.pose} at {args.goal}, engine {args.engine}')


def _park_through_graph(params, png):
    """Run the sim-mode robot graph; its summary, with the twin's difference beside it."""
    import dataclasses
    import numpy as np
    from .core.unicycle import read_back
    from .experiments.parking import summarize_parking
    from .graph.parking import run_parking, twin_of
    from .graph.runner import RunError
    try:
        run = run_parking(params)
    except (RunError, ValueError) as exc:
        raise UsageError(f'the robot graph did not run: {exc}') from None
    twin = twin_of(params)
    if len(run.poses) != len(twin.poses):
        raise UsageError(f'the robot graph recorded {len(run.poses)} of '
                         f'{len(twin.poses)} poses: {run.summary}')
    # The graph's own record in the twin's result shape (switches and the delay in
    # steps are the twin's: its poses equal the graph's to 1e-12, checked here).
    graph = dataclasses.replace(
        twin, t=run.t, poses=run.poses, commands=run.commands, final_pose=run.poses[-1],
        engine='ros', max_norm=np.max(np.linalg.norm(twin.brockett(), axis=-1)))
    out = summarize_parking(graph, png=png)
    out['graph_minus_twin'] = float(np.max(np.abs(run.poses - read_back(twin.poses))))
    out['graph'] = run.summary
    return out


def _add_worker_flags(p, jobs_help):
    where = p.add_mutually_exclusive_group()
    where.add_argument('--jobs', type=positive_int, default=None, help=jobs_help)
    where.add_argument('--scheduler', type=scheduler_address, metavar='ADDRESS',
                       help='run the tasks on the workers of this dask.distributed scheduler '
                            '([tcp://]HOST:PORT; needs the distributed package)')


def build_parser():
    parser = Parser(prog='delaystab', description=__doc__.strip().split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)

    p = sub.add_parser('theory', help='first-order theory numbers for (alpha, delay)')
    p.add_argument('--alpha', type=finite, required=True)
    p.add_argument('--delay', type=nonnegative, required=True)
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_theory)

    p = sub.add_parser('basin', help='basin boundary coefficient c (z* = c r^2)')
    p.add_argument('--alpha', type=positive, required=True,
                   help='alpha > 0 (the basin z* = c r^2 exists for a positive gain)')
    p.add_argument('--delay', type=nonnegative, required=True)
    p.add_argument('--engine', choices=tuple(ENGINES), default='reference')
    p.add_argument('--step', type=node_value('plant', 'step'), default=1e-3,
                   help='h of the sampled loop (--engine sampled or ros)')
    p.add_argument('--history', default='iota+', choices=PLANAR_KINDS)
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_basin, check=check_basin)

    p = sub.add_parser('run', help='run the node graph once (sim mode) and record it')
    _add_scenario_flags(p)
    p.add_argument('--out', help='folder for the record and the PNG (default: the params '
                                 "file's monitor out_dir, else results/run)")
    p.add_argument('--executor', choices=('events', 'single'), default='events')
    p.add_argument('--placement', choices=('sensor', 'actuator', 'split'), default='sensor')
    p.add_argument('--schedule', help='JSON list of [time, node, parameter, value] changes')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_run, check=check_run)

    p = sub.add_parser('replay', help='re-plot a recorded run and recompute its summary')
    p.add_argument('record', metavar='RECORD_OR_BAG',
                   help='a run folder written by the monitor, or a bag folder (run<id>_bag/) '
                        'written by the bag_recorder')
    p.add_argument('--out', type=out_file,
                   help='PNG to write (default: RECORD/replay.png; for a bag '
                        'BAG_replay.png next to it)')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_replay, check=check_replay)

    step = node_value('plant', 'step')
    p = sub.add_parser('rate', help='measured convergence rate beside rho_tau (Thm IV.1)')
    p.add_argument('--alpha', type=finite, default=0.5)
    p.add_argument('--delay', type=nonnegative, default=0.1)
    p.add_argument('--initial', type=finite, nargs=3, default=[1.0, 0.0, 0.25],
                   metavar=('X', 'Y', 'Z'))
    p.add_argument('--history', default='iota+', choices=PLANAR_KINDS)
    p.add_argument('--window', type=nonnegative, nargs=2, default=[5.0, 20.0],
                   metavar=('T0', 'T1'), help='fit window of log||state||, 0 <= T0 < T1; the '
                                              'run lasts T1')
    p.add_argument('--engine', choices=tuple(ENGINES), default='ros')
    p.add_argument('--step', type=step, default=1e-3, help='h of the sampled loop')
    p.add_argument('--png', type=out_file, help='write a figure of log||state|| with the fit')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_rate, check=check_rate)

    p = sub.add_parser('heatmap', help='so(3) heatmap of log||y(T)|| over (alpha, tau)')
    p.add_argument('--alphas', type=finite, nargs='+', default=[0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    p.add_argument('--delays', type=nonnegative, nargs='+', default=[0.0, 0.1, 0.2, 0.3])
    p.add_argument('--T', type=positive, default=20.0)
    p.add_argument('--order', choices=ORDERS + ('both',), default='consistent',
                   help='so(3) law order (docs/ERRATA.md, item 7); both: one ensemble with '
                        '+-alpha')
    p.add_argument('--engine', choices=tuple(ENGINES), default='reference')
    p.add_argument('--history', choices=('constant', 'iota'), default='constant',
                   help="'constant' (default; the only one for alpha ensembles through the "
                        'graph)')
    p.add_argument('--step', type=step, default=1e-3,
                   help='h of the sampled loop (and the tau = 0 row of the reference heatmap)')
    p.add_argument('--png', type=out_file)
    p.add_argument('--json', action='store_true')
    _add_worker_flags(p, 'local worker processes for the delays (default: this process)')
    p.set_defaults(func=cmd_heatmap, check=check_heatmap)

    p = sub.add_parser('basin-sweep', help='basin boundary coefficient against tau (Figs 6, 7)')
    p.add_argument('--alpha', type=positive, default=1.0,
                   help='alpha > 0 (the basin z* = c r^2 exists for a positive gain)')
    p.add_argument('--delays', type=nonnegative, nargs='+', default=[0.05, 0.1, 0.2])
    p.add_argument('--engine', choices=tuple(ENGINES), default='reference')
    p.add_argument('--method', choices=BASIN_METHODS + ('auto',), default='auto',
                   help='drift: C = z0 - z(T) from far above; bracket: ensemble bisection; '
                        'auto: bracket through the graph, drift otherwise')
    p.add_argument('--history', default='iota+', choices=PLANAR_KINDS)
    p.add_argument('--members', type=positive_int, default=41,
                   help='ensemble size per run (bracket)')
    p.add_argument('--step', type=step, default=1e-3)
    p.add_argument('--verify', action='store_true', help='drift: bracket check per tau')
    p.add_argument('--png', type=out_file)
    p.add_argument('--json', action='store_true')
    _add_worker_flags(p, 'local worker processes for the delays (default: this process)')
    p.set_defaults(func=cmd_basin_sweep, check=check_basin_sweep)

    p = sub.add_parser('park', help='park a unicycle (x, y, theta) at a goal pose under a '
                                    'delayed odometry: the robot graph, its twin or the '
                                    'reference engine')
    p.add_argument('--pose', type=finite, nargs=3, default=[-1.5, 0.5, 0.0],
                   metavar=('X', 'Y', 'THETA'), help='initial pose [m, m, rad]')
    p.add_argument('--goal', type=finite, nargs=3, default=[0.0, 0.0, 0.0],
                   metavar=('X', 'Y', 'THETA'), help='goal pose [m, m, rad]')
    p.add_argument('--alpha', type=positive, default=1.0)
    p.add_argument('--delay', type=nonnegative, default=0.1,
                   help='tau [s] on the odometry the controller reads')
    p.add_argument('--step', type=positive, default=0.01,
                   help='h [s] of the sampled loop (ros, twin)')
    p.add_argument('--duration', type=positive, default=20.0)
    p.add_argument('--order', choices=ORDERS, default='consistent')
    for name in LIMIT_FLAGS:
        p.add_argument(_flag(name), type=nonnegative, default=0.0,
                       help='0: no limit' if name == 'v_max' else None)
    p.add_argument('--engine', choices=PARK_ENGINES, default='ros',
                   help='ros: the robot plant, topic_relay and parking_controller in sim '
                        'mode (default); twin: the sampled loop in numpy; reference: the '
                        'continuous delayed loop')
    p.add_argument('--png', type=out_file, help='x-y path with heading arrows')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_park, check=check_park)

    p = sub.add_parser('reproduce', help='regenerate every figure of the paper with REPORT.md')
    p.add_argument('--out', required=True, type=out_dir,
                   help='output folder (PNGs, REPORT.md, report.json)')
    p.add_argument('--quick', action='store_true',
                   help='coarse version for CI (graph h = 10 ms, coarse grids)')
    _add_worker_flags(p, 'local worker processes (default: min(2, CPUs))')
    p.add_argument('--keep-logs', action='store_true', help="keep the workers' node logs")
    p.add_argument('--compare-with', type=report_file, metavar='FILE',
                   help='a report.json to compare every new number with (default: the '
                        'report.json already in --out, if any); prints the largest absolute '
                        'and relative change and where, timings excluded')
    p.add_argument('--cache', help=argparse.SUPPRESS)   # development: reuse task results
    p.set_defaults(func=cmd_reproduce, check=check_reproduce)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check = getattr(args, 'check', None)
        if check is not None:
            check(args)
        args.func(args)
    except UsageError as exc:
        parser.exit(2, f'delaystab {args.command}: ' + ' '.join(str(exc).split()) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
