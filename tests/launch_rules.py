"""The shipped parameter files and Jazzy launch_ros's rules for parameter dicts, restated from
their documented behaviour: shared by ``tests/unit/test_launch.py`` and
``tests/ros/test_launch_ros.py``."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SUPERVISOR_YAML = REPO / 'ctrlz_ros' / 'config' / 'supervisor.yaml'
TRAINER_YAML = REPO / 'agent_node' / 'config' / 'trainer.yaml'
BUILTIN = {'use_sim_time', 'start_type_description_service'}  # rclpy declares these itself


def supervisor_defaults():
    from ctrlz_ros.core.config import defaults
    return defaults()  # as both launch files (the shipped YAML holds the same: a test checks)


def launch_ros_accepts(params: dict) -> None:
    """
    Raise TypeError where Jazzy's launch_ros would refuse a parameter dict: values must be
    bool, int, float, str or bytes, or a non-empty sequence of one of bool, int, float, str
    (ints and floats may mix: they become floats); nested dicts flatten with '.'.
    """
    for name, value in params.items():
        if not isinstance(name, str):
            raise TypeError(f'parameter name {name!r} is not a string')
        if isinstance(value, dict):
            launch_ros_accepts({f'{name}.{k}': v for k, v in value.items()})
        elif isinstance(value, (list, tuple)):
            kinds = {type(v) for v in value}
            if not value or not (len(kinds) == 1 or kinds == {int, float}) \
                    or not kinds <= {bool, int, float, str}:
                raise TypeError(f'Expected a non-empty sequence, with items of uniform type. '
                                f'Got inconsistent input for "{name}"')
        elif not isinstance(value, (bool, int, float, str, bytes)):
            raise TypeError(f'unsupported value type {type(value)} for "{name}"')
