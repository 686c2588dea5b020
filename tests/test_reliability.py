"""Issue 15, items 3, 4 and 6: no traceback for what goes wrong outside the numbers (encodings,
config types, output folders, permissions, disk full, file-size limits), the config file fully
checked, one writer per dataset (the lock), and a damaged manifest that says how to recover."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandError
from sitstand_cli.steps.ingest import ingest_subject
from sitstand_cli.io.lock import LOCK_FILE, dataset_lock
from sitstand_cli.io.store import MANIFEST
from test_ingest import make_subject

runner = CliRunner()


def one_line_error(result) -> str:
    """The run failed with exit 1 and exactly one 'error:' line, no traceback; that line."""
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, result.stderr
    return lines[0]


def nothing_written(ds: Path) -> bool:
    """No dataset outputs (and no staging leftovers) under ``ds``."""
    if not ds.exists():
        return True
    names = [p.relative_to(ds).as_posix() for p in ds.rglob("*")]
    return not [n for n in names if n not in (LOCK_FILE,)]


@pytest.fixture
def ingested(tmp_path: Path) -> tuple[Path, Path]:
    subj = make_subject(tmp_path / "subj")
    ingest_subject(subj, tmp_path / "ds")
    return subj, tmp_path / "ds"


# -- item 3: one line instead of a traceback ---------------------------------------------------

def test_non_utf8_subject_file(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    text = (subj / "subject.toml").read_text()
    (subj / "subject.toml").write_bytes(text.replace('id = "S01"', 'id = "S\xe901"').encode("latin-1"))
    line = one_line_error(runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")]))
    assert "subject.toml: the subject file is not UTF-8 text (byte 0xe9 at line 4, column 8)" in line
    assert not (tmp_path / "ds").exists()  # the folder ingest would have made is not left behind


@pytest.mark.parametrize("command", ["filter", "segment-phases", "extract-synergies", "run"])
def test_non_utf8_config(ingested: tuple[Path, Path], tmp_path: Path, command: str) -> None:
    subj, ds = ingested
    cfg = tmp_path / "cfg.toml"
    cfg.write_bytes(b"# r\xe9glages\n[filter]\nemg_order = 2\n")
    args = [command, str(subj), "--out", str(tmp_path / "out")] if command == "run" else [command, str(ds)]
    line = one_line_error(runner.invoke(app, args + ["--config", str(cfg)]))
    assert "cfg.toml: the config file is not UTF-8 text (byte 0xe9 at line 1, column 4)" in line


@pytest.mark.parametrize("body, message", [
    ('[filter]\nemg_highpass_hz = "ten"\n', "filter parameter emg_highpass_hz = 'ten': expected a number or 'none'"),
    ("[filter]\nemg_order = 2.5\n", "filter parameter emg_order = 2.5: expected an integer"),
    ("[filter]\nemg_order = true\n", "filter parameter emg_order = True: expected an integer"),
    ("[filter]\nmarker_cutoff_hz = nan\n", "filter parameter marker_cutoff_hz = nan: expected a number"),
    ('[filter]\ncorrect_cutoff = "yes"\n', "filter parameter correct_cutoff = 'yes': expected true or false"),
    ("[filter]\nforce_cutoff_hz = 'none'\n", "filter parameter force_cutoff_hz = 'none': expected a number"),
])
def test_wrong_typed_config_value(ingested: tuple[Path, Path], tmp_path: Path, body: str, message: str) -> None:
    _, ds = ingested
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(body)
    line = one_line_error(runner.invoke(app, ["filter", str(ds), "--config", str(cfg)]))
    assert f"cfg.toml: {message}" in line
    manifest = json.loads((ds / MANIFEST).read_text())
    assert [s["step"] for s in manifest["steps"]] == ["ingest"]


def test_wrong_typed_config_value_in_run(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    cfg = tmp_path / "cfg.toml"
    cfg.write_text('[simulate]\ndrop_synergies = [1, "two"]\n')
    line = one_line_error(runner.invoke(app, ["run", str(subj), "--out", str(tmp_path / "out"), "--config", str(cfg)]))
    assert "cfg.toml [simulate]: simulate parameter drop_synergies = [1, 'two']: expected a list of integers" in line
    assert not (tmp_path / "out" / "subj").exists()


@pytest.mark.parametrize("command", ["ingest", "run"])
def test_out_naming_an_existing_file(tmp_path: Path, command: str) -> None:
    subj = make_subject(tmp_path / "subj")
    target = tmp_path / "taken"
    target.write_text("not a folder\n")
    line = one_line_error(runner.invoke(app, [command, str(subj), "--out", str(target)]))
    assert "taken: exists and is not a folder" in line
    assert target.read_text() == "not a folder\n"


def test_read_only_output_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    subj = make_subject(tmp_path / "subj")
    ro = tmp_path / "readonly"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() == 0:  # root writes anyway: make the system refuse as it would a user
        real_mkdir = os.mkdir

        def refuse(path, *args, **kwargs):
            if str(path).startswith(str(ro)):
                raise PermissionError(errno.EACCES, "Permission denied", str(path))
            return real_mkdir(path, *args, **kwargs)
        monkeypatch.setattr(os, "mkdir", refuse)
    try:
        for args in (["ingest", str(subj), "--out", str(ro / "ds")],
                     ["run", str(subj), "--out", str(ro), "--no-report"]):
            line = one_line_error(runner.invoke(app, args))
            assert "readonly" in line and "permission denied" in line, line
    finally:
        ro.chmod(0o755)
    assert list(ro.iterdir()) == []


def test_read_only_dataset_for_a_later_step(ingested: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    _, ds = ingested
    import sitstand_cli.io.store as store

    def refuse(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")
    monkeypatch.setattr(store.tempfile, "mkdtemp", refuse)
    line = one_line_error(runner.invoke(app, ["filter", str(ds)]))
    assert f"{ds}: cannot write (permission denied)" in line


def test_disk_full_is_one_line_and_leaves_the_dataset(ingested: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    _, ds = ingested
    before = sorted(p.relative_to(ds).as_posix() for p in ds.rglob("*"))
    manifest = (ds / MANIFEST).read_bytes()
    import sitstand_cli.io.store as store

    calls = {"n": 0}
    real = store.pq.write_table

    def fill_up(table, where, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:  # some outputs already staged: they must not land
            raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] No space left on device")
        return real(table, where, **kwargs)
    monkeypatch.setattr(store.pq, "write_table", fill_up)
    line = one_line_error(runner.invoke(app, ["filter", str(ds)]))
    assert "filtered/" in line and "cannot write (no space left on the device" in line
    assert sorted(p.relative_to(ds).as_posix() for p in ds.rglob("*")) == before
    assert (ds / MANIFEST).read_bytes() == manifest


FSIZE_SCRIPT = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG instead of a kill, as under a batch system
resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
from sitstand_cli.cli import app
sys.argv = ["sitstand"] + sys.argv[1:]
app()
"""


