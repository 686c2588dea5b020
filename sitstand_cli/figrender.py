"""Rendering the report's figures, in this process or in a pool of worker processes.

Drawing a figure twice (PNG and SVG) is most of the report's time, and matplotlib holds the GIL
while it draws, so threads do not help; :func:`render_pool` gives worker processes that render
figures pickled to them (:func:`render`), while the main process builds the next ones (and
then draws those no worker has started). The bytes are the same as rendering in the main
process: the same figure, the same settings (``rc``), the same backends. This module imports
only matplotlib, so a worker starts quickly.
"""

from __future__ import annotations

import codecs
import math
import threading
from collections import OrderedDict
from typing import Any

import matplotlib
import numpy as np
from matplotlib import cbook
from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg, get_hinting_flag
from matplotlib.backends.backend_mixed import MixedModeRenderer
from matplotlib.backends.backend_svg import FigureCanvasSVG, RendererSVG
from matplotlib.figure import Figure
from matplotlib.font_manager import fontManager, get_font

from .figdraw import FAST_DRAWING  # the faster drawing's matplotlib check (numpy and matplotlib only)
# the render pool lives in figpool (no matplotlib: `sitstand run` starts it without loading the drawing);
# its names stay importable from here
from .figpool import (_STARTED, _init, _new_pool, _ready, render_pool, render_workers,  # noqa: F401
                      report_workers, started, started_pool)

if FAST_DRAWING:  # matplotlib 3.11's glyph render modes (figdraw._fast_drawing_supported)
    from matplotlib.ft2font import RenderMode

#: zlib level of the report's PNGs (Pillow's default is 6; 3 costs ~35 % less for ~2 % larger files).
PNG_COMPRESS_LEVEL = 3


def render(fig: Figure, dpi: float, rc: dict[str, Any]) -> tuple[bytes, bytes, tuple[int, int]]:
    """``fig`` as PNG (at ``dpi``) and SVG bytes, with no dates or software names in their
    metadata, drawn under the rcParams ``rc``; and the PNG's size in pixels.

    The PNG is compressed at zlib level :data:`PNG_COMPRESS_LEVEL`, not Pillow's default 6: the
    same pixels, files ~2 % larger, its encoding ~35 % cheaper (docs/report.md "The drawing's CPU")."""
    import io

    _SharedRendererCanvas(fig)
    with matplotlib.rc_context(rc):
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=dpi, metadata={"Software": None},
                    pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
        svg = io.StringIO()  # text: written as it comes, encoded once (not piece by piece), the same bytes
        if FAST_DRAWING:  # matplotlib's own SVG canvas otherwise (figdraw.FAST_DRAWING)
            _SvgCanvas(fig)
        fig.savefig(svg, format="svg", metadata={"Date": None, "Creator": None})
    w, h = (fig.get_size_inches() * dpi).round().astype(int)
    return png.getvalue(), svg.getvalue().encode("utf-8"), (int(w), int(h))


#: Per thread (two reports drawing in two threads of a process must not share one), Agg
#: renderers by (width px, height px, dpi), the last few sizes: see :class:`_SharedRendererCanvas`.
_THREAD = threading.local()


def _renderers() -> OrderedDict[tuple[int, int, float], Any]:
    if not hasattr(_THREAD, "renderers"):
        _THREAD.renderers = OrderedDict()
    return _THREAD.renderers


class _SharedRendererCanvas(FigureCanvasAgg):
    """An Agg canvas that draws with one renderer per figure size, shared by the figures of that
    size in this thread (cleared before each draw, as a canvas clears its own): matplotlib caches
    the measured size of a text per renderer, and the report's figures repeat most of their texts
    (tick and axis labels, legend entries: 929 measurements for the bench report's 25 figures,
    229 with the renderers shared). The pixels are those of a canvas of its own."""

    def get_renderer(self):
        w, h = self.get_width_height(physical=True)
        key = (w, h, self.figure.dpi)
        shared = _renderers()
        renderer = shared.pop(key, None)
        if renderer is None:
            renderer = (_RendererAgg if FAST_DRAWING else RendererAgg)(w, h, self.figure.dpi)
        shared[key] = renderer  # the most recent last
        if FAST_DRAWING:
            renderer._heights = {}  # font heights are kept for one draw (or one use outside a draw)
        while len(shared) > 4:
            shared.popitem(last=False)
        self.renderer = renderer
        return renderer


# --------------------------------------------------------------------------------------------
# Text measured once per draw: the same numbers as matplotlib's, fewer font look-ups


