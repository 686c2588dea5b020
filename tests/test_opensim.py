"""The OpenSim importer (.trc, .mot/.sto): real files against independent parses (OpenSim's own
reader and numpy), axes, gaps, and one-line errors for malformed files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_file
from sitstand_cli.errors import SitstandError
from sitstand_opensim import OpenSimImporter

GAIT = "external/opensim_gait2354"


def _read(path: Path, **options):
    return OpenSimImporter().read(path, options)


def _numpy_storage(path: Path) -> tuple[list[str], np.ndarray]:
    """An independent parse of a tab-separated storage file: labels and values."""
    lines = path.read_text().splitlines()
    end = next(i for i, ln in enumerate(lines) if ln.strip() == "endheader")
    labels = lines[end + 1].split("\t")
    return [s.strip() for s in labels], np.loadtxt(path, skiprows=end + 2, delimiter="\t", ndmin=2)


def test_trc_markers_equal_opensims_reader_rotated_to_z_up() -> None:
    import opensim

    path = shared_file(f"{GAIT}/subject01_walk1.trc")
    rec = _read(path)
    table = opensim.TimeSeriesTableVec3(str(path))
    assert table.getTableMetaDataAsString("Units") == "mm"
    labels = list(table.getColumnLabels())
    assert rec.markers.labels == labels and len(labels) == 41
    flat = table.flatten()
    ref = flat.getMatrix().to_numpy().reshape(table.getNumRows(), len(labels), 3) / 1000.0  # y up, m
    ours = rec.markers.positions_m
    # OpenSim (x forward, y up, z right) -> sitstand (x forward, y left, z up)
    np.testing.assert_allclose(ours[..., 0], ref[..., 0], rtol=1e-12)
    np.testing.assert_allclose(ours[..., 1], -ref[..., 2], rtol=1e-12)
    np.testing.assert_allclose(ours[..., 2], ref[..., 1], rtol=1e-12)
    assert rec.markers.rate_hz == 60.0
    # the file prints times rounded to 1 ms (0.017, 0.033 …): our grid is within half a sample
    times = np.array(list(table.getIndependentColumn()))
    assert np.max(np.abs(rec.markers.time_s - times)) < 0.5 / 60
    np.testing.assert_allclose(rec.markers.time_s[[1, -1]], [1 / 60, 150 / 60], rtol=1e-12)
    # z up: the pelvis markers are about 1 m above the floor
    assert 0.9 < np.nanmean(ours[:, labels.index("V.Sacral"), 2]) < 1.2


def test_grf_mot_equals_numpy_and_opensim_with_vectors_rotated() -> None:
    import opensim

    path = shared_file(f"{GAIT}/subject01_walk1_grf.mot")
    rec = _read(path)
    labels, raw = _numpy_storage(path)
    a = rec.analogs
    assert a.labels == labels[1:] and a.data.shape == (1501, 18)
    col = {lab: raw[:, j] for j, lab in enumerate(labels)}
    for plate in ("", "1_"):
        for kind in ("ground_force_v", "ground_force_p", "ground_torque_"):
            p = plate + kind
            np.testing.assert_allclose(a.channel(p + "x"), col[p + "x"], rtol=1e-12)
            np.testing.assert_allclose(a.channel(p + "y"), -col[p + "z"], rtol=1e-12)
            np.testing.assert_allclose(a.channel(p + "z"), col[p + "y"], rtol=1e-12)
    assert a.units[labels.index("ground_force_vx") - 1] == "N"
    assert a.units[labels.index("ground_force_px") - 1] == "m"
    assert a.units[labels.index("ground_torque_x") - 1] == "N·m"
    # body weight on the force plates: the vertical force is upward and positive in z-up axes
    assert np.max(a.channel("ground_force_vz")) > 500
    table = opensim.TimeSeriesTable(str(path))
    np.testing.assert_allclose(a.channel("1_ground_force_vz"),
                               table.getDependentColumn("1_ground_force_vy").to_numpy(), rtol=1e-12)
    assert a.rate_hz == pytest.approx(600.0, rel=1e-9)
    assert np.max(np.abs(a.time_s - raw[:, 0])) < 0.5 / 600


def test_ik_mot_keeps_coordinates_and_degrees() -> None:
    path = shared_file(f"{GAIT}/subject01_walk1_ik.mot")
    rec = _read(path)
    labels, raw = _numpy_storage(path)
    a = rec.analogs
    np.testing.assert_allclose(a.data, raw[:, 1:], rtol=1e-12)  # never rotated, never converted
    units = dict(zip(a.labels, a.units))
    assert units["knee_angle_r"] == "deg" and units["pelvis_tx"] == "m"
    assert rec.metadata["rotated_vectors"] == []
    assert a.rate_hz == pytest.approx(60.0, rel=1e-9) and a.time_s[0] == pytest.approx(0.4)


@pytest.mark.parametrize("relative, where", [
    ("external/pyomeca/markers.trc", r"line 99: the data end after 93 of the 652 frames declared by NumFrames"),
    ("external/pyomeca/inverse_kin.mot", r"line 99: the data end after 88 of the 250 rows declared by nRows"),
    ("external/pyomeca/inverse_dyn.sto", r"line 99: the data end after 92 of the 250 rows declared by nRows"),
    ("external/btk_testing/Gait.trc", r"line 4: 33 marker names, but NumMarkers on line 3 is 66"),
])
def test_malformed_real_files_are_one_line_naming_file_and_line(relative: str, where: str) -> None:
    path = shared_file(relative)
    with pytest.raises(SitstandError) as info:
        _read(path)
    message = str(info.value)
    assert "\n" not in message
    assert re.match(re.escape(str(path)) + ": " + where, message), message


def _trc(rows: list[str], *, units: str = "m", n_frames: int | None = None, sep: str = "\t") -> str:
    head = [sep.join(["PathFileType", "4", "(X/Y/Z)", "t.trc"]),
            sep.join(["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units"]),
            sep.join(["100", "100", str(len(rows) if n_frames is None else n_frames), "2", units]),
            sep.join(["Frame#", "Time", "A", "", "", "B", "", ""]),
            sep.join(["", "", "X1", "Y1", "Z1", "X2", "Y2", "Z2"]), ""]
    return "\n".join(head + rows) + "\n"


def test_trc_gaps_ragged_rows_units_and_z_up_option(tmp_path: Path) -> None:
    rows = ["1\t0.00\t1\t2\t3\t4\t5\t6\t",
            "2\t0.01\t1\t2\t3\t\t\t\t",    # B missing: empty fields
            "3\t0.02\t1\t2\t3",            # B missing: the row stops early (ragged)
            "4\t0.03\t\t\t\t4\t5\t6"]      # A missing
    path = tmp_path / "t.trc"
    path.write_text(_trc(rows, units="mm"))
    rec = _read(path, up_axis="z")
    p = rec.markers.positions_m
    np.testing.assert_allclose(p[0], [[1e-3, 2e-3, 3e-3], [4e-3, 5e-3, 6e-3]], rtol=1e-12)
    assert np.isnan(p[1, 1]).all() and np.isnan(p[2, 1]).all() and np.isnan(p[3, 0]).all()
    assert np.isfinite(p[2, 0]).all()
    assert any("3 marker samples missing" in w for w in rec.warnings)
    y_up = _read(path).markers.positions_m
    np.testing.assert_allclose(y_up[0, 0], [1e-3, -3e-3, 2e-3], rtol=1e-12)
    comma = tmp_path / "c.trc"
    comma.write_text(_trc([r.replace("\t", ",") for r in rows], sep=","))
    np.testing.assert_allclose(_read(comma, up_axis="z").markers.positions_m[0, 1], [4, 5, 6], rtol=1e-12)


@pytest.mark.parametrize("rows, n_frames, message", [
    (["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.01\t1\t2\t3\t4\t5\t6\t7\t8"], None, r"line 8: 10 fields, expected at most 8"),
    (["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.01\t1\t2\tx\t4\t5\t6"], None, r"line 8, column 5: expected a number, found 'x'"),
    (["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.01\t1\t2\t3\t4\t5\t6"], 5, r"line 8: the data end after 2 of the 5 frames"),
    (["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.05\t1\t2\t3\t4\t5\t6"], None, r"line 8: time 0.05 s is 4 samples from the regular 100 Hz grid"),
    (["1\t0.00\t1\t2\t3\t4\t5\t6", "3\t0.01\t1\t2\t3\t4\t5\t6"], None, r"line 8: frame number 3 does not follow"),
])
def test_bad_trc_rows_name_the_line(tmp_path: Path, rows: list[str], n_frames: int | None, message: str) -> None:
    path = tmp_path / "t.trc"
    path.write_text(_trc(rows, n_frames=n_frames))
    with pytest.raises(SitstandError, match=re.escape(str(path)) + ": " + message):
        _read(path)


def test_bad_trc_header(tmp_path: Path) -> None:
    path = tmp_path / "t.trc"
    path.write_text(_trc(["1\t0\t1\t2\t3\t4\t5\t6"], units="inch"))
    with pytest.raises(SitstandError, match=r"line 3: Units 'inch': expected mm, cm or m"):
        _read(path)
    with pytest.raises(SitstandError, match=r"option 'up_axis' = 'x'"):
        _read(path, up_axis="x")


def test_storage_header_checks(tmp_path: Path) -> None:
    head = "forces\nversion=1\nnRows=3\nnColumns={n}\ninDegrees=no\nendheader\n"
    body = "time\tf_vx\tf_vy\tf_vz\n0\t1\t2\t3\n0.01\t1\t2\t3\n0.02\t1\t2\t3\n"
    good = tmp_path / "g.sto"
    good.write_text(head.format(n=4) + body)
    rec = _read(good)
    np.testing.assert_allclose(rec.analogs.data[0], [1, -3, 2], rtol=1e-12)
    bad = tmp_path / "b.sto"
    bad.write_text(head.format(n=5) + body)
    with pytest.raises(SitstandError, match=r"b\.sto: line 7: 4 column labels, but the header says nColumns=5"):
        _read(bad)
    irregular = tmp_path / "i.mot"
    irregular.write_text(head.format(n=4) + body.replace("0.01\t", "0.019\t"))
    with pytest.raises(SitstandError, match=r"i\.mot: line 9: time 0\.019 s is .* expected regular sampling"):
        _read(irregular)
    no_end = tmp_path / "n.mot"
    no_end.write_text("time\tx\n0\t1\n")
    with pytest.raises(SitstandError, match=r"n\.mot: no 'endheader' line"):
        _read(no_end)


def test_subject_folder_of_opensim_files_ingests_markers_and_forces(tmp_path: Path) -> None:
    """A subject whose markers are a .trc and whose forces are the plates' .mot (copied into
    tmp_path, not the repository): the dataset holds the same numbers, with provenance."""
    import shutil

    from sitstand_cli.steps.ingest import ingest_subject
    from sitstand_cli.io.store import read_arrays, sha256_file

    trc = shared_file(f"{GAIT}/subject01_walk1.trc")
    mot = shared_file(f"{GAIT}/subject01_walk1_grf.mot")
    subj = tmp_path / "subj"
    subj.mkdir()
    shutil.copy(trc, subj / trc.name)
    shutil.copy(mot, subj / mot.name)
    (subj / "subject.toml").write_text(
        'format = 1\n[subject]\nid = "gait2354"\nbody_mass_kg = 72.6\nheight_m = 1.8\n'
        f'[[recording]]\nname = "walk1"\nfile = "{trc.name}"\nforce_file = "{mot.name}"\n'
        '[markers]\nankle = ["R.Heel"]\nknee = ["R.Shank.Upper"]\nasis = ["R.ASIS", "L.ASIS"]\n'
        'posterior = ["V.Sacral"]\nshoulder = ["R.Acromium"]\n'
        '[force]\nfoot_Fx = "ground_force_vx"\nfoot_Fz = "ground_force_vz"\n'
        'seat_Fx = "1_ground_force_vx"\nseat_Fz = "1_ground_force_vz"\n')
    before = sha256_file(subj / mot.name)
    assert ingest_subject(subj, tmp_path / "ds").warnings == []
    assert sha256_file(subj / mot.name) == before
    cols, meta = read_arrays(tmp_path / "ds" / "recordings" / "walk1" / "force.parquet")
    labels, raw = _numpy_storage(mot)
    np.testing.assert_allclose(cols["foot_Fz"], raw[:, labels.index("ground_force_vy")], rtol=1e-12)
    np.testing.assert_allclose(cols["seat_Fx"], raw[:, labels.index("1_ground_force_vx")], rtol=1e-12)
    assert meta["importer"]["name"] == "opensim" and meta["units"]["foot_Fz"] == "N"
    mcols, mmeta = read_arrays(tmp_path / "ds" / "recordings" / "walk1" / "markers.parquet")
    rec = _read(trc)
    k = rec.markers.labels.index("R.ASIS")
    np.testing.assert_allclose(mcols["R.ASIS_z"], rec.markers.positions_m[:, k, 2], rtol=1e-12)
    assert mmeta["source"]["sha256"] == sha256_file(trc)


def test_csv_importer_points_an_opensim_file_to_the_opensim_importer(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from sitstand_cli.cli import app

    trc = shared_file(f"{GAIT}/subject01_walk1.trc")
    result = CliRunner().invoke(app, ["ingest", str(trc), "--out", str(tmp_path / "ds"), "--importer", "csv"])
    assert result.exit_code == 1
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "read it with the 'opensim' importer" in lines[0]
    chosen = CliRunner().invoke(app, ["ingest", str(trc), "--out", str(tmp_path / "ds")])
    assert chosen.exit_code == 0, chosen.output  # chosen by the .trc extension


def test_space_separated_storage_with_padding(tmp_path: Path) -> None:
    path = tmp_path / "sp.mot"
    path.write_text("ik\nversion=1\nnRows=3\nnColumns=3\ninDegrees=yes\nendheader\ntime knee_angle_r pelvis_tx\n"
                    "   0.00   10.5   0.1\n   0.01   11.5   0.2\n   0.02   12.5   0.3\n")
    a = _read(path).analogs
    np.testing.assert_allclose(a.data, [[10.5, 0.1], [11.5, 0.2], [12.5, 0.3]], rtol=1e-12)
    assert a.units == ["deg", "m"] and a.rate_hz == pytest.approx(100.0)
    path.write_text(path.read_text().replace("   0.01   11.5   0.2", "   0.01   11.5   0.2  7"))
    with pytest.raises(SitstandError, match=r"sp\.mot: line 9: 4 fields, expected at most 3"):
        _read(path)
