"""
The nodes of the graph, one per module, each with a ``main()`` for ``ros2 run``.

:func:`node_classes` is the one list of them.  Importing this package also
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


def declared_parameters() -> set:
    """Every parameter name some node of the graph declares."""
    return {s.name for cls in node_classes().values() for s in parameters.node_specs(cls)[1]}


parameters.graph_parameters(declared_parameters)
