"""Anatomical zero (issue 14 item 4): joint angles referenced to the subject's upright posture
where the markers' landmarks leave it far from the model's θ = (90°, 0, 0, 0)."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import SAMPLE_DATA
from sitstand_cli.signals.anatomical import anatomical_zero, apply_offsets
from sitstand_cli.errors import SitstandError
from sitstand_cli.io.store import load_manifest, read_arrays

D = np.pi / 180
#: The synthetic subject's designed standing posture (synth._STAND_DEG): q = (84°, 94°, 88°, 86°).
SYNTH_STANDING_DEG = np.array([84.0, 10.0, -6.0, -2.0])
PELVIS = ("LASI", "RASI", "SACR")
TILT_DEG = 40.0  # real pelvis markers: the hip → L5/S1 line leans ~40° back at upright standing


def test_offsets_only_where_upright_standing_is_far_from_the_model():
    up = np.radians([[84.0, 10.0, 39.8, -41.5]] * 50)
    z = anatomical_zero([], [("a", up)])
    np.testing.assert_allclose(np.degrees(z.offsets_rad), [0.0, 0.0, 39.8, -41.5], atol=1e-9)
    assert list(z.rezeroed) == [False, False, True, True] and "quiet standing" in z.source
    full = anatomical_zero([], [("a", up)], min_deg=0.0)  # the classic static-trial zero
    np.testing.assert_allclose(np.degrees(full.offsets_rad), [-6.0, 10.0, 39.8, -41.5], atol=1e-9)
    # a static trial wins over quiet standing in auto; 'standing' picks the quiet standing
    static = np.radians([[90.0, 0.0, 30.0, -30.0]] * 10)
    assert anatomical_zero([("s", static)], [("a", up)]).source.startswith("static trial (s)")
    np.testing.assert_allclose(np.degrees(anatomical_zero([("s", static)], [("a", up)]).offsets_rad), [0, 0, 30, -30])
    assert "quiet standing" in anatomical_zero([("s", static)], [("a", up)], mode="standing").source
    assert not anatomical_zero([("s", static)], [("a", up)], mode="none").offsets_rad.any()
    with pytest.raises(SitstandError, match='role = "static"'):
        anatomical_zero([], [("a", up)], mode="static")
    nothing = anatomical_zero([], [("a", up[:0])])
    assert not nothing.offsets_rad.any() and nothing.warnings
    th, q = apply_offsets(up, np.cumsum(up, axis=1), z.offsets_rad)
    np.testing.assert_allclose(np.degrees(th[0]), [84.0, 10.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(q, np.cumsum(th, axis=1), atol=1e-12)  # q stays the sum of θ


def _tilt_pelvis(c3d: Path, deg: float) -> None:
    """Rotate the pelvis markers, in the sagittal plane (lab x–z: the synthetic subject faces
    +x), about the hip joint centre (trochanter mid-point) by ``deg`` (counter-clockwise = the
    pelvis line leaning back), rigidly with the pelvis."""
    import ezc3d

    c = ezc3d.c3d(str(c3d))
    labels = c["parameters"]["POINT"]["LABELS"]["value"]
    pts = np.array(c["data"]["points"], float)  # (4, M, T), mm
    hip = 0.5 * (pts[:3, labels.index("LTRO")] + pts[:3, labels.index("RTRO")])
    a = np.radians(deg)
    for lab in PELVIS:
        d = pts[:3, labels.index(lab)] - hip
        x = hip[0] + np.cos(a) * d[0] - np.sin(a) * d[2]
        z = hip[2] + np.sin(a) * d[0] + np.cos(a) * d[2]
        pts[0, labels.index(lab)], pts[2, labels.index(lab)] = x, z
    c["data"]["points"] = pts
    c.write(str(c3d))


def _segment(tmp: Path, name: str, edit=None, **params):
    from sitstand_cli import steps
    from sitstand_cli.steps.ingest import ingest_subject

    subj = Path(shutil.copytree(SAMPLE_DATA / "synth01", tmp / name / "subject"))
    if edit is not None:
        edit(subj)
    ds = tmp / name / "ds"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ingest_subject(subj, ds)
        steps.run_filter(ds)
        res = steps.run_segment_phases(ds, steps.PhaseParams(**params))
    return ds, res, [str(w.message) for w in caught]


def _real_like(subj: Path) -> None:
    for rec in ("sts01", "sts02"):
        _tilt_pelvis(subj / f"{rec}.c3d", TILT_DEG)


@pytest.fixture(scope="module")
def subjects(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("anatomical")
    return {"synthetic": _segment(tmp, "synthetic"), "real-like": _segment(tmp, "real-like", _real_like)}


def _theta(ds: Path) -> np.ndarray:
    w, _ = read_arrays(ds / "phases/windows_fine.parquet")
    return np.column_stack([w[f"theta_{k}"] for k in range(1, 5)])


def test_synthetic_subject_offsets_below_one_degree(subjects):
    _, res, _ = subjects["synthetic"]
    az = res.summary["anatomical_zero"]
    offs = np.array(list(az["offsets_deg"].values()))
    assert np.all(np.abs(offs) < 1.0)
    assert "quiet standing in the sit-to-stand recordings (sts01, sts02)" == az["source"]
    # the upright posture measured is the designed one (the quiet standing between the rises)
    np.testing.assert_allclose(list(az["standing_deg"].values()), SYNTH_STANDING_DEG, atol=0.5)
    assert az["samples"] > 1000  # measured 2790 (200 Hz: 14 s of quiet standing)


def test_real_like_markers_are_re_zeroed_at_hip_and_lumbar(subjects):
    """Pelvis markers tilted 40° back: θ3 + 40°, θ4 − (40° + the HAT's change). After the
    offsets quiet standing is (90°, 0, 0, 0) at the re-zeroed hip and lumbar (within 5°), ankle
    and knee keep the subject's posture. During the rise the misplaced L5/S1 (7 cm behind the
    true one) is no constant offset: the chain fit with constant segment lengths bends the hip
    and lumbar angles by up to 6.6° from the untilted subject's (RMS 4.6°); ankle, knee < 0.5°."""
    ds_s, res_s, _ = subjects["synthetic"]
    ds_r, res_r, caught = subjects["real-like"]
    az = res_r.summary["anatomical_zero"]
    offs = np.array(list(az["offsets_deg"].values()))
    up = np.array(list(az["standing_deg"].values()))
    assert offs[0] == 0.0 and offs[1] == 0.0
    # offset = the upright angle measured: the true posture plus the tilt (measured +41.2° at the
    # hip; the lumbar also takes HAT's turn as L5/S1 moves back, measured −49.8°)
    assert offs[2] == pytest.approx(SYNTH_STANDING_DEG[2] + TILT_DEG, abs=2.0)
    assert offs[3] < SYNTH_STANDING_DEG[3] - TILT_DEG + 2.0
    assert list(az["rezeroed"].values()) == [False, False, True, True]
    assert any("re-zeroed hip" in w for w in caught)
    corrected = up - offs
    np.testing.assert_allclose(corrected[2:], [0.0, 0.0], atol=5.0)
    np.testing.assert_allclose(corrected[:2], SYNTH_STANDING_DEG[:2], atol=0.5)  # posture kept
    # the windows: same repetitions, angles as the untilted subject's
    rs = read_arrays(ds_s / "phases/repetitions.parquet")[0]
    rr = read_arrays(ds_r / "phases/repetitions.parquet")[0]
    np.testing.assert_allclose(rr["seat_off_s"], rs["seat_off_s"], atol=1e-9)
    th_s, th_r = _theta(ds_s), _theta(ds_r)
    ok = np.isfinite(th_s).all(1) & np.isfinite(th_r).all(1)
    d = np.degrees(th_r[ok] - th_s[ok])
    worst, rms = np.abs(d).max(axis=0), np.sqrt((d**2).mean(axis=0))
    assert np.all(worst[:2] < 0.5), worst          # measured 0.15°, 0.40°
    assert np.all(worst[2:] < 8.0), worst          # measured 6.5°, 6.6°
    # measured 4.6°, 4.2° with median chain lengths; 5.3°, 3.3° with chain_lengths 'auto' (the
    # tilted pelvis markers change the measured lengths with the posture, docs §2.1)
    assert np.all(rms[2:] < 6.0), rms
    w, meta = read_arrays(ds_r / "phases/windows_fine.parquet")
    assert meta["anatomical_zero"]["offsets_deg"]["hip"] == pytest.approx(offs[2])  # stored with the kinematics


def test_static_trial_and_switching_off(subjects, tmp_path):
    def with_static(subj: Path) -> None:
        _real_like(subj)
        p = subj / "subject.toml"
        p.write_text(p.read_text().replace('[emg]', '[[recording]]\nname = "static1"\nfile = "sts02.c3d"\n'
                                                      'role = "static"\n\n[emg]', 1))

    # a static trial needs neither EMG nor force (none are read from it without a force_file)
    ds, res, _ = _segment(tmp_path, "static", with_static)
    assert load_manifest(ds)["recordings"]["static1"]["streams"] == ["markers"]
    az = res.summary["anatomical_zero"]
    assert az["source"] == "static trial (static1)"
    assert az["offsets_deg"]["hip"] == pytest.approx(SYNTH_STANDING_DEG[2] + TILT_DEG, abs=2.0)
    ds_r, _, _ = subjects["real-like"]
    from sitstand_cli import steps

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        zeroed = _theta(ds_r)
        hip_offset = subjects["real-like"][1].summary["anatomical_zero"]["offsets_deg"]["hip"]
        off = steps.run_segment_phases(ds_r, steps.PhaseParams(anatomical_zero="none"), force=True)
        assert not any(off.summary["anatomical_zero"]["offsets_deg"].values())
        raw = _theta(ds_r)
        np.testing.assert_allclose(np.degrees(raw - zeroed)[:, 2], hip_offset, atol=6e-4)  # (summary: 3 decimals) the tilt is back in θ3
        with pytest.raises(SitstandError, match='role = "static"'):
            steps.run_segment_phases(ds_r, steps.PhaseParams(anatomical_zero="static"), force=True)
        with pytest.raises(SitstandError, match="anatomical_zero"):
            steps.run_segment_phases(ds_r, steps.PhaseParams(anatomical_zero="upright"), force=True)
        steps.run_segment_phases(ds_r, steps.PhaseParams(), force=True)  # leave the shared dataset as it was


