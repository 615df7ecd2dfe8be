"""Declared, described and validated node parameters.

Every parameter is declared from a :class:`Spec` with a ParameterDescriptor
(description, range, read_only).  rclpy's own type check rejects a wrong type
without naming the parameter, so descriptors use ``dynamic_typing`` and the
type is checked here, with a reason that names the parameter and what it
accepts.  A rejected value leaves the node on its old value (rclpy only
stores a value after every callback accepted it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.parameter import Parameter

_TYPES = {
    'double': (ParameterType.PARAMETER_DOUBLE, Parameter.Type.DOUBLE),
    'integer': (ParameterType.PARAMETER_INTEGER, Parameter.Type.INTEGER),
    'string': (ParameterType.PARAMETER_STRING, Parameter.Type.STRING),
    'bool': (ParameterType.PARAMETER_BOOL, Parameter.Type.BOOL),
    'double_array': (ParameterType.PARAMETER_DOUBLE_ARRAY, Parameter.Type.DOUBLE_ARRAY),
    'string_array': (ParameterType.PARAMETER_STRING_ARRAY, Parameter.Type.STRING_ARRAY),
}


@dataclass
class Spec:
    """One parameter: its type, default, meaning and the values it accepts.

    ``check(value) -> str | None`` adds a rule the descriptor cannot express
    (a reason string rejects the value).
    """

    name: str
    type: str
    default: Any
    description: str
    range: Optional[tuple] = None
    choices: Optional[Sequence[str]] = None
    read_only: bool = False
    check: Optional[Callable[[Any], Optional[str]]] = field(default=None, repr=False)

    def allowed(self) -> str:
        if self.choices:
            return f'one of {list(self.choices)}'
        if self.range:
            return f'a {self.type} in [{self.range[0]}, {self.range[1]}]'
        return f'a {self.type}'

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, type=_TYPES[self.type][0],
                                description=self.description, read_only=self.read_only,
                                dynamic_typing=True)
        if self.choices:
            d.additional_constraints = f'one of: {", ".join(self.choices)}'
        if self.range and self.type == 'double':
            d.floating_point_range = [FloatingPointRange(
                from_value=float(self.range[0]), to_value=float(self.range[1]), step=0.0)]
        if self.range and self.type == 'integer':
            d.integer_range = [IntegerRange(from_value=int(self.range[0]),
                                            to_value=int(self.range[1]), step=1)]
        return d

    def validate(self, param: Parameter) -> Optional[str]:
        """None if ``param`` is acceptable, else the reason it is not."""
        value = param.value
        empty_array = self.type.endswith('_array') and param.type_.name.endswith('_ARRAY') \
            and len(value) == 0
        if param.type_ != _TYPES[self.type][1] and not empty_array:
            # An empty YAML/CLI list has no element type (rclpy makes it a byte
            # array); it is the empty value of every array parameter.
            got = param.type_.name.lower()
            return f'{self.name}: expected {self.allowed()}, got {got} {value!r}'
        if self.type == 'double' and not math.isfinite(value):
            return f'{self.name}: expected {self.allowed()}, got {value!r}'
        if self.type == 'double_array' and not all(math.isfinite(v) for v in value):
            return f'{self.name}: every entry must be finite, got {list(value)!r}'
        if self.choices and value not in self.choices:
            return f'{self.name}: expected {self.allowed()}, got {value!r}'
        if self.range and self.type in ('double', 'integer'):
            lo, hi = self.range
            if not lo <= value <= hi:
                return f'{self.name}: expected {self.allowed()}, got {value!r}'
        if self.check is not None:
            reason = self.check(value)
            if reason:
                return f'{self.name}: {reason}'
        return None


class ParameterSet:
    """Declares ``specs`` on ``node`` and validates every later change.

    ``on_change(name, value)`` is called for each change once the whole set
    has passed validation (rules across parameters, such as
    ``delay <= max_delay``, belong in the specs' ``check``).
    """

    def __init__(self, node, specs: Sequence[Spec],
                 on_change: Optional[Callable[[str, Any], Optional[str]]] = None):
        self.node = node
        self.specs = {s.name: s for s in specs}
        self._on_change = on_change
        for s in specs:
            node.declare_parameter(s.name, s.default, s.descriptor())
        # Values given at start-up (a params file, --ros-args -p) bypass the
        # set-callback; check them the same way and fail loudly, never default.
        problems = [r for s in specs
                    if (r := s.validate(node.get_parameter(s.name))) is not None]
        if problems:
            raise ValueError('invalid parameters for node '
                             f'{node.get_name()!r}: ' + '; '.join(problems))
        node.add_on_set_parameters_callback(self._on_set)

    def __getitem__(self, name):
        return self.node.get_parameter(name).value

    def _on_set(self, params):
        # Every value is checked before any takes effect: a set is atomic, and a
        # node must not act on half of a set that is then refused.
        ours = [p for p in params if p.name in self.specs]  # use_sim_time etc. are rclpy's
        for p in ours:
            reason = self.specs[p.name].validate(p)
            if reason:
                self.node.get_logger().warning(f'rejected parameter change: {reason}')
                return SetParametersResult(successful=False, reason=reason)
        if self._on_change is not None:
            for p in ours:
                self._on_change(p.name, p.value)
        return SetParametersResult(successful=True)
