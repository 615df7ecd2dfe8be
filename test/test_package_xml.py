"""package.xml stays honest: every package the code imports is an exec_depend (or said why not)."""
import ast
from pathlib import Path
import sys
import xml.etree.ElementTree as ET

import pytest

ROOT = Path(__file__).resolve().parents[1]
# rosdep keys of the Python libraries (Ubuntu 24.04's python3-* packages).
PYTHON_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
               'matplotlib': 'python3-matplotlib', 'mpl_toolkits': 'python3-matplotlib',
               'numba': 'python3-numba'}
# Imported, but with no rosdep key; package.xml says so in a comment beside the others.
NO_KEY = {'rosbags', 'distributed', 'dask', 'jitcdde'}


def imported_packages(paths):
    """Top-level names of the absolute imports in ``paths``."""
    names = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name.split('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return names


def undeclared(names, depends):
    """Return the imported names that package.xml neither declares nor excuses."""
    local = {'delaystab_ros'}
    std = set(sys.stdlib_module_names) | {'__future__'}
    missing = []
    for name in sorted(names - local - std - NO_KEY):
        if PYTHON_KEYS.get(name, name) not in depends:
            missing.append(name)
    return missing


def exec_depends(text):
    """Return the keys package.xml ``text`` declares for run time."""
    root = ET.fromstring(text)
    return {e.text.strip() for e in root if e.tag in ('exec_depend', 'depend')}


def test_every_imported_package_is_an_exec_depend():
    code = [*(ROOT / 'delaystab_ros').rglob('*.py'), *(ROOT / 'launch').glob('*.py')]
    names = imported_packages(code)
    assert {'rclpy', 'numpy', 'nav_msgs'} <= names   # the scan sees the imports at all
    text = (ROOT / 'package.xml').read_text()
    assert undeclared(names, exec_depends(text)) == []
    for name in NO_KEY & names:
        assert name in text, f'package.xml should say why {name} has no exec_depend'


def test_the_check_fails_a_package_xml_without_nav_msgs():
    text = (ROOT / 'package.xml').read_text().replace('<exec_depend>nav_msgs</exec_depend>', '')
    names = imported_packages((ROOT / 'delaystab_ros').rglob('*.py'))
    assert 'nav_msgs' in undeclared(names, exec_depends(text))


@pytest.mark.parametrize('key', ['rclpy', 'geometry_msgs', 'launch_ros', 'python3-numpy'])
def test_package_xml_is_format_3_with(key):
    root = ET.fromstring((ROOT / 'package.xml').read_text())
    assert root.attrib['format'] == '3'
    assert key in exec_depends((ROOT / 'package.xml').read_text())
