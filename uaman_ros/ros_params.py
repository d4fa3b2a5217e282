"""Declare a node's ROS parameters from the table in uaman_config.params.

Every parameter gets a descriptor (description, floating-point range,
read-only flag) and a value (an empty list for an empty array: rclpy's
get_parameters service answers nothing at all for a request naming an
uninitialised parameter, so ``ros2 param dump`` would show none); every change,
from a params file, ``-p`` or the parameter services, is validated with the
same check as config files and refused with a reason, keeping the old value.
An integer where a double is expected (``eta: 5``, ``ros2 param set /controller
eta 5``) is taken as that double; a value of another kind is refused.

A ROS parameter that fixes how the node's loop runs (FIXED: ``use_sim_time``) is
refused at run time with its reason (``fixed_reason``): a plant in real time set to
sim time would wait for a /clock nobody publishes and stop stepping without a word.
"""

from __future__ import annotations

from typing import Any, Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

from uaman_config.params import Param, check_value

__all__ = ['FIXED', 'ParameterSet', 'fixed_reason']

_TYPES = {float: Parameter.Type.DOUBLE, bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
          str: Parameter.Type.STRING, list: Parameter.Type.DOUBLE_ARRAY}


FIXED = {
    'use_sim_time': 'the node\'s clock and timers were made for use_sim_time = {old} at start; a '
                    'change now would stop its loop (a real-time plant on sim time waits for a /clock '
                    'nobody publishes). Choose the clock before the start (uaman run --mode)',
}
"""ROS parameters (besides the read-only ones of the table) refused at run time, with the reason."""


def fixed_reason(node: Node, params: list[Parameter]) -> str:
    """Return why a run-time change of ``params`` is refused ('' if none is a FIXED one changing)."""
    for prm in params:
        if prm.name in FIXED and node.has_parameter(prm.name):
            old = node.get_parameter(prm.name).value
            if prm.value != old:
                return f'{prm.name} cannot change at run time: ' + FIXED[prm.name].format(old=old)
    return ''


class ParameterSet:
    """The validated parameters of one node, as a plain dict in ``values``.

    ``check(values)`` refuses a combination (ValueError with the reason) of a run-time change;
    what an accepted change starts is the node's post-set callback.
    """

    def __init__(self, node: Node, table: tuple[Param, ...], *,
                 check: Callable[[dict[str, Any]], None] | None = None) -> None:
        self._node = node
        self._table = {p.name: p for p in table}
        self._check = check
        self.values: dict[str, Any] = {}
        self._declaring = True
        node.add_on_set_parameters_callback(self._validate)
        node.add_pre_set_parameters_callback(self._as_declared)
        for p in table:
            desc = ParameterDescriptor(description=p.description, read_only=p.read_only)
            if p.kind is float and p.range:
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(p.range[0]), to_value=float(p.range[1]))]
            if p.kind is int and p.range:
                desc.integer_range = [IntegerRange(from_value=int(p.range[0]),
                                                   to_value=int(p.range[1]), step=1)]
            if p.choices:
                desc.additional_constraints = 'one of: ' + ', '.join(p.choices)
            default = p.default
            # rclpy takes an override's type as given: 5 for a double would be refused
            # (no public API reaches the overrides before the declaration)
            override = node._parameter_overrides.get(p.name)
            if override is not None:
                node._parameter_overrides[p.name] = self._as_declared([override])[0]
            if p.kind is list and not default:
                param = node.declare_parameter(p.name, Parameter.Type.DOUBLE_ARRAY, desc)
                if param.type_ == Parameter.Type.NOT_SET:
                    # an empty list is a value, but rclpy infers no DOUBLE_ARRAY from []: set it
                    # as a declaration does (descriptor given, so read-only does not refuse it)
                    node._set_parameters_atomically_common(
                        [Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [])],
                        {p.name: node.describe_parameter(p.name)})
                    param = node.get_parameter(p.name)
            else:
                param = node.declare_parameter(p.name, default, desc)
            value = param.value
            self.values[p.name] = list(value or ()) if p.kind is list else value
        self._declaring = False
        if check is not None:
            check(dict(self.values))

    def _as_declared(self, params: list[Parameter]) -> list[Parameter]:
        """Return the parameters with an integer (or integer list) for a double (list) made that double."""
        out = []
        for prm in params:
            p = self._table.get(prm.name)
            if p is not None and p.kind is float and prm.type_ == Parameter.Type.INTEGER:
                prm = Parameter(prm.name, Parameter.Type.DOUBLE, float(prm.value))
            elif p is not None and p.kind is list and prm.type_ == Parameter.Type.INTEGER_ARRAY:
                prm = Parameter(prm.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in prm.value])
            out.append(prm)
        return out

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        if not self._declaring:
            fixed = fixed_reason(self._node, params)
            if fixed:
                self._node.get_logger().warn(f'refused: {fixed}')
                return SetParametersResult(successful=False, reason=fixed)
        new = dict(self.values)
        try:
            for prm in params:
                p = self._table.get(prm.name)
                if p is None:
                    continue  # use_sim_time and other ROS parameters
                value = p.default if prm.value is None else prm.value
                new[p.name] = check_value(p, list(value) if p.kind is list else value)
            if self._check is not None and not self._declaring:
                self._check(new)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = new
        return SetParametersResult(successful=True)
