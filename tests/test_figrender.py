"""The report's figure drawing (``sitstand_cli/figrender.py``, docs/report.md "The drawing's
CPU"): what it does to save CPU keeps every pixel — a renderer shared by the figures of one size,
the titles placed without measuring the tick labels, the PNG's zlib level, text measured and laid
out once (font heights per draw, SVG text sizes and Agg glyph layouts per thread), the axes'
ticks placed once per draw (``figdraw.Axes``)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

import sitstand_cli.report._common as common
from sitstand_cli import figdraw, figrender


def _synergy(j: int, n: int = 400) -> Figure:
    t = np.linspace(0.0, 2.0, n)
    cm = np.sin(np.pi * t / 2.0) ** 2 * j
    labels = ["TA", "SOL", "GAS", "VL", "RF", "BF", "GMAX", "ES"]
    wm = np.linspace(0.1, 1.0, len(labels))[::(-1) ** j]
    return figdraw.synergy("emg", j, labels, wm, 0.1 * wm, (t, cm, 0.1 * cm), 0.9 * cm,
                           {"phase1_s": 0.3, "phase2_s": 0.8, "phase3_s": 1.2, "phase4_s": 1.7})


def _own_canvas(fig: Figure, rc: dict) -> tuple[bytes, bytes]:
    """PNG and SVG of ``fig`` drawn by matplotlib as it is: a canvas and renderer of its own,
    Pillow's default compression."""
    import matplotlib

    with matplotlib.rc_context(rc):
        png, svg = io.BytesIO(), io.BytesIO()
        fig.savefig(png, format="png", dpi=common._DPI, metadata={"Software": None})
        fig.savefig(svg, format="svg", metadata={"Date": None, "Creator": None})
    return png.getvalue(), svg.getvalue()


def _pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)))


def test_the_shared_renderer_and_the_png_level_keep_every_pixel():
    """Figures of two sizes drawn in turn through the shared renderers (each reused after the
    other size drew) have the pixels and SVG bytes of each figure drawn on a canvas of its own
    with Pillow's default compression; only the PNG's compressed bytes differ."""
    import matplotlib

    def build(j):
        with matplotlib.rc_context(common._RC):
            return _synergy(j) if j < 3 else figdraw.stick(
                6.0, np.array([[[0.0, 0.0], [0.1, 0.5], [0.0, 1.0]]] * 3), None, ["0 s", "1 s", "2 s"],
                0.5, 1.0, "stick")

    figrender._renderers().clear()
    for j in (1, 3, 2, 1):
        png, svg, size = figrender.render(build(j), common._DPI, common._RC)
        ref_png, ref_svg = _own_canvas(build(j), common._RC)
        assert svg == ref_svg, j
        assert np.array_equal(_pixels(png), _pixels(ref_png)), j
        assert _pixels(png).shape[:2] == size[::-1]
    assert len(figrender._renderers()) == 2  # one per size, reused
    assert figrender.PNG_COMPRESS_LEVEL == 3 and png != ref_png  # same pixels, other bytes


def test_titles_at_the_top_are_where_matplotlib_would_place_them():
    """The report's rcParams put titles at y = 1 (``axes.titley``) instead of matplotlib's
    automatic placement: the same pixels for the report's figures, whose tick labels are below
    their axes (a synergy's two panels, one with a raised title above the phase marks)."""
    auto = {k: v for k, v in common._RC.items() if k != "axes.titley"}
    assert common._RC["axes.titley"] == 1.0
    import matplotlib

    for j in (1, 2):
        with matplotlib.rc_context(auto):
            fig_auto = _synergy(j)
        with matplotlib.rc_context(common._RC):
            fig_fixed = _synergy(j)
        png_auto, svg_auto = _own_canvas(fig_auto, auto)
        png_fixed, svg_fixed = _own_canvas(fig_fixed, common._RC)
        assert np.array_equal(_pixels(png_auto), _pixels(png_fixed)), j
        assert svg_auto == svg_fixed, j


def _kinds(j: int) -> list[Figure]:
    """One figure of every drawing function of ``figdraw`` (with ``j`` varying the data), built
    with the report's rcParams."""
    import matplotlib

    t = np.linspace(0.0, 2.0, 300)
    phases = {"phase1_s": 0.3, "phase2_s": 0.8, "phase3_s": 1.2, "phase4_s": 1.7}
    ns = np.arange(1, 7)
    mean = 1.0 - 0.5 ** ns * j
    ops = [(i, "plot", (t, np.sin((i + 1) * t) * 10 ** j), {"color": "C0", "label": "θ"}) for i in range(4)]
    ops += [(i, "set_ylabel", ("θ (°)",), {}) for i in range(4)] + [(3, "set_xlabel", ("time (s)",), {})]
    with matplotlib.rc_context(common._RC):
        return [
            _synergy(j),
            figdraw.fit_vs_n("emg", "VAF", ns, mean, 0.02 * ns, (np.repeat(ns, 3), np.repeat(mean, 3)), 0.9,
                             3, [(1, 2, 0.0004), (2, 3, 0.02)]),
            figdraw.torque_panels(t, [(f"joint {k}", [("T_MUS", "C0", 1.4, np.cos(t) * k * j),
                                                     ("reserve", "C3", 0.8, 0.1 * t)]) for k in range(1, 5)],
                                  phases, "torque (N·m)", "window time (s)"),
            figdraw.panels(9.0, 6.0, (2, 2), True, {"top": 0.75}, ops, 0),
            figdraw.stick(6.0, np.array([[[0.0, 0.0], [0.1, 0.5], [0.0, 1.0]]] * 3) * j, None,
                          ["0 s", "1 s", "2 s"], 0.5, 1.0 * j, "stick"),
        ]


