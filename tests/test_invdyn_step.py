"""The invdyn step and command on a real dataset (the sample subject's chain): the paths a user
meets — per repetition, segment presets, reserves per joint, NaN windows, a missing seat force,
bad options — not only the numerical core (tests/test_invdyn.py)."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandError
from sitstand_cli.steps import InvdynParams, run_invdyn

runner = CliRunner()
WINDOWS = "phases/windows_fine.parquet"


@pytest.fixture()
def dataset(sample_chain: Path, tmp_path: Path) -> Path:
    """A private copy of the sample subject's dataset (the session's chain stays untouched)."""
    return Path(shutil.copytree(sample_chain, tmp_path / "ds"))


def _edit_windows(ds: Path, edit) -> None:
    table = pq.read_table(ds / WINDOWS)
    cols = {c: table[c].to_numpy().copy() for c in table.column_names}
    edit(cols)
    pq.write_table(pa.table(cols).replace_schema_metadata(table.schema.metadata), ds / WINDOWS)
    # as if segment-phases had written these windows: invdyn refuses an input that differs from
    # the manifest's record (docs/reliability.md)
    from sitstand_cli.io.store import load_manifest, save_manifest, sha256_file, step_entry

    manifest = load_manifest(ds)
    step_entry(manifest, "segment-phases")["outputs"][WINDOWS] = sha256_file(ds / WINDOWS)
    save_manifest(ds, manifest)


def _run(ds: Path, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_invdyn(ds, InvdynParams(**kw), force=True)
    return res, [str(w.message) for w in caught]


def test_reserves_are_counted_per_joint(dataset: Path) -> None:
    """Table 1's segments do not fit this subject: reserves appear, and the summary's per-joint
    counts are those of the stored reserve columns (the printed table shows them)."""
    res, caught = _run(dataset, per_repetition=True, segments="table1")
    tor = pd.read_parquet(dataset / "invdyn" / "torques.parquet")
    avg = tor[tor["rep_id"] == -1]
    counts = res.summary["average"]["reserve"]["samples_per_joint"]
    for k, j in enumerate(["ankle", "knee", "hip", "lumbar"], start=1):
        assert counts[j] == int((avg[f"reserve_{k}"].abs() > 0).sum())
    assert sum(counts.values()) > 0  # measured: 93 samples, all at the ankle
    per = res.summary["per_repetition"]
    assert sorted(per, key=int) == [str(r) for r in range(10)]
    for rid, r in per.items():
        sub = tor[tor["rep_id"] == int(rid)]
        assert r["reserve_samples"]["ankle"] == int((sub["reserve_1"].abs() > 0).sum())
        assert 0 < r["foot_force_rms_share_of_body_weight"]["Fz"] < 0.5
    # the segment misfit is a warning with the figures (HAT: Table 1's 0.70 m on this subject)
    assert any("segment HAT: model length 0.700 m vs measured" in w for w in caught), caught
    assert any("segment HAT" in w for w in res.warnings)


def test_nan_samples_in_one_repetition_are_skipped_counted_and_named(dataset: Path) -> None:
    def edit(cols):
        rows = np.flatnonzero(cols["rep_id"] == 3)[100:300]
        cols["theta_2"][rows] = np.nan
    _edit_windows(dataset, edit)
    res, caught = _run(dataset, per_repetition=True)
    assert res.summary["per_repetition"]["3"]["samples_skipped"] == 200
    assert res.summary["per_repetition"]["2"]["samples_skipped"] == 0
    assert res.summary["average"]["samples_skipped"] == 0  # the other repetitions fill the average
    assert any("invdyn (repetition 3): 200 of 2001 samples skipped" in w for w in caught), caught
    tor = pd.read_parquet(dataset / "invdyn" / "torques.parquet")
    assert tor.loc[tor["rep_id"] == 3, "T_JNT_1"].isna().sum() == 200


def test_a_repetition_without_kinematics_is_left_out_not_the_step(dataset: Path) -> None:
    def edit(cols):
        rows = cols["rep_id"] == 0
        for k in range(1, 5):
            cols[f"theta_{k}"][rows] = np.nan
    _edit_windows(dataset, edit)
    res, caught = _run(dataset, per_repetition=True)
    assert res.summary["repetitions_left_out"] == [0]
    assert "NaN kinematics" in res.summary["repetitions_left_out_reasons"]["0"]
    assert "0" not in res.summary["per_repetition"] and len(res.summary["per_repetition"]) == 9
    assert any("repetition 0 left out" in w for w in caught)
    assert not any("Mean of empty slice" in w for w in caught)
    tor = pd.read_parquet(dataset / "invdyn" / "torques.parquet")
    assert 0 not in set(tor["rep_id"]) and {-1, 1, 9} <= set(tor["rep_id"])


def test_no_kinematics_at_all_is_an_error(dataset: Path) -> None:
    _edit_windows(dataset, lambda cols: [cols[f"theta_{k}"].fill(np.nan) for k in range(1, 5)])
    with pytest.raises(SitstandError, match="no kinematics in the windows: invdyn needs markers"):
        run_invdyn(dataset, InvdynParams(), force=True)


def test_no_seat_force_is_estimated_from_the_foot_force(dataset: Path) -> None:
    """Without the seat force invdyn estimates it from the momentum balance (issue 14; the
    accuracy is tested in test_seatoff.py) and says so; without the foot force either, it stops."""
    _edit_windows(dataset, lambda cols: [cols[c].fill(np.nan) for c in ("seat_Fx", "seat_Fz")])
    res, caught = _run(dataset)
    assert res.summary["seat_force_source"].startswith("estimated from the whole body's momentum balance")
    assert any("seat force estimated" in w for w in caught + res.warnings)
    _edit_windows(dataset, lambda cols: [cols[c].fill(np.nan) for c in ("foot_Fx", "foot_Fz")])
    result = runner.invoke(app, ["invdyn", str(dataset), "--force"])
    assert result.exit_code == 1
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no seat force and no foot force in the windows: invdyn needs the seat force" in lines[0]


def test_command_per_repetition_and_presets(dataset: Path) -> None:
    result = runner.invoke(app, ["invdyn", str(dataset), "--per-repetition", "--segments", "table1", "--force"])
    assert result.exit_code == 0, result.output
    assert "every repetition" in result.output and "foot force vs predicted ankle reaction" in result.output
    summary = json.loads((dataset / "invdyn" / "summary.json").read_text())
    assert summary["parameters"]["segments"] == "table1" and summary["parameters"]["per_repetition"] is True
    assert summary["summary"]["segment_params"]["length_m"] == [0.5, 0.4, 0.1, 0.7]
    result = runner.invoke(app, ["invdyn", str(dataset), "--average"])
    assert result.exit_code == 0, result.output
    summary = json.loads((dataset / "invdyn" / "summary.json").read_text())
    assert summary["parameters"]["per_repetition"] is False and "per_repetition" not in summary["summary"]
    assert summary["parameters"]["segments"] == "subject"


@pytest.mark.parametrize(("args", "message"), [
    (["--viscosity", "-5"], "options: invdyn parameter viscosity_nms_per_rad (--viscosity) = -5.0: expected a number (0…100 N·m·s/rad)"),
    (["--viscosity", "nan"], "options: invdyn parameter viscosity_nms_per_rad (--viscosity) = nan: expected a number (0…100 N·m·s/rad)"),
    (["--segments", "giant"], "giant"),
])
def test_bad_options_are_one_line(dataset: Path, args: list[str], message: str) -> None:
    result = runner.invoke(app, ["invdyn", str(dataset), *args])
    assert result.exit_code == 1
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0], result.output


def test_finite_reserve_weight_is_the_penalised_problem(dataset: Path) -> None:
    """--reserve-weight w: min |m' − m|² + w|r|²; its reserves are λ/(2w), small but nonzero
    (docs/qp.md: ≈ 0.032/w N·m where the torques are attainable), and m' approaches the
    lexicographic solution as w grows."""
    lex, _ = _run(dataset)
    act_lex = pd.read_parquet(dataset / "invdyn" / "activations.parquet")
    pen, _ = _run(dataset, reserve_weight=1e4)
    act_pen = pd.read_parquet(dataset / "invdyn" / "activations.parquet")
    tor = pd.read_parquet(dataset / "invdyn" / "torques.parquet")
    assert lex.summary["average"]["reserve"]["samples_with_reserve"] == 0
    peak = np.abs(tor[[f"reserve_{k}" for k in range(1, 5)]].to_numpy()).max()
    assert 0 < peak < 1e-4  # ≈ 0.032 / w
    cols = [c for c in act_lex.columns if c.startswith("act_")]
    assert np.nanmax(np.abs(act_pen[cols].to_numpy() - act_lex[cols].to_numpy())) < 1e-3
    summary = json.loads((dataset / "invdyn" / "summary.json").read_text())
    assert summary["parameters"]["reserve_weight"] == 1e4


def test_the_repetitions_on_two_threads_are_the_loop_bit_for_bit(dataset: Path, tmp_path: Path, monkeypatch) -> None:
    """The series' QPs run on the compute threads (issue 25, sitstand_cli/parallel.py): the same
    tables bit for bit, the same summary, and the same warnings in the same order as one thread —
    with a repetition left out (no kinematics) and one with NaN samples among them."""
    import sitstand_cli.parallel as parallel

    def edit(cols):
        for k in range(1, 5):
            cols[f"theta_{k}"][cols["rep_id"] == 2] = np.nan
        cols["theta_2"][np.flatnonzero(cols["rep_id"] == 6)[100:300]] = np.nan
    _edit_windows(dataset, edit)
    out = {}
    for threads in (1, 2):
        monkeypatch.setattr(parallel, "compute_threads", lambda n=threads: n)
        res, caught = _run(dataset, per_repetition=True, segments="table1")
        tables = {p.name: p.read_bytes() for p in sorted((dataset / "invdyn").glob("*.parquet"))}
        out[threads] = res, caught, tables
    (r1, c1, t1), (r2, c2, t2) = out[1], out[2]
    assert c1 == c2 and r1.warnings == r2.warnings
    assert any("repetition 2 left out" in w for w in c1) and any("repetition 6): 200 of" in w for w in c1)
    assert json.dumps(r1.summary, sort_keys=True) == json.dumps(r2.summary, sort_keys=True)
    assert r1.summary["repetitions_left_out"] == [2]
    assert sorted(t1) == sorted(t2) == ["activations.parquet", "activations_synergy.parquet", "torques.parquet"]
    for name in t1:
        assert t1[name] == t2[name], name  # the files byte for byte: values bit for bit, metadata too
