"""``inspect``: what a recording file holds, through its importer plugin (no dataset written).

:func:`describe_recording` turns a :class:`~sitstand_cli.recording.Recording` into plain data
(JSON-ready): per stream its rate, sample count, start, duration and units, every label with its
description, the model outputs apart from the markers, the file's events and its force platforms
(type, channels, corners, largest load). :func:`describe_path` does it for one file, or for every
recording of a subject folder (the files ``subject.toml`` lists, else — or when it does not load
yet, with its error — every file an importer claims). Importers may refine the description with their optional ``describe`` hook
(:meth:`sitstand_cli.plugins.Importer.describe`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SitstandError
from ..guard import broken_path_reason
from ..plugins import choose_importer, loaded_importers
from ..recording import Recording
from ..textformat import decode_tree


def _timing(time_s: np.ndarray, rate_hz: float) -> dict[str, Any]:
    n = int(time_s.size)
    return {"rate_hz": float(rate_hz), "samples": n,
            "start_s": float(time_s[0]) if n else None,
            "duration_s": float(n / rate_hz) if n and rate_hz > 0 else 0.0}


def _share(valid: np.ndarray) -> float:
    return float(valid.mean()) if valid.size else 0.0


def describe_recording(rec: Recording) -> dict[str, Any]:
    """Streams, labels, model outputs, events and platforms of a recording, as plain data."""
    streams: list[dict[str, Any]] = []
    if rec.markers is not None:
        m = rec.markers
        desc = m.descriptions or [""] * len(m.labels)
        valid = np.isfinite(m.positions_m).all(axis=2)  # (T, M)
        streams.append({"stream": "markers", "units": "m", **_timing(m.time_s, m.rate_hz), "labels": [
            {"label": lab, "description": d, "valid_share": _share(valid[:, k])}
            for k, (lab, d) in enumerate(zip(m.labels, desc))]})
    if rec.model_outputs is not None:
        mo = rec.model_outputs
        desc = mo.descriptions or [""] * len(mo.labels)
        streams.append({"stream": "model_outputs", "units": dict(mo.units), **_timing(mo.time_s, mo.rate_hz),
                        "labels": [{"label": lab, "kind": kind, "unit": mo.units.get(kind, ""), "description": d}
                                   for lab, kind, d in zip(mo.labels, mo.kinds, desc)]})
    if rec.analogs is not None:
        a = rec.analogs
        desc = a.descriptions or [""] * len(a.labels)
        finite = np.isfinite(a.data)
        with np.errstate(invalid="ignore"):
            flat = np.nanmax(a.data, axis=0, initial=-np.inf) == np.nanmin(a.data, axis=0, initial=np.inf)
        streams.append({"stream": "analogs", "units": sorted({u for u in a.units if u}), **_timing(a.time_s, a.rate_hz),
                        "labels": [{"label": lab, "unit": u, "description": d, "constant": bool(flat[j]),
                                    "valid_share": _share(finite[:, j])}
                                   for j, (lab, u, d) in enumerate(zip(a.labels, a.units, desc))]})
    platforms = []
    for p in rec.platforms:
        load = p.force_n @ p.normal
        platforms.append({
            "number": p.number, "type": p.type, "channels": list(p.channels),
            "corners_m": np.round(np.asarray(p.corners_m), 6).tolist(),
            "centre_m": np.round(np.asarray(p.corners_m).mean(axis=0), 6).tolist(),
            "normal": np.round(p.normal, 6).tolist(),
            "max_load_n": float(np.nanmax(load)) if load.size else 0.0,
            "loaded_share": _share(np.abs(load) >= max(p.cop_min_n, 1e-12)),
        })
    return {
        "file": str(rec.path),
        "format": rec.metadata.get("format"),
        "streams": streams,
        "events": [{"label": e.label, "time_s": e.time_s, "context": e.context, "description": e.description}
                   for e in rec.events],
        "platforms": platforms,
        "metadata": {k: v for k, v in rec.metadata.items() if k != "force_platform"},
        "warnings": list(rec.warnings),
    }


def describe_file(path: Path, importer: str | None = None, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The description of one file, read by its importer (chosen from the file unless named)."""
    path = Path(path)
    if not path.is_file():
        raise SitstandError(f"{path}: {broken_path_reason(path) or 'file not found'}")
    imp = choose_importer(path, importer)
    hook = getattr(imp, "describe", None)
    info = hook(path, dict(options or {})) if callable(hook) else describe_recording(imp.read(path, dict(options or {})))
    # valid UTF-8 whatever the file's encoding: text an importer kept as surrogate escapes (bytes
    # that are not UTF-8) decoded as Latin-1, and said so
    info, latin = decode_tree(info)
    if latin:
        info.setdefault("warnings", []).append(f"{path.name}: text that is not UTF-8 decoded as Latin-1: "
                                               + ", ".join(repr(t) for t in latin[:6]))
    return {"importer": imp.name} | info


