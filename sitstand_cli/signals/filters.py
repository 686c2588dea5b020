"""Zero-phase Butterworth filtering of EMG, markers and force (SPEC §2, paper §2.5).

Every function is pure: arrays in, arrays out, time first ((T, ...) arrays), every parameter an
argument whose name carries its unit. Conventions (see ``docs/filtering_and_phases.md``):

* ``order`` is the order of the Butterworth design of **one pass**; the forward–backward pair
  (``scipy.signal.sosfiltfilt``) has twice the order, zero phase and a gain of |H|² — so 0.5
  (−6 dB) at the cut-off, not 1/√2.
* No double-pass cut-off correction by default (as the paper). ``correct_cutoff=True`` applies
  Winter's correction so that the *pair* has −3 dB (amplitude 1/√2) at the requested cut-off:
  the design cut-off of a low-pass becomes ``cutoff / C`` and of a high-pass ``cutoff · C`` with
  ``C = (2^(1/n) − 1)^(1/(2·order))`` for ``n = 2`` passes (Winter 2009; for order 2 the
  familiar ``C = (√2 − 1)^(1/4) = 0.802``). The factor is applied in the bilinear transform's
  pre-warped frequency ``tan(π f / rate)``, so the −3 dB point of the digital pair is exact,
  also close to Nyquist (20 Hz at 64 Hz).
* Every cut-off must lie strictly between 0 and the Nyquist frequency (after correction); the
  error names the option.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.interpolate import CubicSpline

from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.parallel import compute_threads, map_in_order

__all__ = [
    "EmgFilterParams",
    "GapReport",
    "butter_sos",
    "cutoff_correction",
    "lowpass",
    "highpass",
    "filter_emg",
    "normalise_mvc",
    "mvc_from_recordings",
    "filter_markers",
    "filter_force",
    "find_nan_runs",
]

#: Number of passes of a zero-phase (forward–backward) filter.
N_PASSES: int = 2


def cutoff_correction(order: int, n_passes: int = N_PASSES) -> float:
    """Winter's factor ``C = (2^(1/n) − 1)^(1/(2·order))`` for ``n`` passes of a Butterworth of
    ``order`` (per pass): ``n`` passes of a low-pass designed at ``fc / C`` have an amplitude
    gain of 1/√2 at ``fc`` (in pre-warped frequency for a digital filter)."""
    return float((2.0 ** (1.0 / n_passes) - 1.0) ** (1.0 / (2.0 * order)))


def butter_sos(
    cutoff_hz: float,
    rate_hz: float,
    order: int,
    btype: str,
    *,
    option: str = "cutoff_hz",
    correct_cutoff: bool = False,
) -> np.ndarray:
    """Second-order sections of a digital Butterworth filter.

    Parameters
    ----------
    cutoff_hz : cut-off frequency, Hz (−3 dB of one pass, or of the pair if ``correct_cutoff``).
    rate_hz : sampling rate, Hz.
    order : Butterworth order of one pass (≥ 1).
    btype : ``"lowpass"`` or ``"highpass"``.
    option : name of the option reported in errors (e.g. ``"lowpass_hz"``).
    correct_cutoff : apply the double-pass correction (see the module docstring).
    """
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise SitstandError(f"invalid sampling rate {rate_hz!r} Hz: expected a positive number")
    if int(order) != order or order < 1:
        raise SitstandError(f"invalid filter order {order!r} for {option}: expected an integer ≥ 1")
    design_hz = float(cutoff_hz)
    nyquist_hz = rate_hz / 2.0
    if correct_cutoff and 0.0 < design_hz < nyquist_hz:
        c = cutoff_correction(int(order))
        warped = np.tan(np.pi * design_hz / rate_hz)
        warped = warped / c if btype == "lowpass" else warped * c
        design_hz = float(np.arctan(warped) * rate_hz / np.pi)
    if not (0.0 < design_hz < nyquist_hz):
        extra = f" (design cut-off {design_hz:.4g} Hz after the double-pass correction)" if correct_cutoff else ""
        raise SitstandError(
            f"invalid {option} = {cutoff_hz!r} Hz{extra}: expected 0 < cut-off < Nyquist = "
            f"{nyquist_hz:.6g} Hz at {rate_hz:.6g} Hz sampling"
        )
    return signal.butter(int(order), design_hz, btype=btype, output="sos", fs=rate_hz)


def _filtfilt(sos: np.ndarray, data: np.ndarray, what: str) -> np.ndarray:
    """Zero-phase filtering along axis 0, with a clear error when the signal is too short."""
    padlen = 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))
    if data.shape[0] <= padlen:
        raise SitstandError(
            f"{what}: {data.shape[0]} samples is too short for zero-phase filtering "
            f"(needs more than {padlen})"
        )
    return _sosfiltfilt_time(sos, data)


def _sosfiltfilt_time(sos: np.ndarray, data: np.ndarray) -> np.ndarray:
    """sosfiltfilt along axis 0, run on a time-last contiguous copy (≈ 1.5× faster for
    (T, C) arrays than filtering along the strided axis 0)."""
    if data.ndim == 1:
        return signal.sosfiltfilt(sos, data)
    moved = np.ascontiguousarray(np.moveaxis(data, 0, -1))
    return np.moveaxis(signal.sosfiltfilt(sos, moved, axis=-1), -1, 0)


def lowpass(
    data: np.ndarray, rate_hz: float, cutoff_hz: float, order: int = 2, *, correct_cutoff: bool = False,
    option: str = "cutoff_hz",
) -> np.ndarray:
    """Zero-phase Butterworth low-pass along time (axis 0) of finite data (T, ...)."""
    sos = butter_sos(cutoff_hz, rate_hz, order, "lowpass", option=option, correct_cutoff=correct_cutoff)
    return _filtfilt(sos, np.asarray(data, float), f"low-pass {option}")


def highpass(
    data: np.ndarray, rate_hz: float, cutoff_hz: float, order: int = 2, *, correct_cutoff: bool = False,
    option: str = "cutoff_hz",
) -> np.ndarray:
    """Zero-phase Butterworth high-pass along time (axis 0) of finite data (T, ...)."""
    sos = butter_sos(cutoff_hz, rate_hz, order, "highpass", option=option, correct_cutoff=correct_cutoff)
    return _filtfilt(sos, np.asarray(data, float), f"high-pass {option}")


# ----------------------------------------------------------------------------------------- EMG


@dataclass(frozen=True)
class EmgFilterParams:
    """EMG chain (SPEC §2): high-pass → low-pass → full-wave rectification → optional envelope.

    Attributes
    ----------
    highpass_hz : high-pass cut-off, Hz (default 10, paper); None skips it.
    lowpass_hz : low-pass cut-off of the raw EMG, Hz (default 200, paper); must be < Nyquist;
        None skips it.
    order : Butterworth order per pass of every filter (default 2, paper).
    envelope_hz : linear-envelope low-pass after rectification, Hz, or ``None`` for the paper's
        chain (no envelope). Default 10 Hz: see ``docs/filtering_and_phases.md``.
    envelope_order : order per pass of the envelope filter (default 2).
    correct_cutoff : apply the double-pass cut-off correction to every filter (default False).
    """

    highpass_hz: float | None = 10.0
    lowpass_hz: float | None = 200.0
    order: int = 2
    envelope_hz: float | None = 10.0
    envelope_order: int = 2
    correct_cutoff: bool = False

    @classmethod
    def paper(cls) -> "EmgFilterParams":
        """The paper's exact chain: 10–200 Hz, 2nd order, rectified, no envelope."""
        return cls(envelope_hz=None)


