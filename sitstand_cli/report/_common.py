"""What every report section uses (docs/CONVENTIONS.md "report/"): escaping and number
formatting (:func:`_e`, :func:`_f`, ...), HTML tables and notes, :class:`_Skip`, the
:class:`_Context` (the dataset's inputs read once, figures written as they are made) and the
figure helpers (:func:`_figure_legend`, …)."""

from __future__ import annotations

import base64
import functools
import hashlib
import html
import json
import math
import os
import warnings
from concurrent.futures import Future
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SitstandError, SitstandWarning
from .. import figpool
from ..figpool import render_spec  # a figure drawn here (the drawing loaded on first use)
from ..io.store import atomic_path, read_table, write_json
from ..signals.phases import PHASE_COLUMNS as _PHASES
from ._figcache import _KEYS_FILE, _Panels, _done, _figure_legend, _png_size, figure_key  # noqa: F401

if TYPE_CHECKING:  # the drawing (figdraw, figrender) is loaded only where a figure is built or drawn here
    from matplotlib.figure import Figure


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
    # titles at the top of their axes, where matplotlib's automatic placement puts them without tick
    # labels above the axes: the same pixels, without measuring every tick label (docs/report.md)
    "axes.titley": 1.0,
}
#: Queued figures from which the report's process, without the drawing loaded, takes some back
#: (:meth:`_Context.finish_figures`): loading it (~0.5 s of CPU) costs a worker's 3 figures.
_DRAW_HERE_MIN = 6
#: Figures submitted to the render pool before the report (:func:`sitstand_cli.report.prerender`),
#: by content key: the report takes each one whose key it computes again.
_AHEAD: dict[str, Future] = {}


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
    def __init__(self, dataset: Path, fig_dir: Path | None, manifest: dict[str, Any], *, ahead: bool = False):
        self.dataset = dataset
        self.fig_dir = fig_dir
        self.manifest = manifest
        self.ahead = ahead  # prerender: figure specs go to the pool (``_AHEAD``), no page, no warnings
        self.figures: list[Path] = []
        self.figure_names: list[str] = []
        self.warnings: list[str] = []
        self._cache: dict[str, Any] = {}
        self.pool: Any = None  # a process pool rendering the figures (None: each at once, here)
        self._pending: dict[str, tuple[Future, str, str, str]] = {}  # placeholder → (future, name, alt, caption)
        self._figs: dict[str, Any] = {}  # placeholder → how to draw it here, until a worker has drawn it
        self._keys: dict[str, str] = {}  # figure name → content key (figures made from a spec)
        self._key_files: dict[str, dict[str, str]] = {}  # what goes into ``_KEYS_FILE``
        self._old_keys: dict[str, Any] | None = None
        self._html: dict[str, str] = {}  # placeholder → the <figure> of the last finish_figures
        self.reused = 0  # figures taken from the cache or drawn ahead, not drawn for this report

    def warn(self, message: str) -> None:
        if self.ahead:  # the report itself warns when it builds the same section
            return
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

    def save(self, fig: Figure | _Panels, name: str, alt: str, caption_html: str = "") -> str:
        """Write ``fig`` as PNG and SVG; return the HTML ``<figure>`` with the PNG embedded.

        With a render pool a worker renders it and a placeholder is returned, which
        :meth:`finish_figures` replaces. Panels recorded as a spec (``_Panels``): :meth:`figure`."""
        if isinstance(fig, _Panels):
            return self.figure(name, alt, caption_html, "panels", *fig.spec())
        if self.ahead:  # only specs are drawn ahead
            return ""
        if self.pool is None:
            return self._store(name, alt, caption_html, *figpool.render(fig, _DPI, _RC))
        return self._defer(self.pool.submit(figpool.render, fig, _DPI, _RC), lambda: figpool.render(fig, _DPI, _RC),
                           name, alt, caption_html)

    def figure(self, name: str, alt: str, caption_html: str, draw: str, *args: Any) -> str:
        """Like :meth:`save` for the figure ``sitstand_cli.figdraw.<draw>(*args)`` (a spec: its
        arguments plain data), which a worker builds itself. Its content key (``_figcache.figure_key``)
        finds it drawn ahead (:func:`sitstand_cli.report.prerender`) or, unchanged, in the
        figures of the last report (``_KEYS_FILE``): then it is not drawn again."""
        key = figure_key(name, draw, args, _DPI, _RC)
        if self.ahead:
            if self.pool is not None and key not in _AHEAD:
                _AHEAD[key] = self.pool.submit(figpool.render_spec, draw, args, _DPI, _RC)
            return ""
        self._keys[name] = key
        here = functools.partial(render_spec, draw, args, _DPI, _RC)
        future = _AHEAD.pop(key, None)
        cached = self._from_cache(name, key) if future is None else None
        if future is not None or cached is not None:
            self.reused += 1
            future = future if future is not None else _done(cached)
        elif self.pool is not None:
            future = self.pool.submit(figpool.render_spec, draw, args, _DPI, _RC)
        else:
            return self._store(name, alt, caption_html, *here())
        placeholder = self._defer(future, here, name, alt, caption_html)
        if self.pool is None:  # drawn ahead or cached, no pool: put it in now, in order
            self.finish_figures({})
            return self._html.pop(placeholder)
        return placeholder

    def _from_cache(self, name: str, key: str) -> tuple[bytes, bytes, tuple[int, int]] | None:
        """The last report's files of figure ``name`` when they were made from the same key and
        are unchanged since (their sha256 as recorded)."""
        if self._old_keys is None:
            self._old_keys = {}
            path = self.fig_dir / _KEYS_FILE if self.fig_dir is not None else None
            if path is not None and path.is_file() and not path.is_symlink():
                try:
                    doc = json.loads(path.read_text(encoding="utf-8"))
                    self._old_keys = doc if isinstance(doc, dict) else {}
                except (OSError, ValueError):
                    self._old_keys = {}
        entry = self._old_keys.get(name)
        if not isinstance(entry, Mapping) or entry.get("key") != key:
            return None
        try:
            png = (self.fig_dir / f"{name}.png").read_bytes()
            svg = (self.fig_dir / f"{name}.svg").read_bytes()
        except OSError:
            return None
        if (hashlib.sha256(png).hexdigest() != entry.get("png")
                or hashlib.sha256(svg).hexdigest() != entry.get("svg")):
            return None
        return png, svg, _png_size(png)

    def _defer(self, future: Future, here, name: str, alt: str, caption_html: str) -> str:
        key = f"\x00figure:{len(self._pending)}:{len(self.figure_names)}\x00"
        self._figs[key] = here  # kept until drawn: a worker that fails leaves it to this process
        future.add_done_callback(lambda f, k=key: not f.cancelled() and f.exception() is None
                                 and self._figs.pop(k, None))
        self._pending[key] = (future, name, alt, caption_html)
        return key

    def _store(self, name: str, alt: str, caption_html: str, png: bytes, svg: bytes, size_px: tuple[int, int]) -> str:
        for ext, data in (("png", png), ("svg", svg)):
            path = self.fig_dir / f"{name}.{ext}"
            with atomic_path(path) as tmp:
                tmp.write_bytes(data)
            self.figures.append(path)
        self.figure_names.append(name)
        if name in self._keys:
            self._key_files[name] = {"key": self._keys[name], "png": hashlib.sha256(png).hexdigest(),
                                     "svg": hashlib.sha256(svg).hexdigest()}
        b64 = base64.b64encode(png).decode("ascii")
        w, h = size_px
        cap = f"<figcaption>{caption_html}</figcaption>" if caption_html else ""
        return (f'<figure id="fig-{_e(name)}"><img src="data:image/png;base64,{b64}" alt="{_e(alt)}" '
                f'width="{w}" height="{h}">{cap}</figure>')

    def finish_figures(self, parts: dict[str, str]) -> None:
        """Wait for the pool's figures (in the order they were made), write them, and replace
        their placeholders in the HTML ``parts``; a figure that failed to render is a warning.

        This process draws too: the figures no worker has started are taken back (cancelled), last
        first, while the workers go on from the first — if this process has the drawing loaded, or
        :data:`_DRAW_HERE_MIN` figures are still queued (fewer, the workers draw sooner)."""
        take_back = (figpool.drawing_loaded()
                     or sum(not f.running() and not f.done() for f, *_ in self._pending.values()) >= _DRAW_HERE_MIN)
        here = {key: self._draw_here(key) for key in reversed(list(self._pending))
                if take_back and self._pending[key][0].cancel()}  # still queued: no worker will draw it
        done: dict[str, str] = {}
        for key, (future, name, alt, caption_html) in self._pending.items():
            drawn = here.get(key)
            if drawn is None:
                try:
                    drawn = future.result()
                except Exception:  # noqa: BLE001 - e.g. a broken pool (a script without a main guard): draw it here
                    drawn = self._draw_here(key)
            try:
                if isinstance(drawn, _EXPECTED):
                    raise drawn
                done[key] = self._store(name, alt, caption_html, *drawn)
            except _EXPECTED as exc:  # the page is still written, the figure noted
                self.warn(f"report: figure {name} could not be drawn ({type(exc).__name__}: {exc})")
                done[key] = f'<p class="na">Figure {_e(name)} could not be drawn: {_e(exc)}</p>'
        self._pending.clear()
        self._figs.clear()
        self._html = done
        for section, text in parts.items():
            if "\x00figure:" in text:
                for key, value in done.items():
                    text = text.replace(key, value)
                parts[section] = text

    def _draw_here(self, key: str) -> Any:
        """The files of pending figure ``key`` drawn here, or the error (``_EXPECTED``) it raised."""
        try:
            return self._figs.pop(key)()
        except _EXPECTED as exc:
            return exc

    def write_keys(self) -> None:
        """Record the content keys of the figures made from specs (the next report's cache)."""
        if self.fig_dir is not None and self.fig_dir.is_dir():
            write_json(self.fig_dir / _KEYS_FILE, self._key_files)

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


def _cols(frame, prefix: str) -> list[int]:
    """Indices j (1-based) of columns named ``<prefix><j>_mean``."""
    out = []
    for c in frame.columns:
        if c.startswith(prefix) and c.endswith("_mean"):
            mid = c[len(prefix):-len("_mean")]
            if mid.isdigit():
                out.append(int(mid))
    return sorted(out)