@pytest.mark.parametrize("command", ["ingest", "run"])
def test_file_size_limit(tmp_path: Path, command: str) -> None:
    """RLIMIT_FSIZE smaller than the EMG table: EFBIG in a real process, one line, nothing left."""
    subj = make_subject(tmp_path / "subj")
    out = tmp_path / "out"
    args = [command, str(subj), "--out", str(out)] + (["--no-report"] if command == "run" else [])
    proc = subprocess.run([sys.executable, "-c", FSIZE_SCRIPT.format(limit=60_000), *args],
                          capture_output=True, text=True, timeout=300, env=os.environ | {"COLUMNS": "200"})
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    assert "emg.parquet: cannot write (file too large" in errors[0]
    ds = out / "subj" if command == "run" else out
    assert nothing_written(ds), sorted(p.name for p in ds.rglob("*"))


# -- item 4: the config file fully checked -----------------------------------------------------

@pytest.mark.parametrize("command", ["filter", "segment-phases", "extract-synergies", "run"])
def test_unknown_config_table(ingested: tuple[Path, Path], tmp_path: Path, command: str) -> None:
    subj, ds = ingested
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[filtre]\nemg_highpass_hz = 20\n")
    args = [command, str(subj), "--out", str(tmp_path / "out")] if command == "run" else [command, str(ds)]
    line = one_line_error(runner.invoke(app, args + ["--config", str(cfg)]))
    assert "cfg.toml: unknown table [filtre]" in line
    assert "[filter], [segment-phases], [invdyn], [extract-synergies], [simulate]" in line


