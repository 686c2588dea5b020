"""Seat-off from the feet plate alone against the seat plate's, on the Eurobench sensorised chair
(issue 20 item 7; docs/filtering_and_phases.md §5).

Subjects 01 and 03 of ../shared/data/external/eurobench_pi_bench (five-times sit-to-stand, seat
and feet 6-axis plates in raw volts at 128 Hz): each plate's vertical channel converted as the
authors do, (V − mean of the empty-chair calibration trial) / 0.025 V/N, low-pass filtered as the
filter step does (20 Hz, 2nd order, zero phase). The reference is the seat plate's seat-off
(SPEC §4: the tared seat force falls through p2 = 5 N). Printed per repetition, in ms (feet −
seat): the old method (the feet reach the standing load, ``seat_offs_from_foot``) and the new one
(the end of the feet's steep loading, ``seat_offs_from_foot_rate``), and the same for synthetic
slow rises (``synth.force_rises``, foot force ≤ 1.02 × body weight) at 64 and 128 Hz.

    /work/venv/bin/python benchmarks/bench_seatoff_feet.py [SHARED_DATA_DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from sitstand_cli.signals.filters import filter_force
from sitstand_cli.signals.phases import find_seat_offs, tare_seat
from sitstand_cli.signals.seatoff import seat_offs_from_foot, seat_offs_from_foot_rate
from sitstand_cli.synth import force_rises

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
VOLTS_PER_NEWTON = 0.025
CUTOFF_HZ = 20.0
BAR_MS = 30.0


def _newtons(trial: pd.DataFrame, calib: pd.DataFrame, column: str, rate_hz: float) -> np.ndarray:
    v = (trial[column].to_numpy(float) - calib[column].to_numpy(float).mean()) / VOLTS_PER_NEWTON
    return filter_force(v, rate_hz, CUTOFF_HZ)


def _row(label: str, found: np.ndarray, ref: np.ndarray) -> np.ndarray:
    if found.size != ref.size:
        print(f"  {label:<4} {found.size} seat-offs for {ref.size}")
        return np.full(ref.size, np.inf)
    d = (found - ref) * 1e3
    print(f"  {label:<4} " + " ".join(f"{x:+7.1f}" for x in d) + f"   (max |d| {np.abs(d).max():.1f} ms)")
    return d


def eurobench(shared: Path) -> tuple[list[float], list[float]]:
    folder = shared / "external" / "eurobench_pi_bench"
    if not folder.is_dir():
        raise SystemExit(f"shared data not available: {folder}")
    old_all, new_all = [], []
    for subject in ("01", "03"):
        trial = pd.read_csv(folder / f"subject_{subject}_5sts_chair_raw_01.csv")
        calib = pd.read_csv(folder / f"subject_{subject}_calib_chair_raw_01.csv")
        t = trial["time"].to_numpy(float)
        rate = 1.0 / float(np.mean(np.diff(t)))
        seat = _newtons(trial, calib, "Fz_seat", rate)
        feet = _newtons(trial, calib, "Fz_feet", rate)
        ref = find_seat_offs(t, tare_seat(seat, t, "auto")[0])
        print(f"subject {subject} ({rate:.2f} Hz): seat plate's seat-offs "
              + ", ".join(f"{x:.3f}" for x in ref) + " s; feet − seat, ms:")
        old_all += _row("old", seat_offs_from_foot(t, feet)[0], ref).tolist()
        new_all += _row("new", seat_offs_from_foot_rate(t, feet)[0], ref).tolist()
    return old_all, new_all


def synthetic(seeds: range) -> tuple[list[float], list[float]]:
    old_all, new_all = [], []
    for seed in seeds:
        for rate in (64.0, 128.0):
            r = force_rises(seed, rate_hz=rate, noise_n=(0.5, 2.0, 5.0)[seed % 3])
            feet = filter_force(r.foot_fz_n, rate, CUTOFF_HZ)
            print(f"synthetic seed {seed}, {rate:.0f} Hz, overshoot " + ", ".join(f"{x:.3f}" for x in r.overshoot)
                  + "; feet − truth, ms:")
            old_all += _row("old", seat_offs_from_foot(r.time_s, feet)[0], r.seat_off_s).tolist()
            new_all += _row("new", seat_offs_from_foot_rate(r.time_s, feet)[0], r.seat_off_s).tolist()
    return old_all, new_all


def _summary(what: str, old: list[float], new: list[float]) -> None:
    for label, d in (("old", np.array(old)), ("new", np.array(new))):
        ok = np.abs(d) <= BAR_MS
        print(f"{what} {label}: {ok.sum()}/{d.size} within {BAR_MS:g} ms; range {d.min():+.1f} … {d.max():+.1f} ms")


def main() -> None:
    shared = Path(sys.argv[1]) if len(sys.argv) > 1 else SHARED
    eb = eurobench(shared)
    sy = synthetic(range(10))
    _summary("Eurobench 01+03", *eb)
    _summary("synthetic", *sy)


if __name__ == "__main__":
    main()
