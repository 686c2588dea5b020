"""Batched activation-decomposition QP (sitstand_cli.dynamics.qp) against KKT conditions, SLSQP and BVLS."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear, minimize

from sitstand_cli.dynamics import qp
from sitstand_cli.errors import SitstandError

# Moment-arm signs, SPEC §7 (muscles TA GAS SOL RF VAS BFL BFS GMA SAR RA ES LD IL;
# joints ankle, knee, hip, lumbar; + drives θ up: plantarflexion, knee flexion, hip and
# lumbar extension).
SIGN = np.array([
    [-1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
    [0, 1, 0, -1, -1, 1, 1, 0, 1, 0, 0, 0, 0],
    [0, 0, 0, -1, 0, 1, 0, 1, -1, 0, 0, 0, -1],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, -1, 1, 1, -1],
], dtype=float)
FMAX_N = np.array([1800, 3000, 6000, 1600, 8000, 1400, 800, 3000, 200, 1000, 2500, 1200, 2000.0])


def make_instance(T, seed, kind="feasible", noise=0.15):
    """Realistic random samples: moment arms 0.01–0.06 m, a = F_max f_fl f_fv, small passive b.

    feasible: τ produced by some activation in [0, 1]; m is that activation plus noise (so it
    may leave [0, 1] slightly). infeasible: the same, then one random joint's torque set to
    1.1–2 times the most its muscles can give in a random direction (so it is out of reach).
    """
    rng = np.random.default_rng(seed)
    A = SIGN * rng.uniform(0.01, 0.06, SIGN.shape)
    a = FMAX_N * rng.uniform(0.5, 1.0, (T, 13)) * rng.uniform(0.6, 1.3, (T, 13))
    b = FMAX_N * rng.uniform(0.0, 0.03, (T, 13))
    m_true = rng.uniform(0, 1, (T, 13)) ** 2
    tau = (a * m_true + b) @ A.T
    m = m_true + noise * rng.standard_normal((T, 13))
    if kind == "infeasible":
        E = A[None] * a[:, None, :]
        sign = rng.choice([-1.0, 1.0], T)
        reach = np.maximum(sign[:, None, None] * E, 0).sum(axis=2)  # (T, 4), N·m
        j = rng.integers(0, 4, T)
        rows = np.arange(T)
        tau[rows, j] = (b @ A.T)[rows, j] + sign * rng.uniform(1.1, 2.0, T) * reach[rows, j]
    return A, a, b, tau, m


def problem(T, seed, kind="feasible", noise=0.15):
    A, a, b, tau, m = make_instance(T, seed, kind, noise)
    return A[None] * a[:, None, :], tau - b @ A.T, m


def kkt(E, d, m, res, w=math.inf):
    return qp.kkt_components(E, d, m, res.activation, res.reserve, res.multiplier,
                             res.bound_multiplier_lower, res.bound_multiplier_upper, w)


def slsqp(E, d, m, w=None):
    """Per-sample reference: SLSQP on the exact (w None) or penalised problem, scaled rows."""
    out = np.empty(len(m))
    n = m.shape[1]
    for t in range(len(m)):
        s = np.abs(E[t]).max()
        Et, dt, mt = E[t] / s, d[t] / s, m[t]
        x0 = np.clip(mt, 0, 1)
        if w is None:
            fun = lambda x: ((x - mt) ** 2).sum()  # noqa: E731
            jac = lambda x: 2 * (x - mt)  # noqa: E731
            cons = [{"type": "eq", "fun": lambda x: Et @ x - dt, "jac": lambda x: Et}]
        else:
            ws = w * s**2
            fun = lambda x: ((x - mt) ** 2).sum() + ws * ((dt - Et @ x) ** 2).sum()  # noqa: E731
            jac = lambda x: 2 * (x - mt) - 2 * ws * Et.T @ (dt - Et @ x)  # noqa: E731
            cons = []
        sol = minimize(fun, x0, jac=jac, method="SLSQP", bounds=[(0, 1)] * n, constraints=cons,
                       options={"ftol": 1e-15, "maxiter": 1000})
        assert sol.success, sol.message
        out[t] = sol.fun
    return out


# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["feasible", "infeasible"])
def test_kkt_conditions_hold(kind):
    E, d, m = problem(2000, seed=1, kind=kind)
    res = qp.solve_activations(E, d, m)
    comp = kkt(E, d, m, res)
    for name, val in comp.items():
        assert val.max() <= 1e-8, (name, val.max())
    assert res.kkt_residual.max() <= 1e-8
    np.testing.assert_allclose(res.kkt_residual, qp.kkt_residual(
        E, d, m, res.activation, res.reserve, res.multiplier, res.bound_multiplier_lower,
        res.bound_multiplier_upper), rtol=0, atol=1e-15)
    assert res.activation.min() >= 0 and res.activation.max() <= 1
    assert res.n_fallback == 0
    if kind == "feasible":
        assert res.feasible.all()
        assert np.all(res.reserve == 0.0)
    else:
        assert not res.feasible.any()
        assert np.all(np.abs(res.reserve).max(axis=1) > 1.0)  # N·m


def test_kkt_residual_detects_a_wrong_answer():
    E, d, m = problem(50, seed=2)
    res = qp.solve_activations(E, d, m)
    x = res.activation.copy()
    i = np.argmin(np.abs(x - 0.5), axis=1)  # the most interior muscle of each sample
    x[np.arange(50), i] += 1e-3
    bad = qp.kkt_residual(E, d, m, x, res.reserve, res.multiplier,
                          res.bound_multiplier_lower, res.bound_multiplier_upper)
    assert bad.min() > 1e-6


def test_objective_matches_slsqp_feasible():
    E, d, m = problem(50, seed=3)
    res = qp.solve_activations(E, d, m)
    assert res.feasible.all()
    ref = slsqp(E, d, m)
    np.testing.assert_allclose(res.objective, ref, rtol=1e-6)
    # ours is the true minimum: SLSQP (a feasible-point method up to its tolerance) is not lower
    assert np.all(res.objective <= ref * (1 + 1e-9))


def test_minimal_reserve_matches_bvls():
    """Lexicographic rule: the reserve is d − E x for x minimising ‖E x − d‖ over the box."""
    E, d, m = problem(40, seed=4, kind="infeasible")
    res = qp.solve_activations(E, d, m)
    for t in range(len(d)):
        ls = lsq_linear(E[t], d[t], bounds=(0, 1), method="bvls", tol=1e-14)
        r_ref = d[t] - E[t] @ ls.x  # unique even where ls.x is not
        np.testing.assert_allclose(res.reserve[t], r_ref, rtol=0, atol=1e-8 * (1 + np.abs(d[t]).max()))


def test_penalised_mode_matches_slsqp():
    w = 1e-2  # 1/(N·m)²: weak enough that SLSQP's problem is well conditioned
    for kind, seed in (("feasible", 5), ("infeasible", 6)):
        E, d, m = problem(25, seed=seed, kind=kind)
        res = qp.solve_activations(E, d, m, reserve_weight=w)
        assert kkt(E, d, m, res, w)["reserve"].max() <= 1e-8
        assert res.kkt_residual.max() <= 1e-8
        ref = slsqp(E, d, m, w)
        # One-sided against the reference optimiser: ours (KKT-exact) may only be lower;
        # SLSQP stops at its own tolerance, so the two agree only relatively.
        assert np.all(res.objective <= ref * (1 + 1e-9)), (res.objective - ref).max()
        np.testing.assert_allclose(res.objective, ref, rtol=1e-6)


def test_penalised_mode_converges_to_lexicographic():
    """A finite weight leaves reserves r = λ/(2w) that shrink like 1/w on feasible samples."""
    E, d, m = problem(200, seed=7)
    exact = qp.solve_activations(E, d, m)
    sizes = []
    for w in (1e2, 1e4, 1e6):
        res = qp.solve_activations(E, d, m, reserve_weight=w)
        np.testing.assert_allclose(res.reserve, res.multiplier / (2 * w), rtol=1e-9, atol=1e-14)
        sizes.append(np.abs(res.reserve).max())
        assert np.abs(res.activation - exact.activation).max() < 50 * sizes[-1] + 1e-12
    assert sizes[0] / sizes[2] == pytest.approx(1e4, rel=0.05)
    Ei, di, mi = problem(200, seed=8, kind="infeasible")
    lex = qp.solve_activations(Ei, di, mi)
    pen = qp.solve_activations(Ei, di, mi, reserve_weight=1e6)
    np.testing.assert_allclose(pen.reserve, lex.reserve, rtol=0, atol=1e-3)


def test_measured_activation_already_exact_is_returned():
    E, _, m = problem(300, seed=9, noise=0.0)
    m[:10, :3] = 0.0
    m[10:20, 3:6] = 1.0
    d = np.einsum("tpn,tn->tp", E, m)
    res = qp.solve_activations(E, d, m)
    np.testing.assert_allclose(res.activation, m, rtol=0, atol=1e-12)
    assert np.all(res.reserve == 0.0) and res.feasible.all()
    assert res.objective.max() <= 1e-24


def test_scaling_invariance():
    E, d, m = problem(100, seed=10, kind="infeasible")
    r1 = qp.solve_activations(E, d, m)
    r2 = qp.solve_activations(1e3 * E, 1e3 * d, m)
    np.testing.assert_allclose(r2.activation, r1.activation, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r2.reserve, 1e3 * r1.reserve, rtol=1e-9, atol=1e-9)


def test_joint_crossed_by_no_muscle():
    E, d, m = problem(200, seed=11)
    E[:100, 0, :] = 0.0  # ankle torque 0 per unit activation, ankle torque demanded
    E[100:, 0, :] = 0.0
    d[100:, 0] = 0.0  # ... and here nothing demanded
    res = qp.solve_activations(E, d, m)
    assert res.kkt_residual.max() <= 1e-8
    np.testing.assert_allclose(res.reserve[:100, 0], d[:100, 0], rtol=1e-13, atol=0)
    assert np.abs(res.reserve[:100, 1:]).max() <= 1e-9 * (1 + np.abs(d).max())
    assert res.feasible[100:].all() and np.all(res.reserve[100:] == 0)
    # the other joints are solved as if the ankle row were absent
    sub = qp.solve_activations(E[:100, 1:], d[:100, 1:], m[:100])
    np.testing.assert_allclose(res.activation[:100], sub.activation, rtol=0, atol=1e-10)


def test_all_activations_at_bounds():
    E, _, _ = problem(50, seed=12)
    ones, zeros = np.ones((50, 13)), np.zeros((50, 13))
    d_max = np.einsum("tpn,tn->tp", E, ones)
    res = qp.solve_activations(E, d_max, ones)
    np.testing.assert_allclose(res.activation, ones, rtol=0, atol=1e-12)
    assert res.feasible.all()
    res = qp.solve_activations(E, np.zeros((50, 4)), zeros)
    np.testing.assert_allclose(res.activation, zeros, rtol=0, atol=1e-12)
    # measured activation far outside the box on both sides
    m = np.where(np.arange(13) % 2, 5.0, -5.0) * ones
    res = qp.solve_activations(E, d_max * 0.3, m)
    assert res.kkt_residual.max() <= 1e-8 and res.feasible.all()


def test_huge_torque_needs_reserves():
    E, d, m = problem(100, seed=13)
    d = d + np.array([1e6, -1e6, 1e6, -1e6])  # N·m, far beyond any muscle
    res = qp.solve_activations(E, d, m)
    assert res.kkt_residual.max() <= 1e-8
    assert not res.feasible.any()
    for t in range(0, 100, 10):
        ls = lsq_linear(E[t], d[t], bounds=(0, 1), method="bvls", tol=1e-14)
        np.testing.assert_allclose(res.reserve[t], d[t] - E[t] @ ls.x, rtol=1e-12, atol=1e-6)
    # every muscle saturated in the direction of the demand
    assert np.isin(res.activation, (0.0, 1.0)).mean() > 0.9


def test_barely_infeasible_and_barely_feasible():
    """The knee at its largest flexion torque (flexors 1, extensors 0), the other joints at what
    that activation gives: just inside it the reserve is exactly zero, just outside it is not."""
    E, _, m = problem(100, seed=14)
    x_max = np.where(E[:, 1, :] > 0, 1.0, np.where(E[:, 1, :] < 0, 0.0, 0.5))
    d_edge = np.einsum("tpn,tn->tp", E, x_max)
    for rel, feasible in ((-1e-7, True), (0.0, True), (1e-6, False)):
        d = d_edge.copy()
        d[:, 1] *= 1 + rel
        res = qp.solve_activations(E, d, m)
        assert res.kkt_residual.max() <= 1e-8
        assert np.all(res.feasible == feasible), rel
        if feasible:
            assert np.all(res.reserve == 0.0)
        else:
            # the knee shortfall is shared with the joints its muscles also cross, never more
            assert np.all(np.abs(res.reserve[:, 1]) <= 1e-6 * np.abs(d_edge[:, 1]) * (1 + 1e-9))
            assert np.all(np.abs(res.reserve[:, 1]) > 0)


def test_decompose_builds_e_and_d():
    A, a, b, tau, m = make_instance(100, seed=15)
    res = qp.decompose(A, a, b, tau, m)
    F = a * res.activation + b
    assert np.all(np.abs(F @ A.T + res.reserve - tau) <= 1e-9 * (1 + np.abs(tau)))
    assert res.feasible.all()


@pytest.mark.parametrize("which", ["E", "d", "m"])
def test_nan_input_is_named(which):
    E, d, m = problem(10, seed=16)
    {"E": E, "d": d, "m": m}[which][3, 1, ...] = np.nan
    with pytest.raises(SitstandError, match=rf"^{which}: expected finite numbers.*index \(3, 1"):
        qp.solve_activations(E, d, m)


def test_bad_shapes_and_options_are_named():
    E, d, m = problem(10, seed=17)
    with pytest.raises(SitstandError, match="^d: expected shape"):
        qp.solve_activations(E, d[:, :3], m)
    with pytest.raises(SitstandError, match="^m: expected shape"):
        qp.solve_activations(E, d, m[:5])
    with pytest.raises(SitstandError, match="^reserve_weight"):
        qp.solve_activations(E, d, m, reserve_weight=0.0)
    A, a, b, tau, m = make_instance(10, seed=17)
    with pytest.raises(SitstandError, match="^b: expected shape"):
        qp.decompose(A, a, b[:, :12], tau, m)
    tau[0, 0] = np.inf
    with pytest.raises(SitstandError, match="^tau: expected finite"):
        qp.decompose(A, a, b, tau, m)


def test_empty_input():
    res = qp.solve_activations(np.zeros((0, 4, 13)), np.zeros((0, 4)), np.zeros((0, 13)))
    assert res.activation.shape == (0, 13) and res.reserve.shape == (0, 4)


@pytest.mark.parametrize("w", [math.inf, 1e-2])
def test_forced_fallback_agrees_with_batch(w):
    """With one Newton iteration most samples go to the per-sample active-set fallback."""
    E, d, m = problem(60, seed=18, kind="infeasible")
    E[:5] = 0.0  # samples with no muscle at all: m' = clip(m), r = d
    good = qp.solve_activations(E, d, m, reserve_weight=w)
    forced = qp.solve_activations(E, d, m, reserve_weight=w, max_iter=1)
    assert forced.n_fallback > 30 and good.n_fallback == 0
    assert forced.kkt_residual.max() <= 1e-8
    np.testing.assert_allclose(forced.activation, good.activation, rtol=0, atol=1e-10)
    np.testing.assert_allclose(forced.reserve, good.reserve, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(good.activation[:5], np.clip(m[:5], 0, 1), rtol=0, atol=1e-15)
    if math.isinf(w):
        np.testing.assert_array_equal(good.reserve[:5], d[:5])


# -- per-muscle weights (muscles without EMG: a small activation cost instead of tracking) ----

def _weighted_slsqp(E, d, target, w):
    """Per-sample SLSQP on min Σ w_i (x_i − target_i)², E x = d, 0 ≤ x ≤ 1 (feasible samples)."""
    out = np.empty((len(target), target.shape[1]))
    for t in range(len(target)):
        s = np.abs(E[t]).max()
        Et, dt, mt = E[t] / s, d[t] / s, target[t]
        sol = minimize(lambda x: (w * (x - mt) ** 2).sum(), np.clip(mt, 0, 1), jac=lambda x: 2 * w * (x - mt),
                       method="SLSQP", bounds=[(0, 1)] * len(w),
                       constraints=[{"type": "eq", "fun": lambda x: Et @ x - dt, "jac": lambda x: Et}],
                       options={"ftol": 1e-15, "maxiter": 1000})
        assert sol.success, sol.message
        out[t] = sol.x
    return out


def test_weighted_objective_matches_slsqp_and_is_never_above_it():
    E, d, m = problem(30, seed=21, kind="feasible")
    w = np.ones(13)
    free = [4, 7, 12]  # VAS, GMA, IL without EMG: target 0, weight 0.1
    w[free] = 0.1
    m[:, free] = 0.0
    res = qp.solve_activations(E, d, m, weight=w)
    assert res.feasible.all()
    assert res.kkt_residual.max() <= 1e-8
    ref = _weighted_slsqp(E, d, m, w)
    ref_obj = (w * (ref - m) ** 2).sum(axis=1)
    # exact problem: our objective is at most SLSQP's (relative), and the activations agree
    assert np.all(res.objective <= ref_obj * (1 + 1e-7) + 1e-12)
    np.testing.assert_allclose(res.objective, ref_obj, rtol=1e-5)
    np.testing.assert_allclose(res.activation, ref, rtol=0, atol=1e-4)  # activations are O(1)
    # the equality holds with the original E
    np.testing.assert_allclose(np.einsum("tpn,tn->tp", E, res.activation), d, rtol=1e-9)


def test_unit_weights_are_the_unweighted_problem_bit_for_bit():
    E, d, m = problem(40, seed=22, kind="infeasible")
    a = qp.solve_activations(E, d, m)
    b = qp.solve_activations(E, d, m, weight=np.ones(13))
    assert np.array_equal(a.activation, b.activation) and np.array_equal(a.reserve, b.reserve)


def test_weighted_reserve_is_still_the_smallest_one():
    """The lexicographic reserve does not depend on the weights (the reachable set is the same)."""
    E, d, m = problem(30, seed=23, kind="infeasible")
    w = np.where(np.arange(13) % 3 == 0, 0.05, 1.0)
    res = qp.solve_activations(E, d, m, weight=w)
    plain = qp.solve_activations(E, d, m)
    assert (~res.feasible).all()
    np.testing.assert_allclose(res.reserve, plain.reserve, rtol=1e-7, atol=1e-9 * np.abs(d).max())
    assert res.activation.min() >= 0.0 and res.activation.max() <= 1.0


def test_bad_weights_named():
    E, d, m = problem(3, seed=24)
    with pytest.raises(SitstandError, match="weight"):
        qp.solve_activations(E, d, m, weight=np.zeros(13))
