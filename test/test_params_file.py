"""
Params files and -p rules read as rcl reads them; parameters described as they are.

The reader in ``delaystab_ros.ros.params_file`` is compared value for value, type
for type, with what the installed rcl/rclpy give a node (an rclpy Context
initialised with the same arguments); the node side of the parameters
(descriptors, start-up refusals, live sets) is checked on in-process nodes.
"""
from __future__ import annotations

import contextlib
import math

from delaystab_ros.graph.runner import reserve_domain_id
from delaystab_ros.graph.scenario import load_params_file
from delaystab_ros.nodes.controller import Controller
from delaystab_ros.nodes.delay_relay import DelayRelay
from delaystab_ros.nodes.monitor import Monitor
from delaystab_ros.nodes.plant import Plant
from delaystab_ros.ros.parameters import check_values, node_specs, ParameterError
from delaystab_ros.ros.params_file import (command_line_entries, node_overrides, ParamsFileError,
                                           scalar_value)
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

pytestmark = pytest.mark.graph

SCALARS = """\
controller:
  ros__parameters:
    a: 1e-1
    b: 010
    c: 0x10
    d: 08
    e: .inf
    f: -.INF
    g: nan
    h: yes
    i: 'yes'
    j: 1_000
    k: 99999999999999999999
    l: +5
    m: 0o17
    n: !!str 5
    o: Infinity
    p: 1.
    q: .5
    r: '~'
    s: null
    t: 12:30
    u: 0x1p3
    v: 1e400
    w: 1e-310
    x: !!float 1
    y: "1.0"
    z: Off
    aa: [1.0, 2.5]
    ab: [yes, no]
    ac: [a, 'b']
    ad: [1, 2]
    nested:
      deep: 3
"""

KEYS = """\
controller:
  ros__parameters: {a: 1.0, b: 1.0}
/**:
  ros__parameters: {a: 2.0, c: 2.0}
/controller:
  ros__parameters: {d: 3.0}
/**/controller:
  ros__parameters: {e: 4.0}
/*:
  ros__parameters: {f: 5.0}
ns:
  controller:
    ros__parameters: {g: 6.0}
/ns/controller:
  ros__parameters: {h: 7.0}
"**":
  ros__parameters: {j: 9.0}
"""


@pytest.fixture(scope='module')
def domain():
    with contextlib.ExitStack() as stack:
        yield reserve_domain_id(stack)


def rcl_overrides(domain, args, name='controller', namespace=None):
    """``{name: (type name, value)}`` rclpy gives a node started with ``args``."""
    ctx = Context()
    rclpy.init(context=ctx, args=['prog', '--ros-args', *args], domain_id=domain)
    try:
        node = Node(name, namespace=namespace, context=ctx, start_parameter_services=False,
                    enable_rosout=False)
        out = {k: (p.type_.name, p.value) for k, p in node._parameter_overrides.items()}
        node.destroy_node()
        return out
    finally:
        rclpy.shutdown(context=ctx)


def ours(args, fqn='/controller'):
    entries = command_line_entries(['prog', '--ros-args', *args])
    out = {}
    for name, (value, _) in node_overrides(entries, fqn).items():
        if isinstance(value, list):
            kind = 'NOT_SET' if not value else \
                {bool: 'BOOL', int: 'INTEGER', float: 'DOUBLE', str: 'STRING'}[
                    type(value[0])] + '_ARRAY'
            out[name] = (kind, value if value else None)
        else:
            out[name] = ({bool: 'BOOL', int: 'INTEGER', float: 'DOUBLE', str: 'STRING'}[
                type(value)], value)
    return out


def same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        (ta, va), (tb, vb) = a[k], b[k]
        assert ta == tb, (k, a[k], b[k])
        if isinstance(va, float) and math.isnan(va):
            assert math.isnan(vb), k
        else:
            assert va == vb, (k, a[k], b[k])


def test_scalars_read_as_rcl_reads_them(tmp_path, domain):
    f = tmp_path / 'scalars.yaml'
    f.write_text(SCALARS + '    empty: []\n')
    args = ['--params-file', str(f)]
    theirs = rcl_overrides(domain, args)
    same(ours(args), theirs)
    # The ones PyYAML (YAML 1.1) reads otherwise.
    assert theirs['a'] == ('DOUBLE', 0.1) and theirs['j'] == ('STRING', '1_000')
    assert theirs['b'] == ('INTEGER', 8) and theirs['d'] == ('DOUBLE', 8.0)
    assert theirs['s'] == ('STRING', 'null') and theirs['x'] == ('INTEGER', 1)
    assert theirs['v'] == ('STRING', '1e400') and theirs['empty'] == ('NOT_SET', None)


