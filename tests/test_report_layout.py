"""The report package's modules (docs/CONVENTIONS.md "report/"): what each may import, the size
bound, and that the names callers use import from ``sitstand_cli.report``."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import sitstand_cli.report as rp

PACKAGE = Path(rp.__file__).parent
#: what no report module imports: the dataset steps and the CLI (the core's modules are free to
#: use, wherever they live, so the core can move into subpackages without touching this test)
FORBIDDEN = ("sitstand_cli.steps", "sitstand_cli.chain", "sitstand_cli.cli", "sitstand_cli.cli_setup",
             "sitstand_cli.export", "typer", "rich")
SECTIONS = {"synergies", "controller", "stick", "phases", "invdyn", "torque_shares", "provenance", "simulation",
            "reference"}

#: module -> the report modules it may import (docs/CONVENTIONS.md).
ALLOWED = {
    "_common": {"_figcache"},
    "_figcache": set(),
    "synergies": {"_common"},
    "simulation": {"_common"},
    "controller": {"_common"},
    "stick": {"_common", "simulation"},
    "torque_shares": {"_common", "simulation"},
    "phases": {"_common"},
    "invdyn": {"_common"},
    "provenance": {"_common"},
    "reference": {"_common"},
    "__init__": {"_common"} | SECTIONS,
}


def _imports(path: Path, package: str = "sitstand_cli.report") -> set[str]:
    """Absolute names of what a module of ``package`` imports, lazy imports in functions too;
    ``from . import x`` and ``from .. import x`` name ``x`` inside the package they point to."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = importlib.util.resolve_name("." * node.level + (node.module or ""), package)
            found |= {base} if node.module else {f"{base}.{a.name}" for a in node.names}
    return found


def _room(name: str) -> str | None:
    """The report module an import names (``sitstand_cli.report._common`` → ``_common``)."""
    prefix = "sitstand_cli.report."
    return name[len(prefix):].split(".")[0] if name.startswith(prefix) else None


def test_every_module_is_listed():
    assert {p.stem for p in PACKAGE.glob("*.py")} == set(ALLOWED)


def _not_allowed(module: str) -> set[str]:
    """What ``report/<module>.py`` imports that the map forbids."""
    bad = set()
    for name in _imports(PACKAGE / f"{module}.py"):
        room = _room(name)
        if room is not None:
            bad |= {room} - ALLOWED[module]
        elif name == "sitstand_cli.report" or any(name == f or name.startswith(f + ".") for f in FORBIDDEN):
            bad.add(name)
    return bad


def test_modules_import_only_what_the_map_allows():
    bad = {m: sorted(b) for m in ALLOWED if (b := _not_allowed(m))}
    assert not bad, f"report modules import what docs/CONVENTIONS.md does not allow: {bad}"


def test_module_sizes():
    lines = {m: len((PACKAGE / f"{m}.py").read_text().splitlines()) for m in ALLOWED}
    assert max(lines.values()) <= 400, f"lines per module (bound 400; issue 16 allows ~600): {lines}"


def test_names_callers_use_import_from_the_package():
    for name in rp.__all__:
        assert hasattr(rp, name), name
    assert rp.build_report.__module__ == "sitstand_cli.report"
    # tests/test_report.py replaces the pool build_report looks up here
    assert rp.render_pool.__module__ == "sitstand_cli.figpool"
    assert [k for k, _ in rp.SECTIONS][-1] == "provenance" and rp.FIGURE_FORMATS == ("png", "svg")


def test_the_render_workers_need_no_report_module():
    """The spawned workers unpickle ``figrender.render`` by module path: it must stay outside the
    report package, whose import pulls in every section."""
    from sitstand_cli import figrender

    assert figrender.render.__module__ == "sitstand_cli.figrender"
    assert not any(n.startswith("sitstand_cli.report") for n in _imports(Path(figrender.__file__), "sitstand_cli"))


def test_the_render_pool_loads_no_drawing():
    """``sitstand run`` starts the render workers and hands them specs through ``figpool``: at
    its top level it must import neither matplotlib nor the drawing (figrender, figdraw) nor the
    report (they are imported inside the functions that run in a worker or draw)."""
    from sitstand_cli import figpool

    tree = ast.parse(Path(figpool.__file__).read_text())
    top = {a.name.split(".")[0] for node in tree.body if isinstance(node, ast.Import) for a in node.names}
    top |= {node.module.split(".")[0] for node in tree.body if isinstance(node, ast.ImportFrom) and not node.level}
    relative = [node.module for node in tree.body if isinstance(node, ast.ImportFrom) and node.level]
    assert top <= {"__future__", "contextlib", "multiprocessing", "os", "sys", "threading", "collections",
                   "concurrent", "typing"}, top
    assert not relative, relative
