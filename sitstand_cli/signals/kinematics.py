"""Sagittal kinematics from 3-D markers (SPEC §3).

Chain: marker labels → landmarks (:data:`DEFAULT_LANDMARK_MAP`, left/right averaged) → forward
axis (from the data, or given) → the 5 sagittal points (ankle, knee, hip, lumbar, shoulder) in
(x forward, z up) → segment angles q (atan2 of each segment vector, unwrapped in time) → joint
angles θ (θ1 = q1, θk = qk − q(k−1)) → first and second time derivatives.

Derivatives are Savitzky–Golay derivatives (``scipy.signal.savgol_filter``, degree 5, window
``derivative_window_s`` = 0.25 s by default, 51 samples at 200 Hz) of the already low-passed
signals. The window is chosen for the second derivative: the 10 Hz marker filter leaves
millimetre noise whose second derivative, (2π·10 Hz)² × 1 mm ≈ 4 m/s², swamps the joint
accelerations (on the synthetic subject a 0.05 s window gave ankle-torque errors of 45 % of
peak); 0.25 s / degree 5 has an effective cut-off near 6 Hz and a flat passband below it
(relative error of the second derivative 0.8 % at 2 Hz, 3.6 % at 3 Hz, 21 % at 5 Hz —
sit-to-stand kinematics lie below ~3 Hz);
``derivative="gradient"`` uses second-order central differences (``numpy.gradient``) instead
(7e-4 / 1.3e-3). Both assume
the marker filter already removed the noise (see ``docs/filtering_and_phases.md``).

Angles by default (``angles="auto"``): the chain fit below while the ankle stays put (planted
feet, the model's), per-segment angles where it moves (docs/filtering_and_phases.md §2.2).
The chain fit (``angles="chain-fit"``): the model chain (fixed ankle, constant lengths, or
lengths fitted to the posture where skin markers slide: ``chain_lengths``) is
fitted to all the points by least squares (:func:`chain_fit_angles`), and the angle derivatives
are central differences of the angles low-passed a second time at 5 Hz (4th-order Butterworth
per pass, zero-phase; ``angle_lowpass_hz``) — the point velocities used for the phases keep the
Savitzky–Golay estimate above. On the synthetic subject (1 mm marker noise) per-segment atan2
angles with the 0.25 s Savitzky–Golay θ̈ gave ankle-torque errors of 14–21 % of peak (the ankle
and knee markers' noise, carried up the chain, dominated); the chain fit with the 5 Hz
derivative low-pass gives 2.9–4.3 % (knee, hip, lumbar ≤ 1.5 %), torques compared at the same
instants. No derivative filter alone
got below ≈ 7 %: the ankle torque needs θ̈ content up to ≈ 5–6 Hz, where the noise already
dominates.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from scipy.signal import savgol_filter

from sitstand_cli.signals import landmarks
from sitstand_cli.constants import LANDMARKS, SEGMENTS
from sitstand_cli.errors import SitstandError, SitstandWarning, check_option

__all__ = [
    "DEFAULT_LANDMARK_MAP",
    "Kinematics",
    "sagittal_kinematics",
    "find_forward",
    "landmark_positions",
    "segment_angles",
    "joint_angles",
    "time_derivative",
    "chain_fit_angles",
    "posture_lengths",
    "sagittal_points_from_angles",
]

#: Marker labels of each landmark (Helen Hayes / Plug-in Gait). Every label of a list that is
#: present is averaged (left/right); "trochanter" is optional (hip from the pelvis otherwise);
#: "posterior" is SACR and/or the PSIS pair (mid-PSIS ≈ SACR).
DEFAULT_LANDMARK_MAP: dict[str, list[str]] = {
    "ankle": ["LANK", "RANK"],
    "knee": ["LKNE", "RKNE"],
    "trochanter": ["LTRO", "RTRO", "LGT", "RGT"],
    "asis": ["LASI", "RASI"],
    "posterior": ["SACR", "LPSI", "RPSI"],
    "shoulder": ["LSHO", "RSHO"],
    "thorax": ["C7", "CLAV"],
}
#: "thorax" (C7 / CLAV, optional) is a rigid point of HAT used only by the chain fit.
OPTIONAL_LANDMARKS = ("trochanter", "thorax")
#: Foot markers used for the forward direction when present (toe − heel).
TOE_LABELS = ("LTOE", "RTOE")
HEEL_LABELS = ("LHEE", "RHEE")

VERTICAL = np.array([0.0, 0.0, 1.0])
#: chain_lengths="auto" fits the lengths to the posture when the posture explains at least this
#: much length change (1st–99th percentile) in a segment: 15–23 mm with markers sliding 15–20 mm
#: per 90° of flexion, ≤ 4 mm with random keypoint errors of 8 mm (docs/filtering_and_phases.md §2.1).
POSTURE_LENGTH_RANGE_M = 0.008
#: angles="auto" fits the chain (fixed ankle, SPEC §6) while the ankle's SD over the recording
#: stays below this; above it the feet are not planted (walking, stepping) and the per-segment
#: angles are used (docs/filtering_and_phases.md §2.2: measured against OpenSim IK).
ANKLE_PLANTED_SD_M = 0.01


@dataclass
class Kinematics:
    """Sagittal kinematics of one recording (SI units, time first).

    Attributes
    ----------
    time_s : (T,) time, s.
    forward : (3,) unit forward axis in the lab frame (horizontal); ``vertical`` is lab +z.
    forward_method : how ``forward`` was found ("given", "toe-heel", "motion", "pelvis").
    points : (T, 5, 2) ankle, knee, hip, lumbar, shoulder in (x forward, z up), m.
    points_velocity : (T, 5, 2) their time derivatives, m/s.
    segment_length_m : (4,) median over time of shank, thigh, pelvis, HAT lengths, m.
    segment_length_sd_m : (4,) their SD over time, m.
    q, dq, ddq : (T, 4) absolute segment angles (rad, from the forward horizontal, CCW) and
        derivatives (rad/s, rad/s²).
    theta, dtheta, ddtheta : (T, 4) joint angles θ and derivatives.
    labels_used : landmark → marker labels found and averaged.
    hip_method : "trochanter" or "pelvis template".
    warnings : non-fatal conditions (also issued as SitstandWarning).
    """

    time_s: np.ndarray
    forward: np.ndarray
    forward_method: str
    points: np.ndarray
    points_velocity: np.ndarray
    segment_length_m: np.ndarray
    segment_length_sd_m: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    labels_used: dict[str, list[str]]
    hip_method: str
    warnings: list[str] = field(default_factory=list)
    #: the segment lengths of the chain fit: "median" or "posture" ("" for angles="segment")
    chain_lengths: str = ""
    #: the angle method used: "chain-fit" or "segment" (what angles="auto" chose), and for
    #: "segment" whether the two legs' angles were averaged ("segment, per side")
    angles: str = ""

    @property
    def shoulder_vx_m_s(self) -> np.ndarray:
        """(T,) forward velocity of the shoulder, m/s (phase 1)."""
        return self.points_velocity[:, LANDMARKS.index("shoulder"), 0]

    @property
    def shoulder_vz_m_s(self) -> np.ndarray:
        """(T,) vertical velocity of the shoulder, m/s (phase 4)."""
        return self.points_velocity[:, LANDMARKS.index("shoulder"), 1]

    @property
    def knee_x_m(self) -> np.ndarray:
        """(T,) forward position of the knee, m (phase 3)."""
        return self.points[:, LANDMARKS.index("knee"), 0]


# ------------------------------------------------------------------------------ landmark lookup


def _group_mean(positions: np.ndarray, idx: Sequence[int]) -> np.ndarray:
    """Mean over the markers ``idx`` (T, 3); at samples where some are missing, the present ones
    are shifted by their median offset from the mean (measured where all are present), so the
    average does not jump when one side drops out."""
    p = positions[:, list(idx), :]  # (T, k, 3)
    if len(idx) == 1:
        return p[:, 0, :].copy()
    ok = np.all(np.isfinite(p), axis=2)  # (T, k)
    if ok.all():
        return p.mean(axis=1)
    full = np.all(ok, axis=1)
    mean = np.full(p.shape[::2], np.nan)
    if full.any():
        mean_full = p[full].mean(axis=1)  # (Tf, 3)
        offset = np.median(p[full] - mean_full[:, None, :], axis=0)  # (k, 3)
    else:
        offset = np.zeros((len(idx), 3))
    shifted = np.where(ok[..., None], p - offset[None], np.nan)
    n_ok = ok.sum(axis=1)
    some = n_ok > 0
    mean[some] = np.nansum(shifted[some], axis=1) / n_ok[some, None]
    return mean


def landmark_positions(
    positions: np.ndarray, labels: Sequence[str], landmark_map: Mapping[str, Sequence[str]] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, list[str]]]:
    """3-D positions (T, 3) of each landmark of the map, averaging the labels present.

    A required landmark none of whose labels is in ``labels`` (or whose markers are all NaN)
    raises SitstandError naming the landmark and the labels tried. Optional ones (trochanter)
    are left out.
    """
    lmap = dict(DEFAULT_LANDMARK_MAP)
    if landmark_map:
        unknown = sorted(set(landmark_map) - set(DEFAULT_LANDMARK_MAP))
        if unknown:
            raise SitstandError(
                f"landmark map: unknown landmark(s) {unknown}: expected some of {sorted(DEFAULT_LANDMARK_MAP)}"
            )
        lmap.update({k: list(v) for k, v in landmark_map.items()})
    index = {lab: i for i, lab in enumerate(labels)}
    out, used = {}, {}
    for name, tried in lmap.items():
        idx = [index[lab] for lab in tried if lab in index and np.any(np.isfinite(positions[:, index[lab], 0]))]
        if not idx:
            if name in OPTIONAL_LANDMARKS:
                continue
            raise SitstandError(
                f"landmark {name!r}: none of the marker labels {list(tried)} found with data in the recording "
                f"(map other labels in subject.toml [markers]: {name} = [\"LABEL\", ...])"
            )
        out[name] = _group_mean(positions, idx)
        used[name] = [labels[i] for i in idx]
    return out, used


#: A side in a marker label: "r_knee", "L.ASIS", "Left knee", "knee_R" (a separator after or
#: before the letter), or "RKNE", "LHJC", "RKnee" (an upper-case L/R before an upper-case letter).
_SIDE_PATTERNS = (re.compile(r"^(left|right|l|r)[_.\s-]", re.I), re.compile(r"^([LR])(?=[A-Z])"),
                  re.compile(r"[_.\s-](left|right|l|r)$", re.I), re.compile(r"^(left|right)(?=[a-z])", re.I))


def label_side(label: str) -> str | None:
    """"L", "R" or None: the body side a marker label names (after a ``Subject:`` prefix and an
    OpenCap ``_study`` suffix are dropped)."""
    text = re.sub(r"[_.\s-]*study$", "", label.split(":")[-1], flags=re.I)
    for pattern in _SIDE_PATTERNS:
        m = pattern.search(text)
        if m:
            return m.group(1)[0].upper()
    return None


def _side_points(positions: np.ndarray, labels: Sequence[str], used: Mapping[str, list[str]], proj,
                 hip_shared: np.ndarray, lumbar: np.ndarray, shoulder: np.ndarray) -> dict[str, np.ndarray]:
    """Per side ("L", "R"), the 5 sagittal points (T, 5, 2) of that leg (its ankle, knee and,
    with trochanter markers, hip; the template hip otherwise) under the shared lumbar and
    shoulder — when both legs have their own ankle and knee markers (and hip markers if any);
    else {}."""
    index = {lab: i for i, lab in enumerate(labels)}
    legs = ("ankle", "knee") + (("trochanter",) if "trochanter" in used else ())
    out = {}
    for side in ("L", "R"):
        pts = {}
        for name in legs:
            idx = [index[lab] for lab in used[name] if label_side(lab) == side]
            if not idx:
                return {}
            pts[name] = proj(_group_mean(positions, idx))
        hip = pts.get("trochanter", hip_shared)
        out[side] = np.stack([pts["ankle"], pts["knee"], hip, lumbar, shoulder], axis=1)
    return out


# ------------------------------------------------------------------------------------ forward


def find_forward(
    lm: Mapping[str, np.ndarray], positions: np.ndarray | None = None, labels: Sequence[str] | None = None,
) -> tuple[np.ndarray, str]:
    """Horizontal unit forward axis (3,) and the method used.

    1. "toe-heel": median horizontal direction of toe − heel when LTOE/RTOE and LHEE/RHEE exist;
    2. "motion": the principal horizontal direction of the shoulder and hip-region (ASIS)
       excursion when the motion is clearly one-dimensional (SD along the major axis ≥ 5 cm and
       ≥ 2× the SD across it) — standing up moves the trunk forward and back;
    3. "pelvis": otherwise the median horizontal direction from the posterior pelvis to the ASIS.
    The sign of 1 and 2 is taken from the pelvis direction (ASIS are in front of the sacrum).
    """
    def horiz(v: np.ndarray) -> np.ndarray:
        h = np.array(v, float)
        h[..., 2] = 0.0
        return h

    pelvis = np.nanmedian(horiz(lm["asis"] - lm["posterior"]), axis=0)
    n_pelvis = np.linalg.norm(pelvis)
    if not np.isfinite(n_pelvis) or n_pelvis == 0:
        raise SitstandError("forward direction: the pelvis markers (ASIS, posterior) give no horizontal direction; give forward")
    pelvis = pelvis / n_pelvis

    if positions is not None and labels is not None:
        index = {lab: i for i, lab in enumerate(labels)}
        toes = [index[x] for x in TOE_LABELS if x in index]
        heels = [index[x] for x in HEEL_LABELS if x in index]
        if toes and heels:
            d = np.nanmedian(horiz(np.nanmean(positions[:, toes], axis=1) - np.nanmean(positions[:, heels], axis=1)), axis=0)
            nd = np.linalg.norm(d)
            if np.isfinite(nd) and nd > 0:
                d = d / nd
                return (d if d @ pelvis >= 0 else -d), "toe-heel"

    pts = np.concatenate([horiz(lm["shoulder"]), horiz(lm["asis"])], axis=0)[:, :2]
    n_sh = lm["shoulder"].shape[0]
    centred = np.concatenate([pts[:n_sh] - np.nanmean(pts[:n_sh], axis=0), pts[n_sh:] - np.nanmean(pts[n_sh:], axis=0)])
    centred = centred[np.all(np.isfinite(centred), axis=1)]
    if centred.shape[0] > 2:
        cov = centred.T @ centred / centred.shape[0]
        evals, evecs = np.linalg.eigh(cov)
        sd_major, sd_minor = np.sqrt(max(evals[1], 0)), np.sqrt(max(evals[0], 0))
        if sd_major >= 0.05 and sd_major >= 2.0 * sd_minor:
            d = np.array([evecs[0, 1], evecs[1, 1], 0.0])
            return (d if d @ pelvis >= 0 else -d), "motion"
    return pelvis, "pelvis"


# ------------------------------------------------------------------------------------ angles


def segment_angles(points: np.ndarray) -> np.ndarray:
    """Absolute segment angles q (T, 4), rad, of the 4 segments between the 5 sagittal points
    (T, 5, 2): atan2(dz, dx), unwrapped in time, each series shifted by a multiple of 2π so its
    median lies in [−90°, 270°) (upright = 90°; a thigh pointing backwards ≈ 180°, not −180°)."""
    seg = np.diff(np.asarray(points, float), axis=1)  # (T, 4, 2)
    q = np.arctan2(seg[..., 1], seg[..., 0])
    return _unwrap_nan(q, centre=np.pi / 2)


def joint_angles(q: np.ndarray) -> np.ndarray:
    """Joint angles θ (T, 4): θ1 = q1, θk = qk − q(k−1) (SPEC §3), each series shifted by a
    multiple of 2π so that its median lies in [−180°, 180°) (θ1 in [−90°, 270°))."""
    q = np.asarray(q, float)
    th = np.concatenate([q[:, :1], np.diff(q, axis=1)], axis=1)
    med = np.nanmedian(th, axis=0)
    centre = np.array([np.pi / 2, 0.0, 0.0, 0.0])
    shift = -2 * np.pi * np.round((med - centre) / (2 * np.pi))
    return th + shift


def _unwrap_nan(a: np.ndarray, centre: float) -> np.ndarray:
    """np.unwrap along time of each column, across NaN gaps (the gap is bridged by the
    smallest jump), then shifted so each column's median is within ±π of ``centre``."""
    out = np.full_like(a, np.nan)
    for k in range(a.shape[1]):
        ok = np.isfinite(a[:, k])
        if not ok.any():
            continue
        u = np.unwrap(a[ok, k])
        med = np.median(u)
        u = u - 2 * np.pi * np.round((med - centre) / (2 * np.pi))
        out[ok, k] = u
    return out


