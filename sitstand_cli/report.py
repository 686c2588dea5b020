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
"""

from __future__ import annotations

import base64
import contextlib
import html
import json
import math
import os
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from . import __version__
from .constants import JOINTS, MUSCLES
from .errors import SitstandError, SitstandWarning
from .figrender import render, render_pool, render_workers
from .store import MANIFEST, atomic_path, dumps, load_manifest, read_table, sha256_file, write_json, write_text

__all__ = ["ReportResult", "build_report", "SECTIONS", "FIGURE_FORMATS"]

#: (anchor id, title) of the page's sections, in order.
SECTIONS: tuple[tuple[str, str], ...] = (
    ("synergy-count", "1. Number of synergies"),
    ("synergies", "2. Muscle synergies"),
    ("simulation", "3. Simulated vs measured motion"),
    ("controller", "3b. Posture controller: stability margin, robustness, the paper gains"),
    ("stick-figure", "4. Stick figure of the simulated motion"),
    ("phases", "5. Phase timing"),
    ("invdyn", "6. Inverse dynamics: consistency check and torques"),
    ("torque-shares", "7. Muscle vs controller torque in the simulation"),
    ("provenance", "8. Provenance and warnings"),
)
FIGURE_FORMATS: tuple[str, ...] = ("png", "svg")

_DPI = 110
_RC = {
    "svg.hashsalt": "sitstand-report",
    "svg.fonttype": "none",
    "text.parse_math": False,  # names from input files are drawn literally (no mathtext)
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.25,
    "lines.linewidth": 1.4,
}
_MEASURE_LABEL = {"r2": "R²", "vaf": "VAF", "r2_grand": "R² (grand mean)"}
_PHASES = ("phase1_s", "phase2_s", "phase3_s", "phase4_s")
_PHASE_TEXT = {
    "phase1_s": "trunk bends forward (shoulder vx > p1)",
    "phase2_s": "hip rises (seat force < p2: seat-off)",
    "phase3_s": "body extends (knee most forward)",
    "phase4_s": "posture stabilises (shoulder vz < p4)",
}
_SOURCES = ("muscle", "posture", "viscosity", "feedforward")
_MEASURED = dict(color="0.15", linestyle="--", linewidth=1.2)
_SIMULATED = dict(color="C0", linestyle="-", linewidth=1.6)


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
# small helpers


def _e(value: Any) -> str:
    """HTML-escaped text of anything (quotes too, so it is safe inside attributes)."""
    return html.escape("" if value is None else str(value), quote=True)


def _num(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def _f(x: Any, digits: int = 3) -> str:
    """A number for a table cell; '—' when missing or not finite."""
    v = _num(x)
    if not math.isfinite(v):
        return "—"
    return f"{v:.{digits}f}"


def _g(x: Any, digits: int = 3) -> str:
    v = _num(x)
    if not math.isfinite(v):
        return "—"
    return f"{v:.{digits}g}"


def _pm(mean: Any, sd: Any, digits: int = 2) -> str:
    m, s = _num(mean), _num(sd)
    if not math.isfinite(m):
        return "—"
    return f"{m:.{digits}f} ± {s:.{digits}f}" if math.isfinite(s) else f"{m:.{digits}f}"


def _clean(obj: Any) -> Any:
    """JSON-safe copy: numpy → Python, NaN/inf → None, paths → str."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _compact(value: Any, limit: int = 400) -> str:
    """Short text form of a parameter value (JSON for containers), not yet escaped."""
    if isinstance(value, str):
        text = value
    else:
        try:
            text = json.dumps(_clean(value), ensure_ascii=False, sort_keys=False)
        except (TypeError, ValueError):
            text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _find(obj: Any, key: str) -> Any:
    """The value of ``key`` in ``obj`` or, breadth-first, in any dict nested inside it."""
    queue = [obj]
    while queue:
        cur = queue.pop(0)
        if isinstance(cur, Mapping):
            if key in cur:
                return cur[key]
            queue.extend(v for v in cur.values() if isinstance(v, (Mapping, list)))
        elif isinstance(cur, list):
            queue.extend(v for v in cur if isinstance(v, (Mapping, list)))
    return None


def _table(head: Sequence[str], rows: Iterable[Sequence[str]], cls: str = "") -> str:
    """An HTML table; ``head`` and cells are already-escaped HTML."""
    c = f' class="{cls}"' if cls else ""
    out = [f"<table{c}><thead><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr></thead><tbody>"]
    out += ["<tr>" + "".join(f"<td>{v}</td>" for v in r) + "</tr>" for r in rows]
    return "\n".join(out) + "</tbody></table>"


def _missing(what: Sequence[str], step: str) -> str:
    files = ", ".join(f"<code>{_e(w)}</code>" for w in what)
    return (f'<p class="na">Not available: run <code>sitstand {_e(step)}</code> '
            f"({files} not found).</p>")


class _Skip(Exception):
    """A section cannot be drawn; the message is HTML."""


#: What a malformed input raises while a section is drawn: a warning and a note, not a crash.
_EXPECTED = (SitstandError, KeyError, ValueError, TypeError, IndexError, OSError)


def _timestamp(value: str | None) -> str:
    if value is not None:
        return str(value)
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch and epoch.strip().isdigit():
        return datetime.fromtimestamp(int(epoch), tz=timezone.utc).isoformat(timespec="seconds")
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


# --------------------------------------------------------------------------------------------
# context: inputs read once, figures written as they are made


class _Context:
    def __init__(self, dataset: Path, fig_dir: Path, manifest: dict[str, Any]):
        self.dataset = dataset
        self.fig_dir = fig_dir
        self.manifest = manifest
        self.figures: list[Path] = []
        self.figure_names: list[str] = []
        self.warnings: list[str] = []
        self._cache: dict[str, Any] = {}
        self.pool: Any = None  # a process pool rendering the figures (None: each at once, here)
        self._pending: dict[str, tuple[Any, str, str, str]] = {}  # placeholder → (future, name, alt, caption)
        self._figs: dict[str, Figure] = {}  # placeholder → the figure, until a worker has drawn it

    def warn(self, message: str) -> None:
        if message not in self.warnings:
            self.warnings.append(message)
            warnings.warn(message, SitstandWarning, stacklevel=3)

    def has(self, rel: str) -> bool:
        return (self.dataset / rel).is_file()

    def table(self, rel: str):
        """The DataFrame of a Parquet file (cached), or None when absent."""
        if rel not in self._cache:
            self._cache[rel] = read_table(self.dataset / rel)[0] if self.has(rel) else None
        return self._cache[rel]

    def json(self, rel: str) -> dict[str, Any] | None:
        if rel not in self._cache:
            path = self.dataset / rel
            if not path.is_file():
                self._cache[rel] = None
            else:
                try:
                    self._cache[rel] = json.loads(path.read_text(encoding="utf-8"))
                except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                    raise SitstandError(f"{path}: not valid JSON ({exc})") from None
        return self._cache[rel]

    def step(self, name: str) -> dict[str, Any] | None:
        for entry in self.manifest.get("steps", []) or []:
            if isinstance(entry, Mapping) and entry.get("step") == name:
                return dict(entry)
        return None

    def save(self, fig: Figure, name: str, alt: str, caption_html: str = "") -> str:
        """Write ``fig`` as PNG and SVG; return the HTML ``<figure>`` with the PNG embedded.

        With a render pool the figure is rendered by a worker process and a placeholder is
        returned; :meth:`finish_figures` writes the files and puts the ``<figure>`` in."""
        if self.pool is None:
            return self._store(name, alt, caption_html, *render(fig, _DPI, _RC))
        key = f"\x00figure:{len(self._pending)}\x00"
        future = self.pool.submit(render, fig, _DPI, _RC)
        self._figs[key] = fig  # kept until drawn: a worker that fails leaves it to this process
        future.add_done_callback(lambda f, k=key: f.exception() is None and self._figs.pop(k, None))
        self._pending[key] = (future, name, alt, caption_html)
        return key

    def _store(self, name: str, alt: str, caption_html: str, png: bytes, svg: bytes, size_px: tuple[int, int]) -> str:
        for ext, data in (("png", png), ("svg", svg)):
            path = self.fig_dir / f"{name}.{ext}"
            with atomic_path(path) as tmp:
                tmp.write_bytes(data)
            self.figures.append(path)
        self.figure_names.append(name)
        b64 = base64.b64encode(png).decode("ascii")
        w, h = size_px
        cap = f"<figcaption>{caption_html}</figcaption>" if caption_html else ""
        return (f'<figure id="fig-{_e(name)}"><img src="data:image/png;base64,{b64}" alt="{_e(alt)}" '
                f'width="{w}" height="{h}">{cap}</figure>')

    def finish_figures(self, parts: dict[str, str]) -> None:
        """Wait for the pool's figures (in the order they were made), write them, and replace
        their placeholders in the HTML ``parts``; a figure that failed to render is a warning."""
        done: dict[str, str] = {}
        for key, (future, name, alt, caption_html) in self._pending.items():
            try:
                drawn = future.result()
            except Exception:  # noqa: BLE001 - e.g. a broken pool (a script without a main guard): draw it here
                drawn = None
            try:
                drawn = drawn or render(self._figs.pop(key), _DPI, _RC)
                done[key] = self._store(name, alt, caption_html, *drawn)
            except _EXPECTED as exc:  # the page is still written, the figure noted
                self.warn(f"report: figure {name} could not be drawn ({type(exc).__name__}: {exc})")
                done[key] = f'<p class="na">Figure {_e(name)} could not be drawn: {_e(exc)}</p>'
        self._pending.clear()
        self._figs.clear()
        for section, text in parts.items():
            if "\x00figure:" in text:
                for key, value in done.items():
                    text = text.replace(key, value)
                parts[section] = text

    def phase_means(self) -> dict[str, float]:
        """Mean start of each phase over the kept repetitions (window time, s); {} when absent."""
        reps = self.table("phases/repetitions.parquet")
        if reps is None:
            return {}
        kept = reps[~reps["dropped"].astype(bool)] if "dropped" in reps else reps
        out = {}
        for col in _PHASES:
            if col in kept:
                v = kept[col].to_numpy(float)
                v = v[np.isfinite(v)]
                if v.size:
                    out[col] = float(v.mean())
        return out


