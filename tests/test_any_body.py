"""Issue 21 acceptance on two bodies: a heavy adult and a child made by synth with the muscles
scaled to them, then ingest → filter → segment-phases → invdyn: the muscles invdyn used are the
packaged ones scaled by the rule (docs/model.md), and it needs no reserve torque beyond 5 % of
the peak joint torque (with the unscaled muscles the 110 kg body's motion was not producible).

The 25 kg child needs the joint viscosity scaled with the body too (measured with SPEC's
10 N·m·s/rad for every body: reserve 11 N·m at the hip, 30 % of its 37 N·m peak — the viscosity
took −38 N·m of its hip torque at t = 1.40 s; docs/model.md)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from sitstand_cli import synth
from sitstand_cli.model import muscles as mu
from sitstand_cli.steps import ingest_subject, run_filter, run_invdyn, run_segment_phases


@pytest.mark.parametrize("seed,mass,height,sex", [(9, 110.0, 1.80, "male"), (11, 25.0, 1.25, "male")])
def test_body_needs_no_reserve_with_its_scaled_muscles(tmp_path: Path, seed, mass, height, sex) -> None:
    res = synth.make_subject(tmp_path / "subj", seed=seed, body_mass_kg=mass, height_m=height, sex=sex,
                             recordings=1, repetitions=3)
    p = res.summary["recordings"][0]["plausibility"]
    assert p["max_activation_needed"] < 1.0 and p["max_residual_torque_nm"] < 1e-6
    ds = tmp_path / "ds"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the chain's notes (e.g. estimated quantities) are not under test here
        ingest_subject(res.out_dir, ds)
        run_filter(ds)
        run_segment_phases(ds)
        run_invdyn(ds)
    summ = json.loads((ds / "invdyn" / "summary.json").read_text())
    used = summ["muscle_params"]
    ref = mu.load_muscle_params()
    np.testing.assert_allclose(used["fmax_n"], ref.fmax_n * mass / 75.1646, rtol=1e-12)
    np.testing.assert_allclose(used["length_m"], ref.length_m * height / 1.80, rtol=1e-12)
    np.testing.assert_allclose(used["moment_arm_m"], ref.moment_arm_m * height / 1.80, rtol=1e-12)
    assert used["scaling"]["body_mass_kg"] == mass and used["scaling"]["sex"] == sex
    # the joint viscosity scales as the torque capacity: 10 N·m·s/rad × (m h) / (75.16 kg × 1.80 m)
    assert summ["viscosity_nms_per_rad_used"] == pytest.approx(10.0 * mass * height / (75.1646 * 1.80), rel=1e-12)
    avg = summ["summary"]["average"]
    peak = max(abs(v) for v in avg["peak_torque_nm"].values())
    reserve = max(abs(v) for v in avg["reserve"]["peak_nm"].values())
    assert reserve <= 0.05 * peak, f"reserve {reserve:.2f} N·m vs peak torque {peak:.1f} N·m"


@pytest.fixture(scope="module", params=[(9, 110.0, 1.80, "male"), (11, 25.0, 1.25, "child")], ids=["110kg", "child25kg"])
def panel_body(request, tmp_path_factory):
    """The default chain (no report) on a body of issue 21's panel, as benchmarks/bench_bodies.py
    runs it (one recording of 5 repetitions here, to keep the test short)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_bodies import measure

    seed, mass, height, sex = request.param
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        row = measure(seed, mass, height, sex, tmp_path_factory.mktemp(f"body{seed}"), 1, 5)
    assert "error" not in row, row.get("error")
    return row


def test_panel_body_stands_with_a_margin_and_no_reserve(panel_body) -> None:
    """Issue 21's bars but the tracking: it stands, with gains x0.8 and x1.2 too, designed worst
    root < -0.2 1/s, posture-PID share < 0.30, invdyn's reserve <= 5 % of the peak joint torque."""
    r = panel_body
    assert r["stood"] and r["gains_0.8"] and r["gains_1.2"], r
    assert r["worst_root"] < -0.2, r
    assert r["posture_share"] < 0.30, r
    assert r["reserve_share"] <= 0.05, r


def test_panel_body_tracks_within_5_degrees(panel_body) -> None:
    """Issue 21's tracking bar, RMS < 5° at every joint. The 25 kg child's lumbar was 10.5° (2 x 5
    panel) with the drive's trapezoids fitted row by row; with the drive's weights and trapezoids
    fitted together it is 3.2° (issue 21 item 4, docs/synergies.md *Trapezoids*)."""
    assert max(panel_body["rms_deg"].values()) < 5.0, panel_body["rms_deg"]


@pytest.fixture(scope="module")
def child_40kg(tmp_path_factory):
    """Seed 12 of the panel (40 kg, 1.45 m child) as benchmarks/bench_bodies.py runs it (2 x 5
    repetitions: with one recording of 5 its diagonal design already reaches -0.43 1/s)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_bodies import measure

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        row = measure(12, 40.0, 1.45, "child", tmp_path_factory.mktemp("body12"), 2, 5)
    assert "error" not in row, row.get("error")
    return row


def test_child_40kg_meets_every_bar(child_40kg) -> None:
    """Issue 21's bars on seed 12 (40 kg child), whose drive postures could not be stabilised with
    diagonal gains before the drive's weights and trapezoids were fitted together (+0.58 1/s,
    docs/simulate.md). Since that fix its diagonal design reaches the margin (measured -0.296 1/s),
    so ``auto`` keeps it; where it did not, ``auto`` designs the coupled structure (K_q̇
    tridiagonal; tests/test_gaindesign_coupled.py) — measured on the old drive -0.477 1/s. Either
    way every bar holds: stands (gains x0.8 and x1.2 too), worst root < -0.2 1/s, RMS < 5 deg,
    posture-PID share < 0.30, no reserve beyond 5 % of the peak joint torque."""
    r = child_40kg
    assert r["structure"] in ("diagonal", "coupled"), r
    assert r["stood"] and r["gains_0.8"] and r["gains_1.2"], r
    assert r["worst_root"] < -0.2, r
    assert max(r["rms_deg"].values()) < 5.0, r["rms_deg"]
    assert r["posture_share"] < 0.30, r
    assert r["reserve_share"] <= 0.05, r
