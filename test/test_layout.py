"""
The package's import layout: no import cycle, no private name of another module.

The import graph of ``delaystab_ros`` is read from the AST of every module: module-level
and function-level imports, absolute and relative; ``from pkg import mod`` is an import
of ``pkg.mod`` when ``mod`` is a module, else of ``pkg``.  A cycle is a strongly
connected component of that graph.  A private name is ``_name`` (dunders such as
``__version__`` are not private); taking one from another module of the package is
``from X import _name`` or ``X._name`` (also through ``getattr``/``setattr`` and
monkeypatch targets).  test/ and benchmarks/ use the package from outside: they are
not in the graph, but must not take its private names either.
"""
import ast
from functools import lru_cache
from pathlib import Path
import re
import textwrap
from typing import Dict, List, NamedTuple, Optional, Set, Tuple

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'delaystab_ros'
OUTSIDE = ('test', 'benchmarks')
ATTR_CALLS = ('getattr', 'setattr', 'delattr', 'hasattr')   # f(module, '_name', ...)
PATCH_CALLS = ('setattr', 'delattr', 'patch')               # f('pkg.mod._name', ...)


class Edge(NamedTuple):
    source: str     # importing module
    target: str     # imported module
    where: str      # file:line
    deferred: bool  # the import is inside a function


class Private(NamedTuple):
    where: str      # file:line
    owner: str      # the module the private name belongs to
    name: str
    how: str        # the source text


def is_private(name: str) -> bool:
    return name.startswith('_') and not (name.startswith('__') and name.endswith('__'))


def module_files(root: Path, package: str) -> Dict[str, List[Path]]:
    """Every module name of ``package`` under ``root`` with its files (a package: __init__)."""
    files: Dict[str, List[Path]] = {}
    for path in sorted((root / package).rglob('*.py')):
        parts = path.relative_to(root).with_suffix('').parts
        if any(p.startswith('.') or p == '__pycache__' for p in parts):
            continue
        if parts[-1] == '__init__':
            parts = parts[:-1]
        files.setdefault('.'.join(parts), []).append(path)
    return files


def package_modules(root: Path, package: str) -> Dict[str, Path]:
    """Map every module of ``package`` to one file (a package's ``__init__`` wins)."""
    return {name: paths[-1] if paths[-1].name == '__init__.py' else paths[0]
            for name, paths in module_files(root, package).items()}


def _base(node: ast.ImportFrom, me: Optional[str], is_package: bool) -> Optional[str]:
    """Resolve the absolute module name that ``from <...> import`` reads from."""
    if node.level == 0:
        return node.module
    if me is None:
        return None
    parts = me.split('.') if is_package else me.split('.')[:-1]
    if node.level - 1 > len(parts) - 1:
        return None
    parts = parts[:len(parts) - (node.level - 1)]
    return '.'.join(parts + ([node.module] if node.module else []))


def _deepest(name: str, modules: Dict[str, Path]) -> Optional[str]:
    """Find the longest prefix of the dotted ``name`` that is a module of the package."""
    parts = name.split('.')
    for k in range(len(parts), 0, -1):
        if '.'.join(parts[:k]) in modules:
            return '.'.join(parts[:k])
    return None


def _chain(node: ast.AST) -> Optional[List[str]]:
    """``a.b.c`` as ``['a', 'b', 'c']``; None if it does not start at a plain name."""
    names = []
    while isinstance(node, ast.Attribute):
        names.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    names.append(node.id)
    return names[::-1]


