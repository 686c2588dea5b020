"""Report section 3: simulated vs measured joint angles and seat force, the stood-up verdict; and
the trajectory helpers sections 4 and 7 share."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..constants import JOINTS
from ..errors import SitstandError
from ..io.store import dumps
from ._common import _Context, _Skip, _clean, _compact, _e, _f, _figure_legend, _find, _missing, _num, _Panels, _table


_MEASURED = dict(color="0.15", linestyle="--", linewidth=1.2)
_SIMULATED = dict(color="C0", linestyle="-", linewidth=1.6)


# --------------------------------------------------------------------------------------------
# 3. simulation (and the trajectory helpers sections 4 and 7 use)


def _trajectory(ctx: _Context):
    traj = ctx.table("simulate/trajectory.parquet")
    if traj is None:
        raise _Skip(_missing(["simulate/trajectory.parquet"], "simulate"))
    if "time" not in traj:
        raise SitstandError("simulate/trajectory.parquet: no 'time' column")
    t = traj["time"].to_numpy(float)
    valid = traj["valid"].to_numpy().astype(bool) if "valid" in traj else np.ones(t.size, bool)
    return traj, t, valid


def _masked(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return np.where(valid, values, np.nan)


def _sim_errors(traj, valid: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {"theta_rms_deg": {}, "theta_peak_deg": {}, "n_samples": int(valid.sum())}
    for k, joint in enumerate(JOINTS, start=1):
        a, b = f"theta_{k}", f"theta_target_{k}"
        if a in traj and b in traj:
            d = np.rad2deg(traj[a].to_numpy(float) - traj[b].to_numpy(float))[valid]
            d = d[np.isfinite(d)]
            out["theta_rms_deg"][joint] = float(np.sqrt(np.mean(d * d))) if d.size else math.nan
            out["theta_peak_deg"][joint] = float(np.max(np.abs(d))) if d.size else math.nan
    for c in ("x", "z"):
        a, b = f"chair_F{c}", f"seat_F{c}"
        if a in traj and b in traj:
            d = (traj[a].to_numpy(float) - traj[b].to_numpy(float))[valid]
            d = d[np.isfinite(d)]
            out.setdefault("chair_force_rms_n", {})[f"F{c}"] = float(np.sqrt(np.mean(d * d))) if d.size else math.nan
            out.setdefault("chair_force_peak_n", {})[f"F{c}"] = float(np.max(np.abs(d))) if d.size else math.nan
    return out


def _diverged_time(t: np.ndarray, valid: np.ndarray, sim_summary: Mapping[str, Any] | None) -> float | None:
    div = (sim_summary or {}).get("diverged")
    if isinstance(div, Mapping) and div.get("flag"):
        v = _num(div.get("time_s"))
        if math.isfinite(v):
            return v
    if (~valid).any():
        return float(t[np.flatnonzero(~valid)[0]])
    return None


def _verdict_html(sim_summary: Mapping[str, Any] | None) -> tuple[str, dict[str, Any]]:
    if not sim_summary:
        return (_missing(["simulate/summary.json"], "simulate"), {})
    su = sim_summary.get("stood_up")
    div = sim_summary.get("diverged")
    out: dict[str, Any] = {"stood_up": su, "diverged": div}
    parts = []
    if isinstance(su, Mapping):
        verdict = su.get("verdict")
        if isinstance(verdict, list):
            verdict = verdict[0] if verdict else None
        reasons = su.get("reasons", su.get("reason"))
        if isinstance(reasons, (list, tuple)):
            reasons = "; ".join(str(r) for r in reasons)
        ok = bool(verdict)
        parts.append(f'<p class="result {"good" if ok else "bad"}">Stood up: <strong>{"yes" if ok else "no"}'
                     f"</strong>{' — ' + _e(reasons) if reasons else ''}</p>")
    elif su is not None:
        parts.append(f'<p class="result">Stood up: <strong>{_e(_compact(su))}</strong></p>')
    if isinstance(div, Mapping):
        if div.get("flag"):
            parts.append(f'<p class="result bad">Diverged at t = {_e(_f(div.get("time_s")))} s '
                         f"(joint {_e(div.get('joint'))}).</p>")
        else:
            parts.append('<p class="result good">The simulation did not diverge.</p>')
    return "\n".join(parts), out


def _configured(doc: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    """The configured simulation's summary: simulate/summary.json keeps it under
    summary.configured (beside the companions); a flat summary is that simulation itself."""
    if isinstance(doc, Mapping) and isinstance(doc.get("summary"), Mapping) and "configured" in doc["summary"]:
        inner = doc["summary"]
        return dict(inner["configured"]) | {"config": inner.get("config")}
    return doc


def _sec_simulation(ctx: _Context) -> tuple[str, dict[str, Any]]:
    traj, t, valid = _trajectory(ctx)
    sim_summary = _configured(ctx.json("simulate/summary.json"))
    t_div = _diverged_time(t, valid, sim_summary)
    body = []
    verdict_html, verdict = _verdict_html(sim_summary)
    body.append(verdict_html)

    fig = _Panels(10.0, 5.4, grid=(2, 2), sharex=True, top=0.65, hspace=0.4)
    axes = fig.axes
    for k, ax in enumerate(axes.flat, start=1):
        if f"theta_target_{k}" in traj:
            ax.plot(t, np.rad2deg(traj[f"theta_target_{k}"].to_numpy(float)), label="measured (target)", **_MEASURED)
        if f"theta_{k}" in traj:
            ax.plot(t, np.rad2deg(_masked(traj[f"theta_{k}"].to_numpy(float), valid)), label="simulated", **_SIMULATED)
        if t_div is not None:
            ax.axvline(t_div, color="C3", linewidth=1.0, label="diverged")
        ax.set_title(f"θ{k} ({JOINTS[k - 1]})")
        ax.set_ylabel("angle (deg)")
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    _figure_legend(fig, axes[0, 0])
    body.append(ctx.save(fig, "sim_angles", "simulated vs measured joint angles",
                         "Joint angles θ1–θ4 (deg): simulated (solid) vs measured average (dashed), "
                         "simulate/trajectory.parquet." + (f" Red: divergence at {t_div:.3f} s." if t_div is not None else "")))

    seat_kind = "measured" if (_find(ctx.json("invdyn/summary.json") or {}, "seat_force_source")
                               or "measured") == "measured" else "estimated"
    fig = _Panels(10.0, 2.9, grid=(1, 2), sharex=True, top=0.6)
    axes = fig.axes
    for ax, c, name in zip(axes, ("x", "z"), ("horizontal", "vertical")):
        if f"seat_F{c}" in traj:
            ax.plot(t, traj[f"seat_F{c}"].to_numpy(float), label=f"{seat_kind} seat", **_MEASURED)
        if f"chair_F{c}" in traj:
            ax.plot(t, _masked(traj[f"chair_F{c}"].to_numpy(float), valid), label="simulated chair", **_SIMULATED)
        if t_div is not None:
            ax.axvline(t_div, color="C3", linewidth=1.0)
        ax.set_title(f"Seat reaction force, {name} (F{c})")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("force (N)")
    _figure_legend(fig, axes[0])
    body.append(ctx.save(fig, "sim_seat_force", "simulated vs measured seat reaction force",
                         "Seat reaction force (N), horizontal and vertical: simulated chair force (solid) vs "
                         f"{seat_kind} seat force (dashed"
                         + ("; no seat sensor: from the momentum balance, invdyn" if seat_kind == "estimated" else "")
                         + ")."))

    err = _sim_errors(traj, valid)
    rows = [[_e(j), _f(err["theta_rms_deg"].get(j), 2), _f(err["theta_peak_deg"].get(j), 2)] for j in JOINTS]
    body.append("<h3>Tracking error (from the trajectory, valid samples)</h3>")
    body.append(_table(["joint", "RMS (deg)", "peak (deg)"], rows, "num"))
    if "chair_force_rms_n" in err:
        rows = [[f"F{c}", _f(err["chair_force_rms_n"].get(f"F{c}"), 1), _f(err["chair_force_peak_n"].get(f"F{c}"), 1)]
                for c in ("x", "z")]
        body.append(_table(["seat force", "RMS (N)", "peak (N)"], rows, "num"))
    stored = (sim_summary or {}).get("errors")
    if stored is not None:
        body.append(f'<details><summary>errors as stored in simulate/summary.json</summary>'
                    f"<pre>{_e(dumps(_clean(stored)))}</pre></details>")
    config = (sim_summary or {}).get("config")
    if config is not None:
        body.append(f'<details><summary>simulation configuration (simulate/summary.json)</summary>'
                    f"<pre>{_e(dumps(_clean(config)))}</pre></details>")
    summary = {"errors": stored if stored is not None else err, "errors_from_trajectory": err,
               "duration_s": float(t[-1] - t[0]) if t.size else None, "samples": int(t.size),
               "valid_samples": int(valid.sum())} | verdict
    return "\n".join(body), summary
