"""Data-quality checks of the raw streams at ingest (see ``docs/data_quality.md``).

Pure functions on arrays: each returns warning lines or raises :class:`SitstandError` with one
line naming the file, the channel and the first offending sample (index and time). The rules:

* **Missing samples** (NaN: empty cells, short rows, ``NaN`` text, invalid C3D samples) are
  counted per channel with the number of gaps, the longest and the first; the later steps say
  what happens to them (force: gaps up to ``max_gap_s`` interpolated by ``filter``, longer ones
  drop the repetitions whose window touches them; EMG: refused, the band-pass cannot bridge
  them).
* **Infinite values** are never data: an error.
* **Physically absurd values** are an error: a force beyond :data:`MAX_FORCE_BODY_WEIGHTS` ×
  body weight; an EMG sample beyond the declared ADC range of its channel (or, without one,
  beyond :data:`MAX_EMG_V` volts).
* **Coverage**: streams of one recording that cover different spans (a force file shorter than
  the C3D) are a warning with both spans.
"""

from __future__ import annotations

import numpy as np

from ..constants import GRAVITY_M_S2
from ..errors import SitstandError
from ..signals.filters import find_nan_runs

#: Largest plausible |force| on the seat or the feet, in body weights (a jump lands at ~5 BW).
MAX_FORCE_BODY_WEIGHTS: float = 20.0
#: Largest plausible |raw EMG| when the file declares no ADC range, V: amplifier outputs and
#: ADC inputs are ±10 V at most (surface EMG itself is a few mV).
MAX_EMG_V: float = 10.0
#: Volts per unit of the usual EMG units.
VOLTS_PER_UNIT: dict[str, float] = {"v": 1.0, "mv": 1e-3, "uv": 1e-6, "µv": 1e-6, "μv": 1e-6}
#: Spans that differ by more than this are a coverage warning, s (one sample at 64 Hz is 16 ms).
COVERAGE_TOLERANCE_S: float = 0.05


def _at(time_s: np.ndarray, i: int) -> str:
    return f"sample {i + 1} (t = {float(time_s[i]):.3f} s)"


def missing_summary(missing: np.ndarray, time_s: np.ndarray, rate_hz: float) -> str:
    """'N missing samples in G gap(s), longest L s, first at sample i (t = … s)' for a 1-D mask."""
    starts, lengths = find_nan_runs(missing)
    return (f"{int(missing.sum())} missing sample(s) in {starts.size} gap(s), longest "
            f"{lengths.max() / rate_hz:.3f} s, first at {_at(time_s, int(starts[0]))}")


def check_channels(path: str, kind: str, labels: list[str], data: np.ndarray, time_s: np.ndarray,
                   rate_hz: float, *, limit: np.ndarray | None = None, limit_what: list[str] | None = None,
                   allow_missing: bool = True) -> list[str]:
    """Check the columns of ``data`` (T, C): infinite values and |values| beyond ``limit`` (C,)
    (described per channel by ``limit_what``) are errors; NaN is an error unless
    ``allow_missing``, else one warning per channel."""
    x = np.asarray(data, float)
    inf = np.isinf(x)
    if inf.any():
        j = int(np.flatnonzero(inf.any(axis=0))[0])
        i = int(np.flatnonzero(inf[:, j])[0])
        raise SitstandError(f"{path}: {kind} channel {labels[j]} is infinite ({x[i, j]}) at {_at(time_s, i)}: "
                            f"expected finite numbers")
    if limit is not None:
        with np.errstate(invalid="ignore"):
            over = np.abs(x) > np.asarray(limit, float)[None, :]
        if over.any():
            j = int(np.flatnonzero(over.any(axis=0))[0])
            i = int(np.flatnonzero(over[:, j])[0])
            what = limit_what[j] if limit_what else f"{float(np.asarray(limit)[j]):.6g}"
            raise SitstandError(f"{path}: {kind} channel {labels[j]} is {x[i, j]:.6g} at {_at(time_s, i)}, beyond "
                                f"{what}; {int(over[:, j].sum())} sample(s) in all")
    notes = []
    nan = np.isnan(x)
    for j in np.flatnonzero(nan.any(axis=0)).tolist():
        if not allow_missing:
            i = int(np.flatnonzero(nan[:, j])[0])
            raise SitstandError(f"{path}: {kind} channel {labels[j]} has {missing_summary(nan[:, j], time_s, rate_hz)}: "
                                f"expected a sample at every instant (NaN at {_at(time_s, i)})")
        notes.append(f"{path}: {kind} channel {labels[j]} has {missing_summary(nan[:, j], time_s, rate_hz)}")
    return notes


