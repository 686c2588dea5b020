"""Sit-to-stand segmentation: seat tare, seat-off, the four phases and the analysis windows
(SPEC §4, paper §2.4, §3.1).

The chain for one recording (:func:`segment_recording`):

1. :func:`tare_seat` — subtract the unloaded-seat level from the seat vertical force, so that
   the threshold p2 = 5 N means "5 N above the empty chair";
2. :func:`find_seat_offs` — seat-off = the tared force falls below p2 at the end of a seated
   (loaded) period that lasted ≥ ``min_loaded_s`` and reached ``min_load_n``; short dips below
   p2 (< ``min_unloaded_s``) do not end a seated period, short loads do not start one, and the
   force rising (sitting down) is never a repetition;
3. :func:`find_phases` — per seat-off, in the window seat-off − 1 s … + 1 s: phase 1 = last
   upward crossing of the shoulder's forward velocity through p1 before seat-off; phase 2 =
   seat-off; phase 3 = the knee's forward-position maximum after seat-off; phase 4 = first
   downward crossing of the shoulder's vertical velocity through p4 after phase 3. Crossings
   are interpolated linearly between samples; the knee maximum by a parabola through three
   samples;
4. :func:`resample_window` — every stream, on its own time base, interpolated linearly **by
   time** onto the window grids (:data:`DEFAULT_GRIDS`).

Times in the repetitions table: ``seat_off_s`` and ``window_start_s`` are absolute (recording
time, s); ``phase1_s`` … ``phase4_s`` are window time (s from the window start; seat-off is at
``window_before_s`` = 1.0 s).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import pandas as pd

from sitstand_cli.errors import SitstandError, SitstandWarning, check_option
from sitstand_cli.signals.filters import find_nan_runs

__all__ = [
    "PAPER_PHASES",
    "DEFAULT_GRIDS",
    "unloaded_level",
    "tare_seat",
    "find_seat_contacts",
    "find_seat_offs",
    "find_phases",
    "find_rises",
    "resample_window",
    "Segmentation",
    "segment_recording",
    "summarise",
]

#: The paper's phase starts (window time, s): mean, SD (None where not given); 28 repetitions.
PAPER_PHASES: dict[str, tuple[float, float | None]] = {
    "phase1_s": (0.29, 0.07),
    "phase2_s": (1.00, None),
    "phase3_s": (1.42, 0.10),
    "phase4_s": (1.70, 0.25),
}
PAPER_N_REPETITIONS: int = 28

#: Window grids (s from the window start) for a 2 s window: 1 kHz (2001 points, both ends
#: included) for inverse dynamics, simulation and EMG; 200 points over the same 2 s for synergies.
DEFAULT_GRIDS: dict[str, np.ndarray] = {
    "1khz": np.round(np.arange(2001) * 1e-3, 12),
    "200pt": np.linspace(0.0, 2.0, 200),
}

PHASE_COLUMNS = ("phase1_s", "phase2_s", "phase3_s", "phase4_s")
TABLE_COLUMNS = ("recording", "repetition", "seat_off_s", "window_start_s", *PHASE_COLUMNS, "dropped", "reason")


def _as_1d(name: str, x: object) -> np.ndarray:
    a = np.asarray(x, float)
    if a.ndim != 1:
        raise SitstandError(f"{name}: expected a 1-D array over time, got shape {a.shape}")
    return a


def _check_time(name: str, time_s: np.ndarray, n: int) -> None:
    if time_s.shape[0] != n:
        raise SitstandError(f"{name}: {time_s.shape[0]} time stamps for {n} samples")
    if n >= 2 and not np.all(np.diff(time_s) > 0):
        raise SitstandError(f"{name}: time stamps must be strictly increasing")


# ----------------------------------------------------------------------------------------- tare


def unloaded_level(seat_fz: np.ndarray) -> float:
    """Robust estimate of the unloaded-seat level of a seat vertical force (any unit).

    The samples in the lowest tenth of the 1st–99th percentile range are taken as unloaded and
    their median is returned. This needs the seat to be empty for at least a few per cent of
    the recording (true of any recording with a standing period); for a recording in which the
    subject never stands up it returns the lowest seated level, and no seat-off is found anyway.
    """
    x = np.asarray(seat_fz, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        raise SitstandError("seat vertical force: no finite samples")
    lo, hi = np.percentile(x, [1.0, 99.0])
    return float(np.median(x[x <= lo + 0.1 * (hi - lo)]))


def tare_seat(
    seat_fz: np.ndarray,
    time_s: np.ndarray | None = None,
    mode: str | float = "auto",
    empty_chair: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Subtract the unloaded-seat level from the seat vertical force.

    Parameters
    ----------
    seat_fz : (T,) seat vertical force (N, or volts times a scale the caller applied).
    time_s : (T,) time stamps, s (checked only; the level is constant in time).
    mode : ``"auto"`` — level estimated from this recording with :func:`unloaded_level`;
        ``"empty_chair"`` — the mean of ``empty_chair`` (an empty-chair recording, same units);
        ``"empty_chair_auto"`` — :func:`unloaded_level` of ``empty_chair`` (for a calibration
        recording that is not empty all the time, as Eurobench's); ``"none"`` — no tare;
        a number — that level.
    empty_chair : (T0,) the empty-chair recording's seat vertical force, for the empty-chair modes.

    Returns
    -------
    tared : (T,) seat_fz − level.
    level : the level subtracted (same unit as ``seat_fz``), to be reported.
    """
    x = _as_1d("seat vertical force", seat_fz)
    if time_s is not None:
        _check_time("seat vertical force", _as_1d("seat force time", time_s), x.shape[0])
    if isinstance(mode, (int, float)) and not isinstance(mode, bool):
        level = float(mode)
        if not np.isfinite(level):
            raise SitstandError(f"invalid tare level {mode!r}: expected a finite number")
    else:
        check_option("tare", mode, ["auto", "none", "empty_chair", "empty_chair_auto"])
        if mode == "none":
            level = 0.0
        elif mode == "auto":
            level = unloaded_level(x)
        else:
            if empty_chair is None:
                raise SitstandError(f"tare mode {mode!r} needs an empty-chair recording (empty_chair)")
            e = _as_1d("empty-chair recording", empty_chair)
            e = e[np.isfinite(e)]
            if e.size == 0:
                raise SitstandError("empty-chair recording: no finite samples")
            level = float(e.mean()) if mode == "empty_chair" else unloaded_level(e)
    return x - level, level


