"""The gain design's coupled structure (issue 21, seed 12): K_q diagonal and K_q̇ tridiagonal (each
segment's velocity feedback also takes its neighbours' velocity errors), designed from the
diagonal optimum to the local minimum of the smoothed spectral abscissa; ``auto`` designs it only
where the diagonal design misses the margin. The chain on a body that needs it (the 40 kg child)
is in tests/test_any_body.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitstand_cli.errors import SitstandError
from sitstand_cli.model import muscles as mu
from sitstand_cli.model.segments import table1
from sitstand_cli.simulate import gaindesign as gd

STAND = np.array([math.pi / 2, 0.0, 0.0, 0.0])
NEAR_STAND = np.array([1.45, 0.25, -0.35, 0.05])
POSTURES = np.stack([STAND, NEAR_STAND, 0.5 * (STAND + NEAR_STAND), 0.25 * STAND + 0.75 * NEAR_STAND])


@pytest.fixture(scope="module")
def body():
    return table1(), mu.load_muscle_params(), np.full(13, 0.05)


@pytest.fixture(scope="module")
def coupled(body):
    seg, mp, act = body
    return gd.design_gains(POSTURES, np.zeros((4, 4)), act, seg, mp, 10.0, structure="coupled")


def _coupled_params(d, scale):
    kq = np.diag(d.Kq)
    return np.concatenate([np.log(kq), np.log(np.diag(d.Kdq) / kq), d.Kdq[gd._NEIGHBOURS] / scale])


def test_coupled_gradient_against_central_differences(body) -> None:
    seg, mp, act = body
    lin = gd.linearise(POSTURES[:2], np.zeros((2, 4)), act, seg, mp, 10.0)
    rng = np.random.default_rng(2)
    p = np.concatenate([np.log([400.0, 300.0, 150.0, 150.0, 0.1, 0.09, 0.12, 0.1]), rng.normal(0, 0.3, 6)])
    scale = np.array([30.0, 30.0, 20.0, 20.0, 15.0, 15.0])
    Kq, Kdq = gd._coupled_gains(p, scale)
    assert np.array_equal(Kdq != 0, np.eye(4, dtype=bool) | gd._NEIGHBOURS) and np.count_nonzero(Kq) == 4
    _, g, _ = gd._smoothed_abscissa(lin, p, "generalised", 0.1, 6, 1000.0, scale=scale)
    h = 1e-6
    num = [(gd._smoothed_abscissa(lin, p + h * e, "generalised", 0.1, 6, 1000.0, scale=scale)[0]
            - gd._smoothed_abscissa(lin, p - h * e, "generalised", 0.1, 6, 1000.0, scale=scale)[0]) / (2 * h)
           for e in np.eye(14)]
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-6 * np.abs(g).max())   # differences of h = 1e-6: ~1e-7
    # with the neighbours' terms 0 it is the diagonal structure's value and gradient
    a_c, g_c, _ = gd._smoothed_abscissa(lin, np.concatenate([p[:8], np.zeros(6)]), "generalised", 0.1, 6, 1000.0,
                                        scale=scale)
    a_d, g_d, _ = gd._smoothed_abscissa(lin, p[:8], "generalised", 0.1, 6, 1000.0)
    assert a_c == pytest.approx(a_d, abs=1e-12)
    np.testing.assert_allclose(g_c[:8], g_d, rtol=1e-9, atol=1e-12)


def test_coupled_design_is_a_stationary_point_below_the_diagonal_one(body, coupled) -> None:
    """The coupled design: K_q̇ tridiagonal, K_q diagonal; a stationary point of α̃ in its 14
    numbers (the bound of τ aside); α̃ and the worst root at most the diagonal design's (its start,
    the neighbours' terms 0); its roots equal to the full discretisation (24 nodes) of its matrices."""
    seg, mp, act = body
    diag = gd.design_gains(POSTURES, np.zeros((4, 4)), act, seg, mp, 10.0)
    d = coupled
    assert d.structure == "coupled" and np.count_nonzero(d.Kq - np.diag(np.diag(d.Kq))) == 0
    assert np.array_equal(d.Kdq != 0, np.eye(4, dtype=bool) | gd._NEIGHBOURS)
    lin = gd.linearise(POSTURES, np.zeros((4, 4)), act, seg, mp, 10.0)
    scale = np.sqrt(np.outer(np.diag(diag.Kdq), np.diag(diag.Kdq)))[gd._NEIGHBOURS]
    p = _coupled_params(d, scale)
    a_c, g_c, _ = gd._smoothed_abscissa(lin, p, "generalised", 0.1, 6, gd.SMOOTH_LEVEL_S, scale=scale)
    free = np.concatenate([np.ones(4, bool), p[4:8] > np.log(gd.MIN_VELOCITY_TIME_S) + 1e-9, np.ones(6, bool)])
    assert np.abs(g_c[free]).max() < 1e-6
    a_d = gd._smoothed_abscissa(lin, _coupled_params(diag, scale)[:8], "generalised", 0.1, 6, gd.SMOOTH_LEVEL_S)[0]
    assert a_c < a_d
    assert d.worst_root < diag.worst_root + 1e-9
    K = gd.feedback_matrix(d.Kq, d.Kdq)
    Ad = np.zeros(lin.A.shape)
    Ad[..., 4:, :] = lin.Bu[..., 4:, :] @ K
    np.testing.assert_allclose(d.roots, gd.spectral_abscissa(lin.A, Ad, 0.1, 24), rtol=1e-3)
    with pytest.raises(SitstandError, match="no \\(6, 4\\) gain table"):
        gd.gain_table(d)


