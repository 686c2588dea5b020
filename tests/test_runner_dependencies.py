"""The one step runner (sitstand_cli/steps/_runner.py): every input of every step decides whether
it is up to date, and only the steps that read a changed input redo (issue 23).

The chain runs once on a small synthetic subject (one sit-to-stand recording, its MVC copy, two
repetitions; the report's page is a stub, the report step's bookkeeping is real). Then each file
of the dataset is changed in turn, as the step that writes it would change it (new bytes and its
manifest record), and each step is asked whether it is current; the steps that must redo are
written out below by hand from what each step reads, not taken from the declarations.
"""

from __future__ import annotations

import dataclasses
import shutil
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sitstand_cli import steps
from sitstand_cli.chain import ChainOptions, run_subject
from sitstand_cli.errors import SitstandError
from sitstand_cli.io.store import load_manifest, read_arrays, save_manifest, sha256_file, write_table
from sitstand_cli.steps import StepSpec
from sitstand_cli.steps._runner import UndeclaredInput, pattern_regex

CHAIN = [s.name for s in steps.STEPS]
AFTER_INGEST = CHAIN[1:]
OPTIONS = dict(synergies={"restarts": 0, "n_max": 4}, simulate={"gains": "preset", "dt_s": 0.005})


def _stub_report(dataset: Path, out_html: Path, **_: object) -> SimpleNamespace:
    """The report step's page without its figures (the bookkeeping around it is what is tested)."""
    out_html.parent.mkdir(parents=True, exist_ok=True)
    out_html.write_text("<html>stub</html>\n", encoding="utf-8")
    summary = out_html.parent / "summary.json"
    summary.write_text("{}\n", encoding="utf-8")
    return SimpleNamespace(html=out_html, summary=summary, figures=[], warnings=[])


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> tuple[Path, Path]:
    """(subject folder, dataset) after the whole chain, report included."""
    from sitstand_cli.synth import make_subject

    root = tmp_path_factory.mktemp("runner")
    folder = root / "small"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(folder, seed=1, recordings=1, repetitions=2, duration_s=14.5, check_muscles=False)
    toml = folder / "subject.toml"
    # an MVC recording (the same file): filter reads it, segment-phases does not
    toml.write_text(toml.read_text().replace('[emg]\n', '[[recording]]\nname = "mvc01"\nfile = "sts01.c3d"\n'
                                                       'role = "mvc"\n\n[emg]\n', 1))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("sitstand_cli.report.build_report", _stub_report)
        outcome = run_subject(folder, root / "out", ChainOptions(**OPTIONS, report=True))
    assert outcome.ok, outcome.error
    assert list(outcome.steps) == CHAIN and set(outcome.steps.values()) == {"done"}
    return folder, Path(outcome.dataset)


def _params(dataset: Path) -> dict[str, object]:
    """The chain's parameters of each step; the report's page where the chain wrote it (a copied
    dataset keeps that record)."""
    p: dict[str, object] = ChainOptions(**OPTIONS).step_params()
    p["report"] = {"out": str((dataset / "report" / "report.html").resolve())}
    return p


def _stale(dataset: Path, params: dict[str, object]) -> set[str]:
    """The steps after ingest that are not up to date (each asked as its run_* function asks)."""
    out = set()
    for spec in steps.STEPS[1:]:
        with spec.begin(dataset, params.get(spec.name)) as run:
            if not run.is_current():
                out.add(spec.name)
    return out


def _rewrite(dataset: Path, rel: str) -> None:
    """New bytes in ``rel`` and the manifest's record of them, as its step would write them."""
    path = dataset / rel
    path.write_bytes(path.read_bytes() + b"\n")
    manifest = load_manifest(dataset)
    writers = [s for s in manifest["steps"] if rel in s.get("outputs", {})]
    assert len(writers) == 1, rel
    writers[0]["outputs"][rel] = sha256_file(path)
    save_manifest(dataset, manifest)


