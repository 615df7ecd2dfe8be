"""Scenario files: the ROS ``node: ros__parameters:`` YAML, read without rclpy's parser.

The same file works as ``--ros-args --params-file`` for nodes started by hand
and as ``delaystab run --params-file`` for the in-process graph.  ``/**``
applies to every node, as in ROS.
"""
from __future__ import annotations

import yaml

NODES = ('plant', 'controller', 'delay_relay', 'monitor')


class ParamsFileError(ValueError):
    pass


def load_params_file(path) -> dict:
    """Return ``{node_name: {parameter: value}}`` with ``/**`` merged into every node."""
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except OSError as exc:
        raise ParamsFileError(f'cannot read params file {path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ParamsFileError(f'params file {path} is not valid YAML: {exc}') from None
    if not isinstance(doc, dict):
        raise ParamsFileError(f'params file {path}: expected a mapping of node names, '
                              f'got {type(doc).__name__}')
    wildcard, per_node = {}, {}
    for key, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            raise ParamsFileError(f"params file {path}: node {key!r} needs a 'ros__parameters' "
                                  'mapping')
        name = str(key).lstrip('/')
        if name in ('**', '*'):
            wildcard.update(body['ros__parameters'])
        else:
            per_node[name] = dict(body['ros__parameters'])
    return {n: {**wildcard, **per_node.get(n, {})} for n in set(NODES) | set(per_node)}
