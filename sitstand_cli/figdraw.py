"""The report's figures drawn from plain data (numpy arrays, numbers, strings), and the figure
helpers every report section uses (fixed-margin layout, legend on top, phase lines).

A figure made here is a *spec*: the name of a function of this module and its arguments. The
report computes the arguments from the dataset, hashes them (the figure's content key: the same
arguments and code give the same files, so a figure whose key is unchanged is reused instead of
drawn again; docs/report.md "Figure cache") and lets a render worker build and draw the figure
itself (:func:`sitstand_cli.figrender.render_spec`): the report's process then spends nothing on
matplotlib for it. This module imports only numpy, matplotlib and the standard library, so a
worker loads it quickly (the report package pulls in every section and scipy).
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterator, Mapping, Sequence

import numpy as np
from matplotlib import axis as maxis
from matplotlib.axes import Axes as _MplAxes
from matplotlib.figure import Figure


PHASES = ("phase1_s", "phase2_s", "phase3_s", "phase4_s")


def _fast_drawing_supported() -> bool:
    """Whether this matplotlib is one the report's faster drawing was verified on, pixel for
    pixel and SVG byte for byte (tests/test_figrender.py): matplotlib 3.11, with the private
    internals it builds on (FT2Font's ``_layout``/``_render_glyph``/``_set_transform``, the
    axis's ``_update_ticks``/``_get_ticklabel_bboxes``/``reset_ticks``, the text layout's
    ``_get_font_height_metrics`` hook). Any other version draws with matplotlib's own axes,
    renderers and a new figure per call (the same figures, at matplotlib's cost): private
    internals change between releases without notice."""
    import matplotlib
    from matplotlib.ft2font import FT2Font
    from matplotlib.text import Text

    try:
        version = tuple(int(p) for p in matplotlib.__version__.split(".")[:2])
    except ValueError:  # not a release number: its internals are unknown
        return False
    import inspect

    try:
        hook = "_get_font_height_metrics" in inspect.getsource(Text._get_layout)
    except (OSError, TypeError):  # no source to check (e.g. a frozen install)
        hook = False
    return (version == (3, 11) and hook
            and all(hasattr(FT2Font, n) for n in ("_layout", "_render_glyph", "_set_transform"))
            and all(hasattr(maxis.Axis, n) for n in ("_update_ticks", "_get_ticklabel_bboxes", "reset_ticks")))


#: The report's faster drawing is on (:func:`_fast_drawing_supported`); off, :data:`Axes` is
#: matplotlib's own, figures are not recycled and ``figrender`` uses matplotlib's renderers.
FAST_DRAWING = _fast_drawing_supported()


class _TicksOncePerDraw:
    """An axis that places its ticks and measures their labels once per draw.

    matplotlib's ``Axis.draw`` updates the ticks (locator, formatter, every tick's position and
    text) and measures the tick labels, and then, to place the axis label clear of them, does both
    again (``_get_tick_boxes_siblings``), and a third tick update for the spine's extent: the
    same ticks and boxes each time, since nothing moves while the axis draws. Within one draw the
    first results are kept and given to the later calls (the same objects, so the same pixels and
    SVG); outside a draw, and for an axis aligned with others' (``Figure.align_labels``: other
    axes' ticks), every call is matplotlib's."""

    _in_draw: dict | None = None
    _keep_ticks = False  # set while a recycled figure's axes are cleared (:func:`_recycled`)

    def draw(self, renderer):
        self._in_draw = {}
        try:
            super().draw(renderer)
        finally:
            self._in_draw = None

    def _update_ticks(self):
        memo = self._in_draw
        if memo is None:
            return super()._update_ticks()
        if "ticks" not in memo:
            memo["ticks"] = super()._update_ticks()
        return memo["ticks"]

    def reset_ticks(self):
        if not self._keep_ticks:
            super().reset_ticks()

    def _get_ticklabel_bboxes(self, ticks, renderer):
        memo = self._in_draw
        if memo is None or ticks is not memo.get("ticks"):
            return super()._get_ticklabel_bboxes(ticks, renderer)
        if memo.get("renderer") is not renderer:
            memo["boxes"], memo["renderer"] = super()._get_ticklabel_bboxes(ticks, renderer), renderer
        return memo["boxes"]


class _XAxis(_TicksOncePerDraw, maxis.XAxis):
    pass


class _YAxis(_TicksOncePerDraw, maxis.YAxis):
    pass


class Axes(_MplAxes):
    """matplotlib's rectilinear axes with axes that place their ticks once per draw
    (:class:`_TicksOncePerDraw`): the report's figures are made of these
    (``axes_class=Axes``); they draw the same pixels and SVG as matplotlib's own."""

    def _init_axis(self):  # as matplotlib's Axes._init_axis, with the axis classes above
        self.xaxis = _XAxis(self, clear=False)
        self.spines.bottom.register_axis(self.xaxis)
        self.spines.top.register_axis(self.xaxis)
        self.yaxis = _YAxis(self, clear=False)
        self.spines.left.register_axis(self.yaxis)
        self.spines.right.register_axis(self.yaxis)


