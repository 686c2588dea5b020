"""Benchmark: filter + sagittal kinematics + sit-to-stand segmentation of a 150 s recording at
the paper's rates (13 EMG at 1 kHz, 17 markers at 200 Hz, 4 force channels at 64 Hz).

The recording is synthetic: 28 sit-to-stand / stand-to-sit cycles of 5.3 s, the segment angles
interpolated (PCHIP) through seated, lean, seat-off, knee-forward and standing poses, markers
placed from the sagittal points (pelvis markers by the inverse of the landmarks template),
millimetre noise; EMG = white noise modulated by bursts around each rise; seat force 400 N
seated, 0 standing. Goal: total < 0.5 s on the 2-core machine.

    /work/venv/bin/python benchmarks/bench_phases.py
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.signal import sosfiltfilt

from sitstand_cli.signals import landmarks
from sitstand_cli.signals.filters import EmgFilterParams, butter_sos, filter_emg, filter_force, filter_markers
from sitstand_cli.signals.kinematics import sagittal_kinematics, sagittal_points_from_angles
from sitstand_cli.errors import SitstandWarning
from sitstand_cli.signals.phases import segment_recording, summarise

DURATION_S = 150.0
CYCLE_S = 5.3
LENGTHS = np.array([0.45, 0.42, 0.10, 0.55])
DEG = np.pi / 180
# key poses (cycle time s, q1..q4 deg): seated, lean starts, seat-off, knee forward, standing,
# standing, sit-down, seated
KEYS = [
    (0.0, (90, 180, 90, 90)), (0.35, (90, 180, 88, 88)), (1.0, (82, 172, 55, 50)),
    (1.4, (76, 140, 68, 62)), (1.9, (90, 92, 88, 88)), (3.0, (90, 92, 88, 88)),
    (4.2, (90, 180, 90, 90)), (CYCLE_S, (90, 180, 90, 90)),
]


def synth(rng):
    tm = np.arange(int(DURATION_S * 200)) / 200.0
    kt = np.array([k[0] for k in KEYS])
    kq = np.array([k[1] for k in KEYS], float) * DEG
    q = PchipInterpolator(kt, kq, axis=0)(np.mod(tm, CYCLE_S))
    pts = sagittal_points_from_angles(q, LENGTHS)
    # pelvis markers that the template maps back to hip and lumbar
    c = np.subtract(landmarks.HIP_TEMPLATE, landmarks.LUMBAR_TEMPLATE)
    v = pts[:, 2] - pts[:, 3]
    ang = np.arctan2(v[:, 1], v[:, 0]) - np.arctan2(c[1], c[0])
    asis, sacr = landmarks.pelvis_markers_for(pts[:, 3], np.stack([np.cos(ang), np.sin(ang)], 1), LENGTHS[2] / np.hypot(*c))
    f, lat, z = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])

    def m3(p2, side):
        return p2[:, :1] * f + p2[:, 1:2] * z + side * lat

    ankle, knee, hip, _, sho = (pts[:, k] for k in range(5))
    thigh = 0.5 * (knee + hip)
    shank = 0.5 * (ankle + knee)
    foot = ankle + [0.15, -0.05]
    heel = ankle + [-0.05, -0.05]
    markers = {
        "LASI": m3(asis, 0.12), "RASI": m3(asis, -0.12), "SACR": m3(sacr, 0.0),
        "LKNE": m3(knee, 0.1), "RKNE": m3(knee, -0.1), "LANK": m3(ankle, 0.1), "RANK": m3(ankle, -0.1),
        "LTOE": m3(foot, 0.1), "RTOE": m3(foot, -0.1), "LHEE": m3(heel, 0.1), "RHEE": m3(heel, -0.1),
        "LTHI": m3(thigh, 0.14), "RTHI": m3(thigh, -0.14), "LTIB": m3(shank, 0.12), "RTIB": m3(shank, -0.12),
        "LSHO": m3(sho, 0.18), "RSHO": m3(sho, -0.18),
    }
    labels = list(markers)
    x = np.stack([markers[k] for k in labels], axis=1) + rng.normal(0, 1e-3, (tm.size, len(labels), 3))

    te = np.arange(int(DURATION_S * 1000)) / 1000.0
    phase = np.mod(te, CYCLE_S)
    burst = 0.1 + np.exp(-(((phase - 1.1) / 0.4) ** 2))
    emg = rng.standard_normal((te.size, 13)) * burst[:, None] * 1e-4

    tf = np.arange(int(DURATION_S * 64)) / 64.0
    pf = np.mod(tf, CYCLE_S)
    seated = np.interp(pf, [0, 0.95, 1.05, 4.15, 4.25, CYCLE_S], [1, 1, 0, 0, 1, 1])
    force = np.stack([20 * seated, 400 * seated, 5 * np.ones_like(tf), 750 - 350 * seated], axis=1)
    force += rng.normal(0, 1.0, force.shape)
    return (te, emg), (tm, x, labels), (tf, force)


def run_once(te, emg, tm, xm, labels, tf, force):
    """The chain once; returns the part timings (s), the kinematics and the segmentation."""
    timings = {}
    t0 = time.perf_counter()
    emg_f = filter_emg(emg, 1000.0, EmgFilterParams())
    timings["filter EMG (13 × 150 000: band-pass, rectify, envelope)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    xm_f, _gaps = filter_markers(xm, 200.0)
    timings["filter markers (17 × 30 000 × 3)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    force_f = filter_force(force, 64.0)
    timings["filter force (4 × 9 600)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    kin = sagittal_kinematics(tm, xm_f, labels)
    timings["sagittal kinematics (forward, points, q, θ, derivatives)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SitstandWarning)  # the last window leaves the recording
        seg = segment_recording(
            "bench", tf, force_f[:, 1],
            kin_time_s=kin.time_s, shoulder_vx_m_s=kin.shoulder_vx_m_s, shoulder_vz_m_s=kin.shoulder_vz_m_s,
            knee_x_m=kin.knee_x_m,
            streams={"emg": (te, emg_f), "theta": (kin.time_s, kin.theta), "dtheta": (kin.time_s, kin.dtheta),
                     "force": (tf, force_f)},
        )
    timings["segmentation + windows (1 kHz and 200 points)"] = time.perf_counter() - t0
    return timings, kin, seg


def main() -> None:
    rng = np.random.default_rng(0)
    (te, emg), (tm, xm, labels), (tf, force) = synth(rng)
    baseline = np.inf
    sos = butter_sos(10.0, 1000.0, 2, "highpass")
    runs = []
    for _ in range(3):  # best of 3 (the machine is shared)
        t0 = time.perf_counter()
        sosfiltfilt(sos, emg, axis=0)
        baseline = min(baseline, time.perf_counter() - t0)
        timings, kin, seg = run_once(te, emg, tm, xm, labels, tf, force)
        runs.append(timings)
    timings = {k: min(r[k] for r in runs) for k in runs[0]}

    total = sum(timings.values())
    width = max(len(k) for k in timings)
    for k, v in timings.items():
        print(f"{k:<{width}}  {1e3 * v:8.1f} ms")
    print(f"{'total':<{width}}  {1e3 * total:8.1f} ms   (goal < 500 ms; best of 3 per part)")
    print(f"baseline: one sosfiltfilt pass over the EMG {1e3 * baseline:.1f} ms; "
          f"EMG chain / baseline = {next(iter(timings.values())) / baseline:.2f}")
    s = summarise(seg.repetitions)
    print(f"repetitions kept {s['n']} (dropped {s['n_dropped']}); forward {kin.forward_method} "
          f"{np.round(kin.forward, 3)}; segment lengths {np.round(kin.segment_length_m, 3)} m")
    for p in ("phase1_s", "phase2_s", "phase3_s", "phase4_s"):
        d = s[p]
        paper = f"{d['paper_mean']:.2f}" + ("" if d["paper_sd"] is None else f" ± {d['paper_sd']:.2f}")
        print(f"  {p}: {d['mean']:.3f} ± {d['sd']:.3f} s   (paper {paper} s)")
    print("status:", "OK" if total < 0.5 else "SLOWER THAN GOAL")


if __name__ == "__main__":
    main()