# -- video-based markers (issue 20): keypoints jitter while the person stands still ----------

VIDEO_NOISE_M = 0.005  # RMS per coordinate, band 0.3–4 Hz: standing-still speeds 0.05–0.1 m/s


def _video_noise(c3d: Path, seed: int) -> None:
    """Add video-keypoint-like errors to every marker: independent per marker and axis,
    band-limited (0.3–4 Hz, so segment lengths change frame to frame and the points drift),
    ``VIDEO_NOISE_M`` RMS — as triangulated keypoints and the markers augmented from them move."""
    import ezc3d
    from scipy import signal

    c = ezc3d.c3d(str(c3d))
    pts = np.array(c["data"]["points"], float)  # (4, M, T), mm
    rate = float(c["parameters"]["POINT"]["RATE"]["value"][0])
    sos = signal.butter(2, [0.3, 4.0], "bandpass", fs=rate, output="sos")
    n = signal.sosfiltfilt(sos, np.random.default_rng(seed).standard_normal(pts[:3].shape), axis=-1)
    pts[:3] += 1000.0 * VIDEO_NOISE_M * n / n.std(axis=-1, keepdims=True)
    c["data"]["points"] = pts
    c.write(str(c3d))


def _video(subj: Path) -> None:
    for k, rec in enumerate(("sts01", "sts02")):
        _video_noise(subj / f"{rec}.c3d", seed=k)


def _video_real_like(subj: Path) -> None:
    _real_like(subj)
    _video(subj)


