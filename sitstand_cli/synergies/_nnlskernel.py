"""Compiled NNLS with many right-hand sides (numba), the sub-problem solver of the ANLS kernel
(:mod:`sitstand_cli.synergies._nmfkernel`, whose docstring has the method and the measurements):
block principal pivoting with the columns grouped by passive set (:func:`nnls_cols`), and the
same through one inverse of the whole Gram matrix for many columns (:func:`nnls_cols_inverse`).
Bit masks of the passive sets are int64 (k ≤ 62). Nothing here raises, prints or warns.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: fast-math flags that keep inf/NaN semantics (no "nnan"/"ninf"): reassociation lets the
#: reductions vectorise.
_FM = {"reassoc", "contract", "nsz", "arcp"}

#: A variable whose Gram diagonal is below this fraction of the largest one is fixed at zero
#: (a dead component: its column/row is zero and its sub-problem is singular).
_DEAD = 1e-14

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
