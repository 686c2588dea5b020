"""``ingest``, the reading side: a subject folder's (or one bare file's) recordings read, checked
and planned as the dataset's tables.

For a subject folder, every recording named in ``subject.toml`` is read by its importer plugin
and split into the three streams of SPEC §1 at their native rates:

* ``emg``: the mapped muscle channels, columns named by the subject file's recorded muscles (any
  names; their map to the model's 13 is resolved here and stored in the manifest);
* ``markers``: every marker, columns ``<label>_x/_y/_z`` in metres (NaN where invalid);
* ``force``: seat and foot Fx/Fz in newtons, from the recording or from a separate force file
  whose times are shifted by ``force_time_offset_s`` onto the recording's clock.

:func:`plan_subject` / :func:`plan_file` read and check everything and return the tables to
write; nothing is written here. The dataset step (hashes, staging, manifest) is
:mod:`sitstand_cli.steps.ingest`. Inputs are only read.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..constants import FORCE_CHANNELS
from .muscle_map import resolve_model_map
from ..errors import SitstandError, warn
from ..guard import broken_path_reason, utf8_name
from ..plugins import Importer, choose_importer
from .quality import (MAX_FORCE_BODY_WEIGHTS, check_channels, coverage_warning, emg_limit, force_limit_n,
                      unscaled_force_note)
from ..recording import Recording, Stream
from .subject import PLAUSIBLE_RANGES, RecordingSpec, Subject

STEP = "ingest"
VOLT_UNITS = {"v", "mv", "uv", "µv", "μv"}
#: Files stored with a recording that are not streams of the chain (never filtered).
EXTRAS = ("events", "model_outputs", "reference_angles")


def _importer_version(importer: Importer) -> str:
    module = type(importer).__module__.split(".")[0]
    try:
        return version(module.replace("_", "-"))
    except PackageNotFoundError:
        return getattr(__import__(module), "__version__", "unknown")


def detect_clipping(data: np.ndarray, min_fraction: float = 1e-3, min_run: int = 3) -> list[tuple[int, float, list[float]]]:
    """Channels that sit at their extreme values: (column, fraction of samples, levels).

    A channel is clipped at its maximum (or minimum) when at least ``min_fraction`` of its
    samples lie within 1e-6 of the range from that extreme and some of them form a run of
    ``min_run`` consecutive samples: a recorder's saturation, not a signal's peak.
    """
    found = []
    for col in range(data.shape[1]):
        x = data[:, col]
        x = x[np.isfinite(x)]
        if x.size < min_run:
            continue
        hi, lo = float(x.max()), float(x.min())
        span = hi - lo
        if span <= 0:
            continue
        levels, count = [], 0
        for level, mask in ((hi, x >= hi - 1e-6 * span), (lo, x <= lo + 1e-6 * span)):
            n = int(mask.sum())
            if n < max(min_run, min_fraction * x.size):
                continue
            run = np.convolve(mask.astype(np.int8), np.ones(min_run, np.int8), "valid")
            if run.max() >= min_run:
                levels.append(level)
                count += n
        if levels:
            found.append((col, count / x.size, levels))
    return found


def _clip_warnings(path: str, stream: Stream, names: list[str], bucket: list[str]) -> None:
    for col, fraction, levels in detect_clipping(stream.data):
        if len(levels) == 1 and fraction > 0.5:
            # Most samples at one level is a flat channel, not a saturated one: say what is there
            # (e.g. a dead electrode with one spike must not read as "100 % clipped").
            x = stream.data[:, col]
            x = x[np.isfinite(x)]
            other = x[np.abs(x - levels[0]) > 1e-6 * (x.max() - x.min())]
            warn(bucket, f"{path}: channel {names[col]!r} is flat: {100 * fraction:.2f} % of samples at "
                          f"{levels[0]:.6g} {stream.units[col]}, the other {other.size} between {other.min():.6g} "
                          f"and {other.max():.6g} (a dead or disconnected channel?)")
            continue
        at = " and ".join(f"{level:.6g}" for level in levels)
        warn(bucket, f"{path}: channel {names[col]!r} looks clipped: {100 * fraction:.1f} % of "
                      f"samples at {at} {stream.units[col]} (saturated amplifier?)")


def _read(importer_name: str | None, path: Path, options: Mapping[str, Any], what: str) -> tuple[Recording, Importer]:
    if not path.is_file():
        raise SitstandError(f"{path}: {what} {broken_path_reason(path) or 'not found'}")
    importer = choose_importer(path, importer_name)
    rec = importer.read(path, dict(options))
    return rec, importer


def _pick(stream: Stream | None, path: str, mapping: Mapping[str, str], kind: str) -> tuple[np.ndarray, list[str], list[str]]:
    """Columns of ``stream`` named by ``mapping`` (our name -> source label)."""
    if stream is None:
        raise SitstandError(f"{path}: has no analog channels, but the subject file maps {kind} channels to it")
    cols, names, units = [], [], []
    for ours, label in mapping.items():
        if label not in stream.labels:
            shown = ", ".join(stream.labels[:12]) + (" …" if len(stream.labels) > 12 else "")
            raise SitstandError(f"{path}: {kind} channel {label!r} ({ours}) not found; the file has: {shown}")
        j = stream.labels.index(label)
        column = stream.data[:, j]
        if not np.isfinite(column).any():
            raise SitstandError(f"{path}: {kind} channel {label!r} ({ours}) is all NaN")
        cols.append(column)
        names.append(ours)
        units.append(stream.units[j])
    return np.column_stack(cols), names, units


@dataclass
class _Planned:
    rel: str
    columns: dict[str, np.ndarray]
    meta: dict[str, Any]


def _source(subject_rel: str, digest: str, importer: Importer) -> dict[str, Any]:
    return {"source": {"path": subject_rel, "sha256": digest},
            "importer": {"name": importer.name, "version": _importer_version(importer)}}


def _marker_columns(rec: Recording) -> tuple[dict[str, np.ndarray], list[str]]:
    m = rec.markers
    assert m is not None
    cols: dict[str, np.ndarray] = {"time": m.time_s}
    for k, label in enumerate(m.labels):
        for a, axis in enumerate("xyz"):
            cols[f"{label}_{axis}"] = m.positions_m[:, k, a]
    return cols, list(m.labels)


def _plan_recording(subject: Subject, spec: RecordingSpec, hashes: dict[str, str],
                    importer_override: str | None, bucket: list[str]) -> list[_Planned]:
    rel = subject.relative(spec.file)
    rec, importer = _read(importer_override or spec.importer, spec.file, spec.options,
                          f"recording file (subject.toml recording {spec.name!r})")
    for note in rec.warnings:
        warn(bucket, note)
    digest = hashes[rel]
    common = {"subject_id": subject.id, "recording": spec.name, "role": spec.role,
              "sitstand_version": __version__, "step": STEP}
    planned: list[_Planned] = []
    base = f"recordings/{spec.name}"

    if subject.emg and spec.role not in ("empty_chair", "static"):  # a static trial: its markers only
        data, names, units = _pick(rec.analogs, rel, subject.emg, "EMG")
        stream = rec.analogs
        assert stream is not None
        emg = Stream(stream.rate_hz, stream.time_s, data, names, units)
        declared = rec.metadata.get("analog_range", {})
        limit = np.array([emg_limit(u, declared.get(subject.emg[n])) for n, u in zip(names, units)])
        check_channels(rel, "EMG", [f"{subject.emg[n]!r} ({n})" for n in names], data, emg.time_s, emg.rate_hz,
                       limit=limit, allow_missing=False,
                       limit_what=[f"the channel's range ±{lim:.6g} {u}".rstrip() for lim, u in zip(limit, units)])
        _clip_warnings(rel, emg, [f"{subject.emg[n]} ({n})" for n in names], bucket)
        cols = {"time": emg.time_s} | {n: data[:, j] for j, n in enumerate(names)}
        meta = common | _source(rel, digest, importer) | {
            "stream": "emg", "rate_hz": emg.rate_hz,
            "units": {"time": "s"} | dict(zip(names, units)),
            "channel_map": {n: subject.emg[n] for n in names},
            "mvc": {n: subject.mvc[n] for n in names if n in subject.mvc},
        }
        planned.append(_Planned(f"{base}/emg.parquet", cols, meta))
    elif spec.role == "mvc":
        raise SitstandError(f"{subject.path}: [emg]: an MVC recording ({spec.name}) needs the EMG channel map")

    if spec.role == "mvc":
        return planned

    spans: dict[str, tuple[float, float]] = {}
    if rec.analogs is not None and subject.emg and spec.role not in ("empty_chair", "static") and rec.analogs.time_s.size:
        spans[f"EMG ({rel})"] = (float(rec.analogs.time_s[0]), float(rec.analogs.time_s[-1]))
    if rec.markers is not None and spec.role != "empty_chair":
        m = rec.markers
        a = np.abs(m.positions_m)  # the largest |coordinate| per sample (NaN where any is): the
        # axis of 3 reduced as two maxima, 3× faster than .max(axis=2) and the same numbers
        check_channels(rel, "marker", m.labels, np.maximum(np.maximum(a[..., 0], a[..., 1]), a[..., 2]), m.time_s,
                       m.rate_hz)
        del a
        if m.time_s.size:
            spans[f"markers ({rel})"] = (float(m.time_s[0]), float(m.time_s[-1]))
        cols, labels = _marker_columns(rec)
        missing_landmarks = [lm for lm, labs in subject.markers.items()
                             if not any(lab in labels for lab in labs)]
        for lm in missing_landmarks:
            warn(bucket, f"{rel}: none of the markers for landmark {lm!r} ({', '.join(subject.markers[lm])}) is in the file")
        seen = np.isfinite(rec.markers.positions_m).any(axis=(0, 2))
        empty = [lab for k, lab in enumerate(labels) if not seen[k]]
        mapped = {lab for labs in subject.markers.values() for lab in labs}
        for lab in empty:
            if lab in mapped:
                raise SitstandError(f"{rel}: marker {lab!r} (named in subject.toml [markers]) is all NaN")
            warn(bucket, f"{rel}: marker {lab!r} is all NaN")
        meta = common | _source(rel, digest, importer) | {
            "stream": "markers", "rate_hz": rec.markers.rate_hz, "markers": labels,
            "units": {"time": "s"} | {c: "m" for c in cols if c != "time"},
            "landmark_map": subject.markers,
        }
        planned.append(_Planned(f"{base}/markers.parquet", cols, meta))

    if (subject.force or subject.force_platforms) and not (spec.role == "static" and spec.force_file is None):
        if spec.force_file is not None:
            frel = subject.relative(spec.force_file)
            frec, fimp = _read(spec.force_importer, spec.force_file, spec.force_options,
                               f"force file (subject.toml recording {spec.name!r})")
            for note in frec.warnings:
                warn(bucket, note)
            fdigest = hashes[frel]
        else:
            frel, frec, fimp, fdigest = rel, rec, importer, digest
        cols, units, extra = _force_columns(subject, spec, rec, frec, rel, frel, bucket)
        names = [c for c in cols if c != "time"]
        _check_force(subject, frel, cols, units, names, float(extra.get("rate_hz", 1.0)), bucket)
        cols["time"] = cols["time"] + spec.force_time_offset_s
        if cols["time"].size:
            spans[f"force ({frel})"] = (float(cols["time"][0]), float(cols["time"][-1]))
        meta = common | _source(frel, fdigest, fimp) | {
            "stream": "force", "rate_hz": extra.pop("rate_hz"),
            "units": {"time": "s"} | units,
            "channel_map": {n: subject.force[n] for n in names if n in subject.force},
            "time_offset_s": spec.force_time_offset_s,
            "scale": {n: subject.force_scale[n] for n in names if n in subject.force_scale},
            "offset": {n: subject.force_offset[n] for n in names if n in subject.force_offset},
        } | extra
        planned.append(_Planned(f"{base}/force.parquet", cols, meta))

    if not planned:
        raise SitstandError(
            f"{rel}: recording {spec.name!r} (role {spec.role!r}) yields no stream: "
            + ("its file has no markers" if rec.markers is None else "its markers are not read for this role")
            + (", no EMG is mapped in [emg]" if not subject.emg else "")
            + (", no force in [force]" if not (subject.force or subject.force_platforms) else "")
            + "; remove it from subject.toml or map its channels")
    if len(spans) > 1:
        note = coverage_warning(f"{rel}: recording {spec.name!r}", spans)
        if note:
            warn(bucket, note)
    cycles: list[Any] = []
    cycles_meta: dict[str, Any] = {}
    if spec.cycles_file is not None:
        cycles, cycles_meta = _cycle_events(subject, spec, rec, hashes, bucket)
    if spec.role != "empty_chair":
        planned += _extras(rec, base, common | _source(rel, digest, importer), cycles, cycles_meta)
    if spec.reference_angles is not None:
        planned.append(_reference_angles(subject, spec, hashes, common, base, bucket, rec))
    return planned



def _reference_angles(subject: Subject, spec: RecordingSpec, hashes: dict[str, str], common: dict[str, Any],
                      base: str, bucket: list[str], trial: Recording) -> _Planned:
    """The trial's reference joint angles (an OpenSim IK ``.mot``), every column as written (deg
    or rad, as the file's ``inDegrees``), stored apart from the streams for the report; with a
    ``reference_model``, also the knee of the model's markers at the IK pose (:func:`_model_knee`)."""
    from .session import REFERENCE_COORDINATES

    rel = subject.relative(spec.reference_angles)  # type: ignore[arg-type]
    rec, importer = _read(None, spec.reference_angles, {},  # type: ignore[arg-type]
                          f"reference angles (subject.toml recording {spec.name!r})")
    for note in rec.warnings:
        warn(bucket, note)
    a = rec.analogs
    known = [lab for lab in (a.labels if a is not None else []) if lab in REFERENCE_COORDINATES]
    if a is None or not known:
        raise SitstandError(f"{rel}: reference_angles of recording {spec.name!r}: expected an OpenSim coordinates "
                            f"file (IK .mot) with columns such as {', '.join(REFERENCE_COORDINATES[:4])}")
    units = dict(zip(a.labels, a.units))
    if any(units[lab] not in ("deg", "rad") for lab in known):
        raise SitstandError(f"{rel}: reference_angles of recording {spec.name!r}: the header has no inDegrees=yes/no "
                            f"(cannot tell degrees from radians)")
    cols = {"time": a.time_s} | {lab: a.data[:, j] for j, lab in enumerate(a.labels)}
    extra: dict[str, Any] = {}
    if spec.reference_model is not None:
        from ..signals.reference import MODEL_KNEE_COLUMN

        found = _model_knee(subject, spec, trial, cols, units, hashes, bucket)
        if found is not None:
            cols[MODEL_KNEE_COLUMN], extra = found
            units = units | {MODEL_KNEE_COLUMN: "rad"}
    return _Planned(f"{base}/reference_angles.parquet", cols, common | _source(rel, hashes[rel], importer) | {
        "stream": "reference_angles", "rate_hz": a.rate_hz, "units": {"time": "s"} | units} | extra)


