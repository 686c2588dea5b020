"""Speed of the NMF engines against a loop over scikit-learn's NMF (solver="cd").

Data: 28 repetitions × 13 muscles × 200 samples, 4 planted synergies with per-repetition jitter
and noise (seeded). Every engine gets the same matrices, the same number of random starts (10)
and max_iter = 1000, but each engine stops on its own rule (printed in the header):
scikit-learn ``NMF(solver="cd", init="random", tol=1e-6, max_iter=1000)`` uses sklearn's own
tol-based criterion (projected-gradient sum relative to the first iteration's ≤ tol); ours stops
when the relative change of the fit is < 1e-6 over 10 iterations (docs/synergies.md).

0. numba compile time of the ANLS kernel: a fresh process with an empty NUMBA_CACHE_DIR (the
   cost once per installation), and a fresh process loading the cache (once per process).
   Everything below runs after a warm-up call, which is what the goals measure.
1. Like-for-like subset: SUBSET_REPS repetitions × N = 1..13 × 10 random starts (no SVD
   start) with every engine; the fits compared are the best start per (repetition, N), measure
   r2. Times are best of --repeats runs (sklearn included). Ours solves N = 13 = number of
   muscles exactly (W = I, C = M) without iterating, so the ratio is also given for N = 1..12.
2. The full selection with our engine: 28 repetitions × N = 1..13 × (10 random + 1 SVD start),
   fit table and ANOVA/Tukey (``factorise_repetitions`` + ``select_count``), best of --repeats.
   The scikit-learn time for it is ESTIMATED by scaling the measured subset time by
   28 / SUBSET_REPS (pass --full-sklearn to measure it once instead, ~1.5-3 minutes).

3. ``--profile``: the ANLS kernel's cost by rank on a chain-shaped batch (46 repetitions × 6
   starts = 5 random + SVD, as one synergy step of the bench subject), ONE thread, CPU time
   (``time.process_time``): seconds per rank, mean iterations, µs per iteration. Only this
   section runs with --profile (it is what a change of the kernel should be measured by,
   before/after in the same session).

4. ``--baseline [REV]``: the count selection of a chain-shaped problem (46 repetitions × 13 muscles
   × 200 samples, N = 1..13, 5 random + SVD starts, ``extract_synergies`` defaults: factorise,
   ANOVA/Tukey, matching, trapezoids) for three "sources" (the planted data, the same with
   per-muscle weights as the strength weighting, and a second planted set), by the code at REV
   (default 9be2756, before issue 25's second round; a ``git worktree add --detach`` under
   --cache, kept) and by this checkout, each in its own process (both import their own
   ``sitstand_cli``; numba caches warm: a warm-up call first), interleaved baseline/new
   ``--repeats`` times; prints wall and CPU per source (best of the repeats), the ratio new ÷
   baseline, the chosen N of both and the largest |ΔR²| over all (repetition, N).
   ``--data FILE.npz`` uses the arrays in that file instead (one (R, m, t) array per source, e.g.
   the matrices of a chain run).

5. ``--sweep``: the adaptive rank sweep (the default of ``extract_synergies``: N = 1, 2, … until
   the count rule has decided, docs/synergies.md "The rank sweep") against the full sweep
   N = 1..muscles (``n_max`` = the number of muscles), same process, interleaved ``--repeats``
   times: wall and CPU of ``extract_synergies`` per source (best of the repeats), the ranks the
   adaptive sweep factorised, the chosen N of both, the largest |ΔR²| over the ranks both
   computed (must be 0: the same fits), and for each margin of ``--margins`` (default 1 2 3) the N
   of the rejected margin rule (the ANOVA rule applied to N = 1..K alone, stopped once its N ≤
   K − margin) — found on the full sweep's fit table of ranks 1..K for K = 2, 3, … (an adaptive
   sweep's ranks are those of the full sweep, so this is what it would compute). Sources: ``--data FILE.npz`` or ``--dataset DIR …`` (a chain dataset's
   three: the EMG windows, m′, and m′ × the strength weights of
   ``synergies/invdyn_strength/weights.parquet``), else the planted three of section 4.

6. ``--steps DATASET [--baseline REV]``: the chain's three synergy steps as ``sitstand run`` runs
   them (``run_extract_synergies`` of EMG, m′ and the strength-weighted m′ with its drive, in that
   order, ``force=True``: reading the inputs, the sweep, the count, matching, trapezoids, writing)
   on a copy of a chain dataset (one per process, under --cache), by REV (default 8225671, main
   before this round) and this checkout, each a fresh process with the kernels loaded first (as
   the chain's warm thread does) — so the first step pays what it pays in a chain (e.g. the
   count's studentized-range quantile) — interleaved ``--repeats`` times: wall and CPU per step
   (best of the repeats), the ratios new ÷ baseline, the load average, the chosen N and the
   largest differences of the written results (R² of every (repetition, N), Tukey p, trapezoid
   breakpoints, the drive's W′).

Run: /work/venv/bin/python benchmarks/bench_nmf.py [--full-sklearn] [--subset-reps K] [--repeats R] [--profile]
     /work/venv/bin/python benchmarks/bench_nmf.py --baseline [REV] [--data FILE.npz] [--repeats R]
     /work/venv/bin/python benchmarks/bench_nmf.py --sweep [--data FILE.npz | --dataset DIR ...] [--margins 1 2 3]
     /work/venv/bin/python benchmarks/bench_nmf.py --steps DATASET [--baseline REV] [--repeats R]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from sitstand_cli.synergies.nmf import nmf_best
from sitstand_cli.synergies.analysis import factorise_repetitions, select_count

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


def sklearn_loop(X: np.ndarray, ns, restarts: int) -> tuple[float, np.ndarray, np.ndarray]:
    """Best-of-restarts SSE per (repetition, N) by a Python loop over sklearn fits; per-N times."""
    from sklearn.decomposition import NMF

    sse = np.empty((X.shape[0], len(ns)))
    t_n = np.zeros(len(ns))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ConvergenceWarning at max_iter
        for r, M in enumerate(X):
            for i, n in enumerate(ns):
                t1 = time.perf_counter()
                best = np.inf
                for s in range(restarts):
                    model = NMF(n, solver="cd", init="random", tol=1e-6, max_iter=MAX_ITER, random_state=s)
                    Ct = model.fit_transform(M.T)
                    best = min(best, float(np.sum((M.T - Ct @ model.components_) ** 2)))
                sse[r, i] = best
                t_n[i] += time.perf_counter() - t1
    return time.perf_counter() - t0, sse, t_n


def ours_loop(X: np.ndarray, ns, restarts: int, svd_start: bool, engine: str
              ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    sse = np.empty((X.shape[0], len(ns)))
    iters = np.empty((X.shape[0], len(ns)))
    t_n = np.zeros(len(ns))
    t0 = time.perf_counter()
    for i, n in enumerate(ns):
        t1 = time.perf_counter()
        fit = nmf_best(X, n, restarts=restarts, svd_start=svd_start, rng=0, tol=1e-6, max_iter=MAX_ITER,
                       engine=engine)
        t_n[i] = time.perf_counter() - t1
        sse[:, i], iters[:, i] = fit.sse, fit.n_iter
    return time.perf_counter() - t0, sse, iters, t_n


def best_of(runs: int, fn):
    """Run fn() `runs` times; keep the result of the fastest (element 0 is the time)."""
    out = None
    for _ in range(runs):
        res = fn()
        if out is None or res[0] < out[0]:
            out = res
    return out


_COMPILE_SNIPPET = (
    "import time, numpy as np; t0 = time.perf_counter(); from sitstand_cli.synergies.nmf import nmf_best; "
    "t1 = time.perf_counter(); nmf_best(np.random.default_rng(0).random((1, 13, 50)), 3, restarts=1); "
    "t2 = time.perf_counter(); print(t1 - t0, t2 - t1)"
)


def compile_times() -> tuple[tuple[float, float], tuple[float, float]]:
    """(import s, first call s) with an empty numba cache, and with the normal (warm) cache."""
    def run(env):
        out = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET], env=env, capture_output=True,
                             text=True, check=True)
        a, b = out.stdout.split()
        return float(a), float(b)

    with tempfile.TemporaryDirectory() as tmp:
        cold = run({**os.environ, "NUMBA_CACHE_DIR": tmp})
    warm = run(dict(os.environ))
    return cold, warm


def profile_by_rank(reps: int = 46, restarts: int = 5) -> None:
    """Section 3: CPU time of the ANLS kernel per rank, one thread, a chain-shaped batch."""
    X = np.concatenate([planted_data(seed) for seed in range(-(-reps // N_REP))])[:reps]
    nmf_best(X[:2], 2, restarts=1, rng=0, threads=1)  # warm-up (kernel load)
    print(f"3. ANLS kernel by rank: {reps} repetitions × ({restarts} random + SVD) starts × {N_MUSCLE} muscles × "
          f"{N_SAMPLE} samples, 1 thread, CPU time; load average {os.getloadavg()[0]:.1f}")
    print(f"   {'N':>3} {'cpu s':>7} {'mean iters':>10} {'us/iter':>8}")
    total = 0.0
    for n in range(1, N_MUSCLE):
        t0 = time.process_time()
        fit = nmf_best(X, n, restarts=restarts, svd_start=True, rng=0, tol=1e-6, max_iter=MAX_ITER, threads=1)
        dt = time.process_time() - t0
        total += dt
        # iterations of all problems are not returned by nmf_best; the kept fits' mean stands in
        print(f"   {n:>3} {dt:7.3f} {fit.n_iter.mean():10.1f} {dt / (fit.n_iter.mean() * reps * (restarts + 1)) * 1e6:8.1f}")
    print(f"   total N = 1..12: {total:.2f} s CPU; load average at the end {os.getloadavg()[0]:.1f}")


ROOT = Path(__file__).resolve().parents[1]


def chain_sources(data: str | None) -> dict[str, np.ndarray]:
    """The three (R, m, t) stacks of section 4: from ``data`` (an .npz), else planted."""
    if data:
        with np.load(data) as f:
            return {k: np.asarray(f[k], float) for k in f.files}
    a = np.concatenate([planted_data(0), planted_data(1)])[:46]
    weights = np.linspace(0.2, 1.0, N_MUSCLE)[::-1]
    return {"planted": a, "planted-weighted": weights[None, :, None] * a,
            "planted-2": np.concatenate([planted_data(2), planted_data(3)])[:46]}


def worker(data: str | None) -> None:
    """One process of section 4: the selection of every source, timed; JSON on stdout."""
    from sitstand_cli.synergies.analysis import extract_synergies

    out = {"file": __import__("sitstand_cli").__file__}
    srcs = chain_sources(data)
    first = next(iter(srcs.values()))
    nmf_best(first[:2], 2, restarts=1, rng=0)  # warm-up: kernel load, threads
    tt = np.linspace(0, 1, first.shape[2])
    for name, X in srcs.items():
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = extract_synergies(list(X), time=tt)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        r2 = res.factorisation.fits.pivot(index="repetition", columns="n", values="r2").to_numpy()
        out[name] = {"wall": wall, "cpu": cpu, "n": res.n, "r2": r2.tolist()}
    print(json.dumps(out))


def baseline_vs_new(rev: str, cache: Path, data: str | None, repeats: int) -> None:
    """Section 4 (see the module docstring)."""
    print(f"4. count selection, baseline {rev} vs this checkout, {repeats} interleaved runs each "
          f"(best kept); {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    runs = _interleaved(_baseline_tree(rev, cache), ["--worker"] + (["--data", data] if data else []), repeats,
                        paths=(".",))
    names = [k for k in runs["new"][0] if k != "file"]
    print(f"   {'source':18} {'base wall':>9} {'new wall':>9} {'ratio':>6} {'base cpu':>9} {'new cpu':>8} {'ratio':>6}"
          f" {'N base/new':>10} {'max |dR2|':>10}")
    for name in names:
        b = min((r[name] for r in runs["baseline"]), key=lambda r: r["wall"])
        n = min((r[name] for r in runs["new"]), key=lambda r: r["wall"])
        bc = min(r[name]["cpu"] for r in runs["baseline"])
        nc = min(r[name]["cpu"] for r in runs["new"])
        k = min(len(b["r2"][0]), len(n["r2"][0]))  # an adaptive sweep computes fewer ranks: compare those
        d = float(np.max(np.abs(np.array(b["r2"])[:, :k] - np.array(n["r2"])[:, :k])))
        print(f"   {name:18} {b['wall']:8.2f}s {n['wall']:8.2f}s {n['wall'] / b['wall']:6.2f} {bc:8.2f}s {nc:7.2f}s "
              f"{nc / bc:6.2f} {b['n']:>5}/{n['n']:<4} {d:10.1e}")
    print(f"   load average at the end {os.getloadavg()[0]:.1f} (wall times on a shared machine: compare the CPU)")


def steps_worker(dataset: str, cache: Path) -> None:
    """One process of section 6: the three synergy steps on this process's copy of ``dataset``."""
    import pandas as pd

    from sitstand_cli.steps.synergies import SynergyParams, run_extract_synergies

    copy = Path(tempfile.mkdtemp(dir=cache, prefix="steps-"))
    ds = copy / Path(dataset).name
    shutil.copytree(dataset, ds, symlinks=True)
    nmf_best(np.random.default_rng(0).random((2, 13, 50)), 2, restarts=1, rng=0)  # the kernels loaded (warm.py)
    out: dict = {"file": __import__("sitstand_cli").__file__}
    for params in (SynergyParams(source="emg"), SynergyParams(source="invdyn"),
                   SynergyParams(source="invdyn", weighting="strength")):
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_extract_synergies(ds, params, force=True)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        base = ds / "synergies" / params.key
        fits = pd.read_parquet(base / "fits.parquet")
        sel = json.loads((base / "selection.json").read_text())["selection"]
        traps = pd.read_parquet(base / "trapezoids.parquet")
        rec = {"wall": wall, "cpu": cpu, "n": res.summary["n"],
               "r2": fits.pivot(index="repetition", columns="n", values="r2").to_numpy().tolist(),
               "p": [r["p"] for r in sel["tukey"]],
               "traps": traps[["onset", "plateau_start", "plateau_end", "offset", "height"]].to_numpy().tolist()}
        if (base / "drive_W.parquet").exists():
            rec["drive_W"] = pd.read_parquet(base / "drive_W.parquet").drop(columns="muscle").to_numpy().tolist()
        out[params.key] = rec
    shutil.rmtree(copy)
    print(json.dumps(out))


