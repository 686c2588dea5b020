"""sitstand importer for OpenSim's text formats: ``.trc`` markers and ``.mot``/``.sto`` storage.

*TRC* (marker trajectories): ``PathFileType`` line, a line of header keys and one of their values
(``DataRate``, ``NumFrames``, ``NumMarkers``, ``Units`` …), a line ``Frame# Time <marker> …``, a
line ``X1 Y1 Z1 …``, then one row per frame. Tab- or comma-separated. An empty field is a gap
(NaN); a row that stops early (ragged, as some writers leave trailing gaps) is NaN to its end.
Positions are converted to metres from ``Units`` (mm, cm, m).

*MOT/STO* (OpenSim storage): header lines up to ``endheader`` (a name, then ``key=value``:
``version``, ``nRows``, ``nColumns``, ``inDegrees`` …), a line of column labels starting with
``time``, then the rows. Tab-, comma- or space-separated. Every column becomes an analog channel
under its own label; units come from the OpenSim naming (``*_v[xyz]`` N, ``*_p[xyz]`` m,
``*torque*``/``*_moment`` N·m, ``*_force`` N, ``*_t[xyz]`` m, other columns of a coordinates
file deg or rad from ``inDegrees``). Values are kept as written (angles are not converted).

*Axes*: OpenSim's ground is y up (x forward, z to the right); sitstand's (SPEC §3) is z up. With
the default option ``up_axis = "y"`` every marker and every 3-vector of ground reaction data
(``<p>v[xyz]``, ``<p>p[xyz]``, ``<p>torque_[xyz]``, ``<p>moment_[xyz]``) is rotated by +90°
about x: (x, y, z) → (x, −z, y), so ``ground_force_vz`` is the vertical force in sitstand.
Generalised coordinates and forces (``pelvis_tx``, ``knee_angle_r_moment`` …) are never rotated.
Give ``up_axis = "z"`` for a file already in z-up lab axes.

*Time*: the rate is ``DataRate`` (TRC) or the mean interval of the ``time`` column (MOT/STO); the
times are the regular grid from the first time at that rate. Files print times rounded (60 Hz
as 0.017, 0.033 …), so a row may differ from the grid by up to half a sample; more than that is
irregular sampling and an error naming the line.

Malformed files (truncated, ragged beyond the declared columns, a count that disagrees with the
header, text where a number belongs) are refused with one line naming the file and the line.
"""

from __future__ import annotations

import io
import re
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sitstand_cli.errors import SitstandError
from sitstand_cli.plugins import Importer
from sitstand_cli.textformat import read_text
from sitstand_cli.recording import MarkerStream, Platform, Recording, Stream, infinite_to_nan, non_finite_notes, unique_labels

try:
    __version__ = version("sitstand-opensim")
except PackageNotFoundError:  # pragma: no cover
    __version__ = "0.0.0+unknown"

_LENGTH_TO_M = {"mm": 1e-3, "millimeters": 1e-3, "cm": 1e-2, "centimeters": 1e-2, "m": 1.0, "meters": 1.0}
#: Ground-frame 3-vectors of OpenSim's external-load naming: prefix + component (a side or plate
#: token may stand between ``torque_``/``moment_`` and the axis: OpenCap's ``ground_torque_r_x``).
_VECTOR_RE = re.compile(r"^(?P<prefix>.*(?:_v|_p|torque_(?:[a-z0-9]+_)?|moment_(?:[a-z0-9]+_)?))(?P<axis>[xyz])$")
#: The parts of a ground-reaction group (one plate or one foot): its force ``…force_[side_]v[xyz]``,
#: point of application ``…force_[side_]p[xyz]`` and torque ``…torque_[side_][xyz]``. The group
#: key is (what precedes ``force_``/``torque_``, the side token): ``ground_force_r_vx`` and
#: ``ground_torque_r_x`` → ("ground_", "r_"); gait2354's ``1_ground_force_vx`` → ("1_ground_", "").
_GRF_RE = {
    "v": re.compile(r"^(?P<pre>.*)force_(?P<side>(?:[a-z0-9]+_)?)v(?P<axis>[xyz])$"),
    "p": re.compile(r"^(?P<pre>.*)force_(?P<side>(?:[a-z0-9]+_)?)p(?P<axis>[xyz])$"),
    "torque": re.compile(r"^(?P<pre>.*)torque_(?P<side>(?:[a-z0-9]+_)?)(?P<axis>[xyz])$"),
}
#: Below this vertical load, N, a ground-reaction group's point of application is undefined (NaN),
#: as the C3D importer's plates (``sitstand_c3d.COP_MIN_N``).
GRF_COP_MIN_N = 10.0
#: Margin around a ground-reaction group's loaded points of application that makes its virtual
#: plate outline (m): the file gives no plate corners.
GRF_OUTLINE_MARGIN_M = 0.10
#: Rotation y-up → z-up as column permutation and signs: new (x, y, z) = (x, −z, y).
_Y_UP_TO_Z_UP = ((0, 1.0), (2, -1.0), (1, 1.0))


