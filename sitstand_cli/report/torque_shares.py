"""Report section 7: the simulation's muscle vs controller torque per joint."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..constants import JOINTS
from ._common import _Context, _e, _f, _figure_legend, _num, _Panels, _table
from .simulation import _configured, _diverged_time, _masked, _trajectory


_SOURCES = ("muscle", "posture", "viscosity", "feedforward")


def _shares_table(raw: Any) -> dict[str, dict[str, float]]:
    """Normalise torque shares to {joint or 'all': {source: share}} from the forms a summary may use."""
    def scalar(v: Any) -> float:
        while isinstance(v, (list, tuple)) and len(v) == 1:
            v = v[0]
        return _num(v)

    out: dict[str, dict[str, float]] = {}
    if not isinstance(raw, Mapping):
        return out
    keys = set(raw)
    if keys & set(JOINTS):  # {joint: {source: share}}
        for j, v in raw.items():
            if isinstance(v, Mapping):
                out[str(j)] = {str(s): scalar(x) for s, x in v.items()}
    elif keys & set(_SOURCES):  # {source: [per joint] | {joint: share}} (+ "<source>_all")
        for s, v in raw.items():
            base = str(s)[:-4] if str(s).endswith("_all") else str(s)
            if str(s).endswith("_all"):
                out.setdefault("all", {})[base] = scalar(v)
            elif isinstance(v, Mapping):
                for j, x in v.items():
                    out.setdefault(str(j), {})[base] = scalar(x)
            elif isinstance(v, (list, tuple)):
                vals = v[0] if len(v) == 1 and isinstance(v[0], (list, tuple)) else v
                if len(vals) == 4:
                    for j, x in zip(JOINTS, vals):
                        out.setdefault(j, {})[base] = scalar(x)
                else:
                    out.setdefault("all", {})[base] = scalar(vals)
            else:
                out.setdefault("all", {})[base] = scalar(v)
    return out


def _sec_torque_shares(ctx: _Context) -> tuple[str, dict[str, Any]]:
    traj, t, valid = _trajectory(ctx)
    sim_summary = _configured(ctx.json("simulate/summary.json")) or {}
    t_div = _diverged_time(t, valid, sim_summary)
    shares = _shares_table(sim_summary.get("torque_shares"))
    source = "simulate/summary.json"
    if not shares:
        parts = {"muscle": "T_MUS", "posture": "T_POS", "viscosity": "T_VIS"}
        integ = {s: np.array([np.nansum(np.abs(traj[f"{c}_{k}"].to_numpy(float))[valid]) if f"{c}_{k}" in traj else 0.0
                              for k in range(1, 5)]) for s, c in parts.items()}
        tot = sum(integ.values())
        safe = np.where(tot > 0, tot, 1.0)
        shares = {j: {s: float(integ[s][k] / safe[k]) for s in parts} for k, j in enumerate(JOINTS)}
        tot_all = float(tot.sum()) or 1.0
        shares["all"] = {s: float(integ[s].sum() / tot_all) for s in parts}
        source = "computed from simulate/trajectory.parquet (∫|T| over valid samples; no feed-forward column)"
    srcs = [s for s in _SOURCES if any(s in v for v in shares.values())]
    srcs += sorted({s for v in shares.values() for s in v} - set(srcs))
    rows = []
    for j in [*JOINTS, *sorted(set(shares) - set(JOINTS) - {"all"}), "all"]:
        if j in shares:
            rows.append([_e("all joints" if j == "all" else j)]
                        + [_f(100 * shares[j].get(s, math.nan), 1) for s in srcs])
    body = [f"<p>Share of each joint's torque, ∫|T_source| / Σ ∫|T_sources| over the valid samples, in %. "
            f"Source: {_e(source)}. The chair is external and not a joint-torque source.</p>",
            _table(["joint", *(f"{_e(s)} (%)" for s in srcs)], rows, "num")]
    fig = _Panels(10.0, 5.4, grid=(2, 2), sharex=True, top=0.65, hspace=0.4)
    axes = fig.axes
    styles = {"T_MUS": ("muscles T_MUS", "C0"), "T_POS": ("posture PID T_POS", "C1"),
              "T_VIS": ("viscosity T_VIS", "C2"), "T_CHAIR": ("chair T_CHAIR", "C4")}
    for k, ax in enumerate(axes.flat, start=1):
        for c, (lab, col) in styles.items():
            if f"{c}_{k}" in traj:
                ax.plot(t, _masked(traj[f"{c}_{k}"].to_numpy(float), valid), color=col, label=lab, linewidth=1.3)
        ax.axhline(0, color="0.5", linewidth=0.6)
        if t_div is not None:
            ax.axvline(t_div, color="C3", linewidth=1.0, label="diverged")
        ax.set_xlim(t[0], t[-1])
        ax.set_title(f"{JOINTS[k - 1]} (joint {k})")
        ax.set_ylabel("torque (N·m)")
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    _figure_legend(fig, axes[0, 0])
    body.append(ctx.save(fig, "sim_torques", "simulated torques per joint",
                         "Torques of the simulation per joint (N·m): muscles, posture controller, joint "
                         "viscosity and the chair's generalised force."))
    return "\n".join(body), {"torque_shares": shares, "torque_shares_source": source}