def _new_figure(w: float, h: float, *, grid: tuple[int, int] = (1, 1), left: float = 0.75, right: float = 0.2,
                bottom: float = 0.5, top: float = 0.35, wspace: float = 0.8, hspace: float = 0.45) -> Figure:
    """A figure of ``w`` × ``h`` inches whose panels (a ``grid`` of rows × columns) leave fixed
    margins and gaps, in inches, for the tick labels, axis labels, titles and a legend on top.

    A fixed layout, not matplotlib's constrained layout: measuring every text to place the axes
    was half of the report's time, and these figures have known, short labels."""
    rows, cols = grid
    aw = (w - left - right - (cols - 1) * wspace) / cols
    ah = (h - bottom - top - (rows - 1) * hspace) / rows
    fig = Figure(figsize=(w, h))
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wspace / aw if cols > 1 else 0.0, hspace=hspace / ah if rows > 1 else 0.0)
    return fig


def _figure_legend(fig: Figure, ax) -> None:
    """One legend for a grid of panels, above them (never over a curve)."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 1.0), ncol=len(handles), frameon=False)


def _phase_lines(ax, phases: Mapping[str, float], label: bool = True) -> None:
    for i, col in enumerate(_PHASES):
        if col in phases:
            ax.axvline(phases[col], color="0.45", linestyle=":", linewidth=1.0, zorder=0)
            if label:  # just above the frame, clear of legends and curves
                ax.annotate(f"P{i + 1}", (phases[col], 1.0), xycoords=("data", "axes fraction"),
                            xytext=(0, 1.5), textcoords="offset points", ha="center", va="bottom",
                            fontsize=7, color="0.35", annotation_clip=False)


def _cols(frame, prefix: str) -> list[int]:
    """Indices j (1-based) of columns named ``<prefix><j>_mean``."""
    out = []
    for c in frame.columns:
        if c.startswith(prefix) and c.endswith("_mean"):
            mid = c[len(prefix):-len("_mean")]
            if mid.isdigit():
                out.append(int(mid))
    return sorted(out)


# --------------------------------------------------------------------------------------------
# 1. number of synergies


#: Synergy sources in the order shown (``synergies/<source>/``); other folders follow, sorted.
_SYNERGY_SOURCES = ("emg", "invdyn", "invdyn_strength", "table")
_SOURCE_TEXT = {
    "emg": "from the filtered EMG (synergies/emg)",
    "invdyn": "from invdyn's activations m′ (synergies/invdyn: the paper's Figs 4–5, SPEC §5 unweighted)",
    "invdyn_strength": "from invdyn's activations m′, strength-weighted (synergies/invdyn_strength: what drives the simulation)",
    "table": "from a user's activation table (synergies/table)",
}
_SYNERGY_FILES = ("selection.json", "fits.parquet", "W.parquet")


def _synergy_sources(ctx: _Context) -> list[str]:
    """Sources with synergy outputs: sub-folders of ``synergies/`` holding any of their files."""
    root = ctx.dataset / "synergies"
    if not root.is_dir():
        return []
    found = [d.name for d in root.iterdir() if d.is_dir() and any((d / f).is_file() for f in _SYNERGY_FILES)]
    return [s for s in _SYNERGY_SOURCES if s in found] + sorted(s for s in found if s not in _SYNERGY_SOURCES)


def _file_key(source: str) -> str:
    """A source name usable in a file name."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in source)


def _per_source(ctx: _Context, what: str, fn) -> tuple[str, dict[str, Any]]:
    """Run ``fn(ctx, source)`` for every synergy source; a broken source is a warning, not the end."""
    sources = _synergy_sources(ctx)
    if not sources:
        raise _Skip(_missing([f"synergies/<source>/{f}" for f in _SYNERGY_FILES[:2]], "extract-synergies"))
    body, out = [], {}
    for src in sources:
        body.append(f"<h3>Synergies {_e(_SOURCE_TEXT.get(src, f'from synergies/{src}'))}</h3>")
        try:
            html_part, out[src] = fn(ctx, src)
            body.append(html_part)
        except _Skip as skip:
            body.append(str(skip))
        except _EXPECTED as exc:
            ctx.warn(f"report: {what} of synergies/{src} could not be drawn ({type(exc).__name__}: {exc})")
            body.append(f'<p class="na">Could not be built: {_e(exc)}</p>')
    if not out:
        raise _Skip("\n".join(body))
    return "\n".join(body), out


def _sec_synergy_count(ctx: _Context) -> tuple[str, dict[str, Any]]:
    return _per_source(ctx, "the fit vs N", _synergy_count)


