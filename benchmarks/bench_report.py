"""CPU of the report's figures, and what the report adds to the whole chain (issue 25).

Baseline (``--baseline REV``, default ``8225671``: main before this change; or
``--baseline-root PATH``, a checkout to use as it is, e.g. ``/work/main``) and this code are
measured in the same run, interleaved (baseline, new, baseline, new …), each in a FRESH Python
process that imports sitstand from its checkout (``PYTHONPATH``), as ``sitstand`` would. The
baseline worktree is made as ``benchmarks/bench_chain.py`` makes it (under ``--cache``, kept).

Modes (``--mode``, default ``render``):

``render``  the figures of a finished dataset's report (the chain of the cached 2 × 150 s bench
            subject, made once under ``--cache``; or ``--dataset``) drawn in ONE process
            (``build_report(..., figure_workers=1)``): its CPU and wall time; then the CPU of a
            render worker's start-up (a pool of one ``figrender`` worker until it is ready: the
            interpreter, matplotlib, ``figdraw``). The two versions' figures are compared:
            PNG pixels (decoded) and SVG bytes, and the pages and ``summary.json`` with the
            PNGs' base64 left out.
``chain``   ``run_subject`` of the bench subject with ``report=False`` and ``report=True`` (fresh
            output folders), per version: the sum of the steps, the report's share (the sum
            with the report minus the sum without it) and the CPU of the process and its
            children (the render workers). ~4 chains of 15–20 s each per repeat.

Each line prints baseline, new and the ratio new / baseline, and the load average before and
after (other jobs on the machine make every time longer).

    /work/venv/bin/python benchmarks/bench_report.py --baseline-root /work/main
    /work/venv/bin/python benchmarks/bench_report.py --baseline-root /work/main --mode chain
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_chain  # noqa: E402 - the cached subject, the baseline worktree, the child's environment

_RENDER = textwrap.dedent(r"""
    import json, resource, sys, time
    from pathlib import Path

    def main():
        from sitstand_cli.report import build_report
        from sitstand_cli import figrender
        dataset, out = Path(sys.argv[1]), Path(sys.argv[2])
        c0, t0 = time.process_time(), time.perf_counter()
        res = build_report(dataset, out / "report.html", timestamp="2026-01-01T00:00:00Z", figure_workers=1)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        pool = figrender._new_pool(1)  # one worker, started; _ready is its no-op task
        pool.submit(figrender._ready).result()
        pool.shutdown(wait=True)
        child = resource.getrusage(resource.RUSAGE_CHILDREN)
        print("@@RESULT@@" + json.dumps({"cpu": cpu, "wall": wall, "figures": len(res.figures),
                                        "worker_start_cpu": child.ru_utime + child.ru_stime}))

    if __name__ == "__main__":
        main()
""")

_CHAIN = textwrap.dedent(r"""
    import json, resource, sys, time
    from pathlib import Path

    def main():
        from sitstand_cli.chain import ChainOptions, run_subject
        subject, out, report = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3] == "1"
        t0 = time.perf_counter()
        o = run_subject(subject, out, ChainOptions(report=report))
        wall = time.perf_counter() - t0
        me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        print("@@RESULT@@" + json.dumps({"ok": o.ok, "error": o.error, "steps": o.elapsed_s, "wall": wall,
                                        "cpu_self": me.ru_utime + me.ru_stime,
                                        "cpu_children": kids.ru_utime + kids.ru_stime}))

    if __name__ == "__main__":
        main()
