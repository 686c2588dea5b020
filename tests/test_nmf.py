"""The NMF engines (sitstand_cli.synergies.nmf): exactness, batching without cross-talk, sklearn, kernel."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from sitstand_cli.errors import SitstandError
from sitstand_cli.synergies.nmf import anls, hals, nmf_best, nndsvd_start, random_start


def _sparse_factors(rng, m=13, k=4, t=200):
    """Identifiable non-negative factors: sparse weights, bump-shaped coefficients."""
    W = rng.random((m, k)) * (rng.random((m, k)) < 0.6)
    W[np.arange(k), np.arange(k)] = 1.0          # every synergy has a muscle of its own
    tt = np.linspace(0, 1, t)
    centres = np.linspace(0.15, 0.85, k)
    C = np.clip(1 - np.abs(tt[None] - centres[:, None]) / 0.2, 0, None) ** 1.5
    return W, C


def test_rank1_svd_start_is_exact():
    rng = np.random.default_rng(3)
    M = np.outer(rng.random(13) + 0.1, rng.random(200) + 0.1)[None]
    W, C = nndsvd_start(M, 1)
    np.testing.assert_allclose(W[0] @ C[0], M[0], rtol=1e-12)


def test_exact_factorisation_is_recovered():
    rng = np.random.default_rng(0)
    W, C = _sparse_factors(rng)
    fit = nmf_best((W @ C)[None], 4, restarts=4, rng=1, tol=1e-12, max_iter=3000)
    M = W @ C
    vaf = 1 - fit.sse[0] / np.sum(M * M)
    assert vaf > 0.9999
    # columns of unit length, product kept
    np.testing.assert_allclose(np.linalg.norm(fit.W[0], axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum((M - fit.W[0] @ fit.C[0]) ** 2), fit.sse[0], rtol=1e-9, atol=1e-20)


def test_batch_has_no_cross_talk():
    """A problem gives the same answer alone as inside a batch of others."""
    rng = np.random.default_rng(5)
    M = rng.random((6, 13, 120))
    W0, C0 = random_start(M, 3, 1, rng)
    W0, C0 = W0[:, 0], C0[:, 0]
    together = hals(M, W0, C0, tol=1e-7, max_iter=300)
    alone = hals(M[2:3], W0[2:3], C0[2:3], tol=1e-7, max_iter=300)
    np.testing.assert_allclose(together.sse[2], alone.sse[0], rtol=1e-8)
    assert together.n_iter[2] == alone.n_iter[0]


@pytest.mark.parametrize("extrapolate", [True, False])
def test_stopping_and_monotone_restarts(extrapolate):
    rng = np.random.default_rng(7)
    M = rng.random((4, 13, 100))
    W0, C0 = random_start(M, 5, 1, rng)
    short = hals(M, W0[:, 0], C0[:, 0], tol=-1.0, max_iter=20, extrapolate=extrapolate)
    long = hals(M, W0[:, 0], C0[:, 0], tol=-1.0, max_iter=200, extrapolate=extrapolate)
    assert np.all(long.sse <= short.sse * (1 + 1e-12))
    assert not short.converged.any() and np.all(short.n_iter == 20)
    loose = hals(M, W0[:, 0], C0[:, 0], tol=1e-3, max_iter=1000, extrapolate=extrapolate)
    assert loose.converged.all() and np.all(loose.n_iter < 1000)


def test_seed_reproducible_and_shapes():
    rng = np.random.default_rng(2)
    M = rng.random((3, 13, 50))
    a = nmf_best(M, 3, restarts=3, rng=11)
    b = nmf_best(M, 3, restarts=3, rng=11)
    np.testing.assert_array_equal(a.W, b.W)
    assert a.W.shape == (3, 13, 3) and a.C.shape == (3, 3, 50) and a.start.shape == (3,)
    assert np.all(a.W >= 0) and np.all(a.C >= 0)


def test_rank_checked():
    with pytest.raises(SitstandError, match="rank"):
        nmf_best(np.ones((1, 4, 10)), 5)


def test_not_worse_than_sklearn_cd():
    from sklearn.decomposition import NMF

    rng = np.random.default_rng(4)
    W, C = _sparse_factors(rng, k=4)
    M = W @ C + 0.05 * np.abs(rng.standard_normal((13, 200)))
    ss = np.sum((M - M.mean(axis=1, keepdims=True)) ** 2)
    for k in (3, 6):
        ours = nmf_best(M[None], k, restarts=5, rng=0)
        best_sk = np.inf
        for seed in range(5):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # sklearn's ConvergenceWarning at max_iter
                model = NMF(k, solver="cd", init="random", tol=1e-6, max_iter=1000, random_state=seed)
                Ct = model.fit_transform(M.T)
            best_sk = min(best_sk, np.sum((M.T - Ct @ model.components_) ** 2))
        r2_ours, r2_sk = 1 - ours.sse[0] / ss, 1 - best_sk / ss
        assert r2_ours >= r2_sk - 1e-4, (k, r2_ours, r2_sk)


def test_single_precision_close_to_double():
    rng = np.random.default_rng(8)
    W, C = _sparse_factors(rng, k=4)
    M = (W @ C + 0.03 * np.abs(rng.standard_normal((13, 200))))[None]
    d = nmf_best(M, 5, restarts=4, rng=0, precision="double")
    s = nmf_best(M, 5, restarts=4, rng=0, precision="single")
    assert s.W.dtype == np.float64 and s.C.dtype == np.float64
    assert abs(1 - s.sse[0] / d.sse[0]) * np.sum(d.sse) / np.sum(M * M) < 1e-4
    with pytest.raises(SitstandError, match="precision"):
        nmf_best(M, 2, precision="half")


# ---------------------------------------------------------------- compiled ANLS engine (numba)
def test_nnls_kernel_matches_scipy():
    """The grouped block-principal-pivoting NNLS equals scipy's active-set NNLS, any warm start."""
    from scipy.optimize import nnls

    from sitstand_cli.synergies._nmfkernel import nnls_cols

    rng = np.random.default_rng(12)
    for k in (1, 3, 7, 13):
        A = rng.random((13, k))
        A[:, k // 2] = 0.0                                  # a dead variable: singular Gram matrix
        Bt = rng.standard_normal((13, 60)) + 0.3
        ref = np.array([nnls(A, Bt[:, j])[0] for j in range(60)]).T
        G, B = A.T @ A, A.T @ Bt
        for start in (0, (1 << k) - 1, None):
            masks = (rng.integers(0, 1 << k, 60) if start is None else np.full(60, start)).astype(np.int64)
            X = np.empty((k, 60))
            nnls_cols(G, B, X, masks, np.arange(60), np.empty(4 * 60 + 2 * k, np.int64), np.empty((2 + 2 * k, k)))
            np.testing.assert_allclose(X, ref, atol=1e-10)
            free = (masks[None, :] >> np.arange(k)[:, None]) & 1     # returned passive sets
            assert np.all(X[free == 0] == 0) and np.all(free[X > 0] == 1) and np.all(free[k // 2] == 0)


@pytest.mark.parametrize("case", ["regular", "dead", "collinear"])
def test_nnls_through_the_whole_inverse_matches_scipy(case):
    """The C half-step's NNLS through G⁻¹ (Schur complement on the inactive set) equals scipy's
    active-set NNLS from any warm start — with a dead variable (zero column), and with two
    collinear columns (G singular: the call falls back to the per-group solve)."""
    from scipy.optimize import nnls

    from sitstand_cli.synergies._nmfkernel import nnls_cols_inverse

    rng = np.random.default_rng(21)
    n = 200
    for k in (1, 2, 5, 9, 12):
        A = rng.random((13, k))
        if case == "dead":
            A[:, k // 2] = 0.0
        if case == "collinear" and k > 1:
            A[:, -1] = 2.0 * A[:, 0]
        Bt = rng.standard_normal((13, n)) + 0.3
        ref = np.array([nnls(A, Bt[:, j])[0] for j in range(n)]).T
        G, B = A.T @ A, A.T @ Bt
        for start in (0, (1 << k) - 1, None):
            masks = (rng.integers(0, 1 << k, n) if start is None else np.full(n, start)).astype(np.int64)
            X = np.full((k, n), np.nan)
            nnls_cols_inverse(G, B, X, masks, np.arange(n), np.empty(4 * n + 2 * k, np.int64),
                              np.empty((2 + 2 * k, k)), np.empty((k, k)), np.empty((k, n)), np.empty((2 + k, k)))
            if case == "collinear" and k > 1:   # the solution is not unique: compare the fit, not x
                np.testing.assert_allclose(A @ X, A @ ref, atol=1e-9)
            else:
                np.testing.assert_allclose(X, ref, atol=1e-10)
            assert np.all(X >= 0)
            free = (masks[None, :] >> np.arange(k)[:, None]) & 1
            assert np.all(X[free == 0] == 0) and np.all(free[X > 0] == 1)


def test_anls_agrees_with_numpy_hals_reference():
    """From the same starts both engines reach the same optimum of an identifiable problem."""
    rng = np.random.default_rng(9)
    W, C = _sparse_factors(rng, k=4)
    M = np.stack([W @ C + 0.02 * np.abs(rng.standard_normal((13, 200))) for _ in range(3)])
    W0, C0 = random_start(M, 4, 1, rng)
    a = anls(M, W0[:, 0], C0[:, 0], tol=1e-12, max_iter=3000)
    h = hals(M, W0[:, 0], C0[:, 0], tol=1e-12, max_iter=3000)
    np.testing.assert_allclose(a.sse, h.sse, rtol=1e-6)
    np.testing.assert_allclose(a.W @ a.C, h.W @ h.C, atol=1e-5)
    assert np.all(a.n_iter < h.n_iter)                       # exact half-steps: fewer iterations
    np.testing.assert_allclose(np.linalg.norm(a.W, axis=1), 1.0, atol=1e-12)
    R = M - a.W @ a.C
    np.testing.assert_allclose(a.sse, np.sum(R * R, axis=(1, 2)), rtol=1e-12)


def test_anls_deterministic_and_no_cross_talk():
    rng = np.random.default_rng(5)
    M = rng.random((6, 13, 120))
    W0, C0 = random_start(M, 5, 1, rng)
    W0, C0 = W0[:, 0], C0[:, 0]
    a = anls(M, W0, C0, tol=1e-7, max_iter=300)
    b = anls(M, W0, C0, tol=1e-7, max_iter=300, threads=1)
    alone = anls(M[2:3], W0[2:3], C0[2:3], tol=1e-7, max_iter=300)
    np.testing.assert_array_equal(a.W, b.W)                  # bit-identical whatever the threads
    np.testing.assert_array_equal(a.C, b.C)
    np.testing.assert_array_equal(a.W[2], alone.W[0])
    assert a.n_iter[2] == alone.n_iter[0]
    f1 = nmf_best(M, 4, restarts=3, rng=21)
    f2 = nmf_best(M, 4, restarts=3, rng=21)
    np.testing.assert_array_equal(f1.W, f2.W)
    np.testing.assert_array_equal(f1.start, f2.start)


@pytest.mark.parametrize("extrapolate", [True, False])
def test_anls_stopping_and_monotone(extrapolate):
    rng = np.random.default_rng(7)
    M = rng.random((4, 13, 100))
    W0, C0 = random_start(M, 5, 1, rng)
    short = anls(M, W0[:, 0], C0[:, 0], tol=-1.0, max_iter=20, extrapolate=extrapolate)
    long = anls(M, W0[:, 0], C0[:, 0], tol=-1.0, max_iter=200, extrapolate=extrapolate)
    assert np.all(long.sse <= short.sse * (1 + 1e-12))
    assert not short.converged.any() and np.all(short.n_iter == 20)
    loose = anls(M, W0[:, 0], C0[:, 0], tol=1e-3, max_iter=1000, extrapolate=extrapolate)
    assert loose.converged.all() and np.all(loose.n_iter < 1000)
    # the rule: VAF rose by less than tol over the last 10 iterations
    assert np.all(loose.n_iter > 10)


def test_anls_dead_component_and_zero_matrix():
    rng = np.random.default_rng(3)
    M = np.stack([np.outer(rng.random(13), rng.random(50)), np.zeros((13, 50))])
    W0, C0 = random_start(M + 1e-3, 3, 1, rng)
    res = anls(M, W0[:, 0], C0[:, 0], tol=1e-10, max_iter=500)
    assert np.all(np.isfinite(res.W)) and np.all(np.isfinite(res.C))
    assert res.sse[0] < 1e-20 * np.sum(M[0] ** 2) + 1e-25 and res.sse[1] == 0.0


def test_full_rank_is_exact():
    rng = np.random.default_rng(1)
    M = rng.random((2, 5, 40))
    fit = nmf_best(M, 5, restarts=2)
    np.testing.assert_allclose(fit.W @ fit.C, M, atol=1e-14)
    assert np.all(fit.sse < 1e-25) and np.all(fit.n_iter == 0)
    tall = rng.random((1, 9, 4))                             # k = t < m: W = M, C diagonal
    fit = nmf_best(tall, 4, restarts=1)
    np.testing.assert_allclose(fit.W @ fit.C, tall, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(fit.W, axis=1), 1.0)


def test_engine_option_checked():
    M = np.random.default_rng(0).random((1, 6, 30))
    with pytest.raises(SitstandError, match="engine"):
        nmf_best(M, 2, engine="magic")
    with pytest.raises(SitstandError, match="precision"):
        nmf_best(M, 2, engine="anls", precision="single")
    h = nmf_best(M, 2, restarts=3, engine="hals", tol=1e-10, max_iter=3000)
    a = nmf_best(M, 2, restarts=3, engine="anls", tol=1e-10, max_iter=3000)
    assert abs(h.sse[0] - a.sse[0]) <= 1e-6 * np.sum(M * M)


def test_anls_leaves_the_starts_alone():
    rng = np.random.default_rng(4)
    M = rng.random((2, 7, 30))
    for k in (1, 3):
        W0, C0 = random_start(M, k, 1, rng)
        W0, C0 = W0[:, 0].copy(), C0[:, 0].copy()
        W1, C1 = W0.copy(), C0.copy()
        anls(M, W0, C0, max_iter=50)
        np.testing.assert_array_equal(W0, W1)
        np.testing.assert_array_equal(C0, C1)


def test_anls_revives_dead_components():
    """Rank 12 of 13 muscles: without revival the best start often keeps a zero W column."""
    rng = np.random.default_rng(0)
    W, C = _sparse_factors(rng, k=4)
    M = (W @ C + 0.03 * np.abs(rng.standard_normal((13, 200))))[None]
    fit = nmf_best(M, 12, restarts=4, rng=3)
    assert np.all(np.linalg.norm(fit.W[0], axis=0) > 0.5)   # every column alive (unit length)
    assert np.all(fit.C[0].max(axis=1) > 0)
    rank1 = np.outer(rng.random(13), rng.random(50))[None]   # collinear components: still exact
    W0, C0 = random_start(rank1, 3, 1, rng)
    res = anls(rank1, W0[:, 0], C0[:, 0], tol=1e-12, max_iter=500)
    assert res.sse[0] < 1e-20 * np.sum(rank1 ** 2)


def test_both_c_solvers_reach_the_same_fits():
    """The C half-step through the whole inverse (default) and per passive-set group (the solver
    before issue 25, kept for the synergies that drive the simulation) give the same fits to
    rounding; an unknown solver is refused naming the option."""
    rng = np.random.default_rng(4)
    W, C = _sparse_factors(rng, k=5)
    M = np.stack([W @ C + 0.03 * np.abs(rng.standard_normal((13, 200))) for _ in range(4)])
    for k in (3, 5, 9):
        a = nmf_best(M, k, restarts=3, rng=1)
        b = nmf_best(M, k, restarts=3, rng=1, c_solver="groups")
        np.testing.assert_allclose(a.sse, b.sse, rtol=1e-9)
        np.testing.assert_allclose(a.W @ a.C, b.W @ b.C, atol=1e-7)
    with pytest.raises(SitstandError, match="c_solver"):
        nmf_best(M, 2, c_solver="cholesky")
