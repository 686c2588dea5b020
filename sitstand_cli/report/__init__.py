"""The report (SPEC §10, paper Figs 4–6): one self-contained HTML page per dataset.

:func:`build_report` reads what the chain wrote (``docs/dataset_layout.md``) and writes

    <out_html>                     the page: every figure embedded as base64 PNG, no external
                                   resource, no JavaScript
    <out_html parent>/figures/     every figure as ``<name>.png`` and ``<name>.svg``
    <out_html parent>/summary.json the numbers of the page, machine-readable

Sections (a section whose inputs are absent shows "not available: run `sitstand <step>`"):

1. number of synergies — mean ± SD of the fit over repetitions per N, threshold, chosen N,
   Tukey–Kramer marks between neighbouring N, ANOVA F and p (``fit_vs_n``);
2. each synergy's muscle weights and activation coefficient with its trapezoid and the mean
   phase starts (``synergy_<j>``);
3. simulated vs measured joint angles and seat reaction force (``sim_angles``,
   ``sim_seat_force``);
4. a stick figure of the simulated motion (``stick_figure``);
5. the phase-timing table beside the paper's;
6. the inverse-dynamics consistency check and torque breakdown (``invdyn_torques``);
7. the simulation's muscle vs controller torque share (``sim_torques``);
8. provenance: subject, every step with parameters, inputs/outputs and hashes, every warning.

Every piece of text that comes from an input file is passed through :func:`html.escape`
(see :func:`_e`); matplotlib's mathtext is off so names with ``$`` are drawn literally. Figures
are drawn with the object-oriented API (:class:`matplotlib.figure.Figure`, Agg canvas), so the
process-wide backend and pyplot state are never touched; output is deterministic (fixed SVG hash
salt, no dates in PNG/SVG metadata). The page's own time stamp is ``timestamp`` or, when unset,
``$SOURCE_DATE_EPOCH`` or the current time.

The package holds one module per section or figure family (docs/CONVENTIONS.md "report/"):
``_common`` (helpers, the :class:`_Context`, figure helpers), ``synergies`` (1, 2),
``simulation`` (3), ``controller`` (3b), ``stick`` (4), ``phases`` (5), ``invdyn`` (6),
``torque_shares`` (7), ``provenance`` (8); this ``__init__`` builds the page.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

from .. import __version__
from ..errors import SitstandError
from ..figpool import load_drawing_soon, render_pool, report_workers, started
from ..io.store import MANIFEST, check_no_links, load_manifest, refuse_link, write_json, write_text
from ._common import _AHEAD, _KEYS_FILE, _Context, _EXPECTED, _RC, _Skip, _clean, _e, _timestamp
from .controller import _sec_controller
from .invdyn import _sec_invdyn
from .phases import _sec_phases
from .provenance import _sec_provenance
from .reference import _sec_reference
from .simulation import _sec_simulation
from .stick import _sec_stick
from .synergies import _sec_synergies, _sec_synergy_count, _synergies, _synergy_count
from .torque_shares import _sec_torque_shares


__all__ = ["ReportResult", "build_report", "prerender", "SECTIONS", "FIGURE_FORMATS"]

#: (anchor id, title) of the page's sections, in order.
SECTIONS: tuple[tuple[str, str], ...] = (
    ("synergy-count", "1. Number of synergies"),
    ("synergies", "2. Muscle synergies"),
    ("simulation", "3. Simulated vs measured motion"),
    ("controller", "3b. Posture controller: stability margin, robustness, the paper gains"),
    ("stick-figure", "4. Stick figure of the simulated motion"),
    ("phases", "5. Phase timing"),
    ("reference-angles", "5b. Joint angles against the reference (OpenSim IK)"),
    ("invdyn", "6. Inverse dynamics: consistency check and torques"),
    ("torque-shares", "7. Muscle vs controller torque in the simulation"),
    ("provenance", "8. Provenance and warnings"),
)
FIGURE_FORMATS: tuple[str, ...] = ("png", "svg")


@dataclass(frozen=True)
class ReportResult:
    """What :func:`build_report` wrote.

    html: the page. figures: every figure file (PNG and SVG). summary: ``summary.json``.
    warnings: the report's own warnings (inputs it could not use; not the chain's, which are
    listed on the page and in ``summary.json``). sections: anchor id → True when drawn.
    """

    html: Path
    figures: tuple[Path, ...]
    summary: Path
    warnings: tuple[str, ...]
    sections: dict[str, bool] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# the page

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;color:#222;
 max-width:1140px;margin:0 auto;padding:1.2em 1.5em 4em;line-height:1.45;font-size:15px}
h1{font-size:1.6em;margin-bottom:.2em} h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}
h3{font-size:1.08em;margin:1.3em 0 .4em} h4{font-size:1em;margin:.9em 0 .3em;font-weight:600}
figure{margin:1em 0 1.6em} figure img{max-width:100%;height:auto;display:block}
figcaption{font-size:.88em;color:#444;margin-top:.3em}
table{border-collapse:collapse;margin:.5em 0 1em;font-size:.9em}
th,td{border:1px solid #d5d5d5;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3} table.num td{font-variant-numeric:tabular-nums}
table.hash td,table.kv td{word-break:break-all} table.kv td:first-child{white-space:nowrap;word-break:normal}
code{font-size:.92em} pre{background:#f7f7f7;padding:.6em;overflow-x:auto;font-size:.82em;white-space:pre-wrap}
.na{background:#fff6e0;border-left:4px solid #e0a800;padding:.5em .8em}
.result{font-size:1.02em} .good{color:#146c2e} .bad{color:#b3261e}
.overview{background:#f4f8fb;border:1px solid #d6e4ef;padding:.6em 1em;border-radius:4px}
nav ul{columns:2;font-size:.92em;list-style:none;padding-left:1em} ul.warnings li{margin:.15em 0}
section.step{border-left:3px solid #e3e3e3;padding-left:.8em;margin:.6em 0}
details summary{cursor:pointer;color:#1f5f99}
"""


