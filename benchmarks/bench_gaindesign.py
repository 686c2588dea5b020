"""Speed of the posture-gain design (issue 12's chain bar): the ``simulate`` step and its gain
design with the eigenproblems on 1 thread (the baseline) and on 2 threads, back to back.

Data: a dataset the chain has already run on (``--dataset``, e.g. the output folder of
``bench_chain.py``'s 2 × 150 s subject or of ``sitstand run``), or else ``sample_data/synth01`` run
through the chain (no report) into a temporary folder first (about a minute).

Measured, alternating 1 and 2 threads ``--repeats`` times (best of each printed, and the ratio):

1. the gain design alone (``design_from_linearisation`` on the step's 22 linearisations,
   captured from one run of the step): wall time and CPU time of the process (all threads);
2. the whole step (``run_simulate(force=True)``) with the BLAS budget 1 and 2
   (``threadpool_limits``, as ``sitstand run`` sets it): wall and CPU time.

Each design is checked to be bit-identical across thread counts (gains, roots, evaluations). The
load average is printed before and after: with other jobs on this 2-core machine the second core
is not free and the 2-thread times approach the 1-thread ones.

    python benchmarks/bench_gaindesign.py --dataset /path/to/out/subject
    python benchmarks/bench_gaindesign.py            # sample_data/synth01 run first
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitstand_cli.simulate import gaindesign as gd  # noqa: E402


def _capture(dataset: Path):
    """Run the step once, keeping the design's input (the linearisation and options)."""
    from sitstand_cli.steps.simulate import run_simulate

    seen = {}
    real = gd.design_from_linearisation

    def spy(lin, time_s=None, **kw):
        seen.update(lin=lin, time_s=time_s, kw={k: v for k, v in kw.items() if k not in ("t0", "threads")})
        return real(lin, time_s, **kw)

    gd.design_from_linearisation = spy
    try:
        run_simulate(dataset, force=True)
    finally:
        gd.design_from_linearisation = real
    return seen


def _timed(fn):
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, help="a dataset folder the chain has run on (default: sample_data/synth01 run first)")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from threadpoolctl import threadpool_limits

    from sitstand_cli.steps.simulate import run_simulate

    print(f"load average before: {os.getloadavg()}")
    with tempfile.TemporaryDirectory(prefix="bench_gaindesign_") as tmp:
        dataset = args.dataset
        if dataset is None:
            from sitstand_cli.chain import ChainOptions, run_subject

            outcome = run_subject(ROOT / "sample_data" / "synth01", Path(tmp) / "out", ChainOptions(report=False))
            dataset = Path(outcome.dataset)
        cap = _capture(dataset)
        print(f"dataset {dataset}: {cap['lin'].A.shape[0]} design linearisations")
        design = {1: [], 2: []}
        step = {1: [], 2: []}
        ref, identical = None, True
        for _ in range(args.repeats):
            for n in (1, 2):
                d, wall, cpu = _timed(lambda: gd.design_from_linearisation(cap["lin"], cap["time_s"], threads=n, **cap["kw"]))
                key = (d.Kq.tobytes(), d.Kdq.tobytes(), d.roots.tobytes(), d.start_roots.tobytes(), d.evaluations)
                ref = ref or key
                if key != ref:
                    identical = False
                design[n].append((wall, cpu, d.evaluations))
        for _ in range(args.repeats):
            for n in (1, 2):
                with threadpool_limits(n):
                    _, wall, cpu = _timed(lambda: run_simulate(dataset, force=True))
                step[n].append((wall, cpu))
    for name, rows in (("gain design", design), ("simulate step", step)):
        b1, b2 = min(rows[1]), min(rows[2])
        print(f"{name:14s} 1 thread: wall {b1[0]:.2f} s cpu {b1[1]:.2f} s | 2 threads: wall {b2[0]:.2f} s "
              f"cpu {b2[1]:.2f} s | wall ratio {b1[0] / b2[0]:.2f}x"
              + (f" ({design[1][0][2]} evaluations)" if name == "gain design" else ""))
    print(f"design bit-identical on 1 and 2 threads (gains, roots, evaluations): {identical}")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
