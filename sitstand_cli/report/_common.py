"""What every report section uses (docs/CONVENTIONS.md "report/"): escaping and number
formatting (:func:`_e`, :func:`_f`, ...), HTML tables and notes, :class:`_Skip`, the
:class:`_Context` (the dataset's inputs read once, figures written as they are made) and the
figure helpers (:func:`_new_figure`, :func:`_phase_lines`, ...)."""

from __future__ import annotations

import base64
import html
import json
import math
import os
import warnings
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..errors import SitstandError, SitstandWarning
from ..figrender import render
from ..io.store import atomic_path, read_table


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
_PHASES = ("phase1_s", "phase2_s", "phase3_s", "phase4_s")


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
