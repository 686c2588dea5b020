"""Issue 23 item 5: the public Python API (``import sitstand``, docs/python_api.md).

Its results are the dataset's files, read lazily; its steps take the config tables' names and are
checked by the same declarations as the CLI. On the session's sample chain (shared with the
golden test) and on folders that are no dataset.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

import sitstand
from sitstand_cli.chain import _results
from sitstand_cli.errors import SitstandError

PACKAGE = Path(sitstand.__file__).parent


def test_the_package_imports_neither_typer_nor_rich() -> None:
    for path in PACKAGE.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert name.split(".")[0] not in ("typer", "rich", "click"), (path.name, name)
                assert not name.startswith(("sitstand_cli.cli", "sitstand_cli.cli_")), (path.name, name)
    code = "import sys, sitstand; print(sorted(m for m in sys.modules if m.split('.')[0] in ('typer', 'rich', 'click')))"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"


def test_public_names() -> None:
    assert set(sitstand.__all__) == {"Dataset", "SitstandError", "SitstandWarning", "Synergies", "__version__",
                                     "extract_synergies", "filter", "ingest", "invdyn", "open_dataset", "report",
                                     "run", "segment_phases", "simulate"}
    for name in sitstand.__all__:
        obj = getattr(sitstand, name)
        if callable(obj) and not isinstance(obj, type):
            assert "Examples\n    --------" in (obj.__doc__ or "") or name == "report" or "Parameters" in obj.__doc__, name


def test_the_results_are_the_files(sample_chain: Path) -> None:
    ds = sitstand.open_dataset(sample_chain)
    read = lambda rel: pd.read_parquet(sample_chain / rel)  # noqa: E731 - the reference: the file itself
    pd.testing.assert_frame_equal(ds.repetitions, read("phases/repetitions.parquet"))
    fine = read("phases/windows_fine.parquet")
    pd.testing.assert_frame_equal(ds.windows("fine"), fine)
    assert ds.angles.columns.tolist() == ["rep_id", "recording", "repetition", "time", "theta_1", "theta_2", "theta_3",
                                          "theta_4"]
    assert (ds.angles["theta_2"].to_numpy() == fine["theta_2"].to_numpy()).all()
    pd.testing.assert_frame_equal(ds.torques, read("invdyn/torques.parquet"))
    pd.testing.assert_frame_equal(ds.activations, read("invdyn/activations.parquet"))
    pd.testing.assert_frame_equal(ds.simulation, read("simulate/trajectory.parquet"))
    assert len(ds.windows("synergy")["time"].unique()) == 200
    for source in ("emg", "invdyn", "invdyn_strength"):
        syn = ds.synergies(source)
        W = read(f"synergies/{source}/W.parquet")
        C = read(f"synergies/{source}/C.parquet")
        assert syn.muscles == W["muscle"].tolist() and syn.W.shape == (len(W), syn.n)
        assert syn.n == ds.summary(f"extract-synergies:{source}")["n"]
        for j in range(1, syn.n + 1):
            assert (syn.W[f"W{j}"].to_numpy() == W[f"W{j}_mean"].to_numpy()).all()
            assert (syn.W_sd[f"W{j}"].to_numpy() == W[f"W{j}_sd"].to_numpy()).all()
            assert (syn.C[f"C{j}"].to_numpy() == C[f"C{j}_mean"].to_numpy()).all()
        assert (syn.C.index.to_numpy() == C["time"].to_numpy()).all()
    assert ds.synergies("emg").muscles == ds.subject["emg_muscles"]
    assert ds.simulation_summary["configured"]["stood_up"]["verdict"] is True
    assert ds.results == _results(sample_chain) and ds.results["repetitions"] == 10
    steps = ds.provenance.set_index("step")
    assert steps.loc["invdyn", "parameters"]["per_repetition"] is True  # the chain's choice
    assert all(len(h) == 64 for h in steps.loc["filter", "outputs"].values())


def test_tables_are_read_once_and_only_when_asked(sample_chain: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sitstand_cli.io import store

    read: list[str] = []
    real = store.read_table
    monkeypatch.setattr(store, "read_table", lambda path: read.append(Path(path).name) or real(path))
    ds = sitstand.open_dataset(sample_chain)
    assert read == []
    ds.repetitions, ds.repetitions, ds.angles, ds.windows("fine")  # noqa: B018
    assert read == ["repetitions.parquet", "windows_fine.parquet"]


def test_what_is_not_there_is_one_line(tmp_path: Path, sample_chain: Path) -> None:
    with pytest.raises(SitstandError, match=r"not a sitstand dataset \(manifest.json not found"):
        sitstand.open_dataset(tmp_path)
    ds = sitstand.open_dataset(sample_chain)
    with pytest.raises(SitstandError, match=r"no synergies of source 'table'"):
        ds.synergies("table")
    with pytest.raises(SitstandError, match=r"report/summary.json: not in the dataset"):
        ds._json("report/summary.json")
    with pytest.raises(SitstandError, match=r"invalid value 'coarse' for grid: expected 'fine' or 'synergy'"):
        ds.windows("coarse")
    with pytest.raises(SitstandError, match=r"no step 'report' in the manifest"):
        ds.summary("report")


def test_parameters_are_checked_by_the_declarations(tmp_path: Path) -> None:
    """The same check, the same words as ``--config`` (the source named ``sitstand.<step>``), before
    the dataset is read."""
    cases = [
        (lambda: sitstand.filter(tmp_path, emg_order=2.5), "sitstand.filter: filter parameter emg_order = 2.5: expected an integer (1…8)"),
        (lambda: sitstand.filter(tmp_path, preset="fast"), "invalid value 'fast' for --preset: expected 'default' or 'paper'"),
        (lambda: sitstand.segment_phases(tmp_path, window_s=0), "sitstand.segment-phases: segment-phases parameter window_s = 0: expected a number (> 0 and ≤ 60 s)"),
        (lambda: sitstand.extract_synergies(tmp_path, rule="vote"), "sitstand.extract-synergies: extract-synergies parameter rule = 'vote': expected 'anova', 'threshold' or 'linear-fit'"),
        (lambda: sitstand.invdyn(tmp_path, viscosity=1.0), "sitstand.invdyn: unknown invdyn parameter 'viscosity' (expected one of free_muscle_weight, length_tolerance, muscles, per_repetition, reserve_weight, segments, viscosity_nms_per_rad)"),
        (lambda: sitstand.simulate(tmp_path, kp_scale=float("nan")), "sitstand.simulate: simulate parameter kp_scale = nan: expected a number (0…100)"),
        (lambda: sitstand.run(tmp_path, tmp_path / "out", simulat={}), "sitstand.run: unknown keyword 'simulat' (the tables are filter, segment_phases, invdyn, extract_synergies, simulate)"),
        (lambda: sitstand.run(tmp_path, tmp_path / "out", invdyn={"segments": "tabel1"}), "sitstand.run [invdyn]: invdyn parameter segments = 'tabel1': expected 'subject', 'table1', 'de_leva_male' or 'de_leva_female'"),
    ]
    for call, message in cases:
        with pytest.raises(SitstandError) as info:
            call()
        assert str(info.value) == message
    assert not (tmp_path / "out").exists()


def test_run_takes_the_config_file_and_tables_over_it(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[simulate]\ndelay_s = 0.2\n[filter]\nmarker_order = 99\n", encoding="utf-8")
    with pytest.raises(SitstandError, match=r"^.*c\.toml \[filter\]: filter parameter marker_order = 99: expected an integer \(1…8\)$"):
        sitstand.run(tmp_path, tmp_path / "out", config=cfg)
    with pytest.raises(SitstandError, match=r"not a subject folder \(no subject.toml\)"):  # the table fixes the file's value
        sitstand.run(tmp_path, tmp_path / "out", config=cfg, filter={"marker_order": 4})
    assert not (tmp_path / "out").exists()
    cfg.write_text("[simulat]\n", encoding="utf-8")
    with pytest.raises(SitstandError, match=r"c\.toml: unknown table \[simulat\]"):
        sitstand.run(tmp_path, tmp_path / "out", config=cfg)


API = {"filter": sitstand.filter, "segment-phases": sitstand.segment_phases,
       "extract-synergies": sitstand.extract_synergies, "invdyn": sitstand.invdyn, "simulate": sitstand.simulate}


def test_every_parameter_of_every_step_is_a_keyword_of_its_function(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The CLI's parameters under the same names (tests/test_cli_params.py picks, from each
    field's declaration, an allowed value other than its default): each reaches the step."""
    from test_cli_params import FIELDS, RUNS

    from sitstand_cli import steps

    got: list = []
    for command, run in RUNS.items():
        monkeypatch.setattr(steps, run, lambda dataset, params, **kw: got.append(params))
    monkeypatch.setattr(sitstand._steps, "open_dataset", lambda path: path)  # no dataset: the step was replaced
    for spec, name, value in FIELDS:
        got.clear()
        assert API[spec.command](tmp_path, **{name: value}) == tmp_path
        assert len(got) == 1 and getattr(got[0], name) == value != getattr(spec.params(), name), (spec.command, name)
