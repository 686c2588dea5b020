"""The one step runner: what every dataset step does around its own arithmetic.

``with SPEC.begin(dataset, params, force=force) as run:`` (:meth:`StepSpec.begin`) loads the
manifest, checks the subject's body (``StepSpec.needs_body``) and the earlier steps
(``StepSpec.needs``) and gives the step a :class:`StepRun`:

* ``run.is_current()`` hashes every file the step will read — the dataset files its
  declaration names (``StepSpec.reads``, chosen for this dataset by ``StepSpec.select``), the
  files its parameters name (``StepSpec.param_files``), or the files outside the dataset it
  was given (``sources``, ingest) — checks each against the manifest's record of the step that
  wrote it, and says whether the step's last run had these parameters and inputs;
* ``run.path(rel)``, ``run.has(rel)``, ``run.read_arrays(rel)``, ``run.read_json(rel)`` read
  only hashed files: a read of a file the declaration does not name raises
  :class:`UndeclaredInput` (a programming error, which tests/test_runner_dependencies.py
  catches), so what a step reads is what decides whether it is up to date;
* ``run.meta(**extra)`` is the provenance of its outputs (step, parameters, sitstand version,
  input hashes, warnings), ``run.table``/``run.json`` stage them (io/store.py ``Staging``:
  written to a staging folder, moved into place by ``run.commit``), ``run.commit(summary)``
  moves them and records the step in the manifest (last), and returns its
  :class:`StepResult`.

Leaving the ``with`` block without ``commit`` (an error) deletes what was staged: the dataset
is as it was. ``run.subject`` is the typed subject view (:class:`~sitstand_cli.subject_view.Subject`).
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SitstandError
from ..parallel import map_in_order
from ..io.store import (Staging, load_manifest, producer, read_arrays, record_step, sha256_file, step_entry,
                        step_is_current, verify_inputs)
from ..subject_view import Subject


@dataclass
class StepResult:
    """What a step did."""

    step: str
    status: str  # "written" or "up to date"
    outputs: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)


class UndeclaredInput(RuntimeError):
    """A step read a file its :class:`~sitstand_cli.steps._common.StepSpec` does not declare, or
    read before its inputs were hashed (a programming error, not a user's)."""


def expand_braces(pattern: str) -> list[str]:
    """``a/{b,c}.parquet`` -> [``a/b.parquet``, ``a/c.parquet``] (every brace group)."""
    parts = re.split(r"\{([^}]*)\}", pattern)
    choices = [[p] if i % 2 == 0 else p.split(",") for i, p in enumerate(parts)]
    return ["".join(c) for c in itertools.product(*choices)]


def pattern_regex(pattern: str, source: str | None = None) -> re.Pattern[str]:
    """The files a declared pattern names: ``<rec>`` one recording (a folder name), ``<source>``
    the synergy analysis (``source`` when given), ``*`` anything, ``{a,b}`` either."""
    out = ""
    for token in re.split(r"(<rec>|<source>|\*|\{[^}]*\})", pattern):
        if token == "<rec>":
            out += r"[^/]+"
        elif token == "<source>":
            out += re.escape(source) if source else r"[^/]+"
        elif token == "*":
            out += r".*"
        elif token.startswith("{") and token.endswith("}"):
            out += "(?:" + "|".join(re.escape(t) for t in token[1:-1].split(",")) + ")"
        else:
            out += re.escape(token)
    return re.compile(out + r"\Z")


def default_select(run: "StepRun") -> list[str]:
    """The declared files of this dataset: every pattern of ``reads`` over its recordings
    (``<rec>``) and the run's synergy analysis (``<source>``); the ones that exist."""
    recordings = list((run.manifest.get("recordings") or {}))
    found: list[str] = []
    for pattern in run.spec.reads_patterns:
        assert "*" not in pattern, f"{run.spec.name}: a pattern with '*' needs its own select"
        for rel in expand_braces(pattern):
            if "<source>" in rel:
                assert run.source is not None, f"{run.spec.name}: '<source>' in its reads but no source given"
                rel = rel.replace("<source>", run.source)
            names = recordings if "<rec>" in rel else [None]
            found += [rel.replace("<rec>", n) if n is not None else rel for n in names]
    return [rel for rel in dict.fromkeys(found) if (run.dataset / rel).is_file()]


def parameter_dict(params: Any) -> dict[str, Any]:
    """The parameters as the manifest records them: a dataclass's fields, or a plain mapping."""
    if params is None:
        return {}
    if is_dataclass(params) and not isinstance(params, type):
        return asdict(params)
    return dict(params)


class StepRun:
    """One run of a dataset step (made by :meth:`~sitstand_cli.steps._common.StepSpec.begin`, ``spec``
    the step's StepSpec; see the module's text)."""

    def __init__(self, spec: Any, dataset: Path, params: Any, *, force: bool = False,
                 step: str | None = None, label: str | None = None, needs: Iterable[str] | None = None,
                 source: str | None = None, sources: Mapping[str, Path] | None = None,
                 required: bool = True, rebuild: bool = False) -> None:
        self.spec = spec
        self.dataset = Path(dataset)
        self.params = params
        self.parameters = parameter_dict(params)
        self.force = force
        self.step = step or spec.name
        self.source = source
        self.warnings: list[str] = []
        self.inputs: dict[str, str] | None = None  # rel (or source label) -> sha256, once hashed
        self._sources = dict(sources) if sources is not None else None
        self._stage: Staging | None = None
        self._committed = False
        self._regexes = [pattern_regex(p, source) for p in spec.reads_patterns]
        self.manifest = load_manifest(self.dataset, required=required, rebuild=rebuild)
        self.subject = Subject.from_manifest(self.manifest)
        label = label or self.step
        if spec.needs_body and self.subject.missing_body:
            raise SitstandError(
                f"{self.dataset}: '{label}' needs the subject's {' and '.join(self.subject.missing_body)}: the subject "
                f"file gives none (add them under [subject] in subject.toml and run 'sitstand ingest' again)")
        for need in spec.needs if needs is None else needs:
            if step_entry(self.manifest, need) is None:
                raise SitstandError(f"{self.dataset}: '{label}' needs the outputs of '{need}'; run 'sitstand {need}' first")

    # -- the up-to-date check ------------------------------------------------------------------

    def declared(self, rel: str) -> bool:
        """Whether the step's declaration names the dataset file ``rel``."""
        return any(r.match(rel) for r in self._regexes)

    def _hash_inputs(self) -> dict[str, str]:
        if self._sources is not None:  # files outside the dataset (ingest): labels as given
            # a few files at once on the compute threads (hashlib releases the GIL; issue 25)
            hashes = dict(zip(self._sources, map_in_order(lambda p: sha256_file(Path(p)), self._sources.values())))
        else:
            chosen = list((self.spec.select or default_select)(self))
            for rel in chosen:
                if not self.declared(rel):
                    raise UndeclaredInput(f"{self.spec.name}: its select chose {rel!r}, which its reads "
                                          f"{self.spec.reads_patterns} do not name")
            if self.spec.recorded_hashes:  # the digests the writing steps recorded (checked when it runs)
                hashes = {rel: found[1] for rel in chosen if (found := producer(self.manifest, rel)) is not None}
            else:
                present = [rel for rel in chosen if (self.dataset / rel).is_file()]
                hashes = dict(zip(present, map_in_order(lambda rel: sha256_file(self.dataset / rel), present)))
                verify_inputs(self.dataset, self.manifest, hashes, f"'{self.step}'")
        for name in self.spec.param_files:  # a file a parameter names (a muscle file): by its path as given
            value = self.parameters.get(name)
            if value:
                hashes[str(value)] = sha256_file(Path(value))
        return hashes

    def is_current(self, also: Callable[[], bool] | None = None) -> bool:
        """Hash the step's inputs (always: the outputs' provenance holds them) and say whether its
        last run had these parameters and inputs and its outputs are unchanged (``also``: a further
        condition); False with ``force``."""
        self.inputs = self._hash_inputs()
        current = (not self.force and step_is_current(self.dataset, self.manifest, self.step, self.parameters, self.inputs)
                   and (also is None or also()))
        if not current and self.spec.recorded_hashes:
            # the recorded outputs stand for the files; what is about to be read must still be them
            verify_inputs(self.dataset, self.manifest,
                          {rel: sha256_file(self.dataset / rel) for rel in self.inputs if (self.dataset / rel).is_file()},
                          f"'{self.step}'")
        return current

    def up_to_date(self, outputs: list[str] | None = None) -> StepResult:
        """The result of a step that was current."""
        return StepResult(self.step, "up to date", list(outputs or []))

    # -- reading (only what was hashed) ---------------------------------------------------------

    def has(self, rel: str) -> bool:
        """Whether the declared input ``rel`` exists (was hashed)."""
        if self.inputs is None:
            raise UndeclaredInput(f"{self.spec.name}: {rel!r} looked up before is_current() hashed the inputs")
        if rel not in self.inputs and not self.declared(rel):
            raise UndeclaredInput(f"{self.spec.name} reads {rel!r}, which its StepSpec.reads {self.spec.reads_patterns} "
                                  f"do not name (declare it, so that a change of it redoes the step)")
        return rel in self.inputs

    def path(self, rel: str) -> Path:
        """The path of the hashed input ``rel``; a declared input that does not exist is a one-line error."""
        if not self.has(rel):
            if (self.dataset / rel).is_file():  # declared, on disk, yet not chosen: the select is wrong
                raise UndeclaredInput(f"{self.spec.name} reads {rel!r}, which its select did not choose")
            raise SitstandError(f"{self.dataset / rel}: not found; '{self.step}' reads it (re-run the step that "
                                f"writes it, or 'sitstand run')")
        return self.dataset / rel

    def read_arrays(self, rel: str, require: tuple[str, ...] = (),
                    columns: Collection[str] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return read_arrays(self.path(rel), require, columns)

    def read_json(self, rel: str) -> Any:
        return json.loads(self.path(rel).read_text(encoding="utf-8"))

    # -- writing --------------------------------------------------------------------------------

    def meta(self, **extra: Any) -> dict[str, Any]:
        """The provenance every output carries (``extra`` added, or replacing a key)."""
        from .. import __version__

        return {"step": self.step, "parameters": self.parameters, "sitstand_version": __version__,
                "inputs": self.inputs, "warnings": self.warnings} | extra

    def derived_meta(self, source_meta: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
        """The provenance of an output made from one stream (filter): what it keeps of that
        stream's metadata, the step and its parameters, the stream's warnings."""
        from .. import __version__

        keep = {k: source_meta[k] for k in ("subject_id", "recording", "role", "stream", "rate_hz", "units",
                                              "channel_map", "source", "importer", "markers") if k in source_meta}
        return keep | {"step": self.step, "parameters": self.parameters, "sitstand_version": __version__,
                       "input_warnings": source_meta.get("warnings", [])} | extra

    @property
    def stage(self) -> Staging:
        if self.inputs is None:
            raise UndeclaredInput(f"{self.spec.name}: an output staged before is_current() hashed the inputs")
        if self._stage is None:
            self._stage = Staging(self.dataset)
        return self._stage

    def table(self, rel: str, columns: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        self.stage.table(rel, columns, meta)

    def json(self, rel: str, obj: Any) -> None:
        self.stage.json(rel, obj)

    def commit_outputs(self) -> list[str]:
        """Move the staged outputs into place (the manifest is not yet written)."""
        outputs = self._stage.commit() if self._stage is not None else []
        self._close()
        return outputs

    def commit(self, summary: Mapping[str, Any] | None = None, *, outputs: list[str] | None = None,
               result_summary: Mapping[str, Any] | None = None) -> StepResult:
        """Move the staged outputs into place, then record the step (its parameters, input
        hashes, outputs, warnings, ``summary``) in the manifest. ``outputs``: files the step
        wrote itself (the report), besides the staged ones."""
        if self.inputs is None:
            raise UndeclaredInput(f"{self.spec.name}: committed before is_current() hashed the inputs")
        written = self.commit_outputs() + list(outputs or [])
        record_step(self.dataset, self.manifest, self.step, self.parameters, self.inputs, written, self.warnings,
                    summary=summary)
        self._committed = True
        return StepResult(self.step, "written", written, self.warnings,
                          dict(summary or {}) if result_summary is None else dict(result_summary))

    def _close(self) -> None:
        if self._stage is not None:
            self._stage.__exit__(None, None, None)
            self._stage = None

    def __enter__(self) -> "StepRun":
        return self

    def __exit__(self, *exc: object) -> None:
        self._close()  # an error (or a return without commit): what was staged is deleted


class DatasetFiles:
    """Unchecked reads of a dataset's files, with the interface of :class:`StepRun`'s reads: for
    a step's helpers called outside a run (tests, the report). Inside a step, pass the run."""

    def __init__(self, dataset: Path) -> None:
        self.dataset = Path(dataset)

    def has(self, rel: str) -> bool:
        return (self.dataset / rel).is_file()

    def path(self, rel: str) -> Path:
        return self.dataset / rel

    def read_arrays(self, rel: str, require: tuple[str, ...] = (),
                    columns: Collection[str] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return read_arrays(self.path(rel), require, columns)

    def read_json(self, rel: str) -> Any:
        return json.loads(self.path(rel).read_text(encoding="utf-8"))


def files_of(where: "StepRun | DatasetFiles | Path | str") -> "StepRun | DatasetFiles":
    """The run itself, or unchecked reads of the dataset folder ``where``."""
    return where if isinstance(where, (StepRun, DatasetFiles)) else DatasetFiles(Path(where))
