"""The synthetic subject: files readable by two C3D readers, forces equal to the body model at
the true state, SPEC §4 phase times on the noise-free signals, planted synergies, determinism."""

from __future__ import annotations

import hashlib
import tomllib
import warnings

import numpy as np
import pytest

from sitstand_cli import synth
from sitstand_cli.constants import GRAVITY_M_S2, MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.signals.landmarks import lumbar_from_pelvis
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

SEED = 7
KW = dict(seed=SEED, recordings=1, repetitions=2, duration_s=18.0)


def _make(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error", SitstandWarning)  # the motion must be plausible: no warning
        return synth.make_subject(path, **{**KW, **kw})


@pytest.fixture(scope="module")
def subject(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "s"
    res = _make(out)
    truth = dict(np.load(res.truth_npz))
    return res, truth


def _seg(truth) -> SegmentParams:
    return SegmentParams(truth["segment_length_m"], truth["segment_mass_kg"], truth["segment_com_m"],
                         truth["segment_inertia_kgm2"], name="truth")


def test_subject_toml_has_the_ingest_keys(subject):
    res, _ = subject
    doc = tomllib.loads(res.subject_file.read_text())
    assert doc["format"] == 1
    assert set(doc["subject"]) == {"id", "body_mass_kg", "height_m", "sex", "chair_height_m"}
    rec = doc["recording"][0]
    assert set(rec) == {"name", "file", "force_file", "force_time_offset_s"}
    assert (res.out_dir / rec["file"]).is_file() and (res.out_dir / rec["force_file"]).is_file()
    assert list(doc["emg"]) == list(MUSCLES) + ["mvc"]
    assert all(doc["emg"][m] == f"EMG_{m}" for m in MUSCLES)
    assert set(doc["emg"]["mvc"]) == set(MUSCLES) and all(1e-5 < v < 1e-2 for v in doc["emg"]["mvc"].values())
    assert set(doc["markers"]) == {"ankle", "knee", "trochanter", "asis", "posterior", "shoulder"}
    assert doc["force"] == {"seat_Fx": "Seat_Fx", "seat_Fz": "Seat_Fz", "foot_Fx": "Foot_Fx", "foot_Fz": "Foot_Fz"}


def test_c3d_read_by_ezc3d_and_c3d_alike(subject):
    import c3d
    import ezc3d

    res, truth = subject
    path = res.recordings[0][1]
    e = ezc3d.c3d(str(path))
    assert e["parameters"]["POINT"]["RATE"]["value"][0] == 200
    assert e["parameters"]["ANALOG"]["RATE"]["value"][0] == 1000
    assert list(e["parameters"]["POINT"]["LABELS"]["value"]) == list(synth.MARKER_LABELS)
    assert list(e["parameters"]["ANALOG"]["LABELS"]["value"]) == [f"EMG_{m}" for m in MUSCLES]
    assert set(e["parameters"]["ANALOG"]["UNITS"]["value"]) == {"V"}
    pts_e = e["data"]["points"][:3]
    an_e = e["data"]["analogs"][0]
    with open(path, "rb") as fh:
        r = c3d.Reader(fh)
        assert r.point_rate == 200 and r.analog_rate == 1000
        frames = list(r.read_frames())
    pts_c = np.stack([f[1][:, :3].T for f in frames], axis=-1)
    resid_c = np.stack([f[1][:, 3] for f in frames], axis=-1)
    an_c = np.concatenate([f[2] for f in frames], axis=1)
    valid = np.all(np.isfinite(pts_e), axis=0)
    assert np.array_equal(valid, resid_c >= 0)  # gaps: NaN in ezc3d, residual −1 in c3d
    np.testing.assert_allclose(pts_c[:, valid], pts_e[:, valid], atol=1e-6, rtol=0)
    np.testing.assert_allclose(an_c, an_e, atol=1e-12, rtol=1e-6)
    # the gaps recorded in truth are exactly the NaN frames
    gaps = truth["sts01_marker_gaps"]
    assert len(gaps) == 2
    for i, a, b in gaps:
        assert np.all(~valid[i, a:b]) and valid[i, a - 1] and valid[i, b]
    assert (~valid).sum() == sum(b - a for _, a, b in gaps)


def test_force_csv_layout_rate_and_model_consistency(subject):
    res, truth = subject
    csv = res.recordings[0][2]
    header = csv.read_text().splitlines()[0]
    assert header == "time,Seat_Fx [N],Seat_Fz [N],Foot_Fx [N],Foot_Fz [N]"
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    t = data[:, 0]
    assert t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), 1 / 64, atol=1e-9)
    seg = _seg(truth)
    chair = sk.ChairParams()
    th, dth, ddth = truth["sts01_force_theta"], truth["sts01_force_dtheta"], truth["sts01_force_ddtheta"]
    seat = sk.chair_force(th, dth, seg, chair)
    foot = sk.ankle_reaction(th, dth, ddth, seg, hip_force=seat)
    # the plate also carries the static feet: the body mass beyond the 4-segment chain
    foot[:, 1] += (72.0 - seg.mass_kg.sum()) * GRAVITY_M_S2  # the test subject is 72 kg
    np.testing.assert_allclose(truth["sts01_force_seat_n"], seat, atol=1e-6)
    np.testing.assert_allclose(truth["sts01_force_foot_n"], foot, atol=1e-6)
    # window torques (float32) are inverse dynamics with the chair force at the window states
    k = 0
    thw, dthw, ddthw = (truth[f"sts01_{x}"][k].astype(float) for x in ("theta", "dtheta", "ddtheta"))
    seat_w = sk.chair_force(thw, dthw, seg, chair)
    np.testing.assert_allclose(truth["sts01_seat_force_n"][k], seat_w, atol=2e-2)
    tau_w = sk.inverse_dynamics(thw, dthw, ddthw, seg, hip_force=seat_w)
    np.testing.assert_allclose(truth["sts01_torque_nm"][k], tau_w, atol=2e-2)
    # the file = clean forces + the recorded noise (rounded to 1e-4 N in the CSV)
    clean = np.column_stack([seat, foot]) + truth["sts01_force_noise_n"]
    np.testing.assert_allclose(data[:, 1:], clean, atol=6e-5)
    assert 0.2 < truth["sts01_force_noise_n"].std() < 1.0