def _unit(label: str, in_degrees: bool | None) -> str:
    """The unit of a storage column from OpenSim's naming conventions ('' when unknown)."""
    name = label.lower()
    if re.search(r"_v[xyz]$", name) or name.endswith("_force") or re.search(r"force_[xyz]$", name):
        return "N"
    if re.search(r"(torque|moment)(_[a-z0-9]+)?(_[xyz])?$", name):
        return "N·m"
    if re.search(r"_p[xyz]$", name) or re.search(r"_t[xyz]$", name) or "trans" in name:
        return "m"
    if name.endswith("_activation") or name.endswith("activation"):
        return ""
    if in_degrees is None:
        return ""
    return "deg" if in_degrees else "rad"


def _delimiter(line: str) -> str | None:
    """Tab or comma when the line has one; None means runs of whitespace."""
    if "\t" in line:
        return "\t"
    if "," in line:
        return ","
    return None


def _split(line: str, delimiter: str | None) -> list[str]:
    line = line.rstrip("\r\n")
    return line.split(delimiter) if delimiter else line.split()


def _read_text(path: Path) -> tuple[str, bool]:
    """The file's text, and whether it was not UTF-8 (then read as Latin-1)."""
    if not path.is_file():
        raise SitstandError(f"{path}: file not found")
    try:
        text, latin = read_text(path)
    except OSError as exc:  # pragma: no cover
        raise SitstandError(f"{path}: cannot read ({exc})") from None
    if not text.strip():
        raise SitstandError(f"{path}: the file is empty")
    return text, latin


def _table(path: Path, text: str, first_line: int, n_columns: int, delimiter: str | None,
           what: str) -> tuple[np.ndarray, np.ndarray]:
    """Rows from line ``first_line`` (1-based) on as a float array (rows, n_columns), and each row's
    line number. Empty fields and short rows are NaN; blank lines are skipped; a row with more
    fields than ``n_columns`` (a trailing delimiter allowed) or a field that is not a number is
    one error naming the line."""
    body = "\n".join(text.splitlines()[first_line - 1:])
    sep = delimiter if delimiter else r"\s+"
    kwargs = dict(sep=sep, header=None, names=range(n_columns + 1), skip_blank_lines=False,
                  engine="c" if delimiter else "python")
    try:
        try:  # numbers throughout: the fast path
            frame = pd.read_csv(io.StringIO(body), dtype=np.float64, **kwargs)
            text_cells = None
        except pd.errors.ParserError:
            raise
        except ValueError:  # some field is not a number: read as text to say which
            frame = pd.read_csv(io.StringIO(body), dtype=str, keep_default_na=False, na_values=[""], **kwargs)
            text_cells = frame
    except pd.errors.ParserError as exc:
        m = re.search(r"Expected \d+ fields in line (\d+), saw (\d+)", str(exc))
        if m:
            line = int(m.group(1)) + first_line - 1
            raise SitstandError(f"{path}: line {line}: {int(m.group(2))} fields, expected at most {n_columns} "
                                f"({what})") from None
        raise SitstandError(f"{path}: cannot parse the data ({' '.join(str(exc).split())})") from None
    lines = np.arange(len(frame)) + first_line
    extra = frame[n_columns].notna().to_numpy()
    if extra.any():
        k = int(np.flatnonzero(extra)[0])
        raise SitstandError(f"{path}: line {lines[k]}: {n_columns + 1} fields, expected at most {n_columns} ({what})")
    frame = frame.drop(columns=[n_columns])
    if text_cells is None:
        numbers = frame
    else:
        stripped = frame.apply(lambda col: col.str.strip())
        numbers = stripped.apply(lambda col: pd.to_numeric(col, errors="coerce"))
        bad = (numbers.isna() & stripped.notna() & (stripped != "")).to_numpy()
        if bad.any():
            k, c = (int(i[0]) for i in np.nonzero(bad))
            raise SitstandError(f"{path}: line {lines[k]}, column {c + 1}: expected a number, found {frame.iat[k, c]!r}")
    values = numbers.to_numpy(dtype=np.float64)
    blank = np.isnan(values).all(axis=1)
    return values[~blank], lines[~blank]


