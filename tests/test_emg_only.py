"""Issue 20, protocol 3 (EMG-only pre-cut cycles) and item 2 (the chain without EMG): cycle-times
files, subjects without mass/height, `init` on EMG-only files (spellings, sides, live channels),
`run` skipping the steps whose inputs are absent, raw EMG given to `extract-synergies --table`,
Latin-1 text in `inspect`, and `synth --layout emg-only`. Each test reproduces the shape of
the failure the issue reports."""

from __future__ import annotations

import json
import re
import shutil
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import shared_file
from sitstand_cli.cli import app
from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.io.cycles import CYCLE_END, CYCLE_START, cycle_events, is_cycle_file, pair_cycle_files, read_cycles
from sitstand_cli.io.store import load_manifest, read_arrays, save_manifest
from sitstand_cli.io.subject import load_subject
from sitstand_cli.recording import Recording, Stream

runner = CliRunner()
FAST = {"synergies": {"restarts": 2, "n_max": 5}}


def _invoke(*args: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return runner.invoke(app, list(args))


def _emg_csv(path: Path, labels: list[str], duration_s: float = 3.0, rate_hz: float = 1000.0, seed: int = 0) -> Path:
    """A raw-EMG CSV without a units row (header: time and the labels)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    data = rng.normal(0.0, 0.1, (t.size, len(labels))) * (1.0 + np.sin(2 * np.pi * t / 1.0)[:, None] ** 2)
    np.savetxt(path, np.column_stack([t, data]), fmt="%.6g", delimiter=",", header="time," + ",".join(labels),
               comments="")
    return path


# -- cycle-times files --------------------------------------------------------------------------

def test_cycles_file_of_touchdowns_gives_one_cycle_per_pair_of_rows(tmp_path: Path) -> None:
    """musclesyneRgies' shape: touchdown and lift-off columns, one row per touchdown; cycle i
    runs from touchdown i to touchdown i+1; a duplicated row is dropped with a note."""
    f = tmp_path / "T01_cycles.csv"
    f.write_text("stance_start_s,swing_start_s\n1.414,2.074\n2.448,3.115\n2.448,3.115\n3.488,4.141\n4.515,5.168\n")
    assert read_cycles(f) == [(1.414, 2.448), (2.448, 3.488), (3.488, 4.515)]
    events, notes = cycle_events(f, "T01_cycles.csv")
    starts = [e.time_s for e in events if e.label == CYCLE_START]
    ends = [e.time_s for e in events if e.label == CYCLE_END]
    assert starts == [1.414, 2.448, 3.488] and ends == [2.448, 3.488, 4.515]  # start_i for i < n-1, end at t_{i+1}
    # at a shared touchdown the previous cycle's end comes before the next one's start
    assert [(e.label, e.time_s) for e in events[1:3]] == [(CYCLE_END, 2.448), (CYCLE_START, 2.448)]
    assert notes == ["T01_cycles.csv: 1 row(s) repeat the previous cycle start: dropped (a cycle of zero length)"]


def test_cycles_file_with_ends_and_in_ms(tmp_path: Path) -> None:
    f = tmp_path / "a_cycles.csv"
    f.write_text("onset_ms;offset_ms\n100;1900\n2500;4400\n")
    assert read_cycles(f) == [(0.1, 1.9), (2.5, 4.4)]  # semicolon-delimited, ms, one row per cycle


@pytest.mark.parametrize("text, message", [
    ("start_s\n2.0\n1.0\n", r"line 3, column 'start_s': 1 s comes before the previous row's 2 s"),
    ("start_s\n2.0\n", r"holds 1 distinct start time\(s\)"),
    ("start_s\n2.0\nabc\n", r"line 3, column 'start_s': expected a time in seconds, found 'abc'"),
    ("start_s,end_s\n2.0,1.0\n", r"line 2: the cycle ends at 1 s, not after its start 2 s"),
    ("start_s\n", r"expected a header line and at least one row"),
])
def test_bad_cycles_file_is_one_line(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "x_cycles.csv"
    f.write_text(text)
    with pytest.raises(SitstandError, match=message) as err:
        read_cycles(f)
    assert str(err.value).startswith(str(f)) and "\n" not in str(err.value)


def test_cycles_files_pair_with_their_recording_by_stem() -> None:
    names = ["RAW_DATA_ID0012_TW_01_emg.csv", "RAW_DATA_ID0012_TW_01_cycles.csv", "s2.csv", "s2_cycles.csv",
             "lonely_cycles.csv", "s3.c3d"]
    assert [n for n in names if is_cycle_file(n)] == ["RAW_DATA_ID0012_TW_01_cycles.csv", "s2_cycles.csv",
                                                      "lonely_cycles.csv"]
    assert pair_cycle_files(names) == {"RAW_DATA_ID0012_TW_01_cycles.csv": "RAW_DATA_ID0012_TW_01_emg.csv",
                                       "s2_cycles.csv": "s2.csv"}


# -- ingest: EMG-only subjects ------------------------------------------------------------------

def _emg_only_subject(folder: Path, *, mass: bool = False, cycles: str | None = None, markers: bool = False) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    _emg_csv(folder / "trial_emg.csv", ["RectFemR", "TibAntR", "SolR"], duration_s=6.0)
    rec = 'file = "trial_emg.csv"\n' + (f'cycles_file = "{cycles}"\n' if cycles else "")
    (folder / "subject.toml").write_text(
        "format = 1\n[subject]\nid = \"e1\"\n" + ("body_mass_kg = 60.0\nheight_m = 1.6\n" if mass else "")
        + "[[recording]]\n" + rec + '[emg]\nRF = "RectFemR"\nTA = "TibAntR"\nSOL = "SolR"\n'
        + ('[markers]\nankle = ["LANK"]\n' if markers else ""))
    return folder


def test_emg_only_subject_ingests_without_mass_and_height(tmp_path: Path) -> None:
    """The issue: "ingest required mass and height for EMG-only work"."""
    subj = _emg_only_subject(tmp_path / "s")
    assert load_subject(subj).body_mass_kg is None and load_subject(subj).height_m is None
    res = _invoke("ingest", str(subj), "--out", str(tmp_path / "ds"))
    assert res.exit_code == 0, res.output
    m = load_manifest(tmp_path / "ds")
    assert m["subject"]["body_mass_kg"] is None and m["subject"]["height_m"] is None
    assert m["recordings"]["trial_emg"]["streams"] == ["emg"]
    # as soon as the file maps markers (or forces), the body is required again: one line naming the key
    subj2 = _emg_only_subject(tmp_path / "s2", markers=True)
    with pytest.raises(SitstandError, match=r"subject\.body_mass_kg: missing \(a number is required\)"):
        load_subject(subj2)


def test_invdyn_and_simulate_say_the_body_is_missing(tmp_path: Path) -> None:
    from sitstand_cli.steps import run_invdyn, run_simulate

    ds = tmp_path / "ds"
    ds.mkdir()
    save_manifest(ds, {"format": 1, "subject": {"id": "e1", "body_mass_kg": None, "height_m": None}, "steps": []})
    for run, step in ((run_invdyn, "invdyn"), (run_simulate, "simulate")):
        with pytest.raises(SitstandError) as err:
            run(ds)
        assert str(err.value) == (f"{ds}: '{step}' needs the subject's body_mass_kg and height_m: the subject file "
                                  "gives none (add them under [subject] in subject.toml and run 'sitstand ingest' again)")
    res = _invoke("invdyn", str(ds))
    assert res.exit_code == 1 and len(res.stderr.strip().splitlines()) == 1 and "needs the subject's" in res.stderr


def test_cycles_file_becomes_the_recordings_events_at_ingest(tmp_path: Path) -> None:
    subj = _emg_only_subject(tmp_path / "s", cycles="trial_cycles.csv")
    (subj / "trial_cycles.csv").write_text("stance_start_s,swing_start_s\n0.5,1.1\n1.6,2.2\n2.7,3.3\n3.8,4.4\n")
    res = _invoke("ingest", str(subj), "--out", str(tmp_path / "ds"))
    assert res.exit_code == 0, res.output
    cols, meta = read_arrays(tmp_path / "ds" / "recordings" / "trial_emg" / "events.parquet")  # where C3D events go
    assert list(cols["label"]) == [CYCLE_START, CYCLE_END, CYCLE_START, CYCLE_END, CYCLE_START, CYCLE_END]
    np.testing.assert_allclose(cols["time_s"], [0.5, 1.6, 1.6, 2.7, 2.7, 3.8], rtol=0, atol=1e-12)
    assert meta["cycles_file"]["path"] == "trial_cycles.csv" and meta["cycles"] == 3
    m = load_manifest(tmp_path / "ds")
    assert m["recordings"]["trial_emg"]["extras"] == ["events"]
    assert "trial_cycles.csv" in m["steps"][0]["inputs"]  # hashed: an edited cycles file redoes ingest
    # segment-phases' reader of the recording's events sees them
    from sitstand_cli.steps.phases import _recording_events

    found = _recording_events(tmp_path / "ds", "trial_emg", m["recordings"]["trial_emg"])
    assert [lab for lab, _ in found].count(CYCLE_START) == 3


def test_cycles_outside_the_recording(tmp_path: Path) -> None:
    subj = _emg_only_subject(tmp_path / "s", cycles="trial_cycles.csv")
    (subj / "trial_cycles.csv").write_text("start_s\n4.0\n5.0\n7.5\n")  # the file lasts 6 s
    from sitstand_cli.steps import ingest_subject

    def ingest(out: str) -> list[str]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SitstandWarning)  # the muscle map's notes; returned as well
            return [w for w in ingest_subject(subj, tmp_path / out).warnings if w.startswith("trial_cycles")]

    assert ingest("ds") == ["trial_cycles.csv: 1 cycle time(s) outside the recording 'trial_emg' (0.000–5.999 s), "
                            "first 7.500 s: those cycles cannot be analysed"]
    (subj / "trial_cycles.csv").write_text("start_ms\n4000\n5000\n")  # ms read as ms: inside
    assert ingest("ds2") == []
    (subj / "trial_cycles.csv").write_text("start_s\n40\n50\n")
    with pytest.raises(SitstandError, match=r"^trial_cycles\.csv: no cycle time lies within the recording 'trial_emg'"):
        ingest("ds3")


# -- the chain skips what the subject lacks -----------------------------------------------------

def _manifest(ds: Path, streams: list[str], *, emg: bool = True, body: bool = True) -> Path:
    ds.mkdir()
    save_manifest(ds, {"format": 1, "steps": [],
                       "subject": {"id": "x", "body_mass_kg": 70.0 if body else None, "height_m": 1.7 if body else None,
                                   "emg_map": {"TA": "EMG_TA"} if emg else {}},
                       "recordings": {"r1": {"role": "sts", "streams": streams}}})
    return ds


def test_absent_inputs_name_each_skipped_step(tmp_path: Path) -> None:
    from sitstand_cli.chain import absent_inputs

    no_emg = absent_inputs(_manifest(tmp_path / "a", ["force", "markers"], emg=False))
    assert no_emg == {"extract-synergies:emg": "no EMG: the subject file maps no EMG channel ([emg] is empty)"}
    emg_only = absent_inputs(_manifest(tmp_path / "b", ["emg"], body=False))
    why = "no markers in the recordings; inverse dynamics needs the joint angles"
    assert emg_only == {"invdyn": why,
                        "extract-synergies:invdyn": f"needs the outputs of invdyn, skipped: {why}",
                        "extract-synergies:invdyn_strength": f"needs the outputs of invdyn, skipped: {why}",
                        "simulate": f"needs the outputs of invdyn, skipped: {why}"}
    no_body = absent_inputs(_manifest(tmp_path / "c", ["emg", "markers", "force"], body=False))
    assert no_body["invdyn"] == "no body_mass_kg and height_m in subject.toml; inverse dynamics needs the body"
    no_force = absent_inputs(_manifest(tmp_path / "d", ["emg", "markers"]))
    assert no_force["invdyn"] == "no seat or foot force in the recordings; inverse dynamics needs one"
    assert absent_inputs(_manifest(tmp_path / "e", ["emg", "markers", "force"])) == {}


def test_run_without_emg_goes_on_to_the_report(tmp_path: Path) -> None:
    """Protocol 1's failure: `run` on a subject without EMG stopped at "extract-synergies:emg: …
    no muscle activity to factorise". Now that step is skipped with one reason and the chain
    goes on: invdyn (all muscles free), the synergies of m′, simulate and the report."""
    from sitstand_cli.synth import make_subject

    subj = tmp_path / "noemg"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(subj, seed=1, recordings=1, repetitions=2, duration_s=16.0, check_muscles=False)
    text = (subj / "subject.toml").read_text(encoding="utf-8")
    (subj / "subject.toml").write_text(re.sub(r"\[emg\].*?(?=\[markers\])", "", text, flags=re.S), encoding="utf-8")
    cfg = tmp_path / "fast.toml"
    cfg.write_text("[extract-synergies]\nrestarts = 2\nn_max = 5\n")
    res = _invoke("run", str(subj), "--out", str(tmp_path / "out"), "--config", str(cfg), "--workers", "1")
    assert res.exit_code == 0, res.output
    reason = "no EMG: the subject file maps no EMG channel ([emg] is empty)"
    assert f"skipped: noemg: extract-synergies:emg: {reason}" in " ".join(res.stdout.split())
    ds = tmp_path / "out" / "noemg"
    m = load_manifest(ds)
    assert m["chain_skipped"] == {"extract-synergies:emg": reason}
    done = {s["step"] for s in m["steps"]}
    assert {"invdyn", "extract-synergies:invdyn", "extract-synergies:invdyn_strength", "simulate", "report"} <= done
    assert "extract-synergies:emg" not in done
    inv = json.loads((ds / "invdyn" / "summary.json").read_text())
    emap = inv["summary"]["emg_model_map"]
    assert emap["free"] == list(MUSCLES) and emap["feeds"] == {}  # no EMG: every model muscle free in the QP
    assert not any("no EMG in the windows" in w for w in inv["warnings"])
    summary = json.loads((ds / "report" / "summary.json").read_text())
    assert summary["provenance"]["skipped"] == {"extract-synergies:emg": reason}
    assert set(summary["n_synergies"]) == {"invdyn", "invdyn_strength"}
    html = (ds / "report" / "report.html").read_text(encoding="utf-8")
    assert html.count("Skipped by <code>sitstand run</code> (inputs absent): <code>extract-synergies:emg</code>") == 2


def test_run_with_markers_and_emg_but_no_force_reports_the_emg_synergies(tmp_path: Path) -> None:
    """The other branch of the chain: invdyn cannot run (no seat or foot force), so it, the m′
    synergies and simulate are skipped; the report shows the EMG synergies and the phases."""
    from sitstand_cli.chain import ChainOptions, run_subject
    from sitstand_cli.synth import make_subject

    subj = tmp_path / "noforce"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(subj, seed=1, recordings=1, repetitions=2, duration_s=16.0, check_muscles=False)
    text = (subj / "subject.toml").read_text(encoding="utf-8")
    text = re.sub(r"force_file = .*\n", "", re.sub(r"\[force\].*", "", text, flags=re.S))
    (subj / "subject.toml").write_text(text, encoding="utf-8")
    outcome = run_subject(subj, tmp_path / "out", ChainOptions(**FAST, report=True))
    assert outcome.ok, outcome.error
    why = "no seat or foot force in the recordings; inverse dynamics needs one"
    assert outcome.skipped["invdyn"] == why and set(outcome.skipped) == {
        "invdyn", "extract-synergies:invdyn", "extract-synergies:invdyn_strength", "simulate"}
    assert {s for s, v in outcome.steps.items() if v == "skipped"} == set(outcome.skipped)
    assert outcome.results["n_synergies_emg"] is not None and outcome.results["stood_up"] is None
    summary = json.loads((Path(outcome.dataset) / "report" / "summary.json").read_text())
    assert set(summary["n_synergies"]) == {"emg"} and summary["warnings"]["report"] == []
    assert summary["report"]["sections"] == {"synergy-count": True, "synergies": True, "simulation": False,
                                             "controller": False, "stick-figure": False, "phases": True,
                                             "invdyn": False, "torque-shares": False, "provenance": True,
                                             "reference-angles": False}


def test_report_of_an_emg_only_dataset_notes_the_skipped_steps(tmp_path: Path) -> None:
    """What the report shows of a dataset whose invdyn, m′ synergies and simulate were skipped."""
    from sitstand_cli.report import build_report

    ds = _manifest(tmp_path / "ds", ["emg"], body=False)
    m = load_manifest(ds)
    m["chain_skipped"] = {"invdyn": "no markers", "simulate": "needs the outputs of invdyn, skipped: no markers"}
    save_manifest(ds, m)
    res = build_report(ds, ds / "report" / "report.html", timestamp="2026-01-01T00:00:00Z", figure_workers=1)
    html = res.html.read_text(encoding="utf-8")
    inv = html.split('<section id="invdyn">')[1].split("</section>")[0]
    assert "Skipped by <code>sitstand run</code> (inputs absent): <code>invdyn</code>: no markers." in inv
    sim = html.split('<section id="simulation">')[1].split("</section>")[0]
    assert "<code>simulate</code>: needs the outputs of invdyn, skipped: no markers." in sim
    assert not res.sections["invdyn"] and not res.sections["simulation"]
    assert json.loads(res.summary.read_text())["provenance"]["skipped"] == m["chain_skipped"]
    # an earlier run's synergies of a source `run` now skipped are not shown as this run's
    (ds / "synergies" / "invdyn").mkdir(parents=True)
    rows = [{"n": n, "mean": 0.7 + 0.05 * n, "sd": 0.01, "count": 3} for n in (1, 2, 3, 4)]
    (ds / "synergies" / "invdyn" / "selection.json").write_text(json.dumps({"selection": {"n": 3, "summary": rows}}))
    res = build_report(ds, ds / "report" / "report.html", timestamp="2026-01-01T00:00:00Z", figure_workers=1)
    assert json.loads(res.summary.read_text())["n_synergies"] == {"invdyn": 3}  # shown while not skipped
    m["chain_skipped"]["extract-synergies:invdyn"] = "needs the outputs of invdyn, skipped: no markers"
    save_manifest(ds, m)
    res = build_report(ds, ds / "report" / "report.html", timestamp="2026-01-01T00:00:00Z", figure_workers=1)
    assert not res.sections["synergy-count"] and json.loads(res.summary.read_text())["n_synergies"] == {}


# -- init on EMG-only files ---------------------------------------------------------------------

@pytest.mark.parametrize("label, side, model", [
    ("RectFemL", "L", "RF"), ("VastusMedR", "R", "VAS"), ("VastusLatL", "L", "VAS"), ("HamLatL", "L", "BFL"),
    ("HamMedR", "R", "BFL"), ("BicFemL", "L", "BFL"), ("SemiTendR", "R", "BFL"), ("GastroMedR", "R", "GAS"),
    ("GastroLatL", "L", "GAS"), ("SolL", "L", "SOL"), ("TibAntL", "L", "TA"), ("L_TibAnt", "L", "TA"),
    ("r-soleus", "R", "SOL"), ("GlutMaxR", "R", "GMA"), ("ErectorSpinaeL", "L", "ES"), ("RectAbdR", "R", "RA"),
    ("rectfem_l", "L", "RF"), ("TIBANTR", "R", "TA"), ("Sol", None, "SOL"), ("GlutMedL", "L", None),
])
def test_init_knows_the_common_emg_spellings_with_sides(label: str, side: str | None, model: str | None) -> None:
    """The issue: "init guessed no EMG (only TibAnt is a known spelling; a trailing L/R is not split off)"."""
    from sitstand_cli.io.muscle_map import resolve_model_map
    from sitstand_cli.io.subject_init import _emg_name

    readings = _emg_name(label)
    assert readings, label
    got_side, name, got_model = readings[0]
    assert (got_side, got_model) == (side, model)
    mapped = resolve_model_map([name])
    assert mapped.mapping[name] == model  # the muscle map at ingest agrees with init


def _analog_rec(labels: list[str], units: str = "", flat: tuple[str, ...] = ()) -> Recording:
    rng = np.random.default_rng(0)
    data = rng.normal(size=(500, len(labels)))
    for lab in flat:
        data[:, labels.index(lab)] = 0.0
    rec = Recording(path=Path("x.csv"))
    rec.analogs = Stream(2000.0, np.arange(500) / 2000.0, data, list(labels), [units] * len(labels))
    return rec


def test_init_on_emg_only_files_asks_for_no_markers(tmp_path: Path) -> None:
    """The issue: init "asked for markers 'required by segment-phases'" on EMG-only CSV files."""
    from sitstand_cli.synth import make_emg_only

    files = make_emg_only(tmp_path / "lab", seed=3, recordings=2)
    res = _invoke("init", *map(str, files.files), "--out", str(tmp_path / "s"))
    assert res.exit_code == 0, res.output
    assert "not guessed" not in res.stdout  # nothing left to fill in: no markers, force, mass or height needed
    text = (tmp_path / "s" / "subject.toml").read_text(encoding="utf-8")
    assert text.count("NOT GUESSED") == 1 and "required by segment-phases" not in text  # only the header's legend
    cfg = tomllib.loads(text)
    assert cfg["markers"] == {} and cfg.get("force", {}) == {} and "body_mass_kg" not in cfg["subject"]
    assert {k: v for k, v in cfg["emg"].items() if k in ("TA", "GAS", "SOL", "RF", "BFL", "GMA")} == {
        "TA": "TibAntR", "GAS": "GastroMedR", "SOL": "SolR", "RF": "RectFemR", "BFL": "HamLatR", "GMA": "GlutMaxR"}
    assert cfg["emg"]["VASTUSMED"] == "VastusMedR" and cfg["emg"]["VASTUSLAT"] == "VastusLatR"
    assert '# other side: "TibAntL"' in text
    subject = load_subject(tmp_path / "s")  # loads as it is
    assert subject.body_mass_kg is None and len(subject.recordings) == 2


def test_init_lists_live_channels_first_flat_apart_never_cut() -> None:
    """The issue: "init's list of unmapped volt channels began with dead channels and was cut off
    before most live EMG channels"."""
    from sitstand_cli.io.subject_init import guess, render

    dead = [f"Voltage.{k}" for k in range(1, 21)]
    live = [f"Sensor {k}" for k in range(1, 31)]
    rec = _analog_rec(dead + live, units="V", flat=tuple(dead))
    g = guess([rec])
    assert g.emg_unmapped == live + dead and g.emg_flat == dead
    text = render("s", [("a.c3d", rec)], g)
    lines = [ln for ln in text.splitlines() if ln.startswith("#")]
    first_live = next(i for i, ln in enumerate(lines) if "channels with signal not mapped (30" in ln)
    first_flat = next(i for i, ln in enumerate(lines) if "flat channels, no signal" in ln)
    assert first_live < first_flat and "…" not in text
    listed = " ".join(lines[first_live:])
    assert all(re.search(rf"\b{re.escape(lab)}\b", listed) for lab in live + dead)
    live_part = " ".join(lines[first_live:first_flat])
    assert not any(re.search(rf"{re.escape(lab)}\b", live_part) for lab in dead)
    block = lines[first_live:first_flat + 1 + next(i for i, ln in enumerate(lines[first_flat + 1:]) if not ln.startswith("#  "))]
    assert max(len(ln) for ln in block) <= 100 and len(block) > 2  # wrapped over several lines
    tomllib.loads(text)


def test_init_pairs_the_musclesynergies_cycles_file(tmp_path: Path) -> None:
    src = shared_file("external/musclesyneRgies/RAW_DATA_ID0012_TW_01_emg.csv")
    cyc = src.with_name("RAW_DATA_ID0012_TW_01_cycles.csv")
    res = _invoke("init", str(src), str(cyc), "--out", str(tmp_path / "s"))
    assert res.exit_code == 0, res.output
    subject = load_subject(tmp_path / "s")
    assert [(r.name, r.cycles_file.name) for r in subject.recordings] == [(src.stem, cyc.name)]
    assert {"RF", "TA", "BFL", "VM", "VL", "GL", "SO", "ST", "PL"} <= set(subject.emg)
    assert "GM" not in subject.emg  # gluteus medius or gastrocnemius medialis: never guessed
    res = _invoke("ingest", str(tmp_path / "s"), "--out", str(tmp_path / "ds"))
    assert res.exit_code == 0, res.output
    cols, _ = read_arrays(tmp_path / "ds" / "recordings" / src.stem / "events.parquet")
    assert list(cols["label"]).count(CYCLE_START) == 5  # 6 touchdowns, 5 cycles


def test_init_refuses_a_cycles_file_without_its_recording(tmp_path: Path) -> None:
    a = _emg_csv(tmp_path / "a.csv", ["TibAntR"])
    c = tmp_path / "b_cycles.csv"
    c.write_text("start_s\n0.5\n1.5\n")
    res = _invoke("init", str(a), str(c), "--out", str(tmp_path / "s"))
    assert res.exit_code == 1 and "a cycle-times file, but no one recording among the files has its stem" in res.stderr
    assert not (tmp_path / "s" / "subject.toml").exists()


# -- extract-synergies --table on raw EMG -------------------------------------------------------

def test_synergies_table_of_raw_emg_says_filter_first(tmp_path: Path) -> None:
    """The issue: on unfiltered EMG the table route advised --clip-negative (which leaves one
    muscle per synergy); nothing said "filter it first"."""
    rng = np.random.default_rng(0)
    raw = rng.normal(0.0, 0.05, (600, 4))  # zero-mean raw EMG: half the values negative
    table = tmp_path / "raw.csv"
    np.savetxt(table, raw, delimiter=",", header="RF,VAS,TA,SOL", comments="", fmt="%.6g")
    res = _invoke("extract-synergies", "--table", str(table), "--out", str(tmp_path / "out"))
    assert res.exit_code == 1
    msg = " ".join(res.stderr.split())
    assert "this looks like raw (unfiltered) EMG, not activations" in msg and "run 'sitstand filter' first" in msg
    assert "use --clip-negative" not in msg
    share = float((raw < 0).mean())
    assert f"{100 * share:.0f} % of the values are negative" in msg
    # an envelope with filter ringing (a few small negatives) still gets the old, precise message
    env = np.abs(raw) + 0.01
    env[5, 0] = -0.001
    np.savetxt(table, env, delimiter=",", header="RF,VAS,TA,SOL", comments="", fmt="%.6g")
    res = _invoke("extract-synergies", "--table", str(table), "--out", str(tmp_path / "out"))
    assert res.exit_code == 1 and "1 negative value(s)" in res.stderr and "raw (unfiltered)" not in res.stderr


# -- inspect: Latin-1 text ----------------------------------------------------------------------

def _latin1_c3d(path: Path) -> Path:
    """A C3D whose ANALOG:UNITS holds the Latin-1 bytes of "mm/s²" (0xB2), as some labs' files do."""
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100]
    c["parameters"]["POINT"]["LABELS"]["value"] = ["LASI"]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [1000]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["Acc", "EMG1"]
    c["parameters"]["ANALOG"]["UNITS"]["value"] = ["mm/s2Z", "V"]
    c["data"]["points"] = np.random.default_rng(0).random((4, 1, 10))
    c["data"]["analogs"] = np.random.default_rng(1).random((1, 2, 100))
    c.write(str(path))
    raw = path.read_bytes()
    assert raw.count(b"mm/s2Z") == 1
    path.write_bytes(raw.replace(b"mm/s2Z", b"mm/s\xb2 "))
    return path


