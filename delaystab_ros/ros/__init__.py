"""ROS 2 glue shared by the nodes: message conversion, parameters, QoS, topic names."""
