"""
The four-node graph of the paper's loop: plant, delay_relay, controller, monitor.

    ros2 launch delaystab_ros graph.launch.py [params_file:=FILE]

Every node reads the same params file (default: the installed
config/demo.yaml, the `make demo` scenario).  The start order does not
matter: the plant waits until its peers are matched, then steps.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'delaystab_ros'


def generate_launch_description():
    params_file = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file',
            default_value=os.path.join(get_package_share_directory(PACKAGE), 'config',
                                       'demo.yaml'),
            description='params file every node of the graph reads'),
        Node(package=PACKAGE, executable='monitor', name='monitor',
             parameters=[params_file], output='screen'),
        Node(package=PACKAGE, executable='delay_relay', name='delay_relay',
             parameters=[params_file], output='screen'),
        Node(package=PACKAGE, executable='controller', name='controller',
             parameters=[params_file], output='screen'),
        Node(package=PACKAGE, executable='plant', name='plant',
             parameters=[params_file], output='screen'),
    ])
