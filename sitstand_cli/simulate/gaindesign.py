"""Posture-gain design for the delayed controller (issue 12): the numerical core.

The posture controller of :mod:`sitstand_cli.simulate` acts with the delay λ (0.1 s). Around a
posture (θ*, θ̇*) of the rise, with the muscles at their activation m* and the joint viscosity B
(everything as simulated), the body linearises to

    ẋ(t) = A x(t) + A_d x(t − λ),   x = (δθ, δθ̇) (8,),
    A   = [[0, I], [∂θ̈/∂θ, ∂θ̈/∂θ̇]]            (body, muscles, viscosity, chair),
    A_d = [[0, 0], [−M⁻¹ U (K_q L, K_q̇ L)]]      (the delayed proportional controller),

with q = L θ (L lower-triangular ones), U the map from generalised forces on q to joint torques
(upper-triangular ones; the identity in joint mode) and K_q, K_q̇ the 4×4 gain matrices (diagonal
for ``structure="diagonal"``). The rightmost characteristic root of this delay equation is
computed by a pseudospectral (Chebyshev collocation) discretisation of the state on [−λ, 0]
(Breda, Maset & Vermiglio 2005): the eigenvalues of an 8(N+1) matrix, of which the rightmost
converge spectrally in N. :func:`sampled_abscissa` gives the exact growth rate of the sampled
loop the simulator integrates (zero-order hold on the step grid, delay D steps) for checks.

:func:`design_gains` chooses the gains that push the rightmost roots left over postures
sampled from seat-off to standing: from several starts scaled to the body (each generalised
coordinate as a delayed inverted pendulum with its closed-form optimum), a soft maximum of the
roots minimised by L-BFGS-B with its exact gradient, then — so that the result is reproducible —
the local minimum of a smooth stability measure, the smoothed spectral abscissa (Vanbiervliet et
al. 2009), by a quasi-Newton method to a tight gradient (:func:`design_from_linearisation`). No integral or
derivative-increment terms are designed (their rows are 0). Details and the numbers measured:
``docs/simulate.md``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitstand_cli.errors import SitstandError, check_option
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

__all__ = [
    "STRUCTURES",
    "Linearisation",
    "linearise",
    "feedback_matrix",
    "chebyshev_roots",
    "spectral_abscissa",
    "sampled_abscissa",
    "GainDesign",
    "design_gains",
    "design_from_linearisation",
    "scalar_optimum",
    "gain_table",
]

STRUCTURES = ("diagonal", "full")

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


#: How a per-matrix LAPACK routine (``np.linalg.eig``, ``eigvals``, ``inv``) is applied to a
#: stack (P, s, s): ``split(fn, stack)``. Serial by default; :func:`_splitter` spreads the stack
#: over threads.
Split = Callable[[Callable[[np.ndarray], Any], np.ndarray], Any]


def _serial(fn: Callable[[np.ndarray], Any], stack: np.ndarray) -> Any:
    return fn(stack)


def _splitter(pool: ThreadPoolExecutor, threads: int) -> Split:
    """``split(fn, stack)``: ``fn`` on ``threads`` contiguous chunks of the stack's first axis,
    the first on the calling thread, the others on ``pool``'s (numpy's LAPACK releases the GIL),
    the results concatenated. ``fn`` treats each matrix on its own with the same LAPACK call as
    on the whole stack, so the result is bit-identical to ``fn(stack)`` (a chunk whose
    eigenvalues are all real comes back real, as numpy returns them; concatenated with a complex
    chunk it becomes complex with zero imaginary parts, as in the whole stack's result)."""
    def split(fn: Callable[[np.ndarray], Any], stack: np.ndarray) -> Any:
        n = min(threads, stack.shape[0])
        if n <= 1:
            return fn(stack)
        edges = np.linspace(0, stack.shape[0], n + 1).round().astype(int)
        rest = [pool.submit(fn, stack[lo:hi]) for lo, hi in zip(edges[1:-1], edges[2:])]
        parts = [fn(stack[:edges[1]])] + [f.result() for f in rest]   # the first chunk on this thread
        if isinstance(parts[0], tuple):
            return tuple(np.concatenate(p) for p in zip(*parts))
        return np.concatenate(parts)
    return split


def _eigen_decomposition(lin: Linearisation, Kq, Kdq, pos_mode: str, delay_s: float, n_nodes: int,
                         split: Split):
    """The delay-line matrices of every posture for the gains (Kq, Kdq), their eigenvalues λ (P,
    size), right eigenvectors X and X⁻¹, the line's first differentiation row d0 and the feedback
    matrix K: what the gradients of :func:`_softmax_grad` and :func:`_top_roots_grad` are made of."""
    K = feedback_matrix(Kq, Kdq, pos_mode)
    big, d0 = _line_matrix(lin.A, lin.Bu, K, delay_s, n_nodes)
    lam, X = split(np.linalg.eig, big)
    return lam, X, split(np.linalg.inv, X), d0, K


def _softmax_grad(lin: Linearisation, Kq, Kdq, pos_mode: str, delay_s: float, n_nodes: int, beta: float,
                  split: Split = _serial):
    """f = (1/β) log Σ exp(β Re λ) over every root of every posture (a smooth upper bound of the
    worst rightmost root, within log(count)/β) and its gradient with respect to Kq and Kdq
    (first-order perturbation of each eigenvalue: dλ_i = (X⁻¹ dM X)_ii)."""
    lam, X, Xi, d0, K = _eigen_decomposition(lin, Kq, Kdq, pos_mode, delay_s, n_nodes, split)
    P, size = lam.shape
    m, n = K.shape
    re = lam.real
    top = re.max()
    e = np.exp(beta * (re - top))
    f = top + np.log(e.sum()) / beta
    w = e / e.sum()
    z = np.einsum("j,pijm->pim", d0, Xi[:, :, n:].reshape(P, size, n_nodes, m))
    G = np.einsum("pi,pia,pbi->ab", w, z, X[:, :n, :]).real      # ∂f/∂K (m, n)
    Umat = _U if pos_mode == "generalised" else np.eye(4)
    return f, -Umat.T @ G[:, :4] @ _L.T, -Umat.T @ G[:, 4:] @ _L.T


@dataclass(frozen=True)
class GainDesign:
    """Designed gains and the stability margin they achieve along the rise.

    Kq, Kdq : (4, 4) N·m/rad and N·m·s/rad on the absolute angle / velocity errors (diagonal for
    the diagonal structure). posture_time_s, roots : (P,) the design postures and the real part of
    the rightmost root at each, s⁻¹. worst_root, worst_time_s : the largest of them and where.
    """

    Kq: np.ndarray
    Kdq: np.ndarray
    structure: str
    pos_mode: str
    posture_time_s: np.ndarray
    roots: np.ndarray
    start_roots: np.ndarray
    delay_s: float
    n_nodes: int
    evaluations: int
    elapsed_s: float

    @property
    def worst_root(self) -> float:
        return float(self.roots.max())

    @property
    def worst_time_s(self) -> float:
        return float(self.posture_time_s[int(np.argmax(self.roots))])

    def as_dict(self) -> dict[str, Any]:
        return {"structure": self.structure, "pos_mode": self.pos_mode, "Kq": self.Kq.tolist(),
                "Kdq": self.Kdq.tolist(), "posture_time_s": self.posture_time_s.tolist(),
                "roots_per_s": self.roots.tolist(), "start_roots_per_s": self.start_roots.tolist(),
                "worst_root_per_s": self.worst_root, "worst_time_s": self.worst_time_s,
                "delay_s": self.delay_s, "chebyshev_nodes": self.n_nodes, "evaluations": self.evaluations,
                "elapsed_s": self.elapsed_s}


def gain_table(design: GainDesign) -> np.ndarray:
    """The (6, 4) gain table of :func:`sitstand_cli.simulate.simulate` for a diagonal design
    (rows Kp^q, Ki^q, Kd^q, Kp^q̇, Ki^q̇, Kd^q̇; the integral and increment rows 0)."""
    if design.structure != "diagonal":
        raise SitstandError("a full (4×4) design has no (6, 4) gain table; pass its matrices as gain_matrices")
    G = np.zeros((6, 4))
    G[0], G[3] = np.diag(design.Kq), np.diag(design.Kdq)
    return G


#: Lower bound of the designed velocity gain per unit stiffness, Kp^q̇ / Kp^q, s. Without it the
#: design can end in an equally stable but nearly undamped hip/lumbar that tracks poorly
#: (sample_data: lumbar RMS 6.5° instead of 3.2°; docs/simulate.md).
MIN_VELOCITY_TIME_S = 0.06

#: Bounds of the diagonal design's parameters: Kp^q in N·m/rad, τ = Kp^q̇ / Kp^q in s.
_KQ_BOUNDS = (1e-2, 1e5)
_TAU_BOUNDS = (MIN_VELOCITY_TIME_S, 1.0)


#: Sharpness β (s) of the soft maximum and L-BFGS-B iterations of the diagonal design's phases 1
#: (every start) and 2 (the best).
_BETAS = (30.0, 30.0)
_ITERS = (25, 40)


def scalar_optimum(a2: np.ndarray, delay_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The delayed PD of one axis ẍ = a² x − k_p x(t − λ) − k_d ẋ(t − λ) (per unit input gain)
    with the leftmost possible rightmost root: the triple real root s* = (√(2 + a²λ²) − 2) / λ
    (stable for a λ < √2), k_d = −(2 s + λ (s² − a²)) e^{sλ}, k_p = −(s² − a²) e^{sλ} − k_d s.
    For a² ≤ 0 the same formula with a² (a stable axis). Returns (s*, k_p, k_d)."""
    a2 = np.asarray(a2, float)
    lam = float(delay_s)
    s = (np.sqrt(np.maximum(2.0 + a2 * lam * lam, 0.0)) - 2.0) / lam
    e = np.exp(s * lam)
    kd = -(2.0 * s + lam * (s * s - a2)) * e
    kp = -(s * s - a2) * e - kd * s
    return s, kp, kd


def _axis_starts(lin: Linearisation, delay_s: float, pos_mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Physically scaled start of the diagonal design: each generalised coordinate q_i taken as
    its own delayed inverted pendulum — stiffness per unit inertia a_i² (the diagonal of the
    open-loop stiffness in q, gravity and muscles) and input gain b_i (the diagonal of the map
    from the controller's force to q̈) at the posture that needs the most — with the scalar
    optimum's gains (:func:`scalar_optimum`). Returns Kp^q (4,) and τ = Kp^q̇ / Kp^q (4,)."""
    Umat = _U if pos_mode == "generalised" else np.eye(4)
    Linv = np.linalg.inv(_L)
    Aq = _L @ lin.A[:, 4:, :4] @ Linv                         # q̈ per unit q (P, 4, 4)
    Bq = _L @ lin.Bu[:, 4:, :] @ Umat                         # q̈ per unit generalised force
    a2 = np.diagonal(Aq, axis1=1, axis2=2)
    b = np.maximum(np.diagonal(Bq, axis1=1, axis2=2), 1e-9)
    a2 = np.minimum(a2, 1.9 / delay_s ** 2)                   # beyond √2 / λ no delayed PD: the limit
    _, kp, kd = scalar_optimum(a2, delay_s)
    kq = (kp / b).max(axis=0)
    tau = np.clip((kd / b).max(axis=0) / kq, *_TAU_BOUNDS)
    return np.clip(kq, *_KQ_BOUNDS), tau


def _start(seg: SegmentParams, theta_stand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start gains: 3 × the gravity stiffness of each segment about its own angle at the
    standing posture (g Σ m C), velocity gains 0.1 s × that."""
    L, Lg, m = seg.length_m, seg.com_m, seg.mass_kg
    C = np.tril(np.broadcast_to(L, (4, 4)), -1) + np.diag(Lg)
    bg = 9.81 * (m @ C) * np.abs(np.sin(np.cumsum(theta_stand)))
    kq = 3.0 * np.maximum(bg, 5.0)
    return kq, 0.1 * kq


def design_gains(theta, dtheta, activation, seg: SegmentParams, muscles: mu.MuscleParams | None,
                 viscosity, *, time_s=None, chair: sk.ChairParams | None = None, delay_s: float = 0.1,
                 structure: str = "diagonal", pos_mode: str = "generalised", n_nodes: int = 6,
                 check_nodes: int = 16, max_evaluations: int | None = None, threads: int | None = None) -> GainDesign:
    """Posture gains minimising the worst rightmost root over the given postures ((P, 4) θ, θ̇,
    (P, 13) activation; typically 11 from seat-off to standing): the body linearised there
    (:func:`linearise`), then :func:`design_from_linearisation` (which documents the method and
    ``threads``); the start gains reported are those of :func:`_start` (3 × the gravity
    stiffness)."""
    check_option("gain structure", structure, STRUCTURES)
    check_option("pos_mode", pos_mode, ("joint", "generalised"))
    t0 = time.perf_counter()
    th = np.atleast_2d(np.asarray(theta, float))
    lin = linearise(th, dtheta, activation, seg, muscles, viscosity, chair)
    kq0, kdq0 = _start(seg, th[-1])
    return design_from_linearisation(lin, time_s, delay_s=delay_s, structure=structure, pos_mode=pos_mode,
                                     n_nodes=n_nodes, check_nodes=check_nodes, max_evaluations=max_evaluations,
                                     extra_start=(kq0, kdq0 / kq0), t0=t0, threads=threads)


def design_from_linearisation(lin: Linearisation, time_s=None, *, delay_s: float = 0.1, structure: str = "diagonal",
                              pos_mode: str = "generalised", n_nodes: int = 6, check_nodes: int = 16,
                              max_evaluations: int | None = None, extra_start=None,
                              t0: float | None = None, threads: int | None = None) -> GainDesign:
    """Posture gains minimising the worst rightmost root of ẋ = A_p x + Bu_p K x(t − λ) over the
    postures p of ``lin``.

    Diagonal structure (8 numbers: log Kp^q and log τ, Kp^q̇ = τ Kp^q, τ ≥
    :data:`MIN_VELOCITY_TIME_S`), in three phases (the starts ranked by the worst root):

    1. global: starts from the physically scaled guess (:func:`_axis_starts`) × 0.5, 1, 2, with
       its τ and with τ = 0.1, 0.2 s, and ``extra_start``; each improved by a few L-BFGS-B steps
       on a soft maximum of all roots (β = 30 s);
    2. the best (by its worst root) sharpened (β = 30 s, L-BFGS-B with the exact gradient);
    3. from there, the local minimum of the smoothed spectral abscissa α̃ of all postures
       (:func:`_smoothed_abscissa`, level :data:`SMOOTH_LEVEL_S`) by :func:`_smooth_stage`'s
       quasi-Newton method to a projected gradient below 1e-7. The minimax of the worst root sits
       where roots coalesce and several postures are active at once (not differentiable: its
       solution moved by 1 % for inputs perturbed by 1e-12); α̃ is smooth there, so its minimum is
       a well-conditioned stationary point that any machine reaches to ~1e-8 (docs/simulate.md).

    ``structure="full"``: 4×4 matrices Kq, Kdq (32 numbers), started from the diagonal design
    and minimised on the soft maximum (β = 30, then 100 s); kept only if its worst root is lower
    than the diagonal design's. The optimiser uses ``n_nodes`` Chebyshev nodes, the reported roots
    ``check_nodes``.

    ``threads``: the eigenproblems of an evaluation (one per posture) are split over this many
    threads (default: as many as BLAS may use here, e.g. the chain's budget; at most the
    postures and the cores), each running single-threaded LAPACK. The design is bit-identical
    for any number of threads (each matrix gets the same LAPACK call; the optimiser sees the
    same numbers in the same order).
    """
    check_option("gain structure", structure, STRUCTURES)
    check_option("pos_mode", pos_mode, ("joint", "generalised"))
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise SitstandError(f"invalid value {threads!r} for the gain design's threads: expected an integer >= 1")
    import scipy.optimize  # noqa: F401  (loaded before the limit below, so that its BLAS is limited too)
    from threadpoolctl import threadpool_info, threadpool_limits

    t0 = time.perf_counter() if t0 is None else t0
    # 22 eigenproblems of 32×32 per evaluation: BLAS threads only cost; threads over the postures instead
    allowed = _threads_allowed(threadpool_info()) if threads is None else threads
    with threadpool_limits(1):
        n = max(1, min(allowed, lin.A.shape[0]))
        with (ThreadPoolExecutor(max_workers=n - 1) if n > 1 else nullcontext()) as pool:
            split = _serial if pool is None else _splitter(pool, n)
            return _design(lin, time_s, delay_s, structure, pos_mode, n_nodes, check_nodes, max_evaluations,
                           extra_start, t0, split)


def _threads_allowed(info: list[dict[str, Any]]) -> int:
    """The BLAS thread limit in force before the design's own limit of 1 (``threadpool_info()``;
    the chain sets it on every BLAS library to its budget: 1 per subject process in a batch) —
    the largest over the BLAS libraries loaded, since some stay at 1 whatever the limit (OpenSim
    bundles a single-threaded OpenBLAS) — at most the cores this process may use; 1 if no BLAS
    was found."""
    blas = [lib["num_threads"] for lib in info if lib.get("user_api") == "blas"]
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, min(max(blas, default=1), cores))


def _diag_gains(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    kq = np.exp(p[:4])
    return np.diag(kq), np.diag(kq * np.exp(p[4:]))


#: The level F₀ (s, per posture) of the smoothed spectral abscissa of the final stage
#: (:func:`_smoothed_abscissa`): the body's transient energy ∫‖e^{(M − sI)t}‖² dt summed over
#: the P postures equals F₀ P at s = α̃. Smaller is smoother (α̃ further right of the worst root),
#: larger is closer to the minimax of the worst root but harder to converge; chosen by measurement
#: (docs/simulate.md, *Gain design*, phase 3, and *Why the smooth stage*).
SMOOTH_LEVEL_S = 1000.0

#: Most quasi-Newton steps of the final stage (the sample subject converges in 144 evaluations).
_SMOOTH_STEPS = 150


def _smoothed_abscissa(lin: Linearisation, p: np.ndarray, pos_mode: str, delay_s: float, n_nodes: int,
                       level: float, split: Split = _serial, s_guess: float | None = None):
    """The smoothed spectral abscissa α̃ (1/s) of the delay-line matrices of every posture for the
    diagonal parameters p (:func:`sitstand_cli.simulate.smoothed.smoothed_abscissa`, the state's
    first 8 components — angles and velocities — weighted), its gradient with respect to p (8,)
    and the spectral abscissa α."""
    from .smoothed import smoothed_abscissa

    Kq, Kdq = _diag_gains(p)
    lam, X, Xi, d0, K = _eigen_decomposition(lin, Kq, Kdq, pos_mode, delay_s, n_nodes, split)
    P = lam.shape[0]
    m, n = K.shape
    s, dM, alpha = smoothed_abscissa(lam, X, Xi, n, level, s_guess, rows=slice(n, None), cols=slice(0, n))
    GK = np.einsum("j,pjab->ab", d0, dM.reshape(P, n_nodes, m, n))      # ∂α̃/∂K through the line's K rows
    Umat = _U if pos_mode == "generalised" else np.eye(4)
    gq = np.diag(-Umat.T @ GK[:, :4] @ _L.T)
    gdq = np.diag(-Umat.T @ GK[:, 4:] @ _L.T)
    kq, kdq = np.diag(Kq), np.diag(Kdq)
    return s, np.concatenate([gq * kq + gdq * kdq, gdq * kdq]), alpha


def _smooth_stage(lin, p, bounds, pos_mode, delay_s, n_nodes, evals, level: float = SMOOTH_LEVEL_S,
                  split: Split = _serial, max_steps: int = 100) -> tuple[np.ndarray, float]:
    """The final stage of :func:`design_from_linearisation`: the local minimum of the smoothed
    spectral abscissa (:func:`_smoothed_abscissa`) from p by
    :func:`sitstand_cli.simulate.smoothed.minimise` (projected quasi-Newton to a projected
    gradient below 1e-7 1/s per log unit). Returns the parameters and α̃ there."""
    from .smoothed import minimise

    last = [None]

    def obj(v):
        evals[0] += 1
        a, g, _ = _smoothed_abscissa(lin, v, pos_mode, delay_s, n_nodes, level, split, last[0])
        last[0] = a
        return a, g

    lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    return minimise(obj, p, lo, hi, max_steps=max_steps)


def _design(lin, time_s, delay_s, structure, pos_mode, n_nodes, check_nodes, max_evaluations, extra_start,
            t0, split: Split = _serial) -> GainDesign:
    from scipy.optimize import minimize

    P = lin.A.shape[0]
    times = np.arange(P, dtype=float) if time_s is None else np.asarray(time_s, float)
    evals = [0]

    def roots_of(Kq, Kdq, nodes):
        K = feedback_matrix(Kq, Kdq, pos_mode)
        big, _ = _line_matrix(lin.A, lin.Bu, K, delay_s, nodes)    # as delay_line_roots
        return split(np.linalg.eigvals, big).real.max(axis=-1)

    def worst_of(p):  # the optimiser's measure of a diagonal design: its worst root
        return float(roots_of(*_diag_gains(p), n_nodes).max())

    iters = max_evaluations or 150  # L-BFGS-B iterations per step

    def diag_obj(p, beta):
        # p = (log Kp^q, log τ) with Kp^q̇ = τ Kp^q: τ (s) is bounded below (MIN_VELOCITY_TIME_S)
        evals[0] += 1
        kq = np.exp(p[:4])
        kdq = kq * np.exp(p[4:])
        f, gq, gdq = _softmax_grad(lin, np.diag(kq), np.diag(kdq), pos_mode, delay_s, n_nodes, beta, split)
        gq, gdq = np.diag(gq), np.diag(gdq)
        return f, np.concatenate([gq * kq + gdq * kdq, gdq * kdq])

    bounds = [tuple(np.log(_KQ_BOUNDS))] * 4 + [tuple(np.log(_TAU_BOUNDS))] * 4
    lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    kq_a, tau_a = _axis_starts(lin, delay_s, pos_mode)
    starts = [(kq_a * f, tau_a) for f in (1.0, 0.5, 2.0)] + [(kq_a, np.full(4, r)) for r in (0.1, 0.2)]
    if extra_start is not None:
        starts.append((np.asarray(extra_start[0], float), np.asarray(extra_start[1], float)))
    p_starts = [np.clip(np.log(np.concatenate([kq, tau])), lo, hi) for kq, tau in starts]
    start_p = p_starts[-1]
    # 1. global: a few soft-maximum steps from every start
    firsts = [minimize(diag_obj, p0, args=(_BETAS[0],), jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": min(_ITERS[0], iters)}).x for p0 in p_starts]
    pool = [(worst_of(p), i, p) for i, p in enumerate(firsts + p_starts)]
    pool.sort(key=lambda c: c[:2])
    # 2. the best sharpened, 3. taken to the (smooth, well-defined) minimum of the smoothed abscissa
    p = minimize(diag_obj, pool[0][2], args=(_BETAS[1],), jac=True, method="L-BFGS-B", bounds=bounds,
                 options={"maxiter": min(_ITERS[1], iters)}).x
    p, _ = _smooth_stage(lin, p, bounds, pos_mode, delay_s, n_nodes, evals, split=split,
                         max_steps=min(_SMOOTH_STEPS, iters))
    w = worst_of(p)
    Kq, Kdq = _diag_gains(p)
    if structure == "full":
        scale = np.concatenate([np.diag(Kq), np.diag(Kdq)]).reshape(2, 1, 4)

        def full_obj(v, beta):
            evals[0] += 1
            M = v.reshape(2, 4, 4) * scale
            f, gq, gdq = _softmax_grad(lin, M[0], M[1], pos_mode, delay_s, n_nodes, beta, split)
            return f, (np.stack([gq, gdq]) * scale).ravel()

        v = np.concatenate([np.eye(4), np.eye(4)]).ravel()
        for beta in (30.0, 100.0):
            v = minimize(full_obj, v, args=(beta,), jac=True, method="L-BFGS-B", options={"maxiter": iters}).x
        M = v.reshape(2, 4, 4) * scale
        if roots_of(M[0], M[1], n_nodes).max() < w:     # keep the best: the diagonal design otherwise
            Kq, Kdq = M[0], M[1]
    roots = roots_of(Kq, Kdq, check_nodes)
    start_roots = roots_of(*_diag_gains(start_p), check_nodes)
    return GainDesign(Kq=Kq, Kdq=Kdq, structure=structure, pos_mode=pos_mode, posture_time_s=times,
                      roots=roots, start_roots=start_roots, delay_s=float(delay_s), n_nodes=int(check_nodes),
                      evaluations=evals[0], elapsed_s=time.perf_counter() - t0)
