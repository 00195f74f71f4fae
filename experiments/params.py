"""Node parameters as command lines: the trainer's fields, ``-p name:=value`` formatting, and
the trainer's and supervisor's full ``ros2 run`` command lines."""

from dataclasses import fields
import math
import re
from typing import Dict, List, Mapping, Sequence

from ctrlz_ros.core.config import iter_fields as supervisor_fields, SupervisorConfig

from experiments.launch import node_argv

#: Supervisor parameters of type double (written with a dot, as rclpy types them).
SUPERVISOR_FLOATS = tuple(n for n, d, _, _ in supervisor_fields() if isinstance(d, float))


def trainer_fields() -> Dict[str, type]:
    """:return: Every TrainerConfig field name and its type (``tuple`` for the width lists)."""
    from agent_node.config import TrainerConfig  # stdlib only: no torch, no rclpy
    kinds = {}
    for f in fields(TrainerConfig):
        kinds[f.name] = f.type if f.type in (bool, int, float, str) else tuple
    return kinds


def check_trainer_params(params: Mapping) -> None:
    """
    Validate trainer parameters before anything is started (a typo in a grid should fail at
    once, not in run 57): unknown names and values the trainer's own validation refuses.

    :raises ValueError: Naming the problem.
    """
    from agent_node.config import TrainerConfig
    TrainerConfig.from_dict(dict(params)).resolved().validate()


def check_supervisor_params(params: Mapping) -> None:
    """
    Validate supervisor parameters before anything is started (SupervisorConfig's rules).

    :raises ValueError: Naming the problem.
    """
    SupervisorConfig.from_dict(dict(params)).validate()


def format_value(value, as_float: bool = False) -> str:
    """
    :return: ``value`` written the way ``--ros-args -p name:=value`` parses back to the same
        type: booleans as ``true``/``false``, doubles always with a dot (``2.0``, ``1.0e-05``),
        lists as ``[a,b]``, the empty string as ``''``.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(format_value(v) for v in value) + ']'
    if as_float or isinstance(value, float):
        return _format_double(float(value))
    if isinstance(value, str):
        return value if value else "''"
    return str(value)


def _format_double(x: float) -> str:
    if math.isnan(x):
        return '.nan'
    if math.isinf(x):
        return '.inf' if x > 0 else '-.inf'
    text = repr(x)
    if 'e' in text and '.' not in text.split('e')[0]:
        mantissa, exponent = text.split('e')
        text = f'{mantissa}.0e{exponent}'
    elif '.' not in text and 'e' not in text:
        text += '.0'
    return text


def ros_params(params: Mapping, floats: Sequence[str] = ()) -> List[str]:
    """:return: ``['-p', 'name:=value', ...]`` for ``params`` (``floats``: double-typed names)."""
    argv = []
    for name, value in params.items():
        argv += ['-p', f'{name}:={format_value(value, as_float=name in floats)}']
    return argv


def trainer_command(namespace: str, params: Mapping) -> List[str]:
    """:return: The trainer's command line in ``namespace`` with ``params``."""
    floats = [n for n, k in trainer_fields().items() if k is float]
    return node_argv('agent_node', 'trainer', '-r', f'__ns:={namespace}',
                     *ros_params(params, floats))


def supervisor_command(params: Mapping) -> List[str]:
    """:return: The supervisor's command line with ``params``."""
    return node_argv('ctrlz_ros', 'supervisor', *ros_params(params, SUPERVISOR_FLOATS))


def namespace_for(*parts) -> str:
    """:return: A valid ROS namespace made of ``parts`` (other characters become ``_``)."""
    text = '_'.join(str(p) for p in parts)
    text = re.sub(r'[^A-Za-z0-9_]', '_', text)
    text = re.sub(r'_+', '_', text).strip('_') or 'run'
    if text[0].isdigit():
        text = 'r' + text
    return '/' + text
