"""Cycles (issue 20): segment-phases --cycles events:START,END | whole | seat | auto, the
pairing of events, time normalisation, clips that start already rising, EMG-only recordings."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_file
from sitstand_cli.errors import SitstandError
from sitstand_cli.signals.cycles import (CycleSpec, cycle_table, label_matches, pair_events, parse_cycles,
                                         resample_cycles)


# ------------------------------------------------------------------------------- the value


@pytest.mark.parametrize("text, spec", [
    ("auto", CycleSpec("auto")), (" Seat ", CycleSpec("seat")), ("WHOLE", CycleSpec("whole")),
    ("events:Seating,Standing", CycleSpec("events", "Seating", "Standing")),
    ("Events: Foot Strike , Foot Strike", CycleSpec("events", "Foot Strike", "Foot Strike")),
])
def test_parse_cycles(text, spec):
    assert parse_cycles(text) == spec
    assert parse_cycles(str(spec)) == spec  # the written form reads back


@pytest.mark.parametrize("text", ["", "window", "events:", "events:Seating", "events:a,b,c", "events:,b", "seat:x", 3])
def test_parse_cycles_refuses(text):
    with pytest.raises(SitstandError, match=r"for cycles \(--cycles\): .*events:"):
        parse_cycles(text)


def test_params_check_the_value():
    from sitstand_cli.steps import PhaseParams

    PhaseParams(cycles="events:Seating,Standing").check()
    with pytest.raises(SitstandError, match="cycles"):
        PhaseParams(cycles="events:Seating").check()


# ---------------------------------------------------------------------------- the pairing


def test_label_matching_rules():
    assert label_matches("Seating4", "seating") == (True, 4)
    assert label_matches("General Seating_4", "Seating") == (True, 4)
    assert label_matches("  SEATING ", "Seating") == (True, None)
    assert label_matches("Seating4", "Seating4") == (True, None)  # the label as given: no trial number taken
    assert label_matches("Left Foot Strike", "Foot Strike") == (True, None)
    assert label_matches("Left Foot Strike", "Right Foot Strike")[0] is False
    assert label_matches("Seat off", "Seating")[0] is False
    assert label_matches("Seatings", "Seating")[0] is False  # exact, not a prefix


def test_each_start_with_the_next_end_of_the_same_trial():
    """The failure of issue 20: a clip holding the previous trial's Standing (before its Seating)
    and the next trial's Standing while seated again (after this trial's end): neither is a
    cycle end; the seat-off events of --seat-off-source events took both."""
    from sitstand_cli.signals.seatoff import seat_offs_from_events

    events = [("Standing3", 0.05), ("Seating4", 0.10), ("Foot Strike", 0.4), ("Standing4", 1.05),
              ("Standing5", 2.60)]
    cycles, notes = pair_events(events, "Seating", "Standing")
    assert cycles == [(0.10, 1.05)]
    assert len(notes) == 2 and "'Standing3' at 0.050 s follows no 'Seating'" in notes[0]
    assert "'Standing5' at 2.600 s follows no 'Seating'" in notes[1]
    # what --seat-off-source events made of the same events: three "seat-offs"
    assert seat_offs_from_events(events).tolist() == [0.05, 1.05, 2.60]


def test_pairing_keeps_the_trial_number_and_says_what_it_skipped():
    events = [("Seating1", 1.0), ("Standing2", 1.5), ("Standing1", 2.0), ("Seating2", 3.0), ("Seating3", 4.0),
              ("Standing3", 4.8), ("Seating4", 6.0)]
    cycles, notes = pair_events(events, "seating", "STANDING")
    assert cycles == [(1.0, 2.0), (4.0, 4.8)]
    assert any("'Standing2' at 1.500 s is not of trial 1" in n for n in notes)
    assert any("'Seating2' at 3.000 s has no 'STANDING' before the next 'seating'" in n for n in notes)
    assert any("'Seating4' at 6.000 s has no 'STANDING' after it" in n for n in notes)
    # labels without numbers pair in time order
    assert pair_events([("A", 0.0), ("B", 1.0), ("A", 2.0), ("B", 2.5)], "a", "b")[0] == [(0.0, 1.0), (2.0, 2.5)]


def test_same_label_start_and_end_makes_consecutive_cycles():
    td = [("Touchdown", t) for t in (0.3, 1.4, 2.45, 3.6)] + [("Liftoff", 1.0)]
    assert pair_events(td, "touchdown", "Touchdown")[0] == [(0.3, 1.4), (1.4, 2.45), (2.45, 3.6)]
    cycles, notes = pair_events([("Touchdown", 1.0)], "Touchdown", "Touchdown")
    assert cycles == [] and "only one" in notes[0]


# ------------------------------------------------------------------ time normalisation (analytic)


def test_a_known_signal_maps_onto_the_grid():
    """x(t) = sin(π (t − t0)/(t1 − t0)) over two cycles of different length becomes the same
    sin(π f) on the normalised grid f ∈ [0, 1]; a linear signal maps exactly."""
    t = np.arange(0, 5.0, 1e-3)
    bounds = np.array([[0.4, 1.3], [2.0, 3.4]])
    x = np.zeros_like(t)
    for t0, t1 in bounds:
        m = (t >= t0) & (t <= t1)
        x[m] = np.sin(np.pi * (t[m] - t0) / (t1 - t0))
    f = np.linspace(0, 1, 200)
    out = resample_cycles(t, np.column_stack([x, 3.0 * t]), bounds, f)
    assert out.shape == (2, 200, 2)
    for k in range(2):
        # linear interpolation of a 1 kHz sine: error ≤ (π/d)² h²/8 ≈ 6e-6
        np.testing.assert_allclose(out[k, :, 0], np.sin(np.pi * f), atol=1e-5)
        np.testing.assert_allclose(out[k, :, 1], 3.0 * (bounds[k, 0] + f * (bounds[k, 1] - bounds[k, 0])), rtol=1e-12)


def _rise(t0: float, t_off: float, dur: float, rate: float = 100.0):
    """A clip's kinematic signals: the shoulder moves forward then up; the knee's forward
    position peaks at t_off + 0.3 s; vz falls through 0 at t0 + dur − 0.15 s."""
    t = t0 + np.arange(int(round(dur * rate)) + 1) / rate
    vx = 0.6 * np.exp(-((t - t_off + 0.1) / 0.25) ** 2) - 0.05
    knee = 0.1 - (t - (t_off + 0.3)) ** 2
    vz = (t0 + dur - 0.15) - t
    return t, vx, vz, knee


def test_phases_inside_a_cycle_or_marked_absent():
    t, vx, vz, knee = _rise(10.0, 10.4, 1.2)
    kin = {"kin_time_s": t, "shoulder_vx_m_s": vx, "shoulder_vz_m_s": vz, "knee_x_m": knee}
    tab = cycle_table("r", np.array([[10.0, 11.2]]), span_s=(10.0, 11.2), seat_offs_s=np.array([3.0, 10.4]), **kin)
    r = tab.iloc[0]
    assert not r.dropped and r.seat_off_s == pytest.approx(10.4)
    assert r.phase2_s == pytest.approx(0.4) and r.phase3_s == pytest.approx(0.7, abs=1e-9)
    assert r.phase4_s == pytest.approx(1.05, abs=1e-9)
    # vx rises through 0.2 m/s at t_off − 0.1 − 0.25·sqrt(ln(0.6/0.25))
    assert r.phase1_s == pytest.approx(0.3 - 0.25 * np.sqrt(np.log(0.6 / 0.25)), abs=2e-3)
    # a clip that starts already rising: no seat-off in it; phases 3 and 4 still found
    t, vx, vz, knee = _rise(0.0, -0.2, 1.0)
    tab = cycle_table("r", np.array([[0.0, 1.0]]), span_s=(0.0, 1.0), seat_offs_s=np.array([]),
                      no_seat_off="the kinematics shows none", kin_time_s=t, shoulder_vx_m_s=vx,
                      shoulder_vz_m_s=vz, knee_x_m=knee)
    r = tab.iloc[0]
    assert not r.dropped and np.isnan(r.seat_off_s) and np.isnan(r.phase1_s) and np.isnan(r.phase2_s)
    assert r.phase3_s == pytest.approx(0.1, abs=1e-9) and r.phase4_s == pytest.approx(0.85, abs=1e-9)
    assert "no seat-off inside the cycle (the kinematics shows none)" in r.notes
    # a cycle outside the recording is dropped with the reason; without markers only the seat-off
    tab = cycle_table("r", np.array([[0.5, 2.5], [1.0, 1.5]]), span_s=(0.0, 2.0), seat_offs_s=np.array([1.2]))
    assert tab["dropped"].tolist() == [True, False]
    assert "cycle 0.500–2.500 s leaves the recording (0.000–2.000 s)" in tab["reason"][0]
    assert tab["phase2_s"][1] == pytest.approx(0.2) and "no marker data" in tab["notes"][1]


# --------------------------------------------------------------------- the step, EMG only


EMG_NAMES = ["RectFemL", "VastusMedL", "TibAntL", "GastroMedL", "SolL", "HamLatL"]


def _emg_only_subject(folder: Path, durations=(1.0, 1.2, 1.4), events: dict | None = None, rate: float = 2000.0,
                      cycles: dict | None = None) -> Path:
    """EMG-only CSV files (time + 6 muscles), one sit-to-stand each: the muscles' envelopes are
    mixtures of two planted synergies over the file's normalised time."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(7)
    W = np.array([[1.0, 0.8, 0.1, 0.0, 0.1, 0.3], [0.0, 0.1, 0.9, 0.7, 1.0, 0.2]]).T
    for k, d in enumerate(durations):
        t = np.arange(int(round(d * rate))) / rate
        f = t / t[-1]
        C = np.stack([np.exp(-((f - 0.3) / 0.12) ** 2), np.exp(-((f - 0.7) / 0.12) ** 2)])
        env = 0.05 + W @ C
        x = 1e-4 * env.T * rng.standard_normal((t.size, len(EMG_NAMES)))
        rows = ["time," + ",".join(EMG_NAMES)] + [",".join(f"{v:.7g}" for v in r) for r in np.column_stack([t, x])]
        (folder / f"cyc{k + 1}.csv").write_text("\n".join(rows) + "\n")
    toml = ["format = 1", "[subject]", 'id = "E01"', "body_mass_kg = 14.5", "height_m = 0.95", ""]
    for k in range(len(durations)):
        toml += ["[[recording]]", f'name = "cyc{k + 1}"', f'file = "cyc{k + 1}.csv"']
        if cycles and f"cyc{k + 1}" in cycles:
            toml.append(f'cycles = "{cycles[f"cyc{k + 1}"]}"')
        toml.append("")
    toml += ["[emg]"] + [f'{m} = "{m}"' for m in EMG_NAMES]
    (folder / "subject.toml").write_text("\n".join(toml) + "\n")
    return folder


