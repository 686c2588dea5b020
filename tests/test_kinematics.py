"""Tests of sitstand_cli.signals.kinematics on analytic postures and trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from sitstand_cli.signals import landmarks
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.signals.kinematics import (
    DEFAULT_LANDMARK_MAP,
    joint_angles,
    sagittal_kinematics,
    sagittal_points_from_angles,
    segment_angles,
)

LENGTHS = np.array([0.45, 0.42, 0.10, 0.55])
DEG = np.pi / 180


def pelvis_markers(hip: np.ndarray, lumbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ASIS mid-point and SACR (T, 2) that the landmarks template maps back to hip and lumbar."""
    c = np.subtract(landmarks.HIP_TEMPLATE, landmarks.LUMBAR_TEMPLATE)  # hip − lumbar in (u, w) / D
    v = hip - lumbar
    depth = float(np.median(np.linalg.norm(v, axis=-1))) / np.hypot(*c)
    ang = np.arctan2(v[..., 1], v[..., 0]) - np.arctan2(c[1], c[0])
    u = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return landmarks.pelvis_markers_for(lumbar, u, depth)


def markers_from_points(points: np.ndarray, forward=(1.0, 0.0, 0.0), half_width_m=0.1, trochanter=False,
                        origin=(0.3, -0.2, 0.05)):
    """3-D Helen-Hayes-like markers (T, M, 3) and labels from sagittal points (T, 5, 2)."""
    f = np.asarray(forward, float)
    f = f / np.linalg.norm(f)
    z = np.array([0.0, 0.0, 1.0])
    lat = np.cross(z, f)  # to the subject's left
    o = np.asarray(origin, float)

    def to3d(p2, side=0.0):
        return o + p2[..., :1] * f + p2[..., 1:2] * z + side * half_width_m * lat

    ankle, knee, hip, lumbar, shoulder = (points[:, k] for k in range(5))
    asis, sacr = pelvis_markers(hip, lumbar)
    m = {
        "LANK": to3d(ankle, 1), "RANK": to3d(ankle, -1),
        "LKNE": to3d(knee, 1), "RKNE": to3d(knee, -1),
        "LASI": to3d(asis, 1.2), "RASI": to3d(asis, -1.2), "SACR": to3d(sacr),
        "LSHO": to3d(shoulder, 1.8), "RSHO": to3d(shoulder, -1.8),
        "LTOE": to3d(ankle + [0.15, -0.05], 1), "RTOE": to3d(ankle + [0.15, -0.05], -1),
        "LHEE": to3d(ankle + [-0.05, -0.05], 1), "RHEE": to3d(ankle + [-0.05, -0.05], -1),
    }
    if trochanter:
        m["LTRO"], m["RTRO"] = to3d(hip, 1.5), to3d(hip, -1.5)
    labels = list(m)
    return np.stack([m[k] for k in labels], axis=1), labels


def posture(q_deg, n=50, rate=200.0, **kw):
    q = np.broadcast_to(np.asarray(q_deg, float) * DEG, (n, 4))
    pts = sagittal_points_from_angles(q, LENGTHS)
    x, labels = markers_from_points(pts, **kw)
    return np.arange(n) / rate, x, labels


