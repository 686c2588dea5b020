"""Golden outputs of the whole chain on sample_data/synth01.

``summarise(dataset)`` extracts the quantities the golden test pins; ``TOLERANCES`` says how
closely each must agree. The golden file is written ONLY by running this module explicitly:

    python tests/golden/golden.py            # runs the chain on sample_data and rewrites synth01.json

A normal test run never rewrites it.
"""

from __future__ import annotations

import json
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "synth01.json"

#: Absolute tolerance per quantity (units in the key names). The chain is deterministic (fixed
#: seeds, order-independent parallel kernels); these leave room for BLAS/compiler rounding.
TOLERANCES: dict[str, float] = {
    "repetitions.seat_off_s": 1e-6,         # s
    "repetitions.phase_s": 1e-4,            # s (interpolated crossings)
    "synergies.*.n": 0,                     # exact
    "synergies.*.W": 2e-3,                  # weights (unit columns)
    "synergies.*.fit_mean": 2e-4,           # r2 per N
    "synergies.*.fit_sd": 2e-4,             # SD of r2 over repetitions per N
    "synergies.*.tukey_p": 1e-3,            # Tukey–Kramer p, N vs N + 1
    "invdyn.peak_torque_nm.*": 1e-3,        # N·m
    "invdyn.rms_torque_nm.*": 1e-3,         # N·m
    "invdyn.reserve_samples": 0,            # exact count
    "invdyn.reserve_samples_per_joint.*": 0,  # exact count
    "invdyn.reserve_peak_nm.*": 1e-3,       # N·m
    "invdyn.foot_rms_share.*": 1e-5,        # share of body weight
    "simulate.*.stood_up": 0,               # exact
    "simulate.*.diverged": 0,               # exact
    "simulate.*.theta_rms_deg.*": 0.05,     # deg
    "simulate.*.theta_peak_deg.*": 0.1,     # deg
    "simulate.*.chair_force_rms_n.*": 0.5,  # N
    "simulate.*.posture_share": 2e-3,       # share of the joint torque
    "synergies.*.drive_W": 2e-3,            # W′ of the strength-weighted drive (activation units)
    "synergies.*.drive_r2": 2e-4,           # R² of W′C to the average m′
    "design.worst_root_per_s": 0.02,        # 1/s (an optimiser's result)
    "design.Kp_q": 2.0,                     # N·m/rad
    "design.Kp_dq": 0.5,                    # N·m·s/rad
}


def summarise(dataset: Path) -> dict[str, Any]:
    ds = Path(dataset)
    reps = pd.read_parquet(ds / "phases" / "repetitions.parquet")
    out: dict[str, Any] = {
        "repetitions": {
            "seat_off_s": reps["seat_off_s"].round(9).tolist(),
            "phase_s": reps[["phase1_s", "phase2_s", "phase3_s", "phase4_s"]].round(9).values.tolist(),
        },
        "synergies": {},
    }
    for source in ("emg", "invdyn", "invdyn_strength"):
        base = ds / "synergies" / source
        sel = json.loads((base / "selection.json").read_text())["selection"]
        W = pd.read_parquet(base / "W.parquet")
        fits = pd.read_parquet(base / "fits.parquet")
        out["synergies"][source] = {
            "n": sel["n"],
            "W": np.column_stack([W[f"W{j + 1}_mean"] for j in range(sel["n"])]).round(9).tolist(),
            "fit_mean": fits.groupby("n")[sel["measure"]].mean().round(9).tolist(),
            "fit_sd": fits.groupby("n")[sel["measure"]].std(ddof=1).round(9).tolist(),
            "tukey_p": [round(float(r["p"]), 9) for r in sel["tukey"]],
        }
        if (base / "drive_W.parquet").is_file():
            dW = pd.read_parquet(base / "drive_W.parquet")
            out["synergies"][source]["drive_W"] = np.column_stack([dW[f"W{j + 1}"] for j in range(sel["n"])]).round(9).tolist()
            step = next(e for e in json.loads((ds / "manifest.json").read_text())["steps"]
                        if e["step"] == f"extract-synergies:{source}")
            out["synergies"][source]["drive_r2"] = step["summary"]["drive"]["r2"]
    inv = json.loads((ds / "invdyn" / "summary.json").read_text())["summary"]["average"]
    tor = pd.read_parquet(ds / "invdyn" / "torques.parquet")
    avg = tor[tor["rep_id"] == -1]
    out["invdyn"] = {
        "peak_torque_nm": inv["peak_torque_nm"],
        "rms_torque_nm": {j: round(float(np.sqrt(np.nanmean(avg[f"T_JNT_{k}"] ** 2))), 9)
                          for k, j in enumerate(["ankle", "knee", "hip", "lumbar"], start=1)},
        "reserve_samples": inv["reserve"]["samples_with_reserve"],
        "reserve_samples_per_joint": inv["reserve"]["samples_per_joint"],
        "reserve_peak_nm": inv["reserve"]["peak_nm"],
        "foot_rms_share": inv["foot_force_check"]["rms_share_of_body_weight"],
    }
    sim = json.loads((ds / "simulate" / "summary.json").read_text())["summary"]
    out["simulate"] = {
        key: {
            "stood_up": sim[key]["stood_up"]["verdict"],
            "diverged": sim[key]["diverged"]["flag"],
            "theta_rms_deg": sim[key]["errors"]["theta_rms_deg"],
            "theta_peak_deg": sim[key]["errors"]["theta_peak_deg"],
            "chair_force_rms_n": sim[key]["errors"]["chair_force_rms_n"],
            "posture_share": sim[key]["torque_shares"]["all"]["posture"],
        }
        for key in ("configured", "all_synergies_off")
    }
    runs = {f"robustness {r['label']}": r for r in sim.get("robustness") or []}
    if sim.get("paper_preset"):
        runs["paper_preset"] = sim["paper_preset"]
    for key, r in runs.items():
        out["simulate"][key] = {
            "stood_up": r["stood_up"]["verdict"], "diverged": r["diverged"]["flag"],
            "theta_rms_deg": r["errors"]["theta_rms_deg"], "theta_peak_deg": r["errors"]["theta_peak_deg"],
            "chair_force_rms_n": r["errors"]["chair_force_rms_n"], "posture_share": r["torque_shares"]["all"]["posture"]}
    if sim.get("design"):
        table = sim["gains"]["table"]
        out["design"] = {"worst_root_per_s": sim["design"]["worst_root_per_s"], "Kp_q": table[0], "Kp_dq": table[3]}
    return out


def main() -> None:
    root = HERE.parents[1]
    sys.path.insert(0, str(root))
    from sitstand_cli.chain import ChainOptions, run_subject

    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outcome = run_subject(root / "sample_data" / "synth01", Path(tmp), ChainOptions(report=False))
        if not outcome.ok:
            raise SystemExit(f"chain failed: {outcome.error}")
        summary = summarise(Path(outcome.dataset))
    GOLDEN.write_text(json.dumps(summary, indent=1) + "\n")
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