def scan_file(path: Path, root: Path, me: Optional[str],
              modules: Dict[str, Path]) -> Tuple[List[Edge], List[Private]]:
    """Read one file's imports of package modules and the private names it takes from them."""
    text = path.read_text(encoding='utf-8')
    tree = ast.parse(text, filename=str(path))
    rel = path.relative_to(root).as_posix()
    is_package = path.name == '__init__.py'
    lines = text.splitlines()
    edges, private, seen = [], [], set()
    bound: Dict[str, str] = {}    # a name bound to a package module (any scope)
    in_function = {id(n) for f in ast.walk(tree)
                   if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                   for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}

    def flag(node, owner, name):
        key = (node.lineno, node.col_offset, owner, name)
        if owner != me and key not in seen:
            seen.add(key)
            private.append(Private(f'{rel}:{node.lineno}', owner, name,
                                   lines[node.lineno - 1].strip()))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = _deepest(alias.name, modules)
                if target is None:
                    continue
                edges.append(Edge(me, target, f'{rel}:{node.lineno}', id(node) in in_function))
                if alias.asname:
                    bound[alias.asname] = target
                else:
                    top = alias.name.split('.')[0]
                    if top in modules:
                        bound[top] = top
        elif isinstance(node, ast.ImportFrom):
            base = _base(node, me, is_package)
            if base is None or _deepest(base, modules) is None:
                continue
            for alias in node.names:
                sub = f'{base}.{alias.name}'
                target = sub if sub in modules else _deepest(base, modules)
                edges.append(Edge(me, target, f'{rel}:{node.lineno}', id(node) in in_function))
                if sub in modules:
                    bound[alias.asname or alias.name] = sub
                elif is_private(alias.name):
                    flag(node, target, alias.name)

    def module_of(expr) -> Optional[str]:
        names = _chain(expr)
        if not names or names[0] not in bound:
            return None
        mod = bound[names[0]]
        for attr in names[1:]:
            if f'{mod}.{attr}' not in modules:
                return None
            mod = f'{mod}.{attr}'
        return mod

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and is_private(node.attr):
            owner = module_of(node.value)
            if owner is not None:
                flag(node, owner, node.attr)
        elif isinstance(node, ast.Call) and len(node.args) >= 1:
            func = node.func
            fname = func.id if isinstance(func, ast.Name) else \
                func.attr if isinstance(func, ast.Attribute) else None
            first = node.args[0]
            if fname in ATTR_CALLS and len(node.args) >= 2:
                second = node.args[1]
                owner = module_of(first)
                if owner is not None and isinstance(second, ast.Constant) \
                        and isinstance(second.value, str) and is_private(second.value):
                    flag(node, owner, second.value)
            if fname in PATCH_CALLS and isinstance(first, ast.Constant) \
                    and isinstance(first.value, str):
                owner = _deepest(first.value, modules)
                rest = first.value[len(owner) + 1:].split('.') if owner else []
                if owner is not None and rest and rest[0] and is_private(rest[0]):
                    flag(node, owner, rest[0])
    return edges, private


class Layout(NamedTuple):
    modules: Dict[str, Path]
    edges: List[Edge]            # between modules of the package
    private: List[Private]       # inside the package
    outside: List[Private]       # in the folders of ``outside``


def scan(root: Path, package: str, outside=()) -> Layout:
    modules = package_modules(root, package)
    edges, private, elsewhere = [], [], []
    for name, path in modules.items():
        e, p = scan_file(path, root, name, modules)
        edges += e
        private += p
    for folder in outside:
        for path in sorted((root / folder).rglob('*.py')):
            elsewhere += scan_file(path, root, None, modules)[1]
    return Layout(modules, edges, private, elsewhere)


def cycles(edges: List[Edge]) -> List[Set[str]]:
    """Strongly connected components with a cycle (Tarjan), largest first."""
    graph: Dict[str, Set[str]] = {}
    for e in edges:
        graph.setdefault(e.source, set()).add(e.target)
        graph.setdefault(e.target, set())
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                out.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out, key=lambda c: (-len(c), sorted(c)))


def shortest_cycle(comp: Set[str], edges: List[Edge]) -> List[str]:
    """One shortest cycle through the first module (by name) of the component."""
    start = min(comp)
    nxt = {}
    for e in edges:
        if e.source in comp and e.target in comp:
            nxt.setdefault(e.source, set()).add(e.target)
    parent, frontier = {start: None}, [start]
    while frontier:
        new = []
        for v in frontier:
            for w in sorted(nxt.get(v, ())):
                if w == start:
                    path = [v]
                    while parent[path[-1]] is not None:
                        path.append(parent[path[-1]])
                    return path[::-1] + [start]
                if w not in parent:
                    parent[w] = v
                    new.append(w)
        frontier = new
    return [start, start]


def describe(comps: List[Set[str]], edges: List[Edge]) -> str:
    text = []
    for comp in comps:
        text.append('import cycle: ' + ' -> '.join(shortest_cycle(comp, edges)))
        text += [f'    {e.source} -> {e.target}  ({e.where}{", in a function" * e.deferred})'
                 for e in sorted(set(edges), key=lambda e: (e.source, e.target, e.where))
                 if e.source in comp and e.target in comp]
    return '\n'.join(text)


def describe_private(found: List[Private]) -> str:
    return '\n'.join(f'{p.where}: {p.owner}.{p.name}  [{p.how}]' for p in found)


@lru_cache(maxsize=None)
def this_package() -> Layout:
    return scan(REPO, PACKAGE, OUTSIDE)


# -- the checker itself ------------------------------------------------------------