def test_upright_standing():
    t, x, labels = posture([90, 90, 90, 90])
    k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    np.testing.assert_allclose(k.q / DEG, 90.0, atol=1e-9)
    np.testing.assert_allclose(k.theta / DEG, np.broadcast_to([90, 0, 0, 0], k.theta.shape), atol=1e-9)
    np.testing.assert_allclose(k.segment_length_m, LENGTHS, atol=1e-12)
    np.testing.assert_allclose(k.segment_length_sd_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(k.dtheta, 0.0, atol=1e-9)
    assert k.hip_method == "pelvis template"


def test_seated_example_of_the_spec():
    # shank vertical, thigh horizontal with the hip behind the knee, pelvis and trunk upright
    t, x, labels = posture([90, 180, 90, 90], trochanter=True)
    k = sagittal_kinematics(t, x, labels)
    np.testing.assert_allclose(k.q / DEG, np.broadcast_to([90, 180, 90, 90], k.q.shape), atol=1e-9)
    np.testing.assert_allclose(k.theta / DEG, np.broadcast_to([90, 90, -90, 0], k.theta.shape), atol=1e-9)
    assert k.hip_method == "trochanter"
    # thigh at exactly ±180°: noise across the atan2 branch cut still gives 180°, never −180°
    t, x, labels = posture([90, 180, 90, 90], n=200)
    x = x + np.random.default_rng(0).normal(0, 1e-4, x.shape)
    k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    assert np.all(np.abs(k.q[:, 1] / DEG - 180.0) < 1.0)


def test_forward_found_when_facing_minus_y():
    t, x, labels = posture([80, 150, 70, 60], forward=(0.0, -1.0, 0.0))
    k = sagittal_kinematics(t, x, labels)
    np.testing.assert_allclose(k.forward, [0, -1, 0], atol=1e-12)
    assert k.forward_method == "toe-heel"
    np.testing.assert_allclose(k.q / DEG, np.broadcast_to([80, 150, 70, 60], k.q.shape), atol=1e-9)
    # without foot markers: from the motion, with the sign from the pelvis
    n = 400
    tt = np.arange(n) / 200.0
    q = np.stack([np.full(n, 90.0), 180 - 90 * np.sin(np.pi * tt / tt[-1]) ** 2, np.full(n, 80.0),
                  90 - 40 * np.sin(np.pi * tt / tt[-1])], axis=1) * DEG
    xx, labs = markers_from_points(sagittal_points_from_angles(q, LENGTHS), forward=(0.0, -1.0, 0.0))
    keep = [i for i, lab in enumerate(labs) if not lab.endswith(("TOE", "HEE"))]
    k = sagittal_kinematics(tt, xx[:, keep], [labs[i] for i in keep])
    assert k.forward_method == "motion"
    np.testing.assert_allclose(k.forward, [0, -1, 0], atol=1e-6)
    # a static trial without foot markers: the pelvis direction
    k = sagittal_kinematics(t, x[:, keep], [labels[i] for i in keep])
    assert k.forward_method == "pelvis"
    np.testing.assert_allclose(k.forward, [0, -1, 0], atol=1e-9)


def test_oblique_forward_and_given_forward():
    f = np.array([np.cos(0.7), np.sin(0.7), 0.0])
    t, x, labels = posture([85, 120, 75, 70], forward=f)
    k = sagittal_kinematics(t, x, labels)
    np.testing.assert_allclose(k.forward, f, atol=1e-12)
    np.testing.assert_allclose(k.theta[0] / DEG, [85, 35, -45, -5], atol=1e-9)
    k2 = sagittal_kinematics(t, x, labels, forward=f + [0, 0, 0.3])  # vertical part dropped
    np.testing.assert_allclose(k2.theta, k.theta, atol=1e-12)


def test_left_right_averaging_and_one_side_missing():
    t, x, labels = posture([90, 90, 90, 90], n=100)
    # make the knees asymmetric in the sagittal plane: left 2 cm ahead, right 2 cm behind
    il, ir = labels.index("LKNE"), labels.index("RKNE")
    x[:, il, 0] += 0.02
    x[:, ir, 0] -= 0.02
    k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    knee_ref = k.points[:, 1].copy()
    np.testing.assert_allclose(k.points[:, 1, 0], k.points[:, 0, 0], atol=1e-12)  # the mean is on the line
    assert k.labels_used["knee"] == ["LKNE", "RKNE"]
    # right knee lost for a while: the left one, shifted by its median offset, fills in (no jump)
    x[40:60, ir] = np.nan
    k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    np.testing.assert_allclose(k.points[:, 1], knee_ref, atol=1e-12)
    # only one side present at all: used as is
    keep = [i for i, lab in enumerate(labels) if lab != "RKNE"]
    k = sagittal_kinematics(t, x[:, keep], [labels[i] for i in keep], forward=[1, 0, 0])
    assert k.labels_used["knee"] == ["LKNE"]


def test_missing_landmark_names_it_and_the_labels():
    t, x, labels = posture([90, 90, 90, 90])
    keep = [i for i, lab in enumerate(labels) if not lab.endswith("SHO")]
    with pytest.raises(SitstandError, match=r"landmark 'shoulder'.*LSHO.*RSHO"):
        sagittal_kinematics(t, x[:, keep], [labels[i] for i in keep])
    # a user map renames a landmark
    renamed = ["L_ACR" if lab == "LSHO" else "R_ACR" if lab == "RSHO" else lab for lab in labels]
    k = sagittal_kinematics(t, x, renamed, landmark_map={"shoulder": ["L_ACR", "R_ACR"]}, forward=[1, 0, 0])
    np.testing.assert_allclose(k.theta[:, 3], 0.0, atol=1e-9)
    with pytest.raises(SitstandError, match="unknown landmark"):
        sagittal_kinematics(t, x, labels, landmark_map={"elbow": ["LELB"]})
    assert set(DEFAULT_LANDMARK_MAP) == {"ankle", "knee", "trochanter", "asis", "posterior", "shoulder", "thorax"}


def test_unwrap_in_time():
    # the thigh rotating through 180° and on to 200° must not jump by 360°
    q_th = np.linspace(150, 200, 101) * DEG
    q = np.stack([np.full(101, np.pi / 2), q_th, np.full(101, np.pi / 2), np.full(101, np.pi / 2)], axis=1)
    pts = sagittal_points_from_angles(q, LENGTHS)
    np.testing.assert_allclose(segment_angles(pts), q, atol=1e-12)
    th = joint_angles(q)
    np.testing.assert_allclose(th[:, 1], q_th - np.pi / 2, atol=1e-12)


@pytest.mark.parametrize("method", ["savgol", "gradient"])
def test_derivatives_of_analytic_trajectories(method):
    rate = 200.0
    t = np.arange(int(4 * rate)) / rate
    f = np.array([0.5, 1.0, 1.5, 2.0])  # Hz; sit-to-stand content is below ~2 Hz
    amp = np.array([10.0, 40.0, 20.0, 25.0]) * DEG
    q0 = np.array([85.0, 135.0, 80.0, 70.0]) * DEG
    w = 2 * np.pi * f
    q = q0 + amp * np.sin(w * t[:, None])
    dq = amp * w * np.cos(w * t[:, None])
    ddq = -amp * w**2 * np.sin(w * t[:, None])
    x, labels = markers_from_points(sagittal_points_from_angles(q, LENGTHS))
    k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0], derivative=method, angle_lowpass_hz=None)
    np.testing.assert_allclose(k.q, q, atol=1e-9)
    # stated tolerances (up to 2 Hz at 200 Hz; peak |dq| 5.5 rad/s, |ddq| 69 rad/s²):
    # savgol (0.25 s, degree 5) beyond half a window from the ends (measured 1.4e-3 rad/s and
    # 0.53 rad/s², i.e. < 1 % of the peak: the smoothing that keeps marker noise out of θ̈);
    # central differences inside
    if method == "savgol":
        inner, tol1, tol2 = slice(26, -26), 2e-3, 0.8
    else:
        inner, tol1, tol2 = slice(2, -2), 5e-3, 0.1
    assert np.max(np.abs(k.dq[inner] - dq[inner])) < tol1            # rad/s (peak |dq| 3.1 rad/s)
    assert np.max(np.abs(k.ddq[inner] - ddq[inner])) < tol2          # rad/s² (peak 34 rad/s²)
    dth = np.concatenate([dq[:, :1], np.diff(dq, axis=1)], axis=1)
    assert np.max(np.abs(k.dtheta[inner] - dth[inner])) < 2 * tol1
    # point velocity of the shoulder against the analytic chain rule
    seg = np.stack([-np.sin(q), np.cos(q)], axis=-1) * (LENGTHS[None, :, None] * dq[..., None])
    v_sh = seg.sum(axis=1)
    assert np.max(np.abs(k.shoulder_vx_m_s[inner] - v_sh[inner, 0])) < 5 * tol1
    assert np.max(np.abs(k.shoulder_vz_m_s[inner] - v_sh[inner, 1])) < 8 * tol1  # sum over 4 segments: 0.010 m/s measured


