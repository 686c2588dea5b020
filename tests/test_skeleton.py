"""The 4-link skeleton against independent references: pinocchio's RNEA, a Newton–Euler
recursion written here, analytic pendulums, finite differences and energy conservation."""

from __future__ import annotations

import numpy as np
import pytest

from sitstand_cli.constants import GRAVITY_M_S2
from sitstand_cli.errors import SitstandError
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams, de_leva, segment_params, table1

SEG = table1()
RNG_SEED = 20240605


def random_states(n: int, seed: int = RNG_SEED):
    rng = np.random.default_rng(seed)
    theta = np.array([np.pi / 2, 0.8, -0.8, -0.3]) + rng.uniform(-1.2, 1.2, (n, 4))
    dtheta = rng.uniform(-4, 4, (n, 4))
    ddtheta = rng.uniform(-20, 20, (n, 4))
    hip_force = rng.uniform(-300, 600, (n, 2))
    return theta, dtheta, ddtheta, hip_force


# ------------------------------------------------------------------------------------------
# Independent reference 1: recursive Newton–Euler, written from free-body diagrams


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def newton_euler(theta, dtheta, ddtheta, seg: SegmentParams, hip_force=None):
    """Joint torques and ankle reaction of one sample by a plain-Python Newton–Euler recursion.

    Outward pass: angular velocity/acceleration of each segment and the linear acceleration of
    its joints and CoM. Inward pass: force F_k and torque τ_k exerted by segment k−1 (ground for
    k = 1) on segment k. The hip force acts on the thigh's upper end.
    """
    L, Lg, m, inertia = seg.length_m, seg.com_m, seg.mass_kg, seg.inertia_kgm2
    g = np.array([0.0, -GRAVITY_M_S2])
    w = al = 0.0
    p = np.zeros(2)
    a_p = np.zeros(2)
    pos, com, a_com, alpha = [], [], [], []
    for k in range(4):
        w += dtheta[k]
        al += ddtheta[k]
        q = sum(theta[: k + 1])
        e = np.array([np.cos(q), np.sin(q)])
        n = np.array([-np.sin(q), np.cos(q)])
        pos.append(p.copy())
        com.append(p + Lg[k] * e)
        a_com.append(a_p + Lg[k] * (al * n - w**2 * e))
        alpha.append(al)
        a_p = a_p + L[k] * (al * n - w**2 * e)
        p = p + L[k] * e
    pos.append(p.copy())
    f_ext = np.zeros(2) if hip_force is None else np.asarray(hip_force, float)
    f_up = np.zeros(2)  # force of segment k on segment k+1
    t_up = 0.0
    tau = np.zeros(4)
    for k in range(3, -1, -1):
        ext = f_ext if k == 1 else np.zeros(2)
        # m a = F_k − F_(k+1) + m g + ext
        f_k = m[k] * (a_com[k] - g) + f_up - ext
        # I α = τ_k − τ_(k+1) + (p_k − c)×F_k + (p_(k+1) − c)×(−F_(k+1)) + (p_(k+1) − c)×ext
        r_lo = pos[k] - com[k]
        r_hi = pos[k + 1] - com[k]
        t_k = inertia[k] * alpha[k] + t_up - _cross(r_lo, f_k) + _cross(r_hi, f_up) - _cross(r_hi, ext)
        tau[k] = t_k
        f_up, t_up = f_k, t_k
    return tau, f_up


def test_inverse_dynamics_matches_newton_euler():
    th, dth, ddth, f = random_states(200)
    tau = sk.inverse_dynamics(th, dth, ddth, SEG, hip_force=f)
    fa = sk.ankle_reaction(th, dth, ddth, SEG, hip_force=f)
    for i in range(len(th)):
        ref_tau, ref_f = newton_euler(th[i], dth[i], ddth[i], SEG, f[i])
        np.testing.assert_allclose(tau[i], ref_tau, rtol=1e-9, atol=1e-9 * np.abs(ref_tau).max())
        np.testing.assert_allclose(fa[i], ref_f, rtol=1e-9, atol=1e-9 * np.abs(ref_f).max())


