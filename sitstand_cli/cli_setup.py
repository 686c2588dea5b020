"""``sitstand inspect`` and ``sitstand init``: from a lab's files to a subject folder.

Registered on the main app (:mod:`sitstand_cli.cli_common`) when :mod:`sitstand_cli.cli` imports it. Printing only: the descriptions come from
:mod:`sitstand_cli.io.describe`, the guesses from :mod:`sitstand_cli.io.subject_init`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import typer
from rich.markup import escape
from rich.table import Table

from .cli_common import _call, _error, _options, app, out


def _labels_text(items: list[dict[str, Any]]) -> str:
    parts = []
    for it in items:
        text = escape(it["label"])
        if it.get("description") and it["description"] != it["label"]:
            text += f" [dim]({escape(it['description'])})[/]"
        if it.get("valid_share", 1.0) == 0.0:
            text += " [yellow](no data)[/]"
        parts.append(text)
    return ", ".join(parts)


def _print_file(info: dict[str, Any]) -> None:
    out.print(f"[bold]{escape(info['file'])}[/] (importer {escape(info['importer'])})", soft_wrap=True)
    for s in info["streams"]:
        head = (f"  [bold]{s['stream']}[/]: {len(s['labels'])} at {s['rate_hz']:g} Hz, {s['samples']} samples, "
                f"{s['duration_s']:.3f} s from {s['start_s'] if s['start_s'] is not None else 0:.3f} s")
        if s["stream"] == "markers":
            out.print(head + ", m", soft_wrap=True)
            out.print("    " + _labels_text(s["labels"]), soft_wrap=True, highlight=False)
        elif s["stream"] == "model_outputs":
            out.print(head + " — model outputs, not markers", soft_wrap=True)
            kinds: dict[str, list[dict[str, Any]]] = {}
            for it in s["labels"]:
                kinds.setdefault(it["kind"], []).append(it)
            for kind, items in kinds.items():
                unit = escape(items[0]["unit"]) or "?"
                out.print(f"    {kind} ({unit}): " + _labels_text(items), soft_wrap=True, highlight=False)
        else:
            out.print(head, soft_wrap=True)
            table = Table(show_edge=False, pad_edge=False, box=None, padding=(0, 2))
            for col in ("    label", "unit", "description", "note"):
                table.add_column(col)
            for it in s["labels"]:
                note = "all NaN" if it["valid_share"] == 0 else ("constant" if it["constant"] else "")
                table.add_row("    " + escape(it["label"]), escape(it["unit"]), escape(it["description"]), note)
            out.print(table)
    if info["events"]:
        out.print(f"  [bold]events[/]: {len(info['events'])}")
        for e in info["events"]:
            ctx = f" ({escape(e['context'])})" if e["context"] else ""
            out.print(f"    {e['time_s']:.3f} s  {escape(e['label'])}{ctx}", highlight=False)
    else:
        out.print("  events: none")
    if info["platforms"]:
        out.print(f"  [bold]force platforms[/]: {len(info['platforms'])}")
        for p in info["platforms"]:
            corners = " ".join("(" + ", ".join(f"{v:.3f}" for v in c) + ")" for c in p["corners_m"])
            normal = "(" + ", ".join(f"{v:.2f}" for v in p["normal"]) + ")"
            out.print(f"    {p['number']}: type {p['type']}, channels {escape(', '.join(p['channels']))}; corners (m, lab) "
                      f"{corners}; surface normal {normal}; largest load {p['max_load_n']:.0f} N",
                      soft_wrap=True, highlight=False)
    else:
        out.print("  force platforms: none")
    for w in info["warnings"]:
        out.print(f"  [yellow]note:[/] {escape(w)}", soft_wrap=True)


@app.command("inspect")
def inspect_cmd(
    source: Path = typer.Argument(..., help="A recording file (C3D, CSV, …) or a subject folder."),
    as_json: bool = typer.Option(False, "--json", help="Print the description as JSON (for scripts)."),
    importer: Optional[str] = typer.Option(None, "--importer", help="Use this importer instead of choosing by file."),
    option: list[str] = typer.Option([], "--option", help="Importer option for a file, KEY=VALUE (repeatable), e.g. resample=true."),
) -> None:
    """What a file holds: streams (rate, duration, units), every label, model outputs, events, force platforms."""
    from .io.describe import describe_path

    options = _options(option)
    if options and source.is_dir():
        _error("--option is for a file; for a subject folder set options in subject.toml [[recording]] options")
    info = _call(describe_path, source, importer, options)
    if as_json:
        typer.echo(json.dumps(info, indent=2, ensure_ascii=False, allow_nan=False, default=str)
                   if _finite(info) else json.dumps(_nan_to_none(info), indent=2, ensure_ascii=False))
        return
    if info.get("subject_error"):
        out.print(f"[yellow]note:[/] {escape(info['subject_error'])}; showing every file of the folder", soft_wrap=True)
    for f in info["files"]:
        _print_file(f)
    for s in info.get("skipped", []):
        out.print(f"[yellow]skipped:[/] {escape(s['file'])}: {escape(s['reason'])}", soft_wrap=True, highlight=False)


def _finite(obj: Any) -> bool:
    try:
        json.dumps(obj, allow_nan=False, default=str)
        return True
    except ValueError:
        return False


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and obj != obj or obj in (float("inf"), float("-inf")):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj


@app.command("init")
def init_cmd(
    files: list[Path] = typer.Argument(..., help="The recording files of one subject (copied into the folder)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="The subject folder to write (subject.toml and the files)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing subject.toml."),
    importer: Optional[str] = typer.Option(None, "--importer", help="Use this importer instead of choosing by file."),
) -> None:
    """Write a commented subject.toml with the mapping guessed from the files; marks what it could not guess."""
    from .io.subject_init import init_subject

    result = _call(init_subject, files, out_dir, force=force, importer=importer)
    out.print(f"wrote {escape(str(result.path))}" + (f"; copied {escape(', '.join(result.copied))}" if result.copied else ""),
              soft_wrap=True)
    missing = result.not_guessed
    if missing:
        out.print(f"not guessed (edit subject.toml): {escape(', '.join(missing))}", soft_wrap=True)
    out.print(f"then: sitstand ingest {escape(str(out_dir))} --out DATASET", soft_wrap=True)
