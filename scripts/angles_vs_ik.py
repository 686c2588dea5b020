"""Sagittal joint angles from real markers against the lab's own OpenSim inverse kinematics.

Two public recordings with an OpenSim IK of the same trial (../shared/data/MANIFEST.md):

* ``external/opencap_walk``: an OpenCap (smartphone video) walking trial, 60 Hz, OpenPose
  keypoints and LSTM-augmented ``*_study`` markers; IK with the session's scaled
  LaiArnoldModified2017 model (``walk_ik.mot``);
* ``external/opensim_gait2354``: OpenSim's gait2354 example, Vicon-like markers in mm at 60 Hz
  (pelvis, thigh and shank clusters, heel, toe, acromia; no knee or ankle marker) and its IK
  (``subject01_walk1_ik.mot``, 0.4–1.6 s).

Each marker file is read with the project's importer and low-passed as the filter step does
(10 Hz, 2nd order, SPEC §2); the sagittal kinematics are computed per landmark map and angle
method (``signals.kinematics.sagittal_kinematics``), and compared with IK through the mapping of
docs/filtering_and_phases.md §2.2:

    knee_angle (flexion +)      = θ2                      (OpenSim gait2354: −knee_angle)
    hip_flexion                 = −θ3                     (+ a constant: our pelvis line hip → L5/S1)
    ankle_angle (dorsiflexion +)= 90° − θ1 + φ_foot       (φ_foot: heel → toe pitch, toe up +)
    lumbar_extension            = θ4                      (+ a constant)

(signals/reference.py). The rows "knee vs the model's markers" compare the knee instead with θ2 of
the session's scaled model's markers at the IK pose (``signals.reference.model_knee_theta``, the
model's legs in tests/data/opencap_walk_legs_scaled.osim). A map with both legs is compared with the mean of OpenSim's right and left angles; a one-leg map
with that leg's. RMS in degrees over the IK's samples less 0.1 s at each end, with the mean
offset (ours − OpenSim's) kept ("RMS") and removed ("RMS−off"); the offset is printed. The
``CLI`` row is the product path: ``sitstand init`` → (mass, height) → ``ingest`` → ``filter`` →
``segment-phases``, the angles read from ``phases/<rec>/kinematics.parquet``.

Run: ``python scripts/angles_vs_ik.py`` (about 20 s; the rows are docs/filtering_and_phases.md §2.2's). The numbers are in
docs/filtering_and_phases.md §2.2 and the bounds of tests/test_angles_ik.py.
"""

from __future__ import annotations

import io
import shutil
import subprocess
import sys
import tempfile
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitstand_cli.errors import SitstandWarning  # noqa: E402
from sitstand_cli.io.store import read_arrays  # noqa: E402
from sitstand_cli.plugins import choose_importer  # noqa: E402
from sitstand_cli.signals.filters import filter_markers  # noqa: E402
from sitstand_cli.signals.kinematics import sagittal_kinematics  # noqa: E402
from sitstand_cli.signals.osim_model import read_osim  # noqa: E402
from sitstand_cli.signals.reference import as_opensim_deg, compare_deg, foot_pitch_deg, model_knee_theta  # noqa: E402
from sitstand_cli.steps.filter import FilterParams  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "external"
if not DATA.is_dir():
    DATA = Path("/work/shared/data/external")
EDGE_S = 0.1
#: the legs of the OpenCap session's scaled model (tests/data: source and licence in its header)
OPENCAP_MODEL = ROOT / "tests" / "data" / "opencap_walk_legs_scaled.osim"


def read_mot(path: Path) -> pd.DataFrame:
    """An OpenSim storage file (header up to ``endheader``) as a table."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    end = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader")
    return pd.read_csv(io.StringIO("\n".join(lines[end + 1:])), sep=r"\s+")


def read_markers(path: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Time, (T, M, 3) positions (z up, m) low-passed as the filter step does, labels."""
    rec = choose_importer(path).read(path)
    m = rec.markers
    fp = FilterParams()
    pos, _ = filter_markers(m.positions_m, m.rate_hz, fp.marker_cutoff_hz, fp.marker_order)
    return np.asarray(m.time_s, float), pos, list(m.labels)


