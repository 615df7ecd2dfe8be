"""
The robot graph: a unicycle parked by the Brockett law through a delay on its odometry.

    ros2 launch delaystab_ros robot.launch.py [params_file:=FILE]

robot_plant (the plant with system unicycle) publishes ``odom``; topic_relay
delays it onto ``odom_delayed``; parking_controller reads ``odom_delayed``
(remapped from its ``odom``) and answers on ``cmd_vel``, which the robot
plant applies.  Every node reads the same params file (default: the
installed config/robot.yaml).  On a real base (or a simulator that speaks
``cmd_vel`` and ``odom``) leave the robot plant out and run the relay with
``mode: wall``.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'delaystab_ros'
ODOM, DELAYED_ODOM = 'odom', 'odom_delayed'


def generate_launch_description():
    params_file = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file',
            default_value=os.path.join(get_package_share_directory(PACKAGE), 'config',
                                       'robot.yaml'),
            description='params file every node of the robot graph reads'),
        # The wiring is this file's: it overrides what the params file says of the topics.
        Node(package=PACKAGE, executable='topic_relay', name='topic_relay',
             parameters=[params_file, {'input_topic': ODOM, 'output_topic': DELAYED_ODOM}],
             output='screen'),
        Node(package=PACKAGE, executable='parking_controller', name='parking_controller',
             parameters=[params_file], remappings=[(ODOM, DELAYED_ODOM)], output='screen'),
        Node(package=PACKAGE, executable='robot_plant', name='plant',
             parameters=[params_file], output='screen'),
    ])
