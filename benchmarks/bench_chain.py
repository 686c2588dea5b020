"""Speed of the whole chain (``sitstand run``): one subject, a re-run, and an 8-subject batch.

Goals (issue 8), on this machine (2 cores):

1. the whole chain for one subject of 2 × 150 s recordings (made by ``synth``) under 30 s —
   ``run_subject`` with the report and default parameters (5 NMF restarts + the SVD start, N = 1..13,
   per-repetition invdyn, both synergy sources, simulation, report);
2. eight such subjects with ``workers=2`` at least 1.6× faster than with ``workers=1``.

Issue 25's goals, printed as MET / NOT MET: the whole chain < 10 s and ≤ 0.35 × the baseline's
(below), peak RSS < 700 MiB, ``workers=2`` ≥ 1.8× ``workers=1``, a Dask LocalCluster of 2
workers within 10 % of ``workers=2`` (``--dask``).

``workers`` is the number of cores a run may use (``sitstand_cli.chain.plan_workers``): with
``workers=1`` one subject at a time on one thread, with ``workers=2`` two single-threaded
subject processes; the single subject (1.) runs with the default, all cores, as two threads
inside the subject (numba ``prange`` in the NMF). For comparison the batch is also run in one
process with both cores as threads (``--thread-baseline``), the previous meaning of
``workers=1``.

Data: ONE synthetic subject (seed 1) of 2 recordings × 150 s with as many repetitions as fit
in 150 s (``_min_duration_s(n) ≤ 150``: 23 per recording). Generating it takes a few minutes,
so it is cached under ``--cache`` (or ``$SITSTAND_BENCH_CACHE``; default
``benchmarks/_out/``, gitignored) and reused. The batch uses 8 COPIES of that subject folder
(identical data under different names: fine for timing — every subject does the same work —
but not a test of data-dependent cost variation).

Each measurement runs in a FRESH Python process (``subprocess``), as ``sitstand run`` would:
its time includes the imports and loading the numba cache (compiled once per installation,
``cache=True``: ``sitstand_cli/__pycache__/*.nbi``), and its peak memory is that process's
(``resource.getrusage(RUSAGE_SELF)`` inside it; for a pool, ``RUSAGE_CHILDREN`` covers the
largest worker).

1. single subject, fresh output folder: per-step times (``SubjectOutcome.elapsed_s``), their
   sum, the process wall time (with start-up), and the peak RSS;
2. a re-run on the unchanged inputs (every step "up to date");
3. the batch of 8 with workers = 1 and workers = 2 (fresh output folders each) and the ratio.

The load average (``os.getloadavg()``) is printed before and after: other jobs on the machine
make the times longer and the ratio smaller.

Baseline (issue 25): with ``--baseline REV`` (default ``67c8b7d``, the commit before issue 25)
the single-subject run (1.) and the re-run (2.) are measured for that commit too, in the same
run, interleaved (baseline, new, baseline, new), and each step is printed with both times and
the ratio new / baseline. The baseline is a git worktree of REV under ``--cache``
(``baseline-REV``, made once with ``git worktree add --detach``, kept: its numba cache is then
warm like an installed package's); its processes import it through ``PYTHONPATH``. Before
timing, each version's numba kernels are loaded once by an untimed warm-up process (the chain on
a 2 × 20 s subject), so neither side pays a compile. ``--no-baseline`` measures the new code only.
With ``--dask`` the batch is also run on a Dask ``LocalCluster`` of 2 single-threaded workers
(its time counted from the cluster's start, against the ``workers=2`` process's wall time);
``--batch-repeats N`` runs the ``workers=2`` and Dask batches N times, interleaved, and compares
the fastest of each; ``--no-workers1`` skips the (long) ``workers=1`` batch. Each batch prints its
steps' mean times over the subjects, to compare where the time goes.

    /work/venv/bin/python benchmarks/bench_chain.py            # the issue's measurement
    /work/venv/bin/python benchmarks/bench_chain.py --skip-batch   # baseline vs new, one subject
    /work/venv/bin/python benchmarks/bench_chain.py --quick    # smoke run (2 × 20 s, 3 subjects)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_CACHE = HERE / "_out"
GIB = 1024 ** 3

# Runs inside a fresh interpreter: argv = mode, subject(s) json, out dir, workers.
_CHILD = textwrap.dedent(r"""
    import json, os, resource, sys, time
    t_start = time.perf_counter()
    from pathlib import Path
    from dataclasses import asdict
    from sitstand_cli.chain import ChainOptions, run_batch, run_subject
    t_import = time.perf_counter() - t_start
    mode, subjects, out, workers = sys.argv[1], json.loads(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4])
    res = {"import_s": t_import}
    t0 = time.perf_counter()
    if mode == "subject":
        o = run_subject(Path(subjects[0]), out, ChainOptions(report=True))
        res["outcomes"] = [asdict(o)]
    elif mode == "threads":  # one subject after the other in this process, all cores as threads
        from sitstand_cli.chain import _threads
        with _threads(os.cpu_count()):
            res["outcomes"] = [asdict(run_subject(Path(s), out, ChainOptions(report=True))) for s in subjects]
    elif mode == "dask":  # a LocalCluster of `workers` single-threaded worker processes
        from distributed import Client, LocalCluster
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            t0 = time.perf_counter()
            os_ = run_batch([Path(s) for s in subjects], out, ChainOptions(report=True), scheduler=client)
        res["outcomes"] = [asdict(o) for o in os_]
    else:
        os_ = run_batch([Path(s) for s in subjects], out, ChainOptions(report=True), workers=workers)
        res["outcomes"] = [asdict(o) for o in os_]
    res["run_s"] = time.perf_counter() - t0
    res["maxrss_self_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    res["maxrss_children_kib"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    res["cpu_self_s"] = sum(resource.getrusage(resource.RUSAGE_SELF)[:2])
    res["cpu_children_s"] = sum(resource.getrusage(resource.RUSAGE_CHILDREN)[:2])
    print("@@RESULT@@" + json.dumps(res, default=str))
""")


def repetitions_for(duration_s: float) -> int:
    """The most repetitions :func:`make_subject` accepts in ``duration_s``."""
    from sitstand_cli.synth import _min_duration_s

    n = 1
    while _min_duration_s(n + 1) <= duration_s:
        n += 1
    return n


def cached_subject(cache: Path, recordings: int, duration_s: float, seed: int = 1) -> tuple[Path, float | None]:
    """The cached synthetic subject folder (generated when absent); and the generation time."""
    from sitstand_cli.synth import make_subject

    reps = repetitions_for(duration_s)
    folder = cache / "data" / f"synth_{recordings}x{duration_s:g}s_{reps}reps_seed{seed}"
    subject = folder / "subject"
    done = folder / "complete.json"
    if done.is_file():
        return subject, None
    shutil.rmtree(folder, ignore_errors=True)
    print(f"generating the subject: {recordings} recordings × {duration_s:g} s, {reps} repetitions each "
          f"(seed {seed}) → {subject} … (a few minutes, cached afterwards)", flush=True)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(subject, seed=seed, subject_id="bench01", recordings=recordings, repetitions=reps,
                     duration_s=duration_s)
    gen = time.perf_counter() - t0
    done.write_text(json.dumps({"recordings": recordings, "duration_s": duration_s, "repetitions": reps,
                                "seed": seed, "generation_s": gen}))
    return subject, gen


def copies(subject: Path, root: Path, n: int) -> list[Path]:
    """``n`` copies of the subject folder under ``root`` (subj01…): identical data, distinct names."""
    root.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        d = root / f"subj{i + 1:02d}"
        if not d.exists():
            shutil.copytree(subject, d)
        out.append(d)
    return out


ROOT = HERE.parent
PLUGINS = ("sitstand-c3d", "sitstand-csv", "sitstand-opensim")


def code_env(root: Path) -> dict[str, str]:
    """The environment of a chain process that imports sitstand from ``root`` (a checkout)."""
    paths = [str(root)] + [str(root / "plugins" / p) for p in PLUGINS if (root / "plugins" / p).is_dir()]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}


def baseline_checkout(cache: Path, rev: str) -> Path:
    """A git worktree of ``rev`` under ``cache`` (made once, reused: its numba cache stays warm)."""
    where = cache / f"baseline-{rev}"
    if not (where / "sitstand_cli" / "__init__.py").is_file():
        shutil.rmtree(where, ignore_errors=True)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), rev], check=True,
                       capture_output=True, text=True)
    return where


def child(mode: str, subjects: list[Path], out: Path, workers: int = 1, root: Path = ROOT) -> dict:
    """Run the chain in a fresh interpreter importing sitstand from ``root``; its result plus the
    wall time of the process."""
    cmd = [sys.executable, "-c", _CHILD, mode, json.dumps([str(s) for s in subjects]), str(out), str(workers)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=code_env(root), cwd=str(out.parent))
    wall = time.perf_counter() - t0
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("@@RESULT@@")), None)
    if proc.returncode or line is None:
        sys.exit(f"chain process failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    res = json.loads(line[len("@@RESULT@@"):])
    res["wall_s"] = wall
    for o in res["outcomes"]:
        if not o["ok"]:
            sys.exit(f"subject {o['subject']} failed: {o['error']}")
    return res


def load() -> str:
    return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def _one(r: dict) -> dict:
    """The numbers of a single-subject run: per-step times, their sum, wall, CPU, peak RSS."""
    o = r["outcomes"][0]
    return {"steps": dict(o["elapsed_s"]), "status": dict(o["steps"]), "sum": sum(o["elapsed_s"].values()),
            "import": r["import_s"], "wall": r["wall_s"], "cpu": r["cpu_self_s"] + r["cpu_children_s"],
            "cpu_children": r["cpu_children_s"], "rss_mib": r["maxrss_self_kib"] / 1024, "results": o["results"],
            "warnings": o["warnings"]}


def _sec(t: float | None) -> str:
    return f"{t:8.2f}s" if t is not None else "        —"


def _ratio(new: float, base: float | None) -> str:
    return f"{new / base:6.2f}" if base else "      "


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 × 20 s recordings, 3 subjects")
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("SITSTAND_BENCH_CACHE", DEFAULT_CACHE)),
                    help="folder for the generated subject and the outputs (env SITSTAND_BENCH_CACHE)")
    ap.add_argument("--subjects", type=int, default=None, help="subjects in the batch (default 8; quick 3)")
    ap.add_argument("--duration", type=float, default=None, help="recording length, s (default 150; quick 20)")
    ap.add_argument("--skip-batch", action="store_true", help="only the single subject and the re-run")
    ap.add_argument("--baseline", default="67c8b7d", metavar="REV",
                    help="git revision measured as the baseline in the same run (default 67c8b7d, before issue 25)")
    ap.add_argument("--baseline-dir", type=Path, default=None,
                    help="an existing checkout of the baseline to use instead (e.g. /tmp/base67)")
    ap.add_argument("--no-baseline", action="store_true", help="measure the new code only")
    ap.add_argument("--repeats", type=int, default=1,
                    help="single-subject runs per version, interleaved; the fastest (sum of steps) is kept")
    ap.add_argument("--dask", action="store_true", help="also run the batch on a Dask LocalCluster of 2 workers")
    ap.add_argument("--no-workers1", action="store_true",
                    help="skip the workers=1 batch (e.g. to compare only workers=2 with --dask)")
    ap.add_argument("--batch-repeats", type=int, default=1,
                    help="runs of the workers=2 (and --dask) batch, interleaved; the fastest of each is compared")
    ap.add_argument("--thread-baseline", action="store_true",
                    help="also run the batch in one process with all cores as threads (the old workers=1)")
    args = ap.parse_args()
    duration = args.duration or (20.0 if args.quick else 150.0)
    n_subj = args.subjects or (3 if args.quick else 8)
    cache = args.cache.resolve()

    print(f"cpus: {os.cpu_count()}   load average (1/5/15 min) at start: {load()}")
    subject, gen = cached_subject(cache, 2, duration)
    reps = repetitions_for(duration)
    print(f"subject: 2 recordings × {duration:g} s, {reps} repetitions each ({2 * reps} in all): {subject}"
          + (f"  [generated in {gen:.0f} s]" if gen is not None else "  [cached]"))
    versions = {"new": ROOT}
    if not args.no_baseline:
        where = args.baseline_dir.resolve() if args.baseline_dir else baseline_checkout(cache, args.baseline)
        versions = {"baseline": where, "new": ROOT}
        print(f"baseline: {args.baseline} in {versions['baseline']}; new: {ROOT}")

    runs = Path(tempfile.mkdtemp(prefix="chain_", dir=cache))
    try:
        warm, _ = cached_subject(cache, 2, 20.0)
        for name, root in versions.items():  # untimed: loads (or compiles) each version's numba kernels
            print(f"   warm-up of {name} (chain on the 2 × 20 s subject, untimed) …   load {load()}", flush=True)
            child("subject", [warm], runs / f"warm_{name}", root=root)

        # 1. one subject, fresh output folder, each version (interleaved)
        print(f"\n1. one subject, whole chain with the report (fresh process, fresh output)   load {load()}")
        one: dict[str, dict] = {}
        for rep in range(args.repeats):
            for name, root in versions.items():
                r = _one(child("subject", [subject], runs / f"single_{name}_{rep}", root=root))
                if name not in one or r["sum"] < one[name]["sum"]:
                    one[name] = r
                print(f"   {name} run {rep + 1}: sum of steps {r['sum']:.2f} s   load {load()}", flush=True)
        base, new = one.get("baseline"), one["new"]
        print(f"   {'step':26s} {'baseline':>9s} {'new':>9s} {'new/base':>8s}")
        for step, t in new["steps"].items():
            b = base["steps"].get(step) if base else None
            print(f"   {step:26s} {_sec(b)} {t:8.2f}s  {_ratio(t, b)}   {new['status'][step]}")
        for label, key in (("sum of steps", "sum"), ("imports", "import"), ("process wall time", "wall"),
                           ("CPU time", "cpu")):
            b = base[key] if base else None
            print(f"   {label:26s} {_sec(b)} {new[key]:8.2f}s  {_ratio(new[key], b)}")
        b = base["rss_mib"] if base else None
        print(f"   {'peak RSS (MiB)':26s} {f'{b:8.0f}' if b is not None else '       —'}  {new['rss_mib']:8.0f}   "
              f"  (goal < 700 MiB: {'MET' if new['rss_mib'] < 700 else 'NOT MET'})")
        print(f"   goal: sum of steps < 10 s: {'MET' if new['sum'] < 10 else 'NOT MET'}"
              + (f"; ratio ≤ 0.35: {'MET' if new['sum'] / base['sum'] <= 0.35 else 'NOT MET'}" if base else ""))
        print(f"   (wall and CPU include the process start; CPU includes the report's figure workers: "
              f"new {new['cpu_children']:.1f} s)")
        for name, r in one.items():
            print(f"   results ({name}): {r['results']}")
        if new["warnings"]:
            print(f"   warnings (new): {len(new['warnings'])} (first: {new['warnings'][0][:120]})")

        # 2. re-run on unchanged inputs
        print(f"\n2. re-run on unchanged inputs   load {load()}")
        for name, root in versions.items():
            r2 = child("subject", [subject], runs / f"single_{name}_0", root=root)
            statuses = set(r2["outcomes"][0]["steps"].values())
            print(f"   {name}: statuses {sorted(statuses)}; chain {r2['run_s']:.2f} s, process wall time "
                  f"{r2['wall_s']:.2f} s")

        if not args.skip_batch:
            subjects = copies(subject, cache / "data" / f"batch_{subject.parent.name}", n_subj)
            print(f"\n3. batch of {n_subj} subjects, new code (copies of the same subject: identical data)")
            times: dict[str, list[float]] = {}
            kinds = ([] if args.no_workers1 else ["workers=1"]) + ["workers=2"] + (["dask"] if args.dask else [])
            for rep in range(args.batch_repeats):  # the batches interleaved: workers=2, dask, workers=2, dask …
                for kind in kinds:
                    if kind == "workers=1" and rep:  # the long one runs once
                        continue
                    print(f"   {kind} …   load {load()}", flush=True)
                    if kind == "dask":
                        rb = child("dask", subjects, runs / f"batch_dask_{rep}", workers=2)
                        t = rb["run_s"]  # after the cluster started
                    else:
                        w = int(kind.split("=")[1])
                        rb = child("batch", subjects, runs / f"batch_w{w}_{rep}", workers=w)
                        t = rb["wall_s"]
                    times.setdefault(kind, []).append(t)
                    per = [sum(x["elapsed_s"].values()) for x in rb["outcomes"]]
                    peak = max(rb["maxrss_self_kib"], rb["maxrss_children_kib"]) * 1024
                    what = "after the cluster started until the last subject" if kind == "dask" else "wall"
                    print(f"   {kind}: {t:7.1f} s {what} ({t / n_subj:.1f} s/subject); per-subject chain "
                          f"{min(per):.1f}–{max(per):.1f} s; CPU {rb['cpu_self_s'] + rb['cpu_children_s']:.0f} s; "
                          f"peak RSS of a process {peak / 2**20:.0f} MiB   "
                          f"load {load()}", flush=True)
                    print("      mean step times: " + ", ".join(
                        f"{step} {sum(x['elapsed_s'].get(step, 0.0) for x in rb['outcomes']) / n_subj:.2f}"
                        for step in rb["outcomes"][0]["elapsed_s"]), flush=True)
            best = {k: min(v) for k, v in times.items()}
            if "workers=1" in best:
                ratio = best["workers=1"] / best["workers=2"]
                print(f"   speed-up workers=2 vs 1: {ratio:.2f}×   (goal ≥ 1.8×: {'MET' if ratio >= 1.8 else 'NOT MET'})")
            if "dask" in best:
                rels = [d / w for d, w in zip(times["dask"], times["workers=2"])]
                rel = best["dask"] / best["workers=2"]
                print(f"   dask / workers=2: {rel:.2f}× (fastest of each; pairwise "
                      f"{', '.join(f'{r:.2f}' for r in rels)})   (goal ≤ 1.10: {'MET' if rel <= 1.10 else 'NOT MET'})")
            if args.thread_baseline:
                print(f"   one process, {os.cpu_count()} threads …   load {load()}", flush=True)
                rt = child("threads", subjects, runs / "batch_threads")
                print(f"   one process, threads: {rt['wall_s']:7.1f} s wall; workers=2 is "
                      f"{rt['wall_s'] / best['workers=2']:.2f}× faster than that")
    finally:
        shutil.rmtree(runs, ignore_errors=True)
    print(f"\nload average at the end: {load()}")


if __name__ == "__main__":
    main()
