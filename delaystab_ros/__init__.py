"""
delaystab_ros: delay effects on discontinuous stabilization of the nonholonomic integrator.

``delaystab_ros.core`` is the mathematics (numpy/scipy only, no rclpy);
``delaystab_ros.nodes`` are the ROS 2 nodes built on it.
"""
__version__ = '0.1.0'
