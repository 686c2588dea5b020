"""`sitstand inspect`, `sitstand init`, then a minimal edit, then ingest (issue 13, items 1-2)."""

from __future__ import annotations

import re

import json
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import EXTERNAL, shared_file
from sitstand_c3d import C3DImporter
from sitstand_cli.cli import app
from sitstand_cli.recording import MarkerStream, Recording, Stream
from sitstand_cli.io.store import load_manifest, read_arrays
from sitstand_cli.io.subject import load_subject
from sitstand_cli.io.subject_init import guess, guess_emg, guess_landmarks

runner = CliRunner()


def _invoke(*args: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return runner.invoke(app, list(args))


def test_inspect_init_edit_ingest(tmp_path: Path) -> None:
    """The acceptance path, exactly: inspect a real C3D, init a subject folder from it, fill in
    the two lines init could not guess, ingest."""
    source = shared_file("external/gaitalytics/1min_emg_static.c3d")

    # 1. inspect (--json for the test; the same data is printed as text without it)
    res = _invoke("inspect", str(source), "--json")
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)["files"][0]
    streams = {s["stream"]: s for s in info["streams"]}
    assert streams["markers"]["rate_hz"] == 100.0 and len(streams["markers"]["labels"]) == 56
    assert streams["markers"]["duration_s"] == pytest.approx(5.94)
    analog = streams["analogs"]
    assert analog["rate_hz"] == 1000.0 and len(analog["labels"]) == 24
    first = analog["labels"][0]
    assert (first["label"], first["unit"], first["description"]) == ("Force.Fx1", "N", "Motekforce Link Force Plate [1]")
    assert [p["type"] for p in info["platforms"]] == [2, 2]
    assert info["platforms"][0]["channels"][:3] == ["Force.Fx1", "Force.Fy1", "Force.Fz1"]
    text = _invoke("inspect", str(source))
    assert text.exit_code == 0 and "force platforms: 2" in text.stdout and "Voltage.12" in text.stdout

    # 2. init
    subj = tmp_path / "s01"
    res = _invoke("init", str(source), "--out", str(subj))
    assert res.exit_code == 0, res.output
    toml_text = (subj / "subject.toml").read_text(encoding="utf-8")
    assert (subj / source.name).read_bytes() == source.read_bytes()  # copied, unchanged
    assert "not guessed (edit subject.toml): body_mass_kg, TA," in " ".join(res.stdout.split())
    assert "# height_m: estimated from the markers: the shoulder markers (LSHO, RSHO)" in toml_text
    cfg = tomllib.loads(toml_text)
    assert 1.6 < cfg["subject"]["height_m"] < 2.0  # estimated (this file gives none)
    # CGM markers: the medial malleoli (LMED/RMED) and knees (LKNM/RKNM) join the lateral ones (joint centres)
    assert cfg["markers"]["ankle"] == ["LANK", "RANK", "LMED", "RMED"] and cfg["markers"]["posterior"] == ["LPSI", "RPSI"]
    assert cfg["markers"]["knee"] == ["LKNE", "RKNE", "LKNM", "RKNM"]
    assert cfg["force"] == {"foot": "platform:1+2"}  # both feet on their own plate; no seat plate
    assert "emg" not in cfg or cfg["emg"] == {}  # "Voltage.1" … name no muscle
    # ingest refuses the unedited file with one line naming the key
    res = _invoke("ingest", str(subj), "--out", str(tmp_path / "ds"))
    assert res.exit_code == 1 and "subject.body_mass_kg: missing" in res.output
    assert len(res.output.strip().splitlines()) == 1

    # 3. the minimal edit: the two required numbers
    edited = re.sub(r"(?m)^height_m = .*$", "height_m = 1.80",
                    toml_text.replace("# body_mass_kg = 70.0", "body_mass_kg = 84.0"))
    (subj / "subject.toml").write_text(edited, encoding="utf-8")

    # 4. ingest
    res = _invoke("ingest", str(subj), "--out", str(tmp_path / "ds"))
    assert res.exit_code == 0, res.output
    rec_dir = tmp_path / "ds" / "recordings" / source.stem
    force, meta = read_arrays(rec_dir / "force.parquet")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = C3DImporter().read(source, {})
    np.testing.assert_allclose(force["foot_Fz"], rec.platforms[0].force_n[:, 2] + rec.platforms[1].force_n[:, 2], rtol=1e-12)
    # quiet standing: the feet carry the body weight, upwards (about 84 kg here)
    assert np.median(force["foot_Fz"]) == pytest.approx(831.0, rel=0.02)
    assert meta["forward_method"] in ("toe-heel", "motion", "pelvis")
    markers, _ = read_arrays(rec_dir / "markers.parquet")
    assert "LANK_x" in markers
    manifest = load_manifest(tmp_path / "ds")
    assert manifest["subject"]["force_platforms"] == {"foot": [1, 2]}

    # init never overwrites silently; --force does
    res = _invoke("init", str(source), "--out", str(subj))
    assert res.exit_code == 1 and "already exists; not overwritten (use --force" in res.output
    assert (subj / "subject.toml").read_text(encoding="utf-8") == edited
    res = _invoke("init", str(source), "--out", str(subj), "--force")
    assert res.exit_code == 0 and (subj / "subject.toml").read_text(encoding="utf-8") == toml_text
    # inspect reads a subject folder too
    res = _invoke("inspect", str(subj), "--json")
    listed = json.loads(res.stdout)
    assert res.exit_code == 0 and [Path(f["file"]).name for f in listed["files"]] == [source.name]
    assert "subject.body_mass_kg: missing" in listed["subject_error"]  # the re-initialised file


