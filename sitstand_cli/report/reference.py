"""Report section 5b: our joint angles against the trial's reference angles (an OpenSim IK
``.mot`` given as ``reference_angles`` in subject.toml), joint by joint, with the RMS.

The reference is read from ``recordings/<name>/reference_angles.parquet`` (ingest), turned into
SPEC §3's θ (:mod:`sitstand_cli.signals.reference`, the sign conventions written there and in
the section) and sampled at the fine windows' times (window time + the repetition's
``window_start_s``): the same samples as our θ in ``phases/windows_fine.parquet`` (after the
anatomical zero)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..constants import JOINTS
from ..io.store import read_table
from ..signals.reference import compare, reference_theta
from ._common import _Context, _e, _f, _figure_legend, _missing, _Skip, _table

_ROLE = "reference_angles"


def _references(ctx: _Context) -> dict[str, tuple[Any, dict[str, Any]]]:
    """Recording -> (its reference angles DataFrame, metadata) for the recordings that have them."""
    out = {}
    for name, entry in (ctx.manifest.get("recordings") or {}).items():
        rel = f"recordings/{name}/{_ROLE}.parquet"
        if _ROLE in (entry or {}).get("extras", []) and ctx.has(rel):
            out[name] = read_table(ctx.dataset / rel)
    return out


def _sec_reference(ctx: _Context) -> tuple[str, dict[str, Any]]:
    refs = _references(ctx)
    if not refs:
        raise _Skip('<p class="na">No recording has reference angles (give <code>reference_angles = '
                    '"TRIAL_ik.mot"</code>, an OpenSim IK file, in its <code>[[recording]]</code> of subject.toml; '
                    "<code>init</code> pairs them by name).</p>")
    win = ctx.table("phases/windows_fine.parquet")
    reps = ctx.table("phases/repetitions.parquet")
    if win is None or reps is None:
        raise _Skip(_missing(["phases/windows_fine.parquet", "phases/repetitions.parquet"], "segment-phases"))
    if "theta_1" not in win:
        raise _Skip('<p class="na">No joint angles in the windows (the recordings have no markers).</p>')
    kept = reps[~reps["dropped"].astype(bool)] if "dropped" in reps else reps
    if "window_start_s" not in kept:  # a dataset of before the column: seat-off − the window's first part
        before = float(((ctx.step("segment-phases") or {}).get("parameters") or {}).get("window_before_s", 1.0))
        kept = kept.assign(window_start_s=kept["seat_off_s"].to_numpy(float) - before)
    ours: dict[str, list[np.ndarray]] = {j: [] for j in JOINTS}
    theirs: dict[str, list[np.ndarray]] = {j: [] for j in JOINTS}
    conversions: dict[str, dict[str, Any]] = {}
    time = None
    used: list[str] = []
    for name, (frame, meta) in refs.items():
        units = {k: str(v) for k, v in (meta.get("units") or {}).items()}
        ref = reference_theta({c: frame[c].to_numpy(float) for c in frame.columns if c != "time"}, units)
        t_ref = frame["time"].to_numpy(float)
        mine = kept[kept["recording"].astype(str) == name]
        for r in mine.itertuples():
            w = win[win["rep_id"] == r.rep_id]
            if w.empty:
                continue
            t_w = w["time"].to_numpy(float)
            time = t_w if time is None else time
            t_abs = t_w + float(r.window_start_s)
            inside = (t_abs >= t_ref[0]) & (t_abs <= t_ref[-1])
            for k, joint in enumerate(JOINTS, start=1):
                if joint not in ref:
                    continue
                conversions.setdefault(joint, {"columns": ref[joint]["columns"],
                                               "conversion": ref[joint]["conversion"]})
                theirs[joint].append(np.where(inside, np.interp(t_abs, t_ref, ref[joint]["theta"]), np.nan))
                ours[joint].append(w[f"theta_{k}"].to_numpy(float))
        if len(mine):
            used.append(name)
    joints = [j for j in JOINTS if ours[j]]
    if not joints:
        raise _Skip('<p class="na">The reference files have none of the coordinates compared (knee_angle, '
                    "hip_flexion, ankle_angle, lumbar_extension), or no kept repetition of their recordings.</p>")
    stats = {j: compare(np.concatenate(ours[j]), np.concatenate(theirs[j])) for j in joints}
    rows = [[_e(j), _e(", ".join(conversions[j]["columns"])), _e(conversions[j]["conversion"]),
             _f(stats[j]["rms_deg"], 2), _f(stats[j]["mean_difference_deg"], 2), _f(stats[j]["centred_rms_deg"], 2),
             _e(stats[j]["samples"])] for j in joints]
    body = [f"<p>Our joint angles θ (SPEC §3, after the anatomical zero) against the reference angles of "
            f"{_e(', '.join(used))} (OpenSim inverse kinematics), on every kept repetition's window (1 kHz). "
            "The reference is turned into SPEC's angles as written in the table (OpenSim's coordinates: knee and "
            "hip flexion, ankle dorsiflexion and lumbar extension positive; both sides averaged). The hip and "
            "lumbar angles refer to different pelvis frames (SPEC: the hip → L5/S1 line; a model: ASIS–PSIS), "
            "so a constant difference there is the definition, not an error: see the RMS after removing "
            "the mean.</p>",
            _table(["joint", "reference column(s)", "conversion", "RMS (°)", "mean difference, ours − reference (°)",
                    "RMS without the mean (°)", "samples"], rows, "num"),
            _figure(ctx, time, joints, ours, theirs)]
    summary = {"recordings": used,
               "joints": {j: stats[j] | {"columns": conversions[j]["columns"],
                                         "conversion": conversions[j]["conversion"]} for j in joints}}
    return "\n".join(body), summary


def _figure(ctx: _Context, time: np.ndarray, joints: list[str], ours: dict, theirs: dict) -> str:
    """Repetitions' mean of ours and of the reference per joint, over window time."""
    import warnings

    from ..figdraw import Axes, new_figure, phase_lines  # loaded here: this figure is built in this process

    rows = math.ceil(len(joints) / 2)
    fig = new_figure(9.0, 2.3 * rows + 1.6, grid=(rows, 2), top=0.75, hspace=1.0)
    ax = None
    for i, joint in enumerate(joints):
        ax = fig.add_subplot(rows, 2, i + 1, axes_class=Axes)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # instants without any repetition stay NaN
            a = np.degrees(np.nanmean(np.stack(ours[joint]), axis=0))
            b = np.degrees(np.nanmean(np.stack(theirs[joint]), axis=0))
        ax.plot(time, a, color="C0", label="ours (θ)")
        ax.plot(time, b, color="C3", linestyle="--", label="reference (IK, in θ)")
        phase_lines(ax, ctx.phase_means(), label=i < 2)
        ax.set_title(joint, pad=14)
        ax.set_xlabel("window time (s)")
        ax.set_ylabel("θ (°)")
    _figure_legend(fig, ax)
    return ctx.save(fig, "reference_angles", "our joint angles against the reference IK angles",
                    "Joint angles θ (°, SPEC §3): ours (solid) and the reference's (dashed), mean over the kept "
                    "repetitions.")
