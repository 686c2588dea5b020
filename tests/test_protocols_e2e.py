"""Issue 20's acceptance, end to end through the CLI: for each of the four lab protocols,
files in the lab's layout (``sitstand synth --layout …`` and the shared recordings) →
``sitstand init FILES --out S`` → no edit (or only the mass and height where no file gives them)
→ ``sitstand run S`` → a report. Small subjects and fast synergy settings (restarts 2, a small
N_max, the preset gains instead of the gain design) keep the file within a few minutes on two
cores; the step defaults are tested in the steps' own files."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from conftest import shared_file
from sitstand_cli.cli import app
from sitstand_cli.io.store import load_manifest

runner = CliRunner()
FAST = '[extract-synergies]\nrestarts = 2\nn_max = 5\n[simulate]\ngains = "preset"\n'
NO_INVDYN = "no markers in the recordings; inverse dynamics needs the joint angles"
NO_EMG = "no EMG: the subject file maps no EMG channel ([emg] is empty)"


def _invoke(*args: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return runner.invoke(app, [str(a) for a in args])


def _ok(res):
    assert res.exit_code == 0, res.output
    return res


def _run(subject: Path, tmp_path: Path):
    """``sitstand run SUBJECT --out OUT`` with the fast settings: its result and the dataset
    folder."""
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    res = _ok(_invoke("run", subject, "--out", tmp_path / "out", "--config", cfg, "--workers", "1"))
    ds = tmp_path / "out" / subject.name
    assert f"report:{ds / 'report' / 'report.html'}" in "".join(res.stdout.split())  # (wrapped at 80 columns)
    return res, ds


def _skipped(stdout: str, subject: str) -> dict[str, str]:
    """The printed ``skipped: SUBJECT: STEP: REASON`` lines (one line each, never wrapped; the
    table's wrapped copy aside)."""
    return dict(re.findall(rf"^skipped: {subject}: (\S+): (.+)$", stdout, re.M))


def _summary(ds: Path) -> dict:
    return json.loads((ds / "report" / "summary.json").read_text())


# -- 1. markerless video session (OpenCap layout) ------------------------------------------------

def test_opencap_session_from_init_to_a_report(tmp_path: Path) -> None:
    _ok(_invoke("synth", "--layout", "opencap", "--out", tmp_path / "session", "--repetitions", "2"))
    _ok(_invoke("init", tmp_path / "session", "--out", tmp_path / "S"))  # nothing edited
    text = (tmp_path / "S" / "subject.toml").read_text()
    assert "body_mass_kg = 72" in text and "height_m = 1.74" in text  # from sessionMetadata.yaml
    assert len(re.findall(r"^\[\[recording\]\]", text, re.M)) == 1 and 'reference_angles = "sts01.mot"' in text
    res, ds = _run(tmp_path / "S", tmp_path)
    assert _skipped(res.stdout, "S") == {"extract-synergies:emg": NO_EMG}  # the one step skipped, with its reason
    m = load_manifest(ds)
    assert [s["step"] for s in m["steps"]] == ["ingest", "filter", "segment-phases", "invdyn",
                                              "extract-synergies:invdyn", "extract-synergies:invdyn_strength",
                                              "simulate", "report"]  # simulate ran
    summary = _summary(ds)
    assert summary["repetitions"]["n"] == 2 and summary["n_synergies"]["invdyn"] >= 1
    assert summary["simulation"] is not None
    joints = summary["reference_angles"]["joints"]
    assert set(joints) == {"ankle", "knee", "hip", "lumbar"}
    # the synthetic IK is our own θ in OpenSim's coordinates: the knee and ankle match it closely;
    # hip and lumbar differ by the pelvis frames' constant (the RMS after removing the mean is small)
    assert joints["knee"]["rms_deg"] < 1.0 and joints["ankle"]["rms_deg"] < 1.0
    assert all(j["centred_rms_deg"] < 1.0 and j["samples"] > 1000 for j in joints.values())
    html = (ds / "report" / "report.html").read_text()
    section = html[html.index('id="reference-angles"'):][:20000]
    for joint in joints:  # section 5b: one row per joint with its RMS
        assert re.search(rf"<td>{joint}</td>", section), joint
    assert "RMS (°)" in section


def test_shared_opencap_walk_session_through_init(tmp_path: Path) -> None:
    """The shared OpenCap session: one trial (TRC + its IK .mot), the mass and height from
    sessionMetadata.yaml, nothing to edit for them; it ingests as one recording."""
    folder = shared_file("external/opencap_walk/walk.trc").parent
    res = _ok(_invoke("init", folder, "--out", tmp_path / "S"))
    text = (tmp_path / "S" / "subject.toml").read_text()
    assert len(re.findall(r"^\[\[recording\]\]", text, re.M)) == 1 and 'file = "walk.trc"' in text
    assert 'reference_angles = "walk_ik.mot"' in text
    assert re.search(r"^body_mass_kg = 83 .*sessionMetadata", text, re.M)
    assert re.search(r"^height_m = 1\.86 .*sessionMetadata", text, re.M)
    left = res.stdout.split("not guessed (edit subject.toml):")[1].split("then:")[0]
    assert "body_mass_kg" not in left and "height_m" not in left
    res = _ok(_invoke("ingest", tmp_path / "S", "--out", tmp_path / "D"))
    assert "ingested 1 recording(s)" in res.stdout
    assert load_manifest(tmp_path / "D")["subject"]["body_mass_kg"] == 83


# -- 2. trial-based clips (one rise per C3D, starting mid-rise, with events) ---------------------

def test_trial_clips_from_init_to_a_report(tmp_path: Path) -> None:
    # --allow-implausible: synth's muscle check refuses the default trials body (see docs/lab_files.md)
    _ok(_invoke("synth", "--layout", "trials", "--out", tmp_path / "clips", "--repetitions", "3",
                "--allow-implausible"))
    files = sorted((tmp_path / "clips").glob("trial*"))
    _ok(_invoke("init", *files, "--out", tmp_path / "S"))  # mass and height from the C3D
    text = (tmp_path / "S" / "subject.toml").read_text()
    assert text.count('cycles = "events:Seating,Standing"') == 3
    res, ds = _run(tmp_path / "S", tmp_path)
    assert _skipped(res.stdout, "S") == {}
    reps = pd.read_parquet(ds / "phases" / "repetitions.parquet")
    kept = reps[~reps["dropped"].astype(bool)]
    assert sorted(kept["recording"]) == ["trial01", "trial02", "trial03"]  # every clip one repetition
    summary = _summary(ds)
    assert summary["repetitions"]["n"] == 3
    assert 2 <= summary["n_synergies"]["emg"] <= 5 and 2 <= summary["n_synergies"]["invdyn"] <= 5


# -- 3. EMG-only pre-cut cycles ------------------------------------------------------------------

def _assert_emg_only_run(stdout: str, subject: str) -> None:
    assert _skipped(stdout, subject) == {"invdyn": NO_INVDYN, **{
        s: f"needs the outputs of invdyn, skipped: {NO_INVDYN}"
        for s in ("extract-synergies:invdyn", "extract-synergies:invdyn_strength", "simulate")}}


def test_emg_only_files_from_init_to_a_report(tmp_path: Path) -> None:
    _ok(_invoke("synth", "--layout", "emg-only", "--out", tmp_path / "emg", "--recordings", "4"))
    _ok(_invoke("init", *sorted((tmp_path / "emg").glob("rise*.csv")), "--out", tmp_path / "S"))
    res, ds = _run(tmp_path / "S", tmp_path)
    _assert_emg_only_run(res.stdout, "S")
    assert [s["step"] for s in load_manifest(ds)["steps"]] == ["ingest", "filter", "segment-phases",
                                                               "extract-synergies:emg", "report"]
    reps = pd.read_parquet(ds / "phases" / "repetitions.parquet")
    assert set(reps["cycles"]) == {"whole"} and len(reps) == 4  # each file one repetition
    summary = _summary(ds)
    assert summary["repetitions"]["n"] == 4 and set(summary["n_synergies"]) == {"emg"}
    assert 2 <= summary["n_synergies"]["emg"] <= 5


def test_musclesynergies_raw_trial_from_init_to_a_report(tmp_path: Path) -> None:
    src = shared_file("external/musclesyneRgies/RAW_DATA_ID0012_TW_01_emg.csv")
    _ok(_invoke("init", src, src.with_name("RAW_DATA_ID0012_TW_01_cycles.csv"), "--out", tmp_path / "S"))
    res, ds = _run(tmp_path / "S", tmp_path)
    _assert_emg_only_run(res.stdout, "S")
    summary = _summary(ds)
    assert summary["repetitions"]["n"] == 5  # 6 touchdowns in the cycles file: 5 cycles
    assert set(summary["n_synergies"]) == {"emg"} and summary["n_synergies"]["emg"] >= 2


# -- 4. sensorised chair, feet plate only -------------------------------------------------------

def test_chair_feet_plate_from_init_to_a_report(tmp_path: Path) -> None:
    """The feet's vertical force in raw volts, no markers, no EMG: init leaves only the mass and
    height (no file gives them); the seat-offs come from the feet (their force rate, which needs
    no scale) within 30 ms of the truth; the unit is warned about, pointing at [force.scale]."""
    res = _ok(_invoke("synth", "--layout", "chair", "--out", tmp_path / "chair", "--recordings", "2",
                      "--repetitions", "3", "--seed", "4"))
    assert "raw volts: no [force.scale]" in " ".join(res.stdout.split())
    res = _ok(_invoke("init", *sorted((tmp_path / "chair").glob("chair*.csv")), "--out", tmp_path / "S"))
    left = res.stdout.split("not guessed (edit subject.toml):")[1].split("then:")[0]
    assert "body_mass_kg" in left and "height_m" in left
    assert not {"ankle", "knee", "asis", "posterior", "shoulder", "foot", "seat"} & set(re.findall(r"\w+", left))
    toml = tmp_path / "S" / "subject.toml"
    text = toml.read_text()
    assert "# none in the files: segment-phases finds the seat-offs from the force alone" in text
    assert "channels with signal not mapped" not in text  # the force channel is not offered as EMG
    # the only edit: the mass and height
    text = re.sub(r"^# body_mass_kg = .*$", "body_mass_kg = 70.0", text, flags=re.M)
    toml.write_text(re.sub(r"^# height_m = .*$", "height_m = 1.70", text, flags=re.M))
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    res = _ok(_invoke("run", tmp_path / "S", "--out", tmp_path / "out", "--config", cfg, "--workers", "1"))
    out, ds = " ".join(res.stdout.split()), tmp_path / "out" / "S"
    assert _skipped(res.stdout, "S") == {"extract-synergies:emg": NO_EMG, "invdyn": NO_INVDYN, **{
        s: f"needs the outputs of invdyn, skipped: {NO_INVDYN}"
        for s in ("extract-synergies:invdyn", "extract-synergies:invdyn_strength", "simulate")}}
    assert "give [force.scale] foot_Fz" in " ".join(res.stderr.split())
    assert (ds / "report" / "report.html").is_file()
    reps = pd.read_parquet(ds / "phases" / "repetitions.parquet")
    truth = json.loads((tmp_path / "chair" / "truth.json").read_text())
    for rec in truth["recordings"]:
        found = reps.loc[reps["recording"] == rec["name"], "seat_off_s"].to_numpy()
        assert found.size == 3
        np.testing.assert_allclose(found, rec["seat_off_s"], rtol=0, atol=0.030)
    assert _summary(ds)["repetitions"]["n"] == 6


def test_synth_chair_layout_refuses_the_options_it_has_not(tmp_path: Path) -> None:
    res = _invoke("synth", "--layout", "chair", "--out", tmp_path / "c", "--synergies", "3")
    assert res.exit_code == 1 and not (tmp_path / "c").exists()
    assert "--duration-s, --synergies, --sex and --muscles are not options of --layout chair" in res.stderr
    _ok(_invoke("synth", "--layout", "chair", "--out", tmp_path / "a", "--repetitions", "2", "--seed", "3"))
    _ok(_invoke("synth", "--layout", "chair", "--out", tmp_path / "b", "--repetitions", "2", "--seed", "3"))
    assert (tmp_path / "a/chair01.csv").read_bytes() == (tmp_path / "b/chair01.csv").read_bytes()  # same seed
    truth = json.loads((tmp_path / "a/truth.json").read_text())
    assert truth["volts_per_newton"] == 0.025 and len(truth["recordings"]) == 1
    assert len(truth["recordings"][0]["seat_off_s"]) == 2


@pytest.mark.parametrize("subject", ["01", "03"])
def test_eurobench_feet_plate_only_from_init_to_a_report(tmp_path: Path, subject: str) -> None:
    """The shared Eurobench chair as a feet-plate-only lab has it: a copy (in tmp_path) without
    the seat plate's columns, in its raw volts. init → the mass and height → run: the five
    seat-offs within 30 ms of the seat plate's own (SPEC §4 on the seat force, 0.025 V/N)."""
    from sitstand_cli.signals.filters import filter_force
    from sitstand_cli.signals.phases import find_seat_offs, tare_seat

    d = pd.read_csv(shared_file(f"external/eurobench_pi_bench/subject_{subject}_5sts_chair_raw_01.csv"))
    feet = d[[c for c in d.columns if not c.endswith("_seat")]]
    (tmp_path / "lab").mkdir()
    feet.to_csv(tmp_path / "lab" / "sts.csv", index=False)
    _ok(_invoke("init", tmp_path / "lab" / "sts.csv", "--out", tmp_path / "S"))
    toml = tmp_path / "S" / "subject.toml"
    text = toml.read_text()
    assert 'foot_Fz = "Fz_feet"' in text and "seat_F" not in text.split("[force]")[1].split("# seat =")[0]
    text = re.sub(r"^# body_mass_kg = .*$", "body_mass_kg = 70.0", text, flags=re.M)
    toml.write_text(re.sub(r"^# height_m = .*$", "height_m = 1.70", text, flags=re.M))
    res, ds = _run(tmp_path / "S", tmp_path)
    assert set(_skipped(res.stdout, "S")) == {"extract-synergies:emg", "invdyn", "extract-synergies:invdyn",
                                              "extract-synergies:invdyn_strength", "simulate"}
    t = d["time"].to_numpy(float)
    seat = filter_force(d["Fz_seat"].to_numpy(float) / 0.025, 1.0 / np.mean(np.diff(t)), 20.0)
    reference = find_seat_offs(t, tare_seat(seat, t, "auto")[0])
    found = pd.read_parquet(ds / "phases" / "repetitions.parquet")["seat_off_s"].to_numpy()
    assert reference.size == 5 and found.size == 5
    np.testing.assert_allclose(found, reference, rtol=0, atol=0.030)
