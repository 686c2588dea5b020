"""sitstand importer for C3D files, on ezc3d.

* points in metres (POINT:UNITS honoured: mm, cm or m), NaN where the file marks a sample
  invalid (residual < 0) or the marker is missing;
* analog channels with ANALOG:SCALE, OFFSET and GEN_SCALE applied (ezc3d does this), in the
  units of ANALOG:UNITS; force-plate channels stay channels (their FORCE_PLATFORM parameters
  are kept in the recording's metadata);
* time in seconds from the recording start: sample i of a file whose first frame is f (1-based
  in the C3D header) is at (f − 1 + i) / rate;
* blank and duplicate labels are made unique, with a warning each.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from sitstand_cli.errors import SitstandError, one_line
from sitstand_cli.plugins import Importer
from sitstand_cli.recording import MarkerStream, Recording, Stream, infinite_to_nan, non_finite_notes, unique_labels

try:
    __version__ = version("sitstand-c3d")
except PackageNotFoundError:  # pragma: no cover
    __version__ = "0.0.0+unknown"

_LENGTH_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "": 1e-3}


def _param(params: Mapping[str, Any], group: str, name: str, default: Any = None) -> Any:
    try:
        return params[group][name]["value"]
    except KeyError:
        return default


def _labels(params: Mapping[str, Any], group: str, count: int) -> list[str]:
    labels: list[str] = []
    for key in ("LABELS", "LABELS2", "LABELS3", "LABELS4"):
        labels.extend(str(x) for x in (_param(params, group, key, []) or []))
    labels = labels[:count]
    labels += [""] * (count - len(labels))
    return labels


_TYPE_SIZE = {-1: 1, 1: 1, 2: 2, 4: 4}
_SCALARS = {"USED", "RATE", "SCALE", "DATA_START", "FRAMES", "RATIO", "GEN_SCALE"}


def _check_structure(path: Path, size: int) -> None:
    """Refuse a C3D whose header or parameter section is malformed, before ezc3d reads it.

    ezc3d trusts these fields and can crash the process (not raise) on a damaged file: a
    parameter of a group that does not exist, a dimension count beyond the record, a missing
    ANALOG:SCALE or OFFSET, fewer scale factors than channels. So the parameter section is walked
    here as the C3D format defines it (records of name, group id, offset to the next record, type,
    dimensions, data, description), every record checked to lie inside the section, and the
    parameters that the reading depends on checked to exist with enough values.
    """
    with path.open("rb") as fh:
        head = fh.read(512)
        if len(head) < 512 or head[1] != 0x50:
            raise SitstandError(f"{path}: not a C3D file (bad header)")
        first_block = head[0]
        if first_block < 2 or first_block * 512 > size:
            raise SitstandError(f"{path}: damaged C3D header: parameter section at block {first_block} "
                                f"(the file has {size // 512} blocks)")
        fh.seek((first_block - 1) * 512)
        start = fh.read(4)
        if len(start) < 4 or start[3] not in (84, 85, 86):
            raise SitstandError(f"{path}: damaged C3D parameter section: processor type "
                                f"{start[3] if len(start) == 4 else '?'} (expected 84, 85 or 86)")
        n_blocks = start[2]
        section = start + fh.read(max(n_blocks, 1) * 512 - 4)
    order = ">" if start[3] == 86 else "<"
    end = len(section)
    groups: dict[int, str] = {}
    params: list[tuple[int, str, int, list[int], bytes, int]] = []  # group id, name, type, dims, data, at
    i = 4
    while i + 2 <= end:
        name_len, gid = struct.unpack("bb", section[i:i + 2])
        if name_len == 0 or gid == 0:
            break
        n = abs(name_len)
        at = (first_block - 1) * 512 + i
        if i + 4 + n > end:
            raise SitstandError(f"{path}: damaged C3D parameter section: record at byte {at} runs past the section")
        name = section[i + 2:i + 2 + n]
        if not all(32 <= c < 127 for c in name) or name[:1] == b" ":
            raise SitstandError(f"{path}: damaged C3D parameter section: record at byte {at} has the name {name!r}")
        off_at = i + 2 + n
        (offset,) = struct.unpack(order + "h", section[off_at:off_at + 2])
        nxt = off_at + offset if offset else end
        if offset < 0 or nxt > end or (offset and nxt <= off_at):
            raise SitstandError(f"{path}: damaged C3D parameter section: record {name.decode()!r} at byte {at} "
                                f"points outside the section")
        if gid < 0:
            if off_at + 3 > nxt or off_at + 3 + section[off_at + 2] > nxt:
                raise SitstandError(f"{path}: damaged C3D parameter section: group {name.decode()!r} at byte {at} "
                                    f"does not fit in its record")
            _check_description(path, name, section[off_at + 2], at)
            groups[-gid] = name.decode().upper()
        else:
            if off_at + 4 > nxt:
                raise SitstandError(f"{path}: damaged C3D parameter section: parameter {name.decode()!r} is cut short")
            kind = struct.unpack("b", section[off_at + 2:off_at + 3])[0]
            ndims = section[off_at + 3]
            if kind not in _TYPE_SIZE or ndims > 7:
                raise SitstandError(f"{path}: damaged C3D parameter section: parameter {name.decode()!r} has "
                                    f"type {kind} and {ndims} dimensions (expected type -1, 1, 2 or 4, ≤ 7 dimensions)")
            dims = list(section[off_at + 4:off_at + 4 + ndims])
            count = int(np.prod(dims)) if dims else 1
            data_at = off_at + 4 + ndims
            data_end = data_at + count * _TYPE_SIZE[kind]
            if data_end + 1 > nxt or data_end + 1 + section[data_end] > nxt:
                raise SitstandError(f"{path}: damaged C3D parameter section: parameter {name.decode()!r} "
                                    f"({'×'.join(map(str, dims)) or 'scalar'}) does not fit in its record")
            _check_description(path, name, section[data_end], at)
            params.append((gid, name.decode().upper(), kind, dims, section[data_at:data_end], at))
        if not offset:
            break
        i = nxt
    values: dict[tuple[str, str], tuple[int, list[int], bytes]] = {}
    for gid, name, kind, dims, data, at in params:
        if gid not in groups:
            raise SitstandError(f"{path}: damaged C3D parameter section: parameter {name!r} at byte {at} "
                                f"belongs to group {gid}, which does not exist")
        values[(groups[gid], name)] = (kind, dims, data)
    _check_required(path, values, order, head)


def _check_description(path: Path, name: bytes, length: int, at: int) -> None:
    # ezc3d takes the description's length as a signed byte: 128 or more crashes it
    if length > 127:
        raise SitstandError(f"{path}: damaged C3D parameter section: record {name.decode()!r} at byte {at} "
                            f"announces a {length}-byte description (at most 127 can be read)")


def _number_values(entry: tuple[int, list[int], bytes], order: str) -> list[float]:
    kind, _, data = entry
    code = {1: "b", 2: "h", 4: "f"}.get(kind)
    if code is None:
        return []
    n = len(data) // _TYPE_SIZE[kind]
    return list(struct.unpack(order + code * n, data[: n * _TYPE_SIZE[kind]]))


def _check_required(path: Path, values: dict[tuple[str, str], tuple[int, list[int], bytes]],
                    order: str, head: bytes) -> None:
    """The parameters ezc3d needs to read the data, with as many values as there are channels."""
    def numbers(group: str, name: str) -> list[float]:
        entry = values.get((group, name))
        if entry is None:
            raise SitstandError(f"{path}: damaged C3D: parameter {group}:{name} is missing")
        found = _number_values(entry, order)
        if not found:
            raise SitstandError(f"{path}: damaged C3D: parameter {group}:{name} holds no number")
        return found

    for (group, name), entry in values.items():  # counts and rates ezc3d reads as one number
        if name in _SCALARS and group in ("POINT", "ANALOG", "FORCE_PLATFORM", "ROTATION") and not _number_values(entry, order):
            raise SitstandError(f"{path}: damaged C3D: parameter {group}:{name} holds no number")
    n_points_header, analog_per_frame = struct.unpack(order + "HH", head[2:6])
    points_used = int(numbers("POINT", "USED")[0]) & 0xFFFF
    if points_used != n_points_header:
        raise SitstandError(f"{path}: damaged C3D: the header counts {n_points_header} points, "
                            f"POINT:USED says {points_used}")
    if points_used:
        numbers("POINT", "SCALE")
    if ("ANALOG", "USED") in values:
        analogs_used = int(numbers("ANALOG", "USED")[0]) & 0xFFFF
        if analogs_used:
            if analog_per_frame % analogs_used:
                raise SitstandError(f"{path}: damaged C3D: the header has {analog_per_frame} analog samples "
                                    f"per frame, not a multiple of ANALOG:USED = {analogs_used}")
            for name in ("SCALE", "OFFSET"):
                got = len(numbers("ANALOG", name))
                if got < analogs_used:
                    raise SitstandError(f"{path}: damaged C3D: ANALOG:{name} has {got} value(s) for "
                                        f"{analogs_used} channels")
            numbers("ANALOG", "GEN_SCALE")
    elif analog_per_frame:
        raise SitstandError(f"{path}: damaged C3D: the header has analog samples but there is no ANALOG:USED")


def _check_complete(path: Path, size: int, params: Mapping[str, Any], frames_read: int) -> None:
    """Refuse a truncated file.

    ezc3d reads a truncated C3D without complaint and shortens the data (it even rewrites
    POINT:FRAMES), so the frame count is taken from the raw 512-byte header and the file size
    is compared with the size that count implies.
    """
    with path.open("rb") as fh:
        head = fh.read(512)
        fh.seek(max(head[0] - 1, 0) * 512 + 3)
        processor = fh.read(1)
    if len(head) < 512 or head[1] != 0x50:
        raise SitstandError(f"{path}: not a C3D file (bad header)")
    order = ">" if processor == bytes([86]) else "<"  # 86: MIPS (big-endian); 84/85: Intel/DEC
    n_points, analog_per_frame, first, last = struct.unpack(order + "HHHH", head[2:10])
    if last == 0xFFFF:  # frame count too large for the header: the parameters hold it
        return
    n_frames = last - first + 1
    scale = float(np.atleast_1d(_param(params, "POINT", "SCALE", [-1.0]))[0])
    word = 4 if scale < 0 else 2
    data_start = int(np.atleast_1d(_param(params, "POINT", "DATA_START", [head[0] + 1]))[0])
    expected = (data_start - 1) * 512 + n_frames * (4 * n_points + analog_per_frame) * word
    if size < expected or frames_read < n_frames:
        raise SitstandError(
            f"{path}: truncated C3D: the header announces {n_frames} frames "
            f"({expected} bytes) but the file has {size} bytes"
        )


class C3DImporter(Importer):
    """Markers and analog channels from a C3D file."""

    name = "c3d"
    kinds = ("c3d",)

    def can_read(self, path: Path) -> bool:
        path = Path(path)
        if path.suffix.lower() != ".c3d":
            return False
        try:
            with path.open("rb") as fh:
                head = fh.read(2)
        except OSError:
            return True  # let read() report the problem
        return len(head) == 2 and head[1] == 0x50  # byte 2 of every C3D header is 80

    def read(self, path: Path, options: Mapping[str, Any] | None = None) -> Recording:
        import ezc3d

        path = Path(path)
        self.check_options(path, options)  # the C3D importer takes no options
        if not path.is_file():
            raise SitstandError(f"{path}: file not found")
        size = path.stat().st_size
        _check_structure(path, size)
        try:
            c3d = ezc3d.c3d(str(path))
        except Exception as exc:
            raise SitstandError(f"{path}: not a readable C3D file ({one_line(exc)})") from None
        params = c3d["parameters"]
        header = c3d["header"]
        first = int(header["points"]["first_frame"])  # 0-based in ezc3d
        points = c3d["data"]["points"]
        analogs = c3d["data"]["analogs"]
        n_frames = points.shape[-1] if points.shape[1] else analogs.shape[-1]
        _check_complete(path, size, params, n_frames)

        rec = Recording(path=path)
        point_rate = float(np.atleast_1d(_param(params, "POINT", "RATE", [0.0]))[0])
        n_points = points.shape[1]
        if n_points:
            if not 0 < point_rate < float("inf"):
                raise SitstandError(f"{path}: POINT:RATE is {point_rate}, expected a positive rate")
            unit = str((_param(params, "POINT", "UNITS", ["mm"]) or ["mm"])[0]).strip("\x00 ").lower()
            if unit not in _LENGTH_TO_M:
                raise SitstandError(f"{path}: POINT:UNITS is {unit!r}, expected mm, cm or m")
            labels, notes = unique_labels(_labels(params, "POINT", n_points), "marker_")
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            xyz = np.ascontiguousarray(points[:3].transpose(2, 1, 0), dtype=np.float64)
            xyz *= _LENGTH_TO_M[unit]
            residuals = c3d["data"].get("meta_points", {}).get("residuals")
            if residuals is not None and residuals.size:
                xyz[residuals[0].T < 0] = np.nan
            rec.warnings += infinite_to_nan(path.name, xyz, labels)
            time = (first + np.arange(xyz.shape[0])) / point_rate
            rec.markers = MarkerStream(point_rate, time, xyz, labels)

        n_analog = analogs.shape[1]
        if n_analog:
            analog_rate = float(np.atleast_1d(_param(params, "ANALOG", "RATE", [0.0]))[0])
            if not 0 < analog_rate < float("inf"):
                raise SitstandError(f"{path}: ANALOG:RATE is {analog_rate}, expected a positive rate")
            values = np.ascontiguousarray(analogs[0].T, dtype=np.float64)
            labels, notes = unique_labels(_labels(params, "ANALOG", n_analog), "analog_")
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            units = [str(u).strip() for u in (_param(params, "ANALOG", "UNITS", []) or [])]
            units = (units + [""] * n_analog)[:n_analog]
            start = first / point_rate if point_rate > 0 else 0.0
            time = start + np.arange(values.shape[0]) / analog_rate
            rec.warnings += non_finite_notes(path.name, values, labels, lambda row: f"t = {time[row]:.6g} s")
            rec.analogs = Stream(analog_rate, time, values, labels, units)

        rec.metadata = {
            "format": "c3d",
            "first_frame": first + 1,
            "point_rate_hz": point_rate,
            "manufacturer": _param(params, "MANUFACTURER", "SOFTWARE", None),
            "force_platform": {
                key: np.asarray(val["value"]).tolist()
                for key, val in params.get("FORCE_PLATFORM", {}).items()
                if isinstance(val, dict) and "value" in val and key in ("USED", "TYPE", "CHANNEL", "ORIGIN", "CORNERS")
            },
        }
        return rec
