"""The ``segment-phases`` step: kinematics, seat-offs, phase starts and the per-repetition
windows (fine grid and synergy grid) of every sit-to-stand recording, into ``phases/``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..constants import FORCE_CHANNELS, LANDMARKS, MUSCLES
from ..errors import SitstandError, warn
from ..io.lock import locked
from ..parallel import map_in_order
from ..signals.cycles import CYCLE_EVENTS, CycleSpec
from ..params import check_params, check_value, param
from ..signals.anatomical import ANATOMICAL_ZERO_MODES
from ..signals.seatoff import DEFAULT_EVENT_PATTERN, SEAT_OFF_SOURCES
from ._common import StepResult, StepSpec, _marker_array, _override, _stream_path, emg_muscles
from ._runner import DatasetFiles, StepRun, files_of
from ..subject_view import DEFAULT_SEX


# -- segment-phases ------------------------------------------------------------------------

@dataclass(frozen=True)
class PhaseParams:
    """Every parameter of segment-phases (SPEC §4); units in the names.

    ``tare`` is "auto" (the unloaded seat level estimated from the recording), "none",
    "empty-chair" (the mean seat force of the subject's ``role = "empty_chair"`` recordings), or
    a number (the unloaded level in the seat force's unit). ``synergy_points`` is the size of the
    coarse window grid used for synergies; the fine grid has ``fine_rate_hz``.
    """

    p1_m_s: float = field(default=0.2, metadata=param(
        range=(0.0, 5.0), above=True, unit="m/s", cli="--p1",
        help="phase 1 starts when the shoulder's forward velocity exceeds this; a shoulder moves < 5 m/s"))
    p2_n: float = field(default=5.0, metadata=param(
        range=(0.0, 10_000.0), above=True, unit="N", cli="--p2",
        help="seat-off: the seat force falls below the unloaded level + this; 10 kN is 10 body weights"))
    p4_m_s: float = field(default=0.0, metadata=param(
        range=(-5.0, 5.0), unit="m/s", cli="--p4", help="phase 4: the shoulder's vertical velocity falls through this"))
    window_before_s: float = field(default=1.0, metadata=param(
        range=(0.0, 60.0), above=True, unit="s", cli="--window-before-s",
        help="window start before seat-off; 60 s holds any rise (a recording's length is checked per recording)"))
    window_after_s: float = field(default=1.0, metadata=param(
        range=(0.0, 60.0), above=True, unit="s", cli="--window-after-s", help="window end after seat-off"))
    min_loaded_s: float = field(default=0.5, metadata=param(
        range=(0.0, 60.0), unit="s", cli="--min-loaded-s", help="least time the seat carries load before a seat-off counts"))
    min_load_n: float = field(default=20.0, metadata=param(
        range=(0.0, 10_000.0), unit="N", cli="--min-load-n", help="least seat load that counts as sitting"))
    tare: str | float = field(default="auto", metadata=param(
        choices=("auto", "none", "empty-chair"), range=(-100_000.0, 100_000.0), unit="N", cli="--tare",
        help="unloaded seat level: from the recording, none, the empty_chair recordings, or this value"))
    fine_rate_hz: float = field(default=1000.0, metadata=param(
        range=(10.0, 10_000.0), unit="Hz", cli="--fine-rate-hz",
        help="rate of the fine window grid (invdyn, simulate); 10 kHz: a 120 s window stays 1.2 M points"))
    synergy_points: int = field(default=200, metadata=param(
        range=(2, 10_000), cli="--synergy-points",
        help="points of the synergy window grid: 2 at least (a grid of 1 point has no time axis)"))
    angles: str = field(default="auto", metadata=param(
        choices=("auto", "chain-fit", "segment"), cli="--angles",
        help="joint angles: the chain fit while the ankle stays put, per-segment angles where it moves; or either "
             "(docs/filtering_and_phases.md §2.2)"))
    angle_lowpass_hz: float | None = field(default=5.0, metadata=param(
        range=(0.1, 50_000.0), unit="Hz", cli="--angle-lowpass-hz", none="Savitzky–Golay on the angles",
        help="second low-pass of the angles for θ̇, θ̈; below the markers' Nyquist frequency"))
    chain_lengths: str = field(default="auto", metadata=param(
        choices=("auto", "median", "posture"), cli="--chain-lengths",
        help="segment lengths of the chain fit: 'median' (constant), 'posture' (following the joint angles: skin "
             "markers that slide as joints flex), 'auto' ('posture' where the posture explains ≥ 8 mm of a segment's "
             "length change, else 'median'); docs/filtering_and_phases.md §2.1"))
    # issue 14: seat-off without a seat sensor (sitstand_cli/signals/seatoff.py) and the anatomical zero
    # (sitstand_cli/signals/anatomical.py); docs/filtering_and_phases.md §5, §6
    seat_off_source: str = field(default="auto", metadata=param(
        choices=SEAT_OFF_SOURCES, cli="--seat-off-source",
        help="seat-off from: 'seat' (seat force), 'foot' (foot force: the end of its steep loading, or with markers the "
             "momentum balance), 'kinematics' (the hip's rise), 'events' (the recording's own seat-off events), or "
             "'auto' (the first of these available)"))
    seat_off_event_pattern: str = field(default=DEFAULT_EVENT_PATTERN, metadata=param(
        max_len=1000, help="event labels taken as seat-offs (a regular expression, case-insensitive)"))
    hip_velocity_m_s: float = field(default=0.1, metadata=param(
        range=(0.0, 5.0), unit="m/s", help="seat-off from kinematics: the hip's vertical velocity rises through this"))
    anatomical_zero: str = field(default="auto", metadata=param(
        choices=ANATOMICAL_ZERO_MODES, cli="--anatomical-zero",
        help="reference posture of the joint angles: static trial, else quiet standing; or as named"))
    anatomical_zero_min_deg: float = field(default=15.0, metadata=param(
        range=(0.0, 180.0), unit="deg",
        help="a joint is re-zeroed only when upright standing is further than this from the model's"))
    #: How the recordings are cut into repetitions (issue 20; docs/filtering_and_phases.md §7):
    #: 'seat' (±window around each seat-off), 'whole' (the whole file is one repetition),
    #: 'events:START,END' (each START event with the next END of the same trial; START == END:
    #: consecutive occurrences), or 'auto': per recording its subject.toml ``cycles`` key, else
    #: 'seat' where a seat-off source exists, else the events cycle_start/cycle_end, else 'whole'
    #: for an EMG-only recording. A value other than 'auto' overrides the subject file.
    cycles: str = field(default="auto", metadata=param(
        max_len=1000, cli="--cycles", pattern=r"\s*(auto|seat|whole|events\s*:[^,]*[^,\s][^,]*,[^,]*[^,\s][^,]*)\s*",
        pattern_text="'auto', 'seat', 'whole' or 'events:START,END' (two event labels)",
        examples=("auto", "Seat", "whole", "events:Seating,Standing", "events:touchdown,touchdown"),
        help="repetitions: 'seat' (±window around each seat-off), 'whole' (each file one repetition), 'events:START,END' "
             "(each START event to the next END of the same trial) or 'auto' (the recording's cycles key in subject.toml, "
             "else seat, else the cycle_start/cycle_end events, else whole for EMG-only files); "
             "docs/filtering_and_phases.md §7"))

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
            check_value(PhaseParams, "window_before_s", both, "segment-phases", source, key="window_s", cli="--window-s")
            values |= {"window_before_s": float(both), "window_after_s": float(both)}
        if isinstance(values.get("tare"), str):  # the modes in any case ("None", " Auto")
            values["tare"] = values["tare"].strip().lower()
        return _override(self, values, source, "segment-phases")

    def check(self) -> None:
        """Every value within its declaration (:func:`sitstand_cli.params.check_params`)."""
        check_params(self, "segment-phases")

    def grids(self) -> dict[str, np.ndarray]:
        length = self.window_before_s + self.window_after_s
        if not length > 0:
            raise SitstandError(f"window_before_s + window_after_s must be positive, got {length}")
        n_fine = int(round(length * self.fine_rate_hz)) + 1
        return {"fine": np.round(np.linspace(0.0, length, n_fine), 12),
                "synergy": np.linspace(0.0, length, int(self.synergy_points))}


KIN_BLOCKS = ("theta", "dtheta", "ddtheta", "q", "dq")


def _read_markers(files: Any, name: str) -> tuple[np.ndarray, np.ndarray, list[str], dict[str, Any]]:
    cols, meta = files.read_arrays(_stream_path(name, "markers", "filtered"))
    labels = meta["markers"]
    return cols["time"], _marker_array(cols, labels), labels, meta



@locked()
def run_segment_phases(dataset: Path, params: PhaseParams | None = None, *, force: bool = False) -> StepResult:
    """Seat-offs, phase starts and per-repetition windows of every sit-to-stand recording; a
    recording that cannot be segmented is left out with a warning (an error when all are)."""
    return SPECS[0].run_with(_segment_phases, dataset, params, force=force)


def _roles(manifest: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """The sit-to-stand (and bare) recordings, the static recordings with markers, and the
    empty-chair recordings with force."""
    all_recs = manifest.get("recordings", {})
    recordings = {n: r for n, r in all_recs.items() if r.get("role") in ("sts", "bare")}
    static = {n: r for n, r in all_recs.items() if r.get("role") == "static" and "markers" in r.get("streams", [])}
    empty = [n for n, r in all_recs.items() if r.get("role") == "empty_chair" and "force" in r.get("streams", [])]
    return recordings, static, empty


def _select(run: StepRun) -> list[str]:
    """The files segment-phases reads: the sit-to-stand recordings' filtered streams and events,
    the empty-chair recordings' force, the static recordings' markers."""
    recordings, static, empty = _roles(run.manifest)
    inputs = [_stream_path(n, s, "filtered") for n, r in recordings.items() for s in r.get("streams", [])
              if s in ("emg", "markers", "force")] + [_stream_path(n, "force", "filtered") for n in empty] \
        + [_stream_path(n, "markers", "filtered") for n in static]
    return inputs + [rel for n in recordings for rel in _event_files(DatasetFiles(run.dataset), n)]


def _segment_phases(run: StepRun, params: PhaseParams) -> StepResult:
    dataset, manifest, files = run.dataset, run.manifest, run
    recordings, static, empty = _roles(manifest)
    if run.is_current():
        return run.up_to_date()
    bucket = run.warnings
    landmark_map = run.subject.landmark_map
    muscles = emg_muscles(manifest)
    grids = params.grids()
    tare: Any = params.tare
    if tare == "empty-chair":
        if not empty:
            raise SitstandError(f"{dataset}: --tare empty-chair needs a recording with role = \"empty_chair\" in subject.toml")
        levels = [np.nanmean(files.read_arrays(_stream_path(n, "force", "filtered"))[0]["seat_Fz"]) for n in empty]
        tare = float(np.mean(levels))
    failed: dict[str, str] = {}
    # kinematics first (every recording once): the anatomical zero pools their quiet standing
    kins: dict[str, Any] = {}
    with_markers = [(name, rec) for name, rec in {**recordings, **static}.items() if "markers" in rec.get("streams", [])]

    def kinematics(item: tuple[str, dict[str, Any]]) -> tuple[Any, list[str], str | None]:
        name, rec = item
        notes: list[str] = []
        try:
            return _kinematics(files, name, rec, params, landmark_map, notes), notes, None
        except SitstandError as exc:
            kind = "static recording" if name in static else "recording"
            warn(notes, f"segment-phases: {kind} {name!r} left out: {exc}")
            return None, notes, str(exc)

    # the recordings on the compute threads (issue 25; parallel.map_in_order: the loop's
    # numbers, results and warnings, in its order)
    for (name, _), (kin, notes, error) in zip(with_markers, map_in_order(kinematics, with_markers)):
        bucket.extend(notes)
        if error is None:
            kins[name] = kin
        elif name not in static:
            failed[name] = error
    zero = _anatomical_zero(kins, static, params)
    for msg in zero.warnings if kins else ():  # no markers anywhere (EMG only): no angles to re-zero
        warn(bucket, msg)
    tables, windows, lengths, tares, sources = [], {g: [] for g in grids}, {}, {}, {}
    sex = run.subject.sex
    plans: dict[str, _CyclePlan] = {}  # recordings cut into cycles (not around seat-offs): issue 20
    cycle_modes: dict[str, str] = {}
    for name, rec in recordings.items():
        if name in failed:
            continue
        spec, auto = _cycle_choice(files, name, rec, params, kins.get(name))
        if spec.mode != "seat":
            try:
                plans[name] = _plan_cycles(files, name, rec, params, tare, kins.get(name), zero.offsets_rad, bucket,
                                           muscles, spec, sex)
            except SitstandError as exc:
                failed[name] = _without_name(name, str(exc))
                warn(bucket, f"segment-phases: recording {name!r} left out: {failed[name]}")
            continue
        try:
            part = _segment_one(files, name, rec, params, tare, grids, kins.get(name), zero.offsets_rad, bucket,
                                muscles, sex=sex)
            if auto and part[0].repetitions["dropped"].astype(bool).all() and _has_cycle_events(files, name, rec):
                raise SitstandError(f"every repetition around a seat-off dropped ({len(part[0].repetitions)})")
        except SitstandError as exc:
            why = _without_name(name, str(exc))
            if auto and _has_cycle_events(files, name, rec):
                try:
                    plans[name] = _plan_cycles(files, name, rec, params, tare, kins.get(name), zero.offsets_rad,
                                               bucket, muscles, _DEFAULT_CYCLE_SPEC, sex)
                    warn(bucket, f"{name}: not cut around seat-offs ({why}): cut by its events "
                                 f"{' and '.join(CYCLE_EVENTS)} instead (--cycles auto)")
                    continue
                except SitstandError as exc2:
                    why = f"{why}; by its cycle events: {_without_name(name, str(exc2))}"
            failed[name] = why + _seat_unit_hint(files, name, rec, str(exc)) + _CYCLES_HINT
            warn(bucket, f"segment-phases: recording {name!r} left out: {failed[name]}")
            continue
        cycle_modes[name] = "seat"
        seg, fchans, length, source = part
        if length is not None:
            lengths[name] = length
        if np.isfinite(seg.tare_level):
            tares[name] = float(seg.tare_level)
        sources[name] = source
        seg.repetitions["tare_level"] = seg.tare_level
        seg.repetitions["seat_off_source"] = source["source"]
        _seat_cycle_columns(seg.repetitions, params)
        tables.append(seg.repetitions)
        for g in grids:
            w = dict(seg.windows[g])
            if "force" in w and "seat_Fz" in fchans and np.isfinite(seg.tare_level):
                # the seat vertical force as the chain sees it: above the unloaded level
                k = fchans.index("seat_Fz")
                w["force"] = w["force"].copy()
                w["force"][..., k] -= seg.tare_level
            windows[g].append((name, seg.repetitions, w, fchans))
    extra = {"seat_off_source": sources, "anatomical_zero": zero.as_dict()}
    if plans:
        grids = _add_cycles(plans, params, grids, bool(tables), tables, windows, lengths, tares, sources, cycle_modes,
                            bucket)
    if not tables:
        message = f"{dataset}: no recording could be segmented: " + "; ".join(f"{n}: {m}" for n, m in failed.items())
        if kins:  # the whole recordings' angles are still a result (walking, a clip without a rise)
            written = _write_kinematics(run, kins, zero.offsets_rad, run.meta(**extra))
            run.commit_outputs()  # the angles, without recording the step (it failed)
            message += "; the whole recordings' kinematics were written: " + ", ".join(written)
        raise SitstandError(message)
    result = _finish_phases(run, params, grids, tables, windows, lengths,
                            tares, failed, muscles, extra=extra | {"cycles": cycle_modes,
                                                                   "window_duration_s": float(grids["fine"][-1])},
                            kins=kins, offsets=zero.offsets_rad)
    return result


KINEMATICS_FILE = "phases/{name}/kinematics.parquet"


def kinematics_columns(kin: Any, offsets_rad: np.ndarray) -> dict[str, np.ndarray]:
    """The whole recording's sagittal kinematics as columns: ``time``, ``theta_k``, ``dtheta_k``,
    ``ddtheta_k``, ``q_k``, ``dq_k`` (k = 1..4; θ and q after the anatomical zero
    ``offsets_rad``, as in the windows) and ``<landmark>_x, _z`` (m)."""
    from ..signals.anatomical import apply_offsets

    theta, q = apply_offsets(kin.theta, kin.q, offsets_rad)
    blocks = {"theta": theta, "dtheta": kin.dtheta, "ddtheta": kin.ddtheta, "q": q, "dq": kin.dq}
    cols = {"time": np.asarray(kin.time_s, float)}
    for b in KIN_BLOCKS:
        cols |= {f"{b}_{k + 1}": blocks[b][:, k] for k in range(4)}
    for j, lm in enumerate(LANDMARKS):
        cols |= {f"{lm}_x": kin.points[:, j, 0], f"{lm}_z": kin.points[:, j, 1]}
    return cols


def _write_kinematics(stage: Any, kins: dict[str, Any], offsets_rad: np.ndarray, meta: dict[str, Any]) -> list[str]:
    out = []
    for name, kin in kins.items():
        rel = KINEMATICS_FILE.format(name=name)
        stage.table(rel, kinematics_columns(kin, offsets_rad),
                    meta | {"recording": name, "angles": kin.angles, "chain_lengths": kin.chain_lengths,
                            "forward_lab": [float(v) for v in kin.forward], "forward_method": kin.forward_method,
                            "labels_used": kin.labels_used, "units": _KINEMATICS_UNITS})
        out.append(rel)
    return out


_KINEMATICS_UNITS = {"time": "s", "theta_*": "rad", "dtheta_*": "rad/s", "ddtheta_*": "rad/s^2", "q_*": "rad",
                     "dq_*": "rad/s", "<landmark>_x/_z": "m"}


def _kinematics(files: Any, name: str, rec: dict[str, Any], params: PhaseParams, landmark_map: Any,
                bucket: list[str]) -> Any:
    from ..signals.kinematics import sagittal_kinematics

    t_m, pos, labels, _ = _read_markers(files, name)
    try:
        kin = sagittal_kinematics(t_m, pos, labels, landmark_map=landmark_map, angles=params.angles,
                                  angle_lowpass_hz=params.angle_lowpass_hz, chain_lengths=params.chain_lengths)
    except SitstandError as exc:
        raise SitstandError(f"markers of {rec.get('source', name)}: {_without_name(name, str(exc))}") from None
    bucket.extend(f"{name}: {w}" for w in kin.warnings)
    return kin


def _anatomical_zero(kins: dict[str, Any], static: dict[str, Any], params: PhaseParams) -> Any:
    """The subject's anatomical zero from the static trials or the quiet standing (anatomical.py)."""
    from ..signals.anatomical import anatomical_zero, quiet_standing

    def quiet(name: str) -> tuple[str, np.ndarray]:
        k = kins[name]
        return name, k.theta[quiet_standing(k.time_s, k.points, k.points_velocity, k.theta)]

    return anatomical_zero([quiet(n) for n in static if n in kins], [quiet(n) for n in kins if n not in static],
                           params.anatomical_zero, params.anatomical_zero_min_deg)


def _event_files(files: Any, name: str) -> list[str]:
    return [rel for rel in (f"recordings/{name}/events.json", f"recordings/{name}/events.parquet") if files.has(rel)]


def _recording_events(files: Any, name: str, rec: dict[str, Any]) -> list[tuple[str, float]]:
    """The recording's own events (label, time s), wherever ingest stored them: the manifest's
    recording entry (``events``), or ``recordings/<name>/events.json`` / ``events.parquet``."""
    import json

    from ..signals.seatoff import normalise_events

    files = files_of(files)
    found = normalise_events(rec.get("events"))
    for rel in _event_files(files, name):
        path = files.path(rel)
        try:
            if rel.endswith(".json"):
                raw = json.loads(path.read_text(encoding="utf-8"))
                raw = raw.get("events", raw) if isinstance(raw, dict) else raw
            else:
                cols, _ = files.read_arrays(rel)  # ingest's: label, time_s, context, description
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
    from ..model import skeleton as sk
    from ..model.segments import segment_params

    seg = segment_params(f"de_leva_{sex}", body_mass_kg=1.0, lengths_m=kin.segment_length_m)
    a = sk.com_accelerations(theta, kin.dtheta, kin.ddtheta, seg)[..., 1] @ seg.mass_kg / seg.mass_kg.sum()
    return np.interp(time_s, kin.time_s, a, left=np.nan, right=np.nan), float(seg.mass_kg.sum())


def _seat_unit_hint(files: Any, name: str, rec: dict[str, Any], message: str) -> str:
    """Issue 20: where the seat threshold p2 (N) found no seat-off and the seat force was not
    ingested in newtons (no [force.scale]), the words that say so; "" otherwise."""
    if "never falls below p2" not in message or "force" not in rec.get("streams", []):
        return ""
    try:
        cols, meta = files.read_arrays(_stream_path(name, "force", "filtered"))
    except (OSError, ValueError, SitstandError):
        return ""
    unit = str((meta.get("units") or {}).get("seat_Fz", "N")).strip()
    if unit == "N":
        return ""
    said = f"in {unit!r}" if unit else "without a unit"
    feet = " or --seat-off-source foot (unit-free)" if "foot_Fz" in cols else ""
    return (f" — the seat force seat_Fz was ingested {said}, not N: give [force.scale] seat_Fz = <newtons per unit> "
            f"in subject.toml (p2 and min_load_n are newtons){feet}")


def _without_name(name: str, message: str) -> str:
    """The message without a leading "<name>: " (the caller names the recording once)."""
    prefix = f"{name}: "
    return message[len(prefix):] if message.startswith(prefix) else message


def _segment_one(files: Any, name: str, rec: dict[str, Any], params: PhaseParams, tare: Any,
                 grids: dict[str, np.ndarray], kin: Any, offsets: np.ndarray,
                 bucket: list[str], muscles: list[str], sex: str = DEFAULT_SEX) -> tuple[Any, list[str], Any, dict[str, Any]]:
    """Seat-offs, phases and windows of one recording (kinematics ``kin`` already computed, or
    None without markers; ``offsets`` the anatomical zero, rad, subtracted from θ)."""
    from ..signals import seatoff
    from ..signals.anatomical import apply_offsets
    from ..signals.phases import segment_recording

    length = None
    streams_present = rec.get("streams", [])
    fcols: dict[str, np.ndarray] = {}
    if "force" in streams_present:
        fcols, _ = files.read_arrays(_stream_path(name, "force", "filtered"))
    has = lambda c: c in fcols and bool(np.isfinite(fcols[c]).any())  # noqa: E731
    events = _recording_events(files, name, rec)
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
        length = {"median_m": kin.segment_length_m.tolist(), "chain_lengths": kin.chain_lengths, "angles": kin.angles}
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
        ecols, _ = files.read_arrays(_stream_path(name, "emg", "filtered"))
        streams["emg"] = (ecols["time"], np.column_stack([ecols[m] if m in ecols else np.full(ecols["time"].shape, np.nan) for m in muscles]))
    fchans = [c for c in FORCE_CHANNELS if c in fcols]
    if fchans:
        streams["force"] = (fcols["time"], np.column_stack([fcols[c] for c in fchans]))
    seat_off = None
    if source == "foot":
        if kin is None:  # issue 20: the end of the feet's steep loading (signals/seatoff.py)
            seat_off, level = seatoff.seat_offs_from_foot_rate(fcols["time"], fcols["foot_Fz"],
                                                               min_loaded_s=params.min_loaded_s)
        else:
            acc, share = _com_acc_z(kin, theta, sex, fcols["time"])
            seat_off, level = seatoff.seat_offs_from_foot(fcols["time"], fcols["foot_Fz"], com_acc_z_m_s2=acc,
                                                          moving_mass_share=share, min_loaded_s=params.min_loaded_s)
        info["foot_standing_level_n"] = level
        info["inertial_term"] = kin is not None
        info["method"] = "force rate" if kin is None else "momentum balance"
    elif source == "kinematics":
        hip = LANDMARKS.index("hip")
        seat_off = seatoff.seat_offs_from_hip(kin.time_s, kin.points[:, hip, 1], kin.points_velocity[:, hip, 1],
                                              hip_velocity_m_s=params.hip_velocity_m_s, min_loaded_s=params.min_loaded_s)
    elif source == "events":
        seat_off = seatoff.seat_offs_from_events(events, params.seat_off_event_pattern)
        info["events"] = len(events)
    if seat_off is not None and seat_off.size == 0:
        what = {"foot": ("no seated period is followed by the feet's loading" if kin is None
                         else "the foot force never rises to the standing level after a seated period"),
                "kinematics": f"the hip never rises at ≥ {params.hip_velocity_m_s} m/s after a seated period",
                "events": f"no event label matches {params.seat_off_event_pattern!r} "
                          f"(labels: {', '.join(sorted({lab for lab, _ in events})) or 'none'})"}[source]
        raise SitstandError(f"{name}: no seat-off found from the {source}: {what}")
    if source != "seat":
        warn(bucket, f"{name}: no seat force used: seat-offs from the {source}"
                     + ({True: " (the end of the feet's steep loading, where their force rate falls to half its peak)",
                         False: " (the momentum balance with the markers' centre-of-mass acceleration)"}[kin is None]
                        if source == "foot" else ""))
    seg = segment_recording(
        name, fcols.get("time"), fcols.get("seat_Fz"), seat_off_s=seat_off, streams=streams, finite_streams=("force",),
        grids=grids, tare=tare, p1_m_s=params.p1_m_s, p2_n=params.p2_n, p4_m_s=params.p4_m_s,
        min_loaded_s=params.min_loaded_s, min_load_n=params.min_load_n,
        window_before_s=params.window_before_s, window_after_s=params.window_after_s, **kin_kwargs)
    bucket.extend(seg.warnings)
    return seg, fchans, length, info


def _finish_phases(run: StepRun, params: PhaseParams, grids: dict[str, np.ndarray], tables: list[Any],
                   windows: dict[str, list[Any]], lengths: dict[str, Any], tares: dict[str, float],
                   failed: dict[str, str], muscles: list[str], extra: dict[str, Any] | None = None,
                   kins: dict[str, Any] | None = None, offsets: np.ndarray | None = None) -> StepResult:
    dataset = run.dataset
    import pandas as pd

    from ..signals.phases import summarise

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
    summary["angles"] = {n: v["angles"] for n, v in lengths.items()}  # the angle method 'auto' chose per recording
    summary["recordings_left_out"] = failed
    summary.update(extra or {})

    meta = run.meta(**(extra or {}))
    cols = {c: reps[c].to_numpy() for c in reps.columns}
    cols["reason"] = reps["reason"].fillna("").astype(str).to_numpy()
    cols["recording"] = reps["recording"].astype(str).to_numpy()
    for c in ("notes", "cycles"):  # issue 20's cycle columns (absent only from an older caller's tables)
        if c in reps:
            cols[c] = reps[c].fillna("").astype(str).to_numpy()
    run.table("phases/repetitions.parquet", cols, meta | {"units": {c: "s" for c in reps.columns if c.endswith("_s")}})
    for g, grid in grids.items():
        wcols = _window_columns(grid, windows[g], muscles)
        if "time" in wcols:  # the share of the window (of the cycle, time-normalised) at each grid point
            wcols["cycle_fraction"] = wcols["time"] / float(grid[-1])
        run.table(f"phases/windows_{g}.parquet", wcols,
                  meta | {"grid": g, "grid_s": [float(grid[0]), float(grid[-1]), int(grid.size)], "units": _WINDOW_UNITS})
    if kins:
        _write_kinematics(run, kins, np.zeros(4) if offsets is None else offsets, meta)
    return run.commit(summary)


_WINDOW_UNITS = {"time": "s (window time)", "emg_*": "MVC", "theta_*": "rad", "dtheta_*": "rad/s",
                 "ddtheta_*": "rad/s^2", "q_*": "rad", "dq_*": "rad/s", "<landmark>_x/_z": "m", "seat_*/foot_*": "N"}


def _window_columns(grid: np.ndarray, parts: list[tuple[str, Any, dict[str, np.ndarray], list[str]]],
                    muscles: list[str] | tuple[str, ...] = MUSCLES) -> dict[str, np.ndarray]:
    """Long table: one row per (kept repetition, grid point)."""
    from ..constants import LANDMARKS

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


# -- cycles: repetitions from events or whole files (issue 20; docs/filtering_and_phases.md §7) --

_DEFAULT_CYCLE_SPEC = CycleSpec("events", *CYCLE_EVENTS)
_CYCLES_HINT = (" (a trial-based clip or a pre-cut file? --cycles whole, or --cycles events:START,END with the "
                "file's event labels, cuts it without a seat-off; docs/filtering_and_phases.md §7)")


@dataclass
class _CyclePlan:
    """One recording cut into cycles, before the grid is known: the streams to resample, the
    cycles' table (phase times in s from each cycle start, real time) and what was used."""

    spec: CycleSpec
    table: Any
    bounds: np.ndarray
    streams: dict[str, tuple[np.ndarray, np.ndarray]]
    fchans: list[str]
    length: Any
    tare_level: float
    source: dict[str, Any]


def _cycle_choice(files: Any, name: str, rec: dict[str, Any], params: PhaseParams, kin: Any) -> tuple[CycleSpec, bool]:
    """The cycles of one recording and whether ``auto`` chose them without a subject-file key:
    the CLI/config value unless 'auto', else the recording's ``cycles`` key (subject.toml, kept
    in the manifest by ingest), else 'seat' where a seat-off source exists, else the events
    cycle_start/cycle_end, else 'whole' for an EMG-only recording."""
    from ..signals.cycles import parse_cycles
    from ..signals import seatoff

    spec = parse_cycles(params.cycles)
    if spec.mode != "auto":
        return spec, False
    own = rec.get("cycles")
    if own:
        return parse_cycles(own, f"recording {name!r}: cycles (subject.toml)"), False
    streams = rec.get("streams", [])
    events = _recording_events(files, name, rec)
    force = False
    if "force" in streams:
        fcols, _ = files.read_arrays(_stream_path(name, "force", "filtered"))
        force = any(c in fcols and bool(np.isfinite(fcols[c]).any()) for c in ("seat_Fz", "foot_Fz"))
    if force or kin is not None or seatoff.seat_offs_from_events(events, params.seat_off_event_pattern).size:
        return CycleSpec("seat"), True
    if _has_cycle_events(files, name, rec, events):
        return _DEFAULT_CYCLE_SPEC, True
    if "emg" in streams and "markers" not in streams and "force" not in streams:
        return CycleSpec("whole"), True
    return CycleSpec("seat"), True  # fails there with today's message (no seat-off source)


def _has_cycle_events(files: Any, name: str, rec: dict[str, Any], events: list[tuple[str, float]] | None = None) -> bool:
    from ..signals.cycles import pair_events

    events = _recording_events(files, name, rec) if events is None else events
    return bool(pair_events(events, *CYCLE_EVENTS)[0])


def _plan_cycles(files: Any, name: str, rec: dict[str, Any], params: PhaseParams, tare: Any, kin: Any,
                 offsets: np.ndarray, bucket: list[str], muscles: list[str], spec: CycleSpec, sex: str) -> _CyclePlan:
    """The cycles of one recording (``spec`` 'whole' or 'events'), the seat-off and phases inside
    each (signals/cycles.py), and its streams (as :func:`_segment_one` reads them)."""
    from ..signals import seatoff
    from ..signals.anatomical import apply_offsets
    from ..signals.cycles import cycle_table, label_matches, pair_events

    present = rec.get("streams", [])
    streams: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    fcols: dict[str, np.ndarray] = {}
    if "force" in present:
        fcols, _ = files.read_arrays(_stream_path(name, "force", "filtered"))
    fchans = [c for c in FORCE_CHANNELS if c in fcols]
    if fchans:
        streams["force"] = (fcols["time"], np.column_stack([fcols[c] for c in fchans]))
    length, kin_kwargs, theta = None, {}, None
    if kin is not None:
        length = {"median_m": kin.segment_length_m.tolist(), "chain_lengths": kin.chain_lengths, "angles": kin.angles}
        theta, q = apply_offsets(kin.theta, kin.q, offsets)
        for block in KIN_BLOCKS:
            streams[block] = (kin.time_s, {"theta": theta, "q": q}.get(block, getattr(kin, block)))
        streams["points"] = (kin.time_s, kin.points.reshape(len(kin.time_s), -1))
        kin_kwargs = {"kin_time_s": kin.time_s, "shoulder_vx_m_s": kin.shoulder_vx_m_s,
                      "shoulder_vz_m_s": kin.shoulder_vz_m_s, "knee_x_m": kin.knee_x_m}
    if "emg" in present:
        ecols, _ = files.read_arrays(_stream_path(name, "emg", "filtered"))
        streams["emg"] = (ecols["time"], np.column_stack([ecols[m] if m in ecols else np.full(ecols["time"].shape, np.nan)
                                                          for m in muscles]))
    if not streams:
        raise SitstandError(f"{name}: no EMG, markers or force to cut into cycles")
    span = (max(float(ts[0]) for ts, _ in streams.values()), min(float(ts[-1]) for ts, _ in streams.values()))
    events = _recording_events(files, name, rec)
    if spec.mode == "whole":
        bounds = np.array([span], float)
        others = events
    else:
        cycles, notes = pair_events(events, spec.start, spec.end)  # type: ignore[arg-type]
        for note in notes:
            warn(bucket, f"{name}: cycles {spec}: {note}")
        if not cycles:
            labels = ", ".join(sorted({lab for lab, _ in events})) or "none"
            raise SitstandError(f"{name}: no cycle from the events {spec.start!r} … {spec.end!r} (labels in the "
                                f"recording: {labels}; matched ignoring case, a Left/Right/General prefix and a "
                                "trailing trial number)")
        bounds = np.array(cycles, float)
        others = [(lab, t) for lab, t in events
                  if not label_matches(lab, spec.start)[0] and not label_matches(lab, spec.end)[0]]  # type: ignore[arg-type]
    # the seat-off inside each cycle, from the source segment-phases would use (absent: NaN, noted)
    has = lambda c: c in fcols and bool(np.isfinite(fcols[c]).any())  # noqa: E731
    pattern_offs = seatoff.seat_offs_from_events(others, params.seat_off_event_pattern)
    available = {"seat": has("seat_Fz"), "foot": has("foot_Fz"), "kinematics": kin is not None,
                 "events": bool(pattern_offs.size)}
    offs, why, level, source = None, "", float("nan"), None
    try:
        source = seatoff.choose_source(params.seat_off_source, available)
        if source == "seat":
            from ..signals.phases import find_seat_contacts, tare_seat

            tared, level = tare_seat(fcols["seat_Fz"], fcols["time"], tare)
            c = find_seat_contacts(fcols["time"], tared, params.p2_n, params.min_loaded_s, params.min_load_n)
            offs = c.off_s[np.isfinite(c.off_s)]
        elif source == "foot":
            acc, share = (None, 1.0) if kin is None else _com_acc_z(kin, theta, sex, fcols["time"])
            offs = seatoff.seat_offs_from_foot(fcols["time"], fcols["foot_Fz"], com_acc_z_m_s2=acc, moving_mass_share=share,
                                               min_loaded_s=params.min_loaded_s)[0]
        elif source == "kinematics":
            hip = LANDMARKS.index("hip")
            offs = seatoff.seat_offs_from_hip(kin.time_s, kin.points[:, hip, 1], kin.points_velocity[:, hip, 1],
                                              hip_velocity_m_s=params.hip_velocity_m_s, min_loaded_s=params.min_loaded_s)
        else:
            offs = pattern_offs
    except SitstandError as exc:
        why = _without_name(name, str(exc))
    if offs is not None and offs.size == 0:
        why = f"the {source} shows none"
    table = cycle_table(name, bounds, span_s=span, seat_offs_s=offs, no_seat_off=why, p1_m_s=params.p1_m_s,
                        p4_m_s=params.p4_m_s, gap_streams={k: v for k, v in streams.items() if k == "force"},
                        **kin_kwargs)
    bounds = table[["window_start_s", "cycle_end_s"]].to_numpy(float)  # clipped to the streams where they overhang
    return _CyclePlan(spec, table, bounds, streams, fchans, length, level,
                      {"source": source or "none", "cycles": str(spec), **({"why_no_seat_off": why} if why else {})})


def _seat_cycle_columns(table: Any, params: PhaseParams) -> None:
    """The cycle columns of a repetitions table cut around seat-offs: the window is the cycle."""
    L = params.window_before_s + params.window_after_s
    table["cycle_end_s"] = table["window_start_s"] + L
    table["cycle_duration_s"] = L
    table["time_scale"] = 1.0
    table["cycles"] = "seat"
    table["notes"] = ""


def _add_cycles(plans: dict[str, _CyclePlan], params: PhaseParams, grids: dict[str, np.ndarray], with_seat: bool,
                tables: list[Any], windows: dict[str, list[Any]], lengths: dict[str, Any], tares: dict[str, float],
                sources: dict[str, Any], cycle_modes: dict[str, str], bucket: list[str]) -> dict[str, np.ndarray]:
    """Resample every planned recording's cycles onto the window grids and add them to the
    tables. The grids' duration D is the seat-off window's where any recording is cut around
    seat-offs (the same grid for all), else the median duration of the kept cycles (rounded to
    the fine grid's step); each cycle is time-normalised onto it (grid time τ ↦ cycle time
    t0 + τ · (t1 − t0) / D) and its phase times are given on it (real time / time_scale)."""
    from ..signals.cycles import resample_cycles

    if not with_seat:
        durations = np.concatenate([np.diff(p.bounds, axis=1)[~p.table["dropped"].to_numpy(bool), 0] for p in plans.values()])
        if durations.size:
            n_fine = max(int(round(float(np.median(durations)) * params.fine_rate_hz)), 1) + 1
            D = (n_fine - 1) / params.fine_rate_hz
            grids = {"fine": np.round(np.linspace(0.0, D, n_fine), 12), "synergy": np.linspace(0.0, D, int(params.synergy_points))}
    D = float(grids["fine"][-1])
    for name, plan in plans.items():
        table = plan.table.copy()
        kept = ~table["dropped"].to_numpy(bool)
        duration = table["cycle_end_s"].to_numpy(float) - table["window_start_s"].to_numpy(float)
        scale = duration / D
        table["cycle_duration_s"] = duration
        table["time_scale"] = scale
        with np.errstate(divide="ignore", invalid="ignore"):  # a dropped cycle of no length: NaN
            for col in ("phase1_s", "phase2_s", "phase3_s", "phase4_s"):
                table[col] = np.where(scale > 0, table[col].to_numpy(float) / scale, np.nan)  # → window (grid) time
        table.insert(0, "recording", name)
        table["tare_level"] = plan.tare_level
        table["seat_off_source"] = plan.source["source"]
        table["cycles"] = str(plan.spec)
        msgs = [f"repetition {r.repetition}: {r.notes}" for r in table.itertuples() if r.notes and not r.dropped]
        if msgs:
            warn(bucket, f"{name}: cycles {plan.spec}: " + "; ".join(msgs))
        gone = [f"repetition {r.repetition}: {r.reason}" for r in table.itertuples() if r.dropped]
        if gone:
            warn(bucket, f"{name}: {len(gone)} of {len(table)} cycles dropped: " + "; ".join(gone))
        tables.append(table)
        for g, grid in grids.items():
            w = {s: resample_cycles(ts, v, plan.bounds[kept], grid / D) for s, (ts, v) in plan.streams.items()}
            if "force" in w and "seat_Fz" in plan.fchans and np.isfinite(plan.tare_level):
                w["force"][..., plan.fchans.index("seat_Fz")] -= plan.tare_level
            windows[g].append((name, table, w, plan.fchans))
        if plan.length is not None:
            lengths[name] = plan.length
        if np.isfinite(plan.tare_level):
            tares[name] = float(plan.tare_level)
        sources[name] = plan.source
        cycle_modes[name] = str(plan.spec)
    return grids


SPECS = (StepSpec("segment-phases", "segment-phases", run_segment_phases, PhaseParams, "segment-phases",
                  needs=("filter",),
                  inputs=("filtered/<rec>/{emg,markers,force}.parquet", "recordings/<rec>/events.parquet"),
                  # an events.json a user put beside the recording is read too (docs/dataset_layout.md)
                  reads=("filtered/<rec>/{emg,markers,force}.parquet", "recordings/<rec>/events.{parquet,json}"),
                  select=_select,
                  outputs=("phases/repetitions.parquet", "phases/windows_fine.parquet", "phases/windows_synergy.parquet",
                           "phases/<rec>/kinematics.parquet")),)
