"""ROS 2 parameters of the node: every key of ``core.config.SCHEMA``, declared with descriptors.

The schema is the one declaration of a key; this module turns each into a typed ROS 2 parameter
with a ``ParameterDescriptor`` (description with the unit, range, allowed values, read-only) and
maps the parameter values into one core :class:`~humanoid_estimator.core.config.Config`.

Rejection:
- At start-up (``--ros-args --params-file``, ``-p``): a value of the wrong type, out of range or
  not an allowed choice, an unknown key, or a config that fails the cross-key checks raises a
  ConfigError naming the parameter; the node exits with that message.
- At run time (``ros2 param set``, the set_parameters service): the on-set callback rejects the
  same errors with a reason naming the parameter; read-only keys are refused by rclpy.

ROS 2 parameters are strictly typed: a float key must be written as a float (``10.0``, not
``10``) in a parameter file.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from humanoid_estimator.core.config import (
    ROS_RESERVED,
    SCHEMA,
    Config,
    Param,
    validate_value,
)
from humanoid_estimator.core.errors import ConfigError

ChangeCallback = Callable[[Config, list[str]], None]


def parameter_type(param: Param) -> int:
    """Return the rcl_interfaces ParameterType of a schema key."""
    kind = param.kind
    if kind is bool:
        return ParameterType.PARAMETER_BOOL
    if kind is int:
        return ParameterType.PARAMETER_INTEGER
    if kind is float:
        return ParameterType.PARAMETER_DOUBLE
    if kind is str:
        return ParameterType.PARAMETER_STRING
    elem = type(param.default[0])
    if elem is float:
        return ParameterType.PARAMETER_DOUBLE_ARRAY
    if elem is str:
        return ParameterType.PARAMETER_STRING_ARRAY
    if elem is int:
        return ParameterType.PARAMETER_INTEGER_ARRAY
    return ParameterType.PARAMETER_BOOL_ARRAY


def descriptor(param: Param) -> ParameterDescriptor:
    """Return the ParameterDescriptor of a schema key (description, range, read-only)."""
    desc = ParameterDescriptor(
        name=param.name, type=parameter_type(param), description=param.description,
        read_only=param.read_only)
    constraints = []
    if param.choices:
        constraints.append('one of: ' + ', '.join(param.choices))
    if param.length is not None:
        constraints.append(f'exactly {param.length} elements')
    if param.kind is list and (param.low is not None or param.high is not None):
        constraints.append(f'each element in [{param.low}, {param.high}]')
    desc.additional_constraints = '; '.join(constraints)
    if param.kind is float and (param.low is not None or param.high is not None):
        low = param.low if param.low is not None else -sys.float_info.max
        high = param.high if param.high is not None else sys.float_info.max
        desc.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                        to_value=float(high), step=0.0)]
    elif param.kind is int and (param.low is not None or param.high is not None):
        low = int(param.low) if param.low is not None else -(2 ** 63)
        high = int(param.high) if param.high is not None else 2 ** 63 - 1
        desc.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    return desc


def _plain(value: Any) -> Any:
    """Return a parameter value as plain Python (arrays become lists)."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    return list(value)


class EstimatorParameters:
    """Declare the schema's keys on a node and keep the validated Config in step with them.

    Args:
        node: The node to declare the parameters on (it must allow no undeclared parameters).
        on_change: Called as on_change(config, changed_keys) after a run-time set of the
            parameters was accepted.

    Raises:
        ConfigError: A start-up value is invalid, unknown, or the config fails its cross-key
            checks; the message names the parameter.

    """

    def __init__(self, node: Node, on_change: ChangeCallback | None = None):
        self.node = node
        self.on_change = on_change
        self._declaring = True
        node.add_on_set_parameters_callback(self._on_set)
        self._check_unknown_overrides()
        values: dict[str, Any] = {}
        for param in SCHEMA:
            try:
                declared = node.declare_parameter(param.name, _ros_default(param),
                                                  descriptor(param))
            except ParameterException as err:
                raise ConfigError(f'parameter {param.name!r}: {_reason(err)}') from err
            values[param.name] = _plain(declared.value)
        self._declaring = False
        try:
            self.config = Config(values)
        except ConfigError as err:
            raise ConfigError(f'invalid parameters: {err}') from err
        node.add_post_set_parameters_callback(self._after_set)

    def _check_unknown_overrides(self) -> None:
        # rclpy keeps the node's overrides (params file, -p) in Node._parameter_overrides; a key
        # the schema does not know is most likely a typo that would otherwise be ignored.
        overrides = getattr(self.node, '_parameter_overrides', {}) or {}
        known = {p.name for p in SCHEMA} | ROS_RESERVED
        unknown = sorted(name for name in overrides
                         if name not in known and not name.startswith('qos_overrides.'))
        if unknown:
            raise ConfigError(f'unknown parameter {unknown[0]!r} (not a key of the config '
                              f'schema)' + (f'; also {unknown[1:]}' if unknown[1:] else ''))

    def _on_set(self, params: Sequence[Parameter]) -> SetParametersResult:
        """Validate a set of parameters against the schema and the whole config."""
        values: dict[str, Any] = {}
        for p in params:
            if p.name in ROS_RESERVED:
                continue
            try:
                values[p.name] = validate_value(p.name, _plain(p.value))
            except ConfigError as err:
                return SetParametersResult(successful=False, reason=str(err))
        if not self._declaring and values:
            try:
                Config({**dict(self.config), **values})
            except ConfigError as err:
                return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _after_set(self, params: Sequence[Parameter]) -> None:
        changed = [p.name for p in params if p.name not in ROS_RESERVED]
        if self._declaring or not changed:
            return
        updated = dict(self.config)
        updated.update({p.name: _plain(p.value) for p in params if p.name in updated})
        self.config = Config(updated)
        if self.on_change is not None:
            self.on_change(self.config, changed)


def _ros_default(param: Param) -> Any:
    value = param.default
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f'schema default of {param.name!r} is not finite')
    return list(value) if isinstance(value, list) else value


def _reason(err: ParameterException) -> str:
    text = str(err)
    # rclpy formats "('Invalid parameter value (...) for parameter. Reason: ...', 'name')".
    if err.args:
        text = str(err.args[0])
    return text
