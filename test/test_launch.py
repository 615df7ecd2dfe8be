"""
The launch files, checked without ``launch`` (it is not installable in the venv).

Each ``launch/*.launch.py`` is read with ``ast`` (never run) and checked for
what ``ros2 launch`` on an apt Jazzy install needs and what this package can
say without it:

* ``generate_launch_description`` is defined and returns a
  ``launch.LaunchDescription``; ``Node`` is ``launch_ros.actions.Node``,
  ``DeclareLaunchArgument`` ``launch.actions``', ``LaunchConfiguration``
  ``launch.substitutions``';
* every ``Node`` names the package ``delaystab_ros`` and an ``executable``
  that setup.py installs as a console script;
* every params file it passes (a ``LaunchConfiguration`` whose
  ``DeclareLaunchArgument`` defaults to the installed
  ``share/delaystab_ros/config/<file>``) exists in config/, and setup.py
  installs config/*.yaml and launch/*.launch.py there;
* every parameter a node gets, from that file as rcl reads it (its own
  entries and ``/**``) and from a dict in the launch file, is declared by
  the node class behind the executable, and its value passes the node's
  own validation (``ros.parameters.check_values``); a ``/**`` value no node
  of the launch file declares, and a file entry that names no launched
  node, are problems too.

The checker is shown to fail: deliberately wrong copies of a launch file
(each with one mistake) must each be reported with the mistake named.
"""
from __future__ import annotations

import ast
import importlib
import os
from pathlib import Path

from delaystab_ros.ros.parameters import check_values, node_specs, RCLPY_PARAMETERS
from delaystab_ros.ros.params_file import command_line_entries, node_overrides
import pytest
from rclpy.node import Node as RclpyNode

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'delaystab_ros'
SHARE = f'<share of {PACKAGE}>'     # what get_package_share_directory(PACKAGE) stands for
LAUNCH_FILES = sorted((REPO / 'launch').glob('*.launch.py'))
EXPECTED = {
    'launch_ros.actions.Node': 'Node',
    'launch.actions.DeclareLaunchArgument': 'DeclareLaunchArgument',
    'launch.substitutions.LaunchConfiguration': 'LaunchConfiguration',
    'launch.LaunchDescription': 'LaunchDescription',
    'ament_index_python.packages.get_package_share_directory': 'get_package_share_directory',
}


class Unfollowable(Exception):
    """A value in a launch file this check cannot work out without running it."""


class Config:
    """A ``LaunchConfiguration('name')``: the launch argument's value."""

    def __init__(self, name):
        self.name = name


def console_scripts(setup=REPO / 'setup.py'):
    """Read setup.py's console_scripts with ast: ``{executable: 'module:function'}``."""
    for node in ast.walk(ast.parse(setup.read_text())):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = [ast.literal_eval(e) for e in value.elts]
                    return dict(tuple(part.strip() for part in e.split('=', 1))
                                for e in entries)
    raise AssertionError('setup.py has no console_scripts')


def installed_globs(setup=REPO / 'setup.py'):
    """``{install folder: glob pattern}`` of setup.py's data_files that use glob()."""
    tree = ast.parse(setup.read_text())
    reader = Reader(tree)
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign):
            reader.assign(stmt)
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Tuple) and len(node.elts) == 2 and \
                isinstance(node.elts[1], ast.Call) and \
                getattr(node.elts[1].func, 'id', None) == 'glob':
            out[reader.value(node.elts[0])] = reader.value(node.elts[1].args[0])
    return out


def node_class(entry: str):
    """Find the one rclpy Node class defined in the module of a console script's entry."""
    module = importlib.import_module(entry.split(':')[0])
    found = [c for c in vars(module).values() if isinstance(c, type) and
             issubclass(c, RclpyNode) and c.__module__ == module.__name__]
    if len(found) != 1:
        raise AssertionError(f'{entry}: {len(found)} Node classes in its module')
    return found[0]


