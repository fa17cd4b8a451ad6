"""Launch the hev_cruise_planner node with its parameter file (real ROS 2 installs; needs launch_ros).

    ros2 launch hev_cruise_planner planner.launch.py
    ros2 launch hev_cruise_planner planner.launch.py namespace:=/car1 lifecycle:=true params_file:=/path/planner.yaml

``lifecycle:=true`` starts the managed variant (``planner_lifecycle``), which must then be configured and
activated (``ros2 lifecycle set /hev_cruise_planner configure`` then ``activate``, or a lifecycle manager).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

from launch import LaunchDescription


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory('hev_cruise_planner'), 'config', 'planner.yaml')
    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    lifecycle = LaunchConfiguration('lifecycle')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='', description='namespace of the planner'),
        DeclareLaunchArgument('params_file', default_value=default_params, description='ROS parameter file'),
        DeclareLaunchArgument('lifecycle', default_value='false', description='start the lifecycle variant'),
        Node(package='hev_cruise_planner', executable='planner', name='hev_cruise_planner', namespace=namespace,
             parameters=[params_file], output='screen', condition=UnlessCondition(lifecycle)),
        LifecycleNode(package='hev_cruise_planner', executable='planner_lifecycle', name='hev_cruise_planner',
                      namespace=namespace, parameters=[params_file], output='screen',
                      condition=IfCondition(lifecycle)),
    ])
