"""Turning what goes wrong outside the numbers into one line a person can act on.

* :func:`read_toml`: a TOML file (``subject.toml``, ``--config``) read as UTF-8; a byte that is
  not UTF-8 and a syntax error are both one line naming the file, line and column.
* :func:`check_config_tables`: every top-level table of a ``--config`` file must be one that a
  step reads; an unknown one (``[filtre]``) is an error naming it and the valid ones.
* a parameter's value (type, range, choices, size) is checked against its declaration by
  :func:`sitstand_cli.params.check_params`.
* :func:`os_error_message`: an :class:`OSError` (permission denied, disk full, file-size limit,
  a file where a folder is expected) as one line naming the path.
"""

from __future__ import annotations

import errno
import os
import re
import stat
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .errors import SitstandError, one_line

_REASONS = {
    errno.ENOSPC: "no space left on the device; free some space and run again",
    errno.EDQUOT: "disk quota exceeded; free some space and run again",
    errno.EFBIG: "file too large: the file-size limit (ulimit -f) or the file system's limit was reached",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "read-only file system",
    errno.EEXIST: "exists already",
    errno.ENOTDIR: "a file is in the way where a folder is expected",
    errno.EISDIR: "is a folder, expected a file",
    errno.ENOENT: "no such file or folder",
}


def os_reason(exc: OSError) -> str:
    """What an :class:`OSError` means, in a few words (no path, one line)."""
    reason = _REASONS.get(exc.errno if exc.errno is not None else -1) or exc.strerror or str(exc)
    reason = str(reason).strip()
    return reason.splitlines()[0] if reason else type(exc).__name__


def os_error_message(exc: OSError, path: Path | str | None = None) -> str:
    """One line for an OS-level failure: ``PATH: what happened``.

    ``path`` is the file the caller was writing (used when the exception names none, or names a
    temporary file).
    """
    where = path if path is not None else (exc.filename or "")
    return f"{where}: {os_reason(exc)}" if where else os_reason(exc)


def make_output_folder(path: Path, option: str) -> Path:
    """Create the output folder ``path`` (and its parents), or say in one line why it cannot be."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise SitstandError(f"{option} {path}: exists and is not a folder; expected a folder (new, or one sitstand wrote)")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SitstandError(f"{option} {path}: cannot create the folder ({os_reason(exc)})") from None
    return path


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """The TOML file at ``path`` as a dict; ``what`` names it in errors ("subject file", "config file")."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SitstandError(f"{path}: cannot read the {what} ({os_reason(exc)})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise SitstandError(
            f"{path}: the {what} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}, column {column}); "
            f"save it as UTF-8"
        ) from None
    if text.startswith("\ufeff"):  # a byte-order mark some editors write: harmless
        text = text[1:]
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SitstandError(f"{path}: not valid TOML ({one_line(exc)})") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise SitstandError(f"{path}: not read: arrays or inline tables nested too deeply for the TOML "
                            f"reader (a parameter is a number, a word or a flat list)") from None


def broken_path_reason(path: Path | str) -> str | None:
    """Why ``path`` is no file to read although it may look as if it were, in a few words, or None.

    A name with a NUL character (possible in a TOML string, never in a file name), a symbolic link
    loop (``is_file()`` is then simply False and the file looked "not found"), a symbolic link to
    nothing, a folder, a pipe or device (reading a FIFO would wait forever), or the OS's reason
    (a file where a folder is expected, a name too long). None for a regular file and for a plain
    "no such file": the caller keeps its own "not found"."""
    text = os.fspath(path)
    if "\0" in (text if isinstance(text, str) else text.decode("latin-1")):
        return "the name holds a NUL character, which no file name can"
    try:
        mode = os.stat(text).st_mode
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "a symbolic link loop (following the link leads back to it)"
        if os.path.islink(text):
            return f"a symbolic link to {os.readlink(text)!r}, which does not exist"
        return None if exc.errno == errno.ENOENT else os_reason(exc)
    except ValueError:  # pragma: no cover - a name the OS cannot take
        return "a name the operating system cannot take"
    if stat.S_ISDIR(mode):
        return "is a folder, expected a file"
    if not stat.S_ISREG(mode):
        return "not a regular file (a pipe, socket or device); sitstand reads files"
    return None


def utf8_name(name: str) -> str:
    """A file name as UTF-8 text: a name whose bytes are not UTF-8 (Python holds them as lone
    surrogates) is read as Windows-1252, else Latin-1, the usual origin of such names, with
    control characters replaced by '_'."""
    try:
        name.encode("utf-8")
        return name
    except UnicodeEncodeError:
        raw = os.fsencode(name)
    try:
        text = raw.decode("cp1252")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return re.sub(r"[\x00-\x1f\x7f-\x9f/]", "_", text)


def check_config_tables(data: dict[str, Any], source: str, tables: Sequence[str]) -> None:
    """Every top-level entry of a config file is one of the step ``tables``
    (:data:`sitstand_cli.steps.CONFIG_TABLES`)."""
    valid = ", ".join(f"[{t}]" for t in tables)
    for key, value in data.items():
        if key not in tables:
            what = f"unknown table [{key}]" if isinstance(value, dict) else f"unknown top-level key {key!r}"
            raise SitstandError(f"{source}: {what} (a config file holds the tables {valid})")
        if not isinstance(value, dict):
            raise SitstandError(f"{source}: [{key}] must be a table, found {key} = {value!r}")


def load_config_file(path: Path, tables: Sequence[str] | None = None) -> dict[str, Any]:
    """A ``--config`` file: UTF-8 TOML; with ``tables``, every top-level entry must be one of
    them (:func:`check_config_tables`; the chain checks a file it is given itself)."""
    path = Path(path)
    if not path.is_file():
        raise SitstandError(f"{path}: config file not found" + (" (it is a folder)" if path.is_dir() else ""))
    data = read_toml(path, "config file")
    if tables is not None:
        check_config_tables(data, str(path), tables)
    return data
