"""The 17 markers: sagittal positions from the joint angles and the body (:func:`_sagittal_markers`)
and their lab coordinates (:func:`_lab_markers`)."""

from __future__ import annotations

import math

import numpy as np

from sitstand_cli.signals.landmarks import pelvis_markers_for
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

from ._common import _DEG, MARKER_LABELS


# ============================================================================================
# markers


def _rot2(u: np.ndarray, ang: float) -> np.ndarray:
    c, s = math.cos(ang), math.sin(ang)
    return np.stack([c * u[..., 0] - s * u[..., 1], s * u[..., 0] + c * u[..., 1]], axis=-1)


#: Half distances between left and right markers (lateral offsets ±y), m.
_LATERAL_M = {"ASI": 0.12, "TRO": 0.17, "KNE": 0.14, "ANK": 0.13, "HEE": 0.11, "TOE": 0.12, "SHO": 0.19}
#: Pelvis depth (ASIS mid-point to SACR), m, and the forward axis tilt below the perpendicular
#: of the hip→L5/S1 segment (anterior pelvic tilt), rad.
PELVIS_DEPTH_M = 0.16
PELVIS_TILT_RAD = 10.0 * _DEG


def _sagittal_markers(theta: np.ndarray, seg: SegmentParams, foot: dict) -> dict[str, np.ndarray]:
    """Sagittal (x, z) positions (T, 2) of every marker, ankle joint at the origin."""
    jp = sk.joint_positions(theta, seg)
    q = sk.absolute_angles(theta)
    T = theta.shape[0]
    e3 = np.stack([np.cos(q[:, 2]), np.sin(q[:, 2])], axis=-1)
    e4 = np.stack([np.cos(q[:, 3]), np.sin(q[:, 3])], axis=-1)
    u = _rot2(e3, -math.pi / 2 - PELVIS_TILT_RAD)  # pelvis forward axis (SACR → ASIS)
    asis, sacr = pelvis_markers_for(jp[:, 3], u, PELVIS_DEPTH_M)
    n4 = _rot2(e4, -math.pi / 2)  # forward normal of the HAT
    ones = np.ones((T, 1))
    floor = -foot["ankle_height_m"]
    return {
        "ASI": asis, "SACR": sacr, "TRO": jp[:, 2], "KNE": jp[:, 1], "ANK": jp[:, 0],
        "HEE": ones * np.array([foot["heel_x_m"], floor + 0.035]),
        "TOE": ones * np.array([foot["toe_x_m"] - 0.03, floor + 0.025]),
        "SHO": jp[:, 4],
        "C7": jp[:, 4] + 0.05 * e4 - 0.07 * n4,
        "CLAV": jp[:, 4] - 0.04 * e4 + 0.07 * n4,
    }


def _lab_markers(sag: dict[str, np.ndarray], origin_m, facing_rad: float, ankle_height_m: float) -> np.ndarray:
    """(3, 17, T) lab positions in m: sagittal x → lab direction ``facing``, left = +y of the
    subject, z up; the ankle joint at ``origin_m`` (x, y) and ``ankle_height_m`` above the floor."""
    T = next(iter(sag.values())).shape[0]
    out = np.empty((3, len(MARKER_LABELS), T))
    c, s = math.cos(facing_rad), math.sin(facing_rad)
    for i, label in enumerate(MARKER_LABELS):
        key = label if label in ("SACR", "C7", "CLAV") else label[1:]
        side = 0.0 if key in ("SACR", "C7", "CLAV") else (1.0 if label[0] == "L" else -1.0)
        p = sag[key]
        y = side * _LATERAL_M.get(key, 0.0)
        out[0, i] = origin_m[0] + c * p[:, 0] - s * y
        out[1, i] = origin_m[1] + s * p[:, 0] + c * y
        out[2, i] = ankle_height_m + p[:, 1]
    return out
