"""A least-squares trapezoid per mean activation coefficient (:func:`fit_trapezoids`);
:func:`trapezoid` evaluates one on any time grid (the forward simulation uses it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import optimize

from sitstand_cli.errors import SitstandError
from sitstand_cli.synergies.factorise import _ratio


def trapezoid(time: np.ndarray, onset, plateau_start, plateau_end, offset, height) -> np.ndarray:
    """Evaluate trapezoids on a time grid.

    The shape is 0 before ``onset`` and after ``offset``, rises linearly to ``height`` at
    ``plateau_start``, stays there until ``plateau_end`` and falls linearly to 0 at ``offset``
    (a zero-length ramp is a step). Parameters are scalars or arrays of shape (n,); the result
    is (len(time),) or (n, len(time)). Time in any unit, the same for grid and parameters.
    """
    t = np.asarray(time, dtype=float)
    p = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (onset, plateau_start, plateau_end, offset, height)))
    a, b, c, d, h = (x[..., None] for x in p)
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(b > a, (t - a) / (b - a), 1.0)
        fall = np.where(d > c, (d - t) / (d - c), 1.0)
    shape = np.clip(np.minimum(rise, fall), 0.0, 1.0)
    shape = np.where((t < a) | (t > d), 0.0, shape)
    return h * shape


@dataclass(frozen=True)
class TrapezoidFit:
    """Least-squares trapezoids, one per row; arrays of shape (n,). Times in the grid's unit."""

    onset: np.ndarray
    plateau_start: np.ndarray
    plateau_end: np.ndarray
    offset: np.ndarray
    height: np.ndarray
    rms: np.ndarray       #: RMS of the residual, unit of the data
    r2: np.ndarray        #: 1 − SSE / Σ(c − mean c)² (NaN for a constant row)

    def evaluate(self, time: np.ndarray) -> np.ndarray:
        """(n, len(time)) values of the fitted trapezoids on any time grid."""
        return trapezoid(time, self.onset, self.plateau_start, self.plateau_end, self.offset, self.height)

    def table(self) -> pd.DataFrame:
        return pd.DataFrame({k: getattr(self, k) for k in
                             ("onset", "plateau_start", "plateau_end", "offset", "height", "rms", "r2")})


def _from_fractions(q: np.ndarray, t0: float, t1: float) -> tuple[float, float, float, float]:
    a = t0 + (t1 - t0) * q[0]
    b = a + (t1 - a) * q[1]
    c = b + (t1 - b) * q[2]
    d = c + (t1 - c) * q[3]
    return a, b, c, d


def _to_fractions(a, b, c, d, t0, t1) -> np.ndarray:
    def frac(x, lo):
        return 0.0 if t1 <= lo else float(np.clip((x - lo) / (t1 - lo), 0.0, 1.0))
    return np.array([frac(a, t0), frac(b, a), frac(c, b), frac(d, c)])


def _fit_one(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    t0, t1 = float(t[0]), float(t[-1])
    peak = float(y.max())
    if peak <= 0:
        return np.array([t0, t0, t0, t0, 0.0]), 0.0
    best = None
    for level in (0.2, 0.5, 0.8):
        above = np.flatnonzero(y >= level * peak)
        first, last = t[above[0]], t[above[-1]]
        width = max(last - first, (t1 - t0) / len(t))
        a, b = max(t0, first - 0.25 * width), min(first + 0.25 * width, last)
        c, d = max(b, last - 0.25 * width), min(t1, last + 0.25 * width)
        x0 = np.append(np.clip(_to_fractions(a, b, c, d, t0, t1), 0, 1), peak)

        def resid(x):
            a_, b_, c_, d_ = _from_fractions(x[:4], t0, t1)
            return trapezoid(t, a_, b_, c_, d_, x[4]) - y

        sol = optimize.least_squares(resid, x0, bounds=([0, 0, 0, 0, 0], [1, 1, 1, 1, np.inf]),
                                     method="trf", x_scale=np.array([1, 1, 1, 1, peak]))
        if best is None or sol.cost < best.cost:
            best = sol
    a, b, c, d = _from_fractions(best.x[:4], t0, t1)
    return np.array([a, b, c, d, best.x[4]]), 2.0 * best.cost


def fit_trapezoids(C: np.ndarray, time: np.ndarray | None = None) -> TrapezoidFit:
    """Fit a trapezoid to each row of C by least squares.

    Args:
        C: (n, t) non-negative coefficients (e.g. the matched mean C), or a single row (t,).
        time: (t,) increasing time grid (default: 0..1, the fraction of the window).

    The breakpoints are constrained to onset ≤ plateau_start ≤ plateau_end ≤ offset within
    [time[0], time[-1]] (a nested-fraction parametrisation with box bounds), height ≥ 0, and the
    shape is zero outside [onset, offset]. Three starts (from the 20, 50 and 80 % crossings of
    the row's peak) are tried; the best is kept.
    """
    C = np.atleast_2d(np.asarray(C, dtype=float))
    nrow, T = C.shape
    t = np.linspace(0.0, 1.0, T) if time is None else np.asarray(time, dtype=float)
    if t.shape != (T,):
        raise SitstandError(f"fit_trapezoids: time has shape {t.shape}, expected ({T},)")
    if T < 2 or np.any(np.diff(t) <= 0):
        raise SitstandError("fit_trapezoids: time must be strictly increasing with at least 2 samples")
    params = np.empty((nrow, 5))
    sse = np.empty(nrow)
    for j in range(nrow):  # a handful of rows; each is a small bounded least-squares problem
        params[j], sse[j] = _fit_one(t, C[j])
    ss = ((C - C.mean(axis=1, keepdims=True)) ** 2).sum(axis=1)
    return TrapezoidFit(
        onset=params[:, 0], plateau_start=params[:, 1], plateau_end=params[:, 2], offset=params[:, 3],
        height=params[:, 4], rms=np.sqrt(sse / T), r2=_ratio(sse, ss),
    )