def test_segment_length_warning():
    t, x, labels = posture([90, 90, 90, 90], n=100)
    il = [labels.index("LSHO"), labels.index("RSHO")]
    x[50:, il, 2] += 0.2  # a marker swap / jump of 20 cm
    with pytest.warns(SitstandWarning, match="segment HAT: length varies"):
        k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    assert len(k.warnings) == 1


def test_angle_lowpass_derivatives_and_chain_fit():
    """Default path: chain fit (exact on exact markers) and the 5 Hz low-pass + central
    differences for the angle derivatives, away from the filter's edge transients (0.5 s)."""
    rate = 200.0
    t = np.arange(int(6 * rate)) / rate
    f = np.array([0.5, 1.0, 1.5, 2.0])
    amp = np.array([10.0, 40.0, 20.0, 25.0]) * DEG
    q0 = np.array([85.0, 135.0, 80.0, 70.0]) * DEG
    w = 2 * np.pi * f
    q = q0 + amp * np.sin(w * t[:, None])
    dq = amp * w * np.cos(w * t[:, None])
    ddq = -amp * w**2 * np.sin(w * t[:, None])
    x, labels = markers_from_points(sagittal_points_from_angles(q, LENGTHS), trochanter=True)
    k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    np.testing.assert_allclose(k.q, q, atol=1e-9)
    assert k.chain_lengths == "median"  # exact markers: constant lengths, 'auto' keeps the medians
    inner = slice(100, -100)
    # 2 Hz through 1/(1 + (2/5)^8) and central differences: measured < 1 % of the peaks
    assert np.max(np.abs(k.dq[inner] - dq[inner])) < 0.03      # rad/s (peak 3.1)
    assert np.max(np.abs(k.ddq[inner] - ddq[inner])) < 0.5     # rad/s² (peak 34)
    seg = sagittal_kinematics(t, x, labels, forward=[1, 0, 0], angles="segment")
    np.testing.assert_allclose(seg.q, k.q, atol=1e-9)


