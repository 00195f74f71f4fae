"""Start a trainer with its supervisor: ``ros2 launch agent_node supervised_training.launch.py``.

The trainer runs in ``namespace`` (default ``/robot1``) and the supervisor supervises exactly
that namespace. Every trainer parameter is a launch argument of the same name (empty: the
trainer's ``params_file`` or its default); the supervisor takes ``supervisor_params_file`` and
the arguments ``test``, ``threshold`` and ``store_dir`` (for the others, use its params file
or ``ctrlz_ros``'s supervisor.launch.py). For example::

    ros2 launch agent_node supervised_training.launch.py env:=Hopper-v5 total_steps:=100000 \\
        threshold:=0.05 output_dir:=runs/robot1
"""

import os

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from ctrlz_msgs_py.launch_support import load_parameters, typed_overrides
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

SUPERVISOR_ARGS = ('test', 'threshold', 'store_dir')


def _config(package: str, name: str) -> str:
    return os.path.join(get_package_share_directory(package), 'config', name)


def trainer_defaults() -> dict:
    return load_parameters(_config('agent_node', 'trainer.yaml'))


def supervisor_defaults() -> dict:
    # The supervisor's installed parameter file (every parameter at its default), not its
    # config module: agent_node neither imports nor depends on ctrlz_ros, it only starts its
    # node, which this launch file alone needs installed.
    try:
        return load_parameters(_config('ctrlz_ros', 'supervisor.yaml'))
    except PackageNotFoundError:
        raise RuntimeError('supervised_training.launch.py starts a ctrlz supervisor too: install '
                           'the ctrlz_ros package, or start the trainer alone (ros2 run '
                           'agent_node trainer)') from None


def nodes(trainer_args: dict, supervisor_args: dict, namespace: str, trainer_params_file: str,
          supervisor_params_file: str):
    """:return: The trainer's and the supervisor's Node actions for these launch arguments."""
    trainer = typed_overrides(trainer_args, trainer_defaults())
    supervisor = typed_overrides(supervisor_args, supervisor_defaults())
    supervisor['trainers'] = [namespace]
    return [
        Node(package='agent_node', executable='trainer', name='ctrlz_trainer',
             namespace=namespace, output='screen',
             parameters=[trainer_params_file, trainer] if trainer else [trainer_params_file]),
        Node(package='ctrlz_ros', executable='supervisor', name='ctrlz_supervisor',
             output='screen', parameters=[supervisor_params_file, supervisor]),
    ]


def _launch_setup(context):
    def value(name):
        return LaunchConfiguration(name).perform(context)

    return nodes({n: value(n) for n in trainer_defaults()},
                 {n: value(n) for n in SUPERVISOR_ARGS}, value('namespace'),
                 value('params_file'), value('supervisor_params_file'))


def generate_launch_description():
    args = [
        DeclareLaunchArgument('namespace', default_value='/robot1',
                              description='the trainer namespace, supervised'),
        DeclareLaunchArgument('params_file', default_value=_config('agent_node', 'trainer.yaml'),
                              description='trainer parameter file'),
        DeclareLaunchArgument('supervisor_params_file',
                              default_value=_config('ctrlz_ros', 'supervisor.yaml'),
                              description='supervisor parameter file'),
    ]
    for name, default in trainer_defaults().items():
        args.append(DeclareLaunchArgument(
            name, default_value='', description=f'trainer parameter {name} (default {default!r})'))
    for name in SUPERVISOR_ARGS:
        args.append(DeclareLaunchArgument(
            name, default_value='', description=f'supervisor parameter {name}'))
    return LaunchDescription(args + [OpaqueFunction(function=_launch_setup)])
