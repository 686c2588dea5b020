"""`sitstand group` benchmarks (issue 24; the numbers in docs/group.md).

  python benchmarks/bench_group.py acceptance --work /tmp/bg   # planted cohort 2 × 10 → chain → group
  python benchmarks/bench_group.py type1 --work /tmp/bg         # Type I error over null cohorts
  python benchmarks/bench_group.py speed --work /tmp/bg         # group over 100 datasets

*acceptance* writes the planted cohort (``synth --cohort planted``, 10 per group, 1 recording ×
2 repetitions), runs the chain on it (``run --no-report``; reused when already there), then
``group``, and checks: the planted scalar differences (momentum transfer, peak trunk flexion)
at Holm-corrected p < 0.05 in both tests; SPM on the trunk-flexion curve marks clusters inside
the interval where the true (noise-free, from truth.npz) group difference exceeds 2° (20 % of
the planted 10°) ± 5 % of the rise, and covers ≥ 80 % of it; the missing synergy is the one
cluster the planted subjects lack.

*type1* works at the level of the group statistics, not the chain (200 chain runs would take
hours on this machine): each null cohort draws 2 × 10 subjects from one model whose
between-subject variability is the real control group's of the acceptance run (scalars: normal
with each outcome's control mean and SD, and a skewed lognormal variant; curves: the control
group's mean curve plus Gaussian random fields with its pointwise SD and the smoothness spm1d
estimates from its residuals). The rate of p < α per test (scalars: Welch and Mann–Whitney,
every outcome, 10 000 cohorts; SPM: any cluster on a curve, 400 cohorts per curve) must lie in
0.03–0.07.

*speed* copies the acceptance run's 20 datasets into 25, 50 and 100 datasets (distinct names
and ids, groups alternating — copies, not 100 chain runs) and times ``group`` over each in a
fresh process, with its peak resident memory.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _planted(work: Path, workers: int) -> Path:
    from sitstand_cli.chain import ChainOptions, run_batch
    from sitstand_cli.synth import make_cohort

    coh, out = work / "cohort", work / "out"
    if not (coh / "cohort.json").is_file():
        t = time.perf_counter()
        make_cohort(coh, effect="planted", per_group=10, seed=1)
        print(f"synth --cohort planted: 20 subjects in {time.perf_counter() - t:.0f} s")
    t = time.perf_counter()
    opts = ChainOptions()
    opts.report = False
    folders = sorted(p for p in coh.iterdir() if (p / "subject.toml").is_file())
    outcomes = run_batch(folders, out, opts, workers=workers)
    bad = [o.subject for o in outcomes if not o.ok]
    print(f"chain over {len(folders)} subjects: {time.perf_counter() - t:.0f} s (failed: {bad or 'none'})")
    return out


def _true_trunk(coh: Path, name: str) -> np.ndarray:
    """A subject's true trunk flexion over the rise (101 points), mean over its repetitions."""
    npz = np.load(coh / name / "truth.npz")
    grid = npz["window_grid_s"]
    rows = []
    for rec in sorted({k.split("_phase_window_s")[0] for k in npz.files if k.endswith("_phase_window_s")}):
        ph, th = npz[f"{rec}_phase_window_s"], npz[f"{rec}_theta"]
        for r in range(len(ph)):
            trunk = 90.0 - np.degrees(th[r].sum(axis=1))
            rows.append(np.interp(np.linspace(ph[r, 0], ph[r, 3], 101), grid, trunk))
    return np.mean(rows, axis=0)


