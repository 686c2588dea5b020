"""Rendering the report's figures, in this process or in a pool of worker processes.

Drawing a figure twice (PNG and SVG) is most of the report's time, and matplotlib holds the GIL
while it draws, so threads do not help; :func:`render_pool` gives worker processes that render
figures pickled to them (:func:`render`), while the main process builds the next ones (and
then draws those no worker has started). The bytes are the same as rendering in the main
process: the same figure, the same settings (``rc``), the same backends. This module imports
only matplotlib, so a worker starts quickly.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
import threading
from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor
from collections.abc import Iterator
from typing import Any

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg
from matplotlib.figure import Figure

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
        svg = io.BytesIO()
        fig.savefig(svg, format="svg", metadata={"Date": None, "Creator": None})
    w, h = (fig.get_size_inches() * dpi).round().astype(int)
    return png.getvalue(), svg.getvalue(), (int(w), int(h))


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
            renderer = RendererAgg(w, h, self.figure.dpi)
        shared[key] = renderer  # the most recent last
        while len(shared) > 4:
            shared.popitem(last=False)
        self.renderer = renderer
        return renderer


def render_spec(draw: str, args: tuple, dpi: float, rc: dict[str, Any]) -> tuple[bytes, bytes, tuple[int, int]]:
    """Build the figure ``sitstand_cli.figdraw.<draw>(*args)`` under the rcParams ``rc`` and
    :func:`render` it: a worker given a figure's spec (its drawing function and plain-data
    arguments) builds it itself, so the report's process spends nothing on matplotlib for it.
    The bytes are those of building the figure in the report's process and rendering it."""
    from . import figdraw  # numpy and matplotlib only

    with matplotlib.rc_context(rc):
        fig = getattr(figdraw, draw)(*args)
    return render(fig, dpi, rc)


def render_workers() -> int:
    """How many processes may render: the compute threads this process was given (numba's
    thread count, which ``sitstand run`` sets per subject: 1 in a batch of single-threaded
    subjects), else the CPUs it may run on."""
    numba = sys.modules.get("numba")
    if numba is not None:
        try:
            return max(1, int(numba.get_num_threads()))
        except Exception:  # noqa: BLE001 - an odd numba: fall back to the CPU count
            pass
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def report_workers() -> int:
    """How many render worker processes a report starts by default, besides this process, which
    draws too (the figures no worker has started when the sections are built;
    ``report._common._Context.finish_figures``): one process per compute thread
    (:func:`render_workers`), at most 2 in all — so 1 worker on two threads, 0 (draw here) on
    one thread and in a daemonic process, which may not start processes (e.g. a Dask worker of a
    ``LocalCluster`` or ``dask worker``: ``distributed.worker.daemon``, on by default). Each
    worker costs its start-up (an interpreter and matplotlib, ~0.7 s of CPU) and ~100 MiB; a
    second one drew nothing faster beside a chain that keeps a core busy (docs/report.md)."""
    if multiprocessing.current_process().daemon:
        return 0
    return min(render_workers(), 2) - 1


def _init() -> None:
    import matplotlib.backends.backend_agg  # noqa: F401 - loaded once per worker, not per figure
    import matplotlib.backends.backend_svg  # noqa: F401

    from . import figdraw  # noqa: F401 - the figure specs' drawing functions


def _ready() -> None:
    """A task that does nothing: submitted once per worker when the pool is made."""


def _new_pool(workers: int) -> ProcessPoolExecutor:
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init)
    for _ in range(workers):  # a spawn pool starts a process per submitted task while none is idle
        pool.submit(_ready)
    return pool


#: Pools started ahead of the report by :func:`started_pool`, by their number of workers.
_STARTED: dict[int, ProcessPoolExecutor] = {}


def render_pool(workers: int) -> contextlib.AbstractContextManager[ProcessPoolExecutor]:
    """A pool of ``workers`` fresh ("spawn") processes for :func:`render` — not forked: the
    parent may hold numba's and BLAS's threads — as a context manager that shuts it down.

    Every worker is started at once (one no-op task each), not at the first figures: their
    start-up (an interpreter and matplotlib, ~0.5 s each) then overlaps the reading of the
    dataset and the building of the first figures instead of delaying their drawing. Inside
    :func:`started_pool` of the same size, that pool (already started) is given instead, and
    left running for its owner to shut down."""
    started = _STARTED.get(workers)
    if started is not None:
        return contextlib.nullcontext(started)
    return _new_pool(workers)


def started(workers: int) -> ProcessPoolExecutor | None:
    """The pool of ``workers`` processes :func:`started_pool` started, if one is running."""
    return _STARTED.get(workers)


@contextlib.contextmanager
def started_pool(workers: int) -> Iterator[ProcessPoolExecutor]:
    """Start ``workers`` render processes now, for the :func:`render_pool` calls made inside
    this block (``sitstand run`` starts them after its first step, so that their start-up uses
    the core its single-threaded steps leave idle, not the report's time); shut down at the end."""
    pool = _new_pool(workers)
    _STARTED[workers] = pool
    try:
        yield pool
    finally:
        if _STARTED.get(workers) is pool:
            del _STARTED[workers]
        pool.shutdown(wait=True, cancel_futures=True)