@pytest.mark.parametrize('fqn,namespace', [('/controller', None), ('/ns/controller', '/ns')])
def test_node_keys_and_their_order_as_rclpy_applies_them(tmp_path, domain, fqn, namespace):
    f = tmp_path / 'keys.yaml'
    f.write_text(KEYS)
    args = ['--params-file', str(f)]
    same(ours(args, fqn), rcl_overrides(domain, args, namespace=namespace))


@pytest.mark.parametrize('args', [
    ['--params-file', '{f}', '-p', 'alpha:=2.0'],
    ['-p', 'alpha:=2.0', '--params-file', '{f}'],
    ['-p', 'alpha:=3.0', '--params-file', '{f}', '-p', 'alpha:=2.0'],
    ['-p', 'alpha:=3.0', '--params-file', '{f}', '-p', 'controller:alpha:=2.0'],
    ['-p', "s:='5'", '-p', 'x:=[]', '-p', 'y:=1e-1', '-p', 'z:=[1, 2]'],
])
def test_p_rules_and_params_files_combine_as_in_rcl(tmp_path, domain, args):
    f = tmp_path / 'node.yaml'
    f.write_text('/**:\n  ros__parameters:\n    beta: 1.0\n'
                 'controller:\n  ros__parameters:\n    alpha: 1.0\n')
    args = [a.format(f=f) for a in args]
    same(ours(args), rcl_overrides(domain, args))


def test_p_after_the_file_wins_unless_the_file_named_the_node_later(tmp_path, domain):
    f = tmp_path / 'node.yaml'
    f.write_text('controller:\n  ros__parameters:\n    alpha: 1.0\n')
    get = lambda *a: rcl_overrides(domain, [x.format(f=f) for x in a])['alpha'][1]  # noqa
    assert get('--params-file', '{f}', '-p', 'alpha:=2.0') == 2.0
    assert get('-p', 'alpha:=2.0', '--params-file', '{f}') == 1.0
    # The /** entry of the first -p comes before the file's controller entry.
    assert get('-p', 'alpha:=3.0', '--params-file', '{f}', '-p', 'alpha:=2.0') == 1.0
    assert get('-p', 'alpha:=3.0', '--params-file', '{f}', '-p', 'controller:alpha:=2.0') \
        == 2.0


@pytest.mark.parametrize('text,reason', [
    ('plant:\n  ros__parameters:\n    initial_state: [1, 0.0, 0.3]\n', 'one type'),
    ('plant:\n  ros__parameters:\n    step:\n', 'no value'),
    ('plant:\n  ros__parameters:\n    a: &x 1\n    b: *x\n', 'alias'),
    ('plant:\n  step: 0.1\n', 'ros__parameters'),
    ('plant: [1, 2\n', 'not valid YAML'),
])
def test_files_rcl_refuses_are_refused_with_a_reason(tmp_path, domain, text, reason):
    f = tmp_path / 'bad.yaml'
    f.write_text(text)
    with pytest.raises(ParamsFileError, match=reason) as exc:
        command_line_entries(['prog', '--ros-args', '--params-file', str(f)])
    assert '\n' not in str(exc.value)
    with pytest.raises(Exception):   # rcl refuses it too (RCLError at init)
        rcl_overrides(domain, ['--params-file', str(f)])


def test_scalar_rules_edge_cases():
    assert scalar_value('1e-1') == 0.1 and scalar_value('-0x10') == -16
    assert scalar_value('9223372036854775807') == 2 ** 63 - 1
    assert scalar_value('9223372036854775808') == float(2 ** 63)
    assert scalar_value('1', quoted=True) == '1' and scalar_value('1', str_tag=True) == '1'
    assert scalar_value('y') is True and scalar_value('No') is False
    assert scalar_value('0x') == '0x' and scalar_value('1e') == '1e'


def test_delaystab_run_file_misspelt_names_are_refused_with_the_closest(tmp_path):
    f = tmp_path / 's.yaml'
    f.write_text('/**:\n  ros__parameters:\n    alpah: 1.0\n')
    with pytest.raises(ParamsFileError, match=r"line 3: 'alpah' .*did you mean 'alpha'"):
        load_params_file(f)
    f.write_text('plant:\n  ros__parameters:\n    initial_stat: [1.0, 0.0, 0.3]\n')
    with pytest.raises(ParamsFileError, match=r"'initial_stat' .*plant.*'initial_state'"):
        load_params_file(f)
    f.write_text('plnat:\n  ros__parameters:\n    step: 0.01\n')
    with pytest.raises(ParamsFileError, match=r"'plnat' names none.*did you mean 'plant'"):
        load_params_file(f)


