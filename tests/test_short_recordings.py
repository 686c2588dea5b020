"""Short recordings (issue 14, item 3): a ±window that does not fit is dropped with its reason
and counted — in the results and on the screen — and `--window-s` / `[segment-phases]
window_s` set the window."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from sitstand_cli.cli import app

runner = CliRunner()
CUT_AFTER_S = 0.6  # the clip ends this long after the second seat-off: less than the 1 s window


@pytest.fixture(scope="module")
def short_subject(tmp_path_factory) -> tuple[Path, list[float]]:
    """A synthetic subject with two sit-to-stands whose recording is cut 0.6 s after the second
    seat-off (markers, EMG and force alike)."""
    import ezc3d

    from sitstand_cli.synth import MARKER_RATE_HZ, make_subject

    folder = tmp_path_factory.mktemp("subjects") / "short"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(folder, seed=1, recordings=1, repetitions=2, duration_s=16.0, check_muscles=False)
    truth = json.loads((folder / "truth.json").read_text())["recordings"][0]
    seat_off = truth["seat_off_s"]
    end_s = seat_off[1] + CUT_AFTER_S
    toml = (folder / "subject.toml").read_text()
    c3d_name = re.search(r'^file = "(.+)"$', toml, re.M).group(1)
    csv_name = re.search(r'^force_file = "(.+)"$', toml, re.M).group(1)
    c = ezc3d.c3d(str(folder / c3d_name))
    frames = int(end_s * MARKER_RATE_HZ)
    per_frame = c["data"]["analogs"].shape[2] // c["data"]["points"].shape[2]
    points = c["data"]["points"][:, :, :frames]
    analogs = c["data"]["analogs"][:, :, :frames * per_frame]
    new = ezc3d.c3d()
    for group in ("POINT", "ANALOG"):
        for key in ("RATE", "LABELS", "UNITS"):
            new["parameters"][group][key]["value"] = c["parameters"][group][key]["value"]
    new["data"]["points"] = points
    new["data"]["analogs"] = analogs
    new.write(str(folder / c3d_name))
    force = pd.read_csv(folder / csv_name)
    force[force["time"] < end_s].to_csv(folder / csv_name, index=False, float_format="%.6f")
    return folder, seat_off


def _dataset(root: Path) -> Path:
    return next(root.rglob("manifest.json")).parent


def test_window_past_the_end_is_dropped_counted_and_printed(short_subject, tmp_path):
    folder, seat_off = short_subject
    config = tmp_path / "c.toml"
    config.write_text("[segment-phases]\nwindow_s = 1.0\n[extract-synergies]\nrestarts = 2\nn_max = 6\n")
    result = runner.invoke(app, ["run", str(folder), "--out", str(tmp_path / "ds"), "--config", str(config),
                                 "--no-report"])
    assert result.exit_code == 0, result.output
    assert "1 (1 dropped)" in result.output
    assert "repetition 2" in result.output and "leaves the recording" in result.output
    ds = _dataset(tmp_path / "ds")
    reps = pd.read_parquet(ds / "phases/repetitions.parquet")
    assert reps["dropped"].tolist() == [False, True]
    reason = reps["reason"].iloc[1]
    # the force ends last at 64 Hz, the markers at 200 Hz: the window ends 0.4 s (± one sample) late
    late = float(re.search(r"ends (\d+\.\d+) s after it", reason).group(1))
    assert 1.0 - CUT_AFTER_S <= late <= 1.0 - CUT_AFTER_S + 1 / 64 + 1e-9
    summary = json.loads((ds / "manifest.json").read_text())
    ph = next(s for s in summary["steps"] if s["step"] == "segment-phases")["summary"]
    assert ph["n"] == 1 and ph["n_dropped"] == 1
    assert ph["dropped"][0]["repetition"] == 2 and ph["dropped"][0]["reason"] == reason
    assert ph["dropped"][0]["seat_off_s"] == pytest.approx(seat_off[1], abs=0.02)


def test_window_s_option_sets_the_window(short_subject, tmp_path):
    folder, seat_off = short_subject
    assert runner.invoke(app, ["ingest", str(folder), "--out", str(tmp_path / "ds")]).exit_code == 0
    ds = tmp_path / "ds"
    assert runner.invoke(app, ["filter", str(ds)]).exit_code == 0
    result = runner.invoke(app, ["segment-phases", str(ds), "--window-s", "1.5"])
    assert result.exit_code == 0, result.output
    assert "1 repetitions (1 dropped)" in result.output
    reps = pd.read_parquet(ds / "phases/repetitions.parquet")
    assert reps["dropped"].tolist() == [False, True]
    assert reps["window_start_s"].iloc[0] == pytest.approx(seat_off[0] - 1.5, abs=0.02)
    assert reps["phase2_s"].iloc[0] == 1.5
    assert "ends 0.9" in reps["reason"].iloc[1]  # 1.5 − 0.6 s past the clip's end
    fine = pd.read_parquet(ds / "phases/windows_fine.parquet")
    grid = fine.loc[fine["rep_id"] == 0, "time"].to_numpy()
    assert grid[0] == 0.0 and grid[-1] == pytest.approx(3.0) and grid.size == 3001
    # ±0.5 s cuts phase 1 (≈ 0.8 s before seat-off) off: every repetition dropped, each with its reason
    result = runner.invoke(app, ["segment-phases", str(ds), "--window-s", "0.5"])
    assert result.exit_code != 0
    assert "every repetition was dropped (2)" in result.output
    assert result.output.count("does not rise through p1") >= 2
    # the same from a config file, and a clash named in one line
    cfg = tmp_path / "c.toml"
    cfg.write_text("[segment-phases]\nwindow_s = 1.5\n")
    result = runner.invoke(app, ["segment-phases", str(ds), "--config", str(cfg), "--force"])
    assert result.exit_code == 0 and "1 repetitions (1 dropped)" in result.output
    cfg.write_text("[segment-phases]\nwindow_s = 0.5\nwindow_before_s = 0.7\n")
    result = runner.invoke(app, ["segment-phases", str(ds), "--config", str(cfg)])
    assert result.exit_code != 0 and "window_s sets the window on both sides" in result.output
    result = runner.invoke(app, ["segment-phases", str(ds), "--window-s", "-1"])
    assert result.exit_code != 0 and "window_s (--window-s)" in result.output
