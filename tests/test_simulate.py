"""Forward simulation (SPEC §9): the compiled kernel against the tested model functions, the RK4
order, energy, the delayed PID term by term, the chair, the stable vs the paper preset,
divergence handling, batching, sweeps and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from sitstand_cli import simulate as sm
from sitstand_cli.constants import GRAVITY_M_S2
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import table1

SEG = table1()
MP = mu.load_muscle_params()
SEAT = np.deg2rad([95.0, 90.0, -95.0, -5.0])
STAND = np.deg2rad([90.0, 0.0, 0.0, 0.0])
ENGINES = ["numba", "numpy"] if sm.numba_available() else ["numpy"]
needs_numba = pytest.mark.skipif(not sm.numba_available(), reason="numba not installed")


def sts_target(n: int, dt: float = 1e-3, ta: float = 0.5, tb: float = 1.7):
    """Smooth sit-to-stand joint trajectory: SEAT → STAND, minimum-jerk from ta to tb."""
    t = np.arange(n) * dt
    u = np.clip((t - ta) / (tb - ta), 0.0, 1.0)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    ds = (30 * u**2 - 60 * u**3 + 30 * u**4) / (tb - ta)
    dds = (60 * u - 180 * u**2 + 120 * u**3) / (tb - ta) ** 2
    d = STAND - SEAT
    return SEAT + d * s[:, None], d * ds[:, None], d * dds[:, None]


def sts_problem(n: int, *, preset: str = "stable", chair_height_m: float = 0.51, act_level: float = 0.2):
    """The smooth sit-to-stand target with its exact inverse-dynamics feed-forward.

    Returns (θ, θ̇, keyword arguments of simulate). The chair sits at 0.51 m so the seated hip
    (0.463 m) sinks in and the chair carries weight until seat-off.
    """
    th, dth, ddth = sts_target(n)
    chair = sk.ChairParams(height_m=chair_height_m)
    act = np.tile(np.linspace(0.0, act_level, 13), (n, 1))
    ff = sm.inverse_dynamics_feedforward(th, dth, ddth, SEG, chair=chair, viscosity=sm.PRESETS[preset].viscosity,
                                         muscles=MP, activation=act)
    kw = dict(q_target=np.cumsum(th, 1), dq_target=np.cumsum(dth, 1), activation=act, tau_ff=ff, chair=chair,
              muscles=MP, preset=preset)
    return th, dth, kw


def free(**kw):
    """Keyword set for the bare chain: no muscles, chair, controller or viscosity."""
    base = dict(muscles=None, chair=None, viscosity=0.0)
    base.update(kw)
    return base


# ------------------------------------------------------------------------------------------
# the compiled kernel's closed-form dynamics against the vectorised model


@needs_numba
def test_kernel_dynamics_match_model_functions():
    from sitstand_cli.simulate import _simkernel as kern

    rng = np.random.default_rng(7)
    n = 300
    th = SEAT + rng.uniform(-0.8, 0.8, (n, 4))
    dth = rng.uniform(-4, 4, (n, 4))
    m = rng.uniform(0, 1, (n, 13))
    ff = rng.uniform(-100, 100, (n, 4))
    tpos = rng.uniform(-100, 100, (n, 4))
    B = np.array([3.0, 5.0, 7.0, 11.0])
    chair = sk.ChairParams(height_m=0.5)
    P, bg = sm._coefficients(SEG)
    _, R, Rn, Rv, fmax = sm._muscle_arrays(MP)
    a, b = mu.force_affine(th, dth, MP)
    tmus_ref = (a * m + b) @ MP.moment_arm_m.T
    fch_ref = sk.chair_force(th, dth, SEG, chair)
    assert 50 < (fch_ref[:, 1] > 0).sum() < n - 50  # both contact and no contact are exercised
    tau = tmus_ref + tpos - B * dth + ff
    dd_ref = sk.forward_dynamics(th, dth, tau, SEG, hip_force=fch_ref)
    tch_ref = sk.chair_torques(th, dth, SEG, chair)
    for i in range(n):
        dd, tm, tv, fch, tch = kern.eval_rhs(
            th[i], dth[i], m[i], ff[i], tpos[i], B, True, R, Rn, Rv, fmax, np.array(mu.THETA_STAND), P,
            np.array(SEG.inertia_kgm2), bg, np.array(SEG.length_m), True, 0.5, chair.k_z_n_per_m,
            chair.c_x_ns_per_m, chair.c_z_ns_per_m)
        np.testing.assert_allclose(tm, tmus_ref[i], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(tv, -B * dth[i], rtol=1e-12, atol=0)
        np.testing.assert_allclose(fch, fch_ref[i], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(tch, tch_ref[i], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(dd, dd_ref[i], rtol=1e-10, atol=1e-9)


def _full_config(S: int, T: int):
    """Every feature at once, different per simulation, stable preset (nothing diverges)."""
    rng = np.random.default_rng(3)
    th0 = SEAT + rng.normal(0, 0.03, (S, 4))
    th, dth, _ = sts_target(T)
    q = np.cumsum(th, 1)
    qt = q[None] + 0.05 * np.sin(np.arange(T)[:, None] * 1e-3 * 5 + rng.uniform(0, 6, (S, 1, 4)))
    dqt = np.gradient(qt, 1e-3, axis=1)
    return th0, dict(
        q_target=qt, dq_target=dqt, activation=rng.uniform(0, 0.4, (S, T, 13)),
        tau_ff=rng.normal(0, 10, (T, 4)), chair_height_m=np.linspace(0.5, 0.55, S),
        delay_s=np.linspace(0.02, 0.1, S).round(3), integral_window_s=0.03, kp_scale=np.linspace(0.5, 1.0, S),
        kd_scale=np.linspace(1.0, 0.5, S), activation_scale=np.linspace(0.8, 1.2, S))


@needs_numba
@pytest.mark.parametrize("pos_mode", ["joint", "generalised"])
def test_numba_engine_equals_numpy_reference(pos_mode):
    th0, kw = _full_config(3, 401)
    a = sm.simulate(th0, np.zeros(4), engine="numba", pos_mode=pos_mode, **kw)
    b = sm.simulate(th0, np.zeros(4), engine="numpy", pos_mode=pos_mode, **kw)
    assert not a.diverged.any() and not b.diverged.any()
    assert np.abs(a.t_pos).max() > 10 and np.abs(a.t_chair).max() > 10 and np.abs(a.t_mus).max() > 10
    for name in ("theta", "dtheta"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-9)
    for name in ("t_mus", "t_pos", "t_vis", "t_chair", "t_ff", "chair_force_n"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * max(1.0, np.abs(y).max()))


@pytest.mark.parametrize("engine", ENGINES)
def test_batch_equals_single_runs(engine):
    T = 401 if engine == "numba" else 151
    th0, kw = _full_config(3, T)
    batch = sm.simulate(th0, np.zeros(4), engine=engine, **kw)
    for i in range(3):
        one = {k: (v[i] if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == 3 else v) for k, v in kw.items()}
        single = sm.simulate(th0[i], np.zeros(4), engine=engine, **one)
        for name in ("theta", "dtheta", "t_pos", "t_mus", "chair_force_n"):
            # the same arithmetic in another batch shape: equal to rounding, relative to the
            # quantity's scale (torques and forces are O(100), angles O(1))
            x, y = getattr(single, name)[0], getattr(batch, name)[i]
            np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(y).max()))


# ------------------------------------------------------------------------------------------
# integrator and conservation


def _final_state(dt: float, duration: float = 0.3, engine: str = ENGINES[0]):
    n = int(round(duration / dt)) + 1
    th0 = np.deg2rad([-90.0 + 40.0, 30.0, -40.0, 25.0])  # hanging below the ankle, swinging
    act = np.tile(np.linspace(0.0, 0.6, 13), (n, 1))  # smooth, constant muscle drive
    r = sm.simulate(th0, [1.0, -2.0, 2.0, 1.0], n_samples=n, dt_s=dt, activation=act,
                    muscles=MP, chair=None, viscosity=0.0, engine=engine)
    return np.concatenate([r.theta[0, -1], r.dtheta[0, -1]])


def test_rk4_error_falls_16x_when_the_step_halves():
    ref = _final_state(0.25e-3)
    e4 = np.abs(_final_state(4e-3) - ref).max()
    e2 = np.abs(_final_state(2e-3) - ref).max()
    assert 1e-9 < e2 < e4 < 1e-3
    assert 14.0 < e4 / e2 < 18.0, e4 / e2


def test_free_body_falls_and_conserves_energy():
    th0 = STAND + np.deg2rad([-3.0, 2.0, -2.0, 1.0])
    r = sm.simulate(th0, np.zeros(4), n_samples=601, **free())
    assert not r.diverged[0]
    z = r.hip_xz_m[0, :, 1]
    stand_h = SEG.length_m[0] + SEG.length_m[1]
    assert z[0] > 0.99 * stand_h and z[-1] < 0.6 * stand_h  # it falls
    e = sk.energy(r.theta[0], r.dtheta[0], SEG)
    kinetic = e - GRAVITY_M_S2 * sk.com_positions(r.theta[0], SEG)[:, :, 1] @ SEG.mass_kg
    assert kinetic.max() > 300.0  # a real fall (J)
    assert np.abs(e - e[0]).max() / np.abs(e).max() < 1e-6


def test_paths_and_chair_force_match_model_kinematics():
    th, dth, kw = sts_problem(1201)
    r = sm.simulate(th[0], dth[0], **kw)
    assert not r.diverged[0]
    p = sk.joint_positions(r.theta[0], SEG)
    np.testing.assert_allclose(r.hip_xz_m[0], p[:, 2], atol=1e-12)
    np.testing.assert_allclose(r.shoulder_xz_m[0], p[:, 4], atol=1e-12)
    f_ref = sk.chair_force(r.theta[0], r.dtheta[0], SEG, kw["chair"])
    np.testing.assert_allclose(r.chair_force_n[0], f_ref, rtol=1e-10, atol=1e-12 * np.abs(f_ref).max())
    t_ref = sk.chair_torques(r.theta[0], r.dtheta[0], SEG, kw["chair"])
    np.testing.assert_allclose(r.t_chair[0], t_ref, rtol=1e-10, atol=1e-12 * np.abs(t_ref).max())
    np.testing.assert_allclose(r.t_vis[0], -10.0 * r.dtheta[0], rtol=1e-12, atol=1e-13)
    assert r.chair_force_n[0, 0, 1] > 300.0 and r.chair_force_n[0, -1, 1] == 0.0  # seat-off happened


# ------------------------------------------------------------------------------------------
# the posture controller


@pytest.mark.parametrize("dt", [1e-3, 0.5e-3])
def test_step_in_target_gives_no_posture_torque_for_exactly_the_delay(dt):
    n = int(round(0.25 / dt)) + 1
    # a body that sits still (see the chair test) and a target 5° away from t = 0 on
    th0, tau, H = _seated_balance()
    q_t = np.tile(np.cumsum(th0) + np.deg2rad(5.0), (n, 1))
    r = sm.simulate(th0, np.zeros(4), q_target=q_t, dq_target=np.zeros((n, 4)), tau_ff=np.tile(tau, (n, 1)),
                    muscles=None, chair=sk.ChairParams(height_m=H), dt_s=dt, delay_s=0.1)
    d = int(round(0.1 / dt))
    assert np.all(r.t_pos[0, :d] == 0.0)
    assert np.all(np.abs(r.t_pos[0, d]) > 1.0)  # Kp^q · 5° at every joint from t = λ on
    assert r.time_s[d] == pytest.approx(0.1, abs=1e-12)


def test_step_during_motion_is_felt_exactly_one_delay_later():
    th, dth, _ = sts_target(601)
    kw = dict(muscles=MP, activation=np.full((601, 13), 0.1))
    # target = the model's own trajectory (zero error), then a step at t = 0.3 s
    own = sm.simulate(th[0], dth[0], n_samples=601, **kw)
    q_t = np.cumsum(own.theta[0], 1)
    dq_t = np.cumsum(own.dtheta[0], 1)
    q_t[300:] += np.deg2rad(2.0)
    r = sm.simulate(th[0], dth[0], q_target=q_t, dq_target=dq_t, **kw)
    assert np.abs(r.t_pos[0, :400]).max() < 1e-9  # nothing until 0.3 s + λ
    assert np.abs(r.t_pos[0, 400]).min() > 1.0
    np.testing.assert_array_equal(r.theta[0, :401], own.theta[0, :401])


def _expected_t_pos(r, q_t, dq_t, gains, D, W, dt, generalised=False):
    """T_POS from the recorded states by the formula of SPEC §9 (d = per-step increment)."""
    e = np.concatenate([q_t - np.cumsum(r.theta[0], 1), dq_t - np.cumsum(r.dtheta[0], 1)], axis=1)
    T = e.shape[0]
    cum = np.concatenate([np.zeros((1, 8)), np.cumsum(0.5 * dt * (e[1:] + e[:-1]), axis=0)])
    out = np.zeros((T, 4))
    for n in range(D, T):
        b = n - D
        a = max(b - W, 0) if W else 0
        integ = cum[b] - cum[a]
        de = e[b] - e[b - 1] if b >= 1 else np.zeros(8)
        raw = (gains[0] * e[b, :4] + gains[1] * integ[:4] + gains[2] * de[:4]
               + gains[3] * e[b, 4:] + gains[4] * integ[4:] + gains[5] * de[4:])
        out[n] = np.cumsum(raw[::-1])[::-1] if generalised else raw
    return out


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("pos_mode,window", [("joint", None), ("generalised", 0.02)])
def test_posture_torque_term_by_term(engine, pos_mode, window):
    n = 601 if engine == "numba" else 151
    dt = 1e-3
    th, dth, kw = sts_problem(n)
    rng = np.random.default_rng(11)
    gains = sm.TABLE1_GAINS * rng.uniform(0.5, 1.5, (6, 4))
    gains[4] = rng.uniform(1, 5, 4)  # Ki^q̇ (zero in Table 1) exercised too
    gains[5] *= 0.05  # Kd^q̇ small: the table value diverges (SPEC §9)
    q_t = kw.pop("q_target") + np.deg2rad(2.0) * np.sin(np.arange(n)[:, None] * dt * 20)
    dq_t = kw.pop("dq_target") + np.deg2rad(2.0) * 20 * np.cos(np.arange(n)[:, None] * dt * 20)
    r = sm.simulate(th[0], dth[0], q_target=q_t, dq_target=dq_t, gains=gains, delay_s=0.03,
                    integral_window_s=window, pos_mode=pos_mode, engine=engine, **kw)
    assert not r.diverged[0]
    W = 0 if window is None else int(round(window / dt))
    want = _expected_t_pos(r, q_t, dq_t, gains, 30, W, dt, pos_mode == "generalised")
    assert np.abs(want).max() > 10.0
    np.testing.assert_allclose(r.t_pos[0], want, rtol=1e-9, atol=1e-9)
    # the derivative terms alone: Kd times the error increment over one step (not a rate)
    kd_only = np.zeros((6, 4))
    kd_only[2] = 1000.0
    kd_only[5] = 50.0
    r2 = sm.simulate(th[0], dth[0], q_target=q_t, dq_target=dq_t, gains=kd_only, delay_s=0.03, engine=engine, **kw)
    assert not r2.diverged[0]
    e = np.concatenate([q_t - np.cumsum(r2.theta[0], 1), dq_t - np.cumsum(r2.dtheta[0], 1)], axis=1)
    inc = np.diff(e, axis=0)  # inc[j] = e[j + 1] − e[j]; T_POS[n] uses e[n − 30] − e[n − 31]
    assert np.abs(r2.t_pos[0]).max() > 0.1
    np.testing.assert_allclose(r2.t_pos[0, 31:], 1000.0 * inc[:-30, :4] + 50.0 * inc[:-30, 4:], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(r2.t_pos[0, :31], 0.0)  # no increment before the second delayed sample


def test_presets_gains():
    np.testing.assert_array_equal(sm.PRESETS["paper"].gains, sm.TABLE1_GAINS)
    np.testing.assert_array_equal(sm.PRESETS["paper"].viscosity, 0.0)
    np.testing.assert_array_equal(sm.PRESETS["stable"].gains[:5], sm.TABLE1_GAINS[:5])
    np.testing.assert_array_equal(sm.PRESETS["stable"].gains[5], 0.0)
    np.testing.assert_array_equal(sm.PRESETS["stable"].viscosity, 10.0)
    np.testing.assert_array_equal(sm.TABLE1_GAINS[0], [250, 350, 80, 400])
    np.testing.assert_array_equal(sm.TABLE1_GAINS[5], [1500, 1000, 2500, 2500])


# ------------------------------------------------------------------------------------------
# chair


def _seated_balance(share: float = 0.6):
    """Seated pose, chair height with the spring carrying ``share`` of the weight, and the
    joint torque that holds the rest of the body: g(θ) − J_hipᵀ (0, F_z)."""
    th0 = SEAT
    z0 = sk.joint_positions(th0, SEG)[0, 2, 1]
    fz = share * SEG.total_mass_kg * GRAVITY_M_S2
    H = z0 + fz / sk.ChairParams().k_z_n_per_m
    tau = sk.gravity_torques(th0, SEG)[0] - sk.external_torques(th0, [0.0, fz], SEG)[0]
    return th0, tau, H


@pytest.mark.parametrize("engine", ENGINES)
def test_body_sitting_on_the_chair_stays_put(engine):
    th0, tau, H = _seated_balance()
    n = 501 if engine == "numba" else 101
    ff = np.tile(tau, (n, 1))
    r = sm.simulate(th0, np.zeros(4), tau_ff=ff, muscles=None, chair=sk.ChairParams(height_m=H), engine=engine)
    assert np.abs(r.theta[0] - th0).max() < 1e-9
    np.testing.assert_allclose(r.chair_force_n[0], [[0.0, 0.6 * SEG.total_mass_kg * GRAVITY_M_S2]] * n, atol=1e-5)
    # without the chair the same torques let the hip drop
    r2 = sm.simulate(th0, np.zeros(4), tau_ff=ff, muscles=None, chair=None, engine=engine)
    drop = r2.hip_xz_m[0, 0, 1] - r2.hip_xz_m[0, -1, 1]
    assert drop > (0.02 if engine == "numba" else 0.001)


# ------------------------------------------------------------------------------------------
# stability: the stable preset tracks, the paper's literal configuration diverges


def _tracking_run(preset: str):
    th, dth, kw = sts_problem(2001, preset=preset)
    return sm.simulate(th[0], dth[0], **kw), th


@needs_numba
def test_stable_preset_tracks_and_stands_up():
    r, th = _tracking_run("stable")
    assert not r.diverged[0]
    err = sm.tracking_errors(r, th)
    assert np.all(err.theta_rms_deg < 1.0), err.theta_rms_deg
    assert sm.stood_up(r).stood_up[0]


@needs_numba
def test_paper_preset_diverges_about_one_second_in():
    with pytest.warns(SitstandWarning, match="diverged at t = 1"):
        r, _ = _tracking_run("paper")
    assert r.diverged[0]
    assert 0.9 < r.diverged_time_s[0] < 1.4
    v = sm.stood_up(r)
    assert not v.stood_up[0] and v.reason[0].startswith("diverged")


# ------------------------------------------------------------------------------------------
# divergence


@pytest.mark.parametrize("engine", ENGINES)
def test_divergence_stops_that_simulation_only(engine):
    n = 301
    ff = np.zeros((2, n, 4))
    ff[1, :, 2] = 3000.0  # a violent hip torque on simulation 1
    th0 = np.tile(STAND, (2, 1))
    with pytest.warns(SitstandWarning, match="simulation 1 of 2 diverged"):
        r = sm.simulate(th0, np.zeros(4), tau_ff=ff + sk.gravity_torques(STAND, SEG), muscles=None, engine=engine)
    assert r.diverged.tolist() == [False, True]
    k = int(r.n_valid[1])
    assert 0 < k < n
    assert r.diverged_time_s[1] == pytest.approx(r.time_s[k])
    assert r.diverged_joint[1] in (2, 3) and "|dtheta| > 100" in r.diverged_reason[1]
    assert np.abs(r.dtheta[1, k - 1]).max() <= 100.0
    assert r.valid[1, :k].all() and not r.valid[1, k:].any() and r.valid[0].all()
    for name in ("theta", "dtheta", "t_mus", "t_pos", "t_vis", "t_chair", "t_ff", "chair_force_n", "hip_xz_m"):
        x = getattr(r, name)
        assert np.isfinite(x[r.valid]).all() and np.isnan(x[~r.valid]).all()
    one = r.sim(-1)
    assert one.n_samples == k and one.time_s[-1] < r.diverged_time_s[1]
    assert all(np.isfinite(getattr(one, name)).all() for name in ("theta", "dtheta", "t_pos", "shoulder_xz_m"))
    assert one.warnings and one.warnings[0].startswith("simulation 1 ")
    # the healthy simulation is unaffected (stays standing on its gravity feed-forward)
    assert np.abs(r.theta[0] - STAND).max() < 1e-6
    assert r.config["engine"] == engine


def test_non_finite_state_is_reported():
    # an absurd torque overflows within one step → non-finite state
    ff = np.zeros((11, 4))
    ff[:, 3] = 1e300
    with pytest.warns(SitstandWarning, match="non-finite state at the"):
        r = sm.simulate(STAND, np.zeros(4), tau_ff=ff, muscles=None)
    assert r.diverged[0] and r.n_valid[0] == 1 and r.diverged_time_s[0] == pytest.approx(1e-3)


# ------------------------------------------------------------------------------------------
# evaluation helpers


def test_tracking_errors_shares_and_verdict():
    n = 501
    tau = sk.gravity_torques(STAND, SEG)[0]
    r = sm.simulate(STAND, np.zeros(4), tau_ff=np.tile(tau, (n, 1)), muscles=None, chair=None,
                    q_target=np.tile(np.cumsum(STAND), (n, 1)), dq_target=np.zeros((n, 4)))
    err = sm.tracking_errors(r, r.theta[0] + [0.01, -0.02, 0.0, 0.03],
                             chair_force_measured=np.tile([1.0, -2.0], (n, 1)))
    np.testing.assert_allclose(err.theta_rms_rad[0], [0.01, 0.02, 0.0, 0.03], atol=1e-12)
    np.testing.assert_allclose(err.theta_peak_deg[0], np.rad2deg([0.01, 0.02, 0.0, 0.03]), atol=1e-10)
    np.testing.assert_allclose(err.chair_force_rms_n[0], [1.0, 2.0])
    assert err.complete[0]
    sh = sm.torque_shares(r)
    np.testing.assert_allclose(sh.feedforward[0], 1.0, atol=1e-9)  # standing still: all feed-forward
    np.testing.assert_allclose(sh.muscle + sh.posture + sh.viscosity + sh.feedforward, 1.0)
    v = sm.stood_up(r)
    assert v.stood_up[0] and v.reason[0] == "standing" and v.hip_height_ratio[0] == pytest.approx(1.0)
    # a seated body is not standing, and the reason says why
    th0, tau_s, H = _seated_balance()
    rs = sm.simulate(th0, np.zeros(4), tau_ff=np.tile(tau_s, (51, 1)), muscles=None, chair=sk.ChairParams(height_m=H))
    vs = sm.stood_up(rs)
    assert not vs.stood_up[0] and "hip at" in vs.reason[0]


def test_torque_shares_with_muscles_and_controller():
    r, th = _tracking_run("stable") if sm.numba_available() else pytest.skip("slow without numba")
    sh = sm.torque_shares(r)
    total = sh.muscle + sh.posture + sh.viscosity + sh.feedforward
    np.testing.assert_allclose(total, 1.0)
    assert np.all(sh.muscle[0, 1:] > 0.1) and np.all(sh.posture[0] < 0.2)
    ot = sh.over_time
    np.testing.assert_allclose((ot["muscle"] + ot["posture"] + ot["viscosity"] + ot["feedforward"])[0], 1.0)


def test_feedforward_reproduces_a_trajectory_open_loop():
    n = 201  # short: the open-loop chain is unstable, so only the first 0.2 s are tracked
    th, dth, ddth = sts_target(n, ta=0.0, tb=0.8)
    ff = sm.inverse_dynamics_feedforward(th, dth, ddth, SEG, chair=None, viscosity=10.0, muscles=MP)
    r = sm.simulate(th[0], dth[0], tau_ff=ff, muscles=MP, chair=None, viscosity=10.0)
    assert np.abs(r.theta[0] - th).max() < 1e-5


# ------------------------------------------------------------------------------------------
# sweeps


def test_parse_sweep():
    name, v = sm.parse_sweep("chair_height_m=0.45:0.60:0.05")
    assert name == "chair_height_m" and v.tolist() == [0.45, 0.5, 0.55, 0.6]
    assert sm.parse_sweep("delay_s=0.05,0.1")[1].tolist() == [0.05, 0.1]
    assert sm.parse_sweep(" viscosity = 5 ")[1].tolist() == [5.0]
    assert sm.parse_sweep("synergy_scale_2=0.5:1.5:0.5")[1].tolist() == [0.5, 1.0, 1.5]


@pytest.mark.parametrize("spec,match", [
    ("chair_height=0.4:0.5:0.05", "unknown parameter 'chair_height'"),
    ("chair_height_m 0.4", "one '='"),
    ("chair_height_m=0.4:0.5", "START:STOP:STEP"),
    ("chair_height_m=0.5:0.4:0.05", "STEP > 0 and STOP"),
    ("chair_height_m=0.4:0.5:0", "STEP > 0"),
    ("kp_scale=a,b", "must be numbers"),
    ("delay_s=-0.1", "≥ 0"),
    ("chair_height_m=0", "> 0"),
    ("kd_scale=1,1", "repeated"),
    ("kd_scale=nan", "finite"),
    ("synergy_scale_0=1", "unknown parameter"),
])
def test_parse_sweep_rejects(spec, match):
    with pytest.raises(SitstandError, match=match) as exc:
        sm.parse_sweep(spec)
    assert "\n" not in str(exc.value)


def test_sweep_grid_and_arguments_run_as_one_batch():
    conds = sm.sweep_grid(["chair_height_m=0.50,0.55", "delay_s=0.05,0.1", ("synergy_scale_1", [0.5, 1.0])])
    assert len(conds) == 8
    assert conds[0] == {"chair_height_m": 0.5, "delay_s": 0.05, "synergy_scale_1": 0.5}
    assert conds[-1] == {"chair_height_m": 0.55, "delay_s": 0.1, "synergy_scale_1": 1.0}
    kw = sm.sweep_arguments(conds)
    assert set(kw) == {"chair_height_m", "delay_s"}
    np.testing.assert_array_equal(sm.synergy_scales(conds, 3)[:, 0], [0.5, 1.0] * 4)
    np.testing.assert_array_equal(sm.synergy_scales(conds, 3)[:, 1:], 1.0)
    with pytest.raises(SitstandError, match="given more than once"):
        sm.sweep_grid(["kp_scale=1", "kp_scale=2"])
    # the grid runs as one batch; each condition equals its single run
    th, dth, base = sts_problem(301)
    r = sm.simulate(th[0], dth[0], **base, **kw)
    assert r.n_sims == 8
    np.testing.assert_allclose(r.config["per_sim"]["delay_s"], [c["delay_s"] for c in conds])
    single = sm.simulate(th[0], dth[0], **base, chair_height_m=0.55, delay_s=0.05)
    np.testing.assert_allclose(single.theta[0], r.theta[4], rtol=1e-10, atol=1e-12)
    vk = sm.sweep_arguments(sm.sweep_grid(["viscosity=0,20"]))
    assert vk["viscosity"].shape == (2, 1)
    rv = sm.simulate(th[0], dth[0], **base, **vk)
    np.testing.assert_allclose(rv.t_vis[1], -20.0 * rv.dtheta[1], rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(rv.t_vis[0], 0.0)


# ------------------------------------------------------------------------------------------
# bad input: one clear line each


def _bad(match, **kw):
    args = dict(theta0=SEAT, dtheta0=np.zeros(4), n_samples=11, muscles=None)
    args.update(kw)
    with pytest.raises(SitstandError, match=match) as exc:
        sm.simulate(**args)
    assert "\n" not in str(exc.value)


def test_bad_inputs():
    q = np.zeros((11, 4))
    _bad(r"gains must have shape \(6, 4\) or \(S, 6, 4\)", gains=np.zeros((5, 4)))
    _bad(r"gains must have shape", gains=np.zeros((2, 6, 3)))
    _bad(r"delay_s = 0.1 s is not a whole number of steps of dt_s = 0.003 s", dt_s=0.003)
    _bad(r"integral_window_s = 0.0105 s is not a whole number", integral_window_s=0.0105)
    _bad(r"activation must have shape \(T, 13\)", activation=np.zeros((11, 12)), muscles=MP)
    _bad(r"grid points T \(activation: 12, n_samples: 11\)", activation=np.zeros((12, 13)), muscles=MP)
    _bad(r"number of simulations S \(theta0: 2, activation: 3\)", theta0=np.zeros((2, 4)),
         activation=np.zeros((3, 11, 13)), muscles=MP)
    _bad(r"q_target and dq_target must be given together", q_target=q)
    _bad(r"theta0 must have shape", theta0=np.zeros(3))
    _bad(r"theta0 has non-finite", theta0=[np.nan, 0, 0, 0])
    _bad(r"activation has non-finite", activation=np.full((11, 13), np.nan), muscles=MP)
    _bad(r"viscosity must be ≥ 0", viscosity=-1.0)
    _bad(r"viscosity must broadcast", viscosity=np.zeros(3))
    _bad(r"invalid value 'both' for pos_mode", pos_mode="both")
    _bad(r"invalid value 'fast' for controller preset", preset="fast")
    _bad(r"chair_height_m must be > 0", chair_height_m=0.0)
    _bad(r"chair_height_m given but chair=None", chair_height_m=0.5, chair=None)
    _bad(r"activation given but muscles=None", activation=np.zeros((11, 13)))
    _bad(r"dt_s must be a positive", dt_s=0.0)
    _bad(r"at least 2 grid points", n_samples=1)
    _bad(r"number of grid points is unknown", n_samples=None)
    with pytest.raises(SitstandError, match=r"theta_target must have shape \(11, 4\)"):
        sm.tracking_errors(sm.simulate(SEAT, np.zeros(4), n_samples=11, muscles=None), np.zeros((10, 4)))


@pytest.mark.parametrize("engine", ENGINES)
def test_full_gain_matrices(engine):
    """Full proportional matrices (the gain design's 'full' structure): diagonal matrices act as
    the table's Kp rows, and the compiled kernel equals the NumPy reference with full ones."""
    T = 401 if engine == "numba" else 151
    th0, kw = _full_config(2, T)
    table = np.array(sm.PRESETS["stable"].gains)
    mats = np.stack([np.diag(table[0]), np.diag(table[3])])
    no_kp = table.copy()
    no_kp[[0, 3]] = 0.0
    a = sm.simulate(th0, np.zeros(4), engine=engine, pos_mode="generalised", gains=table, **kw)
    b = sm.simulate(th0, np.zeros(4), engine=engine, pos_mode="generalised", gains=no_kp, gain_matrices=mats, **kw)
    for name in ("theta", "t_pos"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-11 * max(1.0, np.abs(y).max()))
    rng = np.random.default_rng(5)
    full = mats + rng.normal(0, 20.0, (2, 4, 4)) * np.array([1.0, 0.1])[:, None, None]
    c = sm.simulate(th0, np.zeros(4), engine=engine, pos_mode="generalised", gains=no_kp, gain_matrices=full, **kw)
    assert np.abs(c.t_pos - b.t_pos).max() > 1.0  # the off-diagonal terms act
    if engine == "numba":
        d = sm.simulate(th0, np.zeros(4), engine="numpy", pos_mode="generalised", gains=no_kp, gain_matrices=full, **kw)
        for name in ("theta", "t_pos"):
            x, y = getattr(c, name), getattr(d, name)
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * max(1.0, np.abs(y).max()))
    with pytest.raises(SitstandError, match="gain_matrices must have shape"):
        sm.simulate(th0, np.zeros(4), gain_matrices=np.zeros((4, 4)), **kw)