def _synergy_count(ctx: _Context, source: str) -> tuple[str, dict[str, Any]]:
    base = f"synergies/{source}"
    sel_doc = ctx.json(f"{base}/selection.json")
    fits = ctx.table(f"{base}/fits.parquet")
    if sel_doc is None and fits is None:
        raise _Skip(_missing([f"{base}/selection.json", f"{base}/fits.parquet"], f"extract-synergies --source {source}"))
    sel = dict((sel_doc or {}).get("selection") or {})
    measure = str(sel.get("measure") or "r2")
    step = ctx.step(f"extract-synergies:{source}") or ctx.step("extract-synergies") or {}
    alpha = _num((step.get("parameters") or {}).get("alpha", 0.05))
    alpha = alpha if 0 < alpha < 1 else 0.05
    if sel.get("summary"):
        rows = [dict(r) for r in sel["summary"]]
        ns = np.array([int(r["n"]) for r in rows])
        mean = np.array([_num(r.get("mean")) for r in rows])
        sd = np.array([_num(r.get("sd", r.get("std"))) for r in rows])
        count = np.array([int(_num(r.get("count", 0)) if math.isfinite(_num(r.get("count"))) else 0) for r in rows])
    elif fits is not None and measure in fits:
        g = fits.groupby("n")[measure]
        ns = np.array(sorted(fits["n"].unique()), dtype=int)
        mean = g.mean().reindex(ns).to_numpy(float)
        sd = g.std().reindex(ns).to_numpy(float)
        count = g.count().reindex(ns).to_numpy(int)
    else:
        raise SitstandError(f"{base}/fits.parquet: no column {measure!r} and no summary in selection.json")
    order = np.argsort(ns)
    ns, mean, sd, count = ns[order], mean[order], sd[order], count[order]
    chosen = int(sel["n"]) if sel.get("n") is not None else None
    threshold = _num(sel.get("threshold"))
    tukey = [dict(r) for r in (sel.get("tukey") or [])]
    anova = sel.get("anova") or None
    mlabel = _MEASURE_LABEL.get(measure, measure)

    fig = _new_figure(7.0, 3.8, top=0.3)
    ax = fig.add_subplot()
    if fits is not None and measure in fits and "n" in fits:
        rng = np.random.default_rng(0)
        x = fits["n"].to_numpy(float)
        ax.scatter(x + rng.uniform(-0.12, 0.12, x.size), fits[measure].to_numpy(float), s=6,
                   color="0.6", alpha=0.6, zorder=1, label="repetitions", linewidths=0)
    ax.errorbar(ns, mean, yerr=np.nan_to_num(sd), fmt="o-", color="C0", capsize=3, ms=4,
                zorder=3, label=f"mean ± SD of {mlabel}")
    if math.isfinite(threshold):
        ax.axhline(threshold, color="C3", linestyle="--", linewidth=1.0, label=f"threshold {threshold:g}")
    if chosen is not None and chosen in ns:
        i = int(np.flatnonzero(ns == chosen)[0])
        ax.plot([chosen], [mean[i]], "o", ms=13, mfc="none", mec="C3", mew=2.0, zorder=4,
                label=f"chosen N = {chosen}")
    top = np.nanmax(mean + np.nan_to_num(sd)) if np.isfinite(mean).any() else 1.0
    bottom = np.nanmin(mean - np.nan_to_num(sd)) if np.isfinite(mean).any() else 0.0
    span = max(top - bottom, 0.05)
    sig_pairs = []
    for r in tukey:
        p = _num(r.get("p"))
        if not (math.isfinite(p) and p < alpha):
            continue
        n0, n1 = int(r["n"]), int(r["n_next"])
        sig_pairs.append((n0, n1, p))
        sel_i = np.isin(ns, [n0, n1])
        y = np.nanmax((mean + np.nan_to_num(sd))[sel_i]) + 0.04 * span
        stars = "***" if p < 0.001 else "**" if p < 0.01 else "*"
        ax.plot([n0 + 0.08, n0 + 0.08, n1 - 0.08, n1 - 0.08], [y - 0.015 * span, y, y, y - 0.015 * span],
                color="0.25", linewidth=0.8)
        ax.text((n0 + n1) / 2, y, stars, ha="center", va="bottom", fontsize=9,
                bbox={"boxstyle": "square,pad=0.05", "facecolor": "white", "edgecolor": "none"})
    ax.set_ylim(top=max(top + 0.14 * span, threshold + 0.05 * span if math.isfinite(threshold) else -np.inf))
    ax.set_xticks(ns)
    ax.set_xlabel("number of synergies N")
    ax.set_ylabel(mlabel)
    ax.set_title(f"Fit of the synergy model vs N ({mlabel}, {source})")
    ax.legend(loc="lower right", frameon=False)

    n_rep = int(np.nanmax(count)) if count.size else 0
    cap = [f"Mean ± SD of {_e(mlabel)} over {n_rep} repetitions for N = {int(ns.min())}…{int(ns.max())} "
           f"(grey dots: single repetitions)."]
    if math.isfinite(threshold):
        cap.append(f"Dashed: threshold {_e(f'{threshold:g}')}.")
    if chosen is not None:
        cap.append(f"Ring: chosen N = {chosen} (rule <code>{_e(sel.get('rule'))}</code>).")
    if anova:
        cap.append(f"One-way ANOVA over N: F = {_e(_g(anova.get('F'), 4))}, p = {_e(_g(anova.get('p'), 3))}.")
    else:
        cap.append("No ANOVA was run.")
    if tukey:
        cap.append(f"Tukey–Kramer between neighbouring N: * p &lt; {alpha:g}, ** p &lt; 0.01, *** p &lt; 0.001.")
    body = [ctx.save(fig, f"fit_vs_n_{_file_key(source)}", f"{mlabel} vs number of synergies ({source})", " ".join(cap))]
    if chosen is not None:
        body.append(f'<p class="result">Chosen number of synergies: <strong>N = {chosen}</strong>. '
                    f"{_e(sel.get('reason', ''))}</p>")
    step_p = {int(r["n"]): _num(r.get("p")) for r in tukey}
    rows = []
    for k, m, s, c in zip(ns, mean, sd, count):
        p = step_p.get(int(k), math.nan)
        mark = ("significant" if p < alpha else "n.s.") if math.isfinite(p) else "—"
        rows.append([str(int(k)) + (" (chosen)" if chosen == int(k) else ""), _f(m, 4), _f(s, 4), str(int(c)),
                     _g(p, 3), mark])
    body.append(_table(["N", f"mean {_e(mlabel)}", "SD", "repetitions", "Tukey p (N→N+1)", f"at α = {alpha:g}"],
                       rows, "num"))
    summary = {
        "n": chosen, "rule": sel.get("rule"), "measure": measure, "threshold": sel.get("threshold"),
        "reason": sel.get("reason"), "anova": anova, "alpha": alpha,
        "fit": [{"n": int(k), "mean": m, "sd": s, "count": int(c)} for k, m, s, c in zip(ns, mean, sd, count)],
        "significant_steps": [{"n": a, "n_next": b, "p": p} for a, b, p in sig_pairs],
    }
    return "\n".join(body), summary


# --------------------------------------------------------------------------------------------
# 2. synergies


def _sec_synergies(ctx: _Context) -> tuple[str, dict[str, Any]]:
    return _per_source(ctx, "the synergies", _synergies)


def _synergies(ctx: _Context, source: str) -> tuple[str, dict[str, Any]]:
    base = f"synergies/{source}"
    W = ctx.table(f"{base}/W.parquet")
    if W is None:
        raise _Skip(_missing([f"{base}/W.parquet"], f"extract-synergies --source {source}"))
    from .synergies import trapezoid

    C = ctx.table(f"{base}/C.parquet")
    traps = ctx.table(f"{base}/trapezoids.parquet")
    sim = ctx.table(f"{base}/similarity.parquet")
    phases = ctx.phase_means()
    names = [str(m) for m in W["muscle"]]
    order = [names.index(m) for m in MUSCLES if m in names] + [i for i, m in enumerate(names) if m not in MUSCLES]
    labels = [names[i] for i in order]
    js = _cols(W, "W")
    if not js:
        raise SitstandError(f"{base}/W.parquet: no W<j>_mean columns")
    body, out = [], []
    if C is None:
        body.append(_missing([f"{base}/C.parquet"], f"extract-synergies --source {source}"))
    for j in js:
        wm = W[f"W{j}_mean"].to_numpy(float)[order]
        ws = W[f"W{j}_sd"].to_numpy(float)[order] if f"W{j}_sd" in W else np.zeros_like(wm)
        fig = _new_figure(10.0, 2.9, grid=(1, 2), left=0.6, bottom=0.45, top=0.5, wspace=0.75)
        gs = fig.add_gridspec(1, 2, width_ratios=[1.0, 1.25])
        ax = fig.add_subplot(gs[0])
        x = np.arange(len(labels))
        ax.bar(x, wm, yerr=np.nan_to_num(ws), color=f"C{(j - 1) % 10}", alpha=0.85, capsize=2,
               error_kw={"linewidth": 0.8})
        ax.set_xticks(x, labels, rotation=90 if len(labels) > 16 else 0, fontsize=7.5)
        ax.set_ylim(bottom=0)
        ax.grid(axis="x", visible=False)
        ax.set_ylabel("weight")
        ax.set_title(f"Synergy {j} ({source}): muscle weights (mean ± SD)")
        entry: dict[str, Any] = {"synergy": j,
                                 "weights": {m: {"mean": a, "sd": b} for m, a, b in zip(labels, wm, ws)}}
        top_i = np.argsort(np.nan_to_num(wm))[::-1]
        dominant = [labels[i] for i in top_i[:4] if np.isfinite(wm[i]) and wm[i] >= 0.5 * wm[top_i[0]]]
        entry["dominant_muscles"] = dominant
        ax2 = fig.add_subplot(gs[1])
        trap_txt = ""
        if C is not None and f"C{j}_mean" in C:
            t = C["time"].to_numpy(float)
            cm = C[f"C{j}_mean"].to_numpy(float)
            cs = C[f"C{j}_sd"].to_numpy(float) if f"C{j}_sd" in C else np.zeros_like(cm)
            ax2.fill_between(t, cm - np.nan_to_num(cs), cm + np.nan_to_num(cs), color=f"C{(j - 1) % 10}",
                             alpha=0.25, linewidth=0, label="± SD")
            ax2.plot(t, cm, color=f"C{(j - 1) % 10}", label="mean")
            if traps is not None and "synergy" in traps:
                row = traps[traps["synergy"].astype(int) == j]
                if len(row):
                    r = row.iloc[0]
                    pars = [float(r[k]) for k in ("onset", "plateau_start", "plateau_end", "offset", "height")]
                    ax2.plot(t, trapezoid(t, *pars), color="0.1", linestyle="--", linewidth=1.1, label="trapezoid")
                    entry["trapezoid"] = {k: _num(r[k]) for k in r.index if k != "synergy"}
                    trap_txt = (f"trapezoid onset {pars[0]:.2f} s, plateau {pars[1]:.2f}–{pars[2]:.2f} s, "
                                f"offset {pars[3]:.2f} s, height {pars[4]:.2f}"
                                + (f", R² {_num(r['r2']):.2f}" if "r2" in r.index else ""))
            _phase_lines(ax2, phases)
            ax2.set_xlim(t.min(), t.max())
            top = np.nanmax(cm + np.nan_to_num(cs)) if np.isfinite(cm).any() else 1.0
            ax2.set_ylim(0, 1.3 * top if top > 0 else 1.0)
            ax2.legend(loc="upper right", frameon=False, ncol=3)
        else:
            ax2.text(0.5, 0.5, "activation coefficients not available", ha="center", va="center",
                     transform=ax2.transAxes, color="0.4")
        ax2.set_xlabel("window time (s)")
        ax2.set_ylabel("activation coefficient")
        ax2.set_title(f"Synergy {j} ({source}): activation coefficient", pad=13 if phases else 6)
        if sim is not None and f"synergy_{j}" in sim:
            entry["mean_similarity"] = float(np.nanmean(sim[f"synergy_{j}"].to_numpy(float)))
        cap = f"Synergy {j}: dominant muscles {_e(', '.join(dominant) or '—')}"
        if trap_txt:
            cap += f"; {_e(trap_txt)}"
        if "mean_similarity" in entry:
            cap += f"; mean cosine similarity to the reference {entry['mean_similarity']:.2f}"
        body.append(ctx.save(fig, f"synergy_{_file_key(source)}_{j}", f"synergy {j} ({source})", cap + "."))
        out.append(entry)
    lines = (" Dotted lines: mean phase starts P1–P4 (phases/repetitions.parquet)." if phases
             else " Phase starts not available (run <code>sitstand segment-phases</code>).")
    body.insert(0, f"<p>{len(js)} synergies; muscles in the order {_e(', '.join(labels))}. Activation "
                   f"coefficients over window time, mean ± SD over repetitions, the fitted trapezoid "
                   f"dashed.{lines}</p>")
    return "\n".join(body), {"synergies": out}