def test_the_report_axes_and_renderers_draw_what_matplotlib_draws(monkeypatch):
    """The figures of every drawing function, built with the report's axes (ticks placed and
    measured once per draw) and drawn by ``render`` (font heights kept per draw, SVG text sizes
    and Agg glyph layouts shared between figures), against the same figures built with matplotlib's own ``Axes`` and
    drawn by ``savefig`` on canvases of their own: every pixel and every SVG byte the same, for
    two rounds (the second measured from what the first kept)."""
    import matplotlib.axes

    figrender._renderers().clear()
    ours = [[figrender.render(fig, common._DPI, common._RC)[:2] for fig in _kinds(j)] for j in (1, 2)]
    monkeypatch.setattr(figdraw, "Axes", matplotlib.axes.Axes)
    theirs = [[_own_canvas(fig, common._RC) for fig in _kinds(j)] for j in (1, 2)]
    assert isinstance(_kinds(1)[0].axes[0], matplotlib.axes.Axes)
    for j, (row, ref_row) in enumerate(zip(ours, theirs)):
        for k, ((png, svg), (ref_png, ref_svg)) in enumerate(zip(row, ref_row)):
            assert svg == ref_svg, (j, k)
            assert np.array_equal(_pixels(png), _pixels(ref_png)), (j, k)


def test_aligned_labels_and_math_text_are_matplotlibs(monkeypatch):
    """Where matplotlib measures other axes' ticks to align axis labels (``align_labels``) and
    where a text is math text (measured by matplotlib's own path), the report's axes and
    renderers still draw matplotlib's pixels and SVG."""
    import matplotlib
    import matplotlib.axes

    rc = {**common._RC, "text.parse_math": True}

    def build():
        with matplotlib.rc_context(rc):
            fig = figdraw.new_figure(6.0, 4.0, grid=(2, 1))
            axes = fig.subplots(2, 1, subplot_kw={"axes_class": figdraw.Axes})
            axes[0].plot([0, 1], [0, 12345.0])
            axes[1].plot([0, 1], [0, 0.5])
            axes[0].set_ylabel(r"$\tau^2$ (N·m)")
            axes[1].set_ylabel("short")
            fig.align_labels()
        return fig

    png, svg, _ = figrender.render(build(), common._DPI, rc)
    monkeypatch.setattr(figdraw, "Axes", matplotlib.axes.Axes)
    ref_png, ref_svg = _own_canvas(build(), rc)
    assert svg == ref_svg
    assert np.array_equal(_pixels(png), _pixels(ref_png))


def _synergy_args(n_labels: int, j: int, coefficient: bool, trapezoid: bool, phases: bool) -> tuple:
    t = np.linspace(0.0, 1.5 + 0.1 * j, 200 + 10 * j)
    cm = np.sin(np.pi * t / t[-1]) ** 2 * 10.0 ** (j - 2)
    labels = [f"M{i}" for i in range(n_labels)]
    wm = np.abs(np.sin(np.arange(n_labels) + j)) * 10.0 ** (1 - j)
    ph = {"phase1_s": 0.2, "phase2_s": 0.6, "phase3_s": 0.9, "phase4_s": 1.3} if phases else {}
    return ("src", j, labels, wm, 0.1 * wm, (t, cm, 0.2 * cm) if coefficient else None,
            0.8 * cm if (coefficient and trapezoid) else None, ph)


def test_recycled_synergy_figures_are_new_figures(monkeypatch):
    """Synergy figures of different shapes drawn in turn by ``render_spec`` (each built on the
    last one's axes, cleared, with their ticks kept: ``figdraw.recycled_figures``) have the pixels
    and SVG bytes of each built anew with matplotlib's own ``Axes`` and drawn by ``savefig``:
    more or fewer muscles (rotated labels past 16), no activation coefficient, no trapezoid, no
    phases, other magnitudes (other ticks), and other rcParams (a figure made anew)."""
    import matplotlib
    import matplotlib.axes

    shapes = [(8, 1, True, True, True), (20, 2, True, False, False), (8, 3, False, False, True),
              (5, 4, True, True, True), (20, 1, True, True, True), (8, 2, True, True, True)]
    big = {**common._RC, "ytick.labelsize": 11.0}
    runs = [(_synergy_args(*shape), common._RC) for shape in shapes] + [(_synergy_args(8, 3, True, True, True), big),
                                                                       (_synergy_args(8, 1, True, True, True), common._RC)]
    figrender._renderers().clear()
    ours = [figrender.render_spec("synergy", args, common._DPI, rc)[:2] for args, rc in runs]
    monkeypatch.setattr(figdraw, "Axes", matplotlib.axes.Axes)
    for k, ((png, svg), (args, rc)) in enumerate(zip(ours, runs)):
        with matplotlib.rc_context(rc):
            fig = figdraw.synergy(*args)  # outside recycled_figures: a new figure
        ref_png, ref_svg = _own_canvas(fig, rc)
        assert svg == ref_svg, k
        assert np.array_equal(_pixels(png), _pixels(ref_png)), k


