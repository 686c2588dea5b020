"""Writing the subject folder: :func:`make_subject` (options checked, a staging folder renamed
into place), the body of the work :func:`_write_subject` (motion, forces, plausibility, markers,
EMG, files, truth), subject.toml, the C3D and the force CSV."""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sitstand_cli.constants import GRAVITY_M_S2, MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.muscles import MuscleParams
from sitstand_cli.model.segments import de_leva

from ._common import (_DEG, _output_target, EMG_RATE_HZ, FORCE_COLUMNS, FORCE_RATE_HZ, MARKER_LABELS, MARKER_MAP, MARKER_RATE_HZ,
                      WINDOW_HALF_S)
from .capacity import _capacity_figures
from .design import (_POSES, _SEATED_COP_X_M, _STAND_DEG, _STD_DEG, REF_HEIGHT_M, _body_chair, _resolve_muscles,
                     _schedule, _seated_hip_x, _validate_options, default_duration_s)
from .drive import _bandlimited_noise, _synergy_coefficients, _trapezoid, paper_chain_gain, planted_synergies
from .events import _draw_phases, _place_reachable, measure_events
from .markers import _lab_markers, _sagittal_markers
from .motion import _build_motion, _Rep, _seated_pose, _Smoothed, default_lengths


# ============================================================================================
# the subject


@dataclass(frozen=True)
class SynthResult:
    """What :func:`make_subject` wrote and measured.

    out_dir : the subject folder.
    subject_file : ``subject.toml``.
    recordings : per recording, (name, c3d path, force csv path).
    truth_npz, truth_json : the ground truth files.
    summary : the scalars of truth.json (plausibility figures, phase-time errors, seed …).
    warnings : non-fatal conditions (also issued as SitstandWarning).
    """

    out_dir: Path
    subject_file: Path
    recordings: tuple[tuple[str, Path, Path], ...]
    truth_npz: Path
    truth_json: Path
    summary: dict
    warnings: tuple[str, ...] = ()


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(float(v))
    return str(v)


#: Bounds of a planted momentum-transfer phase (seat-off → phase 3, s): phase 3 must stay in the
#: clip's reach and leave phase 4 its 0.40 s before 1.95 s (events._PHASE_CLIP).
MOMENTUM_TRANSFER_RANGE_S = (0.40, 0.55)


def _momentum_transfer_draw(drawn: np.ndarray, mean_sd: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """The phase starts ``drawn`` with phase 3 at seat-off (1.0 s) + a momentum-transfer duration
    drawn from N(mean, sd) clipped to :data:`MOMENTUM_TRANSFER_RANGE_S`, phase 4 kept ≥ 0.40 s after it."""
    mean, sd = mean_sd
    t3 = 1.0 + float(np.clip(rng.normal(mean, sd), *MOMENTUM_TRANSFER_RANGE_S))
    t4 = float(min(max(drawn[3], t3 + 0.40), 1.95))
    return np.array([drawn[0], drawn[1], t3, t4])


def _subject_toml(sid, body_mass_kg, height_m, sex, chair_h, recs, mvc, attributes=None) -> str:
    lines = ["# Synthetic subject written by sitstand synth (sitstand_cli/synth.py); see docs/synth.md.",
             "format = 1", "", "[subject]"]
    for k, v in (("id", sid), ("body_mass_kg", float(body_mass_kg)), ("height_m", float(height_m)),
                 ("sex", sex), ("chair_height_m", float(chair_h))):
        lines.append(f"{k} = {_toml_value(v)}")
    for k, v in (attributes or {}).items():  # a cohort's group, condition, age_y … (issue 24)
        lines.append(f"{k} = {_toml_value(v)}")
    for name, c3d_name, csv_name in recs:
        lines += ["", "[[recording]]", f"name = {_toml_value(name)}", f"file = {_toml_value(c3d_name)}",
                  f"force_file = {_toml_value(csv_name)}", "force_time_offset_s = 0.0"]
    lines += ["", "[emg]"] + [f'{m} = "EMG_{m}"' for m in MUSCLES]
    lines += ["", "[emg.mvc]"] + [f"{m} = {float(v):.6g}" for m, v in zip(MUSCLES, mvc)]
    lines += ["", "[markers]"] + [f"{k} = {_toml_value(v)}" for k, v in MARKER_MAP.items()]
    lines += ["", "[force]"] + [f'{k} = "{v}"' for k, v in FORCE_COLUMNS.items()]
    return "\n".join(lines) + "\n"


def _write_c3d(path: Path, points_m: np.ndarray, emg_v: np.ndarray) -> None:
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(MARKER_RATE_HZ)]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(MARKER_LABELS)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [float(EMG_RATE_HZ)]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = [f"EMG_{m}" for m in MUSCLES]
    c["parameters"]["ANALOG"]["UNITS"]["value"] = ["V"] * len(MUSCLES)
    pts = np.ones((4,) + points_m.shape[1:])
    pts[:3] = points_m * 1000.0
    c["data"]["points"] = pts
    c["data"]["analogs"] = emg_v[None, :, :]
    _ezc3d_write(c, path)


