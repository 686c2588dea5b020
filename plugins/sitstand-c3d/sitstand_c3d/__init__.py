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

from sitstand_cli.errors import SitstandError
from sitstand_cli.plugins import Importer
from sitstand_cli.recording import MarkerStream, Recording, Stream, unique_labels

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


def _floats(params: Mapping[str, Any], group: str, name: str) -> np.ndarray:
    """A numeric parameter as a 1-D float array (empty when absent)."""
    value = _param(params, group, name, None)
    if value is None:
        return np.zeros(0)
    try:
        return np.atleast_1d(np.asarray(value, float)).ravel()
    except (TypeError, ValueError):
        return np.zeros(0)


def _labels(params: Mapping[str, Any], group: str, count: int) -> list[str]:
    labels: list[str] = []
    for key in ("LABELS", "LABELS2", "LABELS3", "LABELS4"):
        labels.extend(str(x) for x in (_param(params, group, key, []) or []))
    labels = labels[:count]
    labels += [""] * (count - len(labels))
    return labels


def _raw_header(path: Path) -> tuple[bytes, str, bytes]:
    """The 512-byte header, the byte order and the processor byte of the parameter section."""
    with path.open("rb") as fh:
        head = fh.read(512)
        if len(head) < 512 or head[1] != 0x50:
            raise SitstandError(f"{path}: not a C3D file (bad header)")
        fh.seek(max(head[0] - 1, 0) * 512 + 3)
        processor = fh.read(1)
    order = ">" if processor == bytes([86]) else "<"  # 86: MIPS (big-endian); 84/85: Intel/DEC
    return head, order, processor


def _layout(path: Path, params: Mapping[str, Any]) -> dict[str, Any]:
    """Where the frames are and how many the header, the parameters and the file size give."""
    head, order, processor = _raw_header(path)
    n_points, analog_per_frame, first, last = struct.unpack(order + "HHHH", head[2:10])
    scale = float(np.atleast_1d(_param(params, "POINT", "SCALE", [-1.0]))[0])
    word = 4 if scale < 0 else 2
    data_start = int(np.atleast_1d(_param(params, "POINT", "DATA_START", [head[0] + 1]))[0])
    frame_bytes = (4 * n_points + analog_per_frame) * word
    return {"order": order, "processor": processor, "n_points": n_points, "analog_per_frame": analog_per_frame,
            "first": first, "last": last, "header_frames": last - first + 1, "word": word,
            "offset": (data_start - 1) * 512, "frame_bytes": frame_bytes}


def _declared_frames(params: Mapping[str, Any]) -> int | None:
    """The frame count of a file longer than a header can say: TRIAL:ACTUAL_END_FIELD (two
    16-bit words, low first) or POINT:LONG_FRAMES, when the writer gave one."""
    end = _param(params, "TRIAL", "ACTUAL_END_FIELD", None)
    start = _param(params, "TRIAL", "ACTUAL_START_FIELD", None)
    if end is not None and np.size(end) >= 2:
        e = np.asarray(end, np.int64).ravel()
        s0 = np.asarray(start, np.int64).ravel() if start is not None and np.size(start) >= 2 else np.array([1, 0])
        return int((e[0] & 0xFFFF) + ((e[1] & 0xFFFF) << 16)) - int((s0[0] & 0xFFFF) + ((s0[1] & 0xFFFF) << 16)) + 1
    long_frames = _param(params, "POINT", "LONG_FRAMES", None)
    if long_frames is not None and np.size(long_frames):
        return int(np.asarray(long_frames, float).ravel()[0])
    return None


def _frames_on_disk(path: Path, size: int, lay: dict[str, Any]) -> int:
    """Whole frames stored after the data start, without the zero bytes that pad the last 512-byte
    block (a frame lying in that block and made only of zero bytes is padding, not data)."""
    if lay["frame_bytes"] == 0:
        return 0
    n = max(size - lay["offset"], 0) // lay["frame_bytes"]
    with path.open("rb") as fh:
        while n > 0:
            start = lay["offset"] + (n - 1) * lay["frame_bytes"]
            if start < size - 512 - lay["frame_bytes"]:
                break
            fh.seek(start)
            if any(fh.read(lay["frame_bytes"])):
                break
            n -= 1
    return n