def _expected(rel: str) -> set[str]:
    """Which steps read ``rel`` (written out from the steps' code, docs/dataset_layout.md)."""
    readers: set[str] = set()
    if rel.startswith("recordings/"):
        readers.add("filter")
    if rel.startswith("filtered/sts01/"):
        readers.add("segment-phases")  # the MVC recording's filtered EMG is no input of it
    if rel in ("phases/windows_fine.parquet", "phases/windows_synergy.parquet", "phases/repetitions.parquet"):
        readers.add("invdyn")
    if rel == "phases/windows_synergy.parquet":
        readers.add("extract-synergies:emg")
    if rel == "invdyn/activations_synergy.parquet":
        readers |= {"extract-synergies:invdyn", "extract-synergies:invdyn_strength"}
    if rel in ("phases/windows_fine.parquet", "invdyn/torques.parquet", "invdyn/activations.parquet",
               "invdyn/summary.json", "synergies/invdyn_strength/selection.json") \
            or rel.startswith("synergies/invdyn_strength/drive_"):
        readers.add("simulate")
    if not rel.startswith("report/"):
        readers.add("report")  # the report shows every output
    return readers


def test_a_changed_file_makes_exactly_its_readers_stale(chain: tuple[Path, Path], tmp_path: Path) -> None:
    dataset = tmp_path / "ds"
    shutil.copytree(chain[1], dataset)
    params = _params(chain[1])
    assert _stale(dataset, params) == set()
    manifest = load_manifest(dataset)
    files = sorted({rel for s in manifest["steps"] for rel in s["outputs"]})
    assert {"recordings/mvc01/emg.parquet", "filtered/mvc01/emg.parquet", "phases/windows_synergy.parquet",
            "report/report.html"} <= set(files) and len(files) > 40
    saved = (dataset / "manifest.json").read_bytes()
    for rel in files:
        original = (dataset / rel).read_bytes()
        _rewrite(dataset, rel)
        assert _stale(dataset, params) == _expected(rel), rel
        (dataset / rel).write_bytes(original)
        (dataset / "manifest.json").write_bytes(saved)
    assert _stale(dataset, params) == set()


def test_a_changed_parameter_makes_only_its_step_stale(chain: tuple[Path, Path]) -> None:
    dataset = chain[1]
    changes = {"filter": {"emg_envelope_hz": 6.0}, "segment-phases": {"p1_m_s": 0.25},
               "invdyn": {"free_muscle_weight": 2.0}, "extract-synergies:emg": {"seed": 1},
               "extract-synergies:invdyn": {"threshold": 0.9}, "extract-synergies:invdyn_strength": {"max_iter": 999},
               "simulate": {"kp_scale": 1.1}}
    assert set(changes) | {"report"} == set(AFTER_INGEST)
    for name, values in changes.items():
        params = _params(dataset)
        params[name] = dataclasses.replace(params[name], **values)
        assert _stale(dataset, params) == {name}, name
    params = _params(dataset)
    params["report"] = {"out": str(dataset / "elsewhere.html")}
    assert _stale(dataset, params) == {"report"}


