"""The markerless protocol (issue 20, protocol 1): an OpenCap session from ``init`` to the report.

A synthetic session in OpenCap's layout (``synth --layout opencap``: TRC of keypoints and
``*_study`` markers in m, y up; a GRF .mot of both feet; the IK .mot of the true angles;
sessionMetadata.yaml; no EMG, no seat sensor) goes through init → ingest → filter →
segment-phases → invdyn → report step by step; the shared OpenCap walk checks init's grouping on a
real session. Ground reaction columns, torques, the height from the markers, the empty recording,
the chair from the seated hip, the seat force's plausibility and the reference angles each have
their own test."""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.io.subject import load_subject
from sitstand_cli.io.subject_init import init_subject
from sitstand_cli.recording import MarkerStream

HEIGHT_M, MASS_KG = 1.62, 61.0


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> tuple[Path, dict]:
    """A synthetic OpenCap session (2 rises, facing 30° from lab x) and its truth."""
    from sitstand_cli.synth import make_opencap_session

    out = tmp_path_factory.mktemp("opencap") / "session"
    res = make_opencap_session(out, seed=3, repetitions=2, check_muscles=False, height_m=HEIGHT_M,
                               body_mass_kg=MASS_KG, sex="female", facing_deg=30.0)
    return out, res.summary


@pytest.fixture(scope="module")
def dataset(session, tmp_path_factory) -> tuple[Path, Path]:
    """init (nothing edited) → ingest → filter → segment-phases → invdyn → report."""
    from sitstand_cli.report import build_report
    from sitstand_cli.steps.filter import run_filter
    from sitstand_cli.steps.ingest import ingest_subject
    from sitstand_cli.steps.invdyn import InvdynParams, run_invdyn
    from sitstand_cli.steps.phases import run_segment_phases

    root = tmp_path_factory.mktemp("opencap_chain")
    subject, ds = root / "S", root / "ds"
    init_subject([session[0]], subject)
    with pytest.warns(SitstandWarning):
        ingest_subject(subject, ds)
        run_filter(ds)
        run_segment_phases(ds)  # --seat-off-source auto: no seat force, so the feet
        run_invdyn(ds, InvdynParams(per_repetition=True))  # as the chain does (no EMG: nothing tracked)
        build_report(ds, ds / "report" / "report.html", figure_workers=1)
    return subject, ds


def test_synth_opencap_layout_files(session) -> None:
    out, truth = session
    assert sorted(p.name for p in out.iterdir()) == ["GRF_sts01.mot", "sessionMetadata.yaml", "sts01.mot", "sts01.trc",
                                                     "synth_scaled.osim", "truth.json", "truth.npz"]
    head = (out / "sts01.trc").read_text(encoding="utf-8").splitlines()[:4]
    assert head[2].split("\t")[4] == "m" and "r.ASIS_study" in head[3] and "RKnee" in head[3]
    from sitstand_opensim import OpenSimImporter

    grf = OpenSimImporter().read(out / "GRF_sts01.mot")
    vz = grf.analogs.channel("ground_force_r_vz") + grf.analogs.channel("ground_force_l_vz")  # y up → z up
    npz = np.load(out / "truth.npz")
    expected = npz["sts01_force_foot_n"][:, 1] + npz["sts01_force_noise_n"][:, 3]
    np.testing.assert_allclose(vz, expected, atol=1e-5)
    ik = OpenSimImporter().read(out / "sts01.mot")
    theta = npz["sts01_marker_theta"][::2].astype(float)
    np.testing.assert_allclose(np.radians(ik.analogs.channel("knee_angle_r")), theta[:, 1], atol=1e-7)
    assert json.loads((out / "truth.json").read_text())["layout"] == "opencap"


