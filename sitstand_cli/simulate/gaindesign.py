"""Posture-gain design for the delayed controller (issue 12): the numerical core.

The posture controller of :mod:`sitstand_cli.simulate` acts with the delay λ (0.1 s). Around a
posture (θ*, θ̇*) of the rise, with the muscles at their activation m* and the joint viscosity B
(everything as simulated), the body linearises to

    ẋ(t) = A x(t) + A_d x(t − λ),   x = (δθ, δθ̇) (8,),
    A   = [[0, I], [∂θ̈/∂θ, ∂θ̈/∂θ̇]]            (body, muscles, viscosity, chair),
    A_d = [[0, 0], [−M⁻¹ U (K_q L, K_q̇ L)]]      (the delayed proportional controller),

with q = L θ (L lower-triangular ones), U the map from generalised forces on q to joint torques
(upper-triangular ones; the identity in joint mode) and K_q, K_q̇ the 4×4 gain matrices (diagonal
for ``structure="diagonal"``; K_q̇ tridiagonal for ``"coupled"``). The rightmost characteristic
roots of this delay equation are computed by a pseudospectral (Chebyshev collocation)
discretisation of the delay (Breda, Maset & Vermiglio 2005) in
:mod:`sitstand_cli.simulate.delayroots` (the linearisation and the roots; their names are
importable from here too).

:func:`design_gains` chooses the gains that push the rightmost roots left over postures
sampled from seat-off to standing: from several starts scaled to the body (each generalised
coordinate as a delayed inverted pendulum with its closed-form optimum), a soft maximum of the
roots minimised by L-BFGS-B with its exact gradient, then — so that the result is reproducible —
the local minimum of a smooth stability measure, the smoothed spectral abscissa (Vanbiervliet et
al. 2009), by a quasi-Newton method to a tight gradient (:func:`design_from_linearisation`); where
the diagonal gains miss the margin (``structure="auto"``), the same smooth minimum with the
neighbouring segments' velocity terms added. No integral or
derivative-increment terms are designed (their rows are 0). Details and the numbers measured:
``docs/simulate.md``.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitstand_cli.errors import SitstandError, check_option
from sitstand_cli.parallel import map_in_order
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

from .delayroots import (_L, _U, Linearisation, _line_matrix, chebyshev_roots, delay_line_roots,  # noqa: F401 (re-exported)
                         feedback_matrix, linearise, sampled_abscissa, spectral_abscissa)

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

STRUCTURES = ("auto", "diagonal", "coupled", "full")


#: How a per-matrix LAPACK routine (:func:`_eig`, :func:`_eigvals`, :func:`_inv`) is applied to a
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


def _kernel(name: str):
    """numpy's stacked LAPACK kernel behind ``np.linalg.<name>`` (its private ``_umath_linalg``),
    None where a numpy moved it (the public call is used then)."""
    try:
        from numpy.linalg import _umath_linalg
        return getattr(_umath_linalg, name)
    except (ImportError, AttributeError):  # pragma: no cover - numpy's private module moved
        return None


_EIG, _EIGVALS, _INV = _kernel("eig"), _kernel("eigvals"), _kernel("inv")


def _lapack_errors(message: str):
    """The floating-point state numpy's ``np.linalg`` calls its kernels in: LAPACK's failure
    (flagged as an invalid value) raises LinAlgError with ``message``."""
    def fail(*_):
        raise np.linalg.LinAlgError(message)
    return np.errstate(call=fail, invalid="call", over="ignore", divide="ignore", under="ignore")


def _eig(stack: np.ndarray):
    """``np.linalg.eig(stack)`` of a real float stack (…, s, s), bit-identical (the same kernel,
    the same LAPACK call per matrix; real results where every eigenvalue is real, as numpy
    returns them) without the public wrapper's per-call overhead; the public call where the
    private kernel is missing or refuses the arguments, or for other inputs (its checks and
    errors: non-finite entries, other dtypes)."""
    if _EIG is not None and stack.dtype == np.float64 and stack.ndim >= 2 and np.isfinite(stack).all():
        try:
            with _lapack_errors("Eigenvalues did not converge"):
                w, v = _EIG(stack, signature="d->DD")
        except TypeError:  # pragma: no cover - the private kernel's signature changed
            return np.linalg.eig(stack)
        return (w.real, v.real) if (w.imag == 0.0).all() else (w, v)
    return np.linalg.eig(stack)


def _eigvals(stack: np.ndarray) -> np.ndarray:
    """``np.linalg.eigvals(stack)`` of a real float stack, bit-identical, as :func:`_eig`."""
    if _EIGVALS is not None and stack.dtype == np.float64 and stack.ndim >= 2 and np.isfinite(stack).all():
        try:
            with _lapack_errors("Eigenvalues did not converge"):
                w = _EIGVALS(stack, signature="d->D")
        except TypeError:  # pragma: no cover - the private kernel's signature changed
            return np.linalg.eigvals(stack)
        return w.real if (w.imag == 0.0).all() else w
    return np.linalg.eigvals(stack)


def _inv(stack: np.ndarray) -> np.ndarray:
    """``np.linalg.inv(stack)`` of a float or complex stack, bit-identical, as :func:`_eig`."""
    sig = {np.dtype(np.float64): "d->d", np.dtype(np.complex128): "D->D"}.get(stack.dtype)
    if _INV is not None and sig is not None and stack.ndim >= 2:
        try:
            with _lapack_errors("Singular matrix"):
                return _INV(stack, signature=sig)
        except TypeError:  # pragma: no cover - the private kernel's signature changed
            pass
    return np.linalg.inv(stack)


def _eigen_decomposition(lin: Linearisation, Kq, Kdq, pos_mode: str, delay_s: float, n_nodes: int,
                         split: Split):
    """The delay-line matrices of every posture for the gains (Kq, Kdq), their eigenvalues λ (P,
    size), right eigenvectors X and X⁻¹, the line's first differentiation row d0 and the feedback
    matrix K: what the gradients of :func:`_softmax_grad` and :func:`_top_roots_grad` are made of."""
    K = feedback_matrix(Kq, Kdq, pos_mode)
    big, d0 = _line_matrix(lin.A, lin.Bu, K, delay_s, n_nodes)
    lam, X = split(_eig, big)
    return lam, X, split(_inv, X), d0, K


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

#: Phase 1's starts from the axis guess: its gains × these factors (with its τ). × 2 was dropped
#: (issue 21, design time): on the 10 bodies measured it never ended phase 1 best and cost the most
#: evaluations (40–124 of 310–530); docs/simulate.md.
_AXIS_FACTORS = (1.0, 0.5)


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

    1. global: starts from the physically scaled guess (:func:`_axis_starts`) × 1, 0.5, with
       its τ and with τ = 0.1, 0.2 s, and ``extra_start``; each improved by a few L-BFGS-B steps
       on a soft maximum of all roots (β = 30 s);
    2. the best (by its worst root) sharpened (β = 30 s, L-BFGS-B with the exact gradient);
    3. from there, the local minimum of the smoothed spectral abscissa α̃ of all postures
       (:func:`_smoothed_abscissa`, level :data:`SMOOTH_LEVEL_S`) by :func:`_smooth_stage`'s
       quasi-Newton method to a projected gradient below 1e-7. The minimax of the worst root sits
       where roots coalesce and several postures are active at once (not differentiable: its
       solution moved by 1 % for inputs perturbed by 1e-12); α̃ is smooth there, so its minimum is
       a well-conditioned stationary point that any machine reaches to ~1e-8 (docs/simulate.md).

    ``structure="coupled"``: from the diagonal design, step 4 — K_q diagonal and K_q̇ tridiagonal
    (14 numbers: each segment's velocity feedback also takes the velocity errors of its
    neighbours, the segments it shares a joint with), the local minimum of α̃ as in step 3
    (:data:`_COUPLED_LBFGS_STEPS` L-BFGS-B steps, then the quasi-Newton polish), started with the
    neighbours' terms 0. ``structure="auto"`` (the ``simulate`` step's default): the diagonal
    design, and step 4 only where its worst root misses :data:`DESIGN_MARGIN_PER_S`, the coupled
    gains kept if their worst root is lower. The returned design's ``structure`` is the one of its
    gains ("diagonal" or "coupled").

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
                           extra_start, t0, split, n)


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

#: ``structure="auto"``: the margin (1/s) the diagonal design must reach, else the coupled
#: structure is designed from it (issue 21's bar: every posture's rightmost root below −0.2 1/s).
DESIGN_MARGIN_PER_S = -0.2

#: The coupled stage: L-BFGS-B steps on the smoothed abscissa before the quasi-Newton polish, and
#: the bounds of the neighbours' velocity terms in units of the geometric mean of the two
#: segments' diagonal velocity gains of the diagonal design.
_COUPLED_LBFGS_STEPS = 40
_COUPLING_BOUNDS = (-10.0, 10.0)


#: The off-diagonal entries of K_q̇ the coupled structure designs (row-major): each segment's
#: velocity feedback also takes the velocity errors of the segments it shares a joint with.
_NEIGHBOURS = np.eye(4, k=1, dtype=bool) | np.eye(4, k=-1, dtype=bool)


def _coupled_gains(p: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The coupled structure's gains: p = (log Kp^q, log τ, c) (14,), K_q diagonal, K_q̇ with the
    diagonal τ Kp^q and the neighbours' entries c × ``scale`` (6,) (N·m·s/rad)."""
    Kq, Kdq = _diag_gains(p[:8])
    Kdq[_NEIGHBOURS] = p[8:] * scale
    return Kq, Kdq


