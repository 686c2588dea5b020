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

import numpy as np
from numba import njit

from ._nnlskernel import nnls_cols, nnls_cols_inverse  # noqa: F401 - the sub-problem solvers

#: fast-math flags that keep inf/NaN semantics (no "nnan"/"ninf"): reassociation lets the
#: reductions vectorise.
_FM = {"reassoc", "contract", "nsz", "arcp"}

#: Largest rank the bit-mask passive sets support.
MAX_RANK = 62

#: Extrapolation parameters (β₀, growth γ, growth of the cap γ̄, shrink η) — as the NumPy engine.
_BETA0, _GAMMA, _GAMMA_BAR, _ETA = 0.5, 1.05, 1.01, 1.5

_TINY = 1e-30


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
def anls_one(M, Wt, C, tol, max_iter, window, extrapolate, inverse):
    """ANLS from (Wt, C); on return Wt (k, m) and C (k, t) hold the best pair. ``inverse``: the C
    half-step's NNLS by :func:`nnls_cols_inverse` (else :func:`nnls_cols`, as before issue 25).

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
        if inverse:
            nnls_cols_inverse(WtW, WtM, Cn, maskC, orderC, iw, ws, Hinv, Zc, ws2)
        else:
            nnls_cols(WtW, WtM, Cn, maskC, orderC, iw, ws)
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
def anls_range(M, Wt, C, tol, max_iter, window, extrapolate, inverse, sse, n_iter, converged, lo, hi):
    """Run :func:`anls_one` on the problems lo..hi−1 (M (B, m, t), Wt (B, k, m), C (B, k, t)
    in/out). Serial and GIL-free: the caller runs chunks of a batch on several threads (a
    ``parallel=True``/``prange`` version cost ~11 s more CPU to compile, once per installation)."""
    for b in range(lo, hi):
        e, it, cv = anls_one(M[b], Wt[b], C[b], tol, max_iter, window, extrapolate, inverse)
        sse[b] = e
        n_iter[b] = it
        converged[b] = cv
