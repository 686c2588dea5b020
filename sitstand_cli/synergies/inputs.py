"""Input of the synergy analysis: the repetitions' matrices checked (:func:`check_matrices`) and a
user's activation table read (:func:`read_activation_table`) and cut into matrices
(:func:`matrices_from_table`)."""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from sitstand_cli.textformat import sniff_delimited
from sitstand_cli.errors import SitstandError
from sitstand_cli.synergies._common import _muscle_list, _one_line, _prefix, _warn


@dataclass(frozen=True)
class CheckedMatrices:
    """Validated repetitions: ``matrices[r]`` is (muscles, samples_r), float64, ≥ 0."""

    matrices: list[np.ndarray]
    muscles: tuple[str, ...]
    warnings: list[str] = field(default_factory=list)


def _muscle_names(m: int, muscles: Sequence[str] | None) -> tuple[str, ...]:
    if muscles is None:
        return tuple(f"muscle{i}" for i in range(m))
    muscles = tuple(muscles)
    if len(muscles) != m:
        raise SitstandError(f"muscles: {len(muscles)} names given for matrices with {m} rows")
    return muscles


def check_matrices(
    matrices: Sequence[np.ndarray] | np.ndarray,
    *,
    muscles: Sequence[str] | None = None,
    clip_negative: bool = False,
    source: str | None = None,
) -> CheckedMatrices:
    """Validate a list of repetitions, each muscles × time.

    Raises SitstandError for: no repetition, a matrix that is not 2-D, different muscle counts,
    NaN or infinite values (naming the repetition and muscle), and negative values (naming the
    repetition and muscle, how many and the most negative) unless ``clip_negative`` — then they
    are set to 0 with a warning. A muscle whose row is all zero is warned about (its per-muscle
    r2 is undefined); the factorisation still works. ``source`` (e.g. the file name) is put in
    front of every message: ``"acts.csv: repetition 2, muscle TA: …"``.
    """
    pre = _prefix(source)
    if isinstance(matrices, np.ndarray) and matrices.ndim == 2:
        matrices = [matrices]
    mats = [np.array(m_, dtype=float) for m_ in matrices]
    if not mats:
        raise SitstandError(f"{pre}synergies: no repetition given (expected at least one muscles × time matrix)")
    for r, mat in enumerate(mats):
        if mat.ndim != 2:
            raise SitstandError(f"{pre}repetition {r}: expected a 2-D muscles × time matrix, got shape {mat.shape}")
    m = mats[0].shape[0]
    try:
        names = _muscle_names(m, muscles)
    except SitstandError as exc:
        raise SitstandError(f"{pre}{exc}") from None
    notes: list[str] = []
    raw = _raw_emg(mats)
    if raw is not None:
        if not clip_negative:
            raise SitstandError(f"{pre}{raw}: run 'sitstand filter' first (band-pass, rectification, envelope; "
                                "see docs/filtering_and_phases.md) and factorise the envelopes; --clip-negative would "
                                "zero half of each signal and leave one muscle per synergy")
        _warn(f"{pre}{raw}: clipping it (--clip-negative) keeps half of each signal; filter it first "
              "('sitstand filter') for envelopes", notes)
    for r, mat in enumerate(mats):
        if mat.shape[0] != m:
            raise SitstandError(f"{pre}repetition {r}: has {mat.shape[0]} muscles, repetition 0 has {m}")
        if mat.shape[1] < 2:
            raise SitstandError(f"{pre}repetition {r}: has {mat.shape[1]} samples, expected at least 2")
        bad = ~np.isfinite(mat)
        if bad.any():
            rows = np.flatnonzero(bad.any(axis=1))
            first = int(np.flatnonzero(bad[rows[0]])[0])
            raise SitstandError(
                f"{pre}repetition {r}, {_muscle_list(names, rows)}: {int(bad.sum())} NaN/infinite value(s) "
                f"(first at sample {first}); fill or drop them before the synergy analysis "
                "(--clip-negative / clip_negative only clips negative values, it does not replace NaN)"
            )
        neg = mat < 0
        if neg.any():
            count, worst = int(neg.sum()), float(mat.min())
            rows = np.flatnonzero(neg.any(axis=1))
            where = f"repetition {r}, {_muscle_list(names, rows)}"
            if not clip_negative:
                raise SitstandError(
                    f"{pre}{where}: {count} negative value(s) (most negative {worst:.4g}); NMF needs "
                    "non-negative activations (use --clip-negative / clip_negative=True to set them to 0)"
                )
            mat[neg] = 0.0
            _warn(f"{pre}{where}: clipped {count} negative value(s) to 0 (most negative {worst:.4g}; "
                  "--clip-negative / clip_negative)", notes)
        zero = np.flatnonzero(~mat.any(axis=1))
        for i in zero:
            _warn(f"{pre}repetition {r}, muscle {names[i]}: zero throughout; its per-muscle r2 is undefined", notes)
    return CheckedMatrices(matrices=mats, muscles=names, warnings=notes)


