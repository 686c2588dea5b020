"""Dataset-level steps: read a step's inputs from the dataset, call the numerical core, write
the outputs with provenance, and record the step in the manifest.

Each ``run_*`` function is what the matching CLI command calls. A step whose parameters and
input hashes are those of its last run (and whose outputs are unchanged on disk) is skipped
and says so; ``force=True`` redoes it. Outputs are written atomically, the manifest last.
"""

from __future__ import annotations

import shutil
import tempfile
import tomllib
import warnings
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from .constants import FORCE_CHANNELS, MUSCLES
from .errors import SitstandError, SitstandWarning
from .filters import EmgFilterParams, filter_emg, filter_force, filter_markers, mvc_from_recordings, normalise_mvc
from .store import (load_manifest, read_arrays, record_step, sha256_file, step_entry,
                    step_is_current, write_table)


@dataclass
class StepResult:
    """What a step did."""

    step: str
    status: str  # "written" or "up to date"
    outputs: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)


def _warn(bucket: list[str], message: str) -> None:
    bucket.append(message)
    warnings.warn(message, SitstandWarning, stacklevel=3)


def _hashes(dataset: Path, rels: list[str]) -> dict[str, str]:
    return {rel: sha256_file(dataset / rel) for rel in rels}


def _require(manifest: dict[str, Any], dataset: Path, step: str, needs: str) -> None:
    if step_entry(manifest, needs) is None:
        raise SitstandError(f"{dataset}: '{step}' needs the outputs of '{needs}'; run 'sitstand {needs}' first")


