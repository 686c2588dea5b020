"""Muscle curves against their formulas and OpenSim, moment-arm signs against anatomy, the
power balance of constant moment arms, and the parameter file's error messages."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError
from sitstand_cli.model import muscles as mu

ROOT = Path(__file__).resolve().parents[1]
OSIM = ROOT.parent / "shared" / "data" / "models" / "gait2392_thelen2003muscle.osim"
MP = mu.load_muscle_params()
IDX = {n: i for i, n in enumerate(MUSCLES)}


def opensim_or_skip():
    return pytest.importorskip("opensim", reason="opensim not installed: OpenSim comparison skipped")


# ------------------------------------------------------------------------------------------
# curves


def test_curve_anchor_values():
    # the three Gaussians of De Groote 2016 sum to 1 at l̃ = 1 to round-off
    assert float(mu.f_fl(1.0)) == pytest.approx(1.0, abs=1e-12)
    assert float(mu.f_fv(0.0)) == pytest.approx(1.0, abs=1e-12)
    assert float(mu.f_fv(-1.0)) == pytest.approx(0.0, abs=1e-12)
    # f_pe(1) = (1 − e^{kPE(0.2−1)/e0}) / (e^{kPE} − e^{kPE(0.2−1)/e0}) ≈ 0.018229, not 0
    off = math.exp(4.0 * (0.2 - 1.0) / 0.6)
    assert float(mu.f_pe(1.0)) == pytest.approx((1 - off) / (math.exp(4.0) - off), rel=1e-14)
    assert float(mu.f_pe(1.0)) == pytest.approx(0.0182288238, rel=1e-8)
    assert float(mu.f_pe(0.2)) == pytest.approx(0.0, abs=1e-15)
    assert float(mu.f_pe(1.6)) == pytest.approx(1.0, abs=1e-12)  # e0 = 0.6: unit force at 60 % strain


def test_curve_shapes():
    x = np.linspace(0.4, 1.8, 1401)
    fl = mu.f_fl(x)
    assert abs(x[np.argmax(fl)] - 1.0) < 0.02 and np.all(fl > 0)
    assert np.all(np.diff(mu.f_pe(x)) > 0)
    v = np.linspace(-1, 1, 201)
    fv = mu.f_fv(v)
    assert np.all(np.diff(fv) > 0) and fv[-1] > 1.3  # eccentric enhancement


def test_curves_match_opensim_degroote():
    osim = opensim_or_skip()
    m = osim.DeGrooteFregly2016Muscle()
    x = np.linspace(0.3, 1.8, 61)
    v = np.linspace(-1.0, 1.0, 61)
    fl = np.array([m.calcActiveForceLengthMultiplier(float(xi)) for xi in x])
    pe = np.array([m.calcPassiveForceMultiplier(float(xi)) for xi in x])
    fv = np.array([m.calcForceVelocityMultiplier(float(vi)) for vi in v])
    np.testing.assert_allclose(mu.f_fl(x), fl, rtol=0, atol=1e-6)
    np.testing.assert_allclose(mu.f_pe(x), pe, rtol=0, atol=1e-6)
    np.testing.assert_allclose(mu.f_fv(v), fv, rtol=0, atol=1e-6)


# ------------------------------------------------------------------------------------------
# kinematics, forces, torques


def random_states(n=200, seed=1):
    rng = np.random.default_rng(seed)
    th = mu.THETA_STAND + rng.uniform(-0.6, 0.6, (n, 4)) + np.array([0, 0.6, -0.6, -0.2])
    dth = rng.uniform(-2, 2, (n, 4))
    act = rng.uniform(0, 1, (n, 13))
    return th, dth, act


def test_lengths_at_standing_and_velocities_are_time_derivatives():
    np.testing.assert_allclose(mu.muscle_lengths(mu.THETA_STAND, MP)[0], MP.length_m, rtol=1e-15)
    np.testing.assert_allclose(mu.normalized_lengths(mu.THETA_STAND, MP)[0], 1.0)
    th, dth, _ = random_states(20)
    h = 1e-6
    fd = (mu.muscle_lengths(th + h * dth, MP) - mu.muscle_lengths(th - h * dth, MP)) / (2 * h)
    np.testing.assert_allclose(mu.muscle_velocities(dth, MP), fd, atol=1e-9)
    np.testing.assert_allclose(mu.normalized_velocities(dth, MP), fd / (10 * MP.length_m), atol=1e-8)
    # knee flexion lengthens the vasti, hip flexion lengthens gluteus maximus
    seated = np.deg2rad([90.0, 90.0, -90.0, 0.0])
    lt = mu.normalized_lengths(seated, MP)[0]
    assert lt[IDX["VAS"]] > 1.2 and lt[IDX["GMA"]] > 1.2 and lt[IDX["IL"]] < 0.9


def test_power_balance():
    th, dth, act = random_states(300)
    F = mu.muscle_forces(act, th, dth, MP)
    T = mu.muscle_torques(F, MP)
    p_muscles = np.sum(F * mu.muscle_velocities(dth, MP), axis=1)
    p_joints = np.sum(T * dth, axis=1)
    np.testing.assert_allclose(p_muscles, -p_joints, rtol=1e-9, atol=1e-9 * np.abs(p_joints).max())


def test_force_affine_and_forces():
    th, dth, act = random_states(100)
    a, b = mu.force_affine(th, dth, MP)
    F = mu.muscle_forces(act, th, dth, MP)
    np.testing.assert_allclose(F, a * act + b, rtol=1e-14)
    lt, vt = mu.normalized_lengths(th, MP), mu.normalized_velocities(dth, MP)
    expected = MP.fmax_n * (mu.f_fl(lt) * mu.f_fv(vt) * act + mu.f_pe(lt))
    np.testing.assert_allclose(F, expected, rtol=1e-12)  # no guard is active in this range
    assert np.all(F >= 0)
    # isometric, full activation at standing: F = F^max (1 + f_pe(1))
    F0 = mu.muscle_forces(np.ones(13), mu.THETA_STAND, np.zeros(4), MP)[0]
    np.testing.assert_allclose(F0, MP.fmax_n * (1 + float(mu.f_pe(1.0))), rtol=1e-12)
    np.testing.assert_allclose(mu.muscle_torques(F0, MP)[0], MP.moment_arm_m @ F0, rtol=1e-14)


def test_forces_stay_non_negative_beyond_vmax():
    # shortening faster than v_max: the formula's f_fv < 0 is floored at 0, force is passive
    dth = np.array([[0.0, 200.0, 0.0, 0.0]])  # absurdly fast knee flexion: BFS shortens > v_max
    vt = mu.normalized_velocities(dth, MP)
    assert vt[0, IDX["BFS"]] < -1.0
    F = mu.muscle_forces(np.ones((1, 13)), mu.THETA_STAND[None], dth, MP)
    assert np.all(F >= 0)
    assert F[0, IDX["BFS"]] == pytest.approx(MP.fmax_n[IDX["BFS"]] * float(mu.f_pe(1.0)))


def test_activation_is_validated_not_clipped():
    th, dth, act = random_states(4)
    act[2, IDX["SOL"]] = 1.2
    with pytest.raises(SitstandError, match="muscle SOL has 1.2 at sample 2"):
        mu.muscle_forces(act, th, dth, MP)
    act[2, IDX["SOL"]] = 1.0 + 1e-12  # round-off of a QP is accepted
    mu.muscle_forces(act, th, dth, MP)
    act[1, 0] = np.nan
    with pytest.raises(SitstandError, match="non-finite"):
        mu.muscle_forces(act, th, dth, MP)


def test_non_finite_states_raise():
    with pytest.raises(SitstandError, match="theta has non-finite"):
        mu.muscle_lengths(np.array([np.nan, 0, 0, 0]), MP)


# ------------------------------------------------------------------------------------------
# the default parameter file


ANATOMY = [
    ("TA", 0, -1), ("SOL", 0, +1), ("GAS", 0, +1), ("GAS", 1, +1), ("VAS", 1, -1),
    ("RF", 1, -1), ("RF", 2, -1), ("BFL", 2, +1), ("BFL", 1, +1), ("BFS", 1, +1),
    ("GMA", 2, +1), ("SAR", 2, -1), ("IL", 2, -1), ("RA", 3, -1), ("ES", 3, +1), ("LD", 3, +1),
]


@pytest.mark.parametrize(("muscle", "joint", "sign"), ANATOMY, ids=[f"{m}-{j}" for m, j, _ in ANATOMY])
def test_moment_arm_signs_match_anatomy(muscle, joint, sign):
    r = MP.moment_arm_m[joint, IDX[muscle]]
    assert r * sign > 0.005, r  # at least 5 mm in the anatomical direction
    assert abs(r) < 0.1


def test_default_file_structure():
    assert MP.names == MUSCLES
    assert MP.moment_arm_m.shape == (4, 13)
    assert np.all(MP.fmax_n > 0) and np.all((MP.length_m > 0.05) & (MP.length_m < 0.7))
    assert all(MP.citations[n] for n in MUSCLES)  # every muscle says where its numbers come from
    # trunk muscles cross only the lumbar joint; SOL/TA only the ankle; VAS/BFS only the knee
    for name, joints in {"RA": [3], "ES": [3], "LD": [3], "SOL": [0], "TA": [0], "VAS": [1], "BFS": [1], "GMA": [2], "IL": [2]}.items():
        others = [k for k in range(4) if k not in joints]
        np.testing.assert_allclose(MP.moment_arm_m[others, IDX[name]], 0.0, atol=1e-9)


def test_capacity_exceeds_standing_up_needs():
    # static joint torques of the Table 1 body at a seat-off lean (body CoM over the ankle, so
    # it can be held off the chair) must be within the muscles' isometric range
    from sitstand_cli.model import skeleton as sk
    from sitstand_cli.model.segments import table1

    lean = np.deg2rad([60.0, 110.0, -110.0, -30.0])
    assert abs(sk.body_com(lean, table1())[0, 0]) < 0.01
    need = sk.inverse_dynamics(lean, np.zeros(4), np.zeros(4), table1())[0]
    up, down = mu.max_joint_torques(lean, MP)
    assert np.all(need < up[0]) and np.all(need > down[0])
    up_s, down_s = mu.max_joint_torques(mu.THETA_STAND, MP)
    assert -down_s[0, 1] > 200 and up_s[0, 2] > 150 and up_s[0, 0] > 100  # knee ext, hip ext, plantarflexion


def _load_script():
    spec = importlib.util.spec_from_file_location("derive_muscle_params", ROOT / "scripts" / "derive_muscle_params.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_default_file_reproduces_the_derivation():
    opensim_or_skip()
    if not OSIM.exists():
        pytest.skip(f"shared data not available: {OSIM}")
    params = _load_script().derive(OSIM)
    for name in ("SOL", "VAS", "BFL"):
        i = IDX[name]
        p = params[name]
        assert MP.fmax_n[i] == pytest.approx(p["fmax_n"], abs=1e-6)
        np.testing.assert_allclose(MP.length_m[i], p["length_m"], atol=1e-6)
        np.testing.assert_allclose(MP.moment_arm_m[:, i], p["moment_arm_m"], atol=1e-6)


# ------------------------------------------------------------------------------------------
# bad parameter files


def _write_variant(tmp_path, edit):
    text = mu.default_muscle_file().read_text()
    path = tmp_path / "muscles.toml"
    path.write_text(edit(text))
    return path


def _section(text: str, name: str) -> tuple[int, int]:
    start = text.index(f"[muscles.{name}]")
    end = text.find("\n[", start + 1)
    return start, len(text) if end < 0 else end + 1


def _replace_in(name: str, old: str, new: str):
    def edit(text):
        a, b = _section(text, name)
        block = text[a:b]
        assert old in block
        return text[:a] + block.replace(old, new, 1) + text[b:]
    return edit


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (lambda t: t[: _section(t, "GMA")[0]] + t[_section(t, "GMA")[1]:], r"muscle GMA: missing"),
        (_replace_in("SOL", "fmax_n = 7098.0", "fmax_n = -7098.0"), r"muscle SOL: field fmax_n must be > 0"),
        (_replace_in("TA", "length_m = ", "length_m = -"), r"muscle TA: field length_m must be > 0"),
        (_replace_in("ES", "moment_arm_m = [0.0, ", "moment_arm_m = ["), r"muscle ES: field moment_arm_m must be a list of 4"),
        (_replace_in("RA", "fmax_n = ", "fmax_x = "), r"muscle RA: field fmax_n missing"),
        (_replace_in("IL", "fmax_n = ", 'fmax_n = "a lot" #'), r"muscle IL: field fmax_n must be a finite number"),
        (lambda t: t + '\n[muscles.TFL]\nfmax_n = 1.0\nlength_m = 0.1\nmoment_arm_m = [0, 0, 0, 0]\n', r"muscle TFL: unknown muscle"),
    ],
    ids=["missing", "negative-fmax", "negative-length", "wrong-shape", "missing-field", "not-a-number", "unknown"],
)
def test_bad_parameter_files_name_file_muscle_and_field(tmp_path, edit, pattern):
    path = _write_variant(tmp_path, edit)
    with pytest.raises(SitstandError, match=pattern) as info:
        mu.load_muscle_params(path)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg


def test_unreadable_files(tmp_path):
    with pytest.raises(SitstandError, match="not found"):
        mu.load_muscle_params(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[muscles\n")
    with pytest.raises(SitstandError, match="not a valid TOML"):
        mu.load_muscle_params(bad)
