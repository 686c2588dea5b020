"""Report section 3b: the posture controller's gains and stability margin, the robustness
companions, the paper's gains and the two synergy analyses side by side."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..constants import JOINTS
from ._common import _Context, _Skip, _e, _f, _figure_legend, _missing, _num, _Panels, _table


def _sim_row(label: str, r: Mapping[str, Any] | None) -> list[str]:
    """One row of the controller table from a stored simulation summary."""
    if not isinstance(r, Mapping):
        return [_e(label)] + ["—"] * 7
    su, div = r.get("stood_up") or {}, r.get("diverged") or {}
    rms = (r.get("errors") or {}).get("theta_rms_deg") or {}
    share = ((r.get("torque_shares") or {}).get("all") or {}).get("posture")
    return ([_e(label), "yes" if su.get("verdict") else f"no ({_e(su.get('reason', ''))})"]
            + [_f(rms.get(j), 2) for j in JOINTS]
            + [_f(100 * _num(share), 1), _f(div.get("time_s"), 3) if div.get("flag") else "no"])


def _sec_controller(ctx: _Context) -> tuple[str, dict[str, Any]]:
    """Designed gains and their stability margin along the rise, the robustness companions and
    the paper's controller on the same drive, and the two synergy analyses side by side."""
    doc = ctx.json("simulate/summary.json")
    if not doc:
        raise _Skip(_missing(["simulate/summary.json"], "simulate"))
    s = doc.get("summary", doc)
    if "configured" not in s:  # a summary of one simulation only
        s = {"configured": s, "config": s.get("config") or {}}
    body, out = [], {}
    gains = s.get("gains") or {}
    design = s.get("design")
    table = gains.get("table")
    if table is not None:
        head = "designed per subject" if gains.get("mode") == "design" else f"preset {s.get('config', {}).get('preset')!s}"
        body.append(f"<p>Posture gains ({_e(head)}, {_e(gains.get('pos_mode'))} mode; rows Kp^q N·m/rad and "
                    f"Kp^q̇ N·m·s/rad; delay λ = {_e(_f(s.get('config', {}).get('delay_s'), 3))} s).</p>")
        mats = gains.get("matrices")
        if isinstance(mats, Mapping):  # full 4×4 matrices: one row per segment
            rows = [[_e(f"{name} row {j}")] + [_f(v, 1) for v in mats[key][k]]
                    for key, name in (("Kq", "K_q"), ("Kdq", "K_q̇")) for k, j in enumerate(JOINTS)]
        else:
            rows = [[_e(name)] + [_f(v, 1) for v in table[i]] for i, name in ((0, "Kp^q"), (3, "Kp^q̇"))]
        body.append(_table(["gain", *JOINTS], rows, "num"))
        out["gains"] = gains
    if isinstance(design, Mapping) and design.get("roots_per_s"):
        t = np.asarray(design["posture_time_s"], float)
        r = np.asarray(design["roots_per_s"], float)
        r0 = np.asarray(design.get("start_roots_per_s") or [], float)
        half = t.size // 2 if design.get("drive_roots_per_s") else t.size
        fig = _Panels(7.0, 3.0, top=0.55)
        ax = fig.axes
        ax.axhline(0.0, color="0.5", linewidth=0.8)
        ax.plot(t[:half], r[:half], "o-", color="C0", label="designed, muscles at m′")
        if half < t.size:
            ax.plot(t[half:], r[half:], "s--", color="C1", label="designed, muscles at the synergy drive")
        if r0.size == t.size:
            ax.plot(t[:half], r0[:half], ":", color="0.4", label="start gains, m′")
        ax.set_xlabel("posture: time in the window (s)")
        ax.set_ylabel("rightmost root (1/s)")
        _figure_legend(fig, ax)
        worst = _num(design.get("worst_root_per_s"))
        body.append(ctx.save(fig, "stability_margin", "stability margin along the rise",
                             "Stability margin along the rise: real part of the rightmost root of the linearised "
                             "delayed closed loop (Chebyshev discretisation of the delay) at the postures from seat-off "
                             f"to standing; below 0 is stable. Worst {_e(_f(worst, 3))} 1/s at t = "
                             f"{_e(_f(design.get('worst_time_s'), 3))} s; design took {_e(_f(design.get('elapsed_s'), 1))} s."))
        out["design"] = {"worst_root_per_s": worst, "worst_time_s": design.get("worst_time_s")}
    rows = [_sim_row("as configured", s.get("configured")), _sim_row("all synergies off", s.get("all_synergies_off"))]
    rows += [_sim_row(str(r.get("label")), r) for r in s.get("robustness") or []]
    if s.get("paper_preset") is not None:
        rows.append(_sim_row("paper's controller (Table 1, joint mode, B = 0)", s.get("paper_preset")))
    body.append("<h3>Robustness and the paper's controller (same synergy drive, one batch)</h3>")
    body.append(_table(["simulation", "stood up", *(f"RMS {j} (deg)" for j in JOINTS), "posture PID share (%)",
                        "diverged at (s)"], rows, "num"))
    out["robustness"] = [{"label": r.get("label"), "stood_up": (r.get("stood_up") or {}).get("verdict")}
                         for r in s.get("robustness") or []]
    syn_rows = []
    for key, label in (("invdyn", "SPEC §5: unweighted NMF of m′ (paper's Figs 4–5)"),
                       ("invdyn_strength", "strength-weighted NMF of m′ (drives the simulation)")):
        entry = ctx.step(f"extract-synergies:{key}")
        if not entry:
            continue
        sm = entry.get("summary") or {}
        drive = sm.get("drive") or {}
        syn_rows.append([_e(label), _e(sm.get("n")), _e(sm.get("measure")), _f(sm.get("mean_fit"), 4),
                         (_e(drive["n"]) if "n" in drive else "—"), _f(drive.get("r2"), 4), _f(drive.get("r2_weighted"), 4),
                         _f(drive.get("trapezoid_drive_r2_weighted"), 4)])
    if syn_rows:
        body.append("<h3>Synergies of m′: the paper's analysis and the simulation's drive</h3>")
        body.append("<p>Count chosen per repetition by the same rule; mean fit over repetitions at that count "
                    "(of the weighted matrices for the weighted analysis). The drive is fitted to the repetitions' "
                    "average m′: its weights and trapezoids together, at the rule's count or more where the "
                    "trapezoid drive's fit stays at or below the count threshold (drive N; docs/synergies.md, "
                    "<i>The drive's trapezoids</i>). R² of W′C to m′ and of W_sC to diag(s) m′ with the drive's "
                    "best non-negative C, and of the trapezoid drive to diag(s) m′.</p>")
        body.append(_table(["analysis", "N", "measure", "mean fit", "drive N", "drive R²", "drive R² (weighted)",
                            "trapezoid drive R² (weighted)"], syn_rows, "num"))
    return "\n".join(body), out