def _sit_to_stand_like(tmp_path: Path) -> Path:
    """Gait.c3d rebuilt as a seated subject: feet (heel, toe) on plate 1 on the floor, the pelvis
    above plate 2 raised to 0.45 m (a seat), 300 N on the feet and 500 N on the seat."""
    import ezc3d

    c = ezc3d.c3d(str(shared_file("external/btk_testing/Gait.c3d")))
    params = c["parameters"]
    labels = params["POINT"]["LABELS"]["value"]
    pts = c["data"]["points"]
    pts[:3] = np.nan
    res = -np.ones((1, pts.shape[1], pts.shape[2]))
    pos = {"LHEE": (100, -100, 50), "RHEE": (100, 100, 50), "LTOE": (300, -100, 50), "RTOE": (300, 100, 50),
           "LASI": (600, -120, 900), "RASI": (600, 120, 900), "VSAC": (450, 0, 880)}
    for lab, xyz in pos.items():
        i = labels.index(lab)
        pts[:3, i, :] = np.array(xyz, float)[:, None]
        res[0, i, :] = 0
    c["data"]["points"] = pts
    c["data"]["meta_points"]["residuals"] = res
    an = c["data"]["analogs"]
    an[:] = 0
    an[0, 2] = 300.0  # plate axes here are the lab's (corners below): +z up
    an[0, 8] = 500.0
    c["data"]["analogs"] = an
    cal = np.zeros((6, 6, 2))
    cal[np.arange(6), np.arange(6), :] = 1.0
    params["FORCE_PLATFORM"]["CAL_MATRIX"]["value"] = cal

    def corners(x0, x1, y0, y1, z):
        return np.array([[x1, y1, z], [x0, y1, z], [x0, y0, z], [x1, y0, z]], float).T

    params["FORCE_PLATFORM"]["CORNERS"]["value"] = np.stack(
        [corners(0, 400, -250, 250, 0), corners(400, 800, -250, 250, 450)], axis=2)
    path = tmp_path / "sts_like.c3d"
    c.write(str(path))
    return path


