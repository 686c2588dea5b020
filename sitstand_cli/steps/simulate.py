"""The ``simulate`` step: the forward simulation driven by the synergies, with designed or
preset gains, its robustness companions, the paper preset beside it and any sweep, into
``simulate/``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..constants import MUSCLES
from ..errors import SitstandError, warn
from ..io.lock import locked
from ..io.subject import PLAUSIBLE_RANGES
from ..params import check_params, param
from ..io.store import step_entry
from ._common import (VISCOSITY_NMS_PER_RAD, StepResult, StepSpec, _muscles, _override, _viscosity_scale, _window_arrays,
                      emg_model_map, synergy_step)
from ._runner import StepRun
from ..subject_view import DEFAULT_CHAIR_HEIGHT_M, Subject


# -- simulate ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class SimulateParams:
    """Parameters of simulate (SPEC §9) a user would vary."""

    preset: str = field(default="stable", metadata=param(
        choices=("stable", "paper"), cli="--preset",
        help="controller preset (simulate.PRESETS): stable (B = 10, Kd^q̇ = 0) or paper (B = 0, Table 1)"))
    gains: str = field(default="design", metadata=param(
        choices=("design", "preset"), cli="--gains", help="posture gains designed per subject (issue 12) or the preset's table"))
    gain_structure: str = field(default="auto", metadata=param(
        choices=("auto", "diagonal", "coupled", "full"), cli="--gain-structure",
        help="designed gains: per segment (diagonal), with the neighbouring segments' velocity terms too "
             "(coupled), auto (diagonal, coupled where it misses a -0.2 1/s margin), or 4×4 matrices (full)"))
    chair_height_m: float | None = field(default=None, metadata=param(
        range=PLAUSIBLE_RANGES["chair_height_m"][:2], unit="m", cli="--chair-height-m",
        none="the subject file's, else 0.555 m", help="chair height H above the ankle (the subject file's human range)"))
    delay_s: float = field(default=0.1, metadata=param(
        range=(0.0, 1.0), unit="s", cli="--delay-s",
        help="posture-controller delay λ; a whole number of dt_s steps; > 0 with gains = 'design'; 1 s is 5× any measured reflex delay"))
    dt_s: float = field(default=1e-3, metadata=param(
        range=(1e-5, 0.01), above=True, unit="s", cli="--dt-s",
        help="RK4 step: above 10 µs (a 2 s rise in ≤ 200 000 steps), at most 10 ms (stable for the model)"))
    viscosity_nms_per_rad: float | None = field(default=None, metadata=param(
        range=VISCOSITY_NMS_PER_RAD, unit="N·m·s/rad", cli="--viscosity", none="the preset's",
        help="joint viscosity B"))
    kp_scale: float = field(default=1.0, metadata=param(
        range=(0.0, 100.0), cli="--kp-scale", help="factor on the proportional gains"))
    kd_scale: float = field(default=1.0, metadata=param(
        range=(0.0, 100.0), cli="--kd-scale", help="factor on the derivative gains"))
    synergy_scale: float = field(default=1.0, metadata=param(
        range=(0.0, 100.0), cli="--synergy-scale", help="factor on every synergy's activation (activations saturate at 1)"))
    drop_synergies: tuple[int, ...] = field(default=(), metadata=param(
        range=(1, 1000), max_len=1000, cli="--drop-synergy",
        help="1-based synergies switched off (at most n_max; checked against the stored synergies)"))
    activation_source: str = field(default="trapezoid", metadata=param(
        choices=("trapezoid", "mean"), cli="--activation-source", help="the trapezoid fit (paper) or the raw mean C"))
    synergy_source: str = field(default="invdyn", metadata=param(
        choices=("invdyn", "emg"), cli="--synergies", help="synergies of invdyn's m′ (paper) or of the EMG windows"))
    synergy_weighting: str = field(default="strength", metadata=param(
        choices=("none", "strength"), cli="--synergy-weighting", help="drive by the strength-weighted synergies, or SPEC §5's"))
    pos_mode: str | None = field(default=None, metadata=param(
        choices=("joint", "generalised"), cli="--pos-mode", none="'generalised' with designed gains, 'joint' with a preset's",
        help="T_POS,k at joint k, or on q_k"))
    muscles: str | None = field(default=None, metadata=param(
        max_len=4096, cli="--muscles", none="the packaged muscle file", help="muscle parameter file"))
    sweep: tuple[str, ...] = field(default=(), metadata=param(
        max_len=16, item_len=1000, cli="--sweep", examples=("chair_height_m=0.45:0.60:0.05", "synergy_scale_1=0,0.5,1"),
        help="'name=start:stop:step' specs, name one of chair_height_m, delay_s, activation_scale, kp_scale, kd_scale, "
             "viscosity, synergy_scale_K (the grid's size is checked when parsed, simulate/sweeps.py)"))

    def with_overrides(self, values: dict[str, Any], source: str) -> "SimulateParams":
        return _override(self, values, source, "simulate")

    def combination_error(self) -> str | None:
        """The gain design places the roots of the delayed loop (docs/simulate.md): without a delay
        it has no optimum (an undelayed PD's roots can be made as fast as wished)."""
        if self.gains == "design" and self.delay_s == 0:
            return ("delay_s = 0 with gains = 'design': the gain design needs a delay > 0 (it places the "
                    "roots of the delayed loop); give delay_s > 0, or gains = 'preset' for a controller without delay")
        return None


#: The robustness companions simulated with every run (issue 12): label, gain factor, activation factor.
ROBUSTNESS: tuple[tuple[str, float, float], ...] = (
    ("gains x0.8", 0.8, 1.0), ("gains x1.2", 1.2, 1.0), ("activation x0.9", 1.0, 0.9), ("activation x1.1", 1.0, 1.1))

#: Number of postures from seat-off to standing at which the gains are designed.
DESIGN_POSTURES = 11


def _segment_params_from(d: dict[str, Any]) -> Any:
    from ..model.segments import SegmentParams

    return SegmentParams(length_m=np.asarray(d["length_m"], float), mass_kg=np.asarray(d["mass_kg"], float),
                         com_m=np.asarray(d["com_m"], float), inertia_kgm2=np.asarray(d["inertia_kgm2"], float),
                         name=str(d.get("name", "from invdyn")))


def _chair_height(params: SimulateParams, manifest: dict[str, Any]) -> float:
    """The simulated chair's height above the ankle, m: ``--chair-height-m``, else the subject
    file's, else the one invdyn used (found from the seated hip), else SPEC §6's 0.555 m. A given
    ``--chair-height-m`` is used as given (0 too: a value, which simulate refuses, not "unset")."""
    if params.chair_height_m is not None:
        return float(params.chair_height_m)
    return float(Subject.from_manifest(manifest).chair_height_m
                 or ((step_entry(manifest, "invdyn") or {}).get("summary") or {}).get("chair_height_m")
                 or DEFAULT_CHAIR_HEIGHT_M)


def _design_postures(theta: np.ndarray, seg: Any, chair_h: float, n: int) -> tuple[np.ndarray, int]:
    """Sample indices of ``n`` postures from seat-off (the first sample with the target hip above
    the chair) to the end of the window (standing); and the seat-off index."""
    from ..model.skeleton import joint_positions

    above = joint_positions(theta, seg)[:, 2, 1] > chair_h
    so = int(np.argmax(above)) if above.any() else theta.shape[0] // 2
    return np.unique(np.linspace(so, theta.shape[0] - 1, n).round().astype(int)), so


def _average_activation(run: StepRun, time: np.ndarray) -> np.ndarray:
    """invdyn's activations m′ of the repetitions' average (rep_id −1) on ``time``, (T, 13)."""
    act, _ = run.read_arrays("invdyn/activations.parquet", ("rep_id", "time"))
    if not any(c.startswith("act_") for c in act):
        raise SitstandError(f"{run.path('invdyn/activations.parquet')}: not the table sitstand wrote there "
                            f"(no act_<muscle> column); re-run 'sitstand invdyn' with --force")
    avg = act["rep_id"] == -1
    t = act["time"][avg]
    cols = [np.interp(time, t, act[f"act_{m}"][avg]) if f"act_{m}" in act else np.zeros(time.size) for m in MUSCLES]
    return np.clip(np.nan_to_num(np.column_stack(cols)), 0.0, 1.0)


def _first_repeated(values: tuple[int, ...]) -> int | None:
    """The first value of ``values`` that occurs twice, or None (linear in their number)."""
    seen: set[int] = set()
    for v in values:
        if v in seen:
            return v
        seen.add(v)
    return None


@locked()
def run_simulate(dataset: Path, params: SimulateParams | None = None, *, force: bool = False) -> StepResult:
    """Forward simulation driven by the synergies, its errors, verdict and torque shares; with
    designed gains (default), the robustness companions and the paper preset beside it."""
    from ..simulate import sweep_grid

    params = check_params(params or SimulateParams(), "simulate")
    conditions = sweep_grid(list(params.sweep)) if params.sweep else []  # checked before any work
    repeated = _first_repeated(params.drop_synergies)
    if repeated is not None:
        raise SitstandError(f"invalid value {repeated} for --drop-synergy: given more than once "
                            f"({len(params.drop_synergies)} values in all)")
    with SPECS[0].begin(dataset, params, force=force) as run:
        return _simulate(run, params, conditions, run.source)


def _synergy_key(params: SimulateParams) -> str:
    """The synergy analysis that drives the simulation (``synergies/<key>/``)."""
    return params.synergy_source if params.synergy_weighting == "none" else f"{params.synergy_source}_{params.synergy_weighting}"


def _options(params: SimulateParams) -> dict[str, Any]:
    # the synergies it needs follow its parameters: checked in _simulate, with their own words
    return {"source": _synergy_key(params), "needs": ("invdyn",)}


def _select(run: StepRun) -> list[str]:
    """The files simulate reads: invdyn's, the fine windows, and the drive of its synergies (the
    strength-weighted analysis' drive_* tables where they exist, else the matched W, C)."""
    syn = f"synergies/{run.source}"
    names = (("drive_W", "drive_trapezoids", "drive_C") if (run.dataset / f"{syn}/drive_W.parquet").is_file()
             else ("W", "trapezoids", "C"))
    return ["invdyn/torques.parquet", "invdyn/summary.json", "phases/windows_fine.parquet", "invdyn/activations.parquet",
            *(f"{syn}/{f}.parquet" for f in names), f"{syn}/selection.json"]


def _simulate(run: StepRun, params: SimulateParams, conditions: list[Any], key: str) -> StepResult:
    from ..simulate import (PRESETS, simulate, stood_up, sweep_arguments, synergy_scales, torque_shares,
                           tracking_errors)

    dataset, manifest = run.dataset, run.manifest
    pos_mode = params.pos_mode or ("generalised" if params.gains == "design" else "joint")
    if step_entry(manifest, synergy_step(key)) is None:
        flag = " --source invdyn" if params.synergy_source == "invdyn" else ""
        flag += f" --weighting {params.synergy_weighting}" if params.synergy_weighting != "none" else ""
        raise SitstandError(f"{dataset}: 'simulate' needs synergies {key!r}; run 'sitstand extract-synergies{flag}' first")
    syn = f"synergies/{key}"
    if run.is_current():
        return run.up_to_date()
    drive = run.has(f"{syn}/drive_W.parquet")
    names = (("drive_W", "drive_trapezoids", "drive_C") if drive else ("W", "trapezoids", "C"))
    bucket = run.warnings
    sel = run.read_json(f"{syn}/selection.json")
    if params.synergy_source != "invdyn":
        warn(bucket, "simulate: driven by the synergies of the EMG windows, not of invdyn's m' as in the paper")
    inv = run.read_json("invdyn/summary.json")
    seg = _segment_params_from(inv["segment_params"])
    mp = _muscles(Path(params.muscles) if params.muscles else None, run.subject)
    tor, _ = run.read_arrays("invdyn/torques.parquet",
                         ("rep_id", "time", "theta_1", "theta_2", "theta_3", "theta_4", "seat_Fx", "seat_Fz"))
    avg = tor["rep_id"] == -1
    time = tor["time"][avg]
    theta = np.column_stack([tor[f"theta_{k}"][avg] for k in range(1, 5)])
    seat = np.column_stack([tor["seat_Fx"][avg], tor["seat_Fz"][avg]])
    win, _ = run.read_arrays("phases/windows_fine.parquet", ("rep_id", "time", "dtheta_1", "dtheta_2", "dtheta_3", "dtheta_4"))
    rep = win["rep_id"]
    dtheta = np.nanmean(_window_arrays(win, rep, "dtheta_", ["1", "2", "3", "4"]), axis=0)
    step_s = float(np.median(np.diff(time)))
    if abs(step_s - params.dt_s) > 1e-9:
        grid = np.arange(time[0], time[-1] + 0.5 * params.dt_s, params.dt_s)
        theta = np.column_stack([np.interp(grid, time, theta[:, k]) for k in range(4)])
        dtheta = np.column_stack([np.interp(grid, time, dtheta[:, k]) for k in range(4)])
        seat = np.column_stack([np.interp(grid, time, seat[:, k]) for k in range(2)])
        time = grid
    q_target, dq_target = np.cumsum(theta, axis=1), np.cumsum(dtheta, axis=1)

    W_tab, _ = run.read_arrays(f"{syn}/{names[0]}.parquet")
    muscles = [str(m) for m in W_tab["muscle"]]
    wcol = (lambda j: f"W{j + 1}") if drive else (lambda j: f"W{j + 1}_mean")
    n = sum(1 for j in range(len(W_tab)) if wcol(j) in W_tab)
    for k in params.drop_synergies:
        if not 1 <= k <= n:
            raise SitstandError(f"invalid value {k} for --drop-synergy: the stored synergies are 1..{n}")
    W_rec = np.array([[W_tab[wcol(j)][i] for j in range(n)] for i in range(len(muscles))]).reshape(len(muscles), n)
    if all(m in MUSCLES for m in muscles) and params.synergy_source == "invdyn":
        W = np.zeros((13, n))
        W[[MUSCLES.index(m) for m in muscles]] = W_rec
    else:  # synergies of the recorded muscles: the model muscles they feed (means; none: 0)
        from ..io.muscle_map import model_emg

        mmap = emg_model_map(manifest)
        W = np.nan_to_num(model_emg(W_rec.T, muscles, mmap).T)
        if mmap.free:
            warn(bucket, f"simulate: the EMG synergies drive no activation of {', '.join(mmap.free)} (no EMG mapped to them)")
    t_win = time - time[0]
    if params.activation_source == "trapezoid":
        from ..synergies.analysis import trapezoid

        tz, _ = run.read_arrays(f"{syn}/{names[1]}.parquet")
        if len(tz["synergy"]) != n:
            raise SitstandError(f"{syn}/{names[1]}.parquet has {len(tz['synergy'])} trapezoids for {n} synergies: re-run extract-synergies")
        C = np.stack([trapezoid(t_win, tz["onset"][j], tz["plateau_start"][j], tz["plateau_end"][j], tz["offset"][j], tz["height"][j]) for j in range(n)])
    else:  # "mean" (the declaration allows these two)
        cm, _ = run.read_arrays(f"{syn}/{names[2]}.parquet")
        ccol = (lambda j: f"C{j + 1}") if drive else (lambda j: f"C{j + 1}_mean")
        C = np.stack([np.interp(t_win, cm["time"], cm[ccol(j)]) for j in range(n)])
    base_scale = np.full(n, params.synergy_scale)
    base_scale[[k - 1 for k in params.drop_synergies]] = 0.0

    chair_h = _chair_height(params, manifest)
    preset = PRESETS[params.preset]
    viscosity = (params.viscosity_nms_per_rad if params.viscosity_nms_per_rad is not None
                 else float(np.asarray(preset.viscosity)[0])) * _viscosity_scale(mp)  # scaled with the muscles
    drive_act = W @ (base_scale[:, None] * C)  # (13, T): the configured activation

    # the posture gains: designed for this subject (default) or the preset's table
    design = None
    mats = None
    if params.gains == "design":
        from ..simulate.gaindesign import design_gains, gain_table
        from ..model.skeleton import ChairParams

        idx, so = _design_postures(theta, seg, chair_h, DESIGN_POSTURES)
        m_prime = _average_activation(run, time)
        chair_p = ChairParams(height_m=chair_h)
        # designed for both muscle states at each posture: invdyn's m′ of the average (the muscles of
        # the measured motion) and the synergy drive actually simulated
        both = np.concatenate([idx, idx])
        design = design_gains(theta[both], dtheta[both], np.concatenate([m_prime[idx], np.clip(drive_act.T[idx], 0.0, 1.0)]),
                              seg, mp, viscosity, time_s=time[both], chair=chair_p, delay_s=params.delay_s,
                              structure=params.gain_structure, pos_mode=pos_mode)
        drive_roots = design.roots[idx.size:]
        if design.structure != "diagonal":  # 4×4 matrices: passed whole, the table's rows stay 0
            G, mats = np.zeros((6, 4)), np.stack([design.Kq, design.Kdq])
        else:
            G = gain_table(design)
        if design.worst_root >= 0:
            warn(bucket, f"simulate: the designed posture controller is unstable at the posture t = {design.worst_time_s:.3f} s "
                         f"(rightmost root {design.worst_root:+.2f} 1/s >= 0): the simulation may diverge there")
    else:
        G = np.array(preset.gains)

    # simulation 0: as configured; 1: every synergy off (is it the synergies that stand the body up?);
    # 2..5: the robustness companions (gains x0.8/x1.2, activation x0.9/x1.1); 6…: the sweep, one batch
    head = 2 + len(ROBUSTNESS)
    scales = [base_scale, np.zeros(n)] + [base_scale] * len(ROBUSTNESS)
    gain_f = np.array([1.0, 1.0] + [g for _, g, _ in ROBUSTNESS])
    act_f = np.array([1.0, 1.0] + [a for _, _, a in ROBUSTNESS])
    kwargs: dict[str, Any] = {}
    S = head + len(conditions)
    if conditions:
        base = {"chair_height_m": chair_h, "delay_s": params.delay_s, "activation_scale": 1.0,
                "kp_scale": params.kp_scale, "kd_scale": params.kd_scale, "viscosity": viscosity}
        scales += list(base_scale * synergy_scales(conditions, n))
        for name, values in sweep_arguments(conditions).items():
            values = np.asarray(values, float)
            kwargs[name] = np.concatenate([np.full((head,) + values.shape[1:], base[name]), values])
    gain_f = np.concatenate([gain_f, np.ones(len(conditions))])
    a_scale = np.concatenate([act_f, np.ones(len(conditions))]) * kwargs.pop("activation_scale", np.ones(S))
    activation = np.einsum("mn,snt->stm", W, np.asarray(scales)[:, :, None] * C[None])
    call = dict(q_target=q_target, dq_target=dq_target, activation=activation, n_samples=time.size, dt_s=params.dt_s,
                t0_s=float(time[0]), seg=seg, muscles=mp, chair_height_m=chair_h, preset=params.preset,
                gains=gain_f[:, None, None] * G[None], viscosity=viscosity, delay_s=params.delay_s, pos_mode=pos_mode,
                kp_scale=params.kp_scale, kd_scale=params.kd_scale, activation_scale=a_scale, warn=False)
    if mats is not None:
        call["gain_matrices"] = gain_f[:, None, None, None] * mats[None]
    call.update(kwargs)
    res = simulate(np.broadcast_to(theta[0], (S, 4)), np.broadcast_to(dtheta[0], (S, 4)), **call)
    err = tracking_errors(res, theta, seat)
    verdict = stood_up(res)
    shares = torque_shares(res)
    labels = ["configured", "all synergies off"] + [r[0] for r in ROBUSTNESS] + [f"sweep condition {c}" for c in conditions]
    for s_i in np.flatnonzero(res.diverged):
        msg = (f"simulate ({labels[s_i]}): diverged at t = {res.diverged_time_s[s_i]:.3f} s "
               f"({res.diverged_reason[s_i]}, joint {res.diverged_joint[s_i]})")
        if s_i < head:
            warn(bucket, msg)
        else:
            bucket.append(msg)
    # the paper's controller literally (Table 1, joint mode, B = 0) on the same drive, beside it
    paper = None
    if not (params.gains == "preset" and params.preset == "paper"):
        paper = simulate(theta[0], dtheta[0], q_target=q_target, dq_target=dq_target, activation=activation[0],
                         dt_s=params.dt_s, t0_s=float(time[0]), seg=seg, muscles=mp, chair_height_m=chair_h,
                         preset="paper", delay_s=params.delay_s, pos_mode="joint", warn=False)
        p_err, p_verdict, p_shares = tracking_errors(paper, theta, seat), stood_up(paper), torque_shares(paper)
        if paper.diverged[0]:
            bucket.append(f"simulate (paper preset, shown for comparison): diverged at t = {paper.diverged_time_s[0]:.3f} s "
                          f"({paper.diverged_reason[0]})")

    def one(s_i: int, err=err, verdict=verdict, shares=shares, res=res) -> dict[str, Any]:
        return {
            "errors": {"theta_rms_deg": dict(zip(["ankle", "knee", "hip", "lumbar"], err.theta_rms_deg[s_i].tolist())),
                       "theta_peak_deg": dict(zip(["ankle", "knee", "hip", "lumbar"], err.theta_peak_deg[s_i].tolist())),
                       "chair_force_rms_n": dict(zip(["Fx", "Fz"], err.chair_force_rms_n[s_i].tolist())),
                       "chair_force_peak_n": dict(zip(["Fx", "Fz"], err.chair_force_peak_n[s_i].tolist())),
                       "complete": bool(err.complete[s_i])},
            "stood_up": {"verdict": bool(verdict.stood_up[s_i]), "reason": verdict.reason[s_i],
                         "hip_height_ratio": float(verdict.hip_height_ratio[s_i]),
                         "trunk_angle_deg": float(verdict.trunk_angle_deg[s_i]), "criteria": verdict.criteria},
            "torque_shares": {j: {"muscle": float(shares.muscle[s_i, k]), "posture": float(shares.posture[s_i, k]),
                                  "viscosity": float(shares.viscosity[s_i, k])}
                              for k, j in enumerate(["ankle", "knee", "hip", "lumbar"])}
                             | {"all": {"muscle": float(shares.muscle_all[s_i]), "posture": float(shares.posture_all[s_i]),
                                        "viscosity": float(shares.viscosity_all[s_i])}},
            "diverged": {"flag": bool(res.diverged[s_i]), "time_s": float(res.diverged_time_s[s_i]) if res.diverged[s_i] else None,
                         "joint": res.diverged_joint[s_i] if res.diverged[s_i] else None},
        }

    summary = {"configured": one(0), "all_synergies_off": one(1),
               "robustness": [{"label": lab, "gain_factor": g, "activation_factor": af} | one(2 + i)
                              for i, (lab, g, af) in enumerate(ROBUSTNESS)],
               "paper_preset": None if paper is None else one(0, p_err, p_verdict, p_shares, paper),
               "synergies": n, "synergy_key": key, "synergy_weighting": params.synergy_weighting,
               "synergy_drive": "the repetitions' average m'" if drive else "matched per-repetition synergies (mean W)",
               "synergy_source": sel.get("source"), "activation_source": params.activation_source,
               "gains": {"mode": params.gains, "pos_mode": pos_mode, "structure": design.structure if design else "table",
                         "requested_structure": params.gain_structure if design else None,
                         "table": G.tolist(), "rows": list(GAIN_ROWS_STEP),
                         "matrices": None if mats is None else {"Kq": mats[0].tolist(), "Kdq": mats[1].tolist()}},
               "design": None if design is None else design.as_dict() | {
                   "postures": DESIGN_POSTURES, "seat_off_time_s": float(time[so]), "activation": "invdyn m' of the average",
                   "drive_roots_per_s": drive_roots.tolist(), "drive_worst_root_per_s": float(drive_roots.max())},
               "config": {"preset": params.preset, "chair_height_m": chair_h, "delay_s": params.delay_s,
                          "dt_s": params.dt_s, "viscosity_nms_per_rad": viscosity, "pos_mode": pos_mode,
                          "segment_params": seg.as_dict()}}
    meta = run.meta()
    cols: dict[str, np.ndarray] = {"time": time}
    for k in range(4):
        cols[f"theta_{k + 1}"] = res.theta[0, :, k]
        cols[f"theta_target_{k + 1}"] = theta[:, k]
        cols[f"dtheta_{k + 1}"] = res.dtheta[0, :, k]
        if paper is not None:
            cols[f"theta_paper_{k + 1}"] = paper.theta[0, :, k]
    cols |= {"chair_Fx": res.chair_force_n[0, :, 0], "chair_Fz": res.chair_force_n[0, :, 1],
             "seat_Fx": seat[:, 0], "seat_Fz": seat[:, 1],
             "hip_x": res.hip_xz_m[0, :, 0], "hip_z": res.hip_xz_m[0, :, 1],
             "shoulder_x": res.shoulder_xz_m[0, :, 0], "shoulder_z": res.shoulder_xz_m[0, :, 1]}
    for name, arr in (("T_MUS", res.t_mus), ("T_POS", res.t_pos), ("T_VIS", res.t_vis), ("T_CHAIR", res.t_chair)):
        for k in range(4):
            cols[f"{name}_{k + 1}"] = arr[0, :, k]
    cols["valid"] = res.valid[0]
    run.table("simulate/trajectory.parquet", cols, meta)
    if conditions:
        rows: dict[str, list[Any]] = {}
        for i, cond in enumerate(conditions):
            s_i = i + head
            for key_, val in cond.items():
                rows.setdefault(key_, []).append(val)
            rows.setdefault("stood_up", []).append(bool(verdict.stood_up[s_i]))
            rows.setdefault("diverged", []).append(bool(res.diverged[s_i]))
            rows.setdefault("diverged_time_s", []).append(float(res.diverged_time_s[s_i]) if res.diverged[s_i] else np.nan)
            for k, j in enumerate(["ankle", "knee", "hip", "lumbar"]):
                rows.setdefault(f"rms_{j}_deg", []).append(float(err.theta_rms_deg[s_i, k]))
            rows.setdefault("posture_share", []).append(float(shares.posture_all[s_i]))
        run.table("simulate/sweep.parquet", {k: np.asarray(v) for k, v in rows.items()}, meta)
        summary["sweep"] = {"conditions": len(conditions), "stood_up": int(sum(rows["stood_up"]))}
    run.json("simulate/summary.json", meta | {"summary": summary})
    return run.commit(summary)


#: Rows of the stored gain table (as :data:`sitstand_cli.simulate.GAIN_ROWS`).
GAIN_ROWS_STEP = ("Kp_q", "Ki_q", "Kd_q", "Kp_dq", "Ki_dq", "Kd_dq")


SPECS = (StepSpec("simulate", "simulate", run_simulate, SimulateParams, "simulate",
                  needs=("invdyn", "extract-synergies:invdyn_strength"), needs_body=True, param_files=("muscles",),
                  reads=("invdyn/{torques,activations}.parquet", "invdyn/summary.json", "phases/windows_fine.parquet",
                         "synergies/<source>/{drive_W,drive_C,drive_trapezoids,W,C,trapezoids}.parquet",
                         "synergies/<source>/selection.json"),
                  select=_select, options=_options,
                  inputs=("invdyn/{torques,activations}.parquet", "invdyn/summary.json", "phases/windows_fine.parquet",
                          "synergies/invdyn_strength/{drive_W,drive_C,drive_trapezoids}.parquet",
                          "synergies/invdyn_strength/selection.json"),
                  outputs=("simulate/{trajectory,sweep}.parquet", "simulate/summary.json")),)
