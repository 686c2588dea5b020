"""Dataset-level steps: read a step's inputs from the dataset, call the numerical core, write
the outputs with provenance, and record the step in the manifest.

Each ``run_*`` function is what the matching CLI command calls. A step whose parameters and
input hashes are those of its last run (and whose outputs are unchanged on disk) is skipped
and says so; ``force=True`` redoes it. Outputs are written atomically, the manifest last.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from .constants import FORCE_CHANNELS, LANDMARKS, MUSCLES
from .errors import SitstandError, SitstandWarning, check_option, warn
from .filters import EmgFilterParams, filter_emg, filter_force, filter_markers, mvc_from_recordings, normalise_mvc
from .guard import check_types, load_config_file
from .lock import locked
from .quality import fill_short_gaps
from .seatoff import DEFAULT_EVENT_PATTERN
from .store import Staging, load_manifest, read_arrays, record_step, sha256_file, step_entry, step_is_current


@dataclass
class StepResult:
    """What a step did."""

    step: str
    status: str  # "written" or "up to date"
    outputs: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)



def emg_muscles(manifest: dict[str, Any]) -> list[str]:
    """The recorded muscles of a dataset, in the subject file's order (the model's 13 for a
    dataset ingested before any muscle set was allowed)."""
    subject = manifest.get("subject", {})
    return list(subject.get("emg_muscles") or subject.get("emg_map") or MUSCLES)


def emg_model_map(manifest: dict[str, Any]) -> Any:
    """The recorded → model muscle map of a dataset (:class:`sitstand_cli.muscle_map.ModelMap`)."""
    from .muscle_map import ModelMap, resolve_model_map

    muscles = emg_muscles(manifest)
    stored = manifest.get("subject", {}).get("emg_model_map")
    if stored:
        return ModelMap.from_dict(muscles, stored)
    return resolve_model_map(muscles)


def _hashes(dataset: Path, rels: list[str]) -> dict[str, str]:
    return {rel: sha256_file(dataset / rel) for rel in rels}


def _require(manifest: dict[str, Any], dataset: Path, step: str, needs: str) -> None:
    if step_entry(manifest, needs) is None:
        raise SitstandError(f"{dataset}: '{step}' needs the outputs of '{needs}'; run 'sitstand {needs}' first")


def _override(params: Any, values: dict[str, Any], source: str, step: str) -> Any:
    """A copy of the parameter dataclass ``params`` with ``values`` set; unknown names are an
    error naming them; the string "none" means None (a filter switched off)."""
    names = {f.name for f in fields(params)}
    for key in values:
        if key not in names:
            raise SitstandError(f"{source}: unknown {step} parameter {key!r} (expected one of {', '.join(sorted(names))})")
    clean = {k: (None if isinstance(v, str) and v.lower() == "none" else v) for k, v in values.items()}
    check_types(params, clean, source, step)
    return replace(params, **clean)


def load_config(path: Path | None, section: str) -> dict[str, Any]:
    """The ``[section]`` table of a TOML config file (empty when no file is given)."""
    if path is None:
        return {}
    data = load_config_file(Path(path))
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
        return _override(self, values, source, "filter")

    def emg(self) -> EmgFilterParams:
        return EmgFilterParams(highpass_hz=self.emg_highpass_hz, lowpass_hz=self.emg_lowpass_hz,
                               order=self.emg_order, envelope_hz=self.emg_envelope_hz,
                               envelope_order=self.emg_envelope_order, correct_cutoff=self.correct_cutoff)


def _stream_path(name: str, stream: str, stage: str = "recordings") -> str:
    return f"{stage}/{name}/{stream}.parquet"


@locked()
def run_filter(dataset: Path, params: FilterParams | None = None, *, force: bool = False) -> StepResult:
    """Filter every recording's EMG (normalised by MVC), markers and force."""
    dataset = Path(dataset)
    params = params or FilterParams()
    manifest = load_manifest(dataset)
    _require(manifest, dataset, "filter", "ingest")
    recordings = manifest.get("recordings", {})
    inputs = [_stream_path(n, s) for n, r in recordings.items() for s in r.get("streams", [])
              if s in ("emg", "markers", "force")]
    if not inputs:
        raise SitstandError(
            f"{dataset}: nothing to filter: the recordings ({', '.join(recordings) or 'none'}) have no EMG, marker "
            f"or force stream (a bare file's analog channels keep their own labels and are not used by the chain); "
            f"map them in a subject.toml ([emg], [force]) and ingest the subject folder")
    missing = [rel for rel in inputs if not (dataset / rel).is_file()]
    if missing:
        raise SitstandError(f"{dataset}: {missing[0]} is missing; run 'sitstand ingest --force' to rebuild the dataset")
    hashes = _hashes(dataset, inputs)
    param_dict = asdict(params)
    if not force and step_is_current(dataset, manifest, "filter", param_dict, hashes):
        return StepResult("filter", "up to date")
    bucket: list[str] = []
    emg_params = params.emg()
    for name, rec in recordings.items():
        if "analogs" in rec.get("streams", []):
            warn(bucket, f"{name}: the bare file's analog channels (recordings/{name}/analogs.parquet) are not filtered: "
                          f"only markers are; map EMG and force channels in a subject.toml to filter them")

    # EMG: filter every recording first, then normalise with one MVC per muscle.
    filtered: dict[str, tuple[np.ndarray, np.ndarray, list[str], dict[str, Any]]] = {}
    for name, rec in recordings.items():
        if "emg" not in rec.get("streams", []):
            continue
        cols, meta = read_arrays(dataset / _stream_path(name, "emg"))
        muscles = [m for m in cols if m != "time"]  # the recorded muscles, in the subject file's order
        raw = np.column_stack([cols.pop(m) for m in muscles])
        _check_finite_emg(raw, cols["time"], muscles, meta, name)
        with _naming(_source_of(meta, name, "EMG")):
            filtered[name] = (cols["time"], filter_emg(raw, meta["rate_hz"], emg_params), muscles, meta)
        del raw, cols  # memory: one copy of a long recording at a time
    mvc_values, mvc_source = _mvc(manifest, recordings, filtered, bucket)

    with Staging(dataset) as stage:
        for name in list(filtered):
            time, emg, muscles, meta = filtered.pop(name)
            mvc = np.array([mvc_values[m] for m in muscles])
            norm = normalise_mvc(emg, mvc)
            del emg
            above = (norm > 1.0).mean(axis=0)
            for m, share in zip(muscles, above):
                if recordings[name].get("role") != "mvc" and share > 0.01 and mvc_source[m] != "maximum over the subject's recordings":
                    warn(bucket, f"{name}: EMG {m} exceeds its MVC in {100 * share:.1f} % of samples")
            stage.table(_stream_path(name, "emg", "filtered"), {"time": time} | {m: norm[:, j] for j, m in enumerate(muscles)},
                        _meta(meta, "filter", param_dict, {"units": {"time": "s"} | {m: "MVC" for m in muscles},
                                                           "mvc": {m: mvc_values[m] for m in muscles},
                                                           "mvc_source": {m: mvc_source[m] for m in muscles}}))
            del norm
        for name, rec in recordings.items():
            streams = rec.get("streams", [])
            if "markers" in streams:
                cols, meta = read_arrays(dataset / _stream_path(name, "markers"))
                labels = meta["markers"]
                pos = np.stack([np.column_stack([cols.pop(f"{lab}_{a}") for a in "xyz"]) for lab in labels], axis=1)
                with warnings.catch_warnings(), _naming(_source_of(meta, name, "markers")):
                    warnings.simplefilter("ignore", SitstandWarning)  # reported below, per marker
                    out, gaps = filter_markers(pos, meta["rate_hz"], params.marker_cutoff_hz, params.marker_order,
                                               params.max_gap_s, correct_cutoff=params.correct_cutoff,
                                               t0_s=float(cols["time"][0]))
                del pos
                gap_rows = [{"marker": labels[g.marker], "start_s": g.start_s, "duration_s": g.duration_s,
                             "filled": g.filled, "note": g.note} for g in gaps]
                for lab in sorted({g["marker"] for g in gap_rows if not g["filled"]}):
                    left = [g for g in gap_rows if g["marker"] == lab and not g["filled"]]
                    total = sum(g["duration_s"] for g in left)
                    warn(bucket, f"{name}: marker {lab!r}: {len(left)} gap(s), {total:.3f} s in all, left as NaN "
                                  f"({left[0]['note']}; max_gap_s = {params.max_gap_s})")
                filled = sum(g["filled"] for g in gap_rows)
                columns = {"time": cols["time"]}
                for k, lab in enumerate(labels):
                    for a, axis in enumerate("xyz"):
                        columns[f"{lab}_{axis}"] = out[:, k, a]
                stage.table(_stream_path(name, "markers", "filtered"), columns,
                            _meta(meta, "filter", param_dict, {"gaps": gap_rows, "gaps_filled": filled}))
                del out, columns
            if "force" in streams:
                cols, meta = read_arrays(dataset / _stream_path(name, "force"))
                chans = [c for c in FORCE_CHANNELS if c in cols]
                raw, n_filled, n_left = fill_short_gaps(np.column_stack([cols[c] for c in chans]), cols["time"],
                                                        params.max_gap_s)
                if n_filled or n_left:
                    warn(bucket, f"{name}: force: {n_filled} gap(s) (counted per channel) of at most max_gap_s = {params.max_gap_s} s "
                                  f"interpolated linearly, {n_left} longer or at the edges left as NaN (the "
                                  f"repetitions whose window touches them are dropped)")
                with _naming(_source_of(meta, name, "force"), _slow_rate_hint(cols["time"], meta["rate_hz"])):
                    data = filter_force(raw, meta["rate_hz"],
                                        params.force_cutoff_hz, params.force_order, correct_cutoff=params.correct_cutoff)
                stage.table(_stream_path(name, "force", "filtered"), {"time": cols["time"]} | {c: data[:, j] for j, c in enumerate(chans)},
                            _meta(meta, "filter", param_dict, {"gaps_filled": n_filled, "gaps_left": n_left}))
        outputs = stage.commit()
    record_step(dataset, manifest, "filter", param_dict, hashes, outputs, bucket,
                summary={"recordings": len(recordings), "mvc_source": mvc_source})
    return StepResult("filter", "written", outputs, bucket, {"mvc_source": mvc_source})


def _source_of(meta: dict[str, Any], recording: str, stream: str) -> str:
    """Where a stream came from, for errors: 'sts01.c3d (recording 'sts01', EMG)'."""
    source = (meta.get("source") or {}).get("path") or f"recording {recording!r}"
    return f"{source} (recording {recording!r}, {stream})"


@contextlib.contextmanager
def _naming(where: str, hint: str = "") -> Iterator[None]:
    """A core error about a stream's numbers, prefixed with the file and stream it came from."""
    try:
        yield
    except SitstandError as exc:
        raise SitstandError(f"{where}: {exc}{hint}") from None


