"""Issue 22, items 1, 3 and 6: sitstand writes, replaces and deletes only its own files, never
through a symbolic link (each data-loss case plants a victim file and checks its bytes), and a
step output that differs from the manifest's record — changed numbers, another step's table,
a truncated, zeroed or random-bytes Parquet file — is refused with one line, never used and
never a traceback; ``run`` redoes it."""

from __future__ import annotations

import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.io.lock import LOCK_FILE
from sitstand_cli.io.store import (MANIFEST, ensure_real_dir, load_manifest, read_arrays, read_meta, read_table,
                                   safe_replace, save_manifest, sha256_file, step_entry)
from sitstand_cli.steps.filter import run_filter
from sitstand_cli.steps.ingest import ingest_subject
from test_ingest import make_subject
from test_reliability import one_line_error  # exit 1, one 'error:' line, no traceback

runner = CliRunner()
VICTIM = b"the user's own bytes\n"


def victim(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(VICTIM)
    return path


def tree_bytes(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def filtered(tmp_path: Path) -> Path:
    subj = make_subject(tmp_path / "subj")
    ingest_subject(subj, tmp_path / "ds")
    with pytest.warns(SitstandWarning, match="no MVC value"):
        run_filter(tmp_path / "ds")
    return tmp_path / "ds"


@pytest.fixture
def chain(sample_chain: Path, tmp_path: Path) -> Path:
    """A copy of the sample chain's dataset (phases, invdyn, synergies: what export, invdyn and
    simulate read)."""
    return Path(shutil.copytree(sample_chain, tmp_path / "ds",
                                ignore=shutil.ignore_patterns("recordings", "filtered", "simulate", LOCK_FILE)))


# -- item 1: the six data-loss cases --------------------------------------------------------

def test_export_force_keeps_a_users_files_in_the_export_folder(chain: Path) -> None:
    assert runner.invoke(app, ["export", str(chain)]).exit_code == 0
    folder = chain / "export" / "opensim"
    mine = victim(folder / "my_own_trial.mot")
    assert runner.invoke(app, ["export", str(chain), "--force"]).exit_code == 0
    assert mine.read_bytes() == VICTIM
    # a user's file under a name the export writes is not replaced: refused, nothing written
    ours = folder / "average_angles.mot"
    before = tree_bytes(folder)
    ours.write_bytes(VICTIM)
    line = one_line_error(runner.invoke(app, ["export", str(chain), "--force"]))
    assert str(ours) in line and "does not replace" in line
    assert ours.read_bytes() == VICTIM and mine.read_bytes() == VICTIM
    assert {k: v for k, v in tree_bytes(folder).items() if k != "average_angles.mot"} == \
        {k: v for k, v in before.items() if k != "average_angles.mot"}


def test_export_after_the_manifest_forgot_it_trusts_its_own_listing(chain: Path) -> None:
    """A new ingest resets the manifest's steps: export.json (its hashes) still says which files
    are sitstand's, so exporting again replaces them and keeps the user's."""
    assert runner.invoke(app, ["export", str(chain)]).exit_code == 0
    manifest = load_manifest(chain)
    manifest["steps"] = [s for s in manifest["steps"] if s["step"] != "export:opensim"]
    save_manifest(chain, manifest)
    mine = victim(chain / "export" / "opensim" / "mine.sto")
    assert runner.invoke(app, ["export", str(chain)]).exit_code == 0, "sitstand's own files are replaced"
    assert mine.read_bytes() == VICTIM


def test_export_does_not_replace_a_file_put_there_before_it_ran(chain: Path) -> None:
    planted = victim(chain / "export" / "opensim" / "average_angles.mot")
    line = one_line_error(runner.invoke(app, ["export", str(chain)]))
    assert str(planted) in line and "was not written by sitstand's export" in line
    assert planted.read_bytes() == VICTIM and [p.name for p in planted.parent.iterdir()] == ["average_angles.mot"]


def test_export_json_of_an_older_version_names_its_files(chain: Path) -> None:
    """An export.json without hashes (written before they were recorded) still names sitstand's
    files: they are replaced; the user's file beside them is kept."""
    assert runner.invoke(app, ["export", str(chain)]).exit_code == 0
    listing = chain / "export" / "opensim" / "export.json"
    doc = json.loads(listing.read_text())
    for f in doc["files"]:
        del f["sha256"]
    listing.write_text(json.dumps(doc))
    manifest = load_manifest(chain)
    manifest["steps"] = [s for s in manifest["steps"] if s["step"] != "export:opensim"]
    save_manifest(chain, manifest)
    mine = victim(chain / "export" / "opensim" / "mine.mot")
    assert runner.invoke(app, ["export", str(chain)]).exit_code == 0
    assert mine.read_bytes() == VICTIM
    assert all("sha256" in f for f in json.loads(listing.read_text())["files"])


def test_export_folder_linked_outside_the_dataset_is_refused(chain: Path, tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    planted = victim(outside / "average_angles.mot")
    other = victim(outside / "rep01_torques.sto")
    (chain / "export").mkdir()
    (chain / "export" / "opensim").symlink_to(outside, target_is_directory=True)
    line = one_line_error(runner.invoke(app, ["export", str(chain)]))
    assert "symbolic link" in line and str(chain / "export" / "opensim") in line
    assert planted.read_bytes() == VICTIM and other.read_bytes() == VICTIM
    assert sorted(p.name for p in outside.iterdir()) == ["average_angles.mot", "rep01_torques.sto"]
    assert not [p for p in chain.iterdir() if p.name.startswith(".staging-")]


def test_dataset_subfolder_linked_outside_is_refused_by_every_commit(filtered: Path, tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    shutil.copytree(filtered / "filtered" / "sts01", outside)
    victim(outside / "notes.txt")
    before = tree_bytes(outside)
    shutil.rmtree(filtered / "filtered" / "sts01")
    (filtered / "filtered" / "sts01").symlink_to(outside, target_is_directory=True)
    manifest_before = (filtered / MANIFEST).read_bytes()
    line = one_line_error(runner.invoke(app, ["filter", str(filtered), "--force"]))
    assert "symbolic link" in line and str(filtered / "filtered" / "sts01") in line
    assert tree_bytes(outside) == before
    assert (filtered / MANIFEST).read_bytes() == manifest_before
    assert not [p for p in filtered.iterdir() if p.name.startswith(".staging-")]


def test_an_output_file_that_is_a_link_is_refused(filtered: Path, tmp_path: Path) -> None:
    planted = victim(tmp_path / "elsewhere.parquet")
    link = filtered / "filtered" / "sts01" / "markers.parquet"
    link.unlink()
    link.symlink_to(planted)
    line = one_line_error(runner.invoke(app, ["filter", str(filtered), "--force"]))
    assert str(link) in line and "symbolic link" in line
    assert planted.read_bytes() == VICTIM and link.is_symlink()


def test_lock_file_linked_to_a_users_file_is_not_written(filtered: Path, tmp_path: Path) -> None:
    planted = victim(tmp_path / "thesis.txt")
    lock = filtered / LOCK_FILE
    lock.unlink(missing_ok=True)
    lock.symlink_to(planted)
    line = one_line_error(runner.invoke(app, ["filter", str(filtered), "--force"]))
    assert str(lock) in line and "symbolic link" in line
    assert planted.read_bytes() == VICTIM
    # a dangling link is not followed to create its target either
    lock.unlink()
    lock.symlink_to(tmp_path / "would_be_created.txt")
    one_line_error(runner.invoke(app, ["filter", str(filtered), "--force"]))
    assert not (tmp_path / "would_be_created.txt").exists()


def test_init_does_not_write_through_a_linked_subject_file(tmp_path: Path) -> None:
    src = make_subject(tmp_path / "lab")
    out = tmp_path / "SUBJ"
    out.mkdir()
    planted = victim(tmp_path / "precious.toml")
    (out / "subject.toml").symlink_to(planted)
    files = [str(src / "sts01.c3d"), str(src / "sts01_force.csv")]
    line = one_line_error(runner.invoke(app, ["init", *files, "--out", str(out), "--force"]))
    assert str(out / "subject.toml") in line and "symbolic link" in line
    assert planted.read_bytes() == VICTIM
    assert sorted(p.name for p in out.iterdir()) == ["subject.toml"], "nothing copied before the refusal"


def test_init_does_not_write_through_a_linked_recording_name(tmp_path: Path) -> None:
    src = make_subject(tmp_path / "lab")
    out = tmp_path / "SUBJ"
    out.mkdir()
    target = tmp_path / "elsewhere" / "sts01.c3d"  # a dangling link: copying would create it
    (out / "sts01.c3d").symlink_to(target)
    line = one_line_error(runner.invoke(app, ["init", str(src / "sts01.c3d"), "--out", str(out)]))
    assert str(out / "sts01.c3d") in line and "symbolic link" in line
    assert not target.exists() and not (out / "subject.toml").exists()
    # a link to an existing file of other bytes: refused, the file keeps its bytes
    (out / "sts01.c3d").unlink()
    planted = victim(tmp_path / "mine.c3d")
    (out / "sts01.c3d").symlink_to(planted)
    one_line_error(runner.invoke(app, ["init", str(src / "sts01.c3d"), "--out", str(out), "--force"]))
    assert planted.read_bytes() == VICTIM


def test_init_writes_normal_files(tmp_path: Path) -> None:
    src = make_subject(tmp_path / "lab")
    out = tmp_path / "SUBJ"
    result = runner.invoke(app, ["init", str(src / "sts01.c3d"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert (out / "sts01.c3d").read_bytes() == (src / "sts01.c3d").read_bytes()
    mask = os.umask(0)
    os.umask(mask)
    assert (out / "subject.toml").stat().st_mode & 0o777 == 0o666 & ~mask
    assert sorted(p.name for p in out.iterdir()) == ["sts01.c3d", "subject.toml"]  # no temporary left


@pytest.mark.parametrize("where", ["figures", "figure", "page"])
def test_report_out_with_linked_figures_is_refused(filtered: Path, tmp_path: Path, where: str) -> None:
    web = tmp_path / "web"
    web.mkdir()
    theirs = tmp_path / "their_figures"
    planted = victim(theirs / "stick_figure.png")
    if where == "figures":
        (web / "figures").symlink_to(theirs, target_is_directory=True)
        link = web / "figures"
    elif where == "figure":
        (web / "figures").mkdir()
        (web / "figures" / "fit_vs_n.png").symlink_to(planted)
        link = web / "figures" / "fit_vs_n.png"
    else:
        (web / "report.html").symlink_to(planted)
        link = web / "report.html"
    line = one_line_error(runner.invoke(app, ["report", str(filtered), "--out", str(web / "report.html")]))
    assert str(link) in line and "symbolic link" in line
    assert planted.read_bytes() == VICTIM and sorted(p.name for p in theirs.iterdir()) == ["stick_figure.png"]
    assert not (web / "summary.json").exists()


def test_report_folder_inside_the_dataset_linked_outside_is_refused(filtered: Path, tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    planted = victim(outside / "report.html")
    (filtered / "report").symlink_to(outside, target_is_directory=True)
    line = one_line_error(runner.invoke(app, ["report", str(filtered)]))
    assert str(filtered / "report") in line and "symbolic link" in line
    assert planted.read_bytes() == VICTIM and [p.name for p in outside.iterdir()] == ["report.html"]


def test_manifest_that_is_a_link_is_not_replaced(filtered: Path, tmp_path: Path) -> None:
    real = tmp_path / "manifest_copy.json"
    real.write_bytes((filtered / MANIFEST).read_bytes())
    before = real.read_bytes()
    (filtered / MANIFEST).unlink()
    (filtered / MANIFEST).symlink_to(real)
    inodes = {p: p.stat().st_ino for p in (filtered / "filtered").rglob("*.parquet")}
    line = one_line_error(runner.invoke(app, ["filter", str(filtered), "--force"]))
    assert str(filtered / MANIFEST) in line and "symbolic link" in line
    assert real.read_bytes() == before
    # refused before the outputs were moved (a replaced file would be a new inode)
    assert {p: p.stat().st_ino for p in (filtered / "filtered").rglob("*.parquet")} == inodes


def test_store_helpers(tmp_path: Path) -> None:
    root = tmp_path / "root"
    root.mkdir()
    assert ensure_real_dir(root, "a/b") == root / "a" / "b" and (root / "a" / "b").is_dir()
    (root / "a" / "f").write_text("x")
    with pytest.raises(SitstandError, match="a file is in the way"):
        ensure_real_dir(root, "a/f/c")
    (tmp_path / "elsewhere").mkdir()
    (root / "a" / "link").symlink_to(tmp_path / "elsewhere")
    src = tmp_path / "src.txt"
    src.write_text("new")
    with pytest.raises(SitstandError, match="symbolic link"):
        safe_replace(src, root, "a/link/out.txt")
    assert src.exists() and not list((tmp_path / "elsewhere").iterdir())
    assert safe_replace(src, root, "a/b/out.txt").read_text() == "new" and not src.exists()


# -- item 3: step outputs checked against the manifest before use --------------------------

OUTPUTS = {"windows_fine": "phases/windows_fine.parquet", "torques": "invdyn/torques.parquet",
           "activations": "invdyn/activations.parquet"}
#: the next step that reads each of them (besides export)
NEXT = {"windows_fine": ["invdyn"], "torques": ["simulate"], "activations": ["simulate"]}
SWAP = {"windows_fine": "phases/windows_synergy.parquet", "torques": "invdyn/activations.parquet",
        "activations": "invdyn/torques.parquet"}


def damage(ds: Path, name: str, how: str) -> Path:
    path = ds / OUTPUTS[name]
    raw = path.read_bytes()
    if how == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif how == "zeroed":
        path.write_bytes(bytes(len(raw)))
    elif how == "random":
        path.write_bytes(np.random.default_rng(3).integers(0, 256, len(raw), dtype=np.uint8).tobytes())
    elif how == "scaled":  # a valid table, sitstand's metadata, every number ×1.5
        table = pq.read_table(path)
        cols = [pa.compute.multiply(c, 1.5) if pa.types.is_floating(c.type) and n != "time" else c
                for n, c in zip(table.column_names, table.columns)]
        pq.write_table(pa.Table.from_arrays(cols, schema=table.schema), path)
    elif how == "swapped":  # another step's valid table in its place
        shutil.copyfile(ds / SWAP[name], path)
    return path


HOWS = ("truncated", "zeroed", "random", "scaled", "swapped")


@pytest.mark.parametrize("how", HOWS)
@pytest.mark.parametrize("name", list(OUTPUTS))
def test_changed_output_refused_by_export_and_the_next_step(chain: Path, name: str, how: str) -> None:
    path = damage(chain, name, how)
    damaged = path.read_bytes()
    for command in (["export"], *([c] for c in NEXT[name])):
        line = one_line_error(runner.invoke(app, [*command, str(chain)]))
        assert str(path) in line and "changed since" in line and "--force" in line, line
    assert path.read_bytes() == damaged  # refused, not used nor replaced
    assert not (chain / "export").exists()


def test_changed_output_refused_by_the_report(chain: Path) -> None:
    damage(chain, "torques", "scaled")
    line = one_line_error(runner.invoke(app, ["report", str(chain)]))
    assert "invdyn/torques.parquet" in line and "'report'" in line
    assert not (chain / "report").exists()


@pytest.mark.parametrize("how", ("truncated", "zeroed", "random", "swapped"))
@pytest.mark.parametrize("name", list(OUTPUTS))
def test_corrupt_output_without_a_record_is_one_line(chain: Path, name: str, how: str) -> None:
    """An output the manifest does not list (an older dataset, a hand-made one): the reader
    itself names the damaged file, or the table that is not the one expected there."""
    manifest = load_manifest(chain)
    for entry in manifest["steps"]:
        entry["outputs"].pop(OUTPUTS[name], None)
    save_manifest(chain, manifest)
    path = damage(chain, name, how)
    expected = "not the table sitstand wrote there" if how == "swapped" else "not a readable Parquet file"
    for command in (["export"], *([c] for c in NEXT[name])):
        line = one_line_error(runner.invoke(app, [*command, str(chain)]))
        assert str(path) in line and expected in line, line


@pytest.mark.parametrize("how", ("truncated", "zeroed", "random", "empty"))
def test_readers_turn_arrow_errors_into_one_line(tmp_path: Path, how: str) -> None:
    path = tmp_path / "t.parquet"
    pq.write_table(pa.table({"time": np.arange(100.0), "x": np.ones(100)}), path)
    raw = path.read_bytes()
    path.write_bytes({"truncated": raw[:-20], "zeroed": bytes(len(raw)), "empty": b"",
                      "random": np.random.default_rng(1).integers(0, 256, len(raw), dtype=np.uint8).tobytes()}[how])
    for reader in (read_arrays, read_table, read_meta):
        with pytest.raises(SitstandError, match=r"t\.parquet: not a readable Parquet file") as info:
            reader(path)
        assert "\n" not in str(info.value)


def test_damaged_sitstand_metadata_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "t.parquet"
    table = pa.table({"time": np.arange(3.0)}).replace_schema_metadata({b"sitstand": b"{not json"})
    pq.write_table(table, path)
    for reader in (read_arrays, read_table, read_meta):
        with pytest.raises(SitstandError, match="damaged sitstand metadata"):
            reader(path)


def test_run_redoes_a_changed_output(tmp_path: Path) -> None:
    """In ``run`` the step that wrote a changed file runs again (its outputs no longer match
    its record), so the next step reads sitstand's numbers, not the changed ones."""
    from sitstand_cli.chain import ChainOptions, run_subject

    subj = make_subject(tmp_path / "subj")
    ds = tmp_path / "out" / "subj"
    ingest_subject(subj, ds)
    with pytest.warns(SitstandWarning, match="no MVC value"):
        run_filter(ds)
    rel = "filtered/sts01/force.parquet"
    recorded = step_entry(load_manifest(ds), "filter")["outputs"][rel]
    table = pq.read_table(ds / rel)
    pq.write_table(table.set_column(1, table.column_names[1], pa.compute.multiply(table.column(1), 1.5)), ds / rel)
    assert sha256_file(ds / rel) != recorded
    line = one_line_error(runner.invoke(app, ["segment-phases", str(ds)]))
    assert rel in line and "'filter'" in line
    events: list[tuple[str, str]] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the noise subject's own warnings; segment-phases then fails on it
        outcome = run_subject(subj, tmp_path / "out", ChainOptions(report=False),
                              lambda subject, step, status, elapsed: events.append((step, status)))
    assert ("ingest", "up to date") in events and ("filter", "done") in events, events
    assert "changed since" not in (outcome.error or "")  # it read the redone file
    assert sha256_file(ds / rel) == recorded


def test_old_manifest_without_records_still_reads(chain: Path) -> None:
    """Backward compatible: inputs no entry lists are not refused (nothing to compare with)."""
    manifest = load_manifest(chain)
    for entry in manifest["steps"]:
        entry["outputs"] = {}
    save_manifest(chain, manifest)
    result = runner.invoke(app, ["export", str(chain)])
    assert result.exit_code == 0, result.output
    assert json.loads((chain / "export" / "opensim" / "export.json").read_text())["files"]
