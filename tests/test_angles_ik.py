"""Joint angles from real markers against the lab's own OpenSim inverse kinematics (issue 20,
item 3): the OpenCap walking session through the product path (init → ingest → filter →
segment-phases, whose whole-recording kinematics are phases/<rec>/kinematics.parquet), and
OpenSim's gait2354 example through the kinematics with a stated map. The mapping of our θ to
OpenSim's coordinates and the numbers: docs/filtering_and_phases.md §2.2 (and
scripts/angles_vs_ik.py, which prints every map and method)."""

from __future__ import annotations

import sys
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import PROJECT_ROOT, shared_file
from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandWarning
from sitstand_cli.io.store import read_arrays, read_table
from sitstand_cli.signals.kinematics import sagittal_kinematics

sys.path.insert(0, str(PROJECT_ROOT / "scripts"))
import angles_vs_ik as ref  # noqa: E402  (the measurement script: IK reader, mapping, comparison)

runner = CliRunner()


def _opencap_cli(tmp_path: Path) -> tuple[dict[str, np.ndarray], dict, dict]:
    trc = shared_file("external/opencap_walk/walk.trc")
    subj, ds = tmp_path / "subject", tmp_path / "dataset"
    assert runner.invoke(app, ["init", str(trc), "--out", str(subj)]).exit_code == 0
    toml = subj / "subject.toml"
    text = toml.read_text(encoding="utf-8")
    # the only edits: mass and height (sessionMetadata.yaml: 83 kg, 1.86 m)
    text = text.replace("# body_mass_kg = 70.0", "body_mass_kg = 83.0 #").replace("# height_m = 1.70", "height_m = 1.86 #")
    toml.write_text(text, encoding="utf-8")
    assert 'knee = ["r_knee_study", "L_knee_study", "r_mknee_study", "L_mknee_study"]' in text
    for args in (["ingest", str(subj), "--out", str(ds)], ["filter", str(ds)]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["segment-phases", str(ds)])
    # walking has no seat-off: the step fails for the chain, and has written the angles
    assert res.exit_code == 1
    assert "the whole recordings' kinematics were written: phases/walk/kinematics.parquet" in res.output
    assert "no quiet standing found" in res.output  # walking: no quiet standing, said so
    assert "per-segment angles, not the chain fit" in res.output
    kin, meta = read_arrays(ds / "phases/walk/kinematics.parquet")
    return kin, meta, tomllib.loads(text)["markers"]


def test_opencap_walk_knee_within_3_degrees_through_the_cli(tmp_path):
    """Knee against walk_ik.mot (mean of the two legs: init maps both, the kinematics average
    each leg's angles), the acceptance's figure: the IK's pose put on the session's scaled model
    (tests/data, its legs) and θ2 taken from the model's own markers with init's map — the
    reference in our definition (docs §2.2): RMS < 3° with the offset kept (measured 2.79°,
    offset −0.27°). Against the coordinate knee_angle itself: 3.7° (offset +2.4°: right leg
    +4.5°, left +0.3°, which the model's marker placement explains: +4.1°, +1.3°), 2.8° without
    it. Hip, ankle (with the foot's pitch from the heel and toe markers) and lumbar are reported
    with bounds measured here."""
    kin, meta, lmap = _opencap_cli(tmp_path)
    assert meta["angles"] == "segment, per side" and meta["forward_method"] == "motion"
    ik = ref.read_mot(shared_file("external/opencap_walk/walk_ik.mot"))
    theta = np.column_stack([kin[f"theta_{k}"] for k in range(1, 5)])
    assert np.isfinite(theta).all()
    _, pos, labels = ref.read_markers(shared_file("external/opencap_walk/walk.trc"))
    pitch = ref.foot_pitch(pos, labels, ["r_toe_study", "L_toe_study"], ["r_calc_study", "L_calc_study"],
                           np.array(meta["forward_lab"]))
    r = ref.compare(kin["time"], ref.ours_as_opensim(theta, pitch), ik, ref.reference(ik, "both", 1.0))
    rms, rms_off, off = r["knee"]
    assert rms_off < 3.0, r            # measured 2.8°
    assert 1.5 < off < 3.5, r          # measured +2.4°
    assert rms < 4.2, r                # measured 3.7° (offset kept)
    ours = ref.ours_as_opensim(theta, pitch)["knee"]
    model_ref = ref.model_reference(ik, ref.reference(ik, "both", 1.0), "both", lmap, np.array(meta["forward_lab"]))
    rms_m, rms_off_m, off_m = ref.compare_deg(kin["time"], ours, ik["time"].to_numpy(), model_ref["knee"], ref.EDGE_S)
    assert rms_m < 3.0, (rms_m, rms_off_m, off_m)   # measured 2.79° (the acceptance's bar)
    assert abs(off_m) < 1.0 and rms_off_m < 3.0     # measured −0.27°, 2.77°
    assert r["hip"][1] < 3.5 and -14.0 < r["hip"][2] < -8.0, r      # measured 2.8°, −11.1° (our pelvis line)
    assert r["ankle"][1] < 3.0 and 6.0 < r["ankle"][2] < 11.0, r    # measured 2.2°, +8.4°
    assert r["lumbar"][1] < 3.0, r                                  # measured 2.3° (offset −11.6°)