def _check_targets(dataset: Path, out_html: Path, fig_dir: Path) -> None:
    """Nothing the report writes goes through a symbolic link (docs/reliability.md): not the page,
    ``summary.json``, the ``figures`` folder or a figure in it, nor — for a report inside the
    dataset — a folder between the dataset and the page. Checked before anything is written."""
    import os

    try:
        inside = Path(os.path.abspath(out_html.parent)).relative_to(os.path.abspath(dataset))
    except ValueError:
        inside = None
    if inside is not None:
        check_no_links(dataset, inside)
    for path in (out_html, out_html.parent / "summary.json", fig_dir, fig_dir / _KEYS_FILE):
        refuse_link(path)
    if fig_dir.is_dir():
        for path in sorted(fig_dir.iterdir()):
            if path.suffix.lower() in {f".{ext}" for ext in FIGURE_FORMATS}:
                refuse_link(path)


#: The chain step whose outputs each section shows (for the note of a step ``sitstand run`` skipped).
_SECTION_STEPS: dict[str, tuple[str, ...]] = {
    "synergy-count": ("extract-synergies:emg", "extract-synergies:invdyn", "extract-synergies:invdyn_strength"),
    "synergies": ("extract-synergies:emg", "extract-synergies:invdyn", "extract-synergies:invdyn_strength"),
    "simulation": ("simulate",), "controller": ("simulate",), "stick-figure": ("simulate",),
    "phases": ("segment-phases",), "invdyn": ("invdyn",), "torque-shares": ("simulate",),
}


def _skipped_notes(manifest: Mapping[str, Any], html_parts: dict[str, str], available: dict[str, bool]) -> None:
    """Above each section whose steps ``sitstand run`` skipped (inputs absent, e.g. an EMG-only
    subject: no invdyn), one line per skipped step with its reason (``chain_skipped``)."""
    skipped = manifest.get("chain_skipped") or {}
    if not isinstance(skipped, Mapping):
        return
    for key, step_names in _SECTION_STEPS.items():
        notes = [f"<code>{_e(s)}</code>: {_e(skipped[s])}" for s in step_names if s in skipped]
        if notes and key in html_parts:
            html_parts[key] = ('<p class="na">Skipped by <code>sitstand run</code> (inputs absent): '
                               + "; ".join(notes) + ".</p>\n" + html_parts[key])


