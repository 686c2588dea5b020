"""Force platforms to the chain's seat and foot forces (SPEC §1 axes: x forward, z up).

An importer gives each platform's force ON THE BODY and its centre of pressure in the file's lab
axes (:class:`~sitstand_cli.recording.Platform`). A site (``seat`` or ``foot``) may be the sum of
several plates (``[force] foot = "platform:1+3"``):

* force = the sum of the plates' forces (N, lab axes);
* centre of pressure = the plates' CoPs weighted by their loads along their normals (plates
  without a defined CoP, i.e. carrying < their ``cop_min_n``, count with weight 0); NaN when no
  plate of the site is loaded. This is exact for coplanar horizontal plates and ignores the free
  moments otherwise;
* Fz = the lab-vertical component (lab +z, as the kinematics; a plate whose surface is tilted by
  more than :data:`MAX_TILT_DEG` from the horizontal is refused: the file's lab is then probably
  y-up, or the plate is not a seat/floor plate);
* Fx = the component along the forward axis: ``[force] forward`` of the subject file (a lab axis)
  or else the one the kinematics finds from the same recording's markers
  (:func:`sitstand_cli.signals.kinematics.find_forward`), so that forces and angles share one x.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import SitstandError
from ..recording import MarkerStream, Platform

#: Largest tilt of a plate's surface from the lab horizontal accepted for seat/foot forces, deg.
MAX_TILT_DEG = 20.0
_AXES = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0)}


def forward_axis(axis: str) -> np.ndarray:
    """The unit vector of a lab axis name ("+x", "-x", "+y", "-y")."""
    if axis not in _AXES:
        raise SitstandError(f"invalid forward axis {axis!r}: expected one of {', '.join(_AXES)}")
    return np.array(_AXES[axis])


def forward_from_markers(markers: MarkerStream | None, landmark_map: Mapping[str, Sequence[str]] | None,
                         where: str) -> tuple[np.ndarray, str]:
    """The kinematics' forward axis of a recording's markers, and the method that found it.

    Only the landmarks :func:`~sitstand_cli.signals.kinematics.find_forward` uses are needed (the pelvis,
    the shoulders when present, toes and heels), so a recording without, say, ankle markers still
    gives its forward direction.
    """
    from ..signals.kinematics import DEFAULT_LANDMARK_MAP, _group_mean, find_forward

    hint = "give [force] forward = \"+x\" (or -x, +y, -y) in subject.toml"
    if markers is None:
        raise SitstandError(f"{where}: platform forces need the forward direction, and the recording has no "
                            f"markers to find it; {hint}")
    x, labels = markers.positions_m, list(markers.labels)
    index = {lab: i for i, lab in enumerate(labels)}
    lm: dict[str, np.ndarray] = {}
    for name in ("asis", "posterior", "shoulder"):
        tried = list((landmark_map or {}).get(name) or DEFAULT_LANDMARK_MAP[name])
        idx = [index[lab] for lab in tried if lab in index and np.isfinite(x[:, index[lab], 0]).any()]
        if idx:
            lm[name] = _group_mean(x, idx)
        elif name != "shoulder":
            raise SitstandError(f"{where}: platform forces need the forward direction, and none of the "
                                f"{name} markers {tried} has data; {hint}")
        else:
            lm[name] = np.full((x.shape[0], 3), np.nan)
    try:
        with warnings.catch_warnings():  # all-NaN shoulders: find_forward's motion test is then skipped
            warnings.simplefilter("ignore", RuntimeWarning)
            return find_forward(lm, x, labels)
    except SitstandError as exc:
        raise SitstandError(f"{where}: platform forces need the forward direction ({exc}); {hint}") from None


def site_force(plates: Sequence[Platform], numbers: Sequence[int], forward: np.ndarray,
               where: str, errors: Mapping[str, str] | None = None) -> dict[str, np.ndarray]:
    """Fx (forward), Fz (up), the lab force (T, 3) and the combined CoP (T, 3) of plates ``numbers``.

    ``errors``: platform number (str) -> why the importer could not compute it (for the message).
    """
    by_number = {p.number: p for p in plates}
    errors = errors or {}
    for n in numbers:
        if n not in by_number and str(n) in errors:
            raise SitstandError(f"{where}: platform {n} could not be computed as forces ({errors[str(n)]})")
    if not plates:
        raise SitstandError(f"{where}: the file has no force platforms computed as forces "
                            f"(FORCE_PLATFORM:USED is 0, or they could not be computed)")
    chosen = []
    for n in numbers:
        if n not in by_number:
            raise SitstandError(f"{where}: platform {n} not found; the file has platforms "
                                f"{', '.join(str(k) for k in sorted(by_number))}")
        plate = by_number[n]
        tilt = np.degrees(np.arccos(min(1.0, abs(float(plate.normal[2])))))
        if tilt > MAX_TILT_DEG:
            raise SitstandError(f"{where}: platform {n}'s surface is tilted {tilt:.0f}° from the lab horizontal "
                                f"(normal {np.round(plate.normal, 2).tolist()}); sitstand takes lab +z as up")
        chosen.append(plate)
    shapes = {p.force_n.shape for p in chosen}
    if len(shapes) != 1:
        raise SitstandError(f"{where}: platforms {'+'.join(map(str, numbers))} have different sample counts")
    force = np.sum([p.force_n for p in chosen], axis=0)
    weights = np.stack([np.where(np.isfinite(p.cop_m[:, 0]), p.force_n @ p.normal, 0.0) for p in chosen])  # (P, T)
    cops = np.stack([np.nan_to_num(p.cop_m) for p in chosen])  # (P, T, 3)
    total = weights.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cop = np.einsum("pt,ptk->tk", weights, cops) / total[:, None]
    cop[np.abs(total) < 1e-12] = np.nan
    f = np.asarray(forward, float).copy()
    f[2] = 0.0
    f /= np.linalg.norm(f)
    return {"Fx": force @ f, "Fz": force[:, 2].copy(), "force_lab": force, "cop_lab": cop,
            "time_s": chosen[0].time_s, "rate_hz": np.float64(chosen[0].rate_hz)}
