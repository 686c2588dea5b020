"""The ``filter`` step: every recording's EMG (band-pass, envelope, MVC-normalised), markers
(gap filling, low-pass) and force, from ``recordings/`` into ``filtered/``."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..constants import FORCE_CHANNELS
from ..errors import SitstandError, warn
from ..signals.filters import EmgFilterParams, filter_emg, filter_force, filter_markers, mvc_from_recordings, normalise_mvc
from ..io.lock import locked
from ..io.quality import fill_short_gaps
from ..params import param
from ._common import StepResult, StepSpec, _marker_array, _override, _stream_path
from ._runner import StepRun
from ..subject_view import Subject


# -- filter -----------------------------------------------------------------------------------

#: Cut-offs, Hz: from 0.1 Hz (a sit-to-stand lasts seconds; lower, a Butterworth section's poles
#: sit within 1e-5 of the unit circle at EMG rates and the filter's transient outlasts the
#: recording; 1e-9 Hz made a singular matrix) to 50 kHz (the Nyquist frequency of a 100 kHz
#: recording). Whether a cut-off is below the Nyquist frequency of the stream it filters is
#: checked where the rate is known (signals/filters.py).
_CUTOFF_HZ = (0.1, 50_000.0)
#: Butterworth order per pass: 1 to 8. Beyond, a low cut-off's sections lose accuracy in double
#: precision (order 20 at 0.1 Hz on 100 Hz markers amplifies noise) and no lab filter uses more.
_ORDER = (1, 8)

@dataclass(frozen=True)
class FilterParams:
    """Every parameter of the filter step (SPEC §2); units in the names.

    ``emg_envelope_hz`` defaults to 10 Hz (see docs/filtering_and_phases.md); ``None`` is the
    paper's chain (rectified EMG, no envelope), which the preset ``paper`` selects.
    """

    emg_highpass_hz: float | None = field(default=10.0, metadata=param(
        range=_CUTOFF_HZ, unit="Hz", cli="--emg-highpass-hz", none="no high-pass",
        help="EMG high-pass cut-off (movement artefacts); below Nyquist, checked at the EMG's rate"))
    emg_lowpass_hz: float | None = field(default=200.0, metadata=param(
        range=_CUTOFF_HZ, unit="Hz", cli="--emg-lowpass-hz", none="no low-pass",
        help="EMG low-pass cut-off of the raw signal; below Nyquist, checked at the EMG's rate"))
    emg_order: int = field(default=2, metadata=param(
        range=_ORDER, cli="--emg-order", help="Butterworth order per pass of the EMG band-pass"))
    emg_envelope_hz: float | None = field(default=10.0, metadata=param(
        range=_CUTOFF_HZ, unit="Hz", cli="--envelope-hz", none="the paper's chain: rectified EMG, no envelope",
        help="linear-envelope low-pass after rectification"))
    emg_envelope_order: int = field(default=2, metadata=param(
        range=_ORDER, cli="--envelope-order", help="Butterworth order per pass of the envelope"))
    marker_cutoff_hz: float = field(default=10.0, metadata=param(
        range=_CUTOFF_HZ, unit="Hz", cli="--marker-cutoff-hz", help="marker low-pass cut-off"))
    marker_order: int = field(default=2, metadata=param(
        range=_ORDER, cli="--marker-order", help="Butterworth order per pass of the marker filter"))
    max_gap_s: float = field(default=0.1, metadata=param(
        range=(0.0, 60.0), unit="s", cli="--max-gap-s",
        help="longest marker or force gap interpolated; 60 s: longer than any repetition"))
    force_cutoff_hz: float = field(default=20.0, metadata=param(
        range=_CUTOFF_HZ, unit="Hz", cli="--force-cutoff-hz", help="force low-pass cut-off"))
    force_order: int = field(default=2, metadata=param(
        range=_ORDER, cli="--force-order", help="Butterworth order per pass of the force filter"))
    correct_cutoff: bool = field(default=False, metadata=param(
        cli="--correct-cutoff", help="apply the double-pass cut-off correction (the paper does not)"))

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


@locked()
def run_filter(dataset: Path, params: FilterParams | None = None, *, force: bool = False) -> StepResult:
    """Filter every recording's EMG (normalised by MVC), markers and force."""
    return SPECS[0].run_with(_filter, dataset, params, force=force)