def _smoothed_abscissa(lin: Linearisation, p: np.ndarray, pos_mode: str, delay_s: float, n_nodes: int,
                       level: float, split: Split = _serial, s_guess: float | None = None,
                       scale: np.ndarray | None = None):
    """The smoothed spectral abscissa α̃ (1/s) of the delay-line matrices of every posture for the
    diagonal parameters p (8,) — or, with ``scale``, the coupled structure's (14,)
    (:func:`_coupled_gains`) — (:func:`sitstand_cli.simulate.smoothed.smoothed_abscissa`, the
    state's first 8 components — angles and velocities — weighted), its gradient with respect to p
    and the spectral abscissa α."""
    from .smoothed import smoothed_abscissa

    Kq, Kdq = _diag_gains(p) if scale is None else _coupled_gains(p, scale)
    lam, X, Xi, d0, K = _eigen_decomposition(lin, Kq, Kdq, pos_mode, delay_s, n_nodes, split)
    P = lam.shape[0]
    m, n = K.shape
    s, dM, alpha = smoothed_abscissa(lam, X, Xi, n, level, s_guess, rows=slice(n, None), cols=slice(0, n))
    GK = np.einsum("j,pjab->ab", d0, dM.reshape(P, n_nodes, m, n))      # ∂α̃/∂K through the line's K rows
    Umat = _U if pos_mode == "generalised" else np.eye(4)
    Gdq = -Umat.T @ GK[:, 4:] @ _L.T
    gq = np.diag(-Umat.T @ GK[:, :4] @ _L.T)
    gdq = np.diag(Gdq)
    kq, kdq = np.diag(Kq), np.diag(Kdq)
    grad = np.concatenate([gq * kq + gdq * kdq, gdq * kdq])
    return s, (grad if scale is None else np.concatenate([grad, Gdq[_NEIGHBOURS] * scale])), alpha


