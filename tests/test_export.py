"""``sitstand export --format opensim``: the files round-trip through OpenSim's own reader
(opensim.TimeSeriesTable) and through sitstand's OpenSim importer, with the dataset's numbers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sitstand_cli.cli import app
from sitstand_cli.constants import MUSCLES
from sitstand_cli.export import storage_text
from sitstand_cli.io.store import load_manifest, read_arrays, step_entry
from sitstand_opensim import OpenSimImporter

runner = CliRunner()
JOINTS = ("ankle", "knee", "hip", "lumbar")


@pytest.fixture()
def dataset(sample_chain: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(sample_chain, tmp_path / "ds"))


def _opensim_table(path: Path):
    import opensim

    table = opensim.TimeSeriesTable(str(path))
    labels = list(table.getColumnLabels())
    return (np.array(list(table.getIndependentColumn())), labels,
            {lab: table.getDependentColumn(lab).to_numpy() for lab in labels}, table)


def test_export_round_trips_through_opensim(dataset: Path) -> None:
    result = runner.invoke(app, ["export", str(dataset), "--format", "opensim"])
    assert result.exit_code == 0, result.output
    folder = dataset / "export" / "opensim"
    tor, _ = read_arrays(dataset / "invdyn" / "torques.parquet")
    act, _ = read_arrays(dataset / "invdyn" / "activations.parquet")
    win, _ = read_arrays(dataset / "phases" / "windows_fine.parquet")
    avg = tor["rep_id"] == -1

    time, labels, cols, table = _opensim_table(folder / "average_angles.mot")
    assert labels == [f"{j}_angle" for j in JOINTS]
    assert table.getTableMetaDataAsString("inDegrees") == "yes"
    np.testing.assert_allclose(time, tor["time"][avg], rtol=1e-11)
    for k, j in enumerate(JOINTS, 1):
        np.testing.assert_allclose(np.radians(cols[f"{j}_angle"]), tor[f"theta_{k}"][avg], rtol=1e-10)

    time, labels, cols, table = _opensim_table(folder / "average_torques.sto")
    assert table.getTableMetaDataAsString("inDegrees") == "no"
    for k, j in enumerate(JOINTS, 1):
        np.testing.assert_allclose(cols[f"{j}_moment"], tor[f"T_JNT_{k}"][avg], rtol=1e-10)
        np.testing.assert_allclose(cols[f"{j}_muscle_moment"], tor[f"T_MUS_{k}"][avg], rtol=1e-10)
        np.testing.assert_allclose(cols[f"{j}_reserve_moment"], tor[f"reserve_{k}"][avg], rtol=1e-10, atol=1e-12)

    time, labels, cols, _ = _opensim_table(folder / "average_activations.sto")
    assert labels == list(MUSCLES)
    a_avg = act["rep_id"] == -1
    for m in MUSCLES:
        np.testing.assert_allclose(cols[m], act[f"act_{m}"][a_avg], rtol=1e-10, atol=1e-12)

    reps = sorted(int(r) for r in np.unique(win["rep_id"]) if r >= 0)
    assert reps
    for r in reps:
        rows = win["rep_id"] == r
        time, labels, cols, _ = _opensim_table(folder / f"rep{r:02d}_angles.mot")
        np.testing.assert_allclose(np.radians(cols["knee_angle"]), win["theta_2"][rows], rtol=1e-10)

    # sitstand's own importer reads them back too (storage files are never rotated: no vectors)
    rec = OpenSimImporter().read(folder / "average_torques.sto", {})
    np.testing.assert_allclose(rec.analogs.channel("knee_moment"), tor["T_JNT_2"][avg], rtol=1e-10)
    assert rec.analogs.units[0] == "N·m"

    meta = json.loads((folder / "export.json").read_text())
    assert {f["file"] for f in meta["files"]} == {f"export/opensim/{p.name}" for p in folder.glob("*.*") if p.suffix in (".mot", ".sto")}
    assert meta["inputs"]["invdyn/torques.parquet"]
    entry = step_entry(load_manifest(dataset), "export:opensim")
    assert entry is not None and "export/opensim/average_torques.sto" in entry["outputs"]
    again = runner.invoke(app, ["export", str(dataset)])
    assert again.exit_code == 0 and "up to date" in again.output


def test_export_before_invdyn_writes_angles_and_says_so(dataset: Path) -> None:
    manifest = load_manifest(dataset)
    manifest["steps"] = [s for s in manifest["steps"] if s["step"] in ("ingest", "filter", "segment-phases")]
    (dataset / "manifest.json").write_text(json.dumps(manifest))
    result = runner.invoke(app, ["export", str(dataset)])
    assert result.exit_code == 0, result.output
    assert "invdyn has not run: only joint angles exported" in result.output
    assert not list((dataset / "export" / "opensim").glob("*.sto"))


def test_a_new_export_removes_the_files_of_the_last_one(dataset: Path) -> None:
    from sitstand_cli.io.store import save_manifest, sha256_file

    assert runner.invoke(app, ["export", str(dataset)]).exit_code == 0
    # an earlier export wrote rep99_torques.sto (recorded in the manifest); this one does not
    stale = dataset / "export" / "opensim" / "rep99_torques.sto"
    stale.write_text("left from an earlier export")
    manifest = load_manifest(dataset)
    step_entry(manifest, "export:opensim")["outputs"]["export/opensim/rep99_torques.sto"] = sha256_file(stale)
    save_manifest(dataset, manifest)
    mine = dataset / "export" / "opensim" / "mine.mot"  # the user's own file: never deleted
    mine.write_text("a user's own storage file")
    assert runner.invoke(app, ["export", str(dataset), "--force"]).exit_code == 0
    assert not stale.exists() and (dataset / "export" / "opensim" / "average_torques.sto").is_file()
    assert mine.read_text() == "a user's own storage file"


def test_export_refuses_unknown_format_and_missing_steps(dataset: Path, tmp_path: Path) -> None:
    bad = runner.invoke(app, ["export", str(dataset), "--format", "vicon"])
    assert bad.exit_code == 1 and "invalid value 'vicon' for --format: expected one of 'opensim'" in bad.output
    manifest = load_manifest(dataset)
    manifest["steps"] = [s for s in manifest["steps"] if s["step"] in ("ingest", "filter")]
    (dataset / "manifest.json").write_text(json.dumps(manifest))
    early = runner.invoke(app, ["export", str(dataset)])
    assert early.exit_code == 1 and "needs at least the outputs of 'segment-phases'" in early.output


def test_storage_text_nan_and_header_read_by_opensim(tmp_path: Path) -> None:
    path = tmp_path / "n.sto"
    path.write_text(storage_text("x", np.arange(4) * 0.01, {"a": np.array([1.5, np.nan, -3.25, 1e-7])},
                                 in_degrees=False, header={"source": "test"}))
    time, labels, cols, table = _opensim_table(path)
    np.testing.assert_allclose(time, [0, 0.01, 0.02, 0.03], rtol=1e-12)
    np.testing.assert_allclose(cols["a"], [1.5, np.nan, -3.25, 1e-7], rtol=1e-12)
    assert table.getTableMetaDataAsString("source") == "test"