# --------------------------------------------------------------------------------------------
# 3./4./7. simulation


def _trajectory(ctx: _Context):
    traj = ctx.table("simulate/trajectory.parquet")
    if traj is None:
        raise _Skip(_missing(["simulate/trajectory.parquet"], "simulate"))
    if "time" not in traj:
        raise SitstandError("simulate/trajectory.parquet: no 'time' column")
    t = traj["time"].to_numpy(float)
    valid = traj["valid"].to_numpy().astype(bool) if "valid" in traj else np.ones(t.size, bool)
    return traj, t, valid


def _masked(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return np.where(valid, values, np.nan)


def _sim_errors(traj, valid: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {"theta_rms_deg": {}, "theta_peak_deg": {}, "n_samples": int(valid.sum())}
    for k, joint in enumerate(JOINTS, start=1):
        a, b = f"theta_{k}", f"theta_target_{k}"
        if a in traj and b in traj:
            d = np.rad2deg(traj[a].to_numpy(float) - traj[b].to_numpy(float))[valid]
            d = d[np.isfinite(d)]
            out["theta_rms_deg"][joint] = float(np.sqrt(np.mean(d * d))) if d.size else math.nan
            out["theta_peak_deg"][joint] = float(np.max(np.abs(d))) if d.size else math.nan
    for c in ("x", "z"):
        a, b = f"chair_F{c}", f"seat_F{c}"
        if a in traj and b in traj:
            d = (traj[a].to_numpy(float) - traj[b].to_numpy(float))[valid]
            d = d[np.isfinite(d)]
            out.setdefault("chair_force_rms_n", {})[f"F{c}"] = float(np.sqrt(np.mean(d * d))) if d.size else math.nan
            out.setdefault("chair_force_peak_n", {})[f"F{c}"] = float(np.max(np.abs(d))) if d.size else math.nan
    return out


def _diverged_time(t: np.ndarray, valid: np.ndarray, sim_summary: Mapping[str, Any] | None) -> float | None:
    div = (sim_summary or {}).get("diverged")
    if isinstance(div, Mapping) and div.get("flag"):
        v = _num(div.get("time_s"))
        if math.isfinite(v):
            return v
    if (~valid).any():
        return float(t[np.flatnonzero(~valid)[0]])
    return None


def _verdict_html(sim_summary: Mapping[str, Any] | None) -> tuple[str, dict[str, Any]]:
    if not sim_summary:
        return (_missing(["simulate/summary.json"], "simulate"), {})
    su = sim_summary.get("stood_up")
    div = sim_summary.get("diverged")
    out: dict[str, Any] = {"stood_up": su, "diverged": div}
    parts = []
    if isinstance(su, Mapping):
        verdict = su.get("verdict")
        if isinstance(verdict, list):
            verdict = verdict[0] if verdict else None
        reasons = su.get("reasons", su.get("reason"))
        if isinstance(reasons, (list, tuple)):
            reasons = "; ".join(str(r) for r in reasons)
        ok = bool(verdict)
        parts.append(f'<p class="result {"good" if ok else "bad"}">Stood up: <strong>{"yes" if ok else "no"}'
                     f"</strong>{' — ' + _e(reasons) if reasons else ''}</p>")
    elif su is not None:
        parts.append(f'<p class="result">Stood up: <strong>{_e(_compact(su))}</strong></p>')
    if isinstance(div, Mapping):
        if div.get("flag"):
            parts.append(f'<p class="result bad">Diverged at t = {_e(_f(div.get("time_s")))} s '
                         f"(joint {_e(div.get('joint'))}).</p>")
        else:
            parts.append('<p class="result good">The simulation did not diverge.</p>')
    return "\n".join(parts), out


def _configured(doc: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    """The configured simulation's summary: simulate/summary.json keeps it under
    summary.configured (beside the companions); a flat summary is that simulation itself."""
    if isinstance(doc, Mapping) and isinstance(doc.get("summary"), Mapping) and "configured" in doc["summary"]:
        inner = doc["summary"]
        return dict(inner["configured"]) | {"config": inner.get("config")}
    return doc


def _sec_simulation(ctx: _Context) -> tuple[str, dict[str, Any]]:
    traj, t, valid = _trajectory(ctx)
    sim_summary = _configured(ctx.json("simulate/summary.json"))
    t_div = _diverged_time(t, valid, sim_summary)
    body = []
    verdict_html, verdict = _verdict_html(sim_summary)
    body.append(verdict_html)

    fig = _new_figure(10.0, 5.4, grid=(2, 2), top=0.65, hspace=0.4)
    axes = fig.subplots(2, 2, sharex=True)
    for k, ax in enumerate(axes.flat, start=1):
        if f"theta_target_{k}" in traj:
            ax.plot(t, np.rad2deg(traj[f"theta_target_{k}"].to_numpy(float)), label="measured (target)", **_MEASURED)
        if f"theta_{k}" in traj:
            ax.plot(t, np.rad2deg(_masked(traj[f"theta_{k}"].to_numpy(float), valid)), label="simulated", **_SIMULATED)
        if t_div is not None:
            ax.axvline(t_div, color="C3", linewidth=1.0, label="diverged")
        ax.set_title(f"θ{k} ({JOINTS[k - 1]})")
        ax.set_ylabel("angle (deg)")
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    _figure_legend(fig, axes[0, 0])
    body.append(ctx.save(fig, "sim_angles", "simulated vs measured joint angles",
                         "Joint angles θ1–θ4 (deg): simulated (solid) vs measured average (dashed), "
                         "simulate/trajectory.parquet." + (f" Red: divergence at {t_div:.3f} s." if t_div is not None else "")))

    seat_kind = "measured" if (_find(ctx.json("invdyn/summary.json") or {}, "seat_force_source")
                               or "measured") == "measured" else "estimated"
    fig = _new_figure(10.0, 2.9, grid=(1, 2), top=0.6)
    axes = fig.subplots(1, 2, sharex=True)
    for ax, c, name in zip(axes, ("x", "z"), ("horizontal", "vertical")):
        if f"seat_F{c}" in traj:
            ax.plot(t, traj[f"seat_F{c}"].to_numpy(float), label=f"{seat_kind} seat", **_MEASURED)
        if f"chair_F{c}" in traj:
            ax.plot(t, _masked(traj[f"chair_F{c}"].to_numpy(float), valid), label="simulated chair", **_SIMULATED)
        if t_div is not None:
            ax.axvline(t_div, color="C3", linewidth=1.0)
        ax.set_title(f"Seat reaction force, {name} (F{c})")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("force (N)")
    _figure_legend(fig, axes[0])
    body.append(ctx.save(fig, "sim_seat_force", "simulated vs measured seat reaction force",
                         "Seat reaction force (N), horizontal and vertical: simulated chair force (solid) vs "
                         f"{seat_kind} seat force (dashed"
                         + ("; no seat sensor: from the momentum balance, invdyn" if seat_kind == "estimated" else "")
                         + ")."))

    err = _sim_errors(traj, valid)
    rows = [[_e(j), _f(err["theta_rms_deg"].get(j), 2), _f(err["theta_peak_deg"].get(j), 2)] for j in JOINTS]
    body.append("<h3>Tracking error (from the trajectory, valid samples)</h3>")
    body.append(_table(["joint", "RMS (deg)", "peak (deg)"], rows, "num"))
    if "chair_force_rms_n" in err:
        rows = [[f"F{c}", _f(err["chair_force_rms_n"].get(f"F{c}"), 1), _f(err["chair_force_peak_n"].get(f"F{c}"), 1)]
                for c in ("x", "z")]
        body.append(_table(["seat force", "RMS (N)", "peak (N)"], rows, "num"))
    stored = (sim_summary or {}).get("errors")
    if stored is not None:
        body.append(f'<details><summary>errors as stored in simulate/summary.json</summary>'
                    f"<pre>{_e(dumps(_clean(stored)))}</pre></details>")
    config = (sim_summary or {}).get("config")
    if config is not None:
        body.append(f'<details><summary>simulation configuration (simulate/summary.json)</summary>'
                    f"<pre>{_e(dumps(_clean(config)))}</pre></details>")
    summary = {"errors": stored if stored is not None else err, "errors_from_trajectory": err,
               "duration_s": float(t[-1] - t[0]) if t.size else None, "samples": int(t.size),
               "valid_samples": int(valid.sum())} | verdict
    return "\n".join(body), summary


def _sim_row(label: str, r: Mapping[str, Any] | None) -> list[str]:
    """One row of the controller table from a stored simulation summary."""
    if not isinstance(r, Mapping):
        return [_e(label)] + ["—"] * 7
    su, div = r.get("stood_up") or {}, r.get("diverged") or {}
    rms = (r.get("errors") or {}).get("theta_rms_deg") or {}
    share = ((r.get("torque_shares") or {}).get("all") or {}).get("posture")
    return ([_e(label), "yes" if su.get("verdict") else f"no ({_e(su.get('reason', ''))})"]
            + [_f(rms.get(j), 2) for j in JOINTS]
            + [_f(100 * _num(share), 1), _f(div.get("time_s"), 3) if div.get("flag") else "no"])


def _sec_controller(ctx: _Context) -> tuple[str, dict[str, Any]]:
    """Designed gains and their stability margin along the rise, the robustness companions and
    the paper's controller on the same drive, and the two synergy analyses side by side."""
    doc = ctx.json("simulate/summary.json")
    if not doc:
        raise _Skip(_missing(["simulate/summary.json"], "simulate"))
    s = doc.get("summary", doc)
    if "configured" not in s:  # a summary of one simulation only
        s = {"configured": s, "config": s.get("config") or {}}
    body, out = [], {}
    gains = s.get("gains") or {}
    design = s.get("design")
    table = gains.get("table")
    if table is not None:
        head = "designed per subject" if gains.get("mode") == "design" else f"preset {s.get('config', {}).get('preset')!s}"
        body.append(f"<p>Posture gains ({_e(head)}, {_e(gains.get('pos_mode'))} mode; rows Kp^q N·m/rad and "
                    f"Kp^q̇ N·m·s/rad; delay λ = {_e(_f(s.get('config', {}).get('delay_s'), 3))} s).</p>")
        mats = gains.get("matrices")
        if isinstance(mats, Mapping):  # full 4×4 matrices: one row per segment
            rows = [[_e(f"{name} row {j}")] + [_f(v, 1) for v in mats[key][k]]
                    for key, name in (("Kq", "K_q"), ("Kdq", "K_q̇")) for k, j in enumerate(JOINTS)]
        else:
            rows = [[_e(name)] + [_f(v, 1) for v in table[i]] for i, name in ((0, "Kp^q"), (3, "Kp^q̇"))]
        body.append(_table(["gain", *JOINTS], rows, "num"))
        out["gains"] = gains
    if isinstance(design, Mapping) and design.get("roots_per_s"):
        t = np.asarray(design["posture_time_s"], float)
        r = np.asarray(design["roots_per_s"], float)
        r0 = np.asarray(design.get("start_roots_per_s") or [], float)
        half = t.size // 2 if design.get("drive_roots_per_s") else t.size
        fig = _new_figure(7.0, 3.0, top=0.55)
        ax = fig.subplots()
        ax.axhline(0.0, color="0.5", linewidth=0.8)
        ax.plot(t[:half], r[:half], "o-", color="C0", label="designed, muscles at m′")
        if half < t.size:
            ax.plot(t[half:], r[half:], "s--", color="C1", label="designed, muscles at the synergy drive")
        if r0.size == t.size:
            ax.plot(t[:half], r0[:half], ":", color="0.4", label="start gains, m′")
        ax.set_xlabel("posture: time in the window (s)")
        ax.set_ylabel("rightmost root (1/s)")
        _figure_legend(fig, ax)
        worst = _num(design.get("worst_root_per_s"))
        body.append(ctx.save(fig, "stability_margin", "stability margin along the rise",
                             "Stability margin along the rise: real part of the rightmost root of the linearised "
                             "delayed closed loop (Chebyshev discretisation of the delay) at the postures from seat-off "
                             f"to standing; below 0 is stable. Worst {_e(_f(worst, 3))} 1/s at t = "
                             f"{_e(_f(design.get('worst_time_s'), 3))} s; design took {_e(_f(design.get('elapsed_s'), 1))} s."))
        out["design"] = {"worst_root_per_s": worst, "worst_time_s": design.get("worst_time_s")}
    rows = [_sim_row("as configured", s.get("configured")), _sim_row("all synergies off", s.get("all_synergies_off"))]
    rows += [_sim_row(str(r.get("label")), r) for r in s.get("robustness") or []]
    if s.get("paper_preset") is not None:
        rows.append(_sim_row("paper's controller (Table 1, joint mode, B = 0)", s.get("paper_preset")))
    body.append("<h3>Robustness and the paper's controller (same synergy drive, one batch)</h3>")
    body.append(_table(["simulation", "stood up", *(f"RMS {j} (deg)" for j in JOINTS), "posture PID share (%)",
                        "diverged at (s)"], rows, "num"))
    out["robustness"] = [{"label": r.get("label"), "stood_up": (r.get("stood_up") or {}).get("verdict")}
                         for r in s.get("robustness") or []]
    syn_rows = []
    for key, label in (("invdyn", "SPEC §5: unweighted NMF of m′ (paper's Figs 4–5)"),
                       ("invdyn_strength", "strength-weighted NMF of m′ (drives the simulation)")):
        entry = ctx.step(f"extract-synergies:{key}")
        if not entry:
            continue
        sm = entry.get("summary") or {}
        drive = sm.get("drive") or {}
        syn_rows.append([_e(label), _e(sm.get("n")), _e(sm.get("measure")), _f(sm.get("mean_fit"), 4),
                         _f(drive.get("r2"), 4), _f(drive.get("r2_weighted"), 4)])
    if syn_rows:
        body.append("<h3>Synergies of m′: the paper's analysis and the simulation's drive</h3>")
        body.append("<p>Count chosen per repetition by the same rule; mean fit over repetitions at that count "
                    "(of the weighted matrices for the weighted analysis); the drive is the factorisation of the "
                    "repetitions' average m′ at that count (R² of W′C to m′, and of W_sC to diag(s) m′).</p>")
        body.append(_table(["analysis", "N", "measure", "mean fit", "drive R²", "drive R² (weighted)"], syn_rows, "num"))
    return "\n".join(body), out


def _segment_lengths(ctx: _Context) -> tuple[np.ndarray | None, str]:
    """Segment lengths (m) the simulation used, and where they came from."""
    from .model.segments import PRESETS, segment_params

    for rel in ("simulate/summary.json", "invdyn/summary.json"):
        doc = ctx.json(rel)
        if not doc:
            continue
        stack = [doc]
        while stack:  # the first dict holding a 4-value length_m
            cur = stack.pop(0)
            if isinstance(cur, Mapping):
                L = cur.get("length_m")
                if isinstance(L, (list, tuple)) and len(L) == 4:
                    arr = np.array([_num(v) for v in L])
                    if np.all(np.isfinite(arr)) and np.all(arr > 0):
                        return arr, f"{rel} ({cur.get('name', 'segment parameters')})"
                stack.extend(v for v in cur.values() if isinstance(v, (Mapping, list)))
            elif isinstance(cur, list):
                stack.extend(v for v in cur if isinstance(v, (Mapping, list)))
    for rel in ("simulate/summary.json", "invdyn/summary.json"):
        name = _find(ctx.json(rel) or {}, "segments")
        if isinstance(name, str) and name in PRESETS:
            try:
                return segment_params(name).length_m.copy(), f"{rel} (preset {name})"
            except SitstandError:
                pass
    return None, ""


def _sec_stick(ctx: _Context) -> tuple[str, dict[str, Any]]:
    traj, t, valid = _trajectory(ctx)
    from .model.segments import SegmentParams
    from .model.skeleton import joint_positions

    idx_valid = np.flatnonzero(valid)
    if idx_valid.size == 0:
        raise _Skip('<p class="na">The simulation has no valid sample to draw.</p>')
    idx = np.unique(np.linspace(idx_valid[0], idx_valid[-1], 10).round().astype(int))
    idx = idx[valid[idx]]
    have_theta = all(f"theta_{k}" in traj for k in range(1, 5))
    have_target = all(f"theta_target_{k}" in traj for k in range(1, 5))
    L, source = _segment_lengths(ctx)
    mode = "segments"
    pts = tgt = None
    if L is not None and have_theta:
        seg = SegmentParams(length_m=L, mass_kg=np.ones(4), com_m=L / 2, inertia_kgm2=np.ones(4), name=source)
        theta = np.column_stack([traj[f"theta_{k}"].to_numpy(float) for k in range(1, 5)])[idx]
        pts = joint_positions(theta, seg)
        if have_target:
            th_t = np.column_stack([traj[f"theta_target_{k}"].to_numpy(float) for k in range(1, 5)])[idx]
            if np.all(np.isfinite(th_t)):
                tgt = joint_positions(th_t, seg)
        if all(c in traj for c in ("hip_x", "hip_z")):  # the lengths must reproduce the stored hip path
            hip = np.column_stack([traj["hip_x"].to_numpy(float), traj["hip_z"].to_numpy(float)])[idx]
            dev = float(np.nanmax(np.abs(hip - pts[:, 2])))
            if dev > 0.01:
                ctx.warn(f"stick figure: segment lengths from {source} put the hip up to {dev:.3f} m away from "
                         "simulate/trajectory.parquet's hip path; drew the stored hip/shoulder paths instead")
                pts = None
    if pts is None:
        if not all(c in traj for c in ("hip_x", "hip_z", "shoulder_x", "shoulder_z")):
            raise _Skip('<p class="na">Not available: no segment parameters in simulate/summary.json or '
                        "invdyn/summary.json and no hip/shoulder paths in simulate/trajectory.parquet.</p>")
        if L is None:
            ctx.warn("stick figure: no segment parameters found in simulate/summary.json or invdyn/summary.json; "
                     "drew ankle → hip → shoulder from simulate/trajectory.parquet")
        mode = "hip-shoulder"
        n = idx.size
        pts = np.zeros((n, 3, 2))
        pts[:, 1] = np.column_stack([traj["hip_x"], traj["hip_z"]]).astype(float)[idx]
        pts[:, 2] = np.column_stack([traj["shoulder_x"], traj["shoulder_z"]]).astype(float)[idx]
        tgt = None
    xs = pts[..., 0]
    width = max(float(np.nanmax(xs) - np.nanmin(xs)), 0.3)
    spacing = width + 0.15
    height = max(float(np.nanmax(pts[..., 1])), 0.5)
    fig = _new_figure(min(1.5 + 0.95 * len(idx), 11.0), 3.4, left=0.6, right=0.1, bottom=0.15, top=0.3)
    ax = fig.add_subplot()
    ax.grid(False)
    x_lo = float(np.nanmin(xs))
    for i, (ii, p) in enumerate(zip(idx, pts)):
        off = i * spacing - x_lo
        if tgt is not None:
            ax.plot(tgt[i, :, 0] + off, tgt[i, :, 1], color="0.7", linewidth=2.2, solid_capstyle="round", zorder=1)
        ax.plot(p[:, 0] + off, p[:, 1], color="C0", linewidth=2.0, marker="o", ms=3.5, zorder=2,
                solid_capstyle="round")
        ax.text(off, -0.06 * height, f"{t[ii]:.2f} s", ha="center", va="top", fontsize=8.5)
    ax.axhline(0.0, color="0.3", linewidth=0.8)
    ax.set_aspect("equal")
    ax.set_ylim(-0.16 * height, 1.08 * height)
    ax.set_xticks([])
    ax.set_yticks(np.arange(0.0, 1.08 * height, 0.5))
    ax.set_ylabel("height (m)")
    for s in ("bottom", "top", "right"):
        ax.spines[s].set_visible(False)
    ax.set_title("Simulated motion (blue)" + (", measured average (grey)" if tgt is not None else ""))
    if mode == "segments":
        cap = (f"Ankle → knee → hip → lumbar → shoulder at {len(idx)} instants of the simulation (poses spread "
               f"left to right), segment lengths {_e(', '.join(f'{v:.3f}' for v in L))} m from {_e(source)}.")
    else:
        cap = f"Ankle → hip → shoulder at {len(idx)} instants (stored paths; no segment parameters found)."
    if not valid.all():
        cap += f" Valid samples only: the simulation stops at {t[idx_valid[-1]]:.3f} s."
    body = ctx.save(fig, "stick_figure", "stick figure of the simulated motion", cap)
    return body, {"mode": mode, "instants_s": t[idx].tolist(), "segment_lengths_m": None if L is None else L.tolist()}


def _shares_table(raw: Any) -> dict[str, dict[str, float]]:
    """Normalise torque shares to {joint or 'all': {source: share}} from the forms a summary may use."""
    def scalar(v: Any) -> float:
        while isinstance(v, (list, tuple)) and len(v) == 1:
            v = v[0]
        return _num(v)

    out: dict[str, dict[str, float]] = {}
    if not isinstance(raw, Mapping):
        return out
    keys = set(raw)
    if keys & set(JOINTS):  # {joint: {source: share}}
        for j, v in raw.items():
            if isinstance(v, Mapping):
                out[str(j)] = {str(s): scalar(x) for s, x in v.items()}
    elif keys & set(_SOURCES):  # {source: [per joint] | {joint: share}} (+ "<source>_all")
        for s, v in raw.items():
            base = str(s)[:-4] if str(s).endswith("_all") else str(s)
            if str(s).endswith("_all"):
                out.setdefault("all", {})[base] = scalar(v)
            elif isinstance(v, Mapping):
                for j, x in v.items():
                    out.setdefault(str(j), {})[base] = scalar(x)
            elif isinstance(v, (list, tuple)):
                vals = v[0] if len(v) == 1 and isinstance(v[0], (list, tuple)) else v
                if len(vals) == 4:
                    for j, x in zip(JOINTS, vals):
                        out.setdefault(j, {})[base] = scalar(x)
                else:
                    out.setdefault("all", {})[base] = scalar(vals)
            else:
                out.setdefault("all", {})[base] = scalar(v)
    return out


def _sec_torque_shares(ctx: _Context) -> tuple[str, dict[str, Any]]:
    traj, t, valid = _trajectory(ctx)
    sim_summary = _configured(ctx.json("simulate/summary.json")) or {}
    t_div = _diverged_time(t, valid, sim_summary)
    shares = _shares_table(sim_summary.get("torque_shares"))
    source = "simulate/summary.json"
    if not shares:
        parts = {"muscle": "T_MUS", "posture": "T_POS", "viscosity": "T_VIS"}
        integ = {s: np.array([np.nansum(np.abs(traj[f"{c}_{k}"].to_numpy(float))[valid]) if f"{c}_{k}" in traj else 0.0
                              for k in range(1, 5)]) for s, c in parts.items()}
        tot = sum(integ.values())
        safe = np.where(tot > 0, tot, 1.0)
        shares = {j: {s: float(integ[s][k] / safe[k]) for s in parts} for k, j in enumerate(JOINTS)}
        tot_all = float(tot.sum()) or 1.0
        shares["all"] = {s: float(integ[s].sum() / tot_all) for s in parts}
        source = "computed from simulate/trajectory.parquet (∫|T| over valid samples; no feed-forward column)"
    srcs = [s for s in _SOURCES if any(s in v for v in shares.values())]
    srcs += sorted({s for v in shares.values() for s in v} - set(srcs))
    rows = []
    for j in [*JOINTS, *sorted(set(shares) - set(JOINTS) - {"all"}), "all"]:
        if j in shares:
            rows.append([_e("all joints" if j == "all" else j)]
                        + [_f(100 * shares[j].get(s, math.nan), 1) for s in srcs])
    body = [f"<p>Share of each joint's torque, ∫|T_source| / Σ ∫|T_sources| over the valid samples, in %. "
            f"Source: {_e(source)}. The chair is external and not a joint-torque source.</p>",
            _table(["joint", *(f"{_e(s)} (%)" for s in srcs)], rows, "num")]
    fig = _new_figure(10.0, 5.4, grid=(2, 2), top=0.65, hspace=0.4)
    axes = fig.subplots(2, 2, sharex=True)
    styles = {"T_MUS": ("muscles T_MUS", "C0"), "T_POS": ("posture PID T_POS", "C1"),
              "T_VIS": ("viscosity T_VIS", "C2"), "T_CHAIR": ("chair T_CHAIR", "C4")}
    for k, ax in enumerate(axes.flat, start=1):
        for c, (lab, col) in styles.items():
            if f"{c}_{k}" in traj:
                ax.plot(t, _masked(traj[f"{c}_{k}"].to_numpy(float), valid), color=col, label=lab, linewidth=1.3)
        ax.axhline(0, color="0.5", linewidth=0.6)
        if t_div is not None:
            ax.axvline(t_div, color="C3", linewidth=1.0, label="diverged")
        ax.set_xlim(t[0], t[-1])
        ax.set_title(f"{JOINTS[k - 1]} (joint {k})")
        ax.set_ylabel("torque (N·m)")
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    _figure_legend(fig, axes[0, 0])
    body.append(ctx.save(fig, "sim_torques", "simulated torques per joint",
                         "Torques of the simulation per joint (N·m): muscles, posture controller, joint "
                         "viscosity and the chair's generalised force."))
    return "\n".join(body), {"torque_shares": shares, "torque_shares_source": source}


# --------------------------------------------------------------------------------------------
# 5. phases


def _sec_phases(ctx: _Context) -> tuple[str, dict[str, Any]]:
    reps = ctx.table("phases/repetitions.parquet")
    if reps is None:
        raise _Skip(_missing(["phases/repetitions.parquet"], "segment-phases"))
    from .phases import PAPER_N_REPETITIONS, PAPER_PHASES, summarise

    if "dropped" not in reps:
        reps = reps.assign(dropped=False)
    missing_cols = [c for c in _PHASES if c not in reps]
    for c in missing_cols:
        reps = reps.assign(**{c: np.nan})
    s = summarise(reps)
    rows = []
    for i, col in enumerate(_PHASES, start=1):
        d = s[col]
        pm, psd = PAPER_PHASES[col]
        diff = d["mean"] - pm if math.isfinite(_num(d["mean"])) else math.nan
        rows.append([f"phase {i}", _e(_PHASE_TEXT[col]), _pm(d["mean"], d["sd"]), str(d["n"]),
                     _pm(pm, psd if psd is not None else math.nan), _f(diff, 2)])
    body = [f"<p>Start of each phase in window time (s; the window starts 1 s before the seat-off, so "
            f"phase 2 is at 1.00 s by construction), mean ± SD (ddof 1) over the kept repetitions, beside "
            f"the paper's (§3.1, {PAPER_N_REPETITIONS} repetitions).</p>",
            _table(["phase", "event", f"this dataset (n = {s['n']})", "n", f"paper (n = {PAPER_N_REPETITIONS})",
                    "difference (s)"], rows, "num phases")]
    body.append(f'<p class="result">Repetitions kept: <strong>{s["n"]}</strong>, dropped: {s["n_dropped"]} '
                f"(paper: {PAPER_N_REPETITIONS}).</p>")
    dropped = reps[reps["dropped"].astype(bool)]
    drop_list = []
    if len(dropped):
        for _, r in dropped.iterrows():
            drop_list.append({"recording": str(r.get("recording", "")), "repetition": _clean(r.get("repetition")),
                              "reason": str(r.get("reason", ""))})
        body.append("<h3>Dropped repetitions</h3>")
        body.append(_table(["recording", "repetition", "reason"],
                           [[_e(d["recording"]), _e(d["repetition"]), _e(d["reason"])] for d in drop_list]))
    kept = reps[~reps["dropped"].astype(bool)]
    cols = [c for c in ("recording", "repetition", "rep_id", "seat_off_s", *_PHASES) if c in kept]
    prow = []
    for _, r in kept.iterrows():
        prow.append([_e(r[c]) if c in ("recording", "repetition", "rep_id") else _f(r[c], 3) for c in cols])
    body.append(f"<details><summary>every kept repetition ({len(kept)})</summary>"
                + _table([_e(c) for c in cols], prow, "num") + "</details>")
    if missing_cols:
        ctx.warn(f"phases/repetitions.parquet: no column(s) {', '.join(missing_cols)}")
    body.append(_seat_off_and_zero(ctx))
    return "\n".join(body), {"repetitions": {"n": s["n"], "n_dropped": s["n_dropped"], "paper_n": s["paper_n"],
                                             "dropped": drop_list},
                             "phase_timing": {c: s[c] for c in _PHASES}}


def _seat_off_and_zero(ctx: _Context) -> str:
    """Where the seat-offs came from and the anatomical zero (issue 14), from the segment-phases
    summary in the manifest."""
    summ = (ctx.step("segment-phases") or {}).get("summary") or {}
    body = []
    src = summ.get("seat_off_source")
    if isinstance(src, Mapping) and src:
        rows = [[_e(n), _e((v or {}).get("source", "")) if isinstance(v, Mapping) else _e(v)] for n, v in src.items()]
        body.append("<h3>Seat-off source</h3>")
        if any(isinstance(v, Mapping) and v.get("source") != "seat" for v in src.values()):
            body.append('<p class="na">Some recordings have no seat force: their seat-offs come from another signal '
                        "(docs/filtering_and_phases.md §5).</p>")
        body.append(_table(["recording", "seat-off from"], rows))
    az = summ.get("anatomical_zero")
    if isinstance(az, Mapping):
        offs, stand, model = (az.get(k) or {} for k in ("offsets_deg", "standing_deg", "model_standing_deg"))
        rez = az.get("rezeroed") or {}
        rows = [[_e(j), _f(stand.get(j), 1), _f(model.get(j), 1), _f(offs.get(j), 1), "yes" if rez.get(j) else "no"]
                for j in JOINTS]
        body.append("<h3>Anatomical zero</h3>")
        body.append(f"<p>Upright posture measured on: {_e(az.get('source', ''))} ({_e(az.get('samples', 0))} samples). "
                    f"A joint further than {_f(az.get('min_deg'), 0)}° from the model's upright θ is re-zeroed (its offset "
                    "is subtracted from θ before invdyn); closer, its standing angle is taken as the subject's posture.</p>")
        body.append(_table(["joint", "upright θ measured (°)", "model upright θ (°)", "offset subtracted (°)", "re-zeroed"],
                           rows, "num"))
    return "\n".join(body)


# --------------------------------------------------------------------------------------------
# 6. inverse dynamics


def _per_joint(d: Any) -> dict[str, float]:
    if isinstance(d, Mapping):
        return {str(k): _num(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)) and len(d) == 4:
        return {j: _num(v) for j, v in zip(JOINTS, d)}
    return {}


def _sec_invdyn(ctx: _Context) -> tuple[str, dict[str, Any]]:
    summ = ctx.json("invdyn/summary.json")
    torques = ctx.table("invdyn/torques.parquet")
    if summ is None and torques is None:
        raise _Skip(_missing(["invdyn/summary.json", "invdyn/torques.parquet"], "invdyn"))
    body: list[str] = []
    out: dict[str, Any] = {}
    avg = None
    if torques is not None:
        avg = torques[torques["rep_id"].astype(int) == -1] if "rep_id" in torques else torques
        if avg.empty:  # no averaged series stored: average the repetitions on their common time
            avg = torques.groupby("time", as_index=False).mean(numeric_only=True)
        avg = avg.sort_values("time")
    ff = _find(summ or {}, "foot_force_check")
    seat_src = _find(summ or {}, "seat_force_source")
    if isinstance(seat_src, str) and seat_src != "measured":
        body.append(f'<p class="na">Seat force {_e(seat_src)}: it is made from the foot force, so there is '
                    "no foot-force check against it.</p>")
    body.append("<h3>Foot force: model ankle reaction vs measured foot force</h3>")
    if isinstance(ff, Mapping):
        rows = []
        for c in ("Fx", "Fz"):
            rows.append([c, _f(_find(ff.get("rms_n"), c), 1), _f(_find(ff.get("peak_n"), c), 1),
                         _f(100 * _num(_find(ff.get("rms_share_of_body_weight"), c)), 1),
                         _f(100 * _num(_find(ff.get("peak_share_of_body_weight"), c)), 1)])
        body.append(_table(["component", "RMS difference (N)", "peak difference (N)", "RMS (% body weight)",
                            "peak (% body weight)"], rows, "num"))
        out["foot_force_check"] = ff
    else:
        body.append('<p class="na">No foot-force check in invdyn/summary.json (no measured foot force?).</p>')
    emap = _find(summ or {}, "emg_model_map")
    if isinstance(emap, Mapping) and emap.get("free"):
        feeds = emap.get("feeds") or {}
        cw = emap.get("free_muscle_weight")
        body.append("<h3>Model muscles and the EMG that feeds them</h3>")
        rows = [[_e(m), _e(" + ".join(map(str, feeds[m]))) if m in feeds else f"none: free in the QP (cost weight {_e(cw)})"]
                for m in MUSCLES]
        body.append(_table(["model muscle", "recorded EMG (mean)"], rows))
        unused = [f"{n} ({src})" for n, src in (emap.get("source") or {}).items()
                  if not any(n in v for v in feeds.values())]
        if unused:
            body.append(f"<p>Recorded muscles not used by invdyn (synergies only): {_e(', '.join(unused))}.</p>")
        out["emg_model_map"] = dict(emap)
    reserve = _find(summ or {}, "reserve")
    reserve = reserve if isinstance(reserve, Mapping) else {}
    peak, rms, when = (_per_joint(reserve.get(k)) for k in ("peak_nm", "rms_nm", "peak_time_s"))
    counts: dict[str, int] = {}
    if avg is not None:
        for k, j in enumerate(JOINTS, start=1):
            if f"reserve_{k}" in avg:
                r = avg[f"reserve_{k}"].to_numpy(float)
                counts[j] = int(np.sum(np.abs(np.nan_to_num(r)) > 1e-9))
                if j not in peak and np.isfinite(r).any():
                    peak[j] = float(np.nanmax(np.abs(r)))
                    rms[j] = float(np.sqrt(np.nanmean(r * r)))
                    when[j] = float(avg["time"].to_numpy(float)[np.nanargmax(np.abs(r))])
    body.append("<h3>Reserve torques (what the muscles could not produce)</h3>")
    rows = [[_e(j), str(counts[j]) if j in counts else "—", _f(peak.get(j), 2), _f(rms.get(j), 2),
             _f(when.get(j), 3)] for j in JOINTS]
    n_total = reserve.get("samples_with_reserve")
    note = (f" Samples needing any reserve (invdyn/summary.json): {_e(n_total)}"
            + (f" ({100 * _num(reserve.get('share_of_samples')):.1f} %)." if reserve.get("share_of_samples") is not None else ".")
            if n_total is not None else "")
    body.append(_table(["joint", "samples ≠ 0 (average motion)", "peak (N·m)", "RMS (N·m)", "time of peak (s)"],
                       rows, "num"))
    body.append(f"<p>Peak and RMS from invdyn/summary.json where given, else from invdyn/torques.parquet "
                f"(rep_id −1, the repetitions' average).{note}</p>")
    out["reserve"] = {"samples_with_reserve": n_total, "per_joint": {
        j: {"samples": counts.get(j), "peak_nm": peak.get(j), "rms_nm": rms.get(j), "peak_time_s": when.get(j)}
        for j in JOINTS}}
    pk = _find(summ or {}, "peak_torque_nm")
    if pk is not None:
        out["peak_torque_nm"] = pk
    if avg is not None:
        t = avg["time"].to_numpy(float)
        fig = _new_figure(10.0, 5.4, grid=(2, 2), top=0.8, hspace=0.55)
        axes = fig.subplots(2, 2, sharex=True)
        styles = (("T_JNT", "joint torque T_JNT", "0.15", 1.0), ("T_MUS", "muscles T_MUS", "C0", 1.5),
                  ("T_VIS", "viscosity T_VIS", "C2", 1.3), ("reserve", "reserve", "C3", 1.3))
        phases = ctx.phase_means()
        for k, ax in enumerate(axes.flat, start=1):
            for c, lab, col, lw in styles:
                if f"{c}_{k}" in avg:
                    ax.plot(t, avg[f"{c}_{k}"].to_numpy(float), color=col, label=lab, linewidth=lw)
            ax.axhline(0, color="0.5", linewidth=0.6)
            _phase_lines(ax, phases)
            ax.set_title(f"{JOINTS[k - 1]} (joint {k})", pad=13 if phases else 6)
            ax.set_ylabel("torque (N·m)")
        for ax in axes[1]:
            ax.set_xlabel("window time (s)")
        _figure_legend(fig, axes[0, 0])
        body.append(ctx.save(fig, "invdyn_torques", "inverse dynamics torque breakdown",
                             "Inverse dynamics of the repetitions' average (rep_id −1): joint torque, its muscle "
                             "part T_MUS = T_JNT − T_VIS, the passive viscosity T_VIS and the reserve torque, N·m."
                             + (" Dotted: mean phase starts." if phases else "")))
    else:
        body.append(_missing(["invdyn/torques.parquet"], "invdyn"))
    return "\n".join(body), out


# --------------------------------------------------------------------------------------------
# 8. provenance


def _kv_table(d: Mapping[str, Any]) -> str:
    return _table(["key", "value"], [[_e(k), _e(_compact(v))] for k, v in d.items()], "kv")


def _file_status(dataset: Path, rel: str, digest: Any) -> str:
    path = dataset / rel
    if not path.is_file():
        return "missing"
    try:
        return "ok" if sha256_file(path) == digest else "changed since the step"
    except OSError:
        return "unreadable"


def _sec_provenance(ctx: _Context, generated: str, report_warnings: list[str]) -> tuple[str, dict[str, Any]]:
    m = ctx.manifest
    body: list[str] = []
    subject = m.get("subject") or {}
    body.append("<h3>Subject</h3>")
    body.append(_kv_table(subject) if isinstance(subject, Mapping) and subject else '<p class="na">No subject.</p>')
    recs = m.get("recordings") or {}
    if isinstance(recs, Mapping) and recs:
        body.append("<h3>Recordings</h3>")
        rows = []
        for name, r in recs.items():
            r = r if isinstance(r, Mapping) else {"": r}
            rows.append([_e(name), _e(r.get("role", "")), _e(r.get("source", "")), _e(_compact(r.get("streams", "")))])
        body.append(_table(["recording", "role", "source", "streams"], rows))
    steps_out = []
    by_step: dict[str, list[str]] = {}
    body.append("<h3>Steps</h3>")
    body.append(f"<p>Report generated {_e(generated)} by sitstand {_e(__version__)} from "
                f"<code>{_e(ctx.dataset)}</code>. Output status: the file's sha256 now vs the one the step "
                f"recorded.</p>")
    for entry in m.get("steps", []) or []:
        if not isinstance(entry, Mapping) or entry.get("step") == "report":
            continue  # the previous report is being replaced by this one
        name = str(entry.get("step", "?"))
        inputs = entry.get("inputs") or {}
        outputs = entry.get("outputs") or {}
        warns = [str(w) for w in (entry.get("warnings") or [])]
        by_step[name] = warns
        status = {rel: _file_status(ctx.dataset, str(rel), h) for rel, h in outputs.items()}
        steps_out.append({"step": name, "time": entry.get("time"), "sitstand_version": entry.get("sitstand_version"),
                          "parameters": entry.get("parameters"), "inputs": inputs, "outputs": outputs,
                          "output_status": status, "warnings": warns})
        bad = sum(v != "ok" for v in status.values())
        body.append(f'<section class="step"><h4><code>{_e(name)}</code> — {_e(entry.get("time", ""))}, '
                    f"sitstand {_e(entry.get('sitstand_version', '?'))}"
                    + (f', <span class="bad">{bad} output(s) changed or missing</span>' if bad
                       else f", {len(status)} output(s) unchanged" if status else "")
                    + f", {len(warns)} warning(s)</h4>")
        params = entry.get("parameters") or {}
        if isinstance(params, Mapping) and params:
            inline = ", ".join(f"<code>{_e(k)}</code> = {_e(_compact(v, 80))}" for k, v in params.items())
            body.append(f"<p>Parameters: {inline}</p>" if len(inline) < 600 else
                        f"<details><summary>parameters ({len(params)})</summary>{_kv_table(params)}</details>")
        else:
            body.append("<p>Parameters: none.</p>")
        body.append(f"<details><summary>inputs ({len(inputs)})</summary>"
                    + _table(["input", "sha256"], [[_e(k), f"<code>{_e(v)}</code>"] for k, v in inputs.items()], "hash")
                    + "</details>")
        body.append(f"<details><summary>outputs ({len(outputs)})</summary>"
                    + _table(["output", "sha256", "status"],
                             [[_e(k), f"<code>{_e(v)}</code>", _e(status[k])] for k, v in outputs.items()], "hash")
                    + "</details>")
        summ = entry.get("summary")
        if summ:
            body.append(f"<details><summary>summary</summary><pre>{_e(dumps(_clean(summ)))}</pre></details>")
        body.append("</section>")
    if not steps_out:
        body.append('<p class="na">The manifest lists no step.</p>')
    n_warn = sum(len(v) for v in by_step.values())
    body.append(f'<h3 id="warnings">Warnings ({n_warn} from the chain, {len(report_warnings)} from the report)</h3>')
    if n_warn == 0 and not report_warnings:
        body.append("<p>No step raised a warning.</p>")
    for name, warns in by_step.items():
        if warns:
            body.append(f"<h4><code>{_e(name)}</code></h4><ul class='warnings'>"
                        + "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul>")
    if report_warnings:
        body.append("<h4><code>report</code></h4><ul class='warnings'>"
                    + "".join(f"<li>{_e(w)}</li>" for w in report_warnings) + "</ul>")
    return "\n".join(body), {"subject": subject, "recordings": recs, "steps": steps_out,
                             "warnings": {"by_step": by_step, "report": list(report_warnings)}}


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


def build_report(dataset: Path, out_html: Path, *, timestamp: str | None = None,
                 figure_workers: int | None = None) -> ReportResult:
    """Write the report of ``dataset`` to ``out_html``, its figures and ``summary.json`` beside it.

    Args:
        dataset: a dataset folder (``manifest.json`` required; any later step may be missing).
        out_html: the page to write; ``figures/`` and ``summary.json`` go in its folder.
        timestamp: the generation time shown and stored (default ``$SOURCE_DATE_EPOCH`` or now),
            fixed in golden-file tests.
        figure_workers: processes that draw the figures while the next ones are built (default:
            :func:`sitstand_cli.figrender.render_workers`, at most 2); 1 draws each in this process.
            The files are the same either way.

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
    ctx = _Context(dataset, fig_dir, manifest)
    generated = _timestamp(timestamp)
    builders = {
        "synergy-count": _sec_synergy_count,
        "synergies": _sec_synergies,
        "simulation": _sec_simulation,
        "controller": _sec_controller,
        "stick-figure": _sec_stick,
        "phases": _sec_phases,
        "invdyn": _sec_invdyn,
        "torque-shares": _sec_torque_shares,
    }
    html_parts: dict[str, str] = {}
    parts: dict[str, dict[str, Any]] = {}
    available: dict[str, bool] = {}
    # figures drawn by worker processes while the next ones are built; at most 2 workers: each
    # holds its own matplotlib (~100 MiB) and the subject's chain must stay < 1 GiB
    workers = min(render_workers(), 2) if figure_workers is None else int(figure_workers)
    with contextlib.ExitStack() as stack, matplotlib.rc_context(_RC):
        if workers > 1:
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
        "provenance": {"recordings": parts["provenance"]["recordings"], "steps": parts["provenance"]["steps"]},
        "warnings": parts["provenance"]["warnings"],
    }
    write_text(out_html, "\n".join(page) + "\n")
    write_json(summary_path, _clean(summary))
    return ReportResult(out_html, tuple(ctx.figures), summary_path, tuple(ctx.warnings), available)
