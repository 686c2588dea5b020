"""A least-squares trapezoid per mean activation coefficient (:func:`fit_trapezoids`);
:func:`trapezoid` evaluates one on any time grid (the forward simulation uses it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import optimize

from sitstand_cli.errors import SitstandError
from sitstand_cli.synergies._trf import trf_exact, trf_lsmr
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
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):   # a ramp of ~1e-308 s: a step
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


def _trapezoid_one(t: np.ndarray, a, b, c, d, h) -> np.ndarray:
    """:func:`trapezoid` for one set of scalar parameters, the same arithmetic (bit for bit)
    without the broadcasting: the row-by-row fit evaluates it a few hundred times per row."""
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = (t - a) / (b - a) if b > a else 1.0
        fall = (d - t) / (d - c) if d > c else 1.0
    shape = np.clip(np.minimum(rise, fall), 0.0, 1.0)
    return h * np.where((t < a) | (t > d), 0.0, shape)


def _shifted_points(t: np.ndarray, y: np.ndarray, t0: float, t1: float):
    """The row fit's residuals at the finite-difference Jacobian's shifted points (rows of X, (P, 5))
    in one call of :func:`trapezoid` over the P parameter sets instead of P calls of
    :func:`_trapezoid_one` (its arithmetic bit for bit, so the Jacobian is scipy's serial one:
    issue 25, ~half the row fit's time)."""

    def evaluate(X: np.ndarray) -> np.ndarray:
        a, b, c, d = _from_fractions(X[:, :4].T, t0, t1)
        return trapezoid(t, a, b, c, d, X[:, 4]) - y

    return evaluate


#: the row fit's bounds on the nested fractions and the height
_ROW_LB, _ROW_UB = np.zeros(5), np.array([1.0, 1.0, 1.0, 1.0, np.inf])


def _row_starts(t: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    """The row fit's three starts (nested fractions and height) from the 20, 50 and 80 % crossings
    of the row's peak (> 0)."""
    t0, t1 = float(t[0]), float(t[-1])
    peak = float(y.max())
    starts = []
    for level in (0.2, 0.5, 0.8):
        above = np.flatnonzero(y >= level * peak)
        first, last = t[above[0]], t[above[-1]]
        width = max(last - first, (t1 - t0) / len(t))
        a, b = max(t0, first - 0.25 * width), min(first + 0.25 * width, last)
        c, d = max(b, last - 0.25 * width), min(t1, last + 0.25 * width)
        starts.append(np.append(np.clip(_to_fractions(a, b, c, d, t0, t1), 0, 1), peak))
    return starts


def _fit_one(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """One row's trapezoid: the best of the three starts, each fitted by scipy's TRF
    (``least_squares(resid, x0, bounds=(_ROW_LB, _ROW_UB), method="trf", x_scale=[1, 1, 1, 1, peak])``,
    its 2-point Jacobian) through :func:`._trf.trf_exact`, which is that call bit for bit
    without its per-call wrappers (issue 25: 66 calls per chain)."""
    t0, t1 = float(t[0]), float(t[-1])
    peak = float(y.max())
    if peak <= 0:
        return np.array([t0, t0, t0, t0, 0.0]), 0.0

    def resid(x):
        return _trapezoid_one(t, *_from_fractions(x[:4], t0, t1), x[4]) - y

    points = _shifted_points(t, y, t0, t1)
    best_x, best_cost = None, np.inf
    for x0 in _row_starts(t, y):
        x, cost, _ = trf_exact(resid, points, x0, _ROW_LB, _ROW_UB, np.array([1, 1, 1, 1, peak]))
        if best_x is None or cost < best_cost:
            best_x, best_cost = x, cost
    a, b, c, d = _from_fractions(best_x[:4], t0, t1)
    return np.array([a, b, c, d, best_x[4]]), 2.0 * best_cost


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




# -- the drive: synergies fitted together with their trapezoids (issue 21 item 4) -------------

def _bin_edges(t: np.ndarray) -> np.ndarray:
    """Edges of the samples' intervals: midpoints between samples, the window's ends outside."""
    return np.concatenate([[t[0]], 0.5 * (t[1:] + t[:-1]), [t[-1]]])


def _ramp_pieces(x: np.ndarray, a, b, c, d) -> tuple[np.ndarray, ...]:
    """What F and its derivatives (:func:`_integral_and_derivatives`) are both made of, at points x
    (K,) for trapezoids (n,): x (1, K), a, b, c, d (n, 1), the ramps' lengths, u = the way into the
    rise, v = the way left of the fall's end, and u, v as fractions of their ramps (n, K)."""
    a, b, c, d = (np.asarray(v, float)[:, None] for v in (a, b, c, d))
    x = np.asarray(x, float)[None]
    rise, fall = b - a, d - c
    u = np.clip(x, a, b) - a               # into the rise
    v = d - np.clip(x, c, d)               # left of the fall's end
    with np.errstate(divide="ignore", invalid="ignore"):
        ur, vr = np.where(rise > 0, u / rise, x > a), np.where(fall > 0, v / fall, 0.0)
    return x, a, b, c, d, rise, fall, u, v, ur, vr


def _integral_and_derivatives(x: np.ndarray, a, b, c, d, *, derivatives: bool = True, integral: bool = True,
                              pieces: tuple | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """F(x) = ∫_{−∞}^x of unit-height trapezoids (n,) at points x (K,), (n, K), and ∂F/∂(a, b, c, d)
    (4, n, K); either is None when not asked for (``integral``, ``derivatives``; each the same
    either way). F is continuously differentiable in the breakpoints (a zero-length ramp: the
    limit). ``pieces``: :func:`_ramp_pieces` of the same arguments, if already computed."""
    x, a, b, c, d, rise, fall, u, v, ur, vr = _ramp_pieces(x, a, b, c, d) if pieces is None else pieces
    F = None
    if integral:
        with np.errstate(invalid="ignore"):
            R = np.where(rise > 0, 0.5 * u * ur, 0.0)
            D = np.where(fall > 0, 0.5 * (fall - v * vr), 0.0)
        F = R + (np.clip(x, b, c) - b) + D
    if not derivatives:
        return F, None
    after_b, after_c = (x > b), (x > c)
    dRa = -ur + 0.5 * ur * ur
    dRb = after_b * ur - 0.5 * ur * ur
    dD_c = after_c * (-0.5 - 0.5 * vr * vr)
    dD_d = after_c * (0.5 - vr + 0.5 * vr * vr)
    dP_b, dP_c = -after_b.astype(float), after_c.astype(float)
    dF = np.stack([dRa, dRb + dP_b, dP_c + dD_c, dD_d])
    return F, dF


def _bin_means(t: np.ndarray, a, b, c, d, *, derivatives: bool = True, means: bool = True,
               pieces: tuple | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Unit-height trapezoids averaged over each sample's interval, (n, T), and their derivatives
    with respect to (a, b, c, d), (4, n, T); either None when not asked for (``means``,
    ``derivatives``). ``pieces``: :func:`_ramp_pieces` at the intervals' edges (:func:`_bin_edges`),
    if already computed (the drive's Jacobian reuses its residual's)."""
    e = _bin_edges(t)
    F, dF = _integral_and_derivatives(e, a, b, c, d, derivatives=derivatives, integral=means, pieces=pieces)
    width = np.diff(e)
    return (None if F is None else np.diff(F, axis=-1) / width,
            None if dF is None else np.diff(dF, axis=-1) / width)


def _breakpoints(q: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, ...]:
    """The nested fractions q (n, 4) → breakpoints (a, b, c, d), each (n,), and ∂(a, b, c, d)/∂q (4, n, 4)."""
    span = t1 - t0
    a = t0 + span * q[:, 0]
    b = a + (t1 - a) * q[:, 1]
    c = b + (t1 - b) * q[:, 2]
    d = c + (t1 - c) * q[:, 3]
    n = q.shape[0]
    da = np.zeros((n, 4)); da[:, 0] = span
    db = (1.0 - q[:, 1])[:, None] * da; db[:, 1] += t1 - a
    dc = (1.0 - q[:, 2])[:, None] * db; dc[:, 2] += t1 - b
    dd = (1.0 - q[:, 3])[:, None] * dc; dd[:, 3] += t1 - c
    return a, b, c, d, np.stack([da, db, dc, dd])


def _nnls_rows(T: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """argmin_{X ≥ 0} ‖Y − X T‖ row by row: Y (m, t), T (n, t) → X (m, n)."""
    A = np.ascontiguousarray(T.T)   # the layout nnls works in: copied once, not once per row
    return np.stack([optimize.nnls(A, y)[0] for y in Y])


def _lstsq(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``np.linalg.lstsq(A[g], B[g], rcond=None)[0]`` for every g of the stacks A (G, r, k), B (G, r,
    p), in one call of numpy's least-squares kernel over the stack (what ``np.linalg.lstsq`` calls
    for one pair): the same LAPACK call (gelsd, the same workspace) on each pair as one by one, so
    bit-identical to the loop, without its per-call overhead (the drive's Jacobian makes ~15 000 of
    them on a 2 × 150 s subject). Without that kernel (a numpy that moved it), the loop."""
    r, k = A.shape[-2:]
    try:
        from numpy.linalg import _umath_linalg
        # numpy ≥ 2: one kernel; numpy 1.26: one per shape (as np.linalg.lstsq picks them)
        kernel = getattr(_umath_linalg, "lstsq", None) or getattr(_umath_linalg, "lstsq_m" if r <= k else "lstsq_n")
    except (ImportError, AttributeError):  # pragma: no cover - numpy's private module moved: the loop
        return np.stack([np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(A, B)])

    def fail(*_):
        raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")

    with np.errstate(call=fail, invalid="call", over="ignore", divide="ignore", under="ignore"):
        try:
            return kernel(A, B, np.finfo(float).eps * max(r, k), signature="ddd->ddid")[0]
        except TypeError:  # pragma: no cover - the private kernel's signature changed: the loop
            pass
    return np.stack([np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(A, B)])


def _projected_jacobian(S: np.ndarray, Ws: np.ndarray, dSq: np.ndarray) -> np.ndarray:
    """Kaufman's variable-projection Jacobian of the residual M_s − W_s S at the optimal weights
    ``Ws`` (m, n) for the trapezoids' bin means S (n, t) and their derivatives ∂S_j/∂q_jk ``dSq``
    (n, 4, t): each muscle's derivative at fixed weights, ∂(w S)/∂q of its active synergies (w > 0),
    projected off the span of their rows of S; (m t, 4 n), zero for a muscle's inactive synergies.

    The muscles with the same number of active synergies are projected together (:func:`_lstsq`
    over the stack: each muscle's least-squares problem solved by the same LAPACK call as alone),
    so the result is bit-identical to projecting them one by one."""
    (m, n), T = Ws.shape, S.shape[1]
    J = np.zeros((m, T, n, 4))
    active = Ws > 0
    count = active.sum(axis=1)
    for k in np.unique(count[count > 0]):
        rows = np.flatnonzero(count == k)
        P = np.nonzero(active[rows])[1].reshape(rows.size, k)         # (g, k) their active synergies, in order
        V = (Ws[rows[:, None], P][:, :, None, None] * dSq[P]).reshape(rows.size, k * 4, T)   # ∂(w S)/∂q
        A = S[P]                                                       # (g, k, t)
        V = V - np.swapaxes(_lstsq(np.swapaxes(A, 1, 2), np.swapaxes(V, 1, 2)), 1, 2) @ A   # off their span
        J[rows[:, None], :, P, :] = -V.reshape(rows.size, k, 4, T).transpose(0, 1, 3, 2)
    return J.reshape(m * T, n * 4)


@dataclass(frozen=True)
class TrapezoidDrive:
    """Synergies fitted together with one trapezoid each (:func:`fit_trapezoid_drive`).

    W_s: (m, n) weighted muscle weights, unit columns; trapezoids: height = the activation's
    scale; C: (n, t) the best non-negative coefficients of W_s for the data (what each trapezoid
    summarises; ``trapezoids.rms``/``r2`` are against these rows); sse: ‖M_s − W_s T‖² with T the
    trapezoids' means over the samples' intervals (the fitted objective); nfev: residual evaluations.
    """

    W_s: np.ndarray
    C: np.ndarray
    trapezoids: TrapezoidFit
    sse: float
    nfev: int


def fit_trapezoid_drive(M_s: np.ndarray, start: TrapezoidFit, time: np.ndarray, *, tol: float = 1e-10,
                        ftol: float = 1e-8, max_nfev: int = 2000) -> TrapezoidDrive:
    """Fit n synergies whose activations are trapezoids to the weighted matrix M_s (m, t) by least
    squares: min over W_s ≥ 0 and the breakpoints of ‖M_s − W_s T‖², T (n, t) the trapezoids.

    The simulation is driven by W′ and the trapezoids (SPEC §5), so they are fitted together: the
    muscle weights absorb what a trapezoid cannot follow (a second, smaller burst of a row fitted
    alone is lost; here another synergy's weights take it up). Variable projection: for given
    breakpoints W_s is the non-negative least-squares solution (and carries the heights), the
    breakpoints are found by ``least_squares`` (TRF with ``lsmr``, the nested fractions of
    :func:`fit_trapezoids` in [0, 1], tolerances ``xtol = gtol = tol`` and ``ftol``) with
    Kaufman's Jacobian (each muscle's derivative at fixed W_s projected off the span of its active
    synergies; its gradient is the exact one at the optimal W_s). Each sample is compared with
    the trapezoid's mean over the sample's interval (an exact integral), which is continuously
    differentiable in the breakpoints — a point-sampled step jumps as its edge crosses a sample,
    which made the row-by-row fit discontinuous in C. ``start``: the row-by-row trapezoids of the
    factorisation's C (the starting breakpoints). ``ftol`` 1e-8 (the relative
    fall of the SSE per step): on recorded data the fit crawls along a flat valley, and ftol 1e-10
    took up to 10× longer for a weighted R² within 2e-7 and breakpoints within 1.4e-3 s — no
    further than the 1e-10 fit itself stopped from the converged optimum; ``tol`` stays 1e-10, so
    exact data are still fitted exactly (docs/synergies.md, *The drive's stopping tolerance*).
    """
    M_s = np.asarray(M_s, float)
    t = np.asarray(time, float)
    n, (m, T) = len(start.onset), M_s.shape
    t0, t1 = float(t[0]), float(t[-1])
    if t.shape != (T,) or T < 2 or np.any(np.diff(t) <= 0):
        raise SitstandError(f"fit_trapezoid_drive: time must be strictly increasing with {T} samples, got shape {t.shape}")
    q0 = np.stack([_to_fractions(start.onset[j], start.plateau_start[j], start.plateau_end[j], start.offset[j], t0, t1)
                   for j in range(n)])
    edges = _bin_edges(t)

    def residual(x: np.ndarray) -> dict:
        """Breakpoints x → the weights' NNLS solution W_s (m, n) and the residual (m, t)."""
        a, b, c, d, dq = _breakpoints(x.reshape(n, 4), t0, t1)
        pieces = _ramp_pieces(edges, a, b, c, d)                       # kept for the Jacobian at x
        S, _ = _bin_means(t, a, b, c, d, derivatives=False, pieces=pieces)
        Ws = _nnls_rows(S, M_s)
        return {"breaks": (a, b, c, d), "dq": dq, "pieces": pieces, "S": S, "Ws": Ws, "R": M_s - Ws @ S}

    def jacobian(state: dict) -> np.ndarray:
        """The Jacobian of the residual at the optimal weights, (m t, 4 n) (:func:`_projected_jacobian`)."""
        dS = _bin_means(t, *state["breaks"], means=False, pieces=state["pieces"])[1]
        dSq = np.einsum("pjt,pjk->jkt", dS, state["dq"])              # ∂S_j/∂q_jk, (n, 4, t)
        return _projected_jacobian(state["S"], state["Ws"], dSq)

    # the last point's residual, and its Jacobian once asked for: least_squares evaluates the
    # residual at every trial point, the Jacobian only at the accepted ones
    last: dict = {}

    def evaluate(x: np.ndarray) -> dict:
        key = x.tobytes()
        if last.get("key") != key:
            last.clear()
            last.update(residual(x), key=key)
        return last

    def jac(x: np.ndarray) -> np.ndarray:
        state = evaluate(x)
        if "J" not in state:
            state["J"] = jacobian(state)
        return state["J"]

    # least_squares(…, jac=jac, bounds=(0, 1), method="trf", tr_solver="lsmr", …) bit for bit (_trf)
    x, cost, nfev = trf_lsmr(lambda x: evaluate(x)["R"].ravel(), jac, np.clip(q0, 0.0, 1.0).ravel(), 0.0, 1.0,
                             xtol=tol, ftol=ftol, gtol=tol, max_nfev=max_nfev)
    state = evaluate(x)
    Ws, (a, b, c, d) = state["Ws"].copy(), state["breaks"]
    height = np.linalg.norm(Ws, axis=0)
    live = height > 0
    Ws[:, live] /= height[live]
    C = _nnls_rows(Ws.T, M_s.T).T if np.any(live) else np.zeros((n, T))
    shape = trapezoid(t, a, b, c, d, height)
    sse = ((C - shape) ** 2).sum(axis=1)
    ss = ((C - C.mean(axis=1, keepdims=True)) ** 2).sum(axis=1)
    fit = TrapezoidFit(onset=a, plateau_start=b, plateau_end=c, offset=d, height=height,
                       rms=np.sqrt(sse / T), r2=_ratio(sse, ss))
    return TrapezoidDrive(W_s=Ws, C=C, trapezoids=fit, sse=float(2.0 * cost), nfev=int(nfev))