def test_init_groups_the_session_into_one_trial(session, tmp_path: Path) -> None:
    res = init_subject([session[0]], tmp_path / "S")
    s = load_subject(tmp_path / "S")
    assert [(r.name, r.file.name, r.force_file.name, r.reference_angles.name, r.reference_model.name)
            for r in s.recordings] == [("sts01", "sts01.trc", "GRF_sts01.mot", "sts01.mot", "synth_scaled.osim")]
    assert (s.body_mass_kg, s.height_m, s.sex) == (MASS_KG, HEIGHT_M, "female")  # from sessionMetadata.yaml
    assert s.force_platforms == {"foot": (1, 2)} and s.force == {}
    assert s.markers["trochanter"] == ["RHJC_study", "LHJC_study"]
    assert set(res.not_guessed) <= set(MUSCLES)  # only the EMG (there is none): mass, height, markers, feet guessed
    assert "from sessionMetadata.yaml (mass_kg)" in res.text
    from sitstand_cli.io.describe import describe_path

    shown = [Path(f["file"]).name for f in describe_path(tmp_path / "S")["files"]]
    assert shown == ["sts01.trc", "GRF_sts01.mot", "sts01.mot"]  # inspect SUBJECT: the trial's three files


def test_chain_without_seat_sensor_finds_the_chair_and_the_reference(session, dataset) -> None:
    """The chair height from the seated hip matches synth's chair (scaled to the body, docs/synth.md)
    within 5 mm; the estimated seat force is plausible; the report shows our angles against the
    IK: knee (through the session's model, synth_scaled.osim) and ankle within 0.5° RMS, hip and
    lumbar off by synth's ±10° pelvis-frame constant with < 0.5° left once it is removed."""
    from sitstand_cli.io.store import load_manifest

    _, truth = session
    _, ds = dataset
    manifest = load_manifest(ds)
    phases = next(s for s in manifest["steps"] if s["step"] == "segment-phases")
    assert {v["source"] for v in phases["summary"]["seat_off_source"].values()} == {"foot"}
    inv = next(s for s in manifest["steps"] if s["step"] == "invdyn")["summary"]
    assert inv["chair_height_m"] == pytest.approx(truth["chair"]["height_m"], abs=0.005)
    assert inv["chair_height_source"].startswith("the seated hip")
    assert inv["seat_force_check"]["plausible"] and inv["seat_force_check"]["max_horizontal_share"] < 0.3
    summary = json.loads((ds / "report" / "summary.json").read_text(encoding="utf-8"))
    assert summary["report"]["sections"]["reference-angles"]
    joints = summary["reference_angles"]["joints"]
    assert joints["knee"]["rms_deg"] < 0.5 and joints["ankle"]["rms_deg"] < 0.5
    for joint, sign in (("hip", 1.0), ("lumbar", -1.0)):
        assert joints[joint]["mean_difference_deg"] == pytest.approx(sign * 10.0, abs=0.5)
        assert joints[joint]["centred_rms_deg"] < 0.5
    # the knee through the session's model (synth_scaled.osim, facing 30° like the subject): its
    # markers on the joint line give synth's θ2, the IK's knee_angle, to the IK file's 8 decimals
    assert joints["knee"]["columns"] == ["knee_theta_model"] and "model's markers" in joints["knee"]["conversion"]
    from sitstand_cli.io.store import read_table

    ref, meta = read_table(ds / "recordings/sts01/reference_angles.parquet")
    assert meta["reference_model"]["file"] == "synth_scaled.osim" and meta["reference_model"]["sides"] == ["R", "L"]
    np.testing.assert_allclose(ref["knee_theta_model"], np.radians(ref["knee_angle_r"]), atol=1e-7)
    html = (ds / "report" / "report.html").read_text(encoding="utf-8")
    assert "5b. Joint angles against the reference (OpenSim IK)" in html and "θ1 = 90° − ankle_angle" in html
    assert (ds / "report" / "figures" / "reference_angles.png").is_file()
    assert summary["invdyn"]["chair_height_m"] == inv["chair_height_m"]
    assert "Estimated seat force: its horizontal part is at most" in html and "plausible." in html


def _storage(path: Path, columns: list[str], rows: np.ndarray, in_degrees: str = "yes") -> Path:
    text = [path.name, "version=1", f"nRows={len(rows)}", f"nColumns={len(columns)}", f"inDegrees={in_degrees}",
            "endheader", "\t".join(columns)] + ["\t".join(f"{v:.6f}" for v in r) for r in rows]
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    return path


