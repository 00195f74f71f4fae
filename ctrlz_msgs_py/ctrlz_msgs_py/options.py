"""Settings as dataclass fields that carry their ROS parameter's facts, for both nodes' configs
(``agent_node.config.TrainerConfig``, ``ctrlz_ros.core.config.SupervisorConfig``): the help (the
parameter's description), whether it is applied when set at run time (else ``read_only``), and
its range or choices, which ``ros2 param describe`` shows and rclpy enforces. The configs'
``validate`` stays the authority on the rules a descriptor cannot say.

Pure standard library: the configs are read where no rclpy is (the experiment runner, tests).
"""

from dataclasses import field, fields
from typing import Any, Iterator, Sequence, Tuple

__all__ = ['option', 'iter_options']


def option(default, help: str, *, runtime: bool = False, low=None, high=None,
           choices: Sequence[str] = ()):
    """
    :param help: The parameter's description.
    :param runtime: Applied when set while the node runs; False: ``read_only``.
    :param low: The inclusive lower bound of a number (with ``high``), or None.
    :param choices: The values a string may take, or empty.
    """
    return field(default=default, metadata={'help': help, 'runtime': runtime, 'low': low,
                                            'high': high, 'choices': tuple(choices)})


def iter_options(config_class) -> Iterator[Tuple[str, Any, str, dict]]:
    """:return: ``(name, default, help, facts)`` per field of ``config_class``, in declaration
    order; ``facts`` holds ``runtime``, ``read_only``, ``low``, ``high``, ``choices``."""
    for f in fields(config_class):
        facts = dict(f.metadata)
        facts['read_only'] = not facts['runtime']
        yield f.name, f.default, facts.pop('help'), facts