class Reader:
    """Works out the values of one launch file's expressions, as far as they go."""

    def __init__(self, tree):
        self.imported = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                for alias in node.names:
                    self.imported[alias.asname or alias.name] = f'{node.module}.{alias.name}'
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    self.imported[alias.asname or alias.name] = alias.name
        self.names = {}

    def qualified(self, func) -> str:
        """``launch_ros.actions.Node`` for ``Node`` imported from there, ``os.path.join``..."""
        parts = []
        while isinstance(func, ast.Attribute):
            parts.append(func.attr)
            func = func.value
        if not isinstance(func, ast.Name):
            return '?'
        head = self.imported.get(func.id, func.id)
        return '.'.join([head] + parts[::-1])

    def assign(self, stmt):
        """Learn the names a plain assignment binds (``A = 1``, ``A, B = 1, 2``)."""
        for target in stmt.targets:
            pairs = [(target, stmt.value)]
            if isinstance(target, ast.Tuple) and isinstance(stmt.value, ast.Tuple):
                pairs = list(zip(target.elts, stmt.value.elts))
            for t, v in pairs:
                if isinstance(t, ast.Name):
                    try:
                        self.names[t.id] = self.value(v)
                    except Unfollowable:
                        self.names.pop(t.id, None)

    def value(self, node):
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            if node.id not in self.names:
                raise Unfollowable(f'line {node.lineno}: {node.id!r} is no value this check '
                                   'can follow')
            return self.names[node.id]
        if isinstance(node, (ast.List, ast.Tuple)):
            items = [self.value(e) for e in node.elts]
            return items if isinstance(node, ast.List) else tuple(items)
        if isinstance(node, ast.Dict):
            return {self.value(k): self.value(v) for k, v in zip(node.keys, node.values)}
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
            left, right = self.value(node.left), self.value(node.right)
            if isinstance(left, str) and isinstance(right, str):
                return left + right
        if isinstance(node, ast.Call):
            name = self.qualified(node.func)
            args = [self.value(a) for a in node.args]
            if name == 'os.path.join':
                return os.path.join(*args)
            if name == 'ament_index_python.packages.get_package_share_directory':
                return SHARE if args == [PACKAGE] else f'<share of {args}>'
            if name == 'launch.substitutions.LaunchConfiguration':
                return Config(args[0])
        raise Unfollowable(f'line {node.lineno}: {ast.unparse(node)!r} is no value this '
                           'check can follow')