def test_coupled_design_is_reproducible_for_perturbed_inputs_and_threads(body, coupled) -> None:
    """Issue 21 item 3 for the coupled structure: inputs perturbed by 1e-12 (relative) and 1
    against 2 threads give gains within 1e-6 (relative to the largest) and the worst root to 1e-6 1/s."""
    seg, mp, act = body
    rng = np.random.default_rng(7)
    f = lambda x: np.asarray(x, float) * (1.0 + 1e-12 * rng.uniform(0.5, 1.0, np.shape(x)))  # noqa: E731
    d = gd.design_gains(f(POSTURES), np.zeros((4, 4)), f(act), seg, mp, 10.0 * (1 + 1e-12), structure="coupled",
                        threads=2)
    for name in ("Kq", "Kdq"):
        ref = getattr(coupled, name)
        np.testing.assert_allclose(getattr(d, name), ref, rtol=0, atol=1e-6 * np.abs(ref).max())
    assert d.worst_root == pytest.approx(coupled.worst_root, abs=1e-6)


def test_auto_keeps_the_diagonal_design_where_it_meets_the_margin(body) -> None:
    """``auto`` on a body whose diagonal design reaches the margin is the diagonal design, bit for bit."""
    seg, mp, act = body
    diag = gd.design_gains(POSTURES, np.zeros((4, 4)), act, seg, mp, 10.0)
    auto = gd.design_gains(POSTURES, np.zeros((4, 4)), act, seg, mp, 10.0, structure="auto")
    assert diag.worst_root < gd.DESIGN_MARGIN_PER_S
    assert auto.structure == "diagonal" and auto.evaluations == diag.evaluations
    assert np.array_equal(auto.Kq, diag.Kq) and np.array_equal(auto.Kdq, diag.Kdq)
    assert np.array_equal(gd.gain_table(auto), gd.gain_table(diag))


def test_auto_designs_the_coupled_structure_where_the_diagonal_misses_the_margin(body) -> None:
    """A body whose diagonal design misses the margin (Table 1's body, 5 % activation, the joint
    viscosity lowered to 6 N·m·s/rad: its diagonal design's worst root is measured at +0.33 1/s):
    ``auto`` then designs the coupled structure, which reaches the margin (measured -0.74 1/s)."""
    seg, mp, act = body
    diag = gd.design_gains(POSTURES, np.zeros((4, 4)), act, seg, mp, 6.0, structure="diagonal")
    assert diag.worst_root > gd.DESIGN_MARGIN_PER_S
    auto = gd.design_gains(POSTURES, np.zeros((4, 4)), act, seg, mp, 6.0, structure="auto")
    assert auto.structure == "coupled"
    assert auto.worst_root < gd.DESIGN_MARGIN_PER_S < diag.worst_root
    assert np.count_nonzero(auto.Kdq - np.diag(np.diag(auto.Kdq))) > 0 and np.count_nonzero(auto.Kq) == 4
