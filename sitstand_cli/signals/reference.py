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
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ..constants import JOINTS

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
    ``columns`` used and the ``conversion`` (text)."""
    out: dict[str, dict] = {}
    for joint in JOINTS:
        bases, text = CONVENTIONS[joint]
        found = next((r for r in (_column(columns, units, b) for b in bases) if r is not None), None)
        if found is None:
            continue
        x, names = found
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