def _model_knee(subject: Subject, spec: RecordingSpec, trial: Recording, cols: dict[str, np.ndarray],
                units: dict[str, str], hashes: dict[str, str],
                bucket: list[str]) -> tuple[np.ndarray, dict[str, Any]] | None:
    """θ2 (rad, both sides' mean) of the reference model's markers at the IK pose
    (signals/reference.py ``model_knee_theta``): the subject's landmark map names the hip, knee and
    ankle markers, the trial's markers give the forward axis (found as the kinematics find it).
    A model that cannot serve (unreadable, not the IK's coordinates, none of the map's hip, knee
    and ankle markers, no markers in the trial) is a warning naming it, and the knee is compared
    with ``knee_angle`` (None): the reference is an optional comparison, not the chain's input."""
    from ..signals.kinematics import find_forward, landmark_positions
    from ..signals.osim_model import read_osim
    from ..signals.reference import model_knee_theta

    mrel = subject.relative(spec.reference_model)  # type: ignore[arg-type]
    where = f"{mrel}: reference_model of recording {spec.name!r}"
    m = trial.markers
    fallback = "; the knee is compared with knee_angle instead"
    if m is None:
        warn(bucket, f"{where}: the recording has no markers (the knee is compared through the model's markers in "
                     f"the recording's sagittal plane){fallback}")
        return None
    try:
        lm, used = landmark_positions(m.positions_m, list(m.labels), subject.markers or None)
        forward, _ = find_forward(lm, m.positions_m, list(m.labels))
        theta = model_knee_theta(read_osim(spec.reference_model), cols, units, used, forward)  # type: ignore[arg-type]
    except SitstandError as exc:
        warn(bucket, f"{where}: {exc}{fallback}")
        return None
    sides = [s for s in ("R", "L") if s in theta]
    return theta["both"], {"reference_model": {"file": mrel, "sha256": hashes[mrel], "sides": sides,
                                               "forward_lab": [float(x) for x in forward]}}



