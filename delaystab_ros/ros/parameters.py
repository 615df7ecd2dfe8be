"""
Declared, described and validated node parameters.

Every parameter is declared from a :class:`Spec` with a ParameterDescriptor
(description, range, read_only).  rclpy's own type check rejects a wrong type
without naming the parameter, so descriptors use ``dynamic_typing`` and the
type is checked here, with a reason that names the parameter and what it
accepts.  A rejected value leaves the node on its old value (rclpy only
stores a value after every callback accepted it).

Start-up values (a params file, ``-p``, ``parameter_overrides=``) are
checked before anything is declared, so a bad one is refused with our
reason and not with the exception rclpy raises from ``declare_parameter``.
A start-up value for a parameter the node does not declare is refused too,
with the closest valid name; one that reaches the node only through a
wildcard entry (``/**``) is accepted if another delaystab node declares it,
since one params file serves every node.

The same checks run without a node: :func:`node_specs` reads a node class's
specs and :func:`check_values` validates a ``{parameter: value}`` mapping
against them, which is how ``delaystab run`` checks a whole scenario before
it starts anything.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

_TYPES = {
    'double': (ParameterType.PARAMETER_DOUBLE, Parameter.Type.DOUBLE),
    'integer': (ParameterType.PARAMETER_INTEGER, Parameter.Type.INTEGER),
    'string': (ParameterType.PARAMETER_STRING, Parameter.Type.STRING),
    'bool': (ParameterType.PARAMETER_BOOL, Parameter.Type.BOOL),
    'double_array': (ParameterType.PARAMETER_DOUBLE_ARRAY, Parameter.Type.DOUBLE_ARRAY),
    'string_array': (ParameterType.PARAMETER_STRING_ARRAY, Parameter.Type.STRING_ARRAY),
}

# Declared by rclpy's Node itself; a start-up value for one is rclpy's business.
RCLPY_PARAMETERS = {'use_sim_time': 'bool', 'start_type_description_service': 'bool'}
RCLPY_PREFIXES = ('qos_overrides.',)

_REFUSED = '\x00 refused by delaystab before the descriptor check'
_COMMAND_LINE: Optional[list] = None   # params_file.Entry list of the process's --ros-args


class ParameterError(ValueError):
    """Start-up values a node refuses; the message is one line."""


def use_command_line(entries) -> None:
    """
    Tell :class:`ParameterSet` which entries of the command line gave the overrides.

    ``entries`` is :func:`delaystab_ros.ros.params_file.command_line_entries` of
    the arguments rclpy was initialised with (``run_node`` does this); it
    tells a wildcard entry's parameter from one written for the node.
    """
    global _COMMAND_LINE
    _COMMAND_LINE = list(entries)


def show(value, limit=60) -> str:
    """``repr(value)``, a long list cut short with its length."""
    if hasattr(value, 'tolist') and not isinstance(value, (str, bytes)):
        value = value.tolist()   # numpy arrays, array.array from a message
    if isinstance(value, tuple):
        value = list(value)
    text = repr(value)
    if len(text) > limit:
        text = text[:limit] + ' ...' + (f' ({len(value)} values)' if isinstance(value, list)
                                        else '')
    return text


def _fmt(x) -> str:
    return repr(x) if isinstance(x, float) else str(x)


@dataclass
class Spec:
    """
    One parameter: its type, default, meaning and the values it accepts.

    ``range`` is ``(lo, hi)``, inclusive; a bound may name another parameter
    of the same set declared before this one (``(0.0, 'max_delay')``), and
    ``math.inf`` leaves a side open.  For ``double_array`` the range holds for
    every entry and ``max_len`` bounds the length.  ``check(value) -> str |
    None`` adds a rule the descriptor cannot express (a reason string
    rejects the value).
    """

    # ``type`` and ``range`` shadow builtins (flake8 A003) but are the public keywords every
    # node's Spec is built with.
    name: str
    type: str  # noqa: A003
    default: Any
    description: str
    range: Optional[tuple] = None  # noqa: A003
    choices: Optional[Sequence[str]] = None
    read_only: bool = False
    check: Optional[Callable[[Any], Optional[str]]] = field(default=None, repr=False)
    max_len: Optional[int] = None

    def bounds(self, values: Optional[Mapping[str, Any]] = None):
        """``(lo, hi)`` with parameter names replaced by their values; None if one is unknown."""
        if not self.range:
            return None
        out = []
        for b in self.range:
            if isinstance(b, str):
                if values is None or b not in values:
                    return None
                b = values[b]
            out.append(b)
        return tuple(out)

    def _range_text(self, values=None) -> str:
        lo, hi = self.range
        resolved = self.bounds(values)
        parts = []
        for b, r in zip((lo, hi), resolved or (None, None)):
            if isinstance(b, str):
                parts.append(f'{b} = {_fmt(r)}' if r is not None else b)
            else:
                parts.append(_fmt(b))
        if hi == math.inf:
            return f'>= {parts[0]}'
        return f'in [{parts[0]}, {parts[1]}]'

    def allowed(self, values: Optional[Mapping[str, Any]] = None) -> str:
        """Say what the parameter accepts, in words (bounds resolved against ``values``)."""
        if self.choices:
            return f'one of {list(self.choices)}'
        if self.type.endswith('_array'):
            item = self.type[:-len('_array')]
            text = f'a list of {item}s'
            if self.range:
                text += f', every entry {self._range_text(values)}'
            if self.max_len is not None:
                text += f', at most {self.max_len} entries'
            return text
        if self.range:
            article = 'an' if self.type[0] in 'aeiou' else 'a'
            return f'{article} {self.type} {self._range_text(values)}'
        return f"{'an' if self.type[0] in 'aeiou' else 'a'} {self.type}"

    def descriptor(self, values: Optional[Mapping[str, Any]] = None) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, type=_TYPES[self.type][0],
                                description=self.description, read_only=self.read_only,
                                dynamic_typing=True)
        if self.choices:
            d.additional_constraints = f'one of: {", ".join(self.choices)}'
        bounds = self.bounds(values)
        if bounds and self.type == 'double' and all(math.isfinite(b) for b in bounds):
            d.floating_point_range = [FloatingPointRange(
                from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
        if bounds and self.type == 'integer':
            d.integer_range = [IntegerRange(from_value=int(bounds[0]),
                                            to_value=int(bounds[1]), step=1)]
        if self.type.endswith('_array') or (self.range and not d.floating_point_range
                                            and not d.integer_range):
            d.additional_constraints = self.allowed(values)
        return d

    def normalize(self, param: Parameter) -> Parameter:
        """
        Take an empty list of any element type (or none: YAML ``[]``) as this array type.

        An empty YAML/CLI list has no element type (rclpy makes it NOT_SET or
        a byte array); it is the empty value of every array parameter.
        """
        if self.type.endswith('_array') and param.type_ != _TYPES[self.type][1] and (
                param.type_ == Parameter.Type.NOT_SET or
                (param.type_.name.endswith('_ARRAY') and len(param.value) == 0)):
            return Parameter(self.name, _TYPES[self.type][1], [])
        return param

    def validate(self, param: Parameter, values: Optional[Mapping[str, Any]] = None,
                 run_check: bool = True) -> Optional[str]:
        """
        None if ``param`` is acceptable, else the reason it is not.

        ``values`` holds the other parameters of the set, for bounds that
        name one; a bound whose parameter is not in it is not checked.
        """
        param = self.normalize(param)
        value = param.value
        if param.type_ != _TYPES[self.type][1]:
            got = 'no value' if param.type_ == Parameter.Type.NOT_SET else \
                f'{param.type_.name.lower()} {show(value)}'
            return f'{self.name}: expected {self.allowed(values)}, got {got}'
        bounds = self.bounds(values)
        if self.type == 'double':
            if not math.isfinite(value) or (bounds and not bounds[0] <= value <= bounds[1]):
                return f'{self.name}: expected {self.allowed(values)}, got {value!r}'
        if self.type == 'integer' and bounds and not bounds[0] <= value <= bounds[1]:
            return f'{self.name}: expected {self.allowed(values)}, got {value!r}'
        if self.type == 'double_array':
            bad = [v for v in value if not math.isfinite(v) or
                   (bounds and not bounds[0] <= v <= bounds[1])]
            if bad:
                return (f'{self.name}: expected {self.allowed(values)}, got {bad[0]!r} '
                        f'in {show(value)}')
        if self.max_len is not None and len(value) > self.max_len:
            return (f'{self.name}: expected {self.allowed(values)}, got {len(value)} '
                    'entries')
        if self.choices and value not in self.choices:
            return f'{self.name}: expected {self.allowed(values)}, got {value!r}'
        if run_check and self.check is not None:
            reason = self.check(value)
            if reason:
                return f'{self.name}: {reason}'
        return None


def as_parameter(name, value):
    """``(Parameter, None)``, or ``(None, reason)`` for a value no parameter can hold."""
    if isinstance(value, Parameter):
        return value, None
    if isinstance(value, tuple):
        value = list(value)
    try:
        return Parameter(name, value=value), None
    except (TypeError, ValueError):
        if isinstance(value, list):
            kinds = sorted({type(v).__name__ for v in value})
            return None, (f'{name}: every entry of a list must be of one type (write doubles '
                          f'with a point: 1.0, not 1), got {"/".join(kinds)} in {show(value)}')
        return None, f'{name}: {type(value).__name__} {show(value)} is not a parameter value'


class _Captured(BaseException):
    def __init__(self, specs):
        super().__init__('parameter specs captured')
        self.specs = specs


class _SpecProbe(Node):
    """
    Stand-in for rclpy's Node while a node class's ``__init__`` runs.

    It runs up to its ParameterSet, which raises :class:`_Captured` with the specs
    (rclpy's own ``Node.__init__`` never runs: nothing joins the ROS graph).

    Checks bound to the node (``self._check_...``) read the other parameters
    through :meth:`get_parameter`, answered from :attr:`_probe_values`.
    """

    def __init__(self, node_name='probe', *args, **kwargs):
        self._probe_name = node_name
        self._probe_values: Dict[str, Any] = {}

    def create_publisher(self, *args, **kwargs):
        return None

    create_subscription = create_timer = create_service = create_client = create_publisher

    def get_name(self):
        return self._probe_name

    def get_fully_qualified_name(self):
        return '/' + self._probe_name

    def has_parameter(self, name):
        return name in self._probe_values

    def get_parameter(self, name):
        return Parameter(name, value=self._probe_values[name])

    def get_logger(self):
        from rclpy.logging import get_logger
        return get_logger(self._probe_name)


_SPECS: Dict[type, tuple] = {}


def node_specs(node_class):
    """
    ``(probe, specs)``: the specs ``node_class`` declares, read without starting it.

    ``probe`` is the stand-in node the specs' checks are bound to; set
    ``probe._probe_values`` before calling a check.
    """
    if node_class not in _SPECS:
        probe_class = type(f'{node_class.__name__}SpecProbe', (node_class, _SpecProbe), {})
        probe = probe_class.__new__(probe_class)
        try:
            node_class.__init__(probe)
        except _Captured as captured:
            _SPECS[node_class] = (probe, list(captured.specs))
        except Exception as exc:
            raise RuntimeError(f'cannot read the parameters of {node_class.__name__}: its '
                               f'__init__ does more than declare publishers before its '
                               f'ParameterSet ({type(exc).__name__}: {exc})') from exc
        else:
            raise RuntimeError(f'{node_class.__name__} declares no ParameterSet')
    return _SPECS[node_class]


def _start_values(specs, given: Mapping[str, Parameter]):
    """
    ``(params, values, problems)`` of the start-up values (defaults where not given).

    ``values`` holds the ones that passed (bounds of later specs resolve
    against them); the specs' ``check`` rules are not run here.
    """
    params, values, problems = {}, {}, []
    for s in specs:
        if s.name in given:
            p = s.normalize(given[s.name])
        else:
            p, reason = as_parameter(s.name, list(s.default) if isinstance(s.default, tuple)
                                     else s.default)
            p = s.normalize(p)
        reason = s.validate(p, values, run_check=False)
        if reason:
            problems.append(reason)
        else:
            values[s.name] = p.value
        params[s.name] = p
    return params, values, problems


def check_values(node_class, values: Mapping[str, Any]) -> List[tuple]:
    """
    Validate ``{parameter: value}`` as ``node_class`` would at start-up, without a node.

    Returns
    -------
    list of (name, reason)
        Empty if every value is accepted.  Unknown names are refused with
        the closest declared one; rclpy's own parameters (``use_sim_time``)
        are checked for their type only.

    """
    from .params_file import closest
    probe, specs = node_specs(node_class)
    names = [s.name for s in specs]
    problems, given = [], {}
    for name, value in values.items():
        if name in RCLPY_PARAMETERS:
            if type(value).__name__ != RCLPY_PARAMETERS[name]:
                problems.append((name, f'{name}: expected a {RCLPY_PARAMETERS[name]}, got '
                                       f'{show(value)}'))
            continue
        if name.startswith(RCLPY_PREFIXES):
            continue
        if name not in names:
            problems.append((name, f'{name!r} is not a parameter of {probe.get_name()}'
                                   f'{closest(name, names)}'))
            continue
        p, reason = as_parameter(name, value)
        if reason:
            problems.append((name, reason))
        else:
            given[name] = p
    refused = {n for n, _ in problems}
    params, accepted, start_problems = _start_values(
        specs, {n: p for n, p in given.items() if n not in refused})
    problems += [(r.split(':', 1)[0], r) for r in start_problems]
    probe._probe_values = dict(accepted)
    for s in specs:
        if s.name in accepted and s.check is not None:
            try:
                reason = s.check(accepted[s.name])
            except AttributeError:
                # The check reads state a live node sets after its ParameterSet (the
                # batch of the current run): there is none before a run, nothing to check.
                continue
            if reason:
                problems.append((s.name, f'{s.name}: {reason}'))
    return problems


# Which parameters the graph's nodes declare, told by the nodes package when it
# is imported (the ROS layer does not import the nodes built on it).
_GRAPH_PARAMETERS = [lambda: set()]


def graph_parameters(provider: Callable[[], set]):
    """Set the function that returns every parameter name a node of the graph declares."""
    _GRAPH_PARAMETERS[0] = provider


def _declared_anywhere() -> set:
    return set(_GRAPH_PARAMETERS[0]())


class ParameterSet:
    """
    Declares ``specs`` on ``node`` and validates every later change.

    ``on_change(name, value)`` is called for each change once the whole set
    has passed validation (rules across parameters belong in the specs: a
    bound naming another parameter, or a ``check``).

    Raises
    ------
    ParameterError
        At start-up, for a value outside what a spec accepts or a name the
        node does not declare: one line naming every such parameter.

    """

    def __init__(self, node, specs: Sequence[Spec],
                 on_change: Optional[Callable[[str, Any], Optional[str]]] = None):
        if isinstance(node, _SpecProbe):
            raise _Captured(specs)
        self.node = node
        self.specs = {s.name: s for s in specs}
        self._on_change = on_change
        # rclpy keeps the start-up values it found for this node here: params
        # files and -p of the command line, and parameter_overrides=.
        overrides = dict(getattr(node, '_parameter_overrides', {}))
        problems = self._unknown(overrides)
        params, values, invalid = _start_values(
            specs, {n: p for n, p in overrides.items() if n in self.specs})
        problems += invalid
        if problems:
            raise ParameterError(f'invalid parameters for node {node.get_name()!r}: '
                                 + '; '.join(problems))
        self._descriptors = {}
        for s in specs:
            self._declare(s, params[s.name], values)
        # Start-up values bypass the set-callback; the cross-parameter checks
        # need every parameter declared, so they run once all are.
        problems = [r for s in specs
                    if (r := s.validate(node.get_parameter(s.name), values)) is not None]
        if problems:
            raise ParameterError(f'invalid parameters for node {node.get_name()!r}: '
                                 + '; '.join(problems))
        self._refused = {}   # name -> our reason, from _pre_set to _on_set of one set
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        # The values as set, for __getitem__: a node reads some at every message, and
        # node.get_parameter builds a Parameter object each time.
        self._values = {name: node.get_parameter(name).value for name in self.specs}
        node.add_post_set_parameters_callback(self._post_set)

    def _unknown(self, overrides) -> List[str]:
        from .params_file import closest, node_overrides
        node = self.node
        unknown = [n for n in overrides if n not in self.specs and not node.has_parameter(n)
                   and not n.startswith(RCLPY_PREFIXES)]
        if not unknown:
            return []
        origin = node_overrides(_COMMAND_LINE, node.get_fully_qualified_name()) \
            if _COMMAND_LINE is not None else {}
        anywhere = None
        problems = []
        for name in unknown:
            entry = origin.get(name, (None, None))[1]
            if entry is not None and not entry.names_a_node:
                anywhere = _declared_anywhere() if anywhere is None else anywhere
                if name in anywhere:
                    continue   # a /** value meant for another node of the graph
                problems.append(f'{name!r} (from {entry.where(name)}, for every node) is not '
                                f'a parameter of any delaystab node{closest(name, anywhere)}')
                continue
            problems.append(f'{name!r} is not a parameter of this node'
                            f'{closest(name, self.specs)}')
        return problems

    def _declare(self, s: Spec, param: Parameter, values):
        node = self.node
        d = s.descriptor(values)
        self._descriptors[s.name] = d
        typed_empty = s.type.endswith('_array') and len(param.value) == 0
        first = d
        if typed_empty and s.read_only:
            first = s.descriptor(values)
            first.read_only = False
        try:
            # declare_parameter makes an empty list a byte array (it infers the
            # type from the value); it is set again with its own type below.
            node.declare_parameter(s.name, [] if typed_empty else param.value, first,
                                   ignore_override=True)
            if typed_empty:
                node.set_parameters([param])
                if first is not d:
                    node.set_descriptor(s.name, d)
        except ParameterException as exc:
            # Our checks ran first; rclpy refusing anyway is a spec out of step with it.
            raise ParameterError(f'invalid parameters for node {node.get_name()!r}: '
                                 f'{s.name}: expected {s.allowed(values)}, got '
                                 f'{show(param.value)} (rclpy: {exc})') from None
        d.type = _TYPES[s.type][0]

    def __getitem__(self, name):
        try:
            return self._values[name]
        except KeyError:   # not one of ours (use_sim_time, ...)
            return self.node.get_parameter(name).value

    def _post_set(self, params):
        for p in params:
            if p.name in self._values:
                self._values[p.name] = self.node.get_parameter(p.name).value

    def _pending_values(self, params):
        values = {n: self.node.get_parameter(n).value for n in self.specs}
        values.update({p.name: p.value for p in params if p.name in self.specs})
        return values

    def _pre_set(self, params):
        # rclpy checks a descriptor's range before it asks _on_set, and would
        # answer with its own reason (no max_delay in it): a value we refuse
        # goes on as a stand-in without a range, so that _on_set gives ours.
        self._refused.clear()
        self._restore_types()   # a set refused by rclpy itself never reached _on_set
        params = [self.specs[p.name].normalize(p) if p.name in self.specs else p
                  for p in params]
        values = self._pending_values(params)
        out = []
        for p in params:
            spec = self.specs.get(p.name)
            reason = spec.validate(p, values) if spec is not None else None
            if reason:
                self._refused[p.name] = reason
                p = Parameter(p.name, Parameter.Type.STRING, _REFUSED)
            out.append(p)
        return out

    def _on_set(self, params):
        # Every value is checked before any takes effect: a set is atomic, and a
        # node must not act on half of a set that is then refused.
        ours = [p for p in params if p.name in self.specs]  # use_sim_time etc. are rclpy's
        values = self._pending_values(ours)
        try:
            for p in ours:
                if p.type_ == Parameter.Type.STRING and p.value == _REFUSED:
                    reason = self._refused.get(p.name, f'{p.name}: refused')
                else:
                    reason = self.specs[p.name].validate(p, values)
                if reason:
                    self.node.get_logger().warning(f'rejected parameter change: {reason}')
                    return SetParametersResult(successful=False, reason=reason)
            if self._on_change is not None:
                for p in ours:
                    self._on_change(p.name, p.value)
            return SetParametersResult(successful=True)
        except Exception as exc:  # a callback never raises: rclpy would drop the service call
            reason = f'{type(exc).__name__} while applying the change: {exc}'
            self.node.get_logger().error(f'parameter change failed: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        finally:
            self._refused.clear()
            self._restore_types()

    def _restore_types(self):
        # With dynamic_typing rclpy writes the offered value's type into the
        # descriptor before asking us; a refused value must not leave it there.
        for name, d in self._descriptors.items():
            d.type = _TYPES[self.specs[name].type][0]
