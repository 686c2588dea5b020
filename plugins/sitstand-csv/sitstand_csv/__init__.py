"""sitstand importer for delimited text files.

Two layouts are read (see the README, "CSV layout"):

*Generic*: one header line of column names, then one row per sample. A column named ``time``
(also ``Time``, ``time_s``, ``t``, ``Time (s)``) gives the sample times in seconds (in
milliseconds when its header says so: ``time [ms]``, ``Time (ms)``, ``time_ms``); without one,
the rate must be given (option ``rate_hz``, from the subject file) and samples start at 0. Every
other column is a channel. A unit may follow a name in brackets (``Seat_Fz [N]`` or
``Seat_Fz (N)``) or be given by the option ``units`` (label → unit). The delimiter (comma,
semicolon, tab) and a decimal comma are detected. The rate is measured from the time column;
when the intervals vary by more than ``jitter_tolerance`` (relative, default 1 %) the file is
refused with the figure, unless ``resample=True`` (then channels are interpolated linearly onto
a regular grid at the median rate, and the recording says so).

*Vicon export*: sections headed ``Trajectories`` (markers, mm) or ``Devices`` (analog), each
with a rate line, a name line, a column line (``Frame, Sub Frame, …``) and a unit line. Time is
(Frame − 1) / frame rate + Sub Frame / rate, so it agrees with the C3D of the same trial.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sitstand_cli.errors import SitstandError, one_line
from sitstand_cli.plugins import Importer
from sitstand_cli.recording import MarkerStream, Recording, Stream, infinite_to_nan, non_finite_notes, unique_labels
from sitstand_cli.textformat import sniff_delimited

try:
    __version__ = version("sitstand-csv")
except PackageNotFoundError:  # pragma: no cover
    __version__ = "0.0.0+unknown"

_TIME_NAMES = {"time", "time_s", "time_ms", "t", "time (s)", "time [s]", "times"}
_TIME_TO_S = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "μs": 1e-6}
_UNIT_RE = re.compile(r"^(.*?)\s*[\[(]([^\])]*)[\])]\s*$")
_LENGTH_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def _split_unit(name: str) -> tuple[str, str]:
    m = _UNIT_RE.match(name)
    if m and m.group(1).strip():
        return m.group(1).strip(), m.group(2).strip()
    return name.strip(), ""


class CSVImporter(Importer):
    """Channels from delimited text: generic time-series CSV or Vicon's CSV export."""

    name = "csv"
    kinds = ("csv", "tsv", "txt")
    option_types = {"rate_hz": (int, float), "units": dict, "time_column": str, "resample": bool,
                    "jitter_tolerance": (int, float)}

    def read(self, path: Path, options: Mapping[str, Any] | None = None) -> Recording:
        path = Path(path)
        options = self.check_options(path, options)
        for key in ("rate_hz", "jitter_tolerance"):
            if key in options and not (options[key] > 0 if key == "rate_hz" else options[key] >= 0):
                raise SitstandError(f"{path}: option {key!r} = {options[key]!r}: expected a positive number")
        if not path.is_file():
            raise SitstandError(f"{path}: file not found")
        latin = None
        try:
            text = path.read_text(encoding="utf-8-sig")
        except UnicodeDecodeError as exc:
            raw = path.read_bytes()
            if b"\x00" in raw[:1 << 16]:  # NUL bytes: binary, not text in another encoding
                raise SitstandError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
            text = raw.decode("latin-1")  # every byte is a Latin-1 character (µV, mm/s² of older exports)
            latin = f"{path.name}: not UTF-8 (byte 0x{raw[exc.start]:02x} at {exc.start}): read as Latin-1"
        rec = self._read_text(path, text, options)
        if latin is not None:
            rec.warnings.append(latin)
            rec.metadata["text_encoding"] = "latin-1 (not UTF-8)"
        return rec

    def _read_text(self, path: Path, text: str, options: dict[str, Any]) -> Recording:
        if not text.strip():
            raise SitstandError(f"{path}: the file is empty")
        first = text.split("\n", 1)[0].split(",")[0].strip().strip('"')
        head = [ln.strip(" \t,\r").lower() for ln in text.splitlines()[:40]]
        if first.startswith("PathFileType") or "endheader" in head:
            raise SitstandError(f"{path}: an OpenSim file (.trc markers or .mot/.sto storage), not a CSV table: "
                                f"read it with the 'opensim' importer (distribution sitstand-opensim)")
        if first in ("Trajectories", "Devices", "Model Outputs", "Joints", "Segments"):
            return self._read_vicon(path, text)
        return self._read_generic(path, text, options)

    # -- generic layout ------------------------------------------------------------------
    def _read_generic(self, path: Path, text: str, options: dict[str, Any]) -> Recording:
        delimiter, decimal = sniff_delimited(text[:20000])
        try:
            frame = pd.read_csv(io.StringIO(text), sep=delimiter, decimal=decimal, engine="c")
        except (pd.errors.ParserError, ValueError) as exc:
            raise SitstandError(f"{path}: cannot parse as delimited text ({one_line(exc)})") from None
        if not isinstance(frame.index, pd.RangeIndex):
            # pandas takes a first data row with one field more than the header as an index
            raise SitstandError(f"{path}: line 2: {len(frame.columns) + 1} fields, but the header names "
                                f"{len(frame.columns)} columns")
        if frame.empty:
            raise SitstandError(f"{path}: no data rows")
        raw_names = [str(c) for c in frame.columns]
        names_units = [_split_unit(c) for c in raw_names]
        time_col = options.get("time_column")
        if time_col is None:
            time_col = next((raw for raw, (n, _) in zip(raw_names, names_units)
                             if raw.strip().lower() in _TIME_NAMES or n.lower() in _TIME_NAMES), None)
        elif time_col not in raw_names:
            raise SitstandError(f"{path}: time column {time_col!r} not found (columns: {', '.join(raw_names)})")
        given_units: Mapping[str, str] = options.get("units") or {}
        labels, units, columns = [], [], []
        for raw, (label, unit) in zip(raw_names, names_units):
            series = frame[raw]
            if not pd.api.types.is_numeric_dtype(series) or pd.api.types.is_bool_dtype(series):
                bad = series[pd.to_numeric(series, errors="coerce").isna() & series.notna()]
                row = int(bad.index[0]) + 2 if len(bad) else "?"
                raise SitstandError(
                    f"{path}: column {raw!r} line {row}: expected a number, found {bad.iloc[0]!r}"
                    if len(bad) else f"{path}: column {raw!r} is not numeric"
                )
            if raw == time_col:
                continue
            labels.append(label)
            units.append(given_units.get(label, unit))
            columns.append(series.to_numpy(dtype=np.float64))
        if not labels:
            raise SitstandError(f"{path}: no channel columns besides the time column")
        labels, notes = unique_labels(labels, "column_")
        rec = Recording(path=path, warnings=[f"{path.name}: {n}" for n in notes])
        data = np.column_stack(columns)
        rec.warnings += non_finite_notes(path.name, data, labels, lambda row: f"line {row + 2}")
        rate_opt = options.get("rate_hz")
        if time_col is not None:
            time = frame[time_col].to_numpy(dtype=np.float64) * _time_scale(path, time_col)
            rate, time, data, note = _regularise(path, time, data, options)
            if note:
                rec.warnings.append(note)
            if rate_opt is not None and abs(float(rate_opt) - rate) > 1e-3 * rate:
                raise SitstandError(
                    f"{path}: the time column gives {rate:.6g} Hz but the subject file says "
                    f"rate_hz = {rate_opt}"
                )
        elif rate_opt is not None:
            rate = float(rate_opt)
            if not rate > 0:
                raise SitstandError(f"{path}: rate_hz must be positive, got {rate_opt}")
            time = np.arange(data.shape[0]) / rate
        else:
            raise SitstandError(
                f"{path}: no time column (expected one named 'time') and no rate_hz given"
            )
        rec.analogs = Stream(rate, time, data, labels, units)
        rec.metadata = {"format": "csv", "delimiter": delimiter, "decimal": decimal,
                        "time_column": time_col}
        return rec

    # -- Vicon export ----------------------------------------------------------------------
    def _read_vicon(self, path: Path, text: str) -> Recording:
        lines = text.splitlines()
        rec = Recording(path=path, metadata={"format": "vicon-csv"})
        i = 0
        while i < len(lines):
            title = lines[i].split(",")[0].strip()
            if not title:
                i += 1
                continue
            if i + 4 >= len(lines):
                raise SitstandError(f"{path}: line {i + 1}: section {title!r} has no header lines")
            try:
                rate = float(lines[i + 1].split(",")[0])
            except ValueError:
                raise SitstandError(
                    f"{path}: line {i + 2}: expected the rate of section {title!r}, "
                    f"found {lines[i + 1][:40]!r}"
                ) from None
            names = next(csv.reader([lines[i + 2]]))
            columns = next(csv.reader([lines[i + 3]]))
            units = next(csv.reader([lines[i + 4]]))
            j = i + 5
            while j < len(lines) and lines[j].strip(", \t"):
                j += 1
            body = "\n".join(lines[i + 5:j])
            if not 0 < rate < math.inf:
                raise SitstandError(f"{path}: line {i + 2}: the rate of section {title!r} is {rate:g}, "
                                    f"expected a positive number")
            if len(columns) < 3 or [c.strip() for c in columns[:2]] != ["Frame", "Sub Frame"]:
                raise SitstandError(f"{path}: line {i + 4}: section {title!r}: expected the columns "
                                    f"'Frame, Sub Frame, …', found {lines[i + 3][:40]!r}")
            try:
                table = pd.read_csv(io.StringIO(body), header=None, names=range(len(columns)), engine="c")
                if not isinstance(table.index, pd.RangeIndex):  # a row longer than the column line
                    raise ValueError(f"a row has more fields than the {len(columns)} columns named")
                values = table.to_numpy(dtype=np.float64)
            except (pd.errors.ParserError, ValueError) as exc:
                raise SitstandError(f"{path}: section {title!r}: cannot parse the data ({one_line(exc)})") from None
            self._vicon_section(path, rec, title, rate, names, columns, units, values, i + 6)
            i = j
        if rec.markers is None and rec.analogs is None:
            raise SitstandError(f"{path}: no Trajectories or Devices section found")
        return rec

    def _vicon_section(self, path: Path, rec: Recording, title: str, rate: float,
                       names: list[str], columns: list[str], units: list[str],
                       values: np.ndarray, first_line: int) -> None:
        if values.shape[0] == 0:
            raise SitstandError(f"{path}: section {title!r} has no data rows")
        frame, sub = values[:, 0], values[:, 1]
        data = values[:, 2:]
        counters = np.column_stack([frame, sub])
        wrong = ~np.isfinite(counters) | (counters != np.round(counters)) | (counters < [1, 0])
        if wrong.any():
            row = int(np.flatnonzero(wrong.any(axis=1))[0])
            raise SitstandError(f"{path}: line {first_line + row}: section {title!r}: Frame and Sub Frame must be "
                                f"whole numbers (≥ 1 and ≥ 0), found {frame[row]:g} and {sub[row]:g}")
        if title == "Trajectories":
            n = data.shape[1] // 3
            labels = [(names[2 + 3 * k] if 2 + 3 * k < len(names) else "").strip()
                      for k in range(n)]
            labels, notes = unique_labels(labels, "marker_")
            rec.warnings += [f"{path.name}: {x}" for x in notes]
            unit = (units[2] if len(units) > 2 else "mm").strip() or "mm"
            if unit not in _LENGTH_TO_M:
                raise SitstandError(f"{path}: Trajectories unit {unit!r}: expected mm, cm or m")
            xyz = data[:, : 3 * n].reshape(-1, n, 3) * _LENGTH_TO_M[unit]
            rec.warnings += infinite_to_nan(path.name, xyz, labels)
            time = (frame - 1) / rate
            _increasing(path, title, time, first_line)
            rec.markers = MarkerStream(rate, time, xyz, labels)
        elif title == "Devices":
            per_frame = int(sub.max()) + 1
            chan = [c.strip() for c in columns[2:2 + data.shape[1]]]
            labels, notes = unique_labels(chan, "analog_")
            rec.warnings += [f"{path.name}: {x}" for x in notes]
            unit_list = [(units[2 + k] if 2 + k < len(units) else "").strip() for k in range(len(labels))]
            time = (frame - 1) / (rate / per_frame) + sub / rate if per_frame > 1 else (frame - 1) / rate
            _increasing(path, title, time, first_line)
            rec.warnings += non_finite_notes(path.name, data, labels, lambda row: f"line {first_line + row}")
            rec.analogs = Stream(rate, time, data, labels, unit_list)
            rec.metadata["devices"] = sorted({n for n in names[2:] if n.strip()})
        else:
            rec.warnings.append(f"{path.name}: section {title!r} skipped (not read by sitstand)")