def test_grf_columns_are_plates_with_torques_in_newton_metres_turned_to_z_up(tmp_path: Path) -> None:
    """OpenCap's ground_force_[rl]_… and gait2354's ground_force_…/1_ground_force_…: one plate per
    side, force, point and torque rotated y-up → z-up ((x, y, z) → (x, −z, y)), torques in N·m."""
    from sitstand_cli.io.describe import describe_file
    from sitstand_opensim import OpenSimImporter

    t = np.arange(5) / 100.0
    cols = ["time"]
    data = [t]
    for side, (fy, px) in (("r", (400.0, 0.1)), ("l", (200.0, 0.4))):
        cols += [f"ground_force_{side}_v{a}" for a in "xyz"] + [f"ground_force_{side}_p{a}" for a in "xyz"] \
            + [f"ground_torque_{side}_{a}" for a in "xyz"]
        data += [np.full(5, 10.0), np.full(5, fy), np.full(5, 3.0), np.full(5, px), np.zeros(5), np.full(5, 0.2),
                 np.full(5, 1.0), np.full(5, 2.0), np.full(5, 5.0)]
    path = _storage(tmp_path / "grf.mot", cols, np.column_stack(data))
    rec = OpenSimImporter().read(path)
    a = rec.analogs
    assert a.units[a.labels.index("ground_torque_r_x")] == "N·m"
    np.testing.assert_allclose(a.channel("ground_torque_r_y"), -5.0)  # −z of the file
    np.testing.assert_allclose(a.channel("ground_torque_r_z"), 2.0)   # y of the file: vertical
    assert [p.number for p in rec.platforms] == [1, 2]
    right = rec.platforms[0]
    np.testing.assert_allclose(right.force_n[0], [10.0, -3.0, 400.0])
    np.testing.assert_allclose(right.cop_m[0], [0.1, -0.2, 0.0])
    np.testing.assert_allclose(right.free_moment_nm, 2.0)
    np.testing.assert_allclose(right.normal, [0.0, 0.0, 1.0], atol=1e-12)
    units = {lab["label"]: lab["unit"] for s in describe_file(path)["streams"] for lab in s["labels"]}
    assert {units[f"ground_torque_{s}_{x}"] for s in "rl" for x in "xyz"} == {"N·m"}

    gait = _storage(tmp_path / "g.mot", ["time", "ground_force_vx", "ground_force_vy", "ground_force_vz",
                                         "ground_force_px", "ground_force_py", "ground_force_pz",
                                         "1_ground_force_vx", "1_ground_force_vy", "1_ground_force_vz",
                                         "1_ground_force_px", "1_ground_force_py", "1_ground_force_pz",
                                         "ground_torque_x", "ground_torque_y", "ground_torque_z",
                                         "1_ground_torque_x", "1_ground_torque_y", "1_ground_torque_z"],
                    np.column_stack([t] + [np.full(5, v) for v in (1, 700, 2, .3, 0, .1, 0, 5, 0, .9, 0, .1,
                                                                   0, 4, 0, 0, 6, 0)]))
    g = OpenSimImporter().read(gait)
    assert [p.channels[:1] for p in g.platforms] == [["ground_force_vx"], ["1_ground_force_vx"]]
    np.testing.assert_allclose(g.platforms[0].force_n[0], [1.0, -2.0, 700.0])
    assert np.isnan(g.platforms[1].cop_m).all()  # 5 N: below the 10 N of a defined point
    np.testing.assert_allclose(g.platforms[0].free_moment_nm, 4.0)


def test_feet_from_a_grf_mot_sum_both_sides_with_the_cop_force_weighted(session, dataset) -> None:
    from sitstand_cli.io.store import read_arrays
    from sitstand_opensim import OpenSimImporter

    out, _ = session
    _, ds = dataset
    cols, meta = read_arrays(ds / "recordings" / "sts01" / "force.parquet")
    rec = OpenSimImporter().read(out / "GRF_sts01.mot")
    r, l = rec.platforms
    np.testing.assert_allclose(cols["foot_Fz"], r.force_n[:, 2] + l.force_n[:, 2], rtol=1e-12)
    w = np.stack([r.force_n[:, 2], l.force_n[:, 2]])
    cop = (w[0, :, None] * r.cop_m + w[1, :, None] * l.cop_m) / w.sum(axis=0)[:, None]
    np.testing.assert_allclose(cols["foot_lab_CoPx"], cop[:, 0], rtol=1e-9)
    # forward from the markers: the subject faces 30° from lab x
    np.testing.assert_allclose(meta["forward_lab"][:2], [math.cos(math.radians(30)), math.sin(math.radians(30))],
                               atol=0.02)
    fwd = np.array(meta["forward_lab"])
    np.testing.assert_allclose(cols["foot_Fx"], (r.force_n + l.force_n) @ fwd, rtol=1e-9, atol=1e-9)


