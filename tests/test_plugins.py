"""Importer discovery: broken and duplicate plugins, the restriction variable, and a real
throw-away plugin package installed during the test and then used by the CLI."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

from sitstand_cli import plugins
from sitstand_cli.errors import SitstandError, SitstandWarning

GROUP = plugins.ENTRY_POINT_GROUP


@pytest.fixture
def fake_entry_points(monkeypatch: pytest.MonkeyPatch):
    """Replace entry-point discovery with a given list; restore the real cache afterwards."""

    def install(eps: list[EntryPoint]) -> None:
        monkeypatch.setattr(plugins, "entry_points", lambda group: [e for e in eps if e.group == group])
        plugins.refresh_importers()

    yield install
    monkeypatch.undo()
    plugins.refresh_importers()


def test_real_plugins_found() -> None:
    infos = {i.name: i for i in plugins.refresh_importers()}
    assert infos["c3d"].status == "loaded" and infos["c3d"].distribution == "sitstand-c3d"
    assert infos["csv"].status == "loaded" and "csv" in infos["csv"].kinds
    assert type(plugins.choose_importer(Path("a.CSV"))).__name__ == "CSVImporter"


def test_broken_plugin_is_a_warning(fake_entry_points) -> None:
    with pytest.warns(SitstandWarning, match="importer plugin 'broken'.*could not be loaded.*ModuleNotFoundError"):
        fake_entry_points([
            EntryPoint("broken", "no_such_module_for_sitstand:Importer", GROUP),
            EntryPoint("csv", "sitstand_csv:CSVImporter", GROUP),
        ])
    infos = {i.name: i for i in plugins.list_importers()}
    assert infos["broken"].status.startswith("failed: ModuleNotFoundError")
    assert infos["csv"].loaded
    with pytest.raises(SitstandError, match="importer 'broken'.*not available: failed"):
        plugins.get_importer("broken")


def test_object_without_interface_is_broken(fake_entry_points) -> None:
    with pytest.warns(SitstandWarning, match="has no 'kinds'"):
        fake_entry_points([EntryPoint("odd", "pathlib:PurePath", GROUP)])


def test_duplicate_name_warned_first_wins(fake_entry_points) -> None:
    with pytest.warns(SitstandWarning, match="registered twice"):
        fake_entry_points([
            EntryPoint("csv", "sitstand_csv:CSVImporter", GROUP),
            EntryPoint("csv", "sitstand_c3d:C3DImporter", GROUP),
        ])
    assert type(plugins.get_importer("csv")).__name__ == "CSVImporter"
    assert [i.status for i in plugins.list_importers()].count("loaded") == 1


def test_missing_plugin_error_names_distribution(fake_entry_points) -> None:
    fake_entry_points([EntryPoint("csv", "sitstand_csv:CSVImporter", GROUP)])
    with pytest.raises(SitstandError, match=r"the 'c3d' importer \(distribution sitstand-c3d\) would, but it is not installed"):
        plugins.choose_importer(Path("trial.c3d"))
    with pytest.raises(SitstandError, match="no importer can read this file"):
        plugins.choose_importer(Path("trial.xyz"))


def test_environment_variable_restricts(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(plugins.ENV_VAR, "csv")
    try:
        infos = {i.name: i for i in plugins.refresh_importers()}
        assert infos["csv"].loaded
        assert infos["c3d"].status == "disabled by SITSTAND_PLUGINS"
        with pytest.raises(SitstandError, match="would, but it is not available \\(disabled by SITSTAND_PLUGINS\\)"):
            plugins.choose_importer(Path("trial.c3d"))
    finally:
        monkeypatch.delenv(plugins.ENV_VAR)
        plugins.refresh_importers()


PLUGIN_CODE = '''
from pathlib import Path
import numpy as np
from sitstand_cli.plugins import Importer
from sitstand_cli.recording import Recording, Stream

class PairsImporter(Importer):
    """Reads '.pairs' files: one 'time value' pair per line."""
    name = "pairs"
    kinds = ("pairs",)

    def read(self, path, options):
        rows = np.loadtxt(path, ndmin=2)
        rate = 1.0 / float(np.median(np.diff(rows[:, 0])))
        return Recording(Path(path), analogs=Stream(rate, rows[:, 0], rows[:, 1:], ["value"], ["V"]))
'''


def test_throwaway_plugin_package_installed_and_used(tmp_path: Path) -> None:
    """Build and install a real distribution (into a private target folder, no network), then
    let the CLI discover it and ingest a file with it."""
    pkg = tmp_path / "src"
    (pkg / "sitstand_pairs").mkdir(parents=True)
    (pkg / "sitstand_pairs" / "__init__.py").write_text(PLUGIN_CODE)
    (pkg / "pyproject.toml").write_text(textwrap.dedent("""
        [build-system]
        requires = ["setuptools"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "sitstand-pairs"
        version = "9.9.1"
        [project.entry-points."sitstand.importers.v1"]
        pairs = "sitstand_pairs:PairsImporter"
        [tool.setuptools]
        packages = ["sitstand_pairs"]
    """))
    target = tmp_path / "site"
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--no-index", "--target", str(target), str(pkg)],
        capture_output=True, text=True)
    if pip.returncode != 0 and "setuptools" in pip.stderr and "No module named" in pip.stderr:
        pytest.skip("setuptools is not importable here, so a local package cannot be built offline")
    assert pip.returncode == 0, pip.stderr
    data = tmp_path / "trial.pairs"
    data.write_text("\n".join(f"{i / 100:.2f} {i * 0.5:.3f}" for i in range(20)))
    env = dict(os.environ, PYTHONPATH=str(target) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop(plugins.ENV_VAR, None)
    cli = [sys.executable, "-m", "sitstand_cli.cli"]
    listing = subprocess.run(cli + ["importers"], capture_output=True, text=True, env=env)
    assert listing.returncode == 0, listing.stderr
    assert "pairs" in listing.stdout and "sitstand-pairs" in listing.stdout and "9.9.1" in listing.stdout
    run = subprocess.run(cli + ["ingest", str(data), "--out", str(tmp_path / "ds")],
                         capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stderr
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "ds" / "recordings" / "trial" / "analogs.parquet")
    assert table.column("value").to_pylist()[3] == pytest.approx(1.5)
    assert b'"name": "pairs"' in table.schema.metadata[b"sitstand"]
    # and with the restriction variable the same file cannot be read
    env[plugins.ENV_VAR] = "csv,c3d"
    blocked = subprocess.run(cli + ["ingest", str(data), "--out", str(tmp_path / "ds2"), "--force"],
                             capture_output=True, text=True, env=env)
    assert blocked.returncode == 1
    assert "no importer can read this file" in blocked.stderr


def test_plugin_without_read_fails_to_load(fake_entry_points, tmp_path, monkeypatch) -> None:
    mod = tmp_path / "halfdone_importer.py"
    mod.write_text("from sitstand_cli.plugins import Importer\n"
                   "class Half(Importer):\n    name = 'half'\n    kinds = ('half',)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(SitstandWarning, match="importer plugin 'half'.*abstract method"):
        fake_entry_points([EntryPoint("half", "halfdone_importer:Half", GROUP)])
    assert {i.name: i for i in plugins.list_importers()}["half"].status.startswith("failed: TypeError")
