"""The report's render worker processes (:mod:`sitstand_cli.figrender` draws in them).

This module imports neither matplotlib nor the drawing: ``sitstand run`` starts the workers
after its first step and hands them figure specs (:func:`render_spec`) without loading
matplotlib's figures and backends itself (~0.5 s of CPU on the chain's main process; issue 25).
A worker loads the drawing once when it starts (:func:`_init`).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any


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
    """A worker's start: the drawing (matplotlib, its two backends, the figure specs' drawing
    functions) loaded once per worker, not per figure."""
    from . import figrender  # noqa: F401 - matplotlib, the Agg and SVG backends and figdraw


def _ready() -> None:
    """A task that does nothing: submitted once per worker when the pool is made."""


def render_spec(draw: str, args: tuple, dpi: float, rc: dict[str, Any]) -> tuple[bytes, bytes, tuple[int, int]]:
    """:func:`sitstand_cli.figrender.render_spec`, loaded where it runs: submitted to a worker, the
    submitting process pickles this function (by name) and never loads the drawing itself."""
    from .figrender import render_spec as draw_spec

    return draw_spec(draw, args, dpi, rc)


def render(fig: Any, dpi: float, rc: dict[str, Any]) -> tuple[bytes, bytes, tuple[int, int]]:
    """:func:`sitstand_cli.figrender.render` of a matplotlib figure, loaded where it runs."""
    from .figrender import render as draw

    return draw(fig, dpi, rc)


def drawing_loaded() -> bool:
    """Whether this process has loaded the drawing (:mod:`sitstand_cli.figrender`: matplotlib's
    figures and backends, ~0.5 s of start-up)."""
    return "sitstand_cli.figrender" in sys.modules


def load_drawing_soon() -> threading.Thread | None:
    """Load the drawing in this process on a background thread (None when it is loaded already).

    ``sitstand run`` calls it when its simulate step starts: the report at the end then draws the
    figures still queued for the workers itself (``report._common._Context.finish_figures``)
    instead of waiting for them, and the loading (Python code holding the GIL ~0.5 s) runs while
    simulate's gain design is in LAPACK, which releases the GIL."""
    if drawing_loaded():
        return None
    thread = threading.Thread(target=_load_drawing, name="sitstand-load-drawing", daemon=True)
    thread.start()
    return thread


def _load_drawing() -> None:
    try:
        from . import figrender  # noqa: F401
    except Exception:  # noqa: BLE001 - the report loads (and reports) it itself if this failed
        pass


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