def time_derivative(
    x: np.ndarray, time_s: np.ndarray, deriv: int, method: str = "savgol", window_s: float = 0.25, polyorder: int = 5,
) -> np.ndarray:
    """``deriv``-th time derivative (1 or 2) along axis 0 of (T, ...) samples.

    ``"savgol"``: Savitzky–Golay of degree ``polyorder`` over ``window_s`` (rounded to an odd
    number of samples ≥ polyorder + 2, shortened to the recording when it is longer; uniform
    sampling required). ``"gradient"``: central
    differences, applied ``deriv`` times (non-uniform time allowed). NaN spreads to the
    samples whose window (savgol) or neighbours (gradient) include it.
    """
    check_option("derivative", method, ["savgol", "gradient"])
    t = np.asarray(time_s, float)
    x = np.asarray(x, float)
    if method == "gradient":
        y = x
        for _ in range(deriv):
            y = np.gradient(y, t, axis=0)
        return y
    dt = np.diff(t)
    h = float(np.mean(dt))
    if np.max(np.abs(dt - h)) > 1e-6 * h:
        raise SitstandError("derivative='savgol' needs uniformly sampled markers; use derivative='gradient'")
    n = int(round(window_s / h))
    n_min = polyorder + 2 + (polyorder % 2 == 1)  # smallest odd window > polyorder + 1
    n = max(n + (n % 2 == 0), n_min)
    if n > x.shape[0]:  # a recording shorter than the window: the longest odd window that fits
        n = x.shape[0] - (x.shape[0] % 2 == 0)
        if n < n_min:
            raise SitstandError(f"the recording has {x.shape[0]} samples: too short for a degree-{polyorder} "
                                f"Savitzky–Golay derivative (at least {n_min} needed)")
    return savgol_filter(x, n, polyorder, deriv=deriv, delta=h, axis=0, mode="interp")


