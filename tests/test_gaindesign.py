"""Gain design for the delayed posture controller (issue 12): the rightmost root of the delayed
loop by the Chebyshev discretisation against an analytic root, against the exact sampled 1 ms
loop the simulator integrates and against the decay of a time-domain nudge; the design itself;
and the default chain on the sample subject (stands up by design)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from sitstand_cli.simulate import gaindesign as gd
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import table1
from sitstand_cli.simulate import inverse_dynamics_feedforward, simulate

STAND = np.array([math.pi / 2, 0.0, 0.0, 0.0])
NEAR_STAND = np.array([1.45, 0.25, -0.35, 0.05])  # a posture late in the rise


@pytest.fixture(scope="module")
def body():
    seg, mp = table1(), mu.load_muscle_params()
    act = np.full(13, 0.05)
    return seg, mp, act


def _loop(lin, Kq, Kdq):
    K = gd.feedback_matrix(Kq, Kdq)
    Ad = np.zeros(lin.A.shape)
    Ad[..., 4:, :] = lin.Bu[..., 4:, :] @ K
    return K, Ad


def test_scalar_delay_equation_analytic_roots() -> None:
    # x' = -a x(t - λ): with a λ = π/2 the rightmost roots are ±iπ/(2λ) exactly (marginal)
    lam = 0.1
    a = math.pi / (2 * lam)
    r = gd.chebyshev_roots(np.zeros((1, 1)), np.full((1, 1), -a), lam, 16)
    top = r[np.argmax(r.real)]
    assert abs(top.real) < 1e-8 and abs(abs(top.imag) - math.pi / (2 * lam)) < 1e-6 * math.pi / (2 * lam)
    # a λ = 0.2 < 1/e: a real root s with s = -a e^{-s λ}
    a = 2.0
    s = gd.spectral_abscissa(np.zeros((1, 1)), np.full((1, 1), -a), lam, 16)
    assert abs(s + a * math.exp(-s * lam)) < 1e-9 * a
    # the delay-line form gives the same rightmost roots as the full discretisation
    d = gd.delay_line_roots(np.zeros((1, 1)), np.ones((1, 1)), np.full((1, 1), -a), lam, 16).real.max()
    assert d == pytest.approx(s, rel=1e-9)


def test_delay_line_equals_full_discretisation(body) -> None:
    seg, mp, act = body
    lin = gd.linearise(np.stack([STAND, NEAR_STAND]), np.zeros((2, 4)), act, seg, mp, 10.0)
    K, Ad = _loop(lin, np.diag([400.0, 300.0, 150.0, 150.0]), np.diag([40.0, 30.0, 20.0, 15.0]))
    full = gd.spectral_abscissa(lin.A, Ad, 0.1, 12)
    line = gd.delay_line_roots(lin.A, lin.Bu, K, 0.1, 12).real.max(axis=-1)
    np.testing.assert_allclose(line, full, rtol=1e-9)
    # converged in the nodes: 6 nodes (the optimiser's) within 1e-3 s^-1 of 24
    fine = gd.delay_line_roots(lin.A, lin.Bu, K, 0.1, 24).real.max(axis=-1)
    coarse = gd.delay_line_roots(lin.A, lin.Bu, K, 0.1, 6).real.max(axis=-1)
    assert np.max(np.abs(coarse - fine)) < 1e-3


@pytest.mark.parametrize("gains", [([400.0, 300.0, 150.0, 150.0], [40.0, 30.0, 20.0, 15.0]),   # stable
                                   ([250.0, 350.0, 80.0, 400.0], [30.0, 40.0, 40.0, 40.0])])  # Table 1: unstable
def test_chebyshev_root_matches_the_sampled_1ms_loop(body, gains) -> None:
    """The simulator holds T_POS over each 1 ms step (zero-order hold, delay 100 steps): the
    exact growth rate of that discrete loop agrees with the continuous delayed root to 0.03 s^-1
    (the hold adds about dt/2 of delay)."""
    seg, mp, act = body
    lin = gd.linearise(NEAR_STAND, np.zeros(4), act, seg, mp, 10.0)
    K, Ad = _loop(lin, np.diag(gains[0]), np.diag(gains[1]))
    cheb = float(gd.spectral_abscissa(lin.A, Ad, 0.1, 16)[0])
    sampled = gd.sampled_abscissa(lin.A[0], lin.Bu[0], K, 1e-3, 100)
    assert abs(cheb - sampled) < 0.03, (cheb, sampled)


def test_linearisation_matches_the_model(body) -> None:
    seg, mp, act = body
    rng = np.random.default_rng(3)
    th, dth = NEAR_STAND, rng.normal(0, 0.3, 4)
    lin = gd.linearise(th, dth, act, seg, mp, 10.0)
    dx = rng.normal(0, 1e-5, 8)
    tau = rng.normal(0, 1.0, 4)

    def f(x, u):
        a, b = mu.force_affine(x[None, :4], x[None, 4:], mp)
        t = (a * act + b) @ mp.moment_arm_m.T - 10.0 * x[None, 4:] + u
        return sk.forward_dynamics(x[None, :4], x[None, 4:], t, seg)[0]

    x0 = np.concatenate([th, dth])
    zero = np.zeros(4)
    exact = f(x0 + dx, zero) - f(x0 - dx, zero)        # central: the second-order term cancels
    np.testing.assert_allclose((lin.A[0] @ (2 * dx))[4:], exact, rtol=1e-5, atol=1e-6 * np.abs(exact).max())
    np.testing.assert_allclose((lin.Bu[0] @ tau)[4:], f(x0, tau) - f(x0, zero), rtol=1e-9)


def test_gradient_of_the_soft_maximum(body) -> None:
    seg, mp, act = body
    lin = gd.linearise(np.stack([STAND, NEAR_STAND]), np.zeros((2, 4)), act, seg, mp, 10.0)
    rng = np.random.default_rng(0)
    Kq = np.diag([400.0, 300.0, 150.0, 150.0]) + rng.normal(0, 5, (4, 4))
    Kdq = np.diag([40.0, 30.0, 20.0, 15.0]) + rng.normal(0, 1, (4, 4))
    f, gq, gdq = gd._softmax_grad(lin, Kq, Kdq, "generalised", 0.1, 6, 30.0)
    h = 1e-4
    for (i, j) in ((0, 0), (1, 2), (3, 1)):
        E = np.zeros((4, 4))
        E[i, j] = h
        num_q = (gd._softmax_grad(lin, Kq + E, Kdq, "generalised", 0.1, 6, 30.0)[0]
                 - gd._softmax_grad(lin, Kq - E, Kdq, "generalised", 0.1, 6, 30.0)[0]) / (2 * h)
        num_d = (gd._softmax_grad(lin, Kq, Kdq + E, "generalised", 0.1, 6, 30.0)[0]
                 - gd._softmax_grad(lin, Kq, Kdq - E, "generalised", 0.1, 6, 30.0)[0]) / (2 * h)
        assert gq[i, j] == pytest.approx(num_q, rel=1e-4, abs=1e-9)
        assert gdq[i, j] == pytest.approx(num_d, rel=1e-4, abs=1e-9)


_LOW = np.tril(np.ones((4, 4)))


def _decoupled(a2, inertia, damping):
    """A linearisation whose generalised coordinates q = L θ are four independent delayed
    pendulums q̈_i = a_i² q_i − c_i q̇_i + g_i(t − λ) / I_i under the generalised-mode controller."""
    Li = np.linalg.inv(_LOW)
    A = np.zeros((1, 8, 8))
    A[0, :4, 4:] = np.eye(4)
    A[0, 4:, :4] = Li @ np.diag(a2) @ _LOW
    A[0, 4:, 4:] = Li @ np.diag(-np.asarray(damping)) @ _LOW
    Bu = np.zeros((1, 8, 4))
    Bu[0, 4:, :] = Li @ np.diag(1.0 / np.asarray(inertia)) @ np.linalg.inv(_LOW.T)
    return gd.Linearisation(A=A, Bu=Bu)


def _damped_triple_root(a2, c, lam):
    """ẍ = a² x − c ẋ − k_p x(t − λ) − k_d ẋ(t − λ): the gains giving a triple real root s
    (h = (s² + c s − a²) e^{sλ} + k_p + k_d s = h′ = h″ = 0), the leftmost rightmost root
    (multiplicity-induced dominancy, Boussaada et al. 2016)."""
    qa, qb, qc = lam ** 2, 4 * lam + c * lam ** 2, 2 + 2 * lam * c - lam ** 2 * a2
    s = (-qb + np.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)
    e, d = np.exp(s * lam), s * s + c * s - a2
    kd = -(2 * s + c + lam * d) * e
    return s, -d * e - kd * s, kd


def test_scalar_optimum_is_the_triple_root() -> None:
    s, kp, kd = gd.scalar_optimum(np.array([40.0, 4.0]), 0.1)
    s2, kp2, kd2 = _damped_triple_root(np.array([40.0, 4.0]), 0.0, 0.1)
    np.testing.assert_allclose(np.stack([s, kp, kd]), np.stack([s2, kp2, kd2]), rtol=1e-12)
    for i in range(2):  # the rightmost root at those gains is s itself, to the discretisation's accuracy
        r = gd.delay_line_roots(np.array([[0.0, 1.0], [[40.0, 4.0][i], 0.0]]), np.array([[0.0], [1.0]]),
                                np.array([[-kp[i], -kd[i]]]), 0.1, 16).real.max()
        assert r == pytest.approx(s[i], rel=1e-3)


def _params(d) -> np.ndarray:
    kq = np.diag(d.Kq)
    return np.log(np.concatenate([kq, np.diag(d.Kdq) / kq]))


def _smoothed_by_lyapunov(lin, p, level):
    """The smoothed spectral abscissa built independently: each posture's delay-line matrix,
    scipy's Lyapunov solver for the state's transient energy tr(Eᵀ P(s) E), Brent's root of
    Σ_p tr = level × P right of the rightmost root."""
    from scipy.linalg import solve_continuous_lyapunov
    from scipy.optimize import brentq

    Kq, Kdq = np.diag(np.exp(p[:4])), np.diag(np.exp(p[:4] + p[4:]))
    big, _ = gd._line_matrix(lin.A, lin.Bu, gd.feedback_matrix(Kq, Kdq), 0.1, 6)
    E = np.zeros((big.shape[-1], 8))
    E[:8] = np.eye(8)
    alpha = np.linalg.eigvals(big).real.max()

    def energy(s):
        return sum(np.trace(E.T @ solve_continuous_lyapunov(m - s * np.eye(m.shape[0]), -E @ E.T) @ E)
                   for m in big) - level * big.shape[0]

    return brentq(energy, alpha + 1e-9, alpha + 100.0, xtol=1e-14, rtol=1e-15), alpha


def test_smoothed_abscissa_against_lyapunov_solutions(body) -> None:
    """α̃ and its gradient: the eigenvector formula against scipy's Lyapunov solver (value, to
    1e-9 1/s) and against central differences of itself (gradient); α̃ lies right of α and
    approaches it as the level grows (Vanbiervliet et al. 2009)."""
    seg, mp, act = body
    lin = gd.linearise(np.stack([STAND, NEAR_STAND]), np.zeros((2, 4)), act, seg, mp, 10.0)
    p = np.log(np.array([400.0, 300.0, 150.0, 150.0, 0.1, 0.09, 0.12, 0.1]))
    gaps = []
    for level in (100.0, 1000.0, 10000.0):
        s, g, alpha = gd._smoothed_abscissa(lin, p, "generalised", 0.1, 6, level)
        ref, ref_alpha = _smoothed_by_lyapunov(lin, p, level)
        assert s == pytest.approx(ref, abs=1e-9) and alpha == pytest.approx(ref_alpha, abs=1e-9)
        gaps.append(s - alpha)
    assert 0.0 < gaps[2] < gaps[1] < gaps[0]
    s, g, _ = gd._smoothed_abscissa(lin, p, "generalised", 0.1, 6, 1000.0)
    h = 1e-6
    num = [(gd._smoothed_abscissa(lin, p + h * e, "generalised", 0.1, 6, 1000.0)[0]
            - gd._smoothed_abscissa(lin, p - h * e, "generalised", 0.1, 6, 1000.0)[0]) / (2 * h) for e in np.eye(8)]
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-7 * np.abs(g).max())


def test_design_on_decoupled_pendulums_is_the_smoothed_optimum() -> None:
    """Four independent damped delayed pendulums (the axis start ignores the damping): the
    design cannot beat the triple root of the most unstable axis (the minimax of the worst
    root, −4.756 1/s), stays within 1 1/s of it, and is a stationary point of the smoothed
    abscissa that is lower there than at the triple root's gains (which the final stage leaves:
    coalesced roots carry a large transient)."""
    a2, inertia, c = np.array([40.0, 25.0, 12.0, 5.0]), np.array([60.0, 20.0, 8.0, 3.0]), np.array([0.5, 1.0, 2.0, 3.0])
    s, kp, kd = _damped_triple_root(a2, c, 0.1)            # axis 0: s = -4.756 s^-1
    lin = _decoupled(a2, inertia, c)
    d = gd.design_from_linearisation(lin)
    assert s.max() - 2e-3 <= d.worst_root <= s.max() + 1.0, (d.worst_root, s.max())
    a_d, g_d, _ = gd._smoothed_abscissa(lin, _params(d), "generalised", 0.1, 6, gd.SMOOTH_LEVEL_S)
    free = _params(d)[4:] > np.log(gd.MIN_VELOCITY_TIME_S) + 1e-9
    assert np.abs(g_d[np.concatenate([np.ones(4, bool), free])]).max() < 1e-6
    triple = np.log(np.concatenate([kp * inertia, np.maximum(kd / kp, gd.MIN_VELOCITY_TIME_S)]))
    assert a_d < gd._smoothed_abscissa(lin, triple, "generalised", 0.1, 6, gd.SMOOTH_LEVEL_S)[0]


def test_design_is_reproducible_for_perturbed_inputs_and_threads(body) -> None:
    """Issue 21 item 3: the inputs perturbed by 1e-12 (relative) and 1 against 2 threads give
    gains within 1e-6 (relative) and the same worst root to 1e-6 1/s (a Table 1 body with the
    muscles at 4 postures of the rise; the minimax polish this replaces moved 1 % here)."""
    seg, mp, act = body
    postures = np.stack([STAND, NEAR_STAND, 0.5 * (STAND + NEAR_STAND), 0.25 * STAND + 0.75 * NEAR_STAND])
    rng = np.random.default_rng(5)
    runs = []
    for pert, threads in ((0.0, 1), (1e-12, 2), (-1e-12, 1)):
        f = lambda x: np.asarray(x, float) * (1.0 + pert * rng.uniform(0.5, 1.0, np.shape(x)))  # noqa: E731
        runs.append(gd.design_gains(f(postures), np.zeros((4, 4)), f(act), seg, mp, 10.0 * (1 + pert), threads=threads))
    ref = np.concatenate([np.diag(runs[0].Kq), np.diag(runs[0].Kdq)])
    for d in runs[1:]:
        np.testing.assert_allclose(np.concatenate([np.diag(d.Kq), np.diag(d.Kdq)]), ref, rtol=1e-6)
        assert d.worst_root == pytest.approx(runs[0].worst_root, abs=1e-6)
    assert runs[0].worst_root < -0.2


def test_designed_worst_root_equals_an_independent_recomputation(body) -> None:
    """The design's reported roots against the full (state on every node) discretisation with
    more nodes, built from the designed matrices by hand."""
    seg, mp, act = body
    postures = np.stack([STAND, NEAR_STAND])
    d = gd.design_gains(postures, np.zeros((2, 4)), act, seg, mp, 10.0)
    lin = gd.linearise(postures, np.zeros((2, 4)), act, seg, mp, 10.0)
    _, Ad = _loop(lin, d.Kq, d.Kdq)
    full = gd.spectral_abscissa(lin.A, Ad, 0.1, 24)
    np.testing.assert_allclose(d.roots, full, rtol=1e-3)
    assert d.worst_root == pytest.approx(full.max(), rel=1e-3)
    assert d.worst_root < d.start_roots.max()


@pytest.fixture(scope="module")
def standing_design(body):
    seg, mp, act = body
    postures = np.stack([STAND, NEAR_STAND, 0.5 * (STAND + NEAR_STAND)])
    return gd.design_gains(postures, np.zeros((3, 4)), act, seg, mp, 10.0)


def test_design_stabilises_what_the_start_does_not(standing_design) -> None:
    d = standing_design
    assert d.worst_root < -0.2
    assert d.worst_root < d.start_roots.max() - 0.2
    assert np.all(np.diag(d.Kdq) >= gd.MIN_VELOCITY_TIME_S * np.diag(d.Kq) * (1 - 1e-9))
    assert set(d.as_dict()) >= {"Kq", "Kdq", "roots_per_s", "worst_root_per_s", "worst_time_s"}


def test_thread_split_of_a_stack_is_bit_identical() -> None:
    """The eigenproblems split over threads give exactly the whole stack's results: a chunk of
    matrices with real eigenvalues only (numpy returns it real) beside one with a complex pair."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(3)
    stack = rng.normal(size=(7, 6, 6))
    stack[:4] = np.triu(stack[:4])                       # real eigenvalues (the diagonal)
    stack[4:, 0, 1], stack[4:, 1, 0] = 5.0, -5.0          # a rotation: complex eigenvalues
    whole = np.linalg.eig(stack)
    assert np.isrealobj(np.linalg.eig(stack[:4])[0]) and np.iscomplexobj(whole[0])
    with ThreadPoolExecutor(3) as pool:
        for n in (2, 3):
            split = gd._splitter(pool, n)
            lam, X = split(np.linalg.eig, stack)
            assert lam.dtype == whole[0].dtype and np.array_equal(lam, whole[0]) and np.array_equal(X, whole[1])
            assert np.array_equal(split(np.linalg.inv, X), np.linalg.inv(whole[1]))
            assert np.array_equal(split(np.linalg.eigvals, stack[:4]), np.linalg.eigvals(stack[:4]))


