"""The linearised body and the characteristic roots of its delayed posture loop (issue 12): the
gain design's model (:mod:`sitstand_cli.simulate.gaindesign`; moved here unchanged from there).

Around a posture (θ*, θ̇*) the body linearises to ẋ = A x + Bu τ (:func:`linearise`); the delayed
controller τ(t) = K x(t − λ) (:func:`feedback_matrix`) makes it a delay equation whose rightmost
roots are computed by a pseudospectral (Chebyshev collocation) discretisation of the delay
(Breda, Maset & Vermiglio 2005): of the whole state (:func:`chebyshev_roots`) or of the delayed
torque signal only (:func:`delay_line_roots`, the design's). :func:`sampled_abscissa` is the
exact growth rate of the sampled loop the simulator integrates (for checks). docs/simulate.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitstand_cli.errors import check_option
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

__all__ = ["Linearisation", "linearise", "feedback_matrix", "chebyshev_roots", "delay_line_roots",
           "spectral_abscissa", "sampled_abscissa"]

_L = np.tril(np.ones((4, 4)))   # q = L θ
_U = np.triu(np.ones((4, 4)))   # joint torques τ = U g for generalised forces g on q


@dataclass(frozen=True)
class Linearisation:
    """Open-loop linearisations at P postures: ``A`` (P, 8, 8) and the joint-torque input
    matrix ``Bu`` (P, 8, 4) (rows 4..7 are I(θ*)⁻¹)."""

    A: np.ndarray
    Bu: np.ndarray


def _accel(th, dth, tau, seg, mp, act, B, chair):
    tmus = 0.0
    if mp is not None:
        a, b = mu.force_affine(th, dth, mp)
        tmus = (a * act + b) @ mp.moment_arm_m.T
    tq = tau + tmus - B * dth
    if chair is None:
        return sk.forward_dynamics(th, dth, tq, seg)
    return sk.forward_dynamics(th, dth, tq, seg, hip_force=sk.chair_force(th, dth, seg, chair))


def linearise(theta, dtheta, activation, seg: SegmentParams, muscles: mu.MuscleParams | None,
              viscosity, chair: sk.ChairParams | None = None, eps: float = 1e-6) -> Linearisation:
    """Linearise θ̈ = f(θ, θ̇, τ) at P states ((P, 4) each, activation (P, 13)) by central
    differences (step ``eps`` rad, rad/s); the torque input matrix is exact (f is affine in τ)."""
    th = np.atleast_2d(np.asarray(theta, float))
    dth = np.atleast_2d(np.asarray(dtheta, float))
    P = th.shape[0]
    act = np.broadcast_to(np.asarray(activation, float), (P, 13)) if muscles is not None else None
    B = np.broadcast_to(np.asarray(viscosity, float), (4,))
    # one batch: 16 perturbed states per posture, then 5 torque probes
    d = np.concatenate([np.eye(8), -np.eye(8)]) * eps          # (16, 8)
    x0 = np.concatenate([th, dth], axis=1)                       # (P, 8)
    xs = (x0[:, None, :] + d[None]).reshape(-1, 8)
    rep = lambda a: None if a is None else np.repeat(a, 16, axis=0)  # noqa: E731
    f = _accel(xs[:, :4], xs[:, 4:], np.zeros((P * 16, 4)), seg, muscles, rep(act), B, chair).reshape(P, 16, 4)
    J = (f[:, :8] - f[:, 8:]) / (2.0 * eps)                      # (P, 8 perturbations, 4)
    A = np.zeros((P, 8, 8))
    A[:, :4, 4:] = np.eye(4)
    A[:, 4:, :] = np.transpose(J, (0, 2, 1))
    probes = np.concatenate([np.zeros((1, 4)), np.eye(4)])       # (5, 4) N·m
    rep5 = lambda a: None if a is None else np.repeat(a, 5, axis=0)  # noqa: E731
    g = _accel(np.repeat(th, 5, axis=0), np.repeat(dth, 5, axis=0), np.tile(probes, (P, 1)), seg, muscles,
               rep5(act), B, chair).reshape(P, 5, 4)
    Bu = np.zeros((P, 8, 4))
    Bu[:, 4:, :] = np.transpose(g[:, 1:] - g[:, :1], (0, 2, 1))
    return Linearisation(A=A, Bu=Bu)


def feedback_matrix(Kq: np.ndarray, Kdq: np.ndarray, pos_mode: str = "generalised") -> np.ndarray:
    """K (4, 8) with the delayed joint torque τ(t) = K x(t − λ) for gain matrices Kq, Kdq (4, 4)
    acting on the errors of the absolute angles and velocities (e = −L δθ, −L δθ̇)."""
    check_option("pos_mode", pos_mode, ("joint", "generalised"))
    Umat = _U if pos_mode == "generalised" else np.eye(4)
    return -np.concatenate([Umat @ Kq @ _L, Umat @ Kdq @ _L], axis=-1)


def _cheb(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev points x_j = cos(jπ/n) and the differentiation matrix (Trefethen, 'cheb')."""
    x = np.cos(np.pi * np.arange(n + 1) / n)
    c = np.ones(n + 1)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** np.arange(n + 1)
    dX = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (dX + np.eye(n + 1))
    return x, D - np.diag(D.sum(axis=1))


