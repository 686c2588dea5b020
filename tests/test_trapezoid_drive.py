"""The simulation's drive: synergies fitted together with their trapezoids (issue 21 item 4,
synergies/trapezoids.py ``fit_trapezoid_drive``; docs/synergies.md *Trapezoids*)."""

from __future__ import annotations

import numpy as np
import pytest

from sitstand_cli.synergies import trapezoids as tz
from sitstand_cli.synergies.analysis import drive_synergies, fit_trapezoids, trapezoid

T_S = np.linspace(0.0, 2.0, 200)


def _planted(rng: np.random.Generator, bins: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """13 muscles, 3 synergies with known trapezoid activations (their bin means, or point values)."""
    p = np.array([[0.00, 0.00, 0.70, 0.95], [0.55, 0.80, 0.95, 1.05], [1.10, 1.30, 1.40, 1.75]])
    W = rng.uniform(0.0, 1.0, (13, 3)) * (rng.uniform(size=(13, 3)) < 0.7)
    W /= np.linalg.norm(W, axis=0)
    S = tz._bin_means(T_S, *p.T)[0] if bins else trapezoid(T_S, *p.T, 1.0)
    return W, p, S


def test_bin_means_integrate_the_trapezoid_and_their_derivatives_match_differences() -> None:
    a, b, c, d = np.array([0.3, 0.5]), np.array([0.62, 0.5]), np.array([1.1, 1.4]), np.array([1.5, 1.83])
    S, dS = tz._bin_means(T_S, a, b, c, d)
    width = np.diff(tz._bin_edges(T_S))
    # exact integral: the bins' means times their widths add up to the area (b−a)/2 + (c−b) + (d−c)/2
    np.testing.assert_allclose((S * width).sum(axis=1), 0.5 * (b - a) + (c - b) + 0.5 * (d - c), rtol=1e-12)
    # away from a ramp's ends, the mean over a bin of a linear piece is the value at the bin's centre
    centre = 0.5 * (tz._bin_edges(T_S)[1:] + tz._bin_edges(T_S)[:-1])
    inside = (centre > 0.7) & (centre < 1.05)
    np.testing.assert_allclose(S[0, inside], 1.0, rtol=1e-12)
    eps = 1e-7
    for k, name in enumerate("abcd"):  # central differences, each breakpoint moved within its order
        lo = [v.copy() for v in (a, b, c, d)]
        hi = [v.copy() for v in (a, b, c, d)]
        lo[k][0] -= eps
        hi[k][0] += eps
        num = (tz._bin_means(T_S, *hi)[0][0] - tz._bin_means(T_S, *lo)[0][0]) / (2 * eps)
        np.testing.assert_allclose(dS[k, 0], num, atol=1e-5, err_msg=name)
    # the zero-length rise of the second trapezoid: continuous, the derivative is the limit ±1/2 per unit time
    assert np.all(np.isfinite(dS))


def test_drive_fit_recovers_planted_synergies_and_trapezoids() -> None:
    rng = np.random.default_rng(3)
    W, p, S = _planted(rng, bins=True)
    heights = np.array([0.4, 0.3, 0.7])
    M = W @ (heights[:, None] * S)
    start = fit_trapezoids(heights[:, None] * trapezoid(T_S, *p.T, 1.0) + 0.0, T_S)  # row by row on point values
    res = tz.fit_trapezoid_drive(M, start, T_S)
    got = np.column_stack([res.trapezoids.onset, res.trapezoids.plateau_start, res.trapezoids.plateau_end,
                           res.trapezoids.offset])
    np.testing.assert_allclose(got, p, atol=1e-6)
    np.testing.assert_allclose(res.trapezoids.height, heights, rtol=1e-6)
    np.testing.assert_allclose(res.W_s, W, atol=1e-6)
    assert res.sse < 1e-12 * (M ** 2).sum()


def test_a_second_burst_is_taken_up_by_the_other_synergies_weights() -> None:
    """The cause of the 25 kg child's lumbar error: a C row with a second, smaller burst, which its
    trapezoid alone drops. Fitted together, the weights of the synergy active at that time take it
    up and the drive's error falls (here by 39 %)."""
    rng = np.random.default_rng(5)
    W, p, S = _planted(rng, bins=False)
    C = 0.5 * S
    C[2] += 0.12 * trapezoid(T_S, 0.35, 0.45, 0.75, 0.85, 1.0)  # synergy 3's early small burst
    M = W @ C
    rows = fit_trapezoids(C, T_S)
    sse_rows = ((M - W @ rows.evaluate(T_S)) ** 2).sum()
    res = tz.fit_trapezoid_drive(M, rows, T_S)
    sse_joint = ((M - res.W_s @ res.trapezoids.evaluate(T_S)) ** 2).sum()
    assert sse_joint < 0.8 * sse_rows, (sse_joint, sse_rows)  # measured 0.61
    assert np.all(res.W_s >= 0) and np.all(np.diff(np.column_stack(
        [res.trapezoids.onset, res.trapezoids.plateau_start, res.trapezoids.plateau_end, res.trapezoids.offset]), axis=1) >= 0)


def test_drive_is_continuous_in_the_data() -> None:
    """Inputs perturbed by 1e-12 (relative) move the drive's trapezoids and weights by < 5e-5
    (measured 5e-9 at the stopping tolerance ftol 1e-8, 6e-6 at 1e-10; up to 9e-6 at either over
    8 seeds of this planted set: where the optimiser stops in the flat valley; the row-by-row
    point-sampled fit moved by 0.012 for a 1e-15 change of C, docs/synergies.md)."""
    rng = np.random.default_rng(11)
    W, p, S = _planted(rng, bins=False)
    C = 0.5 * S
    C[2] += 0.12 * trapezoid(T_S, 0.35, 0.45, 0.75, 0.85, 1.0)
    M = W @ C + 0.01 * rng.uniform(size=(13, T_S.size))
    s = rng.uniform(0.1, 1.0, 13)
    one = drive_synergies(M, 3, s, time=T_S)
    two = drive_synergies(M * (1 + 1e-12 * rng.standard_normal(M.shape)), 3, s, time=T_S)
    t1, t2 = one.trapezoids.table().to_numpy(), two.trapezoids.table().to_numpy()
    np.testing.assert_allclose(t1, t2, atol=5e-5)
    np.testing.assert_allclose(one.W, two.W, atol=5e-5)
    # and the drive's summary: W′ C with C the weights' best non-negative coefficients fits at least as
    # well as W′ with the trapezoids
    assert one.r2_weighted >= one.trapezoid_r2_weighted - 1e-12
    assert one.trapezoid_r2_weighted == pytest.approx(
        1 - ((s[:, None] * (M - one.W @ one.trapezoids.evaluate(T_S))) ** 2).sum()
        / ((s[:, None] * (M - M.mean(axis=1, keepdims=True))) ** 2).sum(), rel=1e-12)


def test_drive_count_adds_synergies_until_the_trapezoid_drive_meets_the_threshold() -> None:
    """The drive's N (analysis._drive_count): the rule's N when its trapezoid drive is above the
    threshold, one more when only that one is, and the search stops once a synergy more does not help."""
    from sitstand_cli.synergies import analysis as an

    rng = np.random.default_rng(2)
    W, p, S = _planted(rng, bins=False)
    C = 0.5 * S
    C[2] += 0.12 * trapezoid(T_S, 0.35, 0.45, 0.75, 0.85, 1.0)
    M = W @ C + 0.005 * rng.uniform(size=(13, T_S.size))
    s = np.ones(13)
    opt = {"time": T_S, "restarts": 1}
    fits = {k: an._trapezoid_fit(drive_synergies(M, k, s, **opt), M, T_S, "r2") for k in (2, 3, 4)}
    assert fits[3] > fits[2]
    low, mid = fits[2] - 1e-3, 0.5 * (fits[2] + fits[3])
    assert an._drive_count(M, 2, 13, "r2", low, s, **opt).W.shape[1] == 2
    assert an._drive_count(M, 2, 13, "r2", mid, s, **opt).W.shape[1] == 3
    assert an._drive_count(M, 2, 2, "r2", mid, s, **opt).W.shape[1] == 2  # n_max bounds it
    # a threshold never met: up to n_max = 4 while each synergy more improves the trapezoid drive
    expect = 4 if fits[4] > fits[3] else 3
    assert an._drive_count(M, 2, 4, "r2", 1.0, s, **opt).W.shape[1] == expect


def test_scalar_trapezoid_is_bit_for_bit_the_broadcast_one() -> None:
    """The row-by-row fit's scalar path (``_trapezoid_one``, issue 25) has trapezoid()'s arithmetic
    exactly, ramps of any length (zero: a step), breakpoints on and between samples, outside the grid."""
    rng = np.random.default_rng(7)
    cases = [np.sort(rng.uniform(-0.2, 2.2, 4)) for _ in range(200)]
    cases += [np.array([0.5, 0.5, 1.0, 1.0]), np.array([0.0, 0.0, 0.0, 0.0]), np.array([T_S[3], T_S[3], T_S[9], T_S[20]]),
              np.array([0.3, 0.7, 0.7, 0.7]), np.array([2.0, 2.0, 2.0, 2.0])]
    for a, b, c, d in cases:
        h = rng.uniform(0.0, 3.0)
        np.testing.assert_array_equal(tz._trapezoid_one(T_S, a, b, c, d, h), trapezoid(T_S, a, b, c, d, h))


def _reference_jacobian(S: np.ndarray, Ws: np.ndarray, dSq: np.ndarray) -> np.ndarray:
    """The drive's Jacobian muscle by muscle (the loop before issue 25): what the batched one must equal."""
    (m, n), T = Ws.shape, S.shape[1]
    J = np.zeros((m, T, n, 4))
    for i in range(m):
        P = np.flatnonzero(Ws[i] > 0)
        if P.size == 0:
            continue
        V = (Ws[i, P][:, None, None] * dSq[P]).reshape(P.size * 4, T)
        A = S[P]
        V = V - np.linalg.lstsq(A.T, V.T, rcond=None)[0].T @ A
        J[i][:, P, :] = -V.reshape(P.size, 4, T).transpose(2, 0, 1)
    return J.reshape(m * T, n * 4)


def test_batched_jacobian_and_split_bin_means_are_bit_identical_to_the_plain_ones() -> None:
    """The speed-ups of issue 25 change no bit: the drive fit stops in a flat valley, where a
    rounding-level change of its arithmetic moves the breakpoints (docs/synergies.md)."""
    rng = np.random.default_rng(7)
    p = np.sort(rng.uniform(0.0, 2.0, (5, 4)), axis=1)
    p[1, 1] = p[1, 0]                                     # a zero-length rise
    S, dS = tz._bin_means(T_S, *p.T)
    assert np.array_equal(tz._bin_means(T_S, *p.T, derivatives=False)[0], S)
    assert tz._bin_means(T_S, *p.T, means=False)[0] is None
    assert np.array_equal(tz._bin_means(T_S, *p.T, means=False)[1], dS)
    pieces = tz._ramp_pieces(tz._bin_edges(T_S), *p.T)     # the residual's, reused by the Jacobian
    assert np.array_equal(tz._bin_means(T_S, *p.T, derivatives=False, pieces=pieces)[0], S)
    assert np.array_equal(tz._bin_means(T_S, *p.T, means=False, pieces=pieces)[1], dS)
    dq = tz._breakpoints(rng.uniform(size=(5, 4)), 0.0, 2.0)[4]
    dSq = np.einsum("pjt,pjk->jkt", dS, dq)
    Ws = rng.uniform(0.0, 1.0, (13, 5)) * (rng.uniform(size=(13, 5)) < 0.6)   # 0..5 active per muscle
    Ws[0] = 0.0
    Ws[1] = 1.0
    J = tz._projected_jacobian(S, Ws, dSq)
    assert J.shape == (13 * 200, 20) and J.flags.c_contiguous
    assert np.array_equal(J, _reference_jacobian(S, Ws, dSq))
    assert not J[:200].any()                              # a muscle with no active synergy: no derivative
    # and the projection is one: each muscle's derivative is orthogonal to its active rows of S
    for i in (1, 5):
        P = np.flatnonzero(Ws[i] > 0)
        Ji = J[i * 200:(i + 1) * 200].reshape(200, 5, 4)[:, P].reshape(200, -1)
        np.testing.assert_allclose(S[P] @ Ji, 0.0, atol=1e-12 * np.abs(Ji).max())


def test_drive_fit_is_bit_for_bit_scipys_least_squares(monkeypatch) -> None:
    """The drive's breakpoints are found by scipy's TRF/lsmr through ``_trf.trf_lsmr`` (issue 25:
    without the LinearOperator layers of each of lsmr's products): on noisy planted data with a
    second burst (many iterations, bounds active), the whole fit against the one made by
    ``least_squares`` itself is the same to the bit."""
    from scipy import optimize

    rng = np.random.default_rng(8)
    W, p, S = _planted(rng, bins=True)
    burst = np.exp(-0.5 * ((T_S - 0.3) / 0.08) ** 2)
    M = W @ (np.array([0.4, 0.3, 0.7])[:, None] * S) + 0.05 * np.outer(rng.uniform(size=13), burst)
    M = np.abs(M + 0.002 * rng.standard_normal(M.shape))
    start = fit_trapezoids(trapezoid(T_S, *(np.clip(p + 0.12, 0.0, 2.0)).T, 0.5), T_S)   # 0.12 s late
    ours = tz.fit_trapezoid_drive(M, start, T_S)

    def scipys(fun, jac, x0, lb, ub, **tol):
        sol = optimize.least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", tr_solver="lsmr", **tol)
        return sol.x, sol.cost, sol.nfev

    monkeypatch.setattr(tz, "trf_lsmr", scipys)
    ref = tz.fit_trapezoid_drive(M, start, T_S)
    assert ours.nfev == ref.nfev and ours.nfev > 20 and ours.sse == ref.sse
    np.testing.assert_array_equal(ours.W_s, ref.W_s)
    np.testing.assert_array_equal(ours.C, ref.C)
    for name in ("onset", "plateau_start", "plateau_end", "offset", "height", "rms", "r2"):
        np.testing.assert_array_equal(getattr(ours.trapezoids, name), getattr(ref.trapezoids, name), err_msg=name)


@pytest.mark.parametrize("seed", range(4))
def test_trf_lsmr_is_bit_for_bit_scipys_trf_lsmr(seed: int) -> None:
    """``_trf.trf_lsmr`` against ``least_squares(method="trf", tr_solver="lsmr")`` with an analytic
    Jacobian on a bounded exponential-sum fit (bounds active at the optimum): the same x, cost and
    evaluations, to the bit."""
    from scipy import optimize

    from sitstand_cli.synergies._trf import trf_lsmr

    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 3.0, 90)
    y = 2.0 * np.exp(-1.3 * t) + 0.5 * np.exp(-0.2 * t) + 0.02 * rng.standard_normal(t.size)

    def fun(x):
        return x[0] * np.exp(-x[1] * t) + x[2] * np.exp(-x[3] * t) - y

    def jac(x):
        e1, e2 = np.exp(-x[1] * t), np.exp(-x[3] * t)
        return np.column_stack([e1, -x[0] * t * e1, e2, -x[2] * t * e2])

    lb, ub = np.array([0.0, 0.0, 0.0, 0.5]), np.array([np.inf, 0.15, 3.0, 1.0])
    x0 = rng.uniform([0.1, 0.01, 0.1, 0.6], [3.0, 0.14, 2.0, 0.99])
    for tol in ({}, {"ftol": 1e-8, "xtol": 1e-10, "gtol": 1e-10}):
        ref = optimize.least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", tr_solver="lsmr", **tol)
        x, cost, nfev = trf_lsmr(fun, jac, x0, lb, ub, **tol)
        np.testing.assert_array_equal(x, ref.x)
        assert cost == ref.cost and nfev == ref.nfev
        assert np.count_nonzero(ref.active_mask) >= 1


def test_without_scipys_private_helpers_the_fits_are_least_squares_itself(monkeypatch) -> None:
    """A scipy that moved the TRF helpers ``_trf`` borrows: both fits call ``least_squares``
    itself (``_trf._HELPERS`` False) and give the same numbers."""
    from sitstand_cli.synergies import _trf

    rng = np.random.default_rng(4)
    W, p, S = _planted(rng, bins=True)
    M = np.abs(W @ (np.array([0.4, 0.3, 0.7])[:, None] * S) + 0.002 * rng.standard_normal((13, T_S.size)))
    C = np.linalg.lstsq(W, M, rcond=None)[0].clip(0.0)
    rows = fit_trapezoids(C, T_S)
    drive = tz.fit_trapezoid_drive(M, rows, T_S)
    monkeypatch.setattr(_trf, "_HELPERS", False)
    rows_ref = fit_trapezoids(C, T_S)
    drive_ref = tz.fit_trapezoid_drive(M, rows_ref, T_S)
    for name in ("onset", "plateau_start", "plateau_end", "offset", "height", "rms", "r2"):
        np.testing.assert_array_equal(getattr(rows, name), getattr(rows_ref, name), err_msg=name)
        np.testing.assert_array_equal(getattr(drive.trapezoids, name), getattr(drive_ref.trapezoids, name), err_msg=name)
    np.testing.assert_array_equal(drive.W_s, drive_ref.W_s)
    assert drive.nfev == drive_ref.nfev


