"""Speed of the posture-gain design (issue 21: < 10 s per body; issue 25): the baseline (a git
revision, checked out in a temporary worktree) and this tree's design on the same inputs, in the
same run, interleaved; the ratio per body.

Data: datasets the chain has already run on (``--dataset``, one or more: e.g. ``sitstand run``'s
output folders of issue 21's panel bodies), or else ``sample_data/synth01`` run through the chain
(no report) into a temporary folder first (about a minute).

1. The design's inputs are captured once per dataset by this tree's ``simulate`` step (the 22
   linearisations and the options; the linearisation is the same code in both versions).
2. For each dataset, ``--repeats`` times alternately (baseline, new): the design alone in a fresh
   interpreter importing that version (``design_from_linearisation`` with the ``simulate`` step's
   default structure of that version — ``diagonal`` before issue 21's coupled stage, ``auto``
   after: ``--baseline-structure``, default ``diagonal`` for the default baseline — on
   ``--threads`` threads): wall and CPU time (the process's; less disturbed by other
   jobs than the wall time), evaluations, worst root, structure. Printed: the best (by wall time)
   of each, the ratios new / baseline, and how far the designs are apart (the largest
   gain difference relative to the largest gain; 0 where the same code path ran).
3. This tree's design on 1 and 2 threads: bit-identical (gains, roots, evaluations).

The load average is printed before and after (the machine is shared: compare the ratio, not the
times).

    python benchmarks/bench_gaindesign.py --dataset /path/out/body12 /path/out/synth01
    python benchmarks/bench_gaindesign.py            # sample_data/synth01 run first
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitstand_cli.simulate import gaindesign as gd  # noqa: E402

#: The commit before issue 21's coupled stage and the design's speed work (the baseline).
BASELINE = "9be2756"

_CHILD = r"""
import json, sys, time
import numpy as np
import sitstand_cli
from sitstand_cli.simulate import gaindesign as gd
z = np.load(sys.argv[1])
kw = json.loads(sys.argv[2])
lin = gd.Linearisation(A=z["A"], Bu=z["Bu"])
t0, c0 = time.perf_counter(), time.process_time()
d = gd.design_from_linearisation(lin, z["time_s"], delay_s=kw["delay_s"], pos_mode=kw["pos_mode"],
                                 extra_start=(z["extra_kq"], z["extra_tau"]), structure=kw["structure"],
                                 threads=kw["threads"])
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
print("@@RESULT@@" + json.dumps({"wall_s": wall, "cpu_s": cpu, "evaluations": d.evaluations, "worst_root": d.worst_root,
                                 "structure": d.structure, "Kq": d.Kq.tolist(), "Kdq": d.Kdq.tolist(),
                                 "package": sitstand_cli.__file__}))
