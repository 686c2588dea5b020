"""Delimited-text conventions shared by the CSV importer plugin and the activation-table reader."""

from __future__ import annotations

import re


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
