"""Evaluation of a :class:`SimulationResult`: tracking errors, the stood-up verdict, torque shares."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sitstand_cli.errors import SitstandError
from sitstand_cli.model.segments import SegmentParams

from .problem import _float_array
from .result import SimulationResult


@dataclass(frozen=True)
class TrackingErrors:
    """Simulated minus target joint angles, and simulated minus measured chair force.

    Over each simulation's valid samples. (S, 4) per joint: theta_rms_rad / _deg,
    theta_peak_rad / _deg (max |error|); (S,) theta_rms_all_deg (all joints pooled);
    chair_force_rms_n, chair_force_peak_n (S, 2) (Fx, Fz) or None; n_samples (S,);
    complete (S,) False where the simulation diverged (errors cover only its valid part).
    """

    theta_rms_rad: np.ndarray
    theta_rms_deg: np.ndarray
    theta_peak_rad: np.ndarray
    theta_peak_deg: np.ndarray
    theta_rms_all_deg: np.ndarray
    chair_force_rms_n: np.ndarray | None
    chair_force_peak_n: np.ndarray | None
    n_samples: np.ndarray
    complete: np.ndarray

    def as_dict(self) -> dict[str, Any]:
        return {k: (None if v is None else np.asarray(v).tolist()) for k, v in self.__dict__.items()}


def _target_like(x, result: SimulationResult, width: int, name: str) -> np.ndarray:
    a = _float_array(x, name)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (result.n_samples, width) or a.shape[0] not in (1, result.n_sims):
        raise SitstandError(
            f"{name} must have shape ({result.n_samples}, {width}) or ({result.n_sims}, {result.n_samples}, {width}), "
            f"got {np.shape(x)}"
        )
    return np.broadcast_to(a, (result.n_sims, result.n_samples, width))


def _masked_stats(err: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.where(valid[:, :, None], err, 0.0)
    n = np.maximum(valid.sum(axis=1), 1)[:, None]
    return np.sqrt((e * e).sum(axis=1) / n), np.abs(e).max(axis=1)


def tracking_errors(result: SimulationResult, theta_target, chair_force_measured=None) -> TrackingErrors:
    """RMS and peak errors of θ (per joint, rad and deg) and of the chair force (N).

    ``theta_target`` : (T, 4) or (S, T, 4) JOINT angles θ, rad, on the simulation grid;
    ``chair_force_measured`` : (T, 2) or (S, T, 2) seat force (Fx, Fz) on the hip, N, or None.
    """
    tt = _target_like(theta_target, result, 4, "theta_target")
    rms, peak = _masked_stats(result.theta - tt, result.valid)
    e = np.where(result.valid[:, :, None], result.theta - tt, 0.0)
    all_rms = np.sqrt((e * e).sum(axis=(1, 2)) / np.maximum(4 * result.valid.sum(axis=1), 1))
    f_rms = f_peak = None
    if chair_force_measured is not None:
        fm = _target_like(chair_force_measured, result, 2, "chair_force_measured")
        f_rms, f_peak = _masked_stats(result.chair_force_n - fm, result.valid)
    return TrackingErrors(
        theta_rms_rad=rms, theta_rms_deg=np.rad2deg(rms), theta_peak_rad=peak, theta_peak_deg=np.rad2deg(peak),
        theta_rms_all_deg=np.rad2deg(all_rms), chair_force_rms_n=f_rms, chair_force_peak_n=f_peak,
        n_samples=result.valid.sum(axis=1), complete=~result.diverged,
    )


@dataclass(frozen=True)
class StoodUp:
    """Did each simulation end standing? (S,) arrays and one reason per simulation."""

    stood_up: np.ndarray
    hip_height_m: np.ndarray
    hip_height_ratio: np.ndarray
    trunk_angle_deg: np.ndarray
    end_time_s: np.ndarray
    reason: tuple[str, ...]
    criteria: dict[str, float]


def stood_up(result: SimulationResult, seg: SegmentParams | None = None, *, hip_fraction: float = 0.9,
             trunk_tol_deg: float = 20.0) -> StoodUp:
    """Verdict at each simulation's last valid sample.

    Standing means: not diverged, hip height z_hip ≥ ``hip_fraction`` (0.9) × the standing hip
    height L_shank + L_thigh, and the HAT within ``trunk_tol_deg`` (20°) of vertical,
    |q4 − 90°| < trunk_tol_deg. ``seg`` defaults to the segments the result was simulated with.
    """
    seg = result.seg if seg is None else seg
    if not 0 < hip_fraction <= 1 or not trunk_tol_deg > 0:
        raise SitstandError(
            f"stood_up needs 0 < hip_fraction ≤ 1 and trunk_tol_deg > 0, got {hip_fraction}, {trunk_tol_deg}"
        )
    last = np.maximum(result.n_valid - 1, 0)
    idx = np.arange(result.n_sims)
    stand_h = float(seg.length_m[0] + seg.length_m[1])
    z = result.hip_xz_m[idx, last, 1]
    q4 = np.rad2deg(result.q[idx, last, 3])
    ratio = z / stand_h
    ok_h = ratio >= hip_fraction
    ok_t = np.abs(q4 - 90.0) < trunk_tol_deg
    verdict = ~result.diverged & ok_h & ok_t
    reasons = []
    for s in idx:
        if result.diverged[s]:
            reasons.append(f"diverged at t = {result.diverged_time_s[s]:.3f} s")
            continue
        why = []
        if not ok_h[s]:
            why.append(f"hip at {100 * ratio[s]:.0f} % of standing height (< {100 * hip_fraction:.0f} %)")
        if not ok_t[s]:
            why.append(f"trunk at {q4[s]:.0f}° (more than {trunk_tol_deg:g}° from vertical)")
        reasons.append("; ".join(why) if why else "standing")
    return StoodUp(stood_up=verdict, hip_height_m=z, hip_height_ratio=ratio, trunk_angle_deg=q4,
                   end_time_s=result.time_s[last], reason=tuple(reasons),
                   criteria={"hip_fraction": hip_fraction, "trunk_tol_deg": trunk_tol_deg,
                             "standing_hip_height_m": stand_h})


@dataclass(frozen=True)
class TorqueShares:
    """Who produced the joint torque: muscles, posture controller, viscosity, feed-forward.

    Overall (S, 4) per joint: ∫|T_x| / Σ_sources ∫|T_source| over the valid samples, for
    x = muscle, posture, viscosity, feedforward (they sum to 1 per joint; 0 where nothing acted).
    ``*_all`` (S,): the same with all joints pooled. ``over_time`` : (S, T, 4) instantaneous shares
    |T_x| / Σ|T_source| (NaN where not valid, 0 where every source is 0). The chair is external
    and not a joint torque source.
    """

    muscle: np.ndarray
    posture: np.ndarray
    viscosity: np.ndarray
    feedforward: np.ndarray
    muscle_all: np.ndarray
    posture_all: np.ndarray
    viscosity_all: np.ndarray
    feedforward_all: np.ndarray
    over_time: dict[str, np.ndarray]


def torque_shares(result: SimulationResult) -> TorqueShares:
    """How much of each joint's torque came from muscles vs the posture PID vs viscosity (vs τ_ff)."""
    v = result.valid[:, :, None]
    parts = {"muscle": result.t_mus, "posture": result.t_pos, "viscosity": result.t_vis, "feedforward": result.t_ff}
    absd = {k: np.where(v, np.abs(x), 0.0) for k, x in parts.items()}
    tot_t = sum(absd.values())
    integ = {k: a.sum(axis=1) for k, a in absd.items()}
    tot = sum(integ.values())
    tot_all = tot.sum(axis=1)
    safe = np.where(tot > 0, tot, 1.0)
    safe_all = np.where(tot_all > 0, tot_all, 1.0)
    safe_t = np.where(tot_t > 0, tot_t, 1.0)
    over = {k: np.where(v, a / safe_t, np.nan) for k, a in absd.items()}
    kw = {k: integ[k] / safe for k in parts}
    kw.update({f"{k}_all": integ[k].sum(axis=1) / safe_all for k in parts})
    return TorqueShares(over_time=over, **kw)
