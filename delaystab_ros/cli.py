"""``delaystab``: the command line of the package.

    delaystab theory --alpha A --delay T [--json]
    delaystab basin  --alpha A --delay T [--engine reference|ros] [--json]
    delaystab run    [--params-file F] [--out DIR] [flags] [--json]
    delaystab replay RECORD_DIR|BAG_DIR [--out PNG] [--json]

Every number printed with ``--json`` is a plain JSON number or boolean.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np

from . import jsonfile


def _clean(value):
    """JSON-safe: numpy to Python, inf/nan to None (strict JSON has neither)."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _emit(result, as_json, title=None):
    result = _clean(result)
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


def cmd_theory(args):
    from .core import theory
    _emit(theory.summary(args.alpha, args.delay), args.json,
          f'First-order theory, alpha = {args.alpha}, delay = {args.delay}')


def cmd_basin(args):
    if args.engine == 'ros':
        from .graph_experiments import basin_boundary_ros
        result = basin_boundary_ros(args.alpha, args.delay, step=args.step,
                                    history=args.history, progress=not args.json)
    else:
        from .core.experiments import basin_boundary_coefficient
        result = basin_boundary_coefficient(args.alpha, args.delay, history=args.history,
                                            engine=args.engine)
    _emit(result, args.json, f'Basin boundary z* = c (x0^2 + y0^2), engine {args.engine}')


def _scenario(args):
    from .params_file import NODES, load_params_file
    params = load_params_file(args.params_file) if args.params_file else \
        {n: {} for n in NODES}
    flags = {
        ('plant', 'system'): args.system, ('plant', 'n'): args.n,
        ('plant', 'initial_state'): args.initial_state, ('plant', 'step'): args.step,
        ('plant', 'duration'): args.duration, ('controller', 'alpha'): args.alpha,
        ('delay_relay', 'alpha'): args.alpha, ('delay_relay', 'delay'): args.delay,
        ('delay_relay', 'history'): args.history, ('controller', 'order'): args.order,
        ('delay_relay', 'order'): args.order,
        ('monitor', 'record_every'): args.record_every,
    }
    if args.mode is not None:
        flags[('plant', 'mode')] = args.mode
        flags[('delay_relay', 'mode')] = args.mode
    for (node, name), value in flags.items():
        if value is not None:
            params.setdefault(node, {})[name] = value
    params.setdefault('monitor', {})['out_dir'] = args.out
    return params


def _load_schedule(path):
    if path is None:
        return []
    with open(path) as f:
        data = json.load(f)
    try:
        return [(float(t), str(node), str(name), value) for t, node, name, value in data]
    except (TypeError, ValueError):
        raise SystemExit(f'{path}: a schedule is a JSON list of [time, node, parameter, value]')


def cmd_run(args):
    from .params_file import ParamsFileError
    from .plots import plot_run
    from .runner import RunError, run_graph
    try:
        params = _scenario(args)
    except ParamsFileError as exc:
        raise SystemExit(f'delaystab run: {exc}')
    os.makedirs(args.out, exist_ok=True)
    try:
        result = run_graph(params, executor=args.executor, placement=args.placement,
                           schedule=_load_schedule(args.schedule), progress=not args.json)
    except (RunError, ValueError) as exc:
        raise SystemExit(f'delaystab run: {exc}')
    png = os.path.join(args.out, 'run.png')
    p = params['plant']
    plot_run(result.directory, png,
             title=f"alpha = {params['controller'].get('alpha', 1.0)}, "
                   f"delay = {params['delay_relay'].get('delay', 0.1)}, "
                   f"h = {p.get('step', 1e-3)}, history = "
                   f"{params['delay_relay'].get('history', 'iota+')}")
    summary = dict(result.summary, record=result.directory, figure=png,
                   wall_time=result.wall_time, steps_per_second=result.steps / result.wall_time)
    if params['plant'].get('mode') == 'wall':
        from .graph_experiments import compare_with_reference
        summary['reference_at_measured_delay'] = compare_with_reference(
            result.directory, result.summary, params['controller'].get('alpha', 1.0),
            history=params['delay_relay'].get('history', 'iota+'),
            order=params['controller'].get('order', 'consistent'))
    with open(os.path.join(args.out, 'summary.json'), 'w') as f:
        jsonfile.dump(_clean(summary), f)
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