def acceptance(work: Path, workers: int) -> None:
    from sitstand_cli.group import run_group

    out = _planted(work, workers)
    t = time.perf_counter()
    res = run_group([out], out / "group")
    print(f"group: {len(res.cohort.subjects)} subjects in {time.perf_counter() - t:.1f} s; "
          f"{len(res.scalars)} scalar comparisons, {len(res.spm)} SPM curves")
    sc = res.scalars.set_index("outcome")
    ok = True
    for o in ("momentum_transfer_s", "trunk_flexion_peak_deg"):
        r = sc.loc[o]
        hit = r.p_t_holm < 0.05 and r.p_u_holm < 0.05
        ok &= hit
        print(f"  {o}: control {r.mean_a:.4g} ± {r.sd_a:.2g}, test {r.mean_b:.4g} ± {r.sd_b:.2g}; Welch p_Holm "
              f"{r.p_t_holm:.2g}, Mann–Whitney p_Holm {r.p_u_holm:.2g}, g {r.hedges_g:.2f} -> {'found' if hit else 'MISSED'}")
    others = res.scalars[(res.scalars["p_t_holm"] < 0.05) & ~res.scalars["outcome"].isin(
        ["momentum_transfer_s", "trunk_flexion_peak_deg"])]
    print(f"  other outcomes with Welch p_Holm < 0.05 (consequences of the planted motion): {', '.join(others['outcome'])}")
    coh = work / "cohort"
    subj = res.cohort.subjects
    truth = np.array([_true_trunk(coh, s) for s in subj["subject"]])
    g = subj["group"].to_numpy()
    diff = truth[g == "control"].mean(0) - truth[g == "test"].mean(0)
    inside = np.abs(diff) > 2.0
    x = np.linspace(0, 100, 101)
    lo, hi = x[inside].min(), x[inside].max()
    trunk = [r for r in res.spm if r.curve == "trunk_flexion_deg"][0]
    covered = np.zeros(101, bool)
    outside = []
    for c in trunk.clusters:
        covered |= (x >= c["start_pct"]) & (x <= c["end_pct"])
        if c["start_pct"] < lo - 5 or c["end_pct"] > hi + 5:
            outside.append(c)
    cover = covered[inside].mean()
    spm_ok = cover >= 0.8 and not outside
    ok &= spm_ok
    spans = ", ".join("%.0f–%.0f %% (p = %.2g)" % (c["start_pct"], c["end_pct"], c["p"]) for c in trunk.clusters)
    print(f"  SPM trunk flexion: true difference > 2° over {lo:.0f}–{hi:.0f} % (peak {np.abs(diff).max():.1f}°); "
          f"clusters {spans}; "
          f"cover {cover:.0%}, outside: {len(outside)} -> {'ok' if spm_ok else 'NOT OK'}")
    plan = json.loads((coh / "cohort.json").read_text())
    missing_truth = sorted(s["name"] for s in plan["subjects"] if s["n_synergies"] < 4)
    cl = res.clustering
    lacking = [sorted(c.missing) for c in cl.clusters if c.missing]
    syn_ok = lacking == [missing_truth]
    ok &= syn_ok
    print(f"  synergy clusters: k = {cl.k}; " + "; ".join(f"{c.index}: {len(c.members)} members, similarity "
                                                       f"{c.mean_similarity:.3f}" for c in cl.clusters))
    print(f"  planted missing synergy in {missing_truth}; clusters lacking members: {lacking} -> {'ok' if syn_ok else 'NOT OK'}")
    print("acceptance:", "PASS" if ok else "FAIL")


