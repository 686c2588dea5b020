"""Repetitions that are not cut around a seat-off: cycles from a recording's events or the whole
file (issue 20, trial-based and EMG-only protocols; ``segment-phases --cycles``). See
docs/filtering_and_phases.md §7.

* :func:`parse_cycles` reads the ``cycles`` value: ``auto``, ``seat`` (the seat-off windows of
  :mod:`sitstand_cli.signals.phases`), ``whole`` (the file is one repetition) or
  ``events:START,END``;
* :func:`pair_events` turns the events into cycles: each START with the next END of the same
  trial (where START == END, consecutive occurrences);
* :func:`cycle_table` finds, inside each cycle, the seat-off and the phase starts where it can
  and marks them absent (NaN, with a note) where it cannot — a clip that starts already rising
  has no seat-off in it and is still a repetition;
* :func:`resample_cycles` time-normalises every stream onto a grid: grid point ``τ`` of a grid of
  duration ``D`` is the cycle's time ``t0 + τ · (t1 − t0) / D``.

Event labels are matched exactly, ignoring case and surrounding spaces, a side/context prefix
(``Left``, ``Right``, ``General``) and a trailing trial number (``Seating4`` matches
``Seating``). Where both a START and an END carry a trial number they must be the same number.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from sitstand_cli.errors import SitstandError
from sitstand_cli.signals.phases import PHASE_COLUMNS, _crossing_time, _window_signal, resample_window

__all__ = [
    "CYCLE_MODES",
    "CYCLE_EVENTS",
    "CycleSpec",
    "parse_cycles",
    "label_matches",
    "pair_events",
    "cycle_table",
    "resample_cycles",
]

#: The values of ``cycles`` (``events`` is written ``events:START,END``).
CYCLE_MODES: tuple[str, ...] = ("auto", "seat", "whole", "events")
#: The events ``auto`` looks for (written by ingest from a cycle-times file).
CYCLE_EVENTS: tuple[str, str] = ("cycle_start", "cycle_end")
#: A cycle that leaves the streams' common span by at most this share of its duration at either
#: end (an event a sample beyond a stream recorded at a lower rate) is clipped to it, with a
#: note; further, it is dropped.
EDGE_SHARE: float = 0.05

_CONTEXT = re.compile(r"^\s*(left|right|general)\s+", re.IGNORECASE)
_NUMBER = re.compile(r"^(.*?)[\s_-]*(\d+)$")


@dataclass(frozen=True)
class CycleSpec:
    """A parsed ``cycles`` value: ``mode`` one of :data:`CYCLE_MODES`; ``start``/``end`` the
    event labels for ``events``."""

    mode: str
    start: str | None = None
    end: str | None = None

    def __str__(self) -> str:
        return f"events:{self.start},{self.end}" if self.mode == "events" else self.mode


def parse_cycles(value: object, where: str = "cycles (--cycles)") -> CycleSpec:
    """``auto`` | ``seat`` | ``whole`` | ``events:START,END`` (START == END allowed), any case for
    the keywords; SitstandError naming ``where`` otherwise."""
    expected = "expected 'auto', 'seat', 'whole' or 'events:START,END' (two event labels)"
    if not isinstance(value, str) or not value.strip():
        raise SitstandError(f"invalid value {value!r} for {where}: {expected}")
    text = value.strip()
    head, sep, rest = text.partition(":")
    key = head.strip().lower()
    if not sep:
        if key in ("auto", "seat", "whole"):
            return CycleSpec(key)
        raise SitstandError(f"invalid value {value!r} for {where}: {expected}")
    if key != "events":
        raise SitstandError(f"invalid value {value!r} for {where}: {expected}")
    labels = [p.strip() for p in rest.split(",")]
    if len(labels) != 2 or not all(labels):
        raise SitstandError(f"invalid value {value!r} for {where}: 'events:' needs two event labels separated by "
                            "a comma, e.g. 'events:Seating,Standing' (the same label twice for touchdown to touchdown)")
    return CycleSpec("events", labels[0], labels[1])


def _parts(label: str) -> tuple[str, str, int | None]:
    """(label without context, the same without its trailing number, the number or None), folded."""
    bare = " ".join(_CONTEXT.sub("", str(label)).split()).casefold()
    m = _NUMBER.match(bare)
    if m and m.group(1):
        return bare, m.group(1), int(m.group(2))
    return bare, bare, None


def label_matches(label: str, wanted: str) -> tuple[bool, int | None]:
    """Whether an event ``label`` is the event ``wanted`` (rules in the module docstring), and
    its trial number (None when it has none or ``wanted`` names one itself)."""
    full = " ".join(str(label).split()).casefold()
    want = " ".join(str(wanted).split()).casefold()
    bare, base, number = _parts(label)
    if want in (full, bare):
        return True, None
    if base == want:
        return True, number
    return False, None


def pair_events(events: Sequence[tuple[str, float]], start: str, end: str) -> tuple[list[tuple[float, float]], list[str]]:
    """Cycles (t_start, t_end), absolute s, in time order, and one note per event left unpaired.

    START != END: each START opens a cycle closed by the next END (of the same trial number,
    where both carry one); an END with no open START (the previous trial's, or a next trial's
    while seated again) and a START followed by another START before any END are not cycles.
    START == END: each occurrence closes the cycle the previous one opened."""
    marks = []
    for label, t in events:
        is_start, n_start = label_matches(label, start)
        is_end, n_end = label_matches(label, end)
        if is_start or is_end:
            marks.append((float(t), is_end and not is_start, n_start if is_start else n_end, str(label)))
    # ties: an END before a START at the same instant (one cycle closing as the next opens)
    marks.sort(key=lambda m: (m[0], not m[1]))
    cycles: list[tuple[float, float]] = []
    notes: list[str] = []
    if label_matches(start, end)[0] and label_matches(end, start)[0]:
        times = [m[0] for m in marks]
        for a, b in zip(times[:-1], times[1:]):
            if b > a:
                cycles.append((a, b))
        if len(times) == 1:
            notes.append(f"only one {start!r} event (at {times[0]:.3f} s): a cycle needs two")
        return cycles, notes
    open_: tuple[float, bool, int | None, str] | None = None
    for m in marks:
        t, is_end, number, label = m
        if not is_end:
            if open_ is not None:
                notes.append(f"{open_[3]!r} at {open_[0]:.3f} s has no {end!r} before the next {start!r}: not a cycle")
            open_ = m
            continue
        if open_ is None:
            notes.append(f"{label!r} at {t:.3f} s follows no {start!r}: not a cycle end (another trial's?)")
            continue
        if open_[2] is not None and number is not None and number != open_[2]:
            notes.append(f"{label!r} at {t:.3f} s is not of trial {open_[2]} (opened by {open_[3]!r}): not its end")
            continue
        if t > open_[0]:
            cycles.append((open_[0], t))
        open_ = None
    if open_ is not None:
        notes.append(f"{open_[3]!r} at {open_[0]:.3f} s has no {end!r} after it: not a cycle")
    return cycles, notes


# ----------------------------------------------------------------------------- inside a cycle


def _knee_maximum(t: np.ndarray, kx: np.ndarray, t_from: float, t_to: float) -> tuple[float, str]:
    m = (t >= t_from) & (t <= t_to)
    tk, kk = t[m], kx[m]
    if tk.size < 3 or np.any(~np.isfinite(kk)):
        return np.nan, "marker gap (NaN) in the knee position"
    j = int(np.argmax(kk))
    if j == 0 or j == kk.size - 1:
        where = "at its start (already moving back)" if j == 0 else "at its end (still moving forward)"
        return np.nan, f"the knee's forward position has no maximum inside the cycle: largest {where}"
    y0, y1, y2 = kk[j - 1], kk[j], kk[j + 1]
    den = y0 - 2.0 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float(tk[j] + np.clip(frac, -0.5, 0.5) * 0.5 * (tk[j + 1] - tk[j - 1])), ""


def _crossing(t: np.ndarray, v: np.ndarray, t_lo: float, t_hi: float, level: float, rising: bool,
              last: bool) -> float:
    tw, vw = _window_signal(t, v, t_lo, t_hi)
    ok = np.isfinite(vw[:-1]) & np.isfinite(vw[1:])
    cross = (vw[:-1] < level) & (vw[1:] >= level) if rising else (vw[:-1] > level) & (vw[1:] <= level)
    i = np.nonzero(ok & cross)[0]
    if i.size == 0:
        return np.nan
    tc = _crossing_time(tw, vw, i, level)
    tc = tc[(tc >= t_lo) & (tc <= t_hi)]
    return float(tc[-1] if last else tc[0]) if tc.size else np.nan


def cycle_table(
    recording: str,
    bounds_s: np.ndarray,
    *,
    span_s: tuple[float, float],
    seat_offs_s: np.ndarray | None = None,
    no_seat_off: str = "",
    kin_time_s: np.ndarray | None = None,
    shoulder_vx_m_s: np.ndarray | None = None,
    shoulder_vz_m_s: np.ndarray | None = None,
    knee_x_m: np.ndarray | None = None,
    p1_m_s: float = 0.2,
    p4_m_s: float = 0.0,
    gap_streams: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> pd.DataFrame:
    """One row per cycle ``bounds_s`` (R, 2) (absolute s): ``repetition`` (1-based),
    ``window_start_s`` (= the cycle start), ``cycle_end_s``, ``seat_off_s`` (absolute; the first of
    ``seat_offs_s`` inside the cycle, else NaN), ``phase1_s`` … ``phase4_s`` (s from the cycle
    start, real time; NaN where not found), ``dropped``, ``reason`` (why dropped) and ``notes``
    (what is absent and why).

    Inside a cycle [t0, t1]: phase 2 = seat-off; phase 1 = the last upward crossing of the
    shoulder's forward velocity through p1 between t0 and seat-off; phase 3 = the knee's
    forward-position maximum between seat-off (t0 where absent) and t1; phase 4 = the first
    downward crossing of the shoulder's vertical velocity through p4 between phase 3 and t1. A
    cycle is dropped only when it leaves the recording's ``span_s`` (the span every stream
    covers) or one of ``gap_streams`` has a NaN inside it. ``no_seat_off`` says why there are
    no seat-offs at all (``seat_offs_s`` None). A cycle that leaves the span by at most
    :data:`EDGE_SHARE` of its duration is clipped to it (noted); ``window_start_s`` and
    ``cycle_end_s`` are then the clipped bounds, which :func:`resample_cycles` must use."""
    b = np.asarray(bounds_s, float).reshape(-1, 2)
    offs = np.sort(np.asarray([] if seat_offs_s is None else seat_offs_s, float).ravel())
    start, end = span_s
    has_kin = kin_time_s is not None
    rows = []
    for r, (t0, t1) in enumerate(b.tolist(), start=1):
        row = {"repetition": r, "seat_off_s": np.nan, "window_start_s": t0, "cycle_end_s": t1,
               **{c: np.nan for c in PHASE_COLUMNS}, "dropped": False, "reason": "", "notes": ""}
        notes: list[str] = []
        tol = 1e-6 * max(1.0, abs(end))
        edge = EDGE_SHARE * (t1 - t0)
        if t1 > t0 and (start - edge <= t0 < start - tol or end + tol < t1 <= end + edge):
            # an event a sample beyond a stream (a force file at a lower rate): clipped, said
            c0, c1 = max(t0, start), min(t1, end)
            notes.append(f"cycle {t0:.3f}–{t1:.3f} s clipped to the streams' common span ({c0:.3f}–{c1:.3f} s)")
            t0, t1 = c0, c1
            row.update(window_start_s=t0, cycle_end_s=t1)
        if t0 < start - tol or t1 > end + tol or not t1 > t0:
            row.update(dropped=True, reason=f"cycle {t0:.3f}–{t1:.3f} s leaves the recording ({start:.3f}–{end:.3f} s)")
            rows.append(row)
            continue
        for name, (ts, v) in (gap_streams or {}).items():
            ts = np.asarray(ts, float)
            bad = np.isnan(np.asarray(v, float).reshape(ts.size, -1)).any(axis=1) & (ts >= t0) & (ts <= t1)
            if bad.any():
                row.update(dropped=True, reason=f"{name} gap (NaN) in the cycle at {ts[np.argmax(bad)]:.3f} s, "
                                                "longer than the filter fills (max_gap_s)")
                break
        inside = offs[(offs >= t0) & (offs <= t1)]
        so = float(inside[0]) if inside.size else np.nan
        if np.isfinite(so):
            row["seat_off_s"] = so
            row["phase2_s"] = so - t0
        else:
            notes.append("no seat-off inside the cycle (" + (no_seat_off or "it starts already rising?") + ")")
        if not has_kin:
            notes.append("no marker data: phases 1, 3 and 4 missing")
        else:
            t = np.asarray(kin_time_s, float)
            if np.isfinite(so):
                t1p = _crossing(t, np.asarray(shoulder_vx_m_s, float), t0, so, p1_m_s, rising=True, last=True)
                if np.isfinite(t1p):
                    row["phase1_s"] = t1p - t0
                else:
                    notes.append(f"phase 1: the shoulder's forward velocity does not rise through p1 = {p1_m_s} m/s "
                                 "between the cycle start and seat-off")
            else:
                notes.append("phase 1 missing (before the seat-off, which is not in the cycle)")
            t3, why = _knee_maximum(t, np.asarray(knee_x_m, float), so if np.isfinite(so) else t0, t1)
            if np.isfinite(t3):
                row["phase3_s"] = t3 - t0
                t4 = _crossing(t, np.asarray(shoulder_vz_m_s, float), t3, t1, p4_m_s, rising=False, last=False)
                if np.isfinite(t4):
                    row["phase4_s"] = t4 - t0
                else:
                    notes.append(f"phase 4: the shoulder's vertical velocity does not fall to p4 = {p4_m_s} m/s "
                                 "between phase 3 and the cycle end")
            else:
                notes.append(f"phase 3: {why}; phase 4 missing")
        row["notes"] = "; ".join(notes)
        rows.append(row)
    return pd.DataFrame(rows, columns=["repetition", "seat_off_s", "window_start_s", "cycle_end_s", *PHASE_COLUMNS,
                                       "dropped", "reason", "notes"])


def resample_cycles(time_s: np.ndarray, values: np.ndarray, bounds_s: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """(R, G, ...) values of a stream at the cycle times ``t0 + fraction · (t1 − t0)`` of each
    cycle ``bounds_s`` (R, 2), ``fraction`` (G,) in [0, 1]; linear interpolation in time, NaN
    outside the stream (:func:`sitstand_cli.signals.phases.resample_window`)."""
    b = np.asarray(bounds_s, float).reshape(-1, 2)
    f = np.asarray(fraction, float)
    v = np.asarray(values, float)
    if b.shape[0] == 0:
        return np.zeros((0, f.size) + v.shape[1:])
    return np.stack([resample_window(time_s, v, t0, f * (t1 - t0)) for t0, t1 in b.tolist()])
