"""
Run events on ``/delaystab/run_event``: JSON objects checked against one typed schema.

Any node on the domain can publish on the topic (it is transient-local, so a
malformed event also reaches every node that starts later), so an event is
used only once :func:`parse_event` has checked it: a known ``event`` kind, an
integer ``run`` id, the run's ``key`` (16 hex digits) and every field that
kind needs, with its type, finite numbers and sizes that agree with each
other (a start event's ``initial_state`` is ``batch x dim`` values).  A
field a kind does not know is left as it came (a newer node may add one);
one it needs and lacks, or of the wrong type, rejects the whole event.

Kinds (who sends them, what they carry beyond ``event``, ``run``, ``key``,
``node``):

* ``start`` (plant): system, n, dim, batch, step, step_ns, duration, steps,
  mode, clock, applied_members, names, initial_state, t0_ns.
* ``end`` (plant): t, steps; optional counts, an ``error`` text, and
  ``superseded_by`` when a reset ended the run before its time.
* ``parameter`` (any): name, value; ``t`` and ``step`` where it took effect,
  or ``source_t`` (the controller: the stamp of the first state it was used on).
* ``relay`` (delay_relay at its first input of a run): side, mode, clock,
  delay, effective_delay.
* ``relay_stats`` (wall-mode relay, 1 Hz): released, dropped, prehistory, queued.
* ``wall_start`` (plant, wall mode): t0_ns.
* ``peer_missing`` (plant): peer, t; silent_for, the seconds of silence when said.
* ``refuse`` (any node that cannot take part in the run): reason.
* ``flow`` (plant, sim mode): paused, waiting_for: the loop waits for an
  observer (its silence is then no lost plant), or goes on again.
"""
from __future__ import annotations

import json
import math

import numpy as np
from std_msgs.msg import String

from .conversions import KEY_DIGITS, MessageError, RUN_ID_MAX
from ..core.systems import component_names

MAX_EVENT_BYTES = 64 << 20   # a start event of a 1,000,000-member ensemble is ~60 MB
MAX_TEXT = 2000
MODES = ('sim', 'wall')
CLOCKS = ('sim', 'system')


def _int(lo=None, hi=None):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, int):
            return 'an integer'
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            return f'an integer in [{lo}, {hi}]'
        return None
    return check


def _float(lo=None, hi=None, positive=False):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return 'a finite number'
        if positive and not v > 0:
            return 'a positive number'
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            return f'a number in [{lo}, {hi}]'
        return None
    return check


_FINITE = _float()   # the check of a list of plain finite numbers, which has a fast path


def _text(choices=None):
    def check(v):
        if not isinstance(v, str) or len(v) > MAX_TEXT:
            return f'a string of at most {MAX_TEXT} characters'
        if choices is not None and v not in choices:
            return f'one of {list(choices)}'
        return None
    return check


def _bool(v):
    return None if isinstance(v, bool) else 'true or false'


def _key(v):
    if not (isinstance(v, str) and len(v) == KEY_DIGITS and
            all(c in '0123456789abcdef' for c in v)):
        return f'{KEY_DIGITS} lowercase hex digits'
    return None


def _finite_numbers(v) -> bool:
    """Tell whether every entry of the list ``v`` is a finite int or float (not a bool)."""
    # A start event of a large ensemble holds millions: types by set, finiteness by numpy.
    if not {type(x) for x in v} <= {int, float}:
        return False
    try:
        return bool(np.isfinite(np.array(v, dtype=float)).all())
    except OverflowError:   # an int too large for a double
        return False


def _list_of(item_check, max_len=None):
    def check(v):
        if not isinstance(v, list) or (max_len is not None and len(v) > max_len):
            return 'a list' if max_len is None else f'a list of at most {max_len} entries'
        if item_check is _FINITE and _finite_numbers(v):
            return None
        for x in v:
            reason = item_check(x)
            if reason:
                return f'a list of {reason}s'
        return None
    return check


def _json_value(v):
    """Any JSON scalar or list of scalars: a parameter's value."""
    scalars = (str, int, float, bool)
    if isinstance(v, float) and not math.isfinite(v):
        return 'a finite value'
    if isinstance(v, scalars):
        return None
    if isinstance(v, list) and all(isinstance(x, scalars) for x in v):
        return None
    return 'a parameter value (a scalar or a list of scalars)'


def _counts(v):
    if not isinstance(v, dict) or not all(isinstance(k, str) and not isinstance(n, bool) and
                                          isinstance(n, int) for k, n in v.items()):
        return 'a mapping of names to counts'
    return None


