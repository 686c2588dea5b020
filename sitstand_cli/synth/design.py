"""The subject's setting: the reference body the defaults were designed on and how another body
scales from it (chair, foot, seated hip x), the mean poses, the schedule of the repetitions, and
the checks of :func:`~sitstand_cli.synth.make_subject`'s options and muscle parameters."""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
from scipy import optimize

from sitstand_cli.errors import SitstandError, check_option
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.muscles import MuscleParams
from sitstand_cli.model.segments import SegmentParams, de_leva

from ._common import _DEG, WINDOW_HALF_S
from .motion import _STD_DURATION_S, _com_coefficients, _seated_pose, default_lengths


# ============================================================================================
# the reference body, another body's setting, the schedule


#: The reference body the defaults below were designed and measured on (the sample subject:
#: 72 kg, 1.74 m, male). For another body, the lengths of the setting scale by height / this
#: (geometric similarity): the chair height (when no chair is given), the foot (heel and toe x,
#: when not given) and the seated hip x with its SD. docs/synth.md.
REF_HEIGHT_M = 1.74
#: The reference body's foot: heel and toe x from the ankle, m.
_REF_FOOT_X_M = (-0.06, 0.19)
#: Default mean poses and their per-repetition SDs: seated hip x (m, from the ankle, for the
#: reference body), seated pelvis / HAT angles (deg), the lean at seat-off (deg).
_POSES = {
    "seated_xh0": (-0.24, 0.004), "seated_q3": (88.0, 2.0), "seated_q4": (84.0, 1.5),
    "lean_q3": (48.0, 1.5), "lean_q4": (36.0, 1.5),
}
#: Standing pose θ1 (deg), knee flexion θ2 (deg), absolute pelvis / HAT angles (deg).
_STAND_DEG = {"q1": 84.0, "theta2": 10.0, "q3": 88.0, "q4": 86.0}
#: Trunk lean of the stand-to-sit (absolute pelvis / HAT angles, deg).
_STD_DEG = {"q4": 45.0, "q3": 55.0}
#: Seated centre of pressure under the feet that sets the seat load (m from the ankle): the chair
#: carries W (x_cop − x_CoM)/(x_cop − x_hip). 3 cm: the feet carry enough of the weight for the
#: knee-extension moment that the passive vasti need (seated knee flexors ~0.85 active instead
#: of ~0.98 at 10 cm) while the ankle keeps a small plantarflexion moment.
_SEATED_COP_X_M = 0.03
#: Margins around each repetition in the schedule, s: first seat-off, after the seat-off to
#: the stand-to-sit, the stand-to-sit, quiet sitting after it before the next window.
_SCHEDULE = {"first_seat_off_s": 3.0, "stand_min_s": 1.0, "sit_min_s": 0.6, "tail_s": 0.5}


#: The reference body's mass, kg (the sample subject).
REF_MASS_KG = 72.0


def _body_chair(height_m: float, body_mass_kg: float | None = None) -> sk.ChairParams:
    """The chair for a body of ``height_m`` (and ``body_mass_kg``) when the caller gave none:
    SPEC §6's, its seat height scaled by height / :data:`REF_HEIGHT_M` (a lab sets the seat to the
    subject's leg length; the sample body keeps SPEC's 0.555 m exactly). With the mass, the seat is
    also raised by what the body sinks into SPEC's spring (k_z = 10 kN/m) beyond the reference's
    sink scaled with height — the reference sinks ≈ 4.5 cm (``_SEATED_DEPTH_M``), a body sinks that
    × mass / 72 kg — so the seated hip height, and with it the seated knee angle, scale with height
    as the rest of the setting does: H = 0.555 s + 0.045 (m / 72 − s) m. (Without it a 150 kg,
    1.5 m body sat 6 cm deeper, its knee so flexed that the passive vasti needed more flexor
    torque than the scaled muscles have: docs/synth.md.)"""
    from .motion import _SEATED_DEPTH_M

    ref = sk.ChairParams()
    s = float(height_m) / REF_HEIGHT_M
    h = ref.height_m * s
    if body_mass_kg is not None:
        h += _SEATED_DEPTH_M * (float(body_mass_kg) / REF_MASS_KG - s)
    return sk.ChairParams(height_m=h, k_z_n_per_m=ref.k_z_n_per_m,
                          c_x_ns_per_m=ref.c_x_ns_per_m, c_z_ns_per_m=ref.c_z_ns_per_m)


