"""The package's layers point only down: a module imports its own layer and those below.

core < contract, convert, paths < analysis < sim < nodes < bag < convoy

Read from the source (every ``import`` and ``from ... import``, those inside functions
too), so a lazy import cannot hide an upward one. A second test imports the whole core
in a fresh interpreter: it must load neither rclpy nor anything above it.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / 'formation_ros'
ORDER = [('core',), ('contract', 'convert', 'paths'), ('analysis',), ('sim',), ('nodes',),
         ('bag',), ('convoy',)]
LAYER = {name: i for i, names in enumerate(ORDER) for name in names}
MAX_LINES = 400
LONG_REASON = '# Longer than 400 lines:'


def modules() -> list[Path]:
    return sorted(p for p in PKG.rglob('*.py') if p.name != '__init__.py' or p.stat().st_size)


def dotted(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def layer_of(module: str) -> int | None:
    """The layer of ``formation_ros.<top>...``; None for the package itself."""
    parts = module.split('.')
    if parts[0] != 'formation_ros' or len(parts) < 2:
        return None
    return LAYER[parts[1]]


def imported(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every formation_ros module ``path`` imports."""
    here = dotted(path).split('.')
    package = here if path.name == '__init__.py' else here[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = '.'.join(package[:len(package) - node.level + 1])
                mod = f'{base}.{node.module}' if node.module else base
            else:
                mod = node.module or ''
            # ``from formation_ros import contract``: the names may be modules
            targets = [f'{mod}.{a.name}' for a in node.names] if layer_of(mod) is None else [mod]
            out += [(node.lineno, t) for t in targets]
    return [(line, m) for line, m in out if m.startswith('formation_ros.')]


def test_every_top_level_module_has_a_layer() -> None:
    tops = {p.relative_to(PKG).parts[0].removesuffix('.py') for p in modules()} - {'__init__'}
    assert tops <= set(LAYER), f'no layer for {sorted(tops - set(LAYER))}: add it to ORDER'


@pytest.mark.parametrize('path', modules(), ids=lambda p: str(p.relative_to(PKG)))
def test_imports_point_down(path: Path) -> None:
    own = layer_of(dotted(path))
    up = [f'{path.relative_to(ROOT)}:{line} imports {m}' for line, m in imported(path)
          if layer_of(m) is not None and own is not None and layer_of(m) > own]
    assert not up, 'upward imports (layers: ' + ' < '.join('/'.join(n) for n in ORDER) + '):\n' \
        + '\n'.join(up)


def test_the_core_loads_nothing_above_it_and_no_rclpy() -> None:
    core = [dotted(p) for p in modules() if p.relative_to(PKG).parts[0] == 'core']
    code = ('import importlib, sys\n'
            f'for m in {core!r}: importlib.import_module(m)\n'
            'print(sorted(m for m in sys.modules if m.startswith(("rclpy", "formation_ros."))'
            ' and not m.startswith("formation_ros.core")))\n')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, cwd=ROOT,
                          check=True)
    assert done.stdout.strip() == '[]', done.stdout


def test_no_file_is_over_400_lines_without_a_reason_at_its_top() -> None:
    long = []
    for p in modules():
        lines = p.read_text().splitlines()
        if len(lines) > MAX_LINES and not any(x.startswith(LONG_REASON) for x in lines[:30]):
            long.append(f'{p.relative_to(ROOT)}: {len(lines)} lines')
    assert not long, f'split these, or say why near the top ({LONG_REASON!r} ...):\n' \
        + '\n'.join(long)