def _regular_time(path: Path, time: np.ndarray, lines: np.ndarray, rate_hz: float | None) -> tuple[float, np.ndarray]:
    """The rate and the regular time grid of a time column printed with rounding."""
    if time.size < 2:
        raise SitstandError(f"{path}: need at least two rows of data, found {time.size}")
    if np.isnan(time).any():
        k = int(np.flatnonzero(np.isnan(time))[0])
        raise SitstandError(f"{path}: line {lines[k]}: no time")
    if rate_hz is None:
        if not time[-1] > time[0]:
            raise SitstandError(f"{path}: line {lines[-1]}: the times do not increase")
        rate_hz = (time.size - 1) / (time[-1] - time[0])
    grid = time[0] + np.arange(time.size) / rate_hz
    with np.errstate(over="ignore"):  # an absurd rate (1e300 Hz) puts the rows infinitely many samples off
        off = np.abs(time - grid) * rate_hz
    if off.max() > 0.5:
        k = int(np.argmax(off > 0.5))
        raise SitstandError(
            f"{path}: line {lines[k]}: time {time[k]:.9g} s is {off[k]:.2g} samples from the regular "
            f"{rate_hz:.6g} Hz grid: expected regular sampling")
    return float(rate_hz), grid


class OpenSimImporter(Importer):
    """Markers from OpenSim ``.trc``; channels (GRF, coordinates, forces) from ``.mot``/``.sto``."""

    name = "opensim"
    kinds = ("trc", "mot", "sto")
    option_types = {"up_axis": str}

    def read(self, path: Path, options: Mapping[str, Any] | None = None) -> Recording:
        path = Path(path)
        options = self.check_options(path, options)
        up = options.get("up_axis", "y")
        if up not in ("y", "z"):
            raise SitstandError(f"{path}: option 'up_axis' = {up!r}: expected 'y' (OpenSim's ground) or 'z'")
        text, latin = _read_text(path)
        if path.suffix.lower() == ".trc" or text.lstrip().startswith("PathFileType"):
            rec = self._read_trc(path, text, up)
        else:
            rec = self._read_storage(path, text, up)
        if latin:
            rec.warnings.append(f"{path.name}: not UTF-8: read as Latin-1")
            rec.metadata["text_encoding"] = "latin-1 (not UTF-8)"
        return rec

    # -- TRC -------------------------------------------------------------------------------
    def _read_trc(self, path: Path, text: str, up: str) -> Recording:
        lines = text.splitlines()
        if len(lines) < 5 or not lines[0].startswith("PathFileType"):
            raise SitstandError(f"{path}: line 1: expected 'PathFileType' and four header lines (an OpenSim .trc file)")
        delimiter = _delimiter(lines[0])
        keys = [k.strip() for k in _split(lines[1], delimiter)]
        values = [v.strip() for v in _split(lines[2], delimiter)]
        header = {k: v for k, v in zip(keys, values) if k}
        for key in ("DataRate", "NumFrames", "NumMarkers", "Units"):
            if not header.get(key):
                raise SitstandError(f"{path}: line 3: no value for {key} (header keys on line 2: {', '.join(k for k in keys if k)})")
        try:
            rate = float(header["DataRate"])
            n_frames = int(float(header["NumFrames"]))
            n_markers = int(float(header["NumMarkers"]))
        except ValueError:
            raise SitstandError(f"{path}: line 3: DataRate, NumFrames and NumMarkers must be numbers, found "
                                f"{header['DataRate']!r}, {header['NumFrames']!r}, {header['NumMarkers']!r}") from None
        if not 0 < rate < float("inf"):  # inf passed "> 0" and made every row "on the grid" (inf·0 = NaN)
            raise SitstandError(f"{path}: line 3: DataRate {rate:g}: expected a finite positive rate in Hz")
        unit = header["Units"].lower()
        if unit not in _LENGTH_TO_M:
            raise SitstandError(f"{path}: line 3: Units {header['Units']!r}: expected mm, cm or m")
        names = _split(lines[3], delimiter)
        if len(names) < 2 or names[0].strip().lower() not in ("frame#", "frame") or names[1].strip().lower() != "time":
            raise SitstandError(f"{path}: line 4: expected 'Frame#', 'Time' and the marker names")
        labels = [n.strip() for n in names[2::3]]
        while labels and not labels[-1]:
            labels.pop()
        if len(labels) != n_markers:
            raise SitstandError(f"{path}: line 4: {len(labels)} marker names, but NumMarkers on line 3 is {n_markers}")
        labels, notes = unique_labels(labels, "marker_")
        rec = Recording(path=path, warnings=[f"{path.name}: {n}" for n in notes])
        n_cols = 2 + 3 * n_markers
        data, rows = _table(path, text, 6, n_cols, delimiter,
                            f"Frame#, Time and X/Y/Z of the {n_markers} markers of NumMarkers")
        if data.shape[0] != n_frames:
            where = f"line {rows[-1]}" if rows.size else "line 6"
            raise SitstandError(f"{path}: {where}: the data end after {data.shape[0]} of the {n_frames} frames "
                                f"declared by NumFrames on line 3 (truncated file?)")
        frames = data[:, 0]
        if np.isnan(frames).any() or np.any(np.diff(frames) != 1):
            k = int(np.flatnonzero(np.isnan(frames[1:]) | (np.diff(frames) != 1))[0]) + 1 if frames.size > 1 else 0
            raise SitstandError(f"{path}: line {rows[k]}: frame number {frames[k]:g} does not follow the previous row")
        _, time = _regular_time(path, data[:, 1], rows, rate)
        xyz = data[:, 2:].reshape(-1, n_markers, 3) * _LENGTH_TO_M[unit]
        if up == "y":
            xyz = np.stack([sign * xyz[..., axis] for axis, sign in _Y_UP_TO_Z_UP], axis=-1)
        gaps = int(np.isnan(xyz).any(axis=2).sum())
        if gaps:
            rec.warnings.append(f"{path.name}: {gaps} marker samples missing (empty fields), stored as NaN")
        rec.warnings += infinite_to_nan(path.name, xyz, labels)  # ±inf (or a number beyond 1e308): missing
        rec.markers = MarkerStream(rate, time, xyz, labels)
        rec.metadata = {"format": "trc", "header": header, "up_axis": up,
                        "axes": "rotated y-up -> z-up: (x, y, z) -> (x, -z, y)" if up == "y" else "as in the file",
                        "first_frame": int(frames[0])}
        return rec

    # -- MOT / STO ---------------------------------------------------------------------------
    def _read_storage(self, path: Path, text: str, up: str) -> Recording:
        lines = text.splitlines()
        end = next((i for i, ln in enumerate(lines) if ln.strip(" \t,").lower() == "endheader"), None)
        if end is None:
            raise SitstandError(f"{path}: no 'endheader' line: expected an OpenSim .mot/.sto header")
        header: dict[str, str] = {}
        for ln in lines[:end]:
            key, sep, value = ln.strip(" \t,").partition("=")
            if sep:
                header[key.strip()] = value.strip()
        label_at = end + 1
        while label_at < len(lines) and not lines[label_at].strip(" \t,"):
            label_at += 1
        if label_at >= len(lines):
            raise SitstandError(f"{path}: line {end + 1}: no column labels after 'endheader'")
        delimiter = _delimiter(lines[label_at])
        raw = [c.strip() for c in _split(lines[label_at], delimiter)]
        while raw and not raw[-1]:
            raw.pop()
        if not raw or raw[0].lower() != "time":
            raise SitstandError(f"{path}: line {label_at + 1}: expected column labels starting with 'time', found {raw[:1]}")
        if "nColumns" in header:
            try:
                declared = int(header["nColumns"])
            except ValueError:
                raise SitstandError(f"{path}: header nColumns={header['nColumns']!r}: expected a whole number") from None
            if declared != len(raw):
                raise SitstandError(f"{path}: line {label_at + 1}: {len(raw)} column labels, but the header says nColumns={declared}")
        in_degrees = None
        if "inDegrees" in header:
            flag = header["inDegrees"].lower()
            if flag not in ("yes", "no"):
                raise SitstandError(f"{path}: header inDegrees={header['inDegrees']!r}: expected yes or no")
            in_degrees = flag == "yes"
        data, rows = _table(path, text, label_at + 2, len(raw), delimiter, f"the {len(raw)} labelled columns")
        if "nRows" in header:
            try:
                n_rows = int(header["nRows"])
            except ValueError:
                raise SitstandError(f"{path}: header nRows={header['nRows']!r}: expected a whole number") from None
            if data.shape[0] != n_rows:
                where = f"line {rows[-1]}" if rows.size else f"line {label_at + 2}"
                raise SitstandError(f"{path}: {where}: the data end after {data.shape[0]} of the {n_rows} rows "
                                    f"declared by nRows (truncated file?)")
        rate, time = _regular_time(path, data[:, 0], rows, None)
        labels, notes = unique_labels(raw[1:], "column_")
        rec = Recording(path=path, warnings=[f"{path.name}: {n}" for n in notes])
        values = data[:, 1:].copy()
        units = [_unit(lab, in_degrees) for lab in labels]
        rotated: list[str] = []
        if up == "y":
            vectors: dict[str, dict[str, int]] = {}
            for j, lab in enumerate(labels):
                m = _VECTOR_RE.match(lab)
                if m:
                    vectors.setdefault(m.group("prefix"), {})[m.group("axis")] = j
            for prefix, cols in vectors.items():
                if set(cols) != {"x", "y", "z"}:
                    continue
                idx = [cols[a] for a in "xyz"]
                old = values[:, idx].copy()
                for new, (axis, sign) in zip(idx, _Y_UP_TO_Z_UP):
                    values[:, new] = sign * old[:, axis]
                rotated.append(prefix)
        rec.warnings += non_finite_notes(path.name, values, labels, lambda row: f"line {rows[row]}")
        rec.analogs = Stream(rate, time, values, labels, units)
        rec.platforms = _grf_platforms(labels, values, rate, time)
        rec.metadata = {"format": path.suffix.lower().lstrip(".") or "sto", "header": header,
                        "name": lines[0].strip(" \t,") if "=" not in lines[0] else "",
                        "up_axis": up, "rotated_vectors": rotated,
                        "axes": ("vectors rotated y-up -> z-up: (x, y, z) -> (x, -z, y)" if rotated else "as in the file")}
        if rec.platforms:
            rec.metadata["ground_reactions"] = {
                str(p.number): {"columns": p.channels,
                                "what": "virtual plate: force, point and torque columns of the file; outline = "
                                        f"the loaded points ± {GRF_OUTLINE_MARGIN_M:g} m"} for p in rec.platforms}
        return rec