def _lean_com_x(xh0: float, seg: SegmentParams, chair: sk.ChairParams) -> float:
    """CoM x (m) of the seated leg pose with hip x ``xh0`` and the trunk at the mean lean of
    seat-off (:data:`_POSES`): where the CoM leaves the seat."""
    q3, q4 = _POSES["lean_q3"][0] * _DEG, _POSES["lean_q4"][0] * _DEG
    b = _com_coefficients(seg)
    return _seated_pose(xh0, q3, q4, seg, chair)["kleg"] + b[2] * math.cos(q3) + b[3] * math.cos(q4)


def _seated_hip_x(seg: SegmentParams, chair: sk.ChairParams, scale: float) -> float:
    """Mean seated hip x (m from the ankle) of this body on ``chair``: the one that puts the CoM
    at the seat-off lean (:func:`_lean_com_x`) where the reference body's is (−0.029 m at hip x
    −0.24 m), times ``scale`` (height / :data:`REF_HEIGHT_M`), rounded to 0.1 mm (the reference
    body gets −0.24 m exactly). So the CoM leaves the seat as far over the (scaled) feet for the
    body's own segment proportions: de Leva's female legs (thigh 0.85 of the shank, the male's
    0.97) and trunk put it 1.2–1.4 cm further back at the same scaled hip x (docs/synth.md)."""
    ref_seg = de_leva(72.0, default_lengths(REF_HEIGHT_M, "male"), "male")
    x0 = _POSES["seated_xh0"][0]
    target = _lean_com_x(x0, ref_seg, sk.ChairParams()) * scale
    f = lambda x: _lean_com_x(x, seg, chair) - target  # noqa: E731
    lo, hi = x0 * scale - 0.1, x0 * scale + 0.1
    if not f(lo) < 0.0 < f(hi):
        raise SitstandError("synthetic pose: no seated hip position puts this body's CoM over the feet at seat-off")
    return float(round(optimize.brentq(f, lo, hi, xtol=1e-12), 4))


def _min_duration_s(n: int) -> float:
    """Shortest recording that holds ``n`` repetitions with the schedule margins, s."""
    S = _SCHEDULE
    per_rep_min = WINDOW_HALF_S + 0.2 + S["stand_min_s"] + _STD_DURATION_S + S["sit_min_s"] + WINDOW_HALF_S
    last = WINDOW_HALF_S + 0.2 + S["stand_min_s"] + _STD_DURATION_S + S["tail_s"]
    return S["first_seat_off_s"] + (n - 1) * per_rep_min + last


def default_duration_s(repetitions: int) -> float:
    """The recording length :func:`make_subject` uses when ``duration_s`` is None: the shortest
    schedule plus 0.6 s, rounded up to 0.5 s (34 s for 5 repetitions)."""
    return math.ceil((_min_duration_s(repetitions) + 0.6) * 2.0) / 2.0


