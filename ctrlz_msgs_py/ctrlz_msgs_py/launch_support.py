"""Typed launch arguments for the ctrlz launch files (pure: PyYAML only, no launch import).

A launch argument is a string; launch_ros parses the strings it is given as YAML, so ``0`` for
a double becomes an integer (which rclpy refuses) and ``[]`` becomes an empty list (which
launch_ros refuses: "Expected a non-empty sequence"). The launch files therefore convert every
argument here, by the type of the parameter's default in the shipped YAML file, and pass only
the arguments that were given: an empty string means "not given", so the params file (or the
node's default) decides, and an empty list is not passed at all.
"""

from pathlib import Path
from typing import Any, Dict, Mapping, Union

import yaml

#: The node-name key that applies a parameter file to every node (and namespace).
WILDCARD = '/**'


def load_parameters(path: Union[str, Path]) -> Dict[str, Any]:
    """
    :param path: A ROS 2 parameter file (``<node>: {ros__parameters: {...}}``).
    :return: The ``ros__parameters`` of its ``/**`` entry (or of its only entry).
    :raises ValueError: If the file has no such mapping.
    """
    document = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(document, dict) or not document:
        raise ValueError(f'{path}: not a ROS 2 parameter file')
    entry = document.get(WILDCARD) if WILDCARD in document else next(iter(document.values()))
    params = entry.get('ros__parameters') if isinstance(entry, dict) else None
    if not isinstance(params, dict):
        raise ValueError(f'{path}: no ros__parameters mapping')
    return params


def parse_argument(name: str, text: str, default: Any) -> Any:
    """
    Convert one launch argument to the type of the parameter's default.

    :raises ValueError: Naming the argument, when the text does not fit the type.
    """
    if isinstance(default, str):
        return text  # as typed: "0.1" stays a string for a string parameter
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f'launch argument {name}:={text!r} does not parse: {exc}') from None
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, (list, tuple)):
        kind = type(default[0]) if default else str
        ok = isinstance(value, list) and all(
            isinstance(v, kind) and not (kind is int and isinstance(v, bool)) for v in value)
        if kind is str and isinstance(value, list):  # namespaces, names: always strings
            ok = all(isinstance(v, (str, int, float)) and not isinstance(v, bool) for v in value)
            value = [str(v) for v in value] if ok else value
    else:
        raise ValueError(f'launch argument {name}: unsupported default {default!r}')
    if not ok:
        raise ValueError(f'launch argument {name}:={text!r} must be a {_kind(default)}')
    return value


def typed_overrides(arguments: Mapping[str, str], defaults: Mapping[str, Any]) -> Dict[str, Any]:
    """
    :param arguments: Launch argument values by parameter name (``''``: not given).
    :param defaults: Each parameter's default, which gives its type.
    :return: The given arguments, typed, without empty lists: a dict launch_ros accepts.
    """
    out = {}
    for name, text in arguments.items():
        if text is None or str(text).strip() == '':
            continue
        value = parse_argument(name, str(text), defaults[name])
        if isinstance(value, list) and not value:
            continue  # launch_ros refuses empty sequences; empty is every list's default here
        out[name] = value
    return out


def _kind(default) -> str:
    if isinstance(default, bool):
        return 'boolean (true or false)'
    if isinstance(default, int):
        return 'integer'
    if isinstance(default, float):
        return 'number'
    return 'YAML list, e.g. ["/robot1", "/robot2"]'