"""


def _capture(dataset: Path, out: Path) -> dict:
    """Run this tree's simulate step once up to the design, keeping the design's inputs in ``out`` (npz)."""
    from sitstand_cli.steps.simulate import run_simulate

    class _Stop(Exception):
        pass

    seen: dict = {}
    real = gd.design_from_linearisation

    def spy(lin, time_s=None, **kw):
        np.savez(out, A=lin.A, Bu=lin.Bu, time_s=np.asarray(time_s), extra_kq=kw["extra_start"][0],
                 extra_tau=kw["extra_start"][1])
        seen.update(delay_s=float(kw.get("delay_s", 0.1)), pos_mode=str(kw.get("pos_mode", "generalised")))
        raise _Stop

    gd.design_from_linearisation = spy
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            run_simulate(dataset, force=True)     # staged: the dataset's simulate output is kept
    except _Stop:
        pass
    finally:
        gd.design_from_linearisation = real
    return seen


def _checkout(rev: str, where: Path) -> Path:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), rev], check=True,
                   capture_output=True, text=True)
    return where


def _design(root: Path, inputs: Path, kw: dict) -> dict:
    # run in the inputs' folder: ``python -c`` puts the working directory first on sys.path, so a
    # checkout there would be imported instead of ``root``; the process checks which one it got
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(inputs), json.dumps(kw)], capture_output=True,
                          text=True, env=env, cwd=str(inputs.parent))
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("@@RESULT@@")), None)
    if proc.returncode or line is None:
        sys.exit(f"design process ({root}) failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    res = json.loads(line[len("@@RESULT@@"):])
    if not Path(res["package"]).resolve().is_relative_to(root.resolve()):
        sys.exit(f"the design process imported {res['package']}, not the checkout {root}")
    return res


def _apart(a: dict, b: dict) -> float:
    ga, gb = np.concatenate([np.ravel(a["Kq"]), np.ravel(a["Kdq"])]), np.concatenate([np.ravel(b["Kq"]), np.ravel(b["Kdq"])])
    return float(np.abs(ga - gb).max() / np.abs(ga).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, nargs="*", help="dataset folders the chain has run on (default: sample_data/synth01 run first)")
    ap.add_argument("--baseline", default=BASELINE, metavar="REV", help=f"git revision of the baseline (default {BASELINE})")
    ap.add_argument("--baseline-dir", type=Path, help="an existing checkout of the baseline instead of a temporary worktree")
    ap.add_argument("--baseline-structure", default="diagonal", choices=gd.STRUCTURES,
                    help="the baseline's structure (default diagonal: the default baseline predates issue 21's "
                         "coupled stage; give auto for a baseline after it)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="the design's threads in the timed runs (default 1)")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    print(f"load average before: {os.getloadavg()}")
    with tempfile.TemporaryDirectory(prefix="bench_gaindesign_") as tmp:
        tmp = Path(tmp)
        datasets = args.dataset
        if not datasets:
            from sitstand_cli.chain import ChainOptions, run_subject

            outcome = run_subject(ROOT / "sample_data" / "synth01", tmp / "out", ChainOptions(report=False))
            datasets = [Path(outcome.dataset)]
        base_root = args.baseline_dir.resolve() if args.baseline_dir else _checkout(args.baseline, tmp / "baseline")
        print(f"baseline {args.baseline} in {base_root}; new {ROOT}")
        try:
            rows = []
            for i, ds in enumerate(datasets):
                inputs = tmp / f"design{i}.npz"
                opts = _capture(ds, inputs)
                runs: dict[str, list[dict]] = {"baseline": [], "new": []}
                for _ in range(args.repeats):
                    for name, root, structure in (("baseline", base_root, args.baseline_structure), ("new", ROOT, "auto")):
                        runs[name].append(_design(root, inputs, {**opts, "structure": structure, "threads": args.threads}))
                b = min(runs["baseline"], key=lambda r: r["wall_s"])
                n = min(runs["new"], key=lambda r: r["wall_s"])
                rows.append((f"{ds.parent.name}/{ds.name}", b, n, _apart(b, n)))
                print(f"{ds}: baseline {b['wall_s']:.2f} s wall, {b['cpu_s']:.2f} s CPU ({b['evaluations']} ev, "
                      f"{b['worst_root']:+.4f} 1/s) | new {n['wall_s']:.2f} s, {n['cpu_s']:.2f} s ({n['evaluations']} ev, "
                      f"{n['worst_root']:+.4f} 1/s, {n['structure']}) | new/base wall {n['wall_s'] / b['wall_s']:.2f} CPU "
                      f"{n['cpu_s'] / b['cpu_s']:.2f} | gains apart {_apart(b, n):.1e}", flush=True)
            z = np.load(tmp / "design0.npz")
            lin = gd.Linearisation(A=z["A"], Bu=z["Bu"])
            one, two = (gd.design_from_linearisation(lin, z["time_s"], threads=t, structure="auto",
                                                     extra_start=(z["extra_kq"], z["extra_tau"]), **_capture_opts(opts))
                        for t in (1, 2))
            same = all(np.array_equal(getattr(one, k), getattr(two, k)) for k in ("Kq", "Kdq", "roots")) \
                and one.evaluations == two.evaluations
        finally:
            if not args.baseline_dir:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_root)],
                               capture_output=True, text=True)
    print()
    print("| dataset | baseline s (CPU s) | new s (CPU s) | new/base wall (CPU) | baseline ev | new ev | baseline worst 1/s "
          "| new worst 1/s | new structure | gains apart |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, b, n, apart in rows:
        print(f"| {name} | {b['wall_s']:.2f} ({b['cpu_s']:.2f}) | {n['wall_s']:.2f} ({n['cpu_s']:.2f}) | "
              f"{n['wall_s'] / b['wall_s']:.2f} ({n['cpu_s'] / b['cpu_s']:.2f}) | {b['evaluations']} | "
              f"{n['evaluations']} | {b['worst_root']:+.4f} | {n['worst_root']:+.4f} | {n['structure']} | {apart:.1e} |")
    print(f"\nnew design bit-identical on 1 and 2 threads ({datasets[0].name}): {same}")
    print(f"load average after: {os.getloadavg()}")


def _capture_opts(opts: dict) -> dict:
    return {"delay_s": opts["delay_s"], "pos_mode": opts["pos_mode"]}


if __name__ == "__main__":
    main()
