"""
Compare two report.json files number by number (did a code change change a result).

:func:`compare_reports` walks both reports together (dicts by key, lists by
index) and records every number that changed, with its path (``/``-separated
keys and list indices, e.g. ``figures/9/graph_vs_reference/0/max_abs_diff``),
every key (or list item) present in one report only, and every other value
(text, yes/no, null, a type) that differs.  Timings and facts about the run
rather than its results are left out (:func:`is_excluded`): on report.json
these are ``wall_time_s``, ``task_times_s`` (all of it), ``jobs`` and, on a run
from cached task results, ``cached_compute_wall_time_s``.  Names with "time" in
them are not all timings: ``figures/4/switching_time`` and
``figures/2/t_hit_inside`` are results and are compared.
"""
from __future__ import annotations

import math

#: run facts (not results) excluded by name wherever they appear
EXCLUDED_NAMES = frozenset({'jobs', 'host', 'hostname', 'cpu_count', 'cpus', 'python',
                            'python_version', 'platform'})


def is_excluded(name) -> bool:
    """
    Tell whether a key is left out: a timing, or a fact about the machine or the run.

    Wall-clock keys (``*wall*``, ``*seconds*``, ``*time*_s``: times in seconds such as
    ``wall_time_s``, ``task_times_s``) and :data:`EXCLUDED_NAMES` (``jobs``, host facts).
    """
    n = str(name).lower()
    return (n in EXCLUDED_NAMES or 'wall' in n or 'seconds' in n
            or ('time' in n and n.endswith('_s')))


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _join(path, key):
    key = str(key).replace('~', '~0').replace('/', '~1')
    return f'{path}/{key}' if path else key


def _change(path, old, new):
    if old == new or (math.isnan(old) and math.isnan(new)):
        return None
    d = abs(new - old)
    if math.isnan(d):
        d = math.inf
    if old != 0:
        rel = d / abs(old)
    else:
        rel = math.inf
    return {'path': path, 'old': old, 'new': new, 'abs_change': d, 'rel_change': rel}


def compare_reports(old, new, exclude=is_excluded) -> dict:
    """
    Every difference between two reports (parsed report.json, or any JSON-like value).

    Returns a dict:

    * ``numbers_compared``: numbers found at the same path in both;
    * ``changes``: the numbers that differ, ``{path, old, new, abs_change, rel_change}``,
      largest absolute change first (``rel_change`` = abs_change / |old|, inf if old is 0);
    * ``max_abs_change``, ``max_rel_change``: ``{path, old, new, value}`` of the largest
      (``value`` 0.0 and ``path`` None when nothing changed);
    * ``only_in_old``, ``only_in_new``: paths of keys or list items in one report only;
    * ``other_changes``: ``{path, old, new}`` of differing values that are not two numbers
      (text, yes/no, null, a number against anything else, a dict against a list);
    * ``excluded``: the paths left out by ``exclude(key name)`` (in either report);
    * ``identical``: nothing changed, nothing missing (excluded keys aside).

    Booleans are compared as values (a flip is an ``other_change``), not as numbers.
    """
    acc = {'numbers_compared': 0, 'changes': [], 'only_in_old': [], 'only_in_new': [],
           'other_changes': [], 'excluded': set()}

    def walk(a, b, path):
        if isinstance(a, dict) and isinstance(b, dict):
            for k in a:
                p = _join(path, k)
                if exclude(k):
                    acc['excluded'].add(p)
                elif k not in b:
                    acc['only_in_old'].append(p)
                else:
                    walk(a[k], b[k], p)
            for k in b:
                if k in a:
                    continue
                p = _join(path, k)
                if exclude(k):
                    acc['excluded'].add(p)
                else:
                    acc['only_in_new'].append(p)
        elif isinstance(a, list) and isinstance(b, list):
            for i, (x, y) in enumerate(zip(a, b)):
                walk(x, y, _join(path, i))
            acc['only_in_old'] += [_join(path, i) for i in range(len(b), len(a))]
            acc['only_in_new'] += [_join(path, i) for i in range(len(a), len(b))]
        elif _is_number(a) and _is_number(b):
            acc['numbers_compared'] += 1
            c = _change(path, float(a), float(b))
            if c is not None:
                acc['changes'].append(c)
        elif type(a) is not type(b) or a != b:
            acc['other_changes'].append({'path': path, 'old': a, 'new': b})

    walk(old, new, '')
    changes = sorted(acc['changes'], key=lambda c: -c['abs_change'])

    def largest(field):
        if not changes:
            return {'path': None, 'old': None, 'new': None, 'value': 0.0}
        c = max(changes, key=lambda c: c[field])
        return {'path': c['path'], 'old': c['old'], 'new': c['new'], 'value': c[field]}

    return {'numbers_compared': acc['numbers_compared'], 'changes': changes,
            'max_abs_change': largest('abs_change'), 'max_rel_change': largest('rel_change'),
            'only_in_old': acc['only_in_old'], 'only_in_new': acc['only_in_new'],
            'other_changes': acc['other_changes'], 'excluded': sorted(acc['excluded']),
            'identical': not (changes or acc['only_in_old'] or acc['only_in_new']
                              or acc['other_changes'])}


def _where(m):
    if m['path'] is None:
        return '0'
    return f"{m['value']:.3g} at {m['path']} ({m['old']!r} -> {m['new']!r})"


def _paths(paths, limit):
    shown = ', '.join(paths[:limit])
    return shown + (f', ... ({len(paths) - limit} more)' if len(paths) > limit else '')


def same_numbers(result, rtol=1e-12) -> bool:
    """
    Tell whether every number of the old report is in the new one, within ``rtol``.

    Keys only in the new report (a new figure) are additions, not changes.
    """
    m = result['max_rel_change']
    return (not result['only_in_old'] and not result['other_changes']
            and (m['path'] is None or m['value'] <= rtol))


def format_comparison(result, old_name='old report', limit=10) -> str:
    """Format what ``reproduce`` prints: one summary line, then what is missing or changed."""
    c = result
    lines = [f'compared with {old_name}: {c["numbers_compared"]} numbers, '
             f'{len(c["changes"])} changed; '
             f'largest absolute change {_where(c["max_abs_change"])}; '
             f'largest relative change {_where(c["max_rel_change"])}; '
             f'{len(c["only_in_old"])} keys only in the old report, '
             f'{len(c["only_in_new"])} only in the new, '
             f'{len(c["other_changes"])} other values changed'
             + (' -- IDENTICAL' if c['identical'] else
                ' -- SAME NUMBERS to 1e-12 (only additions)' if same_numbers(c) else
                ' -- DIFFERENT'),
             '  excluded (timings, run facts): ' + (_paths(c['excluded'], limit) or 'none')]
    if c['only_in_old']:
        lines.append('  only in the old report: ' + _paths(c['only_in_old'], limit))
    if c['only_in_new']:
        lines.append('  only in the new report: ' + _paths(c['only_in_new'], limit))
    for o in c['other_changes'][:limit]:
        lines.append(f"  changed: {o['path']}: {o['old']!r} -> {o['new']!r}")
    if len(c['other_changes']) > limit:
        lines.append(f"  ... {len(c['other_changes']) - limit} more values changed")
    return '\n'.join(lines)