def filter_emg(data: np.ndarray, rate_hz: float, params: EmgFilterParams | None = None) -> np.ndarray:
    """Filter raw EMG (T, C) sampled at ``rate_hz`` (Hz) with ``params`` (default
    :class:`EmgFilterParams`); returns the rectified (and enveloped) EMG (T, C), ≥ 0.

    The channel means are removed first (a constant offset would otherwise leak through the
    rectifier; the high-pass removes it too, but not from the padded edges). After the envelope
    low-pass the small negative undershoots of the Butterworth response are clipped to 0 so the
    result stays non-negative for the synergy factorisation.
    """
    p = params or EmgFilterParams()
    x = np.asarray(data, float)
    if x.ndim != 2:
        raise SitstandError(f"EMG data must be 2-D (time, channel), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        bad = sorted(set(np.nonzero(~np.isfinite(x))[1].tolist()))
        raise SitstandError(f"EMG channels {bad} contain NaN or infinite samples: expected finite raw EMG")
    if p.highpass_hz is not None and p.lowpass_hz is not None and p.highpass_hz >= p.lowpass_hz:
        raise SitstandError(
            f"invalid highpass_hz = {p.highpass_hz} Hz: expected below lowpass_hz = {p.lowpass_hz} Hz"
        )
    step = _block_columns(x.shape[0])
    if x.shape[1] > step:  # a long recording: a few channels at a time (temporaries bounded)
        out = np.empty_like(x)
        for a in range(0, x.shape[1], step):
            out[:, a:a + step] = _filter_emg_block(x[:, a:a + step], rate_hz, p)
        return out
    # the channels in a few blocks on the compute threads (issue 25): together as large as the
    # one block, so the temporaries stay within its budget, and none narrower than 2 channels
    # (a single column's mean is summed pairwise: other last bits than in a wider block)
    threads = min(compute_threads(), x.shape[1] // 2)
    if threads <= 1:
        return _filter_emg_block(x, rate_hz, p)
    edges = np.linspace(0, x.shape[1], threads + 1).round().astype(int).tolist()
    blocks = map_in_order(lambda ab: _filter_emg_block(x[:, ab[0]:ab[1]], rate_hz, p),
                          list(zip(edges[:-1], edges[1:])), threads=threads)
    return np.concatenate(blocks, axis=1)


def _filter_emg_block(x: np.ndarray, rate_hz: float, p: EmgFilterParams) -> np.ndarray:
    """:func:`filter_emg` of checked channels (T, C), all at once (the channels are
    independent: a block of them gives their numbers bit for bit)."""
    x = x - x.mean(axis=0)
    # high-pass and low-pass as one cascade of sections in one zero-phase pass: the same
    # response |H_hp|²|H_lp|² as filtering twice (only the edge padding is shared), half the time
    sections = []
    if p.highpass_hz is not None:
        sections.append(butter_sos(p.highpass_hz, rate_hz, p.order, "highpass", option="highpass_hz",
                                   correct_cutoff=p.correct_cutoff))
    if p.lowpass_hz is not None:
        sections.append(butter_sos(p.lowpass_hz, rate_hz, p.order, "lowpass", option="lowpass_hz",
                                   correct_cutoff=p.correct_cutoff))
    if sections:
        x = _filtfilt(np.vstack(sections), x, "EMG band-pass")
    x = np.abs(x)
    if p.envelope_hz is not None:
        x = lowpass(x, rate_hz, p.envelope_hz, p.envelope_order, correct_cutoff=p.correct_cutoff,
                    option="envelope_hz")
        np.maximum(x, 0.0, out=x)
    return x


#: Samples × channels filtered in one call: longer recordings are filtered a block of channels
#: at a time, so the filter's temporaries (the padded, time-last copies, ~6 of them) stay near
#: 8 bytes × this × 6 ≈ 200 MB whatever the recording's length (the channels are independent:
#: the same numbers). 4 M samples hold 13 EMG channels of a 5-minute recording at 1 kHz.
_BLOCK_SAMPLES: int = 4_000_000


def _block_columns(n_samples: int) -> int:
    return max(1, _BLOCK_SAMPLES // max(n_samples, 1))


def normalise_mvc(data: np.ndarray, mvc: np.ndarray) -> np.ndarray:
    """Divide filtered EMG (T, C) by each channel's MVC value ``mvc`` (C,), same units."""
    x = np.asarray(data, float)
    m = np.asarray(mvc, float).reshape(-1)
    if x.ndim != 2 or m.shape[0] != x.shape[1]:
        raise SitstandError(f"MVC values: expected {x.shape[-1]} values (one per EMG channel), got {m.shape[0]}")
    bad = np.nonzero(~(np.isfinite(m) & (m > 0)))[0]
    if bad.size:
        raise SitstandError(f"MVC values of channels {bad.tolist()} are not positive finite numbers: {m[bad].tolist()}")
    return x / m


def mvc_from_recordings(recordings: list[np.ndarray]) -> np.ndarray:
    """Per-channel maximum (C,) over a list of filtered EMG arrays (T_i, C) — the MVC stand-in
    when no MVC recording or value exists (the caller must say so in its output)."""
    if len(recordings) == 0:
        raise SitstandError("MVC from recordings: no recordings given")
    n_ch = {np.asarray(r).shape[1] if np.asarray(r).ndim == 2 else -1 for r in recordings}
    if len(n_ch) != 1 or -1 in n_ch:
        raise SitstandError(f"MVC from recordings: every recording must be (time, channel) with the same channels, got {sorted(n_ch)}")
    return np.max(np.stack([np.nanmax(np.asarray(r, float), axis=0) for r in recordings]), axis=0)


# ------------------------------------------------------------------------------------- markers


@dataclass(frozen=True)
class GapReport:
    """A run of missing samples of one marker.

    Attributes
    ----------
    marker : marker index (column of the (T, M, 3) array).
    start_s : time of the first missing sample, s (``t0_s`` + index / rate).
    duration_s : number of missing samples / rate, s.
    filled : True when the gap was interpolated; False when it stays NaN.
    note : why it was not filled ("", "longer than max_gap_s", "at the recording edge",
        "valid run too short to filter").
    """

    marker: int
    start_s: float
    duration_s: float
    filled: bool
    note: str = ""


def find_nan_runs(missing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start indices and lengths of the runs of True in a 1-D boolean array."""
    m = np.concatenate([[False], np.asarray(missing, bool), [False]])
    d = np.diff(m.astype(np.int8))
    starts = np.nonzero(d == 1)[0]
    ends = np.nonzero(d == -1)[0]
    return starts, ends - starts


def _min_filter_samples(sos: np.ndarray) -> int:
    return 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum())) + 1


def _filtfilt_runs(sos: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Filter each contiguous finite run of a (T, K) array whose rows are all-finite or all-NaN.
    Runs too short to filter become NaN; returns the filtered array and those runs (start, n)."""
    out = np.full_like(x, np.nan)
    valid = np.all(np.isfinite(x), axis=1)
    starts, lengths = find_nan_runs(valid)
    min_n = _min_filter_samples(sos)
    short: list[tuple[int, int]] = []
    for s, n in zip(starts.tolist(), lengths.tolist()):
        if n < min_n:
            short.append((s, n))
            continue
        out[s:s + n] = _sosfiltfilt_time(sos, x[s:s + n])
    return out, short


def filter_markers(
    positions: np.ndarray,
    rate_hz: float,
    cutoff_hz: float = 10.0,
    order: int = 2,
    max_gap_s: float = 0.1,
    *,
    correct_cutoff: bool = False,
    t0_s: float = 0.0,
    warn_gaps: bool = True,
) -> tuple[np.ndarray, list[GapReport]]:
    """Fill short gaps and low-pass marker trajectories (SPEC §2).

    Parameters
    ----------
    positions : (T, M, 3) marker positions, m; a marker is missing at a sample when any of its
        coordinates is NaN (its three coordinates are then all treated as missing).
    rate_hz : marker rate, Hz.
    cutoff_hz : low-pass cut-off, Hz (default 10).
    order : Butterworth order per pass (default 2).
    max_gap_s : longest gap filled, s (default 0.1); duration = missing samples / rate.
    correct_cutoff : double-pass cut-off correction (default False).
    t0_s : time of the first sample, s, for the gap reports.
    warn_gaps : warn when gaps are left as NaN (default True; the filter step reports them per
        marker itself, and runs this on its compute threads, where ``warnings.catch_warnings``
        must not be used to silence it).

    Returns
    -------
    filtered : (T, M, 3); NaN where gaps were not filled.
    gaps : one :class:`GapReport` per gap (filled or not) and per valid run too short to filter.

    Gaps of at most ``max_gap_s`` that have valid samples on both sides are filled with a cubic
    spline through all valid samples of that marker (not-a-knot); gaps at either end are never
    extrapolated. Then each contiguous valid run is filtered on its own; runs too short for the
    zero-phase filter's edge padding (≤ 3·(2·sections+1) samples, 9 for order 2) become NaN.
    """
    x = np.array(positions, dtype=float, copy=True)
    if x.ndim != 3 or x.shape[2] != 3:
        raise SitstandError(f"marker positions must be (time, marker, 3), got shape {x.shape}")
    if not (np.isfinite(max_gap_s) and max_gap_s >= 0):
        raise SitstandError(f"invalid max_gap_s = {max_gap_s!r}: expected a duration ≥ 0 s")
    sos = butter_sos(cutoff_hz, rate_hz, order, "lowpass", option="cutoff_hz", correct_cutoff=correct_cutoff)
    n_t, n_m, _ = x.shape
    missing = ~np.all(np.isfinite(x), axis=2)  # (T, M)
    if missing.any():
        x[missing] = np.nan
    gaps: list[GapReport] = []
    max_gap_n = int(np.floor(max_gap_s * rate_hz + 1e-9))
    t_idx = np.arange(n_t)

    clean = ~missing.any(axis=0)
    out = np.full_like(x, np.nan)
    cols = np.flatnonzero(clean)
    step = max(1, _block_columns(n_t) // 3)  # markers a block at a time (see _BLOCK_SAMPLES)
    threads = min(compute_threads(), cols.size)
    if cols.size <= step and threads > 1:
        # one block: split among the compute threads (issue 25; together as large as the block,
        # so the temporaries stay within its budget; every trajectory is filtered on its own)
        edges = np.linspace(0, cols.size, threads + 1).round().astype(int).tolist()
        parts = [cols[a:b] for a, b in zip(edges[:-1], edges[1:])]
        for block, filt in zip(parts, map_in_order(lambda b: _filtfilt(sos, x[:, b], "marker filter"), parts,
                                                  threads=threads)):
            out[:, block] = filt
    else:
        for a in range(0, cols.size, step):
            block = cols[a:a + step]
            out[:, block] = _filtfilt(sos, x[:, block], "marker filter")

    for m in np.nonzero(~clean)[0].tolist():
        starts, lengths = find_nan_runs(missing[:, m])
        valid = ~missing[:, m]
        fill_idx = []
        pending: list[tuple[int, int, bool, str]] = []
        for s, n in zip(starts.tolist(), lengths.tolist()):
            at_edge = s == 0 or s + n == n_t
            if at_edge:
                pending.append((s, n, False, "at the recording edge"))
            elif n > max_gap_n:
                pending.append((s, n, False, "longer than max_gap_s"))
            else:
                pending.append((s, n, True, ""))
                fill_idx.append(np.arange(s, s + n))
        if fill_idx and valid.sum() >= 2:
            idx = np.concatenate(fill_idx)
            spline = CubicSpline(t_idx[valid], x[valid, m], axis=0)
            x[idx, m] = spline(idx)
        for s, n, filled, note in pending:
            gaps.append(GapReport(m, t0_s + s / rate_hz, n / rate_hz, filled, note))
        filt, short = _filtfilt_runs(sos, x[:, m])
        out[:, m] = filt
        for s, n in short:
            gaps.append(GapReport(m, t0_s + s / rate_hz, n / rate_hz, False, "valid run too short to filter"))
    unfilled = [g for g in gaps if not g.filled]
    if unfilled and warn_gaps:
        markers = sorted({g.marker for g in unfilled})
        warnings.warn(
            f"{len(unfilled)} marker gap(s) left as NaN (markers {markers}; longer than "
            f"max_gap_s = {max_gap_s} s, at the recording edge, or too short to filter)",
            SitstandWarning,
            stacklevel=2,
        )
    return out, gaps


# --------------------------------------------------------------------------------------- force


def filter_force(
    data: np.ndarray, rate_hz: float, cutoff_hz: float = 20.0, order: int = 2, *, correct_cutoff: bool = False,
) -> np.ndarray:
    """Zero-phase Butterworth low-pass of force channels (T, C), N (SPEC §2: 20 Hz, order 2).

    NaN samples are not interpolated: each contiguous finite stretch (rows where all channels
    are finite) is filtered on its own, NaN stays NaN. At 64 Hz a 20 Hz cut-off is 0.625 of
    Nyquist: a valid Butterworth design (the bilinear transform pre-warps it); with the
    double-pass correction the design cut-off becomes 22.0 Hz; a cut-off ≥ 32 Hz is refused.
    """
    x = np.asarray(data, float)
    one_d = x.ndim == 1
    if one_d:
        x = x[:, None]
    if x.ndim != 2:
        raise SitstandError(f"force data must be (time, channel), got shape {np.shape(data)}")
    sos = butter_sos(cutoff_hz, rate_hz, order, "lowpass", option="cutoff_hz", correct_cutoff=correct_cutoff)
    if np.all(np.isfinite(x)):
        out = _filtfilt(sos, x, "force filter")
    else:
        rows = np.all(np.isfinite(x), axis=1)
        xx = x.copy()
        xx[~rows] = np.nan
        out, _ = _filtfilt_runs(sos, xx)
    return out[:, 0] if one_d else out
