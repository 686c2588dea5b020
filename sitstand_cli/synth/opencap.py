"""``synth --layout opencap``: a synthetic session in OpenCap's layout (docs/synth.md, *OpenCap
layout*), for tests of the markerless protocol that do not depend on one lab's files.

:func:`make_opencap_session` makes one synth recording (:func:`~.files.make_subject`, every
option as there) and writes what an OpenCap session delivers, without EMG and without a seat
sensor:

* ``<name>.trc``: OpenPose-like keypoints (``Neck``, ``RShoulder``, ``midHip``, ``RHip``,
  ``RKnee``, ``RAnkle``, ``RBigToe``, ``RHeel`` and the left ones) and augmented ``*_study``
  markers (``r.ASIS_study``, ``r.PSIS_study``, ``r_knee_study``, ``r_ankle_study``,
  ``r_toe_study``, ``r_calc_study``, ``r_shoulder_study``, ``C7_study``, ``RHJC_study`` …) in
  metres, OpenSim's axes (y up; (x, y, z) = (x_lab, z_lab, −y_lab)), at 100 Hz (every second
  frame of synth's 200 Hz markers: exact, gaps kept). They are synth's markers renamed (the hip
  keypoints and ``RHJC_study`` are the hip joint centre, ``Neck`` the shoulders' mid-point) and
  the PSIS pair is the sacrum marker ± :data:`PSIS_HALF_WIDTH_M` sideways;
* ``GRF_<name>.mot``: the ground reaction of each foot (``ground_force_[rl]_v[xyz]``,
  ``ground_force_[rl]_p[xyz]``, ``ground_torque_[rl]_[xyz]``), y up, at synth's force rate: each
  foot carries half of synth's foot force (with its noise), its point of application is the
  centre of pressure from the ankle torque (CoP x = (τ_ankle − h F_x) / F_z ahead of the ankle,
  on the floor, ± :data:`FOOT_HALF_WIDTH_M` sideways), the free torque is zero (a sagittal model);
* ``<name>.mot``: the OpenSim IK of the trial, from synth's true joint angles at the marker
  frames, in degrees (``inDegrees=yes``), in the conventions of OpenSim's LaiArnold/Rajagopal
  models (flexion positive): ``knee_angle = θ2``, ``ankle_angle = 90° − θ1`` (the foot flat on the
  floor), ``hip_flexion = −θ3 + tilt``, ``lumbar_extension = θ4 + tilt`` and
  ``pelvis_tilt = q3 − tilt − 90°``, where tilt = synth's anterior pelvic tilt
  (:data:`~.markers.PELVIS_TILT_RAD`, 10°): the model's pelvis frame is the ASIS–sacrum line's,
  not SPEC's hip→L5/S1 segment, so hip and lumbar differ from θ by that constant, as a real
  model's do;
* ``sessionMetadata.yaml``: ``mass_kg``, ``height_m``, ``gender_mf``, ``subjectID`` and a few
  nested settings, as OpenCap writes it;
* ``synth_scaled.osim``: the model of that IK (OpenCap's session has its scaled model in
  ``OpenSimData/Model``): pelvis, femurs and tibias joined by pins about the lab's right
  (``pelvis_tilt``, ``hip_flexion_[rl]``, ``knee_angle_[rl]``, flexion positive), synth's thigh
  and shank lengths, the hips 9 cm to each side, and the ``RHJC_study``, ``*_knee_study`` and
  ``*_ankle_study`` markers at the joints: θ2 of its markers at the IK pose is synth's θ2;
* ``truth.npz``, ``truth.json``: synth's ground truth, unchanged (its chair height is the one
  ``invdyn`` should find from the seated hip).

No subject.toml: ``sitstand init DIR --out SUBJECT`` writes it. Output is atomic (a staging
folder beside ``out_dir``, renamed into place).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitstand_cli.errors import SitstandError
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

from ._common import _output_target, MARKER_LABELS, MARKER_RATE_HZ
from .files import _move_into_place, _umask, make_subject
from .markers import PELVIS_TILT_RAD

#: Frame step from synth's marker rate to the TRC's (200 Hz → 100 Hz).
TRC_STEP = 2
#: Half the distance between the PSIS markers (the sacrum marker ± this sideways), m.
PSIS_HALF_WIDTH_M = 0.045
#: Half the distance between the feet's centres of pressure, m.
FOOT_HALF_WIDTH_M = 0.10
#: TRC marker -> synth marker (or a mean of synth markers; "SACR±" the PSIS construction).
TRC_MARKERS: dict[str, tuple[str, ...]] = {
    "Neck": ("LSHO", "RSHO"), "RShoulder": ("RSHO",), "LShoulder": ("LSHO",),
    "midHip": ("LTRO", "RTRO"), "RHip": ("RTRO",), "RKnee": ("RKNE",), "RAnkle": ("RANK",),
    "LHip": ("LTRO",), "LKnee": ("LKNE",), "LAnkle": ("LANK",),
    "LBigToe": ("LTOE",), "LHeel": ("LHEE",), "RBigToe": ("RTOE",), "RHeel": ("RHEE",),
    "r.ASIS_study": ("RASI",), "L.ASIS_study": ("LASI",), "r.PSIS_study": ("SACR-",), "L.PSIS_study": ("SACR+",),
    "r_knee_study": ("RKNE",), "r_ankle_study": ("RANK",), "r_toe_study": ("RTOE",), "r_calc_study": ("RHEE",),
    "L_knee_study": ("LKNE",), "L_ankle_study": ("LANK",), "L_toe_study": ("LTOE",), "L_calc_study": ("LHEE",),
    "r_shoulder_study": ("RSHO",), "L_shoulder_study": ("LSHO",), "C7_study": ("C7",),
    "RHJC_study": ("RTRO",), "LHJC_study": ("LTRO",),
}
#: IK columns written, in order.
IK_COLUMNS = ("pelvis_tilt", "hip_flexion_r", "knee_angle_r", "ankle_angle_r", "hip_flexion_l", "knee_angle_l",
              "ankle_angle_l", "lumbar_extension")


@dataclass(frozen=True)
class OpenCapSession:
    """What :func:`make_opencap_session` wrote: the folder, its files by kind, the truth, the
    truth's summary and synth's warnings."""

    out_dir: Path
    trc: Path
    grf: Path
    ik: Path
    metadata: Path
    model: Path
    truth_npz: Path
    truth_json: Path
    summary: dict
    warnings: tuple[str, ...] = ()


def make_opencap_session(out_dir: str | Path, *, overwrite: bool = False, name: str = "sts01",
                         **options) -> OpenCapSession:
    """Write a synthetic OpenCap session to ``out_dir`` (module docstring); ``options`` are
    :func:`~.files.make_subject`'s (one recording: ``recordings`` is fixed at 1)."""
    if "recordings" in options and options["recordings"] != 1:
        raise SitstandError("synth --layout opencap: one recording per session (an OpenCap trial); "
                            f"found recordings = {options['recordings']!r}")
    options.pop("recordings", None)
    if not (isinstance(name, str) and name and all(c.isalnum() or c in "-_" for c in name)):
        raise SitstandError(f"synth --layout opencap: trial name {name!r}: use letters, digits, '-' and '_'")
    target = _output_target(out_dir, overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.staging-", dir=target.parent))
    try:
        os.chmod(staging, 0o777 & ~_umask())
        res = make_subject(staging / "synth", recordings=1, **options)
        session = staging / "session"
        session.mkdir()
        files = _write_session(session, res, name)
        _move_into_place(session, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return OpenCapSession(target, *(target / f.name for f in files), res.summary, res.warnings)


def _write_session(out: Path, res, name: str) -> tuple[Path, ...]:
    import ezc3d

    truth = dict(np.load(res.truth_npz))
    summary = res.summary
    rec = summary["recordings"][0]
    c = ezc3d.c3d(str(res.out_dir / rec["file"]))
    pts = np.asarray(c["data"]["points"][:3], float) / 1000.0  # (3, 17, T) m, lab z-up
    pts[:, ~np.isfinite(pts).all(axis=0)] = np.nan
    labels = list(c["parameters"]["POINT"]["LABELS"]["value"])
    assert labels == list(MARKER_LABELS)
    xyz = np.transpose(pts, (2, 1, 0))[::TRC_STEP]  # (T, 17, 3)
    t_mk = truth["sts01_marker_t_s"][::TRC_STEP]
    rate = MARKER_RATE_HZ / TRC_STEP
    trc = out / f"{name}.trc"
    _write_trc(trc, t_mk, rate, _trc_markers(xyz))

    seg = SegmentParams(truth["segment_length_m"], truth["segment_mass_kg"], truth["segment_com_m"],
                        truth["segment_inertia_kgm2"], name="synth")
    grf = out / f"GRF_{name}.mot"
    _write_grf(grf, truth, seg, summary, xyz)
    ik = out / f"{name}.mot"
    _write_ik(ik, t_mk, truth["sts01_marker_theta"][::TRC_STEP].astype(float))
    meta = out / "sessionMetadata.yaml"
    meta.write_text(
        "calibrationSettings:\n  overwriteDeployedIntrinsics: false\n"
        f"gender_mf: {'m' if summary['sex'] == 'male' else 'f'}\n"
        f"height_m: {float(summary['height_m']):g}\n"
        "markerAugmentationSettings:\n  markerAugmenterModel: LSTM\n"
        f"mass_kg: {float(summary['body_mass_kg']):g}\n"
        "openSimModel: LaiUhlrich2022\nposemodel: openpose\n"
        f"subjectID: {summary['subject_id']}\n", encoding="utf-8")
    model = out / "synth_scaled.osim"
    idx = {lab: k for k, lab in enumerate(MARKER_LABELS)}
    left = np.nanmedian(xyz[:, idx["LASI"]] - xyz[:, idx["RASI"]], axis=0)   # the ASIS pair: exactly lateral
    _write_model(model, truth["segment_length_m"], math.atan2(-left[0], left[1]))   # forward = left turned −90°
    shutil.copyfile(res.truth_npz, out / "truth.npz")
    (out / "truth.json").write_text(json.dumps(summary | {"layout": "opencap", "trial": name}, indent=1,
                                               sort_keys=True) + "\n", encoding="utf-8")
    return trc, grf, ik, meta, model, out / "truth.npz", out / "truth.json"


def _trc_markers(xyz: np.ndarray) -> dict[str, np.ndarray]:
    """TRC marker -> (T, 3) lab z-up positions from synth's 17 markers."""
    idx = {lab: k for k, lab in enumerate(MARKER_LABELS)}
    lateral = xyz[:, idx["LASI"]] - xyz[:, idx["RASI"]]  # to the subject's left
    lateral[:, 2] = 0.0
    with np.errstate(invalid="ignore"):
        lateral /= np.linalg.norm(lateral, axis=1, keepdims=True)
    out = {}
    for label, parts in TRC_MARKERS.items():
        if parts[0].startswith("SACR"):
            side = 1.0 if parts[0].endswith("+") else -1.0
            out[label] = xyz[:, idx["SACR"]] + side * PSIS_HALF_WIDTH_M * lateral
        else:
            out[label] = np.mean([xyz[:, idx[p]] for p in parts], axis=0)
    return out


def _to_opensim(v: np.ndarray) -> np.ndarray:
    """Lab z-up (x, y, z) -> OpenSim y-up (x, z, −y), the inverse of the importer's rotation."""
    return np.stack([v[..., 0], v[..., 2], -v[..., 1]], axis=-1)


def _num(x: float) -> str:
    return "" if not math.isfinite(x) else f"{x:.6f}"


def _write_trc(path: Path, t: np.ndarray, rate: float, markers: dict[str, np.ndarray]) -> None:
    names = list(markers)
    data = np.concatenate([_to_opensim(markers[n]) for n in names], axis=1)  # (T, 3M)
    head = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
            f"{rate:g}\t{rate:g}\t{t.size}\t{len(names)}\tm\t{rate:g}\t1\t{t.size}",
            "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in names),
            "\t\t" + "\t".join(f"X{k}\tY{k}\tZ{k}" for k in range(1, len(names) + 1)), ""]
    rows = [f"{i + 1}\t{t[i]:.6f}\t" + "\t".join(_num(v) for v in data[i]) for i in range(t.size)]
    path.write_text("\n".join(head + rows) + "\n", encoding="utf-8")


def _storage(path: Path, name: str, columns: list[str], data: np.ndarray, in_degrees: bool) -> None:
    head = [name, "version=1", f"nRows={data.shape[0]}", f"nColumns={len(columns)}",
            f"inDegrees={'yes' if in_degrees else 'no'}", "endheader", "\t".join(columns)]
    rows = ["\t".join(f"{v:.8f}" for v in r) for r in data]
    path.write_text("\n".join(head + rows) + "\n", encoding="utf-8")


def _write_grf(path: Path, truth: dict, seg: SegmentParams, summary: dict, xyz: np.ndarray) -> None:
    t = truth["sts01_force_t_s"]
    th, dth, ddth = (truth[f"sts01_force_{k}"] for k in ("theta", "dtheta", "ddtheta"))
    seat, foot = truth["sts01_force_seat_n"], truth["sts01_force_foot_n"] + truth["sts01_force_noise_n"][:, 2:]
    tau = sk.inverse_dynamics(th, dth, ddth, seg, hip_force=truth["sts01_force_seat_n"])
    h = float(summary["foot"]["ankle_height_m"])
    with np.errstate(invalid="ignore", divide="ignore"):
        cop_x = (tau[:, 0] - h * truth["sts01_force_foot_n"][:, 0]) / truth["sts01_force_foot_n"][:, 1]
    idx = {lab: k for k, lab in enumerate(MARKER_LABELS)}
    ankle = np.nanmedian((xyz[:, idx["LANK"]] + xyz[:, idx["RANK"]]) / 2, axis=0)
    toe_heel = np.nanmedian((xyz[:, idx["RTOE"]] - xyz[:, idx["RHEE"]]), axis=0)
    fwd = np.array([toe_heel[0], toe_heel[1], 0.0])
    fwd /= np.linalg.norm(fwd)
    left = np.array([-fwd[1], fwd[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    columns, blocks = ["time"], [t[:, None]]
    for side, sign in (("r", -1.0), ("l", 1.0)):
        force = 0.5 * (foot[:, :1] * fwd + foot[:, 1:] * up)
        point = ankle[:2] + cop_x[:, None] * fwd[:2] + sign * FOOT_HALF_WIDTH_M * left[:2]
        point = np.column_stack([point, np.zeros(t.size)])  # on the floor (lab z = 0)
        torque = np.zeros((t.size, 3))
        for kind, v in (("force_" + side + "_v", force), ("force_" + side + "_p", point)):
            columns += [f"ground_{kind}{a}" for a in "xyz"]
            blocks.append(_to_opensim(v))
        columns += [f"ground_torque_{side}_{a}" for a in "xyz"]
        blocks.append(_to_opensim(torque))
    _storage(path, path.name, columns, np.concatenate(blocks, axis=1), in_degrees=True)


def _write_ik(path: Path, t: np.ndarray, theta: np.ndarray) -> None:
    q = np.cumsum(theta, axis=1)
    tilt = PELVIS_TILT_RAD
    knee, ankle = theta[:, 1], math.pi / 2 - theta[:, 0]
    hip, lumbar = -theta[:, 2] + tilt, theta[:, 3] + tilt
    pelvis = q[:, 2] - tilt - math.pi / 2
    cols = {"pelvis_tilt": pelvis, "hip_flexion_r": hip, "knee_angle_r": knee, "ankle_angle_r": ankle,
            "hip_flexion_l": hip, "knee_angle_l": knee, "ankle_angle_l": ankle, "lumbar_extension": lumbar}
    data = np.column_stack([t] + [np.degrees(cols[c]) for c in IK_COLUMNS])
    _storage(path, "Coordinates", ["time", *IK_COLUMNS], data, in_degrees=True)


def _write_model(path: Path, length_m: np.ndarray, facing_rad: float) -> None:
    """The IK's model (module docstring): OpenSim 4 XML, pins about z; the pelvis pin's ground
    frame turned by the subject's facing about the vertical (the IK has no pelvis_rotation: the
    model faces where synth's subject does), the knees' joint frames by 180° about x so that knee
    flexion (positive) turns the shank backwards."""
    shank, thigh = float(length_m[0]), float(length_m[1])

    def pin(name: str, parent: str, child: str, at: str, flip: bool) -> str:
        o = "3.141592653589793 0 0" if flip else "0 0 0"
        o_parent = f"0 {facing_rad!r} 0" if parent == "ground" else o
        return (f'<PinJoint name="{name}"><socket_parent_frame>{parent}_offset</socket_parent_frame>'
                f'<socket_child_frame>{child}_offset</socket_child_frame><coordinates><Coordinate name="{name}"/>'
                f'</coordinates><frames><PhysicalOffsetFrame name="{parent}_offset"><socket_parent>'
                f'{"/ground" if parent == "ground" else "/bodyset/" + parent}</socket_parent><translation>{at}'
                f'</translation><orientation>{o_parent}</orientation></PhysicalOffsetFrame><PhysicalOffsetFrame '
                f'name="{child}_offset"><socket_parent>/bodyset/{child}</socket_parent><translation>0 0 0</translation>'
                f'<orientation>{o}</orientation></PhysicalOffsetFrame></frames></PinJoint>')

    def marker(name: str, body: str, at: str) -> str:
        return f'<Marker name="{name}"><socket_parent_frame>/bodyset/{body}</socket_parent_frame><location>{at}</location></Marker>'

    joints = [pin("pelvis_tilt", "ground", "pelvis", "0 0 0", False)]
    markers = []
    for side, lab, z in (("r", "r", 1.0), ("l", "L", -1.0)):
        joints += [pin(f"hip_flexion_{side}", "pelvis", f"femur_{side}", f"0 0 {0.09 * z:g}", False),
                   pin(f"knee_angle_{side}", f"femur_{side}", f"tibia_{side}", f"0 {-thigh:.6f} 0", True)]
        markers += [marker(f"{lab.upper() if side == 'r' else 'L'}HJC_study", f"femur_{side}", "0 0 0"),
                    marker(f"{lab}_knee_study", f"femur_{side}", f"0 {-thigh:.6f} 0"),
                    marker(f"{lab}_ankle_study", f"tibia_{side}", f"0 {-shank:.6f} 0")]
    bodies = "".join(f'<Body name="{b}"><mass>1</mass></Body>' for b in ("pelvis", "femur_r", "tibia_r", "femur_l", "tibia_l"))
    path.write_text('<?xml version="1.0" encoding="UTF-8" ?>\n<!-- the model of the IK file, written by sitstand synth '
                    '(OpenCap layout) -->\n<OpenSimDocument Version="40000"><Model name="synth_scaled">'
                    f'<BodySet name="bodyset"><objects>{bodies}</objects></BodySet>'
                    f'<JointSet name="jointset"><objects>{"".join(joints)}</objects></JointSet>'
                    f'<MarkerSet name="markerset"><objects>{"".join(markers)}</objects></MarkerSet>'
                    '</Model></OpenSimDocument>\n', encoding="utf-8")
