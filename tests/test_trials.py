"""Issue 20, protocol 2: trial-based clips (one rise per C3D file, starting already rising, with
Seating<N>/Standing<N> events) from ``synth --layout trials`` through init, ingest and the chain
to a report: every clip a repetition, synergies found, phases inside the clips where they are."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from sitstand_cli.errors import SitstandError

CLIPS = 4


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    """The synthetic clips (muscle check off: fast), init on them (nothing edited), and the
    whole chain with the report."""
    from sitstand_cli.chain import ChainOptions, run_subject
    from sitstand_cli.io.subject_init import init_subject
    from sitstand_cli.synth import make_trials_subject

    root = tmp_path_factory.mktemp("trials")
    # issue 20's child: 14.5 kg (ingest refused it); synth's smallest height, 1.2 m; the adult
    # muscles cannot move this body (issue 21), so their check is off (fast too)
    synth = make_trials_subject(root / "synth", seed=3, clips=CLIPS, body_mass_kg=14.5, height_m=1.2,
                                check_muscles=False)
    files = sorted((root / "synth").glob("trial*.c3d")) + sorted((root / "synth").glob("trial*_force.csv"))
    init = init_subject(files, root / "S")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outcome = run_subject(root / "S", root / "D", ChainOptions(synergies={"restarts": 2, "n_max": 6}))
    assert outcome.ok, outcome.error
    return {"synth": synth, "init": init, "ds": Path(outcome.dataset), "root": root}


def test_clips_start_already_rising_with_their_events(trials):
    from sitstand_cli.plugins import choose_importer

    truth = json.loads((trials["root"] / "synth/truth.json").read_text())
    assert truth["layout"] == "trials" and len(truth["clips"]) == CLIPS
    for k, clip in enumerate(truth["clips"], start=1):
        assert 0.9 - 0.005 <= clip["duration_s"] <= 1.4 + 0.005
        # already rising: the clip starts 50–150 ms (+ one frame) after the seat-off
        assert 0.05 <= clip["start_s"] - clip["seat_off_s"] <= 0.155
        path = trials["root"] / "synth" / clip["file"]
        rec = choose_importer(path, None).read(path, {})
        # the capture's clock: the first frame is the frame the clip was cut at
        assert rec.markers.time_s[0] == pytest.approx(clip["start_s"], abs=1e-9)
        assert rec.markers.time_s[-1] == pytest.approx(clip["end_s"], abs=1e-9)
        labels = [e.label for e in rec.events]
        assert labels == [f"Seating{k}", f"Standing{k}"] + ([f"Standing{k + 1}"] if k < CLIPS else [])
        assert rec.events[-1].time_s > rec.markers.time_s[-1] or k == CLIPS  # the next trial's: after the data
        # the subject as Vicon Nexus writes it (PROCESSING:Bodymass kg, Height mm)
        assert rec.metadata["subject"]["body_mass_kg"] == pytest.approx(truth["body_mass_kg"])
        assert rec.metadata["subject"]["height_m"] == pytest.approx(truth["height_m"])


def test_init_writes_the_cycles_and_the_body(trials):
    from sitstand_cli.io.subject import load_subject

    text = trials["init"].text
    assert text.count('cycles = "events:Seating,Standing"') == CLIPS
    subject = load_subject(trials["root"] / "S")
    assert [r.cycles for r in subject.recordings] == ["events:Seating,Standing"] * CLIPS
    assert subject.body_mass_kg == 14.5  # read from the C3D, accepted (10–300 kg)
    assert subject.body_mass_kg == pytest.approx(trials["synth"].summary["body_mass_kg"])
    assert subject.height_m == pytest.approx(trials["synth"].summary["height_m"])


def test_every_clip_a_repetition_and_synergies_found(trials):
    from sitstand_cli.io.store import load_manifest, read_arrays

    ds = trials["ds"]
    truth = json.loads((trials["root"] / "synth/truth.json").read_text())
    reps = read_arrays(ds / "phases/repetitions.parquet")[0]
    assert len(reps["recording"]) == CLIPS and not reps["dropped"].any()
    assert list(reps["cycles"]) == ["events:Seating,Standing"] * CLIPS
    # the cycle is Seating → Standing of the same trial, not the next trial's Standing
    for i, clip in enumerate(truth["clips"]):
        ev = {e["label"]: e["time_s"] for e in clip["events"]}
        assert reps["window_start_s"][i] == pytest.approx(ev[f"Seating{i + 1}"], abs=1e-5)
        assert reps["cycle_end_s"][i] == pytest.approx(ev[f"Standing{i + 1}"], abs=1e-5)
    # no seat-off inside a clip that starts already rising: absent, said; phases 3 and 4 found,
    # at the true times (grid time × time_scale from the cycle start; markers 200 Hz, 5 Hz angles)
    assert np.isnan(reps["seat_off_s"]).all() and np.isnan(reps["phase2_s"]).all()
    assert all("no seat-off inside the cycle" in n for n in reps["notes"])
    real3 = reps["window_start_s"] + reps["phase3_s"] * reps["time_scale"]
    true3 = np.array([c["phase_abs_s"][2] for c in truth["clips"]])
    np.testing.assert_allclose(real3, true3, atol=0.03)
    durations = np.array([c["end_s"] - c["start_s"] for c in truth["clips"]])
    grid = read_arrays(ds / "phases/windows_fine.parquet")[0]
    D = float(grid["time"][grid["rep_id"] == 0][-1])
    assert D == pytest.approx(np.median(reps["cycle_duration_s"]), abs=1e-3) and D < durations.max()
    m = load_manifest(ds)
    steps = {s["step"]: s for s in m["steps"]}
    emg = steps["extract-synergies:emg"]["summary"]
    assert emg["repetitions"] == CLIPS and emg["n"] >= 2
    assert steps["invdyn"]["summary"]["repetitions"] == CLIPS
    assert (ds / "report/report.html").is_file()


def test_seat_off_events_took_the_wrong_events(trials, tmp_path):
    """What issue 20 saw: cut around 'seat-offs' from the events, the Standing events (this
    trial's end and the next trial's, seated again) become seat-offs whose ±1 s windows leave
    the clips: nothing is left; the events' pairing keeps every clip."""
    import shutil

    from sitstand_cli import steps

    ds = Path(shutil.copytree(trials["ds"], tmp_path / "ds"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(SitstandError, match="every repetition was dropped"):
            steps.run_segment_phases(ds, steps.PhaseParams(cycles="seat", seat_off_source="events"), force=True)
        res = steps.run_segment_phases(ds, steps.PhaseParams(cycles="events:seating,STANDING",
                                                             seat_off_source="events"), force=True)
    assert res.summary["n"] == CLIPS and res.summary["n_dropped"] == 0
    # without the subject file's cycles key, auto cuts around seat-offs: none in these clips, and
    # the message says how to cut them
    man = json.loads((ds / "manifest.json").read_text())
    for rec in man["recordings"].values():
        rec.pop("cycles")
    (ds / "manifest.json").write_text(json.dumps(man))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(SitstandError, match=r"trial01: .*--cycles whole, or --cycles events:START,END"):
            steps.run_segment_phases(ds, force=True)


def test_cli_synth_layout_option(tmp_path):
    from typer.testing import CliRunner

    from sitstand_cli.cli import app

    res = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "x"), "--layout", "clips"])
    assert res.exit_code != 0 and "--layout" in res.output and "trials" in res.output
    assert not (tmp_path / "x").exists()
    res = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "y"), "--layout", "trials", "--duration-s", "3"])
    assert res.exit_code != 0 and "--duration-s" in res.output


def test_cli_segment_phases_cycles_option(trials, tmp_path):
    import shutil

    from typer.testing import CliRunner

    from sitstand_cli.cli import app

    ds = Path(shutil.copytree(trials["ds"], tmp_path / "ds"))
    res = CliRunner().invoke(app, ["segment-phases", str(ds), "--cycles", "whole", "--force"])
    assert res.exit_code == 0, res.output
    assert "4 repetitions (0 dropped)" in res.output and "cycles (time-normalised onto" in res.output
    assert "trial01 whole" in res.output
    res = CliRunner().invoke(app, ["segment-phases", str(ds), "--cycles", "events:Seating"])
    assert res.exit_code != 0
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--cycles" in lines[0]