def _slow_rate_hint(time: np.ndarray, rate_hz: float) -> str:
    """For a stream sampled implausibly slowly: the figures, and the likely cause."""
    if not rate_hz < 10.0 or time.size < 2:
        return ""
    return (f"; its time column spans {float(time[-1] - time[0]):.6g} s for {time.size} samples: "
            f"are the times in milliseconds? (a CSV's time column is in seconds unless its header says "
            f"'time [ms]')")


def _check_finite_emg(raw: np.ndarray, time: np.ndarray, muscles: list[str], meta: dict[str, Any],
                      recording: str) -> None:
    """Non-finite raw EMG: an error naming the file, channel and first sample."""
    bad = ~np.isfinite(raw)
    if not bad.any():
        return
    i, j = (int(k) for k in np.argwhere(bad)[0])
    label = (meta.get("channel_map") or {}).get(muscles[j], muscles[j])
    count = int(bad[:, j].sum())
    raise SitstandError(
        f"{_source_of(meta, recording, 'EMG')}: channel {label!r} ({muscles[j]}) has {count} NaN or infinite "
        f"sample(s), the first at t = {float(time[i]):.6g} s (sample {i + 1}): expected finite raw EMG")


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
    muscles = list(dict.fromkeys(m for _, _, ms, _ in filtered.values() for m in ms))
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
                warn(bucket, f"no MVC value or MVC recording for {', '.join(used)}: EMG normalised by the "
                              f"maximum over the subject's recordings (the paper used MVC trials)")
    for m, v in values.items():
        if not v > 0:
            raise SitstandError(f"MVC of {m} is {v}: expected a positive value (is the channel flat?)")
    return values, source


# -- segment-phases ------------------------------------------------------------------------

