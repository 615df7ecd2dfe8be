"""
The nodes of the graph, one per module, each with a ``main()`` for ``ros2 run``.

:func:`node_classes` is the one list of the Brockett graph's nodes,
:func:`robot_node_classes` of the robot graph's.  Importing this package also
tells :mod:`delaystab_ros.ros.parameters` which parameters the graph's nodes
declare (a ``/**`` value in a params file may be meant for another node), so
the ROS layer does not import the nodes built on it.
"""
from ..ros import parameters


def node_classes() -> dict:
    """``{node name: class}`` of every delaystab node."""
    from .bag_recorder import BagRecorder
    from .controller import Controller
    from .delay_relay import DelayRelay
    from .monitor import Monitor
    from .plant import Plant

    # The split placement's two relays are delay_relays under other names.
    return {'plant': Plant, 'controller': Controller, 'delay_relay': DelayRelay,
            'delay_relay_sensor': DelayRelay, 'delay_relay_actuator': DelayRelay,
            'monitor': Monitor, 'bag_recorder': BagRecorder}


def robot_node_classes() -> dict:
    """``{node name: class}`` of the robot graph (issue 12: cmd_vel and odom)."""
    from .parking_controller import ParkingController
    from .robot_plant import RobotPlant
    from .topic_relay import TopicRelay

    return {'plant': RobotPlant, 'topic_relay': TopicRelay,
            'parking_controller': ParkingController}


def declared_parameters() -> set:
    """Every parameter name some node of either graph declares."""
    classes = [*node_classes().values(), *robot_node_classes().values()]
    return {s.name for cls in classes for s in parameters.node_specs(cls)[1]}


parameters.graph_parameters(declared_parameters)
