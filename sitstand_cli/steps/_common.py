"""The plumbing every dataset step shares: :class:`StepResult`, :class:`StepSpec` (a step's
declaration, whose :meth:`StepSpec.begin` is the one runner, steps/_runner.py), config loading
and parameter overrides, the dataset's muscles, and the model parameters several steps read
(segments, muscle file, stacked windows)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..constants import MUSCLES
from ..errors import SitstandError
from ..guard import load_config_file
from ..io.store import step_entry
from ..params import check_params
from ..params import override as _override  # noqa: F401  (the steps import it from here)
from ._runner import StepResult, StepRun  # noqa: F401  (StepResult: the steps import it from here)
from ..subject_view import Subject

#: Joint viscosity B, N·m·s/rad (invdyn's and simulate's ``viscosity_nms_per_rad``): 0 (the
#: paper) to 100, ten times SPEC §9's 10; measured joint viscosities are below 10, and more makes
#: the forward simulation's RK4 step stiff.
VISCOSITY_NMS_PER_RAD = (0.0, 100.0)


@dataclass(frozen=True)
class StepSpec:
    """A dataset step, declared once beside its code (each step module's ``SPEC``; the registry is
    :data:`sitstand_cli.steps.STEPS`). The chain's plan and parameters, the ``--config`` tables
    and the files docs/dataset_layout.md lists are taken from these declarations.

    Paths are patterns as in docs/dataset_layout.md: ``<rec>`` a recording, ``<source>`` the
    synergy analysis (the ``extract-synergies:<source>`` step), ``*`` any name.
    """

    name: str                        # in progress lines and the manifest: "filter", "extract-synergies:emg"
    command: str                     # the CLI command that runs it
    run: Callable[..., Any]          # ``run(dataset, params, force=...)``; without params: ``run(dataset, force=...)``
    params: type | None = None       # its parameter dataclass (None: it takes none)
    config_table: str | None = None  # the ``--config`` table that sets those parameters
    chain_base: Mapping[str, Any] = field(default_factory=dict)  # the chain's values over the class defaults
    chain_fixed: tuple[str, ...] = ()  # parameters the config table does not change for this step
    needs: tuple[str, ...] = ()      # the steps whose outputs it reads
    inputs: tuple[str, ...] = ()     # the dataset files it reads in the chain (docs/dataset_layout.md)
    outputs: tuple[str, ...] = ()    # the dataset files it writes (besides manifest.json)
    # -- what the runner (steps/_runner.py, :meth:`begin`) hashes and lets the step read --
    reads: tuple[str, ...] = ()      # every dataset file it may read (``<source>``: any analysis); default: inputs
    select: Callable[[Any], Any] | None = None  # select(run) -> the files of ``reads`` this run reads (default: all that exist)
    param_files: tuple[str, ...] = ()  # parameters that name a file it reads (a muscle file): hashed too
    needs_body: bool = False         # it needs the subject's body mass and height
    recorded_hashes: bool = False    # its inputs' hashes are the manifest's records (the report: every output)
    options: Callable[[Any], Mapping[str, Any]] | None = None  # options(params) -> begin's options for these parameters

    @property
    def reads_patterns(self) -> tuple[str, ...]:
        return self.reads or self.inputs

    def begin(self, dataset: Path, params: Any = None, *, force: bool = False, **options: Any) -> StepRun:
        """One run of this step (:class:`sitstand_cli.steps._runner.StepRun`, a context manager):
        the manifest loaded and the earlier steps checked; ``run.is_current()`` hashes the
        declared inputs; reads, staging, provenance and the manifest record go through it.
        ``options``: ``step`` (the manifest name, when one declaration serves several),
        ``label`` (the step in errors), ``needs`` (instead of :attr:`needs`), ``source`` (the
        ``<source>`` of :attr:`reads`), ``sources`` (files outside the dataset: ingest),
        ``required`` (False: a dataset may be new), ``rebuild`` (an unreadable manifest starts
        again: ``ingest --force``); :attr:`options` gives those that follow from the parameters."""
        given = dict(self.options(params)) if self.options is not None else {}
        return StepRun(self, dataset, params, force=force, **(given | options))

    def run_with(self, body: Callable[[Any, Any], Any], dataset: Path, params: Any = None, *,
                 force: bool = False) -> Any:
        """``body(run, params)`` inside :meth:`begin`, the parameters (the class's defaults when
        None) first checked against their declarations (:func:`sitstand_cli.params.check_params`)."""
        assert self.params is not None and self.config_table is not None, f"{self.name} takes no parameters"
        params = check_params(self.params() if params is None else params, self.config_table)
        with self.begin(dataset, params, force=force) as run:
            return body(run, params)

    def chain_params(self, values: Mapping[str, Any], source: str) -> Any:
        """This step's parameters in the chain: :attr:`chain_base` over the class defaults, then
        ``values`` (its config table, less :attr:`chain_fixed`); ``source`` names them in errors."""
        assert self.params is not None, f"{self.name} takes no parameters"
        params = self.params(**self.chain_base)
        values = {k: v for k, v in values.items() if k not in self.chain_fixed}
        with_overrides = getattr(params, "with_overrides", None)
        if with_overrides is not None:
            return with_overrides(values, source)
        return _override(params, values, source, self.command)


def emg_muscles(manifest: dict[str, Any]) -> list[str]:
    """The recorded muscles of a dataset, in the subject file's order (the model's 13 for a
    dataset ingested before any muscle set was allowed; none for a subject without EMG)."""
    subject = manifest.get("subject", {})
    if isinstance(subject.get("emg_muscles"), list) and not subject["emg_muscles"] and not subject.get("emg_map"):
        return []  # a subject without EMG: no muscle is recorded (every model muscle free in invdyn)
    return list(subject.get("emg_muscles") or subject.get("emg_map") or MUSCLES)


def emg_model_map(manifest: dict[str, Any]) -> Any:
    """The recorded → model muscle map of a dataset (:class:`sitstand_cli.io.muscle_map.ModelMap`)."""
    from ..io.muscle_map import ModelMap, resolve_model_map

    muscles = emg_muscles(manifest)
    stored = manifest.get("subject", {}).get("emg_model_map")
    if stored:
        return ModelMap.from_dict(muscles, stored)
    return resolve_model_map(muscles)


def missing_body(manifest: dict[str, Any]) -> list[str]:
    """The subject-file keys of the body (``body_mass_kg``, ``height_m``) the dataset lacks (an
    EMG-only subject's file may give neither)."""
    return list(Subject.from_manifest(manifest).missing_body)


def load_config(path: Path | None, section: str) -> dict[str, Any]:
    """The ``[section]`` table of a TOML config file (empty when no file is given)."""
    from . import CONFIG_TABLES

    if path is None:
        return {}
    data = load_config_file(Path(path), CONFIG_TABLES)
    table = data.get(section, {})
    if not isinstance(table, dict):
        raise SitstandError(f"{path}: [{section}] must be a table")
    return table


def _stream_path(name: str, stream: str, stage: str = "recordings") -> str:
    return f"{stage}/{name}/{stream}.parquet"


def synergy_step(source: str) -> str:
    """Manifest name of the synergy step for one source: each source keeps its own outputs."""
    return f"extract-synergies:{source}"


def _marker_array(cols: dict[str, np.ndarray], labels: list[str]) -> np.ndarray:
    """The columns ``<label>_x/_y/_z`` of a markers table as one (T, M, 3) array, each column
    copied once (issue 25: not stacked twice)."""
    pos = np.empty((cols["time"].shape[0], len(labels), 3))
    for k, lab in enumerate(labels):
        for a, axis in enumerate("xyz"):
            pos[:, k, a] = cols[f"{lab}_{axis}"]
    return pos


def _window_arrays(cols: dict[str, np.ndarray], rep: np.ndarray, prefix: str, names: list[str]) -> np.ndarray:
    ids, counts = np.unique(rep, return_counts=True)
    if counts.size and (counts == counts[0]).all():  # windows of one length, as segment-phases writes
        # them: each column copied once into (R, G, k) (issue 25), by id, each in its order
        columns = [cols[f"{prefix}{n}"] for n in names]
        order = None if (rep[1:] >= rep[:-1]).all() else np.argsort(rep, kind="stable")
        out = np.empty((counts.size, int(counts[0]), len(names)), dtype=np.result_type(*columns))
        for j, col in enumerate(columns):
            out[..., j] = (col if order is None else col[order]).reshape(counts.size, -1)
        return out
    values = np.column_stack([cols[f"{prefix}{n}"] for n in names])  # once, then each window's rows:
    _, counts = np.unique(rep, return_counts=True)  # by id, each in its order (a stable sort), as
    order = np.argsort(rep, kind="stable")          # values[rep == r] for each id r
    return np.stack(np.split(values[order], np.cumsum(counts)[:-1]))


# -- shared model parameters -----------------------------------------------------------------

def _segments(manifest: dict[str, Any], preset: str, bucket: list[str]) -> tuple[Any, np.ndarray | None]:
    """Segment parameters: 'subject' (de Leva scaled by the subject's mass and measured lengths),
    'table1' (the paper's Table 1) or 'de_leva_male'/'de_leva_female' (explicit sex)."""
    from ..model.segments import segment_params

    subject = Subject.from_manifest(manifest)
    entry = step_entry(manifest, "segment-phases") or {}
    per_rec = (entry.get("summary") or {}).get("segment_length_m") or {}
    measured = np.nanmedian(np.array(list(per_rec.values()), float), axis=0) if per_rec else None
    if preset == "table1":
        return segment_params("table1"), measured
    if preset not in ("subject", "de_leva_male", "de_leva_female"):
        raise SitstandError(f"invalid value {preset!r} for --segments: expected 'subject', 'table1', 'de_leva_male' or 'de_leva_female'")
    if measured is None or not np.all(np.isfinite(measured)):
        raise SitstandError("--segments subject needs measured segment lengths (markers) and the body mass; use --segments table1")
    name = f"de_leva_{subject.sex}" if preset == "subject" else preset
    return segment_params(name, body_mass_kg=float(subject.mass_kg), lengths_m=measured), measured


def _viscosity_scale(mp: Any) -> float:
    """The factor of the joint viscosity B for muscles scaled to the subject (model.muscles
    .scale_to_subject): force × length factor = (m h) / (m_ref h_ref), the factor of every joint's
    torque capacity, so that B keeps its share of what the muscles can do (docs/model.md); 1 for
    a muscle file's own numbers."""
    sc = getattr(mp, "scaling", None)
    return float(sc["force_factor"]) * float(sc["length_factor"]) if sc else 1.0


def _muscles(path: Path | None, subject: Subject | Mapping[str, Any] | None = None) -> Any:
    """The subject's muscles: the muscle file ``path`` as it is, else the packaged default scaled
    to the subject's body mass and height (model.muscles.subject_muscles; docs/model.md)."""
    from ..model.muscles import load_muscle_params, subject_muscles

    if subject is None:
        return load_muscle_params(path)
    s = Subject.from_table(subject)
    return subject_muscles(path, s.mass_kg, s.height_m, s.sex_recorded)