def _increasing(path: Path, title: str, time: np.ndarray, first_line: int) -> None:
    """Vicon rows must move forward in time (Frame, then Sub Frame)."""
    back = np.flatnonzero(np.diff(time) <= 0)
    if back.size:
        row = int(back[0]) + 1
        raise SitstandError(f"{path}: line {first_line + row}: section {title!r}: Frame/Sub Frame repeat or go "
                            f"back (time {time[row - 1]:.9g} s, then {time[row]:.9g} s)")


def _time_scale(path: Path, column: str) -> float:
    """Seconds per unit of the time column: a unit in its header ('time [ms]', 'Time (s)') or
    a name ending in _ms / _s; no unit means seconds."""
    name, unit = _split_unit(column)
    if not unit:
        low = name.lower()
        unit = "ms" if low.endswith("_ms") else "s"
    scale = _TIME_TO_S.get(unit.strip().lower())
    if scale is None:
        raise SitstandError(f"{path}: time column {column!r}: unit {unit!r} not understood "
                            f"(expected s, ms or us)")
    return scale


def _regularise(path: Path, time: np.ndarray, data: np.ndarray,
                options: Mapping[str, Any]) -> tuple[float, np.ndarray, np.ndarray, str]:
    """Measure the rate from a time column; refuse or resample irregular sampling."""
    if time.size < 2:
        raise SitstandError(f"{path}: need at least two samples, found {time.size}")
    if not np.all(np.isfinite(time)):
        row = int(np.flatnonzero(~np.isfinite(time))[0]) + 2
        raise SitstandError(f"{path}: time column line {row}: not a number")
    dt = np.diff(time)
    if np.any(dt <= 0):
        k = int(np.flatnonzero(dt <= 0)[0])
        kind = "repeated" if dt[k] == 0 else "decreasing"
        raise SitstandError(
            f"{path}: time column line {k + 3}: {kind} time ({float(time[k]):.9g} s then {float(time[k + 1]):.9g} s); "
            f"expected strictly increasing times"
        )
    step = float(np.median(dt))
    jitter = float(np.max(np.abs(dt - step)) / step)
    tolerance = float(options.get("jitter_tolerance", 0.01))
    rate = 1.0 / step
    if jitter <= tolerance:
        # A regular file: keep its times, report the rate the intervals give.
        rate = (time.size - 1) / (time[-1] - time[0])
        return rate, time, data, ""
    if not options.get("resample", False):
        raise SitstandError(
            f"{path}: irregular sampling: intervals vary by up to {100 * jitter:.1f} % of the median "
            f"{1e3 * step:.4g} ms (tolerance {100 * tolerance:g} %); to interpolate, set resample = true "
            f"(subject.toml recording options, or 'sitstand ingest FILE --option resample=true')"
        )
    n = int(np.floor((time[-1] - time[0]) / step)) + 1
    grid = time[0] + np.arange(n) * step
    out = np.column_stack([np.interp(grid, time, data[:, c]) for c in range(data.shape[1])])
    note = (f"{path.name}: irregular sampling (intervals vary by {100 * jitter:.1f} %) resampled "
            f"linearly to {rate:.6g} Hz")
    return rate, grid, out, note
