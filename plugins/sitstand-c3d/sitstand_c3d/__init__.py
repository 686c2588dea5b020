"""sitstand importer for C3D files, on ezc3d.

* points in metres (POINT:UNITS honoured: mm, cm or m), NaN where the file marks a sample
  invalid (residual < 0) or the marker is missing;
* analog channels with ANALOG:SCALE, OFFSET and GEN_SCALE applied (ezc3d does this), in the
  units of ANALOG:UNITS; force-plate channels stay channels (their FORCE_PLATFORM parameters
  are kept in the recording's metadata);
* force platforms (FORCE_PLATFORM types 2–4, calibration matrix for type 4) also as forces:
  ezc3d's own computation (``extract_forceplat_data=True``), which is the force exerted on the
  body (ground reaction) in the lab axes; centre of pressure in metres, NaN while the plate
  carries less than :data:`COP_MIN_N`; free moment in N·m;
* model outputs (the labels listed in POINT:ANGLES, FORCES, MOMENTS, POWERS, SCALARS,
  REACTIONS — Plug-in-Gait and similar) are kept apart from the markers, in the file's units;
* events (EVENT group) in seconds on the recording's clock;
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
from sitstand_cli.recording import (Event, MarkerStream, ModelOutputs, Platform, Recording, Stream,
                                    unique_labels)

try:
    __version__ = version("sitstand-c3d")
except PackageNotFoundError:  # pragma: no cover
    __version__ = "0.0.0+unknown"

_LENGTH_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "": 1e-3}
_MOMENT_TO_NM = {"nmm": 1e-3, "nm": 1.0, "ncm": 1e-2}
#: POINT parameters that list model outputs, and the kind (and units parameter) of each.
MODEL_OUTPUT_GROUPS: dict[str, tuple[str, str | None]] = {
    "ANGLES": ("angle", "ANGLE_UNITS"),
    "FORCES": ("force", "FORCE_UNITS"),
    "MOMENTS": ("moment", "MOMENT_UNITS"),
    "POWERS": ("power", "POWER_UNITS"),
    "SCALARS": ("scalar", "SCALAR_UNITS"),
    "REACTIONS": ("reaction", None),
}
#: Below this load along the plate's normal, N, the centre of pressure is undefined (NaN).
COP_MIN_N = 10.0


def _param(params: Mapping[str, Any], group: str, name: str, default: Any = None) -> Any:
    try:
        return params[group][name]["value"]
    except KeyError:
        return default


def _array(params: Mapping[str, Any], group: str, name: str, dtype: Any = np.float64) -> np.ndarray:
    """A numeric parameter as an array (empty when absent)."""
    value = _param(params, group, name, None)
    return np.asarray([] if value is None else value, dtype=dtype)


def _labels(params: Mapping[str, Any], group: str, count: int) -> list[str]:
    labels: list[str] = []
    for key in ("LABELS", "LABELS2", "LABELS3", "LABELS4"):
        labels.extend(str(x) for x in (_param(params, group, key, []) or []))
    labels = labels[:count]
    labels += [""] * (count - len(labels))
    return labels


def _strings(params: Mapping[str, Any], group: str, key: str) -> list[str]:
    """A string parameter (and its KEY2, KEY3… continuations) as a list of stripped strings."""
    out: list[str] = []
    for k in (key, key + "2", key + "3", key + "4"):
        out.extend(str(x).strip("\x00 ") for x in (_param(params, group, k, []) or []))
    return out


def _events(params: Mapping[str, Any]) -> list[Event]:
    """The EVENT group: LABELS, TIMES (minutes, seconds), CONTEXTS, DESCRIPTIONS."""
    used_value = _array(params, "EVENT", "USED", int).ravel()
    used = int(used_value[0]) if used_value.size else 0
    if used <= 0:
        return []
    labels = _strings(params, "EVENT", "LABELS")
    times = _array(params, "EVENT", "TIMES")
    if times.ndim != 2 or times.shape[0] != 2:
        return []
    seconds = times[0] * 60.0 + times[1]
    contexts = _strings(params, "EVENT", "CONTEXTS")
    descriptions = _strings(params, "EVENT", "DESCRIPTIONS")
    n = min(used, len(labels), seconds.size)
    events = [Event(labels[i], float(seconds[i]), contexts[i] if i < len(contexts) else "",
                    descriptions[i] if i < len(descriptions) else "") for i in range(n)]
    return sorted(events, key=lambda e: e.time_s)


def _model_output_kinds(params: Mapping[str, Any]) -> tuple[dict[str, str], dict[str, str]]:
    """Label -> kind for every label listed in a model-output parameter, and kind -> units."""
    kinds: dict[str, str] = {}
    units: dict[str, str] = {}
    for key, (kind, unit_key) in MODEL_OUTPUT_GROUPS.items():
        names = [x for x in _strings(params, "POINT", key) if x]
        for name in names:
            kinds.setdefault(name, kind)
        if names:
            unit = _strings(params, "POINT", unit_key)[:1] if unit_key else []
            units[kind] = unit[0] if unit else ""
    return kinds, units


def _platforms(c3d: Any, analog_labels: list[str], start_s: float, analog_rate: float) -> list[Platform]:
    """Every force platform as forces, from ezc3d's computation (see the module docstring)."""
    out: list[Platform] = []
    params = c3d["parameters"]
    types = _array(params, "FORCE_PLATFORM", "TYPE", int).ravel()
    channels = _array(params, "FORCE_PLATFORM", "CHANNEL", int)
    for k, pf in enumerate(c3d["data"].get("platform", []) or []):
        to_m = _LENGTH_TO_M.get(str(pf.get("unit_position", "mm")).lower(), 1e-3)
        to_nm = _MOMENT_TO_NM.get(str(pf.get("unit_moment", "Nmm")).lower(), 1e-3)
        force = np.ascontiguousarray(np.asarray(pf["force"], dtype=np.float64).T)
        cop = np.asarray(pf["center_of_pressure"], dtype=np.float64).T * to_m
        tz = np.asarray(pf["Tz"], dtype=np.float64)[2] * to_nm
        corners = np.asarray(pf["corners"], dtype=np.float64).T * to_m
        plate = Platform(
            number=k + 1, type=int(types[k]) if k < types.size else 0, rate_hz=analog_rate,
            time_s=start_s + np.arange(force.shape[0]) / analog_rate, force_n=force,
            cop_m=cop, free_moment_nm=tz, corners_m=corners,
            origin_m=np.asarray(pf["origin"], dtype=np.float64) * to_m,
            channels=[analog_labels[c - 1] if 0 < c <= len(analog_labels) else f"channel {c}"
                      for c in (channels[:, k] if channels.ndim == 2 and k < channels.shape[1] else [])],
            cop_min_n=COP_MIN_N,
        )
        unloaded = np.abs(force @ plate.normal) < COP_MIN_N
        plate.cop_m[unloaded] = np.nan
        plate.free_moment_nm[unloaded] = np.nan
        plate.cop_m = np.ascontiguousarray(plate.cop_m)
        out.append(plate)
    return out