def test_a_raw_input_redoes_ingest_and_so_every_step(chain: tuple[Path, Path], tmp_path: Path) -> None:
    folder = tmp_path / "small"
    shutil.copytree(chain[0], folder)
    dataset = tmp_path / "ds"
    shutil.copytree(chain[1], dataset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert steps.ingest_subject(folder, dataset).status == "up to date"
        with (folder / "sts01_force.csv").open("a") as f:
            f.write("\n")  # the same samples, other bytes
        assert steps.ingest_subject(folder, dataset).status == "written"
        assert [s["step"] for s in load_manifest(dataset)["steps"]] == ["ingest"]  # every later step redoes
        assert steps.ingest_subject(folder, dataset).status == "up to date"
    with pytest.raises(SitstandError, match="'segment-phases' needs the outputs of 'filter'"):
        _stale(dataset, _params(chain[1]))


def test_a_changed_synergy_window_redoes_invdyn_and_what_follows(chain: tuple[Path, Path], tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 23's drift: invdyn reads phases/windows_synergy.parquet (its grid) but hashed only the
    fine windows, so a new synergy window did not redo it."""
    dataset = tmp_path / "out" / "small"
    shutil.copytree(chain[1], dataset)
    rel = "phases/windows_synergy.parquet"
    cols, meta = read_arrays(dataset / rel)
    cols["emg_TA"] = cols["emg_TA"] * 1.01
    write_table(dataset / rel, cols, meta)
    manifest = load_manifest(dataset)
    next(s for s in manifest["steps"] if s["step"] == "segment-phases")["outputs"][rel] = sha256_file(dataset / rel)
    save_manifest(dataset, manifest)
    monkeypatch.setattr("sitstand_cli.report.build_report", _stub_report)
    outcome = run_subject(chain[0], tmp_path / "out", ChainOptions(**OPTIONS, report=True))
    assert outcome.ok, outcome.error
    assert outcome.steps == {n: ("up to date" if n in ("ingest", "filter", "segment-phases") else "done") for n in CHAIN}
    again = run_subject(chain[0], tmp_path / "out", ChainOptions(**OPTIONS, report=True))
    assert set(again.steps.values()) == {"up to date"}


def test_a_muscle_file_given_as_a_parameter_is_an_input(chain: tuple[Path, Path], tmp_path: Path) -> None:
    from sitstand_cli.model.muscles import default_muscle_file

    dataset = tmp_path / "ds"
    shutil.copytree(chain[1], dataset)
    muscles = tmp_path / "muscles.toml"
    shutil.copyfile(default_muscle_file(), muscles)
    params = dataclasses.replace(_params(dataset)["invdyn"], muscles=str(muscles))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert steps.run_invdyn(dataset, params).status == "written"
        assert steps.run_invdyn(dataset, params).status == "up to date"
        with muscles.open("a") as f:
            f.write("\n# the same muscles, other bytes\n")
        result = steps.run_invdyn(dataset, params)
    assert result.status == "written"
    assert load_manifest(dataset)["steps"][-1]["inputs"][str(muscles)] == sha256_file(muscles)


def test_a_read_the_declaration_does_not_name_is_refused(chain: tuple[Path, Path]) -> None:
    dataset = chain[1]
    spec = StepSpec("probe", "probe", lambda *a, **k: None, needs=("segment-phases",),
                    reads=("phases/windows_fine.parquet",))
    with spec.begin(dataset) as run:
        with pytest.raises(UndeclaredInput, match="before is_current"):
            run.read_arrays("phases/windows_fine.parquet")
        assert run.is_current() is False  # it never ran
        assert set(run.inputs) == {"phases/windows_fine.parquet"}
        cols, _ = run.read_arrays("phases/windows_fine.parquet")
        assert np.unique(cols["rep_id"]).tolist() == [0, 1]
        with pytest.raises(UndeclaredInput, match="windows_synergy"):
            run.read_arrays("phases/windows_synergy.parquet")
        with pytest.raises(UndeclaredInput):
            run.has("invdyn/summary.json")
    wrong = dataclasses.replace(spec, select=lambda run: ["invdyn/summary.json"])
    with wrong.begin(dataset) as run, pytest.raises(UndeclaredInput, match="select chose"):
        run.is_current()
    with pytest.raises(SitstandError, match="'probe' needs the outputs of 'nothing'"):
        dataclasses.replace(spec, needs=("nothing",)).begin(dataset)


def test_the_declared_chain_inputs_are_among_the_reads() -> None:
    from test_steps_package import expand

    for spec in steps.STEPS:
        for pattern in spec.inputs:
            for rel in expand(pattern):
                assert any(pattern_regex(r).match(rel) for r in spec.reads_patterns), (spec.name, rel)
