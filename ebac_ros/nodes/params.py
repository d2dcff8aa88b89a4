"""
Declare a node's ROS parameters from the preset table and explain refusals in words.

:data:`ebac_ros.preset.PARAMETERS` holds every parameter with its default, description, range,
choices and whether it is read-only. :func:`declare_from_table` turns each entry into a typed
declaration with a ``ParameterDescriptor`` (so ``ros2 param describe`` shows the range and the
choices), :func:`read_all` reads them back as a plain dict for :mod:`ebac_ros.preset`'s builders,
and :func:`check_parameter` is the one validation every node's on-set callback runs.

Parameters are statically typed by their default, so ``ros2 param set /ebac_controller alpha 5``
(an integer) is refused; type ``5.0``. rclpy refuses a wrong type before any on-set callback
runs, with a reason that does not name the parameter; :class:`TableParameters` checks each
request against the table first, so every refusal reads ``<name>: <why>``.
"""

from typing import Any, Dict, Iterable, List, Mapping, Optional

from ebac_ros.core.errors import EbacValueError
from ebac_ros.nodes.qos import CONFIG_QOS
from ebac_ros.preset import content_reason, ParamSpec
from ebac_ros.wire.config import config_body, config_tail
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

Table = Mapping[str, ParamSpec]

_TYPE_WORDS = {
    Parameter.Type.BOOL: 'a bool (true/false)',
    Parameter.Type.INTEGER: 'an integer',
    Parameter.Type.DOUBLE: 'a double',
    Parameter.Type.STRING: 'a string',
    Parameter.Type.BYTE_ARRAY: 'a byte array',
    Parameter.Type.BOOL_ARRAY: 'a bool array',
    Parameter.Type.INTEGER_ARRAY: 'an integer array',
    Parameter.Type.DOUBLE_ARRAY: 'a double array',
    Parameter.Type.STRING_ARRAY: 'a string array',
    Parameter.Type.NOT_SET: 'no value',
}


def parameter_type(spec: ParamSpec) -> Parameter.Type:
    """Return the ROS parameter type of a table entry (the type of its default)."""
    return Parameter.Type.from_parameter_value(spec.default)


def describe(spec: ParamSpec) -> str:
    """Return the description of a table entry, with its choices when it has some."""
    if spec.choices:
        return f'{spec.description} (one of: {", ".join(spec.choices)})'
    return spec.description


def descriptor_for(name: str, spec: ParamSpec) -> ParameterDescriptor:
    """Return the ParameterDescriptor of a table entry: description, range, read-only."""
    kind = parameter_type(spec)
    descriptor = ParameterDescriptor(name=name, type=kind.value, description=describe(spec),
                                     read_only=bool(spec.read_only))
    if spec.choices:
        descriptor.additional_constraints = f'one of: {", ".join(spec.choices)}'
    has_range = spec.min_value is not None and spec.max_value is not None
    if has_range and kind == Parameter.Type.DOUBLE:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(spec.min_value), to_value=float(spec.max_value), step=0.0)]
    elif has_range and kind == Parameter.Type.INTEGER:
        descriptor.integer_range = [IntegerRange(
            from_value=int(spec.min_value), to_value=int(spec.max_value), step=1)]
    return descriptor


def _type_reason(name: str, expected: Parameter.Type, got: Parameter.Type, value: Any) -> str:
    reason = (f'{name}: wrong type: expected {_TYPE_WORDS[expected]}, got '
              f'{_TYPE_WORDS.get(got, got.name)} {value!r}')
    if expected == Parameter.Type.DOUBLE and got == Parameter.Type.INTEGER:
        reason += f' (write {float(value)!r} for a double)'
    elif expected == Parameter.Type.DOUBLE_ARRAY and got == Parameter.Type.INTEGER_ARRAY:
        reason += ' (write every entry with a decimal point, e.g. 0.0)'
    elif expected == Parameter.Type.STRING:
        reason += f" (quote it to make it a string: '{value}')"
    return reason


def check_value(name: str, spec: ParamSpec, value: Any) -> Optional[str]:
    """
    Return why ``value`` is not valid for the entry (``'<name>: <why>'``), or None.

    Checks the type, finiteness, the range and the choices; read-only is not checked here
    (it only applies to changes after start, see :func:`check_parameter`).
    """
    expected = parameter_type(spec)
    try:
        got = Parameter.Type.from_parameter_value(value)
    except TypeError:
        return f'{name}: unsupported value {value!r}'
    if got != expected:
        return _type_reason(name, expected, got, value)
    return content_reason(
        name, spec, value, expected in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER),
        expected in (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.INTEGER_ARRAY))


def check_parameter(table: Table, param: Parameter) -> Optional[str]:
    """
    Return why setting ``param`` at run time is refused (``'<name>: <why>'``), or None.

    Parameters not in the table (``use_sim_time``, QoS overrides) are left to rclpy.
    """
    spec = table.get(param.name)
    if spec is None:
        return None
    if spec.read_only:
        return (f'{param.name}: read-only; set it at start with -p {param.name}:=<value> or a '
                'params file')
    if param.type_ == Parameter.Type.NOT_SET:
        return f'{param.name}: cannot be unset'
    return check_value(param.name, spec, param.value)


