"""The ``invdyn`` step: joint torques and the activations m' of the repetitions' average (and,
on request, of every repetition), into ``invdyn/``."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..constants import MUSCLES
from ..errors import SitstandError, warn
from ..io.lock import locked
from ..params import param
from ..parallel import map_in_order
from ..io.store import step_entry
from ._common import (VISCOSITY_NMS_PER_RAD, StepResult, StepSpec, _muscles, _override, _segments, _viscosity_scale,
                      _window_arrays, emg_model_map, emg_muscles)
from ._runner import StepRun
from ..subject_view import DEFAULT_CHAIR_HEIGHT_M, Subject


# -- invdyn -----------------------------------------------------------------------------------

#: The segment parameter presets of ``--segments`` (steps/_common.py ``_segments``).
SEGMENT_PRESETS = ("subject", "table1", "de_leva_male", "de_leva_female")

@dataclass(frozen=True)
class InvdynParams:
    """Parameters of invdyn (SPEC §8)."""

    per_repetition: bool = field(default=False, metadata=param(
        cli="--per-repetition", help="also every repetition (needed for per-repetition synergies of m′)"))
    segments: str = field(default="subject", metadata=param(
        choices=SEGMENT_PRESETS, cli="--segments",
        help="segment parameters: de Leva scaled to the subject, the paper's Table 1, or de Leva by sex"))
    muscles: str | None = field(default=None, metadata=param(
        max_len=4096, cli="--muscles", none="the packaged muscle file", help="muscle parameter file (TOML)"))
    viscosity_nms_per_rad: float = field(default=10.0, metadata=param(
        range=VISCOSITY_NMS_PER_RAD, unit="N·m·s/rad", cli="--viscosity",
        help="joint viscosity B of SPEC §9 in the torque asked of the muscles (0: the paper's)"))
    length_tolerance: float = field(default=0.10, metadata=param(
        range=(0.0, 10.0), above=True,
        help="relative: warn when the model's segment lengths differ more from the measured ones"))
    reserve_weight: float | None = field(default=None, metadata=param(
        range=(1e-9, 1e9), unit="1/(N·m)²", cli="--reserve-weight", none="lexicographic: smallest reserve first",
        help="penalty w on the reserve torques (docs/qp.md); beyond 1e±9 the QP is ill-conditioned"))
    free_muscle_weight: float = field(default=1.0, metadata=param(
        range=(1e-6, 1e6), cli="--free-muscle-weight",
        help="QP cost of a model muscle without EMG against 1 for tracking (docs/qp.md)"))

    def with_overrides(self, values: dict[str, Any], source: str) -> "InvdynParams":
        return _override(self, values, source, "invdyn")


def _pick(a: np.ndarray, j: int) -> np.ndarray:
    """Repetition j of stacked windows (R, T, k), or their average over repetitions for j = −1
    (NaN where no repetition has a value)."""
    if j >= 0:
        return a[j]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN instants stay NaN: invdyn counts them
        return np.nanmean(a, axis=0)


def _mean_or_nan(values: list[float]) -> float:
    """The mean of the finite values; NaN without any (no muscle tracked: a subject without EMG)."""
    finite = [float(v) for v in values if math.isfinite(float(v))]
    return float(np.mean(finite)) if finite else math.nan


def _rep_summary(s: dict[str, Any]) -> dict[str, Any]:
    """The per-repetition figures kept in the summary: skipped samples, reserves per joint, the
    foot-force check and the mean activation tracking error."""
    out = {"samples_skipped": s["samples_skipped"],
           "reserve_samples": s["reserve"]["samples_per_joint"], "reserve_peak_nm": s["reserve"]["peak_nm"],
           "reserve_peak_time_s": s["reserve"]["peak_time_s"],
           "reserve_worst_joint": max(s["reserve"]["peak_nm"], key=lambda j: s["reserve"]["peak_nm"][j]),
           "tracking_rmse_mean": _mean_or_nan([v for v in s["tracking_rmse"].values() if v is not None])}
    if "foot_force_check" in s:
        out["foot_force_rms_share_of_body_weight"] = s["foot_force_check"]["rms_share_of_body_weight"]
    return out


def _seat_off_in_window(manifest: dict[str, Any]) -> float:
    pp = (step_entry(manifest, "segment-phases") or {}).get("parameters", {})
    return float(pp.get("window_before_s", pp.get("window_s", 1.0)))  # seat-off in window time


def _estimated_seat(manifest: dict[str, Any], time: np.ndarray, blocks: dict[str, np.ndarray], foot: np.ndarray | None,
                    seg: Any, subject: Subject | dict[str, Any], chair: float | None, seat_offs: np.ndarray | None = None) -> np.ndarray:
    """(R, T, 2) seat force of every repetition window from the momentum balance (invdyn.py);
    ``chair`` None: the horizontal part ends with the vertical one."""
    from ..dynamics.invdyn import estimate_seat_force, feet_mass_kg

    assert foot is not None
    offs = np.full(foot.shape[0], _seat_off_in_window(manifest))
    if seat_offs is not None and seat_offs.size == offs.size:
        # per repetition (issue 20: a cycle's seat-off is its phase 2, anywhere in the window, or
        # absent — a clip that starts already rising: unloaded from its start)
        offs = np.where(np.isfinite(seat_offs), seat_offs, 0.0)
    subject = Subject.from_table(subject)
    feet = feet_mass_kg(subject.mass_kg, subject.sex, seg)
    return np.stack([estimate_seat_force(time, blocks["theta"][j], blocks["dtheta"][j], blocks["ddtheta"][j], foot[j],
                                         seg, feet, float(offs[j]), chair) for j in range(foot.shape[0])])


def _window_seat_offs(files: Any, ids: np.ndarray) -> np.ndarray | None:
    """Seat-off (window time, s; NaN where absent) of the repetitions ``ids`` (rep_id), from
    phases/repetitions.parquet's phase2_s; None when that table does not give them all."""
    rel = "phases/repetitions.parquet"
    if not files.has(rel):
        return None
    cols, _ = files.read_arrays(rel)
    if "rep_id" not in cols or "phase2_s" not in cols:
        return None
    by_id = dict(zip(np.asarray(cols["rep_id"]).tolist(), np.asarray(cols["phase2_s"], float).tolist()))
    if not all(int(r) in by_id for r in ids):
        return None
    return np.array([by_id[int(r)] for r in ids], float)


