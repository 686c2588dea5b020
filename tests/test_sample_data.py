"""Acceptance on the committed synthetic subject (sample_data/synth01) against its ground truth:
what the chain recovers from the raw files (C3D, force CSV) compared with what was planted."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linear_sum_assignment

from conftest import SAMPLE_DATA
from sitstand_cli.constants import GRAVITY_M_S2, MUSCLES

SUBJECT = SAMPLE_DATA / "synth01"


@pytest.fixture(scope="module")
def truth() -> dict:
    npz = np.load(SUBJECT / "truth.npz")
    return {"npz": {k: npz[k] for k in npz.files}, "json": json.loads((SUBJECT / "truth.json").read_text())}


@pytest.fixture(scope="module")
def dataset(sample_chain: Path) -> Path:
    return sample_chain


def _per_rep(truth: dict, key: str) -> np.ndarray:
    return np.concatenate([truth["npz"][f"{rec}_{key}"] for rec in ("sts01", "sts02")])


def test_sample_subject_as_promised(truth: dict) -> None:
    files = {p.name: p.stat().st_size for p in SUBJECT.iterdir()}
    assert {"subject.toml", "sts01.c3d", "sts02.c3d", "sts01_force.csv", "sts02_force.csv"} <= set(files)
    assert sum(files.values()) < 20e6
    recs = truth["json"]["recordings"]
    assert len(recs) == 2 and all(len(r["phase_window_s"]) >= 5 for r in recs)
    for r in recs:  # dynamically plausible (issue 3): the muscles can produce every torque
        p = r["plausibility"]
        assert p["max_activation_needed"] < 1.0 and p["infeasible_fraction_of_samples"] == 0.0
        assert p["com_margin_heel_m"] > 0.01 and p["com_margin_toe_m"] > 0.01


def test_every_planted_repetition_found_none_invented(dataset: Path, truth: dict) -> None:
    reps = pd.read_parquet(dataset / "phases" / "repetitions.parquet")
    assert not reps["dropped"].any()
    found = reps["seat_off_s"].to_numpy()
    planted = _per_rep(truth, "seat_off_s")
    assert found.size == planted.size == 10  # stand-to-sit never counted
    assert np.max(np.abs(found - planted)) < 0.010  # s; measured ≤ 6.8 ms (filter + tare)


def test_phase_starts_within_the_bars(dataset: Path, truth: dict) -> None:
    reps = pd.read_parquet(dataset / "phases" / "repetitions.parquet")
    found = reps[["phase1_s", "phase2_s", "phase3_s", "phase4_s"]].to_numpy()
    planted = _per_rep(truth, "phase_window_s")
    err = np.abs(found - planted).max(axis=0)
    # issue 4: 30 ms for phases 1 and 4, 20 ms for phases 2 and 3 (measured 9, 0, 17, 20 ms)
    assert err[0] <= 0.030 and err[3] <= 0.030
    assert err[1] <= 0.020 and err[2] <= 0.020


def test_planted_synergies_recovered_from_emg(dataset: Path, truth: dict) -> None:
    sel = json.loads((dataset / "synergies" / "emg" / "selection.json").read_text())["selection"]
    planted = truth["npz"]["W"]  # (13, 4), unit columns
    assert sel["n"] == planted.shape[1]
    W = pd.read_parquet(dataset / "synergies" / "emg" / "W.parquet")
    assert list(W["muscle"]) == list(MUSCLES)
    est = np.column_stack([W[f"W{j + 1}_mean"] for j in range(sel["n"])])
    est = est / np.linalg.norm(est, axis=0)
    cos = planted.T @ est
    rows, cols = linear_sum_assignment(-cos)
    assert cos[rows, cols].min() >= 0.95  # issue 5


def _truth_at_detected_times(dataset: Path, truth: dict, key: str) -> tuple[np.ndarray, np.ndarray]:
    """The planted per-repetition series (R, T, k) at the instants of the DETECTED windows (which
    start at the detected seat-off − 1 s, a few ms after the planted one): the comparison of
    torques at the same moments, apart from the phase detection (tested above). Returns the
    re-timed truth and a mask (T,) of the window samples both cover."""
    reps = pd.read_parquet(dataset / "phases" / "repetitions.parquet")
    shift = reps["seat_off_s"].to_numpy() - _per_rep(truth, "seat_off_s")
    grid = truth["npz"]["window_grid_s"].astype(float)
    planted = _per_rep(truth, key).astype(float)
    out = np.stack([np.column_stack([np.interp(grid + d, grid, p[:, k], left=np.nan, right=np.nan)
                                     for k in range(p.shape[1])]) for d, p in zip(shift, planted)])
    return out, np.isfinite(out).all(axis=(0, 2))


def _rms_of_peak(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean((est - ref) ** 2, axis=0)) / np.abs(ref).max(axis=0)


def test_joint_torques_against_ground_truth(dataset: Path, truth: dict) -> None:
    """Per repetition, inverse dynamics from markers and seat force vs the planted torques at
    the same instants: issue 6's bar, under 5 % of each joint's peak, in every repetition."""
    tor = pd.read_parquet(dataset / "invdyn" / "torques.parquet")
    planted, both = _truth_at_detected_times(dataset, truth, "torque_nm")
    err = np.array([_rms_of_peak(tor[tor["rep_id"] == r][[f"T_JNT_{k}" for k in range(1, 5)]].to_numpy()[both],
                                 planted[r][both]) for r in range(planted.shape[0])])
    # measured (chain-fit angles, 5 Hz derivative low-pass): ankle ≤ 4.3 %, others ≤ 1.6 %
    assert err.max() < 0.05, np.round(100 * err, 2)


def test_average_joint_torques_against_ground_truth(dataset: Path, truth: dict) -> None:
    """The default path (the paper's): inverse dynamics of the repetitions' average kinematics and
    seat force. Its ground truth is the same computation on the planted kinematics and seat force
    (the model is exact, tests/test_skeleton.py); the mean of the planted torques differs from it
    by the averaging itself (T(mean θ) ≠ mean T(θ): 7 % of the ankle's peak), not by any
    measurement error, so it is reported (docs/filtering_and_phases.md) but not the bar."""
    from sitstand_cli.model import skeleton as sk
    from sitstand_cli.steps import _segment_params_from

    tor = pd.read_parquet(dataset / "invdyn" / "torques.parquet")
    avg = tor[tor["rep_id"] == -1]
    seg = _segment_params_from(truth["json"]["segments"])
    th, both = _truth_at_detected_times(dataset, truth, "theta")
    dth, _ = _truth_at_detected_times(dataset, truth, "dtheta")
    ddth, _ = _truth_at_detected_times(dataset, truth, "ddtheta")
    seat, _ = _truth_at_detected_times(dataset, truth, "seat_force_n")
    ref = sk.inverse_dynamics(th.mean(0)[both], dth.mean(0)[both], ddth.mean(0)[both], seg,
                              hip_force=seat.mean(0)[both])
    est = avg[[f"T_JNT_{k}" for k in range(1, 5)]].to_numpy()[both]
    err = _rms_of_peak(est, ref)
    assert err.max() < 0.05, np.round(100 * err, 2)  # measured ≈ 3.0 % ankle, ≤ 1.2 % the others


def test_predicted_ankle_reaction_matches_foot_force(dataset: Path, truth: dict) -> None:
    tor = pd.read_parquet(dataset / "invdyn" / "torques.parquet")
    planted = _per_rep(truth, "foot_force_n").astype(float).mean(axis=0)
    avg = tor[tor["rep_id"] == -1]
    pred = avg[["ankle_pred_Fx", "ankle_pred_Fz"]].to_numpy()
    weight = truth["json"]["body_mass_kg"] * GRAVITY_M_S2
    rms = np.sqrt(np.mean((pred - planted) ** 2, axis=0)) / weight
    assert rms.max() < 0.05  # issue 6: within 5 % of body weight RMS (measured 0.6 %, 2.3 %)
