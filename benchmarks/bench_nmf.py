"""Speed of the batched HALS engine against a loop over scikit-learn's NMF (solver="cd").

Data: 28 repetitions × 13 muscles × 200 samples, 4 planted synergies with per-repetition jitter
and noise (seeded). Both engines get the same random starts count and max_iter = 1000; scikit-learn
uses tol = 1e-6 on its own criterion (projected-gradient ratio), ours tol = 1e-6 on the relative
change of the fit over 10 iterations (docs/synergies.md).

1. Like-for-like subset: SUBSET_REPS repetitions × N = 1..13 × 10 random starts, both engines,
   the same fits compared (best start per repetition and N, fit measure r2).
2. The full selection with our engine: 28 repetitions × N = 1..13 × (10 random + 1 SVD start),
   including the fit table. The scikit-learn time for it is ESTIMATED by scaling the measured
   subset time by 28 / SUBSET_REPS (pass --full-sklearn to measure it instead, ~2-4 minutes).

Run: /work/venv/bin/python benchmarks/bench_nmf.py [--full-sklearn] [--subset-reps K]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from sitstand_cli.nmf import nmf_best
from sitstand_cli.synergies import factorise_repetitions, select_count

N_REP, N_MUSCLE, N_SAMPLE, N_PLANTED, RESTARTS, MAX_ITER = 28, 13, 200, 4, 10, 1000


def planted_data(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    W = rng.random((N_MUSCLE, N_PLANTED)) * (rng.random((N_MUSCLE, N_PLANTED)) < 0.6)
    W[np.arange(N_PLANTED), np.arange(N_PLANTED)] = 1.0
    tt = np.linspace(0, 1, N_SAMPLE)
    out = []
    for _ in range(N_REP):
        centres = np.linspace(0.15, 0.85, N_PLANTED) + rng.normal(0, 0.02, N_PLANTED)
        C = np.exp(-0.5 * ((tt[None] - centres[:, None]) / 0.08) ** 2) * (1 + 0.1 * rng.normal(size=(N_PLANTED, 1)))
        Wr = np.abs(W + 0.05 * rng.normal(size=W.shape))
        out.append(Wr @ C + rng.uniform(0.01, 0.05) * np.abs(rng.normal(size=(N_MUSCLE, N_SAMPLE))))
    return np.stack(out)


def sklearn_loop(X: np.ndarray, ns, restarts: int) -> tuple[float, np.ndarray]:
    """Best-of-restarts SSE per (repetition, N) by a Python loop over sklearn fits."""
    from sklearn.decomposition import NMF

    sse = np.empty((X.shape[0], len(ns)))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ConvergenceWarning at max_iter
        for r, M in enumerate(X):
            for i, n in enumerate(ns):
                best = np.inf
                for s in range(restarts):
                    model = NMF(n, solver="cd", init="random", tol=1e-6, max_iter=MAX_ITER, random_state=s)
                    Ct = model.fit_transform(M.T)
                    best = min(best, float(np.sum((M.T - Ct @ model.components_) ** 2)))
                sse[r, i] = best
    return time.perf_counter() - t0, sse


def ours_loop(X: np.ndarray, ns, restarts: int, svd_start: bool, precision: str
              ) -> tuple[float, np.ndarray, np.ndarray]:
    sse = np.empty((X.shape[0], len(ns)))
    iters = np.empty((X.shape[0], len(ns)))
    t0 = time.perf_counter()
    for i, n in enumerate(ns):
        fit = nmf_best(X, n, restarts=restarts, svd_start=svd_start, rng=0, tol=1e-6, max_iter=MAX_ITER,
                       precision=precision)
        sse[:, i], iters[:, i] = fit.sse, fit.n_iter
    return time.perf_counter() - t0, sse, iters


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full-sklearn", action="store_true", help="time sklearn on all 28 repetitions")
    ap.add_argument("--subset-reps", type=int, default=2, help="repetitions in the like-for-like subset")
    args = ap.parse_args()

    X = planted_data()
    ns = list(range(1, N_MUSCLE + 1))
    ss = ((X - X.mean(axis=2, keepdims=True)) ** 2).sum(axis=(1, 2))[:, None]
    k = args.subset_reps if not args.full_sklearn else N_REP
    sub = X[:k]

    print(f"data: {N_REP} repetitions × {N_MUSCLE} muscles × {N_SAMPLE} samples, {N_PLANTED} planted synergies + noise")
    print(f"\n1. like-for-like: {k} repetitions × N = 1..{N_MUSCLE} × {RESTARTS} random starts "
          f"({k * N_MUSCLE * RESTARTS} fits per engine)")
    t_sk, sse_sk = sklearn_loop(sub, ns, RESTARTS)
    nmf_best(sub, 2, restarts=2, rng=0)  # warm-up (imports, BLAS threads)
    res = {p: ours_loop(sub, ns, RESTARTS, False, p) for p in ("double", "single")}
    r2_sk = 1 - sse_sk / ss[:k]
    r2 = {p: 1 - v[1] / ss[:k] for p, v in res.items()}
    d = {p: r2[p] - r2_sk for p in res}
    print(f"   {'N':>3} {'r2 sklearn':>11} {'r2 ours':>11} {'ours−sk min':>12} {'iters':>6} "
          f"{'r2 single':>11} {'single−sk min':>14}")
    for i, n in enumerate(ns):
        print(f"   {n:>3} {r2_sk[:, i].mean():11.6f} {r2['double'][:, i].mean():11.6f} "
              f"{d['double'][:, i].min():+12.2e} {res['double'][2][:, i].mean():6.0f} "
              f"{r2['single'][:, i].mean():11.6f} {d['single'][:, i].min():+14.2e}")
    print(f"   time sklearn loop:            {t_sk:8.2f} s")
    for p in res:
        t = res[p][0]
        print(f"   time ours ({p:6}, batched): {t:8.2f} s   → {t_sk / t:5.1f}× faster; fit ours − sklearn "
              f"(r2): mean {d[p].mean():+.2e}, worst {d[p].min():+.2e} (goal ≥ −1e-4)")

    print(f"\n2. full selection with our engine: {N_REP} repetitions × N = 1..{N_MUSCLE} × "
          f"({RESTARTS} random + 1 SVD start) + fit table + ANOVA/Tukey  (goal < 5 s)")
    est = t_sk * N_REP / k
    full = {}
    for p in ("double", "single"):
        t0 = time.perf_counter()
        fac = factorise_repetitions(list(X), N_MUSCLE, restarts=RESTARTS, svd_start=True, seed=0, tol=1e-6,
                                    max_iter=MAX_ITER, precision=p)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sel = select_count(fac)
        full[p] = time.perf_counter() - t0
        print(f"   time ours ({p:6}): {full[p]:6.2f} s; chosen N = {sel.n}; mean r2 at N = 4, 13: "
              f"{fac.fits.loc[fac.fits.n == 4, 'r2'].mean():.6f}, {fac.fits.loc[fac.fits.n == 13, 'r2'].mean():.6f}")
    label = "measured" if args.full_sklearn else f"ESTIMATED = {t_sk:.1f} s × {N_REP}/{k} repetitions"
    print(f"   time sklearn loop (10 random starts, no SVD start): {est:.1f} s ({label})")
    print("\n   summary")
    print(f"   {'':34} {'sklearn loop':>14} {'ours':>10} {'ratio':>7}")
    for p in res:
        print(f"   {'like-for-like subset, ' + p:34} {t_sk:12.2f} s {res[p][0]:8.2f} s {t_sk / res[p][0]:6.1f}×")
    for p in full:
        print(f"   {'full selection, ' + p:34} {est:12.1f} s {full[p]:8.2f} s {est / full[p]:6.1f}×"
              + ("" if args.full_sklearn else "   (sklearn estimated)"))


if __name__ == "__main__":
    main()