def test_inspect_json_is_utf8_for_a_latin1_c3d(tmp_path: Path) -> None:
    """The issue: `inspect --json` crashed with UnicodeDecodeError on a Latin-1 unit (mm/s²) and
    the text view printed mm/s�."""
    f = _latin1_c3d(tmp_path / "lat.c3d")
    res = _invoke("inspect", str(f), "--json")
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout_bytes.decode("utf-8"))["files"][0]  # strict UTF-8
    analogs = next(s for s in info["streams"] if s["stream"] == "analogs")
    assert analogs["labels"][0]["unit"] == "mm/s²"
    assert "lat.c3d: parameter text that is not UTF-8 decoded as Latin-1: 'mm/s²'" in info["warnings"]
    text = _invoke("inspect", str(f))
    assert text.exit_code == 0 and "mm/s²" in text.stdout and "\ufffd" not in text.stdout


def test_latin1_csv_is_read_and_said_so(tmp_path: Path) -> None:
    f = tmp_path / "lat.csv"
    f.write_bytes("time,EMG_TA [µV],Acc [mm/s²]\n0,1,2\n0.001,2,3\n0.002,3,4\n".encode("latin-1"))
    res = _invoke("inspect", str(f), "--json")
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout_bytes.decode("utf-8"))["files"][0]
    assert [x["unit"] for x in info["streams"][0]["labels"]] == ["µV", "mm/s²"]
    assert info["warnings"] == ["lat.csv: not UTF-8 (byte 0xb5 at 13): read as Latin-1"]
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"time,a\n\x00\xff\xfe\n")
    res = _invoke("inspect", str(binary))
    assert res.exit_code == 1 and "not a text file" in res.stderr