def describe_path(path: Path, importer: str | None = None, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """One file (read with ``options``), or every recording file of a subject folder
    (``{"folder": …, "files": [...]}``, with each recording's options from subject.toml)."""
    path = Path(path)
    if path.is_file():
        return {"files": [describe_file(path, importer, options)]}
    if not path.is_dir():
        raise SitstandError(f"{path}: {broken_path_reason(path) or 'no such file or folder'}")
    from .subject import SUBJECT_FILE, load_subject

    files: list[tuple[Path, str | None, dict[str, Any]]] = []
    subject_error = None
    if (path / SUBJECT_FILE).is_file():
        try:
            subject = load_subject(path)
        except SitstandError as exc:  # a subject file still being written: show the folder's files
            subject_error = str(exc)
        else:
            for spec in subject.recordings:
                files.append((spec.file, importer or spec.importer, spec.options))
                if spec.force_file is not None:
                    files.append((spec.force_file, importer or spec.force_importer, spec.force_options))
                if spec.reference_angles is not None:  # the trial's IK file (report 5b)
                    files.append((spec.reference_angles, importer, {}))
    skipped: list[dict[str, str]] = []
    scanned = not files  # no subject file to list the recordings: every file of the folder is tried
    if scanned:
        importers = list(loaded_importers().values())
        for f in sorted(p for p in path.iterdir() if not p.name.startswith(".") and p.name != SUBJECT_FILE):
            if not f.is_file():
                if not f.is_dir():  # a folder is not a recording; a broken link or a loop is named
                    skipped.append({"file": str(f), "reason": broken_path_reason(f) or "not a file"})
            elif importer is not None or any(i.can_read(f) for i in importers):
                files.append((f, importer, {}))
            else:
                skipped.append({"file": str(f), "reason": "no importer reads this kind of file"})
        if not files:
            raise SitstandError(f"{path}: no file in the folder that an importer can read"
                                + (f" ({subject_error})" if subject_error else f" (and no {SUBJECT_FILE})"))
    seen: set[Path] = set()
    out = []
    unread: list[dict[str, str]] = []
    for f, imp, opts in files:
        if f in seen:
            continue
        seen.add(f)
        if not scanned:  # a recording the subject file names: its error is the answer
            out.append(describe_file(f, imp, opts))
            continue
        try:  # a file found in the folder may be no recording at all (README.txt, notes.csv)
            out.append(describe_file(f, imp, opts))
        except SitstandError as exc:
            unread.append({"file": str(f), "reason": _reason(f, exc)})
    if not out:
        raise SitstandError(f"{path}: none of the {len(files)} file(s) an importer could read is a readable "
                            f"recording (first: {unread[0]['file']}: {unread[0]['reason']})")
    skipped += unread
    result: dict[str, Any] = {"folder": str(path), "files": out}
    if skipped:
        result["skipped"] = sorted(skipped, key=lambda s: s["file"])
    if subject_error:
        result["subject_error"] = subject_error
    return result


def _reason(path: Path, exc: SitstandError) -> str:
    """An importer's error without the file name it starts with (the listing shows the file)."""
    message = str(exc)
    for prefix in (f"{path}: ", f"{path.name}: "):
        if message.startswith(prefix):
            return message[len(prefix):]
    return message