def _sts_like_q(n: int = 1200, rate: float = 200.0) -> tuple[np.ndarray, np.ndarray]:
    """Segment angles of a slow flexion-extension (seated-like to upright), (T, 4) rad."""
    t = np.arange(n) / rate
    s = 0.5 - 0.5 * np.cos(2 * np.pi * 0.4 * t)[:, None]         # 0 … 1
    upright = np.array([90.0, 90.0, 90.0, 90.0]) * DEG
    seated = np.array([75.0, 170.0, 80.0, 60.0]) * DEG
    return t, upright + s * (seated - upright)


def test_chain_fit_with_per_sample_lengths_and_moving_ankle_is_exact():
    from sitstand_cli.signals.kinematics import chain_fit_angles

    t, q = _sts_like_q()
    lengths = LENGTHS * (1 + 0.03 * np.sin(2 * np.pi * 0.7 * t))[:, None]    # (T, 4)
    ankle = np.column_stack([0.01 * np.sin(t), 0.005 * np.cos(t)])
    pts = np.concatenate([np.zeros((t.size, 1, 2)), np.cumsum(
        lengths[..., None] * np.stack([np.cos(q), np.sin(q)], axis=-1), axis=1)], axis=1) + ankle[:, None, :]
    fitted, root = chain_fit_angles(pts, lengths, ankle="per-frame")
    np.testing.assert_allclose(fitted, q, rtol=1e-9)
    np.testing.assert_allclose(root, ankle, rtol=1e-12)
    # a fixed ankle and median lengths cannot follow them: errors of the order of the changes
    fixed, _ = chain_fit_angles(pts, np.median(lengths, axis=0))
    assert np.max(np.abs(fixed - q)) > 1e-3
    with pytest.raises(SitstandError, match="invalid value 'free' for ankle"):
        chain_fit_angles(pts, lengths, ankle="free")


def test_posture_lengths_recover_a_length_linear_in_the_joint_angles():
    from sitstand_cli.signals.kinematics import posture_lengths

    t, q = _sts_like_q()
    theta = joint_angles(q)
    lengths = np.tile(LENGTHS, (t.size, 1))
    lengths[:, 1] += 0.02 * (theta[:, 1] - theta[:, 1].mean()) - 0.01 * (theta[:, 2] - theta[:, 2].mean())
    pts = np.concatenate([np.zeros((t.size, 1, 2)), np.cumsum(
        lengths[..., None] * np.stack([np.cos(q), np.sin(q)], axis=-1), axis=1)], axis=1)
    np.testing.assert_allclose(posture_lengths(pts), lengths, rtol=1e-9)


