"""The chain's first steps with their recordings on two compute threads (issue 25,
sitstand_cli/parallel.py) give what one thread gives: every output file byte for byte, the same
summary and the same warnings in the same order — also when a recording fails."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import sitstand_cli.parallel as parallel
from sitstand_cli.chain import ChainOptions
from sitstand_cli.steps import STEPS


def _edit(ds: Path, rel: str, step: str, edit) -> None:
    """Change a table and record it as ``step``'s output (as if that step had written it)."""
    from sitstand_cli.io.store import load_manifest, save_manifest, sha256_file, step_entry

    table = pq.read_table(ds / rel)
    cols = {c: table[c].to_numpy().copy() for c in table.column_names}
    edit(cols)
    pq.write_table(pa.table(cols).replace_schema_metadata(table.schema.metadata), ds / rel)
    manifest = load_manifest(ds)
    step_entry(manifest, step)["outputs"][rel] = sha256_file(ds / rel)
    save_manifest(ds, manifest)


def _run_both(ds: Path, step: str, outputs: str, monkeypatch) -> dict[int, tuple]:
    spec = {s.name: s for s in STEPS}[step]
    params = ChainOptions().step_params().get(step)
    out = {}
    for threads in (1, 2):
        monkeypatch.setattr(parallel, "compute_threads", lambda n=threads: n)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = spec.run(ds, params, force=True) if spec.params is not None else spec.run(ds, force=True)
        files = {p.relative_to(ds).as_posix(): p.read_bytes() for p in sorted(ds.glob(outputs)) if p.is_file()}
        out[threads] = res, [(w.category.__name__, str(w.message)) for w in caught], files
    return out


def _assert_same(out: dict[int, tuple]) -> None:
    (r1, c1, f1), (r2, c2, f2) = out[1], out[2]
    assert c1 == c2
    assert r1.warnings == r2.warnings and r1.summary == r2.summary
    assert sorted(f1) == sorted(f2) and f1
    for rel in f1:
        assert f1[rel] == f2[rel], rel


@pytest.fixture()
def dataset(sample_chain: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(sample_chain, tmp_path / "ds"))


def test_segment_phases_on_two_threads_is_one_thread_byte_for_byte(dataset: Path, monkeypatch) -> None:
    _assert_same(_run_both(dataset, "segment-phases", "phases/**/*.parquet", monkeypatch))


def test_a_recording_left_out_on_two_threads_is_left_out_in_the_same_words(dataset: Path, monkeypatch) -> None:
    def edit(cols):
        for c in cols:
            if c != "time":
                cols[c][:] = np.nan
    _edit(dataset, "filtered/sts01/markers.parquet", "filter", edit)
    out = _run_both(dataset, "segment-phases", "phases/**/*.parquet", monkeypatch)
    _assert_same(out)
    assert any("recording 'sts01' left out" in m for _, m in out[2][1]), out[2][1]


def test_filter_on_two_threads_is_one_thread_byte_for_byte(dataset: Path, monkeypatch) -> None:
    """With marker gaps left as NaN and force gaps in both recordings: their warnings per
    recording in the loop's order."""
    def markers(cols):
        for c in [c for c in cols if c.startswith(next(k for k in cols if k != "time")[:-2])]:
            cols[c][:40] = np.nan  # a gap at the start: never filled
    def force(cols):
        cols["seat_Fz"][1000:1003] = np.nan  # a short gap: interpolated
    for rec in ("sts01", "sts02"):
        _edit(dataset, f"recordings/{rec}/markers.parquet", "ingest", markers)
        _edit(dataset, f"recordings/{rec}/force.parquet", "ingest", force)
    out = _run_both(dataset, "filter", "filtered/**/*.parquet", monkeypatch)
    _assert_same(out)
    said = [m for _, m in out[2][1]]
    first = [i for i, m in enumerate(said) if m.startswith("sts01: marker")]
    assert first and [i for i, m in enumerate(said) if m.startswith("sts02: force")][0] > first[-1]
    assert any(m.startswith("sts01: force: 1 gap(s)") for m in said), said
    assert not any("marker gap(s) left as NaN (markers" in m for m in said)  # reported per marker only


def test_ingest_on_two_threads_is_one_thread_byte_for_byte(tmp_path: Path, monkeypatch) -> None:
    """The files hashed a few at once: the same files, the same manifest."""
    from conftest import SAMPLE_DATA
    from sitstand_cli.io.store import load_manifest

    spec = {s.name: s for s in STEPS}["ingest"]
    got = {}
    for threads in (1, 2):
        monkeypatch.setattr(parallel, "compute_threads", lambda n=threads: n)
        ds = tmp_path / f"ds{threads}"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            spec.run(SAMPLE_DATA / "synth01", ds, force=True)
        files = {p.relative_to(ds).as_posix(): p.read_bytes() for p in sorted(ds.rglob("*.parquet"))}
        entry = load_manifest(ds)["steps"][0]
        got[threads] = files, [str(w.message) for w in caught], {k: entry[k] for k in ("inputs", "outputs", "warnings")}
    assert got[1][0] and sorted(got[1][0]) == sorted(got[2][0])
    for rel in got[1][0]:
        assert got[1][0][rel] == got[2][0][rel], rel
    assert got[1][1:] == got[2][1:]
    assert list(got[2][2]["outputs"]) == list(got[1][2]["outputs"])  # the manifest's order too
