"""Text conventions: delimited text (shared by the CSV importer plugin and the activation-table
reader) and numbers shown to people."""

from __future__ import annotations

import math
import re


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