def _standing_markers(height_m: float, head: bool) -> MarkerStream:
    """Sit (shoulders 0.55 H) then stand (0.818 H); feet 0.02–0.05 m above a floor at z = 0.3."""
    T = 200
    stand = np.arange(T) >= 100
    shoulder = 0.3 + np.where(stand, 0.818, 0.55) * height_m
    labels = ["RHEE", "LTOE", "r_shoulder_study", "L_shoulder_study"] + (["Top.Head"] if head else [])
    x = np.zeros((T, len(labels), 3))
    x[:, 0, 2], x[:, 1, 2] = 0.3 + 0.05, 0.3
    x[:, 2, 2] = x[:, 3, 2] = shoulder
    if head:
        x[:, 4, 2] = 0.3 + np.where(stand, 1.0, 0.7) * height_m
    x[10:20, 2] = np.nan  # a gap in one shoulder
    return MarkerStream(100.0, np.arange(T) / 100.0, x, labels)


def test_height_from_the_markers() -> None:
    from sitstand_cli.io.session import SHOULDER_HEIGHT_FRACTION, estimate_height

    est = estimate_height(_standing_markers(1.7, head=False))
    assert SHOULDER_HEIGHT_FRACTION == 0.818 and est.height_m == pytest.approx(1.7, abs=1e-3)
    assert "the shoulder markers (r_shoulder_study, L_shoulder_study)" in est.how and "0.818" in est.how
    est = estimate_height(_standing_markers(1.55, head=True))
    assert est.height_m == pytest.approx(1.55, abs=1e-3) and "head-top marker (Top.Head)" in est.how
    no_feet = _standing_markers(1.7, head=False)
    assert estimate_height(MarkerStream(100.0, no_feet.time_s, no_feet.positions_m[:, 2:], no_feet.labels[2:])) is None


def test_init_writes_the_estimated_height_with_a_note(session, tmp_path: Path) -> None:
    """Without sessionMetadata.yaml, the height comes from the synthetic markers, within the ±5 %
    the subject file states (synth's female body, de Leva's lengths, has its shoulders at 0.80 H,
    not Winter's 0.818 H: 1.547 m for 1.62 m; its male body of sample_data 1.721 m for 1.74 m)."""
    out, _ = session
    files = [out / n for n in ("sts01.trc", "GRF_sts01.mot", "sts01.mot")]
    res = init_subject(files, tmp_path / "S")
    cfg = tomllib.loads(res.text)
    assert cfg["subject"]["height_m"] == pytest.approx(HEIGHT_M, rel=0.05)
    assert "# height_m: estimated from the markers: the shoulder markers" in res.text
    assert "ESTIMATED from the markers (note above): check it" in res.text
    assert "body_mass_kg" in res.not_guessed and "height_m" not in res.not_guessed


def test_a_recording_without_streams_is_an_error_naming_it(session, tmp_path: Path) -> None:
    """An IK file listed as a recording (what init did before): ingest refuses it by name instead
    of 'ingested 2 recording(s)' with one empty."""
    from sitstand_cli.steps.ingest import ingest_subject

    out, _ = session
    subj = tmp_path / "S"
    subj.mkdir()
    for n in ("sts01.trc", "sts01.mot"):
        shutil.copy(out / n, subj / n)
    (subj / "subject.toml").write_text(
        'format = 1\n[subject]\nid = "x"\nbody_mass_kg = 61.0\nheight_m = 1.62\n'
        '[[recording]]\nfile = "sts01.trc"\n[[recording]]\nname = "ik"\nfile = "sts01.mot"\n', encoding="utf-8")
    with pytest.raises(SitstandError, match=r"sts01\.mot: recording 'ik' \(role 'sts'\) yields no stream: its file "
                                            r"has no markers, no EMG is mapped in \[emg\], no force in \[force\]"), \
            pytest.warns(SitstandWarning, match="marker samples missing"):  # the TRC's gaps, read first
        ingest_subject(subj, tmp_path / "ds")
    assert not (tmp_path / "ds" / "recordings").exists()


