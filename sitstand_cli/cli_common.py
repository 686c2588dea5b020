"""What every module of the command line shares: the typer ``app``, the consoles, and the helpers
that call a core function and turn its warnings and errors into lines (``_call``, ``_error``).

:mod:`sitstand_cli.cli` (the step commands) and :mod:`sitstand_cli.cli_setup` (``inspect``,
``init``) both register their commands on :data:`app` from here, so neither imports the other's
private names. Printing only; no arithmetic.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from . import __version__
from .errors import SitstandError, SitstandWarning

app = typer.Typer(
    name="sitstand",
    help="Biomechanics of standing up from a chair: from raw recordings to muscle synergies, "
         "inverse dynamics and forward simulation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out = Console()
err = Console(stderr=True)
_state = {"debug": False}
T = TypeVar("T")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"sitstand {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
) -> None:
    """sitstand: the analysis of standing up from a chair, step by step."""
    _state["debug"] = debug
    for stream in (sys.stdout, sys.stderr):  # a file name that is not UTF-8 (Latin-1 bytes) never
        if hasattr(stream, "reconfigure"):   # stops the output: shown as s\udce9ance.c3d
            stream.reconfigure(errors="backslashreplace")


def _error(message: str, code: int = 1) -> None:
    """One line on stderr, never wrapped, then exit non-zero."""
    message = " ".join(part.strip() for part in message.splitlines() if part.strip())
    # a control character quoted from a file or value (NUL, ESC, DEL) is shown escaped, not sent to the terminal
    message = "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in message)
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _call(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Run a core function: show its warnings, turn its errors into one line and exit 1.

    The warnings are shown after the recording block has ended: inside it, ``showwarning``
    is the recorder itself, so showing a non-sitstand warning there appended to the very list
    being shown (a RuntimeWarning before an error looped until MemoryError)."""
    failure: BaseException | None = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SitstandWarning)
        try:
            result = fn(*args, **kwargs)
        except (SitstandError, OSError) as exc:  # OSError: permission, disk full, file-size limit
            failure = exc
    _show(caught)
    if failure is not None:
        if _state["debug"]:
            raise failure
        if isinstance(failure, SitstandError):
            _error(str(failure))
        from .guard import os_error_message

        _error(os_error_message(failure))
    return result


def _show(caught: list[warnings.WarningMessage]) -> None:
    for w in caught:
        if issubclass(w.category, SitstandWarning):
            err.print(f"[yellow]warning:[/] {escape(str(w.message))}", highlight=False, soft_wrap=True)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)


def _options(items: list[str]) -> dict[str, Any]:
    """KEY=VALUE importer options, values in TOML syntax (true, 1000, 0.5, "text") or plain text."""
    import tomllib

    options: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            _error(f"invalid value {item!r} for --option: expected KEY=VALUE")
        try:
            options[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            options[key.strip()] = value.strip()
    return options


