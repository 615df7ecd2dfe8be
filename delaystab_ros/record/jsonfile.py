"""
The JSON files of a record (run.json, summary.json): one top-level key per line.

``json.dump(indent=...)`` falls back to the pure-Python encoder and puts every
list element on a line of its own: the summary of a 10,000-member ensemble
took 0.15 s to write and ran to 60,000 lines.  One key per line, each value in
compact JSON from the C encoder, keeps a small file as readable and a large
one fast.
"""
from __future__ import annotations

import json
import math

import numpy as np


def to_jsonable(value):
    """
    Make ``value`` plain JSON: numpy to Python, inf/nan to None, keys to str.

    Strict JSON has neither inf nor nan.

    The one conversion every JSON file and message of the package goes through.
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(obj, allow_nan=False) -> str:
    """``obj`` as JSON; a non-empty dict with one ``"key": value`` per line."""
    if not isinstance(obj, dict) or not obj:
        return json.dumps(obj, allow_nan=allow_nan) + '\n'
    lines = [f' {json.dumps(str(k))}: {json.dumps(v, allow_nan=allow_nan)}'
             for k, v in obj.items()]
    return '{\n' + ',\n'.join(lines) + '\n}\n'


def dump(obj, f, allow_nan=False):
    """Write :func:`dumps` of ``obj`` to the open text file ``f``."""
    f.write(dumps(obj, allow_nan=allow_nan))


def write_atomic(path, obj):
    """
    Write :func:`dumps` of ``obj`` to ``path`` whole or not at all.

    A tmp file is renamed over it; OSError if it cannot be written, with no
    tmp file left.
    """
    import os
    tmp = f'{path}.tmp'
    try:
        with open(tmp, 'w') as f:
            f.write(dumps(obj))
        os.replace(tmp, path)
    except OSError:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise
