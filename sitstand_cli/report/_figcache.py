"""The report's figure cache (docs/report.md "Figure cache"): the content key of a figure made
from a spec (``sitstand_cli.figdraw``), and the small helpers the context uses to reuse one."""

from __future__ import annotations

import functools
import hashlib
import pickle
from concurrent.futures import Future
from pathlib import Path
from typing import Any

#: In the report's ``figures/`` folder: per figure of a spec, its content key and its files' sha256.
_KEYS_FILE = ".figure_keys.json"


@functools.lru_cache(maxsize=1)
def _code_key(dpi: float, rc: tuple[tuple[str, Any], ...]) -> str:
    """What a figure's files depend on besides its spec's arguments: sitstand's and matplotlib's
    versions, the rcParams in force (a user's matplotlibrc too), the resolution, and the code that
    builds and renders a spec (``figdraw.py``, ``figrender.py``)."""
    import matplotlib

    from .. import __version__

    h = hashlib.sha256(f"{__version__}|{matplotlib.__version__}|{dpi}".encode())
    with matplotlib.rc_context(dict(rc)):
        # every rcParam but the backend: the figures are drawn on explicit Agg and SVG canvases, and
        # reading an unresolved "backend" makes matplotlib import pyplot to resolve it (~0.5 s)
        params = matplotlib.rcParams
        h.update(repr([(k, repr(params[k])) for k in sorted(params) if k != "backend"]).encode())
    top = Path(__file__).resolve().parent.parent
    for name in ("figdraw.py", "figrender.py"):
        h.update((top / name).read_bytes())
    return h.hexdigest()


def figure_key(name: str, draw: str, args: tuple, dpi: float, rc: dict[str, Any]) -> str:
    """The content key of a figure spec drawn at ``dpi`` under the rcParams ``rc``: a hash of its
    name, its drawing function, its arguments (plain data: arrays, numbers, strings — pickled,
    which is exact) and :func:`_code_key`."""
    h = hashlib.sha256(_code_key(dpi, tuple(sorted(rc.items()))).encode())
    h.update(pickle.dumps((name, draw, args), protocol=4))
    return h.hexdigest()


def _png_size(png: bytes) -> tuple[int, int]:
    """Width and height in pixels from a PNG's IHDR chunk."""
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")


def _done(value: Any) -> Future:
    future: Future = Future()
    future.set_result(value)
    return future


class _Panels:
    """A figure of a grid of panels recorded as a spec (``figdraw.panels``): what a section does
    to the axes — ``plot``, ``axhline``, ``set_title``, … — is kept, in order, as plain data
    instead of drawn, so a worker builds the figure and the cache can key it. ``axes`` has the
    shape ``Figure.subplots`` would return (one panel: the panel itself)."""

    def __init__(self, w: float, h: float, *, grid: tuple[int, int] = (1, 1), sharex: bool = False, **layout: Any):
        self.size, self.grid, self.sharex, self.layout = (w, h), grid, sharex, layout
        self.ops: list[tuple[int, str, tuple, dict]] = []
        self.legend_panel: int | None = None
        panels = [_Panel(self, i) for i in range(grid[0] * grid[1])]
        if grid == (1, 1):
            self.axes: Any = panels[0]
        else:
            import numpy as np

            self.axes = np.empty(grid, dtype=object)
            self.axes.flat[:] = panels
            self.axes = self.axes if min(grid) > 1 else self.axes.ravel()

    def spec(self) -> tuple:
        return (*self.size, self.grid, self.sharex, self.layout, self.ops, self.legend_panel)


class _Panel:
    def __init__(self, owner: _Panels, index: int):
        self._owner, self.index = owner, index

    def __getattr__(self, method: str):
        if method.startswith("_"):
            raise AttributeError(method)

        def record(*args: Any, **kwargs: Any) -> None:
            self._owner.ops.append((self.index, method, args, kwargs))
        return record


def _figure_legend(fig: Any, ax) -> None:
    """One legend above a grid of panels (``figdraw.figure_legend``), recorded for ``_Panels``."""
    if isinstance(fig, _Panels):
        fig.legend_panel = ax.index
    else:
        from ..figdraw import figure_legend

        figure_legend(fig, ax)