def test_seated_the_chair_carries_the_load(subject):
    res, truth = subject
    seg = _seg(truth)
    weight = seg.total_mass_kg * GRAVITY_M_S2
    th = truth["sts01_force_theta"]
    t = truth["sts01_force_t_s"]
    seat = truth["sts01_force_seat_n"]
    so = truth["sts01_seat_off_s"]
    quiet = (t > so[0] - 2.0) & (t < so[0] - 1.0)
    z_hip = sk.joint_positions(th[quiet], seg)[:, 2, 1]
    # at rest the spring alone carries the seat load: k (H − z) within the viscous term
    np.testing.assert_allclose(seat[quiet, 1], 1e4 * (0.555 - z_hip), atol=15.0)
    assert np.all(z_hip < 0.555) and np.all(z_hip > 0.45)
    assert 0.6 * weight < seat[quiet, 1].mean() < 0.95 * weight  # ≈ 0.65 W (CoP rule, x_cop = 3 cm)
    standing = (t > so[0] + 1.0) & (t < so[0] + 1.5)
    assert np.all(seat[standing] == 0.0)
    np.testing.assert_allclose(truth["sts01_force_foot_n"][standing, 1], weight, rtol=0.05)
    assert res.summary["recordings"][0]["plausibility"]["seated_chair_share_of_weight"] > 0.6


def test_phase_times_follow_spec_definitions_and_draws(subject):
    res, truth = subject
    seg = _seg(truth)
    chair = sk.ChairParams()
    tw = truth["window_grid_s"]
    drawn = truth["sts01_phase_drawn_s"]
    phases = truth["sts01_phase_window_s"]
    np.testing.assert_allclose(phases, drawn, atol=1e-5)
    np.testing.assert_allclose(phases[:, 1], 1.0, atol=1e-5)
    for k in range(len(phases)):
        th, dth = truth["sts01_theta"][k].astype(float), truth["sts01_dtheta"][k].astype(float)
        v = sk.joint_velocities(th, dth, seg)
        fz = sk.chair_force(th, dth, seg, chair)[:, 1]
        knee_x = sk.joint_positions(th, seg)[:, 1, 0]
        p1, p2, p3, p4 = phases[k]
        i2 = np.searchsorted(tw, p2)
        assert fz[i2 - 1] >= 5.0 > fz[i2 + 1] and fz[: i2 - 1].min() > 5.0  # seat-off
        i1 = np.searchsorted(tw, p1)
        vx = v[:, 4, 0]
        assert vx[i1 - 1] <= 0.2 < vx[i1 + 1]  # phase 1: a rise above p1 ...
        assert not np.any((vx[i1 + 1:i2 - 1] <= 0.2) & (vx[i1 + 2:i2] > 0.2))  # ... the last before seat-off
        after = tw >= p2
        assert abs(tw[after][np.argmax(knee_x[after])] - p3) <= 1e-3  # phase 3
        i3, i4 = np.searchsorted(tw, p3), np.searchsorted(tw, p4)
        assert np.all(v[i3:i4 - 1, 4, 1] > 0) and v[i4 + 1, 4, 1] <= 0  # phase 4
        # ... a clean crossing: the shoulder decelerates at > 0.3 m/s² there (measured 0.42–0.51),
        # so 3–4 mm/s of velocity error (1 mm marker noise through the chain) moves it < 15 ms
        az = (v[i4 + 5, 4, 1] - v[i4 - 5, 4, 1]) / 0.01
        assert az < -0.3


