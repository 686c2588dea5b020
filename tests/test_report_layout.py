"""The report package's modules (docs/CONVENTIONS.md "report/"): what each may import, the size
bound, and that the names callers use import from ``sitstand_cli.report``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import sitstand_cli.report as rp

PACKAGE = Path(rp.__file__).parent
#: what no report module imports: the dataset steps and the CLI (the core's modules are free to
#: use, wherever they live, so the core can move into subpackages without touching this test)
FORBIDDEN = ("sitstand_cli.steps", "sitstand_cli.chain", "sitstand_cli.cli", "sitstand_cli.cli_setup",
             "sitstand_cli.export", "typer", "rich")
SECTIONS = {"synergies", "controller", "stick", "phases", "invdyn", "torque_shares", "provenance", "simulation"}

#: module -> the report modules it may import (docs/CONVENTIONS.md).
ALLOWED = {
    "_common": set(),
    "synergies": {"_common"},
    "simulation": {"_common"},
    "controller": {"_common"},
    "stick": {"_common", "simulation"},
    "torque_shares": {"_common", "simulation"},
    "phases": {"_common"},
    "invdyn": {"_common"},
    "provenance": {"_common"},
    "__init__": {"_common"} | SECTIONS,
}


def _imports(path: Path) -> set[str]:
    """What a module imports: report modules by their short name, the rest dotted
    (``from .. import x`` as ``sitstand_cli.x``); lazy imports in functions count too."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                found |= {node.module} if node.module else {a.name for a in node.names}
            elif node.level == 2:
                found |= ({f"sitstand_cli.{node.module}"} if node.module
                          else {f"sitstand_cli.{a.name}" for a in node.names})
            elif node.level == 0 and node.module.startswith(("sitstand_cli", "typer", "rich")):
                found.add(node.module)
            elif node.level > 2:
                raise AssertionError(f"{path.name}: import from above sitstand_cli")
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith(("sitstand_cli", "typer", "rich"))}
    return found


def test_every_module_is_listed():
    assert {p.stem for p in PACKAGE.glob("*.py")} == set(ALLOWED)


@pytest.mark.parametrize("module", sorted(ALLOWED))
def test_module_imports_only_what_the_map_allows(module):
    extra = set()
    for name in _imports(PACKAGE / f"{module}.py"):
        if "." not in name:  # a report module
            if name not in ALLOWED[module]:
                extra.add(name)
        elif any(name == f or name.startswith(f + ".") for f in FORBIDDEN):
            extra.add(name)
    assert not extra, f"report/{module}.py imports {sorted(extra)}, not allowed by docs/CONVENTIONS.md"


@pytest.mark.parametrize("module", sorted(ALLOWED))
def test_module_size(module):
    n = len((PACKAGE / f"{module}.py").read_text().splitlines())
    assert n <= 400, f"report/{module}.py has {n} lines (bound 400; issue 16 allows ~600)"


def test_names_callers_use_import_from_the_package():
    for name in rp.__all__:
        assert hasattr(rp, name), name
    assert rp.build_report.__module__ == "sitstand_cli.report"
    # tests/test_report.py replaces the pool build_report looks up here
    assert rp.render_pool.__module__ == "sitstand_cli.figrender"
    assert [k for k, _ in rp.SECTIONS][-1] == "provenance" and rp.FIGURE_FORMATS == ("png", "svg")


def test_the_render_workers_need_no_report_module():
    """The spawned workers unpickle ``figrender.render`` by module path: it must stay outside the
    report package, whose import pulls in every section."""
    from sitstand_cli import figrender

    assert figrender.render.__module__ == "sitstand_cli.figrender"
    assert not any(n.startswith("sitstand_cli.report") for n in _imports(Path(figrender.__file__)))
