"""Compiled NMF kernel of :mod:`sitstand_cli.synergies.nmf` (numba): ANLS with exact NNLS sub-problems.

One problem M ≈ W C (M m × t, W m × k, C k × t, all ≥ 0) is solved by alternating non-negative
least squares — every half-step solves its sub-problem *exactly*:

    C ← argmin_{C ≥ 0} ‖M − W C‖²   (t NNLS problems sharing the Gram matrix WᵀW, right-hand
                                     sides the columns of WᵀM)
    W ← argmin_{W ≥ 0} ‖M − W C‖²   (m NNLS problems sharing CCᵀ, right-hand sides rows of MCᵀ)

Each NNLS family is solved by block principal pivoting (Kim & Park 2011, with the backup rule)
warm-started from the previous passive sets, and the columns are *grouped by passive set*: one
factorisation of G[P, P] per distinct set per round (Gauss–Jordan inverse for a group of several
columns, a Cholesky solve for a single one). Near convergence the passive sets stop changing, a
half-step then costs the products (2mkt + k²t flops) plus one small inverse per distinct set.

Measured (benchmarks/bench_nmf.py --profile; 13 × 200, ranks 7–12): the C half-step's NNLS is
70–80 % of an iteration (per call ≈ 250 column solves, ≈ 44 Gauss–Jordan groups and ≈ 50 single
Cholesky columns at k = 12, ≈ 3 rounds). Factorising every group by Cholesky instead (k³/6, with
its leading rows reused between groups sharing a prefix, substituting per column) was tried and
measured SLOWER (CPU ×0.73 over N = 1..12: two dependent triangular solves per column cost more
than one vectorised product with the inverse), and it is not a rounding-level change of the
results: near convergence the accept/reject test of the extrapolation (e_new ≤ e) compares
numbers equal to rounding, so any different rounding can take another path to a fit equal within
the stopping tolerance (W differing by up to 4e-4 relative at N = 1, products by 6e-8).

The C half-step (t = 200 columns ≫ k) goes through one inverse H = G⁻¹ of the whole Gram
matrix instead (:func:`nnls_cols_inverse`, issue 25): z = H b for all columns at once (one
vectorised product, independent of the passive sets), and per passive set only the |F| × |F|
inverse of H_FF on the inactive set F (x = z + H[:, F] μ, μ = −H_FF⁻¹ z_F is the gradient on F).
Measured on the chain subject at k = 12: 90 → 31 µs per C half-step, the whole rank 1.5× less
CPU; results equal to rounding (R² of every fit within 1e-10 of the per-group solve). A nearly
singular G (1/sin² of a column's angle to the others > 1e6) keeps the per-group solve.

Extrapolation with restarts (Ang & Gillis 2019) as in the NumPy engine: each half-step is pushed
along its last change by β; a step that does not lower the residual is discarded and β shrinks,
so the accepted residual never increases. The residual comes from the Gram identity
‖M‖² − 2⟨W, MCᵀ⟩ + ⟨WᵀW, CCᵀ⟩.

Dead components (a W column that an exact half-step zeroed: it would never come back) are
restarted on the worst-fitted muscle (:func:`_revive`); collinear variables of a singular Gram
matrix are dropped from the solve (pivot < 1e-11 of its diagonal).

Stopping: the relative change of the fit over the last ``window`` iterations, tested after every
iteration: stop when e_(i−window) − e_i ≤ tol·(‖M‖² − e_i), e the residual sum of squares.

Problems are independent; :func:`anls_range` runs a range of them without the GIL, and
:func:`sitstand_cli.synergies.nmf.anls` runs chunks of a batch on several threads. Bit masks of the
passive sets are int64, so k ≤ 62 (the caller falls back to the NumPy engine above that).
Nothing here raises, prints or warns.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: fast-math flags that keep inf/NaN semantics (no "nnan"/"ninf"): reassociation lets the
#: reductions vectorise.
_FM = {"reassoc", "contract", "nsz", "arcp"}

#: Largest rank the bit-mask passive sets support.
MAX_RANK = 62

#: Extrapolation parameters (β₀, growth γ, growth of the cap γ̄, shrink η) — as the NumPy engine.
_BETA0, _GAMMA, _GAMMA_BAR, _ETA = 0.5, 1.05, 1.01, 1.5

#: A variable whose Gram diagonal is below this fraction of the largest one is fixed at zero
#: (a dead component: its column/row is zero and its sub-problem is singular).
_DEAD = 1e-14

_TINY = 1e-30

#: Relative pivot below which a variable of an NNLS sub-problem counts as collinear (dropped).
_SING = 1e-11


# ----------------------------------------------------------------------------------------------
# NNLS with many right-hand sides: block principal pivoting, columns grouped by passive set
# ----------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _subsets(mask, k, P, F):
    """Index lists of the passive (bit set) and active variables of ``mask``."""
    npas = 0
    nf = 0
    for a in range(k):
        if (mask >> a) & 1:
            P[npas] = a
            npas += 1
        else:
            F[nf] = a
            nf += 1
    return npas, nf


@njit(cache=True, nogil=True, fastmath=_FM)
def _gj_inverse(G, P, npas, A):
    """A[:npas, :npas] = inverse of G[P, P] by Gauss–Jordan (no pivoting: G is SPD).

    A pivot below _SING of its diagonal means that variable is (numerically) a combination of
    the earlier ones (collinear components): it is dropped — its row and column of A are zero,
    so it gets x = 0 and the others solve the remaining, regular system.
    """
    for a in range(npas):
        for c in range(npas):
            A[a, c] = G[P[a], P[c]]
    for p in range(npas):
        d = A[p, p]
        if d <= _SING * G[P[p], P[p]] or d <= 1e-300:
            for c in range(npas):
                A[p, c] = 0.0
                A[c, p] = 0.0
            continue
        piv = 1.0 / d
        A[p, p] = 1.0
        for c in range(npas):
            A[p, c] *= piv
        for r in range(npas):
            if r != p:
                f = A[r, p]
                A[r, p] = 0.0
                for c in range(npas):
                    A[r, c] -= f * A[p, c]


@njit(cache=True, nogil=True, fastmath=_FM)
def _chol_solve(G, P, npas, b, L, z):
    """z[:npas] = G[P, P]⁻¹ b[P] by Cholesky, for one right-hand side (L: scratch)."""
    for a in range(npas):
        pa = P[a]
        s = b[pa]
        for c in range(a + 1):
            v = G[pa, P[c]]
            for d in range(c):
                v -= L[a, d] * L[c, d]
            if a == c:  # reciprocal of the diagonal; 0 drops a collinear variable (as _gj_inverse)
                L[a, a] = 1.0 / math.sqrt(v) if v > _SING * G[pa, pa] and v > 1e-300 else 0.0
            else:
                L[a, c] = v * L[c, c]
        for d in range(a):
            s -= L[a, d] * z[d]
        z[a] = s * L[a, a]
    for a in range(npas - 1, -1, -1):
        s = z[a]
        for d in range(a + 1, npas):
            s -= L[d, a] * z[d]
        z[a] = s * L[a, a]


@njit(cache=True, nogil=True)
def _isort(idx, cnt, keys):
    """Insertion sort of idx[:cnt] by keys[idx] (linear when nearly sorted, as across iterations)."""
    for i in range(1, cnt):
        j = idx[i]
        key = keys[j]
        p = i - 1
        while p >= 0 and keys[idx[p]] > key:
            idx[p + 1] = idx[p]
            p -= 1
        idx[p + 1] = j


@njit(cache=True, nogil=True, fastmath=_FM)
def nnls_cols(G, B, X, masks, order, iw, ws):
    """X[:, j] = argmin_{x ≥ 0} ½ xᵀ G x − B[:, j]ᵀ x for every column j.

    Args:
        G: (k, k) symmetric positive (semi-)definite.
        B: (k, n) right-hand sides. X: (k, n) output.
        masks: (n,) int64 passive set of each column (bit a set = variable a free): the warm
            start on entry, the optimal sets on return.
        order: (n,) int64 permutation of the columns, kept sorted by mask (nearly sorted already
            when it comes from the previous call).
        iw: int64 workspace ≥ 4n + 2k. ws: float64 workspace (≥ 2 + 2k, k).
    """
    k, n = B.shape
    todo = iw[0:n]
    nxt = iw[n:2 * n]
    ninf_best = iw[2 * n:3 * n]
    p_back = iw[3 * n:4 * n]
    P = iw[4 * n:4 * n + k]
    F = iw[4 * n + k:4 * n + 2 * k]
    bp = ws[0]
    xp = ws[1]
    L = ws[2:2 + k]
    Ginv = ws[2 + k:2 + 2 * k]
    gmax = 0.0
    for a in range(k):
        gmax = max(gmax, G[a, a])
    dead = 0
    for a in range(k):
        if G[a, a] <= _DEAD * gmax:
            dead |= 1 << a
    alive = ~dead
    for i in range(n):
        masks[i] &= alive
    _isort(order, n, masks)
    for i in range(n):
        todo[i] = order[i]
        ninf_best[order[i]] = k + 1
        p_back[order[i]] = 3
    cnt = n
    max_rounds = 5 * k + 10
    for rnd in range(max_rounds):
        if cnt == 0:
            break
        if rnd > 0:
            _isort(todo, cnt, masks)
        cur = -1
        npas = 0
        nf = 0
        ncnt = 0
        single = False
        last_round = rnd == max_rounds - 1
        for ii in range(cnt):
            j = todo[ii]
            mk = masks[j]
            if mk != cur:  # a new group: factorise G[P, P] once for all its columns
                cur = mk
                npas, nf = _subsets(mk, k, P, F)
                single = ii + 1 >= cnt or masks[todo[ii + 1]] != mk
                if not single:
                    _gj_inverse(G, P, npas, Ginv)
            if single:
                for c in range(k):
                    bp[c] = B[c, j]
                _chol_solve(G, P, npas, bp, L, xp)
            else:
                for c in range(npas):
                    bp[c] = B[P[c], j]
                for a in range(npas):
                    s = 0.0
                    for c in range(npas):
                        s += Ginv[a, c] * bp[c]
                    xp[a] = s
            # infeasible variables: x_P < 0, or gradient y_F = G_FP x_P − b_F < 0
            ninf = 0
            lastbad = -1
            flip = 0
            for a in range(npas):
                if xp[a] < 0.0:
                    ninf += 1
                    flip |= 1 << P[a]
                    if P[a] > lastbad:
                        lastbad = P[a]
            for f in range(nf):
                fa = F[f]
                if (dead >> fa) & 1:
                    continue
                s = -B[fa, j]
                for c in range(npas):
                    s += G[fa, P[c]] * xp[c]
                if s < 0.0:
                    ninf += 1
                    flip |= 1 << fa
                    if fa > lastbad:
                        lastbad = fa
            if ninf == 0 or last_round:
                for f in range(nf):
                    X[F[f], j] = 0.0
                for c in range(npas):
                    v = xp[c]
                    X[P[c], j] = v if v > 0.0 else 0.0
                continue
            # exchange rule with the backup rule (Kim & Park 2011)
            if ninf < ninf_best[j]:
                ninf_best[j] = ninf
                p_back[j] = 3
                masks[j] = mk ^ flip
            elif p_back[j] > 0:
                p_back[j] -= 1
                masks[j] = mk ^ flip
            else:
                masks[j] = mk ^ (1 << lastbad)
            nxt[ncnt] = j
            ncnt += 1
        for ii in range(ncnt):
            todo[ii] = nxt[ii]
        cnt = ncnt


#: Largest 1/sin²θ (θ: angle of a variable's Gram column to the span of the others, = H_aa G_aa
#: with H = G⁻¹) for which :func:`nnls_cols_inverse` uses the inverse of the whole Gram matrix;
#: above it (nearly collinear components) the call is left to :func:`nnls_cols`.
_COND_FULL = 1e6


@njit(cache=True, nogil=True, fastmath=_FM)
def nnls_cols_inverse(G, B, X, masks, order, iw, ws, H, Z, ws2):
    """:func:`nnls_cols` (same arguments, same result to rounding) through one inverse of the
    whole Gram matrix, for many columns (the C half-step: t ≫ k).

    With H = G⁻¹ and z = H b, the solution on passive set P (x_F = 0 on the rest F) is
    x = z + H[:, F] μ with μ = −H_FF⁻¹ z_F, and μ is the gradient G x − b on F. So one k × k
    inverse and the product Z = H B (vectorised over the columns, independent of the passive
    sets, so computed once for all pivoting rounds) serve every column; a group of columns with
    the same passive set needs only the |F| × |F| inverse of H_FF, a column |F|² + |P|·|F|
    flops. Used for a group when |F| ≤ |P| (otherwise the group solves G_PP directly, as
    :func:`nnls_cols`). When G is nearly singular (``_COND_FULL``) or a variable is collinear
    the whole call is :func:`nnls_cols`.

    Extra arguments: H (k, k) and Z (k, n) scratch; ws2 float64 workspace (≥ 2 + k, k).
    """
    k, n = B.shape
    todo = iw[0:n]
    nxt = iw[n:2 * n]
    ninf_best = iw[2 * n:3 * n]
    p_back = iw[3 * n:4 * n]
    P = iw[4 * n:4 * n + k]
    F = iw[4 * n + k:4 * n + 2 * k]
    bp = ws[0]
    xp = ws[1]
    L = ws[2:2 + k]
    Ginv = ws[2 + k:2 + 2 * k]
    u = ws2[0]
    mu = ws2[1]
    Hf = ws2[2:2 + k]
    gmax = 0.0
    for a in range(k):
        gmax = max(gmax, G[a, a])
    dead = 0
    for a in range(k):
        if G[a, a] <= _DEAD * gmax:
            dead |= 1 << a
    full = (1 << k) - 1
    alive = full & ~dead
    # the inverse of G over the live variables, and whether it is well enough conditioned
    na, _ = _subsets(alive, k, P, F)
    _gj_inverse(G, P, na, Ginv)
    for a in range(na):
        h = Ginv[a, a]
        if not (h > 0.0 and h * G[P[a], P[a]] <= _COND_FULL):
            nnls_cols(G, B, X, masks, order, iw, ws)
            return
    for a in range(k):
        for c in range(k):
            H[a, c] = 0.0
    for a in range(na):
        for c in range(na):
            H[P[a], P[c]] = Ginv[a, c]
    for a in range(k):
        for j in range(n):
            Z[a, j] = 0.0
        for c in range(k):
            h = H[a, c]
            if h != 0.0:
                for j in range(n):
                    Z[a, j] += h * B[c, j]
    for i in range(n):
        masks[i] &= alive
    _isort(order, n, masks)
    for i in range(n):
        todo[i] = order[i]
        ninf_best[order[i]] = k + 1
        p_back[order[i]] = 3
    cnt = n
    max_rounds = 5 * k + 10
    for rnd in range(max_rounds):
        if cnt == 0:
            break
        if rnd > 0:
            _isort(todo, cnt, masks)
        cur = -1
        npas = 0
        nf = 0
        ncnt = 0
        single = False
        schur = False
        last_round = rnd == max_rounds - 1
        for ii in range(cnt):
            j = todo[ii]
            mk = masks[j]
            if mk != cur:  # a new group
                cur = mk
                npas, _ = _subsets(mk, k, P, F)
                nf = _subsets_into(alive & ~mk, k, F)
                single = ii + 1 >= cnt or masks[todo[ii + 1]] != mk
                schur = nf <= npas
                if schur and nf > 0:
                    _gj_inverse(H, F, nf, Hf)
                    for f in range(nf):
                        if Hf[f, f] <= 0.0:
                            schur = False
                if not schur and not single:
                    _gj_inverse(G, P, npas, Ginv)
            if schur:
                for f in range(nf):
                    u[f] = Z[F[f], j]
                for f in range(nf):
                    s = 0.0
                    for g in range(nf):
                        s -= Hf[f, g] * u[g]
                    mu[f] = s
                for a in range(npas):
                    pa = P[a]
                    s = Z[pa, j]
                    for f in range(nf):
                        s += H[pa, F[f]] * mu[f]
                    xp[a] = s
            elif single:
                for c in range(k):
                    bp[c] = B[c, j]
                _chol_solve(G, P, npas, bp, L, xp)
            else:
                for c in range(npas):
                    bp[c] = B[P[c], j]
                for a in range(npas):
                    s = 0.0
                    for c in range(npas):
                        s += Ginv[a, c] * bp[c]
                    xp[a] = s
            # infeasible variables: x_P < 0, or gradient y_F < 0 (F: the live inactive ones)
            ninf = 0
            lastbad = -1
            flip = 0
            for a in range(npas):
                if xp[a] < 0.0:
                    ninf += 1
                    flip |= 1 << P[a]
                    if P[a] > lastbad:
                        lastbad = P[a]
            for f in range(nf):
                fa = F[f]
                if schur:
                    s = mu[f]
                else:
                    s = -B[fa, j]
                    for c in range(npas):
                        s += G[fa, P[c]] * xp[c]
                if s < 0.0:
                    ninf += 1
                    flip |= 1 << fa
                    if fa > lastbad:
                        lastbad = fa
            if ninf == 0 or last_round:
                for a in range(k):
                    X[a, j] = 0.0
                for c in range(npas):
                    v = xp[c]
                    X[P[c], j] = v if v > 0.0 else 0.0
                continue
            # exchange rule with the backup rule (Kim & Park 2011)
            if ninf < ninf_best[j]:
                ninf_best[j] = ninf
                p_back[j] = 3
                masks[j] = mk ^ flip
            elif p_back[j] > 0:
                p_back[j] -= 1
                masks[j] = mk ^ flip
            else:
                masks[j] = mk ^ (1 << lastbad)
            nxt[ncnt] = j
            ncnt += 1
        for ii in range(ncnt):
            todo[ii] = nxt[ii]
        cnt = ncnt


@njit(cache=True, nogil=True)
def _subsets_into(mask, k, P):
    """Index list of the bits set in ``mask`` (into P); their number."""
    npas = 0
    for a in range(k):
        if (mask >> a) & 1:
            P[npas] = a
            npas += 1
    return npas


# ----------------------------------------------------------------------------------------------
# products (rows contiguous: the reductions over t vectorise)
# ----------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, fastmath=_FM)
def _gram_rows(A, G):
    """G = A Aᵀ for A (k, n), plus a 1e-15 relative ridge on the diagonal."""
    k, n = A.shape
    for a in range(k):
        for c in range(a + 1):
            s = 0.0
            for j in range(n):
                s += A[a, j] * A[c, j]
            G[a, c] = s
            G[c, a] = s
    for a in range(k):
        G[a, a] += 1e-15 * G[a, a]


@njit(cache=True, nogil=True, fastmath=_FM)
def _prod_wtm(Wt, M, out):
    """out = Wᵀ M, (k, t), from Wt (k, m) and M (m, t)."""
    k, m = Wt.shape
    t = M.shape[1]
    for a in range(k):
        for j in range(t):
            out[a, j] = 0.0
        for i in range(m):
            w = Wt[a, i]
            if w != 0.0:
                for j in range(t):
                    out[a, j] += w * M[i, j]


@njit(cache=True, nogil=True, fastmath=_FM)
def _prod_cmt(C, M, out):
    """out = C Mᵀ = (M Cᵀ)ᵀ, (k, m)."""
    k, t = C.shape
    m = M.shape[0]
    for a in range(k):
        for i in range(m):
            s = 0.0
            for j in range(t):
                s += C[a, j] * M[i, j]
            out[a, i] = s


@njit(cache=True, nogil=True, fastmath=_FM)
def _residual(norm2, Wt, CMt, CCt):
    """‖M‖² − 2⟨W, MCᵀ⟩ + ⟨WᵀW, CCᵀ⟩ (clipped at 0)."""
    k, m = Wt.shape
    s1 = 0.0
    for a in range(k):
        for i in range(m):
            s1 += Wt[a, i] * CMt[a, i]
    s2 = 0.0
    for a in range(k):
        for c in range(k):
            g = 0.0
            for i in range(m):
                g += Wt[a, i] * Wt[c, i]
            s2 += g * CCt[a, c]
    e = norm2 - 2.0 * s1 + s2
    return e if e > 0.0 else 0.0


@njit(cache=True, nogil=True)
def _revive(Wb, Wh, CMt, CCt, row2, resid):
    """Restart dead components (zero W column) on the worst-fitted muscles; True if any.

    An exact half-step can zero a whole column of W (or row of C) and such a component never
    comes back (its sub-problem has a zero Gram diagonal). The best pair (Wb, C) then is in
    fact a rank-(k−1) fit. Each dead column is set to the unit vector of the muscle with the
    largest residual ‖M_i − W_i C‖² (per-muscle Gram identity; distinct muscles) in Wh, the start
    of the next C half-step. Wh = Wb elsewhere, so the next exact C half-step can only lower the
    residual (C with that row at zero reproduces the current fit).
    """
    k, m = Wb.shape
    ndead = 0
    scale = 0.0
    for a in range(k):
        s = 0.0
        for i in range(m):
            s += Wb[a, i]
            scale = max(scale, Wb[a, i])
        if s == 0.0:
            ndead += 1
    if ndead == 0 or scale == 0.0:
        return False
    for i in range(m):
        r = row2[i]
        for a in range(k):
            r -= 2.0 * Wb[a, i] * CMt[a, i]
            for c in range(k):
                r += Wb[a, i] * Wb[c, i] * CCt[a, c]
        resid[i] = r
    for a in range(k):
        for i in range(m):
            Wh[a, i] = Wb[a, i]
    for a in range(k):
        s = 0.0
        for i in range(m):
            s += Wb[a, i]
        if s != 0.0:
            continue
        best = 0
        for i in range(1, m):
            if resid[i] > resid[best]:
                best = i
        Wh[a, best] = scale
        resid[best] = -np.inf
    return True


# ----------------------------------------------------------------------------------------------
# one problem, and the parallel batch
# ----------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def anls_one(M, Wt, C, tol, max_iter, window, extrapolate):
    """ANLS from (Wt, C); on return Wt (k, m) and C (k, t) hold the best pair.

    Returns (residual by the Gram identity, iterations, converged).
    """
    m, t = M.shape
    k = Wt.shape[0]
    WtW = np.empty((k, k))
    WtM = np.empty((k, t))
    CCt = np.empty((k, k))
    CMt = np.empty((k, m))
    maskC = np.zeros(t, dtype=np.int64)
    maskW = np.zeros(m, dtype=np.int64)
    for j in range(t):
        for a in range(k):
            if C[a, j] > 0.0:
                maskC[j] |= 1 << a
    for i in range(m):
        for a in range(k):
            if Wt[a, i] > 0.0:
                maskW[i] |= 1 << a
    orderC = np.arange(t)
    orderW = np.arange(m)
    iw = np.empty(4 * max(m, t) + 2 * k, dtype=np.int64)
    ws = np.empty((2 + 2 * k, k))
    Hinv = np.empty((k, k))    # scratch of the C half-step's NNLS (nnls_cols_inverse)
    Zc = np.empty((k, t))
    ws2 = np.empty((2 + k, k))
    Wh = Wt.copy()   # where the next C half-step starts (extrapolated W)
    Wn = Wt.copy()   # W half-step output
    Wb = Wt.copy()   # best (= last accepted) W
    Cn = C.copy()    # C half-step output
    Ch = C.copy()    # extrapolated C
    Ca = C.copy()    # last accepted C half-step output
    Cb = C.copy()    # best C (the extrapolated one the best W was fitted to)
    beta = _BETA0
    beta_bar = 1.0
    norm2 = 0.0
    for i in range(m):
        for j in range(t):
            norm2 += M[i, j] * M[i, j]
    row2 = np.zeros(m)
    for i in range(m):
        for j in range(t):
            row2[i] += M[i, j] * M[i, j]
    resid = np.empty(m)
    revivals = 0
    revived = False
    e_revival = np.inf
    hist = np.full(window + 1, np.inf)
    e = np.inf
    conv = False
    it = 0
    for it in range(1, max_iter + 1):
        # C half-step from Wh
        _gram_rows(Wh, WtW)
        _prod_wtm(Wh, M, WtM)
        nnls_cols_inverse(WtW, WtM, Cn, maskC, orderC, iw, ws, Hinv, Zc, ws2)
        if revived:  # no extrapolation right after a revival (keeps the step monotone)
            for a in range(k):
                for j in range(t):
                    Ch[a, j] = Cn[a, j]
        elif extrapolate:
            for a in range(k):
                for j in range(t):
                    v = Cn[a, j] + beta * (Cn[a, j] - Ca[a, j])
                    Ch[a, j] = v if v > 0.0 else 0.0
        else:
            Ch, Cn = Cn, Ch
        # W half-step given Ch
        _gram_rows(Ch, CCt)
        _prod_cmt(Ch, M, CMt)
        nnls_cols(CCt, CMt, Wn, maskW, orderW, iw, ws)
        en = _residual(norm2, Wn, CMt, CCt)
        accepted = en <= e or not extrapolate
        revived = False
        if not extrapolate:
            Wb, Wn = Wn, Wb
            Cb, Ch = Ch, Cb
            for a in range(k):
                for i in range(m):
                    Wh[a, i] = Wb[a, i]
            e = en
        elif en <= e:  # accept (Wn, Ch); extrapolate W
            for a in range(k):
                for i in range(m):
                    v = Wn[a, i] + beta * (Wn[a, i] - Wb[a, i])
                    Wh[a, i] = v if v > 0.0 else 0.0
            Wb, Wn = Wn, Wb
            Cb, Ch = Ch, Cb
            Ca, Cn = Cn, Ca
            e = en
            nb = beta * _GAMMA
            beta = nb if nb < beta_bar else beta_bar
            beta_bar = min(1.0, _GAMMA_BAR * beta_bar)
        else:  # reject: restart from the best pair, shrink β
            for a in range(k):
                for i in range(m):
                    Wh[a, i] = Wb[a, i]
                for j in range(t):
                    Ca[a, j] = Cb[a, j]
            beta_bar = beta
            beta = beta / _ETA
        # revive dead components — at most 2k times, and again only if the fit improved (by more
        # than the stopping tolerance) since the last revival: a component that dies again at once
        # must not stall the iterations
        if (accepted and revivals < 2 * k and k < m
                and e_revival - e > tol * max(norm2 - e, _TINY)):
            revived = _revive(Wb, Wh, CMt, CCt, row2, resid)
            if revived:
                revivals += 1
                e_revival = e
                for a in range(k):
                    for j in range(t):
                        Ca[a, j] = Cb[a, j]
        # stopping rule: relative change of the fit over the last `window` iterations
        hist[it % (window + 1)] = e
        if it > window:
            if hist[(it - window) % (window + 1)] - e <= tol * max(norm2 - e, _TINY):
                conv = True
                break
    for a in range(k):
        for i in range(m):
            Wt[a, i] = Wb[a, i]
        for j in range(t):
            C[a, j] = Cb[a, j]
    return e, it, conv


@njit(cache=True, nogil=True)
def anls_range(M, Wt, C, tol, max_iter, window, extrapolate, sse, n_iter, converged, lo, hi):
    """Run :func:`anls_one` on the problems lo..hi−1 (M (B, m, t), Wt (B, k, m), C (B, k, t)
    in/out). Serial and GIL-free: the caller runs chunks of a batch on several threads (a
    ``parallel=True``/``prange`` version cost ~11 s more CPU to compile, once per installation)."""
    for b in range(lo, hi):
        e, it, cv = anls_one(M[b], Wt[b], C[b], tol, max_iter, window, extrapolate)
        sse[b] = e
        n_iter[b] = it
        converged[b] = cv