def test_window_kinematics_are_consistent(subject):
    _, truth = subject
    th, dth, ddth = (truth[f"sts01_{x}"][0].astype(float) for x in ("theta", "dtheta", "ddtheta"))
    dt = 1e-3
    # θ̇ and θ̈ are the exact derivatives: their trapezoid integrals give θ and θ̇ back
    from scipy.integrate import cumulative_trapezoid

    np.testing.assert_allclose(cumulative_trapezoid(dth, dx=dt, axis=0), th[1:] - th[0], atol=1e-5)
    np.testing.assert_allclose(cumulative_trapezoid(ddth, dx=dt, axis=0), dth[1:] - dth[0], atol=1e-3)
    # seated with the feet pulled back ~ (67°, 98°, −77°, −4°); standing (84°, 10°, −6°, −2°)
    deg = np.degrees(th)
    assert 62 < deg[0, 0] < 72 and 92 < deg[0, 1] < 103 and -85 < deg[0, 2] < -70 and -10 < deg[0, 3] < 2
    assert np.all(np.abs(deg[-1] - [84, 10, -6, -2]) < 4)  # window end: may still be settling
    # smooth: no spikes in the accelerations (Gaussian-smoothed design, C^∞)
    assert np.abs(ddth).max() < 45.0 and np.abs(np.diff(ddth, axis=0)).max() < 0.7  # no jump > 0.7 rad/s² per ms


def test_true_accelerations_are_slow_and_jerk_bounded(subject):
    """Sit-to-stand has essentially nothing above ~5 Hz and the SPEC chain low-passes markers at
    10 Hz: per joint and repetition ≥ 99 % of the power of the true θ̈ (window, mean removed)
    lies below 6 Hz (measured 99.46 … 99.86 %, seed 7), the jerk stays below 700 rad/s³
    (measured ≤ 501, knee) and is itself continuous (the change of θ̈ per ms changes by at most
    0.02 rad/s² from one ms to the next: snap ≤ 2·10⁴ rad/s⁴, measured ≤ 1.6·10⁴)."""
    _, truth = subject
    dd = truth["sts01_ddtheta"].astype(float)  # (R, 2001, 4)
    x = dd - dd.mean(axis=1, keepdims=True)
    power = np.abs(np.fft.rfft(x, axis=1)) ** 2
    f = np.fft.rfftfreq(dd.shape[1], 1e-3)
    share = power[:, f <= 6.0].sum(axis=1) / power.sum(axis=1)  # (R, 4)
    assert share.min() >= 0.99, share
    jerk = np.diff(dd, axis=1) / 1e-3
    assert np.abs(jerk).max() < 700.0
    assert np.abs(np.diff(jerk, axis=1)).max() * 1e3 < 2e4
    # the smoothing is exact: a Gaussian sum reproduces a sine's damped value and derivatives
    motion = synth._Smoothed(_SineMotion(), 0.0, 2.0)
    tt = np.linspace(0.5, 1.5, 257)
    damp = np.exp(-0.5 * (3.0 * synth.SMOOTH_SIGMA_S) ** 2)
    for k, ref in enumerate((np.sin(3 * tt), 3 * np.cos(3 * tt), -9 * np.sin(3 * tt), -27 * np.cos(3 * tt))):
        np.testing.assert_allclose(motion.derivatives(tt, 3)[k][:, 0], damp * ref, atol=1e-9)
        np.testing.assert_allclose(motion.derivatives(tt[:40], 3)[k][:, 0], damp * ref[:40], atol=1e-9)


class _SineMotion:
    """A stand-in designed motion θ_d = (sin 3t, 0, 0, 0) for the smoothing test."""

    seg = w = None

    def state(self, t):
        th = np.zeros((t.size, 4))
        th[:, 0] = np.sin(3.0 * t)
        return th, None, None


def test_plausibility_figures_are_recorded(subject):
    res, _ = subject
    p = res.summary["recordings"][0]["plausibility"]
    for key in ("com_after_seat_off_min_x_m", "com_after_seat_off_max_x_m", "com_margin_heel_m",
                "com_margin_toe_m", "max_activation_needed", "max_joint_capacity_fraction",
                "seated_chair_share_of_weight"):
        assert key in p
    assert -0.15 < p["com_after_seat_off_min_x_m"] < p["com_after_seat_off_max_x_m"] < 0.25
    frac = p["max_joint_capacity_fraction"]
    assert max(frac) < 1.0  # every joint within its capacity (all agonists, passive forces included)


