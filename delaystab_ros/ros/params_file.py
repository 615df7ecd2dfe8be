"""
Scenario files and ``-p`` rules, read exactly as rcl reads them.

The same file works as ``--ros-args --params-file`` for nodes started by hand
and as ``delaystab run --params-file`` for the in-process graph, and gives the
same values both ways: this module follows ``rcl_yaml_param_parser``
(``parse.c``: ``get_value``, ``parse_value``, ``parse_file_events``) and
rclpy's ``_populate_node_parameters_from_rcl_params`` (``node.cpp``), checked
against the installed rcl in ``test/test_params_file.py``.  PyYAML's YAML 1.1
resolver is not used: it reads ``1e-1`` as a string and ``1_000`` as 1000,
rcl does the opposite.

Scalars (``get_value``), first rule that applies:

1. tagged ``!!str``: a string.
2. single- or double-quoted: a string (``'1.0'`` and ``"yes"`` stay strings).
3. otherwise (plain, also ``|`` and ``>`` blocks), exactly one of
   ``Y y yes Yes YES true True TRUE on On ON`` is true and
   ``N n no No NO false False FALSE off Off OFF`` is false.
4. ``strtoll(text, base 0)`` consuming the whole text without overflow: an
   integer.  Optional sign, then decimal, ``0x`` hexadecimal or a leading-0
   octal: ``010`` is 8, ``0x10`` is 16; ``08`` is no octal number and falls
   through to rule 5.
5. ``.nan .NaN .NAN`` and ``.inf .Inf .INF`` with an optional sign are NaN
   and +-infinity; otherwise ``strtod`` consuming the whole text without
   ERANGE: a double.  Decimal with an optional exponent (``1e-1``, ``1.``,
   ``.5``, ``9223372036854775808`` above int64), hexadecimal (``0x1p3``),
   ``inf``/``infinity``/``nan`` in any case.  ERANGE makes a string: a value
   beyond the doubles (``1e400``) and one below the smallest normal double
   (``1e-310``).
6. otherwise a string: ``1_000``, ``0o17``, ``0b11``, ``~``, ``null``, ``12:30``.

An empty plain value (``alpha:``) is an error, ``''`` is the empty string.
Tags other than ``!!str`` are ignored (``!!float 1`` is the integer 1).

Sequences: every entry a scalar read by the same rules, all of one type
(``[1, 0.0, 0.3]`` is an error: ``1`` is an integer); ``[]`` is a parameter
without a value (rclpy: type NOT_SET), the empty value of any array
parameter here.  A mapping under ``ros__parameters`` prefixes the names in it
(``a: {b: 1}`` is ``a.b``).  Aliases (``*x``) are refused.

Node keys: keys above ``ros__parameters`` are joined with ``/`` (``ns:`` then
``plant:`` is ``ns/plant``, the same as ``/ns/plant``).  A node's parameters
are taken from every entry whose key (with a leading ``/`` added) matches
the node's fully qualified name as a whole, where each ``/*`` of the key
stands for one ``/name`` (so ``/**`` for any number): ``/**`` any node,
``/*`` any node of the root namespace, ``/**/plant`` a plant in any
namespace, ``plant`` and ``/plant`` the plant of the root namespace,
``/ns/plant`` only the plant in ``/ns``.  Entries are kept in the order their
key first appears on the command line (every ``--params-file`` and ``-p``,
in order), and are applied in that order, a later entry overriding an
earlier one; a key seen again adds to its first entry.

``-p [node:]name:=value``: the value is read by the same rules; without
``node:`` the rule belongs to the ``/**`` entry.

Structures rcl reads in surprising ways are refused here with the reason
(keys beside ``ros__parameters`` under a node key, nested sequences,
several YAML documents).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import difflib
import math
import re
from typing import Any, Dict, List

import yaml

PARAMS_KEY = 'ros__parameters'

_TRUE = frozenset('Y y yes Yes YES true True TRUE on On ON'.split())
_FALSE = frozenset('N n no No NO false False FALSE off Off OFF'.split())
_SPECIAL = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan,
            **{f'{s}.{w}': (-math.inf if s == '-' else math.inf)
               for s in ('', '+', '-') for w in ('inf', 'Inf', 'INF')}}
_C_SPACE = ' \t\n\v\f\r'
_INT = re.compile(r'([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
_DEC = re.compile(r'[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?')
_HEX = re.compile(r'([+-]?)0[xX]([0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)([pP][+-]?[0-9]+)?')
_INF_NAN = re.compile(r'([+-]?)(inf|infinity|nan(\([0-9A-Za-z_]*\))?)', re.IGNORECASE)
_SMALLEST_NORMAL = 2.2250738585072014e-308
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
_STR_TAG = 'tag:yaml.org,2002:str'


class ParamsFileError(ValueError):
    pass


# --------------------------------------------------------------------------
# Scalars
# --------------------------------------------------------------------------

def _strtoll(text):
    """int, or None where C ``strtoll(text, &end, 0)`` stops early or overflows."""
    m = _INT.fullmatch(text.lstrip(_C_SPACE))
    if m is None:
        return None
    digits = m.group(2)
    if digits[:2] in ('0x', '0X'):
        value = int(digits[2:], 16)
    elif len(digits) > 1 and digits[0] == '0':
        value = int(digits[1:], 8)
    else:
        value = int(digits)
    value = -value if m.group(1) == '-' else value
    return value if -2 ** 63 <= value < 2 ** 63 else None   # ERANGE


def _strtod(text):
    """float, or None where C ``strtod`` stops early or sets ERANGE."""
    body = text.lstrip(_C_SPACE)
    if _INF_NAN.fullmatch(body):
        m = _INF_NAN.fullmatch(body)
        value = math.nan if m.group(2).lower().startswith('nan') else math.inf
        return -value if m.group(1) == '-' else value
    if _DEC.fullmatch(body):
        value = float(body)
        mantissa = re.split('[eE]', body)[0]
    elif _HEX.fullmatch(body):
        value = float.fromhex(body)
        mantissa = re.split('[pP]', body)[0][body.lower().index('x') + 1:]
    else:
        return None
    nonzero = any(c not in '0.+-' for c in mantissa)
    if math.isinf(value) or (nonzero and abs(value) < _SMALLEST_NORMAL):
        return None   # ERANGE: overflow, or underflow to a subnormal or zero
    return value


def scalar_value(text: str, quoted: bool = False, str_tag: bool = False):
    """Return the value rcl gives a YAML scalar (see the module docstring, rules 1-6)."""
    if str_tag or quoted:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    if text:
        value = _strtoll(text)
        if value is not None:
            return value
        value = _SPECIAL.get(text)
        if value is None:
            value = _strtod(text)
        if value is not None:
            return value
    return text


def _type_name(value):
    return {bool: 'bool', int: 'integer', float: 'double', str: 'string'}[type(value)]


# --------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------

@dataclass
class Entry:
    """One node key of the command line and the parameters written under it."""

    key: str                      # as written: 'plant', '/**', 'ns/plant'
    params: Dict[str, Any] = field(default_factory=dict)
    source: str = ''              # where the key first appeared, for messages
    lines: Dict[str, str] = field(default_factory=dict)   # parameter -> where it was set

    def where(self, name) -> str:
        return self.lines.get(name, self.source)

    @property
    def pattern(self) -> str:
        return self.key if self.key.startswith('/') else '/' + self.key

    @property
    def names_a_node(self) -> bool:
        """Tell whether the key names a node: False for a wildcard (``/**``, ``/ns/*``)."""
        return self.pattern.rsplit('/', 1)[-1] not in ('*', '**')

    def matches(self, fqn: str) -> bool:
        # rclpy: every '/*' of the key becomes '(/\w+)', the rest stays a regex.
        regex = self.pattern.replace('/*', r'(/\w+)')
        try:
            return re.fullmatch(regex, fqn) is not None
        except re.error:
            return False


class _Events:
    def __init__(self, path, text):
        self.path = path
        try:
            self.events = list(yaml.parse(text, Loader=getattr(yaml, 'CSafeLoader',
                                                               yaml.SafeLoader)))
        except yaml.YAMLError as exc:
            raise ParamsFileError(f'{path}: not valid YAML: '
                                  + ' '.join(str(exc).split())) from None
        self.i = 0

    def take(self):
        ev = self.events[self.i]
        self.i += 1
        return ev

    def peek(self):
        return self.events[self.i]

    def fail(self, ev, reason):
        raise ParamsFileError(f'{self.path}, line {ev.start_mark.line + 1}: {reason}')


def _scalar_of(ev):
    return scalar_value(ev.value, quoted=ev.style in ("'", '"'), str_tag=ev.tag == _STR_TAG)


def _read_value(src, name):
    ev = src.take()
    if isinstance(ev, yaml.AliasEvent):
        src.fail(ev, f'{name}: aliases (*{ev.anchor}) are not supported by rcl')
    if isinstance(ev, yaml.ScalarEvent):
        if ev.value == '' and ev.style not in ("'", '"'):
            src.fail(ev, f"{name}: no value (write '' for an empty string)")
        return _scalar_of(ev)
    if isinstance(ev, yaml.SequenceStartEvent):
        values, first = [], None
        while not isinstance(src.peek(), yaml.SequenceEndEvent):
            item = src.take()
            if not isinstance(item, yaml.ScalarEvent):
                src.fail(item, f'{name}: a parameter list holds scalars only')
            if item.value == '' and item.style not in ("'", '"'):
                src.fail(item, f'{name}: an empty entry in the list')
            value = _scalar_of(item)
            if first is None:
                first = _type_name(value)
            elif _type_name(value) != first:
                src.fail(item, f'{name}: every entry of a list must be of one type (rcl), '
                               f'got {first} and {_type_name(value)} {item.value!r}; write '
                               f'doubles with a point (1.0, not 1)')
            values.append(value)
        src.take()
        return values
    src.fail(ev, f'{name}: expected a value')


def _read_params(src, entry, prefix):
    while True:
        ev = src.take()
        if isinstance(ev, yaml.MappingEndEvent):
            return
        if not isinstance(ev, yaml.ScalarEvent) or ev.value == '':
            src.fail(ev, 'a parameter name must be a non-empty scalar')
        name = prefix + ev.value
        if isinstance(src.peek(), yaml.MappingStartEvent):
            src.take()
            _read_params(src, entry, name + '.')
        else:
            entry.lines[name] = f'{src.path}, line {ev.start_mark.line + 1}'
            entry.params[name] = _read_value(src, name)


def _check_node_key(src, ev, key):
    if key in ('/**', '/*', '**', '*'):
        return
    ns, _, node = key.rpartition('/')
    parts = list(ns.split('/')[1 if ns.startswith('/') else 0:]) if ns else []
    bad = [p for p in parts if p not in ('*', '**') and not _TOKEN.fullmatch(p)]
    if bad or (node not in ('*', '**') and not _TOKEN.fullmatch(node)):
        src.fail(ev, f'{key!r} is not a node name (names are letters, digits and _ and do '
                     f'not start with a digit; namespaces separated by /)')


def _read_nodes(src, ns, entries):
    while True:
        ev = src.take()
        if isinstance(ev, yaml.MappingEndEvent):
            return
        if not isinstance(ev, yaml.ScalarEvent) or ev.value == '':
            src.fail(ev, 'a node name must be a non-empty scalar')
        if ev.value.startswith(PARAMS_KEY):
            if not ns:
                src.fail(ev, f'{PARAMS_KEY} needs a node name above it')
            key = '/'.join(ns)
            _check_node_key(src, ev, key)
            body = src.take()
            if not isinstance(body, yaml.MappingStartEvent):
                src.fail(body, f'{key}: {PARAMS_KEY} must be a mapping of parameters')
            entry = entries.get(key)
            if entry is None:   # a key seen again adds to its first entry (rcl's find_node)
                entry = entries[key] = Entry(
                    key, source=f'{src.path}, line {ev.start_mark.line + 1}')
            _read_params(src, entry, '')
            following = src.peek()
            if not isinstance(following, yaml.MappingEndEvent):
                src.fail(following, f'{key}: keys beside {PARAMS_KEY} (rcl would read them as '
                                    'node names in the parent namespace); move them into '
                                    'an entry of their own')
            continue
        body = src.peek()
        if not isinstance(body, yaml.MappingStartEvent):
            src.fail(body, f'{"/".join(ns + [ev.value])}: a node entry needs a '
                           f"'{PARAMS_KEY}' mapping")
        src.take()
        _read_nodes(src, ns + [ev.value], entries)


def read_params_file(path) -> List[Entry]:
    """Read the entries of one params file, in the order their keys first appear."""
    try:
        with open(path, encoding='utf-8') as f:
            text = f.read()
    except OSError as exc:
        raise ParamsFileError(f'{path}: cannot read it: {exc.strerror or exc}') from None
    except UnicodeDecodeError as exc:
        raise ParamsFileError(f'{path}: not UTF-8 text: {exc.reason}') from None
    src = _Events(path, text)
    entries: Dict[str, Entry] = {}
    documents = 0
    while True:
        ev = src.take()
        if isinstance(ev, yaml.StreamEndEvent):
            break
        if isinstance(ev, (yaml.StreamStartEvent, yaml.DocumentEndEvent)):
            continue
        if isinstance(ev, yaml.DocumentStartEvent):
            documents += 1
            if documents > 1:
                src.fail(ev, 'one YAML document per params file')
            body = src.take()
            if isinstance(body, yaml.MappingStartEvent):
                _read_nodes(src, [], entries)
            elif not (isinstance(body, yaml.ScalarEvent) and body.value == ''
                      and body.style not in ("'", '"')):
                src.fail(body, 'expected a mapping of node names')
            continue
    return list(entries.values())


def parse_param_rule(rule: str, source='-p') -> Entry:
    """Parse the entry of one ``-p [node:]name:=value`` rule."""
    name, sep, text = rule.partition(':=')
    node = '/**'
    m = re.fullmatch(r'([A-Za-z0-9_]+):(.+)', name)
    if m:
        node, name = m.groups()
    if not sep or not re.fullmatch(r'[A-Za-z0-9_/]+(\.[A-Za-z0-9_/]+)*', name):
        raise ParamsFileError(f'{source} {rule!r}: expected [node:]name:=value')
    if not text.strip():
        raise ParamsFileError(f'{source} {rule!r}: no value after :=')
    src = _Events(f'{source} {rule}', text)
    src.take(), src.take()   # stream, document
    if isinstance(src.peek(), yaml.MappingStartEvent):
        raise ParamsFileError(f'{source} {rule!r}: a value is a scalar or a [list]')
    if isinstance(src.peek(), yaml.ScalarEvent) and src.peek().value == '' \
            and src.peek().style not in ("'", '"'):
        raise ParamsFileError(f'{source} {rule!r}: no value after :=')
    return Entry(node, {name: _read_value(src, name)}, source=f'{source} {rule}')


_VALUE_FLAGS = ('-r', '--remap', '-e', '--enclave', '--log-level', '--log-config-file',
                '--log-file-name')


def command_line_entries(argv) -> List[Entry]:
    """Collect the parameter entries of every ``--ros-args`` section of ``argv`` (rcl's order)."""
    entries: Dict[str, Entry] = {}

    def add(new):
        entry = entries.setdefault(new.key, Entry(new.key, source=new.source))
        entry.params.update(new.params)
        entry.lines.update({n: new.where(n) for n in new.params})

    args = list(argv or ())
    ros, i = False, 0
    while i < len(args):
        a = args[i]
        if not ros:
            ros = a == '--ros-args'
        elif a == '--':
            ros = False
        elif a in ('-p', '--param', '--params-file') + _VALUE_FLAGS:
            if i + 1 >= len(args):
                raise ParamsFileError(f'{a} needs a value')
            if a == '--params-file':
                for entry in read_params_file(args[i + 1]):
                    add(entry)
            elif a in ('-p', '--param'):
                add(parse_param_rule(args[i + 1], a))
            i += 1
        i += 1
    return list(entries.values())


def node_overrides(entries, fqn) -> Dict[str, tuple]:
    """``{name: (value, entry)}`` rclpy gives the node ``fqn`` from ``entries``."""
    out = {}
    for entry in entries:
        if entry.matches(fqn):
            for name, value in entry.params.items():
                out[name] = (value, entry)
    return out


def closest(name, candidates) -> str:
    """`` (did you mean 'x'?)`` for the nearest of ``candidates``, or ''."""
    match = difflib.get_close_matches(str(name), list(candidates), n=1, cutoff=0.6)
    return f' (did you mean {match[0]!r}?)' if match else ''