@pytest.mark.skipif(not figdraw.FAST_DRAWING, reason="this matplotlib is not 3.11: the report draws with matplotlib's own "
                                                    "axes and renderers, and recycles no figure")
def test_figures_are_recycled_only_inside_the_block():
    """Outside ``recycled_figures`` every call makes a new figure; inside, the synergy figure is
    the last one, rebuilt."""
    args = _synergy_args(8, 1, True, True, True)
    assert figdraw.synergy(*args) is not figdraw.synergy(*args)
    with figdraw.recycled_figures():
        first = figdraw.synergy(*args)
        second = figdraw.synergy(*_synergy_args(5, 2, False, False, False))
    assert second is first
    assert [t.get_text() for t in second.axes[1].texts] == ["activation coefficients not available"]
    assert len(second.axes[0].patches) == 5


def test_kept_glyph_bitmaps_are_matplotlibs_at_every_position():
    """The same texts at many positions (every fraction of a pixel and whole pixels apart), turned
    by 0°, 90° and 30°, antialiased or not, and math text with a fraction bar, drawn through
    ``render`` twice (the second time from the glyph bitmaps and layouts kept) have the pixels of
    matplotlib's own drawing."""
    import matplotlib

    rc = {**common._RC, "text.parse_math": True}

    def build():
        with matplotlib.rc_context(rc):
            fig = figdraw.new_figure(6.0, 4.0)  # 660 × 440 pixels
            for row, (angle, antialiased) in enumerate([(0, True), (0, False), (90, True), (30, True)]):
                for k in range(12):  # one row: whole pixels (23 px) and fractions of one (0.37 px) apart
                    fig.text((20 + 23 * k + 0.37 * (k % 5)) / 660, (40 + 90 * row) / 440, "Ag 0.5",
                             rotation=angle, fontsize=8, antialiased=antialiased)
            fig.text(0.6, 0.8, r"$\frac{a}{b} + \sqrt{x}$", fontsize=12)
        return fig

    for _ in range(2):
        png, svg, _ = figrender.render(build(), common._DPI, rc)
        ref_png, ref_svg = _own_canvas(build(), rc)
        assert np.array_equal(_pixels(png), _pixels(ref_png))
        assert svg == ref_svg


def test_the_faster_drawing_is_used_only_on_the_matplotlib_it_was_verified_on(monkeypatch):
    """The faster drawing builds on matplotlib 3.11's private text and tick internals: another
    version gets matplotlib's own axes and renderers."""
    import matplotlib

    for version in ("3.10.8", "3.12.0", "3.12.0rc1", "4.0.0"):
        monkeypatch.setattr(matplotlib, "__version__", version)
        assert not figdraw._fast_drawing_supported(), version
    monkeypatch.setattr(matplotlib, "__version__", "3.11.9")
    from matplotlib.ft2font import FT2Font

    if hasattr(FT2Font, "_layout"):  # this matplotlib is a 3.11
        assert figdraw._fast_drawing_supported()
        monkeypatch.delattr(FT2Font, "_layout")
        assert not figdraw._fast_drawing_supported()


def test_with_the_faster_drawing_off_the_figures_are_the_same(monkeypatch):
    """With the faster drawing off (another matplotlib), a figure is made anew per call, drawn by
    matplotlib's own Agg renderer and SVG canvas, and its files are those of the faster drawing."""
    import matplotlib.axes
    from matplotlib.backends.backend_agg import RendererAgg

    runs = [_synergy_args(8, 1, True, True, True), _synergy_args(20, 2, True, False, False)]
    figrender._renderers().clear()
    fast = [figrender.render_spec("synergy", args, common._DPI, common._RC)[:2] for args in runs]
    monkeypatch.setattr(figdraw, "FAST_DRAWING", False)
    monkeypatch.setattr(figrender, "FAST_DRAWING", False)
    monkeypatch.setattr(figdraw, "Axes", matplotlib.axes.Axes)
    figrender._renderers().clear()
    with figdraw.recycled_figures():
        args = runs[0]
        assert figdraw.synergy(*args) is not figdraw.synergy(*args)
    plain = [figrender.render_spec("synergy", args, common._DPI, common._RC)[:2] for args in runs]
    assert all(type(r) is RendererAgg for r in figrender._renderers().values())
    for (png, svg), (ref_png, ref_svg) in zip(plain, fast):
        assert svg == ref_svg
        assert np.array_equal(_pixels(png), _pixels(ref_png))