def test_seat_force_plausibility() -> None:
    from sitstand_cli.dynamics.invdyn import SEAT_HORIZONTAL_SHARE_MAX, seat_force_plausibility

    weight = 700.0
    fz = np.array([500.0, 400.0, 300.0, 50.0, 0.0])
    ok = seat_force_plausibility(np.column_stack([0.2 * fz, fz]), weight)
    assert ok["plausible"] and ok["samples"] == 3 and ok["max_horizontal_share"] == pytest.approx(0.2)
    bad = np.column_stack([[-100.0, -381.0, -20.0, -45.0, 0.0], fz])  # the 50 N sample is below 10 % BW
    check = seat_force_plausibility(bad, weight)
    assert not check["plausible"] and check["at_index"] == 1
    assert check["max_horizontal_share"] == pytest.approx(381.0 / 400.0)
    assert check["max_horizontal_share"] > SEAT_HORIZONTAL_SHARE_MAX


def test_implausible_estimated_seat_force_warns() -> None:
    from sitstand_cli.model.segments import table1
    from sitstand_cli.steps.invdyn import _check_estimated_seat

    seat = np.zeros((2, 3, 2))
    seat[..., 1] = 400.0
    seat[:, 1, 0] = -381.0
    bucket: list[str] = []
    with pytest.warns(SitstandWarning, match=r"estimated seat force is implausible: its horizontal part is 0\.95 of "
                                             r"its vertical part at window time 0\.500 s \(F_x = -381 N"):
        _check_estimated_seat(seat, {"body_mass_kg": 70.0}, table1(), np.array([0.0, 0.5, 1.0]), bucket)
    assert len(bucket) == 1 and "chair_height_m" in bucket[0]


def test_chair_height_from_the_seated_hip_is_the_chair_models() -> None:
    """On SPEC §6's chair model itself: a seated posture on a chair of height H, its force
    k_z (H − z_hip): the hip height plus F_z / k_z gives H back."""
    from sitstand_cli.dynamics.invdyn import seated_chair_height
    from sitstand_cli.model import skeleton as sk
    from sitstand_cli.model.segments import table1

    seg = table1()
    theta = np.tile(np.radians([90.0, 95.0, -95.0, -5.0]), (1, 50, 1))
    chair = sk.ChairParams(height_m=0.50)
    z = sk.joint_positions(theta[0], seg)[:, sk.HIP, 1]
    seat = np.zeros((1, 50, 2))
    seat[0, :, 1] = chair.k_z_n_per_m * (chair.height_m - z)
    t = np.linspace(0.0, 2.0, 50)
    height, n = seated_chair_height(t, theta, seat, seg, seat_off_s=1.0)
    assert height == pytest.approx(0.50, abs=1e-9) and n == int((t <= 0.5).sum())
    assert math.isnan(seated_chair_height(t, theta * np.nan, seat, seg, 1.0)[0])
    # per repetition (cycles): a clip without a seat-off (NaN, already rising) gives no seated sample,
    # even when its early samples would stand ≥ 0.5 s before a window-wide seat-off; here its hip is
    # 0.2 m higher (rising), which would move the median if it were counted
    rising = theta.copy()
    rising[0, :, 1] = np.radians(60.0)
    two_t, two_f = np.concatenate([theta, rising]), np.concatenate([seat, seat])
    height2, n2 = seated_chair_height(t, two_t, two_f, seg, np.array([1.0, np.nan]))
    assert height2 == pytest.approx(0.50, abs=1e-9) and n2 == n
    assert seated_chair_height(t, two_t, two_f, seg, 1.0)[1] == 2 * n  # one seat-off for all: both counted
    assert seated_chair_height(t, two_t, two_f, seg, np.array([np.nan, np.nan])) == (pytest.approx(math.nan, nan_ok=True), 0)