def _font_heights(memo: dict, prop, dpi: float) -> tuple[float | None, float | None, float | None]:
    """The ascent, descent and line gap (pixels at ``dpi``) of the font of ``prop``, as
    ``matplotlib.text.Text._get_layout`` computes them from the font's OS/2 or hhea table (the
    same arithmetic, so the same floats), kept in ``memo`` by the font properties; (None, None,
    None) when the font has neither table (then matplotlib measures "lp" itself).

    ``Text._get_layout`` asks a renderer that has ``_get_font_height_metrics`` for these numbers
    instead of looking the font up and reading its tables again for every text it lays out (twice
    per draw of a tick label: 11 804 table reads and 5 902 font look-ups for the bench report's 25
    figures). The memo lives for one draw (the renderer clears it), inside which the rcParams that
    choose the font do not change."""
    key = prop.copy()  # FontProperties are mutable; a copy hashes their present values
    got = memo.get(key)
    if got is None:
        font = get_font(fontManager._find_fonts_by_props(prop))
        got = (None, None, None)
        for table_name, linegap_key, ascent_key, descent_key in (
                ("OS/2", "sTypoLineGap", "sTypoAscender", "sTypoDescender"),
                ("hhea", "lineGap", "ascent", "descent")):
            table = font.get_sfnt_table(table_name)
            if table is None:
                continue
            fontsize = prop.get_size_in_points()
            units_per_em = font.get_sfnt_table("head")["unitsPerEm"]
            scale = 1 / units_per_em * fontsize * dpi / 72
            got = (table[ascent_key] * scale, -table[descent_key] * scale, table[linegap_key] * scale)
            break
        memo[key] = got
    return got