# ------------------------------------------------------------------------------------- seat-off


def _crossing_time(t: np.ndarray, v: np.ndarray, i: np.ndarray, level: float) -> np.ndarray:
    """Linear interpolation of the time where v crosses ``level`` between samples i and i+1."""
    v0, v1 = v[i], v[i + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(v1 != v0, (level - v0) / (v1 - v0), 0.0)
    return t[i] + np.clip(frac, 0.0, 1.0) * (t[i + 1] - t[i])


@dataclass(frozen=True)
class SeatContacts:
    """Seated (loaded) periods of a recording, after debouncing.

    ``on_s`` (sit-down: force rises through p2; NaN when the recording starts seated) and
    ``off_s`` (seat-off; NaN when the recording ends seated), absolute times, s, one per period;
    ``peak_n`` the largest tared force of each period.
    """

    on_s: np.ndarray
    off_s: np.ndarray
    peak_n: np.ndarray


def find_seat_contacts(
    time_s: np.ndarray,
    seat_fz_tared: np.ndarray,
    p2_n: float = 5.0,
    min_loaded_s: float = 0.5,
    min_load_n: float = 20.0,
    min_unloaded_s: float = 0.2,
) -> SeatContacts:
    """Seated periods: runs of tared force > ``p2_n`` (N); runs separated by dips shorter than
    ``min_unloaded_s`` (s) are merged first, then periods shorter than ``min_loaded_s`` (s) or
    whose peak stays below ``min_load_n`` (N) are discarded (noise, a hand on the seat).

    A period the recording starts in is kept whatever its length (the subject sat down before
    the recording began; a short clip must not lose its seat-off): its seat-off is then judged
    by whether its window fits (:func:`find_phases` drops it with the reason)."""
    t = _as_1d("seat force time", time_s)
    f = _as_1d("seat vertical force", seat_fz_tared)
    _check_time("seat vertical force", t, f.shape[0])
    if f.size < 2 or not np.any(np.isfinite(f)):
        raise SitstandError("seat vertical force (seat_Fz): no finite samples; seat-off needs the seat force")
    loaded = np.where(np.isfinite(f), f > p2_n, False)
    n = f.shape[0]
    # merge loaded runs across short unloaded dips (interior dips only)
    starts, lengths = find_nan_runs(~loaded)
    for s, k in zip(starts.tolist(), lengths.tolist()):
        if s > 0 and s + k < n and t[s + k] - t[s - 1] < min_unloaded_s:
            loaded[s:s + k] = True
    starts, lengths = find_nan_runs(loaded)
    on, off, peak = [], [], []
    for s, k in zip(starts.tolist(), lengths.tolist()):
        e = s + k - 1  # last loaded sample
        t_on = np.nan if s == 0 else float(_crossing_time(t, f, np.array([s - 1]), p2_n)[0])
        t_off = np.nan if e == n - 1 else float(_crossing_time(t, f, np.array([e]), p2_n)[0])
        start_for_duration = t[0] if s == 0 else t_on
        end_for_duration = t[-1] if e == n - 1 else t_off
        pk = float(np.nanmax(f[s:e + 1]))
        if pk < min_load_n or (s > 0 and end_for_duration - start_for_duration < min_loaded_s):
            continue
        on.append(t_on)
        off.append(t_off)
        peak.append(pk)
    return SeatContacts(np.array(on, float), np.array(off, float), np.array(peak, float))


def find_seat_offs(
    time_s: np.ndarray,
    seat_fz_tared: np.ndarray,
    p2_n: float = 5.0,
    min_loaded_s: float = 0.5,
    min_load_n: float = 20.0,
    min_unloaded_s: float = 0.2,
) -> np.ndarray:
    """Seat-off times (absolute, s): the tared seat force falls below ``p2_n`` (N) at the end of
    a seated period (see :func:`find_seat_contacts`); interpolated between samples."""
    c = find_seat_contacts(time_s, seat_fz_tared, p2_n, min_loaded_s, min_load_n, min_unloaded_s)
    return c.off_s[np.isfinite(c.off_s)]


# --------------------------------------------------------------------------------------- phases


def _window_signal(t: np.ndarray, v: np.ndarray, t_lo: float, t_hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples of (t, v) within [t_lo, t_hi] plus one sample either side (for crossings)."""
    i0 = max(int(np.searchsorted(t, t_lo, side="left")) - 1, 0)
    i1 = min(int(np.searchsorted(t, t_hi, side="right")) + 1, t.size)
    return t[i0:i1], v[i0:i1]


def _phase_events(
    t: np.ndarray, vx: np.ndarray, vz: np.ndarray, kx: np.ndarray, seat_off: float,
    w0: float, w1: float, p1: float, p4: float,
) -> tuple[float, float, float, str]:
    """Phase 1, 3, 4 absolute times for one repetition, or NaNs and the reason."""
    nan = np.nan
    tw, vxw = _window_signal(t, vx, w0, seat_off)
    if np.any(~np.isfinite(vxw)):
        return nan, nan, nan, "marker gap (NaN) in the shoulder velocity before seat-off"
    i = np.nonzero((vxw[:-1] < p1) & (vxw[1:] >= p1))[0]
    if i.size:
        tc = _crossing_time(tw, vxw, i, p1)
        tc = tc[(tc >= w0) & (tc <= seat_off)]
    else:
        tc = i
    if tc.size == 0:
        return nan, nan, nan, f"shoulder forward velocity does not rise through p1 = {p1} m/s between window start and seat-off"
    t1 = float(tc[-1])

    m = (t >= seat_off) & (t <= w1)
    tk, kk = t[m], kx[m]
    if tk.size < 3 or np.any(~np.isfinite(kk)):
        return t1, nan, nan, "marker gap (NaN) in the knee position after seat-off"
    j = int(np.argmax(kk))
    if j == 0 or j == kk.size - 1:
        where = "at seat-off (already moving back)" if j == 0 else "at the window end (still moving forward)"
        return t1, nan, nan, f"knee forward position has no maximum between seat-off and window end: largest {where}"
    y0, y1, y2 = kk[j - 1], kk[j], kk[j + 1]
    den = y0 - 2.0 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    h = 0.5 * (tk[j + 1] - tk[j - 1])
    t3 = float(tk[j] + np.clip(frac, -0.5, 0.5) * h)

    tw, vzw = _window_signal(t, vz, t3, w1)
    if np.any(~np.isfinite(vzw)):
        return t1, t3, nan, "marker gap (NaN) in the shoulder velocity after phase 3"
    i = np.nonzero((vzw[:-1] > p4) & (vzw[1:] <= p4))[0]
    if i.size:
        tc = _crossing_time(tw, vzw, i, p4)
        tc = tc[(tc >= t3) & (tc <= w1)]
    else:
        tc = i
    if tc.size == 0:
        return t1, t3, nan, f"shoulder vertical velocity does not fall to p4 = {p4} m/s between phase 3 and window end"
    return t1, t3, float(tc[0]), ""


def find_phases(
    seat_off_s: np.ndarray,
    kin_time_s: np.ndarray | None = None,
    shoulder_vx_m_s: np.ndarray | None = None,
    shoulder_vz_m_s: np.ndarray | None = None,
    knee_x_m: np.ndarray | None = None,
    *,
    recording_start_s: float | None = None,
    recording_end_s: float | None = None,
    p1_m_s: float = 0.2,
    p4_m_s: float = 0.0,
    window_before_s: float = 1.0,
    window_after_s: float = 1.0,
) -> pd.DataFrame:
    """Phase starts of each repetition (SPEC §4).

    Parameters
    ----------
    seat_off_s : (R,) seat-off times, absolute, s.
    kin_time_s : (T,) time base of the kinematic signals, s; ``None`` when there are no markers.
    shoulder_vx_m_s, shoulder_vz_m_s : (T,) shoulder forward and vertical velocity, m/s.
    knee_x_m : (T,) knee forward position, m.
    recording_start_s, recording_end_s : the span covered by every stream, s (a window must lie
        inside it); default the kinematic time span, or ±inf without markers.
    p1_m_s : phase 1 threshold, m/s (default 0.2). p4_m_s : phase 4 threshold, m/s (default 0).
    window_before_s, window_after_s : window around seat-off, s (default 1.0 each).

    Returns
    -------
    DataFrame with ``repetition`` (1-based), ``seat_off_s``, ``window_start_s``, ``phase1_s`` …
    ``phase4_s`` (window time, s), ``dropped`` and ``reason``. Without markers, phases 1, 3, 4
    are NaN with a reason and the repetition is kept (only its seat-off is known).
    """
    so = np.atleast_1d(np.asarray(seat_off_s, float))
    has_kin = kin_time_s is not None
    if has_kin:
        t = _as_1d("kinematics time", kin_time_s)
        sigs = {}
        for name, v in (("shoulder forward velocity", shoulder_vx_m_s), ("shoulder vertical velocity", shoulder_vz_m_s),
                        ("knee forward position", knee_x_m)):
            if v is None:
                raise SitstandError(f"find_phases: {name} is missing (kinematic signals must all be given, or none)")
            a = _as_1d(name, v)
            _check_time(name, t, a.shape[0])
            sigs[name] = a
        vx, vz, kx = sigs.values()
        if recording_start_s is None:
            recording_start_s = float(t[0])
        if recording_end_s is None:
            recording_end_s = float(t[-1])
    start = -np.inf if recording_start_s is None else float(recording_start_s)
    end = np.inf if recording_end_s is None else float(recording_end_s)
    rows = []
    eps = 1e-9
    for r, s in enumerate(so.tolist(), start=1):
        w0, w1 = s - window_before_s, s + window_after_s
        row = {"repetition": r, "seat_off_s": s, "window_start_s": w0,
               "phase1_s": np.nan, "phase2_s": window_before_s, "phase3_s": np.nan, "phase4_s": np.nan,
               "dropped": False, "reason": ""}
        if w0 < start - eps or w1 > end + eps:
            row.update(dropped=True, reason=window_reason(s, w0, w1, start, end))
        elif not has_kin:
            row["reason"] = "no marker data: phases 1, 3 and 4 missing"
        else:
            t1, t3, t4, reason = _phase_events(t, vx, vz, kx, s, w0, w1, p1_m_s, p4_m_s)
            row.update(phase1_s=t1 - w0, phase3_s=t3 - w0, phase4_s=t4 - w0)
            if reason:
                row.update(dropped=True, reason=reason)
        rows.append(row)
    return pd.DataFrame(rows, columns=["repetition", "seat_off_s", "window_start_s", *PHASE_COLUMNS, "dropped", "reason"])


def window_reason(seat_off_s: float, w0: float, w1: float, start: float, end: float) -> str:
    """Why the window [w0, w1] of a seat-off does not fit the recording [start, end]: one line."""
    parts = []
    if w0 < start - 1e-9:
        parts.append(f"starts {start - w0:.3f} s before the recording")
    if w1 > end + 1e-9:
        parts.append(f"ends {w1 - end:.3f} s after it")
    return (f"window {w0:.3f}–{w1:.3f} s (seat-off {seat_off_s:.3f} s − {seat_off_s - w0:g} s … + {w1 - seat_off_s:g} s) "
            f"leaves the recording ({start:.3f}–{end:.3f} s): {' and '.join(parts)}")


# ------------------------------------------------------------------------------------ windows


def resample_window(time_s: np.ndarray, values: np.ndarray, t0: float | np.ndarray, grid_s: np.ndarray) -> np.ndarray:
    """Values of a stream at absolute times ``t0 + grid_s``, by linear interpolation in time.

    Parameters
    ----------
    time_s : (T,) strictly increasing time stamps of the stream, s.
    values : (T, ...) samples.
    t0 : window start(s), s: a scalar, or (R,) for R windows at once.
    grid_s : (G,) times from the window start, s.

    Returns
    -------
    (G, ...) for a scalar ``t0``, (R, G, ...) for an array; NaN outside the stream's time span
    (never extrapolated) and where a neighbouring sample is NaN.
    """
    t = np.asarray(time_s, float)
    v = np.asarray(values, float)
    if v.shape[0] != t.shape[0]:
        raise SitstandError(f"resample_window: {t.shape[0]} time stamps for {v.shape[0]} samples")
    scalar = np.ndim(t0) == 0
    ta = np.atleast_1d(np.asarray(t0, float))[:, None] + np.asarray(grid_s, float)[None, :]  # (R, G)
    i = np.clip(np.searchsorted(t, ta, side="right") - 1, 0, max(t.size - 2, 0))
    t_lo, t_hi = t[i], t[np.minimum(i + 1, t.size - 1)]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(t_hi > t_lo, (ta - t_lo) / (t_hi - t_lo), 0.0)
    tol = 1e-9 * max(1.0, abs(t[-1]))
    outside = (ta < t[0] - tol) | (ta > t[-1] + tol)
    w = np.clip(w, 0.0, 1.0)
    extra = (1,) * (v.ndim - 1)
    wv = w.reshape(w.shape + extra)
    lo, hi = v[i], v[np.minimum(i + 1, t.size - 1)]  # the neighbours, gathered once
    out = lo * (1.0 - wv)
    out += hi * wv
    # exact samples: avoid NaN * 0 from a NaN neighbour that has zero weight (in place: the same
    # values as two nested np.where, without their full-size temporaries; issue 25)
    np.copyto(out, lo, where=wv == 0.0)
    np.copyto(out, hi, where=wv == 1.0)
    out[outside] = np.nan
    return out[0] if scalar else out


# ------------------------------------------------------------------ repetitions the force cannot see


#: A recording whose hip height varies less than this (5th–95th percentile) has no rises, m.
MIN_RISE_M: float = 0.15
#: A rise belongs to a seat-off up to this long before it, s: seat-off comes as the hip leaves
#: the seat, 75 % of the rise ~0.5 s later (up to ~2 s in slow risers); the previous
#: repetition's seat-off is a whole stand–sit cycle (> 4 s) earlier.
RISE_MATCH_S: float = 2.5


def find_rises(time_s: np.ndarray, hip_z_m: np.ndarray) -> np.ndarray:
    """Times (absolute, s) at which the hip rises from seated to standing height, from the
    markers alone: the first sample above 75 % of the way from the seated level (5th
    percentile) to the standing level (95th) after one below 25 % (hysteresis; NaN samples are
    skipped). Used to count the sit-to-stands that the seat force does not show (a force file
    shorter than the recording, a long gap). Empty when the hip moves less than
    :data:`MIN_RISE_M`."""
    t = _as_1d("kinematics time", time_s)
    z = _as_1d("hip height", hip_z_m)
    ok = np.isfinite(z)
    if ok.sum() < 2:
        return np.zeros(0)
    lo, hi = np.percentile(z[ok], [5.0, 95.0])
    if hi - lo < MIN_RISE_M:
        return np.zeros(0)
    with np.errstate(invalid="ignore"):
        state = np.where(z < lo + 0.25 * (hi - lo), -1, np.where(z > lo + 0.75 * (hi - lo), 1, 0))
    idx = np.flatnonzero(state != 0)
    st = state[idx]
    up = np.flatnonzero((st[:-1] == -1) & (st[1:] == 1)) + 1
    return t[idx[up]]


def _unseen_rows(rises: np.ndarray, seat_off: np.ndarray, t_f: np.ndarray, fz: np.ndarray) -> list[dict]:
    """Dropped rows for the rises with no seat-off from :data:`RISE_MATCH_S` before to 0.5 s
    after them."""
    rows = []
    for r in rises.tolist():
        if np.any((seat_off >= r - RISE_MATCH_S) & (seat_off <= r + 0.5)):
            continue
        near = (t_f >= r - RISE_MATCH_S) & (t_f <= r + 0.5)
        if r - 1.0 < t_f[0] or r > t_f[-1]:
            why = f"outside the seat force's recording ({t_f[0]:.3f}–{t_f[-1]:.3f} s)"
        elif np.any(np.isnan(fz[near])):
            why = "the seat force has a gap (NaN) there"
        else:
            why = "the seat force shows no seat-off there (tare, p2 or min_load_n?)"
        rows.append({"repetition": 0, "seat_off_s": np.nan, "window_start_s": np.nan, "phase1_s": np.nan,
                     "phase2_s": np.nan, "phase3_s": np.nan, "phase4_s": np.nan, "dropped": True,
                     "reason": f"sit-to-stand seen in the markers (hip rising at {r:.3f} s) without a seat-off: {why}",
                     "_t": r})
    return rows


def _gap_reasons(table: pd.DataFrame, streams: Mapping[str, tuple[np.ndarray, np.ndarray]],
                 names: tuple[str, ...], window_after_s: float) -> pd.DataFrame:
    """Drop the kept repetitions whose window (with one sample either side) holds a NaN in one of
    the streams ``names`` (the force: gaps longer than the filter fills)."""
    for name in names:
        if name not in streams:
            continue
        ts, v = (np.asarray(a, float) for a in streams[name])
        bad = np.isnan(v.reshape(v.shape[0], -1)).any(axis=1)
        if not bad.any():
            continue
        cum = np.r_[0, np.cumsum(bad)]
        keep = ~table["dropped"].to_numpy(bool)
        w0 = table["window_start_s"].to_numpy(float)
        w1 = table["seat_off_s"].to_numpy(float) + window_after_s
        i0 = np.clip(np.searchsorted(ts, w0, side="left") - 1, 0, ts.size)
        i1 = np.clip(np.searchsorted(ts, w1, side="right") + 1, 0, ts.size)
        for k in np.flatnonzero(keep & (cum[i1] - cum[i0] > 0)).tolist():
            first = ts[i0[k] + int(np.argmax(bad[i0[k]:i1[k]]))]
            table.loc[table.index[k], ["dropped", "reason"]] = (
                True, f"{name} gap (NaN) in the window at {first:.3f} s, longer than the filter fills (max_gap_s)")
    return table


# --------------------------------------------------------------------------------- one recording


@dataclass
class Segmentation:
    """Result of :func:`segment_recording`.

    Attributes
    ----------
    repetitions : the repetitions table (columns ``TABLE_COLUMNS``), all repetitions, dropped
        ones included with their reason.
    windows : ``windows[grid][stream]`` → (R_kept, G, ...) stream values on the grid for the kept
        repetitions (in table order).
    grids : grid name → (G,) window time, s.
    tare_level : the unloaded-seat level subtracted (unit of the seat force).
    seat_on_s : sit-down times (force rising through p2), absolute, s (for reports).
    warnings : messages of the non-fatal conditions (also issued as SitstandWarning).
    """

    repetitions: pd.DataFrame
    windows: dict[str, dict[str, np.ndarray]]
    grids: dict[str, np.ndarray]
    tare_level: float
    seat_on_s: np.ndarray
    warnings: list[str] = field(default_factory=list)


def segment_recording(
    recording: str,
    force_time_s: np.ndarray | None,
    seat_fz: np.ndarray | None,
    *,
    seat_off_s: np.ndarray | None = None,
    kin_time_s: np.ndarray | None = None,
    shoulder_vx_m_s: np.ndarray | None = None,
    shoulder_vz_m_s: np.ndarray | None = None,
    knee_x_m: np.ndarray | None = None,
    hip_z_m: np.ndarray | None = None,
    streams: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    finite_streams: tuple[str, ...] = (),
    grids: Mapping[str, np.ndarray] | None = None,
    tare: str | float = "auto",
    empty_chair: np.ndarray | None = None,
    p1_m_s: float = 0.2,
    p2_n: float = 5.0,
    p4_m_s: float = 0.0,
    min_loaded_s: float = 0.5,
    min_load_n: float = 20.0,
    min_unloaded_s: float = 0.2,
    window_before_s: float = 1.0,
    window_after_s: float = 1.0,
) -> Segmentation:
    """Tare, seat-offs, phases and resampled windows of one recording.

    ``seat_fz`` is the (filtered) seat vertical force on ``force_time_s``; the kinematic signals
    (from :class:`sitstand_cli.signals.kinematics.Kinematics`) are on ``kin_time_s`` (``None`` without
    markers); ``streams`` maps a name to ``(time_s (T,), values (T, ...))`` — each resampled by
    time onto every grid in ``grids`` (default :data:`DEFAULT_GRIDS`, which assume the default
    2 s window). A window must lie inside every stream given. Raises SitstandError when there is
    no seat force or no seat-off. A repetition that cannot be analysed (its window leaves the
    recording, a phase is not found) is kept in the table as dropped with its reason, and
    counted in a warning — also when that is every repetition (then the windows are empty).

    ``seat_off_s`` (absolute, s) gives the seat-offs found another way (foot force, hip rise,
    events: :mod:`sitstand_cli.signals.seatoff`); the seat force is then not used (tare level NaN, no
    sit-down times) and ``force_time_s`` only bounds the windows (None: no force stream).

    Nothing is lost without a word: a repetition whose window holds a NaN in one of the
    ``finite_streams`` is dropped with that reason; with ``hip_z_m`` (the hip height on
    ``kin_time_s``) every rise of the hip (:func:`find_rises`) without a seat-off near it becomes
    a dropped row (seat-off NaN) saying why (outside the force's span, a force gap, no seat-off).
    The repetitions are numbered in time order.
    """
    unseen: list[dict] = []
    if seat_off_s is not None:
        seat_off = np.sort(np.asarray(seat_off_s, float).ravel())
        if seat_off.size == 0:
            raise SitstandError(f"{recording}: no seat-off found")
        level, on_s = float("nan"), np.array([], float)
        t_f = None if force_time_s is None else _as_1d(f"{recording}: force time", force_time_s)
    else:
        if seat_fz is None:
            raise SitstandError(f"{recording}: no seat vertical force (seat_Fz): seat-off detection needs it")
        t_f = _as_1d(f"{recording}: force time", force_time_s)
        fz = _as_1d(f"{recording}: seat vertical force", seat_fz)
        if not np.any(np.isfinite(fz)):
            raise SitstandError(f"{recording}: seat vertical force (seat_Fz) has no finite samples")
        tared, level = tare_seat(fz, t_f, tare, empty_chair)
        contacts = find_seat_contacts(t_f, tared, p2_n, min_loaded_s, min_load_n, min_unloaded_s)
        seat_off = contacts.off_s[np.isfinite(contacts.off_s)]
        on_s = contacts.on_s
        if hip_z_m is not None and kin_time_s is not None:  # sit-to-stands the seat force does not show
            unseen = _unseen_rows(find_rises(kin_time_s, hip_z_m), seat_off, t_f, fz)
        if seat_off.size == 0 and not unseen:  # with rises seen in the markers: all dropped, counted
            raise SitstandError(
                f"{recording}: no seat-off found: the tared seat force (tare level {level:.4g}) never falls below "
                f"p2 = {p2_n} N after carrying ≥ {min_load_n} N for ≥ {min_loaded_s} s"
            )
    streams = dict(streams or {})
    spans = [] if t_f is None else [(float(t_f[0]), float(t_f[-1]))]
    if kin_time_s is not None:
        kt = np.asarray(kin_time_s, float)
        spans.append((float(kt[0]), float(kt[-1])))
    for name, (ts, _v) in streams.items():
        ts = np.asarray(ts, float)
        spans.append((float(ts[0]), float(ts[-1])))
    start = max((s for s, _ in spans), default=None)
    end = min((e for _, e in spans), default=None)
    table = find_phases(
        seat_off, kin_time_s, shoulder_vx_m_s, shoulder_vz_m_s, knee_x_m,
        recording_start_s=start, recording_end_s=end, p1_m_s=p1_m_s, p4_m_s=p4_m_s,
        window_before_s=window_before_s, window_after_s=window_after_s,
    )
    table = _gap_reasons(table, streams, tuple(finite_streams), window_after_s)
    if unseen:
        table["_t"] = table["seat_off_s"]
        table = pd.concat([table, pd.DataFrame(unseen)], ignore_index=True)
        table["dropped"] = table["dropped"].astype(bool)  # object after concatenating with no rows: ~ would be -2
        table = table.sort_values("_t", kind="stable").drop(columns="_t").reset_index(drop=True)
        table["repetition"] = np.arange(1, len(table) + 1)
        table["dropped"] = table["dropped"].astype(bool)  # object after concat with an empty table (no seat-off)
    table.insert(0, "recording", recording)
    table = table[list(TABLE_COLUMNS)]
    msgs: list[str] = []
    dropped = table[table["dropped"]]
    if len(dropped):
        how_many = f"all {len(table)}" if len(dropped) == len(table) else f"{len(dropped)} of {len(table)}"
        msg = f"{recording}: {how_many} repetitions dropped: " + "; ".join(
            f"repetition {r.repetition}" + (f" (seat-off {r.seat_off_s:.3f} s)" if np.isfinite(r.seat_off_s) else "")
            + f": {r.reason}" for r in dropped.itertuples())
        msgs.append(msg)
        warnings.warn(msg, SitstandWarning, stacklevel=2)
    grids = {k: np.asarray(g, float) for k, g in (grids or DEFAULT_GRIDS).items()}
    kept_t0 = table.loc[~table["dropped"], "window_start_s"].to_numpy(float)
    windows = {g: {name: resample_window(ts, v, kept_t0, grid) for name, (ts, v) in streams.items()}
               for g, grid in grids.items()}
    return Segmentation(table.reset_index(drop=True), windows, grids, level, on_s, msgs)


def summarise(repetitions: pd.DataFrame) -> dict:
    """Number of kept repetitions and mean ± SD (ddof 1) of each phase start (window time, s),
    beside the paper's values.

    Returns ``{"n": int, "n_dropped": int, "paper_n": 28, "phase1_s": {"mean", "sd", "n",
    "paper_mean", "paper_sd"}, …}``; a phase's ``n`` counts the repetitions where it is known.
    """
    kept = repetitions[~repetitions["dropped"].astype(bool)]
    out: dict = {"n": int(len(kept)), "n_dropped": int(len(repetitions) - len(kept)), "paper_n": PAPER_N_REPETITIONS}
    gone = repetitions[repetitions["dropped"].astype(bool)]
    out["dropped"] = [{"recording": str(r.get("recording", "")), "repetition": int(r["repetition"]),
                       "seat_off_s": float(r["seat_off_s"]), "reason": str(r["reason"])}
                      for _, r in gone.iterrows()]
    for col in PHASE_COLUMNS:
        v = kept[col].to_numpy(float)
        v = v[np.isfinite(v)]
        pm, psd = PAPER_PHASES[col]
        out[col] = {
            "mean": float(v.mean()) if v.size else float("nan"),
            "sd": float(v.std(ddof=1)) if v.size > 1 else float("nan"),
            "n": int(v.size),
            "paper_mean": pm,
            "paper_sd": psd,
        }
    return out
