"""Write agent_node/config/trainer.yaml from TrainerConfig (run after adding or changing a field).

    bash scripts/with_env.sh .venv/bin/python scripts/write_trainer_yaml.py

tests/test_launch.py fails while the file and the config differ.
"""

import json
from pathlib import Path

from agent_node.config import iter_fields

HEADER = """\
# Parameters of the ctrlz trainer, with their defaults (one per TrainerConfig field;
# `ros2 param describe` shows each one's help). Use it as a template:
#   ros2 run agent_node trainer --ros-args -r __ns:=/robot1 --params-file trainer.yaml
# Every parameter but progress_period_s is read-only once the trainer runs.
/**:
  ros__parameters:
"""


def render() -> str:
    lines = []
    for name, default, _ in iter_fields():
        value = list(default) if isinstance(default, tuple) else default
        if isinstance(value, bool):
            text = 'true' if value else 'false'
        elif isinstance(value, str):
            text = value if value else "''"
        else:
            text = json.dumps(value)
        lines.append(f'    {name}: {text}')
    return HEADER + '\n'.join(lines) + '\n'


if __name__ == '__main__':
    path = Path(__file__).resolve().parents[1] / 'agent_node' / 'config' / 'trainer.yaml'
    path.write_text(render())
    print(f'wrote {path}')
