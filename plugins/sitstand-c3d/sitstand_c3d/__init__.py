"""sitstand importer for C3D files, on ezc3d.

* points in metres (POINT:UNITS honoured: mm, cm or m), NaN where the file marks a sample
  invalid (residual < 0) or the marker is missing;
* analog channels with ANALOG:SCALE, OFFSET and GEN_SCALE applied (ezc3d does this), in the
  units of ANALOG:UNITS; force-plate channels stay channels (their FORCE_PLATFORM parameters
  are kept in the recording's metadata);
* force platforms (FORCE_PLATFORM types 2–4, calibration matrix for type 4) also as forces,
  computed here, vectorised, with ezc3d's conventions (its ``extract_forceplat_data=True`` is the
  test's reference; it loops over samples: 1.38 s against 0.13 s for the whole import of
  BTS.c3d's 6 plates, ``benchmarks/bench_platforms.py``): the force
  exerted on the body (ground reaction) in the lab axes, N; centre of pressure in metres, NaN
  while the plate carries less than :data:`COP_MIN_N`; free moment in N·m. A platform whose
  parameters cannot be used is a warning (its channels stay);
* model outputs (the labels listed in POINT:ANGLES, FORCES, MOMENTS, POWERS, SCALARS,
  REACTIONS — Plug-in-Gait and similar) are kept apart from the markers, in the file's units;
* events (EVENT group) in seconds on the recording's clock;
* time in seconds from the recording start: sample i of a file whose first frame is f (1-based
  in the C3D header) is at (f − 1 + i) / rate;
* blank and duplicate labels are made unique, with a warning each.

The frames of the common kind of file (Intel, floating point) are decoded here with numpy, as
ezc3d decodes them, and ezc3d reads only the header, the parameters and a few probe frames
(:func:`_read_fast`: 0.6 → 0.03 s for a 150 s recording; issue 25); other files are read by
ezc3d whole.
"""

from __future__ import annotations

import contextlib
import os
import struct
import tempfile
from collections.abc import Iterator, Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from sitstand_cli.errors import SitstandError, one_line
from sitstand_cli.plugins import Importer
from sitstand_cli.recording import (Event, MarkerStream, ModelOutputs, Platform, Recording, Stream,
                                    infinite_to_nan, non_finite_notes, unique_labels)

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