def type1(work: Path, n_cohorts: int, spm_cohorts: int, seed: int) -> None:
    import warnings

    import spm1d

    from sitstand_cli.group.spm import spm_two
    from sitstand_cli.group.stats import compare_two

    src = work / "out" / "group"
    subj = pd.read_parquet(src / "subjects.parquet")
    curves = pd.read_parquet(src / "curves.parquet")
    ctrl = subj[subj["group"] == "control"]
    outcomes = [o for o in pd.read_parquet(src / "statistics.parquet")["outcome"].unique()
                if ctrl[o].std() > 0]
    rng = np.random.default_rng(seed)
    n = 10
    # the same scipy tests compare_two runs (Welch's ttest_ind, two-sided mannwhitneyu), vectorised
    # over the cohorts (axis=1): checked equal to compare_two on the first cohort below
    from scipy import stats as st

    rej = {"welch": [], "mann_whitney": [], "welch_lognormal": [], "mann_whitney_lognormal": []}
    for o in outcomes:
        m, s = float(ctrl[o].mean()), float(ctrl[o].std())
        for kind, draw in (("", lambda: rng.normal(m, s, (n_cohorts, n))),
                           ("_lognormal", lambda: m + s * np.exp(rng.normal(0.0, 0.5, (n_cohorts, n))))):
            a, b = draw(), draw()
            pt = st.ttest_ind(a, b, axis=1, equal_var=False).pvalue
            pu = st.mannwhitneyu(a, b, axis=1, alternative="two-sided").pvalue
            if o == outcomes[0]:
                ref = compare_two(a[0], b[0])
                assert np.isclose(ref["p_t"], pt[0], rtol=1e-10) and np.isclose(ref["p_u"], pu[0], rtol=1e-10)
            rej["welch" + kind].append(pt < 0.05)
            rej["mann_whitney" + kind].append(pu < 0.05)
    print(f"Type I error, scalars: {n_cohorts} null cohorts × {len(outcomes)} outcomes (2 × {n} subjects, control "
          f"group's mean and SD of each outcome):")
    for k, v in rej.items():
        v = np.array(v)
        per = v.mean(axis=1)
        print(f"  {k}: {v.mean():.4f} over {v.size} tests (per outcome {per.min():.3f}–{per.max():.3f})")
    names = ["trunk_flexion_deg", "angle_knee_deg", "torque_knee_nm_per_kg"]
    keep = curves["subject"].isin(ctrl["subject"])
    for name in names:
        y = curves.loc[keep, name].to_numpy().reshape(-1, 101)
        resid = y - y.mean(0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fwhm = float(spm1d.stats.ttest(resid).fwhm)
        sd = resid.std(0, ddof=1)
        np.random.seed(int(rng.integers(2**31)))  # rft1d draws from numpy's global generator

        def field(k):  # spm1d's own smooth Gaussian fields (rft1d) of that FWHM, unit variance
            return spm1d.rft1d.randn1d(k, 101, fwhm)

        hits = 0
        t0 = time.perf_counter()
        for _ in range(spm_cohorts):
            a = y.mean(0) + sd * field(n)
            b = y.mean(0) + sd * field(n)
            hits += spm_two(a, b).significant
        print(f"Type I error, SPM (Welch two-sample, any cluster) {name}: {hits / spm_cohorts:.4f} ({hits} / "
              f"{spm_cohorts}); FWHM {fwhm:.1f} % of the rise; {1e3 * (time.perf_counter() - t0) / spm_cohorts:.0f} ms per test")


def _copy_datasets(src: Path, dst: Path, total: int) -> None:
    srcs = sorted(p for p in src.iterdir() if (p / "manifest.json").is_file())
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    for i in range(total):
        s = srcs[i % len(srcs)]
        d = dst / f"copy{i:03d}_{s.name}"
        shutil.copytree(s, d, ignore=shutil.ignore_patterns("recordings", "filtered", "report", ".sitstand.lock"))
        m = json.loads((d / "manifest.json").read_text())
        m["subject"]["id"] = d.name
        m["subject"]["group"] = ("a", "b")[i % 2]
        m["subject"]["age_y"] = 20 + i % 50
        (d / "manifest.json").write_text(json.dumps(m))


def speed(work: Path) -> None:
    src = work / "out"
    for total in (25, 50, 100):
        dst = work / f"copies{total}"
        _copy_datasets(src, dst, total)
        code = ("import resource, time, sys; sys.path.insert(0, %r); from sitstand_cli.group import run_group; "
                "t = time.perf_counter(); r = run_group([%r], %r); "
                "print(f'{time.perf_counter() - t:.2f} {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} "
                "{len(r.cohort.subjects)}')") % (str(ROOT), str(dst), str(work / f"group{total}"))
        p = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True, check=True)
        secs, mb, n = p.stdout.split()
        print(f"group over {n} datasets (copies of {len(list(src.iterdir())) - 1} real ones): {secs} s, "
              f"peak RSS {mb} MB")
    print(f"(load average {' '.join(f'{x:.1f}' for x in __import__('os').getloadavg())} on this 2-core machine)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("acceptance", "type1", "speed"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_group"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cohorts", type=int, default=10000, help="null cohorts for the scalar tests")
    ap.add_argument("--spm-cohorts", type=int, default=400, help="null cohorts for SPM (≈ 0.05–0.15 s a test)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    if a.what == "acceptance":
        acceptance(a.work, a.workers)
    elif a.what == "type1":
        type1(a.work, a.cohorts, a.spm_cohorts, a.seed)
    else:
        speed(a.work)


if __name__ == "__main__":
    main()
