"""Hand-built sitstand datasets with analytic values, for the group tests, the group golden file
and benchmarks/bench_group.py (the files `sitstand run` writes, with only the columns
`sitstand group` reads).

Each repetition's window is 0…2 s at 1 kHz with phase starts (0.2, 1.0, 1.0 + mt, 1.4 + mt) s;
over the rise (phase 1 → phase 4) every curve is a half-sine bump s(τ) = sin(π τ), τ ∈ [0, 1]:
trunk flexion = 90° − q4 = ``trunk_offset_deg`` + ``trunk_deg`` · s, θ_k = base_k + 10° · s, T_JNT_k = mass · c_k · s
(c = 0.5, −1.5, 1.2, 1.0 N·m/kg), m′ of each muscle = a_m · s. The peaks over the rise are
these amplitudes exactly (the 101-point grid holds τ = 0.5).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

MUSCLES = ("TA", "GAS", "SOL", "VAS", "ES", "RA")
TORQUE_PER_KG = (0.5, -1.5, 1.2, 1.0)
BASE_DEG = (80.0, 40.0, -60.0, -5.0)
#: Four unit synergies on MUSCLES (one subject may lack the 4th).
W_BASIS = np.array([[1, 0, 0, 0], [0.2, 1, 0, 0], [0, 0.8, 0, 0.1], [0, 0, 1, 0.3], [0, 0, 0.3, 1], [0, 0.1, 0, 0.6]], float)


def _bump(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    tau = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return np.sin(np.pi * tau)


def write_dataset(folder: Path, *, name: str, group: str, mass: float, mt_s: list[float], trunk_deg: float,
                  act: dict[str, float], trunk_offset_deg: float = 0.0, n_synergies: int = 4, seed: int = 0, condition: str = "standard",
                  subject_id: str | None = None, dropped: int = 0, extra_attrs: dict | None = None) -> Path:
    """One dataset folder ``folder/name`` (module docstring); ``mt_s`` the momentum-transfer
    duration of each kept repetition, ``dropped`` more repetitions dropped with a reason."""
    ds = Path(folder) / name
    (ds / "phases").mkdir(parents=True)
    (ds / "invdyn").mkdir()
    (ds / "synergies" / "emg").mkdir(parents=True)
    (ds / "simulate").mkdir()
    rng = np.random.default_rng(seed)
    subject = {"id": subject_id or name, "body_mass_kg": mass, "height_m": 1.75, "sex": "male", "chair_height_m": 0.5,
               "emg_muscles": list(MUSCLES), "emg_model_map": {"mapping": {m: m for m in MUSCLES}},
               "group": group, "condition": condition, "age_y": 30} | (extra_attrs or {})
    (ds / "manifest.json").write_text(json.dumps({"format": 1, "subject": subject, "steps": [], "recordings": {}}))
    reps = []
    t = np.arange(2001) / 1000.0
    fine, tq, ac = [], [], []
    for r, mt in enumerate(mt_s):
        p = (0.2, 1.0, 1.0 + mt, 1.4 + mt)
        reps.append({"recording": "sts01", "repetition": r + 1, "seat_off_s": 3.0 + 6 * r, "window_start_s": 2.0 + 6 * r,
                     "phase1_s": p[0], "phase2_s": p[1], "phase3_s": p[2], "phase4_s": p[3], "dropped": False,
                     "reason": None, "time_scale": 1.0, "rep_id": r})
        s = _bump(t, p[0], p[3])
        w = {"rep_id": r, "time": t, "q_4": np.radians(90.0 - trunk_offset_deg - trunk_deg * s)}
        w |= {f"theta_{k + 1}": np.radians(BASE_DEG[k] + 10.0 * s) for k in range(4)}
        w |= {f"emg_{m}": 0.05 + act[m] * s for m in MUSCLES}
        fine.append(pd.DataFrame(w))
        tq.append(pd.DataFrame({"rep_id": r, "time": t} | {f"T_JNT_{k + 1}": mass * TORQUE_PER_KG[k] * s for k in range(4)}))
        ac.append(pd.DataFrame({"rep_id": r, "time": t} | {f"act_{m}": act[m] * s for m in MUSCLES}))
    for d in range(dropped):
        reps.append({"recording": "sts01", "repetition": len(mt_s) + d + 1, "seat_off_s": 50.0, "window_start_s": 49.0,
                     "phase1_s": np.nan, "phase2_s": 1.0, "phase3_s": np.nan, "phase4_s": np.nan, "dropped": True,
                     "reason": "window leaves the recording", "time_scale": 1.0, "rep_id": -1})
    pd.DataFrame(reps).to_parquet(ds / "phases" / "repetitions.parquet")
    pd.concat(fine).to_parquet(ds / "phases" / "windows_fine.parquet")
    pd.concat(tq).to_parquet(ds / "invdyn" / "torques.parquet")
    pd.concat(ac).to_parquet(ds / "invdyn" / "activations.parquet")
    W = W_BASIS[:, :n_synergies] * (1 + 0.05 * rng.standard_normal((len(MUSCLES), n_synergies)))
    W = np.clip(W, 0, None)
    W /= np.linalg.norm(W, axis=0)
    pd.DataFrame({"muscle": list(MUSCLES)} | {f"W{j + 1}_{k}": W[:, j] if k == "mean" else 0.01 * np.ones(len(MUSCLES))
                                                for j in range(n_synergies) for k in ("mean", "sd")}).to_parquet(
        ds / "synergies" / "emg" / "W.parquet")
    tc = np.linspace(0, 2, 200)
    pd.DataFrame({"time": tc} | {f"C{j + 1}_{k}": (np.exp(-((tc - 0.4 * (j + 1)) / 0.2) ** 2) if k == "mean" else 0.01 * np.ones(200))
                                 for j in range(n_synergies) for k in ("mean", "sd")}).to_parquet(ds / "synergies" / "emg" / "C.parquet")
    pd.DataFrame({"repetition": [0, 0], "n": [n_synergies, n_synergies + 1], "vaf": [0.97, 0.99],
                  "r2": [0.95, 0.97]}).to_parquet(ds / "synergies" / "emg" / "fits.parquet")
    (ds / "synergies" / "emg" / "selection.json").write_text(json.dumps({"selection": {"n": n_synergies}}))
    (ds / "simulate" / "summary.json").write_text(json.dumps({"summary": {"configured": {
        "stood_up": {"verdict": True}, "errors": {"theta_rms_deg": {"ankle": 1.0, "knee": 2.0, "hip": 3.0, "lumbar": 4.0},
                                                  "chair_force_rms_n": {"Fx": 5.0, "Fz": 6.0}}}}}))
    return ds


def small_cohort(folder: Path, per_group: int = 4) -> dict:
    """Two groups of ``per_group`` hand-built datasets: 'older' has a 20 % longer momentum
    transfer (0.504 vs 0.42 s), +10° trunk flexion and (its first subject) no 4th synergy; the
    truth of every subject in the returned dict."""
    truth = {}
    for g, group in enumerate(("young", "older")):
        for i in range(per_group):
            name = f"{group}{i + 1}"
            mt = (0.42 if group == "young" else 0.504) + 0.01 * (i - (per_group - 1) / 2)
            trunk = (50.0 if group == "young" else 60.0) + 1.5 * ((i * 7 + g * 3) % 5 - 2)
            act = {m: 0.3 + 0.02 * k + 0.01 * i for k, m in enumerate(MUSCLES)}
            write_dataset(folder, name=name, group=group, mass=60.0 + 5 * i, mt_s=[mt - 0.005, mt + 0.005],
                          trunk_deg=trunk, act=act, trunk_offset_deg=0.5 * i + 0.3 * g, n_synergies=3 if (group == "older" and i == 0) else 4,
                          seed=10 * g + i, dropped=1 if i == 1 else 0)
            truth[name] = {"group": group, "momentum_transfer_s": mt, "trunk_deg": trunk + 0.5 * i + 0.3 * g,
                           "mass": 60.0 + 5 * i}
    return truth
