"""Issue 13's small defects, each as a user met it: ``--tare none``, a bare-file ``filter`` that
did nothing, ``--config`` help without its table name, messages naming the recording twice,
tare levels printed as -9.32e-50, and symbolic links inside the subject folder."""

from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import write_c3d
from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandError
from sitstand_cli.steps.ingest import ingest_subject
from sitstand_cli.steps import PhaseParams
from sitstand_cli.io.store import read_arrays
from sitstand_cli.textformat import format_newtons

runner = CliRunner(env={"COLUMNS": "200"})


@pytest.fixture(scope="module")
def filtered(tmp_path_factory) -> Path:
    """A small synthetic subject, ingested and filtered (made once for this file)."""
    from sitstand_cli.synth import make_subject

    root = tmp_path_factory.mktemp("defects")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(root / "subj", seed=3, recordings=1, repetitions=2, duration_s=16.0, check_muscles=False)
    for args in (["ingest", str(root / "subj"), "--out", str(root / "ds")], ["filter", str(root / "ds")]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    return root / "ds"


def test_tare_none_runs_and_prints_zero(filtered: Path, tmp_path: Path) -> None:
    ds = Path(shutil.copytree(filtered, tmp_path / "ds"))
    result = runner.invoke(app, ["segment-phases", str(ds), "--tare", "none"])
    assert result.exit_code == 0, result.output
    assert "seat tare (none): unloaded level subtracted: sts01 0 N" in result.output
    from sitstand_cli.io.store import read_table

    reps, _ = read_table(ds / "phases" / "repetitions.parquet")
    assert (reps["tare_level"] == 0.0).all()
    from sitstand_cli.io.store import load_manifest, step_entry

    summary = step_entry(load_manifest(ds), "segment-phases")["summary"]
    assert summary["chain_lengths"] == {"sts01": "median"}  # what chain_lengths='auto' chose, recorded
    # the same from a config file, in any case
    config = tmp_path / "c.toml"
    config.write_text('[segment-phases]\ntare = "None"\n')
    again = runner.invoke(app, ["segment-phases", str(ds), "--config", str(config)])
    assert again.exit_code == 0 and "up to date" in again.output, again.output


def test_tare_values_checked() -> None:
    assert PhaseParams().with_overrides({"tare": "none"}, "test").tare == "none"
    assert PhaseParams().with_overrides({"tare": 12.5}, "test").tare == 12.5
    for bad in ("median", True, float("nan")):
        with pytest.raises(SitstandError, match=r"^test: segment-phases parameter tare = .*: expected 'auto', 'none', 'empty-chair' or a number \(-100000…100000 N\)$"):
            PhaseParams().with_overrides({"tare": bad}, "test").check()


def test_tare_levels_print_to_a_resolution() -> None:
    assert format_newtons(-9.32e-50) == "0 N"
    assert format_newtons(0.004) == "0 N" and format_newtons(-0.004) == "0 N"
    assert format_newtons(12.5) == "12.50 N"
    assert format_newtons(-3.216) == "-3.22 N"
    assert format_newtons(712.345, resolution_n=1.0) == "712 N"


def test_bare_file_filter_fails_saying_why(tmp_path: Path) -> None:
    csv = tmp_path / "trial01.csv"
    t = np.arange(128) / 64
    csv.write_text("time,Fz [N]\n" + "\n".join(f"{x:.6f},{400 + x:.3f}" for x in t) + "\n")
    assert runner.invoke(app, ["ingest", str(csv), "--out", str(tmp_path / "ds")]).exit_code == 0
    result = runner.invoke(app, ["filter", str(tmp_path / "ds")])
    assert result.exit_code == 1
    assert "nothing to filter: the recordings (trial01) have no EMG, marker or force stream" in result.output
    assert not (tmp_path / "ds" / "filtered").exists()


def test_bare_markers_with_analogs_filter_says_analogs_are_not_filtered(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    c3d = write_c3d(tmp_path / "trial01.c3d", markers_m=0.5 + 0.01 * rng.standard_normal((200, 2, 3)),
                    marker_labels=["LANK", "LKNE"], analogs=rng.standard_normal((1000, 1)),
                    analog_labels=["EMG1"], analog_units=["V"])
    assert runner.invoke(app, ["ingest", str(c3d), "--out", str(tmp_path / "ds")]).exit_code == 0
    result = runner.invoke(app, ["filter", str(tmp_path / "ds")])
    assert result.exit_code == 0, result.output
    assert "trial01: the bare file's analog channels" in result.output and "are not filtered" in result.output
    assert (tmp_path / "ds" / "filtered" / "trial01" / "markers.parquet").is_file()
    # and the next step names the recording once
    seg = runner.invoke(app, ["segment-phases", str(tmp_path / "ds")])
    assert seg.exit_code == 1
    # (no force and too few markers: whichever check fails first, the recording is named once)
    assert "recording 'trial01' left out" in seg.output and "trial01: trial01" not in seg.output


@pytest.mark.parametrize("command, table", [("filter", "[filter]"), ("segment-phases", "[segment-phases]"),
                                            ("extract-synergies", "[extract-synergies]")])
def test_config_help_keeps_the_table_name(command: str, table: str) -> None:
    result = runner.invoke(app, [command, "--help"])
    assert result.exit_code == 0
    assert f"TOML file whose {table} table sets any parameter" in result.output


def _subject_with_link(tmp_path: Path, target: Path) -> Path:
    from test_ingest import make_subject

    subj = make_subject(tmp_path / "subj")
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(subj / "sts01.c3d", target)
    os.symlink(os.path.relpath(target, subj), subj / "sts01.c3d")
    return subj


def test_symlink_to_a_file_inside_the_subject_folder_is_accepted(tmp_path: Path) -> None:
    subj = _subject_with_link(tmp_path, tmp_path / "subj" / "raw" / "sts01.c3d")
    ingest_subject(subj, tmp_path / "ds")
    cols, meta = read_arrays(tmp_path / "ds" / "recordings" / "sts01" / "markers.parquet")
    assert meta["source"]["path"] == "raw/sts01.c3d"  # the file read, named inside the folder
    # the subject folder reached through a link of its own
    os.symlink(subj, tmp_path / "alias")
    ingest_subject(tmp_path / "alias", tmp_path / "ds2")
    # a linked sub-folder whose target is inside the folder
    os.symlink("raw", subj / "data")
    text = (subj / "subject.toml").read_text().replace('file = "sts01.c3d"', 'file = "data/sts01.c3d"')
    (subj / "subject.toml").write_text(text)
    ingest_subject(subj, tmp_path / "ds3")


def test_symlink_leading_out_of_the_folder_names_its_target(tmp_path: Path) -> None:
    subj = _subject_with_link(tmp_path, tmp_path / "elsewhere" / "sts01.c3d")
    with pytest.raises(SitstandError, match=r"recording\[1\]\.file: 'sts01\.c3d' is a symbolic link .* to '.*elsewhere/sts01\.c3d', "
                                            r"outside the subject folder"):
        ingest_subject(subj, tmp_path / "ds")
