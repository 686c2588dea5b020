"""ingest: subject folders and bare files to Parquet, provenance, re-runs, bad input."""

from __future__ import annotations

import json
import shutil
import textwrap
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import shared_file, write_c3d
from sitstand_cli import __version__
from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.io.ingest import detect_clipping
from sitstand_cli.steps.ingest import ingest, ingest_file, ingest_subject
from sitstand_cli.io.store import read_meta, sha256_file

MARKERS = ["LANK", "RANK", "LKNE", "RKNE", "LASI", "RASI", "SACR", "LSHO", "RSHO"]
SUBJECT_TOML = """
format = 1
[subject]
id = "S01"
body_mass_kg = 70.0
height_m = 1.75
chair_height_m = 0.555

[[recording]]
name = "sts01"
file = "sts01.c3d"
force_file = "sts01_force.csv"
force_time_offset_s = 0.25

[emg]
{emg}

[emg.mvc]
TA = 0.5

[markers]
ankle = ["LANK", "RANK"]
shoulder = ["LSHO", "RSHO"]

[force]
seat_Fx = "Seat_Fx"
seat_Fz = "Seat_Fz"
foot_Fx = "Foot_Fx"
foot_Fz = "Foot_Fz"
"""


def make_subject(folder: Path, *, emg_map: dict[str, str] | None = None, seconds: float = 2.0,
                 toml: str | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    frames = int(seconds * 200)
    markers = 0.5 + 0.01 * rng.standard_normal((frames, len(MARKERS), 3))
    emg = 1e-4 * rng.standard_normal((frames * 5, 13))
    write_c3d(folder / "sts01.c3d", markers_m=markers, marker_labels=MARKERS, analogs=emg,
              analog_labels=[f"EMG_{m}" for m in MUSCLES], analog_units=["V"] * 13)
    t = np.arange(int(seconds * 64)) / 64 - 0.25  # force_time_offset_s = 0.25 puts it on the C3D's span
    rows = "\n".join(f"{x:.6f},{1.0:.3f},{300 + 10 * np.sin(x):.4f},{2.0:.3f},{400.0:.3f}" for x in t)
    (folder / "sts01_force.csv").write_text("time,Seat_Fx [N],Seat_Fz [N],Foot_Fx [N],Foot_Fz [N]\n" + rows + "\n")
    mapping = emg_map if emg_map is not None else {m: f"EMG_{m}" for m in MUSCLES}
    emg_lines = "\n".join(f'{k} = "{v}"' for k, v in mapping.items())
    (folder / "subject.toml").write_text(toml if toml is not None else SUBJECT_TOML.format(emg=emg_lines))
    return folder


def test_subject_ingest_streams_and_metadata(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    before = {p.name: sha256_file(p) for p in subj.iterdir()}
    result = ingest_subject(subj, tmp_path / "ds")
    assert result.status == "written"
    base = tmp_path / "ds" / "recordings" / "sts01"
    emg = pq.read_table(base / "emg.parquet")
    assert emg.column_names == ["time"] + list(MUSCLES)
    assert emg.schema.field("time").type == "double"
    assert emg.num_rows == 2000
    meta = read_meta(base / "emg.parquet")
    assert meta["rate_hz"] == 1000.0
    assert meta["units"]["TA"] == "V" and meta["units"]["time"] == "s"
    assert meta["channel_map"]["SOL"] == "EMG_SOL"
    assert meta["source"] == {"path": "sts01.c3d", "sha256": before["sts01.c3d"]}
    assert meta["importer"]["name"] == "c3d" and meta["importer"]["version"] == "0.1.0"
    assert meta["sitstand_version"] == __version__
    assert meta["mvc"] == {"TA": 0.5}

    markers = pq.read_table(base / "markers.parquet")
    assert markers.column_names[:4] == ["time", "LANK_x", "LANK_y", "LANK_z"]
    assert read_meta(base / "markers.parquet")["rate_hz"] == 200.0

    force = pq.read_table(base / "force.parquet")
    fmeta = read_meta(base / "force.parquet")
    assert fmeta["rate_hz"] == pytest.approx(64.0)
    assert fmeta["source"]["path"] == "sts01_force.csv" and fmeta["importer"]["name"] == "csv"
    # the force file's clock is shifted onto the C3D's
    assert force.column("time")[0].as_py() == pytest.approx(0.0)  # -0.25 s in the file
    assert force.column("seat_Fz")[0].as_py() == pytest.approx(300.0 + 10 * np.sin(-0.25))

    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    step = manifest["steps"][0]
    assert step["step"] == "ingest"
    assert step["inputs"]["subject.toml"] == before["subject.toml"]
    assert set(step["outputs"]) == {f"recordings/sts01/{s}.parquet" for s in ("emg", "markers", "force")}
    assert manifest["subject"]["body_mass_kg"] == 70.0
    # raw inputs untouched
    assert {p.name: sha256_file(p) for p in subj.iterdir()} == before


def test_rerun_is_noop_and_force_redoes(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    ingest_subject(subj, tmp_path / "ds")
    target = tmp_path / "ds" / "recordings" / "sts01" / "emg.parquet"
    mtime = target.stat().st_mtime_ns
    assert ingest_subject(subj, tmp_path / "ds").status == "up to date"
    assert target.stat().st_mtime_ns == mtime
    assert ingest_subject(subj, tmp_path / "ds", force=True).status == "written"
    # a changed input is noticed
    (subj / "subject.toml").write_text((subj / "subject.toml").read_text().replace("70.0", "71.0"))
    assert ingest_subject(subj, tmp_path / "ds").status == "written"


def test_bare_file_ingest(tmp_path: Path) -> None:
    path = shared_file("external/btk_testing/Gait.c3d")
    with pytest.warns(SitstandWarning, match="duplicate label"):
        result = ingest(path, tmp_path / "ds")
    base = tmp_path / "ds" / "recordings" / "Gait"
    assert set(result.outputs) == {"recordings/Gait/markers.parquet", "recordings/Gait/analogs.parquet"}
    analogs = pq.read_table(base / "analogs.parquet")
    assert "F1Z" in analogs.column_names
    meta = read_meta(base / "markers.parquet")
    assert any("duplicate label" in w for w in meta["warnings"])


def test_clipped_emg_warned_by_name(tmp_path: Path) -> None:
    path = shared_file("external/gaitalytics/1min_emg_static.c3d")
    with pytest.warns(SitstandWarning) as record:
        result = ingest_file(path, tmp_path / "ds")
    clipped = sorted({str(w.message).split("'")[1] for w in record if "clipped" in str(w.message)})
    assert clipped == [f"Voltage.{k}" for k in (10, 11, 12, 7, 8, 9)]
    assert sum("clipped" in w for w in result.warnings) == 6


def test_detect_clipping_ignores_peaks() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal((5000, 2))
    x[:, 1] = np.clip(x[:, 1], -1.0, 1.0)
    found = detect_clipping(x)
    assert [f[0] for f in found] == [1]
    assert sorted(found[0][2]) == [-1.0, 1.0]


def test_missing_channel_named(tmp_path: Path) -> None:
    mapping = {m: f"EMG_{m}" for m in MUSCLES} | {"TA": "EMG_TIBANT"}
    subj = make_subject(tmp_path / "subj", emg_map=mapping)
    with pytest.raises(SitstandError, match=r"sts01\.c3d: EMG channel 'EMG_TIBANT' \(TA\) not found"):
        ingest_subject(subj, tmp_path / "ds")
    assert not (tmp_path / "ds" / "recordings").exists()


def test_any_muscle_name_taken_and_its_map_noted(tmp_path: Path) -> None:
    """Issue 14: [emg] takes the lab's muscle names; one the model has no counterpart for is
    kept (for synergies) with a note, and the model muscles without EMG are named."""
    subj = make_subject(tmp_path / "subj", emg_map={"TA": "EMG_TA", "BICEPS": "EMG_SOL"})
    with pytest.warns(SitstandWarning):
        result = ingest_subject(subj, tmp_path / "ds")
    emg = pq.read_table(tmp_path / "ds" / "recordings" / "sts01" / "emg.parquet")
    assert emg.column_names == ["time", "TA", "BICEPS"]
    assert any("EMG BICEPS: no model muscle" in w for w in result.warnings)
    assert any("feeds 1 of the model's 13 muscles" in w and "GAS" in w for w in result.warnings)
    stored = json.loads((tmp_path / "ds" / "manifest.json").read_text())["subject"]
    assert stored["emg_muscles"] == ["TA", "BICEPS"]
    assert stored["emg_model_map"]["feeds"] == {"TA": ["TA"]}


def test_missing_recording_file(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    (subj / "sts01_force.csv").unlink()
    with pytest.raises(SitstandError, match=r"recording 'sts01' force_file: 'sts01_force.csv' not found"):
        ingest_subject(subj, tmp_path / "ds")


def test_path_outside_subject_folder_refused(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    text = (subj / "subject.toml").read_text().replace('file = "sts01.c3d"', 'file = "../elsewhere.c3d"')
    (subj / "subject.toml").write_text(text)
    with pytest.raises(SitstandError, match=r"recording\[1\]\.file: '\.\./elsewhere\.c3d' leaves the subject folder"):
        ingest_subject(subj, tmp_path / "ds")


def test_all_nan_channel(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    rows = ["time,Seat_Fx [N],Seat_Fz [N],Foot_Fx [N],Foot_Fz [N]"]
    rows += [f"{i / 64:.6f},1,,2,400" for i in range(64)]
    (subj / "sts01_force.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(SitstandError, match=r"sts01_force\.csv: force channel 'Seat_Fz' \(seat_Fz\) is all NaN"):
        ingest_subject(subj, tmp_path / "ds")


def test_truncated_c3d_in_subject_leaves_nothing(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    data = (subj / "sts01.c3d").read_bytes()
    (subj / "sts01.c3d").write_bytes(data[: len(data) // 2])
    with pytest.raises(SitstandError, match=r"sts01\.c3d: truncated C3D"):
        ingest_subject(subj, tmp_path / "ds")
    assert not (tmp_path / "ds" / "manifest.json").exists()
    assert not list((tmp_path / "ds").rglob("*.parquet")) if (tmp_path / "ds").exists() else True


def test_failure_in_second_recording_writes_nothing(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    shutil.copy(subj / "sts01.c3d", subj / "sts02.c3d")
    (subj / "sts02_force.csv").write_text("time,Seat_Fx [N]\n0,1\n0.1,2\n")
    text = (subj / "subject.toml").read_text().replace("[emg]", textwrap.dedent("""
        [[recording]]
        name = "sts02"
        file = "sts02.c3d"
        force_file = "sts02_force.csv"

        [emg]"""))
    (subj / "subject.toml").write_text(text)
    with pytest.raises(SitstandError, match=r"sts02_force\.csv: force channel 'Seat_Fz' \(seat_Fz\) not found"):
        ingest_subject(subj, tmp_path / "ds")
    assert not list((tmp_path / "ds").rglob("*.parquet"))


@pytest.mark.parametrize("edit, message", [
    (("body_mass_kg = 70.0", "body_mass_kg = -3"), r"subject\.body_mass_kg: expected a positive number"),
    (("height_m = 1.75", ""), r"subject\.height_m: missing"),
    (("[emg]", "[emgs]"), r"emgs: unknown key"),
    (('seat_Fz = "Seat_Fz"', 'seat_Fy = "Seat_Fz"'), r"force\.seat_Fy: unknown force channel"),
    (('ankle = ["LANK", "RANK"]', 'ankles = ["LANK"]'), r"markers\.ankles: unknown landmark"),
    (("format = 1", "format = 7"), r"format: unsupported format 7"),
])
def test_subject_file_errors_name_the_key(tmp_path: Path, edit: tuple[str, str], message: str) -> None:
    subj = make_subject(tmp_path / "subj")
    (subj / "subject.toml").write_text((subj / "subject.toml").read_text().replace(*edit))
    with pytest.raises(SitstandError, match=message):
        ingest_subject(subj, tmp_path / "ds")


def test_no_subject_file(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(SitstandError, match="no subject.toml"):
        ingest_subject(tmp_path / "empty", tmp_path / "ds")


def test_all_nan_channel_in_a_bare_file(tmp_path: Path) -> None:
    path = tmp_path / "nan.csv"
    path.write_text("time,a,b\n0,1,\n0.01,2,\n0.02,3,\n")
    with pytest.raises(SitstandError, match=r"nan\.csv: channel 'b' is all NaN"):
        ingest_file(path, tmp_path / "ds")
    assert not (tmp_path / "ds" / "recordings").exists()


def test_mvc_for_an_unmapped_muscle_refused(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj", emg_map={"SOL": "EMG_SOL"})
    with pytest.raises(SitstandError, match=r"emg\.mvc\.TA: an MVC value for a muscle not mapped"):
        ingest_subject(subj, tmp_path / "ds")
