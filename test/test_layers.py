"""The package's architecture as a test: layers import only downwards, no import circle, no private name
imported across modules, no module over the size a reader can hold (README, "The package's layers").

Static: the imports are read from the source with ``ast`` (nothing is imported), so a lazy import inside a
function counts the same as one at the top.
"""

import ast
import os

import pytest

PACKAGE = 'hev_cruise_planner'
ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), PACKAGE)

# lowest first; a module may import from its own layer and those before it
LAYERS = ('vehicle', 'solvers', 'ocp', 'sim', 'planning', 'traffic', 'ros', 'analysis', 'study', 'cli')
SHARED = {'errors', 'kinds', 'jsonio', 'csvio'}       # import nothing of the package
ALIASES = {'__main__': 'cli'}                # python -m hev_cruise_planner is the command line
# the ROS layer and the app on top may use the study's plotting; the node never imports study/analysis
ALLOWED_UP = {('cli', 'study'), ('cli', 'analysis'), ('cli', 'ros')}
MAX_LINES = 520


def modules():
    """{dotted name: path} of every module of the package."""
    found = {}
    for folder, _dirs, files in os.walk(ROOT):
        for name in files:
            if name.endswith('.py'):
                path = os.path.join(folder, name)
                rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, '.')
                found[rel[:-len('.__init__')] if rel.endswith('.__init__') else rel] = path
    return found


def imports(dotted: str, path: str):
    """(imported module, imported names) within the package for every import statement of one module."""
    is_package = path.endswith('__init__.py')
    here = dotted.split('.') if is_package else dotted.split('.')[:-1]
    tree = ast.parse(open(path, encoding='utf-8').read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - (node.level - 1)] if node.level > 1 else here
                target = '.'.join(base + ([node.module] if node.module else []))
            elif node.module and node.module.split('.')[0] == PACKAGE:
                target = node.module[len(PACKAGE) + 1:]
            else:
                continue
            yield target, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split('.')[0] == PACKAGE:
                    yield alias.name[len(PACKAGE) + 1:], []


def layer_of(dotted: str) -> str:
    first = dotted.split('.')[0]
    return ALIASES.get(first, first)


def resolved(target: str, names, mods):
    """The modules an import brings in: ``from . import model`` names a module, ``from .model import x`` not."""
    out = []
    for name in names:
        sub = f'{target}.{name}' if target else name
        if sub in mods:
            out.append(sub)
    if target in mods and len(out) < len(names):
        out.append(target)
    return out or ([target] if target in mods else [])


MODS = modules()
EDGES = {m: sorted({t for target, names in imports(m, p) for t in resolved(target, names, MODS)} - {m})
         for m, p in MODS.items()}


def test_layers_import_only_downwards():
    bad = []
    for m, targets in EDGES.items():
        lm = layer_of(m)
        for t in targets:
            lt = layer_of(t)
            if lt in SHARED or lm == lt or t == '':
                continue
            if lm in SHARED:
                bad.append(f'{m} -> {t} (a shared module imports nothing of the package)')
            elif lm not in LAYERS or lt not in LAYERS:
                bad.append(f'{m} -> {t} (a layer this test does not know: add it to LAYERS)')
            elif LAYERS.index(lt) > LAYERS.index(lm) and (lm, lt) not in ALLOWED_UP:
                bad.append(f'{m} -> {t}')
    assert not bad, 'imports against the layers:\n' + '\n'.join(bad)


def test_no_import_circle():
    state, stack, circles = {}, [], []

    def visit(m):
        state[m] = 'open'
        stack.append(m)
        for t in EDGES.get(m, ()):
            if t not in EDGES:
                continue
            if state.get(t) == 'open':
                circles.append(' -> '.join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 'done'

    for m in sorted(EDGES):
        if m not in state:
            visit(m)
    # a package's __init__ re-exporting its own modules is not a circle of two concerns
    circles = [c for c in circles if not all(part.split('.')[0] == c.split('.')[0] for part in c.split(' -> '))
               or len({p for p in c.split(' -> ')}) > 2]
    assert not circles, 'import circles:\n' + '\n'.join(circles)


def test_no_private_name_crosses_modules():
    bad = []
    for m, p in MODS.items():
        for target, names in imports(m, p):
            bad += [f'{m} imports {target}.{n}' for n in names if n.startswith('_') and not n.startswith('__')]
    assert not bad, 'private names imported across modules:\n' + '\n'.join(bad)


@pytest.mark.parametrize('dotted', sorted(MODS))
def test_module_size(dotted):
    with open(MODS[dotted], encoding='utf-8') as f:
        lines = sum(1 for _ in f)
    assert lines <= MAX_LINES, f'{dotted} has {lines} lines (> {MAX_LINES}): split it by concern'