def test_platforms_under_feet_and_seat_from_markers(tmp_path: Path) -> None:
    path = _sit_to_stand_like(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = C3DImporter().read(path, {})
    g = guess([rec])
    assert (g.foot_plates, g.seat_plates) == ([1], [2])
    res = _invoke("init", str(path), "--out", str(tmp_path / "subj"))
    assert res.exit_code == 0, res.output
    cfg = tomllib.loads((tmp_path / "subj" / "subject.toml").read_text(encoding="utf-8"))
    assert cfg["force"] == {"foot": "platform:1", "seat": "platform:2"}
    # the Gait.c3d EMG labels: right side mapped, left side listed
    assert cfg["emg"] == {"TA": "RTIB", "GAS": "RJUM", "SOL": "RSOL", "RF": "RREC", "VAS": "RVAS", "BFL": "RBIC"}
    # with mass and height the folder ingests, and the forces are those put on the plates
    text = (tmp_path / "subj" / "subject.toml").read_text(encoding="utf-8")
    text = text.replace("# body_mass_kg = 70.0", "body_mass_kg = 80.0").replace("# height_m = 1.70", "height_m = 1.75")
    (tmp_path / "subj" / "subject.toml").write_text(text, encoding="utf-8")
    subject = load_subject(tmp_path / "subj")
    assert subject.force_platforms == {"foot": (1,), "seat": (2,)}
    res = _invoke("ingest", str(tmp_path / "subj"), "--out", str(tmp_path / "ds"))
    assert res.exit_code == 0, res.output
    force, meta = read_arrays(tmp_path / "ds" / "recordings" / "sts_like" / "force.parquet")
    assert meta["forward_method"] == "toe-heel" and meta["forward_lab"] == [1.0, 0.0, 0.0]
    np.testing.assert_allclose(force["seat_Fz"], 500.0, rtol=1e-6)
    np.testing.assert_allclose(force["foot_Fz"], 300.0, rtol=1e-6)
    np.testing.assert_allclose(force["seat_lab_CoPz"], 0.45, rtol=1e-6)


def _rec(markers: list[str] = (), analogs: list[tuple[str, str]] = ()) -> Recording:
    t = np.arange(3) / 100.0
    rec = Recording(path=Path("x.c3d"))
    if markers:
        rec.markers = MarkerStream(100.0, t, np.zeros((3, len(markers), 3)), list(markers))
    if analogs:
        rec.analogs = Stream(1000.0, t, np.zeros((3, len(analogs))), [a for a, _ in analogs], [u for _, u in analogs])
    return rec


@pytest.mark.parametrize("labels, expected", [
    # Plug-in-Gait / Helen Hayes
    (["LANK", "RANK", "LKNE", "RKNE", "LASI", "RASI", "SACR", "LSHO", "RSHO", "C7"],
     {"ankle": ["LANK", "RANK"], "knee": ["LKNE", "RKNE"], "asis": ["LASI", "RASI"], "posterior": ["SACR"],
      "shoulder": ["LSHO", "RSHO"], "thorax": ["C7"]}),
    # OpenCap (augmented anatomical markers), with a Vicon-style subject prefix on one
    (["r_ankle_study", "L_ankle_study", "r_knee_study", "L_knee_study", "r.ASIS_study", "L.ASIS_study",
      "r.PSIS_study", "L.PSIS_study", "r_shoulder_study", "L_shoulder_study", "S1:C7_study", "RHJC_study", "LHJC_study",
      "r_mknee_study"],
     {"ankle": ["r_ankle_study", "L_ankle_study"], "knee": ["r_knee_study", "L_knee_study"],
      "trochanter": ["RHJC_study", "LHJC_study"], "asis": ["r.ASIS_study", "L.ASIS_study"],
      "posterior": ["r.PSIS_study", "L.PSIS_study"], "shoulder": ["r_shoulder_study", "L_shoulder_study"],
      "thorax": ["S1:C7_study"]}),
    # OpenCap's whole set: the video keypoints beside the augmented markers are not mixed in,
    # and the medial knee and ankle markers of both legs join the lateral ones (joint centres)
    (["Neck", "RShoulder", "LShoulder", "RHip", "LHip", "RKnee", "LKnee", "RAnkle", "LAnkle", "r.ASIS_study",
      "L.ASIS_study", "r.PSIS_study", "L.PSIS_study", "r_knee_study", "r_mknee_study", "r_ankle_study",
      "r_mankle_study", "L_knee_study", "L_mknee_study", "L_ankle_study", "L_mankle_study", "r_shoulder_study",
      "L_shoulder_study", "C7_study", "RHJC_study", "LHJC_study"],
     {"ankle": ["r_ankle_study", "L_ankle_study", "r_mankle_study", "L_mankle_study"],
      "knee": ["r_knee_study", "L_knee_study", "r_mknee_study", "L_mknee_study"],
      "trochanter": ["RHJC_study", "LHJC_study"], "asis": ["r.ASIS_study", "L.ASIS_study"],
      "posterior": ["r.PSIS_study", "L.PSIS_study"], "shoulder": ["r_shoulder_study", "L_shoulder_study"],
      "thorax": ["C7_study"]}),
    # Qualisys / ISB-style names
    (["L_FAL", "R_FAL", "L_FLE", "R_FLE", "L_IAS", "R_IAS", "L_IPS", "R_IPS", "L_FME"],
     {"ankle": ["L_FAL", "R_FAL"], "knee": ["L_FLE", "R_FLE"], "asis": ["L_IAS", "R_IAS"],
      "posterior": ["L_IPS", "R_IPS"]}),
])
def test_landmark_spellings(labels: list[str], expected: dict[str, list[str]]) -> None:
    assert guess_landmarks(_rec(markers=labels)) == expected


def test_emg_spellings() -> None:
    rec = _rec(analogs=[("EMG_TA_R", "V"), ("EMG_TA_L", "V"), ("R Soleus", "mV"), ("Right Rectus Femoris", "V"),
                        ("RVL", "V"), ("RVM", "V"), ("Gluteus maximus right", "V"), ("R_ES", "V"), ("Fz1", "N"),
                        ("Sensor 12", "V"), ("RF", "V"), ("R Semitendinosus", "V"), ("GMED_R", "V")])
    chosen, other, unmapped, side = guess_emg(rec)
    assert side == "R"
    # VL and VM both feed the vasti: kept under their own names (the muscle map averages them);
    # semitendinosus is the map's proxy of BFL, gluteus medius has no model counterpart
    assert chosen == {"TA": "EMG_TA_R", "SOL": "R Soleus", "RF": "Right Rectus Femoris", "VL": "RVL", "VM": "RVM",
                      "GMA": "Gluteus maximus right", "ES": "R_ES", "SEMITENDINOSUS": "R Semitendinosus",
                      "GMED": "GMED_R"}
    assert other == {"TA": "EMG_TA_L", "RF": "RF"}
    assert unmapped == ["Sensor 12"]  # Fz1 is in N: not an EMG channel


def test_emg_names_guessed_load_and_resolve(tmp_path: Path) -> None:
    """The [emg] that init writes loads, and the muscle map resolves its recorded names."""
    from sitstand_cli.io.muscle_map import resolve_model_map
    from sitstand_cli.io.subject_init import guess, render

    rec = _rec(analogs=[("RVL", "V"), ("RVM", "V"), ("R Semitendinosus", "V"), ("GMED_R", "V"), ("RTA", "V")])
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "a.c3d").write_bytes(b"")
    text = render("s", [("a.c3d", rec)], guess([rec]))
    text = text.replace("# body_mass_kg = 70.0", "body_mass_kg = 70.0").replace("# height_m = 1.70", "height_m = 1.7")
    (tmp_path / "s" / "subject.toml").write_text(text, encoding="utf-8")
    assert "# VAS: from VL, VM (below; the muscle map at ingest)" in text
    assert 'SEMITENDINOSUS = "R Semitendinosus"   # feeds BFL (a proxy: a synergist)' in text
    subject = load_subject(tmp_path / "s")
    mmap = resolve_model_map(list(subject.emg), subject.emg_model_map)
    assert mmap.feeds["VAS"] == ["VL", "VM"] and mmap.feeds["BFL"] == ["SEMITENDINOSUS"] and mmap.feeds["TA"] == ["TA"]
    assert mmap.mapping["GMED"] is None