def test_posture_lengths_stop_sliding_markers_leaking_into_other_joints():
    """Skin markers slide along a segment as the joint flexes (knee marker 15 mm up the thigh per
    90° of knee flexion; trochanter 20 mm per 90° of hip flexion). With median lengths the
    chain fit turns the apparent length change into angle errors at the *other* joints; with
    the posture lengths it does not (docs/filtering_and_phases.md §2.1)."""
    t, q = _sts_like_q()
    theta = joint_angles(q)
    pts = sagittal_points_from_angles(q, LENGTHS)
    thigh = np.stack([np.cos(q[:, 1]), np.sin(q[:, 1])], axis=-1)
    rms = lambda k: np.degrees(np.sqrt(np.mean((k.theta - theta) ** 2, axis=0)))  # noqa: E731

    def run(x, labels):
        return [rms(sagittal_kinematics(t, x, labels, forward=[1, 0, 0], **kw))
                for kw in ({"chain_lengths": "median"}, {"chain_lengths": "posture"}, {"angles": "segment"})]

    knee_slide = pts.copy()
    knee_slide[:, 1] += 0.015 * ((theta[:, 1] - theta[:, 1].min()) / (np.pi / 2))[:, None] * thigh
    median, posture, segment = run(*markers_from_points(knee_slide, trochanter=True))
    assert posture[1] <= 1.05 * segment[1]                   # the knee as good as per-segment
    assert np.all(median[2:] > 1.0) and np.all(posture[2:] < 0.35)   # hip, lumbar (measured 1.6/1.3 vs 0.3/0.2)

    x, labels = markers_from_points(pts, trochanter=True)
    slide = 0.02 * ((theta[:, 2].max() - theta[:, 2]) / (np.pi / 2))[:, None] * thigh
    for i, lab in enumerate(labels):
        if lab in ("LTRO", "RTRO"):
            x[:, i, 0] += slide[:, 0]
            x[:, i, 2] += slide[:, 1]
    median, posture, segment = run(x, labels)
    assert segment[1] < 1e-6                                 # a slide along the thigh leaves its direction
    assert median[1] > 3 * posture[1] and posture[1] < 0.3  # knee: measured 0.85° vs 0.21°
    # the default ('auto') sees the thigh's length follow the hip angle and fits the lengths
    with pytest.warns(SitstandWarning, match=r"segment lengths follow the joint angles \(thigh 2\d mm"):
        auto = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    assert auto.chain_lengths == "posture"
    np.testing.assert_allclose(rms(auto), posture, rtol=1e-9)


def test_chain_lengths_option_is_checked():
    from sitstand_cli.steps import PhaseParams

    assert PhaseParams().with_overrides({"chain_lengths": "posture"}, "test").chain_lengths == "posture"
    with pytest.raises(SitstandError, match="^segment-phases parameter chain_lengths = 'per-frame': expected 'auto', 'median' or 'posture'$"):
        PhaseParams(chain_lengths="per-frame").check()
    with pytest.raises(SitstandError, match="invalid value 'x' for chain_lengths"):
        sagittal_kinematics(np.arange(3) / 200, np.zeros((3, 1, 3)), ["A"], chain_lengths="x")


# -- issue 20: the angle method by recording and two legs' angles --------------------------------

def test_label_side():
    from sitstand_cli.signals.kinematics import label_side

    cases = {"r_knee_study": "R", "L_mknee_study": "L", "RHJC_study": "R", "r.ASIS_study": "R", "RKnee": "R",
             "LKNE": "L", "R.Heel": "R", "Subject:LASI": "L", "knee_R": "R", "Left knee": "L", "r knee 1": "R",
             "C7": None, "CLAV": None, "SACR": None, "Neck": None, "midHip": None, "V.Sacral": None}
    assert {lab: label_side(lab) for lab in cases} == cases


