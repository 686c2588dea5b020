"""The simulate package's rooms (docs/CONVENTIONS.md "simulate/"): what each may import, the size
bound, and that every public name is importable from ``sitstand_cli.simulate``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import sitstand_cli.simulate as sm

PACKAGE = Path(sm.__file__).parent
CORE = {"sitstand_cli.constants", "sitstand_cli.errors", "sitstand_cli.model"}

#: room -> the rooms and other sitstand_cli modules it may import (docs/CONVENTIONS.md).
ALLOWED = {
    "problem": set(),
    "result": set(),
    "engine_numpy": {"problem"},
    "engine_numba": {"problem", "_simkernel"},
    "api": {"problem", "result", "engine_numpy", "engine_numba"},
    "evaluation": {"problem", "result"},
    "sweeps": set(),
    "gaindesign": {"smoothed", "delayroots", "sitstand_cli.parallel"},
    "delayroots": set(),
    "smoothed": set(),
    "_simkernel": set(),
    "__init__": {"api", "engine_numba", "evaluation", "result", "sweeps"},
}


def _imports(path: Path) -> set[str]:
    """Project modules imported by a room: rooms by their short name, others dotted."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                found |= {node.module} if node.module else {a.name for a in node.names}
            elif node.level == 0 and node.module.startswith("sitstand_cli"):
                found |= {node.module} if node.module != "sitstand_cli" else {f"sitstand_cli.{a.name}" for a in node.names}
            elif node.level > 1:
                raise AssertionError(f"{path.name}: import from above the package ({'.' * node.level}{node.module})")
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith(("sitstand_cli", "typer", "rich"))}
    return found


def test_every_room_is_listed():
    assert {p.stem for p in PACKAGE.glob("*.py")} == set(ALLOWED)


@pytest.mark.parametrize("room", sorted(ALLOWED))
def test_room_imports_only_what_the_map_allows(room):
    path = PACKAGE / f"{room}.py"
    extra = set()
    for name in _imports(path):
        core = any(name == c or name.startswith(c + ".") for c in CORE)
        if not core and name not in ALLOWED[room]:
            extra.add(name)
    assert not extra, f"{room}.py imports {sorted(extra)}, not allowed by docs/CONVENTIONS.md"


@pytest.mark.parametrize("room", sorted(ALLOWED))
def test_room_size(room):
    n = len((PACKAGE / f"{room}.py").read_text().splitlines())
    assert n <= 600, f"{room}.py has {n} lines (bound ~600)"


def test_public_and_used_private_names_import_from_the_package():
    for name in sm.__all__:
        assert hasattr(sm, name), name
    # private helpers tests/test_simulate.py and benchmarks/bench_simulate.py use
    assert callable(sm._coefficients) and callable(sm._muscle_arrays) and sm._n_threads() >= 1
    assert sm.simulate.__module__ == "sitstand_cli.simulate.api"
