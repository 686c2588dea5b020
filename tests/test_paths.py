"""Issue 22, items 4 and 5 and the causes found under "Measured": paths (symbolic link loops,
dangling links, NUL characters, names that are not UTF-8, subjects given through a link or
``..``, one subject reached twice), ``init`` writing what ``ingest`` accepts, ``inspect DIR``
skipping what is no recording, the CLI's warning loop, sweep limits, a TRC's infinite cells and
absurd rate, a C3D's damaged processor byte. Every case: one line (or handled), exit non-zero
where refused, no traceback; inputs small so that each case takes milliseconds."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import write_c3d
from sitstand_cli.chain import find_subjects
from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.io.describe import describe_path
from sitstand_cli.io.subject import load_subject
from sitstand_cli.io.subject_init import _q, init_subject, recording_name
from sitstand_cli.plugins import get_importer
from sitstand_cli.simulate import sweep_grid
from sitstand_cli.simulate.sweeps import MAX_SWEEP_CONDITIONS
from sitstand_cli.steps.ingest import ingest_subject
from sitstand_cli.steps.simulate import SimulateParams, _chair_height, run_simulate
from test_ingest import MARKERS, make_subject
from test_reliability import one_line_error

runner = CliRunner()


def trc_text(rows: list[list[str]], rate: str = "100") -> str:
    head = ["PathFileType\t4\t(X/Y/Z)\tt.trc",
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits",
            f"{rate}\t{rate}\t{len(rows)}\t2\tmm",
            "Frame#\tTime\tA\t\t\tB\t\t",
            "\t\tX1\tY1\tZ1\tX2\tY2\tZ2", ""]
    return "\n".join(head + ["\t".join(r) for r in rows]) + "\n"


def small_c3d(path: Path) -> Path:
    rng = np.random.default_rng(3)
    return write_c3d(path, markers_m=0.5 + 0.01 * rng.standard_normal((20, 2, 3)), marker_labels=["A", "B"],
                     analogs=1e-4 * rng.standard_normal((100, 1)), analog_labels=["EMG_TA"], analog_units=["V"])


# -- cli._call: warnings shown after the recording block ----------------------------------------

def test_call_shows_a_library_warning_and_the_error_once(tmp_path: Path) -> None:
    """A RuntimeWarning before a SitstandError: before the fix, showing it inside the recording
    block appended it to the list being shown, until MemoryError. In a child process with a memory
    limit and a timeout, so that a regression fails this test instead of the machine."""
    script = textwrap.dedent("""
        import resource, warnings
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
        import typer
        from sitstand_cli import cli
        from sitstand_cli.errors import SitstandError, SitstandWarning

        def step():
            warnings.warn("overflow encountered in multiply", RuntimeWarning)
            warnings.warn("a note for the user", SitstandWarning)
            raise SitstandError("force.csv: channel 'Fz' is infinite: expected finite numbers")

        try:
            cli._call(step)
        except typer.Exit as exc:
            raise SystemExit(exc.exit_code)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          env=os.environ | {"PYTHONWARNINGS": "default"})
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "MemoryError" not in proc.stderr
    assert proc.stderr.count("RuntimeWarning: overflow encountered in multiply") == 1
    assert proc.stderr.count("warning: a note for the user") == 1
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert errors == ["error: force.csv: channel 'Fz' is infinite: expected finite numbers"]


# -- TRC: infinite cells, absurd rates --------------------------------------------------------

