"""Rendering the report's figures, in this process or in a pool of worker processes.

Drawing a figure twice (PNG and SVG) is most of the report's time, and matplotlib holds the GIL
while it draws, so threads do not help; :func:`render_pool` gives worker processes that render
figures pickled to them (:func:`render`), while the main process builds the next ones. The
bytes are the same as rendering in the main process: the same figure, the same settings
(``rc``), the same backends. This module imports only matplotlib, so a worker starts quickly.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import matplotlib
from matplotlib.figure import Figure


def render(fig: Figure, dpi: float, rc: dict[str, Any]) -> tuple[bytes, bytes, tuple[int, int]]:
    """``fig`` as PNG (at ``dpi``) and SVG bytes, with no dates or software names in their
    metadata, drawn under the rcParams ``rc``; and the PNG's size in pixels."""
    import io

    with matplotlib.rc_context(rc):
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=dpi, metadata={"Software": None})
        svg = io.BytesIO()
        fig.savefig(svg, format="svg", metadata={"Date": None, "Creator": None})
    w, h = (fig.get_size_inches() * dpi).round().astype(int)
    return png.getvalue(), svg.getvalue(), (int(w), int(h))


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


def _init() -> None:
    import matplotlib.backends.backend_agg  # noqa: F401 - loaded once per worker, not per figure
    import matplotlib.backends.backend_svg  # noqa: F401


def render_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` fresh ("spawn") processes for :func:`render` — not forked: the
    parent may hold numba's and BLAS's threads."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init)