def test_reference_conventions() -> None:
    """gait2354's knee (flexion negative) and a LaiArnold knee (positive) give the same θ2."""
    from sitstand_cli.signals.reference import compare, knee_sign, reference_theta

    knee = np.linspace(0.0, 60.0, 11)
    units = {c: "deg" for c in ("knee_angle_r", "hip_flexion_r", "ankle_angle_r", "lumbar_extension")}
    pos = reference_theta({"knee_angle_r": knee, "hip_flexion_r": knee, "ankle_angle_r": knee - 10.0,
                           "lumbar_extension": -knee}, units)
    neg = reference_theta({"knee_angle_r": -knee}, units)
    np.testing.assert_allclose(pos["knee"]["theta"], np.radians(knee))
    np.testing.assert_allclose(neg["knee"]["theta"], np.radians(knee))
    assert knee_sign(np.radians(-knee)) == -1.0 and "flexion negative" in neg["knee"]["conversion"]
    np.testing.assert_allclose(pos["hip"]["theta"], -np.radians(knee))
    np.testing.assert_allclose(pos["ankle"]["theta"], np.radians(90.0 - (knee - 10.0)))
    np.testing.assert_allclose(pos["lumbar"]["theta"], -np.radians(knee))
    both = reference_theta({"knee_angle_r": knee, "knee_angle_l": knee + 2.0}, units)
    np.testing.assert_allclose(both["knee"]["theta"], np.radians(knee + 1.0))  # sides averaged
    c = compare(np.radians([1.0, 2.0, 3.0, np.nan]), np.radians([0.0, 0.0, 0.0, 1.0]))
    assert c["samples"] == 3 and c["mean_difference_deg"] == pytest.approx(2.0)
    assert c["rms_deg"] == pytest.approx(math.sqrt(14 / 3)) and c["centred_rms_deg"] == pytest.approx(math.sqrt(2 / 3))


def test_session_metadata_flat_lines(tmp_path: Path) -> None:
    from sitstand_cli.io.session import read_session_metadata

    path = tmp_path / "sessionMetadata.yaml"
    path.write_text("checkerBoard:\n  mass_kg: 1\ngender_mf: f\nheight_m: 1.5\nmass_kg: '48.5'  # kg\n"
                    "subjectID: p1\n", encoding="utf-8")
    m = read_session_metadata(path)
    assert (m.body_mass_kg, m.height_m, m.sex, m.subject_id) == (48.5, 1.5, "female", "p1")
    path.write_text("mass_kg: heavy\n", encoding="utf-8")
    with pytest.raises(SitstandError, match=r"sessionMetadata\.yaml: mass_kg: expected a number, found 'heavy'"):
        read_session_metadata(path)


def test_shared_opencap_walk_is_one_trial(tmp_path: Path) -> None:
    """The real OpenCap session (walk.trc, walk_ik.mot, sessionMetadata.yaml): one recording with
    its reference angles, mass, height and sex from the metadata; ingest stores the reference."""
    from sitstand_cli.io.store import read_arrays
    from sitstand_cli.steps.ingest import ingest_subject

    folder = shared_file("external/opencap_walk/walk.trc").parent
    res = init_subject([folder], tmp_path / "S")
    s = load_subject(tmp_path / "S")
    assert [(r.name, r.force_file, r.reference_angles.name) for r in s.recordings] == [("walk", None, "walk_ik.mot")]
    assert (s.body_mass_kg, s.height_m, s.sex) == (83.0, 1.86, "male")
    assert "LICENSE.md" not in res.copied and "sessionMetadata.yaml" in res.copied
    result = ingest_subject(tmp_path / "S", tmp_path / "ds")
    assert result.recordings == ["walk"]
    cols, meta = read_arrays(tmp_path / "ds" / "recordings" / "walk" / "reference_angles.parquet")
    assert meta["units"]["knee_angle_r"] == "deg" and cols["knee_angle_r"].size == 222