def _ingest_filter(subject: Path, ds: Path) -> Path:
    from sitstand_cli import steps
    from sitstand_cli.steps.ingest import ingest_subject

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ingest_subject(subject, ds)
        steps.run_filter(ds)
    return ds


def test_emg_only_whole_files_give_synergies(tmp_path):
    """auto → whole for EMG-only files; every file one repetition, time-normalised onto the
    median duration (1.2 s); extract-synergies on the dataset finds the two planted synergies."""
    from sitstand_cli import steps
    from sitstand_cli.io.store import read_arrays

    ds = _ingest_filter(_emg_only_subject(tmp_path / "subj"), tmp_path / "ds")
    with pytest.warns(Warning, match="no seat-off inside the cycle"):
        res = steps.run_segment_phases(ds)
    assert res.summary["n"] == 3 and res.summary["cycles"] == {"cyc1": "whole", "cyc2": "whole", "cyc3": "whole"}
    assert res.summary["window_duration_s"] == pytest.approx(1.2)
    reps = read_arrays(ds / "phases/repetitions.parquet")[0]
    np.testing.assert_allclose(reps["cycle_duration_s"], [0.9995, 1.1995, 1.3995])  # last sample at (n − 1)/rate
    np.testing.assert_allclose(reps["time_scale"], reps["cycle_duration_s"] / 1.2)
    assert list(reps["cycles"]) == ["whole"] * 3 and np.isnan(reps["seat_off_s"]).all()
    fine = read_arrays(ds / "phases/windows_fine.parquet")[0]
    syn = read_arrays(ds / "phases/windows_synergy.parquet")[0]
    assert (fine["rep_id"] == 0).sum() == 1201 and (syn["rep_id"] == 0).sum() == 200
    np.testing.assert_allclose(syn["cycle_fraction"][syn["rep_id"] == 1], np.linspace(0, 1, 200))
    assert np.isnan(fine["theta_1"]).all() and np.isfinite(fine["emg_RectFemL"]).all()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        syn_res = steps.run_extract_synergies(ds)
    assert syn_res.summary["repetitions"] == 3
    W = read_arrays(ds / "synergies/emg/W.parquet")[0]
    dominant = {frozenset(np.array(W["muscle"])[np.asarray(W[f"W{j}_mean"]) > 0.5 * np.max(W[f"W{j}_mean"])])
                for j in range(1, syn_res.summary["n"] + 1)}
    assert syn_res.summary["n"] >= 2
    assert any({"RectFemL", "VastusMedL"} <= d for d in dominant) and any({"TibAntL", "SolL"} <= d for d in dominant)


