"""Issue 12's acceptance on more bodies: the default chain (designed gains, strength-weighted
synergies of m′) stands up, and how long the gain design takes.

Bodies (``synth``): the sample subject (seed 1, 72 kg, 1.74 m, male: ``sample_data/synth01``),
``--seed 2 --body-mass-kg 80 --height-m 1.80`` and ``--seed 3 --body-mass-kg 58 --height-m 1.60
--sex female``. Each is run through ``run_subject`` with the default options (no report), in
this process, into a temporary folder. Printed per body: the design time and the designed worst
root, RMS tracking error per joint, posture-PID share, the verdict of the configured run and of
the four robustness companions (gains ×0.8/×1.2, activation ×0.9/×1.1), the paper preset's
outcome, and each acceptance criterion (stands up, RMS < 5° at every joint, share < 0.30, worst
root < −0.2 1/s, stands with gains ×0.8 and ×1.2; design < 10 s).

A body whose synthetic subject cannot be generated is reported as such (the error line) and
the others go on. The load average is printed: other jobs on this 2-core machine lengthen the
design time (it is single-threaded).

    python benchmarks/bench_stands.py                 # all three bodies (~2 min each)
    python benchmarks/bench_stands.py --bodies 2      # only the 80 kg body
    python benchmarks/bench_stands.py --bodies 4,5,6  # more bodies (generality of the design)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitstand_cli.chain import ChainOptions, run_subject  # noqa: E402
from sitstand_cli.errors import SitstandError  # noqa: E402
from sitstand_cli.synth import make_subject  # noqa: E402

BODIES = {
    "1": ("sample_data/synth01 (seed 1, 72 kg, 1.74 m, male)", None),
    "2": ("seed 2, 80 kg, 1.80 m, male", dict(seed=2, body_mass_kg=80.0, height_m=1.80)),
    "3": ("seed 3, 58 kg, 1.60 m, female", dict(seed=3, body_mass_kg=58.0, height_m=1.60, sex="female")),
    # more bodies for the generality of the gain design (not in the acceptance)
    "4": ("seed 4, 65 kg, 1.70 m, male", dict(seed=4, body_mass_kg=65.0, height_m=1.70)),
    "5": ("seed 5, 85 kg, 1.85 m, male", dict(seed=5, body_mass_kg=85.0, height_m=1.85)),  # 95 kg, 1.88 m: synth fails
    "6": ("seed 6, 60 kg, 1.65 m, male", dict(seed=6, body_mass_kg=60.0, height_m=1.65)),
}


def _check(name: str, ok: bool, value: str) -> str:
    return f"    {'PASS' if ok else 'FAIL'}  {name}: {value}"


def run_body(key: str, work: Path) -> dict:
    label, synth = BODIES[key]
    print(f"\n== body {key}: {label}")
    if synth is None:
        folder = ROOT / "sample_data" / "synth01"
    else:
        folder = work / f"body{key}"
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                make_subject(folder, **synth)
        except SitstandError as exc:
            print(f"    synth failed: {exc}")
            return {"body": key, "synth_error": str(exc)}
        print(f"    synth {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outcome = run_subject(folder, work / "out", ChainOptions(report=False))
    wall = time.perf_counter() - t0
    if not outcome.ok:
        print(f"    chain failed: {outcome.error}")
        return {"body": key, "chain_error": outcome.error}
    s = json.loads((Path(outcome.dataset) / "simulate" / "summary.json").read_text())["summary"]
    conf, d = s["configured"], s["design"]
    rms = conf["errors"]["theta_rms_deg"]
    share = conf["torque_shares"]["all"]["posture"]
    print(f"    chain {wall:.1f} s (simulate step {outcome.elapsed_s.get('simulate', float('nan')):.1f} s)")
    print(f"    gains Kp^q {[round(v, 1) for v in s['gains']['table'][0]]}  Kp^dq {[round(v, 1) for v in s['gains']['table'][3]]}")
    print(f"    design {d['elapsed_s']:.2f} s ({d['evaluations']} evaluations); worst root {d['worst_root_per_s']:+.3f} 1/s at t = {d['worst_time_s']:.2f} s "
          f"(on the synergy drive alone {d['drive_worst_root_per_s']:+.3f})")
    rows = [("configured", conf)] + [(r["label"], r) for r in s["robustness"]] + [("paper preset", s["paper_preset"])]
    for lab, r in rows:
        div = r["diverged"]
        print(f"    {lab:16s} stood up {str(r['stood_up']['verdict']):5s}  RMS "
              + " / ".join(f"{v:.2f}" for v in r["errors"]["theta_rms_deg"].values())
              + f" deg  PID share {r['torque_shares']['all']['posture']:.3f}"
              + (f"  diverged at {div['time_s']:.3f} s" if div["flag"] else ""))
    rob = {r["label"]: r["stood_up"]["verdict"] for r in s["robustness"]}
    checks = [
        _check("stands up, no divergence", conf["stood_up"]["verdict"] and not conf["diverged"]["flag"], conf["stood_up"]["reason"]),
        _check("RMS < 5 deg at every joint", max(rms.values()) < 5.0, f"max {max(rms.values()):.2f} deg"),
        _check("posture PID share < 0.30", share < 0.30, f"{share:.3f}"),
        _check("designed worst root < -0.2 1/s", d["worst_root_per_s"] < -0.2, f"{d['worst_root_per_s']:+.3f}"),
        _check("stands with gains x0.8 and x1.2", rob["gains x0.8"] and rob["gains x1.2"], str(rob)),
        _check("design < 10 s", d["elapsed_s"] < 10.0, f"{d['elapsed_s']:.2f} s"),
        _check("paper preset diverges", s["paper_preset"]["diverged"]["flag"], str(s["paper_preset"]["diverged"])),
    ]
    print("\n".join(checks))
    return {"body": key, "summary": s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", default="1,2,3", help="comma-separated body keys (1-6; 4-6 are extra bodies)")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()}")
    with tempfile.TemporaryDirectory(prefix="bench_stands_") as tmp:
        for key in args.bodies.split(","):
            run_body(key.strip(), Path(tmp))
    print(f"\nload average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
