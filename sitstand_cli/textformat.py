"""Text conventions: delimited text (shared by the CSV importer plugin and the activation-table
reader) and numbers shown to people."""

from __future__ import annotations

import math
import re
from pathlib import Path


def format_newtons(value: float, resolution_n: float = 0.01) -> str:
    """A force as a person reads it: to ``resolution_n``, and "0 N" when smaller than half of it
    (a tare of -9.32e-50 N is no tare), never "-0.00 N"."""
    if not math.isfinite(value):
        return f"{value} N"
    if abs(value) < resolution_n / 2:
        return "0 N"
    decimals = max(0, -math.floor(math.log10(resolution_n)))
    return f"{value:.{decimals}f} N"


def sniff_delimited(sample: str) -> tuple[str, str]:
    """Delimiter (comma, semicolon or tab) and decimal mark of a delimited-text sample.

    The delimiter is the one found most often on every one of the first 20 non-blank lines
    (comma when none is); a decimal comma is assumed for semicolon- or tab-delimited text whose
    data lines have digits like ``0,5`` and none like ``0.5``.
    """
    lines = [ln for ln in sample.splitlines() if ln.strip()][:20]
    counts = {d: min((ln.count(d) for ln in lines), default=0) for d in (",", ";", "\t")}
    delimiter = max(counts, key=lambda d: counts[d]) if any(counts.values()) else ","
    decimal = "."
    if delimiter != ",":
        body = "\n".join(lines[1:])
        if re.search(r"\d,\d", body) and not re.search(r"\d\.\d", body):
            decimal = ","
    return delimiter, decimal


def _has_escapes(text: str) -> bool:
    return any("\udc80" <= ch <= "\udcff" for ch in text)


def decode_escaped(text: str) -> tuple[str, bool]:
    """``text`` read from a file as UTF-8 with its invalid bytes kept as surrogate escapes
    (U+DC80–U+DCFF, as ezc3d and ``errors="surrogateescape"`` give them), decoded again: as UTF-8
    when the bytes are UTF-8, else as Latin-1 (``b"mm/s\\xb2"`` → ``"mm/s²"``). Returns the text and
    whether Latin-1 was needed. Text without escapes is returned as it is."""
    if not _has_escapes(text):
        return text, False
    raw = text.encode("utf-8", "surrogateescape")
    try:
        return raw.decode("utf-8"), False
    except UnicodeDecodeError:
        return raw.decode("latin-1"), True


def decode_tree(obj: object) -> tuple[object, list[str]]:
    """Every string in a nest of dicts, lists and tuples passed through :func:`decode_escaped`;
    also the strings (as decoded) that needed Latin-1, in order, each once."""
    found: list[str] = []

    def walk(x: object) -> object:
        if isinstance(x, str):
            text, latin = decode_escaped(x)
            if latin and text not in found:
                found.append(text)
            return text
        if isinstance(x, dict):
            return {walk(k): walk(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return type(x)(walk(v) for v in x)
        return x

    return walk(obj), found


def read_text(path: Path) -> tuple[str, bool]:
    """A text file's content (UTF-8, a BOM dropped), and whether it was not UTF-8 and so read as
    Latin-1 (every byte a character: the µV, mm/s² of older exports). OSError is the caller's."""
    try:
        return path.read_text(encoding="utf-8-sig"), False
    except UnicodeDecodeError:
        return path.read_text(encoding="latin-1"), True