def _smooth_stage(lin, p, bounds, pos_mode, delay_s, n_nodes, evals, level: float = SMOOTH_LEVEL_S,
                  split: Split = _serial, max_steps: int = 100, scale: np.ndarray | None = None,
                  lbfgs_steps: int = 0) -> tuple[np.ndarray, float]:
    """The final stage of :func:`design_from_linearisation`: the local minimum of the smoothed
    spectral abscissa (:func:`_smoothed_abscissa`; the coupled structure with ``scale``) from p by
    :func:`sitstand_cli.simulate.smoothed.minimise` (projected quasi-Newton to a projected
    gradient below 1e-7 1/s per log unit), after ``lbfgs_steps`` L-BFGS-B steps on the same
    function (cheaper per step far from the minimum; the fixed point is the same). Returns the
    parameters and α̃ there."""
    from scipy.optimize import minimize

    from .smoothed import minimise

    last = [None]

    def obj(v):
        evals[0] += 1
        a, g, _ = _smoothed_abscissa(lin, v, pos_mode, delay_s, n_nodes, level, split, last[0], scale)
        last[0] = a
        return a, g

    if lbfgs_steps:
        p = minimize(obj, p, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": lbfgs_steps}).x
    lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    return minimise(obj, p, lo, hi, max_steps=max_steps)


def _design(lin, time_s, delay_s, structure, pos_mode, n_nodes, check_nodes, max_evaluations, extra_start,
            t0, split: Split = _serial, threads: int = 1) -> GainDesign:
    from scipy.optimize import minimize

    P = lin.A.shape[0]
    times = np.arange(P, dtype=float) if time_s is None else np.asarray(time_s, float)
    evals = [0]

    def roots_of(Kq, Kdq, nodes):
        K = feedback_matrix(Kq, Kdq, pos_mode)
        big, _ = _line_matrix(lin.A, lin.Bu, K, delay_s, nodes)    # as delay_line_roots
        return split(_eigvals, big).real.max(axis=-1)

    def worst_of(p):  # the optimiser's measure of a diagonal design: its worst root
        return float(roots_of(*_diag_gains(p), n_nodes).max())

    iters = max_evaluations or 150  # L-BFGS-B iterations per step

    counting = threading.Lock()  # phase 1's starts run on the threads

    def diag_obj(p, beta, how=split):
        # p = (log Kp^q, log τ) with Kp^q̇ = τ Kp^q: τ (s) is bounded below (MIN_VELOCITY_TIME_S)
        with counting:
            evals[0] += 1
        kq = np.exp(p[:4])
        kdq = kq * np.exp(p[4:])
        f, gq, gdq = _softmax_grad(lin, np.diag(kq), np.diag(kdq), pos_mode, delay_s, n_nodes, beta, how)
        gq, gdq = np.diag(gq), np.diag(gdq)
        return f, np.concatenate([gq * kq + gdq * kdq, gdq * kdq])

    bounds = [tuple(np.log(_KQ_BOUNDS))] * 4 + [tuple(np.log(_TAU_BOUNDS))] * 4
    lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    kq_a, tau_a = _axis_starts(lin, delay_s, pos_mode)
    starts = [(kq_a * f, tau_a) for f in _AXIS_FACTORS] + [(kq_a, np.full(4, r)) for r in (0.1, 0.2)]
    if extra_start is not None:
        starts.append((np.asarray(extra_start[0], float), np.asarray(extra_start[1], float)))
    p_starts = [np.clip(np.log(np.concatenate([kq, tau])), lo, hi) for kq, tau in starts]
    start_p = p_starts[-1]
    # 1. global: a few soft-maximum steps from every start — the starts on the threads, each
    # evaluation's eigenproblems in one call (the same LAPACK call per matrix as split: bit-identical)
    firsts = map_in_order(lambda p0: minimize(diag_obj, p0, args=(_BETAS[0], _serial), jac=True, method="L-BFGS-B",
                                              bounds=bounds, options={"maxiter": min(_ITERS[0], iters)}).x,
                          p_starts, threads=threads)
    pool = [(worst_of(p), i, p) for i, p in enumerate(firsts + p_starts)]
    pool.sort(key=lambda c: c[:2])
    # 2. the best sharpened, 3. taken to the (smooth, well-defined) minimum of the smoothed abscissa
    p = minimize(diag_obj, pool[0][2], args=(_BETAS[1],), jac=True, method="L-BFGS-B", bounds=bounds,
                 options={"maxiter": min(_ITERS[1], iters)}).x
    p, _ = _smooth_stage(lin, p, bounds, pos_mode, delay_s, n_nodes, evals, split=split,
                         max_steps=min(_SMOOTH_STEPS, iters))
    w = worst_of(p)
    Kq, Kdq = _diag_gains(p)
    used = "diagonal" if structure in ("auto", "diagonal") else structure
    if structure == "coupled" or (structure == "auto" and w >= DESIGN_MARGIN_PER_S):
        # 4. the coupled structure from the diagonal optimum (the neighbours' velocity terms 0)
        scale = np.sqrt(np.outer(np.diag(Kdq), np.diag(Kdq)))[_NEIGHBOURS]
        pc, _ = _smooth_stage(lin, np.concatenate([p, np.zeros(6)]), bounds + [_COUPLING_BOUNDS] * 6, pos_mode,
                              delay_s, n_nodes, evals, split=split, max_steps=min(_SMOOTH_STEPS, iters),
                              scale=scale, lbfgs_steps=min(_COUPLED_LBFGS_STEPS, iters))
        Kq_c, Kdq_c = _coupled_gains(pc, scale)
        if structure == "coupled" or roots_of(Kq_c, Kdq_c, n_nodes).max() < w:   # auto: kept if better
            Kq, Kdq, used = Kq_c, Kdq_c, "coupled"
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
    return GainDesign(Kq=Kq, Kdq=Kdq, structure=used, pos_mode=pos_mode, posture_time_s=times,
                      roots=roots, start_roots=start_roots, delay_s=float(delay_s), n_nodes=int(check_nodes),
                      evaluations=evals[0], elapsed_s=time.perf_counter() - t0)
