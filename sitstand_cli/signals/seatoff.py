"""Seat-off without a seat sensor: from the foot force, the hip's rise or the recording's events
(issue 14; ``segment-phases --seat-off-source``). See docs/filtering_and_phases.md §5.

Sources, in the order ``auto`` tries them:

* ``seat`` — the seat vertical force (:func:`sitstand_cli.signals.phases.find_seat_offs`, SPEC §4);
* ``foot`` without markers — the end of the feet's steep loading (:func:`seat_offs_from_foot_rate`,
  issue 20): the seat's unloading is the feet's loading, so the seat-off is where the foot
  force's rate falls through half its peak; it needs neither the standing load nor the feet
  reaching it (measured −8 … +18 ms from the seat plate's on the Eurobench chair);
* ``foot`` with markers — the momentum balance (:func:`seat_offs_from_foot`): while seated the
  feet carry part of the weight, standing they carry all of it. With ``W`` the standing level
  of the foot force, ``W − F_foot`` is the load on the seat (quasi-static); a seated period is
  a stretch where it exceeds half the seated load for ≥ ``min_loaded_s``, and its seat-off is
  the first time after it that the foot force reaches ``W``. The vertical acceleration of the
  rise makes the feet reach ``W`` a little before the seat unloads (measured −18 … −41 ms on the
  Eurobench chair, −45 … −52 ms on the synthetic subject); with markers the centre of mass's
  vertical acceleration adds the inertial term of the momentum balance, which removes that bias;
* ``kinematics`` — the hip's rise (:func:`seat_offs_from_hip`): the hip joint centre's vertical
  velocity rising through ``hip_velocity_m_s`` (0.1 m/s) at the end of a seated period (hip
  height in the lowest quarter of its range for ≥ ``min_loaded_s``);
* ``events`` — the recording's own events (e.g. C3D events) whose label matches
  ``event_pattern`` (:func:`seat_offs_from_events`).

All functions return absolute times (s), sorted, NaN-free.
"""

from __future__ import annotations

import re
from typing import Iterable, Mapping, Sequence

import numpy as np

from sitstand_cli.constants import GRAVITY_M_S2
from sitstand_cli.errors import SitstandError
from sitstand_cli.signals.filters import filter_force, find_nan_runs

__all__ = [
    "SEAT_OFF_SOURCES",
    "DEFAULT_EVENT_PATTERN",
    "standing_level",
    "seat_offs_from_foot",
    "seat_offs_from_foot_rate",
    "seat_offs_from_hip",
    "seat_offs_from_events",
    "normalise_events",
    "choose_source",
]

#: Accepted values of ``--seat-off-source``; ``auto`` = the first available of the others, in order.
SEAT_OFF_SOURCES: tuple[str, ...] = ("auto", "seat", "foot", "kinematics", "events")

#: Event labels taken as seat-offs (case-insensitive, a trailing number allowed: "Seat off 3",
#: "SeatOff", "Standing4", "Lift-off").
DEFAULT_EVENT_PATTERN = r"^\s*(seat[\s_-]*off|lift[\s_-]*off|stand(ing)?|sit[\s_-]*to[\s_-]*stand|rise)[\s_-]*\d*\s*$"