def force_limit_n(body_mass_kg: float) -> float:
    """|F| above which a force sample is absurd, N: :data:`MAX_FORCE_BODY_WEIGHTS` body weights."""
    return MAX_FORCE_BODY_WEIGHTS * body_mass_kg * GRAVITY_M_S2


#: A vertical force channel (seat_Fz, foot_Fz) not declared in newtons whose 99th percentile of
#: |value| is below this share of the body weight (in N) is taken for a raw, unscaled signal
#: (issue 20 item 8; docs/data_quality.md).
UNSCALED_FORCE_SHARE = 0.1


def unscaled_force_note(path: str, label: str, channel: str, unit: str, values: np.ndarray,
                        body_mass_kg: float | None) -> str | None:
    """A warning for a vertical force channel whose unit is a volt or absent and whose values are
    far below the body weight (so not newtons): names the unit, the values' size against the
    body weight and the subject file's ``[force.scale]``; None otherwise (or without a mass)."""
    if not channel.endswith("_Fz") or body_mass_kg is None or not body_mass_kg > 0:
        return None
    u = unit.strip()
    if u and u.lower() not in VOLTS_PER_UNIT:
        return None
    v = np.abs(np.asarray(values, float))
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    weight = body_mass_kg * GRAVITY_M_S2
    size = float(np.percentile(v, 99.0))
    if size >= UNSCALED_FORCE_SHARE * weight:
        return None
    said = f"is in {u!r}, not N" if u else "has no unit"
    return (f"{path}: force channel {label} ({channel}) {said}, and its values reach only {size:.4g} "
            f"({100 * size / weight:.2g} % of the body weight of {body_mass_kg:g} kg in N, {weight:.0f} N): "
            f"raw, unscaled signal? give [force.scale] {channel} = <newtons per unit> (and [force.offset] "
            f"{channel} = <zero-load value> if needed) in subject.toml; the seat threshold p2 (N), invdyn and "
            f"simulate read it as newtons")


def emg_limit(unit: str, declared: float | None) -> float:
    """|EMG| above which a sample is impossible, in the channel's unit: the declared ADC range
    when the file gives one, else :data:`MAX_EMG_V` volts (inf for a unit that is not a volt)."""
    if declared is not None and np.isfinite(declared) and declared > 0:
        return float(declared)
    per = VOLTS_PER_UNIT.get(unit.strip().lower())
    return MAX_EMG_V / per if per else float("inf")


def coverage_warning(what: str, spans: dict[str, tuple[float, float]]) -> str | None:
    """A warning when the (start, end) spans (s) of named streams differ by more than
    :data:`COVERAGE_TOLERANCE_S` at either end, with every span and duration."""
    starts = [s for s, _ in spans.values()]
    ends = [e for _, e in spans.values()]
    if max(starts) - min(starts) <= COVERAGE_TOLERANCE_S and max(ends) - min(ends) <= COVERAGE_TOLERANCE_S:
        return None
    shown = "; ".join(f"{name} {s:.3f}–{e:.3f} s ({e - s:.3f} s)" for name, (s, e) in spans.items())
    common = max(0.0, min(ends) - max(starts))
    return (f"{what}: the streams cover different spans: {shown}; only the common {common:.3f} s "
            f"can be analysed (repetitions outside it are dropped)")


def fill_short_gaps(data: np.ndarray, time_s: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, int, int]:
    """Linear interpolation, per channel of ``data`` (T, C), of the interior NaN gaps lasting at
    most ``max_gap_s`` (missing samples × sample interval); longer gaps and gaps at either end
    stay NaN. Returns the filled copy, the number of gaps filled and of gaps left."""
    x = np.array(data, dtype=float, copy=True)
    one_d = x.ndim == 1
    if one_d:
        x = x[:, None]
    t = np.asarray(time_s, float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    filled = left = 0
    for j in range(x.shape[1]):
        missing = np.isnan(x[:, j])
        if not missing.any():
            continue
        starts, lengths = find_nan_runs(missing)
        inner = (starts > 0) & (starts + lengths < t.size)
        short = inner & (lengths * dt <= max_gap_s + 1e-9)
        filled += int(short.sum())
        left += int((~short).sum())
        if short.any():
            idx = np.concatenate([np.arange(s, s + n) for s, n in zip(starts[short], lengths[short])])
            good = ~missing
            x[idx, j] = np.interp(t[idx], t[good], x[good, j])
    return (x[:, 0] if one_d else x), filled, left