def test_inverse_dynamics_matches_newton_euler_de_leva():
    seg = de_leva(77.0, [0.43, 0.42, 0.12, 0.52])
    th, dth, ddth, _ = random_states(50, seed=3)
    tau = sk.inverse_dynamics(th, dth, ddth, seg)
    for i in range(len(th)):
        ref, _ = newton_euler(th[i], dth[i], ddth[i], seg)
        np.testing.assert_allclose(tau[i], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


# ------------------------------------------------------------------------------------------
# Independent reference 2: pinocchio RNEA on a planar chain in the x–z plane


def pinocchio_chain(seg: SegmentParams):
    pin = pytest.importorskip("pinocchio", reason="pinocchio (pin) not installed: second reference skipped")
    model = pin.Model()
    axis = np.array([0.0, -1.0, 0.0])  # rotation about −y turns x towards z (CCW in the x–z plane)
    parent = 0
    for k in range(4):
        placement = pin.SE3.Identity()
        if k > 0:
            placement.translation = np.array([seg.length_m[k - 1], 0.0, 0.0])
        jid = model.addJoint(parent, pin.JointModelRevoluteUnaligned(axis), placement, f"j{k}")
        inertia = pin.Inertia(
            float(seg.mass_kg[k]), np.array([seg.com_m[k], 0.0, 0.0]), np.eye(3) * seg.inertia_kgm2[k]
        )
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        parent = jid
    model.gravity.linear = np.array([0.0, 0.0, -GRAVITY_M_S2])
    return pin, model, model.createData()


@pytest.mark.parametrize("seg", [table1(), de_leva(70.0, [0.45, 0.40, 0.11, 0.55], "female")], ids=["table1", "de_leva"])
def test_inverse_dynamics_matches_pinocchio(seg):
    pin, model, data = pinocchio_chain(seg)
    th, dth, ddth, _ = random_states(300, seed=11)
    tau = sk.inverse_dynamics(th, dth, ddth, seg)
    M = sk.mass_matrix(th, seg)
    worst = 0.0
    for i in range(len(th)):
        ref = pin.rnea(model, data, th[i], dth[i], ddth[i])
        scale = np.abs(ref).max()
        worst = max(worst, np.abs(tau[i] - ref).max() / scale)
        M_ref = pin.crba(model, data, th[i])
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        np.testing.assert_allclose(M[i], M_ref, rtol=1e-9, atol=1e-12)
    assert worst < 1e-9


def test_ankle_reaction_matches_pinocchio_joint_force():
    pin, model, data = pinocchio_chain(SEG)
    th, dth, ddth, _ = random_states(20, seed=5)
    fa = sk.ankle_reaction(th, dth, ddth, SEG)
    for i in range(len(th)):
        pin.rnea(model, data, th[i], dth[i], ddth[i])
        pin.forwardKinematics(model, data, th[i])  # rnea does not fill data.oMi
        # data.f[1]: spatial force transmitted by joint 1 to the shank, in the shank frame
        f_local = data.f[1].linear
        R = data.oMi[1].rotation
        f_world = R @ f_local
        np.testing.assert_allclose(fa[i], f_world[[0, 2]], rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------------------------------
# Analytic cases


def test_static_single_pendulum_is_m_g_d():
    seg = SegmentParams([0.5, 0.4, 0.1, 0.7], [5.0, 0, 0, 0], [0.2, 0.1, 0.05, 0.3], [0.1, 0, 0, 0])
    for q1 in np.linspace(0.1, 3.0, 7):
        th = np.array([q1, 0.3, -0.5, 0.2])
        tau = sk.inverse_dynamics(th, np.zeros(4), np.zeros(4), seg)[0]
        np.testing.assert_allclose(tau, [5.0 * GRAVITY_M_S2 * 0.2 * np.cos(q1), 0, 0, 0], atol=1e-12)


def test_static_hat_only_torque_at_every_joint():
    # only HAT has mass: every joint holds m g times the horizontal distance of HAT's CoM
    seg = SegmentParams([0.5, 0.4, 0.1, 0.7], [0, 0, 0, 40.0], [0.2, 0.1, 0.05, 0.3], [0, 0, 0, 1.0])
    th = np.array([1.4, 0.6, -1.0, -0.2])
    tau = sk.inverse_dynamics(th, np.zeros(4), np.zeros(4), seg)[0]
    joints = sk.joint_positions(th, seg)[0]
    com = sk.com_positions(th, seg)[0, 3]
    expected = 40.0 * GRAVITY_M_S2 * (com[0] - joints[:4, 0])
    np.testing.assert_allclose(tau, expected, rtol=1e-12)


def test_upright_standing_needs_no_torque():
    tau = sk.inverse_dynamics(sk_stand(), np.zeros(4), np.zeros(4), SEG)
    np.testing.assert_allclose(tau, 0.0, atol=1e-12)


def sk_stand():
    return np.array([np.pi / 2, 0.0, 0.0, 0.0])


def test_kinematics_angles_round_trip_and_positions():
    th, *_ = random_states(10)
    np.testing.assert_allclose(sk.joint_angles(sk.absolute_angles(th)), th, atol=1e-15)
    p = sk.joint_positions(th, SEG)
    seglen = np.linalg.norm(np.diff(p, axis=1), axis=2)
    np.testing.assert_allclose(seglen, np.broadcast_to(SEG.length_m, seglen.shape), rtol=1e-12)
    q = sk.absolute_angles(th)
    np.testing.assert_allclose(np.arctan2(*np.diff(p, axis=1)[..., ::-1].transpose(2, 0, 1)), np.angle(np.exp(1j * q)), atol=1e-12)
    # SPEC §3 seated pose: θ ≈ (90°, 90°, −90°, 0): thigh horizontal, hip behind the knee
    seated = sk.joint_positions(np.deg2rad([90, 90, -90, 0]), SEG)[0]
    np.testing.assert_allclose(seated[2], [-0.4, 0.5], atol=1e-12)
    np.testing.assert_allclose(seated[4], [-0.4, 1.3], atol=1e-12)
    np.testing.assert_allclose(sk.body_com(sk_stand(), SEG)[0], [0, (4.8 * .15 + 9.6 * .66 + 17.6 * .91 + 48 * 1.14) / 80], atol=1e-12)


def test_forward_dynamics_inverts_inverse_dynamics():
    th, dth, ddth, f = random_states(500, seed=7)
    tau = sk.inverse_dynamics(th, dth, ddth, SEG, hip_force=f)
    back = sk.forward_dynamics(th, dth, tau, SEG, hip_force=f)
    np.testing.assert_allclose(back, ddth, rtol=1e-9, atol=1e-9)


def test_gravity_and_bias_terms_match_lagrangian_finite_differences():
    th, dth, _, _ = random_states(5, seed=9)
    h = 1e-6
    for i in range(len(th)):
        # g = ∂V/∂θ (central differences of the energy at zero velocity)
        g_fd = np.array([
            (sk.energy(th[i] + h * e, np.zeros(4), SEG) - sk.energy(th[i] - h * e, np.zeros(4), SEG))[0] / (2 * h)
            for e in np.eye(4)
        ])
        np.testing.assert_allclose(sk.gravity_torques(th[i], SEG)[0], g_fd, rtol=1e-6, atol=1e-6)
        # h = Ṁ θ̇ − ∂T/∂θ
        M = lambda t: sk.mass_matrix(t, SEG)[0]
        Mdot = (M(th[i] + h * dth[i]) - M(th[i] - h * dth[i])) / (2 * h)
        dT = np.array([(dth[i] @ (M(th[i] + h * e) - M(th[i] - h * e)) @ dth[i]) / (4 * h) for e in np.eye(4)])
        np.testing.assert_allclose(sk.bias_forces(th[i], dth[i], SEG)[0], Mdot @ dth[i] - dT, rtol=1e-6, atol=1e-5)


def rk4(f, x0, dt, n):
    x = x0.copy()
    out = [x.copy()]
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.array(out)


def _free_motion(x):
    th, dth = x[:4], x[4:]
    return np.concatenate([dth, sk.forward_dynamics(th, dth, np.zeros(4), SEG)[0]])


def _relative_drift(traj):
    e = sk.energy(traj[:, :4], traj[:, 4:], SEG)
    return np.abs(e - e[0]).max() / np.abs(e).max()


def test_energy_is_conserved_without_torques():
    # the chain hanging below the ankle and swinging with large amplitude (no chair, no torques)
    x0 = np.concatenate([np.deg2rad([-90.0 + 50.0, 30.0, -40.0, 25.0]), [1.0, -2.0, 2.0, 1.0]])
    traj = rk4(_free_motion, x0, 1e-3, 1000)
    swing = np.ptp(traj[:, :4], axis=0)
    assert swing.min() > 0.3  # every joint really moves during the second (rad)
    drift = _relative_drift(traj)
    assert drift < 1e-6, drift


def test_energy_error_of_a_violent_fall_shrinks_with_rk4_order():
    # falling for 1 s from a seated lean the light pelvis whips at > 100 rad/s: the drift at 1 ms
    # is ~6e-5, and it must shrink ~16x when the step halves (4th order), i.e. it is integration
    # error of RK4, not a modelling error
    x0 = np.concatenate([np.deg2rad([80.0, 40.0, -50.0, -20.0]), [0.5, -1.0, 1.0, 0.5]])
    d1 = _relative_drift(rk4(_free_motion, x0, 1e-3, 1000))
    d2 = _relative_drift(rk4(_free_motion, x0, 5e-4, 2000))
    assert 1e-6 < d1 < 1e-3 and 10.0 < d1 / d2 < 22.0, (d1, d2)


# ------------------------------------------------------------------------------------------
# Jacobians and the chair


@pytest.mark.parametrize("joint", range(5))
def test_point_jacobian_against_finite_differences(joint):
    th, *_ = random_states(8, seed=joint)
    J = sk.point_jacobian(th, SEG, joint)
    h = 1e-6
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        fd = (sk.joint_positions(th + e, SEG)[:, joint] - sk.joint_positions(th - e, SEG)[:, joint]) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, atol=1e-8)
    np.testing.assert_array_equal(sk.hip_jacobian(th, SEG), sk.point_jacobian(th, SEG, 2))
    # velocities consistent with the Jacobian
    dth = np.random.default_rng(1).normal(size=th.shape)
    np.testing.assert_allclose(sk.joint_velocities(th, dth, SEG)[:, joint], np.einsum("tdk,tk->td", J, dth), atol=1e-12)


def test_chair_force_zero_above_height_and_never_negative():
    chair = sk.ChairParams()
    rng = np.random.default_rng(2)
    th = np.array([np.pi / 2, 0, 0, 0]) + rng.uniform(-1.6, 1.6, (4000, 4))
    dth = rng.uniform(-5, 5, (4000, 4))
    f = sk.chair_force(th, dth, SEG, chair)
    z = sk.joint_positions(th, SEG)[:, 2, 1]
    assert np.all(f[z >= chair.height_m] == 0.0)
    assert np.all(f[:, 1] >= 0.0)
    below = z < chair.height_m
    assert below.sum() > 500 and (f[below, 1] > 0).sum() > 200 and (f[below, 1] == 0).sum() > 20
    # spring-damper values where it pushes
    v = sk.joint_velocities(th, dth, SEG)[:, 2]
    fz = chair.k_z_n_per_m * (chair.height_m - z) - chair.c_z_ns_per_m * v[:, 1]
    push = below & (fz > 0)
    np.testing.assert_allclose(f[push, 1], fz[push], rtol=1e-12)
    np.testing.assert_allclose(f[below, 0], -chair.c_x_ns_per_m * v[below, 0], rtol=1e-12)


def test_chair_torque_is_virtual_work_of_the_hip_force():
    th, dth, *_ = random_states(50, seed=4)
    th[:, 1] = np.pi / 2 + np.abs(th[:, 1])  # sit deep so the hip is on the chair
    F = sk.chair_force(th, dth, SEG)
    assert np.count_nonzero(F[:, 1]) > 10
    phi = sk.chair_torques(th, dth, SEG)
    h = 1e-6
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        dp = sk.joint_positions(th + e, SEG)[:, 2] - sk.joint_positions(th - e, SEG)[:, 2]
        np.testing.assert_allclose(phi[:, k], np.sum(F * dp, axis=1) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(sk.external_torques(th, F, SEG), phi, rtol=1e-12, atol=1e-12 * np.abs(phi).max())


def test_inverse_dynamics_subtracts_hip_force():
    th, dth, ddth, f = random_states(30, seed=8)
    full = sk.inverse_dynamics(th, dth, ddth, SEG)
    diff = full - sk.inverse_dynamics(th, dth, ddth, SEG, hip_force=f)
    # a difference of two torques of size |full|: rounding relative to that size
    np.testing.assert_allclose(diff, sk.external_torques(th, f, SEG), rtol=1e-12, atol=1e-13 * np.abs(full).max())


def test_ankle_reaction_static_weight():
    th = np.deg2rad([[85.0, 70.0, -60.0, -10.0]])
    fa = sk.ankle_reaction(th, np.zeros((1, 4)), np.zeros((1, 4)), SEG, hip_force=[[0.0, 300.0]])
    np.testing.assert_allclose(fa[0], [0.0, 80.0 * GRAVITY_M_S2 - 300.0], rtol=1e-12, atol=1e-10)


# ------------------------------------------------------------------------------------------
# Input checking and parameter presets


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_state_raises(bad):
    th, dth, ddth, _ = random_states(5)
    th[3, 2] = bad
    with pytest.raises(SitstandError, match="theta has non-finite values.*sample 3"):
        sk.inverse_dynamics(th, dth, ddth, SEG)
    dth2 = dth.copy()
    dth2[0, 0] = bad
    with pytest.raises(SitstandError, match="dtheta"):
        sk.forward_dynamics(random_states(5)[0], dth2, np.zeros((5, 4)), SEG)
    with pytest.raises(SitstandError, match="force_at_hip"):
        sk.external_torques(random_states(5)[0], np.full((5, 2), bad), SEG)


def test_wrong_shapes_raise():
    with pytest.raises(SitstandError, match=r"shape \(T, 4\)"):
        sk.joint_positions(np.zeros((3, 5)), SEG)
    with pytest.raises(SitstandError, match="same number of samples"):
        sk.bias_forces(np.zeros((3, 4)), np.zeros((4, 4)), SEG)


def test_table1_values():
    s = segment_params("table1")
    np.testing.assert_array_equal(s.length_m, [0.5, 0.4, 0.1, 0.7])
    np.testing.assert_array_equal(s.mass_kg, [4.8, 9.6, 17.6, 48.0])
    np.testing.assert_array_equal(s.com_m, [0.15, 0.16, 0.01, 0.14])
    np.testing.assert_array_equal(s.inertia_kgm2, [0.04, 0.13, 0.05, 3.55])
    assert s.total_mass_kg == pytest.approx(80.0)


# de Leva 1996 Table 4 without the feet: male 6.94 + 43.46 + 2(2.71 + 1.62 + 0.61) + 2(14.16 + 4.33)
# = 97.26 %; female 6.68 + 42.57 + 2(2.55 + 1.38 + 0.56) + 2(14.78 + 4.81) = 97.41 % (the female
# column sums to 99.99 %, not 100 %)
@pytest.mark.parametrize(("sex", "share"), [("male", 0.9726), ("female", 0.9741)])
def test_de_leva_sums_to_body_mass_without_feet(sex, share):
    s = segment_params(f"de_leva_{sex}", body_mass_kg=77.0, lengths_m=[0.43, 0.42, 0.1, 0.5])
    assert s.total_mass_kg == pytest.approx(77.0 * share, rel=1e-12)
    m = 77.0
    shank, thigh = (0.0433, 0.1416) if sex == "male" else (0.0481, 0.1478)
    np.testing.assert_allclose(s.mass_kg[:2], [2 * shank * m, 2 * thigh * m], rtol=1e-12)
    assert 0 < s.com_m[0] < 0.43 and 0 < s.com_m[1] < 0.42 and 0 < s.com_m[3] < 0.5
    # male shank CoM at 44.59 % from the knee = 55.41 % from the ankle (de Leva 1996 Table 4)
    if sex == "male":
        assert s.com_m[0] == pytest.approx(0.5541 * 0.43)
        assert s.inertia_kgm2[1] == pytest.approx(2 * 0.1416 * m * (0.329 * 0.42) ** 2)


def test_segment_params_errors():
    with pytest.raises(SitstandError, match="needs body_mass_kg"):
        segment_params("de_leva")
    with pytest.raises(SitstandError, match="invalid value"):
        segment_params("dempster")
    with pytest.raises(SitstandError, match="lengths_m"):
        de_leva(70.0, [0.4, 0.4, 0.1])
    with pytest.raises(SitstandError, match="mass_kg"):
        SegmentParams([1, 1, 1, 1], [1, -1, 1, 1], [0, 0, 0, 0], [0, 0, 0, 0])
