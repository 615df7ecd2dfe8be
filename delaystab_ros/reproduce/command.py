"""The ``reproduce`` subcommand of ``delaystab`` (and ``python -m delaystab_ros.reproduce``)."""
from __future__ import annotations

import argparse
import sys

from .driver import read_report, reproduce

DESCRIPTION = '``delaystab reproduce --out DIR [--quick]``: every figure of the paper, recomputed.'


def report_file(path):
    """Check (argparse type) a report.json to compare with: a readable JSON object."""
    try:
        read_report(path)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return path


def cmd_reproduce(args):
    reproduce(args.out, quick=args.quick, jobs=args.jobs, progress=True,
              keep_logs=args.keep_logs, cache=args.cache,
              compare_with=getattr(args, 'compare_with', None))


def add_subcommands(subparsers):
    """Add ``reproduce`` to the ``delaystab`` subparsers (arguments checked as parsed)."""
    # cli imports this package to build its parser: import it here, not at module level
    from .. import cli
    p = subparsers.add_parser('reproduce',
                              help="regenerate every figure of the paper with REPORT.md")
    p.add_argument('--out', required=True, type=cli.out_dir,
                   help='output folder (PNGs, REPORT.md, report.json)')
    p.add_argument('--quick', action='store_true',
                   help='coarse version for CI (graph h = 10 ms, coarse grids)')
    p.add_argument('--jobs', type=cli.positive_int, default=None,
                   help='worker processes (default: min(2, CPUs))')
    p.add_argument('--keep-logs', action='store_true', help="keep the workers' node logs")
    p.add_argument('--compare-with', type=report_file, metavar='FILE',
                   help='a report.json to compare every new number with (default: the '
                        'report.json already in --out, if any); prints the largest absolute '
                        'and relative change and where, timings excluded')
    p.add_argument('--cache', help=argparse.SUPPRESS)   # development: reuse task results
    p.set_defaults(func=cmd_reproduce, check=cli.check_reproduce)
    return subparsers


def main(argv=None):
    parser = argparse.ArgumentParser(prog='delaystab-reproduce', description=DESCRIPTION)
    sub = parser.add_subparsers(dest='command')
    add_subcommands(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] != 'reproduce':
        argv = ['reproduce'] + argv
    args = parser.parse_args(argv)
    args.func(args)
    return 0
