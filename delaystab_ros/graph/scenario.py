"""
A scenario: the parameters a params file gives the graph's nodes, checked by them.

:mod:`delaystab_ros.ros.params_file` reads a file as rcl reads it; here the
entries are matched against the nodes ``delaystab run`` starts, and every
parameter against the specs of the nodes it reaches.
"""
from __future__ import annotations

from ..nodes import node_classes
from ..ros.parameters import node_specs, RCLPY_PARAMETERS
from ..ros.params_file import closest, ParamsFileError, read_params_file

NODES = ('plant', 'controller', 'delay_relay', 'monitor')   # what `delaystab run` starts


def load_params_file(path, nodes=NODES, classes=None) -> dict:
    """
    ``{node: {parameter: value}}`` the nodes ``nodes`` (root namespace) get from ``path``.

    ``classes`` (``{node name: class}``, default :func:`nodes.node_classes`, the
    Brockett graph) are the nodes an entry may name; the robot graph passes
    :func:`nodes.robot_node_classes`.

    What rclpy would give each node, with two refusals rclpy does not make:
    an entry that reaches no delaystab node (the bag_recorder's and the split
    relays' entries are checked, not returned), and a parameter no node it
    reaches declares (both with the closest valid name).  A wildcard entry's
    parameter goes only to the nodes that declare it, as a node ignores the rest.

    Raises
    ------
    ParamsFileError
        With one line naming the file, the node and the parameter.

    """
    classes = node_classes() if classes is None else classes
    known = list(dict.fromkeys([*nodes, *classes]))
    declared = {n: [s.name for s in node_specs(classes[n])[1]] for n in known}
    anywhere = sorted({name for names in declared.values() for name in names})
    entries = read_params_file(path)
    out = {n: {} for n in nodes}
    for entry in entries:
        reached = [n for n in known if entry.matches('/' + n)]
        if not reached:
            raise ParamsFileError(
                f'{entry.source}: {entry.key!r} names none of the delaystab nodes '
                f'({", ".join("/" + n for n in known)}){closest(entry.key.lstrip("/"), known)}')
        for name, value in entry.params.items():
            builtin = name in RCLPY_PARAMETERS or name.startswith('qos_overrides.')
            users = [n for n in reached if builtin or name in declared[n]]
            if not users:
                where = f'node {reached[0]}' if entry.names_a_node else 'any node'
                known = declared[reached[0]] if entry.names_a_node else anywhere
                raise ParamsFileError(f'{entry.where(name)}: {name!r} is not a parameter of '
                                      f'{where}{closest(name, known)}')
            for n in users:
                if n in out:
                    out[n][name] = value
    return out
