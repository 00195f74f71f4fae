"""Write the shipped parameter files from the configs (run after adding or changing a field):
agent_node/config/trainer.yaml from TrainerConfig, ctrlz_ros/config/supervisor.yaml from
SupervisorConfig.

    bash scripts/with_env.sh .venv/bin/python scripts/write_yaml.py

tests/test_launch.py fails while a file and its config differ.
"""

import json
from pathlib import Path

from agent_node.config import iter_fields as trainer_fields
from ctrlz_ros.config import iter_fields as supervisor_fields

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
# ctrlz_ros/ctrlz_ros/config.py; the README's "Supervisor parameters" table says what each one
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
    return render(TRAINER_HEADER, ((n, d) for n, d, _ in trainer_fields()))


def render_supervisor() -> str:
    return render(SUPERVISOR_HEADER, ((n, d) for n, d, _, _ in supervisor_fields()))


if __name__ == '__main__':
    for path, text in ((REPO / 'agent_node' / 'config' / 'trainer.yaml', render_trainer()),
                       (REPO / 'ctrlz_ros' / 'config' / 'supervisor.yaml', render_supervisor())):
        path.write_text(text)
        print(f'wrote {path}')
