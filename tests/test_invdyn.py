"""invdyn core: analytic postures, the chair, consistency of activations, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from sitstand_cli.constants import GRAVITY_M_S2
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.dynamics.invdyn import check_segment_lengths, inverse_dynamics
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.muscles import force_affine, load_muscle_params, muscle_torques
from sitstand_cli.model.segments import table1

SEG = table1()
MP = load_muscle_params()


def _static(theta: np.ndarray, n: int = 5):
    th = np.repeat(theta[None], n, axis=0)
    return th, np.zeros_like(th), np.zeros_like(th)


def test_static_posture_gives_gravity_torques() -> None:
    # standing upright: every CoM straight above its joint → no gravity torque
    th, dth, ddth = _static(np.array([np.pi / 2, 0, 0, 0]))
    res = inverse_dynamics(np.arange(5) * 1e-3, th, dth, ddth, np.zeros((5, 2)), np.zeros((5, 13)), SEG, MP)
    np.testing.assert_allclose(res.torque_joint, 0.0, atol=1e-9)
    # leaning: torque at joint k = g Σ_{i≥k} m_i (x_com_i − x_joint_k), computed by hand
    theta = np.array([1.4, 0.3, -0.6, -0.2])
    th, dth, ddth = _static(theta, 3)
    res = inverse_dynamics(np.arange(3) * 1e-3, th, dth, ddth, np.zeros((3, 2)), np.zeros((3, 13)), SEG, MP)
    q = np.cumsum(theta)
    joints = np.vstack([[0, 0], np.cumsum(SEG.length_m[:, None] * np.c_[np.cos(q), np.sin(q)], axis=0)])
    com = joints[:4] + SEG.com_m[:, None] * np.c_[np.cos(q), np.sin(q)]
    expected = [GRAVITY_M_S2 * sum(SEG.mass_kg[i] * (com[i, 0] - joints[k, 0]) for i in range(k, 4)) for k in range(4)]
    np.testing.assert_allclose(res.torque_joint[0], expected, rtol=1e-12)


@pytest.mark.filterwarnings("ignore:invdyn. reserve torques needed")  # a made-up seat force; only T matters
def test_chair_held_still_gives_g_minus_phi() -> None:
    theta = np.array([np.pi / 2, np.pi / 2, -np.pi / 2, 0.1])  # seated
    th, dth, ddth = _static(theta, 4)
    force = np.tile([12.0, 500.0], (4, 1))
    res = inverse_dynamics(np.arange(4) * 1e-3, th, dth, ddth, force, np.zeros((4, 13)), SEG, MP)
    expected = sk.gravity_torques(th, SEG) - np.einsum("tdk,td->tk", sk.hip_jacobian(th, SEG), force)
    np.testing.assert_allclose(res.torque_joint, expected, rtol=1e-12, atol=1e-9)


def test_activations_that_produce_the_torques_are_kept() -> None:
    rng = np.random.default_rng(3)
    T = 50
    theta = np.array([np.pi / 2 - 0.1, 0.6, -0.5, -0.1]) + 0.05 * rng.standard_normal((T, 4))
    dtheta = 0.2 * rng.standard_normal((T, 4))
    m = rng.uniform(0.1, 0.6, (T, 13))
    a, b = force_affine(theta, dtheta, MP)
    target = muscle_torques(a * m + b, MP) - 10.0 * dtheta  # T_JNT such that T_JNT + Bθ̇ = A F(m)
    # choose the seat force / accelerations so that T_JNT equals target: solve for ddtheta
    ddtheta = sk.forward_dynamics(theta, dtheta, target, SEG)
    res = inverse_dynamics(np.arange(T) * 1e-3, theta, dtheta, ddtheta, np.zeros((T, 2)), m, SEG, MP, viscosity=10.0)
    np.testing.assert_allclose(res.torque_joint, target, atol=1e-8)
    np.testing.assert_allclose(res.activation, m, atol=1e-9)
    assert np.all(res.reserve == 0.0)


def test_impossible_torque_needs_reserve_and_says_so() -> None:
    th, dth, ddth = _static(np.array([np.pi / 2, 0.2, -0.2, 0.0]), 3)
    ddth[:, 1] = 3000.0  # an absurd knee acceleration
    with pytest.warns(SitstandWarning, match="reserve torques needed"):
        res = inverse_dynamics(np.arange(3) * 1e-3, th, dth, ddth, np.zeros((3, 2)), np.zeros((3, 13)), SEG, MP)
    assert np.all(np.abs(res.reserve).max(axis=1) > 10)
    assert res.summary["reserve"]["samples_with_reserve"] == 3


def test_foot_force_check_matches_model() -> None:
    th, dth, ddth = _static(np.array([np.pi / 2, 0.0, 0.0, 0.0]), 4)
    mass = SEG.mass_kg.sum() / (1 - 2 * 0.0137)
    foot = np.tile([0.0, mass * GRAVITY_M_S2], (4, 1))
    res = inverse_dynamics(np.arange(4) * 1e-3, th, dth, ddth, np.zeros((4, 2)), np.zeros((4, 13)), SEG, MP,
                           body_mass_kg=mass, foot_force=foot)
    assert res.summary["foot_force_check"]["rms_n"]["Fz"] == pytest.approx(0.0, abs=1e-9)


def test_nan_samples_skipped_and_counted() -> None:
    th, dth, ddth = _static(np.array([np.pi / 2, 0.1, -0.1, 0.0]), 6)
    th[2] = np.nan
    with pytest.warns(SitstandWarning, match="1 of 6 samples skipped"):
        res = inverse_dynamics(np.arange(6) * 1e-3, th, dth, ddth, np.zeros((6, 2)), np.zeros((6, 13)), SEG, MP)
    assert not res.valid[2] and res.valid.sum() == 5
    assert np.isnan(res.torque_joint[2]).all() and np.isfinite(res.torque_joint[3]).all()
    th[:] = np.nan
    with pytest.raises(SitstandError, match="every sample has NaN"):
        inverse_dynamics(np.arange(6) * 1e-3, th, dth, ddth, np.zeros((6, 2)), np.zeros((6, 13)), SEG, MP)


def test_no_seat_force_is_an_error() -> None:
    th, dth, ddth = _static(np.array([np.pi / 2, 0, 0, 0]), 2)
    with pytest.raises(SitstandError, match="invdyn needs the seat force"):
        inverse_dynamics(np.arange(2) * 1e-3, th, dth, ddth, None, np.zeros((2, 13)), SEG, MP)


def test_segment_length_mismatch_warns_with_figures() -> None:
    notes = check_segment_lengths(SEG, np.array([0.5, 0.52, 0.1, 0.7]))
    assert len(notes) == 1 and "thigh: model length 0.400 m vs measured 0.520 m (-23 %" in notes[0]