def _decoded_parameters(params: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The parameter groups with every string value decoded (ezc3d keeps bytes that are not
    UTF-8 as surrogate escapes: a Latin-1 ``mm/s²``), and the strings that needed Latin-1."""
    from sitstand_cli.textformat import decode_tree

    out: dict[str, Any] = {}
    latin: list[str] = []
    for group, entries in params.items():
        if not isinstance(entries, dict):
            out[group] = entries
            continue
        out[group] = {}
        for name, entry in entries.items():
            if isinstance(entry, dict) and isinstance(entry.get("value"), (list, tuple, str)):
                value, found = decode_tree(entry["value"])
                latin += [t for t in found if t not in latin]
                entry = dict(entry) | {"value": value}
            out[group][name] = entry
    return out, latin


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


_TYPE_SIZE = {-1: 1, 1: 1, 2: 2, 4: 4}
_SCALARS = {"USED", "RATE", "SCALE", "DATA_START", "FRAMES", "RATIO", "GEN_SCALE"}


def _check_structure(path: Path, size: int) -> tuple[dict[tuple[str, str], tuple[int, list[int], bytes]], int, int]:
    """Refuse a C3D whose header or parameter section is malformed, before ezc3d reads it.

    ezc3d trusts these fields and can crash the process (not raise) on a damaged file: a
    parameter of a group that does not exist, a dimension count beyond the record, a missing
    ANALOG:SCALE or OFFSET, fewer scale factors than channels. So the parameter section is walked
    here as the C3D format defines it (records of name, group id, offset to the next record, type,
    dimensions, data, description), every record checked to lie inside the section, and the
    parameters that the reading depends on checked to exist with enough values. Returns the raw
    parameters by (group, name), the processor byte and its offset in the file (for
    :func:`_check_rate`).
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
    return values, start[3], (first_block - 1) * 512 + 3


#: The rates a C3D stream can have. Outside, the number was misread or damaged: a processor byte
#: changed from Intel (84) to DEC (85) makes ezc3d read 200 Hz as 2.4e-41 Hz.
RATE_RANGE_HZ = (1e-3, 1e7)
_PROCESSORS = {84: ("Intel", "<"), 85: ("DEC", "<"), 86: ("MIPS", ">")}


def _check_rate(path: Path, group: str, rate: float,
                structure: tuple[dict[tuple[str, str], tuple[int, list[int], bytes]], int, int]) -> None:
    """Refuse a rate outside :data:`RATE_RANGE_HZ`; when the raw number read in another processor's
    IEEE byte order is a plausible rate, the message says the processor byte looks damaged."""
    lo, hi = RATE_RANGE_HZ
    if lo <= rate <= hi:
        return
    values, processor, at = structure
    message = f"{path}: {group}:RATE reads as {rate:.6g} Hz, expected {lo:g} to {hi:g} Hz"
    entry = values.get((group, "RATE"))
    if entry is not None and entry[0] == 4:
        for code, (name, order) in _PROCESSORS.items():
            if code == processor or name == "DEC":
                continue
            alt = _number_values(entry, order)
            if alt and lo <= alt[0] <= hi:
                message += (f"; read as {name} numbers it is {alt[0]:g} Hz: the processor byte (byte {at}) says "
                            f"{_PROCESSORS[processor][0]} ({processor}), damaged? (a C3D written on a PC has 84)")
                break
    raise SitstandError(message)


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


_CHANNELS_PER_TYPE = {2: 6, 3: 8, 4: 6}


class _PlateError(Exception):
    """A force platform whose parameters cannot be used (the message says which)."""


def _plate_loads(kind: int, raw: np.ndarray, origin_m: np.ndarray, cal: np.ndarray | None,
                 moment_to_nm: float) -> tuple[np.ndarray, np.ndarray]:
    """Force (T, 3) N and moment about the plate's surface centre (T, 3) N·m, in plate axes.

    Type 2: channels Fx Fy Fz Mx My Mz; type 4: the same after the 6×6 calibration matrix; type
    3 (Kistler): fx12 fx34 fy14 fy23 fz1..fz4 with the sensor offsets a, b of ORIGIN. The
    moments measured about the sensors' origin are moved to the surface by ``F × origin``.
    """
    if kind == 3:
        fx12, fx34, fy14, fy23, fz1, fz2, fz3, fz4 = raw.T
        a, b, _ = origin_m
        force = np.column_stack([fx12 + fx34, fy14 + fy23, fz1 + fz2 + fz3 + fz4])
        moment = np.column_stack([b * (fz1 + fz2 - fz3 - fz4), a * (fz2 + fz3 - fz1 - fz4),
                                  b * (fx34 - fx12) + a * (fy14 - fy23)])
        return force, moment + np.cross(force, np.array([0.0, 0.0, origin_m[2]]))
    loads = raw @ cal.T if kind == 4 and cal is not None else raw
    force = loads[:, :3]
    moment = loads[:, 3:] * moment_to_nm
    return force, moment + np.cross(force, origin_m)


def _platforms(params: Mapping[str, Any], analogs: np.ndarray, analog_labels: list[str], analog_units: list[str],
               start_s: float, analog_rate: float, length_to_m: float) -> tuple[list[Platform], list[str], dict[int, str]]:
    """Every force platform as forces (see the module docstring), and one note per platform that
    could not be computed.

    Conventions as ezc3d (and BTK): plate axes from the corners (x = c1 − c2, y = c1 − c4,
    z = x × y), ORIGIN negated when its z is positive, CAL_MATRIX(i, j) = value[i][j][plate]
    (identity when empty), centre of pressure on the surface (−My/Fz, Mx/Fz) in plate axes.
    The calibrated channels are the force on the body (ground reaction), so no sign is flipped.
    """
    out: list[Platform] = []
    notes: list[str] = []
    errors: dict[int, str] = {}
    used = _array(params, "FORCE_PLATFORM", "USED", int).ravel()
    n = int(used[0]) if used.size else 0
    types = _array(params, "FORCE_PLATFORM", "TYPE", int).ravel()
    channels = _array(params, "FORCE_PLATFORM", "CHANNEL", int)
    corners_all = _array(params, "FORCE_PLATFORM", "CORNERS")
    origins = _array(params, "FORCE_PLATFORM", "ORIGIN")
    cals = _array(params, "FORCE_PLATFORM", "CAL_MATRIX")
    if channels.ndim == 1 and n == 1:
        channels = channels[:, None]
    for k in range(n):
        try:
            kind = int(types[k]) if k < types.size else 0
            if kind not in _CHANNELS_PER_TYPE:
                raise _PlateError(f"TYPE {kind} is not supported (types 2, 3 and 4 are)")
            width = _CHANNELS_PER_TYPE[kind]
            if channels.ndim != 2 or channels.shape[0] < width or channels.shape[1] <= k:
                raise _PlateError(f"FORCE_PLATFORM:CHANNEL has shape {channels.shape}, expected {width} channels")
            idx = channels[:width, k] - 1
            if idx.min() < 0 or idx.max() >= analogs.shape[0]:
                raise _PlateError(f"FORCE_PLATFORM:CHANNEL names channel {int(idx.max()) + 1} of {analogs.shape[0]}")
            if corners_all.ndim < 2 or corners_all.size < 12 * (k + 1):
                raise _PlateError("FORCE_PLATFORM:CORNERS is missing or too short")
            corners = corners_all.reshape(3, 4, -1)[:, :, k].T * length_to_m  # (4, 3), lab
            if origins.size < 3 * (k + 1):
                raise _PlateError("FORCE_PLATFORM:ORIGIN is missing or too short")
            origin = origins.reshape(3, -1)[:, k] * length_to_m
            if origin[2] > 0:
                origin = -origin
            cal = None
            if kind == 4:
                if cals.size == 0:
                    cal = np.eye(6)
                elif cals.ndim != 3 or cals.shape[:2] != (6, 6) or cals.shape[2] <= k:
                    raise _PlateError(f"FORCE_PLATFORM:CAL_MATRIX has shape {cals.shape}, expected 6×6 per plate")
                else:
                    cal = cals[:, :, k]
            x_axis = corners[0] - corners[1]
            y_axis = corners[0] - corners[3]
            z_axis = np.cross(x_axis, y_axis)
            y_axis = np.cross(z_axis, x_axis)
            norms = np.array([np.linalg.norm(v) for v in (x_axis, y_axis, z_axis)])
            if not np.all(norms > 0):
                raise _PlateError("FORCE_PLATFORM:CORNERS do not span a plane")
            rot = np.column_stack([x_axis / norms[0], y_axis / norms[1], z_axis / norms[2]])  # plate -> lab
        except _PlateError as exc:
            notes.append(f"force platform {k + 1}: not computed as forces ({exc}); its channels are kept")
            errors[k + 1] = str(exc)
            continue
        unit = analog_units[idx[3]].strip().lower() if width == 6 else "n"
        moment_to_nm = _MOMENT_TO_NM.get(unit, 1e-3)
        raw = np.ascontiguousarray(analogs[idx].T, dtype=np.float64)  # (T, width)
        force, moment = _plate_loads(kind, raw, origin, cal, moment_to_nm)
        force_lab = force @ rot.T
        normal = rot[:, 2] if rot[np.argmax(np.abs(rot[:, 2])), 2] > 0 else -rot[:, 2]
        loaded = np.abs(force_lab @ normal) >= COP_MIN_N  # elsewhere the CoP is undefined (NaN)
        cop_plate = np.full_like(force, np.nan)
        cop_plate[loaded, 0] = -moment[loaded, 1] / force[loaded, 2]
        cop_plate[loaded, 1] = moment[loaded, 0] / force[loaded, 2]
        cop_plate[loaded, 2] = 0.0
        free = moment + np.cross(force, cop_plate)  # the moment about the CoP: only its normal part is left
        plate = Platform(
            number=k + 1, type=kind, rate_hz=analog_rate,
            time_s=start_s + np.arange(force.shape[0]) / analog_rate,
            force_n=force_lab, cop_m=cop_plate @ rot.T + corners.mean(axis=0),
            free_moment_nm=(free @ rot.T)[:, 2], corners_m=corners, origin_m=origin,
            channels=[analog_labels[i] for i in idx], cop_min_n=COP_MIN_N,
        )
        out.append(plate)
    return out, notes, errors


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


#: The fourth word of point 0 in the probe frames of :func:`_read_fast` (camera-mask half, residual
#: half, int16): read as a float32 they are NaN, NaN, −0.0, −1.0, +NaN, a tiny positive number and
#: −inf, the patterns on which readers of the residual differ.
_RESIDUAL_PROBES = ((0, -1), (1, -128), (0, -32768), (0, -16512), (0, 0x7FC0), (5, 100), (0, -128))


def _decode_frames(words: np.ndarray, n_frames: int, n_points: int, n_analog: int, per: int, scales: np.ndarray,
                   offsets: np.ndarray, gen: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Floating-point Intel frames (``words``: their bytes) as ezc3d decodes them: coordinates
    (F, P, 3) float32 widened to float64; invalid (F, P) where the fourth word, read as a float32,
    is negative; analogs (F·per, C) = (raw − |OFFSET|) in float32, widened, × SCALE × GEN_SCALE."""
    f4 = words.view("<f4").reshape(n_frames, -1)
    pts = f4[:, :4 * n_points].reshape(n_frames, n_points, 4)
    xyz = pts[..., :3].astype(np.float64)
    invalid = pts[..., 3] < 0
    values = np.empty((n_frames * per, n_analog))
    if n_analog:
        zero = np.abs(offsets[:n_analog].astype(np.int64)).astype(np.float32)
        np.subtract(f4[:, 4 * n_points:4 * n_points + per * n_analog].reshape(n_frames * per, n_analog), zero,
                    out=values, dtype=np.float32, casting="same_kind")
        values *= scales[:n_analog]
        values *= gen
    return xyz, invalid, values


def _read_fast(path: Path, size: int, raw: dict[tuple[str, str], tuple[int, list[int], bytes]]) -> \
        tuple[Any, np.ndarray, np.ndarray | None, np.ndarray, int] | None:
    """The file's header and parameters as ezc3d reads them, and its frames decoded here as ezc3d
    decodes them; None when the file is not of the kind this reads or the check below fails (the
    caller then has ezc3d read it whole, as before).

    ezc3d builds one object per point and per analog sample of every frame (0.35 s for a 16 MB
    file, 150 s of 17 markers and 13 EMG channels; issue 25) while the parameters are a few kB.
    So ezc3d reads a copy of the header and the parameter section followed by the first frame
    and :data:`_RESIDUAL_PROBES` copies of it that differ in point 0's residual word, and every
    frame of the file is decoded with numpy (:func:`_decode_frames`). The copy decoded that way
    must equal ezc3d's reading of it bit for bit (coordinates, invalid samples, analogs: so the
    installed ezc3d's residual rule and analog arithmetic are the ones emulated), else None.
    ezc3d sets POINT:FRAMES of the copy to its frame count, a parameter this importer does not use.

    Only the common case: Intel processor, floating-point frames (header and POINT:SCALE < 0),
    the header's frame count complete in the file (not the 65 535-frame cap), no SHADOW group and
    no rotations (ROTATION:USED 0 or absent), a SCALE and an OFFSET for every analog channel.
    """
    import ezc3d

    groups = {g for g, _ in raw}
    rotations = _number_values(raw.get(("ROTATION", "USED"), (0, [], b"")), "<")
    if "SHADOW" in groups or ("ROTATION" in groups and rotations != [0]):
        return None
    with path.open("rb") as fh:
        head = fh.read(512)
        if len(head) < 512 or head[0] < 2:
            return None
        fh.seek((head[0] - 1) * 512 + 3)
        if fh.read(1) != bytes([84]):  # Intel (DEC floats and big-endian MIPS: ezc3d reads them)
            return None
        n_points, per_frame, first, last = struct.unpack("<HHHH", head[2:10])
        (header_scale,) = struct.unpack("<f", head[12:16])
        scale = _number_values(raw.get(("POINT", "SCALE"), (0, [], b"")), "<")
        start = _number_values(raw.get(("POINT", "DATA_START"), (0, [], b"")), "<")
        if not (header_scale < 0 and (not n_points or scale and all(v < 0 for v in scale)) and start and start[0] >= 2):
            return None
        n_frames = last - first + 1
        offset = (int(start[0]) - 1) * 512
        frame_bytes = (4 * n_points + per_frame) * 4
        if last == 0xFFFF or n_frames < 1 or frame_bytes == 0 or offset + n_frames * frame_bytes > size:
            return None  # the 65 535-frame cap, no frames or a truncated file: the whole-file path says what it is
        fh.seek(512)
        copy = bytearray(head) + fh.read(offset - 512)
        frame0 = fh.read(frame_bytes)
    probes = _RESIDUAL_PROBES if n_points else ()
    for mask, residual in probes:
        copy += frame0[:12] + struct.pack("<hh", mask, residual) + frame0[16:]
    copy += frame0
    n_copy = len(probes) + 1
    struct.pack_into("<H", copy, 8, first + n_copy - 1)  # and no padding after the frames: ezc3d reads to the end
    try:
        with tempfile.TemporaryDirectory(prefix="sitstand-c3d-") as tmp:
            name = os.path.join(tmp, "head.c3d")
            with open(name, "wb") as out:
                out.write(copy)
            c3d = ezc3d.c3d(name)
        params = c3d["parameters"]
        points, analogs = c3d["data"]["points"], c3d["data"]["analogs"]
        n_p, n_a = points.shape[1], analogs.shape[1]
        per = analogs.shape[2] // n_copy if n_a else 0
        if n_p != n_points or n_a * per != per_frame or points.shape[-1] != n_copy:
            return None
        if n_a:
            scales = np.asarray(params["ANALOG"]["SCALE"]["value"], np.float64).ravel()
            offsets = np.asarray(params["ANALOG"]["OFFSET"]["value"]).ravel()
            gen = float(np.asarray(params["ANALOG"]["GEN_SCALE"]["value"], np.float64).ravel()[0])
            if scales.size < n_a or offsets.size < n_a:
                return None
        else:
            scales, offsets, gen = np.zeros(0), np.zeros(0, np.int64), 1.0
        residuals = c3d["data"]["meta_points"]["residuals"]
    except Exception:  # noqa: BLE001 - the whole-file read reports what is wrong with the file
        return None
    # the copy decoded here as ezc3d decoded it
    cx, ci, cv = _decode_frames(np.frombuffer(bytes(copy[offset:]), np.uint8), n_copy, n_p, n_a, per, scales,
                                offsets, gen)
    if not (np.array_equal(np.where(ci[..., None], np.nan, cx), points[:3].transpose(2, 1, 0), equal_nan=True)
            and (not n_p or np.array_equal(ci, residuals[0].T < 0))
            and np.array_equal(cv, analogs[0].T, equal_nan=True)):
        return None
    with path.open("rb") as fh:  # a name that is not UTF-8 too
        words = np.fromfile(fh, dtype=np.uint8, count=n_frames * frame_bytes, offset=offset)
    if words.size != n_frames * frame_bytes:
        return None
    xyz, invalid, values = _decode_frames(words, n_frames, n_p, n_a, per, scales, offsets, gen)
    return c3d, xyz, invalid if n_p else None, values, n_frames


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


@contextlib.contextmanager
def _ezc3d_name(path: Path) -> Iterator[str]:
    """A name of ``path`` that ezc3d can open.

    ezc3d takes the name as a UTF-8 ``str`` (bytes are refused with a C++ overload message), so a
    file whose name is not UTF-8 (Latin-1 bytes from an old lab PC) cannot be named to it. Such a
    file is opened here and handed over as ``/proc/self/fd/N``, or where there is no ``/proc``,
    through a symbolic link with an ASCII name in a temporary folder of our own."""
    raw = os.fsencode(path)
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError:
        pass
    else:
        yield str(path)
        return
    fd = os.open(raw, os.O_RDONLY)
    try:
        proc = f"/proc/self/fd/{fd}"
        if os.path.exists(proc):
            yield proc
        else:  # pragma: no cover - systems without /proc (macOS)
            with tempfile.TemporaryDirectory(prefix="sitstand-c3d-") as tmp:
                link = os.path.join(tmp, "recording.c3d")
                os.symlink(os.path.abspath(raw), os.fsencode(link))
                yield link
    finally:
        os.close(fd)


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
        structure = _check_structure(path, size)
        fast = _read_fast(path, size, structure[0])  # None: the file is read by ezc3d whole
        if fast is not None:
            c3d, xyz, invalid, values, n_frames = fast
        else:
            try:
                with _ezc3d_name(path) as name:
                    c3d = ezc3d.c3d(name)
            except Exception as exc:
                raise SitstandError(f"{path}: not a readable C3D file ({one_line(exc)})") from None
        params, latin = _decoded_parameters(c3d["parameters"])
        header = c3d["header"]
        first = int(header["points"]["first_frame"])  # 0-based in ezc3d
        points = c3d["data"]["points"]
        analogs = c3d["data"]["analogs"]
        if fast is None:
            n_frames = points.shape[-1] if points.shape[1] else analogs.shape[-1]
        n_file = _check_complete(path, size, params, n_frames)
        rec = Recording(path=path)
        if latin:
            shown = ", ".join(repr(t) for t in latin[:6]) + (f" … ({len(latin)} in all)" if len(latin) > 6 else "")
            rec.warnings.append(f"{path.name}: parameter text that is not UTF-8 decoded as Latin-1: {shown}")
            rec.metadata["text_encoding"] = "latin-1 (parameter text not UTF-8)"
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
        elif fast is not None:  # decoded already, as ezc3d decodes them
            del c3d, points, analogs
        else:
            xyz = np.ascontiguousarray(points[:3].transpose(2, 1, 0), dtype=np.float64)
            residuals = c3d["data"].get("meta_points", {}).get("residuals")
            invalid = residuals[0].T < 0 if residuals is not None and residuals.size else None
            values = np.ascontiguousarray(analogs[0].T, dtype=np.float64)
            del c3d, points, analogs
        point_rate = float(np.atleast_1d(_param(params, "POINT", "RATE", [0.0]))[0])
        if n_points:
            _check_rate(path, "POINT", point_rate, structure)
            unit = str((_param(params, "POINT", "UNITS", ["mm"]) or ["mm"])[0]).strip("\x00 ").lower()
            if unit not in _LENGTH_TO_M:
                raise SitstandError(f"{path}: POINT:UNITS is {unit!r}, expected mm, cm or m")
            raw_labels = _labels(params, "POINT", n_points)
            labels, notes = unique_labels(raw_labels, "marker_")
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            descriptions = (_strings(params, "POINT", "DESCRIPTIONS") + [""] * n_points)[:n_points]
            if invalid is not None:
                xyz[invalid] = np.nan
            time = (first + np.arange(xyz.shape[0])) / point_rate
            kinds, kind_units = _model_output_kinds(params)
            is_output = np.array([raw.strip() in kinds for raw in raw_labels], dtype=bool)
            markers = np.flatnonzero(~is_output)
            outputs = np.flatnonzero(is_output)
            if outputs.size:
                out_kinds = [kinds[raw_labels[i].strip()] for i in outputs]
                rec.model_outputs = ModelOutputs(
                    point_rate, time, np.ascontiguousarray(xyz[:, outputs]), [labels[i] for i in outputs],
                    out_kinds, {k: kind_units.get(k, "") for k in sorted(set(out_kinds))},
                    [descriptions[i] for i in outputs])
            if markers.size:
                if markers.size == n_points:  # all markers: convert in place (memory of long files)
                    xyz *= _LENGTH_TO_M[unit]
                else:
                    xyz = xyz[:, markers] * _LENGTH_TO_M[unit]
                rec.warnings += infinite_to_nan(path.name, xyz, [labels[i] for i in markers])
                rec.markers = MarkerStream(point_rate, time, xyz, [labels[i] for i in markers],
                                           [descriptions[i] for i in markers])

        if n_analog:
            analog_rate = float(np.atleast_1d(_param(params, "ANALOG", "RATE", [0.0]))[0])
            _check_rate(path, "ANALOG", analog_rate, structure)
            labels, notes = unique_labels(_labels(params, "ANALOG", n_analog), "analog_")
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            units = [str(u).strip() for u in (_param(params, "ANALOG", "UNITS", []) or [])]
            units = (units + [""] * n_analog)[:n_analog]
            start = first / point_rate if point_rate > 0 else 0.0
            time = start + np.arange(values.shape[0]) / analog_rate
            descriptions = (_strings(params, "ANALOG", "DESCRIPTIONS") + [""] * n_analog)[:n_analog]
            rec.warnings += non_finite_notes(path.name, values, labels, lambda row: f"t = {time[row]:.6g} s")
            rec.analogs = Stream(analog_rate, time, values, labels, units, descriptions)
            analog_range = _analog_range(params, labels, n_analog)
            unit = str((_param(params, "POINT", "UNITS", ["mm"]) or ["mm"])[0]).strip("\x00 ").lower()
            rec.platforms, notes, plate_errors = _platforms(params, values.T, labels, units, start, analog_rate,
                                                            _LENGTH_TO_M.get(unit, 1e-3))
            rec.warnings += [f"{path.name}: {n}" for n in notes]
            rec.metadata["platform_errors"] = {str(k): v for k, v in plate_errors.items()}
        rec.events = _events(params)

        rec.metadata = rec.metadata | {
            "format": "c3d",
            "frames": int(n_file),
            "analog_range": analog_range if n_analog else {},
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