class _Staging:
    """Write outputs into a staging folder inside the dataset; move them into place on success."""

    def __init__(self, dataset: Path):
        self.dataset = dataset
        self.root = Path(tempfile.mkdtemp(prefix=".staging-", dir=dataset))
        self.outputs: list[str] = []

    def table(self, rel: str, columns: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        write_table(self.root / rel, columns, meta)
        self.outputs.append(rel)

    def commit(self) -> list[str]:
        for rel in self.outputs:
            target = self.dataset / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            (self.root / rel).replace(target)
        return list(self.outputs)

    def __enter__(self) -> "_Staging":
        return self

    def __exit__(self, *exc: object) -> None:
        shutil.rmtree(self.root, ignore_errors=True)


def load_config(path: Path | None, section: str) -> dict[str, Any]:
    """The ``[section]`` table of a TOML config file (empty when no file is given)."""
    if path is None:
        return {}
    path = Path(path)
    if not path.is_file():
        raise SitstandError(f"{path}: config file not found")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SitstandError(f"{path}: not valid TOML ({exc})") from None
    table = data.get(section, {})
    if not isinstance(table, dict):
        raise SitstandError(f"{path}: [{section}] must be a table")
    return table


# -- filter -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class FilterParams:
    """Every parameter of the filter step (SPEC §2); units in the names.

    ``emg_envelope_hz`` defaults to 10 Hz (see docs/filtering_and_phases.md); ``None`` is the
    paper's chain (rectified EMG, no envelope), which the preset ``paper`` selects.
    """

    emg_highpass_hz: float | None = 10.0
    emg_lowpass_hz: float | None = 200.0
    emg_order: int = 2
    emg_envelope_hz: float | None = 10.0
    emg_envelope_order: int = 2
    marker_cutoff_hz: float = 10.0
    marker_order: int = 2
    max_gap_s: float = 0.1
    force_cutoff_hz: float = 20.0
    force_order: int = 2
    correct_cutoff: bool = False

    @classmethod
    def preset(cls, name: str) -> "FilterParams":
        if name == "default":
            return cls()
        if name == "paper":
            return cls(emg_envelope_hz=None)
        raise SitstandError(f"invalid value {name!r} for --preset: expected 'default' or 'paper'")

    def with_overrides(self, values: dict[str, Any], source: str) -> "FilterParams":
        names = {f.name for f in fields(self)}
        for key in values:
            if key not in names:
                raise SitstandError(f"{source}: unknown filter parameter {key!r} (expected one of {', '.join(sorted(names))})")
        clean = {k: (None if isinstance(v, str) and v.lower() == "none" else v) for k, v in values.items()}
        return replace(self, **clean)

    def emg(self) -> EmgFilterParams:
        return EmgFilterParams(highpass_hz=self.emg_highpass_hz, lowpass_hz=self.emg_lowpass_hz,
                               order=self.emg_order, envelope_hz=self.emg_envelope_hz,
                               envelope_order=self.emg_envelope_order, correct_cutoff=self.correct_cutoff)


def _stream_path(name: str, stream: str, stage: str = "recordings") -> str:
    return f"{stage}/{name}/{stream}.parquet"


def run_filter(dataset: Path, params: FilterParams | None = None, *, force: bool = False) -> StepResult:
    """Filter every recording's EMG (normalised by MVC), markers and force."""
    dataset = Path(dataset)
    params = params or FilterParams()
    manifest = load_manifest(dataset)
    _require(manifest, dataset, "filter", "ingest")
    recordings = manifest.get("recordings", {})
    inputs = [_stream_path(n, s) for n, r in recordings.items() for s in r.get("streams", [])
              if s in ("emg", "markers", "force")]
    missing = [rel for rel in inputs if not (dataset / rel).is_file()]
    if missing:
        raise SitstandError(f"{dataset}: {missing[0]} is missing; run 'sitstand ingest --force' to rebuild the dataset")
    hashes = _hashes(dataset, inputs)
    param_dict = asdict(params)
    if not force and step_is_current(dataset, manifest, "filter", param_dict, hashes):
        return StepResult("filter", "up to date")
    bucket: list[str] = []
    emg_params = params.emg()

    # EMG: filter every recording first, then normalise with one MVC per muscle.
    filtered: dict[str, tuple[np.ndarray, np.ndarray, list[str], dict[str, Any]]] = {}
    for name, rec in recordings.items():
        if "emg" not in rec.get("streams", []):
            continue
        cols, meta = read_arrays(dataset / _stream_path(name, "emg"))
        muscles = [m for m in MUSCLES if m in cols]
        raw = np.column_stack([cols[m] for m in muscles])
        filtered[name] = (cols["time"], filter_emg(raw, meta["rate_hz"], emg_params), muscles, meta)
    mvc_values, mvc_source = _mvc(manifest, recordings, filtered, bucket)

    with _Staging(dataset) as stage:
        for name, (time, emg, muscles, meta) in filtered.items():
            mvc = np.array([mvc_values[m] for m in muscles])
            norm = normalise_mvc(emg, mvc)
            above = (norm > 1.0).mean(axis=0)
            for m, share in zip(muscles, above):
                if recordings[name].get("role") != "mvc" and share > 0.01 and mvc_source[m] != "maximum over the subject's recordings":
                    _warn(bucket, f"{name}: EMG {m} exceeds its MVC in {100 * share:.1f} % of samples")
            stage.table(_stream_path(name, "emg", "filtered"), {"time": time} | {m: norm[:, j] for j, m in enumerate(muscles)},
                        _meta(meta, "filter", param_dict, {"units": {"time": "s"} | {m: "MVC" for m in muscles},
                                                           "mvc": {m: mvc_values[m] for m in muscles},
                                                           "mvc_source": {m: mvc_source[m] for m in muscles}}))
        for name, rec in recordings.items():
            streams = rec.get("streams", [])
            if "markers" in streams:
                cols, meta = read_arrays(dataset / _stream_path(name, "markers"))
                labels = meta["markers"]
                pos = np.stack([np.column_stack([cols[f"{lab}_{a}"] for a in "xyz"]) for lab in labels], axis=1)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", SitstandWarning)  # reported below, per marker
                    out, gaps = filter_markers(pos, meta["rate_hz"], params.marker_cutoff_hz, params.marker_order,
                                               params.max_gap_s, correct_cutoff=params.correct_cutoff,
                                               t0_s=float(cols["time"][0]))
                gap_rows = [{"marker": labels[g.marker], "start_s": g.start_s, "duration_s": g.duration_s,
                             "filled": g.filled, "note": g.note} for g in gaps]
                for lab in sorted({g["marker"] for g in gap_rows if not g["filled"]}):
                    left = [g for g in gap_rows if g["marker"] == lab and not g["filled"]]
                    total = sum(g["duration_s"] for g in left)
                    _warn(bucket, f"{name}: marker {lab!r}: {len(left)} gap(s), {total:.3f} s in all, left as NaN "
                                  f"({left[0]['note']}; max_gap_s = {params.max_gap_s})")
                filled = sum(g["filled"] for g in gap_rows)
                columns = {"time": cols["time"]}
                for k, lab in enumerate(labels):
                    for a, axis in enumerate("xyz"):
                        columns[f"{lab}_{axis}"] = out[:, k, a]
                stage.table(_stream_path(name, "markers", "filtered"), columns,
                            _meta(meta, "filter", param_dict, {"gaps": gap_rows, "gaps_filled": filled}))
            if "force" in streams:
                cols, meta = read_arrays(dataset / _stream_path(name, "force"))
                chans = [c for c in FORCE_CHANNELS if c in cols]
                data = filter_force(np.column_stack([cols[c] for c in chans]), meta["rate_hz"],
                                    params.force_cutoff_hz, params.force_order, correct_cutoff=params.correct_cutoff)
                stage.table(_stream_path(name, "force", "filtered"), {"time": cols["time"]} | {c: data[:, j] for j, c in enumerate(chans)},
                            _meta(meta, "filter", param_dict, {}))
        outputs = stage.commit()
    record_step(dataset, manifest, "filter", param_dict, hashes, outputs, bucket,
                summary={"recordings": len(recordings), "mvc_source": mvc_source})
    return StepResult("filter", "written", outputs, bucket, {"mvc_source": mvc_source})


def _meta(source_meta: dict[str, Any], step: str, params: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    from . import __version__

    keep = {k: source_meta[k] for k in ("subject_id", "recording", "role", "stream", "rate_hz", "units",
                                          "channel_map", "source", "importer", "markers") if k in source_meta}
    return keep | {"step": step, "parameters": params, "sitstand_version": __version__,
                   "input_warnings": source_meta.get("warnings", [])} | extra


def _mvc(manifest: dict[str, Any], recordings: dict[str, Any], filtered: dict[str, Any],
         bucket: list[str]) -> tuple[dict[str, float], dict[str, str]]:
    """One MVC value per muscle: subject file values, else MVC recordings, else the maximum over
    the subject's recordings (with a warning that says so)."""
    given = manifest.get("subject", {}).get("mvc", {})
    values: dict[str, float] = {}
    source: dict[str, str] = {}
    muscles = sorted({m for _, _, ms, _ in filtered.values() for m in ms}, key=MUSCLES.index)
    # A value given in the subject file is in the raw channel's units; it is the processed
    # MVC amplitude (the same chain applied to the MVC trial), as labs report it.
    for m in muscles:
        if m in given:
            values[m], source[m] = float(given[m]), "subject file"
    mvc_recs = [n for n, r in recordings.items() if r.get("role") == "mvc" and n in filtered]
    sts_recs = [n for n, r in recordings.items() if r.get("role") != "mvc" and n in filtered]
    for pool, label in ((mvc_recs, "MVC recordings"), (sts_recs, "maximum over the subject's recordings")):
        todo = [m for m in muscles if m not in values]
        if not todo or not pool:
            continue
        for m in todo:
            arrays = [filtered[n][1][:, [filtered[n][2].index(m)]] for n in pool if m in filtered[n][2]]
            if arrays:
                values[m] = float(mvc_from_recordings(arrays)[0])
                source[m] = label
        if label.startswith("maximum"):
            used = [m for m in todo if m in values]
            if used:
                _warn(bucket, f"no MVC value or MVC recording for {', '.join(used)}: EMG normalised by the "
                              f"maximum over the subject's recordings (the paper used MVC trials)")
    for m, v in values.items():
        if not v > 0:
            raise SitstandError(f"MVC of {m} is {v}: expected a positive value (is the channel flat?)")
    return values, source
