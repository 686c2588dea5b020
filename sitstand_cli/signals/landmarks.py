"""Marker-to-landmark geometry in the sagittal plane (SPEC §3).

The hip joint centre is the trochanter markers' midpoint when they exist; otherwise it, and the
lumbar joint (L5/S1), are estimated from the pelvis markers with one fixed sagittal template:

* ``O``  = mid-point of the anterior superior iliac spines (LASI, RASI), projected;
* ``S``  = posterior pelvis point: SACR, or the mid-point of LPSI and RPSI;
* ``u``  = unit vector from S to O (the pelvis's forward axis), ``w`` = ``u`` turned +90°
  (counter-clockwise in the x–z plane, so upward when the pelvis is level);
* ``D``  = |O − S|, the pelvis depth.

Then  landmark = O + D · (a·u + b·w)  with the coefficients below. They are a sagittal
simplification of regressions on pelvis landmarks (Harrington et al. 2007 for the hip joint
centre, about 0.24 D behind and 0.30 × pelvis width below the ASIS line; Reed, Manary &
Schneider 1999 for L5/S1, anterior–superior of the sacral marker). The synthetic subject places
its pelvis markers with the inverse of the same template, so the estimate is exact there; on
real data its error is that of the regressions (of the order of 1–2 cm).
"""

from __future__ import annotations

import numpy as np

#: (a, b) coefficients of L5/S1 in the pelvis template: O + D (a u + b w).
LUMBAR_TEMPLATE: tuple[float, float] = (-0.70, 0.20)
#: (a, b) coefficients of the hip joint centre in the pelvis template.
HIP_TEMPLATE: tuple[float, float] = (-0.24, -0.62)


def _rot90(u: np.ndarray) -> np.ndarray:
    """Turn 2-D vectors (..., 2) by +90° (counter-clockwise in x–z)."""
    return np.stack([-u[..., 1], u[..., 0]], axis=-1)


def pelvis_frame(asis_mid: np.ndarray, posterior: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit axes ``u``, ``w`` and depth ``D`` of the pelvis from sagittal points (..., 2)."""
    d = np.asarray(asis_mid, float) - np.asarray(posterior, float)
    depth = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d / depth[..., None]
    return u, _rot90(u), depth


def from_template(asis_mid: np.ndarray, posterior: np.ndarray, coeffs: tuple[float, float]) -> np.ndarray:
    """A landmark (..., 2) from the pelvis template coefficients ``(a, b)``."""
    u, w, depth = pelvis_frame(asis_mid, posterior)
    a, b = coeffs
    return np.asarray(asis_mid, float) + depth[..., None] * (a * u + b * w)


def lumbar_from_pelvis(asis_mid: np.ndarray, posterior: np.ndarray) -> np.ndarray:
    """L5/S1 estimate (..., 2) from the ASIS mid-point and SACR (or mid-PSIS)."""
    return from_template(asis_mid, posterior, LUMBAR_TEMPLATE)


def hip_from_pelvis(asis_mid: np.ndarray, posterior: np.ndarray) -> np.ndarray:
    """Hip joint centre estimate (..., 2) when no trochanter markers exist."""
    return from_template(asis_mid, posterior, HIP_TEMPLATE)


def pelvis_markers_for(lumbar: np.ndarray, u: np.ndarray, depth_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`lumbar_from_pelvis`: ASIS mid-point and SACR (..., 2) that put L5/S1 at
    ``lumbar`` for a pelvis forward axis ``u`` (unit, (..., 2)) and depth ``depth_m``."""
    u = np.asarray(u, float)
    w = _rot90(u)
    a, b = LUMBAR_TEMPLATE
    asis_mid = np.asarray(lumbar, float) - depth_m * (a * u + b * w)
    sacr = asis_mid - depth_m * u
    return asis_mid, sacr
