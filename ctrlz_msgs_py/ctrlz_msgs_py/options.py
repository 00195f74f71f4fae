"""Settings as dataclass fields that carry their ROS parameter's facts, for both nodes' configs
(``agent_node.config.TrainerConfig``, ``ctrlz_ros.core.config.SupervisorConfig``): the help (the
parameter's description), whether it is applied when set at run time (else ``read_only``), and
its range or choices, which ``ros2 param describe`` shows and rclpy enforces. The configs'
``validate`` stays the authority on the rules a descriptor cannot say.

Pure standard library: the configs are read where no rclpy is (the experiment runner, tests).
"""

from dataclasses import Field, field, fields
from typing import Any, Iterator, List, Mapping, Sequence, Tuple

__all__ = ['option', 'iter_options', 'preset_help', 'preset_row', 'with_preset']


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


def preset_row(presets: Mapping[str, Mapping[str, Any]], preset: str,
               what: str = '') -> Mapping[str, Any]:
    """:return: What ``preset`` sets, by field. :raises ValueError: On an unknown preset
    (the message starts with ``what``)."""
    if not isinstance(preset, str) or preset not in presets:
        raise ValueError(f'{what}preset must be one of {", ".join(presets)}, got {preset!r}')
    return presets[preset]


def with_preset(config_class, presets: Mapping[str, Mapping[str, Any]],
                values: Mapping[str, Any], unknown: str,
                what: str = '') -> List[Tuple[Field, Any]]:
    """
    :return: ``(field, value)`` of every value a config built from ``values`` is given: the row
        of ``values['preset']`` (default ``none``), the preset itself and, winning over both,
        ``values``.
    :param unknown: The words for an unknown name (``trainer config field``).
    :param what: The start of the message on an unknown preset.
    :raises ValueError: On an unknown field name or preset.
    """
    known = {f.name: f for f in fields(config_class)}
    strangers = sorted(set(values) - set(known))
    if strangers:
        raise ValueError(f'unknown {unknown}(s): {", ".join(strangers)}')
    preset = values.get('preset', 'none')
    merged = {**preset_row(presets, preset, what), 'preset': preset, **values}
    return [(known[name], value) for name, value in merged.items()]


def preset_help(presets: Mapping[str, Mapping[str, Any]], what: Mapping[str, str]) -> str:
    """:return: The ``preset`` parameter's description, from the rows themselves, so that the
    help (and ``docs/parameters.md``) cannot drift from what a preset sets.

    :param presets: The config's ``PRESETS``.
    :param what: A few words per preset saying what it is.
    """
    def shown(value):
        return str(value).lower() if isinstance(value, bool) else str(value)

    rows = []
    for name, row in presets.items():
        sets = ', '.join(f'{key} {shown(value)}' for key, value in row.items())
        rows.append(f"{name} ({what[name]}{'; sets ' + sets if sets else ''})")
    return ('Named defaults, set before every other parameter: ' + '; '.join(rows)
            + '. A parameter given explicitly (-p, params file) still wins; the node logs what '
            'the preset set.')