def test_motion_is_within_muscle_capacity_and_over_the_feet(subject):
    """The issue's plausibility conditions, measured on the written truth: after seat-off the
    CoM stays between heel (−0.06 m) and toe (+0.19 m); the joint torques are produced by the 13
    default muscles without residual (bounded least squares) and with activations < 1 (LP,
    every 2nd window sample and every 10 ms of the whole recording incl. quiet sitting,
    standing and stand-to-sit). Measured for this subject (seed 7): CoM −0.039 … +0.030 m
    (margins 2.1 cm heel, 16 cm toe), largest activation needed 0.87 (quiet sitting: knee
    flexors against the passive vasti), 0.50 after seat-off, residual 2e-13 N·m."""
    res, truth = subject
    p = res.summary["recordings"][0]["plausibility"]
    assert not res.warnings
    assert p["com_margin_heel_m"] > 0.01 and p["com_margin_toe_m"] > 0.1
    assert p["max_activation_needed"] < 0.95
    assert p["max_activation_needed_after_seat_off"] < 0.75
    assert p["max_residual_torque_nm"] < 1e-6 and p["infeasible_fraction_of_samples"] == 0.0
    assert p["capacity_samples"] > 2000
    # independent check on the stored window truth (every 5th sample): bounded least squares
    from scipy.optimize import lsq_linear

    from sitstand_cli.model.muscles import force_affine, load_muscle_params

    mp = load_muscle_params()
    th = truth["sts01_theta"].reshape(-1, 4)[::5].astype(float)
    dth = truth["sts01_dtheta"].reshape(-1, 4)[::5].astype(float)
    tau = truth["sts01_torque_nm"].reshape(-1, 4)[::5].astype(float)
    a, b = force_affine(th, dth, mp)
    R = mp.moment_arm_m
    worst = max(np.abs((R * a[i]) @ lsq_linear(R * a[i], tau[i] - R @ b[i], bounds=(0, 1), method="bvls").x
                       - (tau[i] - R @ b[i])).max() for i in range(len(th)))
    assert worst < 0.05  # float32 storage of the window arrays
    com = np.stack([sk.body_com(x.astype(float), _seg(truth))[:, 0] for x in truth["sts01_theta"]])
    after = truth["window_grid_s"] >= 1.0
    assert com[:, after].min() > -0.06 + 0.01 and com[:, after].max() < 0.19 - 0.1


def test_markers_recover_the_skeleton(subject):
    import ezc3d

    res, truth = subject
    seg = _seg(truth)
    e = ezc3d.c3d(str(res.recordings[0][1]))
    pts = e["data"]["points"][:3] / 1000.0
    lab = {name: pts[:, i] for i, name in enumerate(synth.MARKER_LABELS)}
    jp = sk.joint_positions(truth["sts01_marker_theta"].astype(float), seg)
    ox = 0.6  # where synth puts the ankle along x (y is lateral, unused here)

    def sag(p):  # facing +x: x_sag = x − ox, z = z − ankle height
        return np.stack([p[0] - ox, p[2] - 0.08], axis=-1)

    mid = lambda a, b: 0.5 * (sag(lab[a]) + sag(lab[b]))  # noqa: E731
    for name, idx in (("ANK", 0), ("TRO", 2), ("SHO", 4)):
        np.testing.assert_allclose(mid("L" + name, "R" + name), jp[:, idx], atol=6e-3)
    lumbar = lumbar_from_pelvis(mid("LASI", "RASI"), sag(lab["SACR"]))
    assert np.nanmax(np.abs(lumbar - jp[:, 3])) < 0.02  # 1 mm noise amplified by the template
    np.testing.assert_allclose(np.nanmedian(lab["LKNE"][1] - lab["RKNE"][1]), 0.28, atol=0.01)


def test_planted_synergies_and_emg(subject):
    res, truth = subject
    W = truth["W"]
    assert W.shape == (13, 4) and np.all(W >= 0)
    np.testing.assert_allclose(np.linalg.norm(W, axis=0), 1.0, atol=1e-12)
    top = [MUSCLES[i] for i in np.argmax(W, axis=0)]
    assert top[0] == "RA" and top[1] == "TA" and top[2] == "VAS" and top[3] == "SOL"
    C = truth["sts01_C"]
    assert C.shape == (2, 4, truth["window_grid_s"].size) and np.all(C >= 0)
    tone = truth["emg_standing_tone"][:, None] * truth["sts01_standing_weight"][0]
    envelope = W @ C[0] + truth["emg_baseline"][:, None] + tone
    assert envelope.max() < 1.0
    # the SPEC §2 chain (band-pass, rectify, / MVC) recovers the planted envelope on average
    import ezc3d
    from scipy import signal

    emg = ezc3d.c3d(str(res.recordings[0][1]))["data"]["analogs"][0]
    hp = signal.butter(2, 10, "highpass", fs=1000, output="sos")
    lp = signal.butter(2, 200, "lowpass", fs=1000, output="sos")
    x = np.abs(signal.sosfiltfilt(lp, signal.sosfiltfilt(hp, emg, axis=1), axis=1)) / truth["mvc_v"][:, None]
    i0 = int(round((truth["sts01_seat_off_s"][0] - 1.0) * 1000))
    seg_x = x[:, i0:i0 + envelope.shape[1]]
    smooth = signal.sosfiltfilt(signal.butter(2, 3, fs=1000, output="sos"), seg_x, axis=1)
    env_s = signal.sosfiltfilt(signal.butter(2, 3, fs=1000, output="sos"), envelope, axis=1)
    for i in range(13):
        np.testing.assert_allclose(smooth[i].mean(), env_s[i].mean(), rtol=0.15, atol=0.01)
    assert np.mean(x > 1.0) < 0.01