if not FAST_DRAWING:  # pragma: no cover - depends on the installed matplotlib
    Axes = _MplAxes  # type: ignore[misc]  # noqa: F811


def new_figure(w: float, h: float, *, grid: tuple[int, int] = (1, 1), left: float = 0.75, right: float = 0.2,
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


#: Per thread: whether figures are recycled (:func:`recycled_figures`) and the figures kept.
_RECYCLE = threading.local()


@contextlib.contextmanager
def recycled_figures() -> Iterator[None]:
    """Inside this block a drawing function that supports it (:func:`synergy`) builds its figure
    on the one it built last in this thread (:func:`_recycled`) instead of a new one, so the figure
    it returns is only valid until the next such call: for a figure that is drawn at once and
    dropped (``figrender.render_spec``), not for one kept."""
    before = getattr(_RECYCLE, "on", False)
    _RECYCLE.on = True
    try:
        yield
    finally:
        _RECYCLE.on = before


def _recycled(kind: str, make):
    """``make()`` — a new figure and its axes, ``(fig, *axes)`` — or, inside
    :func:`recycled_figures`, the ones ``make`` gave last time in this thread, their axes cleared
    (``Axes.clear``) but their ticks kept: making a figure's axes and ticks is most of building it,
    and the 16 synergy figures of the bench report share one layout. A cleared axes is a new one
    (limits, scales, locators, formatters, labels, titles, grid, artists, property cycles), and its
    ticks are matplotlib's own once the caller re-applies what it set on them (``set_xticks``'
    label size and rotation, the grid), as :func:`synergy` does on every call; the rcParams in
    force must be those the figure was made under, else a new one is made. Only the axes are
    cleared: a function built on this adds nothing to the figure itself (no figure legend or
    text). The pixels and SVG are those of a new figure (tests/test_figrender.py)."""
    import matplotlib

    if not FAST_DRAWING or not getattr(_RECYCLE, "on", False):
        return make()
    kept = getattr(_RECYCLE, "figures", None)
    if kept is None:
        kept = _RECYCLE.figures = {}
    rc = matplotlib.rcParams.copy()
    got = kept.get(kind)
    if got is None or got[0] != rc:
        got = kept[kind] = (rc, make())
        return got[1]
    parts = got[1]
    for ax in parts[1:]:
        for axis in (ax.xaxis, ax.yaxis):
            axis._keep_ticks = True
        try:
            ax.clear()
        finally:
            for axis in (ax.xaxis, ax.yaxis):
                axis._keep_ticks = False
    return parts


def figure_legend(fig: Figure, ax) -> None:
    """One legend for a grid of panels, above them (never over a curve)."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 1.0), ncol=len(handles), frameon=False)


def phase_lines(ax, phases: Mapping[str, float], label: bool = True) -> None:
    for i, col in enumerate(PHASES):
        if col in phases:
            ax.axvline(phases[col], color="0.45", linestyle=":", linewidth=1.0, zorder=0)
            if label:  # just above the frame, clear of legends and curves
                ax.annotate(f"P{i + 1}", (phases[col], 1.0), xycoords=("data", "axes fraction"),
                            xytext=(0, 1.5), textcoords="offset points", ha="center", va="bottom",
                            fontsize=7, color="0.35", annotation_clip=False)


# --------------------------------------------------------------------------------------------
# report section 1: the fit of the synergy model vs N


def fit_vs_n(source: str, mlabel: str, ns: np.ndarray, mean: np.ndarray, sd: np.ndarray,
             dots: tuple[np.ndarray, np.ndarray] | None, threshold: float, chosen: int | None,
             brackets: Sequence[tuple[int, int, float]]) -> Figure:
    """Mean ± SD of the fit per N, the repetitions as jittered dots (``dots``: their N and fit),
    the threshold, the chosen N ringed, and the Tukey–Kramer ``brackets`` (N, N', p) drawn."""
    fig = new_figure(7.0, 3.8, top=0.3)
    ax = fig.add_subplot(axes_class=Axes)
    if dots is not None:
        rng = np.random.default_rng(0)
        x, y = dots
        ax.scatter(x + rng.uniform(-0.12, 0.12, x.size), y, s=6,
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
    for n0, n1, p in brackets:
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
    return fig


# --------------------------------------------------------------------------------------------
# report section 2: one synergy's weights and activation coefficient


def synergy(source: str, j: int, labels: Sequence[str], wm: np.ndarray, ws: np.ndarray,
            coefficient: tuple[np.ndarray, np.ndarray, np.ndarray] | None, trapezoid: np.ndarray | None,
            phases: Mapping[str, float]) -> Figure:
    """Synergy ``j``: the muscle weights (bars, mean ± SD) and, when ``coefficient`` = (time,
    mean, SD) is given, its activation coefficient with the fitted ``trapezoid`` (its values at
    those times) and the mean phase starts."""
    color = f"C{(j - 1) % 10}"

    def make():
        fig = new_figure(10.0, 2.9, grid=(1, 2), left=0.6, bottom=0.45, top=0.5, wspace=0.75)
        gs = fig.add_gridspec(1, 2, width_ratios=[1.0, 1.25])
        return fig, fig.add_subplot(gs[0], axes_class=Axes), fig.add_subplot(gs[1], axes_class=Axes)

    fig, ax, ax2 = _recycled("synergy", make)
    x = np.arange(len(labels))
    ax.bar(x, wm, yerr=np.nan_to_num(ws), color=color, alpha=0.85, capsize=2, error_kw={"linewidth": 0.8})
    ax.set_xticks(x, labels, rotation=90 if len(labels) > 16 else 0, fontsize=7.5)
    ax.set_ylim(bottom=0)
    ax.grid(axis="x", visible=False)
    ax.set_ylabel("weight")
    ax.set_title(f"Synergy {j} ({source}): muscle weights (mean ± SD)")
    if coefficient is not None:
        t, cm, cs = coefficient
        ax2.fill_between(t, cm - np.nan_to_num(cs), cm + np.nan_to_num(cs), color=color,
                         alpha=0.25, linewidth=0, label="± SD")
        ax2.plot(t, cm, color=color, label="mean")
        if trapezoid is not None:
            ax2.plot(t, trapezoid, color="0.1", linestyle="--", linewidth=1.1, label="trapezoid")
        phase_lines(ax2, phases)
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
    return fig


# --------------------------------------------------------------------------------------------
# report section 6: the inverse-dynamics torque breakdown


def torque_panels(t: np.ndarray, panels: Sequence[tuple[str, Sequence[tuple[str, str, float, np.ndarray]]]],
                  phases: Mapping[str, float], ylabel: str, xlabel: str) -> Figure:
    """A 2 × 2 grid of panels over ``t``, one per joint: ``panels`` = (title, curves), each
    curve (label, colour, line width, values); a zero line, the mean phase starts, one legend
    on top (the first panel's labels)."""
    fig = new_figure(10.0, 5.4, grid=(2, 2), top=0.8, hspace=0.55)
    axes = fig.subplots(2, 2, sharex=True, subplot_kw={"axes_class": Axes})
    for ax, (title, curves) in zip(axes.flat, panels):
        for lab, col, lw, y in curves:
            ax.plot(t, y, color=col, label=lab, linewidth=lw)
        ax.axhline(0, color="0.5", linewidth=0.6)
        phase_lines(ax, phases)
        ax.set_title(title, pad=13 if phases else 6)
        ax.set_ylabel(ylabel)
    for ax in axes[1]:
        ax.set_xlabel(xlabel)
    figure_legend(fig, axes[0, 0])
    return fig


# --------------------------------------------------------------------------------------------
# report sections 3, 3b and 7: panels recorded as a list of axes calls (report/_figcache.py _Panels)


def panels(w: float, h: float, grid: tuple[int, int], sharex: bool, layout: Mapping[str, float],
           ops: Sequence[tuple[int, str, tuple, dict]], legend_panel: int | None) -> Figure:
    """A ``grid`` of panels (:func:`new_figure` with ``layout``; ``Figure.subplots``), the axes
    calls ``ops`` = (panel, method, args, kwargs) made in order, one legend on top from the
    panel ``legend_panel`` (:func:`figure_legend`)."""
    fig = new_figure(w, h, grid=grid, **layout)
    axes = fig.subplots(*grid, sharex=sharex, squeeze=False, subplot_kw={"axes_class": Axes}).ravel()
    for i, method, args, kwargs in ops:
        getattr(axes[i], method)(*args, **kwargs)
    if legend_panel is not None:
        figure_legend(fig, axes[legend_panel])
    return fig


# --------------------------------------------------------------------------------------------
# report section 4: the stick figure


def stick(w: float, poses: np.ndarray, targets: np.ndarray | None, labels: Sequence[str], spacing: float,
          height: float, title: str) -> Figure:
    """Poses (n, joints, 2: x, z in m) side by side ``spacing`` apart, the measured ``targets``
    in grey behind them, each labelled below (``labels``: its time) on a ground line."""
    fig = new_figure(w, 3.4, left=0.6, right=0.1, bottom=0.15, top=0.3)
    ax = fig.add_subplot(axes_class=Axes)
    ax.grid(False)
    x_lo = float(np.nanmin(poses[..., 0]))
    for i, p in enumerate(poses):
        off = i * spacing - x_lo
        if targets is not None:
            ax.plot(targets[i, :, 0] + off, targets[i, :, 1], color="0.7", linewidth=2.2, solid_capstyle="round",
                    zorder=1)
        ax.plot(p[:, 0] + off, p[:, 1], color="C0", linewidth=2.0, marker="o", ms=3.5, zorder=2,
                solid_capstyle="round")
        ax.text(off, -0.06 * height, labels[i], ha="center", va="top", fontsize=8.5)
    ax.axhline(0.0, color="0.3", linewidth=0.8)
    ax.set_aspect("equal")
    ax.set_ylim(-0.16 * height, 1.08 * height)
    ax.set_xticks([])
    ax.set_yticks(np.arange(0.0, 1.08 * height, 0.5))
    ax.set_ylabel("height (m)")
    for side in ("bottom", "top", "right"):
        ax.spines[side].set_visible(False)
    ax.set_title(title)
    return fig
