"""Shared pieces of the synergy analysis: the option values, warnings recorded as notes, the
threshold check and message helpers."""

from __future__ import annotations

import numbers
import warnings
from collections.abc import Sequence

import numpy as np

from sitstand_cli.errors import SitstandError, SitstandWarning


MEASURES: tuple[str, ...] = ("vaf", "r2", "r2_grand")
RULES: tuple[str, ...] = ("anova", "threshold", "linear-fit")
REFERENCES: tuple[str, ...] = ("mean", "best")


def _warn(message: str, notes: list[str]) -> None:
    warnings.warn(message, SitstandWarning, stacklevel=3)
    notes.append(message)


def _prefix(source: str | None) -> str:
    """``"acts.csv: "`` for a source label, ``""`` without one."""
    return f"{source}: " if source else ""


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (parsers like to put newlines in theirs)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def check_threshold(threshold: object) -> float:
    """The fit threshold as a float; SitstandError unless 0 < threshold ≤ 1."""
    ok = isinstance(threshold, numbers.Real) and not isinstance(threshold, bool)
    if not ok or not 0 < float(threshold) <= 1:  # NaN fails the comparison too
        raise SitstandError(f"invalid value {threshold!r} for threshold: expected a number with 0 < threshold ≤ 1")
    return float(threshold)


def _muscle_list(names: Sequence[str], rows: np.ndarray) -> str:
    which = ", ".join(str(names[i]) for i in rows)
    return f"muscle {which}" if len(rows) == 1 else f"muscles {which}"