def test_the_checker_finds_a_cycle_and_private_names(tmp_path):
    files = {
        'fakepkg/__init__.py': "__version__ = '1'\n",
        'fakepkg/a.py': """
            from . import b
            from fakepkg import __version__


            def _hidden():
                return b
            """,
        'fakepkg/b.py': """
            def later():
                from .a import _hidden
                return _hidden
            """,
        'fakepkg/d.py': 'from .a import b\n',
        'fakepkg/sub/__init__.py': '',
        'fakepkg/sub/c.py': """
            import fakepkg.a as mod
            from .. import b

            mod._hidden()
            STATE = getattr(b, '_STATE', None)
            b.__doc__
            """,
        'tests/test_x.py': """
            import fakepkg.sub.c
            from fakepkg.b import _thing


            def test_it(monkeypatch):
                monkeypatch.setattr('fakepkg.a._hidden', None)
                return fakepkg.sub.c._y
            """,
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(textwrap.dedent(text).lstrip('\n'))
    layout = scan(tmp_path, 'fakepkg', ('tests',))
    assert set(layout.modules) == {'fakepkg', 'fakepkg.a', 'fakepkg.b', 'fakepkg.d',
                                   'fakepkg.sub', 'fakepkg.sub.c'}
    comps = cycles(layout.edges)
    assert comps == [{'fakepkg.a', 'fakepkg.b'}]
    text = describe(comps, layout.edges)
    assert 'import cycle: fakepkg.a -> fakepkg.b -> fakepkg.a' in text
    assert 'fakepkg.b -> fakepkg.a  (fakepkg/b.py:2, in a function)' in text
    assert 'fakepkg.a -> fakepkg.b  (fakepkg/a.py:1)' in text
    assert {(p.where, p.owner, p.name) for p in layout.private} == {
        ('fakepkg/b.py:2', 'fakepkg.a', '_hidden'),
        ('fakepkg/sub/c.py:4', 'fakepkg.a', '_hidden'),
        ('fakepkg/sub/c.py:5', 'fakepkg.b', '_STATE'),
    }
    assert {(p.where, p.owner, p.name) for p in layout.outside} == {
        ('tests/test_x.py:2', 'fakepkg.b', '_thing'),
        ('tests/test_x.py:6', 'fakepkg.a', '_hidden'),
        ('tests/test_x.py:7', 'fakepkg.sub.c', '_y'),
    }


# -- the package -------------------------------------------------------------------

def test_the_import_graph_is_read():
    layout = this_package()
    assert len(layout.modules) >= 20, sorted(layout.modules)
    targets = {(e.source, e.target) for e in layout.edges}
    # a module-level relative import and a function-level one (cli imports its commands late)
    assert ('delaystab_ros.nodes.controller', 'delaystab_ros.core.feedback') in targets
    assert any(s == 'delaystab_ros.cli' and t.startswith('delaystab_ros.graph')
               for s, t in targets)


def test_no_module_has_a_folder_of_the_same_name():
    # x.py beside x/: one of the two cannot be imported (a package x/__init__.py hides
    # x.py; a module x.py hides the modules of a folder x/ without __init__.py).
    files = module_files(REPO, PACKAGE)
    folders = {'.'.join(p.parent.relative_to(REPO).parts)
               for paths in files.values() for p in paths}
    clash = sorted(f'{p.relative_to(REPO).as_posix()} beside {p.stem}/'
                   for name, paths in files.items() for p in paths
                   if p.name != '__init__.py' and name in folders)
    assert not clash, clash


def test_no_import_cycle_in_the_package():
    layout = this_package()
    comps = cycles(layout.edges)
    assert not comps, '\n' + describe(comps, layout.edges)


def test_no_private_name_taken_from_another_module_of_the_package():
    found = this_package().private
    assert not found, '\n' + describe_private(found)


def test_tests_and_benchmarks_take_no_private_name_of_the_package():
    found = this_package().outside
    assert not found, '\n' + describe_private(found)


def test_every_errata_citation_points_into_the_repository():
    """'ERRATA n' means item n of docs/ERRATA.md; no file cites a path outside the repo."""
    errata = (REPO / 'docs' / 'ERRATA.md').read_text()
    items = {int(m) for m in re.findall(r'^(\d+)\. \*\*', errata, flags=re.M)}
    assert items == set(range(1, 9))
    cited, outside = set(), []
    for path in sorted(REPO.glob('**/*')):
        if not path.is_file() or path.suffix not in ('.py', '.md', '.yaml', '.cfg', '.xml') \
                or any(part in ('.venv', 'build', 'install', 'log', 'results', '.git')
                       for part in path.relative_to(REPO).parts):
            continue
        text = path.read_text(errors='replace')
        cited |= {int(n) for n in re.findall(r'ERRATA(?:\.md)?,? (?:item )?(\d+)', text)}
        if '../' + 'shared' in text:   # written so as not to match itself
            outside.append(str(path.relative_to(REPO)))
    assert cited and cited <= items, sorted(cited - items)
    assert outside == []