def steps_compare(rev: str, cache: Path, dataset: str, repeats: int) -> None:
    """Section 6 (see the module docstring)."""
    print(f"6. the chain's synergy steps on {dataset}, baseline {rev} vs this checkout, {repeats} interleaved "
          f"fresh processes each (best kept); {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    runs = _interleaved(_baseline_tree(rev, cache),
                        ["--steps-worker", str(Path(dataset).resolve()), "--cache", str(cache)], repeats,
                        paths=(".", "plugins/sitstand-c3d", "plugins/sitstand-csv"))
    print(f"   {'step':16} {'base wall':>9} {'new wall':>9} {'ratio':>6} {'base cpu':>9} {'new cpu':>8} {'ratio':>6}"
          f" {'N b/n':>6} {'|dR2|':>8} {'|dp|':>8} {'|dtrap|':>8} {'|dW drive|':>10}")
    tot = np.zeros(4)
    for name in [k for k in runs["new"][0] if k != "file"]:
        bw, nw = min(r[name]["wall"] for r in runs["baseline"]), min(r[name]["wall"] for r in runs["new"])
        bc, nc = min(r[name]["cpu"] for r in runs["baseline"]), min(r[name]["cpu"] for r in runs["new"])
        tot += (bw, nw, bc, nc)
        b, n = runs["baseline"][0][name], runs["new"][0][name]

        def gap(key):
            if key not in b or np.shape(b[key]) != np.shape(n[key]):
                return float("nan") if key in b else 0.0
            return float(np.max(np.abs(np.array(b[key], float) - np.array(n[key], float)), initial=0.0))

        print(f"   {name:16} {bw:8.2f}s {nw:8.2f}s {nw / bw:6.2f} {bc:8.2f}s {nc:7.2f}s {nc / bc:6.2f}"
              f" {b['n']:>3}/{n['n']:<2} {gap('r2'):8.1e} {gap('p'):8.1e} {gap('traps'):8.1e} {gap('drive_W'):10.1e}")
    print(f"   {'three steps':16} {tot[0]:8.2f}s {tot[1]:8.2f}s {tot[1] / tot[0]:6.2f} {tot[2]:8.2f}s {tot[3]:7.2f}s "
          f"{tot[3] / tot[2]:6.2f}")
    print(f"   load average at the end {os.getloadavg()[0]:.1f} (wall times on a shared machine: compare the CPU)")