def _grf_platforms(labels: list[str], values: np.ndarray, rate_hz: float, time_s: np.ndarray) -> list[Platform]:
    """Each ground-reaction group of a storage file (``ground_force_r_v[xyz]`` with
    ``ground_force_r_p[xyz]`` and optionally ``ground_torque_r_[xyz]``; gait2354's
    ``ground_force_v[xyz]``, ``1_ground_force_v[xyz]`` …) as a force platform, numbered from 1 in
    column order, in z-up axes (``values`` already rotated): the force on the body, the point of
    application as the centre of pressure (NaN below :data:`GRF_COP_MIN_N` of vertical load), the
    torque's vertical component as the free moment. A group whose point columns are absent or
    zero throughout while it carries load, with all three torques, gives its force at the ground
    origin and the torque about it (OpenSim's external load with ``point = 0``): the centre of
    pressure on the floor (z = 0) is then x = −M_y / F_z, y = M_x / F_z, and the free moment
    M_z − (x F_y − y F_x). The file has no plate corners: the outline is the bounding box of the
    loaded points ± :data:`GRF_OUTLINE_MARGIN_M`, at their median height (horizontal, so the
    platform code takes its normal as lab +z). Groups without all three force columns, or without
    either all three point or all three torque columns, are not platforms (they stay analog
    channels)."""
    groups: dict[tuple[str, str], dict[str, dict[str, int]]] = {}
    for j, lab in enumerate(labels):
        for part, regex in _GRF_RE.items():
            m = regex.match(lab.lower())
            if m:
                groups.setdefault((m.group("pre"), m.group("side")), {}).setdefault(part, {})[m.group("axis")] = j
                break
    plates: list[Platform] = []
    z = 2  # vertical: the complete vectors are z-up by now (rotated from y-up, or given so)
    full = {"x", "y", "z"}
    for key, parts in groups.items():
        has_point, has_torque = set(parts.get("p", {})) == full, set(parts.get("torque", {})) == full
        if set(parts.get("v", {})) != full or not (has_point or has_torque):
            continue
        force = values[:, [parts["v"][a] for a in "xyz"]]
        loaded = np.isfinite(force[:, z]) & (force[:, z] >= GRF_COP_MIN_N)
        point = values[:, [parts["p"][a] for a in "xyz"]].copy() if has_point else np.zeros_like(force)
        torque = values[:, [parts["torque"][a] for a in "xyz"]] if has_torque else np.full_like(force, np.nan)
        if has_torque and loaded.any() and not np.any(point[loaded]):  # force at the origin, torque about it
            with np.errstate(invalid="ignore", divide="ignore"):
                point = np.column_stack([-torque[:, 1] / force[:, z], torque[:, 0] / force[:, z], np.zeros(time_s.size)])
            free = torque[:, 2] - (point[:, 0] * force[:, 1] - point[:, 1] * force[:, 0])
        else:
            free = torque[:, 2].copy()
        point[~loaded] = np.nan
        free[~loaded] = np.nan
        seen = point[loaded]
        if seen.size:
            lo, hi = seen.min(axis=0) - GRF_OUTLINE_MARGIN_M, seen.max(axis=0) + GRF_OUTLINE_MARGIN_M
            height = float(np.median(seen[:, z]))
        else:
            lo, hi, height = np.full(3, -GRF_OUTLINE_MARGIN_M), np.full(3, GRF_OUTLINE_MARGIN_M), 0.0
        corners = np.array([[hi[0], hi[1], height], [lo[0], hi[1], height],
                            [lo[0], lo[1], height], [hi[0], lo[1], height]])
        columns = [labels[j] for part in ("v", "p", "torque") for j in parts.get(part, {}).values()]
        plates.append(Platform(number=len(plates) + 1, type=0, rate_hz=rate_hz, time_s=time_s, force_n=force,
                               cop_m=point, free_moment_nm=free, corners_m=corners, origin_m=np.zeros(3),
                               channels=columns, cop_min_n=GRF_COP_MIN_N))
    return plates
