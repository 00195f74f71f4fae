"""The supervisor's ROS parameters, made from :class:`~.config.SupervisorConfig`: one per field,
with its help as the description, its range or choices, and ``read_only`` for every field that
is not applied at run time."""

from typing import Dict

from ctrlz_msgs_py.node_parameters import doubles_accept_integers
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from .config import iter_fields


def describe(name: str, default, help_text: str, facts: dict) -> ParameterDescriptor:
    """:return: The descriptor of one supervisor parameter."""
    descriptor = ParameterDescriptor(description=help_text, read_only=facts['read_only'])
    low, high = facts['low'], facts['high']
    if isinstance(default, float) and low is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                              to_value=float(high))]
    elif isinstance(default, int) and not isinstance(default, bool) and low is not None:
        descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    if facts['choices']:
        descriptor.additional_constraints = 'one of ' + ', '.join(facts['choices'])
    return descriptor


def declare_all(node) -> Dict:
    """
    Declare every supervisor parameter on ``node``.

    Read-only parameters still take their overrides (``-p``, ``--params-file``) here: rclpy
    skips the read-only check at declaration and refuses every later set.

    :return: The values in force, by name.
    """
    doubles_accept_integers(node, [n for n, d, _, _ in iter_fields() if isinstance(d, float)])
    values = {}
    for name, default, help_text, facts in iter_fields():
        value = list(default) if isinstance(default, tuple) else default
        values[name] = node.declare_parameter(
            name, value, describe(name, default, help_text, facts)).value
    return values