def test_cycles_key_of_the_subject_file_and_cli_override(tmp_path):
    from sitstand_cli import steps
    from sitstand_cli.io.store import read_arrays, write_table

    ds = _ingest_filter(_emg_only_subject(tmp_path / "subj", cycles={"cyc2": "events:on,off"}), tmp_path / "ds")
    man = __import__("json").loads((ds / "manifest.json").read_text())
    assert man["recordings"]["cyc2"]["cycles"] == "events:on,off"
    # cyc2 has no such events: left out with the labels it has; the others are whole files
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = steps.run_segment_phases(ds)
    assert res.summary["n"] == 2 and "no cycle from the events 'on' … 'off'" in res.summary["recordings_left_out"]["cyc2"]
    # cyc2 with two cycles marked by its events (ingest's events table)
    events = {"label": np.array(["on", "off", "on", "off"], dtype=object), "time_s": np.array([0.1, 0.5, 0.6, 1.1]),
              "context": np.array([""] * 4, dtype=object)}
    write_table(ds / "recordings/cyc2/events.parquet", events, {"stream": "events"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = steps.run_segment_phases(ds)
    reps = read_arrays(ds / "phases/repetitions.parquet")[0]
    assert res.summary["n"] == 4 and list(reps["cycles"]) == ["whole", "events:on,off", "events:on,off", "whole"]
    np.testing.assert_allclose(reps["window_start_s"][1:3], [0.1, 0.6])
    np.testing.assert_allclose(reps["cycle_end_s"][1:3], [0.5, 1.1])
    # auto on an EMG-only file with the events of a cycle-times file: cut by them, not whole
    write_table(ds / "recordings/cyc3/events.parquet",
                {"label": np.array(["cycle_start", "cycle_end", "cycle_start"], dtype=object),
                 "time_s": np.array([0.2, 0.9, 1.0]), "context": np.array([""] * 3, dtype=object)}, {"stream": "events"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = steps.run_segment_phases(ds)
    assert res.summary["cycles"]["cyc3"] == "events:cycle_start,cycle_end" and res.summary["cycles"]["cyc1"] == "whole"
    reps = read_arrays(ds / "phases/repetitions.parquet")[0]
    last = reps["recording"] == "cyc3"
    assert last.sum() == 1 and reps["window_start_s"][last][0] == pytest.approx(0.2)
    (ds / "recordings/cyc3/events.parquet").unlink()
    # the CLI/config value overrides the subject file: every file whole
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = steps.run_segment_phases(ds, steps.PhaseParams(cycles="whole"))
    assert res.summary["n"] == 3 and set(res.summary["cycles"].values()) == {"whole"}


def test_cycles_key_checked_in_the_subject_file(tmp_path):
    from sitstand_cli.io.subject import load_subject

    subj = _emg_only_subject(tmp_path / "subj", durations=(1.0,), cycles={"cyc1": "events:Seating"})
    with pytest.raises(SitstandError, match=r"subject.toml: recording\[1\]\.cycles: 'events:' needs two event labels"):
        load_subject(subj)


# ----------------------------------------------------------------------- body mass and height


@pytest.mark.parametrize("mass, height, ok", [(14.5, 0.95, True), (10.0, 0.7, True), (9.0, 0.95, False),
                                              (14.5, 0.65, False), (300.0, 2.5, True)])
def test_paediatric_body_mass_and_height(tmp_path, mass, height, ok):
    from sitstand_cli.io.subject import load_subject

    subj = _emg_only_subject(tmp_path / "subj", durations=(1.0,))
    text = (subj / "subject.toml").read_text().replace("body_mass_kg = 14.5", f"body_mass_kg = {mass}")
    (subj / "subject.toml").write_text(text.replace("height_m = 0.95", f"height_m = {height}"))
    if ok:
        s = load_subject(subj)
        assert (s.body_mass_kg, s.height_m) == (mass, height)
    else:
        key, rng = ("body_mass_kg", r"10–300 kg") if mass < 10 else ("height_m", r"0\.7–2\.5 m")
        with pytest.raises(SitstandError, match=rf"subject\.{key}: .* outside the human range {rng}"):
            load_subject(subj)


# ------------------------------------------------ cycles on a recording with a seat force (reference: seat)


@pytest.fixture(scope="module")
def seated(tmp_path_factory):
    """A synthetic recording of two sit-to-stands (seat and foot force, markers, EMG), ingested,
    filtered and cut around its seat-offs (the reference)."""
    from sitstand_cli import steps
    from sitstand_cli.io.store import read_arrays
    from sitstand_cli.synth import make_subject

    root = tmp_path_factory.mktemp("seated")
    make_subject(root / "subj", seed=2, recordings=1, repetitions=2, check_muscles=False)
    ds = _ingest_filter(root / "subj", root / "ds")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        steps.run_segment_phases(ds)
    ref = {f: read_arrays(ds / f"phases/{f}.parquet")[0] for f in ("repetitions", "windows_fine")}
    return ds, ref


def _events_around(ds: Path, spans: list[tuple[float, float]]) -> None:
    from sitstand_cli.io.store import write_table

    labels = [lab for k in range(len(spans)) for lab in (f"Rise{k + 1}", f"Stood{k + 1}")]
    times = [t for span in spans for t in span]
    write_table(ds / "recordings/sts01/events.parquet",
                {"label": np.array(labels, dtype=object), "time_s": np.array(times, float),
                 "context": np.array(["General"] * len(labels), dtype=object)}, {"stream": "events"})


def test_cycles_with_a_seat_force_agree_with_the_seat_windows(seated, tmp_path):
    """Cycles cut by events around each rise of different lengths (1.85 s and 2.05 s): the
    seat-off inside each is the seat force's, every phase is the seat-off windows' at the same
    real time, and the windows are the same signal on the time-normalised grid (D = 1.95 s, the
    median): θ at grid time τ equals the seat window's θ at the real time t0 + τ · d / D."""
    import shutil

    from sitstand_cli import steps
    from sitstand_cli.io.store import read_arrays

    ds0, ref = seated
    ds = Path(shutil.copytree(ds0, tmp_path / "ds"))
    so = ref["repetitions"]["seat_off_s"]
    assert so.size == 2 and not ref["repetitions"]["dropped"].any()
    spans = [(so[0] - 0.9, so[0] + 0.95), (so[1] - 0.9, so[1] + 1.15)]
    _events_around(ds, spans)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = steps.run_segment_phases(ds, steps.PhaseParams(cycles="events:Rise,Stood"), force=True)
    assert res.summary["window_duration_s"] == pytest.approx(1.95, abs=1e-12)
    reps = read_arrays(ds / "phases/repetitions.parquet")[0]
    np.testing.assert_allclose(reps["seat_off_s"], so, rtol=1e-12)
    np.testing.assert_allclose(reps["cycle_duration_s"], [1.85, 2.05], rtol=1e-12)
    np.testing.assert_allclose(reps["time_scale"], [1.85 / 1.95, 2.05 / 1.95], rtol=1e-12)
    for k in (1, 2, 3, 4):
        real = reps["window_start_s"] + reps[f"phase{k}_s"] * reps["time_scale"]
        ref_real = ref["repetitions"]["window_start_s"] + ref["repetitions"][f"phase{k}_s"]
        np.testing.assert_allclose(real, ref_real, rtol=0, atol=1e-9)
    fine = read_arrays(ds / "phases/windows_fine.parquet")[0]
    rw = ref["windows_fine"]
    for r in (0, 1):
        tau = fine["time"][fine["rep_id"] == r]
        assert tau.size == 1951
        t_real = spans[r][0] + tau * (spans[r][1] - spans[r][0]) / 1.95
        grid = rw["time"][rw["rep_id"] == r] + (so[r] - 1.0)
        inside = (t_real >= grid[0]) & (t_real <= grid[-1])
        assert inside.sum() > 1700
        # θ: the seat window's (1 kHz, itself linear in the 200 Hz samples) interpolated again
        expected = np.interp(t_real[inside], grid, rw["theta_2"][rw["rep_id"] == r])
        np.testing.assert_allclose(fine["theta_2"][fine["rep_id"] == r][inside], expected, rtol=0, atol=1e-5)
        # the force (tared) and the EMG: the filtered streams themselves at the cycle's real times
        for stream, col, level in (("force", "seat_Fz", reps["tare_level"][r]), ("emg", "VAS", 0.0)):
            f = read_arrays(ds / f"filtered/sts01/{stream}.parquet")[0]
            expected = np.interp(t_real, f["time"], f[col]) - level
            prefix = "emg_" if stream == "emg" else ""
            np.testing.assert_allclose(fine[prefix + col][fine["rep_id"] == r], expected, rtol=1e-9,
                                       atol=1e-9 * np.abs(expected).max())


def test_auto_falls_back_to_cycle_events_and_else_says_how_to_cut(seated, tmp_path):
    """auto: a recording with a seat-off source is cut around seat-offs (today's result); one
    where that keeps nothing is cut by its cycle_start/cycle_end events when it has them."""
    import shutil

    from sitstand_cli import steps
    from sitstand_cli.io.store import read_arrays, write_table

    ds0, ref = seated
    ds = Path(shutil.copytree(ds0, tmp_path / "ds"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = steps.run_segment_phases(ds, steps.PhaseParams(), force=True)
    assert res.summary["cycles"] == {"sts01": "seat"}
    reps = read_arrays(ds / "phases/repetitions.parquet")[0]
    np.testing.assert_array_equal(reps["seat_off_s"], ref["repetitions"]["seat_off_s"])
    assert list(reps["cycles"]) == ["seat", "seat"] and (reps["time_scale"] == 1.0).all()
    # a load threshold no seat reaches: no seat-off; cycle events (as a cycle-times file gives them) take over
    so = ref["repetitions"]["seat_off_s"]
    write_table(ds / "recordings/sts01/events.parquet",
                {"label": np.array(["cycle_start", "cycle_end"] * 2, dtype=object),
                 "time_s": np.array([so[0] - 0.5, so[0] + 1.0, so[1] - 0.5, so[1] + 1.0]),
                 "context": np.array([""] * 4, dtype=object)}, {"stream": "events"})
    no_seat = steps.PhaseParams(min_load_n=9999.0, seat_off_source="seat")  # within its declared range (≤ 10 kN)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        res = steps.run_segment_phases(ds, no_seat, force=True)
    assert any("cut by its events cycle_start and cycle_end instead (--cycles auto)" in str(w.message) for w in seen)
    assert res.summary["n"] == 2 and res.summary["cycles"] == {"sts01": "events:cycle_start,cycle_end"}
    (ds / "recordings/sts01/events.parquet").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # without them: today's result, every rise dropped with its reason
        with pytest.raises(SitstandError, match=r"every repetition was dropped \(2\).*shows no seat-off there"):
            steps.run_segment_phases(ds, no_seat, force=True)


def test_touchdown_to_touchdown_on_real_walking_emg(tmp_path):
    """musclesyneRgies' raw treadmill EMG (13 muscles, 1 kHz) with its touchdowns as events
    (what ingest makes of the `_cycles.csv`, issue 20 item 6): `events:touchdown,touchdown`
    gives the 5 cycles between the 6 touchdowns, time-normalised onto their median (1.034 s),
    and extract-synergies runs on the dataset."""
    import shutil

    from sitstand_cli import steps
    from sitstand_cli.io.store import read_arrays, write_table

    emg = shared_file("external/musclesyneRgies/RAW_DATA_ID0012_TW_01_emg.csv")
    cycles = shared_file("external/musclesyneRgies/RAW_DATA_ID0012_TW_01_cycles.csv")
    subj = tmp_path / "subj"
    subj.mkdir()
    shutil.copyfile(emg, subj / "tw01.csv")
    names = emg.read_text().splitlines()[0].split(",")[1:]
    (subj / "subject.toml").write_text("\n".join(
        ["format = 1", "[subject]", 'id = "ID0012"', "body_mass_kg = 70.0", "height_m = 1.75", "",
         "[[recording]]", 'name = "tw01"', 'file = "tw01.csv"', 'cycles = "events:Touchdown,touchdown"', "",
         "[emg]"] + [f'{m} = "{m}"' for m in names]) + "\n")
    ds = _ingest_filter(subj, tmp_path / "ds")
    td = np.loadtxt(cycles, delimiter=",", skiprows=1)[:, 0]
    write_table(ds / "recordings/tw01/events.parquet",
                {"label": np.array(["touchdown"] * td.size, dtype=object), "time_s": td,
                 "context": np.array([""] * td.size, dtype=object)}, {"stream": "events"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = steps.run_segment_phases(ds)
        syn = steps.run_extract_synergies(ds, steps.SynergyParams(restarts=2, n_max=6))
    assert td.size == 6 and res.summary["n"] == 5
    reps = read_arrays(ds / "phases/repetitions.parquet")[0]
    np.testing.assert_allclose(reps["window_start_s"], td[:-1])
    np.testing.assert_allclose(reps["cycle_duration_s"], np.diff(td))
    assert res.summary["window_duration_s"] == pytest.approx(np.round(np.median(np.diff(td)), 3))
    assert syn.summary["repetitions"] == 5 and 2 <= syn.summary["n"] <= 6


def test_a_dataset_cut_both_ways_shares_the_seat_window_grid(seated, tmp_path):
    """One recording cut around its seat-offs, a copy of it cut by events (its subject-file key,
    as the manifest keeps it): one grid for both, the seat window's 2 s; the cycles are
    time-normalised onto it and their phases fall at the seat windows' real times."""
    import json
    import shutil

    from sitstand_cli import steps
    from sitstand_cli.io.store import read_arrays

    ds0, ref = seated
    ds = Path(shutil.copytree(ds0, tmp_path / "ds"))
    for stage in ("recordings", "filtered"):
        shutil.copytree(ds / stage / "sts01", ds / stage / "copy")
    man = json.loads((ds / "manifest.json").read_text())
    man["recordings"]["copy"] = dict(man["recordings"]["sts01"], cycles="events:Rise,Stood")
    (ds / "manifest.json").write_text(json.dumps(man))
    so = ref["repetitions"]["seat_off_s"]
    spans = [(so[0] - 0.9, so[0] + 0.95), (so[1] - 0.9, so[1] + 1.15)]
    from sitstand_cli.io.store import write_table

    write_table(ds / "recordings/copy/events.parquet",
                {"label": np.array(["Rise", "Stood"] * 2, dtype=object), "time_s": np.array([t for s in spans for t in s]),
                 "context": np.array([""] * 4, dtype=object)}, {"stream": "events"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = steps.run_segment_phases(ds, force=True)
    assert res.summary["cycles"] == {"sts01": "seat", "copy": "events:Rise,Stood"}
    assert res.summary["window_duration_s"] == 2.0 and res.summary["n"] == 4
    reps = read_arrays(ds / "phases/repetitions.parquet")[0]
    seat, cyc = reps["recording"] == "sts01", reps["recording"] == "copy"
    np.testing.assert_allclose(reps["time_scale"][cyc], [1.85 / 2.0, 2.05 / 2.0], rtol=1e-12)
    for k in (2, 3, 4):
        real = reps["window_start_s"][cyc] + reps[f"phase{k}_s"][cyc] * reps["time_scale"][cyc]
        np.testing.assert_allclose(real, reps["window_start_s"][seat] + reps[f"phase{k}_s"][seat], atol=1e-9)
    fine = read_arrays(ds / "phases/windows_fine.parquet")[0]
    assert {int((fine["rep_id"] == r).sum()) for r in range(4)} == {2001}


def test_init_sees_trial_based_clips():
    from sitstand_cli.io.subject_init import trial_cycles
    from sitstand_cli.recording import Event, MarkerStream, Recording

    def rec(duration_s, events):
        t = 12.0 + np.arange(int(duration_s * 100) + 1) / 100.0
        m = MarkerStream(rate_hz=100.0, time_s=t, positions_m=np.zeros((t.size, 1, 3)), labels=["LASI"])
        return Recording(path=Path("clip.c3d"), markers=m, events=[Event(lab, tt, "General") for lab, tt in events])

    clip = [("Standing3", 11.0), ("Seating4", 12.02), ("Standing4", 13.1), ("Standing5", 15.0)]
    assert trial_cycles(rec(1.2, clip)) == "events:Seating,Standing"
    assert trial_cycles(rec(1.2, [("Rise start", 12.1), ("Rise end", 13.0)])) == "events:Rise start,Rise end"
    assert trial_cycles(rec(30.0, clip)) is None  # a long recording: cut around its seat-offs
    assert trial_cycles(rec(1.2, [("Foot Strike", 12.1), ("Foot Off", 12.8)])) is None  # no rise's start and end
    assert trial_cycles(rec(1.2, [("Standing4", 12.1), ("Seating4", 13.0)])) is None  # they pair into no cycle
    assert trial_cycles(rec(1.2, [])) is None
