"""Batched non-negative matrix factorisation M ≈ W C (SPEC §5): compiled ANLS, NumPy HALS.

Every function here works on a *batch* of independent problems: the factorisations of all
repetitions and all restarts for one rank ``k`` are solved in one call.

Two engines (docs/synergies.md has the reasoning and the measurements):

* ``"anls"`` (the default through ``engine="auto"``): alternating non-negative least squares
  with *exact* sub-problem solves, compiled with numba (:mod:`sitstand_cli.synergies._nmfkernel`). Each
  half-step solves all t (resp. m) NNLS problems of C (resp. W) exactly by block principal
  pivoting (Kim & Park 2011), warm-started from the previous passive sets and grouped by passive
  set so that one small factorisation serves many columns; the Gram matrices WᵀW, CCᵀ and the
  cross products WᵀM, MCᵀ are computed once per half-step. Extrapolation with restarts (Ang &
  Gillis 2019) on top. The problems of a batch run in parallel on all cores (threads; the kernel
  runs without the GIL).
  Exact half-steps reach a stationary point in ~20–80 outer iterations where HALS needs
  ~50–600, at a comparable cost per iteration. Dead components (a zero W column) are revived on
  the worst-fitted muscle.
* ``"hals"``: the NumPy reference engine — HALS (hierarchical alternating least squares,
  Cichocki & Phan 2009; Gillis & Glineur 2012), one exact coordinate step per row of C then per
  column of W, batched with ``matmul`` over the problems (each problem leaves the working set
  when it has converged), the same extrapolation with restarts, blocks of problems on up to 4
  threads; ``precision="single"`` runs it in float32.

Common to both:

* The residual ‖M − WC‖² comes from the Gram products (no m × t residual matrix per
  iteration); the final value of every kept fit is recomputed directly.
* Stopping rule, on the relative change of the fit over ``check_every`` (10) iterations: a
  problem stops when its VAF rose by less than ``tol`` relative over those iterations, i.e.
  (e_before − e_now) ≤ tol · (‖M‖² − e_now) with e the residual sum of squares; or at
  ``max_iter``. ANLS tests it after every iteration (sliding window), HALS every 10th.
* At the end the columns of W are scaled to unit length and C rescaled to keep the product
  (both algorithms are invariant to that scaling, so it is not done inside the iterations).
* :func:`nmf_best` solves a rank k ≥ min(m, t) exactly (k = m: W = I, C = M), without
  iterations: the fit is 1 and no start can do better.

Shapes: ``M`` (B, m, t); ``W`` (B, m, k); ``C`` (B, k, t).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from sitstand_cli.errors import SitstandError, check_option

#: Smallest Gram diagonal used as a divisor (a component that died keeps zeros).
_TINY = 1e-30

#: Extrapolation parameters (β₀, shrink on failure η, growth γ, growth of the cap γ̄).
_BETA0, _ETA, _GAMMA, _GAMMA_BAR = 0.5, 1.5, 1.05, 1.01

#: Working-set size of one block of problems, bytes (fits the L2/L3 cache of a small machine).
_BLOCK_BYTES = 8e6

#: Arithmetic of the iterations ("single" only for the HALS engine; residuals are always float64).
PRECISIONS: tuple[str, ...] = ("double", "single")

#: Engines of :func:`nmf_best`: "auto" = "anls" (compiled) unless precision="single" or the rank
#: exceeds what the kernel supports, then "hals" (NumPy).
ENGINES: tuple[str, ...] = ("auto", "anls", "hals")

#: The ANLS engine's C half-step NNLS (:func:`anls`): one inverse of the Gram matrix, or per group.
C_SOLVERS: tuple[str, ...] = ("inverse", "groups")


@dataclass(frozen=True)
class HALSResult:
    """Outcome of :func:`hals` or :func:`anls` for a batch of B problems.

    Attributes:
        W: (B, m, k) non-negative, columns of unit Euclidean length (zero columns stay zero).
        C: (B, k, t) non-negative, rescaled so that W C is the fitted product.
        sse: (B,) residual sum of squares ‖M − W C‖², computed directly from the factors.
        n_iter: (B,) iterations used.
        converged: (B,) True when the stopping rule was met before ``max_iter``.
    """

    W: np.ndarray
    C: np.ndarray
    sse: np.ndarray
    n_iter: np.ndarray
    converged: np.ndarray


def _sweep(rhs: np.ndarray, gram: np.ndarray, X: np.ndarray, buf: np.ndarray) -> None:
    """One in-place HALS sweep over the rows of X (B, k, n).

    Minimises ½‖·‖² row by row: x_j ← max(0, (r_j − Σ_{l≠j} g_jl x_l) / g_jj), which is the
    exact minimiser over row j with the other rows fixed (rhs = factorᵀM, gram = factorᵀfactor).
    """
    k = X.shape[1]
    diag = np.einsum("bkk->bk", gram).copy()
    np.maximum(diag, _TINY, out=diag)
    r = rhs / diag[:, :, None]
    g = gram / diag[:, :, None]
    idx = np.arange(k)
    g[:, idx, idx] = 0.0
    for j in range(k):
        np.matmul(g[:, j : j + 1, :], X, out=buf)
        np.subtract(r[:, j : j + 1, :], buf, out=buf)
        np.maximum(buf, 0.0, out=X[:, j : j + 1, :])


#: Problems per task of the ANLS engine's threads (dynamic scheduling).
_CHUNK = 2


def _anls_threads(threads: int | None) -> int:
    """Threads of the ANLS engine: ``threads``, else numba's thread count (what ``sitstand run``
    sets per subject: 1 in a batch of single-threaded subjects; by default the CPUs)."""
    if threads is not None:
        return max(1, int(threads))
    import numba

    return max(1, int(numba.get_num_threads()))


def _default_threads() -> int:
    return max(1, min(4, os.cpu_count() or 1))


def _block_size(m: int, t: int, k: int) -> int:
    per_problem = 8.0 * (4 * k * t + 2 * m * t + 6 * k * m)
    return int(np.clip(_BLOCK_BYTES // per_problem, 16, 512))


def _hals_block(M, Wt, C, tol, max_iter, check_every, extrapolate):
    """Run one block of problems to convergence. Wt is W transposed, (B, k, m).

    Returns the best factors (Wt, C), their Gram-identity residual, iterations and flags.
    """
    B = Wt.shape[0]
    t = M.shape[2]
    Mt = M.transpose(0, 2, 1)
    dt = M.dtype
    norm2 = np.einsum("bmt,bmt->b", M, M, dtype=np.float64)
    Wb, Cb = Wt.copy(), C.copy()            # best pair so far; its residual is e
    Wa, Ca = Wt.copy(), C.copy()            # last accepted update before extrapolation
    Wh, Ch = Wt.copy(), C.copy()            # where the next update starts (own memory: in place)
    e = np.full(B, np.inf)
    e_check = np.full(B, np.inf)
    beta = np.full(B, _BETA0)
    beta_bar = np.ones(B)
    n_iter = np.zeros(B, dtype=np.int64)
    converged = np.zeros(B, dtype=bool)
    out_W, out_C, out_e = np.empty_like(Wt), np.empty_like(C), np.empty(B)
    active = np.arange(B)
    bufC = np.empty((B, 1, t), dtype=dt)
    bufW = np.empty((B, 1, Wt.shape[2]), dtype=dt)
    for it in range(1, max_iter + 1):
        n = active.size
        # C half-step from (Wh, Ch), in place in Ch
        Cn = Ch
        _sweep(Wh @ M, Wh @ Wh.transpose(0, 2, 1), Cn, bufC[:n])
        if extrapolate:
            Chn = np.subtract(Cn, Ca)
            Chn *= beta[:, None, None]
            Chn += Cn
            np.maximum(Chn, 0.0, out=Chn)
        else:
            Chn = Cn
        # W half-step given Chn, from Wh
        Bt = Chn @ Mt                                   # (n, k, m) = (M Chnᵀ)ᵀ
        H = Chn @ Chn.transpose(0, 2, 1)                # (n, k, k)
        Wn = Wh.copy() if extrapolate else Wh
        _sweep(Bt, H, Wn, bufW[:n])
        en = norm2 - 2.0 * np.einsum("bkm,bkm->b", Wn, Bt, dtype=np.float64) + np.einsum(
            "bkl,bkl->b", Wn @ Wn.transpose(0, 2, 1), H, dtype=np.float64
        )
        np.maximum(en, 0.0, out=en)
        if extrapolate:
            ok = en <= e
            bad = ~ok
            any_bad = bool(bad.any())
            Wx = np.subtract(Wn, Wa)
            Wx *= beta[:, None, None]
            Wx += Wn
            np.maximum(Wx, 0.0, out=Wx)
            if any_bad:  # rejected steps keep the best pair and restart from it
                Chn[bad] = Cb[bad]
                Cn[bad] = Ca[bad]
                Wn[bad] = Wb[bad]
                Wx[bad] = Wb[bad]
                en[bad] = e[bad]
            Wb, Cb = Wn, Chn
            if any_bad:
                Wa_new = Wn.copy()
                Wa_new[bad] = Wa[bad]
                Wa = Wa_new
            else:
                Wa = Wn
            Ca = Cn
            Wh, Ch = Wx, Chn.copy()
            new_beta = np.where(ok, np.minimum(beta_bar, _GAMMA * beta), beta / _ETA)
            beta_bar = np.where(ok, np.minimum(1.0, _GAMMA_BAR * beta_bar), beta)
            beta = new_beta
        else:
            Wb, Cb, Wh, Ch = Wn, Chn, Wn, Chn
        e = en
        if it % check_every and it != max_iter:
            continue
        # stopping rule: relative change of the fit (VAF) over the last check_every iterations
        stop = np.isfinite(e_check) & ((e_check - e) <= tol * np.maximum(norm2 - e, _TINY))
        finish = np.ones(n, dtype=bool) if it == max_iter else stop
        e_check = e.copy()
        if not finish.any():
            continue
        ids = active[finish]
        out_W[ids], out_C[ids], out_e[ids] = Wb[finish], Cb[finish], e[finish]
        n_iter[ids] = it
        converged[ids] = stop[finish]
        keep = ~finish
        active = active[keep]
        if active.size == 0:
            break
        M = M[keep]
        Mt, norm2 = M.transpose(0, 2, 1), norm2[keep]
        Wb, Cb, Wa, Ca, Wh, Ch = (a[keep] for a in (Wb, Cb, Wa, Ca, Wh, Ch))
        e, e_check, beta, beta_bar = e[keep], e_check[keep], beta[keep], beta_bar[keep]
        if not extrapolate:  # plain HALS aliases the best and the working arrays
            Wb, Cb = Wh, Ch
    return out_W, out_C, out_e, n_iter, converged


def hals(
    M: np.ndarray,
    W0: np.ndarray,
    C0: np.ndarray,
    *,
    tol: float = 1e-6,
    max_iter: int = 1000,
    check_every: int = 10,
    extrapolate: bool = True,
    threads: int | None = None,
    precision: str = "double",
) -> HALSResult:
    """Factorise a batch of non-negative matrices from given starting factors.

    Args:
        M: (B, m, t) non-negative data, one problem per leading index (a repetition may appear
            several times, once per restart).
        W0: (B, m, k) non-negative starting weights.
        C0: (B, k, t) non-negative starting coefficients.
        tol: stopping tolerance on the relative change of the fit — a problem stops when its VAF
            rose by less than ``tol`` (relative) over the last ``check_every`` iterations.
            Default 1e-6.
        max_iter: maximum number of iterations per problem (default 1000).
        check_every: iterations between two checks of the stopping rule (default 10).
        extrapolate: use extrapolation with restarts (default True); False gives plain HALS.
        threads: worker threads over blocks of problems (default: CPU count, at most 4).
        precision: ``"double"`` (default) or ``"single"`` arithmetic inside the iterations.

    Returns:
        :class:`HALSResult` with W columns of unit length.
    """
    M, W0, C0 = _check_batch("hals", M, W0, C0, max_iter, check_every)
    B, m, t = M.shape
    k = W0.shape[2]
    threads = _default_threads() if threads is None else max(1, int(threads))
    check_option("precision", precision, PRECISIONS)
    dtype = np.float64 if precision == "double" else np.float32
    W = np.empty((B, m, k))
    C = np.empty((B, k, t))
    n_iter = np.empty(B, dtype=np.int64)
    conv = np.empty(B, dtype=bool)
    step = _block_size(m, t, k)
    n_blocks = -(-B // step)
    step = -(-B // n_blocks)  # equal blocks
    slices = [slice(i, min(B, i + step)) for i in range(0, B, step)]

    def run(sl: slice) -> None:
        w, c, _, it, cv = _hals_block(
            np.ascontiguousarray(M[sl], dtype=dtype),
            np.ascontiguousarray(W0[sl].transpose(0, 2, 1), dtype=dtype),
            np.array(C0[sl], dtype=dtype),
            tol, max_iter, check_every, extrapolate,
        )
        W[sl] = w.transpose(0, 2, 1)
        C[sl] = c
        n_iter[sl], conv[sl] = it, cv

    workers = min(threads, len(slices))
    if workers > 1:  # NumPy releases the GIL inside matmul and ufuncs
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(run, slices))
    else:
        for sl in slices:
            run(sl)
    return _finish(M, W, C, n_iter, conv)


def _check_batch(name, M, W0, C0, max_iter, check_every):
    M = np.asarray(M, dtype=float)
    W0 = np.asarray(W0, dtype=float)
    C0 = np.asarray(C0, dtype=float)
    if M.ndim != 3 or W0.shape[:2] != M.shape[:2] or C0.shape[0] != M.shape[0] or C0.shape[2] != M.shape[2]:
        raise SitstandError(
            f"{name}: shapes do not match: M {M.shape}, W0 {W0.shape}, C0 {C0.shape}; "
            "expected (B, m, t), (B, m, k), (B, k, t)"
        )
    if W0.shape[2] != C0.shape[1]:
        raise SitstandError(f"{name}: W0 has {W0.shape[2]} columns but C0 has {C0.shape[1]} rows")
    if max_iter < 1:
        raise SitstandError(f"invalid value {max_iter!r} for max_iter: expected an integer ≥ 1")
    if check_every < 1:
        raise SitstandError(f"invalid value {check_every!r} for check_every: expected an integer ≥ 1")
    return M, W0, C0


def _finish(M, W, C, n_iter, conv) -> HALSResult:
    """Unit-length W columns (C rescaled to keep the product) and the exact residuals."""
    norms = np.linalg.norm(W, axis=1)
    norms[norms == 0] = 1.0
    W /= norms[:, None, :]
    C *= norms[:, :, None]
    # exact residual of the kept factors (the Gram identity loses digits when the fit is good)
    R = M - W @ C
    sse = np.einsum("bmt,bmt->b", R, R)
    return HALSResult(W=W, C=C, sse=sse, n_iter=n_iter, converged=conv)


def anls(
    M: np.ndarray,
    W0: np.ndarray,
    C0: np.ndarray,
    *,
    tol: float = 1e-6,
    max_iter: int = 1000,
    check_every: int = 10,
    extrapolate: bool = True,
    threads: int | None = None,
    c_solver: str = "inverse",
) -> HALSResult:
    """Factorise a batch of non-negative matrices from given starts by compiled exact ANLS.

    Same arguments and result as :func:`hals` (float64 only). The stopping rule is the same
    relative change of the fit, tested after every iteration over the last ``check_every``
    iterations. The problems run in parallel on ``threads`` threads (default: numba's thread
    count, i.e. all CPUs unless ``sitstand run`` set fewer), the kernel without the GIL.
    The rank must not exceed ``_nmfkernel.MAX_RANK`` (62). ``c_solver``: the C half-step's NNLS
    through one inverse of the Gram matrix (``"inverse"``, default, issue 25) or per passive-set
    group (``"groups"``, the solver before issue 25: the same solution to rounding, the results of
    67c8b7d bit for bit).
    """
    from sitstand_cli.synergies import _nmfkernel

    check_option("c_solver", c_solver, C_SOLVERS)

    M, W0, C0 = _check_batch("anls", M, W0, C0, max_iter, check_every)
    B, m, t = M.shape
    k = W0.shape[2]
    if k > _nmfkernel.MAX_RANK:
        raise SitstandError(f"anls: rank {k} too large: expected ≤ {_nmfkernel.MAX_RANK} (use engine='hals')")
    Mc = np.ascontiguousarray(M)
    Wt = np.array(W0.transpose(0, 2, 1), order="C")  # a copy: the kernel works in place
    C = np.array(C0, dtype=np.float64, order="C")
    sse = np.empty(B)
    n_iter = np.empty(B, dtype=np.int64)
    conv = np.empty(B, dtype=bool)
    args = (Mc, Wt, C, float(tol), int(max_iter), int(check_every), bool(extrapolate), c_solver == "inverse",
            sse, n_iter, conv)
    workers = min(_anls_threads(threads), -(-B // _CHUNK)) if B else 0
    if workers <= 1:
        if B:
            _nmfkernel.anls_range(*args, 0, B)
    else:
        # dynamic scheduling in chunks of _CHUNK problems: the cost per problem varies (20–200
        # iterations) and the machine may be shared, so a static split can leave a core idle
        starts = iter(range(0, B, _CHUNK))
        lock = threading.Lock()

        def work() -> None:
            while True:
                with lock:
                    lo = next(starts, None)
                if lo is None:
                    return
                _nmfkernel.anls_range(*args, lo, min(B, lo + _CHUNK))

        with ThreadPoolExecutor(max_workers=workers) as pool:
            for f in [pool.submit(work) for _ in range(workers)]:
                f.result()
    W = np.ascontiguousarray(Wt.transpose(0, 2, 1))
    return _finish(Mc, W, C, n_iter, conv)


def nndsvd_start(M: np.ndarray, k: int, svd: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SVD-based deterministic start (NNDSVD of Boutsidis & Gallopoulos 2008, zeros → mean).

    For each singular triplet the larger-norm of the positive/negative parts of (u, v) is kept;
    exact zeros are replaced by the mean of M (the "NNDSVDa" variant) so HALS can move them.

    Args:
        M: (R, m, t) non-negative matrices.
        k: rank, 1 ≤ k ≤ min(m, t).
        svd: ``np.linalg.svd(M, full_matrices=False)`` when already computed (the same start for
            every rank of the same M comes from one SVD).

    Returns:
        W (R, m, k) and C (R, k, t).
    """
    M = np.asarray(M, dtype=float)
    U, S, Vt = np.linalg.svd(M, full_matrices=False) if svd is None else svd
    R, m, t = M.shape
    W = np.empty((R, m, k))
    C = np.empty((R, k, t))
    # the leading pair of a non-negative matrix can be chosen non-negative
    W[:, :, 0] = np.sqrt(S[:, 0])[:, None] * np.abs(U[:, :, 0])
    C[:, 0, :] = np.sqrt(S[:, 0])[:, None] * np.abs(Vt[:, 0, :])
    for j in range(1, k):
        u, v = U[:, :, j], Vt[:, j, :]
        up, un = np.maximum(u, 0), np.maximum(-u, 0)
        vp, vn = np.maximum(v, 0), np.maximum(-v, 0)
        nup, nun = np.linalg.norm(up, axis=1), np.linalg.norm(un, axis=1)
        nvp, nvn = np.linalg.norm(vp, axis=1), np.linalg.norm(vn, axis=1)
        mp, mn = nup * nvp, nun * nvn
        pos = mp >= mn
        uu = np.where(pos[:, None], up / np.maximum(nup, _TINY)[:, None], un / np.maximum(nun, _TINY)[:, None])
        vv = np.where(pos[:, None], vp / np.maximum(nvp, _TINY)[:, None], vn / np.maximum(nvn, _TINY)[:, None])
        lam = np.sqrt(S[:, j] * np.where(pos, mp, mn))
        W[:, :, j] = lam[:, None] * uu
        C[:, j, :] = lam[:, None] * vv
    avg = M.mean(axis=(1, 2))
    W = np.where(W == 0, avg[:, None, None], W)
    C = np.where(C == 0, avg[:, None, None], C)
    return W, C


