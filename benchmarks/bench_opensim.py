"""OpenSim importer speed: a 120 s, 60-marker TRC (100 Hz) against the floor of parsing it.

Times, in the same run, on a generated tab-separated TRC with OpenSim's header:

* ``floor``   = ``pandas.read_csv`` of the data rows into float64 (no checks);
* ``opensim`` = ``sitstand_opensim.OpenSimImporter().read`` (header checks, gaps, ragged rows,
  frame and time checks, mm → m, y-up → z-up).

Run: ``python benchmarks/bench_opensim.py``.
"""

from __future__ import annotations

import io
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from sitstand_opensim import OpenSimImporter

FRAMES, MARKERS = 12000, 60


def make(path: Path) -> None:
    rng = np.random.default_rng(0)
    head = ["PathFileType\t4\t(X/Y/Z)\tbig.trc", "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits",
            f"100\t100\t{FRAMES}\t{MARKERS}\tmm", "Frame#\tTime\t" + "\t".join(f"M{i}\t\t" for i in range(MARKERS)),
            "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, MARKERS + 1)), ""]
    data = np.column_stack([np.arange(1, FRAMES + 1), np.arange(FRAMES) / 100,
                            rng.normal(500, 100, (FRAMES, 3 * MARKERS))])
    body = io.StringIO()
    np.savetxt(body, data, fmt="%.5f", delimiter="\t")
    path.write_text("\n".join(head) + "\n" + body.getvalue())


def best(fn, runs: int = 3) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.trc"
        make(path)
        floor = best(lambda: pd.read_csv(path, sep="\t", skiprows=6, header=None, dtype=np.float64))
        ours = best(lambda: OpenSimImporter().read(path, {}))
    print(f"TRC {FRAMES} frames x {MARKERS} markers: floor {floor:.3f} s, opensim importer {ours:.3f} s, "
          f"ratio {ours / floor:.2f}")


if __name__ == "__main__":
    main()
