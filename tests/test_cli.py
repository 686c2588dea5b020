"""The command line through Typer's CliRunner: help, version, errors as one line."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from sitstand_cli import __version__
from sitstand_cli.cli import app
from test_ingest import make_subject

runner = CliRunner()
COMMANDS = ["inspect", "init", "ingest", "importers", "filter", "segment-phases", "extract-synergies", "invdyn",
            "simulate", "report", "run"]


def test_version() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"sitstand {__version__}"


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command: str) -> None:
    result = runner.invoke(app, [command, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output


def test_importers_table() -> None:
    result = runner.invoke(app, ["importers"])
    assert result.exit_code == 0
    assert "sitstand-c3d" in result.stdout and "sitstand-csv" in result.stdout and "loaded" in result.stdout


def test_ingest_then_up_to_date(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    first = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert first.exit_code == 0, first.output
    assert "ingested 1 recording" in first.stdout
    again = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert again.exit_code == 0 and "up to date" in again.stdout


def test_error_is_one_line_and_nonzero(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj", emg_map={"TA": "NOPE"})
    result = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 1
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "'NOPE' (TA) not found" in lines[0]
    assert "Traceback" not in result.output


def test_missing_source(tmp_path: Path) -> None:
    result = runner.invoke(app, ["ingest", str(tmp_path / "nothing"), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 1 and "no such file or folder" in result.stderr


def test_unknown_importer_option(tmp_path: Path) -> None:
    subj = make_subject(tmp_path / "subj")
    result = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds"), "--importer", "xls"])
    assert result.exit_code == 1 and "unknown importer 'xls'" in result.stderr


def test_bracketed_text_in_errors_is_shown(tmp_path: Path) -> None:
    # "[[recording]]" must survive the terminal's markup
    subj = make_subject(tmp_path / "subj")
    text = (subj / "subject.toml").read_text()
    (subj / "subject.toml").write_text(text[: text.index("[[recording]]")] + "[emg]\nTA = \"EMG_TA\"\n")
    result = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 1
    assert "[[recording]]: no recordings listed" in result.stderr


def test_bare_file_importer_options(tmp_path: Path) -> None:
    rows = "\n".join(f"{t:.6f},{t * 2:.3f}" for t in (0.0, 0.001, 0.0021, 0.003, 0.0041, 0.005))
    path = tmp_path / "irregular.csv"
    path.write_text("time,EMG1\n" + rows + "\n")
    refused = runner.invoke(app, ["ingest", str(path), "--out", str(tmp_path / "a")])
    assert refused.exit_code == 1 and "--option resample=true" in refused.stderr
    ok = runner.invoke(app, ["ingest", str(path), "--out", str(tmp_path / "b"), "--option", "resample=true"])
    assert ok.exit_code == 0, ok.output
    assert "resampled" in ok.stderr
    bad = runner.invoke(app, ["ingest", str(path), "--out", str(tmp_path / "c"), "--option", "resample"])
    assert bad.exit_code == 1 and "expected KEY=VALUE" in bad.stderr