def test_opencap_session_with_its_model_through_init_and_ingest(tmp_path):
    """The whole product path with the session's files: init given the TRC, the IK, the
    session metadata and the IK's model (the scaled legs, tests/data) writes reference_angles
    and reference_model for the trial, editing nothing; ingest stores the knee of the model's
    markers at the IK pose beside the IK's columns; against the step's θ2: RMS 2.79° (< 3°, the
    acceptance's bar), offset −0.27°."""
    from sitstand_cli.signals.reference import MODEL_KNEE_COLUMN, compare_deg, reference_theta

    folder = shared_file("external/opencap_walk/walk.trc").parent
    subj, ds = tmp_path / "subject", tmp_path / "dataset"
    files = [folder / "walk.trc", folder / "walk_ik.mot", folder / "sessionMetadata.yaml", ref.OPENCAP_MODEL]
    res = runner.invoke(app, ["init", *map(str, files), "--out", str(subj)])
    assert res.exit_code == 0, res.output
    text = (subj / "subject.toml").read_text(encoding="utf-8")
    assert 'reference_angles = "walk_ik.mot"' in text and f'reference_model = "{ref.OPENCAP_MODEL.name}"' in text
    for args in (["ingest", str(subj), "--out", str(ds)], ["filter", str(ds)]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["segment-phases", str(ds)]).exit_code == 1   # walking: no seat-off
    frame, meta = read_table(ds / "recordings/walk/reference_angles.parquet")
    assert meta["reference_model"]["file"] == ref.OPENCAP_MODEL.name and meta["reference_model"]["sides"] == ["R", "L"]
    assert meta["units"][MODEL_KNEE_COLUMN] == "rad"
    conv = reference_theta({c: frame[c].to_numpy(float) for c in frame.columns if c != "time"}, meta["units"])
    assert conv["knee"]["columns"] == [MODEL_KNEE_COLUMN]
    kin, _ = read_arrays(ds / "phases/walk/kinematics.parquet")
    rms, rms_off, off = compare_deg(kin["time"], np.degrees(kin["theta_2"]), frame["time"].to_numpy(float),
                                    np.degrees(conv["knee"]["theta"]), ref.EDGE_S)
    assert rms < 3.0 and abs(off) < 1.0, (rms, rms_off, off)   # measured 2.79°, −0.27°


def _gait2354(method: str) -> dict[str, tuple]:
    trc = shared_file("external/opensim_gait2354/subject01_walk1.trc")
    ik = ref.read_mot(shared_file("external/opensim_gait2354/subject01_walk1_ik.mot"))
    t, pos, labels = ref.read_markers(trc)
    lmap, side = ref.gait2354_maps()["shank-upper knee, heel ankle"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SitstandWarning)
        k = sagittal_kinematics(t, pos, labels, landmark_map=lmap, angles=method)
    pitch = ref.foot_pitch(pos, labels, ["R.Toe.Tip", "L.Toe.Tip"], ["R.Heel", "L.Heel"], k.forward)
    return ref.compare(t, ref.ours_as_opensim(k.theta, pitch), ik, ref.reference(ik, side, -1.0)), k.angles


def test_gait2354_figures():
    """gait2354 (no knee or ankle marker: upper shank and heel stand in, map stated in the
    script) against its IK: the default picks per-segment angles (the feet move) and gives knee
    2.9° RMS without the offset (−0.9°); the chain fit, rooted at a fixed ankle, cannot follow a
    walk (knee 14°)."""
    r, used = _gait2354("auto")
    assert used == "segment, per side"
    assert r["knee"][1] < 3.5 and abs(r["knee"][2]) < 2.0, r   # measured 2.9°, −0.9°
    assert r["hip"][1] < 4.0, r                                # measured 3.2° (offset −33.5°: pelvis line vs V.Sacral)
    assert r["ankle"][1] < 1.5, r                              # measured 0.9° (offset +5.4°)
    chain, used = _gait2354("chain-fit")
    assert used == "chain-fit" and chain["knee"][1] > 3 * r["knee"][1], chain  # measured 14.0°