def _clean(name: str, time_s: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(time_s, float)
    v = np.asarray(x, float)
    if t.ndim != 1 or v.shape != t.shape:
        raise SitstandError(f"{name}: expected 1-D samples on the time base, got shapes {v.shape} and {t.shape}")
    if t.size < 3 or np.count_nonzero(np.isfinite(v)) < 3:
        raise SitstandError(f"{name}: fewer than 3 finite samples")
    if not np.all(np.diff(t) > 0):
        raise SitstandError(f"{name}: time stamps must be strictly increasing")
    return t, v


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) sample index of each run of True."""
    starts, lengths = find_nan_runs(mask)
    return [(int(s), int(s + k - 1)) for s, k in zip(starts.tolist(), lengths.tolist())]


def _up_crossing(t: np.ndarray, v: np.ndarray, level: float, i0: int) -> float:
    """First time at or after sample ``i0`` where v rises through ``level`` (linear
    interpolation); NaN when it never does."""
    seg = v[i0:]
    ok = np.isfinite(seg[:-1]) & np.isfinite(seg[1:])
    i = np.nonzero(ok & (seg[:-1] < level) & (seg[1:] >= level))[0]
    if i.size == 0:
        return float("nan")
    j = i0 + int(i[0])
    v0, v1 = v[j], v[j + 1]
    frac = (level - v0) / (v1 - v0) if v1 != v0 else 0.0
    return float(t[j] + frac * (t[j + 1] - t[j]))


def standing_level(time_s: np.ndarray, foot_fz: np.ndarray) -> float:
    """The foot vertical force while standing still: the median of the quasi-static samples
    (|dF/dt| below its median) in the upper half of the 5th–95th percentile range. Raises
    SitstandError when there are none (a recording without a standing period)."""
    t, f = _clean("foot vertical force", time_s, foot_fz)
    ok = np.isfinite(f)
    lo, hi = np.percentile(f[ok], [5.0, 95.0])
    slope = np.abs(np.gradient(np.where(ok, f, np.nanmedian(f)), t))
    quiet = ok & (slope <= np.median(slope[ok])) & (f > 0.5 * (lo + hi))
    if np.count_nonzero(quiet) < 3:
        raise SitstandError("foot vertical force (foot_Fz): no quiet standing found to give the body weight on the feet")
    return float(np.median(f[quiet]))


def _seated_periods(t: np.ndarray, seated: np.ndarray, min_loaded_s: float, min_gap_s: float) -> list[tuple[int, int]]:
    """Runs of ``seated`` lasting ≥ ``min_loaded_s``, after merging runs separated by gaps
    shorter than ``min_gap_s`` (interior gaps only)."""
    seated = seated.copy()
    n = seated.size
    for s, e in _runs(~seated):
        if s > 0 and e < n - 1 and t[e + 1] - t[s - 1] < min_gap_s:
            seated[s:e + 1] = True
    return [(s, e) for s, e in _runs(seated) if t[e] - t[s] >= min_loaded_s]


def seat_offs_from_foot(
    time_s: np.ndarray, foot_fz: np.ndarray, *, weight: float | None = None, com_acc_z_m_s2: np.ndarray | None = None,
    moving_mass_share: float = 1.0, min_loaded_s: float = 0.5, min_unloaded_s: float = 0.2, min_seat_share: float = 0.15,
) -> tuple[np.ndarray, float]:
    """Seat-offs (absolute, s) from the vertical foot force, and the standing level used.

    ``weight`` is the foot force when all the weight rests still on the feet (same unit as
    ``foot_fz``; default :func:`standing_level`, which also absorbs an untared plate). The
    estimated seat load is ``weight − foot_fz`` (quasi-static) — plus, where the body's
    centre-of-mass vertical acceleration ``com_acc_z_m_s2`` (on ``time_s``; from the markers) is
    given and finite, the inertial term ``(weight / g) · moving_mass_share · a_z`` (the vertical
    momentum balance of the body above the feet, ``moving_mass_share`` its share of the body
    mass), which removes the early bias of the quasi-static estimate. Seated = the load exceeds
    half of its 99th percentile for ≥ ``min_loaded_s`` (s; dips shorter than ``min_unloaded_s``
    merged), and it must reach ``min_seat_share`` of ``weight`` (else no seat-off: the seat
    never carried load). The seat-off of a seated period is the first time after its end that
    the load falls through 0 (quasi-static: the foot force rises through ``weight``).
    """
    t, f = _clean("foot vertical force (foot_Fz)", time_s, foot_fz)
    w = standing_level(t, f) if weight is None else float(weight)
    load = w - f
    if com_acc_z_m_s2 is not None:
        a = np.asarray(com_acc_z_m_s2, float)
        if a.shape != t.shape:
            raise SitstandError(f"centre-of-mass acceleration: {a.shape[0]} samples for {t.size} foot force samples")
        load = load + np.where(np.isfinite(a), (w / GRAVITY_M_S2) * moving_mass_share * a, 0.0)
    top = float(np.nanpercentile(load, 99.0))
    if not top > min_seat_share * abs(w):
        return np.array([], float), w
    seated = np.where(np.isfinite(load), load > 0.5 * top, False)
    offs = []
    for s, e in _seated_periods(t, seated, min_loaded_s, min_unloaded_s):
        if e >= t.size - 1:
            continue  # ends seated
        x = _up_crossing(t, -load, 0.0, e)
        if np.isfinite(x):
            offs.append(x)
    return np.unique(np.array(offs, float)), w


def seat_offs_from_foot_rate(
    time_s: np.ndarray, foot_fz: np.ndarray, *, rate_share: float = 0.5, peak_s: float = 0.5, search_s: float = 1.0,
    rate_cutoff_hz: float | None = 8.0, deficit_share: float = 0.25,
    min_loaded_s: float = 0.5, min_unloaded_s: float = 0.2, min_seat_share: float = 0.15,
) -> tuple[np.ndarray, float]:
    """Seat-offs (absolute, s) from the rate of the vertical foot force, and the standing level
    used to find the seated periods (issue 20; docs/filtering_and_phases.md §5).

    The body's vertical momentum balance is ``F_seat + F_foot = W + M·a``: while the seat
    unloads, the feet take over its load (``dF_foot/dt = −dF_seat/dt + M·da/dt``), so the foot
    force rises fast; once the seat is empty only the body's acceleration changes it
    (``M·da/dt``, small and slow in a slow rise). The seat-off is the end of that steep loading:
    after the time the feet have taken half of the seat's quasi-static load (the end of the
    seated period below), the first time the rate falls through ``rate_share`` (0.5) of the
    largest rate so far — counted from the start of the run of rising force (rate > 0) that
    holds that time, at most ``peak_s`` (0.5 s) before it, so the peak of the loading is in, a
    foot shuffle before the rise is not, nor a second push after seat-off (a larger peak
    later) — linearly interpolated, at most ``search_s`` (1 s) after it. A fall where the seat
    would still carry more than ``deficit_share`` (a quarter) of its seated load by the
    quasi-static balance (``W − F_foot``) and after which the feet take that much more within
    ``search_s`` is a pause in the loading (a lean, then the lift), not a seat-off: the search
    goes on from where the rate stops falling. (At seat-off the feet carry ``W + M·a``; after
    it, only the body's acceleration changes their force.) The rate is the central difference
    of the force, low-passed at ``rate_cutoff_hz`` (8 Hz, zero-phase Butterworth; None: not;
    skipped when the recording is too slow for it): a seat's unloading lasts 0.25–1 s, its rate
    pulse is below ~4 Hz, and differentiation multiplies the noise by 2πf.

    This needs neither the standing load nor the feet reaching it: the level only finds the
    seated periods (as :func:`seat_offs_from_foot`: the quasi-static seat load ``W − F_foot``
    above half its 99th percentile for ≥ ``min_loaded_s``, dips shorter than ``min_unloaded_s``
    merged, at least ``min_seat_share`` of ``W``), where an error in W moves nothing but that
    half-load time (tested: W 15 % low to 30 % high changes no seat-off). Unit-free (any scale, any plate offset). ``foot_fz`` should be
    low-pass filtered as the filter step does (20 Hz). Missing samples (NaN): a seated period
    that ends in a gap, or whose loading has one before the fall, gives no seat-off.
    """
    t, f = _clean("foot vertical force (foot_Fz)", time_s, foot_fz)
    if not 0.0 < rate_share < 1.0:
        raise SitstandError(f"invalid value {rate_share!r} for rate_share: expected a number between 0 and 1")
    if not 0.0 <= deficit_share <= 1.0:
        raise SitstandError(f"invalid value {deficit_share!r} for deficit_share: expected a number from 0 to 1")
    w = standing_level(t, f)
    load = w - f
    top = float(np.nanpercentile(load, 99.0))
    if not top > min_seat_share * abs(w):
        return np.array([], float), w
    seated = np.where(np.isfinite(load), load > 0.5 * top, False)
    rate = np.gradient(f, t)
    fs = 1.0 / float(np.median(np.diff(t)))
    if rate_cutoff_hz is not None and rate_cutoff_hz < 0.4 * fs:  # (a slower recording is smooth enough)
        rate = filter_force(rate, fs, rate_cutoff_hz)
    offs = []
    for s, e in _seated_periods(t, seated, min_loaded_s, min_unloaded_s):
        if e >= t.size - 1 or not np.isfinite(f[e + 1]):
            continue  # ends seated, or in a gap (not an unloading)
        i0 = max(s, int(np.searchsorted(t, t[e] - peak_s)))
        still = np.nonzero(~(rate[i0:e + 1] > 0))[0]  # the loading: the run of rising force up to e
        if still.size:
            i0 += int(still[-1]) + 1
        x = _end_of_loading(t, f, rate, i0, e, rate_share, search_s, w, deficit_share * top)
        if np.isfinite(x):
            offs.append(x)
    return np.unique(np.array(offs, float)), w


def _end_of_loading(t: np.ndarray, f: np.ndarray, rate: np.ndarray, i0: int, e: int, share: float, search_s: float,
                    w: float, margin: float, max_pauses: int = 5) -> float:
    """The first time after sample ``e`` that ``rate`` falls through ``share`` of its running
    peak (from ``i0``), linearly interpolated; NaN when there is none within ``search_s`` or the
    loading has a gap. A fall is a pause in the loading, not its end, when the foot force there
    is more than ``margin`` below the standing level ``w`` *and* rises again by more than
    ``margin`` within ``search_s`` (a second loading: the seat still carried that much); the
    search then starts again where the rate stops falling, at most ``max_pauses`` times. (Both
    conditions: a standing level estimated too high alone never makes a pause.)"""
    for _ in range(max_pauses + 1):
        i1 = min(t.size, int(np.searchsorted(t, t[max(e, i0)] + search_s, side="right")))
        finite = np.isfinite(rate[i0:i1])
        top_so_far = np.maximum.accumulate(np.where(finite, rate[i0:i1], -np.inf))
        falling = np.nonzero((np.arange(i0, i1) > e) & finite & (top_so_far > 0)
                             & (rate[i0:i1] < share * top_so_far))[0]
        if falling.size == 0 or not finite[max(e - i0, 0):falling[0] + 1].all():
            return float("nan")  # no fall, or a gap in the loading: the seat-off is not known
        j = i0 + int(falling[0])
        level = share * top_so_far[j - i0]
        r0, r1 = rate[j - 1], rate[j]
        frac = (r0 - level) / (r0 - r1) if np.isfinite(r0) and r0 > level else 1.0
        x = float(t[j - 1] + frac * (t[j] - t[j - 1]))
        fx = f[j - 1] + frac * (f[j] - f[j - 1])
        later = f[j:min(t.size, int(np.searchsorted(t, x + search_s, side="right")))]
        if not (fx < w - margin and np.nanmax(later, initial=fx) > fx + margin):
            return x
        turn = np.nonzero(np.diff(rate[j:i1]) > 0)[0]  # a pause: go on where the rate stops falling
        if turn.size == 0:
            return x
        i0 = e = j + int(turn[0])
    return float("nan")


def seat_offs_from_hip(
    time_s: np.ndarray, hip_z_m: np.ndarray, hip_vz_m_s: np.ndarray | None = None, *, hip_velocity_m_s: float = 0.1,
    min_loaded_s: float = 0.5, min_unloaded_s: float = 0.2, min_rise_m: float = 0.1, search_s: float = 1.0,
) -> np.ndarray:
    """Seat-offs (absolute, s) from the hip's rise.

    Seated = the hip height in the lowest quarter of its 1st–99th percentile range for
    ≥ ``min_loaded_s`` (s). The seat-off of a seated period is the first time, within the last
    ``search_s`` (s) of it, that the hip's vertical velocity (``hip_vz_m_s``, m/s; central
    differences of the height when None) rises through ``hip_velocity_m_s`` (m/s). A range below
    ``min_rise_m`` (m) means the subject never stood up: no seat-off."""
    t, z = _clean("hip height", time_s, hip_z_m)
    lo, hi = np.nanpercentile(z, [1.0, 99.0])
    if hi - lo < min_rise_m:
        return np.array([], float)
    seated = np.where(np.isfinite(z), z < lo + 0.25 * (hi - lo), False)
    vz = np.gradient(z, t) if hip_vz_m_s is None else np.asarray(hip_vz_m_s, float)
    offs = []
    for s, e in _seated_periods(t, seated, min_loaded_s, min_unloaded_s):
        if e >= t.size - 1:
            continue
        i0 = max(s, int(np.searchsorted(t, t[e] - search_s)))
        x = _up_crossing(t[:e + 2], vz[:e + 2], hip_velocity_m_s, i0)
        if np.isfinite(x):
            offs.append(x)
    return np.unique(np.array(offs, float))


def normalise_events(raw: object) -> list[tuple[str, float]]:
    """Events as (label, time_s) pairs from the shapes an importer or the dataset may hold:
    a list of mappings with a label (``label``/``name``) and a time (``time_s``/``time``), a
    list of (label, time) pairs, or a mapping label → time or list of times. Items without a
    finite time are skipped."""
    out: list[tuple[str, float]] = []
    if raw is None:
        return out
    if isinstance(raw, Mapping):
        if any(k in raw for k in ("label", "labels", "time_s", "times_s", "times")):
            labels = raw.get("labels", raw.get("label"))
            times = raw.get("times_s", raw.get("time_s", raw.get("times")))
            if isinstance(labels, (list, tuple)) and isinstance(times, (list, tuple)):
                return normalise_events(list(zip(labels, times)))
        items: Iterable = []
        for k, v in raw.items():
            vals = v if isinstance(v, (list, tuple, np.ndarray)) else [v]
            items = [*items, *((k, x) for x in vals)]
        raw = list(items)
    for item in raw:  # type: ignore[union-attr]
        if isinstance(item, Mapping):
            label = item.get("label", item.get("name", ""))
            ctx = item.get("context", "")
            if ctx and str(ctx).strip().lower() not in ("", "general"):
                label = f"{ctx} {label}" if label else ctx
            time = item.get("time_s", item.get("time"))
        elif isinstance(item, (list, tuple)) and len(item) >= 2:
            label, time = item[0], item[1]
        else:
            continue
        try:
            tv = float(time)
        except (TypeError, ValueError):
            continue
        if np.isfinite(tv):
            out.append((str(label), tv))
    return out


def seat_offs_from_events(events: Sequence[tuple[str, float]], pattern: str = DEFAULT_EVENT_PATTERN) -> np.ndarray:
    """Times (absolute, s) of the events whose label matches ``pattern`` (a regular
    expression, case-insensitive; a side prefix "Left"/"Right"/"General" is ignored)."""
    try:
        rx = re.compile(pattern, re.IGNORECASE)
    except re.error as exc:
        raise SitstandError(f"invalid value {pattern!r} for seat_off_event_pattern: not a regular expression ({exc})") from None
    side = re.compile(r"^\s*(left|right|general)\s+", re.IGNORECASE)
    times = [t for label, t in events if rx.search(side.sub("", label))]
    return np.unique(np.array(times, float))


def choose_source(requested: str, available: Mapping[str, bool]) -> str:
    """The source to use: ``requested`` if available, or for ``auto`` the first available of
    seat, foot, kinematics, events; SitstandError naming what is missing otherwise."""
    if requested not in SEAT_OFF_SOURCES:
        raise SitstandError(f"invalid value {requested!r} for seat_off_source (--seat-off-source): "
                            f"expected one of {', '.join(SEAT_OFF_SOURCES)}")
    needs = {"seat": "a seat vertical force (seat_Fz)", "foot": "a foot vertical force (foot_Fz)",
             "kinematics": "markers (the hip)",
             "events": "seat-off events in the recording (labels matching seat_off_event_pattern)"}
    if requested == "auto":
        for s in SEAT_OFF_SOURCES[1:]:
            if available.get(s):
                return s
        raise SitstandError("no seat-off source: the recording has no seat force (seat_Fz), no foot force (foot_Fz), "
                            "no markers and no seat-off events (labels matching seat_off_event_pattern; a recording's "
                            "cycle events are not seat-offs)")
    if not available.get(requested):
        raise SitstandError(f"--seat-off-source {requested} needs {needs[requested]}, which the recording does not have")
    return requested