def test_trf_helpers_in_floats_equal_scipys() -> None:
    """``_trf``'s Coleman–Li scaling and strict-feasibility shift (Python floats for the few
    parameters) against scipy's ``CL_scaling_vector`` and ``make_strictly_feasible(rstep=0)`` on
    points inside, on and beyond finite and infinite bounds, gradients of each sign and 0."""
    from scipy.optimize._lsq.common import CL_scaling_vector, make_strictly_feasible

    from sitstand_cli.synergies import _trf

    lb = np.array([0.0, 0.0, -np.inf, -1.0, 0.0, 2.0, -np.inf])
    ub = np.array([1.0, np.inf, 5.0, 1.0, 1.0, 2.0 + 1e-15, np.inf])
    for x in (np.array([0.5, 3.0, -2.0, 0.0, 1e-300, 2.0, 7.0]),          # inside (a tiny one), on a tight pair
              np.array([0.0, 0.0, 5.0, -1.0, 1.0, 2.0 + 1e-15, 0.0]),     # on bounds
              np.array([-0.1, -1.0, 6.0, 1.5, 2.0, 3.0, 0.0])):           # beyond them
        np.testing.assert_array_equal(_trf._strictly_feasible(x, lb, ub), make_strictly_feasible(x, lb, ub, rstep=0))
        for g in (np.array([1.0, -1.0, 1.0, -1.0, 0.0, 1.0, -1.0]), np.array([-2.0, 3.0, -1.0, 1.0, -0.0, -1.0, 1.0])):
            ours, ref = _trf._scaling_vector(x, g, lb.tolist(), ub.tolist()), CL_scaling_vector(x, g, lb, ub)
            np.testing.assert_array_equal(ours[0], ref[0])
            np.testing.assert_array_equal(ours[1], ref[1])


def test_the_trf_helpers_are_used_only_on_the_scipy_they_were_verified_on():
    """scipy's private TRF helpers may change in any release: only 1.17 uses them."""
    from sitstand_cli.synergies import _trf

    assert [_trf._verified_scipy(v) for v in ("1.17.0", "1.17.1", "1.16.3", "1.18.0", "1.18.0rc1", "2.0.0", "x.y")] \
        == [True, True, False, False, False, False, False]