def prerender(dataset: Path, step: str) -> int:
    """Hand the figures that chain step ``step``'s outputs decide to the render pool ``sitstand
    run`` started ahead (:func:`sitstand_cli.figpool.started_pool`), to be drawn while the
    chain's later steps run: ``extract-synergies:<source>`` → that source's figures of sections 1
    and 2, ``invdyn`` → section 6's, ``simulate`` → sections 3, 3b, 4 and 7's (drawn while the
    report step reads the dataset). The report then takes each figure whose content key it
    computes again (the same arguments: unchanged inputs) instead of drawing it. Nothing is
    written and nothing is shown: the section's warnings are the report's, raised when it is
    built. Returns the number of figures handed over (0 without a started pool, for another
    step, or when the section cannot be drawn yet)."""
    pool = started(report_workers())
    dataset = Path(dataset)
    if step.startswith("extract-synergies:"):
        source = step.split(":", 1)[1]
        builders = [lambda ctx, fn=fn: fn(ctx, source) for fn in (_synergy_count, _synergies)]
    else:
        builders = ([_sec_invdyn] if step == "invdyn" else
                    [_sec_simulation, _sec_controller, _sec_stick, _sec_torque_shares] if step == "simulate" else [])
    if pool is None or not builders or not (dataset / MANIFEST).is_file():
        return 0
    ctx = _Context(dataset, None, load_manifest(dataset), ahead=True)
    ctx.pool = pool
    before = len(_AHEAD)
    with warnings.catch_warnings():  # the report's own, raised (and stored) when it builds them
        warnings.simplefilter("ignore")
        for fn in builders:
            try:
                fn(ctx)
            except (_Skip, *_EXPECTED):  # the report says why, when it builds the section
                pass
    return len(_AHEAD) - before


