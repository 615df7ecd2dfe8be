"""ament_python package setup: the same file serves `colcon build` and `pip install`."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'delaystab_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='delaystab_ros developers',
    maintainer_email='delaystab@example.com',
    description='Delay effects on discontinuous stabilization of the nonholonomic integrator, '
                'as a ROS 2 node graph.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'plant = delaystab_ros.nodes.plant:main',
            'controller = delaystab_ros.nodes.controller:main',
            'delay_relay = delaystab_ros.nodes.delay_relay:main',
            'monitor = delaystab_ros.nodes.monitor:main',
            'bag_recorder = delaystab_ros.nodes.bag_recorder:main',
            'robot_plant = delaystab_ros.nodes.robot_plant:main',
            'parking_controller = delaystab_ros.nodes.parking_controller:main',
            'topic_relay = delaystab_ros.nodes.topic_relay:main',
            'delaystab = delaystab_ros.cli:main',
        ],
    },
)