_CHEB: dict[tuple[int, float, int], np.ndarray] = {}


def chebyshev_roots(A: np.ndarray, Ad: np.ndarray, delay_s: float, n_nodes: int = 12) -> np.ndarray:
    """Characteristic roots of ẋ = A x(t) + Ad x(t − λ) approximated by the eigenvalues of the
    pseudospectral discretisation of the infinitesimal generator with ``n_nodes`` + 1 Chebyshev
    nodes on [−λ, 0]. A, Ad: (…, n, n); returns (…, n (n_nodes + 1)) complex."""
    A, Ad = np.asarray(A, float), np.asarray(Ad, float)
    n = A.shape[-1]
    key = (n_nodes, float(delay_s), n)
    if key not in _CHEB:
        _, D = _cheb(n_nodes)
        _CHEB[key] = np.kron((2.0 / delay_s) * D, np.eye(n))
    big = np.broadcast_to(_CHEB[key], A.shape[:-2] + _CHEB[key].shape).copy()
    big[..., :n, :] = 0.0
    big[..., :n, :n] = A                  # node 0 is θ = 0: the equation itself
    big[..., :n, n * n_nodes:] += Ad      # node N is θ = −λ
    return np.linalg.eigvals(big)


_LINE: dict[tuple[int, float, int], tuple[np.ndarray, np.ndarray]] = {}


def _line_matrix(A, Bu, K, delay_s: float, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    A, Bu, K = np.asarray(A, float), np.asarray(Bu, float), np.asarray(K, float)
    n, m = A.shape[-1], Bu.shape[-1]
    key = (n_nodes, float(delay_s), m)
    if key not in _LINE:
        _, D = _cheb(n_nodes)
        D = (2.0 / delay_s) * D
        _LINE[key] = (np.kron(D[1:, 1:], np.eye(m)), D[1:, 0])
    Dw, d0 = _LINE[key]
    size = n + m * n_nodes
    lead = np.broadcast_shapes(A.shape[:-2], Bu.shape[:-2], K.shape[:-2])
    big = np.zeros(lead + (size, size))
    big[..., :n, :n] = A
    big[..., :n, size - m:] = Bu           # the last node is θ = −λ: x feels w(−λ)
    big[..., n:, n:] = Dw
    big[..., n:, :n] = (d0[:, None, None] * np.broadcast_to(K, lead + K.shape[-2:])[..., None, :, :]).reshape(
        lead + (m * n_nodes, n))
    return big, d0


def delay_line_roots(A: np.ndarray, Bu: np.ndarray, K: np.ndarray, delay_s: float, n_nodes: int = 6) -> np.ndarray:
    """The rightmost roots of ẋ = A x + Bu K x(t − λ), computed as :func:`chebyshev_roots` but
    with only the delayed signal w = K x (m components) carried on the Chebyshev nodes: the
    transport equation ∂w/∂t = ∂w/∂θ on [−λ, 0], w(0) = K x(t), collocated at the nodes θ_1..θ_N.
    The matrix is n + m N instead of n (N + 1) (32 against 56 for the body with N = 6); the
    components of the full discretisation outside the range of K only add the (far left)
    eigenvalues of the differentiation matrix. A (…, n, n), Bu (…, n, m), K (…, m, n)."""
    big, _ = _line_matrix(A, Bu, K, delay_s, n_nodes)
    return np.linalg.eigvals(big)


def spectral_abscissa(A, Ad, delay_s: float, n_nodes: int = 12) -> np.ndarray:
    """Real part of the rightmost characteristic root, s⁻¹, (…,)."""
    return chebyshev_roots(A, Ad, delay_s, n_nodes).real.max(axis=-1)


def sampled_abscissa(A: np.ndarray, Bu: np.ndarray, K: np.ndarray, dt_s: float, delay_steps: int) -> float:
    """Growth rate ln|z|max / dt, s⁻¹, of the sampled loop the simulator integrates: x_(n+1) =
    Φ x_n + Γ τ_n with τ_n = K x_(n−D) held over the step (Φ, Γ the exact zero-order-hold
    discretisation of ẋ = A x + Bu τ). One posture: A (8, 8), Bu (8, 4), K (4, 8)."""
    from scipy.linalg import expm

    n, m = A.shape[0], Bu.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, Bu
    E = expm(aug * dt_s)
    Phi, Gam = E[:n, :n], E[:n, n:]
    D = int(delay_steps)
    Z = np.zeros((n * (D + 1), n * (D + 1)))
    Z[:n, :n] = Phi
    Z[:n, n * D:] += Gam @ K
    if D > 0:
        Z[n:, :-n] = np.eye(n * D)
    return float(np.log(np.abs(np.linalg.eigvals(Z)).max()) / dt_s)
