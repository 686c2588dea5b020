"""The trapezoid fits of the three synergy steps (issue 25, fifth round: ``synergies/_trf.py``): a
baseline checkout vs this one, in one run, interleaved, results compared to the bit
(docs/synergies.md, *The trapezoid fits without least_squares' wrappers*).

    python benchmarks/bench_trapezoids.py DATASET [DATASET ...] --baseline-root /tmp/main_wt [--repeats 3]

Each DATASET is a chain's dataset after invdyn (e.g. ``sitstand run sample_data --out OUT`` →
OUT/synth01). The arguments of every ``fit_trapezoids`` (each source's mean C and the drive's
start) and ``fit_trapezoid_drive`` call of its three ``extract-synergies`` steps are captured once
with this checkout, in a temporary copy (the dataset is not written), and cached in ``--cache``.
Each version then runs in its own child process (its own imports; the baseline is any checkout,
``git worktree add --detach /tmp/main_wt main``), rounds alternate old/new, and per dataset the
medians of the rounds' CPU seconds of all row fits and of all drive fits are printed, with the
ratio and whether every output array of the two versions is equal (``array_equal``).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import tempfile
import time
from pathlib import Path

from bench_drive import interleaved, run_benchmark  # the same command line and child runs (benchmarks/ is this script's folder)

HERE = Path(__file__).resolve().parents[1]
FIELDS = ("onset", "plateau_start", "plateau_end", "offset", "height", "rms", "r2")


def capture(dataset: Path, cache: Path) -> Path:
    """The arguments of the trapezoid fits of ``dataset``'s three chain synergy steps."""
    key = hashlib.sha1(str(dataset.resolve()).encode()).hexdigest()[:12]
    out = cache / f"{dataset.name}-{key}.pkl"
    if out.exists():
        return out
    import sitstand_cli.synergies.analysis as an
    from sitstand_cli.chain import ChainOptions
    from sitstand_cli.steps import STEPS

    calls: dict[str, list] = {"fit_trapezoids": [], "fit_trapezoid_drive": []}
    originals = {name: getattr(an, name) for name in calls}

    def spy(name):
        def record(*args, **kwargs):
            calls[name].append((args, kwargs))
            return originals[name](*args, **kwargs)
        return record

    params = ChainOptions().step_params()
    try:
        for name in calls:
            setattr(an, name, spy(name))
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / dataset.name
            shutil.copytree(dataset, copy, symlinks=True)
            for spec in STEPS:
                if spec.name.startswith("extract-synergies"):
                    spec.run(copy, params[spec.name], force=True)
    finally:
        for name, f in originals.items():
            setattr(an, name, f)
    out.write_bytes(pickle.dumps(calls))
    return out


def child(captures: list[str]) -> None:
    """In a child process: CPU time of the row fits and drive fits of each capture, and their
    outputs, one JSON line per capture."""
    import numpy as np

    from sitstand_cli.synergies import trapezoids as tz

    def fit_arrays(fit) -> list:
        return [np.asarray(getattr(fit, f)).tolist() for f in FIELDS]

    for c in captures:
        calls = pickle.loads(Path(c).read_bytes())
        tz.fit_trapezoids(*calls["fit_trapezoids"][0][0], **calls["fit_trapezoids"][0][1])  # warm-up
        t0 = time.process_time()
        rows = [tz.fit_trapezoids(*a, **k) for a, k in calls["fit_trapezoids"]]
        t1 = time.process_time()
        drives = [tz.fit_trapezoid_drive(*a, **k) for a, k in calls["fit_trapezoid_drive"]]
        t2 = time.process_time()
        print(json.dumps({"capture": c, "rows_s": t1 - t0, "drive_s": t2 - t1, "n_rows": len(rows),
                          "n_drives": len(drives), "rows": [fit_arrays(r) for r in rows],
                          "drives": [fit_arrays(d.trapezoids) + [d.W_s.tolist(), d.C.tolist(), d.nfev]
                                     for d in drives]}))


def main() -> None:
    given = run_benchmark(__doc__, __file__, capture, child, 3, "bench_trapezoids_")
    if given is None:
        return
    args, caps, roots = given
    import numpy as np

    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    runs = interleaved(__file__, caps, roots, args.repeats)
    print(f"{args.repeats} rounds, medians of CPU s")
    print(f"{'dataset':<28} {'calls':>6} {'rows old':>9} {'rows new':>9} {'ratio':>6} {'drive old':>9} "
          f"{'drive new':>9} {'ratio':>6} {'equal':>6}")
    for d, c in zip(args.datasets, caps):
        med = {(k, part): float(np.median([run[c][part] for run in runs[k]])) for k in runs for part in ("rows_s", "drive_s")}
        o, n = runs["old"][0][c], runs["new"][0][c]
        # JSON floats round-trip exactly; compared as text so that NaN (a constant row's R²) equals NaN
        equal = json.dumps([o["rows"], o["drives"]]) == json.dumps([n["rows"], n["drives"]])
        print(f"{str(d)[-28:]:<28} {o['n_rows']:>3}/{o['n_drives']:<2} {med['old', 'rows_s']:9.3f} "
              f"{med['new', 'rows_s']:9.3f} {med['new', 'rows_s'] / med['old', 'rows_s']:6.2f} "
              f"{med['old', 'drive_s']:9.3f} {med['new', 'drive_s']:9.3f} "
              f"{med['new', 'drive_s'] / med['old', 'drive_s']:6.2f} {'yes' if equal else 'NO':>6}")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
