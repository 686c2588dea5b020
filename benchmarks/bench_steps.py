"""The chain's first four steps (ingest, filter, segment-phases, invdyn), baseline against this
checkout in the same run, per step, and their outputs compared (issue 25).

Each round runs the four steps, with the chain's parameters (``ChainOptions().step_params()``),
once in a fresh interpreter importing the baseline (a git worktree of REV, made once under
``--cache`` as ``benchmarks/bench_chain.py`` makes it) and once importing this checkout,
alternating which goes first; the best time of each step over the rounds is reported with the
ratio new / baseline and the load average. Then every Parquet table the two wrote is compared
column by column (``identical``: the same values bit for bit, NaN where NaN; else the largest
absolute difference) and so are the step entries of the two manifests (parameters, summaries,
warnings; the outputs' sha256 too, which are equal when the files are byte for byte; invdyn's
differ: its outputs' metadata name the package's default muscle file by its path, which is the
checkout's).

Run (≈ 1 min with the default 2 rounds on the 2 × 150 s subject)::

    python benchmarks/bench_steps.py --baseline 8225671 --cache /tmp/h17cache
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_chain import ROOT, baseline_checkout, cached_subject, code_env, load  # noqa: E402

STEPS = ("ingest", "filter", "segment-phases", "invdyn")

_CHILD = r"""
import json, sys, time, warnings
from pathlib import Path
warnings.simplefilter("ignore")
from sitstand_cli import steps
from sitstand_cli.chain import ChainOptions
subject, out = Path(sys.argv[1]), Path(sys.argv[2])
params = ChainOptions().step_params()
specs = {s.name: s for s in steps.STEPS}
times = {}
for name in json.loads(sys.argv[3]):
    spec = specs[name]
    t0, c0 = time.perf_counter(), time.process_time()
    if name == "ingest":
        spec.run(subject, out, force=True)
    elif spec.params is None:
        spec.run(out, force=True)
    else:
        spec.run(out, params[name], force=True)
    times[name] = time.perf_counter() - t0
    times[name + " cpu"] = time.process_time() - c0
import sitstand_cli
print("@@RESULT@@" + json.dumps({"times": times, "code": str(Path(sitstand_cli.__file__).parent.parent)}))
"""


def run(root: Path, subject: Path, out: Path) -> dict[str, float]:
    shutil.rmtree(out, ignore_errors=True)
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(subject), str(out), json.dumps(STEPS)],
                          capture_output=True, text=True, env=code_env(root),
                          cwd=str(out.parent))  # not a checkout: `-c` puts the cwd first on sys.path
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("@@RESULT@@")), None)
    if proc.returncode or line is None:
        sys.exit(f"steps failed ({root}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    res = json.loads(line[len("@@RESULT@@"):])
    if Path(res["code"]).resolve() != root.resolve():
        sys.exit(f"the steps imported sitstand from {res['code']}, not {root}")
    return res["times"]


def compare_tables(base: Path, new: Path, roots: tuple[Path, Path] | None = None) -> list[str]:
    """One line per Parquet table: identical bytes, identical values, or the largest difference.
    ``roots``: the two checkouts, whose paths the metadata may hold (invdyn's muscle file is the
    package's own, named by its path): metadata equal once they are replaced is said so."""
    import pyarrow.parquet as pq

    lines = []
    for path in sorted(base.rglob("*.parquet")):
        rel = path.relative_to(base)
        other = new / rel
        if not other.is_file():
            lines.append(f"{rel}: MISSING in the new dataset")
            continue
        if path.read_bytes() == other.read_bytes():
            lines.append(f"{rel}: byte-identical")
            continue
        a, b = pq.read_table(path), pq.read_table(other)
        if a.column_names != b.column_names:
            lines.append(f"{rel}: DIFFERENT columns")
            continue
        worst, where, same = 0.0, "", True
        for name in a.column_names:
            x, y = a.column(name).to_numpy(zero_copy_only=False), b.column(name).to_numpy(zero_copy_only=False)
            if x.dtype.kind in "fc":
                eq = np.array_equal(x, y, equal_nan=True)
                if not eq:
                    same = False
                    d = float(np.nanmax(np.abs(x - y))) if x.shape == y.shape else np.inf
                    if d > worst:
                        worst, where = d, name
            elif not np.array_equal(x, y):
                same, worst, where = False, np.inf, name
        ma, mb = (dict(t.schema.metadata or {}) for t in (a, b))
        if ma == mb:
            meta = ""
        elif roots is not None and ({k: v.replace(str(roots[0]).encode(), b"<code>") for k, v in ma.items()}
                                    == {k: v.replace(str(roots[1]).encode(), b"<code>") for k, v in mb.items()}):
            meta = ", metadata equal but for the checkout's path"
        else:
            meta = ", metadata differs"
        lines.append(f"{rel}: " + ("identical values" if same else f"max |diff| {worst:.3g} (column {where})") + meta)
    return lines


def compare_manifests(base: Path, new: Path) -> list[str]:
    a = json.loads((base / "manifest.json").read_text())
    b = json.loads((new / "manifest.json").read_text())
    lines = []
    for ea, eb in zip(a["steps"], b["steps"]):
        diffs = [k for k in ("step", "parameters", "inputs", "outputs", "warnings", "summary") if ea.get(k) != eb.get(k)]
        lines.append(f"manifest {ea['step']}: " + ("equal (hashes included)" if not diffs else f"differs in {diffs}"))
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", default="8225671", help="git revision of the baseline")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "sitstand-bench")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    subject, _ = cached_subject(args.cache, 2, 150.0)
    base_root = baseline_checkout(args.cache, args.baseline)
    work = Path(tempfile.mkdtemp(prefix="bench-steps-"))
    best: dict[str, dict[str, float]] = {"baseline": {}, "new": {}}
    loads = [load()]
    try:
        for k in range(args.rounds):
            order = [("baseline", base_root), ("new", ROOT)]
            for label, root in (order if k % 2 == 0 else order[::-1]):
                times = run(root, subject, work / label)
                for step, t in times.items():
                    best[label][step] = min(best[label].get(step, np.inf), t)
            loads.append(load())
        print(f"subject {subject} ; baseline {args.baseline} ({base_root}) ; best of {args.rounds} rounds")
        print(f"load average (1, 5, 15 min) per round: {' | '.join(loads)}")
        print(f"{'step':16s} {'baseline s':>10s} {'new s':>8s} {'ratio':>6s}   {'CPU: baseline s':>15s} {'new s':>6s} {'ratio':>6s}")
        for step in (*STEPS, "total"):
            b, n = ([sum(best[w][s + suffix] for s in STEPS) if step == "total" else best[w][step + suffix]
                     for w in ("baseline", "new")] for suffix in ("", " cpu"))
            print(f"{step:16s} {b[0]:10.3f} {b[1]:8.3f} {b[1] / b[0]:6.3f}   {n[0]:15.3f} {n[1]:6.3f} {n[1] / n[0]:6.3f}")
        for line in (compare_tables(work / "baseline", work / "new", (base_root, ROOT))
                     + compare_manifests(work / "baseline", work / "new")):
            print(line)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    main()
