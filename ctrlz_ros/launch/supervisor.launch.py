"""Start one ctrlz supervisor (for colcon workspaces that have ros2launch)."""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    args = [
        DeclareLaunchArgument('trainers', default_value='[]',
                              description='trainer namespaces; [] discovers them'),
        DeclareLaunchArgument('test', default_value='mann_whitney'),
        DeclareLaunchArgument('threshold', default_value='0.1'),
        DeclareLaunchArgument('store_dir', default_value=''),
    ]
    supervisor = Node(
        package='ctrlz_ros',
        executable='supervisor',
        name='ctrlz_supervisor',
        output='screen',
        parameters=[{
            'trainers': LaunchConfiguration('trainers'),
            'test': LaunchConfiguration('test'),
            'threshold': LaunchConfiguration('threshold'),
            'store_dir': LaunchConfiguration('store_dir'),
        }],
    )
    return LaunchDescription(args + [supervisor])