def _walking_legs(T: int = 400, rate: float = 100.0):
    """Markers of an upright trunk over two legs swinging out of phase (the ankles move), and
    each leg's segment angles q (T, 4): the shank and thigh of that leg, the shared pelvis and HAT."""
    t = np.arange(T) / rate
    w = 2 * np.pi * 1.0
    hip = np.column_stack([1.2 * t, np.full(T, 0.9)])
    lumbar, shoulder = hip + [0.0, 0.10], hip + [0.0, 0.65]
    legs, q = {}, {}
    # the right leg's segments foreshortened (a leg turned out of the sagittal plane, as in a walk)
    for side, phase, thigh, shank in (("L", 0.0, 0.42, 0.45), ("R", np.pi, 0.36, 0.37)):
        q2 = np.pi / 2 + 0.35 * np.sin(w * t + phase)               # thigh, knee → hip
        q1 = q2 - (0.1 + 0.5 * (1 + np.sin(w * t + phase + 1.0)))   # shank: the knee flexes 6–63°
        knee = hip - thigh * np.column_stack([np.cos(q2), np.sin(q2)])
        ankle = knee - shank * np.column_stack([np.cos(q1), np.sin(q1)])
        legs[side] = (ankle, knee)
        q[side] = np.column_stack([q1, q2, np.full(T, np.pi / 2), np.full(T, np.pi / 2)])
    asis, sacr = pelvis_markers(hip, lumbar)
    lat = np.array([0.0, 1.0, 0.0])

    def to3d(p2, s=0.0):
        return np.column_stack([p2[:, 0], np.zeros(T), p2[:, 1]]) + s * 0.1 * lat

    m = {"LANK": to3d(legs["L"][0], 1), "RANK": to3d(legs["R"][0], -1), "LKNE": to3d(legs["L"][1], 1),
         "RKNE": to3d(legs["R"][1], -1), "LTRO": to3d(hip, 1.5), "RTRO": to3d(hip, -1.5), "LASI": to3d(asis, 1.2),
         "RASI": to3d(asis, -1.2), "SACR": to3d(sacr), "LSHO": to3d(shoulder, 1.8), "RSHO": to3d(shoulder, -1.8)}
    labels = list(m)
    return t, np.stack([m[k] for k in labels], axis=1), labels, q


def test_two_legs_out_of_phase_average_each_legs_angles():
    """Per-segment angles average the two legs' joint angles (exactly here), not the angles of
    the averaged points, which weight each leg by its segment's (projected) length — equal to
    the mean angles only for equal lengths; the default picks per-segment angles because the
    ankles move, and says so."""
    t, x, labels, q = _walking_legs()
    with pytest.warns(SitstandWarning, match="the ankle moves .*per-segment angles, not the chain fit"):
        k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    assert k.angles == "segment, per side"
    expected = 0.5 * (joint_angles(q["L"]) + joint_angles(q["R"]))
    np.testing.assert_allclose(k.theta, expected, atol=1e-9)
    of_points = joint_angles(segment_angles(k.points))  # the averaged legs' angles
    assert np.abs(of_points[:, 1] - expected[:, 1]).max() > 2 * DEG  # measured 2.7°
    # one leg only in the map: that leg's angles
    one = {"ankle": ["LANK"], "knee": ["LKNE"], "trochanter": ["LTRO"]}
    k_l = sagittal_kinematics(t, x, labels, landmark_map=one, forward=[1, 0, 0], angles="segment")
    assert k_l.angles == "segment"
    np.testing.assert_allclose(k_l.theta, joint_angles(q["L"]), atol=1e-9)


def test_auto_keeps_the_chain_fit_where_the_feet_are_planted():
    t, x, labels = posture([80.0, 110.0, 85.0, 95.0], trochanter=True)  # the ankle does not move
    k = sagittal_kinematics(t, x, labels, forward=[1, 0, 0])
    assert k.angles == "chain-fit"
    seg = sagittal_kinematics(t, x, labels, forward=[1, 0, 0], angles="segment")
    assert seg.angles == "segment, per side"   # both legs' markers (symmetric here: same angles)
    np.testing.assert_allclose(seg.theta, k.theta, atol=1e-6)
