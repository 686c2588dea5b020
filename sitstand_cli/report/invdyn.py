"""Report section 6: the inverse-dynamics consistency check and torque breakdown."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..constants import JOINTS, MUSCLES
from ._common import _Context, _Skip, _e, _f, _find, _missing, _num, _table


# --------------------------------------------------------------------------------------------
# 6. inverse dynamics


def _per_joint(d: Any) -> dict[str, float]:
    if isinstance(d, Mapping):
        return {str(k): _num(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)) and len(d) == 4:
        return {j: _num(v) for j, v in zip(JOINTS, d)}
    return {}


def _muscle_params_table(summ: Any, body: list[str], out: dict[str, Any]) -> None:
    """The muscle parameters invdyn used (invdyn/summary.json → muscle_params): one row per
    muscle, and how they were scaled to the subject (docs/model.md)."""
    mp = _find(summ or {}, "muscle_params")
    if not isinstance(mp, Mapping) or not isinstance(mp.get("names"), list):
        return
    names, fmax, length, arms = mp["names"], mp.get("fmax_n") or [], mp.get("length_m") or [], mp.get("moment_arm_m") or []
    if not (len(fmax) == len(length) == len(names) and len(arms) == len(JOINTS)):
        return
    sc = mp.get("scaling")
    body.append("<h3>Muscle parameters used</h3>")
    if isinstance(sc, Mapping):
        ref = sc.get("reference") or {}
        body.append(f"<p>The packaged muscles (Gait 2392, {_f(ref.get('body_mass_kg'), 2)} kg, {_f(ref.get('height_m'), 2)} m) "
                    f"scaled to {_f(sc.get('body_mass_kg'), 1)} kg, {_f(sc.get('height_m'), 2)} m: lengths and moment arms "
                    f"×{_f(sc.get('length_factor'), 3)} (height), F<sup>max</sup> ×{_f(sc.get('force_factor'), 3)} "
                    "(mass: muscle volume ∝ mass × height, Handsfield et al. 2014).</p>")
    else:
        body.append(f"<p>From {_e(mp.get('source'))}, unscaled.</p>")
    rows = [[_e(n), _f(fmax[i], 0), _f(length[i], 4)] + [_f(1000 * _num(arms[k][i]), 1) for k in range(len(JOINTS))]
            for i, n in enumerate(names)]
    body.append(_table(["muscle", "F<sup>max</sup> (N)", "l<sup>o</sup> (m)"] + [f"r {j} (mm)" for j in JOINTS], rows, "num"))
    out["muscle_params"] = {"source": mp.get("source"), "scaling": sc}


def _sec_invdyn(ctx: _Context) -> tuple[str, dict[str, Any]]:
    summ = ctx.json("invdyn/summary.json")
    torques = ctx.table("invdyn/torques.parquet")
    if summ is None and torques is None:
        raise _Skip(_missing(["invdyn/summary.json", "invdyn/torques.parquet"], "invdyn"))
    body: list[str] = []
    out: dict[str, Any] = {}
    avg = None
    if torques is not None:
        avg = torques[torques["rep_id"].astype(int) == -1] if "rep_id" in torques else torques
        if avg.empty:  # no averaged series stored: average the repetitions on their common time
            avg = torques.groupby("time", as_index=False).mean(numeric_only=True)
        avg = avg.sort_values("time")
    ff = _find(summ or {}, "foot_force_check")
    seat_src = _find(summ or {}, "seat_force_source")
    if isinstance(seat_src, str) and seat_src != "measured":
        body.append(f'<p class="na">Seat force {_e(seat_src)}: it is made from the foot force, so there is '
                    "no foot-force check against it.</p>")
    chair_h, chair_src = _find(summ or {}, "chair_height_m"), _find(summ or {}, "chair_height_source")
    if chair_h is not None:  # the chair invdyn (and simulate) used: the subject file's, or from the seated hip
        body.append(f"<p>Chair height {_f(chair_h, 3)} m above the ankle joint ({_e(chair_src or '')}).</p>")
        out["chair_height_m"], out["chair_height_source"] = chair_h, chair_src
    check = _find(summ or {}, "seat_force_check")
    if isinstance(check, Mapping) and check.get("max_horizontal_share") is not None:
        verdict = ("plausible" if check.get("plausible") else
                   '<strong class="bad">implausible</strong> (check the chair height, the forward direction, the '
                   "foot force's F<sub>x</sub>)")
        body.append(f"<p>Estimated seat force: its horizontal part is at most {_f(check['max_horizontal_share'], 2)} "
                    f"of its vertical part where the seat carries ≥ {_f(check.get('min_vertical_n'), 0)} N "
                    f"(limit {_f(check.get('limit'), 2)}): {verdict}.</p>")
        out["seat_force_check"] = check
    body.append("<h3>Foot force: model ankle reaction vs measured foot force</h3>")
    if isinstance(ff, Mapping):
        rows = []
        for c in ("Fx", "Fz"):
            rows.append([c, _f(_find(ff.get("rms_n"), c), 1), _f(_find(ff.get("peak_n"), c), 1),
                         _f(100 * _num(_find(ff.get("rms_share_of_body_weight"), c)), 1),
                         _f(100 * _num(_find(ff.get("peak_share_of_body_weight"), c)), 1)])
        body.append(_table(["component", "RMS difference (N)", "peak difference (N)", "RMS (% body weight)",
                            "peak (% body weight)"], rows, "num"))
        out["foot_force_check"] = ff
    else:
        body.append('<p class="na">No foot-force check in invdyn/summary.json (no measured foot force?).</p>')
    emap = _find(summ or {}, "emg_model_map")
    if isinstance(emap, Mapping) and emap.get("free"):
        feeds = emap.get("feeds") or {}
        cw = emap.get("free_muscle_weight")
        body.append("<h3>Model muscles and the EMG that feeds them</h3>")
        rows = [[_e(m), _e(" + ".join(map(str, feeds[m]))) if m in feeds else f"none: free in the QP (cost weight {_e(cw)})"]
                for m in MUSCLES]
        body.append(_table(["model muscle", "recorded EMG (mean)"], rows))
        unused = [f"{n} ({src})" for n, src in (emap.get("source") or {}).items()
                  if not any(n in v for v in feeds.values())]
        if unused:
            body.append(f"<p>Recorded muscles not used by invdyn (synergies only): {_e(', '.join(unused))}.</p>")
        out["emg_model_map"] = dict(emap)
    _muscle_params_table(summ, body, out)
    reserve = _find(summ or {}, "reserve")
    reserve = reserve if isinstance(reserve, Mapping) else {}
    peak, rms, when = (_per_joint(reserve.get(k)) for k in ("peak_nm", "rms_nm", "peak_time_s"))
    counts: dict[str, int] = {}
    if avg is not None:
        for k, j in enumerate(JOINTS, start=1):
            if f"reserve_{k}" in avg:
                r = avg[f"reserve_{k}"].to_numpy(float)
                counts[j] = int(np.sum(np.abs(np.nan_to_num(r)) > 1e-9))
                if j not in peak and np.isfinite(r).any():
                    peak[j] = float(np.nanmax(np.abs(r)))
                    rms[j] = float(np.sqrt(np.nanmean(r * r)))
                    when[j] = float(avg["time"].to_numpy(float)[np.nanargmax(np.abs(r))])
    body.append("<h3>Reserve torques (what the muscles could not produce)</h3>")
    rows = [[_e(j), str(counts[j]) if j in counts else "—", _f(peak.get(j), 2), _f(rms.get(j), 2),
             _f(when.get(j), 3)] for j in JOINTS]
    n_total = reserve.get("samples_with_reserve")
    note = (f" Samples needing any reserve (invdyn/summary.json): {_e(n_total)}"
            + (f" ({100 * _num(reserve.get('share_of_samples')):.1f} %)." if reserve.get("share_of_samples") is not None else ".")
            if n_total is not None else "")
    body.append(_table(["joint", "samples ≠ 0 (average motion)", "peak (N·m)", "RMS (N·m)", "time of peak (s)"],
                       rows, "num"))
    body.append(f"<p>Peak and RMS from invdyn/summary.json where given, else from invdyn/torques.parquet "
                f"(rep_id −1, the repetitions' average).{note}</p>")
    out["reserve"] = {"samples_with_reserve": n_total, "per_joint": {
        j: {"samples": counts.get(j), "peak_nm": peak.get(j), "rms_nm": rms.get(j), "peak_time_s": when.get(j)}
        for j in JOINTS}}
    pk = _find(summ or {}, "peak_torque_nm")
    if pk is not None:
        out["peak_torque_nm"] = pk
    if avg is not None:
        t = avg["time"].to_numpy(float)
        styles = (("T_JNT", "joint torque T_JNT", "0.15", 1.0), ("T_MUS", "muscles T_MUS", "C0", 1.5),
                  ("T_VIS", "viscosity T_VIS", "C2", 1.3), ("reserve", "reserve", "C3", 1.3))
        phases = ctx.phase_means()
        panels = [(f"{JOINTS[k - 1]} (joint {k})",
                   [(lab, col, lw, avg[f"{c}_{k}"].to_numpy(float)) for c, lab, col, lw in styles if f"{c}_{k}" in avg])
                  for k in range(1, 5)]
        body.append(ctx.figure("invdyn_torques", "inverse dynamics torque breakdown",
                               "Inverse dynamics of the repetitions' average (rep_id −1): joint torque, its muscle "
                               "part T_MUS = T_JNT − T_VIS, the passive viscosity T_VIS and the reserve torque, N·m."
                               + (" Dotted: mean phase starts." if phases else ""),
                               "torque_panels", t, panels, phases, "torque (N·m)", "window time (s)"))
    else:
        body.append(_missing(["invdyn/torques.parquet"], "invdyn"))
    return "\n".join(body), out