def _subject_info(params: Mapping[str, Any]) -> dict[str, Any]:
    """What the file says of the subject (Vicon SUBJECTS:NAMES, PROCESSING:Bodymass, Height in
    mm), only the values that are set (Nexus writes 0 for unknown)."""
    info: dict[str, Any] = {}
    names = [n for n in _strings(params, "SUBJECTS", "NAMES") if n]
    if names:
        info["name"] = names[0]
    mass = _array(params, "PROCESSING", "Bodymass").ravel()
    if mass.size and np.isfinite(mass[0]) and mass[0] > 0:
        info["body_mass_kg"] = float(mass[0])
    height = _array(params, "PROCESSING", "Height").ravel()
    if height.size and np.isfinite(height[0]) and height[0] > 0:
        info["height_m"] = float(height[0]) * 1e-3
    return info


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
        plates_error = None
        try:
            try:
                c3d = ezc3d.c3d(str(path), extract_forceplat_data=True)
            except Exception as exc:  # the platform parameters may be what ezc3d cannot use
                plates_error = exc
                c3d = ezc3d.c3d(str(path))
        except Exception as exc:
            raise SitstandError(f"{path}: not a readable C3D file ({exc})") from None
        params = c3d["parameters"]
        used = _array(params, "FORCE_PLATFORM", "USED", int).ravel()
        n_plates = int(used[0]) if used.size else 0
        if plates_error is not None and n_plates > 0:
            rec_warnings = [f"{path.name}: FORCE_PLATFORM: the {n_plates} force platform(s) could not be "
                            f"computed as forces ({plates_error}); their channels are kept"]
        else:
            rec_warnings = []
        header = c3d["header"]
        first = int(header["points"]["first_frame"])  # 0-based in ezc3d
        points = c3d["data"]["points"]
        analogs = c3d["data"]["analogs"]
        n_frames = points.shape[-1] if points.shape[1] else analogs.shape[-1]
        _check_complete(path, size, params, n_frames)

        rec = Recording(path=path, warnings=rec_warnings)
        point_rate = float(np.atleast_1d(_param(params, "POINT", "RATE", [0.0]))[0])
        n_points = points.shape[1]
        if n_points:
            if point_rate <= 0:
                raise SitstandError(f"{path}: POINT:RATE is {point_rate}, expected a positive rate")
            unit = str((_param(params, "POINT", "UNITS", ["mm"]) or ["mm"])[0]).strip("\x00 ").lower()
            if unit not in _LENGTH_TO_M:
                raise SitstandError(f"{path}: POINT:UNITS is {unit!r}, expected mm, cm or m")
            raw_labels = _labels(params, "POINT", n_points)
            labels, notes = unique_labels(raw_labels, "marker_")
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            descriptions = (_strings(params, "POINT", "DESCRIPTIONS") + [""] * n_points)[:n_points]
            values = np.ascontiguousarray(points[:3].transpose(2, 1, 0), dtype=np.float64)
            residuals = c3d["data"].get("meta_points", {}).get("residuals")
            if residuals is not None and residuals.size:
                values[residuals[0].T < 0] = np.nan
            time = (first + np.arange(values.shape[0])) / point_rate
            kinds, kind_units = _model_output_kinds(params)
            is_output = np.array([raw.strip() in kinds for raw in raw_labels], dtype=bool)
            markers = np.flatnonzero(~is_output)
            outputs = np.flatnonzero(is_output)
            if markers.size:
                xyz = values[:, markers] * _LENGTH_TO_M[unit]
                rec.markers = MarkerStream(point_rate, time, xyz, [labels[i] for i in markers],
                                           [descriptions[i] for i in markers])
            if outputs.size:
                out_kinds = [kinds[raw_labels[i].strip()] for i in outputs]
                rec.model_outputs = ModelOutputs(
                    point_rate, time, np.ascontiguousarray(values[:, outputs]), [labels[i] for i in outputs],
                    out_kinds, {k: kind_units.get(k, "") for k in sorted(set(out_kinds))},
                    [descriptions[i] for i in outputs])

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
            descriptions = (_strings(params, "ANALOG", "DESCRIPTIONS") + [""] * n_analog)[:n_analog]
            rec.analogs = Stream(analog_rate, time, values, labels, units, descriptions)
            if plates_error is None and n_plates > 0:
                rec.platforms = _platforms(c3d, labels, start, analog_rate)
        rec.events = _events(params)

        rec.metadata = {
            "format": "c3d",
            "first_frame": first + 1,
            "point_rate_hz": point_rate,
            "manufacturer": _param(params, "MANUFACTURER", "SOFTWARE", None),
            "subject": _subject_info(params),
            "x_screen": (_strings(params, "POINT", "X_SCREEN") or [None])[0],
            "y_screen": (_strings(params, "POINT", "Y_SCREEN") or [None])[0],
            "force_platform": {
                key: np.asarray(val["value"]).tolist()
                for key, val in params.get("FORCE_PLATFORM", {}).items()
                if isinstance(val, dict) and "value" in val
                and key in ("USED", "TYPE", "CHANNEL", "ORIGIN", "CORNERS", "CAL_MATRIX", "ZERO")
            },
        }
        return rec
