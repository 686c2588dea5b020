"""Planar 4-link skeleton (SPEC §3, §6): kinematics, Lagrange dynamics, chair, reactions.

The chain is pinned at the ankle at the origin, x forward, z up. Generalised coordinates are the
joint angles θ (θ1 = q1, θk = qk − q(k−1)); absolute angles q = cumsum(θ) are measured CCW from
the forward horizontal. The equation of motion is

    I(θ) θ̈ + h(θ, θ̇) + g(θ) = τ + Φ(θ, θ̇)

with τ the joint torques (τ_k acts on segment k and −τ_k on segment k−1; τ_1 acts between the
fixed feet and the shank) and Φ = J_hipᵀ F_hip the generalised force of a force at the hip.

Derivation (closed form, vectorised over time): the CoM of segment k is
c_k = Σ_i C_ki u(q_i) with C_ki = L_i for i < k, L^G_k for i = k, 0 otherwise, u = (cos, sin).
With P = Cᵀ diag(M) C and b_i = Σ_k M_k C_ki, in absolute angles

    M_q[i, j] = P_ij cos(q_i − q_j) + δ_ij I_i,
    h_q[i]    = Σ_j P_ij sin(q_i − q_j) q̇_j²,
    g_q[i]    = g b_i cos(q_i),

and with q = S θ (S lower-triangular ones): I = Sᵀ M_q S, h = Sᵀ h_q, g = Sᵀ g_q.

Every array has time first; (4,) inputs are accepted and treated as one sample (T = 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitstand_cli.constants import GRAVITY_M_S2
from sitstand_cli.errors import SitstandError
from sitstand_cli.model._checks import as_states as _as_states
from sitstand_cli.model.segments import SegmentParams

__all__ = [
    "absolute_angles",
    "joint_angles",
    "joint_positions",
    "joint_velocities",
    "com_positions",
    "com_velocities",
    "com_accelerations",
    "body_com",
    "point_jacobian",
    "hip_jacobian",
    "mass_matrix",
    "bias_forces",
    "gravity_torques",
    "ChairParams",
    "chair_force",
    "chair_torques",
    "external_torques",
    "inverse_dynamics",
    "forward_dynamics",
    "ankle_reaction",
    "energy",
    "HIP",
]

#: Index of the hip in :data:`sitstand_cli.constants.LANDMARKS` / :func:`joint_positions`.
HIP = 2

_S = np.tril(np.ones((4, 4)))  # q = S θ


# --------------------------------------------------------------------------------------------
# input checking


def _same_length(*arrays: np.ndarray) -> None:
    n = {a.shape[0] for a in arrays}
    if len(n) > 1:
        raise SitstandError(f"state arrays must have the same number of samples, got {sorted(n)}")


def _coefficients(seg: SegmentParams) -> tuple[np.ndarray, np.ndarray]:
    """C (4×4, CoM k = Σ_i C_ki u_i) and P = Cᵀ diag(M) C."""
    L, Lg, m = seg.length_m, seg.com_m, seg.mass_kg
    C = np.tril(np.broadcast_to(L, (4, 4)), -1) + np.diag(Lg)
    P = C.T @ (m[:, None] * C)
    return C, P


# --------------------------------------------------------------------------------------------
# kinematics


def absolute_angles(theta) -> np.ndarray:
    """Absolute segment angles q = cumsum(θ), rad, (T, 4) (or (4,) for (4,) input)."""
    a = np.asarray(theta, dtype=float)
    return np.cumsum(a, axis=-1)


def joint_angles(q) -> np.ndarray:
    """Joint angles θ1 = q1, θk = qk − q(k−1), rad (inverse of :func:`absolute_angles`)."""
    a = np.asarray(q, dtype=float)
    return np.diff(a, axis=-1, prepend=0.0)


def _unit(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.cos(q), np.sin(q)


def joint_positions(theta, seg: SegmentParams) -> np.ndarray:
    """Ankle, knee, hip, lumbar, shoulder (x, z) in m, shape (T, 5, 2); ankle at the origin."""
    th = _as_states(theta, "theta")
    c, s = _unit(np.cumsum(th, axis=1))
    seg_vec = np.stack([c, s], axis=-1) * seg.length_m[None, :, None]  # (T, 4, 2)
    out = np.zeros((th.shape[0], 5, 2))
    out[:, 1:] = np.cumsum(seg_vec, axis=1)
    return out


def joint_velocities(theta, dtheta, seg: SegmentParams) -> np.ndarray:
    """Velocities (ẋ, ż) of the 5 joint points, m/s, (T, 5, 2)."""
    th, dth = _as_states(theta, "theta"), _as_states(dtheta, "dtheta")
    _same_length(th, dth)
    c, s = _unit(np.cumsum(th, axis=1))
    dq = np.cumsum(dth, axis=1)
    v = np.stack([-s, c], axis=-1) * (seg.length_m * dq)[:, :, None]
    out = np.zeros((th.shape[0], 5, 2))
    out[:, 1:] = np.cumsum(v, axis=1)
    return out


def com_positions(theta, seg: SegmentParams) -> np.ndarray:
    """Segment CoM positions (x, z), m, (T, 4, 2)."""
    th = _as_states(theta, "theta")
    C, _ = _coefficients(seg)
    c, s = _unit(np.cumsum(th, axis=1))
    return np.stack([c @ C.T, s @ C.T], axis=-1)


def com_velocities(theta, dtheta, seg: SegmentParams) -> np.ndarray:
    """Segment CoM velocities, m/s, (T, 4, 2)."""
    th, dth = _as_states(theta, "theta"), _as_states(dtheta, "dtheta")
    _same_length(th, dth)
    C, _ = _coefficients(seg)
    c, s = _unit(np.cumsum(th, axis=1))
    dq = np.cumsum(dth, axis=1)
    return np.stack([(-s * dq) @ C.T, (c * dq) @ C.T], axis=-1)


def com_accelerations(theta, dtheta, ddtheta, seg: SegmentParams) -> np.ndarray:
    """Segment CoM accelerations, m/s², (T, 4, 2)."""
    th, dth, ddth = (_as_states(x, n) for x, n in ((theta, "theta"), (dtheta, "dtheta"), (ddtheta, "ddtheta")))
    _same_length(th, dth, ddth)
    C, _ = _coefficients(seg)
    c, s = _unit(np.cumsum(th, axis=1))
    dq, ddq = np.cumsum(dth, axis=1), np.cumsum(ddth, axis=1)
    ax = (-s * ddq - c * dq**2) @ C.T
    az = (c * ddq - s * dq**2) @ C.T
    return np.stack([ax, az], axis=-1)


def body_com(theta, seg: SegmentParams) -> np.ndarray:
    """Whole-chain CoM (x, z), m, (T, 2) (feet excluded)."""
    p = com_positions(theta, seg)
    return np.einsum("tkd,k->td", p, seg.mass_kg) / seg.mass_kg.sum()


def point_jacobian(theta, seg: SegmentParams, joint_index: int) -> np.ndarray:
    """Jacobian ∂p/∂θ of joint point ``joint_index`` (0 ankle … 4 shoulder), (T, 2, 4)."""
    if joint_index not in range(5):
        raise SitstandError(f"joint_index must be 0..4 (ankle..shoulder), got {joint_index!r}")
    th = _as_states(theta, "theta")
    c, s = _unit(np.cumsum(th, axis=1))
    mask = (np.arange(4) < joint_index) * seg.length_m
    Jq = np.stack([-s * mask, c * mask], axis=1)  # (T, 2, 4) w.r.t. q
    return Jq @ _S  # ∂q/∂θ = S


def hip_jacobian(theta, seg: SegmentParams) -> np.ndarray:
    """Jacobian of the hip point w.r.t. θ, (T, 2, 4)."""
    return point_jacobian(theta, seg, HIP)


# --------------------------------------------------------------------------------------------
# dynamics terms


def _rev_cumsum(a: np.ndarray, axis: int) -> np.ndarray:
    """Sᵀ-product along ``axis``: out_k = Σ_(i ≥ k) a_i (generalised force q → θ)."""
    return np.flip(np.cumsum(np.flip(a, axis), axis=axis), axis)


def mass_matrix(theta, seg: SegmentParams) -> np.ndarray:
    """Inertia matrix I(θ) in joint coordinates, kg m², (T, 4, 4)."""
    th = _as_states(theta, "theta")
    _, P = _coefficients(seg)
    q = np.cumsum(th, axis=1)
    Mq = P * np.cos(q[:, :, None] - q[:, None, :]) + np.diag(seg.inertia_kgm2)
    return _rev_cumsum(_rev_cumsum(Mq, 1), 2)  # Sᵀ M_q S


def _generalised_q(c, s, dq, ddq, seg: SegmentParams) -> np.ndarray:
    """M_q q̈ + h_q + g_q in absolute coordinates, (T, 4), without building M (fast path).

    cos(q_i − q_j) = c_i c_j + s_i s_j and sin(q_i − q_j) = s_i c_j − c_i s_j turn the sums over
    j into (T, 4) @ (4, 4) products.
    """
    C, P = _coefficients(seg)
    out = c * ((c * ddq) @ P.T) + s * ((s * ddq) @ P.T) + seg.inertia_kgm2 * ddq
    dq2 = dq * dq
    out += s * ((c * dq2) @ P.T) - c * ((s * dq2) @ P.T)
    out += GRAVITY_M_S2 * (seg.mass_kg @ C) * c
    return out


def bias_forces(theta, dtheta, seg: SegmentParams) -> np.ndarray:
    """Coriolis/centrifugal term h(θ, θ̇), N·m, (T, 4)."""
    th, dth = _as_states(theta, "theta"), _as_states(dtheta, "dtheta")
    _same_length(th, dth)
    _, P = _coefficients(seg)
    q, dq = np.cumsum(th, axis=1), np.cumsum(dth, axis=1)
    hq = np.einsum("tij,tj->ti", P * np.sin(q[:, :, None] - q[:, None, :]), dq**2)
    return hq @ _S  # Sᵀ h_q per row


def gravity_torques(theta, seg: SegmentParams) -> np.ndarray:
    """Gravity term g(θ) = ∂V/∂θ, N·m, (T, 4) (positive: gravity pulls θ down)."""
    th = _as_states(theta, "theta")
    C, _ = _coefficients(seg)
    b = seg.mass_kg @ C  # b_i = Σ_k M_k C_ki
    gq = GRAVITY_M_S2 * b * np.cos(np.cumsum(th, axis=1))
    return gq @ _S


# --------------------------------------------------------------------------------------------
# chair and external forces


@dataclass(frozen=True)
class ChairParams:
    """Chair at the hip (SPEC §6).

    height_m : seat height H above the ankle joint, m (0.555).
    k_z_n_per_m : vertical stiffness, N/m (10 000).
    c_x_ns_per_m : horizontal damping, N·s/m (300).
    c_z_ns_per_m : vertical damping, N·s/m (400).
    """

    height_m: float = 0.555
    k_z_n_per_m: float = 10000.0
    c_x_ns_per_m: float = 300.0
    c_z_ns_per_m: float = 400.0


def chair_force(theta, dtheta, seg: SegmentParams, chair: ChairParams = ChairParams()) -> np.ndarray:
    """Force (Fx, Fz) of the chair on the hip, N, (T, 2).

    While z_hip < H: Fz = max(0, k_z (H − z_hip) − c_z ż_hip), Fx = −c_x ẋ_hip; zero otherwise.
    """
    th, dth = _as_states(theta, "theta"), _as_states(dtheta, "dtheta")
    _same_length(th, dth)
    p = joint_positions(th, seg)[:, HIP]
    v = np.einsum("tdk,tk->td", hip_jacobian(th, seg), dth)
    contact = p[:, 1] < chair.height_m
    fz = np.maximum(chair.k_z_n_per_m * (chair.height_m - p[:, 1]) - chair.c_z_ns_per_m * v[:, 1], 0.0)
    fx = -chair.c_x_ns_per_m * v[:, 0]
    return np.where(contact[:, None], np.stack([fx, fz], axis=1), 0.0)


def external_torques(theta, force_at_hip, seg: SegmentParams) -> np.ndarray:
    """Generalised force J_hipᵀ F of a force (Fx, Fz) [N, (T, 2)] acting at the hip, N·m, (T, 4)."""
    th = _as_states(theta, "theta")
    f = _as_states(force_at_hip, "force_at_hip", width=2)
    if f.shape[0] == 1 and th.shape[0] > 1:
        f = np.broadcast_to(f, (th.shape[0], 2))
    _same_length(th, f)
    return np.einsum("tdk,td->tk", hip_jacobian(th, seg), f)


def chair_torques(theta, dtheta, seg: SegmentParams, chair: ChairParams = ChairParams()) -> np.ndarray:
    """Φ(θ, θ̇) = J_hipᵀ F_chair, N·m, (T, 4)."""
    return external_torques(theta, chair_force(theta, dtheta, seg, chair), seg)


# --------------------------------------------------------------------------------------------
# inverse / forward dynamics


def inverse_dynamics(theta, dtheta, ddtheta, seg: SegmentParams, hip_force=None) -> np.ndarray:
    """Joint torques T_JNT = I θ̈ + h + g − J_hipᵀ F_hip, N·m, (T, 4).

    ``hip_force`` : (T, 2) force (Fx, Fz) on the hip (e.g. the measured seat force), N, or None.
    """
    th, dth, ddth = (_as_states(x, n) for x, n in ((theta, "theta"), (dtheta, "dtheta"), (ddtheta, "ddtheta")))
    _same_length(th, dth, ddth)
    q = np.cumsum(th, axis=1)
    c, s = np.cos(q), np.sin(q)
    tau_q = _generalised_q(c, s, np.cumsum(dth, axis=1), np.cumsum(ddth, axis=1), seg)
    if hip_force is not None:
        f = _as_states(hip_force, "hip_force", width=2)
        if f.shape[0] == 1 and th.shape[0] > 1:
            f = np.broadcast_to(f, (th.shape[0], 2))
        _same_length(th, f)
        lever = (np.arange(4) < HIP) * seg.length_m
        tau_q = tau_q - lever * (c * f[:, 1:2] - s * f[:, 0:1])
    return _rev_cumsum(tau_q, 1)


def forward_dynamics(theta, dtheta, tau, seg: SegmentParams, hip_force=None) -> np.ndarray:
    """Joint accelerations θ̈ = I⁻¹ (τ + J_hipᵀ F_hip − h − g), rad/s², (T, 4)."""
    th, dth, tq = (_as_states(x, n) for x, n in ((theta, "theta"), (dtheta, "dtheta"), (tau, "tau")))
    _same_length(th, dth, tq)
    q = np.cumsum(th, axis=1)
    c, s = np.cos(q), np.sin(q)
    _, P = _coefficients(seg)
    rhs = tq - _rev_cumsum(_generalised_q(c, s, np.cumsum(dth, axis=1), np.zeros_like(q), seg), 1)
    if hip_force is not None:
        rhs = rhs + external_torques(th, hip_force, seg)
    Mq = P * (c[:, :, None] * c[:, None, :] + s[:, :, None] * s[:, None, :]) + np.diag(seg.inertia_kgm2)
    M = _rev_cumsum(_rev_cumsum(Mq, 1), 2)
    return np.linalg.solve(M, rhs[:, :, None])[:, :, 0]


def ankle_reaction(theta, dtheta, ddtheta, seg: SegmentParams, hip_force=None) -> np.ndarray:
    """Force (Fx, Fz) the feet/ground exert on the chain at the ankle, N, (T, 2).

    Newton for the whole chain: Σ M_k a_k = F_ankle + F_hip + Σ M_k g⃗, so
    F_ankle = Σ M_k a_k − Σ M_k g⃗ − F_hip with g⃗ = (0, −g). With massless static feet this is
    what a foot force plate measures (the feet's own weight, not in the chain, comes on top).
    """
    a = com_accelerations(theta, dtheta, ddtheta, seg)
    f = np.einsum("tkd,k->td", a, seg.mass_kg)
    f[:, 1] += seg.mass_kg.sum() * GRAVITY_M_S2
    if hip_force is not None:
        hf = _as_states(hip_force, "hip_force", width=2)
        if hf.shape[0] == 1:
            hf = np.broadcast_to(hf, f.shape)
        _same_length(f, hf)
        f = f - hf
    return f


def energy(theta, dtheta, seg: SegmentParams) -> np.ndarray:
    """Kinetic + potential energy (zero at the ankle height), J, (T,)."""
    th, dth = _as_states(theta, "theta"), _as_states(dtheta, "dtheta")
    _same_length(th, dth)
    kin = 0.5 * np.einsum("ti,tij,tj->t", dth, mass_matrix(th, seg), dth)
    pot = GRAVITY_M_S2 * com_positions(th, seg)[:, :, 1] @ seg.mass_kg
    return kin + pot