@pytest.mark.parametrize("body, message", [
    ("emg_highpass_hz = 20\n", "unknown top-level key 'emg_highpass_hz'"),
    ("filter = 3\n", "[filter] must be a table, found filter = 3"),
    ("[filter]\nemg_higpass_hz = 20\n", "unknown filter parameter 'emg_higpass_hz'"),
])
def test_config_shape_errors(ingested: tuple[Path, Path], tmp_path: Path, body: str, message: str) -> None:
    _, ds = ingested
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(body)
    assert message in one_line_error(runner.invoke(app, ["filter", str(ds), "--config", str(cfg)]))


def test_other_steps_tables_are_accepted(ingested: tuple[Path, Path], tmp_path: Path) -> None:
    """One config file serves 'run' and the single steps: a step ignores the others' tables."""
    _, ds = ingested
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[filter]\nforce_cutoff_hz = 15\n[simulate]\ndelay_s = 0.1\n[invdyn]\nviscosity_nms_per_rad = 0\n")
    result = runner.invoke(app, ["filter", str(ds), "--config", str(cfg)])
    assert result.exit_code == 0, result.output
    entry = json.loads((ds / MANIFEST).read_text())["steps"][-1]
    assert entry["step"] == "filter" and entry["parameters"]["force_cutoff_hz"] == 15


# -- item 6: one writer per dataset ------------------------------------------------------------

HOLDER = """
import sys
from sitstand_cli.io.lock import dataset_lock
with dataset_lock(sys.argv[1]):
    print("held", flush=True)
    sys.stdin.read()
"""