""")


def _child(script: str, args: list[str], root: Path, cwd: Path) -> dict:
    """Run ``script`` (a ``__main__``-guarded program: the render workers are spawned) in a fresh
    interpreter importing sitstand from ``root``; its result."""
    path = cwd / "child.py"
    path.write_text(script)
    proc = subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True,
                          env=bench_chain.code_env(root), cwd=str(cwd))
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("@@RESULT@@")), None)
    if proc.returncode or line is None:
        sys.exit(f"child failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return json.loads(line[len("@@RESULT@@"):])


def _dataset(cache: Path, subject: Path) -> Path:
    """A finished dataset of the bench subject (the chain without the report, made once)."""
    out = cache / "report_dataset"
    ds = out / subject.name
    if not (out / "complete.json").is_file():
        print(f"making the dataset: the chain of {subject} → {ds} (once) …", flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            r = _child(_CHAIN, [str(subject), str(out), "0"], bench_chain.ROOT, Path(tmp))
        if not r["ok"]:
            sys.exit(f"the chain failed: {r['error']}")
        (out / "complete.json").write_text("{}")
    return ds


def _without_images(text: str) -> str:
    import re

    return re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "data:image/png;base64,…", text)


def _compare(base: Path, new: Path) -> str:
    """How the new report's files differ from the baseline's: PNG pixels, SVG bytes, page, summary."""
    import numpy as np
    from PIL import Image

    pixels = svg = 0
    names = sorted(p.name for p in (base / "figures").glob("*.png"))
    if names != sorted(p.name for p in (new / "figures").glob("*.png")):
        return "DIFFERENT figure names"
    size_b = size_n = 0
    for name in names:
        a, b = base / "figures" / name, new / "figures" / name
        size_b, size_n = size_b + a.stat().st_size, size_n + b.stat().st_size
        pixels += not np.array_equal(np.asarray(Image.open(a)), np.asarray(Image.open(b)))
        svg += a.with_suffix(".svg").read_bytes() != b.with_suffix(".svg").read_bytes()
    page = _without_images((base / "report.html").read_text()).replace(str(base), "") == \
        _without_images((new / "report.html").read_text()).replace(str(new), "")
    summ = json.loads((base / "summary.json").read_text())
    summ_n = json.loads((new / "summary.json").read_text())
    summ["report"].pop("dataset", None), summ_n["report"].pop("dataset", None)
    return (f"{len(names)} figures: PNG pixels differ in {pixels}, SVG bytes in {svg}; PNG bytes "
            f"{size_b} → {size_n} ({size_n / size_b - 1:+.1%}); page {'same' if page else 'DIFFERENT'} "
            f"(images aside), summary.json {'same' if summ == summ_n else 'DIFFERENT'}")


def _line(what: str, base: list[float], new: list[float]) -> str:
    b, n = min(base), min(new)
    runs = " / ".join(f"{x:.2f}" for x in base) + "  →  " + " / ".join(f"{x:.2f}" for x in new)
    return f"  {what:<34} {b:7.2f} s → {n:7.2f} s  ({n / b:5.2f}×; best of each; runs {runs})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mode", choices=("render", "chain"), default="render")
    ap.add_argument("--baseline", default="8225671", help="the baseline commit (a worktree under --cache)")
    ap.add_argument("--baseline-root", type=Path, help="a checkout used as the baseline as it is")
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("SITSTAND_BENCH_CACHE", bench_chain.DEFAULT_CACHE)))
    ap.add_argument("--dataset", type=Path, help="a finished dataset for --mode render (default: made under --cache)")
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    a.cache.mkdir(parents=True, exist_ok=True)
    base_root = a.baseline_root or bench_chain.baseline_checkout(a.cache, a.baseline)
    roots = {"baseline": base_root.resolve(), "new": bench_chain.ROOT}
    subject, _ = bench_chain.cached_subject(a.cache, 2, 150.0)
    print(f"baseline {roots['baseline']}, new {roots['new']}; load {bench_chain.load()}", flush=True)
    got: dict[str, list[dict]] = {"baseline": [], "new": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ds = (a.dataset or _dataset(a.cache, subject)) if a.mode == "render" else None
        for i in range(a.repeats):
            for version, root in roots.items():
                out = tmp / f"{version}{i}"
                out.mkdir()
                if a.mode == "render":
                    r = _child(_RENDER, [str(ds), str(out)], root, out)
                    r["out"] = out
                else:
                    r = {k: _child(_CHAIN, [str(subject), str(out / k), flag], root, out)
                         for k, flag in (("without", "0"), ("with", "1"))}
                    for k in r.values():
                        if not k["ok"]:
                            sys.exit(f"{version}: the chain failed: {k['error']}")
                got[version].append(r)
                print(f"  {version} run {i + 1} done; load {bench_chain.load()}", flush=True)
        b, n = got["baseline"], got["new"]
        if a.mode == "render":
            print(f"report of {ds} ({n[0]['figures']} files), every figure drawn in one process:")
            print(_line("report CPU", [r["cpu"] for r in b], [r["cpu"] for r in n]))
            print(_line("report wall", [r["wall"] for r in b], [r["wall"] for r in n]))
            print(_line("one render worker's start-up CPU", [r["worker_start_cpu"] for r in b],
                        [r["worker_start_cpu"] for r in n]))
            print("  files: " + _compare(b[0]["out"], n[0]["out"]))
        else:
            def total(r: dict, k: str) -> float:
                return sum(r[k]["steps"].values())

            print(f"chain of {subject} (sums of the steps):")
            print(_line("without the report", [total(r, "without") for r in b], [total(r, "without") for r in n]))
            print(_line("with the report", [total(r, "with") for r in b], [total(r, "with") for r in n]))
            print(_line("the report's share (with − without)", [total(r, "with") - total(r, "without") for r in b],
                        [total(r, "with") - total(r, "without") for r in n]))
            print(_line("report step", [r["with"]["steps"]["report"] for r in b],
                        [r["with"]["steps"]["report"] for r in n]))
            print(_line("CPU with the report (all processes)",
                        [r["with"]["cpu_self"] + r["with"]["cpu_children"] for r in b],
                        [r["with"]["cpu_self"] + r["with"]["cpu_children"] for r in n]))
            print(_line("CPU of the render workers", [r["with"]["cpu_children"] for r in b],
                        [r["with"]["cpu_children"] for r in n]))
            print(_line("CPU without the report", [r["without"]["cpu_self"] for r in b],
                        [r["without"]["cpu_self"] for r in n]))
    print(f"load {bench_chain.load()}")


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"({time.perf_counter() - t0:.0f} s)")