def test_private_lapack_kernels_equal_numpys_public_calls() -> None:
    """The design's eig / eigvals / inv (numpy's kernels without the wrappers) return exactly what
    np.linalg returns — dtype too: real where every eigenvalue is real — split over threads as
    whole, and fail as it does (non-finite input, a singular matrix)."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(4)
    stack = rng.normal(size=(7, 9, 9))
    stack[:3] = np.triu(stack[:3])                       # real eigenvalues only in these
    for part in (stack, stack[:3], stack[5]):
        lam, X = np.linalg.eig(part)
        lam2, X2 = gd._eig(part)
        assert lam2.dtype == lam.dtype and np.array_equal(lam2, lam) and np.array_equal(X2, X)
        assert np.array_equal(gd._inv(X), np.linalg.inv(X)) and gd._inv(X).dtype == X.dtype
        assert np.array_equal(gd._eigvals(part), np.linalg.eigvals(part))
    with ThreadPoolExecutor(2) as pool:
        split = gd._splitter(pool, 3)
        lam, X = split(gd._eig, stack)
        assert np.array_equal(lam, np.linalg.eig(stack)[0]) and np.array_equal(X, np.linalg.eig(stack)[1])
        assert np.array_equal(split(gd._inv, X), np.linalg.inv(X))
    bad = stack.copy()
    bad[2, 1, 1] = np.nan
    with pytest.raises(np.linalg.LinAlgError):
        gd._eig(bad)
    with pytest.raises(np.linalg.LinAlgError):
        gd._eigvals(bad)
    with pytest.raises(np.linalg.LinAlgError, match="Singular"):
        gd._inv(np.zeros((2, 3, 3)))


def test_minimise_stops_on_a_stationary_point_its_line_search_meets() -> None:
    """Near the minimum the smoothed abscissa's values differ by rounding only, so a step onto the
    minimum may look like no descent: here every point but the start reads 1e-11 higher (the
    start is 1.5e-12 above the minimum). The
    minimiser returns the point with a projected gradient below gtol (the minimum, to 1e-9) in a
    few evaluations, instead of giving up at the start (|g| = 1e-6) after refreshing its Hessian."""
    from sitstand_cli.simulate.smoothed import minimise

    c = np.array([0.3, -0.2, 0.1])
    start = c + 1e-6
    calls = []

    def obj(v):
        calls.append(v)
        return 0.5 * float((v - c) @ (v - c)) + (0.0 if np.array_equal(v, start) else 1e-11), v - c

    p, a = minimise(obj, start, np.full(3, -1.0), np.full(3, 1.0))
    np.testing.assert_allclose(p, c, atol=1e-9)
    assert len(calls) <= 6                               # the start, its Hessian (3), one step


def test_design_is_identical_on_one_and_more_threads(body) -> None:
    """The same gains, roots and number of evaluations with the eigenproblems on 1, 2 or 3
    threads (exact equality: each matrix gets the same LAPACK call)."""
    seg, mp, act = body
    postures = np.stack([STAND, NEAR_STAND, 0.5 * (STAND + NEAR_STAND), 0.25 * STAND + 0.75 * NEAR_STAND])
    runs = [gd.design_gains(postures, np.zeros((4, 4)), act, seg, mp, 10.0, threads=n, max_evaluations=15)
            for n in (1, 2, 3)]
    for d in runs[1:]:
        for name in ("Kq", "Kdq", "roots", "start_roots"):
            assert np.array_equal(getattr(d, name), getattr(runs[0], name)), name
        assert d.evaluations == runs[0].evaluations


def test_design_threads_follow_the_blas_budget(body, monkeypatch) -> None:
    """Default threads: the BLAS limit in force (the chain's budget; 1 in a batch's subject
    process); an invalid count is one clear error."""
    from threadpoolctl import threadpool_limits

    seg, mp, act = body
    seen: list[int] = []
    real = gd._splitter
    monkeypatch.setattr(gd, "_splitter", lambda pool, n: seen.append(n) or real(pool, n))
    postures = np.stack([STAND, NEAR_STAND])
    with threadpool_limits(1):
        gd.design_gains(postures, np.zeros((2, 4)), act, seg, mp, 10.0, max_evaluations=2)
    assert seen == []                                     # serial: no pool made
    with threadpool_limits(2):
        gd.design_gains(postures, np.zeros((2, 4)), act, seg, mp, 10.0, max_evaluations=2)
    assert seen == ([2] if len(os.sched_getaffinity(0)) >= 2 else [])   # at most the cores
    with pytest.raises(SitstandError, match="threads.*expected an integer >= 1"):
        gd.design_gains(postures, np.zeros((2, 4)), act, seg, mp, 10.0, threads=0)


def test_design_threads_read_every_blas_without_a_warning() -> None:
    """Several BLAS libraries may be loaded with different limits (OpenSim's bundled OpenBLAS
    reports 1 thread whatever the limit): the default threads are the largest limit, at most the
    cores, read without threadpoolctl's "multiple values" warning (an error under the test
    settings); no BLAS found: 1."""
    cores = len(os.sched_getaffinity(0))
    info = [{"user_api": "blas", "num_threads": 2}, {"user_api": "blas", "num_threads": 1},
            {"user_api": "openmp", "num_threads": 8}]
    assert gd._threads_allowed(info) == min(2, cores)
    assert gd._threads_allowed([{"user_api": "blas", "num_threads": 1}] * 2) == 1
    assert gd._threads_allowed([{"user_api": "blas", "num_threads": 64}]) == cores
    assert gd._threads_allowed([]) == 1


def test_decay_of_a_nudge_matches_the_designed_root(body, standing_design) -> None:
    """Standing, held by the exact feed-forward, nudged by 0.5°: the error envelope decays at the
    rate of the rightmost root at the standing posture (fitted over 1.5–5 s, 0.1 s^-1 band)."""
    seg, mp, act = body
    d = standing_design
    G = gd.gain_table(d)
    T = 6001
    th = np.broadcast_to(STAND, (T, 4))
    zero = np.zeros((T, 4))
    ff = inverse_dynamics_feedforward(th, zero, zero, seg, chair=None, viscosity=10.0, muscles=mp,
                                      activation=np.broadcast_to(act, (T, 13)))
    q = np.cumsum(th, axis=1)
    nudge = STAND + np.radians([0.5, 0.0, 0.0, 0.0])
    res = simulate(nudge, np.zeros(4), q_target=q, dq_target=zero, activation=np.broadcast_to(act, (T, 13)),
                   tau_ff=ff, seg=seg, muscles=mp, chair=None, gains=G, viscosity=10.0, pos_mode="generalised")
    assert not res.diverged[0]
    err = np.abs(res.theta[0] - STAND).max(axis=1)
    t = res.time_s
    # envelope: the maximum over each 0.25 s block, then a straight line through its logarithm
    blocks = err[: (T - 1) // 250 * 250].reshape(-1, 250).max(axis=1)
    tb = t[: blocks.size * 250].reshape(-1, 250)[:, 0]
    keep = (tb >= 1.5) & (tb <= 5.0)
    rate = np.polyfit(tb[keep], np.log(blocks[keep]), 1)[0]
    assert rate == pytest.approx(float(d.roots[0]), abs=0.1)


def test_default_chain_stands_up_on_the_sample_subject(sample_chain: Path) -> None:
    """Issue 12's acceptance on sample_data: designed gains, strength-weighted synergies of m′."""
    s = json.loads((sample_chain / "simulate" / "summary.json").read_text())["summary"]
    conf = s["configured"]
    assert conf["stood_up"]["verdict"] and not conf["diverged"]["flag"]
    rms = np.array(list(conf["errors"]["theta_rms_deg"].values()))
    assert np.all(rms < 5.0), rms                      # measured 2.4 / 3.3 / 2.2 / 3.2
    assert conf["torque_shares"]["all"]["posture"] < 0.30   # measured 0.23
    assert s["design"]["worst_root_per_s"] < -0.2     # measured -0.41
    assert s["gains"]["mode"] == "design" and s["gains"]["pos_mode"] == "generalised"
    assert s["synergy_weighting"] == "strength"
    rob = {r["label"]: r for r in s["robustness"]}
    assert set(rob) == {"gains x0.8", "gains x1.2", "activation x0.9", "activation x1.1"}
    assert rob["gains x0.8"]["stood_up"]["verdict"] and rob["gains x1.2"]["stood_up"]["verdict"]
    # the paper's controller, literally, diverges on the same drive and the summary says so
    assert s["paper_preset"]["diverged"]["flag"] and not s["paper_preset"]["stood_up"]["verdict"]


