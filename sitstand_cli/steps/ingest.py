"""The ``ingest`` step: a subject folder (or one bare file) into the dataset.

:mod:`sitstand_cli.io.ingest` reads and checks the files (importer plugins, channel maps, force
files, data quality) and plans the tables; this module hashes the inputs, decides whether the
step is current, writes the planned tables through a staging folder, and writes the manifest
last, so a failure leaves the dataset as it was.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import SitstandError
from ..guard import broken_path_reason, utf8_name
from ..io.ingest import EXTRAS, STEP, _Planned, plan_file, plan_subject
from ..io.lock import locked
from ..io.subject import load_subject
from ._common import StepResult, StepSpec
from ._runner import StepRun


@dataclass
class IngestResult(StepResult):
    """What ingest did: a :class:`StepResult` with the dataset and its recordings."""

    dataset: Path | None = None
    recordings: list[str] = field(default_factory=list)


def _stage(run: StepRun, planned: list[_Planned]) -> None:
    """Stage every planned file (moved into place together by the run's commit)."""
    for p in planned:
        meta = dict(p.meta)
        meta["warnings"] = [w for w in run.warnings if w.startswith(meta["source"]["path"] + ":")]
        run.table(p.rel, p.columns, meta)


def _result(run: StepRun, status: str, recordings: list[str], outputs: list[str] | None = None) -> IngestResult:
    return IngestResult(STEP, status, list(outputs or []), list(run.warnings) if outputs is not None else [],
                        dataset=run.dataset, recordings=recordings)


def _check_dataset_path(out: Path) -> None:
    """The Parquet library takes only UTF-8 paths: a dataset under a folder whose name is not
    UTF-8 (Latin-1 bytes) is refused before anything is read."""
    text = str(Path(out).absolute())
    if utf8_name(text) != text:
        raise SitstandError(f"{out}: the dataset's path is not UTF-8 text, which the Parquet library cannot "
                            f"write; choose a folder whose path is UTF-8 "
                            f"(e.g. {os.sep.join(utf8_name(part) for part in text.split(os.sep))!r})")


def _manifest_entry(role: str, source: str, planned: list[_Planned]) -> dict[str, Any]:
    """A recording's manifest entry: the chain's streams, and the extras (events, model outputs)."""
    kinds = [p.meta["stream"] for p in planned]
    entry: dict[str, Any] = {"role": role, "source": source,
                             "streams": sorted(k for k in kinds if k not in EXTRAS)}
    extras = sorted(k for k in kinds if k in EXTRAS)
    if extras:
        entry["extras"] = extras
    return entry


@locked(1, create=True)
def ingest_subject(folder: Path, out: Path, *, force: bool = False, importer: str | None = None,
                   allow_implausible: bool = False) -> IngestResult:
    """Ingest every recording of a subject folder into the dataset ``out``
    (``allow_implausible``: accept a body mass or height outside the human range, with a warning)."""
    _check_dataset_path(out)
    subject = load_subject(folder, allow_implausible=allow_implausible)
    files: list[Path] = [subject.path]
    for spec in subject.recordings:
        for f, key in ((spec.file, "file"), (spec.force_file, "force_file"), (spec.reference_angles, "reference_angles"),
                       (spec.reference_model, "reference_model"), (spec.cycles_file, "cycles_file")):
            if f is None:
                continue
            if not f.is_file():
                raise SitstandError(f"{subject.path}: recording {spec.name!r} {key}: {subject.relative(f)!r} "
                                    f"{broken_path_reason(f) or 'not found'}")
            files.append(f)
    params: dict[str, Any] = {"importer": importer, "format": 1}
    if allow_implausible:  # recorded only when used, so existing datasets stay current
        params["allow_implausible"] = True
    names = [s.name for s in subject.recordings]
    with SPECS[0].begin(out, params, force=force, sources={subject.relative(f): f for f in files}, required=False,
                        rebuild=force) as run:
        if run.is_current():
            return _result(run, "up to date", names)
        planned, model_map = plan_subject(subject, run.inputs, importer, run.warnings)
        _stage(run, planned)
        _subject_manifest(run.manifest, subject, folder, planned, model_map)
        result = run.commit({"recordings": len(subject.recordings)})
        return _result(run, "written", names, result.outputs)


def _subject_manifest(manifest: dict[str, Any], subject: Any, folder: Path, planned: list[_Planned],
                      model_map: Any) -> None:
    """The manifest's subject and recordings after a subject folder's ingest; every later step
    is invalidated (recorded again when it runs)."""
    manifest["subject"] = {
        "id": subject.id, "body_mass_kg": subject.body_mass_kg, "height_m": subject.height_m,
        "sex": subject.sex, "chair_height_m": subject.chair_height_m,
        "source_folder": str(Path(folder).resolve()), "mvc": subject.mvc,
        "landmark_map": subject.markers, "emg_map": subject.emg, "force_map": subject.force,
        "force_platforms": {k: list(v) for k, v in subject.force_platforms.items()},
        "emg_muscles": list(subject.emg),
        "emg_model_map": None if model_map is None else model_map.as_dict(),
    } | dict(getattr(subject, "attributes", {}))  # group, condition, age_y … as plain keys (issue 24)
    manifest["recordings"] = {
        spec.name: _manifest_entry(spec.role, subject.relative(spec.file),
                                   [p for p in planned if p.meta["recording"] == spec.name])
        | ({"cycles": spec.cycles} if getattr(spec, "cycles", None) else {})  # segment-phases --cycles (issue 20)
        for spec in subject.recordings
    }
    manifest["steps"] = []  # a new ingest invalidates every later step
    manifest.pop("chain_skipped", None)  # and what `run` skipped for the old inputs (it decides again)


@locked(1, create=True)
def ingest_file(path: Path, out: Path, *, force: bool = False, importer: str | None = None,
                options: Mapping[str, Any] | None = None) -> IngestResult:
    """Ingest one bare file: markers and analog channels under their source labels."""
    _check_dataset_path(out)
    path = Path(path)
    if not path.is_file():
        raise SitstandError(f"{path}: {broken_path_reason(path) or 'file not found'}")
    name = utf8_name(path.stem)  # a name that is not UTF-8 cannot name Parquet files: its Windows-1252 reading
    if not name or name.startswith("."):
        raise SitstandError(f"{path}: cannot name a recording after this file")
    rel = utf8_name(path.name)
    params = {"importer": importer, "options": dict(options or {}), "format": 1, "bare": True}
    with SPECS[0].begin(out, params, force=force, sources={rel: path}, required=False, rebuild=force) as run:
        if run.is_current():
            return _result(run, "up to date", [name])
        planned = plan_file(path, rel, run.inputs[rel], importer, options or {}, run.warnings)
        _stage(run, planned)
        manifest = run.manifest
        manifest.setdefault("recordings", {})[name] = _manifest_entry("bare", str(path.resolve()), planned)
        manifest["steps"] = [s for s in manifest.get("steps", []) if s.get("step") != STEP]
        result = run.commit({"recordings": 1})
        return _result(run, "written", [name], result.outputs)


def ingest(path: Path, out: Path, **kwargs: Any) -> IngestResult:
    """Ingest a subject folder or a bare file."""
    path = Path(path)
    if path.is_dir():
        return ingest_subject(path, out, **kwargs)
    return ingest_file(path, out, **kwargs)


# run(subject_folder, dataset, force=..., allow_implausible=...): the chain's first step
SPECS = (StepSpec("ingest", "ingest", ingest_subject,
                  outputs=("recordings/<rec>/{emg,markers,force,analogs,model_outputs,events,reference_angles}.parquet",)),)