def opencap_maps() -> dict[str, tuple[dict[str, list[str]], str]]:
    """Landmark maps for OpenCap's markers: name → (map, the IK side it is compared with)."""
    def study(side: str) -> dict[str, list[str]]:
        s, h = ("r", "R") if side == "r" else ("L", "L")
        return {"ankle": [f"{s}_ankle_study", f"{s}_mankle_study"], "knee": [f"{s}_knee_study", f"{s}_mknee_study"],
                "trochanter": [f"{h}HJC_study"], "asis": ["r.ASIS_study", "L.ASIS_study"],
                "posterior": ["r.PSIS_study", "L.PSIS_study"], "shoulder": ["r_shoulder_study", "L_shoulder_study"],
                "thorax": ["C7_study"]}

    def keypoints(side: str) -> dict[str, list[str]]:
        m = study(side)
        h = "R" if side == "r" else "L"
        return m | {"ankle": [f"{h}Ankle"], "knee": [f"{h}Knee"], "trochanter": [f"{h}Hip"]}

    both = {k: study("r")[k] + [x for x in study("l")[k] if x not in study("r")[k]] for k in study("r")}
    lateral = both | {"ankle": ["r_ankle_study", "L_ankle_study"], "knee": ["r_knee_study", "L_knee_study"]}
    init_0 = {"ankle": ["RAnkle", "LAnkle", "r_ankle_study", "L_ankle_study"],
              "knee": ["RKnee", "LKnee", "r_knee_study", "L_knee_study"], "trochanter": ["RHJC_study", "LHJC_study"],
              "asis": ["r.ASIS_study", "L.ASIS_study"], "posterior": ["r.PSIS_study", "L.PSIS_study"],
              "shoulder": ["RShoulder", "LShoulder", "r_shoulder_study", "L_shoulder_study"],
              "thorax": ["C7_study", "Neck"]}
    return {"init before (keypoints + study)": (init_0, "both"), "study joint centres": (both, "both"),
            "study lateral only": (lateral, "both"), "study right leg": (study("r"), "r"),
            "study left leg": (study("l"), "l"), "keypoints right leg": (keypoints("r"), "r"),
            "keypoints left leg": (keypoints("l"), "l")}


def gait2354_maps() -> dict[str, tuple[dict[str, list[str]], str]]:
    """gait2354 has no knee or ankle marker: the knee from the upper shank marker, the ankle
    from the heel (both offset from the joints: their offsets show in the mean)."""
    def leg(side: str) -> dict[str, list[str]]:
        s = side.upper()
        return {"ankle": [f"{s}.Heel"], "knee": [f"{s}.Shank.Upper"], "asis": ["R.ASIS", "L.ASIS"],
                "posterior": ["V.Sacral"], "shoulder": ["R.Acromium", "L.Acromium"], "thorax": ["Sternum"]}

    both = {k: list(dict.fromkeys(leg("r")[k] + leg("l")[k])) for k in leg("r")}
    return {"shank-upper knee, heel ankle": (both, "both"), "the same, right leg": (leg("r"), "r"),
            "the same, left leg": (leg("l"), "l")}


JOINTS = {"knee": "knee_angle", "hip": "hip_flexion", "ankle": "ankle_angle", "lumbar": "lumbar_extension"}


def foot_pitch(pos: np.ndarray, labels: list[str], toes: list[str], heels: list[str], forward: np.ndarray) -> np.ndarray:
    """(T,) pitch of the heel → toe line, degrees, toe up positive (mean of the markers given)."""
    idx = {lab: i for i, lab in enumerate(labels)}
    mean = lambda names: np.mean([pos[:, idx[x]] for x in names], axis=0)  # noqa: E731
    return foot_pitch_deg(mean(toes), mean(heels), forward)


def ours_as_opensim(theta_rad: np.ndarray, pitch_deg: np.ndarray) -> dict[str, np.ndarray]:
    """Our joint angles θ (T, 4) in OpenSim's conventions (signals/reference.py)."""
    os_deg = as_opensim_deg(theta_rad, pitch_deg)
    return {short: os_deg[name] for short, name in JOINTS.items()}


