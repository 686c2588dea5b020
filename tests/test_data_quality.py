"""Issue 15, items 1, 2, 5: bad numbers never pass silently, lost data never without a word,
implausible subjects refused (docs/data_quality.md)."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from conftest import SAMPLE_DATA, write_c3d
from sitstand_cli.cli import app
from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.steps.ingest import ingest_subject
from sitstand_cli.signals.phases import find_rises
from sitstand_cli.io.quality import fill_short_gaps
from sitstand_cli.steps import run_filter, run_segment_phases
from sitstand_cli.io.store import read_arrays
from test_ingest import make_subject

FORCE = "sts01_force.csv"


def _edit_force_rows(subj: Path, rows: dict[int, str]) -> None:
    """Replace data rows (0-based, after the header) of the force CSV."""
    path = subj / FORCE
    lines = path.read_text().splitlines()
    for i, text in rows.items():
        lines[1 + i] = text
    path.write_text("\n".join(lines) + "\n")


def _time_of_row(subj: Path, i: int) -> str:
    return (subj / FORCE).read_text().splitlines()[1 + i].split(",")[0]


# ------------------------------------------------------------------ item 1: bad numbers in a force CSV


@pytest.mark.parametrize("kind", ["nan_rows", "empty_cells", "short_rows"])
def test_missing_force_samples_are_counted_and_recorded(tmp_path: Path, kind: str) -> None:
    subj = make_subject(tmp_path / "subj")
    t = [_time_of_row(subj, i) for i in (40, 41, 42)]
    text = {"nan_rows": "{t},NaN,NaN,NaN,NaN", "empty_cells": "{t},1.0,,2.0,", "short_rows": "{t},1.0"}[kind]
    _edit_force_rows(subj, {40 + k: text.format(t=t[k]) for k in range(3)})
    with pytest.warns(SitstandWarning) as caught:
        ingest_subject(subj, tmp_path / "ds")
    msgs = [str(w.message) for w in caught]
    seat = [m for m in msgs if "'Seat_Fz' (seat_Fz)" in m]
    assert len(seat) == 1, msgs
    assert seat[0].startswith("sts01_force.csv: force channel")
    assert "3 missing sample(s) in 1 gap(s)" in seat[0] and "first at sample 41 (t = 0.375 s)" in seat[0]
    # recorded with the results: in the force file's metadata and in the manifest
    _, meta = read_arrays(tmp_path / "ds" / "recordings" / "sts01" / "force.parquet")
    assert seat[0] in meta["warnings"]
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert seat[0] in manifest["steps"][0]["warnings"]


@pytest.mark.parametrize("value, message", [
    ("inf", r"sts01_force\.csv: force channel 'Seat_Fz' \(seat_Fz\) is infinite \(inf\) at sample 11 \(t = -0\.094 s\)"),
    ("-inf", r"sts01_force\.csv: force channel 'Seat_Fz' \(seat_Fz\) is infinite \(-inf\) at sample 11"),
    ("1e300", r"sts01_force\.csv: force channel 'Seat_Fz' \(seat_Fz\) is 1e\+300 at sample 11 \(t = -0\.094 s\), "
              r"beyond 20 × the body weight of 70 kg \(13729\.3 N\); 1 sample\(s\) in all"),
    ("14000", r"is 14000 at sample 11 .* beyond 20 × the body weight"),
])
def test_absurd_force_is_an_error_naming_file_channel_sample(tmp_path: Path, value: str, message: str) -> None:
    subj = make_subject(tmp_path / "subj")
    _edit_force_rows(subj, {10: f"{_time_of_row(subj, 10)},1.0,{value},2.0,400.0"})
    with pytest.raises(SitstandError, match=message), warnings.catch_warnings():
        warnings.simplefilter("ignore", SitstandWarning)  # the importer's own note on non-finite samples
        ingest_subject(subj, tmp_path / "ds")
    assert not (tmp_path / "ds").exists()  # nothing half-written


def test_force_just_below_the_limit_is_accepted(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    _edit_force_rows(subj, {10: f"{_time_of_row(subj, 10)},1.0,13700,2.0,400.0"})  # < 20 × 70 kg × g = 13729.3 N
    ingest_subject(subj, tmp_path / "ds")


# --------------------------------------------------------------------------- item 1: garbage EMG in a C3D


def _emg_subject(tmp_path: Path, bad: float) -> Path:
    subj = make_subject(tmp_path / "subj")
    rng = np.random.default_rng(3)
    emg = 1e-4 * rng.standard_normal((2000, 13))
    emg[1234, MUSCLES.index("VAS")] = bad
    markers = 0.5 + 0.01 * rng.standard_normal((400, 9, 3))
    write_c3d(subj / "sts01.c3d", markers_m=markers,
              marker_labels=["LANK", "RANK", "LKNE", "RKNE", "LASI", "RASI", "SACR", "LSHO", "RSHO"],
              analogs=emg, analog_labels=[f"EMG_{m}" for m in MUSCLES], analog_units=["V"] * 13)
    return subj


@pytest.mark.parametrize("bad, message", [
    (1e30, r"sts01\.c3d: EMG channel 'EMG_VAS' \(VAS\) is 1e\+30 at sample 1235 \(t = 1\.234 s\), beyond "
           r"the channel's range ±10 V"),
    (np.nan, r"sts01\.c3d: EMG channel 'EMG_VAS' \(VAS\) has 1 missing sample\(s\) in 1 gap\(s\), longest 0\.001 s, "
             r"first at sample 1235 \(t = 1\.234 s\)"),
])
def test_garbage_emg_in_a_c3d_is_refused_at_ingest(tmp_path: Path, bad: float, message: str) -> None:
    subj = _emg_subject(tmp_path, bad)
    with pytest.raises(SitstandError, match=message), warnings.catch_warnings():
        warnings.simplefilter("ignore", SitstandWarning)  # the importer's own note on non-finite samples
        ingest_subject(subj, tmp_path / "ds")
    assert not (tmp_path / "ds").exists()


# -------------------------------------------------------------- item 5: implausible subjects refused


@pytest.mark.parametrize("key, old, new", [
    ("body_mass_kg", "body_mass_kg = 70.0", "body_mass_kg = 1e30"),
    ("body_mass_kg", "body_mass_kg = 70.0", "body_mass_kg = 9.9"),  # issue 20: 10–300 kg (children)
    ("height_m", "height_m = 1.75", "height_m = 1e9"),
    ("height_m", "height_m = 1.75", "height_m = 175"),
    ("chair_height_m", "chair_height_m = 0.555", "chair_height_m = 55.5"),
])
def test_implausible_subject_refused_unless_allowed(tmp_path: Path, key: str, old: str, new: str) -> None:
    subj = make_subject(tmp_path / "subj")
    toml = subj / "subject.toml"
    toml.write_text(toml.read_text().replace(old, new))
    with pytest.raises(SitstandError, match=rf"subject\.toml: subject\.{key}: .* is outside the human range "
                                           rf".*; --allow-implausible accepts it"):
        ingest_subject(subj, tmp_path / "ds")
    assert not (tmp_path / "ds").exists()
    # the CLI: one line, non-zero exit; with the flag a warning recorded with the results
    res = CliRunner().invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert res.exit_code != 0 and "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "subject.toml" in lines[0] and key in lines[0], res.output
    ok = CliRunner().invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds"), "--allow-implausible"])
    assert ok.exit_code == 0, ok.output
    assert f"subject.{key}" in ok.output and "accepted (--allow-implausible)" in ok.output  # shown
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["steps"][0]["parameters"]["allow_implausible"] is True
    assert any("--allow-implausible" in w for w in manifest["steps"][0]["warnings"])


def test_human_range_edges_accepted(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    toml = subj / "subject.toml"
    toml.write_text(toml.read_text().replace("body_mass_kg = 70.0", "body_mass_kg = 300")
                    .replace("height_m = 1.75", "height_m = 0.7"))
    ingest_subject(subj, tmp_path / "ds")


# ------------------------------------------------ items 1 and 2 through the chain, on the sample subject


def _sample_copy(tmp_path: Path) -> Path:
    if not (SAMPLE_DATA / "synth01" / "subject.toml").is_file():
        pytest.skip("sample_data/synth01 not available")
    subj = tmp_path / "synth01"
    shutil.copytree(SAMPLE_DATA / "synth01", subj, ignore=shutil.ignore_patterns("truth.*"))
    return subj


def _force_frame(subj: Path, name: str = FORCE) -> tuple[list[str], list[str]]:
    lines = (subj / name).read_text().splitlines()
    return lines[:1], lines[1:]


def _chain(subj: Path, ds: Path) -> tuple[pd.DataFrame, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ingest_subject(subj, ds)
        run_filter(ds)
        res = run_segment_phases(ds)
    reps = pd.read_parquet(ds / "phases" / "repetitions.parquet")
    assert res.summary["n_dropped"] == int(reps["dropped"].sum())
    return reps, [str(w.message) for w in caught]


def test_force_file_covering_half_the_recording(tmp_path: Path) -> None:
    """Issue 15 item 2: the seat-offs after the end of a short force file are repetitions too:
    counted as dropped with the reason, and the coverage mismatch is a warning with the spans."""
    subj = _sample_copy(tmp_path)
    head, rows = _force_frame(subj)
    cut = 64 * 17  # the force file ends at 16.98 s of the 34 s recording: seat-offs 22.3 and 28.7 s lost
    (subj / FORCE).write_text("\n".join(head + rows[:cut]) + "\n")
    reps, msgs = _chain(subj, tmp_path / "ds")
    cover = [m for m in msgs if "cover different spans" in m]
    assert len(cover) == 1 and "force (sts01_force.csv) 0.000–16.984 s (16.984 s)" in cover[0], msgs
    assert "markers (sts01.c3d) 0.000–33.995 s" in cover[0]
    r1 = reps[reps["recording"] == "sts01"]
    assert len(r1) == 5 and int(r1["dropped"].sum()) == 2  # 3 seen in the force, 2 only in the markers
    lost = r1[r1["dropped"]]
    assert lost["reason"].str.contains("outside the seat force's recording").all()
    # the markers date them: the hip rises a fraction of a second after the planted seat-offs
    rise = lost["reason"].str.extract(r"hip rising at ([0-9.]+) s")[0].astype(float).to_numpy()
    assert np.all((rise - np.array([22.336, 28.723]) > 0) & (rise - np.array([22.336, 28.723]) < 1.0))
    assert list(r1["repetition"]) == [1, 2, 3, 4, 5]
    assert not reps[reps["recording"] == "sts02"]["dropped"].any()


def test_force_gaps_filled_when_short_and_dropping_their_repetition_when_long(tmp_path: Path) -> None:
    """Issue 15 item 1: force NaN rows do not reach the windows: a 47 ms gap is interpolated by
    filter (said so); a 1 s gap across the second seat-off (9.49 s) drops that repetition."""
    subj = _sample_copy(tmp_path)
    head, rows = _force_frame(subj)

    def blank(i: int) -> str:
        return rows[i].split(",")[0] + ",,,,"

    short = range(64 * 5, 64 * 5 + 3)           # 5.000–5.031 s, 3 samples
    long = range(int(64 * 9.0), int(64 * 10.0))  # 9.0–10.0 s, 64 samples, across seat-off 2
    for i in [*short, *long]:
        rows[i] = blank(i)
    (subj / FORCE).write_text("\n".join(head + rows) + "\n")
    reps, msgs = _chain(subj, tmp_path / "ds")
    assert any("force channel 'Seat_Fz' (seat_Fz) has 67 missing sample(s) in 2 gap(s), longest 1.000 s" in m
               for m in msgs), msgs
    assert any("sts01: force: 4 gap(s) (counted per channel) of at most max_gap_s = 0.1 s interpolated linearly, "
               "4 longer" in m
               for m in msgs), msgs
    cols, _ = read_arrays(tmp_path / "ds" / "filtered" / "sts01" / "force.parquet")
    t = cols["time"]
    assert np.isfinite(cols["seat_Fz"][(t > 4.9) & (t < 5.1)]).all()
    assert np.isnan(cols["seat_Fz"][(t > 9.1) & (t < 9.9)]).all()
    r1 = reps[reps["recording"] == "sts01"]
    assert len(r1) == 5 and int(r1["dropped"].sum()) == 1, r1[["seat_off_s", "reason"]]
    reason = r1[r1["dropped"]]["reason"].iloc[0]
    assert "seen in the markers" in reason and "the seat force has a gap (NaN) there" in reason
    kept = r1[~r1["dropped"]]["seat_off_s"].to_numpy()
    np.testing.assert_allclose(kept, [3.083, 15.885, 22.336, 28.723], atol=0.01)
    windows = pd.read_parquet(tmp_path / "ds" / "phases" / "windows_fine.parquet")
    force_cols = [c for c in windows.columns if c.startswith(("seat_", "foot_"))]
    assert force_cols and np.isfinite(windows[force_cols].to_numpy()).all()


def test_force_gap_inside_a_window_drops_the_repetition(tmp_path: Path) -> None:
    """A 0.5 s gap 0.6 s after a seat-off (standing: the seat-off itself is seen) leaves NaN in
    that window: the repetition is dropped with the reason, not passed on with NaN forces."""
    subj = _sample_copy(tmp_path)
    head, rows = _force_frame(subj)
    for i in range(int(64 * 16.5), int(64 * 17.0)):  # seat-off 15.885 s, window to 16.885 s
        rows[i] = rows[i].split(",")[0] + ",NaN,NaN,NaN,NaN"
    (subj / FORCE).write_text("\n".join(head + rows) + "\n")
    reps, _ = _chain(subj, tmp_path / "ds")
    r1 = reps[reps["recording"] == "sts01"]
    assert int(r1["dropped"].sum()) == 1
    row = r1[r1["dropped"]].iloc[0]
    assert abs(row["seat_off_s"] - 15.885) < 0.01
    assert row["reason"].startswith("force gap (NaN) in the window at 16.5")


# ----------------------------------------------------------------------------------- the pieces


def test_fill_short_gaps_linear_and_bounded() -> None:
    t = np.arange(20) / 10.0
    x = np.column_stack([2.0 * t, -t])
    x[3:5, 0] = np.nan    # 0.2 s: filled
    x[8:12, 0] = np.nan   # 0.4 s: left
    x[0:2, 1] = np.nan    # at the start: left
    out, filled, left = fill_short_gaps(x, t, max_gap_s=0.2)
    assert (filled, left) == (1, 2)
    np.testing.assert_allclose(out[3:5, 0], 2.0 * t[3:5], rtol=1e-12)
    assert np.isnan(out[8:12, 0]).all() and np.isnan(out[0:2, 1]).all()


def test_find_rises_hysteresis() -> None:
    t = np.arange(0, 30, 0.005)
    z = np.full(t.shape, 0.5)
    for t0 in (5.0, 15.0):  # stand 2 s later sit down
        z += 0.4 * (np.clip((t - t0) / 0.8, 0, 1) - np.clip((t - t0 - 3.0) / 1.5, 0, 1))
    z += 0.004 * np.sin(2 * np.pi * 7 * t)  # noise-like ripple does not make rises
    z[int(16.0 / 0.005):int(16.2 / 0.005)] = np.nan
    rises = find_rises(t, z)
    np.testing.assert_allclose(rises, [5.6, 15.6], atol=0.01)
    assert find_rises(t, np.full(t.shape, 0.5) + 0.01 * np.sin(t)).size == 0


# --------------------------------------------------------------- item 2: C3D longer than 65 535 frames


def test_c3d_longer_than_a_header_can_say_is_read_whole(tmp_path: Path) -> None:
    """ezc3d writes a 70 000-frame file with the header's frame count capped at 65 535 (and no
    TRIAL:ACTUAL_END_FIELD / POINT:LONG_FRAMES) and reads back only 65 535 frames; the importer
    reads every frame and says so. Compared with the arrays written."""
    import ezc3d

    from sitstand_c3d import C3DImporter

    n = 70_000
    rng = np.random.default_rng(5)
    xyz_mm = rng.uniform(-1000, 1000, (n, 2, 3)).astype(np.float32).astype(float)
    emg = rng.normal(0, 1e-3, (n * 5, 1)).astype(np.float32).astype(float)
    path = write_c3d(tmp_path / "long.c3d", markers_m=xyz_mm / 1000.0, marker_labels=["A", "B"],
                     analogs=emg, analog_labels=["EMG"], analog_units=["V"])
    assert ezc3d.c3d(str(path))["data"]["points"].shape[-1] == 65_535  # what ezc3d alone gives
    rec = C3DImporter().read(path)
    assert rec.markers.positions_m.shape == (n, 2, 3) and rec.analogs.data.shape == (5 * n, 1)
    np.testing.assert_allclose(rec.markers.positions_m, xyz_mm / 1000.0, rtol=1e-12)
    np.testing.assert_array_equal(rec.analogs.data, emg)
    assert rec.markers.time_s[-1] == pytest.approx((n - 1) / 200.0, rel=1e-12)
    assert rec.warnings == ["long.c3d: the header says 65535 frames (327.675 s: the most a C3D header can hold) "
                            "but the file holds 70000 (350.000 s); all 70000 frames read"]
    assert rec.metadata["frames"] == n


# -------------------------------------------------------------- item 7: long synthetic recordings


def test_event_refinement_is_exact_late_in_a_long_recording() -> None:
    """The anchors of a repetition 944 s into a recording never converged: bounded Brent's
    tolerance grows with |t| (sqrt(eps)·944 s = 14 µs). Refined in local time, a maximum and a
    crossing at ~1500 s are found to 1e-9 s."""
    from sitstand_cli.synth import _refine_crossing, _refine_maximum

    t0 = 1500.000123456789
    # a flat, asymmetric maximum (as the knee's): absolute-time Brent was 4e-6 s off
    for f in (lambda t: -((t - t0) * 1e3) ** 4, lambda t: -((t - t0) * 1e3) ** 2 - ((t - t0) * 1e3) ** 3):
        assert abs(_refine_maximum(f, 1499.999, 1500.0, 1500.001) - t0) < 1e-9
    assert abs(_refine_crossing(lambda t: 0.3 * (t - t0), 1500.0, 1500.001) - t0) < 1e-9


# ------------------------------------------------- scale: long recordings a block at a time, same numbers


def test_blocked_filters_and_chain_fit_give_the_same_numbers(monkeypatch) -> None:
    """The memory bounds for 30-minute recordings (filters a block of channels at a time, the
    chain fit a block of samples at a time) must not change a single result."""
    from sitstand_cli.signals import filters, kinematics

    rng = np.random.default_rng(11)
    emg = rng.normal(0, 1e-4, (6000, 13))
    pos = np.cumsum(rng.normal(0, 1e-3, (3000, 5, 3)), axis=0)
    pos[100:110, 2] = np.nan
    q = np.deg2rad([80.0, 170.0, 90.0, 85.0]) + 0.1 * np.sin(np.linspace(0, 20, 3000))[:, None]
    pts = kinematics.sagittal_points_from_angles(q, [0.43, 0.42, 0.1, 0.4], [0.1, 0.08])
    pts = pts + rng.normal(0, 1e-3, pts.shape)
    whole = (filters.filter_emg(emg, 1000.0), filters.filter_markers(pos, 200.0)[0],
             kinematics.chain_fit_angles(pts, [0.43, 0.42, 0.1, 0.4])[0])
    monkeypatch.setattr(filters, "_BLOCK_SAMPLES", 6000 * 2)  # 2 EMG channels, 1 marker per block
    monkeypatch.setattr(kinematics, "_FIT_BLOCK", 700)
    blocked = (filters.filter_emg(emg, 1000.0), filters.filter_markers(pos, 200.0)[0],
               kinematics.chain_fit_angles(pts, [0.43, 0.42, 0.1, 0.4])[0])
    for a, b in zip(whole, blocked):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=0)


def test_run_passes_allow_implausible_to_ingest(tmp_path: Path) -> None:
    from sitstand_cli.chain import ChainOptions, run_subject

    subj = make_subject(tmp_path / "subj")
    toml = subj / "subject.toml"
    toml.write_text(toml.read_text().replace("height_m = 1.75", "height_m = 1e9"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        refused = run_subject(subj, tmp_path / "a", ChainOptions(report=False))
        allowed = run_subject(subj, tmp_path / "b", ChainOptions(report=False, allow_implausible=True))
    assert not refused.ok and "subject.height_m" in refused.error and refused.steps.get("ingest") == "failed"
    assert allowed.steps.get("ingest") == "done"  # the fixture has no sit-to-stand: a later step fails


def test_batched_capacity_lp_equals_one_lp_per_sample(monkeypatch) -> None:
    """synth's muscle-capacity check solves its per-sample LPs as one block-diagonal LP (15×
    faster): the same peaks and activations' residuals as sample by sample, and an infeasible
    sample in a batch still gives inf (and its bounded-fit residual) without spoiling the rest."""
    from sitstand_cli import synth
    from sitstand_cli.model.muscles import load_muscle_params

    mp = load_muscle_params()
    t = np.linspace(0, 2, 60)
    th = np.column_stack([np.full_like(t, 1.3), -1.4 + 0.3 * np.sin(t), 1.0 + 0.2 * t, -0.1 * t])
    dth = np.column_stack([np.zeros_like(t), 0.3 * np.cos(t), np.full_like(t, 0.2), np.full_like(t, -0.1)])
    tau = np.column_stack([10 * np.sin(3 * t), -20 + 5 * t, 30 * np.cos(t), 15 + 0 * t])
    tau[17] = [5e4, 0, 0, 0]  # no muscle can produce this
    monkeypatch.setattr(synth.capacity, "_LP_BATCH", 25)
    batched = synth.muscle_capacity(th, dth, tau, mp)
    monkeypatch.setattr(synth.capacity, "_LP_BATCH", 1)
    single = synth.muscle_capacity(th, dth, tau, mp)
    assert np.isinf(batched["peak"][17]) and np.isinf(single["peak"][17])
    ok = np.isfinite(single["peak"])
    assert ok.sum() == 59
    np.testing.assert_allclose(batched["peak"][ok], single["peak"][ok], rtol=1e-7)
    assert np.abs(batched["residual_nm"][ok]).max() < 1e-6
    np.testing.assert_allclose(batched["residual_nm"][17], single["residual_nm"][17], rtol=1e-6)
