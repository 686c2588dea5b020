"""The smoothed spectral abscissa and its minimiser (issue 21 item 3): the numerical core of the
gain design's reproducible final stage (:mod:`sitstand_cli.simulate.gaindesign`).

The spectral abscissa α (the real part of the rightmost eigenvalue) is not differentiable where
eigenvalues coalesce or where the rightmost one changes — exactly where its minimax over gains
sits — so an optimiser stops wherever it meets the kink. Vanbiervliet, Vandereycken, Michiels,
Vandewalle & Diehl ("The smoothed spectral abscissa for robust stability optimization", SIAM J.
Optim. 20(1):156–171, 2009) replace it by the smoothed spectral abscissa α̃: the shift s at which
an H2-type transient energy of the shifted system, ∫₀^∞ ‖e^{(M − sI)t}‖² dt, equals 1/ε. It lies
right of α, tends to α as ε → 0, and is smooth; its gradient costs one primal-dual Lyapunov pair.
:func:`smoothed_abscissa` evaluates it (input and output weights E, a stack of matrices taken as
one block-diagonal matrix) from eigen-decompositions; :func:`minimise` is the projected
quasi-Newton method that takes it to a tight stationary point. Details: docs/simulate.md.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["smoothed_abscissa", "minimise"]


def smoothed_abscissa(lam: np.ndarray, X: np.ndarray, Xi: np.ndarray, n: int, level: float,
                      s_guess: float | None = None, rows: slice = slice(None), cols: slice = slice(None)):
    """α̃ of the stack M_p = X_p Λ_p X_p⁻¹ (P matrices: eigenvalues ``lam`` (P, S), right
    eigenvectors ``X`` and their inverses ``Xi`` (P, S, S)) with the weights E = the first ``n``
    unit vectors: the s > α with f(s) = Σ_p tr(Eᵀ P_p(s) E) = ``level`` × P, where
    (M_p − sI) P_p + P_p (M_p − sI)ᵀ + E Eᵀ = 0 (f: the transient energy of the first n states,
    s·unit²).

    With the eigen-decomposition, f(s) = Σ a_ij b_ji / (2s − λ_i − λ̄_j), a = X⁻¹E (X⁻¹E)ᴴ,
    b = (EᵀX)ᴴ EᵀX; f falls monotonically from +∞ at α, and s is found by safeguarded Newton on
    1/f (nearly linear in s), from ``s_guess`` if it is right of α. Gradient (implicit function
    theorem): ∂α̃/∂M_p = Q_p P_p / Σ_p tr(Q_p P_p), Q_p the dual (observability) solution, here
    Q_p P_p = X⁻ᴴ D C Xᴴ with C_ij = a_ij / (2s − λ_i − λ̄_j), D_ij = b_ij / (2s − λ̄_i − λ_j).

    Returns α̃, the gradient block ∂α̃/∂M_p[rows, cols] (P, …) and α."""
    lam, X, Xi = (np.asarray(v, complex) for v in (lam, X, Xi))   # no copy when complex already
    P = lam.shape[0]
    XiE, EX = Xi[:, :, :n], X[:, :n, :]
    a = XiE @ np.conj(np.swapaxes(XiE, 1, 2))
    b = np.conj(np.swapaxes(EX, 1, 2)) @ EX
    # the terms (i, j) and (j, i) of f are complex conjugates (a, b Hermitian: g_ji = ḡ_ij, and
    # λ_j + λ̄_i is the conjugate of λ_i + λ̄_j): f is summed over i ≤ j only, the off-diagonal
    # terms doubled (half the work of the Newton steps below)
    iu, ju = np.triu_indices(lam.shape[1], 1)
    g_up = 2.0 * a[:, iu, ju] * b[:, ju, iu]                          # 2 g_ij, i < j
    pair_up = lam[:, iu] + np.conj(lam[:, ju])
    g_diag = (np.diagonal(a, axis1=1, axis2=2) * np.diagonal(b, axis1=1, axis2=2)).real
    pair_diag = 2.0 * lam.real
    alpha = float(lam.real.max())
    F = float(level) * P
    lo = alpha                      # s stays right of every root, where f > 0 falls monotonically
    s = alpha + 1.0 if s_guess is None or not s_guess > alpha else float(s_guess)
    for _ in range(200):
        q_up, q_diag = 1.0 / (2.0 * s - pair_up), 1.0 / (2.0 * s - pair_diag)
        gq_up, gq_diag = g_up * q_up, g_diag * q_diag
        f = float(gq_up.real.sum() + gq_diag.sum())
        tr = float((gq_up * q_up).real.sum() + (gq_diag * q_diag).sum())       # tr(Q P) = −f′(s) / 2
        h = 1.0 / f - 1.0 / F
        if h < 0.0:
            lo = max(lo, s)
        step = h * f * f / (2.0 * tr)
        s_new = s - step if s - step > lo else 0.5 * (s + lo)
        done = abs(s_new - s) <= 1e-14 * max(1.0, abs(s))
        s = s_new
        if done:
            break
    q_up, q_diag = 1.0 / (2.0 * s - pair_up), 1.0 / (2.0 * s - pair_diag)
    tr = float((g_up * q_up * q_up).real.sum() + (g_diag * q_diag * q_diag).sum())
    q = 1.0 / (2.0 * s - (lam[:, :, None] + np.conj(lam[:, None, :])))
    # only the block [rows, cols] of Q P = X⁻ᴴ D C Xᴴ, multiplied from the right (the narrow side)
    right = np.conj(np.swapaxes(X[:, cols, :], 1, 2))                 # (Xᴴ)[:, :, cols]
    left = np.conj(np.swapaxes(Xi[:, :, rows], 1, 2))                 # (X⁻ᴴ)[:, rows, :]
    QP = (left @ ((b * np.swapaxes(q, 1, 2)) @ ((a * q) @ right))).real
    return s, QP / tr, alpha


def minimise(obj: Callable[[np.ndarray], tuple[float, np.ndarray]], p: np.ndarray, lo: np.ndarray, hi: np.ndarray,
             max_steps: int = 100, gtol: float = 1e-7) -> tuple[np.ndarray, float]:
    """A local minimum of the smooth ``obj`` (value, exact gradient) in the box [lo, hi] from p by
    a projected quasi-Newton method: the Hessian from forward differences (step 1e-6) of the
    exact gradient at the start, again after a failed line search and whenever the projected
    gradient has fallen 100-fold since (Newton's rate near the minimum), BFGS updates in between;
    its eigenvalues floored at 1e-6 of the largest (a descent direction where it is not convex),
    steps of at most 1 unit, an Armijo backtracking line search (× 0.25 per trial, each search
    started at 4 × the previous one's step, at most 1, and at 1 with a new Hessian: far from the
    minimum the quadratic model overshoots again and again); until the projected gradient
    (the components pushing against an active bound dropped) is below ``gtol`` — at the current
    point or at any point the line search tries: that point is returned even where its value is
    not lower, since near the minimum the values differ by rounding only (~1e-13), which Armijo's
    test cannot resolve (it then refused a step onto the minimum and refreshed the Hessian again
    and again: 52 of the 2 × 150 s subject's 123 evaluations, the point moving by < 1e-9). The
    fixed point is set by the exact gradient alone; the Hessian only sets the rate. Returns
    (p, obj(p))."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    k = lo.size

    def projected(v, g):
        return np.where(((v <= lo) & (g > 0)) | ((v >= hi) & (g < 0)), 0.0, g)

    def hessian(v, g):
        H = np.empty((k, k))
        for i in range(k):
            e = np.zeros(k)
            e[i] = 1e-6
            H[:, i] = (obj(v + e)[1] - g) / 1e-6
        return 0.5 * (H + H.T)

    v = np.clip(np.asarray(p, float), lo, hi)
    a, g = obj(v)
    H = hessian(v, g)
    fresh, at_refresh = True, float(np.abs(projected(v, g)).max())
    t_next = 1.0
    for _ in range(max_steps):
        pg = projected(v, g)
        if np.abs(pg).max() < gtol:
            break
        if np.abs(pg).max() < 1e-2 * at_refresh and not fresh:   # near the minimum: Newton's rate
            H, fresh, at_refresh, t_next = hessian(v, g), True, float(np.abs(pg).max()), 1.0
        free = np.flatnonzero(pg != 0.0)
        w, U = np.linalg.eigh(H[np.ix_(free, free)])
        w = np.maximum(np.abs(w), 1e-6 * np.abs(w).max())
        d = np.zeros(k)
        d[free] = -U @ ((U.T @ g[free]) / w)
        d *= min(1.0, 1.0 / np.abs(d).max())            # at most 1 unit (log gain) per step
        t = t_next
        while True:
            cand = np.clip(v + t * d, lo, hi)
            a_c, g_c = obj(cand)
            if np.abs(projected(cand, g_c)).max() < gtol:   # a stationary point: done (see below)
                return cand, float(a_c)
            if a_c <= a + 1e-4 * float(g @ (cand - v)) or t < 1e-4:   # Armijo
                break
            t *= 0.25
        t_next = min(1.0, 4.0 * t)                       # the next search from 4 × this one's step
        if a_c > a:                                      # no descent along d
            if fresh:
                break
            H, fresh, at_refresh, t_next = hessian(v, g), True, float(np.abs(pg).max()), 1.0
            continue
        sv, y = cand - v, g_c - g
        v, a, g = cand, a_c, g_c
        if float(sv @ y) > 1e-12 * float(np.linalg.norm(sv) * np.linalg.norm(y)):   # BFGS update
            Hs = H @ sv
            H = H - np.outer(Hs, Hs) / float(sv @ Hs) + np.outer(y, y) / float(sv @ y)
        fresh = False
    return v, float(a)
