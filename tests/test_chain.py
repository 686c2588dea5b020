"""The chain as a user runs it: every step on a small synthetic subject, re-runs that skip,
a parameter change that redoes only what depends on it, batches (processes and Dask), and
failures that do not stop the others."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from sitstand_cli.chain import ChainOptions, find_subjects, run_batch, run_subject
from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandError
from sitstand_cli.io.store import load_manifest, step_entry

runner = CliRunner()
FAST = {"synergies": {"restarts": 2, "n_max": 6}}


@pytest.fixture(scope="session")
def small_subject(tmp_path_factory) -> Path:
    """One recording with two sit-to-stands (made once per test session)."""
    from sitstand_cli.synth import make_subject

    folder = tmp_path_factory.mktemp("subjects") / "small"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(folder, seed=1, recordings=1, repetitions=2, duration_s=16.0, check_muscles=False)
    return folder


@pytest.fixture(scope="session")
def chain_run(small_subject: Path, tmp_path_factory) -> Path:
    """The whole chain (without the report) on the small subject."""
    out = tmp_path_factory.mktemp("runs")
    outcome = run_subject(small_subject, out, ChainOptions(**FAST, report=False))
    assert outcome.ok, outcome.error
    return Path(outcome.dataset)


def test_every_step_recorded_with_provenance(chain_run: Path) -> None:
    manifest = load_manifest(chain_run)
    steps = [s["step"] for s in manifest["steps"]]
    assert steps == ["ingest", "filter", "segment-phases", "invdyn", "extract-synergies:emg",
                     "extract-synergies:invdyn", "extract-synergies:invdyn_strength", "simulate"]
    for entry in manifest["steps"]:
        assert entry["inputs"] and entry["outputs"] and entry["sitstand_version"]
        for rel, digest in entry["outputs"].items():
            assert (chain_run / rel).is_file() and len(digest) == 64
    reps = pd.read_parquet(chain_run / "phases" / "repetitions.parquet")
    assert len(reps) == 2 and not reps["dropped"].any()
    summary = json.loads((chain_run / "simulate" / "summary.json").read_text())
    assert {"configured", "all_synergies_off"} <= set(summary["summary"])
    assert summary["parameters"]["preset"] == "stable"


def test_windows_are_on_the_stated_grids(chain_run: Path) -> None:
    fine = pd.read_parquet(chain_run / "phases" / "windows_fine.parquet")
    one = fine[fine["rep_id"] == 0]
    assert len(one) == 2001 and one["time"].iloc[-1] == pytest.approx(2.0)
    coarse = pd.read_parquet(chain_run / "phases" / "windows_synergy.parquet")
    assert (coarse["rep_id"] == 0).sum() == 200


def test_rerun_skips_and_a_parameter_change_redoes_only_dependants(small_subject: Path, chain_run: Path) -> None:
    out = chain_run.parent
    again = run_subject(small_subject, out, ChainOptions(**FAST, report=False))
    assert set(again.steps.values()) == {"up to date"}
    changed = run_subject(small_subject, out, ChainOptions(**FAST, report=False, simulate={"delay_s": 0.05}))
    assert changed.steps["simulate"] == "done"
    assert all(v == "up to date" for k, v in changed.steps.items() if k != "simulate")
    # a filter change redoes the filter and everything after it
    refilter = run_subject(small_subject, out, ChainOptions(**FAST, report=False, filter={"emg_envelope_hz": 6.0},
                                                            simulate={"delay_s": 0.05}))
    assert refilter.steps["ingest"] == "up to date"
    assert refilter.steps["filter"] == "done" and refilter.steps["segment-phases"] == "done"


def test_synergies_from_a_user_table(chain_run: Path, tmp_path: Path) -> None:
    act = pd.read_parquet(chain_run / "invdyn" / "activations.parquet")
    table = act[act["rep_id"] >= 0][["rep_id", "time"] + [c for c in act.columns if c.startswith("act_")]]
    table = table.rename(columns=lambda c: c.removeprefix("act_")).rename(columns={"rep_id": "repetition"})
    path = tmp_path / "acts.csv"
    table.to_csv(path, index=False)
    result = runner.invoke(app, ["extract-synergies", "--table", str(path), "--out", str(tmp_path / "syn"),
                                 "--restarts", "2", "--n-max", "5"])
    assert result.exit_code == 0, result.output
    assert "chosen number of synergies" in result.stdout
    assert (tmp_path / "syn" / "synergies" / "table" / "W.parquet").is_file()


def test_simulate_sweep_is_one_batch_and_tabulated(chain_run: Path) -> None:
    result = runner.invoke(app, ["simulate", str(chain_run), "--sweep", "chair_height_m=0.50:0.60:0.05",
                                 "--sweep", "synergy_scale_1=0,1"])
    assert result.exit_code == 0, result.output
    sweep = pd.read_parquet(chain_run / "simulate" / "sweep.parquet")
    assert len(sweep) == 6
    np.testing.assert_allclose(sorted(set(sweep["chair_height_m"])), [0.50, 0.55, 0.60])
    assert {"stood_up", "diverged", "rms_knee_deg", "posture_share"} <= set(sweep.columns)


def test_bad_simulate_options(chain_run: Path) -> None:
    r = runner.invoke(app, ["simulate", str(chain_run), "--drop-synergy", "99", "--force"])
    assert r.exit_code == 1 and "--drop-synergy" in r.stderr
    r = runner.invoke(app, ["simulate", str(chain_run), "--dt-s", "0.003", "--force"])
    assert r.exit_code == 1 and "delay" in r.stderr
    r = runner.invoke(app, ["simulate", str(chain_run), "--sweep", "gravity=1:2:1", "--force"])
    assert r.exit_code == 1 and "gravity" in r.stderr


def test_steps_need_their_inputs(tmp_path: Path, small_subject: Path) -> None:
    from sitstand_cli.steps.ingest import ingest_subject
    from sitstand_cli.steps import run_invdyn

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ingest_subject(small_subject, tmp_path / "ds")
    with pytest.raises(SitstandError, match="'invdyn' needs the outputs of 'segment-phases'"):
        run_invdyn(tmp_path / "ds")


def test_batch_with_a_failing_subject(small_subject: Path, tmp_path: Path) -> None:
    batch = tmp_path / "batch"
    shutil.copytree(small_subject, batch / "good")
    shutil.copytree(small_subject, batch / "broken")
    (batch / "broken" / "sts01.c3d").write_bytes(b"not a c3d")
    subjects = find_subjects([batch])
    assert [s.name for s in subjects] == ["broken", "good"]
    result = runner.invoke(app, ["run", str(batch), "--out", str(tmp_path / "out"), "--no-report",
                                 "--config", str(_config(tmp_path))])
    assert result.exit_code == 1
    assert "broken" in result.stdout and "failed" in result.stdout and "ingest" in result.stdout
    assert step_entry(load_manifest(tmp_path / "out" / "good"), "simulate") is not None


def _config(tmp_path: Path) -> Path:
    path = tmp_path / "fast.toml"
    path.write_text("[extract-synergies]\nrestarts = 2\nn_max = 6\n")
    return path


def _compare(a: Path, b: Path) -> None:
    """Every table of the two datasets is identical, value for value (no tolerance)."""
    tables = sorted(p.relative_to(a) for p in a.rglob("*.parquet"))
    assert tables == sorted(p.relative_to(b) for p in b.rglob("*.parquet"))
    assert len(tables) >= 15  # recordings, filtered, phases, invdyn, both synergy sources, simulate
    for rel in tables:
        pd.testing.assert_frame_equal(pd.read_parquet(a / rel), pd.read_parquet(b / rel), check_exact=True)


@pytest.mark.parametrize(("workers", "subjects", "expected"), [
    (1, 8, (1, 1)),      # one core: one subject at a time, single-threaded
    (2, 8, (2, 1)),      # two single-threaded processes
    (2, 1, (1, 2)),      # one subject gets both cores as threads
    (None, 1, (1, 2)),   # default: every core
    (None, 8, (2, 1)),
    (4, 2, (2, 1)),      # no more processes than subjects; threads never beyond the machine's cores
    (8, 3, (3, 1)),
    (8, 8, (8, 1)),      # the user's number of processes is honoured (like make -j)
])
def test_workers_is_a_core_budget(workers, subjects, expected) -> None:
    from sitstand_cli.chain import plan_workers

    assert plan_workers(workers, subjects, cpus=2) == expected


def test_workers_must_be_positive() -> None:
    from sitstand_cli.chain import plan_workers

    with pytest.raises(SitstandError, match="--workers"):
        plan_workers(0, 3, cpus=2)


def test_process_pool_and_dask_give_identical_outputs(small_subject: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed", reason="dask.distributed is an optional extra")
    batch = tmp_path / "batch"
    for name in ("a", "b"):
        shutil.copytree(small_subject, batch / name)
    subjects = find_subjects([batch])
    options = ChainOptions(**FAST, report=False)
    serial = run_batch(subjects, tmp_path / "serial", options, workers=1)  # one core, in this process
    pooled = run_batch(subjects, tmp_path / "pool", options, workers=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        dask = run_batch(subjects, tmp_path / "dask", options, scheduler=client)
    assert all(o.ok for o in serial + pooled + dask), [o.error for o in serial + pooled + dask]
    for name in ("a", "b"):
        _compare(tmp_path / "serial" / name, tmp_path / "pool" / name)
        _compare(tmp_path / "serial" / name, tmp_path / "dask" / name)


def test_force_only_recording_through_the_cli(tmp_path: Path) -> None:
    """A real chair recording with no markers and no EMG (Eurobench, load cells in volts):
    seat-offs and windows from the force alone, the marker phases marked missing."""
    from conftest import shared_file

    src = shared_file("external/eurobench_pi_bench/subject_01_5sts_chair_raw_01.csv")
    subj = tmp_path / "eb01"
    subj.mkdir()
    shutil.copy(src, subj / "trial.csv")  # the subject folder must hold its files
    (subj / "subject.toml").write_text("""format = 1