#: The body SPEC §6's chair (0.555 m above the ankle) belongs to: the sample subject's height, m.
CHAIR_REFERENCE_HEIGHT_M = 1.74


def _chair_height(manifest: dict[str, Any], time: np.ndarray, theta: np.ndarray, seat: np.ndarray, seg: Any,
                  subject: Subject | dict[str, Any], bucket: list[str], seat_offs: np.ndarray | None = None) -> tuple[float, str]:
    """The chair height above the ankle joint (m) and where it comes from: the subject file's
    ``chair_height_m``, else the seated hip (:func:`~sitstand_cli.dynamics.invdyn.seated_chair_height`;
    before each repetition's own seat-off, ``seat_offs``, where the repetitions table gives them),
    else SPEC §6's 0.555 m (both said in a warning)."""
    from ..dynamics.invdyn import SEATED_MARGIN_S, seated_chair_height

    subject = Subject.from_table(subject)
    if subject.chair_height_m:
        return subject.chair_height_m, "subject file (chair_height_m)"
    height, n = seated_chair_height(time, theta, seat, seg,
                                    _seat_off_in_window(manifest) if seat_offs is None else seat_offs)
    if math.isfinite(height):
        how = (f"the seated hip: hip joint centre above the ankle + the seat's compression F_z / k_z, median of "
               f"{n} samples ≥ {SEATED_MARGIN_S:g} s before seat-off")
        warn(bucket, f"invdyn: no chair_height_m in subject.toml: the chair is {height:.3f} m above the ankle, from {how}")
        return height, how
    default = DEFAULT_CHAIR_HEIGHT_M
    height_m = subject.height_m
    if height_m:  # SPEC §6's seat is the sample subject's (1.74 m): in proportion for another body (a child's chair)
        scaled = default * float(height_m) / CHAIR_REFERENCE_HEIGHT_M
        warn(bucket, f"invdyn: no chair_height_m in subject.toml and no seated samples in the windows: the chair is "
                     f"{scaled:.3f} m above the ankle, SPEC §6's {default:g} m for a {CHAIR_REFERENCE_HEIGHT_M:g} m body "
                     f"in proportion to this one's {float(height_m):g} m (give chair_height_m)")
        return scaled, "SPEC §6 default scaled to the body's height (no seated samples)"
    warn(bucket, f"invdyn: no chair_height_m in subject.toml and no seated samples in the windows: the chair height is "
                 f"SPEC §6's {default:g} m (give chair_height_m)")
    return default, "SPEC §6 default (no seated samples)"