def reference(ik: pd.DataFrame, side: str, knee_sign: float) -> dict[str, np.ndarray]:
    """OpenSim's angles of one leg ("r", "l") or the mean of both ("both"), knee flexion positive."""
    def col(name: str) -> np.ndarray:
        if side == "both":
            return (ik[f"{name}_r"].to_numpy() + ik[f"{name}_l"].to_numpy()) / 2
        return ik[f"{name}_{side}"].to_numpy()
    return {"knee": knee_sign * col("knee_angle"), "hip": col("hip_flexion"), "ankle": col("ankle_angle"),
            "lumbar": ik["lumbar_extension"].to_numpy()}


def model_reference(ik: pd.DataFrame, ref: dict[str, np.ndarray], side: str, lmap: dict, forward: np.ndarray) -> dict[str, np.ndarray]:
    """``ref`` with the knee replaced by θ2 of the scaled model's markers at the IK pose
    (signals/reference.py ``model_knee_theta``; ``side`` "r", "l" or "both"), degrees."""
    cols = {c: ik[c].to_numpy() for c in ik.columns}
    th = model_knee_theta(read_osim(OPENCAP_MODEL), cols, {}, lmap, forward)
    return ref | {"knee": np.degrees(th[{"r": "R", "l": "L"}.get(side, "both")])}


def compare(t: np.ndarray, ours: dict[str, np.ndarray], ik: pd.DataFrame, ref: dict[str, np.ndarray]) -> dict[str, tuple]:
    """Per joint (RMS, RMS less the mean offset, mean offset), degrees, on the IK's samples."""
    return {j: compare_deg(t, ours[j], ik["time"].to_numpy(), r, EDGE_S) for j, r in ref.items()}


def _kinematics(t: np.ndarray, pos: np.ndarray, labels: list[str], lmap: dict, method: str):
    """sagittal_kinematics; "chain-fit, ankle per frame" roots the chain fit at the measured
    ankle of each frame (``chain_fit_angles(..., ankle="per-frame")``, not an option of the step:
    swapped in here for the measurement only)."""
    if method != "chain-fit, ankle per frame":
        return sagittal_kinematics(t, pos, labels, landmark_map=lmap, angles=method)
    import functools

    from sitstand_cli.signals import kinematics

    fit = kinematics.chain_fit_angles
    kinematics.chain_fit_angles = functools.partial(fit, ankle="per-frame")
    try:
        return sagittal_kinematics(t, pos, labels, landmark_map=lmap, angles="chain-fit")
    finally:
        kinematics.chain_fit_angles = fit


