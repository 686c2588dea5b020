"""Why can the chain fit lose to per-segment angles on real markers? (issue 13, kinematics point)

The planted motion of sample_data/synth01 (recording sts01, 200 Hz) is turned into markers by
the synthetic subject's own marker model, then given artefacts a real recording has and the
synthetic one lacks, one kind at a time:

* ``noise``: 1 mm white noise on every marker (what synth writes);
* ``knee STA``: the knee marker slides 15 mm along the thigh per 90° of knee flexion (skin over
  the lateral epicondyle; Stagni 2005 report 10–30 mm);
* ``hip STA``: the trochanter markers 20 mm and the ASIS 15 mm per 90° of hip flexion;
* ``ankle STA``: the ankle marker 6 mm along the shank per 30° of shank tilt;
* ``keypoints``: video keypoints (OpenCap): every marker with independent, band-limited
  (0.3–4 Hz) errors of 8 mm RMS, so segment lengths vary frame to frame.

Each case is filtered as the chain does (10 Hz, SPEC §2), the sagittal kinematics computed with
``angles="segment"`` and ``"chain-fit"`` and the variants below, and the joint angles compared
with the planted ones (RMS, degrees, over the recording less 0.5 s at each end):

* ``chain-fit``: fixed ankle, median lengths, pelvis and thorax points (the default before
  ``chain_lengths``);
* ``chain, posture lengths``: the same with ``chain_lengths="posture"`` (lengths linear in
  the joint angles at each segment's ends, :func:`sitstand_cli.signals.kinematics.posture_lengths`);
* ``chain, auto``: ``chain_lengths="auto"``, the default (posture lengths where the posture
  explains ≥ 8 mm of some segment's length change, else median);
* ``no extras``: the chain fit to the knee, hip, lumbar and shoulder only (no ASIS/SACR/C7/CLAV),
  weights 1, fixed ankle, median lengths;
* ``no extras, ankle per frame``: the same rooted at the measured ankle of each frame.

Run: ``python scripts/kinematics_artefacts.py`` (about 10 s). Numbers are in
docs/filtering_and_phases.md §2.1.
"""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitstand_cli.signals import kinematics as kin  # noqa: E402
from sitstand_cli import synth  # noqa: E402
from sitstand_cli.signals.filters import filter_markers  # noqa: E402
from sitstand_cli.model.segments import de_leva  # noqa: E402

RATE = 200.0
CHOSEN: list[str] = []
JOINTS = ("ankle", "knee", "hip", "lumbar")


def _bandlimited(rng: np.random.Generator, shape: tuple[int, ...], rms_m: float) -> np.ndarray:
    from scipy import signal

    sos = signal.butter(2, [0.3, 4.0], "bandpass", fs=RATE, output="sos")
    x = signal.sosfiltfilt(sos, rng.standard_normal(shape), axis=0)
    return x * (rms_m / x.std(axis=0, keepdims=True))


def markers(theta: np.ndarray, case: str, rng: np.random.Generator) -> tuple[np.ndarray, list[str]]:
    """Lab markers (T, 17, 3) of the planted angles with the artefacts of ``case``."""
    truth = np.load(ROOT / "sample_data" / "synth01" / "truth.npz")
    seg = de_leva(72.0, truth["segment_length_m"], "male")
    foot = {"ankle_height_m": 0.08, "heel_x_m": -0.06, "toe_x_m": 0.19}
    sag = synth._sagittal_markers(theta, seg, foot)
    q = np.cumsum(theta, axis=1)
    along = lambda k: np.stack([np.cos(q[:, k]), np.sin(q[:, k])], axis=-1)  # noqa: E731
    knee_flex = theta[:, 1] - np.median(theta[:, 1][theta[:, 1] < np.percentile(theta[:, 1], 20)])
    hip_flex = -(theta[:, 2] - np.median(theta[:, 2][theta[:, 2] > np.percentile(theta[:, 2], 80)]))
    if case in ("knee STA", "all"):
        sag["KNE"] = sag["KNE"] + 0.015 * (knee_flex / (math.pi / 2))[:, None] * along(1)
    if case in ("hip STA", "all"):
        sag["TRO"] = sag["TRO"] + 0.020 * (hip_flex / (math.pi / 2))[:, None] * along(1)
        sag["ASI"] = sag["ASI"] + 0.015 * (hip_flex / (math.pi / 2))[:, None] * along(2)
    if case in ("ankle STA", "all"):
        tilt = math.pi / 2 - theta[:, 0]
        sag["ANK"] = sag["ANK"] + 0.006 * (tilt / (math.pi / 6))[:, None] * along(0)
    pts = np.transpose(synth._lab_markers(sag, (0.6, 0.9), 0.0, 0.08), (2, 1, 0)).copy()  # (T, 17, 3)
    if case in ("keypoints", "all"):
        pts += _bandlimited(rng, pts.shape, 0.008 / math.sqrt(3))
    pts += rng.normal(0.0, 0.001, pts.shape)
    return pts, list(synth.MARKER_LABELS)


def angles(t: np.ndarray, pts: np.ndarray, labels: list[str], variant: str) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filt, _ = filter_markers(pts, RATE, 10.0, 2, 0.1)
        lmap = dict(synth.MARKER_MAP) | {"thorax": ["C7", "CLAV"]}
        if variant == "segment":
            return kin.sagittal_kinematics(t, filt, labels, landmark_map=lmap, angles="segment").theta
        if variant == "chain-fit":
            return kin.sagittal_kinematics(t, filt, labels, landmark_map=lmap, angles="chain-fit",
                                           chain_lengths="median").theta
        if variant == "chain, auto":
            k = kin.sagittal_kinematics(t, filt, labels, landmark_map=lmap, angles="chain-fit", chain_lengths="auto")
            CHOSEN.append(k.chain_lengths)
            return k.theta
        k = kin.sagittal_kinematics(t, filt, labels, landmark_map=lmap, angles="segment")
        P = k.points
        if variant == "chain, posture lengths":
            return kin.sagittal_kinematics(t, filt, labels, landmark_map=lmap, angles="chain-fit",
                                           chain_lengths="posture").theta
        if variant == "no extras":
            q, _ = kin.chain_fit_angles(P, k.segment_length_m)
        elif variant == "no extras, ankle per frame":
            q, _ = kin.chain_fit_angles(P, k.segment_length_m, ankle="per-frame")
        else:
            raise ValueError(variant)
        return kin.joint_angles(q)


def main() -> None:
    truth = np.load(ROOT / "sample_data" / "synth01" / "truth.npz")
    theta = truth["sts01_marker_theta"]
    t = truth["sts01_marker_t_s"]
    keep = (t > t[0] + 0.5) & (t < t[-1] - 0.5)
    variants = ("segment", "chain-fit", "chain, posture lengths", "chain, auto", "no extras, ankle per frame", "no extras")
    cases = ("noise", "knee STA", "hip STA", "ankle STA", "keypoints", "all")
    print(f"{'case':<11} {'angles':<27} " + " ".join(f"{j:>7}" for j in JOINTS) + "   (RMS error, deg)")
    for case in cases:
        pts, labels = markers(theta, case, np.random.default_rng(1))
        for v in variants:
            th = angles(t, pts, labels, v)
            err = np.degrees(th[keep] - theta[keep])
            rms = np.sqrt(np.nanmean(err ** 2, axis=0))
            chosen = f"   (chose {CHOSEN[-1]})" if v == "chain, auto" else ""
            print(f"{case:<11} {v:<27} " + " ".join(f"{r:7.2f}" for r in rms) + chosen)
        print()


if __name__ == "__main__":
    main()
