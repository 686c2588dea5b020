"""Batched QP of the activation decomposition (SPEC §8): the closest feasible activations.

Per time sample t, with E_t = A diag(a_t) (joints × muscles, N·m per unit activation) and
d_t = τ_t − A b_t (N·m), find

    m'_t = argmin ‖m' − m_t‖²   subject to   E_t m' + r_t = d_t,   0 ≤ m' ≤ 1,

where r_t (N·m) is the torque each joint receives from a reserve actuator. The default
(``reserve_weight=inf``) is the *lexicographic* rule: r_t is the smallest reserve (in the
Euclidean norm) that makes the equality attainable within the bounds, and m'_t is the closest
activation among those that attain it. So r_t = 0 exactly whenever the equality can be met,
and a reserve is never spread over a joint that does not need it. A finite ``reserve_weight`` w
instead solves the penalised problem min ‖m' − m‖² + w‖r‖² exactly, whose reserves are
r = λ/(2w) ≠ 0 even for attainable torques.

The algorithm (docs/qp.md) works on all samples at once:

1. a semismooth Newton method on the 4-dimensional dual of the penalised problem (strongly
   concave, piecewise quadratic) with an exact line search; it finds the active set
   (which muscles are at 0, free or at 1) in a handful of iterations;
2. a polish that solves the equality-constrained problem of that active set exactly (a 4 × 4
   solve, or an SVD where the free muscles do not span the joints, whose null space is where a
   reserve is needed);
3. a verification of the KKT conditions of every sample (:func:`kkt_residual`); in the
   lexicographic mode samples that fail are solved again with a 1000× larger internal weight;
   any still failing go to a per-sample primal active-set loop (exact subproblems), counted
   in ``QPResult.n_fallback``.

No Python loop runs over samples except that last-resort loop (which normally runs zero times).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import SitstandError, SitstandWarning

__all__ = ["QPResult", "solve_activations", "decompose", "kkt_residual", "kkt_components"]

#: Internal penalty used to identify the active set in lexicographic mode, in scaled units
#: (E scaled to unit largest row norm): 1/w. The polish removes its effect exactly.
_ID_EPS = (1e-8, 1e-11)
#: Relative singular-value threshold below which the free muscles are taken not to span a
#: direction of joint-torque space (a reserve is then needed along it).
_RANK_RTOL = 1e-9
#: Relative condition number of E_F E_Fᵀ above which the polish uses the SVD path.
_COND_DIRECT = 1e8


@dataclass(frozen=True)
class QPResult:
    """Solution of :func:`solve_activations` for T samples, p joints and n muscles.

    Multipliers follow the Lagrangian ‖m' − m‖² + w‖r‖² − λᵀ(E m' + r − d) − z_loᵀ m'
    − z_upᵀ(1 − m'), so stationarity reads 2(m' − m) = Eᵀλ + z_lo − z_up.
    """

    #: Activations m' ∈ [0, 1], (T, n).
    activation: np.ndarray
    #: Reserve torque each joint received, N·m, (T, p); exactly 0 where ``feasible``.
    reserve: np.ndarray
    #: True where the torques were met by the muscles alone (within ``tol``), (T,).
    feasible: np.ndarray
    #: Semismooth Newton iterations each sample took, (T,) int.
    iterations: np.ndarray
    #: Relative KKT residual of each sample (:func:`kkt_residual`), (T,).
    kkt_residual: np.ndarray
    #: ‖m' − m‖² (+ w‖r‖² when ``reserve_weight`` is finite), (T,).
    objective: np.ndarray
    #: Equality multipliers λ, 1/(N·m)·(unit activation), (T, p).
    multiplier: np.ndarray
    #: Lower-bound multipliers z_lo ≥ 0, (T, n).
    bound_multiplier_lower: np.ndarray
    #: Upper-bound multipliers z_up ≥ 0, (T, n).
    bound_multiplier_upper: np.ndarray
    #: ``inf`` for the lexicographic reserve rule, else the finite penalty w, 1/(N·m)².
    reserve_weight: float = math.inf
    #: Samples that needed the per-sample last-resort solver.
    n_fallback: int = 0
    #: Non-fatal conditions (also issued as SitstandWarning).
    warnings: tuple[str, ...] = field(default_factory=tuple)


# --------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------


def _as_float(name: str, value: object, ndim: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != ndim:
        raise SitstandError(f"{name}: expected a {ndim}-d array, got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        first = np.argwhere(bad)[0]
        raise SitstandError(
            f"{name}: expected finite numbers, found {arr[tuple(first)]} at index {tuple(int(i) for i in first)}"
        )
    return arr


def _check_problem(E, d, m):
    E = _as_float("E", E, 3)
    d = _as_float("d", d, 2)
    m = _as_float("m", m, 2)
    T, p, n = E.shape
    if d.shape != (T, p):
        raise SitstandError(f"d: expected shape {(T, p)} to match E {E.shape}, got {d.shape}")
    if m.shape != (T, n):
        raise SitstandError(f"m: expected shape {(T, n)} to match E {E.shape}, got {m.shape}")
    return E, d, m


# --------------------------------------------------------------------------------------------
# KKT residual (used by the solver's verification and by the tests)
# --------------------------------------------------------------------------------------------


def kkt_components(E, d, m, activation, reserve, multiplier, z_lower, z_upper,
                   reserve_weight: float = math.inf, upper_bound=None) -> dict[str, np.ndarray]:
    """Per-sample relative violations of the KKT conditions, each (T,), dimensionless.

    * ``equality``: max_j |E m' + r − d|_j / (1 + |d_j|);
    * ``bounds``: max(−m', m' − 1, 0);
    * ``stationarity``: max_i |2(m' − m) − Eᵀλ − z_lo + z_up|_i / s_i;
    * ``dual_sign``: max_i max(−z_lo,i, −z_up,i, 0) / s_i;
    * ``complementarity``: max_i (|z_lo,i m'_i| + |z_up,i (1 − m'_i)|) / s_i;

    where s_i = 1 + Σ_j |E_ji λ_j| is the size of the terms that make (Eᵀλ)_i (its rounding
    scale; 1 for a multiplier-free muscle).
    * ``reserve``: for w = inf, how far r is from the smallest reserve: with h = Eᵀr scaled by
      max-row-norm(E)·(1 + |d|_∞), the natural residual |m' − clip(m' + h, 0, 1)|_∞ (zero iff
      m' minimises ‖E m' − d‖ over the box); for finite w, |2w r − λ|_∞ / (1 + |λ|_∞).

    ``upper_bound`` (T, n) replaces the box's upper bound 1 (the weighted problem's scaled box).
    """
    E, d, m = _check_problem(E, d, m)
    x = np.asarray(activation, float)
    r = np.asarray(reserve, float)
    lam = np.asarray(multiplier, float)
    zl = np.asarray(z_lower, float)
    zu = np.asarray(z_upper, float)
    ub = 1.0 if upper_bound is None else np.asarray(upper_bound, float)
    Ex = np.einsum("tpn,tn->tp", E, x)
    ETl = np.einsum("tpn,tp->tn", E, lam)
    scale = 1.0 + np.einsum("tpn,tp->tn", np.abs(E), np.abs(lam))  # size of the terms of Eᵀλ
    out = {
        "equality": (np.abs(Ex + r - d) / (1.0 + np.abs(d))).max(axis=1),
        "bounds": np.maximum(np.maximum(-x, x - ub), 0.0).max(axis=1),
        "stationarity": (np.abs(2.0 * (x - m) - ETl - zl + zu) / scale).max(axis=1),
        "dual_sign": (np.maximum(np.maximum(-zl, -zu), 0.0) / scale).max(axis=1),
        "complementarity": ((np.abs(zl * x) + np.abs(zu * (ub - x))) / scale).max(axis=1),
    }
    if math.isinf(reserve_weight):
        rownorm = np.sqrt((E**2).sum(axis=2)).max(axis=1)
        rownorm = np.where(rownorm > 0, rownorm, 1.0)
        h = np.einsum("tpn,tp->tn", E, r) / (rownorm * (1.0 + np.abs(d).max(axis=1)))[:, None]
        out["reserve"] = np.abs(x - np.clip(x + h, 0.0, ub)).max(axis=1)
    else:
        out["reserve"] = np.abs(2.0 * reserve_weight * r - lam).max(axis=1) / (1.0 + np.abs(lam).max(axis=1))
    return out


def kkt_residual(E, d, m, activation, reserve, multiplier, z_lower, z_upper,
                 reserve_weight: float = math.inf, upper_bound=None) -> np.ndarray:
    """Largest of :func:`kkt_components` per sample, (T,). Zero at an exact solution."""
    comp = kkt_components(E, d, m, activation, reserve, multiplier, z_lower, z_upper, reserve_weight, upper_bound)
    return np.max(np.stack(list(comp.values())), axis=0)


# --------------------------------------------------------------------------------------------
# stage 1: semismooth Newton on the dual of the penalised problem
# --------------------------------------------------------------------------------------------
#
# Penalised problem (scaled units): min ‖x − m‖² + (1/eps)‖r‖², E x + r = d, 0 ≤ x ≤ 1.
# With multiplier 2μ: x(μ) = clip(m + Eᵀμ, 0, 1), r = eps μ, and the dual optimum solves
# F(μ) = E x(μ) + eps μ − d = 0, the gradient of a strongly convex piecewise quadratic φ(μ).
# Generalised Hessian: G = E_F E_Fᵀ + eps I (F = free muscles), always positive definite.


def _pattern(y: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """0 below the box, 1 inside, 2 above: which piece of φ the point lies on."""
    return (y > 0).astype(np.int8) + (y >= ub)


def _line_search(y, u, g0, s1, ub):
    """Exact minimiser α ≥ 0 of φ(μ + αΔ) for each sample.

    φ'(α)/2 = Σ_i u_i clip(y_i + α u_i, 0, 1) + eps Δᵀ(μ + αΔ) − Δᵀd is piecewise linear and
    non-decreasing; it is integrated exactly between the sorted breakpoints.
    y = m + Eᵀμ, u = EᵀΔ (n, q); g0 = φ'(0)/2 < 0; s1 = eps ΔᵀΔ > 0; ub the upper bounds (n, q)
    (1 in the unweighted problem).
    """
    n, nq = y.shape
    # the arrays are filled in place, not concatenated (issue 25: the same numbers, fewer copies)
    b = np.empty((n, 2 * nq))
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(-y, u, out=b[:, :nq])
        np.divide(ub - y, u, out=b[:, nq:])
    u2 = u * u
    up = u > 0
    change = np.empty((n, 2 * nq))
    change[:, :nq] = np.where(up, u2, -u2)
    change[:, nq:] = np.where(up, -u2, u2)
    valid = np.isfinite(b) & (b > 0)
    b = np.where(valid, b, np.inf)
    change = np.where(valid, change, 0.0)
    free0 = ((y > 0) & (y < ub)) | ((y == 0) & up) | ((y == ub) & (u < 0))
    slope0 = s1 + (u2 * free0).sum(axis=1)
    order = np.argsort(b, axis=1)
    b = np.take_along_axis(b, order, axis=1)
    change = np.take_along_axis(change, order, axis=1)
    finite = np.isfinite(b)
    last = np.max(np.where(finite, b, 0.0), axis=1)
    b = np.where(finite, b, last[:, None])
    # slope on the segment that starts at breakpoint k (k = -1: from 0)
    slopes = np.empty((n, 2 * nq + 1))
    slopes[:, 0] = slope0
    np.cumsum(change, axis=1, out=slopes[:, 1:])
    slopes[:, 1:] += slope0[:, None]
    slopes = np.maximum(slopes, s1[:, None])
    starts = np.zeros((n, 2 * nq + 1))  # (n, 2q+1)
    starts[:, 1:] = b
    lengths = np.diff(starts, axis=1)  # (n, 2q)
    g_at = np.zeros((n, 2 * nq + 1))
    np.cumsum(slopes[:, :-1] * lengths, axis=1, out=g_at[:, 1:])
    g_at += g0[:, None]  # g at each segment start, (n, 2q+1)
    # the root lies on the last segment whose start has g < 0
    neg = g_at < 0
    k = (2 * nq) - np.argmax(neg[:, ::-1], axis=1)  # index of last negative start
    rows = np.arange(n)
    alpha = starts[rows, k] - g_at[rows, k] / slopes[rows, k]
    if k.size:
        # do not step past the next breakpoint unless the root is there
        nxt = np.where(k < 2 * nq, b[rows, np.minimum(k, 2 * nq - 1)], np.inf)
        alpha = np.minimum(alpha, nxt)
    return np.where(g0 < 0, alpha, 0.0)


def _dual_newton(E, d, m, eps, mu, max_iter, ub):
    """Semismooth Newton on F(μ) = E clip(m + Eᵀμ) + eps μ − d = 0, all samples at once.

    Returns μ, the iteration count per sample and a converged flag (the last full Newton
    step stayed on one piece of φ, so μ is its exact minimiser up to rounding).
    """
    n, p, _ = E.shape
    eye = np.eye(p)
    iters = np.zeros(n, dtype=np.int64)
    done = np.zeros(n, dtype=bool)
    mu = mu.copy()
    for _ in range(max_iter):
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        if act.size == n:  # every sample still active (the first iteration): no copies
            Ea, da, ma, mua, ea, ua = E, d, m, mu.copy(), eps, ub
        else:
            Ea, da, ma, mua, ea, ua = E[act], d[act], m[act], mu[act], eps[act], ub[act]
        y = ma + np.einsum("npq,np->nq", Ea, mua)
        free = (y > 0) & (y < ua)
        x = np.clip(y, 0.0, ua)
        F = np.einsum("npq,nq->np", Ea, x) + ea[:, None] * mua - da
        G = np.matmul(Ea * free[:, None, :], Ea.transpose(0, 2, 1)) + ea[:, None, None] * eye
        delta = -np.linalg.solve(G, F[..., None])[..., 0]
        u = np.einsum("npq,np->nq", Ea, delta)
        pat = _pattern(y, ua)
        same = (_pattern(y + u, ua) == pat).all(axis=1)
        alpha = np.ones(act.size)
        ls = ~same
        if ls.any():
            g0 = (F * delta).sum(axis=1)[ls]
            s1 = ea[ls] * (delta[ls] ** 2).sum(axis=1)
            alpha[ls] = _line_search(y[ls], u[ls], g0, s1, ua[ls])
        mu[act] = mua + alpha[:, None] * delta
        iters[act] += 1
        done[act[same]] = True
    return mu, iters, done


# --------------------------------------------------------------------------------------------
# stage 2: exact polish on a given active set
# --------------------------------------------------------------------------------------------


def _polish(E, d, m, lower, upper, eps, ub):
    """Exact solution on the active set (lower: x = 0, upper: x = 1, others free), scaled units.

    With v = d − E_U 1 − E_F m_F and E_F = U S Vᵀ (the free columns):
    eps > 0, penalised: μ = (E_F E_Fᵀ + eps I)⁻¹ v, x_F = m_F + E_Fᵀμ, r = eps μ;
    eps = 0, lexicographic limit: μ = (E_F E_Fᵀ)⁺ v and r = the part of v outside range(E_F)
    (zero when E_F has full row rank).
    Well-conditioned samples use a 4 × 4 solve; the others the SVD, whose factors S/(S² + eps)
    and eps/(S² + eps) keep x and r accurate when μ is huge. Returns x, r and μ (restricted to
    range(E_F) when eps = 0).
    """
    n, p, q = E.shape
    free = ~(lower | upper)
    base = np.where(upper, ub, np.where(free, m, 0.0))
    v = d - np.einsum("npq,nq->np", E, base)
    EF = E * free[:, None, :]
    G = np.matmul(EF, EF.transpose(0, 2, 1))
    lexi = eps is None
    eps = np.zeros(n) if lexi else eps
    mu = np.zeros((n, p))
    r = np.zeros((n, p))
    delta = np.zeros((n, q))
    ev = np.linalg.eigvalsh(G) if n else np.zeros((0, p))
    direct = (free.sum(axis=1) >= p) & (ev[:, 0] > ev[:, -1] / _COND_DIRECT) & (ev[:, -1] > 0)
    if direct.any():
        Gd = G[direct] + eps[direct, None, None] * np.eye(p)
        mu[direct] = np.linalg.solve(Gd, v[direct][..., None])[..., 0]
        delta[direct] = np.einsum("npq,np->nq", EF[direct], mu[direct])
        r[direct] = eps[direct, None] * mu[direct]
    # SVD path, grouped by which joints no free muscle crosses: those rows of E_F are exactly
    # zero, their reserve is exactly v_j (lexicographic) or v_j (penalised, r = eps μ with
    # eps μ_j = v_j), and keeping them out of the SVD keeps rounding from mixing their (possibly
    # huge) multipliers into the other joints
    rest = ~direct
    zero_rows = ~np.any(EF != 0, axis=2)  # (n, p)
    codes = zero_rows @ (1 << np.arange(p))
    for code in np.unique(codes[rest]):
        idx = np.flatnonzero(rest & (codes == code))
        rows = ~zero_rows[idx[0]]
        zr = np.flatnonzero(~rows)
        r[np.ix_(idx, zr)] = v[np.ix_(idx, zr)]
        if not lexi:
            mu[np.ix_(idx, zr)] = v[np.ix_(idx, zr)] / eps[idx, None]
        if not rows.any():
            continue
        nz = np.flatnonzero(rows)
        U, s, Vh = np.linalg.svd(EF[idx][:, nz, :], full_matrices=False)
        c = np.einsum("npk,np->nk", U, v[np.ix_(idx, nz)])  # coordinates of v in the basis U
        # singular values at rounding level are zero: their right singular vectors are noise
        keep = (s > _RANK_RTOL * s[:, :1]) & (s > 0)
        sk = np.where(keep, s, 0.0)
        if lexi:
            sk1 = np.where(keep, sk, 1.0)
            f_mu, f_x, f_r = np.where(keep, 1 / sk1**2, 0.0), np.where(keep, 1 / sk1, 0.0), np.where(keep, 0.0, 1.0)
        else:
            e = eps[idx, None]
            f_mu, f_x, f_r = 1 / (sk**2 + e), sk / (sk**2 + e), e / (sk**2 + e)
        mu[np.ix_(idx, nz)] = np.einsum("npk,nk->np", U, c * f_mu)
        delta[idx] = np.einsum("nkq,nk->nq", Vh, c * f_x)
        r[np.ix_(idx, nz)] = np.einsum("npk,nk->np", U, c * f_r)
    x = np.where(free, m + delta, base)
    return x, r, mu


def _multipliers(E, m, x, r, mu, lower, upper, lexicographic):
    """Bound multipliers (scaled units) and the equality multiplier 2μ.

    In the lexicographic mode with r ≠ 0 the stage-2 multiplier is not unique: μ + t r serves
    for every t, since r ⊥ range(E_F). The smallest t ≥ 0 that makes the saturated muscles'
    multipliers non-negative is used (it exists when r is the smallest reserve).
    """
    z = 2.0 * (x - m) - 2.0 * np.einsum("npq,np->nq", E, mu)
    if lexicographic:
        h = np.einsum("npq,np->nq", E, r)
        htol = 1e-11 * (1.0 + np.abs(h).max(axis=1, keepdims=True))
        with np.errstate(divide="ignore", invalid="ignore"):
            need_lo = np.where(lower & (h < -htol), -z / (2.0 * -h), 0.0)
            need_up = np.where(upper & (h > htol), z / (2.0 * h), 0.0)
        t = np.maximum(np.maximum(need_lo, need_up).max(axis=1), 0.0)
        mu = mu + t[:, None] * r
        z = z - 2.0 * t[:, None] * h
    zl = np.where(lower, z, 0.0)
    zu = np.where(upper, -z, 0.0)
    return 2.0 * mu, zl, zu


# --------------------------------------------------------------------------------------------
# last resort: primal active set, one sample at a time
# --------------------------------------------------------------------------------------------


def _fallback_one(E, d, m, eps, lexi, lower, upper, ub, max_iter=200):
    """Primal active-set method for one sample (arrays with a leading axis of length 1).

    Starts from the box-clipped point of the given active set; each subproblem (free muscles
    unconstrained, the others at their bounds) is solved exactly by :func:`_polish`. A step
    toward the subproblem's solution stops at the first bound it meets (that bound joins the
    working set); at a subproblem solution the bound with the most negative multiplier leaves
    it. The objective (penalised, or lexicographic: reserve first) never increases.
    """
    lower, upper = lower.copy(), upper.copy()
    x, *_ = _polish(E, d, m, lower, upper, None if lexi else eps, ub)
    x = np.clip(x, 0.0, ub)
    lower, upper = (x <= 0.0), (x >= ub)
    x = np.where(lower, 0.0, np.where(upper, ub, x))
    for _ in range(max_iter):
        xt, rt, mu = _polish(E, d, m, lower, upper, None if lexi else eps, ub)
        step = xt - x
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(step < 0, -x / step, np.where(step > 0, (ub - x) / step, np.inf))
        room = np.where(lower | upper, np.inf, room)
        i = int(np.argmin(room[0]))
        if room[0, i] < 1.0:
            x = x + room[0, i] * step
            lower[0, i], upper[0, i] = step[0, i] < 0, step[0, i] > 0
            x[0, i] = ub[0, i] if upper[0, i] else 0.0
            continue
        x = xt
        if lexi:  # first level: a bound that keeps the reserve from shrinking must go
            h = (E[0].T @ rt[0]) / (1.0 + np.abs(d[0]).max())
            viol = np.where(lower[0], h, np.where(upper[0], -h, 0.0))
            i = int(np.argmax(viol))
            if viol[i] > 1e-12:
                lower[0, i] = upper[0, i] = False
                continue
        lam, zl, zu = _multipliers(E, m, x, rt, mu, lower, upper, lexi)
        scale = 1.0 + np.abs(E).transpose(0, 2, 1) @ np.abs(lam[0])
        viol = np.maximum(-zl, -zu)[0] / scale[0]
        i = int(np.argmax(viol))
        if viol[i] <= 1e-13:
            break
        lower[0, i] = upper[0, i] = False
    return lower, upper


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------


def solve_activations(E, d, m, *, reserve_weight: float = math.inf, tol: float = 1e-10,
                      max_iter: int = 50, weight=None) -> QPResult:
    """Closest activations that produce the required joint torques, with reserves if needed.

    Parameters
    ----------
    E : (T, p, n) array
        Joint torque per unit activation, N·m (E_t = A diag(a_t)); p = 4 joints, n = 13 muscles.
    d : (T, p) array
        Torque the activations must produce, N·m (τ_t − A b_t).
    m : (T, n) array
        Measured (normalised EMG) activation, dimensionless. Used as given: values slightly
        outside [0, 1] are *not* clipped first; the bounds act on m' only, so m' is the closest
        admissible point to the measurement itself.
    reserve_weight : float, default inf
        inf: lexicographic rule — the smallest reserve ‖r‖ first, then the closest m'; the
        reserve is exactly zero wherever the torques are attainable. Finite w > 0, 1/(N·m)²:
        the penalised problem min ‖m' − m‖² + w‖r‖², solved exactly (its reserves are λ/(2w),
        nonzero for almost every sample).
    tol : float, default 1e-10
        Relative tolerance: a minimal reserve with |r_j| ≤ tol (1 + |d_j|) is reported as zero
        (the sample is feasible), and a sample whose :func:`kkt_residual` exceeds 100·tol after
        the batch stages goes to the last-resort solver.
    max_iter : int, default 50
        Cap on the semismooth Newton iterations of one batch pass.
    weight : (n,) or (T, n) array of positive numbers, optional
        Per-muscle weights w_i of the objective Σ w_i (m'_i − m_i)² (default all 1, the plain
        ‖m' − m‖²). A muscle without EMG gets m_i = 0 and a small w_i: a small activation cost
        instead of tracking (docs/qp.md). Solved exactly by the substitution y_i = √w_i m'_i
        (columns of E divided by √w_i, box 0 ≤ y_i ≤ √w_i); the reserve rule is unchanged, and
        ``kkt_residual`` is that of the substituted problem. ``objective`` is the weighted one.
    """
    E, d, m = _check_problem(E, d, m)
    if weight is not None:
        w = np.broadcast_to(_as_float("weight", np.atleast_2d(np.asarray(weight, float)), 2), m.shape)
        if not (w > 0).all():
            raise SitstandError(f"weight: expected positive numbers, found {w.min()!r}")
        if not (w == 1.0).all():
            root = np.sqrt(w)
            res = _solve(E / root[:, None, :], d, m * root, reserve_weight, tol, max_iter, root)
            # the substituted problem's objective Σ (y − √w m)² is Σ w (x − m)² with y = √w x
            return replace(res, activation=np.clip(res.activation / root, 0.0, 1.0),
                           bound_multiplier_lower=res.bound_multiplier_lower * root,
                           bound_multiplier_upper=res.bound_multiplier_upper * root)
    return _solve(E, d, m, reserve_weight, tol, max_iter, None)


def _solve(E, d, m, reserve_weight, tol, max_iter, upper_bound) -> QPResult:
    """:func:`solve_activations` on checked inputs; ``upper_bound`` (T, n) replaces the box's
    upper bound 1 (None: 1)."""
    if not (reserve_weight > 0):
        raise SitstandError(f"reserve_weight: expected a positive number or inf, got {reserve_weight!r}")
    if not (tol > 0):
        raise SitstandError(f"tol: expected a positive number, got {tol!r}")
    if int(max_iter) < 1:
        raise SitstandError(f"max_iter: expected a positive integer, got {max_iter!r}")
    lexi = math.isinf(reserve_weight)
    T, p, n = E.shape
    ub = np.ones((T, n)) if upper_bound is None else np.asarray(upper_bound, float)

    # scale each sample so that E's largest row has unit norm (the reserve rule is invariant)
    sigma = np.sqrt((E**2).sum(axis=2)).max(axis=1) if T else np.zeros(0)
    sigma = np.where(sigma > 0, sigma, 1.0)
    Es = E / sigma[:, None, None]
    ds = d / sigma[:, None]
    eps_true = np.zeros(T) if lexi else 1.0 / (reserve_weight * sigma**2)

    x = np.zeros((T, n))
    r = np.zeros((T, p))
    lam = np.zeros((T, p))
    zl = np.zeros((T, n))
    zu = np.zeros((T, n))
    iters = np.zeros(T, dtype=np.int64)
    todo = np.arange(T)
    mu_init = np.zeros((T, p))
    passes = _ID_EPS if lexi else (None,)
    kkt = np.full(T, np.inf)
    for k, id_eps in enumerate(passes):
        if todo.size == 0:
            break
        at = slice(None) if todo.size == T else todo  # every sample (the first pass): views, not copies
        e_id = np.full(todo.size, id_eps) if lexi else eps_true[at]
        mu, it, _ = _dual_newton(Es[at], ds[at], m[at], e_id, mu_init[at], max_iter, ub[at])
        iters[at] += it
        y = m[at] + np.einsum("npq,np->nq", Es[at], mu)
        sol = _finish(Es[at], ds[at], m[at], y <= 0, y >= ub[at], eps_true[at], lexi, sigma[at],
                      E[at], d[at], reserve_weight, tol, ub[at])
        for arr, val in zip((x, r, lam, zl, zu, kkt), sol):
            arr[at] = val
        if lexi and k + 1 < len(passes):
            mu_init[at] = mu * (id_eps / passes[k + 1])  # μ ≈ r/eps grows with 1/eps
        todo = todo[kkt[todo] > 100 * tol]

    n_fallback = int(todo.size)
    for t in todo:  # last resort, normally empty
        sl = slice(t, t + 1)
        lo, up = _fallback_one(Es[sl], ds[sl], m[sl], eps_true[sl], lexi, x[sl] <= 0, x[sl] >= ub[sl], ub[sl])
        sol = _finish(Es[sl], ds[sl], m[sl], lo, up, eps_true[sl], lexi,
                      sigma[t:t + 1], E[t:t + 1], d[t:t + 1], reserve_weight, tol, ub[sl])
        for arr, val in zip((x, r, lam, zl, zu, kkt), sol):
            arr[t] = val[0]

    msgs = []
    bad = kkt > 100 * tol
    if bad.any():
        msgs.append(f"QP: {int(bad.sum())} of {T} samples did not reach KKT tolerance "
                    f"{100 * tol:g} (worst {kkt.max():.3g}, sample {int(np.argmax(kkt))})")
    for msg in msgs:
        warnings.warn(msg, SitstandWarning, stacklevel=2)
    feasible = np.all(r == 0.0, axis=1) if lexi else np.all(np.abs(r) <= tol * (1 + np.abs(d)), axis=1)
    obj = ((x - m) ** 2).sum(axis=1)
    if not lexi:
        obj = obj + reserve_weight * (r**2).sum(axis=1)
    return QPResult(activation=x, reserve=r, feasible=feasible, iterations=iters, kkt_residual=kkt,
                    objective=obj, multiplier=lam, bound_multiplier_lower=zl,
                    bound_multiplier_upper=zu, reserve_weight=float(reserve_weight),
                    n_fallback=n_fallback, warnings=tuple(msgs))


def _finish(Es, ds, m, lower, upper, eps, lexi, sigma, E, d, reserve_weight, tol, ub):
    """Polish on the active set, zero negligible minimal reserves, multipliers, KKT residual."""
    x, rs, mu = _polish(Es, ds, m, lower, upper, None if lexi else eps, ub)
    x = np.clip(x, 0.0, ub)  # rounding-level excursions only; the KKT check judges the rest
    r = rs * sigma[:, None]
    if lexi:
        small = np.all(np.abs(r) <= tol * (1.0 + np.abs(d)), axis=1)
        r[small] = 0.0
        rs[small] = 0.0
    lam_s, zl, zu = _multipliers(Es, m, x, rs, mu, lower, upper, lexi)
    lam = lam_s / sigma[:, None]
    # the residual of the equality goes to the reserve where the rank is deficient; a feasible
    # sample keeps r = 0 and its residual is what the KKT check measures
    kkt = kkt_residual(E, d, m, x, r, lam, zl, zu, reserve_weight, ub)
    return x, r, lam, zl, zu, kkt


def decompose(A, a, b, tau, m, **options) -> QPResult:
    """Activation decomposition for muscle forces F = a ∘ m + b and joint torques τ = A F.

    Parameters
    ----------
    A : (p, n) array
        Moment arms, m (SPEC §7, r_ki).
    a, b : (T, n) arrays
        Active force per unit activation (F^max f_fl f_fv) and passive force (F^max f_pe), N.
    tau : (T, p) array
        Joint torque the muscles must supply, N·m (T_JNT − T_VIS).
    m : (T, n) array
        Measured activation (normalised EMG).
    **options
        Passed to :func:`solve_activations` (reserve_weight, tol, max_iter).
    """
    A = _as_float("A", A, 2)
    a = _as_float("a", a, 2)
    b = _as_float("b", b, 2)
    tau = _as_float("tau", tau, 2)
    p, n = A.shape
    for name, arr, cols in (("a", a, n), ("b", b, n), ("tau", tau, p), ("m", np.asarray(m), n)):
        if arr.ndim != 2 or arr.shape[1] != cols or arr.shape[0] != a.shape[0]:
            raise SitstandError(f"{name}: expected shape ({a.shape[0]}, {cols}) to match A {A.shape}, "
                                f"got {np.shape(arr)}")
    E = A[None, :, :] * a[:, None, :]
    d = tau - b @ A.T
    return solve_activations(E, d, m, **options)