COMMON = {'run': _int(1, RUN_ID_MAX), 'key': _key, 'node': _text()}
_COUNT = _int(0)
SCHEMA = {
    'start': {'system': _text(), 'n': _int(2, 64), 'dim': _int(1, 4096),
              'batch': _int(1, 10_000_000), 'step': _float(positive=True),
              'step_ns': _int(1), 'duration': _float(lo=0.0), 'steps': _COUNT,
              'mode': _text(MODES), 'clock': _text(CLOCKS), 'applied_members': _int(1),
              'names': _list_of(_text(), 4096), 'initial_state': _list_of(_FINITE),
              't0_ns': _int()},
    'end': {'t': _float(), 'steps': _COUNT},
    'parameter': {'name': _text(), 'value': _json_value},
    'relay': {'side': _text(('sensor', 'actuator')), 'mode': _text(MODES),
              'clock': _text(CLOCKS), 'delay': _float(lo=0.0),
              'effective_delay': _float(lo=0.0)},
    'relay_stats': {'released': _COUNT, 'dropped': _COUNT, 'prehistory': _COUNT,
                    'queued': _COUNT},
    'wall_start': {'t0_ns': _int()},
    'peer_missing': {'peer': _text(), 't': _float()},
    'refuse': {'reason': _text()},
    'flow': {'paused': _bool, 'waiting_for': _text()},
}
# Fields a kind may carry, checked when present.
OPTIONAL = {
    'end': {'late_controls': _COUNT, 'reoffers': _COUNT, 'rejected': _counts,
            'applied': _COUNT, 'error': _text(), 'superseded_by': _int(1, RUN_ID_MAX),
            'missed_ticks': _COUNT, 'late_ticks': _COUNT, 'stale_ticks': _COUNT,
            'out_of_order_controls': _COUNT, 'state_messages': _COUNT},
    'parameter': {'t': _float(), 'step': _COUNT, 'source_t': _float(),
                  'effective_delay': _float(lo=0.0)},
    'start': {'block': _int(0, 1_000_000), 'block_bytes': _int(1)},
    'relay': {'jitter': _text(), 'jitter_scale': _float(lo=0.0),
              'drop_rate': _float(0.0, 1.0)},
    'peer_missing': {'silent_for': _float(lo=0.0)},
}


def _no_constant(name):
    raise ValueError(f'{name} is not a JSON number')   # strict JSON has no NaN/Infinity


def event_msg(**fields) -> String:
    """Make a run event as JSON on /delaystab/run_event (``run`` may be a RunKey)."""
    run = fields.get('run')
    if hasattr(run, 'key'):
        fields['run'], fields['key'] = int(run.run), run.key
    return String(data=json.dumps(fields, sort_keys=True, allow_nan=False))


def parse_event(msg: String) -> dict:
    """
    Return the checked event in ``msg``.

    Raises
    ------
    MessageError
        Not JSON, not an object, an unknown kind, a missing field or one of
        the wrong type or size; the text names the field and what it must be.

    """
    data = msg.data
    if len(data) > MAX_EVENT_BYTES:
        raise MessageError(f'run event of {len(data)} bytes is larger than {MAX_EVENT_BYTES}')
    try:
        event = json.loads(data, parse_constant=_no_constant)
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise MessageError(f'run event is not JSON: {exc}') from None
    if not isinstance(event, dict):
        raise MessageError(f'run event is not a JSON object: {data[:80]!r}')
    return check_event(event)


def check_event(event: dict) -> dict:
    """``event`` itself if it fits the schema (see :func:`parse_event`)."""
    kind = event.get('event')
    if kind not in SCHEMA:
        raise MessageError(f'run event kind {str(kind)[:40]!r} is not one of {sorted(SCHEMA)}')
    for name, check in (*COMMON.items(), *SCHEMA[kind].items()):
        if name not in event:
            raise MessageError(f'{kind} event lacks {name!r}')
        reason = check(event[name])
        if reason:
            raise MessageError(f'{kind} event: {name!r} must be {reason}, '
                               f'got {str(event[name])[:60]!r}')
    for name, check in OPTIONAL.get(kind, {}).items():
        if name in event:
            reason = check(event[name])
            if reason:
                raise MessageError(f'{kind} event: {name!r} must be {reason}, '
                                   f'got {str(event[name])[:60]!r}')
    if kind == 'start':
        n, dim, batch = event['n'], event['dim'], event['batch']
        try:
            # Names only: nothing is built for what an untrusted event names.
            names = component_names(event['system'], n)
        except ValueError as exc:
            raise MessageError(f'start event: {exc}') from None
        if dim != len(names) or list(event['names']) != names:
            raise MessageError(f'start event: dim {dim} and names {event["names"][:10]} are not '
                               f'those of {event["system"]} (dim {len(names)}: '
                               f'{", ".join(names[:12])})')
        if len(event['initial_state']) != batch * dim:
            raise MessageError(f'start event: initial_state has {len(event["initial_state"])} '
                               f'values, expected batch {batch} x dim {dim}')
        if abs(event['step'] * 1e9 - event['step_ns']) > 0.5:
            raise MessageError('start event: step and step_ns disagree')
        if not 1 <= event['applied_members'] <= batch:
            raise MessageError('start event: applied_members must be in [1, batch]')
    return event


def progress_msg(node: str, run, step: int) -> String:
    """
    Make the ``/delaystab/progress`` message: ``node`` has taken ``run`` up to ``step``.

    ``node`` has taken (recorded) every state of ``run`` up to ``step``; the sim-mode
    plant runs at most ``FLOW_WINDOW`` messages ahead of it.
    """
    return String(data=json.dumps({'node': node, 'run': int(run.run), 'key': run.key,
                                   'step': int(step)}))


def parse_progress(msg: String):
    """``(node, RunKey, step)`` of a progress message; MessageError if malformed."""
    from .conversions import RunKey
    if len(msg.data) > MAX_TEXT:
        raise MessageError(f'progress message of {len(msg.data)} bytes is too long')
    try:
        p = json.loads(msg.data, parse_constant=_no_constant)
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise MessageError(f'progress message is not JSON: {exc}') from None
    if not isinstance(p, dict):
        raise MessageError('progress message is not a JSON object')
    for name, check in (*COMMON.items(), ('step', _int(-1))):
        reason = check(p.get(name))
        if reason:
            raise MessageError(f'progress message: {name!r} must be {reason}')
    return p['node'], RunKey(p['run'], p['key']), p['step']