def _schedule(rng, n: int, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Planned seat-off times and stand-to-sit starts (absolute, s)."""
    S = _SCHEDULE
    per_rep_min = WINDOW_HALF_S + 0.2 + S["stand_min_s"] + _STD_DURATION_S + S["sit_min_s"] + WINDOW_HALF_S
    need = _min_duration_s(n)
    if duration_s < need:
        raise SitstandError(f"duration_s = {duration_s:g} s is too short for {n} repetitions: needs at least {need:.1f} s")
    slack = duration_s - need
    period = per_rep_min + slack / max(n, 1)
    seat_off = S["first_seat_off_s"] + slack / (2 * max(n, 1)) + period * np.arange(n)
    jitter = rng.uniform(-0.25, 0.25, n) * min(1.0, slack / max(n, 1))
    seat_off = seat_off + jitter
    stand = np.minimum(
        S["stand_min_s"] + 0.5 * (period - per_rep_min),
        np.r_[seat_off[1:] - WINDOW_HALF_S - S["sit_min_s"] - _STD_DURATION_S, duration_s - S["tail_s"] - _STD_DURATION_S]
        - seat_off - WINDOW_HALF_S - 0.2,
    )
    std_start = seat_off + WINDOW_HALF_S + 0.2 + np.maximum(stand, S["stand_min_s"])
    return seat_off, std_start


# ============================================================================================
# options


#: Accepted body height, m: a small child (1.0 m) to a tall adult (docs/synth.md, *Any body*).
HEIGHT_RANGE_M = (1.0, 2.2)
#: Accepted body mass, kg: a small child (15 kg) to a large adult (150 kg); the muscles are scaled
#: to the body (model.muscles.scale_to_subject), extrapolated from adults for children.
BODY_MASS_RANGE_KG = (15.0, 150.0)
#: Accepted body-mass index, kg/m², with the reason a body beyond each end is not human: the
#: lowest BMI compatible with life is about 12 (men) and 11 (women) (Henry 1990, Eur J Clin Nutr
#: 44:329); above 70 is beyond the heaviest adults who rise from a chair without help.
BMI_RANGE = (10.0, 70.0)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) \
        and math.isfinite(float(v))


def _validate_options(o: dict) -> None:
    """Every option of :func:`make_subject`, checked before anything is created; one
    :class:`SitstandError` line naming the first bad option."""
    def need_int(name, lo, hi=None):
        v = o[name]
        if not _is_int(v) or v < lo or (hi is not None and v > hi):
            what = f"≥ {lo}" if hi is None else f"in {lo}..{hi}"
            raise SitstandError(f"{name} must be an integer {what}, got {v!r}")

    def need_real(name, what, ok):
        v = o[name]
        if not _is_real(v) or not ok(float(v)):
            raise SitstandError(f"{name} must be {what}, got {v!r}")

    # upper bounds: what one synthetic subject can hold without hours of work or gigabytes of memory
    # (a 1800-s recording is 360 000 marker frames, ~3 GB while written; docs/synth.md)
    need_int("seed", 0, 2**32 - 1)
    need_int("recordings", 1, 50)
    need_int("repetitions", 1, 100)
    need_int("n_synergies", 1, 4)
    if not isinstance(o["subject_id"], str) or not o["subject_id"].strip():
        raise SitstandError(f"subject_id must be a non-empty string, got {o['subject_id']!r}")
    check_option("sex", o["sex"], ("male", "female"))
    if o["duration_s"] is not None:
        need_real("duration_s", "a number in (0, 1800] (s)", lambda v: 0 < v <= 1800)
        need = _min_duration_s(int(o["repetitions"]))
        if o["duration_s"] < need:
            raise SitstandError(f"duration_s = {o['duration_s']:g} s is too short for {o['repetitions']} "
                                f"repetitions: needs at least {need:.1f} s")
    lo, hi = BODY_MASS_RANGE_KG
    need_real("body_mass_kg", f"a number in {lo:g}..{hi:g} (kg: a small child to a large adult, the bodies synth "
              "scales its muscles and motion to)", lambda v: lo <= v <= hi)
    lo, hi = HEIGHT_RANGE_M
    need_real("height_m", f"a number in {lo:g}..{hi:g} (m: a small child to a tall adult)", lambda v: lo <= v <= hi)
    bmi = float(o["body_mass_kg"]) / float(o["height_m"]) ** 2
    lo, hi = BMI_RANGE
    if bmi < lo:
        raise SitstandError(f"body_mass_kg {o['body_mass_kg']:g} at height_m {o['height_m']:g} is a body-mass index of "
                            f"{bmi:.1f} kg/m², below {lo:g}: no living human is that light for the height (the "
                            "lowest BMI compatible with life is about 11-12 kg/m²)")
    if bmi > hi:
        raise SitstandError(f"body_mass_kg {o['body_mass_kg']:g} at height_m {o['height_m']:g} is a body-mass index of "
                            f"{bmi:.1f} kg/m², above {hi:g}: not a human body that rises from a chair unaided")
    for name in ("marker_noise_m", "force_noise_n", "emg_noise_v"):
        need_real(name, "a number ≥ 0", lambda v: v >= 0)
    for name in ("facing_deg", "ankle_height_m", "heel_x_m", "toe_x_m"):
        if o[name] is not None or name in ("facing_deg", "ankle_height_m"):
            need_real(name, "a finite number", lambda v: True)
    # the foot the caller did not give scales with the body (height valid by now): docs/synth.md
    ref_heel, ref_toe = _REF_FOOT_X_M
    scale = float(o["height_m"]) / REF_HEIGHT_M
    if o["heel_x_m"] is None:
        o["heel_x_m"] = ref_heel * scale
    if o["toe_x_m"] is None:
        o["toe_x_m"] = ref_toe * scale
    if not o["heel_x_m"] < o["toe_x_m"]:
        raise SitstandError(f"heel_x_m must be < toe_x_m, got {o['heel_x_m']!r} and {o['toe_x_m']!r}")
    lab = o["lab_origin_m"]
    if not (isinstance(lab, (tuple, list)) and len(lab) == 2 and all(_is_real(v) for v in lab)):
        raise SitstandError(f"lab_origin_m must be two finite numbers (x, y in m), got {lab!r}")
    if o["chair"] is not None and not isinstance(o["chair"], sk.ChairParams):
        raise SitstandError(f"chair must be a ChairParams or None, got {type(o['chair']).__name__}")


def _resolve_muscles(muscles, body: tuple[float, float, str] | None = None) -> tuple[MuscleParams, dict]:
    """The muscle parameters for the capacity check and what truth.json records of them: the
    file, its sha256 (None when the numbers are not the file's, nor the file's scaled to the body:
    then ``scaling`` says how) and a sha256 of the numbers. ``muscles`` None: the packaged default scaled to ``body`` = (mass kg, height m, sex) as the
    chain scales it (model.muscles.subject_muscles), the file's own numbers when ``body`` is None."""
    from sitstand_cli.model.muscles import load_muscle_params, subject_muscles

    if isinstance(muscles, MuscleParams):
        mp = muscles
    elif muscles is None and body is not None:
        mp = subject_muscles(None, float(body[0]), float(body[1]), body[2])
    elif muscles is None or isinstance(muscles, (str, os.PathLike)):
        mp = load_muscle_params(muscles)
    else:
        raise SitstandError(f"muscles must be a muscle parameter file or MuscleParams, got {type(muscles).__name__}")
    numbers = json.dumps({"names": list(mp.names), "fmax_n": mp.fmax_n.tolist(), "length_m": mp.length_m.tolist(),
                          "moment_arm_m": mp.moment_arm_m.tolist()}, sort_keys=True)
    scaled = muscles is None and mp.scaling is not None  # the packaged file's numbers scaled to the body
    src = Path(str(mp.scaling["from"])) if scaled else Path(mp.source)
    sha = None
    if src.is_file():
        same = not isinstance(muscles, MuscleParams)
        if not same:
            try:
                f = load_muscle_params(src)
                same = all(np.array_equal(getattr(f, a), getattr(mp, a)) for a in ("fmax_n", "length_m", "moment_arm_m"))
            except SitstandError:
                same = False
        if same:
            sha = hashlib.sha256(src.read_bytes()).hexdigest()
    info = {"file": str(src) if scaled else mp.source, "sha256": sha,
            "params_sha256": hashlib.sha256(numbers.encode("utf-8")).hexdigest(), "scaling": mp.scaling}
    return mp, info