def _interleaved(where: Path, args: list[str], repeats: int, paths: tuple[str, ...]) -> dict[str, list[dict]]:
    """This script run with ``args`` in a fresh process importing the baseline checkout ``where``,
    then this checkout, ``repeats`` times (interleaved: the machine's load falls on both alike);
    each run's last stdout line as JSON, by "baseline" / "new"; prints which files they imported."""
    def run(checkout: Path) -> dict:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(str(checkout / p) for p in paths)}
        done = subprocess.run([sys.executable, str(Path(__file__).resolve()), *args], env=env, capture_output=True,
                              text=True, check=True, cwd=str(checkout))
        return json.loads(done.stdout.strip().splitlines()[-1])

    runs: dict[str, list[dict]] = {"baseline": [], "new": []}
    for _ in range(repeats):
        runs["baseline"].append(run(where))
        runs["new"].append(run(ROOT))
    print(f"   baseline imports {runs['baseline'][0]['file']}\n   new imports      {runs['new'][0]['file']}")
    return runs


def _baseline_tree(rev: str, cache: Path) -> Path:
    """A detached worktree of REV under ``cache`` (kept between runs)."""
    where = cache / f"nmf-baseline-{rev}"
    if not where.exists():
        cache.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), rev], check=True,
                       capture_output=True)
    return where