def test_opensim_mapping_on_analytic_postures():
    """Upright, seated and a lean, with their OpenSim values written out (docs §2.2's table)."""
    from sitstand_cli.signals.reference import as_opensim_deg, compare_deg, foot_pitch_deg

    theta = np.radians([[90.0, 0.0, 0.0, 0.0],       # upright
                        [90.0, 90.0, -90.0, 0.0],    # seated: shank vertical, thigh forward, trunk upright
                        [75.0, 30.0, -60.0, -10.0]])  # shank 15° forward, knee 30°, hip 60° flexed, trunk bent 10°
    os_deg = as_opensim_deg(theta)
    np.testing.assert_allclose(os_deg["knee_angle"], [0.0, 90.0, 30.0])
    np.testing.assert_allclose(os_deg["hip_flexion"], [0.0, 90.0, 60.0])
    np.testing.assert_allclose(os_deg["ankle_angle"], [0.0, 0.0, 15.0])        # dorsiflexion: the shank forward
    np.testing.assert_allclose(os_deg["lumbar_extension"], [0.0, 0.0, -10.0])  # bending forward is flexion
    np.testing.assert_allclose(as_opensim_deg(theta, knee_flexion_positive=False)["knee_angle"], [0.0, -90.0, -30.0])
    # the foot's pitch: toes 10° up with the shank vertical is 10° of dorsiflexion
    toe = np.array([[np.cos(np.radians(10.0)), 0.0, np.sin(np.radians(10.0))]])
    pitch = foot_pitch_deg(toe, np.zeros((1, 3)), np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(as_opensim_deg(theta[:1], pitch)["ankle_angle"], [10.0])
    t = np.linspace(0.0, 1.0, 101)
    rms, rms_off, off = compare_deg(t, np.sin(t) + 2.0, t, np.sin(t), edge_s=0.1)
    assert rms == pytest.approx(2.0) and rms_off == pytest.approx(0.0, abs=1e-12) and off == pytest.approx(2.0)


def test_reference_model_refusals(tmp_path):
    """reference_model without reference_angles is refused by the subject file's check, naming
    the key; a model the ingest cannot use (none of the map's hip/knee/ankle markers) is a
    warning naming the model file and the recording, and the knee keeps knee_angle."""
    from sitstand_cli.errors import SitstandError
    from sitstand_cli.io.subject import load_subject

    trc = shared_file("external/opencap_walk/walk.trc")
    subj = tmp_path / "subject"
    assert runner.invoke(app, ["init", str(trc), str(trc.with_name("walk_ik.mot")), str(trc.with_name("sessionMetadata.yaml")),
                               "--out", str(subj)]).exit_code == 0
    toml = subj / "subject.toml"
    text = toml.read_text(encoding="utf-8")
    (subj / "m.osim").write_text('<?xml version="1.0"?><OpenSimDocument Version="40000"><Model name="m"><MarkerSet>'
                                 '<objects/></MarkerSet></Model></OpenSimDocument>', encoding="utf-8")
    toml.write_text(text.replace('reference_angles = "walk_ik.mot"', 'reference_model = "m.osim"'), encoding="utf-8")
    with pytest.raises(SitstandError, match="reference_model.*needs reference_angles"):
        load_subject(subj)
    toml.write_text(text.replace('reference_angles = "walk_ik.mot"',
                                 'reference_angles = "walk_ik.mot"\nreference_model = "m.osim"'), encoding="utf-8")
    res = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert res.exit_code == 0, res.output
    out = " ".join(res.output.split())
    assert "m.osim: reference_model of recording 'walk'" in out and "has none of the hip, knee and ankle markers" in out
    assert "the knee is compared with knee_angle instead" in out
    frame, meta = read_table(tmp_path / "ds" / "recordings/walk/reference_angles.parquet")
    assert "knee_theta_model" not in frame and "reference_model" not in meta


def test_init_with_a_model_and_no_ik_names_it_unused(tmp_path):
    """A model given to init without an IK file: copied, not named as a reference_model, and
    listed in a comment saying why; two models are refused (which one did the IK use?)."""
    trc = shared_file("external/opencap_walk/walk.trc")
    res = runner.invoke(app, ["init", str(trc), str(ref.OPENCAP_MODEL), "--out", str(tmp_path / "S")])
    assert res.exit_code == 0, res.output
    text = (tmp_path / "S" / "subject.toml").read_text(encoding="utf-8")
    assert "reference_model" not in text
    assert f"{ref.OPENCAP_MODEL.name}: an OpenSim model, and no IK file (reference angles) to compare through it" in text
    other = tmp_path / "other.osim"
    other.write_text(ref.OPENCAP_MODEL.read_text(encoding="utf-8"), encoding="utf-8")
    res = runner.invoke(app, ["init", str(trc), str(ref.OPENCAP_MODEL), str(other), "--out", str(tmp_path / "T")])
    assert res.exit_code != 0 and "2 OpenSim models given" in " ".join(res.output.split())
