"""``inspect``: what a recording file holds, through its importer plugin (no dataset written).

:func:`describe_recording` (kept beside the type, in :mod:`sitstand_cli.recording`, so that an
importer's default ``describe`` needs nothing of ``io/``) turns a
:class:`~sitstand_cli.recording.Recording` into plain data (JSON-ready): per stream its rate, sample count, start, duration and units, every label with its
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

from ..errors import SitstandError
from ..guard import broken_path_reason
from ..plugins import choose_importer, loaded_importers
from ..recording import describe_recording
from ..textformat import decode_tree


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
