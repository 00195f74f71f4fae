"""Start one ctrlz supervisor: ``ros2 launch ctrlz_ros supervisor.launch.py [name:=value ...]``.

Every supervisor parameter is a launch argument of the same name (``ros2 launch ... --show-args``
lists them); an argument left empty is not passed, so ``params_file`` (by default the shipped
``share/ctrlz_ros/config/supervisor.yaml``) or the node's default decides. ``trainers`` empty
(like its default, ``["*"]``) is discovery mode; ``trainers:='["/robot1", "/robot2"]'``
supervises that list.
"""

import os

from ament_index_python.packages import get_package_share_directory
from ctrlz_msgs_py.launch_support import typed_overrides
from ctrlz_ros.core.config import defaults
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'ctrlz_ros'


def default_params_file() -> str:
    return os.path.join(get_package_share_directory(PACKAGE), 'config', 'supervisor.yaml')


def parameter_defaults() -> dict:
    """:return: Every supervisor parameter with its default (SupervisorConfig's)."""
    return defaults()


def supervisor_node(arguments: dict, namespace: str, params_file: str, log_level: str = 'info'):
    """:return: The supervisor's Node action for these (string) launch arguments."""
    overrides = typed_overrides(arguments, parameter_defaults())
    return Node(package=PACKAGE, executable='supervisor', name='ctrlz_supervisor',
                namespace=namespace, output='screen',
                parameters=[params_file, overrides] if overrides else [params_file],
                ros_arguments=['--log-level', log_level])


def _launch_setup(context):
    values = {name: LaunchConfiguration(name).perform(context) for name in parameter_defaults()}
    return [supervisor_node(values, LaunchConfiguration('namespace').perform(context),
                            LaunchConfiguration('params_file').perform(context),
                            LaunchConfiguration('log_level').perform(context))]


def generate_launch_description():
    args = [
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the supervisor node itself'),
        DeclareLaunchArgument('params_file', default_value=default_params_file(),
                              description='parameter file; the arguments below override it'),
        DeclareLaunchArgument('log_level', default_value='info'),
    ]
    for name, default in parameter_defaults().items():
        args.append(DeclareLaunchArgument(
            name, default_value='',
            description=f'supervisor parameter {name} (empty: the params file, default '
                        f'{default!r}; see the README)'))
    return LaunchDescription(args + [OpaqueFunction(function=_launch_setup)])