def dataset_sources(folders: list[str]) -> dict[str, np.ndarray]:
    """The three synergy sources of chain datasets (section 5): EMG windows, m′, weighted m′."""
    from sitstand_cli.io.store import read_arrays

    out: dict[str, np.ndarray] = {}
    for folder in map(Path, folders):
        for key, rel, prefix in (("emg", "phases/windows_synergy.parquet", "emg_"),
                                 ("invdyn", "invdyn/activations_synergy.parquet", "act_")):
            if not (folder / rel).exists():  # e.g. an EMG-only dataset: no invdyn
                continue
            cols, _ = read_arrays(folder / rel)
            names = [c for c in cols if c.startswith(prefix) and np.isfinite(cols[c]).any()]
            rep = cols["rep_id"]
            X = np.stack([np.stack([cols[c][rep == i] for c in names]) for i in np.unique(rep[rep >= 0])])
            out[f"{folder.name}:{key}"] = X
            if key == "invdyn" and (folder / "synergies/invdyn_strength/weights.parquet").exists():
                w, _ = read_arrays(folder / "synergies/invdyn_strength/weights.parquet")
                order = [list(w["muscle"]).index(c[len(prefix):]) for c in names]
                out[f"{folder.name}:invdyn_strength"] = np.asarray(w["weight"], float)[order][None, :, None] * X
    return out


