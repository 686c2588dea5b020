"""Errors and warnings that a person can act on.

Every user-facing failure is a :class:`SitstandError` whose message is one line naming the file,
channel, key or option and what was expected. The CLI prints it on stderr and exits non-zero.
Warnings that must travel with the results (clipped EMG, gaps, dropped repetitions) are
:class:`SitstandWarning` and are also collected by the step that raised them.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable


class SitstandError(Exception):
    """A problem with the user's input or options; the message is the whole story."""


class SitstandWarning(UserWarning):
    """A condition worth knowing about that does not stop the step."""


def check_option(name: str, value: object, allowed: Iterable[object]) -> None:
    """Raise a uniform error when ``value`` is not one of ``allowed``.

    >>> check_option("source", "emg", ["emg", "invdyn"])
    """
    allowed = list(allowed)
    if value not in allowed:
        choices = ", ".join(repr(a) for a in allowed)
        raise SitstandError(f"invalid value {value!r} for {name}: expected one of {choices}")


def warn(bucket: list[str], message: str) -> None:
    """Issue a :class:`SitstandWarning` and record it in ``bucket`` (stored with the results)."""
    bucket.append(message)
    warnings.warn(message, SitstandWarning, stacklevel=3)


def one_line(exc: BaseException) -> str:
    """A library's exception text as one line (some, pandas' parser among them, end in newlines
    or span several), for quoting inside a SitstandError."""
    parts = [part.strip() for part in str(exc).splitlines() if part.strip()]
    return " ".join(parts) if parts else type(exc).__name__