def test_latin1_opensim_storage_is_said_so(tmp_path: Path) -> None:
    f = tmp_path / "lat.mot"
    f.write_bytes("essai été\nversion=1\nnRows=3\nnColumns=2\ninDegrees=yes\nendheader\ntime\tknee_angle_r\n"
                  "0\t1\n0.01\t2\n0.02\t3\n".encode("latin-1"))
    res = _invoke("inspect", str(f), "--json")
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout_bytes.decode("utf-8"))["files"][0]
    assert "lat.mot: not UTF-8: read as Latin-1" in info["warnings"]


def test_decode_escaped() -> None:
    from sitstand_cli.textformat import decode_escaped

    assert decode_escaped("mm/s\udcb2") == ("mm/s²", True)
    assert decode_escaped("mm/s\udcc2\udcb2") == ("mm/s²", False)  # UTF-8 bytes escaped: UTF-8 again
    assert decode_escaped("plain") == ("plain", False)


# -- synth --layout emg-only ---------------------------------------------------------------------

def test_synth_emg_only_layout(tmp_path: Path) -> None:
    from sitstand_csv import CSVImporter

    res = _invoke("synth", "--layout", "emg-only", "--out", str(tmp_path / "a"), "--recordings", "3", "--seed", "5")
    assert res.exit_code == 0, res.output
    files = sorted((tmp_path / "a").glob("rise*.csv"))
    assert [f.name for f in files] == ["rise01.csv", "rise02.csv", "rise03.csv"]
    lines = files[0].read_text().splitlines()
    labels = lines[0].split(",")
    assert labels[0] == "time" and len(labels) == 17
    assert {"RectFemL", "VastusMedR", "HamLatL", "GastroMedR", "TibAntL"} <= set(labels)
    float(lines[1].split(",")[1])  # no units row: the second line is data
    truth = json.loads((tmp_path / "a" / "truth.json").read_text())
    durations = []
    for f, d in zip(files, truth["durations_s"]):
        rec = CSVImporter().read(f, {})
        assert rec.markers is None and rec.platforms == [] and rec.analogs.rate_hz == pytest.approx(2000.0, rel=1e-6)
        assert set(rec.analogs.units) == {""}
        assert rec.analogs.time_s[-1] == pytest.approx(d, abs=1e-3)
        x = rec.analogs.data
        assert 0.4 < (x < 0).mean() < 0.6  # raw EMG: zero-mean
        durations.append(d)
    assert len(set(durations)) == 3 and all(1.8 <= d <= 2.6 for d in durations)
    W = np.array(truth["W"])
    assert W.shape == (16, 4) and np.allclose(np.linalg.norm(W, axis=0), 1.0, rtol=1e-12)
    again = _invoke("synth", "--layout", "emg-only", "--out", str(tmp_path / "b"), "--recordings", "3", "--seed", "5")
    assert again.exit_code == 0
    assert all((tmp_path / "b" / f.name).read_bytes() == f.read_bytes() for f in files)  # same seed, same bytes
    bad = _invoke("synth", "--layout", "emg", "--out", str(tmp_path / "c"))
    assert bad.exit_code == 1 and "invalid value 'emg' for --layout" in bad.stderr