def _check_estimated_seat(seat: np.ndarray, subject: Subject | dict[str, Any], seg: Any, time: np.ndarray,
                          bucket: list[str]) -> dict[str, Any]:
    """The plausibility of the estimated seat force of the repetitions' average
    (:func:`~sitstand_cli.dynamics.invdyn.seat_force_plausibility`); a warning when its horizontal
    part is a large share of its vertical part."""
    from ..constants import GRAVITY_M_S2
    from ..dynamics.invdyn import seat_force_plausibility

    weight = float(Subject.from_table(subject).mass_kg or seg.mass_kg.sum()) * GRAVITY_M_S2
    check = seat_force_plausibility(_pick(seat, -1), weight)
    if not check["plausible"]:
        i = check["at_index"]
        warn(bucket, f"invdyn: the estimated seat force is implausible: its horizontal part is "
                     f"{check['max_horizontal_share']:.2f} of its vertical part at window time {time[i]:.3f} s "
                     f"(F_x = {check['max_horizontal_n']:.0f} N; a seat gives at most ~{check['limit']:g}, friction): "
                     f"check the chair height (chair_height_m), the forward direction and the foot force's F_x")
    return check


@locked()
def run_invdyn(dataset: Path, params: InvdynParams | None = None, *, force: bool = False) -> StepResult:
    """Joint torques of the averaged (and, on request, every) repetition and the activations m'."""
    return SPECS[0].run_with(_invdyn, dataset, params, force=force)