def measure(trc: Path, mot: Path, maps: dict, knee_sign: float, feet: dict[str, tuple[list[str], list[str]]],
            model_maps: tuple[str, ...] = ()) -> list[tuple]:
    """Every map × angle method against the IK's coordinates; the maps named in ``model_maps``
    also (angles "segment") against the knee of the scaled model's markers at the IK pose."""
    t, pos, labels = read_markers(trc)
    ik = read_mot(mot)
    rows = []
    for name, (lmap, side) in maps.items():
        for method in ("auto", "segment", "chain-fit", "chain-fit, ankle per frame"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", SitstandWarning)
                k = _kinematics(t, pos, labels, lmap, method)
            pitch = foot_pitch(pos, labels, *feet[side], k.forward)
            res = compare(t, ours_as_opensim(k.theta, pitch), ik, reference(ik, side, knee_sign))
            rows.append((name, f"{method} → {k.angles}" if method == "auto" else method, res))
            if name in model_maps and method == "segment":
                ref_m = model_reference(ik, reference(ik, side, knee_sign), side, lmap, k.forward)
                rows.append((name + ", knee vs the model's markers", method,
                             compare(t, ours_as_opensim(k.theta, pitch), ik, ref_m)))
    return rows


def cli_path(trc: Path, mot: Path, mass_kg: float, height_m: float, feet: tuple[list[str], list[str]]) -> list[tuple]:
    """init → ingest → filter → segment-phases through the CLI; the step's whole-recording
    angles (phases/<rec>/kinematics.parquet) against the mean of OpenSim's two legs."""
    exe = str(Path(sys.executable).with_name("sitstand"))
    with tempfile.TemporaryDirectory() as tmp:
        subj, ds = Path(tmp) / "subject", Path(tmp) / "dataset"
        run = lambda *a: subprocess.run([exe, *map(str, a)], capture_output=True, text=True)  # noqa: E731
        run("init", trc, "--out", subj)
        toml = (subj / "subject.toml").read_text(encoding="utf-8")
        toml = toml.replace("# body_mass_kg = 70.0", f"body_mass_kg = {mass_kg} #").replace(
            "# height_m = 1.70", f"height_m = {height_m} #")
        (subj / "subject.toml").write_text(toml, encoding="utf-8")
        for args in (("ingest", subj, "--out", ds), ("filter", ds), ("segment-phases", ds)):
            proc = run(*args)
        kin, meta = read_arrays(next(ds.glob("phases/*/kinematics.parquet")))
        t = kin["time"]
        theta = np.column_stack([kin[f"theta_{k}"] for k in range(1, 5)])
        _, pos, labels = read_markers(trc)
        ik = read_mot(mot)
        pitch = foot_pitch(pos, labels, *feet, np.array(meta["forward_lab"]))
        ours = ours_as_opensim(theta, pitch)
        res = compare(t, ours, ik, reference(ik, "both", 1.0))
        lmap = tomllib.loads((subj / "subject.toml").read_text(encoding="utf-8"))["markers"]
        res_m = compare(t, ours, ik, model_reference(ik, reference(ik, "both", 1.0), "both", lmap, np.array(meta["forward_lab"])))
        shutil.rmtree(ds, ignore_errors=True)
        name = "CLI: init → ingest → filter → segment-phases (exit code %d)" % proc.returncode
        return [(name, f"auto → {meta['angles']}", res), (name + ", knee vs the model's markers", f"auto → {meta['angles']}", res_m)]


def table(title: str, rows: list[tuple]) -> None:
    print(f"\n{title}\n")
    print("| map | angles | knee RMS | knee RMS−off (off) | hip RMS−off (off) | ankle RMS−off (off) | lumbar RMS−off (off) |")
    print("|---|---|---|---|---|---|---|")
    for name, method, r in rows:
        cell = lambda j: f"{r[j][1]:.1f} ({r[j][2]:+.1f})"  # noqa: E731
        print(f"| {name} | {method} | {r['knee'][0]:.1f} | {cell('knee')} | {cell('hip')} | {cell('ankle')} | {cell('lumbar')} |")


def main() -> None:
    oc = DATA / "opencap_walk"
    feet = {"r": (["r_toe_study"], ["r_calc_study"]), "l": (["L_toe_study"], ["L_calc_study"]),
            "both": (["r_toe_study", "L_toe_study"], ["r_calc_study", "L_calc_study"])}
    rows = measure(oc / "walk.trc", oc / "walk_ik.mot", opencap_maps(), 1.0, feet,
                   ("study joint centres", "study right leg", "study left leg"))
    rows.extend(cli_path(oc / "walk.trc", oc / "walk_ik.mot", 83.0, 1.86, feet["both"]))
    table("opencap_walk (OpenCap video, walking) vs walk_ik.mot — degrees", rows)
    g = DATA / "opensim_gait2354"
    gfeet = {"r": (["R.Toe.Tip"], ["R.Heel"]), "l": (["L.Toe.Tip"], ["L.Heel"]),
             "both": (["R.Toe.Tip", "L.Toe.Tip"], ["R.Heel", "L.Heel"])}
    table("opensim_gait2354 (markers, walking) vs subject01_walk1_ik.mot (knee_angle flexion negative) — degrees",
          measure(g / "subject01_walk1.trc", g / "subject01_walk1_ik.mot", gait2354_maps(), -1.0, gfeet))


if __name__ == "__main__":
    main()