def test_deterministic(tmp_path, subject):
    res, _ = subject
    again = _make(tmp_path / "again")
    for name in ("subject.toml", "truth.json", "sts01.c3d", "sts01_force.csv"):
        a = hashlib.sha256((res.out_dir / name).read_bytes()).hexdigest()
        b = hashlib.sha256((again.out_dir / name).read_bytes()).hexdigest()
        assert a == b, name
    t1, t2 = np.load(res.truth_npz), np.load(again.truth_npz)
    assert set(t1.files) == set(t2.files)
    for k in t1.files:
        assert np.array_equal(t1[k], t2[k]), k
    other = _make(tmp_path / "other", seed=SEED + 1)
    assert (other.out_dir / "sts01_force.csv").read_bytes() != (res.out_dir / "sts01_force.csv").read_bytes()


def test_errors_name_the_option(tmp_path):
    with pytest.raises(SitstandError, match="duration_s"):
        synth.make_subject(tmp_path / "a", repetitions=6, duration_s=20.0, check_muscles=False)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "x").write_text("x")
    with pytest.raises(SitstandError, match="not empty"):
        synth.make_subject(tmp_path / "b", repetitions=1, duration_s=12.0, check_muscles=False)
    with pytest.raises(SitstandError, match="n_synergies"):
        synth.planted_synergies(5)


# --- options, atomic output, enforced plausibility, muscle file -----------------------------

FAST = dict(seed=SEED, recordings=1, repetitions=1, duration_s=12.0, check_muscles=False)


def _leftovers(parent):
    return sorted(p.name for p in parent.iterdir())


@pytest.mark.parametrize("bad, name", [
    (dict(seed=-1), "seed"), (dict(seed=1.5), "seed"), (dict(recordings=0), "recordings"),
    (dict(repetitions=0), "repetitions"), (dict(duration_s=-3.0), "duration_s"),
    (dict(duration_s=float("nan")), "duration_s"), (dict(body_mass_kg=0.0), "body_mass_kg"),
    (dict(height_m=3.0), "height_m"), (dict(height_m=0.9), "height_m"), (dict(n_synergies=0), "n_synergies"),
    (dict(n_synergies=14), "n_synergies"), (dict(marker_noise_m=-1e-3), "marker_noise_m"),
    (dict(muscles=42), "muscles"),
])
def test_rejected_option_names_it_and_leaves_nothing(tmp_path, bad, name):
    parent = tmp_path / "deep" / "er"
    with pytest.raises(SitstandError, match=name) as exc:
        synth.make_subject(parent / "s", **{**FAST, **bad})
    assert "\n" not in str(exc.value)
    assert _leftovers(tmp_path) == []  # not even the missing parents


def test_missing_muscle_file_is_an_error_before_anything(tmp_path):
    with pytest.raises(SitstandError, match="muscle parameter file not found"):
        synth.make_subject(tmp_path / "s", **FAST, muscles=tmp_path / "nope.toml")
    assert _leftovers(tmp_path) == []


def test_failure_mid_way_leaves_neither_out_dir_nor_staging(tmp_path, monkeypatch):
    calls = []

    def boom(path, *a, **k):
        calls.append(path)
        assert path.parent.name.startswith(".s.staging-") and path.parent.parent == tmp_path
        assert (path.parent / "sts01.c3d").is_file()  # the C3D was already staged
        raise OSError("disk full (injected)")

    monkeypatch.setattr(synth.files, "_write_force_csv", boom)
    with pytest.raises(OSError, match="injected"):
        synth.make_subject(tmp_path / "s", **FAST)
    assert calls
    assert _leftovers(tmp_path) == []
    # an existing empty out_dir stays as it was
    (tmp_path / "s").mkdir()
    with pytest.raises(OSError, match="injected"):
        synth.make_subject(tmp_path / "s", **FAST)
    assert _leftovers(tmp_path) == ["s"] and _leftovers(tmp_path / "s") == []