def check_launch(path: Path, config_dir: Path = REPO / 'config', scripts=None) -> list:
    """Return the problems of one launch file, one line each ([] if none)."""
    scripts = console_scripts() if scripts is None else scripts
    tree = ast.parse(path.read_text(), str(path))
    reader = Reader(tree)
    problems = [f'{name} is imported from {reader.imported[name].rsplit(".", 1)[0]}, not from '
                f'{where.rsplit(".", 1)[0]}'
                for where, name in EXPECTED.items()
                if name in reader.imported and reader.imported[name] != where]
    functions = {f.name: f for f in tree.body if isinstance(f, ast.FunctionDef)}
    generate = functions.get('generate_launch_description')
    if generate is None:
        return problems + ['no generate_launch_description() at module level']
    for stmt in tree.body + generate.body:
        if isinstance(stmt, ast.Assign):
            reader.assign(stmt)
    returns = [n for n in ast.walk(generate) if isinstance(n, ast.Return)]
    if not any(isinstance(r.value, ast.Call) and
               reader.qualified(r.value.func) == 'launch.LaunchDescription' for r in returns):
        problems.append('generate_launch_description() returns no launch.LaunchDescription')
    defaults, nodes = {}, []
    for call in (n for n in ast.walk(generate) if isinstance(n, ast.Call)):
        kind = reader.qualified(call.func)
        try:
            if kind == 'launch.actions.DeclareLaunchArgument':
                kw = {k.arg: reader.value(k.value) for k in call.keywords}
                defaults[reader.value(call.args[0])] = kw.get('default_value')
            elif kind == 'launch_ros.actions.Node':
                nodes.append((call.lineno, {k.arg: reader.value(k.value)
                                            for k in call.keywords}))
        except Unfollowable as exc:
            problems.append(str(exc))
    if not nodes:
        problems.append('no launch_ros.actions.Node in generate_launch_description()')
    launched = []   # (line, node name, class, files, dict values)
    for line, kw in nodes:
        where = f'line {line}'
        if kw.get('package') != PACKAGE:
            problems.append(f'{where}: package {kw.get("package")!r}, not {PACKAGE!r}')
            continue
        exe = kw.get('executable')
        if exe not in scripts:
            problems.append(f'{where}: executable {exe!r} is no console script of setup.py '
                            f'({", ".join(sorted(scripts))})')
            continue
        cls = node_class(scripts[exe])
        name = kw.get('name') or node_specs(cls)[0].get_name()
        files, given = [], {}
        for item in kw.get('parameters', []):
            if isinstance(item, dict):
                given.update(item)
                continue
            if not isinstance(item, Config) or item.name not in defaults:
                problems.append(f'{where}: parameters entry {item!r} is neither a dict nor a '
                                'declared launch argument')
                continue
            default = defaults[item.name]
            prefix = os.path.join(SHARE, 'config') + os.sep
            if not isinstance(default, str) or not default.startswith(prefix):
                problems.append(f'{where}: launch argument {item.name!r} defaults to '
                                f'{default!r}, not a file of the installed config/')
                continue
            local = config_dir / default[len(prefix):]
            if not local.is_file():
                problems.append(f'{where}: params file config/{local.name} (default of '
                                f'{item.name!r}) does not exist')
                continue
            files.append(local)
        for pair in kw.get('remappings', []):
            if not (isinstance(pair, tuple) and len(pair) == 2 and
                    all(isinstance(p, str) and p for p in pair)):
                problems.append(f'{where}: remapping {pair!r} is not a pair of names')
        launched.append((where, name, cls, files, given))
    declared = {name: {s.name for s in node_specs(cls)[1]} for _, name, cls, _, _ in launched}
    anywhere = set().union(*declared.values()) if declared else set()
    for where, name, cls, files, given in launched:
        argv = ['--ros-args'] + [a for f in files for a in ('--params-file', str(f))]
        values = {}
        for pname, (value, entry) in node_overrides(command_line_entries(argv),
                                                    f'/{name}').items():
            if entry.names_a_node or pname in declared[name] or pname in RCLPY_PARAMETERS:
                values[pname] = value
            elif pname not in anywhere:
                problems.append(f'{where}: {pname!r} ({entry.where(pname)}, for every node) '
                                'is a parameter of no node this file launches')
        values.update(given)
        problems += [f'{where}: {name}: {reason}' for _, reason in check_values(cls, values)]
    names = {f'/{name}' for _, name, _, _, _ in launched}
    for f in {f for _, _, _, files, _ in launched for f in files}:
        for entry in command_line_entries(['--ros-args', '--params-file', str(f)]):
            if entry.names_a_node and not any(entry.matches(n) for n in names):
                problems.append(f'{f.name}: the entry {entry.key!r} ({entry.source}) names no '
                                'node this file launches')
    return problems


# -- the launch files as they are -------------------------------------------------------
@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_is_what_ros2_launch_needs(path):
    problems = check_launch(path)
    assert problems == [], '\n'.join(problems)


def test_setup_installs_the_launch_files_and_the_configs():
    globs = installed_globs()
    assert globs.get(f'share/{PACKAGE}/launch') == 'launch/*.launch.py', globs
    assert globs.get(f'share/{PACKAGE}/config') == 'config/*.yaml', globs


