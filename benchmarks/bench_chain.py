"""Speed of the whole chain (``sitstand run``): one subject, a re-run, and an 8-subject batch.

Goals (issue 8), on this machine (2 cores):

1. the whole chain for one subject of 2 × 150 s recordings (made by ``synth``) under 30 s —
   ``run_subject`` with the report and default parameters (5 NMF restarts + the SVD start, N = 1..13,
   per-repetition invdyn, both synergy sources, simulation, report);
2. eight such subjects with ``workers=2`` at least 1.6× faster than with ``workers=1``.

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

    /work/venv/bin/python benchmarks/bench_chain.py            # the issue's measurement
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


def child(mode: str, subjects: list[Path], out: Path, workers: int = 1) -> dict:
    """Run the chain in a fresh interpreter; its result plus the wall time of the process."""
    cmd = [sys.executable, "-c", _CHILD, mode, json.dumps([str(s) for s in subjects]), str(out), str(workers)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 × 20 s recordings, 3 subjects")
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("SITSTAND_BENCH_CACHE", DEFAULT_CACHE)),
                    help="folder for the generated subject and the outputs (env SITSTAND_BENCH_CACHE)")
    ap.add_argument("--subjects", type=int, default=None, help="subjects in the batch (default 8; quick 3)")
    ap.add_argument("--duration", type=float, default=None, help="recording length, s (default 150; quick 20)")
    ap.add_argument("--skip-batch", action="store_true", help="only the single subject and the re-run")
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

    runs = Path(tempfile.mkdtemp(prefix="chain_", dir=cache))
    try:
        # 1. one subject, fresh output folder
        print(f"\n1. one subject, whole chain with the report (fresh process, fresh output)   load {load()}")
        r = child("subject", [subject], runs / "single")
        o = r["outcomes"][0]
        for step, s in o["elapsed_s"].items():
            print(f"   {step:26s} {s:7.2f} s   {o['steps'][step]}")
        steps_total = sum(o["elapsed_s"].values())
        print(f"   {'sum of steps':26s} {steps_total:7.2f} s   (goal < 30 s: {'MET' if steps_total < 30 else 'NOT MET'})")
        print(f"   {'imports':26s} {r['import_s']:7.2f} s")
        print(f"   {'process wall time':26s} {r['wall_s']:7.2f} s   (interpreter start + imports + chain)")
        print(f"   {'CPU time':26s} {r['cpu_self_s'] + r['cpu_children_s']:7.2f} s   (the chain process "
              f"{r['cpu_self_s']:.1f} s, all its threads; its worker processes, e.g. the report's figures, "
              f"{r['cpu_children_s']:.1f} s): less noisy than the wall times when other jobs share the cores")
        rss = r["maxrss_self_kib"] * 1024
        print(f"   peak RSS of the chain process: {rss / 2**20:.0f} MiB "
              f"(goal < 1 GiB: {'MET' if rss < GIB else 'NOT MET'})")
        print(f"   results: {o['results']}")
        if o["warnings"]:
            print(f"   warnings: {len(o['warnings'])} (first: {o['warnings'][0][:120]})")

        # 2. re-run on unchanged inputs
        print(f"\n2. re-run on unchanged inputs   load {load()}")
        r2 = child("subject", [subject], runs / "single")
        o2 = r2["outcomes"][0]
        statuses = set(o2["steps"].values())
        print(f"   statuses: {sorted(statuses)}")
        print(f"   chain {r2['run_s']:.2f} s, process wall time {r2['wall_s']:.2f} s")

        if not args.skip_batch:
            subjects = copies(subject, cache / "data" / f"batch_{subject.parent.name}", n_subj)
            print(f"\n3. batch of {n_subj} subjects (copies of the same subject: identical data)")
            times = {}
            for w in (1, 2):
                print(f"   workers={w} …   load {load()}", flush=True)
                rb = child("batch", subjects, runs / f"batch_w{w}", workers=w)
                times[w] = rb["wall_s"]
                per = [sum(x["elapsed_s"].values()) for x in rb["outcomes"]]
                peak = max(rb["maxrss_self_kib"], rb["maxrss_children_kib"]) * 1024
                print(f"   workers={w}: {rb['wall_s']:7.1f} s wall ({rb['wall_s'] / n_subj:.1f} s/subject); "
                      f"per-subject chain {min(per):.1f}–{max(per):.1f} s; peak RSS of a process {peak / 2**20:.0f} MiB")
            ratio = times[1] / times[2]
            print(f"   speed-up workers=2 vs 1: {ratio:.2f}×   (goal ≥ 1.6×: {'MET' if ratio >= 1.6 else 'NOT MET'})")
            if args.thread_baseline:
                print(f"   one process, {os.cpu_count()} threads …   load {load()}", flush=True)
                rt = child("threads", subjects, runs / "batch_threads")
                print(f"   one process, threads: {rt['wall_s']:7.1f} s wall; workers=2 is {rt['wall_s'] / times[2]:.2f}× "
                      f"faster than that")
    finally:
        shutil.rmtree(runs, ignore_errors=True)
    print(f"\nload average at the end: {load()}")


if __name__ == "__main__":
    main()
