"""Issue 21's acceptance panel: the default chain on 12 synthetic bodies, one table.

For each body: ``synth`` (the subject with the muscles scaled to it; its capacity check's
activation), the default chain (``sitstand run`` without the report: ingest … simulate), then
from the dataset: invdyn's largest reserve torque as a share of the largest joint torque (bar:
≤ 5 %), whether the default simulation stands up, its largest joint RMS (bar < 5°, aim < 3°),
its posture-PID share (bar < 0.30), the designed worst root (bar < −0.2 1/s) and the design's
time (bar < 10 s), whether the gains ×0.8 and ×1.2 companions stand, and the wall time of synth
and of the chain.

The panel (issue 21): seeds 1–12 with (kg, m, sex) below; ``child`` bodies are made with de
Leva's male proportions (synth has adult proportions only; docs/synth.md). Each body takes
≈ 30 s of synth and 25–60 s of chain on this machine, so ``--bodies`` picks some (by seed) and
``--recordings`` / ``--repetitions`` can shrink the subject (the acceptance is the default
2 × 5).

    python benchmarks/bench_bodies.py                       # all 12, 2 x 5 repetitions
    python benchmarks/bench_bodies.py --bodies 9 11 --recordings 1
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: seed: (body mass kg, height m, sex) — issue 21's panel
PANEL = {
    1: (72.0, 1.74, "male"), 2: (80.0, 1.80, "male"), 3: (58.0, 1.60, "female"), 4: (65.0, 1.70, "male"),
    5: (85.0, 1.85, "male"), 6: (60.0, 1.65, "female"), 7: (95.0, 1.90, "male"), 8: (50.0, 1.55, "female"),
    9: (110.0, 1.80, "male"), 10: (70.0, 1.68, "female"), 11: (25.0, 1.25, "child"), 12: (40.0, 1.45, "child"),
}


def measure(seed: int, mass: float, height: float, sex: str, work: Path, recordings: int, repetitions: int) -> dict:
    """One body: synth, the default chain, the figures of the table (``error`` when a stage fails)."""
    from sitstand_cli import synth
    from sitstand_cli.chain import ChainOptions, run_subject
    from sitstand_cli.errors import SitstandError

    row: dict = {"seed": seed, "kg": mass, "m": height, "sex": sex}
    t0 = time.perf_counter()
    try:
        res = synth.make_subject(work / f"body{seed:02d}", seed=seed, subject_id=f"body{seed:02d}",
                                 body_mass_kg=mass, height_m=height, sex="male" if sex == "child" else sex,
                                 recordings=recordings, repetitions=repetitions)
    except SitstandError as exc:
        row["error"] = f"synth: {exc}"
        return row
    row["synth_s"] = time.perf_counter() - t0
    row["synth_activation"] = max(r["plausibility"]["max_activation_needed"] for r in res.summary["recordings"])
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outcome = run_subject(res.out_dir, work / "out", ChainOptions(report=False))
    row["chain_s"] = time.perf_counter() - t0
    if not outcome.ok:
        row["error"] = f"chain: {outcome.error}"
        return row
    ds = Path(outcome.dataset)
    inv = json.loads((ds / "invdyn" / "summary.json").read_text())["summary"]["average"]
    peak = max(abs(v) for v in inv["peak_torque_nm"].values())
    row["reserve_share"] = max(abs(v) for v in inv["reserve"]["peak_nm"].values()) / peak
    sim = json.loads((ds / "simulate" / "summary.json").read_text())["summary"]
    conf = sim["configured"]
    row["stood"] = bool(conf["stood_up"]["verdict"])
    row["rms_deg"] = conf["errors"]["theta_rms_deg"]
    row["posture_share"] = conf["torque_shares"]["all"]["posture"]
    row["worst_root"] = sim["design"]["worst_root_per_s"]
    row["design_s"] = sim["design"]["elapsed_s"]
    row["structure"] = sim["gains"]["structure"]
    rob = {r["label"]: bool(r["stood_up"]["verdict"]) for r in sim.get("robustness") or []}
    row["gains_0.8"], row["gains_1.2"] = rob.get("gains x0.8"), rob.get("gains x1.2")
    return row


def _table(rows: list[dict]) -> str:
    head = ("seed", "kg", "m", "sex", "synth act", "reserve/peak", "stood", "RMS ank/kne/hip/lum deg", "max RMS",
            "posture", "worst root", "gains", "x0.8", "x1.2", "design s", "synth s", "chain s")
    out = [" | ".join(head), " | ".join("---" for _ in head)]
    for r in rows:
        if "error" in r and "stood" not in r:
            out.append(" | ".join([str(r["seed"]), f"{r['kg']:g}", f"{r['m']:g}", r["sex"], r["error"][:120]]))
            continue
        rms = r["rms_deg"]
        out.append(" | ".join([
            str(r["seed"]), f"{r['kg']:g}", f"{r['m']:g}", r["sex"], f"{r['synth_activation']:.3f}",
            f"{100 * r['reserve_share']:.2f} %", "yes" if r["stood"] else "NO",
            "/".join(f"{rms[j]:.2f}" for j in ("ankle", "knee", "hip", "lumbar")), f"{max(rms.values()):.2f}",
            f"{r['posture_share']:.3f}", f"{r['worst_root']:+.3f}", r["structure"], "yes" if r["gains_0.8"] else "NO",
            "yes" if r["gains_1.2"] else "NO", f"{r['design_s']:.1f}", f"{r['synth_s']:.0f}", f"{r['chain_s']:.0f}"]))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, nargs="*", default=sorted(PANEL), help="seeds of the panel to run")
    ap.add_argument("--recordings", type=int, default=2)
    ap.add_argument("--repetitions", type=int, default=5)
    ap.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in a.bodies:
            mass, height, sex = PANEL[seed]
            rows.append(measure(seed, mass, height, sex, Path(tmp), a.recordings, a.repetitions))
            print(f"seed {seed}: {json.dumps(rows[-1], default=str)}", flush=True)
    print()
    print(_table(rows))
    bars = [r for r in rows if "stood" in r]
    ok = [r for r in bars if r["stood"] and max(r["rms_deg"].values()) < 5.0 and r["posture_share"] < 0.30
          and r["worst_root"] < -0.2 and r["gains_0.8"] and r["gains_1.2"] and r["reserve_share"] <= 0.05]
    print(f"\n{len(ok)} of {len(rows)} bodies meet every bar (stands, RMS < 5 deg, posture < 0.30, "
          f"worst root < -0.2 1/s, x0.8 and x1.2 stand, reserve <= 5 % of peak torque)")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