def sweep_compare(srcs: dict[str, np.ndarray], repeats: int, margins: list[int]) -> None:
    """Section 5 (see the module docstring)."""
    from sitstand_cli.synergies.analysis import extract_synergies, select_count

    first = next(iter(srcs.values()))
    nmf_best(first[:2], 2, restarts=1, rng=0)  # warm-up: kernel load, threads
    print(f"5. adaptive vs full rank sweep, {repeats} interleaved runs each (best kept); {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} at start")
    print(f"   {'source':28} {'reps':>4} {'full wall':>9} {'cpu':>6} {'adapt wall':>10} {'cpu':>6} {'ratio':>6} "
          f"{'ranks':>5} {'N full/adapt':>12} {'max |dR2|':>9}  margin rule " + " ".join(map(str, margins)))
    for name, X in srcs.items():
        tt = np.linspace(0, 1, X.shape[2])
        m = X.shape[1]
        runs: dict[str, list] = {"full": [], "adaptive": []}
        for _ in range(repeats):
            for mode, n_max in (("full", m), ("adaptive", None)):
                t0, c0 = time.perf_counter(), time.process_time()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = extract_synergies(list(X), n_max=n_max, time=tt)
                runs[mode].append((time.perf_counter() - t0, time.process_time() - c0, res))
        (fw, fc, full), (aw, ac, adap) = (min(runs[k], key=lambda r: r[0]) for k in ("full", "adaptive"))
        fc, ac = min(r[1] for r in runs["full"]), min(r[1] for r in runs["adaptive"])
        k = adap.factorisation.n_max
        r2f = full.factorisation.fits.pivot(index="repetition", columns="n", values="r2").to_numpy()
        r2a = adap.factorisation.fits.pivot(index="repetition", columns="n", values="r2").to_numpy()
        d = float(np.max(np.abs(r2f[:, :k] - r2a)))
        by_margin = []  # the rejected margin rule: the ANOVA rule over N = 1..K alone, stopped at N ≤ K − margin
        table = full.factorisation.fits
        for margin in margins:
            for kk in range(2, m + 1):
                part = table[table["n"] <= kk]
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    sel = select_count(part)
                if kk == m or (not sel.fallback and sel.n <= kk - margin):
                    by_margin.append(f"{sel.n}@{kk}")
                    break
        print(f"   {name:28} {X.shape[0]:>4} {fw:8.2f}s {fc:5.2f}s {aw:9.2f}s {ac:5.2f}s {aw / fw:6.2f} {k:>5} "
              f"{full.n:>6}/{adap.n:<5} {d:9.1e}  " + " ".join(by_margin))
    print(f"   (margin rule N@K: the N it chooses, the last rank it factorises) load average at the end {os.getloadavg()[0]:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full-sklearn", action="store_true", help="time sklearn on all 28 repetitions (once)")
    ap.add_argument("--subset-reps", type=int, default=2, help="repetitions in the like-for-like subset")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per measurement (best kept)")
    ap.add_argument("--profile", action="store_true", help="only the kernel's cost by rank (section 3)")
    ap.add_argument("--baseline", nargs="?", const="9be2756", default=None, metavar="REV",
                    help="section 4 only: baseline REV (default 9be2756) vs this checkout")
    ap.add_argument("--data", default=None, help="section 4: an .npz of (R, m, t) arrays, one per source")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "sitstand-bench",
                    help="where section 4 keeps the baseline worktree")
    ap.add_argument("--sweep", action="store_true", help="section 5 only: adaptive vs full rank sweep")
    ap.add_argument("--dataset", nargs="*", default=None, help="section 5: chain dataset folders (their three sources)")
    ap.add_argument("--margins", type=int, nargs="*", default=[1, 2, 3], help="section 5: the margins compared")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--steps", default=None, metavar="DATASET", help="section 6 only: the chain's synergy steps")
    ap.add_argument("--steps-worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.steps_worker:
        steps_worker(args.steps_worker, args.cache)
        return
    if args.steps:
        steps_compare(args.baseline or "8225671", args.cache, args.steps, args.repeats)
        return
    if args.sweep:
        srcs = dataset_sources(args.dataset) if args.dataset else chain_sources(args.data)
        sweep_compare(srcs, args.repeats, args.margins)
        return
    if args.worker:
        worker(args.data)
        return
    if args.baseline:
        baseline_vs_new(args.baseline, args.cache, args.data, args.repeats)
        return
    if args.profile:
        profile_by_rank()
        return

    X = planted_data()
    ns = list(range(1, N_MUSCLE + 1))
    ss = ((X - X.mean(axis=2, keepdims=True)) ** 2).sum(axis=(1, 2))[:, None]
    k = N_REP if args.full_sklearn else args.subset_reps
    sub = X[:k]
    print(f"data: {N_REP} repetitions × {N_MUSCLE} muscles × {N_SAMPLE} samples, {N_PLANTED} planted synergies + noise; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    print("stopping rules (each engine stops on its OWN criterion; the same max_iter and starts for all):")
    print(f"   sklearn: NMF(solver='cd', init='random', tol=1e-6, max_iter={MAX_ITER}) — sklearn's own tol-based "
          "criterion (sum of |projected gradient| ÷ the same sum at iteration 1 ≤ tol)")
    print(f"   ours (anls, hals): relative change of the fit < 1e-6 — (e[-10] − e) ≤ 1e-6·(‖M‖² − e) over the last "
          f"10 iterations, e = ‖M − WC‖²; max_iter={MAX_ITER}")
    if args.full_sklearn:
        print(f"   full-selection sklearn time: MEASURED on all {N_REP} repetitions (--full-sklearn)")
    else:
        print(f"   full-selection sklearn time: ESTIMATED from the measured {k}-repetition subset (× {N_REP}/{k}); "
              "pass --full-sklearn to measure it")

    (c_imp, c_call), (w_imp, w_call) = compile_times()
    print("\n0. numba ANLS kernel, first call in a fresh process:")
    print(f"   empty cache (compiles, once per installation): import {c_imp:5.2f} s + first call {c_call:6.2f} s")
    print(f"   warm cache  (loads the compiled kernel):        import {w_imp:5.2f} s + first call {w_call:6.2f} s")

    print(f"\n1. like-for-like: {k} repetitions × N = 1..{N_MUSCLE} × {RESTARTS} random starts "
          f"({k * N_MUSCLE * RESTARTS} fits per engine), best of {args.repeats if not args.full_sklearn else 1} runs")
    nmf_best(sub, 2, restarts=2, rng=0)  # warm-up (kernel load, threads)
    nmf_best(sub, 2, restarts=2, rng=0, engine="hals")
    t_sk, sse_sk, tn_sk = best_of(1 if args.full_sklearn else args.repeats, lambda: sklearn_loop(sub, ns, RESTARTS))
    t_an, sse_an, it_an, tn_an = best_of(args.repeats, lambda: ours_loop(sub, ns, RESTARTS, False, "anls"))
    t_ha, sse_ha, it_ha, tn_ha = ours_loop(sub, ns, RESTARTS, False, "hals")
    r2_sk = 1 - sse_sk / ss[:k]
    r2_an = 1 - sse_an / ss[:k]
    r2_ha = 1 - sse_ha / ss[:k]
    d_an, d_ha = r2_an - r2_sk, r2_ha - r2_sk
    print(f"   {'N':>3} {'r2 sklearn':>11} {'r2 anls':>11} {'anls−sk min':>12} {'iters':>6} {'t sk':>7} {'t anls':>7} "
          f"{'ratio':>6} | {'r2 hals':>11} {'hals−sk min':>12} {'iters':>6}")
    for i, n in enumerate(ns):
        print(f"   {n:>3} {r2_sk[:, i].mean():11.6f} {r2_an[:, i].mean():11.6f} {d_an[:, i].min():+12.2e} "
              f"{it_an[:, i].mean():6.0f} {tn_sk[i]:7.3f} {tn_an[i]:7.3f} {tn_sk[i] / tn_an[i]:5.0f}× | "
              f"{r2_ha[:, i].mean():11.6f} {d_ha[:, i].min():+12.2e} {it_ha[:, i].mean():6.0f}")
    t_sk12, t_an12 = tn_sk[:-1].sum(), tn_an[:-1].sum()
    print(f"   time sklearn loop:            {t_sk:8.2f} s   (N = 1..12: {t_sk12:.2f} s)")
    print(f"   time ours, anls (numba):      {t_an:8.2f} s   → {t_sk / t_an:5.1f}× faster "
          f"(N = 1..12: {t_an12:.2f} s, {t_sk12 / t_an12:.1f}×)")
    print(f"   time ours, hals (NumPy, 1 run): {t_ha:6.2f} s   → {t_sk / t_ha:5.1f}× faster")
    for name, d in (("anls", d_an), ("hals", d_ha)):
        print(f"   fit {name} − sklearn (r2, best start per repetition and N): mean {d.mean():+.2e}, "
              f"worst {d.min():+.2e}  → {'OK' if d.min() >= -1e-4 else 'WORSE THAN'} (goal ≥ −1e-4)")
    print(f"   final fits (mean r2 over the subset at N = 4 / 8 / 12): sklearn "
          f"{r2_sk[:, 3].mean():.6f} / {r2_sk[:, 7].mean():.6f} / {r2_sk[:, 11].mean():.6f}; anls "
          f"{r2_an[:, 3].mean():.6f} / {r2_an[:, 7].mean():.6f} / {r2_an[:, 11].mean():.6f}")

    print(f"\n2. full selection with our engine: {N_REP} repetitions × N = 1..{N_MUSCLE} × "
          f"({RESTARTS} random + 1 SVD start) + fit table + ANOVA/Tukey (goal < 5 s), best of {args.repeats}")

    def full(engine: str):
        t0 = time.perf_counter()
        fac = factorise_repetitions(list(X), N_MUSCLE, restarts=RESTARTS, svd_start=True, seed=0, tol=1e-6,
                                    max_iter=MAX_ITER, engine=engine)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sel = select_count(fac)
        return time.perf_counter() - t0, fac, sel

    t_full, fac, sel = best_of(args.repeats, lambda: full("anls"))
    print(f"   time ours (anls): {t_full:6.2f} s; chosen N = {sel.n}; mean r2 at N = 4, 8, 12: "
          + ", ".join(f"{fac.fits.loc[fac.fits.n == n, 'r2'].mean():.6f}" for n in (4, 8, 12))
          + f"; mean iterations of the kept fits {fac.fits.n_iter.mean():.0f}")
    est = t_sk * N_REP / k
    label = "measured" if args.full_sklearn else f"ESTIMATED = {t_sk:.2f} s × {N_REP}/{k} repetitions, 10 starts, no SVD start"
    print(f"   time sklearn loop: {est:.1f} s ({label})")
    print("\n   summary")
    print(f"   {'':36} {'sklearn loop':>14} {'ours (anls)':>12} {'ratio':>7}")
    print(f"   {'like-for-like subset, N = 1..13':36} {t_sk:12.2f} s {t_an:10.2f} s {t_sk / t_an:6.1f}×")
    print(f"   {'like-for-like subset, N = 1..12':36} {t_sk12:12.2f} s {t_an12:10.2f} s {t_sk12 / t_an12:6.1f}×")
    print(f"   {'full selection (goal < 5 s)':36} {est:12.1f} s {t_full:10.2f} s {est / t_full:6.1f}×"
          + ("" if args.full_sklearn else "   (sklearn estimated)"))
    print(f"   load average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