def test_delaystab_run_file_wildcards_go_to_the_nodes_that_declare_them(tmp_path):
    f = tmp_path / 's.yaml'
    f.write_text('/**:\n  ros__parameters:\n    alpha: 1e-1\n    use_sim_time: true\n'
                 '    out_dir: x\n/plant:\n  ros__parameters:\n    step: 0.01\n')
    p = load_params_file(f)
    assert p['controller'] == {'alpha': 0.1, 'use_sim_time': True}
    assert p['delay_relay'] == {'alpha': 0.1, 'use_sim_time': True}
    assert p['plant'] == {'use_sim_time': True, 'step': 0.01}
    assert p['monitor'] == {'use_sim_time': True, 'out_dir': 'x'}


def test_specs_are_read_without_a_node_and_check_values_uses_them():
    for cls in (Plant, Controller, DelayRelay, Monitor):
        probe, specs = node_specs(cls)
        assert specs and len({s.name for s in specs}) == len(specs)
    problems = dict(check_values(DelayRelay, {'max_delay': 2.0, 'delay': 3.0}))
    assert 'max_delay = 2.0' in problems['delay']
    assert check_values(DelayRelay, {'max_delay': 5.0, 'delay': 3.0}) == []
    problems = dict(check_values(Plant, {'system': 'so3', 'initial_state': [1.0, 0.0, 0.3]}))
    assert 'length 6' in problems['initial_state']
    problems = dict(check_values(Plant, {'initial_state': [1, 0.0, 0.3]}))
    assert 'one type' in problems['initial_state']
    assert "did you mean 'alpha'" in dict(check_values(Controller, {'alpah': 1.0}))['alpah']


@pytest.fixture
def ctx(domain):
    c = Context()
    rclpy.init(context=c, domain_id=domain)
    yield c
    rclpy.shutdown(context=c)


def test_descriptors_state_the_real_types_and_ranges(ctx):
    relay = DelayRelay(context=ctx, parameter_overrides=[Parameter('max_delay', value=2.0)])
    d = relay.describe_parameter('delay')
    assert d.type == ParameterType.PARAMETER_DOUBLE
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == \
        (0.0, 2.0)
    controller = Controller(context=ctx)
    monitor = Monitor(context=ctx, parameter_overrides=[Parameter('out_dir', value='unused')])
    for node, name in ((controller, 'alphas'), (monitor, 'fit_window')):
        assert node.describe_parameter(name).type == ParameterType.PARAMETER_DOUBLE_ARRAY
        assert node.get_parameter(name).type_ == Parameter.Type.DOUBLE_ARRAY
    for n in (relay, controller, monitor):
        n.destroy_node()


def test_live_sets_are_refused_with_our_reason_and_the_real_range(ctx):
    relay = DelayRelay(context=ctx, parameter_overrides=[Parameter('max_delay', value=2.0)])
    reason = relay.set_parameters([Parameter('delay', value=3.0)])[0].reason
    assert 'max_delay = 2.0' in reason and reason.startswith('delay:')
    assert not relay.set_parameters([Parameter('delay', value='x')])[0].successful
    assert relay.describe_parameter('delay').type == ParameterType.PARAMETER_DOUBLE
    assert relay.set_parameters([Parameter('delay', value=1.5)])[0].successful
    controller = Controller(context=ctx)
    set_ = lambda v: controller.set_parameters([Parameter('alphas', value=v)])[0]  # noqa
    assert set_([1.0, 2.0]).successful
    assert set_([]).successful     # an untyped empty list is the empty double array
    assert controller.get_parameter('alphas').type_ == Parameter.Type.DOUBLE_ARRAY
    assert '[-100.0, 100.0]' in set_([1.0, 200.0]).reason
    assert 'got nan' in set_([1.0, math.nan]).reason
    assert 'at most 1000000' in set_([0.5] * 1_000_001).reason
    monitor = Monitor(context=ctx, parameter_overrides=[Parameter('out_dir', value='unused')])
    window = lambda v: monitor.set_parameters([Parameter('fit_window', value=v)])[0]  # noqa
    assert not window([-1.0, 2.0]).successful and not window([3.0, 2.0]).successful
    assert window([0.0, 2.0]).successful and window([]).successful
    for n in (relay, controller, monitor):
        n.destroy_node()


def test_start_up_values_are_refused_before_rclpy_declares_them(ctx, tmp_path):
    with pytest.raises(ParameterError, match=r'n: expected an integer in \[2, 16\], got 1'):
        Plant(context=ctx, parameter_overrides=[Parameter('system', value='son'),
                                                Parameter('n', value=1)])
    with pytest.raises(ParameterError, match=r"'initial_stat' is not a parameter of this "
                                             r"node \(did you mean 'initial_state'\?\)"):
        Plant(context=ctx, parameter_overrides=[Parameter('initial_stat', value=[1.0])])
    with pytest.raises(ParameterError, match=r'delay: .*max_delay = 0.5.*got 0.7'):
        DelayRelay(context=ctx, parameter_overrides=[Parameter('max_delay', value=0.5),
                                                     Parameter('delay', value=0.7)])