def build_report(dataset: Path, out_html: Path, *, timestamp: str | None = None,
                 figure_workers: int | None = None) -> ReportResult:
    """Write the report of ``dataset`` to ``out_html``, its figures and ``summary.json`` beside it.

    Args:
        dataset: a dataset folder (``manifest.json`` required; any later step may be missing).
        out_html: the page to write; ``figures/`` and ``summary.json`` go in its folder.
        timestamp: the generation time shown and stored (default ``$SOURCE_DATE_EPOCH`` or now),
            fixed in golden-file tests.
        figure_workers: processes that draw the figures, this one included: ``n`` starts ``n - 1``
            render workers, which draw while the next figures are built, and this process draws
            those no worker has started once the sections are built; 1 draws each figure here
            as it is made. Default: 1 + :func:`sitstand_cli.figpool.report_workers` (2 on
            two compute threads). The files are the same either way.

    Returns:
        :class:`ReportResult`. Sections whose inputs are absent are noted on the page, not errors;
        an input that exists but cannot be used becomes a warning (``SitstandWarning`` and
        ``ReportResult.warnings``) and that section's note.
    """
    dataset = Path(dataset)
    out_html = Path(out_html)
    if not (dataset / MANIFEST).is_file():
        raise SitstandError(f"{dataset}: not a sitstand dataset ({MANIFEST} not found; run 'sitstand ingest' first)")
    manifest = load_manifest(dataset)
    fig_dir = out_html.parent / "figures"
    _check_targets(dataset, out_html, fig_dir)
    ctx = _Context(dataset, fig_dir, manifest)
    generated = _timestamp(timestamp)
    builders = {
        "synergy-count": _sec_synergy_count,
        "synergies": _sec_synergies,
        "simulation": _sec_simulation,
        "controller": _sec_controller,
        "stick-figure": _sec_stick,
        "phases": _sec_phases,
        "reference-angles": _sec_reference,
        "invdyn": _sec_invdyn,
        "torque-shares": _sec_torque_shares,
    }
    html_parts: dict[str, str] = {}
    parts: dict[str, dict[str, Any]] = {}
    available: dict[str, bool] = {}
    # figures drawn by worker processes while the next ones are built (and by this process once
    # they are): at most 1 worker by default, each holds its own matplotlib (~100 MiB)
    workers = report_workers() if figure_workers is None else int(figure_workers) - 1
    with contextlib.ExitStack() as stack, matplotlib.rc_context(_RC):
        if workers > 0:
            if started(workers) is None:  # a report of its own: this process will draw the workers'
                load_drawing_soon()        # last queued figures (loaded while the dataset is read)
            ctx.pool = stack.enter_context(render_pool(workers))
        for key, fn in builders.items():
            try:
                html_parts[key], parts[key] = fn(ctx)
                available[key] = True
            except _Skip as skip:
                html_parts[key], parts[key], available[key] = str(skip), {}, False
            except _EXPECTED as exc:
                title = dict(SECTIONS)[key]
                msg = f"report section {title!r}: could not be built from the dataset ({type(exc).__name__}: {exc})"
                ctx.warn(msg)
                html_parts[key] = f'<p class="na">Could not be built: {_e(exc)}</p>'
                parts[key], available[key] = {}, False
        ctx.finish_figures(html_parts)
        for future in _AHEAD.values():  # drawn ahead for another dataset (or inputs that changed since):
            future.cancel()  # not drawn at all if no worker has started them yet
        _AHEAD.clear()
    _skipped_notes(manifest, html_parts, available)
    html_parts["provenance"], parts["provenance"] = _sec_provenance(ctx, generated, ctx.warnings)
    available["provenance"] = True

    subject = manifest.get("subject") or {}
    sid = subject.get("id", "") if isinstance(subject, Mapping) else ""
    overview = []
    sc = parts.get("synergy-count", {})
    n_syn = {src: v.get("n") for src, v in sc.items()}
    if n_syn:
        overview.append("number of synergies " + ", ".join(
            f"N = <strong>{_e(n)}</strong> ({_e(src)})" for src, n in n_syn.items()))
    rp = parts.get("phases", {}).get("repetitions")
    if rp:
        overview.append(f"repetitions kept <strong>{_e(rp['n'])}</strong> (dropped {_e(rp['n_dropped'])}; "
                        f"paper {_e(rp['paper_n'])})")
    su = parts.get("simulation", {}).get("stood_up")
    if isinstance(su, Mapping) and "verdict" in su:
        overview.append(f"simulation stood up: <strong>{'yes' if su.get('verdict') else 'no'}</strong>")
    n_warn = sum(len(v) for v in parts["provenance"]["warnings"]["by_step"].values())
    overview.append(f'<a href="#warnings">{n_warn} warning(s)</a> from the chain')
    nav = "".join(f'<li><a href="#{k}">{_e(t)}</a>{"" if available.get(k) else " (not available)"}</li>'
                  for k, t in SECTIONS)
    page = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>sitstand report — {_e(sid)}</title>", f"<style>{_CSS}</style></head><body>",
        f"<h1>sitstand report — subject <code>{_e(sid)}</code></h1>",
        f"<p>Dataset <code>{_e(dataset)}</code>; generated {_e(generated)}, sitstand {_e(__version__)}. "
        "Standing up from a chair: synergies, inverse dynamics and forward simulation (paper Figs 4–6).</p>",
        f'<p class="overview">{" · ".join(overview)}</p>', f"<nav><ul>{nav}</ul></nav>",
    ]
    for key, title in SECTIONS:
        page.append(f'<section id="{key}"><h2>{_e(title)}</h2>\n{html_parts[key]}\n</section>')
    page.append("</body></html>")

    summary_path = out_html.parent / "summary.json"
    fig_names = list(ctx.figure_names)
    summary = {
        "report": {"sitstand_version": __version__, "generated": generated, "dataset": str(dataset),
                   "html": out_html.name, "figures": fig_names, "formats": list(FIGURE_FORMATS),
                   "sections": available},
        "subject": subject,
        "n_synergies": n_syn,
        "synergy_count": sc,
        "synergies": {src: v.get("synergies") for src, v in parts.get("synergies", {}).items()},
        "repetitions": parts.get("phases", {}).get("repetitions"),
        "phase_timing": parts.get("phases", {}).get("phase_timing"),
        "invdyn": parts.get("invdyn") or None,
        "simulation": ({**parts.get("simulation", {}), **parts.get("torque-shares", {})}
                       if available.get("simulation") or available.get("torque-shares") else None),
        "stick_figure": parts.get("stick-figure") or None,
        "provenance": {"recordings": parts["provenance"]["recordings"], "steps": parts["provenance"]["steps"],
                       "skipped": parts["provenance"]["skipped"]},
        "warnings": parts["provenance"]["warnings"],
    }
    if available.get("reference-angles"):  # only then: datasets without reference angles keep their summary
        summary["reference_angles"] = parts["reference-angles"]
    write_text(out_html, "\n".join(page) + "\n")
    write_json(summary_path, _clean(summary))
    ctx.write_keys()
    return ReportResult(out_html, tuple(ctx.figures), summary_path, tuple(ctx.warnings), available)