class _RendererAgg(RendererAgg):
    """The Agg renderer with the font heights of a draw kept (:func:`_font_heights`; cleared at
    the start of each draw, which a canvas begins with :meth:`clear`). Text is laid out at the
    figure's dpi, which is this renderer's (a canvas makes its renderer at the figure's dpi)."""

    def __init__(self, width, height, dpi):
        super().__init__(width, height, dpi)
        self._heights: dict = {}

    def clear(self):
        super().clear()
        self._heights = {}

    def _get_font_height_metrics(self, prop):
        return _font_heights(self._heights, prop, self.dpi)

    def draw_text(self, gc, x, y, s, prop, angle, ismath=False, mtext=None):
        """``RendererAgg.draw_text`` with the glyphs' layout of a plain text kept (per thread) and
        reused: the report's figures draw the same tick labels, titles and legend entries again
        and again (1 059 texts for the bench report's 25 PNGs, 188 different). A layout (each
        glyph's font, index and offset from the text's origin) depends only on the text, the font
        files chosen for the properties, the size, the dpi, the hinting flag, the font features and
        language, and the font's hinting and kerning factors; the glyphs are rendered at the
        text's position as matplotlib does (``_draw_text_glyphs_and_boxes``)."""
        if ismath:
            return super().draw_text(gc, x, y, s, prop, angle, ismath, mtext)
        flags = get_hinting_flag()
        features = mtext.get_fontfeatures() if mtext is not None else None
        language = mtext.get_language() if mtext is not None else None
        rc = matplotlib.rcParams
        key = (s, tuple(fontManager._find_fonts_by_props(prop)), prop.get_size_in_points(), self.dpi, flags,
               features, language, rc["text.hinting_factor"], rc["text.kerning_factor"])
        try:
            hash(key)
        except TypeError:  # features or language given as a list: not kept
            return super().draw_text(gc, x, y, s, prop, angle, ismath, mtext)
        if not hasattr(_THREAD, "layouts"):
            _THREAD.layouts = {}
        layouts = _THREAD.layouts
        items = layouts.get(key)
        if items is None:
            font = self._prepare_font(prop)
            items = layouts[key] = tuple((item.ft_object, item.glyph_index, item.x, item.y) for item in
                                         font._layout(s, flags=flags, features=features, language=language))
            if len(layouts) > 20000:  # a long-lived process: start again rather than grow
                layouts.clear()
        size = key[2]
        self._draw_text_glyphs_and_boxes(gc, x, y, angle, ((font, size, glyph, 0, 1, dx, dy)
                                                           for font, glyph, dx, dy in items), [])

    def _draw_text_glyphs_and_boxes(self, gc, x, y, angle, glyphs, boxes):
        """``RendererAgg._draw_text_glyphs_and_boxes`` with each glyph's bitmap kept (per thread)
        and reused: the glyph is placed as matplotlib places it (its origin rounded to 1/64 pixel,
        FreeType's 26.6 units) and its bitmap depends only on the font (the object, which carries
        its hinting factor), size, dpi, glyph, angle, slant, extent, hinting flag, antialiasing and
        the origin's fraction of a pixel — a whole-pixel shift of the origin shifts the bitmap's
        corner by as many pixels and leaves its coverage as it was. 6 144 glyphs in the bench
        report's 25 PNGs, 1 762 different. The rectangles (math text) are matplotlib's."""
        cos = math.cos(math.radians(angle))
        sin = math.sin(math.radians(angle))
        load_flags = get_hinting_flag()
        antialiased = gc.get_antialiased()
        if not hasattr(_THREAD, "glyphs"):
            _THREAD.glyphs = {}
        bitmaps = _THREAD.glyphs
        for font, size, glyph_index, slant, extend, dx, dy in glyphs:  # dy is upwards
            ox = round(0x40 * (x + dx * cos - dy * sin))
            oy = round(0x40 * (self.height - y + dx * sin + dy * cos))  # FreeType's y is upwards
            key = (font, size, self.dpi, glyph_index, angle, slant, extend, load_flags, antialiased, ox % 64, oy % 64)
            got = bitmaps.get(key)
            if got is None:
                font.set_size(size, self.dpi)
                font._set_transform(
                    (0x10000 * np.array([[cos, -sin], [sin, cos]])
                     @ [[extend, extend * slant], [0, 1]]).round().astype(int), [ox, oy])
                bitmap = font._render_glyph(glyph_index, load_flags,
                                            RenderMode.NORMAL if antialiased else RenderMode.MONO)
                buffer = bitmap.buffer
                if not antialiased:
                    buffer *= 0xff
                got = bitmaps[key] = (np.array(buffer), bitmap.left - ox // 64, bitmap.top - oy // 64)
                if len(bitmaps) > 50000:  # a long-lived process: start again rather than grow
                    bitmaps.clear()
            buffer, left, top = got
            # draw_text_image's y is downwards & the bitmap bottom side
            self._renderer.draw_text_image(buffer, left + ox // 64,
                                           int(self.height) - (top + oy // 64) + buffer.shape[0], 0, gc)
        if boxes:
            super()._draw_text_glyphs_and_boxes(gc, x, y, angle, (), boxes)


#: Per thread: the SVG text measurements (``RendererSVG.get_text_width_height_descent``, which
#: matplotlib caches per renderer, and an SVG renderer lives for one file) by text, font files,
#: size and the rcParams the font is loaded with.
_SVG_TEXT = threading.local()


class _RendererSVG(RendererSVG):
    """The SVG renderer with the font heights of its draw kept (:func:`_font_heights`; the
    figure's dpi is 72 while it draws an SVG) and its plain-text measurements shared by the SVG
    renderers of this thread: the report's figures repeat most of their texts (929 measurements
    for the bench report's 25 SVGs). A measurement depends only on the text, the font files
    chosen for the properties, the size and the font's hinting and kerning factors (the
    ``TextToPath`` measurement: unhinted, at a fixed scale); math text is measured as before."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._heights: dict = {}
        self._files: dict = {}
        self._rc = (matplotlib.rcParams["text.hinting_factor"], matplotlib.rcParams["text.kerning_factor"])

    def _get_font_height_metrics(self, prop):
        return _font_heights(self._heights, prop, 72)

    def get_text_width_height_descent(self, s, prop, ismath):
        if ismath:
            return super().get_text_width_height_descent(s, prop, ismath)
        files = self._files.get(key := prop.copy())
        if files is None:
            files = self._files[key] = tuple(fontManager._find_fonts_by_props(prop))
        if not hasattr(_SVG_TEXT, "sizes"):
            _SVG_TEXT.sizes = {}
        sizes = _SVG_TEXT.sizes
        mkey = (s, files, prop.get_size_in_points(), self._rc)
        got = sizes.get(mkey)
        if got is None:
            got = sizes[mkey] = super().get_text_width_height_descent(s, prop, ismath)
            if len(sizes) > 20000:  # a long-lived process: start again rather than grow
                sizes.clear()
        return got


class _SvgCanvas(FigureCanvasSVG):
    """matplotlib's SVG canvas drawing with :class:`_RendererSVG` (``print_svg`` is
    ``FigureCanvasSVG.print_svg`` with that renderer; the figure's own canvas, so ``savefig``
    uses it for the format "svg")."""

    def print_svg(self, filename, *, bbox_inches_restore=None, metadata=None, **_print_figure_kwargs):
        with cbook.open_file_cm(filename, "w", encoding="utf-8") as fh:
            if not cbook.file_requires_unicode(fh):
                fh = codecs.getwriter("utf-8")(fh)
            dpi = self.figure.dpi
            self.figure.dpi = 72
            width, height = self.figure.get_size_inches()
            w, h = width * 72, height * 72
            renderer = MixedModeRenderer(
                self.figure, width, height, dpi,
                _RendererSVG(w, h, fh, image_dpi=dpi, metadata=metadata),
                bbox_inches_restore=bbox_inches_restore)
            self.figure.draw(renderer)
            renderer.finalize()


def render_spec(draw: str, args: tuple, dpi: float, rc: dict[str, Any]) -> tuple[bytes, bytes, tuple[int, int]]:
    """Build the figure ``sitstand_cli.figdraw.<draw>(*args)`` under the rcParams ``rc`` and
    :func:`render` it: a worker given a figure's spec (its drawing function and plain-data
    arguments) builds it itself, so the report's process spends nothing on matplotlib for it.
    The bytes are those of building the figure in the report's process and rendering it."""
    from . import figdraw  # numpy and matplotlib only

    with matplotlib.rc_context(rc), figdraw.recycled_figures():  # drawn at once, then dropped
        fig = getattr(figdraw, draw)(*args)
    return render(fig, dpi, rc)