def check_parameters(table: Table, params: Iterable[Parameter]) -> Optional[str]:
    """Return the first refusal reason among ``params``, or None when all are valid."""
    for param in params:
        reason = check_parameter(table, param)
        if reason is not None:
            return reason
    return None


def declare_from_table(node: Node, table: Table,
                       overrides: Optional[Mapping[str, Any]] = None) -> None:
    """
    Declare every entry of ``table`` on ``node``, typed by its default, with a descriptor.

    Parameters
    ----------
    node
        The node.
    table
        ``{name: ParamSpec}``, e.g. ``PARAMETERS['ebac_controller']``.
    overrides
        Values that replace the table's defaults (a ``-p`` or params-file value still wins).

    Raises
    ------
    EbacValueError
        When a start value (default, override or params file) has the wrong type or is out of
        range; the message names the parameter.

    """
    overrides = dict(overrides or {})
    for name, spec in table.items():
        value = overrides.get(name, spec.default)
        reason = check_value(name, spec, value)
        if reason is not None:
            raise EbacValueError(name, reason.split(': ', 1)[1])
        try:
            node.declare_parameter(name, value, descriptor_for(name, spec))
        except InvalidParameterTypeException as err:
            kind = parameter_type(spec)
            hint = ''
            if kind in (Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY):
                hint = ' (a double needs a decimal point: write 5.0, not 5)'
            elif kind == Parameter.Type.STRING:
                hint = f' (quote it: -p "{name}:=\'<text>\'")'
            raise EbacValueError(name, f'{err}{hint}') from err
        except InvalidParameterValueException as err:
            raise EbacValueError(name, str(err)) from err
        # A params-file value passes rclpy's type and range check but not NaN or choices.
        reason = check_value(name, spec, node.get_parameter(name).value)
        if reason is not None:
            raise EbacValueError(name, reason.split(': ', 1)[1])


def read_all(node: Node, table: Table) -> Dict[str, Any]:
    """Return ``{name: value}`` of the table's parameters as the node holds them now."""
    return {name: _plain(node.get_parameter(name).value) for name in table}


def _plain(value: Any) -> Any:
    # Array parameters come back as array.array or numpy arrays; the builders want lists.
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    return list(value)


def merged_values(current: Mapping[str, Any], params: Iterable[Parameter]) -> Dict[str, Any]:
    """Return ``current`` with the values of ``params`` applied (a candidate configuration)."""
    values = dict(current)
    values.update({p.name: _plain(p.value) for p in params})
    return values


class TableParameters:
    """
    Mixin for a Node subclass: refuse bad parameter requests with ``'<name>: <why>'``.

    The subclass sets :attr:`parameter_table`. Each request that the ``SetParameters`` service
    (``ros2 param set``), ``set_parameters`` or ``set_parameters_atomically`` receives is
    checked against the table before rclpy's own checks, which would refuse a wrong type
    without naming the parameter. Valid requests go on to rclpy and the node's callbacks.
    """

    parameter_table: Table = {}

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        """Create the node, declare the table's parameters; ``self._values`` holds their values."""
        super().__init__(node_name, **kwargs)  # type: ignore[call-arg]
        declare_from_table(self, self.parameter_table)  # type: ignore[arg-type]
        self._values = read_all(self, self.parameter_table)  # type: ignore[arg-type]

    def set_parameters(self, parameter_list: List[Parameter]) -> List[SetParametersResult]:
        """Set each parameter on its own (as rclpy does), refusing invalid ones by name."""
        return [self.set_parameters_atomically([param]) for param in parameter_list]

    def set_parameters_atomically(self, parameter_list: List[Parameter]) -> SetParametersResult:
        """Set all or none of the parameters, refusing an invalid request by name."""
        reason = check_parameters(self.parameter_table, parameter_list)
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return super().set_parameters_atomically(parameter_list)  # type: ignore[misc]


class ConfigPublisher:
    """
    Publish a node's effective parameters on ``~/config`` (see :mod:`ebac_ros.wire.config`).

    :meth:`publish` sends the start-up record (``stamp_ns`` None) and, after an accepted
    change, the record in effect from the sample at ``stamp_ns``; the sequence counts them.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._pub = node.create_publisher(String, '~/config', CONFIG_QOS)
        self._sequence = 0

    def publish(self, values: Mapping[str, Any], stamp_ns: Optional[int] = None,
                reset_clock_ns: Optional[int] = None) -> None:
        """Publish ``values`` as the next configuration record (a reset's: its clock time)."""
        self.publish_body(self.body(values), stamp_ns, reset_clock_ns)

    def body(self, values: Mapping[str, Any]) -> str:
        """Return the costly part of a record of ``values``, for :meth:`publish_body`."""
        return config_body(self._node.get_fully_qualified_name(), values)

    def publish_body(self, body: str, stamp_ns: Optional[int] = None,
                     reset_clock_ns: Optional[int] = None) -> None:
        """Publish a record made by :meth:`body` as the next one."""
        tail = config_tail(self._sequence, stamp_ns, reset_clock_ns)
        self._pub.publish(String(data=body + tail))
        self._sequence += 1