def test_presets_stay_and_full_structure_runs(sample_chain: Path, tmp_path: Path) -> None:
    """`--gains preset` with the SPEC §5 synergies is the chain before issue 12 (the `stable`
    preset diverges at the lumbar during the rise on sample_data: 1.146 s, 1.349 s before issue 25, 1.346 s before issue 21); `--gain-structure full` runs the 4×4
    design through the simulator's gain matrices."""
    import shutil

    from sitstand_cli.steps import SimulateParams, run_simulate

    ds = tmp_path / "ds"
    shutil.copytree(sample_chain, ds)
    with pytest.warns(SitstandWarning) as record:  # the preset diverges, and says so
        old = run_simulate(ds, SimulateParams(gains="preset", synergy_weighting="none"), force=True).summary
    # 1.346 s with the unscaled muscles; 1.349 s with the muscles and viscosity scaled to the body (issue 21);
    # 1.146 s since issue 25's C solver: the unweighted synergies' W and C moved by 1e-15, their
    # trapezoids by 0.012 (the trapezoid fit amplifies rounding; docs/synergies.md), and a diverging
    # simulation's divergence time follows the drive — so the time is held to the rise, not to 1 ms
    message = next(str(w.message) for w in record if "simulate (configured): diverged at t =" in str(w.message))
    assert "at the lumbar" in message
    assert old["gains"]["mode"] == "preset" and old["gains"]["pos_mode"] == "joint" and old["design"] is None
    assert old["configured"]["diverged"]["flag"] and old["configured"]["diverged"]["joint"] == 3
    assert 1.0 < old["configured"]["diverged"]["time_s"] < 1.6
    full = run_simulate(ds, SimulateParams(gain_structure="full"), force=True).summary
    K = np.array(full["gains"]["matrices"]["Kq"])
    assert np.abs(K - np.diag(np.diag(K))).max() > 1.0      # off-diagonal gains designed and used
    assert np.all(np.array(full["gains"]["table"]) == 0.0)
    assert full["design"]["worst_root_per_s"] < -0.2
    assert full["configured"]["stood_up"]["verdict"]