@dataclass(frozen=True)
class PhaseParams:
    """Every parameter of segment-phases (SPEC §4); units in the names.

    ``tare`` is "auto" (the unloaded seat level estimated from the recording), "none",
    "empty-chair" (the mean seat force of the subject's ``role = "empty_chair"`` recordings), or
    a number (the unloaded level in the seat force's unit). ``synergy_points`` is the size of the
    coarse window grid used for synergies; the fine grid has ``fine_rate_hz``.
    """

    p1_m_s: float = 0.2
    p2_n: float = 5.0
    p4_m_s: float = 0.0
    window_before_s: float = 1.0
    window_after_s: float = 1.0
    min_loaded_s: float = 0.5
    min_load_n: float = 20.0
    tare: str | float = "auto"
    fine_rate_hz: float = 1000.0
    synergy_points: int = 200
    angles: str = "chain-fit"              # or 'segment' (per-segment atan2); docs/filtering_and_phases.md §2
    angle_lowpass_hz: float | None = 5.0   # second low-pass of the angles for θ̇, θ̈ (None: Savitzky–Golay)
    chain_lengths: str = "auto"            # 'median', 'posture' (lengths following the joint angles) or 'auto'; docs/filtering_and_phases.md §2.1
    # issue 14: seat-off without a seat sensor (sitstand_cli/seatoff.py) and the anatomical zero
    # (sitstand_cli/anatomical.py); docs/filtering_and_phases.md §5, §6
    seat_off_source: str = "auto"          # 'auto' (seat, foot, kinematics, events: first available) or one of them
    seat_off_event_pattern: str = DEFAULT_EVENT_PATTERN  # event labels taken as seat-offs (regex, case-insensitive)
    hip_velocity_m_s: float = 0.1          # seat-off from kinematics: the hip's vertical velocity rises through this
    anatomical_zero: str = "auto"          # 'auto' (static trial, else quiet standing), 'static', 'standing', 'none'
    anatomical_zero_min_deg: float = 15.0  # a joint is re-zeroed only when upright standing is further than this from the model's

    def with_overrides(self, values: dict[str, Any], source: str) -> "PhaseParams":
        """``window_s`` (the ±window around seat-off, s; default 1.0, the paper's) sets both
        ``window_before_s`` and ``window_after_s``; it cannot be given together with them."""
        values = dict(values)
        if "window_s" in values:
            both = values.pop("window_s")
            clash = [k for k in ("window_before_s", "window_after_s") if values.get(k) is not None]
            if clash:
                raise SitstandError(f"{source}: window_s sets the window on both sides; give it or "
                                    f"{' and '.join(clash)}, not both")
            if isinstance(both, bool) or not isinstance(both, (int, float)) or not both > 0:
                raise SitstandError(f"{source}: invalid value {both!r} for window_s (--window-s): expected a positive "
                                    "number of seconds")
            values |= {"window_before_s": float(both), "window_after_s": float(both)}
        # 'none' is one of tare's modes (no tare), not "unset" as for a filter cut-off
        rest = {k: v for k, v in values.items() if k != "tare"}
        params = _override(self, rest, source, "segment-phases")
        if "tare" in values:
            tare = values["tare"]
            params = replace(params, tare=tare.strip().lower() if isinstance(tare, str) else tare)
        return params

    def check(self) -> None:
        for name in ("p1_m_s", "p2_n", "window_before_s", "window_after_s", "fine_rate_hz"):
            if not getattr(self, name) > 0:
                raise SitstandError(f"invalid value {getattr(self, name)!r} for {name}: expected a positive number")
        if (isinstance(self.tare, str) and self.tare not in ("auto", "none", "empty-chair")
                or not isinstance(self.tare, str) and (isinstance(self.tare, bool) or not isinstance(self.tare, (int, float))
                                                       or not math.isfinite(self.tare))):
            raise SitstandError(f"invalid value {self.tare!r} for tare: expected 'auto', 'none', 'empty-chair' or a number")
        if self.chain_lengths not in ("auto", "median", "posture"):
            raise SitstandError(f"invalid value {self.chain_lengths!r} for chain_lengths: expected 'auto', 'median' or 'posture'")
        if self.angles not in ("chain-fit", "segment"):
            raise SitstandError(f"invalid value {self.angles!r} for angles: expected 'chain-fit' or 'segment'")
        if self.angle_lowpass_hz is not None and not self.angle_lowpass_hz > 0:
            raise SitstandError(f"invalid value {self.angle_lowpass_hz!r} for angle_lowpass_hz: expected a positive number (Hz) or none")
        from .anatomical import ANATOMICAL_ZERO_MODES
        from .seatoff import SEAT_OFF_SOURCES

        if self.seat_off_source not in SEAT_OFF_SOURCES:
            raise SitstandError(f"invalid value {self.seat_off_source!r} for seat_off_source (--seat-off-source): "
                                f"expected one of {', '.join(SEAT_OFF_SOURCES)}")
        if self.anatomical_zero not in ANATOMICAL_ZERO_MODES:
            raise SitstandError(f"invalid value {self.anatomical_zero!r} for anatomical_zero (--anatomical-zero): "
                                f"expected one of {', '.join(ANATOMICAL_ZERO_MODES)}")
        for name in ("hip_velocity_m_s", "anatomical_zero_min_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0 or not math.isfinite(v):
                raise SitstandError(f"invalid value {v!r} for {name}: expected a finite number ≥ 0")

    def grids(self) -> dict[str, np.ndarray]:
        length = self.window_before_s + self.window_after_s
        if not length > 0:
            raise SitstandError(f"window_before_s + window_after_s must be positive, got {length}")
        n_fine = int(round(length * self.fine_rate_hz)) + 1
        return {"fine": np.round(np.linspace(0.0, length, n_fine), 12),
                "synergy": np.linspace(0.0, length, int(self.synergy_points))}


KIN_BLOCKS = ("theta", "dtheta", "ddtheta", "q", "dq")


def _read_markers(dataset: Path, name: str) -> tuple[np.ndarray, np.ndarray, list[str], dict[str, Any]]:
    cols, meta = read_arrays(dataset / _stream_path(name, "markers", "filtered"))
    labels = meta["markers"]
    pos = np.stack([np.column_stack([cols[f"{lab}_{a}"] for a in "xyz"]) for lab in labels], axis=1)
    return cols["time"], pos, labels, meta


@locked()
def run_segment_phases(dataset: Path, params: PhaseParams | None = None, *, force: bool = False) -> StepResult:
    """Seat-offs, phase starts and per-repetition windows of every sit-to-stand recording; a
    recording that cannot be segmented is left out with a warning (an error when all are)."""
    dataset = Path(dataset)
    params = params or PhaseParams()
    params.check()
    manifest = load_manifest(dataset)
    _require(manifest, dataset, "segment-phases", "filter")
    all_recs = manifest.get("recordings", {})
    recordings = {n: r for n, r in all_recs.items() if r.get("role") in ("sts", "bare")}
    static = {n: r for n, r in all_recs.items() if r.get("role") == "static" and "markers" in r.get("streams", [])}
    empty = [n for n, r in all_recs.items() if r.get("role") == "empty_chair" and "force" in r.get("streams", [])]
    inputs = [_stream_path(n, s, "filtered") for n, r in recordings.items() for s in r.get("streams", [])
              if s in ("emg", "markers", "force")] + [_stream_path(n, "force", "filtered") for n in empty] \
        + [_stream_path(n, "markers", "filtered") for n in static]
    inputs += [rel for n in recordings for rel in _event_files(dataset, n)]
    hashes = _hashes(dataset, inputs)
    param_dict = asdict(params)
    if not force and step_is_current(dataset, manifest, "segment-phases", param_dict, hashes):
        return StepResult("segment-phases", "up to date")
    bucket: list[str] = []
    landmark_map = manifest.get("subject", {}).get("landmark_map") or None
    muscles = emg_muscles(manifest)
    grids = params.grids()
    tare: Any = params.tare
    if tare == "empty-chair":
        if not empty:
            raise SitstandError(f"{dataset}: --tare empty-chair needs a recording with role = \"empty_chair\" in subject.toml")
        levels = [np.nanmean(read_arrays(dataset / _stream_path(n, "force", "filtered"))[0]["seat_Fz"]) for n in empty]
        tare = float(np.mean(levels))
    failed: dict[str, str] = {}
    # kinematics first (every recording once): the anatomical zero pools their quiet standing
    kins: dict[str, Any] = {}
    for name, rec in {**recordings, **static}.items():
        if "markers" not in rec.get("streams", []):
            continue
        try:
            kins[name] = _kinematics(dataset, name, rec, params, landmark_map, bucket)
        except SitstandError as exc:
            if name in static:
                warn(bucket, f"segment-phases: static recording {name!r} left out: {exc}")
            else:
                failed[name] = str(exc)
                warn(bucket, f"segment-phases: recording {name!r} left out: {exc}")
    zero = _anatomical_zero(kins, static, params)
    for msg in zero.warnings:
        warn(bucket, msg)
    tables, windows, lengths, tares, sources = [], {g: [] for g in grids}, {}, {}, {}
    for name, rec in recordings.items():
        if name in failed:
            continue
        try:
            part = _segment_one(dataset, name, rec, params, tare, grids, kins.get(name), zero.offsets_rad, bucket,
                                muscles, sex=manifest.get("subject", {}).get("sex") or "male")
        except SitstandError as exc:
            failed[name] = _without_name(name, str(exc))
            warn(bucket, f"segment-phases: recording {name!r} left out: {failed[name]}")
            continue
        seg, fchans, length, source = part
        if length is not None:
            lengths[name] = length
        if np.isfinite(seg.tare_level):
            tares[name] = float(seg.tare_level)
        sources[name] = source
        seg.repetitions["tare_level"] = seg.tare_level
        seg.repetitions["seat_off_source"] = source["source"]
        tables.append(seg.repetitions)
        for g in grids:
            w = dict(seg.windows[g])
            if "force" in w and "seat_Fz" in fchans and np.isfinite(seg.tare_level):
                # the seat vertical force as the chain sees it: above the unloaded level
                k = fchans.index("seat_Fz")
                w["force"] = w["force"].copy()
                w["force"][..., k] -= seg.tare_level
            windows[g].append((name, seg.repetitions, w, fchans))
    if not tables:
        raise SitstandError(f"{dataset}: no recording could be segmented: " + "; ".join(f"{n}: {m}" for n, m in failed.items()))
    result = _finish_phases(dataset, manifest, params, param_dict, hashes, bucket, grids, tables, windows, lengths,
                            tares, failed, muscles, extra={"seat_off_source": sources, "anatomical_zero": zero.as_dict()})
    return result


def _kinematics(dataset: Path, name: str, rec: dict[str, Any], params: PhaseParams, landmark_map: Any,
                bucket: list[str]) -> Any:
    from .kinematics import sagittal_kinematics

    t_m, pos, labels, _ = _read_markers(dataset, name)
    try:
        kin = sagittal_kinematics(t_m, pos, labels, landmark_map=landmark_map, angles=params.angles,
                                  angle_lowpass_hz=params.angle_lowpass_hz, chain_lengths=params.chain_lengths)
    except SitstandError as exc:
        raise SitstandError(f"markers of {rec.get('source', name)}: {_without_name(name, str(exc))}") from None
    bucket.extend(f"{name}: {w}" for w in kin.warnings)
    return kin


def _anatomical_zero(kins: dict[str, Any], static: dict[str, Any], params: PhaseParams) -> Any:
    """The subject's anatomical zero from the static trials or the quiet standing (anatomical.py)."""
    from .anatomical import anatomical_zero, quiet_standing

    def quiet(name: str) -> tuple[str, np.ndarray]:
        k = kins[name]
        return name, k.theta[quiet_standing(k.time_s, k.points, k.points_velocity, k.theta)]

    return anatomical_zero([quiet(n) for n in static if n in kins], [quiet(n) for n in kins if n not in static],
                           params.anatomical_zero, params.anatomical_zero_min_deg)


def _event_files(dataset: Path, name: str) -> list[str]:
    return [rel for rel in (f"recordings/{name}/events.json", f"recordings/{name}/events.parquet")
            if (dataset / rel).is_file()]


def _recording_events(dataset: Path, name: str, rec: dict[str, Any]) -> list[tuple[str, float]]:
    """The recording's own events (label, time s), wherever ingest stored them: the manifest's
    recording entry (``events``), or ``recordings/<name>/events.json`` / ``events.parquet``."""
    import json

    from .seatoff import normalise_events

    found = normalise_events(rec.get("events"))
    for rel in _event_files(dataset, name):
        path = dataset / rel
        try:
            if rel.endswith(".json"):
                raw = json.loads(path.read_text(encoding="utf-8"))
                raw = raw.get("events", raw) if isinstance(raw, dict) else raw
            else:
                cols, _ = read_arrays(path)  # ingest's: label, time_s, context, description
                lab = next((cols[k] for k in ("label", "name") if k in cols), None)
                tim = next((cols[k] for k in ("time_s", "time") if k in cols), None)
                ctx = cols.get("context", [""] * (0 if lab is None else len(lab)))
                raw = ([{"label": str(a), "time_s": b, "context": str(c or "")} for a, b, c in zip(lab, tim, ctx)]
                       if lab is not None and tim is not None else [])
        except (OSError, ValueError) as exc:
            raise SitstandError(f"{path}: events could not be read ({exc})") from None
        found += normalise_events(raw)
    return found


def _com_acc_z(kin: Any, theta: np.ndarray, sex: str, time_s: np.ndarray) -> tuple[np.ndarray, float]:
    """Vertical acceleration (m/s², on ``time_s``) of the centre of mass of the body above the
    feet, from the model chain (de Leva mass fractions and CoM positions on the measured
    lengths), and that body's share of the total mass."""
    from .model import skeleton as sk
    from .model.segments import segment_params

    seg = segment_params(f"de_leva_{sex}", body_mass_kg=1.0, lengths_m=kin.segment_length_m)
    a = sk.com_accelerations(theta, kin.dtheta, kin.ddtheta, seg)[..., 1] @ seg.mass_kg / seg.mass_kg.sum()
    return np.interp(time_s, kin.time_s, a, left=np.nan, right=np.nan), float(seg.mass_kg.sum())


def _without_name(name: str, message: str) -> str:
    """The message without a leading "<name>: " (the caller names the recording once)."""
    prefix = f"{name}: "
    return message[len(prefix):] if message.startswith(prefix) else message


def _segment_one(dataset: Path, name: str, rec: dict[str, Any], params: PhaseParams, tare: Any,
                 grids: dict[str, np.ndarray], kin: Any, offsets: np.ndarray,
                 bucket: list[str], muscles: list[str], sex: str = "male") -> tuple[Any, list[str], Any, dict[str, Any]]:
    """Seat-offs, phases and windows of one recording (kinematics ``kin`` already computed, or
    None without markers; ``offsets`` the anatomical zero, rad, subtracted from θ)."""
    from . import seatoff
    from .anatomical import apply_offsets
    from .phases import segment_recording

    length = None
    streams_present = rec.get("streams", [])
    fcols: dict[str, np.ndarray] = {}
    if "force" in streams_present:
        fcols, _ = read_arrays(dataset / _stream_path(name, "force", "filtered"))
    has = lambda c: c in fcols and bool(np.isfinite(fcols[c]).any())  # noqa: E731
    events = _recording_events(dataset, name, rec)
    available = {"seat": has("seat_Fz"), "foot": has("foot_Fz"), "kinematics": kin is not None, "events": bool(events)}
    try:
        source = seatoff.choose_source(params.seat_off_source, available)
    except SitstandError as exc:
        raise SitstandError(f"{name}: {exc}") from None
    info: dict[str, Any] = {"source": source}
    streams: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    kin_kwargs: dict[str, Any] = {}
    if kin is not None:
        t_m = kin.time_s
        length = {"median_m": kin.segment_length_m.tolist(), "chain_lengths": kin.chain_lengths}
        kin_kwargs = {"kin_time_s": t_m, "shoulder_vx_m_s": kin.shoulder_vx_m_s,
                      "shoulder_vz_m_s": kin.shoulder_vz_m_s, "knee_x_m": kin.knee_x_m,
                      "hip_z_m": kin.points[:, LANDMARKS.index("hip"), 1]}
        theta, q = apply_offsets(kin.theta, kin.q, offsets)
        for block in KIN_BLOCKS:
            streams[block] = (t_m, {"theta": theta, "q": q}.get(block, getattr(kin, block)))
        streams["points"] = (t_m, kin.points.reshape(len(t_m), -1))
    else:
        warn(bucket, f"{name}: no markers: seat-off and windows from the {source} alone; phases 1, 3, 4 missing")
    if "emg" in streams_present:
        ecols, _ = read_arrays(dataset / _stream_path(name, "emg", "filtered"))
        streams["emg"] = (ecols["time"], np.column_stack([ecols[m] if m in ecols else np.full(ecols["time"].shape, np.nan) for m in muscles]))
    fchans = [c for c in FORCE_CHANNELS if c in fcols]
    if fchans:
        streams["force"] = (fcols["time"], np.column_stack([fcols[c] for c in fchans]))
    seat_off = None
    if source == "foot":
        acc, share = (None, 1.0) if kin is None else _com_acc_z(kin, theta, sex, fcols["time"])
        seat_off, level = seatoff.seat_offs_from_foot(fcols["time"], fcols["foot_Fz"], com_acc_z_m_s2=acc,
                                                      moving_mass_share=share, min_loaded_s=params.min_loaded_s)
        info["foot_standing_level_n"] = level
        info["inertial_term"] = acc is not None
    elif source == "kinematics":
        hip = LANDMARKS.index("hip")
        seat_off = seatoff.seat_offs_from_hip(kin.time_s, kin.points[:, hip, 1], kin.points_velocity[:, hip, 1],
                                              hip_velocity_m_s=params.hip_velocity_m_s, min_loaded_s=params.min_loaded_s)
    elif source == "events":
        seat_off = seatoff.seat_offs_from_events(events, params.seat_off_event_pattern)
        info["events"] = len(events)
    if seat_off is not None and seat_off.size == 0:
        what = {"foot": "the foot force never rises to the standing level after a seated period",
                "kinematics": f"the hip never rises at ≥ {params.hip_velocity_m_s} m/s after a seated period",
                "events": f"no event label matches {params.seat_off_event_pattern!r} "
                          f"(labels: {', '.join(sorted({lab for lab, _ in events})) or 'none'})"}[source]
        raise SitstandError(f"{name}: no seat-off found from the {source}: {what}")
    if source != "seat":
        warn(bucket, f"{name}: no seat force used: seat-offs from the {source}"
                     + (" (the feet reach the standing load a few tens of ms before the seat unloads)" if source == "foot" else ""))
    seg = segment_recording(
        name, fcols.get("time"), fcols.get("seat_Fz"), seat_off_s=seat_off, streams=streams, finite_streams=("force",),
        grids=grids, tare=tare, p1_m_s=params.p1_m_s, p2_n=params.p2_n, p4_m_s=params.p4_m_s,
        min_loaded_s=params.min_loaded_s, min_load_n=params.min_load_n,
        window_before_s=params.window_before_s, window_after_s=params.window_after_s, **kin_kwargs)
    bucket.extend(seg.warnings)
    return seg, fchans, length, info


def _finish_phases(dataset: Path, manifest: dict[str, Any], params: PhaseParams, param_dict: dict[str, Any],
                   hashes: dict[str, str], bucket: list[str], grids: dict[str, np.ndarray], tables: list[Any],
                   windows: dict[str, list[Any]], lengths: dict[str, Any], tares: dict[str, float],
                   failed: dict[str, str], muscles: list[str], extra: dict[str, Any] | None = None) -> StepResult:
    import pandas as pd

    from .phases import summarise

    reps = pd.concat(tables, ignore_index=True)
    kept = reps[~reps["dropped"].astype(bool)].reset_index(drop=True)
    if kept.empty:
        raise SitstandError(f"{dataset}: every repetition was dropped ({len(reps)}): " + "; ".join(
            f"{r.recording} repetition {r.repetition}: {r.reason}" for r in reps.itertuples()))
    reps["rep_id"] = -1
    reps.loc[~reps["dropped"].astype(bool), "rep_id"] = np.arange(len(kept))
    summary = summarise(reps)
    summary["tare_level"] = tares
    summary["tare"] = params.tare if isinstance(params.tare, str) else "fixed"
    summary["segment_length_m"] = {n: v["median_m"] for n, v in lengths.items()}
    summary["chain_lengths"] = {n: v["chain_lengths"] for n, v in lengths.items()}  # what 'auto' chose per recording
    summary["recordings_left_out"] = failed
    summary.update(extra or {})

    from . import __version__
    meta = {"step": "segment-phases", "parameters": param_dict, "sitstand_version": __version__,
            "inputs": hashes, "warnings": bucket} | (extra or {})
    with Staging(dataset) as stage:
        cols = {c: reps[c].to_numpy() for c in reps.columns}
        cols["reason"] = reps["reason"].fillna("").astype(str).to_numpy()
        cols["recording"] = reps["recording"].astype(str).to_numpy()
        stage.table("phases/repetitions.parquet", cols, meta | {"units": {c: "s" for c in reps.columns if c.endswith("_s")}})
        for g, grid in grids.items():
            stage.table(f"phases/windows_{g}.parquet", _window_columns(grid, windows[g], muscles),
                        meta | {"grid": g, "grid_s": [float(grid[0]), float(grid[-1]), int(grid.size)],
                                "units": _WINDOW_UNITS})
        outputs = stage.commit()
    record_step(dataset, manifest, "segment-phases", param_dict, hashes, outputs, bucket, summary=summary)
    return StepResult("segment-phases", "written", outputs, bucket, summary)


_WINDOW_UNITS = {"time": "s (window time)", "emg_*": "MVC", "theta_*": "rad", "dtheta_*": "rad/s",
                 "ddtheta_*": "rad/s^2", "q_*": "rad", "dq_*": "rad/s", "<landmark>_x/_z": "m", "seat_*/foot_*": "N"}


def _window_columns(grid: np.ndarray, parts: list[tuple[str, Any, dict[str, np.ndarray], list[str]]],
                    muscles: list[str] | tuple[str, ...] = MUSCLES) -> dict[str, np.ndarray]:
    """Long table: one row per (kept repetition, grid point)."""
    from .constants import LANDMARKS

    blocks: dict[str, list[np.ndarray]] = {}
    rep_id = 0
    for name, table, w, fchans in parts:
        kept = table[~table["dropped"].astype(bool)]
        n = len(kept)
        if n == 0:
            continue
        G = grid.size
        add = blocks.setdefault
        add("rep_id", []).append(np.repeat(np.arange(rep_id, rep_id + n), G))
        add("recording", []).append(np.repeat(np.array([name] * n, dtype=object), G))
        add("repetition", []).append(np.repeat(kept["repetition"].to_numpy(), G))
        add("time", []).append(np.tile(grid, n))
        rep_id += n
        names: dict[str, list[str]] = {
            "emg": [f"emg_{m}" for m in muscles],
            "points": [f"{lm}_{a}" for lm in LANDMARKS for a in "xz"],
            "force": list(FORCE_CHANNELS) if "force" not in w else list(fchans),
        } | {b: [f"{b}_{k}" for k in range(1, 5)] for b in KIN_BLOCKS}
        for stream, colnames in names.items():
            arr = w[stream].reshape(n * G, -1) if stream in w else np.full((n * G, len(colnames)), np.nan)
            for j, col in enumerate(colnames):
                add(col, []).append(arr[:, j])
    return {k: np.concatenate(v) for k, v in blocks.items()}


# -- extract-synergies ---------------------------------------------------------------------

@dataclass(frozen=True)
class SynergyParams:
    """Parameters of extract-synergies (SPEC §5)."""

    source: str = "emg"          # "emg" (filtered EMG windows) or "invdyn" (activations m')
    measure: str = "r2"          # "r2", "vaf", "r2_grand"
    threshold: float = 0.95
    rule: str = "anova"          # "anova", "threshold", "linear-fit"
    n_max: int | None = None     # default: the number of muscles
    restarts: int = 5
    seed: int = 0
    tol: float = 1e-6
    max_iter: int = 1000
    clip_negative: bool = False
    weighting: str = "none"      # "none" (SPEC §5) or "strength" (diag(s) M ≈ W_s C, s_i = F_i^max ‖r_i‖)
    muscles: str | None = None   # muscle parameter file for the strength weights (default: packaged)

    def with_overrides(self, values: dict[str, Any], source: str) -> "SynergyParams":
        return _override(self, values, source, "extract-synergies")

    @property
    def key(self) -> str:
        """Name of this analysis' outputs: the source, with ``_strength`` when weighted."""
        return self.source if self.weighting == "none" else f"{self.source}_{self.weighting}"


def _synergy_outputs(stage: Staging, res: Any, time: np.ndarray | None, muscles: tuple[str, ...],
                     repetitions: list[Any], meta: dict[str, Any], base: str) -> dict[str, Any]:
    """Write the tables of a SynergyResult under the folder ``base``; return the summary."""
    fac, sel, matched, traps = res.factorisation, res.selection, res.matched, res.trapezoids
    n = sel.n
    drive_summary = None
    if res.weights is not None:
        stage.table(f"{base}/weights.parquet", {"muscle": np.array(muscles, dtype=object), "weight": res.weights}, meta)
    if res.drive is not None:  # the synergies of the repetitions' average that drive the simulation
        d = res.drive
        dw: dict[str, np.ndarray] = {"muscle": np.array(muscles, dtype=object)}
        dw |= {f"W{j + 1}": d.W[:, j] for j in range(n)}
        stage.table(f"{base}/drive_W.parquet", dw, meta)
        if time is not None:
            stage.table(f"{base}/drive_C.parquet", {"time": np.asarray(time, float)} | {f"C{j + 1}": d.C[j] for j in range(n)}, meta)
        if d.trapezoids is not None:
            dt_ = d.trapezoids.table()
            dt_.insert(0, "synergy", np.arange(1, n + 1))
            stage.table(f"{base}/drive_trapezoids.parquet", {c: dt_[c].to_numpy() for c in dt_.columns}, meta)
        drive_summary = {"n": int(n), "r2": d.r2, "r2_weighted": d.r2_weighted,
                         "trapezoid_r2": d.trapezoids.r2.tolist() if d.trapezoids is not None else None}
    fits = fac.fits.copy()
    fits["repetition_label"] = [str(repetitions[i]) for i in fits["repetition"]]
    stage.table(f"{base}/fits.parquet", {c: fits[c].to_numpy() for c in fits.columns}, meta)
    mf = fac.muscle_fits
    stage.table(f"{base}/muscle_fits.parquet", {c: mf[c].to_numpy() for c in mf.columns}, meta)
    w_cols: dict[str, np.ndarray] = {"muscle": np.array(muscles, dtype=object)}
    for j in range(n):
        w_cols[f"W{j + 1}_mean"] = matched.W_mean[:, j]
        w_cols[f"W{j + 1}_sd"] = matched.W_sd[:, j]
    stage.table(f"{base}/W.parquet", w_cols, meta)
    sim = {"repetition": np.arange(matched.similarity.shape[0])} | {
        f"synergy_{j + 1}": matched.similarity[:, j] for j in range(n)}
    stage.table(f"{base}/similarity.parquet", sim, meta)
    if matched.C_mean is not None and time is not None:
        c_cols = {"time": np.asarray(time, float)}
        for j in range(n):
            c_cols[f"C{j + 1}_mean"] = matched.C_mean[j]
            c_cols[f"C{j + 1}_sd"] = matched.C_sd[j]
        stage.table(f"{base}/C.parquet", c_cols, meta)
    if traps is not None:
        tt = traps.table()
        tt.insert(0, "synergy", np.arange(1, n + 1))
        stage.table(f"{base}/trapezoids.parquet", {c: tt[c].to_numpy() for c in tt.columns}, meta)
    sel_summary = sel.summary
    tukey = sel.tukey
    selection = {
        "n": int(n), "rule": sel.rule, "measure": sel.measure, "threshold": sel.threshold,
        "reason": sel.reason, "anova": sel.anova,
        "summary": sel_summary.to_dict(orient="records"),
        "tukey": tukey.to_dict(orient="records") if len(tukey) else [],
        "linear_fit_mse": sel.linear_fit_mse.to_dict(orient="records") if len(sel.linear_fit_mse) else [],
    }
    stage.json(f"{base}/selection.json", meta | {"selection": selection})
    dominant = []
    for j in range(n):
        w = matched.W_mean[:, j]
        order = np.argsort(w)[::-1]
        top = [muscles[i] for i in order[:4] if w[i] >= 0.5 * w[order[0]]]
        dominant.append(top)
    return {"n": int(n), "reason": sel.reason, "rule": sel.rule, "measure": sel.measure,
            "dominant_muscles": dominant, "repetitions": len(repetitions),
            "mean_similarity": [float(np.mean(matched.similarity[:, j])) for j in range(n)],
            "trapezoids": traps.table().to_dict(orient="records") if traps is not None else None,
            "weighting": "none" if res.weights is None else "strength",
            "weights": None if res.weights is None else dict(zip(muscles, res.weights.tolist())),
            "mean_fit": float(fac.fits.loc[fac.fits["n"] == n, sel.measure].mean()),
            "drive": drive_summary}


def synergy_step(source: str) -> str:
    """Manifest name of the synergy step for one source: each source keeps its own outputs."""
    return f"extract-synergies:{source}"


def _run_synergies(matrices: list[np.ndarray], muscles: tuple[str, ...], time: np.ndarray | None,
                   params: SynergyParams, bucket: list[str], source: str | None = None,
                   average: np.ndarray | None = None) -> Any:
    from .synergies import extract_synergies, strength_weights

    check_option("--weighting", params.weighting, ("none", "strength"))
    weights = None
    if params.weighting == "strength":
        mp = _muscles(Path(params.muscles) if params.muscles else None)
        unknown = [m for m in muscles if m not in mp.names]
        if unknown:
            raise SitstandError(f"--weighting strength: muscle {unknown[0]!r} is not in the muscle file {mp.source}")
        rows = [mp.names.index(m) for m in muscles]
        weights = strength_weights(mp.fmax_n[rows], mp.moment_arm_m[:, rows])
    res = extract_synergies(matrices, n_max=params.n_max, measure=params.measure, threshold=params.threshold,
                            rule=params.rule, muscles=muscles, time=time, restarts=params.restarts,
                            seed=params.seed, tol=params.tol, max_iter=params.max_iter,
                            clip_negative=params.clip_negative, source=source, weights=weights,
                            average=average)
    bucket.extend(w for w in res.warnings if w not in bucket)
    return res


@locked()
def run_extract_synergies(dataset: Path, params: SynergyParams | None = None, *, force: bool = False) -> StepResult:
    """Synergies of the per-repetition windows (EMG) or of invdyn's activations m'."""
    dataset = Path(dataset)
    params = params or SynergyParams()
    manifest = load_manifest(dataset)
    if params.source == "emg":
        _require(manifest, dataset, "extract-synergies", "segment-phases")
        rel = "phases/windows_synergy.parquet"
        prefix = "emg_"
    elif params.source == "invdyn":
        _require(manifest, dataset, "extract-synergies --source invdyn", "invdyn")
        rel = "invdyn/activations_synergy.parquet"
        prefix = "act_"
    else:
        raise SitstandError(f"invalid value {params.source!r} for --source: expected 'emg' or 'invdyn'")
    hashes = _hashes(dataset, [rel])
    param_dict = asdict(params)
    step = synergy_step(params.key)
    if not force and step_is_current(dataset, manifest, step, param_dict, hashes):
        return StepResult(step, "up to date")
    cols, _ = read_arrays(dataset / rel)
    muscles = tuple(c[len(prefix):] for c in cols if c.startswith(prefix) and np.isfinite(cols[c]).any())
    if not muscles:
        raise SitstandError(f"{dataset / rel}: no muscle activity to factorise")
    rep = cols["rep_id"]
    average = None
    if params.source == "invdyn" and params.weighting != "none" and (rep == -1).any():
        # the weighted analysis also factorises the repetitions' average m′: it drives the simulation
        average = np.stack([cols[f"{prefix}{m}"][rep == -1] for m in muscles])
    if params.source == "invdyn" and (rep >= 0).any():
        keep = rep >= 0  # per-repetition activations; the average (rep_id -1) is not a repetition
        cols = {k: v[keep] for k, v in cols.items()}
        rep = cols["rep_id"]
    ids = np.unique(rep)
    data = np.column_stack([cols[f"{prefix}{m}"] for m in muscles])
    matrices = [data[rep == i].T for i in ids]
    time = cols["time"][rep == ids[0]]
    bucket: list[str] = []
    empty = [c[len(prefix):] for c in cols if c.startswith(prefix) and not np.isfinite(cols[c]).any()]
    if empty and params.source == "emg" and manifest.get("subject", {}).get("emg_map"):
        warn(bucket, f"extract-synergies: no EMG in the windows for {', '.join(empty)}: left out of the synergies")
    res = _run_synergies(matrices, muscles, time, params, bucket, average=average)
    from . import __version__
    meta = {"step": step, "parameters": param_dict, "sitstand_version": __version__, "inputs": hashes,
            "warnings": bucket, "source": params.source}
    with Staging(dataset) as stage:
        summary = _synergy_outputs(stage, res, time, muscles, list(ids), meta, f"synergies/{params.key}")
        outputs = stage.commit()
    record_step(dataset, manifest, step, param_dict, hashes, outputs, bucket, summary=summary)
    return StepResult(step, "written", outputs, bucket, summary)


@locked(1, create=True)
def run_synergies_table(table: Path, out: Path, params: SynergyParams | None = None) -> StepResult:
    """Synergies of an activation table a user brings (CSV or Parquet; one column per muscle,
    optional ``repetition`` and ``time`` columns), written into the folder ``out``."""
    from .store import load_manifest as _load, save_manifest
    from .synergies import matrices_from_table, read_activation_table

    table, out = Path(table), Path(out)
    params = params or SynergyParams(source="table")
    frame = read_activation_table(table)
    mats = matrices_from_table(frame, source=table.name)
    time = mats.times[0] if mats.times and all(len(t) == len(mats.times[0]) for t in mats.times) else None
    bucket: list[str] = []
    res = _run_synergies(mats.matrices, mats.muscles, time, params, bucket, source=table.name)
    out.mkdir(parents=True, exist_ok=True)
    manifest = _load(out, required=False)
    hashes = {table.name: sha256_file(table)}
    param_dict = asdict(params)
    from . import __version__
    meta = {"step": "extract-synergies", "parameters": param_dict, "sitstand_version": __version__,
            "inputs": hashes, "warnings": bucket, "source": str(table.resolve())}
    with Staging(out) as stage:
        summary = _synergy_outputs(stage, res, time, mats.muscles, list(mats.repetitions), meta, "synergies/table")
        outputs = stage.commit()
    manifest.setdefault("recordings", {})
    save_manifest(out, manifest)
    record_step(out, manifest, synergy_step("table"), param_dict, hashes, outputs, bucket, summary=summary)
    return StepResult("extract-synergies", "written", outputs, bucket, summary)


# -- shared model parameters -----------------------------------------------------------------

def _segments(manifest: dict[str, Any], preset: str, bucket: list[str]) -> tuple[Any, np.ndarray | None]:
    """Segment parameters: 'subject' (de Leva scaled by the subject's mass and measured lengths),
    'table1' (the paper's Table 1) or 'de_leva_male'/'de_leva_female' (explicit sex)."""
    from .model.segments import segment_params

    subject = manifest.get("subject", {})
    entry = step_entry(manifest, "segment-phases") or {}
    per_rec = (entry.get("summary") or {}).get("segment_length_m") or {}
    measured = np.nanmedian(np.array(list(per_rec.values()), float), axis=0) if per_rec else None
    if preset == "table1":
        return segment_params("table1"), measured
    if preset not in ("subject", "de_leva_male", "de_leva_female"):
        raise SitstandError(f"invalid value {preset!r} for --segments: expected 'subject', 'table1', 'de_leva_male' or 'de_leva_female'")
    if measured is None or not np.all(np.isfinite(measured)):
        raise SitstandError("--segments subject needs measured segment lengths (markers) and the body mass; use --segments table1")
    sex = subject.get("sex") or "male"
    name = f"de_leva_{sex}" if preset == "subject" else preset
    return segment_params(name, body_mass_kg=float(subject["body_mass_kg"]), lengths_m=measured), measured


def _muscles(path: Path | None) -> Any:
    from .model.muscles import load_muscle_params

    return load_muscle_params(path)


# -- invdyn -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class InvdynParams:
    """Parameters of invdyn (SPEC §8)."""

    per_repetition: bool = False        # also every repetition (needed for per-repetition synergies of m')
    segments: str = "subject"           # 'subject', 'table1', 'de_leva_male', 'de_leva_female'
    muscles: str | None = None          # muscle parameter file (None = packaged default)
    viscosity_nms_per_rad: float = 10.0  # B of SPEC §9, included in the torque asked of the muscles
    length_tolerance: float = 0.10      # relative: warn when segment lengths differ more
    reserve_weight: float | None = None  # 1/(N·m)²: None = lexicographic (smallest reserve first; docs/qp.md)
    free_muscle_weight: float = 1.0      # QP cost of a model muscle without EMG, vs tracking weight 1 (docs/qp.md)


def _window_arrays(cols: dict[str, np.ndarray], rep: np.ndarray, prefix: str, names: list[str]) -> np.ndarray:
    return np.stack([np.column_stack([cols[f"{prefix}{n}"][rep == r] for n in names]) for r in np.unique(rep)])


def _pick(a: np.ndarray, j: int) -> np.ndarray:
    """Repetition j of stacked windows (R, T, k), or their average over repetitions for j = −1
    (NaN where no repetition has a value)."""
    if j >= 0:
        return a[j]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN instants stay NaN: invdyn counts them
        return np.nanmean(a, axis=0)


def _rep_summary(s: dict[str, Any]) -> dict[str, Any]:
    """The per-repetition figures kept in the summary: skipped samples, reserves per joint, the
    foot-force check and the mean activation tracking error."""
    out = {"samples_skipped": s["samples_skipped"],
           "reserve_samples": s["reserve"]["samples_per_joint"], "reserve_peak_nm": s["reserve"]["peak_nm"],
           "reserve_peak_time_s": s["reserve"]["peak_time_s"],
           "reserve_worst_joint": max(s["reserve"]["peak_nm"], key=lambda j: s["reserve"]["peak_nm"][j]),
           "tracking_rmse_mean": float(np.nanmean([v for v in s["tracking_rmse"].values() if v is not None] or [np.nan]))}
    if "foot_force_check" in s:
        out["foot_force_rms_share_of_body_weight"] = s["foot_force_check"]["rms_share_of_body_weight"]
    return out


def _estimated_seat(manifest: dict[str, Any], time: np.ndarray, blocks: dict[str, np.ndarray], foot: np.ndarray | None,
                    seg: Any, subject: dict[str, Any]) -> np.ndarray:
    """(R, T, 2) seat force of every repetition window from the momentum balance (invdyn.py)."""
    from .invdyn import estimate_seat_force, feet_mass_kg
    from .model.skeleton import ChairParams

    assert foot is not None
    pp = (step_entry(manifest, "segment-phases") or {}).get("parameters", {})
    seat_off = float(pp.get("window_before_s", pp.get("window_s", 1.0)))  # seat-off in window time
    feet = feet_mass_kg(subject.get("body_mass_kg"), subject.get("sex"), seg)
    chair = subject.get("chair_height_m") or ChairParams().height_m
    return np.stack([estimate_seat_force(time, blocks["theta"][j], blocks["dtheta"][j], blocks["ddtheta"][j], foot[j],
                                         seg, feet, seat_off, chair) for j in range(foot.shape[0])])


@locked()
def run_invdyn(dataset: Path, params: InvdynParams | None = None, *, force: bool = False) -> StepResult:
    """Joint torques of the averaged (and, on request, every) repetition and the activations m'."""
    from .invdyn import check_segment_lengths, inverse_dynamics

    dataset = Path(dataset)
    params = params or InvdynParams()
    B = params.viscosity_nms_per_rad
    if not (isinstance(B, (int, float)) and math.isfinite(B) and B >= 0):
        raise SitstandError(f"invalid value {B!r} for viscosity_nms_per_rad (--viscosity): expected a finite number ≥ 0 N·m·s/rad")
    w = params.reserve_weight
    if w is not None and not (isinstance(w, (int, float)) and math.isfinite(w) and w > 0):
        raise SitstandError(f"invalid value {w!r} for reserve_weight (--reserve-weight): expected a finite number > 0 "
                            "(1/(N·m)²), or none for the lexicographic rule")
    c = params.free_muscle_weight
    if isinstance(c, bool) or not (isinstance(c, (int, float)) and math.isfinite(c) and c > 0):
        raise SitstandError(f"invalid value {c!r} for free_muscle_weight (--free-muscle-weight): expected a finite "
                            "number > 0 (the QP cost of a muscle without EMG, against 1 for tracking)")
    if not (isinstance(params.length_tolerance, (int, float)) and params.length_tolerance > 0):
        raise SitstandError(f"invalid value {params.length_tolerance!r} for length_tolerance: expected a positive fraction")
    manifest = load_manifest(dataset)
    _require(manifest, dataset, "invdyn", "segment-phases")
    fine, coarse = "phases/windows_fine.parquet", "phases/windows_synergy.parquet"
    hashes = _hashes(dataset, [fine]) | ({str(params.muscles): sha256_file(Path(params.muscles))} if params.muscles else {})
    param_dict = asdict(params)
    step = "invdyn"
    if not force and step_is_current(dataset, manifest, step, param_dict, hashes):
        return StepResult(step, "up to date")
    bucket: list[str] = []
    cols, _ = read_arrays(dataset / fine)
    if "theta_1" not in cols or not np.isfinite(cols["theta_1"]).any():
        raise SitstandError(f"{dataset / fine}: no kinematics in the windows: invdyn needs markers")
    has_seat = "seat_Fz" in cols and bool(np.isfinite(cols["seat_Fz"]).any())
    has_foot = "foot_Fz" in cols and bool(np.isfinite(cols["foot_Fz"]).any())
    if not has_seat and not has_foot:
        raise SitstandError(f"{dataset / fine}: no seat force and no foot force in the windows: invdyn needs the seat "
                            "force (seat_Fx, seat_Fz), or the foot force (foot_Fx, foot_Fz) to estimate it")
    seg, measured = _segments(manifest, params.segments, bucket)
    mp = _muscles(Path(params.muscles) if params.muscles else None)
    if measured is not None:
        for note in check_segment_lengths(seg, measured, params.length_tolerance):
            warn(bucket, f"invdyn: {note}")
    rep = cols["rep_id"]
    ids = np.unique(rep)
    time = cols["time"][rep == ids[0]]
    k4 = ["1", "2", "3", "4"]
    blocks = {b: _window_arrays(cols, rep, f"{b}_", k4) for b in ("theta", "dtheta", "ddtheta")}
    foot = _window_arrays(cols, rep, "", ["foot_Fx", "foot_Fz"]) if "foot_Fz" in cols else None
    from .muscle_map import model_emg

    mmap = emg_model_map(manifest)
    recorded = [m for m in emg_muscles(manifest) if f"emg_{m}" in cols]
    emg = model_emg(_window_arrays(cols, rep, "emg_", recorded), recorded, mmap) if recorded else \
        np.full(blocks["theta"].shape[:2] + (len(MUSCLES),), np.nan)
    # a model muscle is tracked where the map feeds it and its windows hold EMG
    tracked = mmap.tracked & np.isfinite(emg).any(axis=(0, 1))
    no_data = [m for i, m in enumerate(MUSCLES) if mmap.tracked[i] and not tracked[i]]
    if no_data:
        warn(bucket, f"invdyn: no EMG in the windows for {', '.join(no_data)}: free in the QP")
    subject = manifest.get("subject", {})
    if has_seat:
        seat = _window_arrays(cols, rep, "", ["seat_Fx", "seat_Fz"])
        seat_source = "measured"
    else:
        seat = _estimated_seat(manifest, time, blocks, foot, seg, subject)
        seat_source = ("estimated from the whole body's momentum balance (F_seat = Σ m_k a_k − M g − F_foot, "
                       "zero from seat-off on): no seat force was measured")
        warn(bucket, f"invdyn: seat force {seat_source}")
    series: list[tuple[int, int]] = [(-1, -1)] + ([(int(r), j) for j, r in enumerate(ids)] if params.per_repetition else [])
    results = {}
    skipped: list[int] = []
    skipped_why: dict[str, str] = {}
    for rid, j in series:
        label = "average" if rid == -1 else f"repetition {rid}"
        try:
            results[rid] = inverse_dynamics(
                time, _pick(blocks["theta"], j), _pick(blocks["dtheta"], j), _pick(blocks["ddtheta"], j),
                _pick(seat, j), _pick(emg, j), seg, mp, viscosity=params.viscosity_nms_per_rad,
                body_mass_kg=subject.get("body_mass_kg"), sex=subject.get("sex") or "male",
                # an estimated seat force is built from the foot force: checking the foot force
                # against it would agree by construction, so there is no check then
                foot_force=None if foot is None or not has_seat else _pick(foot, j), label=label,
                reserve_weight=math.inf if params.reserve_weight is None else float(params.reserve_weight),
                tracked=tracked, free_weight=params.free_muscle_weight)
        except SitstandError as exc:
            if rid == -1:
                raise
            # one repetition without usable samples is left out, not the step
            warn(bucket, f"{exc}; repetition {rid} left out")
            skipped.append(rid)
            skipped_why[str(rid)] = str(exc)
            continue
        bucket.extend(w for w in results[rid].warnings if w not in bucket)
    series = [(rid, j) for rid, j in series if rid in results]
    from . import __version__
    meta = {"step": step, "parameters": param_dict, "sitstand_version": __version__, "inputs": hashes,
            "warnings": bucket, "segment_params": seg.as_dict()}
    tor: dict[str, list[np.ndarray]] = {}
    act: dict[str, list[np.ndarray]] = {}
    act_coarse: dict[str, list[np.ndarray]] = {}
    ccols, _ = read_arrays(dataset / coarse)
    grid = ccols["time"][ccols["rep_id"] == ccols["rep_id"][0]]
    for rid, j in series:
        r = results[rid]
        pick = lambda a, j=j: _pick(a, j)  # noqa: E731
        n = time.size
        add = tor.setdefault
        add("rep_id", []).append(np.full(n, rid))
        add("time", []).append(time)
        th = pick(blocks["theta"])
        for k in range(4):
            add(f"theta_{k + 1}", []).append(th[:, k])
            add(f"T_JNT_{k + 1}", []).append(r.torque_joint[:, k])
            add(f"T_VIS_{k + 1}", []).append(r.torque_viscous[:, k])
            add(f"T_MUS_{k + 1}", []).append(r.torque_muscle[:, k])
            add(f"reserve_{k + 1}", []).append(r.reserve[:, k])
        s = pick(seat)
        add("seat_Fx", []).append(s[:, 0])
        add("seat_Fz", []).append(s[:, 1])
        f = pick(foot) if foot is not None else np.full((n, 2), np.nan)
        add("foot_Fx", []).append(f[:, 0])
        add("foot_Fz", []).append(f[:, 1])
        add("ankle_pred_Fx", []).append(r.ankle_predicted[:, 0])
        add("ankle_pred_Fz", []).append(r.ankle_predicted[:, 1])
        e = pick(emg)
        act.setdefault("rep_id", []).append(np.full(n, rid))
        act.setdefault("time", []).append(time)
        act_coarse.setdefault("rep_id", []).append(np.full(grid.size, rid))
        act_coarse.setdefault("time", []).append(grid)
        for i, m in enumerate(MUSCLES):
            act.setdefault(f"act_{m}", []).append(r.activation[:, i])
            act.setdefault(f"emg_{m}", []).append(e[:, i])
            ok = np.isfinite(r.activation[:, i])
            act_coarse.setdefault(f"act_{m}", []).append(np.interp(grid, time[ok], r.activation[ok, i]))
    if not params.per_repetition:
        warn(bucket, "invdyn: activations m' of the repetitions' average only; "
                      "'extract-synergies --source invdyn' then has one repetition (use --per-repetition for the ANOVA)")
    summary = {"average": results[-1].summary, "segment_params": seg.as_dict(), "seat_force_source": seat_source,
               "emg_model_map": {"feeds": mmap.feeds, "source": mmap.source,
                                 "free": [m for i, m in enumerate(MUSCLES) if not tracked[i]],
                                 "free_muscle_weight": params.free_muscle_weight},
               "segments_preset": params.segments,
               "measured_segment_length_m": None if measured is None else measured.tolist(),
               "repetitions": int(len(ids))}
    if params.per_repetition:
        summary["per_repetition"] = {str(r): _rep_summary(results[r].summary) for r, _ in series if r >= 0}
        summary["repetitions_left_out"] = skipped
        summary["repetitions_left_out_reasons"] = skipped_why
    with Staging(dataset) as stage:
        stage.table("invdyn/torques.parquet", {k: np.concatenate(v) for k, v in tor.items()}, meta)
        stage.table("invdyn/activations.parquet", {k: np.concatenate(v) for k, v in act.items()}, meta)
        stage.table("invdyn/activations_synergy.parquet",
                    {k: np.concatenate(v) for k, v in act_coarse.items()}, meta)
        stage.json("invdyn/summary.json", meta | {"summary": summary})
        outputs = stage.commit()
    record_step(dataset, manifest, step, param_dict, hashes, outputs, bucket, summary=summary)
    return StepResult(step, "written", outputs, bucket, summary)


# -- simulate ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class SimulateParams:
    """Parameters of simulate (SPEC §9) a user would vary."""

    preset: str = "stable"                 # 'stable' (B = 10, Kd^q̇ = 0) or 'paper' (B = 0, Table 1)
    gains: str = "design"                  # 'design' (per subject, issue 12) or 'preset' (the preset's table)
    gain_structure: str = "diagonal"       # designed gains: 'diagonal' (Kp^q, Kp^q̇ per segment) or 'full'
    chair_height_m: float | None = None    # default: the subject file's, else 0.555 m
    delay_s: float = 0.1
    dt_s: float = 1e-3
    viscosity_nms_per_rad: float | None = None  # default: the preset's
    kp_scale: float = 1.0
    kd_scale: float = 1.0
    synergy_scale: float = 1.0             # all synergies
    drop_synergies: tuple[int, ...] = ()   # 1-based synergies switched off
    activation_source: str = "trapezoid"   # 'trapezoid' (paper) or 'mean' (the raw mean C)
    synergy_source: str = "invdyn"         # synergies of invdyn's m' (paper) or of the 'emg' windows
    synergy_weighting: str = "strength"    # drive by the strength-weighted synergies ('none': SPEC §5's)
    pos_mode: str | None = None            # default: 'generalised' with designed gains, 'joint' with a preset's
    muscles: str | None = None
    sweep: tuple[str, ...] = ()            # 'name=start:stop:step' specs


#: The robustness companions simulated with every run (issue 12): label, gain factor, activation factor.
ROBUSTNESS: tuple[tuple[str, float, float], ...] = (
    ("gains x0.8", 0.8, 1.0), ("gains x1.2", 1.2, 1.0), ("activation x0.9", 1.0, 0.9), ("activation x1.1", 1.0, 1.1))

#: Number of postures from seat-off to standing at which the gains are designed.
DESIGN_POSTURES = 11


def _segment_params_from(d: dict[str, Any]) -> Any:
    from .model.segments import SegmentParams

    return SegmentParams(length_m=np.asarray(d["length_m"], float), mass_kg=np.asarray(d["mass_kg"], float),
                         com_m=np.asarray(d["com_m"], float), inertia_kgm2=np.asarray(d["inertia_kgm2"], float),
                         name=str(d.get("name", "from invdyn")))


def _design_postures(theta: np.ndarray, seg: Any, chair_h: float, n: int) -> tuple[np.ndarray, int]:
    """Sample indices of ``n`` postures from seat-off (the first sample with the target hip above
    the chair) to the end of the window (standing); and the seat-off index."""
    from .model.skeleton import joint_positions

    above = joint_positions(theta, seg)[:, 2, 1] > chair_h
    so = int(np.argmax(above)) if above.any() else theta.shape[0] // 2
    return np.unique(np.linspace(so, theta.shape[0] - 1, n).round().astype(int)), so


def _average_activation(dataset: Path, time: np.ndarray) -> np.ndarray:
    """invdyn's activations m′ of the repetitions' average (rep_id −1) on ``time``, (T, 13)."""
    act, _ = read_arrays(dataset / "invdyn/activations.parquet")
    avg = act["rep_id"] == -1
    t = act["time"][avg]
    cols = [np.interp(time, t, act[f"act_{m}"][avg]) if f"act_{m}" in act else np.zeros(time.size) for m in MUSCLES]
    return np.clip(np.nan_to_num(np.column_stack(cols)), 0.0, 1.0)


@locked()
def run_simulate(dataset: Path, params: SimulateParams | None = None, *, force: bool = False) -> StepResult:
    """Forward simulation driven by the synergies, its errors, verdict and torque shares; with
    designed gains (default), the robustness companions and the paper preset beside it."""
    import json

    from .simulate import (PRESETS, simulate, stood_up, sweep_arguments, sweep_grid, synergy_scales,
                           torque_shares, tracking_errors)

    dataset = Path(dataset)
    params = params or SimulateParams()
    manifest = load_manifest(dataset)
    _require(manifest, dataset, "simulate", "invdyn")
    if params.synergy_source not in ("invdyn", "emg"):
        raise SitstandError(f"invalid value {params.synergy_source!r} for --synergies: expected 'invdyn' or 'emg'")
    check_option("--synergy-weighting", params.synergy_weighting, ("none", "strength"))
    check_option("--gains", params.gains, ("design", "preset"))
    check_option("--gain-structure", params.gain_structure, ("diagonal", "full"))

    check_option("--preset", params.preset, PRESETS)
    pos_mode = params.pos_mode or ("generalised" if params.gains == "design" else "joint")
    check_option("--pos-mode", pos_mode, ("joint", "generalised"))
    key = params.synergy_source if params.synergy_weighting == "none" else f"{params.synergy_source}_{params.synergy_weighting}"
    if step_entry(manifest, synergy_step(key)) is None:
        flag = " --source invdyn" if params.synergy_source == "invdyn" else ""
        flag += f" --weighting {params.synergy_weighting}" if params.synergy_weighting != "none" else ""
        raise SitstandError(f"{dataset}: 'simulate' needs synergies {key!r}; run 'sitstand extract-synergies{flag}' first")
    syn = f"synergies/{key}"
    drive = (dataset / f"{syn}/drive_W.parquet").is_file()
    names = (("drive_W", "drive_trapezoids", "drive_C") if drive else ("W", "trapezoids", "C"))
    files = ["invdyn/torques.parquet", "invdyn/summary.json", "phases/windows_fine.parquet", "invdyn/activations.parquet",
             *(f"{syn}/{f}.parquet" for f in names), f"{syn}/selection.json"]
    hashes = _hashes(dataset, [f for f in files if (dataset / f).is_file()])
    param_dict = asdict(params)
    step = "simulate"
    if not force and step_is_current(dataset, manifest, step, param_dict, hashes):
        return StepResult(step, "up to date")
    bucket: list[str] = []
    sel = json.loads((dataset / f"{syn}/selection.json").read_text())
    if params.synergy_source != "invdyn":
        warn(bucket, "simulate: driven by the synergies of the EMG windows, not of invdyn's m' as in the paper")
    inv = json.loads((dataset / "invdyn/summary.json").read_text())
    seg = _segment_params_from(inv["segment_params"])
    mp = _muscles(Path(params.muscles) if params.muscles else None)
    tor, _ = read_arrays(dataset / "invdyn/torques.parquet")
    avg = tor["rep_id"] == -1
    time = tor["time"][avg]
    theta = np.column_stack([tor[f"theta_{k}"][avg] for k in range(1, 5)])
    seat = np.column_stack([tor["seat_Fx"][avg], tor["seat_Fz"][avg]])
    win, _ = read_arrays(dataset / "phases/windows_fine.parquet")
    rep = win["rep_id"]
    dtheta = np.nanmean(_window_arrays(win, rep, "dtheta_", ["1", "2", "3", "4"]), axis=0)
    step_s = float(np.median(np.diff(time)))
    if abs(step_s - params.dt_s) > 1e-9:
        grid = np.arange(time[0], time[-1] + 0.5 * params.dt_s, params.dt_s)
        theta = np.column_stack([np.interp(grid, time, theta[:, k]) for k in range(4)])
        dtheta = np.column_stack([np.interp(grid, time, dtheta[:, k]) for k in range(4)])
        seat = np.column_stack([np.interp(grid, time, seat[:, k]) for k in range(2)])
        time = grid
    q_target, dq_target = np.cumsum(theta, axis=1), np.cumsum(dtheta, axis=1)

    W_tab, _ = read_arrays(dataset / f"{syn}/{names[0]}.parquet")
    muscles = [str(m) for m in W_tab["muscle"]]
    wcol = (lambda j: f"W{j + 1}") if drive else (lambda j: f"W{j + 1}_mean")
    n = sum(1 for j in range(len(W_tab)) if wcol(j) in W_tab)
    for k in params.drop_synergies:
        if not 1 <= k <= n:
            raise SitstandError(f"invalid value {k} for --drop-synergy: the stored synergies are 1..{n}")
    W_rec = np.array([[W_tab[wcol(j)][i] for j in range(n)] for i in range(len(muscles))]).reshape(len(muscles), n)
    if all(m in MUSCLES for m in muscles) and params.synergy_source == "invdyn":
        W = np.zeros((13, n))
        W[[MUSCLES.index(m) for m in muscles]] = W_rec
    else:  # synergies of the recorded muscles: the model muscles they feed (means; none: 0)
        from .muscle_map import model_emg

        mmap = emg_model_map(manifest)
        W = np.nan_to_num(model_emg(W_rec.T, muscles, mmap).T)
        if mmap.free:
            warn(bucket, f"simulate: the EMG synergies drive no activation of {', '.join(mmap.free)} (no EMG mapped to them)")
    t_win = time - time[0]
    if params.activation_source == "trapezoid":
        from .synergies import trapezoid

        tz, _ = read_arrays(dataset / f"{syn}/{names[1]}.parquet")
        if len(tz["synergy"]) != n:
            raise SitstandError(f"{syn}/{names[1]}.parquet has {len(tz['synergy'])} trapezoids for {n} synergies: re-run extract-synergies")
        C = np.stack([trapezoid(t_win, tz["onset"][j], tz["plateau_start"][j], tz["plateau_end"][j], tz["offset"][j], tz["height"][j]) for j in range(n)])
    elif params.activation_source == "mean":
        cm, _ = read_arrays(dataset / f"{syn}/{names[2]}.parquet")
        ccol = (lambda j: f"C{j + 1}") if drive else (lambda j: f"C{j + 1}_mean")
        C = np.stack([np.interp(t_win, cm["time"], cm[ccol(j)]) for j in range(n)])
    else:
        raise SitstandError(f"invalid value {params.activation_source!r} for --activation-source: expected 'trapezoid' or 'mean'")
    base_scale = np.full(n, params.synergy_scale)
    base_scale[[k - 1 for k in params.drop_synergies]] = 0.0

    conditions = sweep_grid(list(params.sweep)) if params.sweep else []
    chair_h = params.chair_height_m or manifest.get("subject", {}).get("chair_height_m") or 0.555
    preset = PRESETS[params.preset]
    viscosity = (params.viscosity_nms_per_rad if params.viscosity_nms_per_rad is not None
                 else float(np.asarray(preset.viscosity)[0]))
    drive_act = W @ (base_scale[:, None] * C)  # (13, T): the configured activation

    # the posture gains: designed for this subject (default) or the preset's table
    design = None
    mats = None
    if params.gains == "design":
        from .gaindesign import design_gains, gain_table
        from .model.skeleton import ChairParams

        idx, so = _design_postures(theta, seg, chair_h, DESIGN_POSTURES)
        m_prime = _average_activation(dataset, time)
        chair_p = ChairParams(height_m=chair_h)
        # designed for both muscle states at each posture: invdyn's m′ of the average (the muscles of
        # the measured motion) and the synergy drive actually simulated
        both = np.concatenate([idx, idx])
        design = design_gains(theta[both], dtheta[both], np.concatenate([m_prime[idx], np.clip(drive_act.T[idx], 0.0, 1.0)]),
                              seg, mp, viscosity, time_s=time[both], chair=chair_p, delay_s=params.delay_s,
                              structure=params.gain_structure, pos_mode=pos_mode)
        drive_roots = design.roots[idx.size:]
        if params.gain_structure == "full":  # 4×4 matrices: passed whole, the table's rows stay 0
            G, mats = np.zeros((6, 4)), np.stack([design.Kq, design.Kdq])
        else:
            G = gain_table(design)
        if design.worst_root >= 0:
            warn(bucket, f"simulate: the designed posture controller is unstable at the posture t = {design.worst_time_s:.3f} s "
                         f"(rightmost root {design.worst_root:+.2f} 1/s >= 0): the simulation may diverge there")
    else:
        G = np.array(preset.gains)

    # simulation 0: as configured; 1: every synergy off (is it the synergies that stand the body up?);
    # 2..5: the robustness companions (gains x0.8/x1.2, activation x0.9/x1.1); 6…: the sweep, one batch
    head = 2 + len(ROBUSTNESS)
    scales = [base_scale, np.zeros(n)] + [base_scale] * len(ROBUSTNESS)
    gain_f = np.array([1.0, 1.0] + [g for _, g, _ in ROBUSTNESS])
    act_f = np.array([1.0, 1.0] + [a for _, _, a in ROBUSTNESS])
    kwargs: dict[str, Any] = {}
    S = head + len(conditions)
    if conditions:
        base = {"chair_height_m": chair_h, "delay_s": params.delay_s, "activation_scale": 1.0,
                "kp_scale": params.kp_scale, "kd_scale": params.kd_scale, "viscosity": viscosity}
        scales += list(base_scale * synergy_scales(conditions, n))
        for name, values in sweep_arguments(conditions).items():
            values = np.asarray(values, float)
            kwargs[name] = np.concatenate([np.full((head,) + values.shape[1:], base[name]), values])
    gain_f = np.concatenate([gain_f, np.ones(len(conditions))])
    a_scale = np.concatenate([act_f, np.ones(len(conditions))]) * kwargs.pop("activation_scale", np.ones(S))
    activation = np.einsum("mn,snt->stm", W, np.asarray(scales)[:, :, None] * C[None])
    call = dict(q_target=q_target, dq_target=dq_target, activation=activation, n_samples=time.size, dt_s=params.dt_s,
                t0_s=float(time[0]), seg=seg, muscles=mp, chair_height_m=chair_h, preset=params.preset,
                gains=gain_f[:, None, None] * G[None], viscosity=viscosity, delay_s=params.delay_s, pos_mode=pos_mode,
                kp_scale=params.kp_scale, kd_scale=params.kd_scale, activation_scale=a_scale, warn=False)
    if mats is not None:
        call["gain_matrices"] = gain_f[:, None, None, None] * mats[None]
    call.update(kwargs)
    res = simulate(np.broadcast_to(theta[0], (S, 4)), np.broadcast_to(dtheta[0], (S, 4)), **call)
    err = tracking_errors(res, theta, seat)
    verdict = stood_up(res)
    shares = torque_shares(res)
    labels = ["configured", "all synergies off"] + [r[0] for r in ROBUSTNESS] + [f"sweep condition {c}" for c in conditions]
    for s_i in np.flatnonzero(res.diverged):
        msg = (f"simulate ({labels[s_i]}): diverged at t = {res.diverged_time_s[s_i]:.3f} s "
               f"({res.diverged_reason[s_i]}, joint {res.diverged_joint[s_i]})")
        if s_i < head:
            warn(bucket, msg)
        else:
            bucket.append(msg)
    # the paper's controller literally (Table 1, joint mode, B = 0) on the same drive, beside it
    paper = None
    if not (params.gains == "preset" and params.preset == "paper"):
        paper = simulate(theta[0], dtheta[0], q_target=q_target, dq_target=dq_target, activation=activation[0],
                         dt_s=params.dt_s, t0_s=float(time[0]), seg=seg, muscles=mp, chair_height_m=chair_h,
                         preset="paper", delay_s=params.delay_s, pos_mode="joint", warn=False)
        p_err, p_verdict, p_shares = tracking_errors(paper, theta, seat), stood_up(paper), torque_shares(paper)
        if paper.diverged[0]:
            bucket.append(f"simulate (paper preset, shown for comparison): diverged at t = {paper.diverged_time_s[0]:.3f} s "
                          f"({paper.diverged_reason[0]})")

    def one(s_i: int, err=err, verdict=verdict, shares=shares, res=res) -> dict[str, Any]:
        return {
            "errors": {"theta_rms_deg": dict(zip(["ankle", "knee", "hip", "lumbar"], err.theta_rms_deg[s_i].tolist())),
                       "theta_peak_deg": dict(zip(["ankle", "knee", "hip", "lumbar"], err.theta_peak_deg[s_i].tolist())),
                       "chair_force_rms_n": dict(zip(["Fx", "Fz"], err.chair_force_rms_n[s_i].tolist())),
                       "chair_force_peak_n": dict(zip(["Fx", "Fz"], err.chair_force_peak_n[s_i].tolist())),
                       "complete": bool(err.complete[s_i])},
            "stood_up": {"verdict": bool(verdict.stood_up[s_i]), "reason": verdict.reason[s_i],
                         "hip_height_ratio": float(verdict.hip_height_ratio[s_i]),
                         "trunk_angle_deg": float(verdict.trunk_angle_deg[s_i]), "criteria": verdict.criteria},
            "torque_shares": {j: {"muscle": float(shares.muscle[s_i, k]), "posture": float(shares.posture[s_i, k]),
                                  "viscosity": float(shares.viscosity[s_i, k])}
                              for k, j in enumerate(["ankle", "knee", "hip", "lumbar"])}
                             | {"all": {"muscle": float(shares.muscle_all[s_i]), "posture": float(shares.posture_all[s_i]),
                                        "viscosity": float(shares.viscosity_all[s_i])}},
            "diverged": {"flag": bool(res.diverged[s_i]), "time_s": float(res.diverged_time_s[s_i]) if res.diverged[s_i] else None,
                         "joint": res.diverged_joint[s_i] if res.diverged[s_i] else None},
        }

    summary = {"configured": one(0), "all_synergies_off": one(1),
               "robustness": [{"label": lab, "gain_factor": g, "activation_factor": af} | one(2 + i)
                              for i, (lab, g, af) in enumerate(ROBUSTNESS)],
               "paper_preset": None if paper is None else one(0, p_err, p_verdict, p_shares, paper),
               "synergies": n, "synergy_key": key, "synergy_weighting": params.synergy_weighting,
               "synergy_drive": "the repetitions' average m'" if drive else "matched per-repetition synergies (mean W)",
               "synergy_source": sel.get("source"), "activation_source": params.activation_source,
               "gains": {"mode": params.gains, "pos_mode": pos_mode, "structure": params.gain_structure if design else "table",
                         "table": G.tolist(), "rows": list(GAIN_ROWS_STEP),
                         "matrices": None if mats is None else {"Kq": mats[0].tolist(), "Kdq": mats[1].tolist()}},
               "design": None if design is None else design.as_dict() | {
                   "postures": DESIGN_POSTURES, "seat_off_time_s": float(time[so]), "activation": "invdyn m' of the average",
                   "drive_roots_per_s": drive_roots.tolist(), "drive_worst_root_per_s": float(drive_roots.max())},
               "config": {"preset": params.preset, "chair_height_m": chair_h, "delay_s": params.delay_s,
                          "dt_s": params.dt_s, "viscosity_nms_per_rad": viscosity, "pos_mode": pos_mode,
                          "segment_params": seg.as_dict()}}
    from . import __version__
    meta = {"step": step, "parameters": param_dict, "sitstand_version": __version__, "inputs": hashes, "warnings": bucket}
    cols: dict[str, np.ndarray] = {"time": time}
    for k in range(4):
        cols[f"theta_{k + 1}"] = res.theta[0, :, k]
        cols[f"theta_target_{k + 1}"] = theta[:, k]
        cols[f"dtheta_{k + 1}"] = res.dtheta[0, :, k]
        if paper is not None:
            cols[f"theta_paper_{k + 1}"] = paper.theta[0, :, k]
    cols |= {"chair_Fx": res.chair_force_n[0, :, 0], "chair_Fz": res.chair_force_n[0, :, 1],
             "seat_Fx": seat[:, 0], "seat_Fz": seat[:, 1],
             "hip_x": res.hip_xz_m[0, :, 0], "hip_z": res.hip_xz_m[0, :, 1],
             "shoulder_x": res.shoulder_xz_m[0, :, 0], "shoulder_z": res.shoulder_xz_m[0, :, 1]}
    for name, arr in (("T_MUS", res.t_mus), ("T_POS", res.t_pos), ("T_VIS", res.t_vis), ("T_CHAIR", res.t_chair)):
        for k in range(4):
            cols[f"{name}_{k + 1}"] = arr[0, :, k]
    cols["valid"] = res.valid[0]
    with Staging(dataset) as stage:
        stage.table("simulate/trajectory.parquet", cols, meta)
        if conditions:
            rows: dict[str, list[Any]] = {}
            for i, cond in enumerate(conditions):
                s_i = i + head
                for key_, val in cond.items():
                    rows.setdefault(key_, []).append(val)
                rows.setdefault("stood_up", []).append(bool(verdict.stood_up[s_i]))
                rows.setdefault("diverged", []).append(bool(res.diverged[s_i]))
                rows.setdefault("diverged_time_s", []).append(float(res.diverged_time_s[s_i]) if res.diverged[s_i] else np.nan)
                for k, j in enumerate(["ankle", "knee", "hip", "lumbar"]):
                    rows.setdefault(f"rms_{j}_deg", []).append(float(err.theta_rms_deg[s_i, k]))
                rows.setdefault("posture_share", []).append(float(shares.posture_all[s_i]))
            stage.table("simulate/sweep.parquet", {k: np.asarray(v) for k, v in rows.items()}, meta)
            summary["sweep"] = {"conditions": len(conditions), "stood_up": int(sum(rows["stood_up"]))}
        stage.json("simulate/summary.json", meta | {"summary": summary})
        outputs = stage.commit()
    record_step(dataset, manifest, step, param_dict, hashes, outputs, bucket, summary=summary)
    return StepResult(step, "written", outputs, bucket, summary)


#: Rows of the stored gain table (as :data:`sitstand_cli.simulate.GAIN_ROWS`).
GAIN_ROWS_STEP = ("Kp_q", "Ki_q", "Kd_q", "Kp_dq", "Ki_dq", "Kd_dq")


# -- report -----------------------------------------------------------------------------------

def _external_current(files: dict[str, str]) -> bool:
    """Every file written outside the dataset is still there, unchanged."""
    return all(Path(p).is_file() and sha256_file(Path(p)) == digest for p, digest in files.items())


@locked()
def run_report(dataset: Path, out_html: Path | None = None, *, force: bool = False) -> StepResult:
    """The HTML report of a dataset (default ``DATASET/report/report.html``), with its figures
    and summary JSON; skipped when no output of the chain changed since the last report."""
    from .report import build_report

    dataset = Path(dataset)
    manifest = load_manifest(dataset)
    out_html = Path(out_html) if out_html is not None else dataset / "report" / "report.html"
    # the report depends on every other step's outputs: their hashes are its inputs
    hashes = {rel: digest for s in manifest.get("steps", [])
              if s.get("step") != "report" and not str(s.get("step")).startswith("export:")  # exports are not shown
              for rel, digest in s.get("outputs", {}).items()}
    params = {"out": str(out_html.resolve())}
    if (not force and out_html.is_file() and step_is_current(dataset, manifest, "report", params, hashes)
            and _external_current((step_entry(manifest, "report") or {}).get("summary", {}).get("external_outputs", {}))):
        return StepResult("report", "up to date", [str(out_html)])
    result = build_report(dataset, out_html)
    outputs, external = [], {}
    for p in [Path(result.html), Path(result.summary), *map(Path, result.figures)]:
        try:
            outputs.append(p.resolve().relative_to(dataset.resolve()).as_posix())
        except ValueError:  # a report written outside the dataset: tracked by absolute path and hash
            external[str(p.resolve())] = sha256_file(p)
    record_step(dataset, manifest, "report", params, hashes, outputs, list(result.warnings),
                summary={"html": str(out_html), "external_outputs": external})
    return StepResult("report", "written", [str(out_html)], list(result.warnings), {"html": str(out_html)})
