"""Scale: a 30-minute subject through ingest + filter + segment-phases (issue 15).

Two synthetic subjects at the paper's rates (13 EMG at 1 kHz, 17 markers at 200 Hz, 4 force
channels at 64 Hz, `sitstand synth`): one recording of 150 s (2 repetitions) — the baseline —
and one of 1800 s (20 repetitions, the issue's `synth --duration-s 1800 --repetitions 20`).
Each subject's three steps run in a fresh child process that reports its times and its peak
resident memory (getrusage ru_maxrss), so the two figures do not share a heap; each child first
runs the steps once, untimed, on the short subject (first-call costs: plugin discovery, ezc3d,
pyarrow).

Goal: peak memory < 1.5 GiB and time per recorded minute of the 30-minute subject within 1.3×
that of the 150 s one. Prints both, and the ratio.

    python benchmarks/bench_scale.py [--keep DIR]   # DIR keeps (and reuses) the synthetic subjects

The subjects are written with ``check_muscles=False`` (the plausibility LPs are not what is
measured here; `sitstand synth` runs them by default).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, resource, sys, time, warnings
from pathlib import Path
warnings.simplefilter("ignore")
import ezc3d, pandas, pyarrow.parquet, scipy.signal, sitstand_c3d, sitstand_csv  # imports outside the times
from sitstand_cli.signals import kinematics, phases
from sitstand_cli.steps.ingest import ingest_subject
from sitstand_cli.steps import run_filter, run_segment_phases
subject, ds, warm = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
# warm-up on the short subject (first calls: plugin discovery, ezc3d, pyarrow): not timed
ingest_subject(warm, ds.with_name(ds.name + "_warm"), force=True)
run_filter(ds.with_name(ds.name + "_warm"), force=True)
run_segment_phases(ds.with_name(ds.name + "_warm"), force=True)
times = {}
for name, step in (("ingest", lambda: ingest_subject(subject, ds, force=True)),
                   ("filter", lambda: run_filter(ds, force=True)),
                   ("segment-phases", lambda: run_segment_phases(ds, force=True))):
    t0 = time.perf_counter()
    result = step()
    times[name] = time.perf_counter() - t0
reps = result.summary
print(json.dumps({"times_s": times, "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "repetitions": reps["n"], "dropped": reps["n_dropped"]}))
"""


def make(folder: Path, duration_s: float, repetitions: int) -> Path:
    from sitstand_cli.synth import make_subject

    if (folder / "subject.toml").is_file():
        return folder
    t0 = time.perf_counter()
    make_subject(folder, seed=3, recordings=1, repetitions=repetitions, duration_s=duration_s,
                 check_muscles=False)
    print(f"  wrote {folder.name}: {duration_s:g} s, {repetitions} repetitions in {time.perf_counter() - t0:.1f} s")
    return folder


def run(subject: Path, ds: Path, warm: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(subject), str(ds), str(warm)], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--keep", type=Path, help="folder to keep (and reuse) the synthetic subjects in")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        short = make(root / "scale_150s", 150.0, 2)
        long = make(root / "scale_1800s", 1800.0, 20)
        res = {}
        for label, subject, minutes in (("150 s", short, 2.5), ("1800 s", long, 30.0)):
            r = run(subject, Path(tmp) / f"ds_{subject.name}", short)
            total = sum(r["times_s"].values())
            res[label] = (r, total / minutes)
            steps = ", ".join(f"{k} {v:.2f} s" for k, v in r["times_s"].items())
            print(f"{label:>7}: {steps}; total {total:.2f} s = {total / minutes:.3f} s per recorded minute; "
                  f"peak memory {r['peak_rss_mib']:.0f} MiB; {r['repetitions']} repetitions, {r['dropped']} dropped")
        ratio = res["1800 s"][1] / res["150 s"][1]
        peak = res["1800 s"][0]["peak_rss_mib"]
        print(f"time per recorded minute, 1800 s / 150 s: {ratio:.2f} (goal ≤ 1.3: {'ok' if ratio <= 1.3 else 'FAILED'}); "
              f"peak memory of the 30-minute subject {peak / 1024:.2f} GiB (goal < 1.5: {'ok' if peak < 1536 else 'FAILED'})")


if __name__ == "__main__":
    main()