#: An activation table with at least this share of negative values, and a mean within this
#: fraction of its SD from zero, is raw (band-limited, zero-mean) EMG rather than envelopes.
RAW_EMG_NEGATIVE_SHARE = 0.25
RAW_EMG_MEAN_OVER_SD = 0.5


def _raw_emg(mats: Sequence[np.ndarray]) -> str | None:
    """Why the matrices look like raw EMG (a quarter or more of the values negative, their mean
    near zero against their SD), or None. Envelopes are ≥ 0 up to filter ringing."""
    shapes = {mat.shape[0] for mat in mats}
    if len(shapes) != 1 or any(mat.ndim != 2 for mat in mats):
        return None  # the checks below name the shape problem
    values = np.concatenate([mat[np.isfinite(mat)] for mat in mats])
    if values.size < 2:
        return None
    share = float((values < 0).mean())
    mean, sd = float(values.mean()), float(values.std())
    if share >= RAW_EMG_NEGATIVE_SHARE and sd > 0 and abs(mean) <= RAW_EMG_MEAN_OVER_SD * sd:
        return (f"this looks like raw (unfiltered) EMG, not activations: {100 * share:.0f} % of the values are "
                f"negative and their mean {mean:.4g} is near zero against their SD {sd:.4g}")
    return None


@dataclass(frozen=True)
class ActivationMatrices:
    """Matrices read from an activation table (see :func:`matrices_from_table`)."""

    matrices: list[np.ndarray]          #: one (muscles, samples) matrix per repetition
    muscles: tuple[str, ...]
    repetitions: list[object]           #: the repetition labels, in table order
    times: list[np.ndarray] | None      #: each repetition's time column, s (None without one)


TEXT_SUFFIXES: tuple[str, ...] = (".csv", ".tsv", ".txt")
PARQUET_SUFFIXES: tuple[str, ...] = (".parquet", ".pq")