[subject]
id = "eb01"
body_mass_kg = 70.0
height_m = 1.70
[[recording]]
name = "5sts"
file = "trial.csv"
force_file = "trial.csv"
[force]
seat_Fx = "Fx_seat"
seat_Fz = "Fz_seat"
[force.scale]
seat_Fx = 40.0
seat_Fz = 40.0
""")
    ds = tmp_path / "ds"
    for args in (["ingest", str(subj), "--out", str(ds)], ["filter", str(ds)], ["segment-phases", str(ds)]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    assert "no markers" in result.stderr and "5 repetitions" in result.stdout
    reps = pd.read_parquet(ds / "phases" / "repetitions.parquet")
    assert len(reps) == 5 and not reps["dropped"].any()
    assert reps[["phase1_s", "phase3_s", "phase4_s"]].isna().all().all()
    assert (reps["phase2_s"] == 1.0).all()
    # invdyn needs the markers: one clear line, non-zero exit
    result = runner.invoke(app, ["invdyn", str(ds)])
    assert result.exit_code == 1 and "invdyn needs markers" in result.stderr


def test_empty_chair_recording_sets_the_tare(small_subject: Path, tmp_path: Path) -> None:
    subj = tmp_path / "subj"
    shutil.copytree(small_subject, subj)
    t = np.arange(0, 5, 1 / 64)
    rows = "\n".join(f"{x:.6f},0.0,12.5,0.0,0.0" for x in t)
    (subj / "empty.csv").write_text("time,Seat_Fx [N],Seat_Fz [N],Foot_Fx [N],Foot_Fz [N]\n" + rows + "\n")
    text = (subj / "subject.toml").read_text()
    text = text.replace("[emg]", '[[recording]]\nname = "empty"\nfile = "empty.csv"\nforce_file = "empty.csv"\n'
                                   'role = "empty_chair"\n\n[emg]', 1)
    (subj / "subject.toml").write_text(text)
    ds = tmp_path / "ds"
    for args in (["ingest", str(subj), "--out", str(ds)], ["filter", str(ds)],
                 ["segment-phases", str(ds), "--tare", "empty-chair"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    assert "seat tare (empty-chair)" in result.stdout
    reps = pd.read_parquet(ds / "phases" / "repetitions.parquet")
    np.testing.assert_allclose(reps["tare_level"], 12.5, atol=1e-6)
    assert len(reps) == 2 and not reps["dropped"].any()


def test_the_report_workers_start_after_the_first_step_with_work(tmp_path, monkeypatch):
    """The chain starts the report's render pool once a step before the report has done work
    (so the workers start while single-threaded steps run), hands it to the report, and shuts it
    down at the end; a chain whose steps are all up to date starts none."""
    from sitstand_cli import chain, figpool
    from sitstand_cli.chain import SubjectOutcome
    from sitstand_cli.steps import StepResult

    from sitstand_cli.io.store import save_manifest

    monkeypatch.setattr(figpool, "render_workers", lambda: 2)
    save_manifest(tmp_path, {"format": 1, "steps": []})  # the chain reads its headline results at the end
    seen: list[object] = []

    def step(status):
        return lambda: StepResult("x", status)

    def report():
        seen.append(figpool._STARTED.get(1))
        return StepResult("report", "written")

    plan = [("ingest", step("up to date")), ("filter", step("written")),
            ("invdyn", lambda: seen.append(figpool._STARTED.get(1)) or StepResult("invdyn", "written")),
            ("report", report)]
    out = chain._run_plan(plan, SubjectOutcome("s", str(tmp_path), False), tmp_path, lambda *a: None)
    assert out.steps == {"ingest": "up to date", "filter": "done", "invdyn": "done", "report": "done"}
    assert seen[0] is not None and seen[1] is seen[0]  # started after filter, the same pool in the report
    assert seen[0]._shutdown_thread and figpool._STARTED == {}  # shut down when the chain ended

    seen.clear()
    current = [("ingest", step("up to date")), ("invdyn", lambda: seen.append(figpool._STARTED.get(1))
                                                 or StepResult("invdyn", "up to date")), ("report", report)]
    chain._run_plan(current, SubjectOutcome("s", str(tmp_path), False), tmp_path, lambda *a: None)
    assert seen == [None, None]