# -- end to end: init → run → report (segment-phases' cycles) --------------------------------------

def test_emg_only_run_skips_the_dynamics_with_reasons(tmp_path: Path) -> None:
    """`run` on an EMG-only subject: ingest, filter, segment-phases, the EMG synergies and the
    report; invdyn, the m′ synergies and simulate skipped, one printed reason each."""
    from sitstand_cli.chain import ChainOptions, run_subject
    from sitstand_cli.synth import make_emg_only

    lab = make_emg_only(tmp_path / "lab", seed=2, recordings=2)
    assert _invoke("init", *map(str, lab.files), "--out", str(tmp_path / "s")).exit_code == 0
    outcome = run_subject(tmp_path / "s", tmp_path / "out", ChainOptions(**FAST, report=False))
    why = "no markers in the recordings; inverse dynamics needs the joint angles"
    assert outcome.skipped == {"invdyn": why, **{s: f"needs the outputs of invdyn, skipped: {why}" for s in
                                                 ("extract-synergies:invdyn", "extract-synergies:invdyn_strength",
                                                  "simulate")}}
    assert load_manifest(Path(outcome.dataset))["chain_skipped"] == outcome.skipped
    assert outcome.steps["ingest"] == "done" and outcome.steps["filter"] == "done"
    assert outcome.ok, outcome.error  # segment-phases takes each whole file as a repetition (cycles)
    assert {s for s, v in outcome.steps.items() if v == "skipped"} == set(outcome.skipped)