def _hold(ds: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(ds)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _release(proc: subprocess.Popen) -> None:
    proc.stdin.close()
    proc.wait(timeout=30)
    proc.stdout.close()


def test_second_writer_refused_with_one_line(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    ds = tmp_path / "runs" / "subj"  # where 'run --out runs' puts this subject's dataset
    ingest_subject(subj, ds)
    holder = _hold(ds)
    try:
        line = one_line_error(runner.invoke(app, ["filter", str(ds)]))
        assert f"{ds}: in use by sitstand process {holder.pid}" in line and "wait for it to finish" in line
        again = one_line_error(runner.invoke(app, ["ingest", str(subj), "--out", str(ds), "--force"]))
        assert "in use by" in again
        run = runner.invoke(app, ["run", str(subj), "--out", str(tmp_path / "runs"), "--no-report"])
        assert run.exit_code == 1 and f"error: subj: {ds}: in use by sitstand process {holder.pid}" in run.stderr
        assert [s["step"] for s in json.loads((ds / MANIFEST).read_text())["steps"]] == ["ingest"]
    finally:
        _release(holder)
    result = runner.invoke(app, ["filter", str(ds)])  # the lock went with its holder
    assert result.exit_code == 0, result.output


def test_lock_released_by_kill_9(ingested: tuple[Path, Path]) -> None:
    _, ds = ingested
    holder = _hold(ds)
    holder.send_signal(signal.SIGKILL)
    _release(holder)
    with dataset_lock(ds):  # no stale lock: the kernel dropped it with the process
        pass


def test_lock_is_reentrant_in_one_process(ingested: tuple[Path, Path]) -> None:
    subj, ds = ingested
    with dataset_lock(ds):
        with dataset_lock(ds):
            assert ingest_subject(subj, ds).status == "up to date"
    _release(_hold(ds))  # and released when the outer block ends


# -- item 6: a damaged manifest ----------------------------------------------------------------

@pytest.mark.parametrize("damage", ["truncate", "empty", "not-an-object", "not-utf8"])
def test_damaged_manifest_says_how_to_recover_and_force_rebuilds(ingested: tuple[Path, Path], damage: str) -> None:
    subj, ds = ingested
    path = ds / MANIFEST
    text = path.read_bytes()
    path.write_bytes({"truncate": text[: int(len(text) * 0.9)], "empty": b"", "not-an-object": b"[1, 2]\n",
                      "not-utf8": b"\xff\xfe{"}[damage])
    for args in (["filter", str(ds)], ["ingest", str(subj), "--out", str(ds)]):
        line = one_line_error(runner.invoke(app, args))
        assert f"{MANIFEST}: corrupt manifest" in line
        assert f"--out {ds} --force'" in line
        if damage == "truncate":  # the subject folder is still legible in what is left
            assert f"'sitstand ingest {subj.resolve()} --out" in line
    rebuilt = runner.invoke(app, ["ingest", str(subj), "--out", str(ds), "--force"])
    assert rebuilt.exit_code == 0, rebuilt.output
    manifest = json.loads(path.read_text())
    assert [s["step"] for s in manifest["steps"]] == ["ingest"] and set(manifest["recordings"]) == {"sts01"}
    assert runner.invoke(app, ["filter", str(ds)]).exit_code == 0


# -- item 3: messages that name the file and say what was found --------------------------------

def _edit_emg(c3d_path: Path, edit) -> None:
    import ezc3d

    c3d = ezc3d.c3d(str(c3d_path))
    analogs = c3d["data"]["analogs"]
    edit(analogs[0])  # (channel, sample)
    c3d["data"]["analogs"] = analogs
    c3d.write(str(c3d_path))


def test_nan_emg_names_file_channel_and_first_sample(tmp_path: Path) -> None:
    import numpy as np

    subj = make_subject(tmp_path / "subj")

    def poison(a):
        a[2, 700:750] = np.nan
    _edit_emg(subj / "sts01.c3d", poison)
    ds = tmp_path / "ds"
    # NaN EMG is refused at ingest (docs/data_quality.md): the error names the file, the
    # channel and the first bad sample, and nothing is written
    line = one_line_error(runner.invoke(app, ["ingest", str(subj), "--out", str(ds)]))
    assert "sts01.c3d: EMG channel 'EMG_SOL' (SOL) has 50 missing sample(s)" in line
    assert "first at sample 701 (t = 0.700 s)" in line
    assert not ds.exists()


def test_force_times_in_ms_named_with_the_likely_cause(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    csv = subj / "sts01_force.csv"
    lines = csv.read_text().splitlines()
    rows = [lines[0]] + [",".join([f"{float(r.split(',')[0]) * 1000:.4f}"] + r.split(",")[1:]) for r in lines[1:]]
    csv.write_text("\n".join(rows) + "\n")
    ds = tmp_path / "ds"
    assert runner.invoke(app, ["ingest", str(subj), "--out", str(ds)]).exit_code == 0
    line = one_line_error(runner.invoke(app, ["filter", str(ds)]))
    assert "sts01_force.csv (recording 'sts01', force): invalid cutoff_hz = 20.0 Hz" in line
    assert "are the times in milliseconds?" in line and "1984.38 s for 128 samples" in line
    # saying so in the header is the fix: the importer converts
    csv.write_text("\n".join(["time [ms]" + rows[0][len("time"):]] + rows[1:]) + "\n")
    assert runner.invoke(app, ["ingest", str(subj), "--out", str(ds)]).exit_code == 0
    assert runner.invoke(app, ["filter", str(ds)]).exit_code == 0
    import pyarrow.parquet as pq

    time = pq.read_table(ds / "recordings" / "sts01" / "force.parquet").column("time").to_numpy()
    # the file's first time (−0.25 s) + the subject file's offset 0.25 s + 127 samples at 64 Hz
    assert time[-1] == pytest.approx(127 / 64, rel=1e-9)


def test_flat_channel_with_a_spike_is_not_called_clipped(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")

    def dead(a):
        a[0, :] = 0.0
        a[0, 1234] = 0.004
    _edit_emg(subj / "sts01.c3d", dead)
    result = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 0, result.output
    warnings = [ln for ln in result.stderr.splitlines() if "EMG_TA" in ln]
    assert len(warnings) == 1 and "clipped" not in warnings[0], warnings
    assert ("channel 'EMG_TA (TA)' is flat: 99.95 % of samples at 0 V, the other 1 between 0.004 and 0.004"
            in warnings[0])