def _local_coords(origin: np.ndarray, q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Median over time of the coordinates (2,) of points ``p`` (T, 2) in the frame of a segment
    with lower end ``origin`` (T, 2) and angle ``q`` (T,): along the segment, then +90° from it."""
    e = np.stack([np.cos(q), np.sin(q)], axis=-1)
    d = p - origin
    return np.nanmedian(np.stack([(d * e).sum(-1), e[:, 0] * d[:, 1] - e[:, 1] * d[:, 0]], axis=-1), axis=0)


def posture_lengths(points: np.ndarray) -> np.ndarray:
    """Segment lengths (T, 4) as a linear function of the joint angles at the segment's ends,
    fitted by least squares to the measured lengths: the systematic part of their variation
    (skin sliding over a joint as it flexes), without the random part. Shank: θ1, θ2; thigh:
    θ2, θ3; pelvis: θ3, θ4; HAT: θ4. A segment with fewer than 10 complete samples keeps its
    median length."""
    P = np.asarray(points, float)
    measured = np.linalg.norm(np.diff(P, axis=1), axis=2)  # (T, 4)
    theta = joint_angles(segment_angles(P))
    out = np.broadcast_to(np.nanmedian(measured, axis=0), measured.shape).copy()
    for k in range(4):
        X = np.column_stack([np.ones(P.shape[0]), theta[:, k]] + ([theta[:, k + 1]] if k < 3 else []))
        ok = np.isfinite(X).all(axis=1) & np.isfinite(measured[:, k])
        if ok.sum() < 10:
            continue
        coef, *_ = np.linalg.lstsq(X[ok], measured[ok, k], rcond=None)
        fitted = X @ coef
        out[:, k] = np.where(np.isfinite(fitted), fitted, out[:, k])
    return out


def chain_fit_angles(
    points: np.ndarray, lengths_m: np.ndarray, extra: Sequence[tuple[int, np.ndarray, float]] = (),
    weights: Sequence[float] = (1.0, 1.0, 1.0, 1.0), iterations: int = 4, ankle: str = "fixed",
) -> tuple[np.ndarray, np.ndarray]:
    """Segment angles q (T, 4) of the model chain fitted to the measured points (global
    optimisation, as inverse kinematics in OpenSim; Lu & O'Connor 1999).

    The chain is the model of SPEC §6: rooted at a fixed ankle (the median of the measured ankle
    over the recording) with constant segment lengths ``lengths_m`` (4,). Per sample, the
    weighted sum of squared distances between the measured knee, hip, lumbar and shoulder
    (``points[:, 1:]``, weights ``weights``) and the chain's joints, plus those of each ``extra``
    (segment k, measured (T, 2) point rigid with segment k, weight) and its place on the segment
    (the median of its measured coordinates in the per-sample segment frame), is minimised by
    Gauss–Newton from the per-segment atan2 angles. Samples with a NaN joint point stay NaN;
    an extra point is left out where it is NaN. Returns q and the fixed ankle (2,).
    ``ankle="per-frame"`` roots the chain at the measured ankle of each sample instead (the
    ankle returned is then (T, 2)); docs/filtering_and_phases.md §2.1 compares the two.

    Why: with per-segment angles the chain rooted at the ankle carries every point's error up
    to all the points above it (e.g. the ankle marker's noise moves the whole modelled body),
    and the ankle torque, a small difference of large moments, amplifies it. Fitting the chain
    to all the points keeps each modelled point near its measurement.
    """
    P = np.asarray(points, float)
    T = P.shape[0]
    L_all = np.broadcast_to(np.asarray(lengths_m, float), (T, 4))  # (4,) or per sample (T, 4)
    check_option("ankle", ankle, ["fixed", "per-frame"])
    root = np.nanmedian(P[:, 0], axis=0) if ankle == "fixed" else P[:, 0]
    q0 = segment_angles(P)
    ok = np.isfinite(q0).all(axis=1)
    anchor = np.broadcast_to(root, (T, 2))
    joints0 = np.concatenate([anchor[:, None, :], P[:, 1:]], axis=1)
    # a joint is the far end of its segment: place (L_k, 0), per sample when the lengths are
    targets = [(k, np.stack([L_all[:, k], np.zeros(T)], axis=-1), P[:, k + 1], float(w))
               for k, w in enumerate(weights) if w > 0]
    for k, p, w in extra:
        p = np.asarray(p, float)
        c = _local_coords(joints0[:, k], q0[:, k], p)
        if w > 0 and np.isfinite(c).all():
            targets.append((k, np.broadcast_to(c, (T, 2)), p, float(w)))
    # all targets at once: segment index, place on the segment, measured point, weight (0 where NaN)
    seg_k = np.array([k for k, _, _, _ in targets])
    place = np.stack([c[ok] for _, c, _, _ in targets], axis=1)                  # (n, K, 2)
    meas = np.stack([p[ok] for _, _, p, _ in targets], axis=1)                     # (n, K, 2)
    L = L_all[ok]                                                                  # (n, 4)
    w = np.array([w for _, _, _, w in targets])[None, :] * np.isfinite(meas).all(axis=-1)  # (n, K)
    meas = np.nan_to_num(meas)
    sw_all = np.sqrt(w)[..., None]                                                 # (n, K, 1)
    q_all = q0[ok]
    anchor_ok = anchor[ok]
    # samples are independent: a block at a time keeps the (n, K, 2, 4) Jacobians of a long
    # recording small (same numbers; 50 000 samples ≈ 4 min at 200 Hz, ~25 MB per temporary)
    for a0 in range(0, q_all.shape[0], _FIT_BLOCK):
        blk = slice(a0, a0 + _FIT_BLOCK)
        q, sw, mb, pl, Lb = q_all[blk], sw_all[blk], meas[blk], place[blk], L[blk]
        # the iterations' arrays made once and filled in place (issue 25: the same numbers; J's
        # entries above each target's segment stay 0, the others are all written every iteration)
        nb = q.shape[0]
        e, n_ = np.empty((nb, 4, 2)), np.empty((nb, 4, 2))
        rel = np.zeros((nb, 5, 2))  # the joints from the root: 0, then the cumulative segments
        J = np.zeros((nb, len(seg_k), 2, 4))
        for _ in range(iterations):
            e[..., 0] = np.cos(q)  # (n, 4, 2); computed contiguous (the strided loop may round otherwise)
            e[..., 1] = np.sin(q)
            np.negative(e[..., 1], out=n_[..., 0])
            n_[..., 1] = e[..., 0]
            np.cumsum(Lb[:, :, None] * e, axis=1, out=rel[:, 1:])
            base = anchor_ok[blk][:, None, :] + rel
            ek, nk = e[:, seg_k], n_[:, seg_k]                                         # (n, K, 2)
            r = mb - (base[:, seg_k] + pl[..., :1] * ek + pl[..., 1:] * nk)
            # J[n, K, xz, i] = ∂(model point)/∂q_i: L_i n_i below the segment, c0 n_k − c1 e_k on it,
            # 0 above; filled per target (K of them) from the shared L_i n_i (the same products
            # as a broadcast over (n, K, 2, 4), at a third of the time: issue 25)
            Ln = Lb[:, None, :] * np.moveaxis(n_, 1, 2)                                  # (n, 2, 4)
            on = pl[..., :1] * nk - pl[..., 1:] * ek                                   # (n, K, 2)
            for j, k in enumerate(seg_k):
                J[:, j, :, :k] = Ln[:, :, :k]
                J[:, j, :, k] = on[:, j]
            J *= sw[..., None]
            Jw = J.reshape(q.shape[0], -1, 4)
            JwT = np.swapaxes(Jw, 1, 2)
            A = np.matmul(JwT, Jw)
            b = np.matmul(JwT, (sw * r).reshape(q.shape[0], -1, 1))
            q = q + np.linalg.solve(A, b)[..., 0]
        q_all[blk] = q
    out = np.full_like(q0, np.nan)
    out[ok] = q_all
    return out, root


#: Samples per block of the chain fit's Gauss–Newton steps (memory of long recordings).
_FIT_BLOCK: int = 50_000


def sagittal_points_from_angles(q: np.ndarray, lengths_m: np.ndarray, ankle_xz: np.ndarray | None = None) -> np.ndarray:
    """Forward kinematics: the 5 sagittal points (T, 5, 2) of segment angles q (T, 4), rad, and
    lengths (4,), m, from the ankle (default at the origin) — the inverse of
    :func:`segment_angles` (used for tests, synthetic subjects and stick figures)."""
    q = np.atleast_2d(np.asarray(q, float))
    L = np.asarray(lengths_m, float)
    seg = L[None, :, None] * np.stack([np.cos(q), np.sin(q)], axis=-1)  # (T, 4, 2)
    base = np.zeros((q.shape[0], 1, 2)) if ankle_xz is None else np.broadcast_to(np.asarray(ankle_xz, float), (q.shape[0], 2))[:, None, :]
    return np.concatenate([base, base + np.cumsum(seg, axis=1)], axis=1)


def _lowpass_angles(q: np.ndarray, time_s: np.ndarray, cutoff_hz: float, order: int) -> np.ndarray:
    """Zero-phase Butterworth low-pass of each finite run of angles (T, 4); uniform time."""
    from sitstand_cli.signals.filters import _filtfilt_runs, butter_sos

    dt = np.diff(time_s)
    h = float(np.mean(dt))
    if np.max(np.abs(dt - h)) > 1e-6 * h:
        raise SitstandError("angle_lowpass_hz needs uniformly sampled markers; use angle_lowpass_hz=None")
    out, _ = _filtfilt_runs(butter_sos(cutoff_hz, 1.0 / h, order, "lowpass", option="angle_lowpass_hz"), q)
    return out


# -------------------------------------------------------------------------------------- main


def sagittal_kinematics(
    time_s: np.ndarray,
    positions: np.ndarray,
    labels: Sequence[str],
    landmark_map: Mapping[str, Sequence[str]] | None = None,
    forward: np.ndarray | None = None,
    derivative: str = "savgol",
    derivative_window_s: float = 0.25,
    derivative_polyorder: int = 5,
    max_length_cv: float = 0.10,
    chain_lengths: str = "auto",
    angles: str = "auto",
    angle_lowpass_hz: float | None = 5.0,
    angle_lowpass_order: int = 4,
) -> Kinematics:
    """Sagittal kinematics of (already filtered) markers.

    Parameters
    ----------
    time_s : (T,) marker time, s.
    positions : (T, M, 3) marker positions in the lab frame, m (z up).
    labels : (M,) marker labels.
    landmark_map : landmark → labels, overriding entries of :data:`DEFAULT_LANDMARK_MAP`.
    forward : (3,) forward direction in the lab frame (its vertical part is dropped); found from
        the data when None (:func:`find_forward`).
    derivative : "savgol" (default) or "gradient"; see :func:`time_derivative`. Used for the
        point velocities (phases), and for the angles' when ``angle_lowpass_hz`` is None.
    derivative_window_s : Savitzky–Golay window, s (default 0.25; see the module docstring).
    derivative_polyorder : Savitzky–Golay degree (default 5).
    angles : "chain-fit" (:func:`chain_fit_angles`, with the pelvis markers and the thorax
        point as extra points of the pelvis and HAT), "segment" (atan2 of each segment vector
        between the measured points; when both legs have their own ankle and knee markers, the
        angles of each leg's chain are averaged, not the angles of the averaged points) or
        "auto" (default): "chain-fit" while the ankle stays put (SD over the recording below
        ``ANKLE_PLANTED_SD_M``, 1 cm: the model's planted feet), "segment" where it moves.
        docs/filtering_and_phases.md §2.2 has the measurement against OpenSim IK behind it.
    angle_lowpass_hz : cut-off, Hz, of a second zero-phase Butterworth low-pass applied to the
        angles for their derivatives only (θ itself is not filtered beyond the markers); the
        derivatives of the low-passed angles are then central differences (``np.gradient``).
        Default 5 Hz; None: ``derivative`` on the unfiltered angles. See the module docstring.
    angle_lowpass_order : order per pass of that low-pass (default 4; zero-phase, so the
        amplitude response is 1/(1 + (f/fc)^8): 0.9993 at 2 Hz, 0.992 at 3 Hz).
    chain_lengths : segment lengths of the chain fit: "median" (constant, the medians),
        "posture" (:func:`posture_lengths`: linear in the joint angles at each segment's ends,
        for skin markers that slide as the joints flex) or "auto" (default): "posture" where the
        posture explains a length change of at least ``POSTURE_LENGTH_RANGE_M`` (8 mm, 1st to
        99th percentile) in some segment, with a warning naming them, else "median";
        docs/filtering_and_phases.md §2.1. The choice is ``Kinematics.chain_lengths``.
    max_length_cv : a segment whose length varies by more than this fraction (SD / median) over
        time is reported in a warning (marker swap, skin motion, bad projection). Default 0.10.
    """
    t = np.asarray(time_s, float)
    x = np.asarray(positions, float)
    if x.ndim != 3 or x.shape[2] != 3:
        raise SitstandError(f"marker positions must be (time, marker, 3), got shape {x.shape}")
    if len(labels) != x.shape[1]:
        raise SitstandError(f"marker labels: {len(labels)} labels for {x.shape[1]} markers")
    if t.shape[0] != x.shape[0]:
        raise SitstandError(f"marker time: {t.shape[0]} time stamps for {x.shape[0]} samples")
    labels = list(labels)
    check_option("chain_lengths", chain_lengths, ["auto", "median", "posture"])
    lm, used = landmark_positions(x, labels, landmark_map)

    if forward is not None:
        f = np.asarray(forward, float).reshape(3).copy()
        f[2] = 0.0
        nf = np.linalg.norm(f)
        if not np.isfinite(nf) or nf == 0:
            raise SitstandError(f"invalid forward = {forward!r}: expected a 3-D vector with a horizontal part")
        f, method = f / nf, "given"
    else:
        f, method = find_forward(lm, x, labels)

    def proj(p: np.ndarray) -> np.ndarray:
        return np.stack([p @ f, p @ VERTICAL], axis=-1)

    sag = {k: proj(v) for k, v in lm.items()}
    lumbar = landmarks.lumbar_from_pelvis(sag["asis"], sag["posterior"])
    if "trochanter" in sag:
        hip, hip_method = sag["trochanter"], "trochanter"
    else:
        hip, hip_method = landmarks.hip_from_pelvis(sag["asis"], sag["posterior"]), "pelvis template"
    points = np.stack([sag["ankle"], sag["knee"], hip, lumbar, sag["shoulder"]], axis=1)  # (T, 5, 2)

    lengths = np.linalg.norm(np.diff(points, axis=1), axis=2)  # (T, 4)
    seg_len = np.nanmedian(lengths, axis=0)
    seg_sd = np.nanstd(lengths, axis=0)
    msgs: list[str] = []
    with np.errstate(invalid="ignore", divide="ignore"):
        cv = seg_sd / seg_len
    for k in np.nonzero(cv > max_length_cv)[0].tolist():
        msgs.append(f"segment {SEGMENTS[k]}: length varies by {100 * cv[k]:.0f}% (SD {seg_sd[k]:.3f} m of "
                    f"{seg_len[k]:.3f} m) over the recording: check the markers {used}")
    for m in msgs:
        warnings.warn(m, SitstandWarning, stacklevel=2)

    check_option("angles", angles, ["auto", "chain-fit", "segment"])
    ankle_sd = np.sqrt(np.nansum(np.nanvar(points[:, 0], axis=0)))
    if angles == "auto":
        angles = "chain-fit" if ankle_sd <= ANKLE_PLANTED_SD_M else "segment"
        if angles == "segment":
            msgs.append(f"the ankle moves (SD {1000 * ankle_sd:.0f} mm over the recording; the feet are not planted): "
                        f"per-segment angles, not the chain fit (angles = 'auto'; docs/filtering_and_phases.md §2.2)")
            warnings.warn(msgs[-1], SitstandWarning, stacklevel=2)
    if angles == "chain-fit":
        if ankle_sd > ANKLE_PLANTED_SD_M:
            msgs.append(f"the ankle moves (SD {1000 * ankle_sd:.0f} mm over the recording): the chain fit "
                        f"pins it at its median position (the model's feet do not move)")
            warnings.warn(msgs[-1], SitstandWarning, stacklevel=2)
        extra = [(2, sag["asis"], len(used["asis"])), (2, sag["posterior"], len(used["posterior"]))]
        if "thorax" in sag:
            extra.append((3, sag["thorax"], len(used["thorax"])))
        # hip: the trochanters are measured; the template hip adds nothing to the pelvis markers
        wts = (len(used["knee"]), len(used["trochanter"]) if "trochanter" in sag else 0.0, 0.0, len(used["shoulder"]))
        fitted = posture_lengths(points) if chain_lengths != "median" else None
        if chain_lengths == "auto":
            assert fitted is not None
            span = np.nanpercentile(fitted, 99, axis=0) - np.nanpercentile(fitted, 1, axis=0)
            moving = [k for k in range(4) if span[k] >= POSTURE_LENGTH_RANGE_M]
            chain_lengths = "posture" if moving else "median"
            if moving:
                msgs.append("segment lengths follow the joint angles (" + ", ".join(
                    f"{SEGMENTS[k]} {1000 * span[k]:.0f} mm" for k in moving) + "; skin markers sliding?): the "
                    "chain fit uses lengths fitted to the posture (chain_lengths = 'posture'; docs/filtering_and_phases.md §2.1)")
                warnings.warn(msgs[-1], SitstandWarning, stacklevel=2)
        q, _ = chain_fit_angles(points, fitted if chain_lengths == "posture" else seg_len, extra, wts)
        method_used = "chain-fit"
    else:
        chain_lengths = ""
        sides = _side_points(x, labels, used, proj, hip, lumbar, sag["shoulder"])
        if sides:  # each leg's angles, averaged (the averaged points weight each leg by its projected lengths)
            q = _group_mean(np.stack([segment_angles(p) for p in sides.values()], axis=1), [0, 1])
            method_used = "segment, per side"
        else:
            q = segment_angles(points)
            method_used = "segment"
    theta = joint_angles(q)
    kw = dict(method=derivative, window_s=derivative_window_s, polyorder=derivative_polyorder)
    if angle_lowpass_hz is not None:
        q_lp = _lowpass_angles(q, t, angle_lowpass_hz, angle_lowpass_order)
        dq = time_derivative(q_lp, t, 1, method="gradient")
        ddq = time_derivative(q_lp, t, 2, method="gradient")
    else:
        dq = time_derivative(q, t, 1, **kw)
        ddq = time_derivative(q, t, 2, **kw)
    dth = np.concatenate([dq[:, :1], np.diff(dq, axis=1)], axis=1)
    ddth = np.concatenate([ddq[:, :1], np.diff(ddq, axis=1)], axis=1)
    vel = time_derivative(points, t, 1, **kw)
    return Kinematics(
        time_s=t, forward=f, forward_method=method, points=points, points_velocity=vel,
        segment_length_m=seg_len, segment_length_sd_m=seg_sd, q=q, dq=dq, ddq=ddq,
        theta=theta, dtheta=dth, ddtheta=ddth, labels_used=used, hip_method=hip_method, warnings=msgs,
        chain_lengths=chain_lengths, angles=method_used,
    )
