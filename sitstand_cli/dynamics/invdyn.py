"""Inverse dynamics of the 4-segment body and the activation decomposition (SPEC §8).

From kinematics θ, θ̇, θ̈ (T, 4) and the measured seat force on the hip (T, 2):

    T_JNT = I(θ) θ̈ + h(θ, θ̇) + g(θ) − J_hipᵀ F_seat

The muscles must supply T_JNT − T_VIS = T_JNT + B θ̇ (the passive joint viscosity of §9, B = 0
gives the paper's). Per sample the activations m' ∈ [0, 1]^13 closest to the measured m with
A F(l̃, ṽ, m') = T_JNT + B θ̇ are found by the batched QP of :mod:`sitstand_cli.dynamics.qp`; where that
equality cannot be met, the smallest reserve torque that makes it possible is reported (the QP's
lexicographic rule: a reserve is zero whenever the torques are attainable).

The ankle reaction the chain needs is compared with the measured foot force: with static feet,
the plate measures the chain's ankle reaction plus the feet's weight (``feet_mass_kg`` · g).

Without a seat sensor, :func:`estimate_seat_force` gives the force at the hip from the whole
body's momentum balance and the foot force (docs/filtering_and_phases.md §5.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..constants import GRAVITY_M_S2, JOINTS, MUSCLES
from ..errors import SitstandError, warn
from ..model import skeleton as sk
from ..model.muscles import MuscleParams, force_affine
from ..model.segments import SegmentParams
from .qp import solve_activations

#: Cost weight of a model muscle without EMG in the activation QP, relative to the tracking
#: weight 1 of a muscle with EMG (docs/qp.md, "Any recorded muscle set").
FREE_MUSCLE_WEIGHT = 1.0

#: de Leva (1996) foot mass fraction (male 1.37 %, female 1.29 %) × 2 feet.
FOOT_MASS_FRACTION = {"male": 2 * 0.0137, "female": 2 * 0.0129}


@dataclass
class InvdynResult:
    """Torques, activations and the consistency check of one kinematic series (T samples)."""

    time_s: np.ndarray
    valid: np.ndarray            # (T,) samples with finite kinematics and force
    torque_joint: np.ndarray     # (T, 4) T_JNT, N·m
    torque_viscous: np.ndarray   # (T, 4) T_VIS = −B θ̇, N·m
    torque_muscle: np.ndarray    # (T, 4) the torque asked of the muscles, T_JNT − T_VIS, N·m
    activation: np.ndarray       # (T, 13) m'
    reserve: np.ndarray          # (T, 4) reserve torques, N·m
    ankle_predicted: np.ndarray  # (T, 2) predicted foot force (chain ankle reaction + feet weight), N
    summary: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)




def feet_mass_kg(body_mass_kg: float | None, sex: str | None, seg: SegmentParams) -> float:
    """Mass of both feet (not in the 4-segment chain), kg: de Leva's fraction of the body mass
    (the chain's mass where the body mass is unknown)."""
    return (body_mass_kg or seg.mass_kg.sum()) * FOOT_MASS_FRACTION.get(sex or "male", FOOT_MASS_FRACTION["male"])


def estimate_seat_force(time_s: np.ndarray, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray,
                        foot_force: np.ndarray, seg: SegmentParams, feet_mass_kg: float, seat_off_s: float,
                        chair_height_m: float | None = None) -> np.ndarray:
    """The force on the hip (seat force, (T, 2), N) from the whole body's momentum balance, for
    recordings without a seat sensor:

        F_seat = Σ m_k a_k − M g⃗ − F_ankle,   F_ankle = F_foot − m_feet g⃗ (the plate also carries the feet),

    with g⃗ = (0, −g) and the segment accelerations a_k of the model chain from θ, θ̇, θ̈. The
    vertical component is clipped at 0 (a seat pushes, it cannot pull) and is zero from the first
    sample at or after ``seat_off_s`` (same time base as ``time_s``) where it is 0: a seat-off
    found without a seat sensor can be some tens of ms early (foot force, hip rise), while the
    balance still sees the seat's last load. The horizontal component is zero from then on too,
    or — given ``chair_height_m`` (m above the ankle) — from the first sample after that where the
    model's hip is above the chair, as SPEC §6's chair acts on the hip while it is below the
    seat height. NaN where the kinematics or the foot force are.
    """
    t = np.asarray(time_s, float)
    f_foot = np.asarray(foot_force, float)
    chain = sk.ankle_reaction(theta, dtheta, ddtheta, seg)  # Σ m_k a_k − M g⃗ (no hip force)
    ankle = f_foot.copy()
    ankle[:, 1] -= feet_mass_kg * GRAVITY_M_S2
    est = chain - ankle
    est[:, 1] = np.maximum(est[:, 1], 0.0)  # NaN stays NaN
    unloaded = np.nonzero((t >= seat_off_s) & (est[:, 1] == 0.0))[0]
    if unloaded.size:
        est[unloaded[0]:, 1] = 0.0
        if chair_height_m is None:
            est[unloaded[0]:, 0] = 0.0
        else:
            hip_z = sk.joint_positions(theta, seg)[:, 2, 1]
            above = np.nonzero((t >= t[unloaded[0]]) & (hip_z >= chair_height_m))[0]
            if above.size:
                est[above[0]:, 0] = 0.0
    return est


#: Seated samples for the chair height: window times at least this long before the seat-off, s.
SEATED_MARGIN_S = 0.5
#: Largest plausible |F_x| / F_z of a seat force on the body: a seat pushes up, and its horizontal
#: part is friction (clothing on a seat, μ ≈ 0.3–0.5) or a backrest. Checked where the seat carries
#: at least :data:`SEAT_CHECK_MIN_SHARE` of the body weight (near seat-off F_z → 0 and the ratio
#: means nothing).
SEAT_HORIZONTAL_SHARE_MAX = 0.5
SEAT_CHECK_MIN_SHARE = 0.10


def seated_chair_height(time_s: np.ndarray, theta: np.ndarray, seat_force: np.ndarray, seg: SegmentParams,
                        seat_off_s: float | np.ndarray, k_z_n_per_m: float | None = None,
                        margin_s: float = SEATED_MARGIN_S) -> tuple[float, int]:
    """The chair height H above the ankle joint (m) from the seated hip, and the samples used.

    SPEC §6's chair holds the seated hip on a spring: F_z = k_z (H − z_hip) (ż_hip ≈ 0 while
    seated), so H = z_hip + F_z / k_z — the hip joint centre's height above the ankle while
    seated, plus the seat's compression under its load (0.05 m for 500 N at k_z = 10 000 N/m).
    ``theta`` (R, T, 4) and ``seat_force`` (R, T, 2) are the windows (measured or estimated seat
    force), ``time_s`` (T,) their window time with the seat-off at ``seat_off_s`` (one time, or
    one per repetition, NaN where a window holds no seat-off: a clip that starts already rising has
    no seated sample); samples at least ``margin_s`` before it count; the median over them and over
    the repetitions. NaN (and 0) when no seated sample has finite kinematics and force."""
    k = sk.ChairParams().k_z_n_per_m if k_z_n_per_m is None else float(k_z_n_per_m)
    th = np.asarray(theta, float)
    f = np.asarray(seat_force, float)
    so = np.broadcast_to(np.asarray(seat_off_s, float), th.shape[:1])
    seated = np.asarray(time_s, float)[None, :] <= (so - margin_s)[:, None]  # (R, T); NaN: none
    if not seated.any():
        return math.nan, 0
    th_s = th[seated]
    fz = f[seated][:, 1]
    ok = np.isfinite(th_s).all(axis=1) & np.isfinite(fz)
    if not ok.any():
        return math.nan, 0
    hip_z = sk.joint_positions(th_s[ok], seg)[:, sk.HIP, 1]
    return float(np.median(hip_z + np.maximum(fz[ok], 0.0) / k)), int(ok.sum())


def seat_force_plausibility(seat_force: np.ndarray, body_weight_n: float) -> dict:
    """How horizontal a seat force (T, 2) on the body is: the largest |F_x| / F_z where F_z is at
    least :data:`SEAT_CHECK_MIN_SHARE` of the body weight, its time index, the samples checked,
    and whether it stays within :data:`SEAT_HORIZONTAL_SHARE_MAX`."""
    f = np.asarray(seat_force, float)
    loaded = np.isfinite(f).all(axis=1) & (f[:, 1] >= SEAT_CHECK_MIN_SHARE * body_weight_n)
    out = {"limit": SEAT_HORIZONTAL_SHARE_MAX, "min_vertical_n": SEAT_CHECK_MIN_SHARE * body_weight_n,
           "samples": int(loaded.sum()), "max_horizontal_share": None, "at_index": None,
           "max_horizontal_n": None, "plausible": True}
    if loaded.any():
        share = np.where(loaded, np.abs(f[:, 0]) / np.where(loaded, f[:, 1], 1.0), -1.0)
        i = int(np.argmax(share))
        out.update(max_horizontal_share=float(share[i]), at_index=i, max_horizontal_n=float(f[i, 0]),
                   plausible=bool(share[i] <= SEAT_HORIZONTAL_SHARE_MAX))
    return out


def check_segment_lengths(seg: SegmentParams, measured_m: np.ndarray, tolerance: float = 0.10) -> list[str]:
    """Warnings for segments whose model length differs from the measured one by more than
    ``tolerance`` (relative)."""
    out = []
    measured_m = np.asarray(measured_m, float)
    for k, name in enumerate(("shank", "thigh", "pelvis", "HAT")):
        if not np.isfinite(measured_m[k]) or measured_m[k] <= 0:
            continue
        rel = seg.length_m[k] / measured_m[k] - 1.0
        if abs(rel) > tolerance:
            out.append(f"segment {name}: model length {seg.length_m[k]:.3f} m vs measured {measured_m[k]:.3f} m "
                       f"({100 * rel:+.0f} %, tolerance {100 * tolerance:.0f} %) — are the segment parameters this subject's?")
    return out


def inverse_dynamics(time_s: np.ndarray, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray,
                     seat_force: np.ndarray | None, emg: np.ndarray, seg: SegmentParams, mp: MuscleParams, *,
                     viscosity: np.ndarray | float = 10.0, body_mass_kg: float | None = None,
                     sex: str = "male", foot_force: np.ndarray | None = None,
                     reserve_weight: float = math.inf, label: str = "",
                     tracked: np.ndarray | None = None, free_weight: float = FREE_MUSCLE_WEIGHT) -> InvdynResult:
    """Joint torques, activations and reserves for one kinematic series (see module doc).

    ``emg`` is the measured activation m (T, 13), MVC-normalised, in ``MUSCLES`` order.
    ``viscosity`` is B, N·m·s/rad (scalar or per joint). ``foot_force`` (T, 2) is optional.
    ``label`` names the series in messages (e.g. "repetition 3").
    ``tracked`` (13,) bool: the model muscles that have EMG (default all). A muscle without EMG is
    *free*: the QP gives it the cost ``free_weight`` · m'² instead of tracking ‖m' − m‖²
    (docs/qp.md); its ``emg`` column is ignored.
    """
    bucket: list[str] = []
    pre = f"invdyn ({label})" if label else "invdyn"
    if seat_force is None:
        raise SitstandError("invdyn needs the seat force (seat_Fx, seat_Fz): map it in subject.toml [force]")
    theta, dtheta, ddtheta = (np.asarray(a, float) for a in (theta, dtheta, ddtheta))
    seat_force = np.asarray(seat_force, float)
    emg = np.asarray(emg, float)
    T = theta.shape[0]
    for name, arr, width in (("dtheta", dtheta, 4), ("ddtheta", ddtheta, 4), ("seat_force", seat_force, 2), ("emg", emg, 13)):
        if arr.shape != (T, width):
            raise SitstandError(f"invdyn: {name} has shape {arr.shape}, expected ({T}, {width})")
    valid = (np.isfinite(theta).all(1) & np.isfinite(dtheta).all(1) & np.isfinite(ddtheta).all(1)
             & np.isfinite(seat_force).all(1))
    if not valid.any():
        raise SitstandError(f"{pre}: every sample has NaN kinematics or seat force: nothing to compute")
    if not valid.all():
        warn(bucket, f"{pre}: {int((~valid).sum())} of {T} samples skipped (NaN kinematics or seat force)")
    tracked = np.ones(13, bool) if tracked is None else np.asarray(tracked, bool)
    if tracked.shape != (13,):
        raise SitstandError(f"invdyn: tracked has shape {tracked.shape}, expected (13,)")
    if not (isinstance(free_weight, (int, float)) and math.isfinite(free_weight) and free_weight > 0):
        raise SitstandError(f"invalid value {free_weight!r} for free_muscle_weight: expected a positive number")
    m = np.where(np.isfinite(emg) & tracked, emg, 0.0)
    if not np.isfinite(emg[valid][:, tracked]).all():
        warn(bucket, f"{pre}: {int((~np.isfinite(emg[valid][:, tracked])).sum())} NaN EMG values treated as 0 activation")
    weight = None if tracked.all() else np.where(tracked, 1.0, float(free_weight))
    B = np.broadcast_to(np.asarray(viscosity, float), (4,))
    th, dth, ddth, fs = theta[valid], dtheta[valid], ddtheta[valid], seat_force[valid]

    tau_joint = np.full((T, 4), np.nan)
    tau_joint[valid] = sk.inverse_dynamics(th, dth, ddth, seg, hip_force=fs)
    tau_vis = np.full((T, 4), np.nan)
    tau_vis[valid] = -B * dth
    tau_mus = tau_joint - tau_vis

    a, b = force_affine(th, dth, mp)
    E = mp.moment_arm_m[None, :, :] * a[:, None, :]
    d = tau_mus[valid] - b @ mp.moment_arm_m.T
    qp = solve_activations(E, d, m[valid], reserve_weight=reserve_weight, weight=weight)
    activation = np.full((T, 13), np.nan)
    activation[valid] = qp.activation
    reserve = np.full((T, 4), np.nan)
    reserve[valid] = qp.reserve

    feet = feet_mass_kg(body_mass_kg, sex, seg)
    ankle = np.full((T, 2), np.nan)
    ankle[valid] = sk.ankle_reaction(th, dth, ddth, seg, hip_force=fs)
    ankle[valid, 1] += feet * GRAVITY_M_S2

    weight_n = (body_mass_kg or (seg.mass_kg.sum() + feet)) * GRAVITY_M_S2
    summary: dict = {
        "samples": T, "samples_skipped": int((~valid).sum()),
        "peak_torque_nm": dict(zip(JOINTS, np.nanmax(np.abs(tau_joint), axis=0).round(3).tolist())),
        "reserve": {
            "samples_with_reserve": int((~qp.feasible).sum()),
            "share_of_samples": float((~qp.feasible).mean()),
            "samples_per_joint": dict(zip(JOINTS, (np.abs(np.nan_to_num(reserve)) > 0).sum(axis=0).tolist())),
            "peak_nm": dict(zip(JOINTS, np.nanmax(np.abs(reserve), axis=0).round(4).tolist())),
            "rms_nm": dict(zip(JOINTS, np.sqrt(np.nanmean(reserve**2, axis=0)).round(4).tolist())),
            "peak_time_s": dict(zip(JOINTS, [float(time_s[np.nanargmax(np.abs(reserve[:, k]))]) for k in range(4)])),
        },
        "tracking_rmse": {mu: (float(v) if tracked[i] else None) for i, (mu, v) in enumerate(
            zip(MUSCLES, np.sqrt(np.nanmean((activation - m) ** 2, axis=0)).round(5).tolist()))},
        "tracked_muscles": [mu for i, mu in enumerate(MUSCLES) if tracked[i]],
        "free_muscles": [mu for i, mu in enumerate(MUSCLES) if not tracked[i]],
        "free_muscle_weight": float(free_weight) if not tracked.all() else None,
        "free_muscle_peak_activation": {mu: float(np.nanmax(activation[:, i]))
                                        for i, mu in enumerate(MUSCLES) if not tracked[i]},
        "qp_max_kkt_residual": float(np.max(qp.kkt_residual, initial=0.0)),
        "feet_mass_kg": float(feet),
    }
    if foot_force is not None:
        foot_force = np.asarray(foot_force, float)
        diff = ankle - foot_force
        ok = valid & np.isfinite(foot_force).all(1)
        rms = np.sqrt(np.mean(diff[ok] ** 2, axis=0))
        peak = np.max(np.abs(diff[ok]), axis=0)
        summary["foot_force_check"] = {
            "rms_n": {"Fx": float(rms[0]), "Fz": float(rms[1])},
            "peak_n": {"Fx": float(peak[0]), "Fz": float(peak[1])},
            "rms_share_of_body_weight": {"Fx": float(rms[0] / weight_n), "Fz": float(rms[1] / weight_n)},
            "peak_share_of_body_weight": {"Fx": float(peak[0] / weight_n), "Fz": float(peak[1] / weight_n)},
        }
    if (~qp.feasible).any():
        worst = max(summary["reserve"]["peak_nm"], key=lambda j: summary["reserve"]["peak_nm"][j])
        warn(bucket, f"{pre}: reserve torques needed in {int((~qp.feasible).sum())} of {int(valid.sum())} samples; "
                      f"largest {summary['reserve']['peak_nm'][worst]:.1f} N·m at the {worst} "
                      f"(t = {summary['reserve']['peak_time_s'][worst]:.3f} s)")
    bucket.extend(w for w in qp.warnings if w not in bucket)
    return InvdynResult(np.asarray(time_s, float), valid, tau_joint, tau_vis, tau_mus, activation, reserve,
                        ankle, summary, bucket)