def read_activation_table(path: str | Path) -> pd.DataFrame:
    """Read a user's activation table: one column per muscle, optional ``repetition`` and
    ``time`` columns (see :func:`matrices_from_table`).

    ``.csv``, ``.tsv`` and ``.txt`` are delimited text (UTF-8, optional BOM) whose delimiter —
    comma, semicolon or tab — and decimal mark (a decimal comma in semicolon- or tab-delimited
    text) are detected; ``.parquet``/``.pq`` are read with pyarrow. The file name is stored in
    ``frame.attrs["source"]``, which :func:`matrices_from_table` uses to label its messages.

    Every failure is a one-line SitstandError naming the file: missing file, unknown extension,
    not UTF-8 text, empty file or no data rows, unparsable text, corrupt Parquet.
    """
    path = Path(path)
    if not path.exists():
        raise SitstandError(f"{path}: activation table not found")
    if not path.is_file():
        raise SitstandError(f"{path}: activation table is not a file")
    suffix = path.suffix.lower()
    if suffix not in TEXT_SUFFIXES + PARQUET_SUFFIXES:
        known = ", ".join(TEXT_SUFFIXES + PARQUET_SUFFIXES)
        raise SitstandError(f"{path}: unknown activation table extension {path.suffix or '(none)'!r}; "
                            f"expected one of {known}")
    if path.stat().st_size == 0:
        raise SitstandError(f"{path}: the file is empty")
    if suffix in PARQUET_SUFFIXES:
        import pyarrow as pa

        try:
            frame = pd.read_parquet(path)
        except (pa.ArrowException, OSError, ValueError) as exc:  # ArrowInvalid is both of the first
            raise SitstandError(f"{path}: cannot read as Parquet ({_one_line(exc)})") from None
        meta = {}
    else:
        try:
            text = path.read_text(encoding="utf-8-sig")
        except UnicodeDecodeError as exc:
            raise SitstandError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
        if not text.strip():
            raise SitstandError(f"{path}: the file is empty")
        delimiter, decimal = sniff_delimited(text[:20000])
        try:
            frame = pd.read_csv(io.StringIO(text), sep=delimiter, decimal=decimal, engine="c")
        except (pd.errors.ParserError, ValueError) as exc:  # EmptyDataError is a ValueError
            raise SitstandError(f"{path}: cannot parse as delimited text ({_one_line(exc)})") from None
        meta = {"delimiter": delimiter, "decimal": decimal}
    if frame.empty:
        raise SitstandError(f"{path}: no data rows (expected one column per muscle and one row per sample)")
    frame.attrs.update({"source": str(path), **meta})
    return frame


def matrices_from_table(
    table: pd.DataFrame, *, muscles: Sequence[str] | None = None, source: str | None = None
) -> ActivationMatrices:
    """Split an activation table into muscles × time matrices, one per repetition.

    Args:
        table: one column per muscle (activation, ≥ 0), optional ``repetition`` column (one
            matrix per distinct value, in order of first appearance; without it the whole table
            is one repetition) and optional ``time`` column (s; rows are sorted by it).
        muscles: the muscle columns to use, in this order (default: every column except
            ``repetition`` and ``time``, in table order).
        source: label for the messages (default: ``table.attrs["source"]``, set by
            :func:`read_activation_table`, else "activation table").
    """
    if not isinstance(table, pd.DataFrame):
        raise SitstandError(f"activation table: expected a pandas DataFrame, got {type(table).__name__}")
    label = source or table.attrs.get("source") or "activation table"
    meta = {"repetition", "time"}
    cols = [c for c in table.columns if c not in meta] if muscles is None else list(muscles)
    missing = [c for c in cols if c not in table.columns]
    if missing:
        raise SitstandError(f"{label}: missing muscle column(s) {', '.join(map(str, missing))}")
    if not cols:
        raise SitstandError(f"{label}: no muscle column (expected one column per muscle)")
    nonnum = [c for c in cols if not pd.api.types.is_numeric_dtype(table[c])]
    if "time" in table.columns and not pd.api.types.is_numeric_dtype(table["time"]):
        nonnum.append("time")
    if nonnum:
        col = nonnum[0]
        bad = pd.to_numeric(table[col], errors="coerce").isna() & table[col].notna()
        first = (f" (first non-number {table[col][bad].iloc[0]!r} in data row {int(np.flatnonzero(bad.to_numpy())[0]) + 1})"
                 if bad.any() else "")
        raise SitstandError(f"{label}: column(s) {', '.join(map(str, nonnum))} are not numeric{first}")
    if "repetition" in table.columns:
        groups = [(k, g) for k, g in table.groupby("repetition", sort=False)]
    else:
        groups = [(0, table)]
    mats, labels, times = [], [], []
    for label, g in groups:
        if "time" in g.columns:
            g = g.sort_values("time", kind="stable")
            times.append(g["time"].to_numpy(dtype=float))
        mats.append(g[cols].to_numpy(dtype=float).T)
        labels.append(label)
    return ActivationMatrices(
        matrices=mats, muscles=tuple(map(str, cols)), repetitions=labels,
        times=times if "time" in table.columns else None,
    )