def test_graph_and_robot_launch_the_nodes_they_say():
    def launched(path):
        reader = Reader(ast.parse(path.read_text()))
        tree = ast.parse(path.read_text())
        for stmt in tree.body:
            if isinstance(stmt, ast.Assign):
                reader.assign(stmt)
        return sorted((reader.value(k.value) for c in ast.walk(tree) if isinstance(c, ast.Call)
                       and reader.qualified(c.func) == 'launch_ros.actions.Node'
                       for k in c.keywords if k.arg == 'executable'))
    assert launched(REPO / 'launch' / 'graph.launch.py') == \
        ['controller', 'delay_relay', 'monitor', 'plant']
    assert launched(REPO / 'launch' / 'robot.launch.py') == \
        ['parking_controller', 'robot_plant', 'topic_relay']


# -- the checker fails where it should ------------------------------------------------------
ROBOT = REPO / 'launch' / 'robot.launch.py'
MISTAKES = {
    # name: (text replaced, by, what the problem must say)
    'unknown executable': ("executable='topic_relay'", "executable='topic_rely'",
                           "executable 'topic_rely' is no console script"),
    'other package': ("package=PACKAGE, executable='robot_plant'",
                      "package='turtlesim', executable='robot_plant'",
                      "package 'turtlesim', not 'delaystab_ros'"),
    'unknown parameter in a dict': ("{'input_topic': ODOM,",
                                    "{'input_topic': ODOM, 'dealy': 0.1,",
                                    "'dealy' is not a parameter of topic_relay"),
    'value out of range in a dict': ("{'input_topic': ODOM,",
                                     "{'input_topic': ODOM, 'delay': 9.0,",
                                     'expected a double in [0.0, max_delay = 1.0], got 9.0'),
    'missing params file': ("'robot.yaml'", "'nowhere.yaml'",
                            'params file config/nowhere.yaml'),
    'params file not in config': ("os.path.join(get_package_share_directory(PACKAGE), 'config',",
                                  "os.path.join('/etc', 'config',",
                                  'not a file of the installed config/'),
    'rclpy Node': ('from launch_ros.actions import Node', 'from rclpy.node import Node',
                   'Node is imported from rclpy.node, not from launch_ros.actions'),
    'no generate function': ('def generate_launch_description():', 'def generate():',
                             'no generate_launch_description()'),
    'node renamed away from its params': ("name='parking_controller'", "name='parker'",
                                          "'parking_controller'"),
    'bad remapping': ('remappings=[(ODOM, DELAYED_ODOM)]', 'remappings=[(ODOM,)]',
                      'is not a pair of names'),
}


@pytest.mark.parametrize('mistake', sorted(MISTAKES))
def test_a_wrong_copy_of_the_robot_launch_file_is_refused(tmp_path, mistake):
    old, new, said = MISTAKES[mistake]
    text = ROBOT.read_text()
    assert text.count(old) == 1, f'the mistake {mistake!r} no longer applies to {ROBOT.name}'
    wrong = tmp_path / ROBOT.name
    wrong.write_text(text.replace(old, new))
    problems = check_launch(wrong)
    assert any(said in p for p in problems), problems


def test_wrong_params_in_the_file_are_refused(tmp_path):
    config = tmp_path / 'config'
    config.mkdir()
    text = (REPO / 'config' / 'robot.yaml').read_text()
    (config / 'robot.yaml').write_text(
        text + '/**:\n  ros__parameters:\n    alpah: 1.0\n'
               'topic_rely:\n  ros__parameters:\n    delay: 0.1\n')
    problems = check_launch(ROBOT, config_dir=config)
    assert any("'alpah'" in p and 'no node this file launches' in p for p in problems), problems
    assert any("'topic_rely'" in p and 'names no node' in p for p in problems), problems
    (config / 'robot.yaml').write_text(text.replace('delay: 0.05', 'delay: -0.05'))
    problems = check_launch(ROBOT, config_dir=config)
    assert any('topic_relay: delay: expected a double in [0.0, max_delay' in p
               for p in problems), problems


def test_an_executable_missing_from_setup_is_refused():
    scripts = dict(console_scripts())
    del scripts['topic_relay']
    problems = check_launch(ROBOT, scripts=scripts)
    assert any("'topic_relay' is no console script" in p for p in problems), problems
