"""Write the shipped parameter files and the parameter reference from the configs (run after
adding or changing a field): agent_node/config/trainer.yaml from TrainerConfig,
ctrlz_ros/config/supervisor.yaml from SupervisorConfig, and docs/parameters.md (both tables:
default, range or choices, when a change applies, the field's help).

    bash scripts/with_env.sh .venv/bin/python scripts/write_yaml.py

tests/unit/test_launch.py and tests/unit/test_supervisor_config.py fail while a file and its
config differ.
"""

import json
from pathlib import Path

from agent_node.config import iter_fields as trainer_fields
from ctrlz_ros.core.config import iter_fields as supervisor_fields

REPO = Path(__file__).resolve().parents[1]

TRAINER_HEADER = """\
# Parameters of the ctrlz trainer, with their defaults (one per TrainerConfig field;
# `ros2 param describe` shows each one's help). Use it as a template:
#   ros2 run agent_node trainer --ros-args -r __ns:=/robot1 --params-file trainer.yaml
# Every parameter but progress_period_s is read-only once the trainer runs.
/**:
  ros__parameters:
"""

SUPERVISOR_HEADER = """\
# Parameters of the ctrlz supervisor, with their defaults (one per SupervisorConfig field in
# ctrlz_ros/ctrlz_ros/core/config.py; the README's "Supervisor parameters" table says what each one
# means, `ros2 param describe` shows each one's help). Use it as a template:
#   ros2 run ctrlz_ros supervisor --ros-args --params-file supervisor.yaml
#   ros2 launch ctrlz_ros supervisor.launch.py params_file:=supervisor.yaml
# trainers: ["*"] is discovery (every */ctrlz/evaluation on the graph); to supervise a fixed
# list, write e.g.  trainers: ["/robot1", "/robot2"]  (never trainers: [], which rcl's
# parameter-file parser refuses).
/**:
  ros__parameters:
"""


def _text(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return value if value else "''"
    return json.dumps(value)


def render(header: str, fields) -> str:
    """:return: A ``/**`` parameter file of ``(name, default)`` pairs."""
    lines = [f'    {name}: {_text(list(d) if isinstance(d, tuple) else d)}' for name, d in fields]
    return header + '\n'.join(lines) + '\n'


def render_trainer() -> str:
    return render(TRAINER_HEADER, ((n, d) for n, d, _, _ in trainer_fields()))


def render_supervisor() -> str:
    return render(SUPERVISOR_HEADER, ((n, d) for n, d, _, _ in supervisor_fields()))


PARAMETERS_HEADER = """\
# Parameters

Both tables are generated from the configuration dataclasses (`SupervisorConfig` in
`ctrlz_ros/ctrlz_ros/core/config.py`, `TrainerConfig` in `agent_node/agent_node/config.py`) by
`scripts/write_yaml.py`, which also writes the shipped parameter files
(`share/ctrlz_ros/config/supervisor.yaml`, `share/agent_node/config/trainer.yaml`);
`tests/unit/test_supervisor_config.py` fails while this page and the configs differ. The description
is the one `ros2 param describe` shows. **Read-only** parameters are fixed at start
(`-p name:=value` or `--params-file`); the others are applied when set at run time
(`ros2 param set`). `preset` (both nodes) sets the defaults of the parameters it names before the
rest are read; an explicit value still wins.
"""


def _cell(text: str) -> str:
    return str(text).replace('|', '\\|').replace('\n', ' ')


def _default(value) -> str:
    return f'`{_text(list(value) if isinstance(value, tuple) else value)}`'


def _limits(default, low, high, choices) -> str:
    if choices:
        return ', '.join(f'`{c}`' for c in choices)
    if low is None or isinstance(default, bool):
        return ''
    return f'{low:g} to {high:g}' if high is not None and high < 1e9 else f'>= {low:g}'


def _table(rows) -> str:
    lines = ['| parameter | default | range or choices | read-only | description |',
             '| --- | --- | --- | --- | --- |']
    for name, default, limits, read_only, help_text in rows:
        lines.append(f'| `{name}` | {_default(default)} | {_cell(limits)} | '
                     f'{"yes" if read_only else "no, applied when set"} | {_cell(help_text)} |')
    return '\n'.join(lines)


def render_parameters() -> str:
    """:return: docs/parameters.md: the supervisor's and the trainer's tables."""
    rows = [[(n, d, _limits(d, f['low'], f['high'], f['choices']), f['read_only'], h)
             for n, d, h, f in fields()] for fields in (supervisor_fields, trainer_fields)]
    supervisor, trainer = rows
    return (PARAMETERS_HEADER + '\n## Supervisor (`ros2 run ctrlz_ros supervisor`)\n\n'
            + _table(supervisor) + '\n\n## Trainer (`ros2 run agent_node trainer`)\n\n'
            + _table(trainer) + '\n')


if __name__ == '__main__':
    for path, text in ((REPO / 'agent_node' / 'config' / 'trainer.yaml', render_trainer()),
                       (REPO / 'ctrlz_ros' / 'config' / 'supervisor.yaml', render_supervisor()),
                       (REPO / 'docs' / 'parameters.md', render_parameters())):
        path.write_text(text)
        print(f'wrote {path}')