@pytest.fixture(scope="module")
def video_subjects(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("anatomical_video")
    return {"video": _segment(tmp, "video", _video), "video real-like": _segment(tmp, "video-real", _video_real_like)}


def _quiet_with(ds: Path, name: str, **limits) -> np.ndarray:
    from sitstand_cli.signals.anatomical import quiet_standing
    from sitstand_cli.signals.kinematics import time_derivative

    k, _ = read_arrays(ds / f"phases/{name}/kinematics.parquet")
    t = k["time"]
    pts = np.stack([np.column_stack([k[f"{lm}_x"], k[f"{lm}_z"]]) for lm in
                    ("ankle", "knee", "hip", "lumbar", "shoulder")], axis=1)
    th = np.column_stack([k[f"theta_{j}"] for j in range(1, 5)])
    return quiet_standing(t, pts, time_derivative(pts, t, 1), th, **limits)


def test_quiet_standing_found_on_video_like_markers(video_subjects):
    """The synthetic subject with video-like marker errors: the fixed 0.05 m/s limit finds no
    quiet standing (the keypoints move faster than that while the person stands still); the
    limit from the recording's own noise finds it, and the upright posture is the designed one."""
    ds, res, caught = video_subjects["video"]
    az = res.summary["anatomical_zero"]
    assert az["samples"] > 1000, az            # measured 3071 (clean markers: 2790)
    np.testing.assert_allclose(list(az["standing_deg"].values()), SYNTH_STANDING_DEG, atol=1.5)  # measured ≤ 0.06°
    assert not any(az["rezeroed"].values())    # real posture kept: nothing is 15° off
    assert not any("no quiet standing" in w for w in caught)
    fixed = _quiet_with(ds, "sts01", max_speed_cap_m_s=0.05)
    assert fixed.sum() < 0.05 * _quiet_with(ds, "sts01").sum()  # measured 0 with the old limit, 1555 with the new


def test_video_like_real_like_markers_re_zeroed_within_5_degrees(video_subjects):
    """Video-like errors and pelvis markers 40° off: quiet standing found, hip and lumbar
    re-zeroed, and there every re-zeroed joint stands within 5° of the model's zero (issue 20's
    bar); ankle and knee keep the subject's posture."""
    _, res, caught = video_subjects["video real-like"]
    az = res.summary["anatomical_zero"]
    assert az["samples"] > 1000, az
    assert list(az["rezeroed"].values()) == [False, False, True, True]
    up = np.array(list(az["standing_deg"].values()))
    corrected = up - np.array(list(az["offsets_deg"].values()))
    model = np.array(list(az["model_standing_deg"].values()))
    rez = np.array(list(az["rezeroed"].values()))
    assert np.all(np.abs(corrected - model)[rez] < 5.0), corrected
    np.testing.assert_allclose(corrected[:2], SYNTH_STANDING_DEG[:2], atol=1.5)
    assert any("re-zeroed hip" in w for w in caught)


def test_quiet_speed_limit_from_the_recordings_noise():
    from sitstand_cli.signals.anatomical import quiet_speed_limit, quiet_standing

    T = 1000
    v = np.zeros((T, 5, 2))
    v[:, 2, 0] = np.linspace(0.0, 1.0, T)    # the fastest point: 10th percentile 0.1 m/s
    assert quiet_speed_limit(v) == pytest.approx(0.15)                          # 2 × 0.1, capped at 0.15
    assert quiet_speed_limit(v * 0.3) == pytest.approx(2 * 0.03, rel=1e-9)     # 2 × 0.03
    assert quiet_speed_limit(v * 0.1) == pytest.approx(0.05)                   # never below 0.05
    assert quiet_speed_limit(v, max_speed_cap_m_s=0.05) == pytest.approx(0.05)  # the fixed limit
    # a recording in motion throughout (walking at 1.2 m/s, hip bobbing 2 cm): no quiet standing
    t = np.arange(T) / 100.0
    pts = np.zeros((T, 5, 2))
    pts[..., 0] = 1.2 * t[:, None]
    pts[:, :, 1] = np.array([0.08, 0.5, 0.95, 1.05, 1.45]) + 0.01 * np.sin(2 * np.pi * t)[:, None]
    vel = np.gradient(pts, t, axis=0)
    assert not quiet_standing(t, pts, vel, np.zeros((T, 4))).any()
    z = anatomical_zero([], [("walk", np.zeros((0, 4)))])  # the step stores and prints its warnings
    assert "no quiet standing found" in z.warnings[0] and "noise-based limit" in z.warnings[0]
    assert not z.offsets_rad.any() and z.source == "none found"
