"""Reference joint angles (an OpenSim IK ``.mot``) in SPEC §3's joint angles, and their
comparison with ours (docs/report.md, *Joint angles against the reference*).

OpenSim's coordinates (the conventions of its gait models; rotations about the lab-right axis,
counter-clockwise seen from the subject's right side, as SPEC's q) → SPEC θ:

* ankle: ``ankle_angle`` is dorsiflexion positive, 0 with the foot at right angles to the shank;
  with the foot flat on the floor the shank's angle from the forward horizontal is
  θ1 = 90° − ankle_angle;
* knee: θ2 (flexion positive) = ``knee_angle`` in the models whose knee flexion is positive
  (Rajagopal 2016, LaiArnold 2017, OpenCap's LaiUhlrich 2022) and −``knee_angle`` in those where
  it is negative (gait2354, gait2392). The file does not say which: a knee extends at most a few
  degrees past straight, so the sign whose excursion is larger is flexion (:func:`knee_sign`);
* hip: θ3 = −``hip_flexion`` (SPEC's hip flexion is negative θ3). SPEC's pelvis segment is the
  hip → L5/S1 line, a model's pelvis frame the ASIS–PSIS one: the two differ by a constant
  (the pelvis's tilt in the model, ≈ 10–15°), which shows as the mean difference, not as shape;
* lumbar: θ4 = ``lumbar_extension`` (trunk forward lean negative in both); the same pelvis
  constant applies.

Where both sides are in the file (``_r`` and ``_l``) their mean is the reference, as our
kinematics average the left and right markers. Degrees or radians from the file's ``inDegrees``
(the units the importer gives).

The same map the other way — our θ as OpenSim's coordinates, in degrees — is :func:`as_opensim_deg`
(with the foot's pitch for the ankle, :func:`foot_pitch_deg`), compared on the reference's times
by :func:`compare_deg` (scripts/angles_vs_ik.py, tests/test_angles_ik.py).

**The knee through the model's markers** (:func:`model_knee_theta`). ``knee_angle`` is the angle
of the model's joint; our θ2 the angle between the lines hip centre → knee mid-point → ankle
mid-point. Where the model the IK used is at hand (an OpenCap session has its scaled model in
``OpenSimData/Model``), the IK pose is put on the model and θ2 computed from the model's own
markers exactly as from measured ones: the reference in our definition, with the model's joint
geometry and its markers where scaling placed them on the subject (docs/filtering_and_phases.md
§2.2: on the OpenCap walk it moves the right knee's reference by +4.1°, the left's by +1.3°).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ..constants import JOINTS
from ..errors import SitstandError
from .kinematics import label_side, segment_angles
from .osim_model import OsimModel

#: The column ingest adds to ``reference_angles.parquet`` when the recording names its
#: ``reference_model``: θ2, rad, of the model's markers at the IK pose (:func:`model_knee_theta`,
#: both sides' mean); the knee's reference then, instead of ``knee_angle``.
MODEL_KNEE_COLUMN = "knee_theta_model"

#: SPEC joint -> (OpenSim coordinate base names tried in order, the conversion in words).
CONVENTIONS: dict[str, tuple[tuple[str, ...], str]] = {
    "ankle": (("ankle_angle",), "θ1 = 90° − ankle_angle (dorsiflexion positive; foot flat)"),
    "knee": (("knee_angle",), "θ2 = ±knee_angle (flexion positive; the sign from the file's excursion)"),
    "hip": (("hip_flexion",), "θ3 = −hip_flexion (+ the pelvis frames' constant)"),
    "lumbar": (("lumbar_extension", "L5_S1_Flex_Ext"), "θ4 = lumbar_extension (+ the pelvis frames' constant)"),
}


def _column(columns: Mapping[str, np.ndarray], units: Mapping[str, str], base: str) -> tuple[np.ndarray, list[str]] | None:
    """The side-averaged coordinate ``base`` (``base_r``/``base_l``/``base``) in radians, and the
    columns used."""
    names = [n for n in (f"{base}_r", f"{base}_l", base) if n in columns]
    if not names:
        return None
    if f"{base}_r" in names or f"{base}_l" in names:
        names = [n for n in names if n != base]
    values = []
    for n in names:
        x = np.asarray(columns[n], float)
        values.append(np.radians(x) if units.get(n, "deg") == "deg" else x)
    with np.errstate(invalid="ignore"):
        return np.mean(values, axis=0), names


def knee_sign(knee_rad: np.ndarray) -> float:
    """+1 when the file's knee angle is flexion positive (its larger excursion from 0 is
    positive), −1 when flexion is negative (gait2354's)."""
    x = np.asarray(knee_rad, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 1.0
    return 1.0 if np.percentile(x, 95) >= -np.percentile(x, 5) else -1.0


def reference_theta(columns: Mapping[str, np.ndarray], units: Mapping[str, str]) -> dict[str, dict]:
    """Per SPEC joint found in the file: ``theta`` (T,) rad in SPEC's convention, the
    ``columns`` used and the ``conversion`` (text); the knee from :data:`MODEL_KNEE_COLUMN` where
    ingest computed it (a ``reference_model``), else from ``knee_angle``."""
    out: dict[str, dict] = {}
    for joint in JOINTS:
        bases, text = CONVENTIONS[joint]
        found = next((r for r in (_column(columns, units, b) for b in bases) if r is not None), None)
        if found is None:
            continue
        x, names = found
        if joint == "knee" and MODEL_KNEE_COLUMN in columns:
            out[joint] = {"theta": np.asarray(columns[MODEL_KNEE_COLUMN], float), "columns": [MODEL_KNEE_COLUMN],
                          "conversion": "θ2 of the IK model's markers at the IK pose (hip, knee and ankle markers of "
                                        "the landmark map; docs/filtering_and_phases.md §2.2)"}
            continue
        if joint == "ankle":
            theta = math.pi / 2 - x
        elif joint == "knee":
            sign = knee_sign(x)
            theta = sign * x
            text = text.replace("±", "" if sign > 0 else "−") + (" (this file: flexion positive)" if sign > 0 else
                                                                   " (this file: flexion negative)")
        elif joint == "hip":
            theta = -x
        else:
            theta = x
        out[joint] = {"theta": theta, "columns": names, "conversion": text}
    return out


def compare(ours_rad: np.ndarray, reference_rad: np.ndarray) -> dict[str, float | int]:
    """Ours against the reference on the samples where both are finite, in degrees: the RMS of
    the difference, its mean (ours − reference) and the RMS after removing that mean."""
    d = np.degrees(np.asarray(ours_rad, float) - np.asarray(reference_rad, float))
    d = d[np.isfinite(d)]
    if d.size == 0:
        return {"rms_deg": math.nan, "mean_difference_deg": math.nan, "centred_rms_deg": math.nan, "samples": 0}
    mean = float(d.mean())
    return {"rms_deg": float(np.sqrt(np.mean(d * d))), "mean_difference_deg": mean,
            "centred_rms_deg": float(np.sqrt(np.mean((d - mean) ** 2))), "samples": int(d.size)}


# ------------------------------------------------------------------ our θ as OpenSim coordinates


def as_opensim_deg(theta_rad: np.ndarray, foot_pitch: np.ndarray | float = 0.0, *,
                   knee_flexion_positive: bool = True) -> dict[str, np.ndarray]:
    """Joint angles θ (T, 4), rad, as OpenSim's ``knee_angle``, ``hip_flexion``, ``ankle_angle``
    and ``lumbar_extension`` (T,), degrees (the inverse of :data:`CONVENTIONS`): knee_angle = θ2
    (−θ2 with ``knee_flexion_positive=False``, gait2354/2392), hip_flexion = −θ3, ankle_angle =
    90° − θ1 + φ_foot (``foot_pitch`` (T,) or a number, degrees, toe up positive; our model has no
    foot, 0 with the foot flat), lumbar_extension = θ4 — each up to the frames' constant."""
    th = np.degrees(np.asarray(theta_rad, float))
    knee = th[:, 1] if knee_flexion_positive else -th[:, 1]
    return {"knee_angle": knee, "hip_flexion": -th[:, 2], "ankle_angle": 90.0 - th[:, 0] + foot_pitch,
            "lumbar_extension": th[:, 3]}


def foot_pitch_deg(toe: np.ndarray, heel: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """(T,) pitch, degrees, of the heel → toe line (T, 3 each, lab frame, z up) in the sagittal
    plane of the horizontal ``forward`` axis (3,): toe up positive."""
    d = np.asarray(toe, float) - np.asarray(heel, float)
    return np.degrees(np.arctan2(d[:, 2], d @ np.asarray(forward, float)))


def compare_deg(time_s: np.ndarray, ours: np.ndarray, ref_time_s: np.ndarray, ref: np.ndarray,
                edge_s: float = 0.1) -> tuple[float, float, float]:
    """(RMS, RMS with the mean offset removed, mean offset ours − reference), degrees: ours
    (degrees) interpolated to the reference's times, less ``edge_s`` at each end of the reference
    (the filters' edges), samples where either is NaN left out (NaN when none is left)."""
    tr = np.asarray(ref_time_s, float)
    tol = 1e-6  # a sample printed as 0.1000000 or computed as 0.1 + 1e-17 is inside either way
    inner = (tr >= tr[0] + edge_s - tol) & (tr <= tr[-1] - edge_s + tol)
    d = np.interp(tr, np.asarray(time_s, float), np.asarray(ours, float), left=np.nan, right=np.nan)
    r = compare(np.radians(np.where(inner, d, np.nan)), np.radians(np.asarray(ref, float)))
    return r["rms_deg"], r["centred_rms_deg"], r["mean_difference_deg"]


# ------------------------------------------------------------------ the knee through the model


#: OpenSim's ground is y up (x forward, z right); SPEC's lab z up: (x, y, z) → (x, −z, y), the
#: rotation the OpenSim importer applies to the markers (plugins/sitstand-opensim).
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def model_knee_theta(model: OsimModel, columns: Mapping[str, np.ndarray], units: Mapping[str, str],
                     landmarks: Mapping[str, list[str]], forward: np.ndarray) -> dict[str, np.ndarray]:
    """θ2 (T,), rad, of the model's markers at the IK pose, per side ("R", "L") and their mean
    ("both"): the IK coordinates ``columns`` (name → (T,), ``units`` "deg"/"rad"/"m", an absent
    unit read as degrees for a rotation) put on ``model``; the hip, knee and ankle centres as the
    mean of that side's markers of ``landmarks`` (the recording's map: ``trochanter``, ``knee``,
    ``ankle`` lists) that the model has; θ2 = q2 − q1 in the sagittal plane of the lab's
    horizontal ``forward`` (3,), z up — the projection our kinematics use.

    A side whose landmarks the model lacks is left out; none at all is an error naming them."""
    coords = {}
    for name in model.coordinates:
        if name in columns:
            x = np.asarray(columns[name], float)
            rotational = name in model.rotational
            coords[name] = np.radians(x) if rotational and units.get(name, "deg") == "deg" else x
    f = np.asarray(forward, float)
    up = np.array([0.0, 0.0, 1.0])
    out: dict[str, np.ndarray] = {}
    for side in ("R", "L"):
        names = {lm: [x for x in landmarks.get(lm, []) if label_side(x) == side and x in model.markers]
                 for lm in ("ankle", "knee", "trochanter")}
        if not all(names.values()):
            continue
        pos = model.marker_positions(coords, [x for v in names.values() for x in v])
        pts = np.stack([np.mean([pos[x] @ _Y_UP_TO_Z_UP.T for x in names[lm]], axis=0)
                        for lm in ("ankle", "knee", "trochanter")], axis=1)   # (T, 3, 3) lab, z up
        q = segment_angles(np.stack([pts @ f, pts @ up], axis=-1))
        out[side] = np.angle(np.exp(1j * (q[:, 1] - q[:, 0])))
    if not out:
        raise SitstandError(f"{model.path}: the model has none of the hip, knee and ankle markers of the map "
                            f"({ {k: landmarks.get(k) for k in ('trochanter', 'knee', 'ankle')} }) on either side")
    out["both"] = np.mean([out[s] for s in ("R", "L") if s in out], axis=0)
    return out