def test_force_channels_named_by_site() -> None:
    from sitstand_cli.io.subject_init import guess_force_channels

    rec = _rec(analogs=[("Fx_seat", ""), ("Fz_seat", ""), ("Mx_seat", ""), ("Feet Fx", "V"), ("FEET_FZ", "V"),
                        ("Fz1", "N")])
    assert guess_force_channels(rec) == ({"seat_Fx": "Fx_seat", "seat_Fz": "Fz_seat", "foot_Fx": "Feet Fx",
                                          "foot_Fz": "FEET_FZ"},
                                         {"seat_Fx": "", "seat_Fz": "", "foot_Fx": "V", "foot_Fz": "V"})


def test_init_on_the_synthetic_subject_guesses_its_subject_file(tmp_path: Path) -> None:
    """sample_data/synth01's files given to init: every marker, EMG and force line of its
    hand-written subject.toml is guessed (force files paired by name); the mass is not, the height
    is estimated from the shoulder markers (within 3 % of synth's 1.74 m, said in a comment)."""
    from conftest import SAMPLE_DATA
    from sitstand_cli.signals.kinematics import DEFAULT_LANDMARK_MAP

    src = SAMPLE_DATA / "synth01"
    files = [src / n for n in ("sts01.c3d", "sts02.c3d", "sts01_force.csv", "sts02_force.csv")]
    res = _invoke("init", *map(str, files), "--out", str(tmp_path / "s"))
    assert res.exit_code == 0, res.output
    assert "not guessed (edit subject.toml): body_mass_kg then:" in " ".join(res.stdout.split())
    text = (tmp_path / "s" / "subject.toml").read_text(encoding="utf-8")
    assert "# height_m: estimated from the markers: the shoulder markers (LSHO, RSHO)" in text
    text = text.replace("# body_mass_kg = 70.0", "body_mass_kg = 72.0")
    (tmp_path / "s" / "subject.toml").write_text(text, encoding="utf-8")
    assert load_subject(tmp_path / "s").height_m == pytest.approx(1.74, rel=0.03)
    text = re.sub(r"(?m)^height_m = .*$", "height_m = 1.74", text)
    (tmp_path / "s" / "subject.toml").write_text(text, encoding="utf-8")
    ours, theirs = load_subject(tmp_path / "s"), load_subject(src)
    assert ours.emg == theirs.emg and ours.force == theirs.force
    assert {**DEFAULT_LANDMARK_MAP, **ours.markers} == {**DEFAULT_LANDMARK_MAP, **theirs.markers} | {
        "trochanter": ["LTRO", "RTRO"], "posterior": ["SACR"], "thorax": ["C7", "CLAV"]}
    assert [(r.name, r.file.name, r.force_file.name) for r in ours.recordings] == \
        [(r.name, r.file.name, r.force_file.name) for r in theirs.recordings]


