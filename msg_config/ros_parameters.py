"""Parameter tables as ROS 2 parameters: a :class:`~msg_config.schema.Param` becomes a
declared parameter with a ``ParameterDescriptor`` (description, range, read-only)."""
from __future__ import annotations

import math
from typing import Any

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from msg_config.schema import Param, ParameterError, ParamSet, integer_for_float

_TYPES = {"bool": ParameterType.PARAMETER_BOOL, "int": ParameterType.PARAMETER_INTEGER,
          "float": ParameterType.PARAMETER_DOUBLE, "str": ParameterType.PARAMETER_STRING,
          "float[]": ParameterType.PARAMETER_DOUBLE_ARRAY,
          "str[]": ParameterType.PARAMETER_STRING_ARRAY}
_INT64 = 2**63 - 1


def descriptor(p: Param) -> ParameterDescriptor:
    """The descriptor of ``p``: type, description (with the unit), range (numbers; list
    bounds, choices and lengths go to ``additional_constraints``) and read-only flag."""
    description = f"{p.description} [{p.unit}]" if p.unit else p.description
    d = ParameterDescriptor(name=p.name, type=_TYPES[p.kind], description=description,
                            read_only=p.read_only)
    bounded = p.low is not None or p.high is not None
    if bounded and p.kind == "float":
        d.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if p.low is None else float(p.low),
            to_value=math.inf if p.high is None else float(p.high), step=0.0)]
    elif bounded and p.kind == "int":
        d.integer_range = [IntegerRange(
            from_value=-_INT64 if p.low is None else math.ceil(p.low),
            to_value=_INT64 if p.high is None else math.floor(p.high), step=0)]
    constraints = []
    if p.choices:
        constraints.append(f"one of {', '.join(p.choices)}")
    if bounded and p.kind == "float[]":
        constraints.append(f"every element in [{-math.inf if p.low is None else p.low}, "
                           f"{math.inf if p.high is None else p.high}]")
    if p.lengths:
        constraints.append(f"length {' or '.join(map(str, p.lengths))}")
    d.additional_constraints = "; ".join(constraints)
    return d


def declare_table(node: Node, table: tuple[Param, ...]) -> ParamSet:
    """Declare every entry of ``table`` on ``node`` (overrides from the command line or a
    parameter file apply) and return the validated values. Raises ParameterError naming the
    parameter when rclpy rejects an override's type or range, or the table its value."""
    values: dict[str, Any] = {}
    for p in table:
        # an empty str[] default cannot be told from a byte array by rclpy: it is declared by
        # type, and unset means the default
        default = Parameter.Type.STRING_ARRAY if p.kind == "str[]" and not p.default \
            else list(p.default) if p.kind == "str[]" else p.default
        try:
            value = node.declare_parameter(p.name, default, descriptor(p)).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            if p.kind.startswith("float") and "of type 'INTEGER" in str(exc):
                raise ParameterError(integer_for_float(p.name)) from None
            raise ParameterError(f"{p.name}: {exc}") from None
        values[p.name] = p.default if value is None else value
    return ParamSet(table, values)