def _ezc3d_write(c: Any, path: Path) -> None:
    """``c.write`` to ``path``; ezc3d takes only a UTF-8 name, so under a folder whose name is not
    UTF-8 the file is written in a temporary folder of our own and copied into place."""
    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        with tempfile.TemporaryDirectory(prefix="sitstand-synth-") as tmp:
            c.write(os.path.join(tmp, "recording.c3d"))
            shutil.copyfile(os.path.join(tmp, "recording.c3d"), path)
        return
    c.write(str(path))


def _write_force_csv(path: Path, t: np.ndarray, seat: np.ndarray, foot: np.ndarray) -> None:
    cols = [f"{FORCE_COLUMNS[k]} [N]" for k in ("seat_Fx", "seat_Fz", "foot_Fx", "foot_Fz")]
    rows = ["time," + ",".join(cols)]
    data = np.column_stack([t, seat, foot])
    rows += [f"{r[0]:.6f},{r[1]:.4f},{r[2]:.4f},{r[3]:.4f},{r[4]:.4f}" for r in data]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


def make_subject(
    out_dir: str | Path,
    *,
    seed: int = 0,
    subject_id: str = "synth01",
    recordings: int = 2,
    repetitions: int = 5,
    duration_s: float | None = None,
    body_mass_kg: float = 72.0,
    height_m: float = 1.74,
    sex: str = "male",
    chair: sk.ChairParams | None = None,
    n_synergies: int = 4,
    marker_noise_m: float = 0.001,
    force_noise_n: float = 0.5,
    emg_noise_v: float = 3e-6,
    marker_gaps: bool = True,
    facing_deg: float = 0.0,
    lab_origin_m: tuple[float, float] = (0.6, 0.9),
    ankle_height_m: float = 0.08,
    heel_x_m: float | None = None,
    toe_x_m: float | None = None,
    check_muscles: bool = True,
    muscles: str | Path | MuscleParams | None = None,
    allow_implausible: bool = False,
    overwrite: bool = False,
    momentum_transfer_s: tuple[float, float] | None = None,
    trunk_lean_deg: float = 0.0,
    attributes: dict | None = None,
) -> SynthResult:
    """Write a synthetic subject folder to ``out_dir`` and return what was written and measured.

    Parameters (units in the names): ``seed`` (integer ≥ 0) fixes every random draw (same seed →
    same bytes); ``recordings`` × ``repetitions`` (integers ≥ 1) sit-to-stands of ``duration_s``
    (> 0, at least the schedule's minimum) each; the subject (``body_mass_kg`` > 0, ``height_m``
    in :data:`HEIGHT_RANGE_M`, ``sex`` → de Leva segments on :func:`default_lengths`); ``chair``
    (SPEC §6 defaults); ``n_synergies`` planted (1–4, the paper-like set); noise (≥ 0): markers
    ``marker_noise_m`` (Gaussian SD per coordinate), forces ``force_noise_n`` (SD, N), EMG
    electrode noise ``emg_noise_v`` (SD, V); ``marker_gaps`` puts two short NaN gaps in RKNE per
    recording; lab placement: ``facing_deg`` (direction of x_sagittal in the lab, CCW from lab
    +x), ``lab_origin_m`` (ankle joint x, y), ``ankle_height_m`` above the floor; the foot
    spans ``heel_x_m`` … ``toe_x_m`` along x from the ankle (None: −0.06 and +0.19 m scaled by
    height / :data:`REF_HEIGHT_M`; ``chair`` None: SPEC §6's with the seat height scaled the
    same way — docs/synth.md, *Any body*). ``duration_s`` None →
    :func:`default_duration_s` (34 s for 5 repetitions).

    Plausibility: ``check_muscles`` runs the check — CoM over the feet after seat-off and the
    muscle capacity (an LP and a bounded least-squares fit on every 2nd sample of each 1 kHz
    window and every 10 ms of the whole recording, :data:`CAPACITY_STEP`) with the muscle
    parameters ``muscles`` (a TOML file for :func:`~sitstand_cli.model.muscles.load_muscle_params`,
    a :class:`~sitstand_cli.model.muscles.MuscleParams`, or None = the packaged default; file and
    sha256 recorded in truth.json → ``muscles``). A motion that needs activation ≥ 1, leaves
    residual torque or puts the CoM outside the feet raises :class:`SitstandError` and nothing
    is written — unless ``allow_implausible``, which writes it with a :class:`SitstandWarning`
    (also in truth.json → ``warnings``). ``check_muscles=False`` skips the whole check (no
    figures, nothing enforced; for fast tests).

    Output is atomic: everything is written to a staging folder ``.<name>.staging-XXXX`` beside
    ``out_dir`` and moved into place at the end; on any error (options included — all are
    checked before anything is created) neither ``out_dir`` nor the staging folder is left.
    ``out_dir`` must be absent or empty unless ``overwrite`` (then the old folder is replaced
    only once the new one is complete).

    Cohorts (issue 24, :mod:`.cohort`): ``momentum_transfer_s`` = (mean, SD) of the momentum-transfer
    phase (seat-off → phase 3, s) drawn per repetition instead of the paper's phase 3 (None: the
    paper's draw); ``trunk_lean_deg`` is added to the trunk's (HAT's) deepest flexion after
    seat-off (q4 lowered by it); ``attributes`` are extra scalar ``[subject]`` keys (group,
    condition, age_y …) written to subject.toml.
    """
    opts = dict(
        seed=seed, subject_id=subject_id, recordings=recordings, repetitions=repetitions,
        duration_s=duration_s, body_mass_kg=body_mass_kg, height_m=height_m, sex=sex, chair=chair,
        n_synergies=n_synergies, marker_noise_m=marker_noise_m, force_noise_n=force_noise_n,
        emg_noise_v=emg_noise_v, marker_gaps=marker_gaps, facing_deg=facing_deg,
        lab_origin_m=lab_origin_m, ankle_height_m=ankle_height_m, heel_x_m=heel_x_m, toe_x_m=toe_x_m,
        check_muscles=check_muscles, allow_implausible=allow_implausible,
    )
    _validate_options(opts)
    if isinstance(trunk_lean_deg, bool) or not isinstance(trunk_lean_deg, (int, float)) or not -15 <= trunk_lean_deg <= 15:
        raise SitstandError(f"trunk_lean_deg must be a number in -15..15 (deg), got {trunk_lean_deg!r}")
    if momentum_transfer_s is not None:
        lo, hi = MOMENTUM_TRANSFER_RANGE_S
        if (len(momentum_transfer_s) != 2 or not lo <= momentum_transfer_s[0] <= hi
                or not 0 <= momentum_transfer_s[1] <= 0.1):
            raise SitstandError(f"momentum_transfer_s must be (mean in {lo:g}..{hi:g} s, sd in 0..0.1 s), "
                                f"got {momentum_transfer_s!r}")
    if opts["duration_s"] is None:
        opts["duration_s"] = default_duration_s(int(repetitions))
    mp, muscle_info = _resolve_muscles(muscles, (body_mass_kg, height_m, sex))
    if not check_muscles:
        mp = None
    muscle_info["checked"] = bool(check_muscles)
    out = Path(out_dir)
    target = _output_target(out, overwrite)
    parent = target.parent
    created = []  # parent folders this call creates (removed again on failure)
    p = parent
    while not p.exists():
        created.append(p)
        p = p.parent
    staging: Path | None = None
    done = False
    try:
        for d in reversed(created):
            d.mkdir()
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.staging-", dir=parent))
        os.chmod(staging, 0o777 & ~_umask())  # mkdtemp makes 0o700; give it a normal folder's mode
        res = _write_subject(staging, mp, muscle_info, **opts, momentum_transfer_s=momentum_transfer_s,
                         trunk_lean_deg=float(trunk_lean_deg), attributes=attributes)
        _move_into_place(staging, target)
        done = True
    finally:
        if not done:
            if staging is not None:
                shutil.rmtree(staging, ignore_errors=True)
            for d in created:  # deepest first
                try:
                    d.rmdir()
                except OSError:
                    break
    moved = lambda f: out / Path(f).relative_to(staging)  # noqa: E731
    return SynthResult(out, moved(res.subject_file), tuple((n, moved(c), moved(f)) for n, c, f in res.recordings),
                       moved(res.truth_npz), moved(res.truth_json), res.summary, res.warnings)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _move_into_place(staging: Path, target: Path) -> None:
    """Rename the finished staging folder onto ``target`` (absent, empty, or — overwrite — full:
    then the old one is moved aside first and removed only after the rename)."""
    if not target.exists():
        os.replace(staging, target)
        return
    if not any(target.iterdir()):
        target.rmdir()
        os.replace(staging, target)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    os.rmdir(old)
    os.replace(target, old)
    try:
        os.replace(staging, target)
    except BaseException:
        os.replace(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _write_subject(out: Path, mp: MuscleParams | None, muscle_info: dict, *, seed, subject_id, recordings,
                   repetitions, duration_s, body_mass_kg, height_m, sex, chair, n_synergies, marker_noise_m,
                   force_noise_n, emg_noise_v, marker_gaps, facing_deg, lab_origin_m, ankle_height_m, heel_x_m,
                   toe_x_m, check_muscles, allow_implausible, momentum_transfer_s=None, trunk_lean_deg=0.0,
                   attributes=None) -> SynthResult:
    """The body of :func:`make_subject`: everything written into ``out`` (the staging folder);
    options already validated, ``mp`` None = no plausibility check."""
    from sitstand_cli import __version__

    chair = chair or _body_chair(height_m, body_mass_kg)
    rng = np.random.default_rng(seed)
    lengths = default_lengths(height_m, sex)
    seg = de_leva(body_mass_kg, lengths, sex)
    feet_mass_kg = float(body_mass_kg - seg.mass_kg.sum())  # de Leva's feet: the rest of the body
    foot = {"ankle_height_m": ankle_height_m, "heel_x_m": heel_x_m, "toe_x_m": toe_x_m}
    scale = float(height_m) / REF_HEIGHT_M  # geometric similarity with the reference body
    xh0_mean, xh0_sd = _seated_hip_x(seg, chair, scale), _POSES["seated_xh0"][1] * scale
    cop_x = _SEATED_COP_X_M
    D = _DEG
    q_st = np.array([_STAND_DEG["q1"], _STAND_DEG["q1"] + _STAND_DEG["theta2"], _STAND_DEG["q3"], _STAND_DEG["q4"]]) * D
    th_st = sk.joint_angles(q_st)
    stand = {"q1": q_st[0], "q2": q_st[1], "q3": q_st[2], "q4": q_st[3], "chair_height_m": chair.height_m,
             "z": float(sk.joint_positions(th_st, seg)[0, sk.HIP, 1]), "x": float(sk.body_com(th_st, seg)[0, 0]),
             "std_q4": _STD_DEG["q4"] * D, "std_q3": _STD_DEG["q3"] * D,
             }

    # subject-level EMG parameters
    W = planted_synergies(n_synergies, rng)
    mvc = np.round(rng.uniform(0.2e-3, 0.6e-3, len(MUSCLES)), 6)  # V, paper-chain rectified at MVC
    baseline = rng.uniform(0.01, 0.03, len(MUSCLES))  # normalised tonic activity
    tone = np.zeros(len(MUSCLES))  # extra tone while standing (× the standing weight w)
    tone[MUSCLES.index("SOL")], tone[MUSCLES.index("GAS")], tone[MUSCLES.index("ES")] = 0.04, 0.02, 0.01
    gain = paper_chain_gain()
    warn: list[str] = []

    npz: dict[str, np.ndarray] = {"W": W, "mvc_v": mvc, "emg_baseline": baseline, "emg_standing_tone": tone,
                                  "segment_length_m": seg.length_m, "segment_mass_kg": seg.mass_kg,
                                  "segment_com_m": seg.com_m, "segment_inertia_kgm2": seg.inertia_kgm2}
    tw = np.arange(int(round(2 * WINDOW_HALF_S * EMG_RATE_HZ)) + 1) / EMG_RATE_HZ
    npz["window_grid_s"] = tw
    summary_recs = []
    rec_files = []

    for r_i in range(recordings):
        name = f"sts{r_i + 1:02d}"
        seat_off_plan, std_start = _schedule(rng, repetitions, duration_s)
        seated = [_seated_pose(rng.normal(xh0_mean, xh0_sd), rng.normal(*_POSES["seated_q3"]) * D,
                               rng.normal(*_POSES["seated_q4"]) * D, seg, chair) for _ in range(repetitions + 1)]
        reps = []
        for k in range(repetitions):
            lean = {"q3": rng.normal(*_POSES["lean_q3"]) * D, "q4": (rng.normal(*_POSES["lean_q4"]) - trunk_lean_deg) * D}
            drawn = _draw_phases(rng)
            if momentum_transfer_s is not None:  # a cohort's planted phase 2 (drawn only then: default bytes kept)
                drawn = _momentum_transfer_draw(drawn, momentum_transfer_s, rng)
            reps.append(_Rep(seat_off_s=float(seat_off_plan[k]), drawn=drawn, seated=seated[k],
                             lean=lean, std_start_s=float(std_start[k]), next_seated=seated[k + 1]))
        sway = [[(0.3 * D, f, ph) for f, ph in zip(rng.uniform(0.1, 0.6, 2), rng.uniform(0, 2 * math.pi, 2))]
                for _ in range(2)]
        retargets = []
        for k, rep in enumerate(reps):  # place each repetition's events on a motion holding only it
            span = (rep.seat_off_s - 3.0, rep.seat_off_s + 3.0)
            _, moved = _place_reachable(rep, lambda rep=rep, span=span: _Smoothed(
                _build_motion([rep], rep.seated, stand, seg, chair, cop_x, sway), *span), seg, chair)
            if moved is not None:
                retargets.append({"repetition": k + 1, **moved})
        motion = _Smoothed(_build_motion(reps, seated[0], stand, seg, chair, cop_x, sway), 0.0, duration_s)
        events = np.array([measure_events(motion, seg, chair, rep.anchors[1]) for rep in reps])
        seat_off = events[:, 1]
        phase_win = events - (seat_off[:, None] - WINDOW_HALF_S)
        drawn = np.array([rep.drawn for rep in reps])

        # --- states and forces on the three clocks
        n_emg = int(round(duration_s * EMG_RATE_HZ))
        t_emg = np.arange(n_emg) / EMG_RATE_HZ
        n_mk = n_emg // (EMG_RATE_HZ // MARKER_RATE_HZ)
        t_mk = np.arange(n_mk) / MARKER_RATE_HZ
        n_f = int(math.floor(duration_s * FORCE_RATE_HZ - 1e-9)) + 1
        t_f = np.arange(n_f) / FORCE_RATE_HZ

        def dyn(t):
            th, dth, ddth = motion.state(t)
            f_seat = sk.chair_force(th, dth, seg, chair)
            tau = sk.inverse_dynamics(th, dth, ddth, seg, hip_force=f_seat)
            f_foot = sk.ankle_reaction(th, dth, ddth, seg, hip_force=f_seat)
            # the plate under the static feet also carries the feet's own weight (not in the chain)
            f_foot[:, 1] += feet_mass_kg * GRAVITY_M_S2
            return th, dth, ddth, f_seat, tau, f_foot

        th_f, dth_f, ddth_f, seat_f, tau_f, foot_f = dyn(t_f)
        noise_f = rng.normal(0.0, force_noise_n, (n_f, 4)) if force_noise_n > 0 else np.zeros((n_f, 4))
        th_mk = motion.state(t_mk)[0]

        # windows on the 1 kHz grid
        win = {k: [] for k in ("theta", "dtheta", "ddtheta", "seat", "tau", "foot")}
        for so in seat_off:
            out_w = dyn(so - WINDOW_HALF_S + tw)
            for key, arr in zip(("theta", "dtheta", "ddtheta", "seat", "tau", "foot"), out_w):
                win[key].append(arr)
        win = {k: np.stack(v) for k, v in win.items()}

        # --- plausibility
        com_w = np.stack([sk.body_com(th, seg)[:, 0] for th in win["theta"]])
        after = tw >= WINDOW_HALF_S
        com_after = com_w[:, after]
        cop_w = (win["tau"][..., 0] - ankle_height_m * win["foot"][..., 0]) / win["foot"][..., 1]
        quiet = []
        for k, so in enumerate(seat_off):
            t_q = np.arange(so - WINDOW_HALF_S - 0.5, so - WINDOW_HALF_S, 0.01)
            quiet.append(dyn(t_q)[3][:, 1].mean())
        weight = seg.total_mass_kg * GRAVITY_M_S2
        plaus = {
            "com_after_seat_off_min_x_m": float(com_after.min()),
            "com_after_seat_off_max_x_m": float(com_after.max()),
            "com_margin_heel_m": float(com_after.min() - heel_x_m),
            "com_margin_toe_m": float(toe_x_m - com_after.max()),
            "cop_after_seat_off_min_x_m": float(cop_w[:, after].min()),
            "cop_after_seat_off_max_x_m": float(cop_w[:, after].max()),
            "seated_chair_fz_n": [float(x) for x in quiet],
            "seated_chair_share_of_weight": float(np.mean(quiet) / weight),
        }
        if mp is not None:
            plaus.update(_capacity_figures(dyn, t_emg, win, tw, seat_off, std_start, mp))
            bad = []
            if not plaus["max_activation_needed"] < 1.0:
                bad.append(f"needs activation {plaus['max_activation_needed']:.3g} (at {plaus['max_activation_where']})")
            if plaus["max_residual_torque_nm"] > 1e-6:
                bad.append(f"leaves {plaus['max_residual_torque_nm']:.3g} N·m no activation can produce")
            if plaus["com_margin_heel_m"] <= 0 or plaus["com_margin_toe_m"] <= 0:
                bad.append(f"puts the CoM outside the feet after seat-off (CoM x "
                           f"{plaus['com_after_seat_off_min_x_m']:.3f} … {plaus['com_after_seat_off_max_x_m']:.3f} m, "
                           f"feet {heel_x_m:g} … {toe_x_m:g} m)")
            if bad:
                msg = f"{name}: the designed motion " + "; ".join(bad) + f" (muscles {muscle_info['file']}" + (
                    f" scaled to {body_mass_kg:g} kg, {height_m:g} m" if muscle_info.get("scaling") else "") + ")"
                if not allow_implausible:
                    raise SitstandError(msg + "; nothing written (allow_implausible writes it anyway)")
                warn.append(msg)
                warnings.warn(msg, SitstandWarning, stacklevel=3)

        # --- markers
        sag = _sagittal_markers(th_mk, seg, foot)
        pts = _lab_markers(sag, lab_origin_m, facing_deg * D, ankle_height_m)
        pts = pts + rng.normal(0.0, marker_noise_m, pts.shape)
        gaps = []
        if marker_gaps:
            i_mk = MARKER_LABELS.index("RKNE")
            for _ in range(2):
                length = int(rng.integers(6, 17))  # 30–80 ms
                start = int(rng.integers(MARKER_RATE_HZ, n_mk - MARKER_RATE_HZ - length))
                pts[:, i_mk, start:start + length] = np.nan
                gaps.append((i_mk, start, start + length))

        # --- EMG
        env = np.tile(baseline[:, None], (1, n_emg))
        C_all, trap_all = [], []
        for k, so in enumerate(seat_off):
            C, trap = _synergy_coefficients(tw, phase_win[k], rng, n_synergies)
            i0 = int(round((so - WINDOW_HALF_S) * EMG_RATE_HZ))
            seg_len = min(len(tw), n_emg - i0)
            env[:, i0:i0 + seg_len] += (W @ C)[:, :seg_len]
            C_all.append(C)
            trap_all.append(trap)
        for b in std_start[: len(reps) - (0 if reps[-1].next_seated is not None else 1)]:
            # eccentric stand-to-sit: low-level VAS, GMA, ES, TA, not a synergy of the analysis
            bump = _trapezoid(t_emg, b + 0.1, b + 0.5, b + 1.2, b + 1.7, 1.0)
            for m, a in (("VAS", 0.15), ("GMA", 0.08), ("ES", 0.10), ("TA", 0.08), ("RF", 0.05)):
                env[MUSCLES.index(m)] += a * bump
        env += tone[:, None] * motion.w(t_emg)[0]  # quiet-standing postural tone
        carrier = _bandlimited_noise(rng, n_emg, EMG_RATE_HZ, 20.0, 450.0, len(MUSCLES))
        electrode = _bandlimited_noise(rng, n_emg, EMG_RATE_HZ, 20.0, 450.0, len(MUSCLES)) * emg_noise_v
        sd = env * mvc[:, None] * math.sqrt(math.pi / 2.0) / gain
        emg = (sd * carrier + electrode).astype(np.float32).astype(float)

        # --- files
        c3d_path = out / f"{name}.c3d"
        csv_path = out / f"{name}_force.csv"
        _write_c3d(c3d_path, pts, emg)
        _write_force_csv(csv_path, t_f, seat_f + noise_f[:, :2], foot_f + noise_f[:, 2:])
        rec_files.append((name, c3d_path, csv_path))

        pre = f"{name}_"
        f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731  (window arrays: size budget)
        npz.update({
            pre + "seat_off_s": seat_off, pre + "phase_window_s": phase_win, pre + "phase_drawn_s": drawn,
            pre + "phase_abs_s": events,
            pre + "theta": f32(win["theta"]), pre + "dtheta": f32(win["dtheta"]), pre + "ddtheta": f32(win["ddtheta"]),
            pre + "torque_nm": f32(win["tau"]), pre + "seat_force_n": f32(win["seat"]),
            pre + "foot_force_n": f32(win["foot"]),
            pre + "C": f32(np.stack(C_all)), pre + "C_trapezoids": np.stack(trap_all),
            pre + "force_t_s": t_f, pre + "force_theta": th_f, pre + "force_dtheta": dth_f,
            pre + "force_ddtheta": ddth_f, pre + "force_seat_n": seat_f, pre + "force_foot_n": foot_f,
            pre + "force_noise_n": noise_f,
            pre + "marker_t_s": t_mk, pre + "marker_theta": f32(th_mk),
            pre + "marker_gaps": np.array(gaps, dtype=np.int64).reshape(-1, 3),
            pre + "std_start_s": std_start,
            pre + "standing_weight": f32(np.stack([motion.w(so - WINDOW_HALF_S + tw)[0] for so in seat_off])),
        })
        err = np.abs(phase_win - drawn)
        summary_recs.append({
            "name": name, "file": c3d_path.name, "force_file": csv_path.name,
            "duration_s": duration_s, "seat_off_s": seat_off.tolist(),
            "phase_window_s": phase_win.tolist(), "phase_drawn_s": drawn.tolist(),
            "max_phase_error_s": float(err.max()),
            "marker_gaps": [{"marker": MARKER_LABELS[i], "start_frame": s0, "end_frame": s1} for i, s0, s1 in gaps],
            "plausibility": plaus,
        })
        if retargets:  # only then (the reference body's truth.json is unchanged): docs/synth.md
            summary_recs[-1]["phase_retargets"] = retargets

    toml_text = _subject_toml(subject_id, body_mass_kg, height_m, sex, chair.height_m,
                              [(n, c.name, f.name) for n, c, f in rec_files], mvc, attributes)
    subject_file = out / "subject.toml"
    subject_file.write_text(toml_text, encoding="utf-8")
    truth_npz = out / "truth.npz"
    np.savez_compressed(truth_npz, **npz)
    summary = {
        "format": 1, "sitstand_version": __version__, "seed": int(seed), "subject_id": subject_id,
        "body_mass_kg": body_mass_kg, "height_m": height_m, "sex": sex,
        "segments": seg.as_dict(), "chair": {"height_m": chair.height_m, "k_z_n_per_m": chair.k_z_n_per_m,
                                             "c_x_ns_per_m": chair.c_x_ns_per_m, "c_z_ns_per_m": chair.c_z_ns_per_m},
        "foot": foot, "cop_target_x_m": cop_x, "n_synergies": n_synergies,
        "W": W.tolist(), "muscles": list(MUSCLES), "mvc_v": mvc.tolist(), "emg_baseline": baseline.tolist(),
        "emg_standing_tone": tone.tolist(),
        "emg_paper_chain_gain": gain,
        "noise": {"marker_m": marker_noise_m, "force_n": force_noise_n, "emg_v": emg_noise_v},
        "window_grid": "window_grid_s: 0 … 2 s at 1 kHz from seat-off − 1 s",
        "recordings": summary_recs, "warnings": warn,
        "muscle_params": muscle_info, "allow_implausible": bool(allow_implausible),
    }
    truth_json = out / "truth.json"
    truth_json.write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return SynthResult(out, subject_file, tuple(rec_files), truth_npz, truth_json, summary, tuple(warn))
