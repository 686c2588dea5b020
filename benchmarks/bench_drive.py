"""The simulation drive's fit (`analysis._drive_count`: the strength-weighted synergies of the
repetitions' average, their weights and trapezoids fitted together, the drive's N): a baseline
checkout vs this one, in one run, interleaved (docs/synergies.md, *The drive's trapezoids*).

    python benchmarks/bench_drive.py DATASET [DATASET ...] --baseline-root /tmp/main_wt [--repeats 2]

Each DATASET is a chain's dataset after invdyn (e.g. ``sitstand run sample_data --out OUT`` →
OUT/synth01). Its inputs of ``_drive_count`` are captured once with this checkout's
``extract-synergies --source invdyn --weighting strength``, run in a temporary copy (the dataset
is not written), and cached in ``--cache`` (default: a temporary folder). The baseline's code is
any checkout of the project (``git worktree add --detach /tmp/main_wt main``); each version runs
in its own child process (its own imports), rounds alternate old/new, and the times printed are
the medians of the rounds for ``_drive_count`` alone (imports and the numba load not counted: each
child runs one untimed warm-up on the first dataset). Printed per dataset: old and new seconds, the
ratio, the drive's N of each, and the largest differences of the trapezoids' breakpoints (s),
heights and W′ (relative to the largest entry), with the machine's load average.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def _paths(root: Path) -> str:
    plugins = [root / "plugins" / p for p in ("sitstand-c3d", "sitstand-csv", "sitstand-opensim")]
    return os.pathsep.join(str(p) for p in [root, *plugins])


def interleaved(script: str, captures: list[str], roots: dict[str, Path], repeats: int) -> dict[str, list[dict]]:
    """``script --child CAPTURES`` under each checkout of ``roots`` (its own process and imports),
    ``repeats`` rounds with the order alternating; each child prints one JSON line per capture
    (its ``"capture"`` key). Returns, per name of ``roots``, the rounds as {capture: record}."""
    names = list(roots)
    runs: dict[str, list[dict]] = {name: [] for name in names}
    for r in range(repeats):
        for name in (names if r % 2 == 0 else names[::-1]):
            env = dict(os.environ, PYTHONPATH=_paths(roots[name]))
            out = subprocess.run([sys.executable, script, "--child", *captures], env=env, check=True,
                                 capture_output=True, text=True, cwd=roots[name]).stdout
            runs[name].append({j["capture"]: j for j in map(json.loads, out.splitlines())})
    return runs


def run_benchmark(doc: str, script: str, capture, child, repeats: int, prefix: str):
    """The command line both benchmarks share: ``DATASETS --baseline-root ROOT [--repeats N]
    [--cache DIR]`` captures each dataset's inputs with ``capture(dataset, cache)`` and runs
    ``script``'s children (:func:`interleaved`); ``--child`` (the run inside a checkout) calls
    ``child(captures)``. Returns (the arguments, the captures, the checkouts), or None after a child."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("datasets", nargs="*", type=Path)
    ap.add_argument("--baseline-root", type=Path, help="checkout of the baseline's code")
    ap.add_argument("--repeats", type=int, default=repeats)
    ap.add_argument("--cache", type=Path, default=None, help="folder for the captured inputs (kept)")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return None
    if not args.datasets or args.baseline_root is None:
        ap.error("give one or more datasets and --baseline-root")
    cache = args.cache or Path(tempfile.mkdtemp(prefix=prefix))
    cache.mkdir(parents=True, exist_ok=True)
    caps = [str(capture(d, cache)) for d in args.datasets]
    roots = {"old": args.baseline_root.resolve(), "new": HERE}
    return args, caps, roots


def capture(dataset: Path, cache: Path) -> Path:
    """The arguments of ``_drive_count`` for ``dataset``'s strength-weighted invdyn synergies."""
    key = hashlib.sha1(str(dataset.resolve()).encode()).hexdigest()[:12]
    out = cache / f"{dataset.name}-{key}.pkl"
    if out.exists():
        return out
    import sitstand_cli.synergies.analysis as an
    from sitstand_cli.steps.synergies import SynergyParams, run_extract_synergies

    rec: dict = {}
    orig = an._drive_count

    def spy(M, n, n_max, measure, threshold, weights, *, time=None, **options):
        rec.update(M=M, n=n, n_max=n_max, measure=measure, threshold=threshold, weights=weights, time=time,
                   options=options)
        return orig(M, n, n_max, measure, threshold, weights, time=time, **options)

    an._drive_count = spy
    try:
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / dataset.name
            shutil.copytree(dataset, copy, symlinks=True)
            run_extract_synergies(copy, SynergyParams(source="invdyn", weighting="strength"), force=True)
    finally:
        an._drive_count = orig
    if not rec:
        raise SystemExit(f"{dataset}: its invdyn synergies have no drive (no repetitions' average)")
    out.write_bytes(pickle.dumps(rec))
    return out


def child(captures: list[str]) -> None:
    """In a child process: time ``_drive_count`` on each capture, print one JSON line per capture."""
    import numpy as np

    import sitstand_cli.synergies.analysis as an

    recs = [pickle.loads(Path(c).read_bytes()) for c in captures]

    def run(rec):
        return an._drive_count(rec["M"], rec["n"], rec["n_max"], rec["measure"], rec["threshold"], rec["weights"],
                               time=rec["time"], **rec["options"])

    run(recs[0])  # warm-up: the numba kernels' load, first calls
    for c, rec in zip(captures, recs):
        t0 = time.perf_counter()
        d = run(rec)
        sec = time.perf_counter() - t0
        tr = d.trapezoids
        print(json.dumps({"capture": c, "seconds": sec, "n": int(d.W.shape[1]), "W": np.asarray(d.W).tolist(),
                          "breaks": np.column_stack([tr.onset, tr.plateau_start, tr.plateau_end, tr.offset]).tolist(),
                          "height": np.asarray(tr.height).tolist()}))


def main() -> None:
    given = run_benchmark(__doc__, __file__, capture, child, 2, "bench_drive_")
    if given is None:
        return
    args, caps, roots = given
    import numpy as np

    runs = interleaved(__file__, caps, roots, args.repeats)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; {args.repeats} rounds, medians")
    print(f"{'dataset':<28} {'old s':>7} {'new s':>7} {'ratio':>6} {'N old/new':>9} {'Δbreak s':>9} {'Δheight':>9} {'ΔW′ rel':>9}")
    for d, c in zip(args.datasets, caps):
        old, new = (np.median([run[c]["seconds"] for run in runs[k]]) for k in ("old", "new"))
        o, n = runs["old"][0][c], runs["new"][0][c]
        same = o["n"] == n["n"]
        db = np.abs(np.subtract(o["breaks"], n["breaks"])).max() if same else np.nan
        dh = np.abs(np.subtract(o["height"], n["height"])).max() if same else np.nan
        dw = np.abs(np.subtract(o["W"], n["W"])).max() / np.abs(o["W"]).max() if same else np.nan
        print(f"{str(d)[-28:]:<28} {old:7.3f} {new:7.3f} {new / old:6.2f} {o['n']:>4}/{n['n']:<4} {db:9.1e} {dh:9.1e} {dw:9.1e}")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