def test_atomic_output_into_empty_and_overwritten_folders(tmp_path):
    (tmp_path / "s").mkdir()
    res = synth.make_subject(tmp_path / "s", **FAST)
    assert _leftovers(tmp_path) == ["s"]
    assert res.out_dir == tmp_path / "s" and res.truth_json.parent == tmp_path / "s"
    assert res.recordings[0][1].is_file() and res.subject_file.is_file()
    assert {"subject.toml", "truth.json", "truth.npz", "sts01.c3d", "sts01_force.csv"} == set(_leftovers(tmp_path / "s"))
    before = res.truth_json.read_bytes()
    res2 = synth.make_subject(tmp_path / "s", **{**FAST, "seed": SEED + 1}, overwrite=True)
    assert _leftovers(tmp_path) == ["s"] and res2.truth_json.read_bytes() != before


def _fake_capacity(activation):
    def fake(dyn, t_emg, win, tw, seat_off, std_start, mp):
        return {"max_activation_needed": activation, "max_activation_where": "window: repetition 1, window time 1.2 s",
                "max_residual_torque_nm": 0.0, "infeasible_fraction_of_samples": 0.0}
    return fake


def test_implausible_motion_is_refused_unless_allowed(tmp_path, monkeypatch):
    monkeypatch.setattr(synth.files, "_capacity_figures", _fake_capacity(1.3))
    kw = {**FAST, "check_muscles": True}
    with pytest.raises(SitstandError, match=r"activation 1\.3 .*repetition 1") as exc:
        synth.make_subject(tmp_path / "s", **kw)
    assert "\n" not in str(exc.value) and "allow_implausible" in str(exc.value)
    assert _leftovers(tmp_path) == []
    with pytest.warns(SitstandWarning, match="activation 1.3"):
        res = synth.make_subject(tmp_path / "s", **kw, allow_implausible=True)
    truth = res.summary
    assert res.warnings and truth["warnings"] == list(res.warnings) and truth["allow_implausible"] is True
    assert "activation 1.3" in res.truth_json.read_text()
    # the CoM check is enforced too (real figures: a foot whose heel is at the ankle)
    monkeypatch.setattr(synth.files, "_capacity_figures", _fake_capacity(0.5))
    with pytest.raises(SitstandError, match=r"CoM outside the feet .*CoM x -0\.\d+ … .*feet 0 … 0\.19 m"):
        synth.make_subject(tmp_path / "t", **kw, heel_x_m=0.0)
    assert _leftovers(tmp_path) == ["s"]
    # check_muscles=False skips the whole check
    res = synth.make_subject(tmp_path / "t", **FAST, heel_x_m=0.0)
    assert not res.warnings and "max_activation_needed" not in res.summary["recordings"][0]["plausibility"]
    assert res.summary["muscle_params"]["checked"] is False