def _check_complete(path: Path, size: int, params: Mapping[str, Any], frames_read: int) -> int:
    """Refuse a truncated file; return the number of frames the file really holds.

    ezc3d reads a truncated C3D without complaint and shortens the data (it even rewrites
    POINT:FRAMES), so the frame count is taken from the raw 512-byte header and the file size
    is compared with the size that count implies. A header holds at most 65 535 frames: for a
    longer file (header last frame 65 535) the count is TRIAL:ACTUAL_END_FIELD or
    POINT:LONG_FRAMES when given, else the frames the file size holds; ezc3d (1.7) writes such
    files without either parameter and reads only their first 65 535 frames.
    """
    lay = _layout(path, params)
    n_frames = lay["header_frames"]
    if lay["last"] == 0xFFFF:  # frame count too large for the header
        declared = _declared_frames(params)
        n_frames = declared if declared is not None else _frames_on_disk(path, size, lay)
    expected = lay["offset"] + n_frames * lay["frame_bytes"]
    if size < expected or frames_read < min(n_frames, lay["header_frames"]):
        raise SitstandError(
            f"{path}: truncated C3D: the header announces {n_frames} frames "
            f"({expected} bytes) but the file has {size} bytes"
        )
    return n_frames


def _read_frames(path: Path, lay: dict[str, Any], n_frames: int, n_analog: int,
                 params: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All ``n_frames`` frames read straight from the file (for files longer than ezc3d reads),
    time first: point coordinates (F, P, 3) in file units, invalid samples (F, P) (residual
    word < 0), analogs (F·n, C) scaled as ezc3d scales them: (raw − OFFSET) · SCALE · GEN_SCALE."""
    if lay["processor"] == bytes([85]):
        raise SitstandError(f"{path}: a DEC-format C3D longer than 65 535 frames cannot be read: "
                            f"convert it to Intel format")
    dtype = np.dtype(lay["order"] + ("f4" if lay["word"] == 4 else "i2"))
    words = np.fromfile(path, dtype=dtype, count=n_frames * lay["frame_bytes"] // lay["word"],
                        offset=lay["offset"]).reshape(n_frames, -1)
    n_p = lay["n_points"]
    pts = words[:, :4 * n_p].reshape(n_frames, n_p, 4)
    xyz = pts[..., :3].astype(np.float64)
    invalid = pts[..., 3] < 0
    if lay["word"] == 2:  # integer format: coordinates × POINT:SCALE
        xyz *= abs(float(np.r_[_floats(params, "POINT", "SCALE"), 1.0][0]))
    per = lay["analog_per_frame"] // n_analog if n_analog else 0
    values = words[:, 4 * n_p:4 * n_p + per * n_analog].reshape(n_frames * per, n_analog).astype(np.float64)
    del words, pts
    if n_analog:
        def channel_param(name: str, default: float) -> np.ndarray:
            return np.r_[_floats(params, "ANALOG", name), np.full(n_analog, default)][:n_analog]

        gen = float(np.r_[_floats(params, "ANALOG", "GEN_SCALE"), 1.0][0])
        values -= channel_param("OFFSET", 0.0)
        values *= channel_param("SCALE", 1.0) * gen
    return xyz, invalid, values


def _analog_range(params: Mapping[str, Any], labels: list[str], n_analog: int) -> dict[str, float]:
    """Largest |value| each analog channel's ADC can give (ANALOG:BITS, OFFSET, SCALE,
    GEN_SCALE), in the channel's units; empty when the file does not declare BITS."""
    bits = _floats(params, "ANALOG", "BITS")
    if bits.size == 0 or not 1 <= bits[0] <= 32:
        return {}
    fmt = _param(params, "ANALOG", "FORMAT", None)
    unsigned = fmt is not None and len(fmt) > 0 and str(fmt[0]).strip().upper() == "UNSIGNED"
    lo, hi = (0.0, 2.0 ** bits[0] - 1) if unsigned else (-(2.0 ** (bits[0] - 1)), 2.0 ** (bits[0] - 1) - 1)
    scale = _floats(params, "ANALOG", "SCALE")
    offset = _floats(params, "ANALOG", "OFFSET")
    gen = float(np.r_[_floats(params, "ANALOG", "GEN_SCALE"), 1.0][0])
    out = {}
    for j, label in enumerate(labels[:n_analog]):
        sc = scale[j] if j < scale.size else 1.0
        off = offset[j] if j < offset.size else 0.0
        out[label] = float(max(abs(lo - off), abs(hi - off)) * abs(sc * gen))
    return out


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
        try:
            c3d = ezc3d.c3d(str(path))
        except Exception as exc:
            raise SitstandError(f"{path}: not a readable C3D file ({exc})") from None
        params = c3d["parameters"]
        header = c3d["header"]
        first = int(header["points"]["first_frame"])  # 0-based in ezc3d
        points = c3d["data"]["points"]
        analogs = c3d["data"]["analogs"]
        n_frames = points.shape[-1] if points.shape[1] else analogs.shape[-1]
        n_file = _check_complete(path, size, params, n_frames)
        rec = Recording(path=path)
        n_points, n_analog = points.shape[1], analogs.shape[1]
        if n_file > n_frames:  # ezc3d stopped at the header's 65 535 frames: read them all
            del c3d, points, analogs
            xyz, invalid, values = _read_frames(path, _layout(path, params), n_file, n_analog, params)
            rate = float(np.atleast_1d(_param(params, "POINT", "RATE", [0.0]))[0]) or 1.0
            rec.warnings.append(
                f"{path.name}: the header says {n_frames} frames ({n_frames / rate:.3f} s: the most a C3D header "
                f"can hold) but the file holds {n_file} ({n_file / rate:.3f} s); all {n_file} frames read")
        elif n_file < n_frames:
            raise SitstandError(f"{path}: ezc3d read {n_frames} frames but the file holds {n_file}")
        else:
            xyz = np.ascontiguousarray(points[:3].transpose(2, 1, 0), dtype=np.float64)
            residuals = c3d["data"].get("meta_points", {}).get("residuals")
            invalid = residuals[0].T < 0 if residuals is not None and residuals.size else None
            values = np.ascontiguousarray(analogs[0].T, dtype=np.float64)
            del c3d, points, analogs
        point_rate = float(np.atleast_1d(_param(params, "POINT", "RATE", [0.0]))[0])
        if n_points:
            if point_rate <= 0:
                raise SitstandError(f"{path}: POINT:RATE is {point_rate}, expected a positive rate")
            unit = str((_param(params, "POINT", "UNITS", ["mm"]) or ["mm"])[0]).strip("\x00 ").lower()
            if unit not in _LENGTH_TO_M:
                raise SitstandError(f"{path}: POINT:UNITS is {unit!r}, expected mm, cm or m")
            labels, notes = unique_labels(_labels(params, "POINT", n_points), "marker_")
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            xyz *= _LENGTH_TO_M[unit]
            if invalid is not None:
                xyz[invalid] = np.nan
            time = (first + np.arange(xyz.shape[0])) / point_rate
            rec.markers = MarkerStream(point_rate, time, xyz, labels)

        if n_analog:
            analog_rate = float(np.atleast_1d(_param(params, "ANALOG", "RATE", [0.0]))[0])
            if analog_rate <= 0:
                raise SitstandError(f"{path}: ANALOG:RATE is {analog_rate}, expected a positive rate")
            labels, notes = unique_labels(_labels(params, "ANALOG", n_analog), "analog_")
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            units = [str(u).strip() for u in (_param(params, "ANALOG", "UNITS", []) or [])]
            units = (units + [""] * n_analog)[:n_analog]
            start = first / point_rate if point_rate > 0 else 0.0
            time = start + np.arange(values.shape[0]) / analog_rate
            rec.analogs = Stream(analog_rate, time, values, labels, units)
            analog_range = _analog_range(params, labels, n_analog)

        rec.metadata = {
            "format": "c3d",
            "frames": int(n_file),
            "analog_range": analog_range if n_analog else {},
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
