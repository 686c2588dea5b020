"""setup.py's install-time compile of the numba kernels (issue 25: the first run after install)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _setup_module():
    spec = importlib.util.spec_from_file_location("sitstand_setup_py", ROOT / "setup.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # not __main__: setup() is not called
    return mod


def test_the_build_step_compiles_both_kernels_of_the_tree(monkeypatch):
    """The child process imports the tree's kernels and compiles (here: loads the cache of this
    checkout, as a re-install would) both; the line says so."""
    monkeypatch.delenv("SITSTAND_NO_BUILD_COMPILE", raising=False)
    line = _setup_module().compile_kernels(ROOT)
    assert line.startswith("sitstand: numba kernels compiled at install (nmf simulate, "), line


def test_a_failing_build_step_never_fails_the_install(tmp_path, monkeypatch):
    monkeypatch.delenv("SITSTAND_NO_BUILD_COMPILE", raising=False)
    fake = tmp_path / "sitstand_cli"           # a tree whose compile fails (first on the child's path)
    fake.mkdir()
    (fake / "__init__.py").write_text("")
    (fake / "warm.py").write_text("def warm_nmf():\n    raise RuntimeError('no compiler today')\n")
    line = _setup_module().compile_kernels(tmp_path)
    assert "not compiled at install (RuntimeError: no compiler today)" in line, line
    assert line.endswith("they compile at the first run")
    monkeypatch.setenv("SITSTAND_NO_BUILD_COMPILE", "1")
    assert _setup_module().compile_kernels(ROOT) == ""


def test_only_editable_builds_compile(monkeypatch):
    mod = _setup_module()
    calls = []
    monkeypatch.setattr(mod, "compile_kernels", lambda *a: calls.append(a))
    monkeypatch.setattr(mod.build_py, "run", lambda self: None)
    cmd = mod.BuildPyWithKernels.__new__(mod.BuildPyWithKernels)
    cmd.editable_mode = False
    cmd.run()
    assert calls == []
    cmd.editable_mode = True
    cmd.run()
    assert calls == [()]
