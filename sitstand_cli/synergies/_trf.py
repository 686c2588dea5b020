"""scipy's Trust Region Reflective least squares with bounds, without its per-call wrappers
(issue 25): the trapezoid fits (:mod:`.trapezoids`) make ~70 ``least_squares`` calls per chain on
problems of 5–24 parameters, where scipy's wrappers — the function and Jacobian objects, the
finite-difference set-up, the argument checks, the ``LinearOperator`` layers around lsmr's
products — cost about as much as the iterations themselves.

:func:`trf_exact` is ``scipy.optimize.least_squares(fun, x0, bounds=(lb, ub), method="trf",
x_scale=x_scale, ftol=…, xtol=…, gtol=…)`` with the default linear loss, the ``"exact"``
trust-region solver and scipy's 2-point finite-difference Jacobian (the row fit);
:func:`trf_lsmr` the same with ``jac=…`` and ``tr_solver="lsmr"`` (the drive). Both are
``trf.trf_bounds``' loop written out for that one case — the same operations on the same numbers
in the same order; its step selection, Coleman–Li scaling, trust-region and termination helpers
are scipy's own functions, called as ``trf_bounds`` calls them — so the path, the stopping point
and the fit are scipy's bit for bit (tests/test_synergies.py and tests/test_trapezoid_drive.py
compare them with ``least_squares`` itself, with ``array_equal``). Written against scipy 1.17's
``trf_bounds``/``approx_derivative``/``lsmr``; a later scipy that changes its TRF changes
``least_squares``' numbers, not these (the tests then say so); a scipy without the private
helpers used here, or another version than 1.17, gets ``least_squares`` itself (:data:`_HELPERS`).
"""

from __future__ import annotations

import functools
from math import isfinite, nextafter, sqrt
from typing import Callable

import numpy as np
import scipy
from numpy.linalg import LinAlgError
from scipy import optimize
from scipy.linalg import get_lapack_funcs, qr

try:  # scipy's own TRF helpers (private names: a scipy that moves one gets least_squares itself below)
    from scipy.linalg.lapack import _compute_lwork
    from scipy.optimize._lsq.common import (CL_scaling_vector, build_quadratic_1d, check_termination,
                                            make_strictly_feasible, minimize_quadratic_1d, right_multiplied_operator,
                                            solve_lsq_trust_region, solve_trust_region_2d, update_tr_radius)
    from scipy.optimize._lsq.trf import select_step
    from scipy.sparse.linalg._isolve.lsqr import _sym_ortho
    _HELPERS = True
except ImportError:  # pragma: no cover - depends on the installed scipy
    _HELPERS = False


def _verified_scipy(version: str) -> bool:
    """Whether ``version`` is a scipy these functions were written against and tested on, bit
    for bit, with ``least_squares`` (1.17): the private helpers above may change their arguments
    or arithmetic in any release without notice, so another version gets ``least_squares``."""
    try:
        return tuple(int(p) for p in version.split(".")[:2]) == (1, 17)
    except ValueError:  # not a release number
        return False


_HELPERS = _HELPERS and _verified_scipy(scipy.__version__)

#: scipy's relative step of the 2-point difference for float64 (``_numdiff._eps_for_method``)
_RSTEP = np.finfo(np.float64).eps ** 0.5