def _filter(run: StepRun, params: FilterParams) -> StepResult:
    dataset, manifest, bucket = run.dataset, run.manifest, run.warnings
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
    if run.is_current():
        return run.up_to_date()
    emg_params = params.emg()
    for name, rec in recordings.items():
        if "analogs" in rec.get("streams", []):
            warn(bucket, f"{name}: the bare file's analog channels (recordings/{name}/analogs.parquet) are not filtered: "
                          f"only markers are; map EMG and force channels in a subject.toml to filter them")

    # EMG: filter every recording first, then normalise with one MVC per muscle (filter_emg runs
    # a recording's channels on the compute threads, issue 25).
    filtered: dict[str, tuple[np.ndarray, np.ndarray, list[str], dict[str, Any]]] = {}
    for name, rec in recordings.items():
        if "emg" not in rec.get("streams", []):
            continue
        cols, meta = run.read_arrays(_stream_path(name, "emg"))
        muscles = [m for m in cols if m != "time"]  # the recorded muscles, in the subject file's order
        raw = np.column_stack([cols.pop(m) for m in muscles])
        _check_finite_emg(raw, cols["time"], muscles, meta, name)
        with _naming(_source_of(meta, name, "EMG")):
            filtered[name] = (cols["time"], filter_emg(raw, meta["rate_hz"], emg_params), muscles, meta)
        del raw, cols  # memory: one copy of a long recording at a time
    mvc_values, mvc_source = _mvc(run.subject, recordings, filtered, bucket)

    for name in list(filtered):
        time, emg, muscles, meta = filtered.pop(name)
        mvc = np.array([mvc_values[m] for m in muscles])
        norm = normalise_mvc(emg, mvc)
        del emg
        above = (norm > 1.0).mean(axis=0)
        for m, share in zip(muscles, above):
            if recordings[name].get("role") != "mvc" and share > 0.01 and mvc_source[m] != "maximum over the subject's recordings":
                warn(bucket, f"{name}: EMG {m} exceeds its MVC in {100 * share:.1f} % of samples")
        run.table(_stream_path(name, "emg", "filtered"), {"time": time} | {m: norm[:, j] for j, m in enumerate(muscles)},
                  run.derived_meta(meta, units={"time": "s"} | {m: "MVC" for m in muscles},
                                   mvc={m: mvc_values[m] for m in muscles},
                                   mvc_source={m: mvc_source[m] for m in muscles}))
        del norm
    for name, rec in recordings.items():
        streams = rec.get("streams", [])
        if "markers" in streams:
            cols, meta = run.read_arrays(_stream_path(name, "markers"))
            labels = meta["markers"]
            pos = _marker_array(cols, labels)
            for lab in labels:  # memory: one copy of a long recording at a time
                for a in "xyz":
                    del cols[f"{lab}_{a}"]
            # the gaps left are reported below, per marker (warn_gaps=False: filter_markers runs
            # the trajectories on the compute threads, where catch_warnings must not be used)
            with _naming(_source_of(meta, name, "markers")):
                out, gaps = filter_markers(pos, meta["rate_hz"], params.marker_cutoff_hz, params.marker_order,
                                           params.max_gap_s, correct_cutoff=params.correct_cutoff,
                                           t0_s=float(cols["time"][0]), warn_gaps=False)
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
            run.table(_stream_path(name, "markers", "filtered"), columns,
                      run.derived_meta(meta, gaps=gap_rows, gaps_filled=filled))
            del out, columns
        if "force" in streams:
            cols, meta = run.read_arrays(_stream_path(name, "force"))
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
            run.table(_stream_path(name, "force", "filtered"), {"time": cols["time"]} | {c: data[:, j] for j, c in enumerate(chans)},
                      run.derived_meta(meta, gaps_filled=n_filled, gaps_left=n_left))
    return run.commit({"recordings": len(recordings), "mvc_source": mvc_source},
                      result_summary={"mvc_source": mvc_source})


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



def _mvc(subject: Subject, recordings: dict[str, Any], filtered: dict[str, Any],
         bucket: list[str]) -> tuple[dict[str, float], dict[str, str]]:
    """One MVC value per muscle: subject file values, else MVC recordings, else the maximum over
    the subject's recordings (with a warning that says so)."""
    given = subject.mvc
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


SPECS = (StepSpec("filter", "filter", run_filter, FilterParams, "filter", needs=("ingest",),
                  inputs=("recordings/<rec>/{emg,markers,force}.parquet",),
                  outputs=("filtered/<rec>/{emg,markers,force}.parquet",)),)