def _cycle_events(subject: Subject, spec: RecordingSpec, rec: Recording, hashes: dict[str, str],
                  bucket: list[str]) -> tuple[list[Any], dict[str, Any]]:
    """The recording's cycles from its ``cycles_file`` as ``cycle_start`` / ``cycle_end`` events
    (:mod:`sitstand_cli.io.cycles`); a cycle outside the recording's time span is a warning."""
    from .cycles import cycle_events

    crel = subject.relative(spec.cycles_file)  # type: ignore[arg-type]
    events, notes = cycle_events(spec.cycles_file, crel)  # type: ignore[arg-type]
    for note in notes:
        warn(bucket, note)
    stream = rec.analogs if rec.analogs is not None else rec.markers
    if stream is not None and stream.time_s.size:
        t0, t1 = float(stream.time_s[0]), float(stream.time_s[-1])
        outside = [e for e in events if not t0 <= e.time_s <= t1]
        if len(outside) == len(events):
            raise SitstandError(f"{crel}: no cycle time lies within the recording {spec.name!r} "
                                f"({t0:.3f}–{t1:.3f} s): is it the cycles file of another recording, or in ms?")
        if outside:
            warn(bucket, f"{crel}: {len(outside)} cycle time(s) outside the recording {spec.name!r} "
                         f"({t0:.3f}–{t1:.3f} s), first {outside[0].time_s:.3f} s: those cycles cannot be analysed")
    return events, {"cycles_file": {"path": crel, "sha256": hashes[crel]}, "cycles": len(events) // 2}


def _check_force(subject: Subject, frel: str, cols: dict[str, np.ndarray], units: dict[str, str],
                 names: list[str], rate_hz: float, bucket: list[str]) -> None:
    """Infinite or absurd forces (|F| > 20 body weights, on the channels in N) are errors naming
    the file, channel and first sample (on the file's own clock); missing samples a warning each."""
    mass = subject.body_mass_kg if subject.body_mass_kg is not None else PLAUSIBLE_RANGES["body_mass_kg"][1]
    limit = force_limit_n(mass)
    what = f"{MAX_FORCE_BODY_WEIGHTS:g} × the body weight of {mass:g} kg ({limit:.6g} N)"
    for n in names:
        label = f"{subject.force[n]!r} ({n})" if n in subject.force else n
        in_newtons = units.get(n) == "N"
        notes = check_channels(frel, "force", [label], cols[n][:, None], cols["time"], rate_hz,
                               limit=np.array([limit if in_newtons else np.inf]), limit_what=[what])
        if n not in FORCE_CHANNELS:  # a platform's lab-frame force and CoP (NaN CoP while unloaded)
            continue
        for note in notes:
            warn(bucket, note + " (gaps up to max_gap_s are interpolated by filter; longer ones drop the "
                                "repetitions whose window they touch)")


def _pick_force(stream: Stream | None, path: str, mapping: Mapping[str, str]) -> tuple[np.ndarray, list[str], list[str]]:
    """Like :func:`_pick`, and a label that is not in the file may be a sum of columns, ``"A + B"``."""
    if stream is None:
        raise SitstandError(f"{path}: has no analog channels, but the subject file maps force channels to it")
    single = {ours: label for ours, label in mapping.items() if label in stream.labels or "+" not in label}
    data, names, units = _pick(stream, path, single, "force") if single else (np.empty((stream.time_s.size, 0)), [], [])
    out = {n: (data[:, j], units[j]) for j, n in enumerate(names)}
    for ours, label in mapping.items():
        if ours in single:
            continue
        terms = [t.strip() for t in label.split("+")]
        part, _, part_units = _pick(stream, path, {f"{ours} term {i + 1}": t for i, t in enumerate(terms)}, "force")
        if len(set(part_units)) > 1:
            raise SitstandError(f"{path}: force channel {ours} = {label!r} adds columns in different units "
                                f"({', '.join(part_units)})")
        out[ours] = (part.sum(axis=1), part_units[0])
    order = [n for n in mapping if n in out]
    return np.column_stack([out[n][0] for n in order]), order, [out[n][1] for n in order]


def _force_columns(subject: Subject, spec: RecordingSpec, rec: Recording, frec: Recording, rel: str, frel: str,
                   bucket: list[str]) -> tuple[dict[str, np.ndarray], dict[str, str], dict[str, Any]]:
    """The force stream's columns (seat/foot Fx, Fz in N on the body, SPEC axes), their units and
    metadata: channels (or sums of channels) of the analog stream, and/or force platforms."""
    cols: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    extra: dict[str, Any] = {}
    if subject.force:
        data, names, chan_units = _pick_force(frec.analogs, frel, subject.force)
        assert frec.analogs is not None
        for j, n in enumerate(names):
            if n in subject.force_offset or n in subject.force_scale:
                data[:, j] = (data[:, j] - subject.force_offset.get(n, 0.0)) * subject.force_scale.get(n, 1.0)
                chan_units[j] = "N"
            elif spec.role not in ("empty_chair", "mvc", "static") and (
                    note := unscaled_force_note(frel, repr(subject.force[n]), n, chan_units[j], data[:, j],
                                                getattr(subject, "body_mass_kg", None))):
                warn(bucket, note)  # issue 20: volts or no unit, far below the body weight (an empty chair is near 0)
            elif chan_units[j] and chan_units[j] != "N":
                warn(bucket, f"{frel}: force channel {subject.force[n]!r} ({n}) is in {chan_units[j]!r}, not N; "
                              f"give [force.scale] in subject.toml to convert it")
        cols["time"] = frec.analogs.time_s
        extra["rate_hz"] = frec.analogs.rate_hz
        cols |= {n: data[:, j] for j, n in enumerate(names)}
        units |= dict(zip(names, chan_units))
    if subject.force_platforms:
        from .platforms import forward_axis, forward_from_markers, site_force

        if subject.force_forward is not None:
            forward, method = forward_axis(subject.force_forward), f"given ({subject.force_forward})"
        elif spec.role == "empty_chair" and rec.markers is None:
            forward, method = forward_axis("+x"), "lab +x (empty chair without markers)"
            warn(bucket, f"{frel}: seat_Fx of the empty-chair recording {spec.name!r} takes lab +x as forward "
                          f"(no markers; give [force] forward in subject.toml)")
        else:
            forward, method = forward_from_markers(rec.markers, subject.markers, rel)
        plates_used: dict[str, list[int]] = {}
        for site, numbers in subject.force_platforms.items():
            where = f"{frel}: subject.toml [force] {site} = \"platform:{'+'.join(map(str, numbers))}\""
            f = site_force(frec.platforms, numbers, forward, where, frec.metadata.get("platform_errors"))
            if "time" in cols and cols["time"].shape != f["time_s"].shape:
                raise SitstandError(f"{where}: the platforms have {f['time_s'].size} samples but the force "
                                    f"channels {cols['time'].size}")
            cols.setdefault("time", f["time_s"])
            extra.setdefault("rate_hz", float(f["rate_hz"]))
            for comp in ("Fx", "Fz"):
                name = f"{site}_{comp}"
                cols[name] = (f[comp] - subject.force_offset.get(name, 0.0)) * subject.force_scale.get(name, 1.0)
                units[name] = "N"
            low, high = np.nanpercentile(cols[f"{site}_Fz"], [1, 99]) if cols[f"{site}_Fz"].size else (0.0, 0.0)
            if -low > max(high, 50.0):  # loaded, and pushing the body down: the plate's polarity is inverted
                warn(bucket, f"{where}: {site}_Fz is mostly negative (1st percentile {low:.0f} N, 99th {high:.0f} N), "
                              f"but the force on the body points up; if the plate's polarity is inverted give "
                              f"[force.scale] {site}_Fz = -1.0 (and {site}_Fx = -1.0)")
            for a, axis in enumerate("xyz"):
                cols[f"{site}_lab_F{axis}"] = f["force_lab"][:, a]
                units[f"{site}_lab_F{axis}"] = "N"
            for a, axis in enumerate("xyz"):
                cols[f"{site}_lab_CoP{axis}"] = f["cop_lab"][:, a]
                units[f"{site}_lab_CoP{axis}"] = "m"
            plates_used[site] = list(numbers)
        extra |= {"platforms": plates_used, "forward_lab": np.round(forward, 12).tolist(), "forward_method": method,
                  "platform_info": {str(p.number): {"type": p.type, "channels": p.channels,
                                                    "corners_m": np.asarray(p.corners_m).tolist()}
                                    for p in frec.platforms
                                    if any(p.number in v for v in plates_used.values())}}
    return cols, units, extra


def _extras(rec: Recording, base: str, common: dict[str, Any], more_events: list[Any] | None = None,
            events_meta: dict[str, Any] | None = None) -> list[_Planned]:
    """The file's model outputs and events, apart from the three streams (docs/dataset_layout.md);
    ``more_events``: events from elsewhere (a cycle-times file), stored with the file's own."""
    planned: list[_Planned] = []
    mo = rec.model_outputs
    if mo is not None:
        cols: dict[str, np.ndarray] = {"time": mo.time_s}
        for k, label in enumerate(mo.labels):
            for a, axis in enumerate("xyz"):
                cols[f"{label}_{axis}"] = mo.values[:, k, a]
        planned.append(_Planned(f"{base}/model_outputs.parquet", cols, common | {
            "stream": "model_outputs", "rate_hz": mo.rate_hz, "outputs": list(mo.labels),
            "kinds": dict(zip(mo.labels, mo.kinds)),
            "units": {"time": "s"} | {c: mo.units.get(mo.kinds[mo.labels.index(c.rsplit("_", 1)[0])], "")
                                      for c in cols if c != "time"}}))
    events = list(rec.events) + list(more_events or [])
    if events:
        planned.append(_Planned(f"{base}/events.parquet", {
            "label": np.array([e.label for e in events], dtype=object),
            "time_s": np.array([e.time_s for e in events], dtype=np.float64),
            "context": np.array([e.context for e in events], dtype=object),
            "description": np.array([e.description for e in events], dtype=object),
        }, common | {"stream": "events", "units": {"time_s": "s"}} | (events_meta or {})))
    return planned


def plan_subject(subject: Subject, hashes: dict[str, str], importer: str | None,
                 bucket: list[str]) -> tuple[list[_Planned], Any]:
    """Read and check every recording of a subject; return the tables to write and the EMG
    channels' map to the model's muscles (None without EMG). Nothing is written."""
    for note in subject.warnings:
        warn(bucket, note)
    model_map = resolve_model_map(list(subject.emg), subject.emg_model_map) if subject.emg else None
    if model_map is not None:
        for note in model_map.notes:
            warn(bucket, f"{subject.path}: {note}")
        if model_map.free:
            warn(bucket, f"{subject.path}: [emg] feeds {13 - len(model_map.free)} of the model's 13 muscles; "
                         f"without EMG (free in invdyn's QP): {', '.join(model_map.free)}")
    planned: list[_Planned] = []
    for spec in subject.recordings:
        planned += _plan_recording(subject, spec, hashes, importer, bucket)
    return planned, model_map


def plan_file(path: Path, rel: str, digest: str, importer: str | None, options: Mapping[str, Any],
              bucket: list[str]) -> list[_Planned]:
    """Read and check one bare file (recording named after the file's stem): markers and analog
    channels under their source labels, plus its events and model outputs. Nothing is written."""
    name = utf8_name(path.stem)  # as steps.ingest.ingest_file names it
    rec, imp = _read(importer, path, options, "file")
    for note in rec.warnings:
        warn(bucket, note)
    common = {"recording": name, "sitstand_version": __version__, "step": STEP} | _source(rel, digest, imp)
    planned: list[_Planned] = []
    if rec.markers is not None:
        cols, labels = _marker_columns(rec)
        planned.append(_Planned(f"recordings/{name}/markers.parquet", cols, common | {
            "stream": "markers", "rate_hz": rec.markers.rate_hz, "markers": labels,
            "units": {"time": "s"} | {c: "m" for c in cols if c != "time"}}))
    if rec.analogs is not None:
        a = rec.analogs
        for j, label in enumerate(a.labels):
            if not np.isfinite(a.data[:, j]).any():
                raise SitstandError(f"{rel}: channel {label!r} is all NaN: expected samples")
        for note in check_channels(rel, "analog", [repr(x) for x in a.labels], a.data, a.time_s, a.rate_hz):
            warn(bucket, note)
        volts = [j for j, u in enumerate(a.units) if u.strip().lower() in VOLT_UNITS]
        if volts:
            sub = Stream(a.rate_hz, a.time_s, a.data[:, volts], [a.labels[j] for j in volts], [a.units[j] for j in volts])
            _clip_warnings(rel, sub, sub.labels, bucket)
        cols = {"time": a.time_s} | {label: a.data[:, j] for j, label in enumerate(a.labels)}
        planned.append(_Planned(f"recordings/{name}/analogs.parquet", cols, common | {
            "stream": "analogs", "rate_hz": a.rate_hz,
            "units": {"time": "s"} | dict(zip(a.labels, a.units))}))
    if not planned:
        raise SitstandError(f"{path}: the file holds neither markers nor analog channels")
    return planned + _extras(rec, f"recordings/{name}", common)