def forward_difference(points: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, f0: np.ndarray,
                       lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """scipy's ``approx_derivative(fun, x0, method="2-point", f0=f0, bounds=(lb, ub))`` (m, n),
    with ``points(X)`` the residuals (n, m) at the n shifted points (rows of X, the points scipy's
    ``workers`` map is given): the same steps (sign, bounds: ``_adjust_scheme_to_bounds``,
    one-sided, one step), differences and layout (the transpose of an (n, m) array, which decides
    the BLAS call of ``J.T @ f`` downstream). The steps of the few parameters are worked out in
    Python floats: the same IEEE operations as scipy's element-wise arrays, without their
    per-call overhead (~30 small numpy calls per Jacobian)."""
    h = []
    for x, lo, hi in zip(x0.tolist(), lb.tolist(), ub.tolist()):
        step = _RSTEP * (1.0 if x >= 0 else -1.0) * max(1.0, abs(x))
        if lo != -np.inf or hi != np.inf:   # scipy adjusts every step once any parameter is bounded;
            lower, upper = x - lo, hi - x   # an unbounded one is left as it is by the same rules
            fitting = abs(step) <= max(lower, upper)
            if fitting and not lo <= x + step <= hi:
                step = -step
            elif not fitting:
                step = upper if upper >= lower else -lower
        h.append(step)
    n = x0.size
    shifted = x0 + np.array(h)
    X = np.tile(x0, (n, 1))
    X.flat[::n + 1] = shifted
    return ((points(X) - f0) / (shifted - x0)[:, None]).T


def _scaling_vector(x: np.ndarray, g: np.ndarray, lb: list[float], ub: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """scipy's ``CL_scaling_vector(x, g, lb, ub)`` (Coleman–Li: v and its derivative dv) for the
    few parameters in Python floats: v = x − lb where g > 0 and lb is finite, ub − x where g < 0 and
    ub is finite, else 1 (the same IEEE subtractions)."""
    v, dv = [], []
    for xi, gi, lo, hi in zip(x.tolist(), g.tolist(), lb, ub):
        if gi > 0 and isfinite(lo):
            v.append(xi - lo)
            dv.append(1.0)
        elif gi < 0 and isfinite(hi):
            v.append(hi - xi)
            dv.append(-1.0)
        else:
            v.append(1.0)
            dv.append(0.0)
    return np.array(v), np.array(dv)


def _strictly_feasible(x: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """scipy's ``make_strictly_feasible(x, lb, ub, rstep=0)``: a point on or beyond a bound moved
    to the next float inside it (the midpoint where the bounds are that tight); a copy."""
    if np.all((x > lb) & (x < ub)):
        return x.copy()
    out = []
    for xi, lo, hi in zip(x.tolist(), lb.tolist(), ub.tolist()):
        if xi >= hi:
            xi = nextafter(hi, lo)
        elif xi <= lo:
            xi = nextafter(lo, hi)
        if xi < lo or xi > hi:
            xi = 0.5 * (lo + hi)
        out.append(xi)
    return np.array(out)


@functools.cache
def _gesdd(m: int, n: int) -> tuple[Callable, int]:
    """The LAPACK routine and work size ``scipy.linalg.svd`` picks for an (m, n) float64 matrix
    (``lapack_driver="gesdd"``, ``full_matrices=False``)."""
    a = np.empty((m, n))
    gesdd, gesdd_lwork = get_lapack_funcs(("gesdd", "gesdd_lwork"), (a,), ilp64="preferred")
    return gesdd, _compute_lwork(gesdd_lwork, m, n, compute_uv=True, full_matrices=False)


def _svd(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``scipy.linalg.svd(a, full_matrices=False)`` for a finite float64 matrix: the same LAPACK
    call with the same work size, without the wrapper's per-call set-up."""
    if not np.isfinite(a).all():
        raise ValueError("array must not contain infs or NaNs")
    gesdd, lwork = _gesdd(*a.shape)
    u, s, v, info = gesdd(a, compute_uv=True, lwork=lwork, full_matrices=False, overwrite_a=False)
    if info != 0:
        raise LinAlgError("SVD did not converge" if info > 0 else f"illegal value in {-info}th argument of internal gesdd")
    return u, s, v


def _norm(x: np.ndarray) -> float:
    """``numpy.linalg.norm`` of a real vector (its own arithmetic: sqrt of the dot product)."""
    return np.sqrt(x.dot(x))


def trf_exact(fun: Callable[[np.ndarray], np.ndarray], points: Callable[[np.ndarray], np.ndarray],
              x0: np.ndarray, lb: np.ndarray, ub: np.ndarray, x_scale: np.ndarray, *, ftol: float = 1e-8,
              xtol: float = 1e-8, gtol: float = 1e-8, max_nfev: int | None = None) -> tuple[np.ndarray, float, int]:
    """``least_squares(fun, x0, bounds=(lb, ub), method="trf", x_scale=x_scale, ftol, xtol, gtol,
    max_nfev)`` (linear loss, exact trust-region solver, 2-point Jacobian through ``points``:
    :func:`forward_difference`) → (x, cost, nfev), scipy's bit for bit. ``lb`` < ``ub`` and
    ``x0`` within them (the caller's problem; not checked again here). Without scipy's helpers
    (:data:`_HELPERS`): ``least_squares`` itself, the same numbers more slowly."""
    if not _HELPERS:
        sol = optimize.least_squares(fun, x0, bounds=(lb, ub), method="trf", x_scale=x_scale, ftol=ftol, xtol=xtol,
                                     gtol=gtol, max_nfev=max_nfev)
        return sol.x, float(sol.cost), int(sol.nfev)
    x0 = np.atleast_1d(x0).astype(float)
    lb, ub = np.asarray(lb, dtype=float), np.asarray(ub, dtype=float)
    scale = np.asarray(x_scale, dtype=float)
    scale_inv = 1 / scale
    x0 = make_strictly_feasible(x0, lb, ub)
    lb_list, ub_list = lb.tolist(), ub.tolist()
    x = x0.copy()
    f = np.atleast_1d(fun(x.copy()))
    J = forward_difference(points, x, f, lb, ub)
    nfev = 1
    m, n = J.shape
    if max_nfev is None:
        max_nfev = x0.size * 100
    cost = 0.5 * np.dot(f, f)
    g = J.T.dot(f)
    Delta = _first_radius(x0, g, lb, ub, scale_inv)
    f_augmented = np.zeros(m + n)
    J_augmented = np.empty((m + n, n))
    alpha = 0.0  # the Levenberg–Marquardt parameter
    termination_status = None
    while True:
        g_norm, d, diag_h, g_h = _scaled(x, g, lb_list, ub_list, scale, scale_inv)
        if g_norm < gtol:
            termination_status = 1
        if termination_status is not None or nfev == max_nfev:
            break
        f_augmented[:m] = f
        J_augmented[:m] = J * d
        J_h = J_augmented[:m]
        J_augmented[m:] = np.diag(diag_h**0.5)
        U, s, V = _svd(J_augmented)
        V = V.T
        uf = U.T.dot(f_augmented)

        def propose(Delta, alpha):  # the exact solver's step and its Levenberg–Marquardt parameter
            return solve_lsq_trust_region(n, m, uf, s, V, Delta, initial_alpha=alpha)[:2]

        x_new, f_new, cost_new, actual_reduction, Delta, alpha, nfev, termination_status = _reduce(
            propose, fun, x, cost, J_h, diag_h, g_h, d, Delta, alpha, max(0.995, 1 - g_norm), lb, ub, nfev,
            max_nfev, ftol, xtol)
        if actual_reduction > 0:
            x, f, cost = x_new, f_new, cost_new
            J = forward_difference(points, x, f, lb, ub)
            g = J.T.dot(f)
    return x, float(cost), nfev


def _first_radius(x0: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, scale_inv: np.ndarray) -> float:
    """scipy's first trust-region radius: ‖x0 / (scale · √v)‖, v the Coleman–Li vector at x0
    (``CL_scaling_vector``), or 1 where that is 0."""
    v, dv = CL_scaling_vector(x0, g, lb, ub)
    v[dv != 0] *= scale_inv[dv != 0]
    Delta = _norm(x0 * scale_inv / v**0.5)
    return 1.0 if Delta == 0 else Delta


def _scaled(x: np.ndarray, g: np.ndarray, lb: list[float], ub: list[float], scale: np.ndarray,
            scale_inv: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """An iteration's scaling as ``trf_bounds`` makes it: the first-order optimality ‖g v‖∞ (the
    gtol test) and d, diag_h, g_h of the scaled problem."""
    v, dv = _scaling_vector(x, g, lb, ub)
    g_norm = np.abs(g * v).max(initial=0)
    v[dv != 0] *= scale_inv[dv != 0]
    d = v**0.5 * scale
    return g_norm, d, g * dv * scale, d * g


def _reduce(propose: Callable[[float, float], tuple[np.ndarray, float]], fun: Callable[[np.ndarray], np.ndarray],
            x: np.ndarray, cost: float, J_h, diag_h: np.ndarray, g_h: np.ndarray, d: np.ndarray, Delta: float,
            alpha: float, theta: float, lb: np.ndarray, ub: np.ndarray, nfev: int, max_nfev: int, ftol: float,
            xtol: float) -> tuple:
    """The inner loop of an iteration of scipy's ``trf_bounds``: trust-region steps, each proposed
    by ``propose(Delta, alpha)`` → (p_h, alpha) (the exact solver's or the 2-D subspace's), until
    one lowers the cost, the termination test fires or the evaluations run out. Returns
    (x_new, f_new, cost_new, actual_reduction, Delta, alpha, nfev, termination_status)."""
    x_new = f_new = cost_new = None
    termination_status = None
    actual_reduction = -1
    while actual_reduction <= 0 and nfev < max_nfev:
        p_h, alpha = propose(Delta, alpha)
        p = d * p_h
        step, step_h, predicted_reduction = select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta)
        x_new = _strictly_feasible(x + step, lb, ub)
        f_new = np.atleast_1d(fun(x_new.copy()))
        nfev += 1
        step_h_norm = _norm(step_h)
        if not np.all(np.isfinite(f_new)):
            Delta = 0.25 * step_h_norm
            continue
        cost_new = 0.5 * np.dot(f_new, f_new)
        actual_reduction = cost - cost_new
        Delta_new, ratio = update_tr_radius(Delta, actual_reduction, predicted_reduction, step_h_norm,
                                            step_h_norm > 0.95 * Delta)
        step_norm = _norm(step)
        termination_status = check_termination(actual_reduction, cost, step_norm, _norm(x), ratio, ftol, xtol)
        if termination_status is not None:
            break
        alpha *= Delta / Delta_new
        Delta = Delta_new
    return x_new, f_new, cost_new, actual_reduction, Delta, alpha, nfev, termination_status


def _lsmr(matvec: Callable[[np.ndarray], np.ndarray], rmatvec: Callable[[np.ndarray], np.ndarray], n: int,
          b: np.ndarray, maxiter: int, atol: float = 1e-6, btol: float = 1e-6, conlim: float = 1e8) -> np.ndarray:
    """``scipy.sparse.linalg.lsmr(A, b)[0]`` (damp 0, no x0) for the operator A given by its
    products ``matvec`` and ``rmatvec`` (n columns): scipy's iteration line by line, without the
    ``LinearOperator`` layers around each product (the drive's fit makes ~4 000 of them)."""
    u = b
    normb = _norm(b)
    x = np.zeros(n)
    beta = normb.copy()
    if beta > 0:
        u = (1 / beta) * u
        v = rmatvec(u)
        alpha = _norm(v)
    else:
        v = np.zeros(n)
        alpha = 0
    if alpha > 0:
        v = (1 / alpha) * v
    itn = 0
    zetabar = alpha * beta
    alphabar = alpha
    rho = 1
    rhobar = 1
    cbar = 1
    sbar = 0
    h = v.copy()
    hbar = np.zeros(n)
    betadd = beta
    betad = 0
    rhodold = 1
    tautildeold = 0
    thetatilde = 0
    zeta = 0
    d = 0
    normA2 = alpha * alpha
    maxrbar = 0
    minrbar = 1e+100
    normA = sqrt(normA2)
    condA = 1
    normx = 0
    istop = 0
    ctol = 0
    if conlim > 0:
        ctol = 1 / conlim
    normr = beta
    normar = alpha * beta
    if normar == 0:
        return x
    if normb == 0:
        x[()] = 0
        return x
    while itn < maxiter:
        itn = itn + 1
        u *= -alpha
        u += matvec(v)
        beta = _norm(u)
        if beta > 0:
            u *= (1 / beta)
            v *= -beta
            v += rmatvec(u)
            alpha = _norm(v)
            if alpha > 0:
                v *= (1 / alpha)
        chat, shat, alphahat = _sym_ortho(alphabar, 0.0)
        rhoold = rho
        c, s, rho = _sym_ortho(alphahat, beta)
        thetanew = s*alpha
        alphabar = c*alpha
        rhobarold = rhobar
        zetaold = zeta
        thetabar = sbar * rho
        rhotemp = cbar * rho
        cbar, sbar, rhobar = _sym_ortho(cbar * rho, thetanew)
        zeta = cbar * zetabar
        zetabar = - sbar * zetabar
        hbar *= - (thetabar * rho / (rhoold * rhobarold))
        hbar += h
        x += (zeta / (rho * rhobar)) * hbar
        h *= - (thetanew / rho)
        h += v
        betaacute = chat * betadd
        betacheck = -shat * betadd
        betahat = c * betaacute
        betadd = -s * betaacute
        thetatildeold = thetatilde
        ctildeold, stildeold, rhotildeold = _sym_ortho(rhodold, thetabar)
        thetatilde = stildeold * rhobar
        rhodold = ctildeold * rhobar
        betad = - stildeold * betad + ctildeold * betahat
        tautildeold = (zetaold - thetatildeold * tautildeold) / rhotildeold
        taud = (zeta - thetatilde * tautildeold) / rhodold
        d = d + betacheck * betacheck
        normr = sqrt(d + (betad - taud)**2 + betadd * betadd)
        normA2 = normA2 + beta * beta
        normA = sqrt(normA2)
        normA2 = normA2 + alpha * alpha
        maxrbar = max(maxrbar, rhobarold)
        if itn > 1:
            minrbar = min(minrbar, rhobarold)
        condA = max(maxrbar, rhotemp) / min(minrbar, rhotemp)
        normar = abs(zetabar)
        normx = _norm(x)
        test1 = normr / normb
        if (normA * normr) != 0:
            test2 = normar / (normA * normr)
        else:
            test2 = np.inf
        test3 = 1 / condA
        t1 = test1 / (1 + normA * normx / normb)
        rtol = btol + atol * normA * normx / normb
        if itn >= maxiter:
            istop = 7
        if 1 + test3 <= 1:
            istop = 6
        if 1 + test2 <= 1:
            istop = 5
        if 1 + t1 <= 1:
            istop = 4
        if test3 <= ctol:
            istop = 3
        if test2 <= atol:
            istop = 2
        if test1 <= rtol:
            istop = 1
        if istop > 0:
            break
    return x


def trf_lsmr(fun: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], np.ndarray], x0: np.ndarray,
             lb: np.ndarray, ub: np.ndarray, *, ftol: float = 1e-8, xtol: float = 1e-8, gtol: float = 1e-8,
             max_nfev: int | None = None) -> tuple[np.ndarray, float, int]:
    """``least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", tr_solver="lsmr", ftol,
    xtol, gtol, max_nfev)`` (linear loss, x_scale 1, a dense Jacobian from ``jac``) → (x, cost,
    nfev), scipy's bit for bit: ``trf_bounds``' lsmr branch with its regularisation, the 2-D
    subspace step and scipy's helpers on scipy's own operator J·diag(d); only the inner ``lsmr``
    solve runs through :func:`_lsmr` with the operator's products written out (the same
    ``dot`` calls on the same arrays as scipy's ``LinearOperator`` chain makes). Without scipy's
    helpers (:data:`_HELPERS`): ``least_squares`` itself."""
    if not _HELPERS:
        sol = optimize.least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", tr_solver="lsmr", ftol=ftol,
                                     xtol=xtol, gtol=gtol, max_nfev=max_nfev)
        return sol.x, float(sol.cost), int(sol.nfev)
    x0 = np.atleast_1d(x0).astype(float)
    lb, ub = np.asarray(lb, dtype=float), np.asarray(ub, dtype=float)
    if lb.ndim == 0:
        lb = np.resize(lb, x0.shape[0])
    if ub.ndim == 0:
        ub = np.resize(ub, x0.shape[0])
    scale = np.resize(np.asarray(1.0), x0.shape)
    scale_inv = 1 / scale
    x0 = make_strictly_feasible(x0, lb, ub)
    lb_list, ub_list = lb.tolist(), ub.tolist()
    x = x0.copy()
    f = np.atleast_1d(fun(x.copy()))
    J = np.atleast_2d(jac(x.copy()))
    nfev = 1
    m, n = J.shape
    if max_nfev is None:
        max_nfev = x0.size * 100
    cost = 0.5 * np.dot(f, f)
    g = J.T.dot(f)
    Delta = _first_radius(x0, g, lb, ub, scale_inv)
    f_augmented = np.zeros(m + n)
    reg_term = 0.0
    alpha = 0.0
    termination_status = None
    while True:
        g_norm, d, diag_h, g_h = _scaled(x, g, lb_list, ub_list, scale, scale_inv)
        if g_norm < gtol:
            termination_status = 1
        if termination_status is not None or nfev == max_nfev:
            break
        f_augmented[:m] = f
        J_h = right_multiplied_operator(J, d)
        a, b = build_quadratic_1d(J_h, g_h, -g_h, diag=diag_h)
        to_tr = Delta / _norm(g_h)
        ag_value = minimize_quadratic_1d(a, b, 0, to_tr)[1]
        reg_term = -ag_value / Delta**2
        diag = (diag_h + reg_term)**0.5
        JT = J.T

        def matvec(z, J=J, d=d, diag=diag):       # [J·diag(d); diag(diag)] z
            return np.concatenate((J.dot((z * d).reshape(-1, 1)).reshape(m), diag * z))

        def rmatvec(y, JT=JT, d=d, diag=diag):    # its transpose
            return d * JT.dot(y[:m].reshape(-1, 1)).reshape(n) + diag * y[m:]

        gn_h = _lsmr(matvec, rmatvec, n, f_augmented, maxiter=min(m + n, n))
        S = np.vstack((g_h, gn_h)).T
        S, _ = qr(S, mode="economic")
        JS = J_h.dot(S)
        B_S = np.dot(JS.T, JS) + np.dot(S.T * diag_h, S)
        g_S = S.T.dot(g_h)
        def propose(Delta, alpha):  # the 2-D subspace's step (alpha unused, carried as scipy does)
            return S.dot(solve_trust_region_2d(B_S, g_S, Delta)[0]), alpha

        x_new, f_new, cost_new, actual_reduction, Delta, alpha, nfev, termination_status = _reduce(
            propose, fun, x, cost, J_h, diag_h, g_h, d, Delta, alpha, max(0.995, 1 - g_norm), lb, ub, nfev,
            max_nfev, ftol, xtol)
        if actual_reduction > 0:
            x, f, cost = x_new, f_new, cost_new
            J = np.atleast_2d(jac(x.copy()))
            g = J.T.dot(f)
    return x, float(cost), nfev