def _invdyn(run: StepRun, params: InvdynParams) -> StepResult:
    from ..dynamics.invdyn import check_segment_lengths, inverse_dynamics

    dataset, manifest, subject = run.dataset, run.manifest, run.subject
    fine, coarse = "phases/windows_fine.parquet", "phases/windows_synergy.parquet"
    if run.is_current():
        return run.up_to_date()
    bucket = run.warnings
    # only the columns used (31 of the windows' 52: not the points, q, the recording's name; issue 25)
    used = {"rep_id", "time", "seat_Fx", "seat_Fz", "foot_Fx", "foot_Fz",
            *(f"{b}_{k}" for b in ("theta", "dtheta", "ddtheta") for k in "1234"),
            *(f"emg_{m}" for m in emg_muscles(manifest))}
    cols, fine_meta = run.read_arrays(fine, columns=used)
    if fine_meta.get("grid", "fine") != "fine":  # windows_synergy.parquet copied in its place
        raise SitstandError(f"{dataset / fine}: not the table sitstand wrote there (the windows of the "
                            f"{fine_meta.get('grid')!r} grid); re-run 'sitstand segment-phases' with --force")
    if "theta_1" not in cols or not np.isfinite(cols["theta_1"]).any():
        raise SitstandError(f"{dataset / fine}: no kinematics in the windows: invdyn needs markers")
    has_seat = "seat_Fz" in cols and bool(np.isfinite(cols["seat_Fz"]).any())
    has_foot = "foot_Fz" in cols and bool(np.isfinite(cols["foot_Fz"]).any())
    if not has_seat and not has_foot:
        raise SitstandError(f"{dataset / fine}: no seat force and no foot force in the windows: invdyn needs the seat "
                            "force (seat_Fx, seat_Fz), or the foot force (foot_Fx, foot_Fz) to estimate it")
    seg, measured = _segments(manifest, params.segments, bucket)
    mp = _muscles(Path(params.muscles) if params.muscles else None, subject)
    if measured is not None:
        for note in check_segment_lengths(seg, measured, params.length_tolerance):
            warn(bucket, f"invdyn: {note}")
    rep = cols["rep_id"]
    ids = np.unique(rep)
    time = cols["time"][rep == ids[0]]
    k4 = ["1", "2", "3", "4"]
    blocks = {b: _window_arrays(cols, rep, f"{b}_", k4) for b in ("theta", "dtheta", "ddtheta")}
    foot = _window_arrays(cols, rep, "", ["foot_Fx", "foot_Fz"]) if "foot_Fz" in cols else None
    from ..io.muscle_map import model_emg

    mmap = emg_model_map(manifest)
    recorded = [m for m in emg_muscles(manifest) if f"emg_{m}" in cols]
    emg = model_emg(_window_arrays(cols, rep, "emg_", recorded), recorded, mmap) if recorded else \
        np.full(blocks["theta"].shape[:2] + (len(MUSCLES),), np.nan)
    # a model muscle is tracked where the map feeds it and its windows hold EMG
    tracked = mmap.tracked & np.isfinite(emg).any(axis=(0, 1))
    no_data = [m for i, m in enumerate(MUSCLES) if mmap.tracked[i] and not tracked[i]]
    if no_data:
        warn(bucket, f"invdyn: no EMG in the windows for {', '.join(no_data)}: free in the QP")
    seat_check = None
    if has_seat:
        seat = _window_arrays(cols, rep, "", ["seat_Fx", "seat_Fz"])
        seat_source = "measured"
        chair_h, chair_source = _chair_height(manifest, time, blocks["theta"], seat, seg, subject, bucket,
                                              _window_seat_offs(run, ids))
    else:
        given = subject.chair_height_m
        offs = _window_seat_offs(run, ids)
        seat = _estimated_seat(manifest, time, blocks, foot, seg, subject, given, offs)
        chair_h, chair_source = _chair_height(manifest, time, blocks["theta"], seat, seg, subject, bucket, offs)
        if not given:  # the horizontal part acts while the hip is below the chair found
            seat = _estimated_seat(manifest, time, blocks, foot, seg, subject, chair_h, offs)
        seat_source = ("estimated from the whole body's momentum balance (F_seat = Σ m_k a_k − M g − F_foot, "
                       "zero from seat-off on): no seat force was measured")
        warn(bucket, f"invdyn: seat force {seat_source}")
        seat_check = _check_estimated_seat(seat, subject, seg, time, bucket)
    series: list[tuple[int, int]] = [(-1, -1)] + ([(int(r), j) for j, r in enumerate(ids)] if params.per_repetition else [])
    # the series' inputs picked here, in this thread (the average's nanmean silences its all-NaN
    # warning with catch_warnings, which threads must not enter); the QPs of the series then run
    # on the compute threads (issue 25; parallel.map_in_order: the loop's numbers, results and
    # warnings, in its order)
    picked = {j: tuple(_pick(a, j) for a in (blocks["theta"], blocks["dtheta"], blocks["ddtheta"], seat, emg))
              + ((None if foot is None or not has_seat else _pick(foot, j)),) for _, j in series}
    viscosity = params.viscosity_nms_per_rad * _viscosity_scale(mp)
    reserve_weight = math.inf if params.reserve_weight is None else float(params.reserve_weight)

    def solve(item: tuple[int, int]) -> tuple[Any, list[str] | None]:
        rid, j = item
        th, dth, ddth, s, e, f = picked[j]
        try:
            return inverse_dynamics(
                time, th, dth, ddth, s, e, seg, mp, viscosity=viscosity, body_mass_kg=subject.mass_kg, sex=subject.sex,
                # an estimated seat force is built from the foot force: checking the foot force
                # against it would agree by construction, so there is no check then
                foot_force=f, label="average" if rid == -1 else f"repetition {rid}",
                reserve_weight=reserve_weight, tracked=tracked, free_weight=params.free_muscle_weight), None
        except SitstandError as exc:
            if rid == -1:
                raise
            # one repetition without usable samples is left out, not the step
            notes: list[str] = []
            warn(notes, f"{exc}; repetition {rid} left out")
            return exc, notes

    results = {}
    skipped: list[int] = []
    skipped_why: dict[str, str] = {}
    for (rid, _), (res, notes) in zip(series, map_in_order(solve, series)):
        if notes is not None:
            bucket.extend(notes)
            skipped.append(rid)
            skipped_why[str(rid)] = str(res)
            continue
        results[rid] = res
        bucket.extend(w for w in res.warnings if w not in bucket)
    series = [(rid, j) for rid, j in series if rid in results]
    meta = run.meta(segment_params=seg.as_dict(), muscle_params=mp.as_dict(),
                    viscosity_nms_per_rad_used=params.viscosity_nms_per_rad * _viscosity_scale(mp))
    tor: dict[str, list[np.ndarray]] = {}
    act: dict[str, list[np.ndarray]] = {}
    act_coarse: dict[str, list[np.ndarray]] = {}
    ccols, _ = run.read_arrays(coarse, columns=("time", "rep_id"))
    grid = ccols["time"][ccols["rep_id"] == ccols["rep_id"][0]]
    for rid, j in series:
        r = results[rid]
        pick = lambda a, j=j: _pick(a, j)  # noqa: E731
        n = time.size
        add = tor.setdefault
        add("rep_id", []).append(np.full(n, rid))
        add("time", []).append(time)
        th = pick(blocks["theta"])
        for k in range(4):
            add(f"theta_{k + 1}", []).append(th[:, k])
            add(f"T_JNT_{k + 1}", []).append(r.torque_joint[:, k])
            add(f"T_VIS_{k + 1}", []).append(r.torque_viscous[:, k])
            add(f"T_MUS_{k + 1}", []).append(r.torque_muscle[:, k])
            add(f"reserve_{k + 1}", []).append(r.reserve[:, k])
        s = pick(seat)
        add("seat_Fx", []).append(s[:, 0])
        add("seat_Fz", []).append(s[:, 1])
        f = pick(foot) if foot is not None else np.full((n, 2), np.nan)
        add("foot_Fx", []).append(f[:, 0])
        add("foot_Fz", []).append(f[:, 1])
        add("ankle_pred_Fx", []).append(r.ankle_predicted[:, 0])
        add("ankle_pred_Fz", []).append(r.ankle_predicted[:, 1])
        e = pick(emg)
        act.setdefault("rep_id", []).append(np.full(n, rid))
        act.setdefault("time", []).append(time)
        act_coarse.setdefault("rep_id", []).append(np.full(grid.size, rid))
        act_coarse.setdefault("time", []).append(grid)
        for i, m in enumerate(MUSCLES):
            act.setdefault(f"act_{m}", []).append(r.activation[:, i])
            act.setdefault(f"emg_{m}", []).append(e[:, i])
            ok = np.isfinite(r.activation[:, i])
            act_coarse.setdefault(f"act_{m}", []).append(np.interp(grid, time[ok], r.activation[ok, i]))
    if not params.per_repetition:
        warn(bucket, "invdyn: activations m' of the repetitions' average only; "
                      "'extract-synergies --source invdyn' then has one repetition (use --per-repetition for the ANOVA)")
    summary = {"average": results[-1].summary, "segment_params": seg.as_dict(), "seat_force_source": seat_source,
               "chair_height_m": chair_h, "chair_height_source": chair_source, "seat_force_check": seat_check,
               "emg_model_map": {"feeds": mmap.feeds, "source": mmap.source,
                                 "free": [m for i, m in enumerate(MUSCLES) if not tracked[i]],
                                 "free_muscle_weight": params.free_muscle_weight},
               "segments_preset": params.segments,
               "measured_segment_length_m": None if measured is None else measured.tolist(),
               "repetitions": int(len(ids))}
    if params.per_repetition:
        summary["per_repetition"] = {str(r): _rep_summary(results[r].summary) for r, _ in series if r >= 0}
        summary["repetitions_left_out"] = skipped
        summary["repetitions_left_out_reasons"] = skipped_why
    run.table("invdyn/torques.parquet", {k: np.concatenate(v) for k, v in tor.items()}, meta)
    run.table("invdyn/activations.parquet", {k: np.concatenate(v) for k, v in act.items()}, meta)
    run.table("invdyn/activations_synergy.parquet", {k: np.concatenate(v) for k, v in act_coarse.items()}, meta)
    run.json("invdyn/summary.json", meta | {"summary": summary})
    return run.commit(summary)


# in the chain always also per repetition: the m' synergies need one matrix per repetition
SPECS = (StepSpec("invdyn", "invdyn", run_invdyn, InvdynParams, "invdyn", chain_base={"per_repetition": True},
                  needs=("segment-phases",), needs_body=True, param_files=("muscles",),
                  inputs=("phases/windows_fine.parquet", "phases/windows_synergy.parquet", "phases/repetitions.parquet"),
                  outputs=("invdyn/{torques,activations,activations_synergy}.parquet", "invdyn/summary.json")),)