def test_trc_infinite_cells_become_missing_with_a_note(tmp_path: Path) -> None:
    rows = [[str(i + 1), f"{i / 100:.2f}", "1", "2", "3", "4", "5", "6"] for i in range(4)]
    rows[1][3] = "inf"
    rows[2][7] = "-inf"
    rows[3][4] = "1e999"  # beyond the largest double: read as inf
    path = tmp_path / "t.trc"
    path.write_text(trc_text(rows))
    rec = get_importer("opensim").read(path, {"up_axis": "z"})
    p = rec.markers.positions_m
    missing = np.argwhere(np.isnan(p)).tolist()  # (frame, marker, axis), as in the C3D and CSV importers
    assert missing == [[1, 0, 1], [2, 1, 2], [3, 0, 2]]
    assert not np.isinf(p).any()
    assert "t.trc: marker 'A': 2 infinite sample(s) read as missing" in rec.warnings
    assert "t.trc: marker 'B': 1 infinite sample(s) read as missing" in rec.warnings
    result = runner.invoke(app, ["ingest", str(path), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 0, result.output
    assert "2 warning(s)" in " ".join(result.stdout.split()) and "marker 'A': 2 infinite sample(s)" in result.stderr


def test_storage_file_non_finite_cells_noted(tmp_path: Path) -> None:
    path = tmp_path / "grf.mot"
    path.write_text("grf\nnRows=3\nnColumns=2\nendheader\ntime\tground_force_vy\n0\t1\n0.01\tinf\n0.02\t3\n")
    rec = get_importer("opensim").read(path, {})
    assert any("channel 'ground_force_vy': 1 empty, NaN or infinite sample(s), the first at line 7" in w
               for w in rec.warnings), rec.warnings


@pytest.mark.parametrize("rate, times", [("1e300", lambda i: f"{i}e10"), ("1e300", lambda i: f"{i / 100:.2f}")])
def test_trc_absurd_rate_is_one_line(tmp_path: Path, rate: str, times) -> None:
    rows = [[str(i + 1), times(i), "1", "2", "3", "4", "5", "6"] for i in range(4)]
    path = tmp_path / "fast.trc"
    path.write_text(trc_text(rows, rate))
    line = one_line_error(runner.invoke(app, ["inspect", str(path)]))
    assert "fast.trc: line 8: time" in line and "regular 1e+300 Hz grid" in line


@pytest.mark.parametrize("rate", ["inf", "nan", "-100", "0"])
def test_trc_rate_not_finite_and_positive(tmp_path: Path, rate: str) -> None:
    path = tmp_path / "r.trc"
    path.write_text(trc_text([[str(i + 1), f"{i / 100:.2f}", "1", "2", "3", "4", "5", "6"] for i in range(4)], rate))
    line = one_line_error(runner.invoke(app, ["inspect", str(path)]))
    assert line.endswith(f"r.trc: line 3: DataRate {float(rate):g}: expected a finite positive rate in Hz")


# -- C3D: a damaged processor byte --------------------------------------------------------------

def test_c3d_damaged_processor_byte_named(tmp_path: Path) -> None:
    good = small_c3d(tmp_path / "good.c3d")
    raw = bytearray(good.read_bytes())
    at = (raw[0] - 1) * 512 + 3
    assert raw[at] == 84  # written on a PC
    raw[at] = 85          # now says DEC: 200 Hz reads as 2.4e-41 Hz
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(bytes(raw))
    line = one_line_error(runner.invoke(app, ["inspect", str(bad)]))
    assert f"bad.c3d: POINT:RATE reads as 2.4136e-41 Hz, expected 0.001 to 1e+07 Hz; read as Intel numbers it " \
           f"is 200 Hz: the processor byte (byte {at}) says DEC (85), damaged?" in line
    assert get_importer("c3d").read(good).markers.rate_hz == 200.0


# -- paths: link loops, dangling links, NUL, names that are not UTF-8 ---------------------------

@pytest.mark.parametrize("key", ["file", "force_file"])
def test_recording_or_force_file_that_is_a_link_loop(tmp_path: Path, key: str) -> None:
    subj = make_subject(tmp_path / "subj")
    name = "sts01.c3d" if key == "file" else "sts01_force.csv"
    victim = subj / name
    victim.unlink()
    os.symlink("loop_b", subj / "loop_a")
    os.symlink("loop_a", subj / "loop_b")
    os.symlink("loop_a", victim)
    line = one_line_error(runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")]))
    assert f"recording[1].{key}: '{name}' is a symbolic link loop" in line
    assert not (tmp_path / "ds").exists()
    line = one_line_error(runner.invoke(app, ["inspect", str(victim)]))
    assert line == f"error: {victim}: a symbolic link loop (following the link leads back to it)"


def test_bare_file_link_loop_and_dangling_link(tmp_path: Path) -> None:
    os.symlink(tmp_path / "x.c3d", tmp_path / "x.c3d")
    line = one_line_error(runner.invoke(app, ["ingest", str(tmp_path / "x.c3d"), "--out", str(tmp_path / "ds")]))
    assert line == f"error: {tmp_path / 'x.c3d'}: a symbolic link loop (following the link leads back to it)"
    os.symlink("gone.c3d", tmp_path / "dangling.c3d")
    line = one_line_error(runner.invoke(app, ["inspect", str(tmp_path / "dangling.c3d")]))
    assert line == f"error: {tmp_path / 'dangling.c3d'}: a symbolic link to 'gone.c3d', which does not exist"


def test_nul_character_in_a_file_name(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    toml = (subj / "subject.toml").read_text()
    (subj / "subject.toml").write_text(toml.replace('force_file = "sts01_force.csv"',
                                                    'force_file = "sts01\\u0000_force.csv"'))
    line = one_line_error(runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")]))
    assert "recording[1].force_file: 'sts01\\x00_force.csv' holds a NUL character, which no file name can" in line
    with pytest.raises(SitstandError, match="holds a NUL character"):
        describe_path(Path(str(subj / "sts01.c3d") + "\0x"))


def _latin1_name(folder: Path, stem: bytes, suffix: bytes) -> Path:
    raw = os.fsencode(folder) + b"/" + stem + suffix
    try:
        with open(raw, "wb"):
            pass
    except OSError:
        pytest.skip("this file system refuses file names that are not UTF-8")
    os.unlink(raw)
    return Path(os.fsdecode(raw))


def test_c3d_whose_name_is_not_utf8_is_read(tmp_path: Path) -> None:
    path = _latin1_name(tmp_path, b"s\xe9ance", b".c3d")  # 'séance' written by a Latin-1 system
    small_c3d(tmp_path / "plain.c3d").rename(path)
    rec = get_importer("c3d").read(path)
    assert rec.markers.rate_hz == 200.0 and rec.markers.labels == ["A", "B"]
    result = runner.invoke(app, ["inspect", str(path)])
    assert result.exit_code == 0 and "2 at 200 Hz" in result.stdout, result.output

    out = tmp_path / "subj"
    init_subject([path], out)
    assert (out / "séance.c3d").read_bytes() == path.read_bytes()  # the copy gets the name's Windows-1252 reading
    assert tomllib.loads((out / "subject.toml").read_text())["recording"][0]["file"] == "séance.c3d"
    inside = _latin1_name(out, b"r\xe9p", b".c3d")
    small_c3d(tmp_path / "plain2.c3d").rename(inside)
    with pytest.raises(SitstandError, match=r"the file name is not UTF-8 text, which subject.toml cannot hold; "
                                            r"rename it \(e.g. to 'rép.c3d'\)"):
        init_subject([inside], out, force=True)


# -- run: subjects through links and '..', one subject reached twice --------------------------

def test_subjects_resolved_and_one_reached_twice_run_once(tmp_path: Path) -> None:
    real = make_subject(tmp_path / "batch" / "real")
    os.symlink(real, tmp_path / "batch" / "link")
    os.symlink(real, tmp_path / "elsewhere")
    with pytest.warns(SitstandWarning, match=r"one subject given 3 times .*; run once") as record:
        found = find_subjects([tmp_path / "batch", tmp_path / "elsewhere"])
    assert found == [real.resolve()] and len(record) == 1
    assert find_subjects([real / ".." / "real"]) == [real.resolve()]


@pytest.mark.parametrize("given", ["link", "dotdot", "two links"])
def test_run_through_a_link_or_dotdot_is_no_key_error(tmp_path: Path, given: str) -> None:
    """The progress table was keyed by the name as given; the steps report the resolved folder's.
    The subject file lacks the body mass, so the chain stops at ingest (fast) with its one line."""
    real = make_subject(tmp_path / "real")
    toml = (real / "subject.toml").read_text()
    (real / "subject.toml").write_text(toml.replace("body_mass_kg = 70.0\n", ""))
    os.symlink(real, tmp_path / "link")
    os.symlink(real, tmp_path / "link2")
    args = {"link": [str(tmp_path / "link")], "dotdot": [str(real / ".." / "real")],
            "two links": [str(tmp_path / "link"), str(tmp_path / "link2")]}[given]
    result = runner.invoke(app, ["run", *args, "--out", str(tmp_path / "out"), "--no-report", "--workers", "1"])
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output and "KeyError" not in result.output
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: real: ingest: ") and "body_mass_kg" in errors[0]
    assert ("run once" in result.stderr) == (given == "two links")
    assert {p.name for p in (tmp_path / "out").iterdir()} <= {"real"}  # no dataset under a link's name


# -- init writes what ingest accepts ----------------------------------------------------------

def test_recording_names_and_toml_strings() -> None:
    assert recording_name("my trial 01", set()) == "my_trial_01"
    assert recording_name('a"b', set()) == "a_b"
    assert recording_name("del\x7f", set()) == "del_"
    assert recording_name("..hidden", set()) == "hidden"
    assert recording_name("...", set()) == "recording"
    assert recording_name("a b", {"a_b", "a_b_2"}) == "a_b_3"
    for text in ['quote " and \\ backslash', "del \x7f", "tab\tnewline\n", "nul \x00", "lone \udce9 surrogate"]:
        parsed = tomllib.loads(f"v = {_q(text)}")["v"]
        assert parsed == text.replace("\udce9", "\ufffd")


def test_init_names_every_recording_so_that_ingest_accepts_it(tmp_path: Path) -> None:
    src = make_subject(tmp_path / "src")
    names = ["my trial 01", 'a"b', "del\x7f", "a_b"]
    for n in names:
        (src / f"{n}.c3d").write_bytes((src / "sts01.c3d").read_bytes())
        (src / f"{n}_force.csv").write_bytes((src / "sts01_force.csv").read_bytes())
    files = [src / f"{n}{end}" for n in names for end in (".c3d", "_force.csv")]
    out = tmp_path / "subj"
    result = init_subject(files, out)
    text = result.text
    data = tomllib.loads(text)
    recs = {r["file"]: r for r in data["recording"]}
    assert recs["my trial 01.c3d"]["name"] == "my_trial_01"
    assert recs["my trial 01.c3d"]["force_file"] == "my trial 01_force.csv"
    assert recs['a"b.c3d']["name"] == "a_b_2"  # a_b is the name of a_b.c3d
    assert "name" not in recs["a_b.c3d"]
    assert recs["del\x7f.c3d"]["name"] == "del_"
    assert '# the file\'s own name "my trial 01" is not a recording name ingest accepts' in text
    assert '"del\\u007f"' in text
    text = text.replace("# body_mass_kg = 70.0", "body_mass_kg = 70.0").replace("# height_m = 1.70", "height_m = 1.70")
    (out / "subject.toml").write_text(text)
    subject = load_subject(out)
    assert sorted(r.name for r in subject.recordings) == ["a_b", "a_b_2", "del_", "my_trial_01"]
    with warnings.catch_warnings():  # make_subject's force file starts before the C3D: a span note each
        warnings.simplefilter("ignore", SitstandWarning)
        ingested = ingest_subject(out, tmp_path / "ds")
    assert sorted(ingested.recordings) == ["a_b", "a_b_2", "del_", "my_trial_01"]


# -- inspect DIR: non-recordings skipped and named ----------------------------------------------

def test_inspect_folder_skips_what_is_no_recording(tmp_path: Path) -> None:
    folder = tmp_path / "lab"
    folder.mkdir()
    small_c3d(folder / "trial.c3d")
    (folder / "README.txt").write_text("Recorded on Tuesday; see the lab book.\n")
    (folder / "protocol.pdf").write_bytes(b"%PDF-1.4\n")
    os.symlink("missing.csv", folder / "old.csv")
    (folder / "sub").mkdir()
    result = runner.invoke(app, ["inspect", str(folder)])
    assert result.exit_code == 0, result.output
    assert f"{folder / 'trial.c3d'} (importer c3d)" in result.stdout
    skipped = [ln for ln in result.stdout.splitlines() if ln.startswith("skipped:")]
    assert skipped == [f"skipped: {folder / 'README.txt'}: no data rows",
                       f"skipped: {folder / 'old.csv'}: a symbolic link to 'missing.csv', which does not exist",
                       f"skipped: {folder / 'protocol.pdf'}: no importer reads this kind of file"]
    described = describe_path(folder)
    assert [f["file"] for f in described["files"]] == [str(folder / "trial.c3d")]
    assert [s["file"] for s in described["skipped"]] == [str(folder / n) for n in ("README.txt", "old.csv", "protocol.pdf")]
    (folder / "trial.c3d").unlink()
    line = one_line_error(runner.invoke(app, ["inspect", str(folder)]))
    assert "none of the 1 file(s) an importer could read is a readable recording" in line
    assert f"first: {folder / 'README.txt'}: no data rows" in line


# -- sweeps and repeated options: checked before any work, linear -------------------------------

@pytest.mark.parametrize("specs, message", [
    (["kp_scale=1"] * 100_000, r"100000 sweep specs: at most 70"),
    (["kp_scale=1", "kp_scale=2"], r"sweep parameter 'kp_scale' given more than once"),
    (["kp_scale=" + ",".join(f"{1 + k * 1e-6:.6f}" for k in range(100_000))],
     rf"100000 values, more than the {MAX_SWEEP_CONDITIONS} simulations a sweep may ask for \(MAX_SWEEP_CONDITIONS\)"),
    (["kp_scale=0:99:1", "kd_scale=0:99:1", "delay_s=0:0.09:0.01"],
     rf"sweep of kp_scale, kd_scale, delay_s: 100 × 100 × 10 = 100000 simulations, more than the "
     rf"{MAX_SWEEP_CONDITIONS} a sweep may ask for \(MAX_SWEEP_CONDITIONS\)"),
    ([("kp_scale", np.linspace(1, 2, 200)), ("kd_scale", np.linspace(1, 2, 200))], r"200 × 200 = 40000 simulations"),
])
def test_sweep_limits(specs, message) -> None:
    with pytest.raises(SitstandError, match=message):
        sweep_grid(specs)


def test_sweep_at_the_limit_is_accepted() -> None:
    grid = sweep_grid(["kp_scale=1:100:1", "kd_scale=1:100:1"])
    assert len(grid) == MAX_SWEEP_CONDITIONS and grid[-1] == {"kp_scale": 100.0, "kd_scale": 100.0}


def test_repeated_drop_synergy_and_huge_sweep_refused_before_reading(tmp_path: Path) -> None:
    ds = tmp_path / "ds"
    ds.mkdir()  # no manifest: the checks come first
    # a million values: the parameter's declared size (at most 1000) refuses them; a repeated one: its own line
    with pytest.raises(SitstandError, match=r"drop_synergies = \[1, 1, 1, .*at most 1000"):
        run_simulate(ds, SimulateParams(drop_synergies=(1,) * 1_000_000))
    with pytest.raises(SitstandError, match=r"invalid value 1 for --drop-synergy: given more than once "
                                            r"\(2 values in all\)"):
        run_simulate(ds, SimulateParams(drop_synergies=(1, 1)))
    with pytest.raises(SitstandError, match="sweep"):
        run_simulate(ds, SimulateParams(sweep=("delay_s=0.1",) * 50))
    with pytest.raises(SitstandError, match="given more than once"):
        run_simulate(ds, SimulateParams(sweep=("delay_s=0.1",) * 2))


def test_chair_height_zero_is_a_value_not_unset() -> None:
    manifest = {"subject": {"chair_height_m": 0.48}}
    assert _chair_height(SimulateParams(chair_height_m=0.0), manifest) == 0.0
    assert _chair_height(SimulateParams(chair_height_m=0.5), manifest) == 0.5
    assert _chair_height(SimulateParams(), manifest) == 0.48
    assert _chair_height(SimulateParams(), {"subject": {}}) == 0.555


def test_synth_writes_a_c3d_under_a_folder_whose_name_is_not_utf8(tmp_path: Path) -> None:
    from sitstand_cli.synth import MARKER_LABELS
    from sitstand_cli.synth.files import _write_c3d

    folder = _latin1_name(tmp_path, b"sujet_\xe9", b"")
    folder.mkdir()
    n = len(MARKER_LABELS)
    points = np.broadcast_to(np.arange(17)[None, None, :] * 1e-3, (3, n, 17))
    _write_c3d(folder / "sts01.c3d", points, np.zeros((13, 85)))
    rec = get_importer("c3d").read(folder / "sts01.c3d")
    assert rec.markers.positions_m.shape[:2] == (17, n) and rec.markers.labels == list(MARKER_LABELS)
    np.testing.assert_allclose(rec.markers.positions_m[:, 0, 0], np.arange(17) * 1e-3, rtol=1e-6)
    assert list(tmp_path.iterdir()) == [folder] and [p.name for p in folder.iterdir()] == ["sts01.c3d"]


def test_bare_file_whose_name_is_not_utf8_and_a_dataset_path_that_is_not(tmp_path: Path) -> None:
    path = _latin1_name(tmp_path, b"s\xe9ance", b".c3d")
    small_c3d(tmp_path / "plain.c3d").rename(path)
    result = runner.invoke(app, ["ingest", str(path), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "ds" / "recordings").iterdir()) == ["séance"]
    bad = _latin1_name(tmp_path, b"donn\xe9es", b"")
    line = one_line_error(runner.invoke(app, ["ingest", str(path), "--out", str(bad)]))
    assert "the dataset's path is not UTF-8 text, which the Parquet library cannot write" in line
    assert line.endswith("données')")
    assert not bad.exists()


def test_a_pipe_a_folder_or_a_loop_where_a_file_belongs(tmp_path: Path) -> None:
    """A FIFO would make a reader wait forever: refused before it is opened."""
    subj = make_subject(tmp_path / "subj")
    (subj / "sts01_force.csv").unlink()
    os.mkfifo(subj / "sts01_force.csv")
    line = one_line_error(runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")]))
    assert "recording 'sts01' force_file: 'sts01_force.csv' not a regular file (a pipe, socket or device)" in line
    line = one_line_error(runner.invoke(app, ["inspect", str(subj / "sts01_force.csv")]))
    assert line.endswith("sts01_force.csv: not a regular file (a pipe, socket or device); sitstand reads files")
    (subj / "sts01_force.csv").unlink()
    (subj / "sts01_force.csv").mkdir()
    line = one_line_error(runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")]))
    assert "force_file: 'sts01_force.csv' is a folder, expected a file" in line
    os.symlink(tmp_path / "loop", tmp_path / "loop")
    with pytest.raises(SitstandError, match="loop: a symbolic link loop"):
        find_subjects([tmp_path / "loop"])


def test_batch_keeps_the_warnings_of_a_step_that_failed(tmp_path: Path) -> None:
    import contextlib

    from sitstand_cli.chain import SubjectOutcome, _run_steps

    def step():
        warnings.warn("sts01.csv: channel 'Seat_Fz': 3 empty, NaN or infinite sample(s)", SitstandWarning)
        raise SitstandError("sts01.csv: no seat-off found")

    outcome = SubjectOutcome(subject="s", dataset=str(tmp_path), ok=False)
    with contextlib.ExitStack() as hold:
        _run_steps([("segment-phases", step)], outcome, tmp_path, lambda *a: None, hold)
    assert outcome.error == "segment-phases: sts01.csv: no seat-off found" and not outcome.ok
    assert outcome.warnings == ["segment-phases: sts01.csv: channel 'Seat_Fz': 3 empty, NaN or infinite sample(s)"]
