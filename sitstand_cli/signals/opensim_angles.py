"""Our sagittal joint angles in OpenSim's coordinates, and their comparison with an IK result.

SPEC §3's joint angles (θ1 = q1, θk = qk − q(k−1), segment angles from the forward horizontal,
counter-clockwise; upright θ = (90°, 0, 0, 0)) and OpenSim's coordinates are both seen from the
subject's right, forward to the right, counter-clockwise positive (OpenSim rotates about its +z,
which points to the subject's right). Up to one constant per joint — where each definition puts
its zero — they map as (docs/filtering_and_phases.md §2.2, measured there):

* ``knee_angle`` (flexion positive: Rajagopal, Lai–Arnold, OpenCap) = θ2; gait2354/2392 count
  flexion negative: −θ2 (``knee_flexion_positive=False``);
* ``hip_flexion`` = −θ3 (our pelvis line is hip → L5/S1, OpenSim's pelvis frame the ASIS/PSIS
  plane: a constant);
* ``ankle_angle`` (dorsiflexion positive) = 90° − θ1 + φ_foot, φ_foot the pitch of the heel →
  toe line (toe up positive); our model has no foot (its feet are flat on the floor), so
  without a foot pitch φ_foot = 0;
* ``lumbar_extension`` = θ4.
"""

from __future__ import annotations

import numpy as np

__all__ = ["as_opensim_deg", "foot_pitch_deg", "compare_deg"]


def as_opensim_deg(theta_rad: np.ndarray, foot_pitch: np.ndarray | float = 0.0, *,
                   knee_flexion_positive: bool = True) -> dict[str, np.ndarray]:
    """Joint angles θ (T, 4), rad, as OpenSim's ``knee_angle``, ``hip_flexion``, ``ankle_angle``
    and ``lumbar_extension`` (T,), degrees; ``foot_pitch`` (T,) or a number, degrees."""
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
    interpolated to the reference's times, less ``edge_s`` at each end of the reference (the
    filters' edges), samples where either is NaN left out (NaN when none is left)."""
    tr = np.asarray(ref_time_s, float)
    inner = (tr >= tr[0] + edge_s) & (tr <= tr[-1] - edge_s)
    d = np.interp(tr, np.asarray(time_s, float), np.asarray(ours, float), left=np.nan, right=np.nan) - np.asarray(ref, float)
    d = d[inner & np.isfinite(d)]
    if not d.size:
        return (float("nan"),) * 3
    return float(np.sqrt(np.mean(d ** 2))), float(np.std(d)), float(np.mean(d))
