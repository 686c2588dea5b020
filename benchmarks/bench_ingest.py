"""Ingest speed: a 150 s subject recording against the floor of reading and writing it.

Generates a C3D with 13 EMG channels at 1 kHz and 17 markers at 200 Hz, plus a 64 Hz force CSV,
then times, in the same run:

* ``floor``  = ezc3d's bare read of the C3D + a plain pyarrow write of the same arrays;
* ``ingest`` = ``sitstand_cli.steps.ingest.ingest_subject`` (importer plugins, checks, hashes,
  provenance metadata, staging and manifest).

Goal (issue 2): ingest within 1.5× of the floor. Run: ``python benchmarks/bench_ingest.py``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import write_c3d  # noqa: E402

from sitstand_cli.constants import MUSCLES  # noqa: E402
from sitstand_cli.steps.ingest import ingest_subject  # noqa: E402

DURATION_S = 150.0
MARKERS = ["LASI", "RASI", "SACR", "LTRO", "RTRO", "LKNE", "RKNE", "LANK", "RANK", "LHEE", "RHEE",
           "LTOE", "RTOE", "LSHO", "RSHO", "C7", "CLAV"]


def make(folder: Path) -> np.ndarray:
    rng = np.random.default_rng(0)
    frames = int(DURATION_S * 200)
    markers = 0.5 + 0.1 * rng.standard_normal((frames, len(MARKERS), 3))
    emg = 1e-4 * rng.standard_normal((frames * 5, 13))
    write_c3d(folder / "sts01.c3d", markers_m=markers, marker_labels=MARKERS, analogs=emg,
              analog_labels=[f"EMG_{m}" for m in MUSCLES], analog_units=["V"] * 13)
    t = np.arange(int(DURATION_S * 64)) / 64
    force = np.column_stack([t, rng.normal(size=t.size), 300 + rng.normal(size=t.size),
                             rng.normal(size=t.size), 400 + rng.normal(size=t.size)])
    np.savetxt(folder / "sts01_force.csv", force, delimiter=",", fmt="%.6f",
               header="time,Seat_Fx [N],Seat_Fz [N],Foot_Fx [N],Foot_Fz [N]", comments="")
    emg_map = "\n".join(f'{m} = "EMG_{m}"' for m in MUSCLES)
    (folder / "subject.toml").write_text(f"""format = 1
[subject]
id = "bench"
body_mass_kg = 72.0
height_m = 1.75
[[recording]]
name = "sts01"
file = "sts01.c3d"
force_file = "sts01_force.csv"
[emg]
{emg_map}
[force]
seat_Fx = "Seat_Fx"
seat_Fz = "Seat_Fz"
foot_Fx = "Foot_Fx"
foot_Fz = "Foot_Fz"
""")
    return force


def floor(folder: Path, out: Path, force: np.ndarray) -> tuple[float, float]:
    """ezc3d's bare read of the C3D, and a plain pyarrow write of the same arrays (the force
    arrays are written from memory: the floor does not parse the CSV). Returns both times."""
    import ezc3d

    t0 = time.perf_counter()
    c3d = ezc3d.c3d(str(folder / "sts01.c3d"))
    points = c3d["data"]["points"][:3].transpose(2, 1, 0).reshape(-1, 3 * len(MARKERS)) / 1000.0
    analogs = c3d["data"]["analogs"][0].T
    t1 = time.perf_counter()
    for name, arr in (("markers", points), ("emg", analogs), ("force", force)):
        table = pa.Table.from_arrays([pa.array(np.ascontiguousarray(arr[:, j])) for j in range(arr.shape[1])],
                                     names=[f"c{j}" for j in range(arr.shape[1])])
        pq.write_table(table, out / f"{name}.parquet")
    return t1 - t0, time.perf_counter() - t1


def main(repeats: int = 5) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        subj = tmp / "subj"
        subj.mkdir()
        force = make(subj)
        size_mb = sum(p.stat().st_size for p in subj.iterdir()) / 1e6
        floors, ingests = [], []
        for k in range(repeats):
            (tmp / f"floor{k}").mkdir()
            floors.append(floor(subj, tmp / f"floor{k}", force))
            t0 = time.perf_counter()
            ingest_subject(subj, tmp / f"ds{k}")
            ingests.append(time.perf_counter() - t0)
        read, write = min(r for r, _ in floors), min(w for _, w in floors)
        f, i = min(r + w for r, w in floors), min(ingests)
        print(f"recording: {DURATION_S:.0f} s, 13 EMG @ 1 kHz + 17 markers @ 200 Hz (C3D) + force @ 64 Hz (CSV), {size_mb:.1f} MB")
        print(f"ezc3d bare read of the C3D:                 {read:.3f} s (best of {repeats})")
        print(f"pyarrow write of the same arrays:           {write:.3f} s (best of {repeats})")
        print(f"floor  (ezc3d read + pyarrow write):        {f:.3f} s (best of {repeats}, same run)")
        print(f"ingest (sitstand, plugins + checks + hashes + provenance): {i:.3f} s (best of {repeats})")
        print(f"ratio ingest / floor: {i / f:.2f}  (goal <= 1.5)")


if __name__ == "__main__":
    main()