def test_emg_only_synth_cycles_through_run_to_a_report(tmp_path: Path) -> None:
    from sitstand_cli.synth import make_emg_only

    lab = make_emg_only(tmp_path / "lab", seed=4, recordings=6)
    assert _invoke("init", *map(str, lab.files), "--out", str(tmp_path / "s")).exit_code == 0
    cfg = tmp_path / "fast.toml"
    cfg.write_text("[extract-synergies]\nrestarts = 2\nn_max = 5\n")
    res = _invoke("run", str(tmp_path / "s"), "--out", str(tmp_path / "out"), "--config", str(cfg), "--workers", "1")
    assert res.exit_code == 0, res.output
    assert "skipped: s: invdyn: no markers in the recordings" in " ".join(res.stdout.split())
    ds = tmp_path / "out" / "s"
    summary = json.loads((ds / "report" / "summary.json").read_text())
    assert summary["repetitions"]["n"] == 6  # every file one repetition
    assert set(summary["n_synergies"]) == {"emg"} and 2 <= summary["n_synergies"]["emg"] <= 5
    assert (ds / "report" / "report.html").is_file()


def test_musclesynergies_raw_cycles_through_run_to_a_report(tmp_path: Path) -> None:
    src = shared_file("external/musclesyneRgies/RAW_DATA_ID0012_TW_01_emg.csv")
    cyc = src.with_name("RAW_DATA_ID0012_TW_01_cycles.csv")
    assert _invoke("init", str(src), str(cyc), "--out", str(tmp_path / "s")).exit_code == 0
    cfg = tmp_path / "fast.toml"
    cfg.write_text("[extract-synergies]\nrestarts = 2\nn_max = 6\n")
    res = _invoke("run", str(tmp_path / "s"), "--out", str(tmp_path / "out"), "--config", str(cfg), "--workers", "1")
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "out" / "s" / "report" / "summary.json").read_text())
    assert summary["repetitions"]["n"] == 5  # 6 touchdowns: 5 cycles
    assert set(summary["n_synergies"]) == {"emg"} and summary["n_synergies"]["emg"] >= 2
