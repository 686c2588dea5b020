"""Anatomical zero: joint angles referenced to the subject's own upright posture (issue 14).

The model (SPEC §3, §7) assumes upright standing is θ = (90°, 0, 0, 0): every muscle length
l = l° − Σ r (θ − θ_stand) and the gravity torques rest on it. Marker-based landmarks can break
that badly: on real pelvis markers (an OpenCap recording) the hip → L5/S1 line of the pelvis
template leans about 40° back when the person stands upright, so θ ≈ (82°, −0.5°, +39.8°,
−41.5°) at quiet standing. A real person also stands with a few degrees of ankle, knee and hip
flexion, which is posture, not an artefact (the synthetic subject stands at θ ≈ (84°, 10°, −6°,
−2°)).

So, per joint: the upright posture θ_up is measured — on a static standing trial
(``role = "static"``) where there is one, else on the quiet standing between the rises — and a
joint whose θ_up is further than ``min_deg`` (default 15°) from the model's is re-zeroed: its
offset is θ_up − θ_stand, subtracted from θ (and the absolute angles q shifted accordingly;
velocities and accelerations are unchanged). A joint within ``min_deg`` keeps its angles (offset
0): its standing posture is taken as real. ``min_deg = 0`` re-zeroes every joint (the classic
static-trial zero). See docs/filtering_and_phases.md §6.

Quiet standing (:func:`quiet_standing`): samples where the hip is within ``hip_band_m`` (3 cm)
of its standing height (99th percentile over the recording) and every one of the five sagittal
points moves slower than the speed limit, in runs of at least ``min_run_s`` (0.25 s). The limit
comes from the recording's own noise (:func:`quiet_speed_limit`): ``noise_factor`` (2) times the
speed of the fastest point in the stillest tenth of the recording (seated or standing, where
only the markers' noise moves them), never below ``max_speed_m_s`` (0.05 m/s, what marker-based
recordings need) nor above ``max_speed_cap_m_s`` (0.15 m/s: no one standing still moves a
joint faster; a recording in motion throughout, e.g. walking, then has none). Video-based
keypoints (OpenCap) jitter at a median 0.045 m/s, up to 0.08, while the person stands still.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitstand_cli.constants import JOINTS, LANDMARKS
from sitstand_cli.errors import SitstandError
from sitstand_cli.signals.filters import find_nan_runs

__all__ = [
    "ANATOMICAL_ZERO_MODES",
    "MODEL_STAND_RAD",
    "quiet_standing",
    "quiet_speed_limit",
    "AnatomicalZero",
    "anatomical_zero",
    "apply_offsets",
]

#: Values of ``--anatomical-zero``: auto (static trial, else quiet standing), static, standing, none.
ANATOMICAL_ZERO_MODES: tuple[str, ...] = ("auto", "static", "standing", "none")

#: The model's upright standing θ_stand (SPEC §3, §7), rad.
MODEL_STAND_RAD = np.radians([90.0, 0.0, 0.0, 0.0])


#: The stillest share of a recording whose speed is its noise floor (quiet_speed_limit).
STILL_SHARE = 0.10


def quiet_speed_limit(points_velocity: np.ndarray, *, max_speed_m_s: float = 0.05, noise_factor: float = 2.0,
                      max_speed_cap_m_s: float = 0.15) -> float:
    """The speed limit (m/s) of quiet standing for one recording: ``noise_factor`` × the
    ``STILL_SHARE`` (10th) percentile of the fastest point's speed, clipped to
    [``max_speed_m_s``, ``max_speed_cap_m_s``] (module docstring). ``points_velocity`` is
    (T, 5, 2), m/s."""
    speed = np.linalg.norm(np.asarray(points_velocity, float), axis=2).max(axis=1)
    speed = speed[np.isfinite(speed)]
    floor = float(np.percentile(speed, 100 * STILL_SHARE)) if speed.size else 0.0
    return float(min(max(noise_factor * floor, max_speed_m_s), max(max_speed_cap_m_s, max_speed_m_s)))


def quiet_standing(
    time_s: np.ndarray, points: np.ndarray, points_velocity: np.ndarray, theta: np.ndarray, *,
    max_speed_m_s: float = 0.05, hip_band_m: float = 0.03, min_run_s: float = 0.25, noise_factor: float = 2.0,
    max_speed_cap_m_s: float = 0.15,
) -> np.ndarray:
    """(T,) mask of the quiet-standing samples of one recording (see the module docstring).

    ``points`` and ``points_velocity`` are (T, 5, 2) sagittal points and their velocities (m,
    m/s); ``theta`` (T, 4) the joint angles (a sample needs all four finite). The speed limit is
    :func:`quiet_speed_limit` (``max_speed_cap_m_s = max_speed_m_s`` gives the fixed limit
    ``max_speed_m_s``)."""
    t = np.asarray(time_s, float)
    p = np.asarray(points, float)
    v = np.asarray(points_velocity, float)
    hip_z = p[:, LANDMARKS.index("hip"), 1]
    if not np.isfinite(hip_z).any():
        return np.zeros(t.shape, bool)
    top = np.nanpercentile(hip_z, 99.0)
    speed = np.linalg.norm(v, axis=2).max(axis=1)  # fastest of the five points
    limit = quiet_speed_limit(v, max_speed_m_s=max_speed_m_s, noise_factor=noise_factor,
                              max_speed_cap_m_s=max_speed_cap_m_s)
    with np.errstate(invalid="ignore"):
        mask = (hip_z > top - hip_band_m) & (speed < limit) & np.isfinite(np.asarray(theta, float)).all(axis=1)
    starts, lengths = find_nan_runs(mask)
    keep = np.zeros_like(mask)
    for s, k in zip(starts.tolist(), lengths.tolist()):
        if t[s + k - 1] - t[s] >= min_run_s:
            keep[s:s + k] = True
    return keep


@dataclass
class AnatomicalZero:
    """The subject's anatomical zero: what was measured and the offsets applied.

    ``offsets_rad`` (4,) is subtracted from θ; ``standing_rad`` (4,) the measured upright θ
    (NaN when none was found); ``rezeroed`` which joints were re-zeroed; ``source`` a sentence;
    ``samples`` the number of quiet-standing samples used."""

    offsets_rad: np.ndarray
    standing_rad: np.ndarray
    rezeroed: np.ndarray
    source: str
    samples: int
    min_deg: float
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        deg = lambda a: [None if not np.isfinite(x) else round(float(np.degrees(x)), 3) for x in a]  # noqa: E731
        return {"offsets_deg": dict(zip(JOINTS, deg(self.offsets_rad))),
                "standing_deg": dict(zip(JOINTS, deg(self.standing_rad))),
                "model_standing_deg": dict(zip(JOINTS, deg(MODEL_STAND_RAD))),
                "rezeroed": dict(zip(JOINTS, [bool(x) for x in self.rezeroed])),
                "source": self.source, "samples": int(self.samples), "min_deg": float(self.min_deg)}


def _none(source: str, min_deg: float, msgs: list[str] | None = None) -> AnatomicalZero:
    nan = np.full(4, np.nan)
    return AnatomicalZero(np.zeros(4), nan, np.zeros(4, bool), source, 0, min_deg, list(msgs or []))


def anatomical_zero(
    static: list[tuple[str, np.ndarray]], standing: list[tuple[str, np.ndarray]], mode: str = "auto",
    min_deg: float = 15.0,
) -> AnatomicalZero:
    """The offsets from the static trials' θ samples (``static``: (name, (N, 4)) quiet samples)
    or, without one (``auto``) or by choice (``standing``), from the quiet-standing samples of
    the sit-to-stand recordings (``standing``, same shape). θ_up is the median over all samples
    of the chosen kind. ``none``: zero offsets. ``static`` without a static trial is an error;
    no quiet standing found gives zero offsets and a warning."""
    if mode not in ANATOMICAL_ZERO_MODES:
        raise SitstandError(f"invalid value {mode!r} for anatomical_zero: expected one of {', '.join(ANATOMICAL_ZERO_MODES)}")
    if mode == "none":
        return _none("none (switched off)", min_deg)
    static = [(n, np.asarray(a, float)) for n, a in static if len(a)]
    standing = [(n, np.asarray(a, float)) for n, a in standing if len(a)]
    if mode == "static" and not static:
        raise SitstandError("--anatomical-zero static needs a recording with role = \"static\" (markers, the subject "
                            "standing still) in subject.toml, with quiet standing found in it")
    use_static = mode in ("auto", "static") and bool(static)
    chosen = static if use_static else standing
    if not chosen:
        msg = ("anatomical zero: no quiet standing found (hip within 3 cm of its top height, all points slower than "
               "the recording's noise-based limit, 0.05–0.15 m/s, for ≥ 0.25 s) and no static trial: joint angles left "
               "as measured, none re-zeroed (record a static standing trial, role = \"static\", or a few seconds "
               "of standing still)")
        return _none("none found", min_deg, [msg])
    samples = np.concatenate([a for _, a in chosen], axis=0)
    up = np.median(samples, axis=0)
    d = up - MODEL_STAND_RAD
    rezero = np.abs(d) > np.radians(min_deg)
    offsets = np.where(rezero, d, 0.0)
    names = ", ".join(n for n, _ in chosen)
    source = (f"static trial ({names})" if use_static else f"quiet standing in the sit-to-stand recordings ({names})")
    msgs = []
    if rezero.any():
        joints = ", ".join(f"{j} {np.degrees(o):+.1f}°" for j, o, r in zip(JOINTS, offsets, rezero) if r)
        msgs.append(f"anatomical zero from the {source}: re-zeroed {joints} (upright standing further than "
                    f"{min_deg:g}° from the model's θ = (90°, 0, 0, 0): a landmark artefact)")
    return AnatomicalZero(offsets, up, rezero, source, int(samples.shape[0]), float(min_deg), msgs)


def apply_offsets(theta: np.ndarray, q: np.ndarray, offsets_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """θ − offsets and the matching absolute angles q − cumsum(offsets) ((T, 4) each)."""
    o = np.asarray(offsets_rad, float)
    return np.asarray(theta, float) - o, np.asarray(q, float) - np.cumsum(o)
