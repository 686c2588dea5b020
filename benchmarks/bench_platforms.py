"""Speed of reading C3D force platforms as forces: the C3D importer (vectorised) against ezc3d's
own platform extraction (``ezc3d.c3d(path, extract_forceplat_data=True)``, a loop over samples),
and ezc3d's plain read as the floor, on every C3D with force platforms in ../shared/data.

Each figure is the best of ``--repeat`` runs in this process (file in the page cache). The
importer's time includes the whole read (markers, analogs, model outputs, events, platforms);
ezc3d's includes its plain read. The ratio is ezc3d-with-platforms / importer.

    python benchmarks/bench_platforms.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

import ezc3d

from sitstand_c3d import C3DImporter

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "external"


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if not SHARED.is_dir():
        raise SystemExit(f"shared data not available: {SHARED}")
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    print(f"{'file':<28} {'plates':>6} {'samples':>8} {'importer s':>11} {'ezc3d+plates s':>15} "
          f"{'ezc3d read s':>13} {'ratio':>6}")
    warnings.simplefilter("ignore")
    for path in sorted(SHARED.glob("*/*.c3d")):
        rec = C3DImporter().read(path, {})
        if not rec.platforms:
            continue
        ours = best(lambda: C3DImporter().read(path, {}), args.repeat)
        theirs = best(lambda: ezc3d.c3d(str(path), extract_forceplat_data=True), args.repeat)
        plain = best(lambda: ezc3d.c3d(str(path)), args.repeat)
        print(f"{path.name:<28} {len(rec.platforms):>6} {rec.platforms[0].force_n.shape[0]:>8} {ours:>11.3f} "
              f"{theirs:>15.3f} {plain:>13.3f} {theirs / ours:>6.1f}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