def test_muscle_file_and_params_recorded(tmp_path, monkeypatch):
    import dataclasses

    from sitstand_cli.model.muscles import default_muscle_file, load_muscle_params

    seen = []
    monkeypatch.setattr(synth.files, "_capacity_figures",
                        lambda *a: seen.append(a[-1]) or _fake_capacity(0.5)(*a))
    src = default_muscle_file()
    copy = tmp_path / "my_muscles.toml"
    copy.write_bytes(src.read_bytes())
    res = synth.make_subject(tmp_path / "a", **{**FAST, "check_muscles": True}, muscles=str(copy))
    info = res.summary["muscle_params"]
    assert info["file"] == str(copy) and info["checked"] is True
    assert info["sha256"] == hashlib.sha256(copy.read_bytes()).hexdigest()
    assert seen[-1].source == str(copy)
    # a MuscleParams whose numbers differ from its file: no file hash, the numbers' hash differs
    weak = dataclasses.replace(load_muscle_params(), fmax_n=load_muscle_params().fmax_n * 0.5)
    res2 = synth.make_subject(tmp_path / "b", **{**FAST, "check_muscles": True}, muscles=weak)
    info2 = res2.summary["muscle_params"]
    assert info2["sha256"] is None and info2["params_sha256"] != info["params_sha256"]
    assert seen[-1] is weak
    # default: the packaged file
    info3 = synth.make_subject(tmp_path / "c", **FAST).summary["muscle_params"]
    assert info3["file"] == str(src) and info3["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    # ... scaled to the body (issue 21): F^max × mass / 75.16 kg, lengths × height / 1.80 m
    assert info3["scaling"]["force_factor"] == pytest.approx(FAST.get("body_mass_kg", 72.0) / 75.1646, rel=1e-12)
    assert info3["scaling"]["length_factor"] == pytest.approx(FAST.get("height_m", 1.74) / 1.80, rel=1e-12)
    assert info["scaling"] is None and info2["scaling"] is None  # a given file or MuscleParams: as given


# --- any plausible body (issue 12): the setting scales with height, unreachable phase 3 retargeted

#: (seed, body mass kg, height m, sex): corners and middle of the grid synth is meant for that the
#: muscles scaled to the body carry (issue 21; before, 110 kg exceeded the unscaled ones at 1.95 m), incl. issue 12's bodies.
BODIES = [
    (0, 50.0, 1.50, "female"),
    (4, 50.0, 1.50, "male"),
    (3, 58.0, 1.60, "female"),
    (8, 110.0, 1.65, "female"),
    (2, 80.0, 1.80, "male"),
    (5, 90.0, 1.95, "female"),
    (1, 95.0, 1.95, "male"),
    # issue 21: bodies the unscaled Gait 2392 muscles could not carry, and a child
    (7, 95.0, 1.90, "male"),
    (9, 110.0, 1.80, "male"),
    (11, 25.0, 1.25, "male"),
    (12, 150.0, 1.50, "female"),
]


@pytest.mark.parametrize("seed,mass,height,sex", BODIES)
def test_any_plausible_body_passes_its_own_checks(tmp_path, seed, mass, height, sex):
    """One repetition per body, every plausibility check on (activation < 1, no residual, CoM
    over the feet after seat-off, SPEC §4 phases on the drawn — or retargeted — times), no
    warning. The chair and the foot scale with height / 1.74 m (the caller gave neither)."""
    res = _make(tmp_path / "s", seed=seed, body_mass_kg=mass, height_m=height, sex=sex,
                repetitions=1, duration_s=None)
    rec = res.summary["recordings"][0]
    p = rec["plausibility"]
    assert p["max_activation_needed"] < 1.0 and p["max_residual_torque_nm"] < 1e-6
    assert p["com_margin_heel_m"] > 0.0 and p["com_margin_toe_m"] > 0.05
    assert rec["max_phase_error_s"] < 1e-6
    s = height / synth.REF_HEIGHT_M
    foot = res.summary["foot"]
    assert foot["heel_x_m"] == pytest.approx(-0.06 * s, rel=1e-12)
    assert foot["toe_x_m"] == pytest.approx(0.19 * s, rel=1e-12)
    # the seat: scaled with height, raised by the sink into the spring beyond the scaled one
    chair_h = 0.555 * s + 0.045 * (mass / 72.0 - s)
    assert res.summary["chair"]["height_m"] == pytest.approx(chair_h, rel=1e-12)
    toml = tomllib.loads(res.subject_file.read_text())
    assert toml["subject"]["chair_height_m"] == pytest.approx(chair_h, rel=1e-12)
    assert res.summary["muscle_params"]["scaling"]["force_factor"] == pytest.approx(mass / 75.1646, rel=1e-12)
    for r in rec.get("phase_retargets", []):  # moved later, never earlier, and reached
        assert r["target_s"][2] > r["paper_draw_s"][2]
        assert r["target_s"][3] >= r["target_s"][2] + 0.40 - 1e-12
        assert rec["phase_window_s"][r["repetition"] - 1][2] == pytest.approx(r["target_s"][2], abs=1e-6)


def test_given_foot_and_chair_are_kept(tmp_path):
    res = synth.make_subject(tmp_path / "s", **FAST, height_m=1.60, heel_x_m=-0.07, toe_x_m=0.20,
                             chair=sk.ChairParams(height_m=0.50))
    assert res.summary["foot"]["heel_x_m"] == -0.07 and res.summary["foot"]["toe_x_m"] == 0.20
    assert res.summary["chair"]["height_m"] == 0.50


def test_unreachable_phase3_is_retargeted_later(monkeypatch):
    """_place_reachable: a placement that fails below phase 3 = 1.43 s is retried 10 ms later
    until it succeeds; the paper draw and the target are returned."""
    rep = synth._Rep(seat_off_s=5.0, drawn=np.array([0.3, 1.0, 1.40, 1.80]), seated={}, lean={},
                     std_start_s=8.0, next_seated=None)
    tried = []

    def fake_place(r, build, seg, chair):
        tried.append(float(r.drawn[2]))
        if r.drawn[2] < 1.43 - 1e-9:
            raise SitstandError("synthetic repetition: phase times did not converge (error 0.01 s)")
        return r.drawn + 4.0

    monkeypatch.setattr(synth.events, "_place_events", fake_place)
    ev, moved = synth._place_reachable(rep, None, None, None)
    assert tried == pytest.approx([1.40, 1.41, 1.42, 1.43])
    assert moved["paper_draw_s"][2] == 1.40 and moved["target_s"][2] == pytest.approx(1.43)
    assert moved["target_s"][3] == pytest.approx(1.83)  # phase 4 kept ≥ phase 3 + 0.40 s
    assert "did not converge" in moved["reason"]
    # never reachable: the first error, and how far it was tried
    rep.drawn = np.array([0.3, 1.0, 1.50, 1.90])
    monkeypatch.setattr(synth.events, "_place_events", lambda *a: (_ for _ in ()).throw(SitstandError("no phase 3")))
    with pytest.raises(SitstandError, match="no phase 3.*1.55 s"):
        synth._place_reachable(rep, None, None, None)


def test_reference_body_setting_is_exactly_the_old_one():
    """The 1.74 m male reference body (the sample subject) keeps SPEC's chair, the −0.24 m hip and
    the −0.06 / 0.19 m foot exactly (its files are unchanged byte for byte: docs/synth.md)."""
    from sitstand_cli.model.segments import de_leva

    assert synth._body_chair(1.74) == sk.ChairParams() == synth._body_chair(1.74, 72.0)
    seg = de_leva(72.0, synth.default_lengths(1.74, "male"), "male")
    assert synth._seated_hip_x(seg, sk.ChairParams(), 1.0) == -0.24
    o = dict(seed=1, recordings=1, repetitions=1, n_synergies=4, subject_id="x", sex="male", duration_s=None,
             body_mass_kg=72.0, height_m=1.74, marker_noise_m=0.0, force_noise_n=0.0, emg_noise_v=0.0,
             facing_deg=0.0, ankle_height_m=0.08, heel_x_m=None, toe_x_m=None, lab_origin_m=(0.6, 0.9), chair=None)
    synth._validate_options(o)
    assert (o["heel_x_m"], o["toe_x_m"]) == (-0.06, 0.19)


def test_seated_hip_puts_the_lean_com_where_the_reference_body_has_it():
    """Another body's seated hip x makes the seat-off CoM (seated legs, mean lean) the reference
    body's × height / 1.74 m, to the 0.1 mm rounding of the hip x (CoM moves less than the hip)."""
    from sitstand_cli.model.segments import de_leva

    ref = de_leva(72.0, synth.default_lengths(1.74, "male"), "male")
    x_ref = synth._lean_com_x(-0.24, ref, sk.ChairParams())
    for mass, h, sex in ((58.0, 1.60, "female"), (95.0, 1.95, "male"), (50.0, 1.50, "female")):
        seg = de_leva(mass, synth.default_lengths(h, sex), sex)
        chair = synth._body_chair(h)
        xh = synth._seated_hip_x(seg, chair, h / 1.74)
        assert synth._lean_com_x(xh, seg, chair) == pytest.approx(x_ref * h / 1.74, abs=1e-4)
    # the female legs need the hip nearer the ankle than plain scaling (−0.24 m × s) puts it
    seg = de_leva(58.0, synth.default_lengths(1.60, "female"), "female")
    assert synth._seated_hip_x(seg, synth._body_chair(1.60), 1.60 / 1.74) > -0.24 * 1.60 / 1.74 + 0.01


@pytest.mark.parametrize("maker, kwargs, message", [
    ("make_subject", {"seed": 10**20}, r"seed must be an integer in 0\.\.4294967295"),
    ("make_subject", {"recordings": 10**6}, r"recordings must be an integer in 1\.\.50"),
    ("make_subject", {"repetitions": 10**6}, r"repetitions must be an integer in 1\.\.100"),
    ("make_subject", {"duration_s": 1e9}, r"duration_s must be a number in \(0, 1800\]"),
    ("make_trials_subject", {"clips": 10**6}, r"clips \(--repetitions\): expected an integer in 1\.\.100"),
    ("make_emg_only", {"recordings": 10**6}, r"recordings \(--recordings\): expected an integer in 1\.\.500"),
    ("make_emg_only", {"seed": -1}, r"seed: expected an integer in 0\.\.4294967295"),
    ("make_chair_subject", {"recordings": 10**6}, r"recordings 1000000: expected an integer in 1\.\.50"),
])
def test_synth_sizes_are_bounded_before_any_work(tmp_path, maker, kwargs, message) -> None:
    """A huge synth request (issue 22's shapes: a seed of 1e20, a million recordings) is one line
    at once, before anything is computed or created — not minutes of work or gigabytes."""
    import sitstand_cli.synth as synth

    with pytest.raises(SitstandError, match=message):
        getattr(synth, maker)(tmp_path / "out", **kwargs)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("maker", ["make_subject", "make_trials_subject", "make_emg_only", "make_chair_subject",
                                   "make_opencap_session"])
def test_synth_never_writes_through_a_linked_output_folder(tmp_path, maker) -> None:
    """``synth --out LINK`` (issue 22's symlink shapes): one line naming the link, the folder it
    points to untouched (its file's bytes checked), with and without overwrite."""
    import sitstand_cli.synth as synth

    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "mine.txt").write_bytes(b"user data\n")
    link = tmp_path / "out"
    link.symlink_to(victim)
    for overwrite in (False, True):
        with pytest.raises(SitstandError, match=r"out is a symbolic link .*never through a link"):
            getattr(synth, maker)(link, overwrite=overwrite)
    assert sorted(p.name for p in victim.iterdir()) == ["mine.txt"]
    assert (victim / "mine.txt").read_bytes() == b"user data\n" and link.is_symlink()