def cmd_replay(args):
    from .bag import BagError
    from .replay import replay
    if not os.path.exists(args.record):
        raise SystemExit(f'delaystab replay: {args.record}: no such record or bag')
    try:
        result = replay(args.record, png=args.out)
    except BagError as exc:
        raise SystemExit(f'delaystab replay: {exc}')
    except (OSError, ValueError, KeyError) as exc:
        raise SystemExit(f'delaystab replay: {args.record} is not a readable monitor record '
                         f'or bag: {type(exc).__name__}: {exc}')
    _emit(result, args.json, f'Replay of {args.record}')


def _add_scenario_flags(p):
    p.add_argument('--params-file', help="scenario YAML (ROS 'node: ros__parameters:' format)")
    p.add_argument('--system', choices=('planar', 'so3', 'son'))
    p.add_argument('--n', type=int, help='dimension for --system son')
    p.add_argument('--initial-state', type=float, nargs='+', metavar='V',
                   help='initial state(s), batch x dim values')
    p.add_argument('--alpha', type=float)
    p.add_argument('--delay', type=float)
    p.add_argument('--step', type=float, help='sampling step h')
    p.add_argument('--duration', type=float)
    p.add_argument('--history', choices=('constant', 'iota+', 'iota-', 'iota'))
    p.add_argument('--order', choices=('consistent', 'printed'))
    p.add_argument('--record-every', type=int)
    p.add_argument('--mode', choices=('sim', 'wall'),
                   help='sim: deterministic lockstep (default); wall: real latency on the '
                        'steady clock')


def build_parser():
    parser = argparse.ArgumentParser(prog='delaystab', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)

    p = sub.add_parser('theory', help='first-order theory numbers for (alpha, delay)')
    p.add_argument('--alpha', type=float, required=True)
    p.add_argument('--delay', type=float, required=True)
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_theory)

    p = sub.add_parser('basin', help='basin boundary coefficient c (z* = c r^2)')
    p.add_argument('--alpha', type=float, required=True)
    p.add_argument('--delay', type=float, required=True)
    p.add_argument('--engine', choices=('reference', 'ros', 'sampled'), default='reference')
    p.add_argument('--step', type=float, default=1e-3, help='h for --engine ros')
    p.add_argument('--history', default='iota+', choices=('constant', 'iota+', 'iota-'))
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_basin)

    p = sub.add_parser('run', help='run the node graph once (sim mode) and record it')
    _add_scenario_flags(p)
    p.add_argument('--out', default='results/run', help='folder for the record and the PNG')
    p.add_argument('--executor', choices=('events', 'single'), default='events')
    p.add_argument('--placement', choices=('sensor', 'actuator', 'split'), default='sensor')
    p.add_argument('--schedule', help='JSON list of [time, node, parameter, value] changes')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_run)

    p = sub.add_parser('replay', help='re-plot a recorded run and recompute its summary')
    p.add_argument('record', metavar='RECORD_OR_BAG',
                   help='a run folder written by the monitor, or a bag folder (run<id>_bag/) '
                        'written by the bag_recorder')
    p.add_argument('--out', help='PNG to write (default: RECORD/replay.png; for a bag '
                                 'BAG_replay.png next to it)')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_replay)

    from . import reproduce, sweeps
    sweeps.add_subcommands(sub)      # rate, heatmap
    reproduce.add_subcommands(sub)   # reproduce
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    args.func(args)
    return 0


if __name__ == '__main__':
    sys.exit(main())
