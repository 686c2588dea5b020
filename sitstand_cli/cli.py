"""The ``sitstand`` command line: parses options, calls the step, shows the outcome.

The chain, one command per step::

    sitstand ingest SUBJECT_DIR --out DATASET      raw C3D/CSV -> Parquet (importer plugins)
    sitstand filter DATASET                        EMG, marker and force filters
    sitstand segment-phases DATASET                sit-to-stand repetitions and their 4 phases
    sitstand extract-synergies DATASET             NMF, count selection, trapezoids
    sitstand invdyn DATASET                        joint torques and muscle activations
    sitstand simulate DATASET                      forward dynamics driven by the synergies
    sitstand report DATASET --out report.html      the paper's figures and tables
    sitstand run SUBJECT_DIR... --out DIR          all of it, for one subject or a batch

No arithmetic lives here: every number comes from the core modules.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, Optional, TypeVar

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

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
#: Commands not built yet accept any arguments, so they can say so plainly.
_PENDING = {"allow_extra_args": True, "ignore_unknown_options": True}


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


def _error(message: str, code: int = 1) -> None:
    """One line on stderr, never wrapped, then exit non-zero."""
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _call(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Run a core function: show its warnings, turn its errors into one line and exit 1."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SitstandWarning)
        try:
            result = fn(*args, **kwargs)
        except SitstandError as exc:
            _show(caught)
            if _state["debug"]:
                raise
            _error(str(exc))
    _show(caught)
    return result


def _show(caught: list[warnings.WarningMessage]) -> None:
    for w in caught:
        if issubclass(w.category, SitstandWarning):
            err.print(f"[yellow]warning:[/] {escape(str(w.message))}", highlight=False, soft_wrap=True)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)


def _not_built(command: str, issue: int) -> None:
    _error(f"'sitstand {command}' is not built yet (planned in issue {issue}); nothing was done", 2)


@app.command()
def importers() -> None:
    """List the importer plugins found (entry-point group sitstand.importers.v1)."""
    from .plugins import ENV_VAR, list_importers

    infos = _call(list_importers, refresh=True)
    table = Table(title="sitstand importer plugins")
    for col in ("name", "distribution", "version", "file kinds", "status"):
        table.add_column(col)
    for info in infos:
        style = "green" if info.loaded else "red"
        table.add_row(escape(info.name), escape(info.distribution), escape(info.version),
                      escape(", ".join(info.kinds)), f"[{style}]{escape(info.status)}[/]")
    out.print(table)
    if not infos:
        out.print("no importer plugins are installed (pip install plugins/sitstand-c3d plugins/sitstand-csv)")
    out.print(f"(restrict with {ENV_VAR}=name,name)", style="dim")


@app.command()
def ingest(
    source: Path = typer.Argument(..., help="A subject folder (with subject.toml) or one C3D/CSV file."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Dataset folder to write."),
    force: bool = typer.Option(False, "--force", help="Redo even when the inputs are unchanged."),
    importer: Optional[str] = typer.Option(None, "--importer", help="Use this importer instead of choosing by file."),
) -> None:
    """Read raw recordings into a Parquet dataset (one file per stream, with provenance)."""
    from .ingest import ingest as run_ingest

    if not source.exists():
        _error(f"{source}: no such file or folder")
    result = _call(run_ingest, source, out_dir, force=force, importer=importer)
    if result.status == "up to date":
        out.print(f"{out_dir}: up to date (inputs unchanged); nothing to do — use --force to redo")
        return
    out.print(f"ingested {len(result.recordings)} recording(s) into {out_dir}: "
              f"{len(result.outputs)} file(s), {len(result.warnings)} warning(s)")


@app.command("filter", context_settings=_PENDING)
def filter_cmd() -> None:
    """Filter EMG, markers and forces (SPEC §2)."""
    _not_built("filter", 4)


@app.command("segment-phases", context_settings=_PENDING)
def segment_phases() -> None:
    """Find the sit-to-stand repetitions and their four phases (SPEC §4)."""
    _not_built("segment-phases", 4)


@app.command("extract-synergies", context_settings=_PENDING)
def extract_synergies() -> None:
    """Extract muscle synergies by NMF and choose their number (SPEC §5)."""
    _not_built("extract-synergies", 5)


@app.command(context_settings=_PENDING)
def invdyn() -> None:
    """Joint torques and the muscle activations that produce them (SPEC §8)."""
    _not_built("invdyn", 6)


@app.command(context_settings=_PENDING)
def simulate() -> None:
    """Forward simulation driven by the synergies (SPEC §9)."""
    _not_built("simulate", 7)


@app.command(context_settings=_PENDING)
def report() -> None:
    """The paper's figures and tables as a self-contained HTML page (SPEC §10)."""
    _not_built("report", 8)


@app.command(context_settings=_PENDING)
def run() -> None:
    """The whole chain for one subject or a batch of subject folders."""
    _not_built("run", 8)


def entry() -> None:  # pragma: no cover - console script shim
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