def random_start(
    M: np.ndarray, k: int, n_starts: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Random non-negative starts scaled to the data: |N(0, 1)|·sqrt(mean(M)/k).

    Returns W (R, n_starts, m, k) and C (R, n_starts, k, t).
    """
    R, m, t = M.shape
    scale = np.sqrt(np.maximum(M.mean(axis=(1, 2)), _TINY) / k)[:, None, None, None]
    W = scale * np.abs(rng.standard_normal((R, n_starts, m, k)))
    C = scale * np.abs(rng.standard_normal((R, n_starts, k, t)))
    return W, C


@dataclass(frozen=True)
class NMFFit:
    """Best factorisation of each of R matrices at one rank.

    Attributes:
        W: (R, m, k) unit-length columns. C: (R, k, t).
        sse: (R,) residual sum of squares of the kept fit.
        n_iter: (R,) iterations of the kept fit. converged: (R,) its stopping flag.
        start: (R,) which start won: 0 is the SVD start (when used), then the random ones.
    """

    W: np.ndarray
    C: np.ndarray
    sse: np.ndarray
    n_iter: np.ndarray
    converged: np.ndarray
    start: np.ndarray


def nmf_best(
    M: np.ndarray,
    k: int,
    *,
    restarts: int = 5,
    svd_start: bool = True,
    rng: np.random.Generator | int | None = 0,
    tol: float = 1e-6,
    max_iter: int = 1000,
    extrapolate: bool = True,
    threads: int | None = None,
    precision: str = "double",
    engine: str = "auto",
    c_solver: str = "inverse",
    svd: tuple | None = None,
) -> NMFFit:
    """Factorise each of R same-shaped matrices at rank k from several starts; keep the best.

    All R × (restarts + svd_start) problems are solved in one batch by :func:`anls` (compiled,
    default) or :func:`hals` (NumPy). A rank k ≥ min(m, t) has an exact factorisation, which is
    returned without iterating (k = m: W = I, C = M; k = t: W = M with unit columns, C diagonal);
    the random generator is still advanced as if the starts had been drawn.

    Args:
        M: (R, m, t) non-negative matrices.
        k: rank.
        restarts: number of random starts per matrix (default 5).
        svd_start: add the deterministic NNDSVD start (default True).
        rng: numpy Generator or seed (default 0) for the random starts.
        tol, max_iter, extrapolate, threads: passed to the engine.
        precision: ``"double"`` (default) or ``"single"`` (HALS engine only).
        engine: ``"auto"`` (default: ``"anls"``, or ``"hals"`` when precision is ``"single"`` or
            k > 62), ``"anls"`` or ``"hals"``.
        c_solver: the ANLS engine's C half-step (:func:`anls`): ``"inverse"`` (default) or
            ``"groups"`` (bit for bit the solver before issue 25).
        svd: the SVD of M (``np.linalg.svd(M, full_matrices=False)``) for the NNDSVD start, when
            the caller has it (:func:`sitstand_cli.synergies.factorise.factorise_repetitions`
            computes it once for all ranks).
    """
    from sitstand_cli.synergies._nmfkernel import MAX_RANK

    M = np.asarray(M, dtype=float)
    R, m, t = M.shape
    if not 1 <= k <= min(m, t):
        raise SitstandError(f"invalid rank {k}: expected 1 ≤ k ≤ min(muscles, samples) = {min(m, t)}")
    if restarts < 0 or (restarts == 0 and not svd_start):
        raise SitstandError(f"invalid value {restarts!r} for restarts: expected ≥ 1 (or ≥ 0 with svd_start)")
    check_option("precision", precision, PRECISIONS)
    check_option("engine", engine, ENGINES)
    if engine == "auto":
        engine = "anls" if precision == "double" and k <= MAX_RANK else "hals"
    elif engine == "anls" and precision != "double":
        raise SitstandError(f"invalid value {precision!r} for precision: engine 'anls' is double only")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    Ws, Cs = [], []
    exact = k == min(m, t)
    if svd_start and not exact:  # the exact rank needs no SVD start (the random ones are still drawn)
        w, c = nndsvd_start(M, k, svd)
        Ws.append(w[:, None])
        Cs.append(c[:, None])
    if restarts:
        w, c = random_start(M, k, restarts, gen)
        Ws.append(w)
        Cs.append(c)
    if exact:
        return _exact_fit(M, k)
    W0 = np.concatenate(Ws, axis=1)
    C0 = np.concatenate(Cs, axis=1)
    S = W0.shape[1]
    Mb = np.broadcast_to(M[:, None], (R, S, m, t)).reshape(R * S, m, t)
    if engine == "anls":
        res = anls(Mb, W0.reshape(R * S, m, k), C0.reshape(R * S, k, t), tol=tol, max_iter=max_iter,
                   extrapolate=extrapolate, threads=threads, c_solver=c_solver)
    else:
        res = hals(Mb, W0.reshape(R * S, m, k), C0.reshape(R * S, k, t), tol=tol, max_iter=max_iter,
                   extrapolate=extrapolate, threads=threads, precision=precision)
    sse = res.sse.reshape(R, S)
    best = np.argmin(sse, axis=1)
    rows = np.arange(R) * S + best
    return NMFFit(
        W=res.W[rows], C=res.C[rows], sse=sse[np.arange(R), best], n_iter=res.n_iter[rows],
        converged=res.converged[rows], start=best,
    )


def _exact_fit(M: np.ndarray, k: int) -> NMFFit:
    """The exact rank-min(m, t) factorisation: W = I, C = M (m ≤ t) or W = M, C = I (t < m)."""
    R, m, t = M.shape
    if k == m:
        W = np.broadcast_to(np.eye(m), (R, m, m)).copy()
        C = M.copy()
    else:
        norms = np.linalg.norm(M, axis=1)                      # (R, t)
        W = M / np.where(norms == 0, 1.0, norms)[:, None, :]
        C = norms[:, :, None] * np.eye(t)[None]
    R_ = M - W @ C
    return NMFFit(W=W, C=C, sse=np.einsum("bmt,bmt->b", R_, R_), n_iter=np.zeros(R, dtype=np.int64),
                  converged=np.ones(R, dtype=bool), start=np.zeros(R, dtype=np.int64))
