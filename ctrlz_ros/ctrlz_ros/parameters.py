"""The supervisor's ROS parameters, made from :class:`~.core.config.SupervisorConfig`: one per
field, with its help as the description, its range or choices, and ``read_only`` for every field
that is not applied at run time."""

from typing import Dict

from ctrlz_msgs_py.node_parameters import describe, doubles_accept_integers
from rclpy.parameter import Parameter

from .core.config import DISCOVER, iter_fields, preset_values, SAFETY


def declare_all(node) -> Dict:
    """
    Declare every supervisor parameter on ``node``: ``preset`` first, then the others with the
    preset's values as their defaults, so that an override (``-p``, ``--params-file``) still
    wins over the preset.

    Read-only parameters still take their overrides here: rclpy skips the read-only check at
    declaration and refuses every later set.

    :return: The values in force, by name.
    :raises ValueError: On an unknown preset.
    """
    doubles_accept_integers(node, [n for n, d, _, _ in iter_fields() if isinstance(d, float)])
    empty_trainers_discover(node)
    values = {}
    preset = {}
    for name, default, help_text, facts in iter_fields():
        value = preset.get(name, default)
        value = list(value) if isinstance(value, tuple) else value
        values[name] = node.declare_parameter(
            name, value, describe(default, help_text, facts)).value
        if name == 'preset':  # the first field
            preset = preset_values(values[name])
    if preset:
        node.get_logger().info(preset_line(values['preset'], preset, values))
    if values['lock_safety_parameters']:
        # Shown by `ros2 param describe` and enforced by rclpy; declared before the lock's own
        # value was known, so the descriptor is replaced (set_descriptor skips on-set checks).
        for name, default, help_text, facts in iter_fields():
            if name in SAFETY:
                descriptor = describe(default, help_text, {**facts, 'read_only': True})
                descriptor.type = node.get_parameter(name).type_.value  # else: "NOT_SET"
                node.set_descriptor(name, descriptor)
    return values


def empty_trainers_discover(node) -> None:
    """
    Make ``-p trainers:=[]`` mean discovery, as the docs say: rcl parses an empty list as a
    parameter of no type (NOT_SET, value None), which would be refused as "got None".
    """
    overrides = getattr(node, '_parameter_overrides', {})
    param = overrides.get('trainers')
    if param is not None and param.type_ == Parameter.Type.NOT_SET:
        overrides['trainers'] = Parameter('trainers', Parameter.Type.STRING_ARRAY, [DISCOVER])


def preset_line(preset: str, sets: Dict, values: Dict) -> str:
    """:return: The log line saying what ``preset`` set and which explicit values won."""
    kept = [f'{n}={values[n]}' for n in sets if values[n] != sets[n]]
    return (f'preset {preset} in force: set ' + ', '.join(f'{n}={v}' for n, v in sets.items())
            + (f'; given explicitly, kept: {", ".join(kept)}' if kept else ''))