SHARED_RECORDINGS = sorted(EXTERNAL.glob("*/*.c3d")) + sorted(EXTERNAL.glob("eurobench_pi_bench/*5sts*.csv")) \
    if EXTERNAL.is_dir() else []


@pytest.mark.skipif(not SHARED_RECORDINGS, reason="shared data not available: ../shared/data/external")
@pytest.mark.parametrize("path", SHARED_RECORDINGS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_init_writes_a_valid_subject_file_for_every_shared_recording(tmp_path: Path, path: Path) -> None:
    res = _invoke("init", str(path), "--out", str(tmp_path / "s"))
    assert res.exit_code == 0, res.output
    text = (tmp_path / "s" / "subject.toml").read_text(encoding="utf-8")
    tomllib.loads(text)
    text = text.replace("# body_mass_kg = 70.0", "body_mass_kg = 70.0").replace("# height_m = 1.70", "height_m = 1.7")
    (tmp_path / "s" / "subject.toml").write_text(text, encoding="utf-8")
    subject = load_subject(tmp_path / "s")
    assert [r.file.name for r in subject.recordings] == [path.name]


def test_labels_with_quotes_and_newlines_stay_valid_toml() -> None:
    from sitstand_cli.io.subject_init import Guess, render

    rec = _rec(markers=["LANK"])
    g = Guess(landmarks={"ankle": ['L"ANK\\', "R\nANK"]}, emg={"TA": 'T"A'}, emg_unmapped=["x\ny = 1"])
    cfg = tomllib.loads(render("s", [("a.c3d", rec)], g))
    assert cfg["markers"]["ankle"] == ['L"ANK\\', "R\nANK"] and cfg["emg"] == {"TA": 'T"A'} and "y" not in cfg


def test_bad_input_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for d in ("a", "b"):
        (tmp_path / d / "t.c3d").write_bytes(b"\x02\x50" + b"\x00" * 510)  # a header, no data
    (tmp_path / "notes.txt.bak").write_text("x", encoding="utf-8")
    (tmp_path / "empty").mkdir()
    (tmp_path / "afile").write_text("x", encoding="utf-8")
    cases = [
        (["init", str(tmp_path / "missing.c3d"), "--out", str(tmp_path / "s")], "missing.c3d: file not found"),
        (["init", str(tmp_path / "a" / "t.c3d"), str(tmp_path / "b" / "t.c3d"), "--out", str(tmp_path / "s")],
         "two files are called 't.c3d'"),
        (["init", str(tmp_path / "a" / "t.c3d"), "--out", str(tmp_path / "afile")], "afile: exists and is not a folder"),
        (["init", str(tmp_path / "a" / "t.c3d"), "--out", str(tmp_path / "s")], "t.c3d: "),
        (["inspect", str(tmp_path / "missing.c3d")], "missing.c3d: no such file or folder"),
        (["inspect", str(tmp_path / "empty")], "no file in the folder that an importer can read"),
        (["inspect", str(tmp_path / "a"), "--option", "x=1"], "--option is for a file"),
    ]
    for args, message in cases:
        res = _invoke(*args)
        assert res.exit_code == 1, (args, res.output)
        lines = [line for line in res.output.splitlines() if line.startswith("error:")]
        assert len(lines) == 1 and message in lines[0], (args, res.output)
    assert not (tmp_path / "s").exists()  # nothing half-written


def test_inspect_lists_model_outputs_apart_and_events(tmp_path: Path) -> None:
    from test_c3d_platforms import _with_model_outputs

    path = _with_model_outputs(tmp_path / "pig.c3d")
    res = _invoke("inspect", str(path))
    assert res.exit_code == 0, res.output
    assert "RASI (right ASIS), RKNE (right knee)" in res.stdout
    assert "angle (deg): LKneeAngles" in res.stdout and "power (W): LHipPower" in res.stdout
    assert "0.120 s  Seating4 (General)" in res.stdout and "0.350 s  Standing4 (General)" in res.stdout
    info = json.loads(_invoke("inspect", str(path), "--json").stdout)["files"][0]
    streams = {s["stream"]: s for s in info["streams"]}
    assert [x["label"] for x in streams["markers"]["labels"]] == ["RASI", "RKNE"]
    assert [(x["label"], x["kind"], x["unit"]) for x in streams["model_outputs"]["labels"]] == [
        ("LKneeAngles", "angle", "deg"), ("LHipPower", "power", "W")]
    assert [(e["label"], e["time_s"]) for e in info["events"]] == [("Seating4", pytest.approx(0.12)),
                                                                   ("Standing4", pytest.approx(0.35))]
