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


def _labels(params: Mapping[str, Any], group: str, count: int) -> list[str]:
    labels: list[str] = []
    for key in ("LABELS", "LABELS2", "LABELS3", "LABELS4"):
        labels.extend(str(x) for x in (_param(params, group, key, []) or []))
    labels = labels[:count]
    labels += [""] * (count - len(labels))
    return labels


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
        _check_complete(path, size, params, n_frames)

        rec = Recording(path=path)
        point_rate = float(np.atleast_1d(_param(params, "POINT", "RATE", [0.0]))[0])
        n_points = points.shape[1]
        if n_points:
            if point_rate <= 0:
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
            time = (first + np.arange(xyz.shape[0])) / point_rate
            rec.markers = MarkerStream(point_rate, time, xyz, labels)

        n_analog = analogs.shape[1]
        if n_analog:
            analog_rate = float(np.atleast_1d(_param(params, "ANALOG", "RATE", [0.0]))[0])
            if analog_rate <= 0:
                raise SitstandError(f"{path}: ANALOG:RATE is {analog_rate}, expected a positive rate")
            values = np.ascontiguousarray(analogs[0].T, dtype=np.float64)
            labels, notes = unique_labels(_labels(params, "ANALOG", n_analog), "analog_")
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            units = [str(u).strip() for u in (_param(params, "ANALOG", "UNITS", []) or [])]
            units = (units + [""] * n_analog)[:n_analog]
            start = first / point_rate if point_rate > 0 else 0.0
            time = start + np.arange(values.shape[0]) / analog_rate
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