def test_shared_walk_height_estimate_without_metadata() -> None:
    """Measured: the shoulders give 1.885 m for OpenCap's stated 1.86 m (+1.4 %); gait2354's head
    top 1.766 m (its subject: 1.8 m)."""
    from sitstand_cli.io.session import estimate_height
    from sitstand_opensim import OpenSimImporter

    walk = OpenSimImporter().read(shared_file("external/opencap_walk/walk.trc"))
    assert estimate_height(walk.markers).height_m == pytest.approx(1.86, rel=0.03)
    gait = OpenSimImporter().read(shared_file("external/opensim_gait2354/subject01_walk1.trc"))
    assert estimate_height(gait.markers).height_m == pytest.approx(1.8, rel=0.03)


def test_synth_layout_option_is_checked(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from sitstand_cli.cli import app

    res = CliRunner().invoke(app, ["synth", "--layout", "vicon", "--out", str(tmp_path / "s")])
    assert res.exit_code == 1 and "invalid value 'vicon' for --layout: expected 'lab', 'opencap', 'trials', 'emg-only' or 'chair'" in res.output
    assert not (tmp_path / "s").exists()


def test_init_pairs_the_sessions_only_grf_and_ik_files_and_lists_the_rest(session, tmp_path: Path) -> None:
    """Names that say nothing: the session's only GRF file and only IK file go with its only
    trial (said in the comments); with two trials they cannot, and are listed, not recordings."""
    out, _ = session
    src = tmp_path / "src"
    src.mkdir()
    for old, new in (("sts01.trc", "trial.trc"), ("GRF_sts01.mot", "forces.mot"), ("sts01.mot", "kinematics.mot"),
                     ("sessionMetadata.yaml", "sessionMetadata.yaml")):
        shutil.copy(out / old, src / new)
    res = init_subject([src], tmp_path / "S")
    s = load_subject(tmp_path / "S")
    assert [(r.file.name, r.force_file.name, r.reference_angles.name) for r in s.recordings] == \
        [("trial.trc", "forces.mot", "kinematics.mot")]
    assert "# the session's only ground-reaction file with its only recording: check" in res.text
    (src / "notes.txt").write_text("recorded on Tuesday\n", encoding="utf-8")  # a folder's non-recording file
    res = init_subject([src], tmp_path / "S1")
    assert "# notes.txt: left out: " in res.text and "notes.txt" not in res.copied
    with pytest.raises(SitstandError, match="notes.txt"):  # given by name it is an error, as before
        init_subject([src / "notes.txt", src / "trial.trc"], tmp_path / "S1b")
    (src / "notes.txt").unlink()
    shutil.copy(out / "sts01.trc", src / "other.trc")
    res = init_subject([src], tmp_path / "S2")
    s = load_subject(tmp_path / "S2")
    assert [(r.file.name, r.force_file, r.reference_angles) for r in s.recordings] == \
        [("other.trc", None, None), ("trial.trc", None, None)]
    assert "# forces.mot: a ground-reaction file that goes with none of the recordings" in res.text
    assert "# kinematics.mot: an IK file (reference angles) that goes with none of the recordings" in res.text


def test_reference_angles_must_stay_inside_the_subject_folder(session, tmp_path: Path) -> None:
    out, _ = session
    subj = tmp_path / "S"
    subj.mkdir()
    shutil.copy(out / "sts01.trc", subj / "sts01.trc")
    (subj / "subject.toml").write_text(
        'format = 1\n[subject]\nid = "x"\nbody_mass_kg = 61.0\nheight_m = 1.62\n'
        '[[recording]]\nfile = "sts01.trc"\nreference_angles = "../sts01.mot"\n', encoding="utf-8")
    with pytest.raises(SitstandError, match=r"recording\[1\]\.reference_angles: '\.\./sts01\.mot' leaves the subject folder"):
        load_subject(subj)


def test_grf_force_at_the_origin_with_its_torque_gives_the_cop(tmp_path: Path) -> None:
    """point = 0 and the torque about the ground origin: CoP x = −M_y/F_z, y = M_x/F_z (z up),
    free moment M_z − (x F_y − y F_x); checked against a force placed at a known point."""
    from sitstand_opensim import OpenSimImporter

    t = np.arange(4) / 100.0
    f = np.array([30.0, -12.0, 600.0])  # z-up: forward, left, up
    cop, tz = np.array([0.25, -0.08, 0.0]), 1.5
    m = np.cross(cop, f) + np.array([0.0, 0.0, tz])
    file_f, file_m = np.array([f[0], f[2], -f[1]]), np.array([m[0], m[2], -m[1]])  # back to y up
    cols = ["time"] + [f"ground_force_v{a}" for a in "xyz"] + [f"ground_force_p{a}" for a in "xyz"] \
        + [f"ground_torque_{a}" for a in "xyz"]
    rows = np.column_stack([t] + [np.full(4, v) for v in (*file_f, 0.0, 0.0, 0.0, *file_m)])
    plate = OpenSimImporter().read(_storage(tmp_path / "o.mot", cols, rows)).platforms[0]
    np.testing.assert_allclose(plate.force_n[0], f, rtol=1e-9)
    np.testing.assert_allclose(plate.cop_m[0], cop, atol=1e-6)
    np.testing.assert_allclose(plate.free_moment_nm, tz, atol=1e-5)


def test_simulate_takes_the_chair_invdyn_found(dataset) -> None:
    from sitstand_cli.io.store import load_manifest
    from sitstand_cli.steps.simulate import SimulateParams, _chair_height

    _, ds = dataset
    manifest = load_manifest(ds)
    found = next(s for s in manifest["steps"] if s["step"] == "invdyn")["summary"]["chair_height_m"]
    assert _chair_height(SimulateParams(), manifest) == found != 0.555
    assert _chair_height(SimulateParams(chair_height_m=0.48), manifest) == 0.48
    assert _chair_height(SimulateParams(), manifest | {"subject": {"chair_height_m": 0.5}}) == 0.5
    assert _chair_height(SimulateParams(), {"subject": {}, "steps": []}) == 0.555


def test_init_pairs_each_trial_with_its_grf_file(session, tmp_path: Path) -> None:
    out, _ = session
    src = tmp_path / "src"
    src.mkdir()
    for trial in ("rise1", "rise2"):
        shutil.copy(out / "sts01.trc", src / f"{trial}.trc")
        shutil.copy(out / "GRF_sts01.mot", src / f"GRF_{trial}.mot")
        shutil.copy(out / "sts01.mot", src / f"{trial}_ik.mot")
    shutil.copy(out / "sessionMetadata.yaml", src / "sessionMetadata.yaml")
    init_subject([src], tmp_path / "S")
    s = load_subject(tmp_path / "S")
    assert [(r.name, r.force_file.name, r.reference_angles.name) for r in s.recordings] == \
        [("rise1", "GRF_rise1.mot", "rise1_ik.mot"), ("rise2", "GRF_rise2.mot", "rise2_ik.mot")]
    assert s.force_platforms == {"foot": (1, 2)}


def test_chair_height_without_seated_samples_is_scaled_to_the_body() -> None:
    """Clips that start already rising hold no seated sample: the chair is SPEC §6's 0.555 m in
    proportion to the body's height (a child's chair), said in a warning; without a height, 0.555 m."""
    from sitstand_cli.model.segments import table1
    from sitstand_cli.steps.invdyn import CHAIR_REFERENCE_HEIGHT_M, _chair_height

    t = np.linspace(0.0, 1.2, 25)
    theta = np.tile(np.radians([90.0, 60.0, -60.0, 0.0]), (2, 25, 1))
    seat = np.zeros((2, 25, 2))
    no_seat_off = np.array([np.nan, np.nan])
    bucket: list[str] = []
    with pytest.warns(SitstandWarning, match=r"no seated samples in the windows: the chair is 0\.383 m above the ankle"):
        h, how = _chair_height({"steps": []}, t, theta, seat, table1(), {"height_m": 1.2}, bucket, no_seat_off)
    assert h == pytest.approx(0.555 * 1.2 / CHAIR_REFERENCE_HEIGHT_M, rel=1e-12) and how.startswith("SPEC §6 default scaled")
    with pytest.warns(SitstandWarning, match=r"SPEC §6's 0\.555 m \(give chair_height_m\)"):
        assert _chair_height({"steps": []}, t, theta, seat, table1(), {}, bucket, no_seat_off)[0] == 0.555
