"""The shipped parameter YAML files start the real nodes, alone and with a parameter dict written
as launch_ros writes it (a ``/**`` params file); the parameter rules themselves:
``tests/unit/test_launch.py``.
"""

from pathlib import Path
import signal

from ctrlz_msgs_py.launch_support import load_parameters, typed_overrides
from experiments.launch import node_argv
from rclpy.parameter_client import AsyncParameterClient
import yaml

from conftest import wait_for
from launch_rules import (BUILTIN, launch_ros_accepts, supervisor_defaults, SUPERVISOR_YAML,
                          TRAINER_YAML)


def _write_launch_params(path: Path, params: dict) -> Path:
    # launch_ros hands a parameter dict to the node as a temporary '/**' params file.
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    return path


def _all_parameters(node, fqn, proc):
    client = AsyncParameterClient(node, fqn)
    wait_for(client.services_are_ready, 60, f'{fqn} parameter services', proc=proc)
    future = client.list_parameters()
    wait_for(future.done, 30, 'list_parameters', proc=proc)
    names = [n for n in future.result().result.names if n not in BUILTIN]
    future = client.get_parameters(names)
    wait_for(future.done, 30, 'get_parameters', proc=proc)
    from rclpy.parameter import parameter_value_to_python
    return {n: parameter_value_to_python(v) for n, v in zip(names, future.result().values)}


def test_supervisor_yaml_matches_the_node_and_launch_params_start_it(processes, ros_context,
                                                                    tmp_path):
    overrides = typed_overrides({'trainers': '["/robot1", "/robot2"]', 'threshold': '0',
                                 'k': '4', 'history': 'best_k'}, supervisor_defaults())
    launch_ros_accepts(overrides)
    extra = _write_launch_params(tmp_path / 'launch_params.yaml', overrides)
    sup = processes(node_argv('ctrlz_ros', 'supervisor', '--params-file', SUPERVISOR_YAML,
                             '--params-file', extra), ros_context.domain_id, name='supervisor')
    values = _all_parameters(ros_context.node('launch_observer'), '/ctrlz_supervisor', sup)
    expected = {**load_parameters(SUPERVISOR_YAML), **overrides}
    assert {k: list(v) if isinstance(v, list) else v for k, v in values.items()} == expected
    assert sup.stop(signal.SIGINT) == 0


def test_trainer_starts_with_the_shipped_yaml(processes, domain_id, tmp_path):
    extra = _write_launch_params(tmp_path / 'launch_params.yaml', typed_overrides(
        {'total_steps': '300', 'ctrlz': 'false', 'hidden': '[16]'}, load_parameters(TRAINER_YAML)))
    trainer = processes(node_argv('agent_node', 'trainer', '--params-file', TRAINER_YAML,
                                 '--params-file', extra), domain_id, name='trainer')
    trainer.proc.wait(120)
    assert trainer.proc.returncode == 0, trainer.output()
    assert 'budget of 300 steps reached' in trainer.output()


