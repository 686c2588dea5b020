"""Report section 4: a stick figure of the simulated motion."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import SitstandError
from ._common import _Context, _Skip, _e, _find, _num
from .simulation import _trajectory


def _segment_lengths(ctx: _Context) -> tuple[np.ndarray | None, str]:
    """Segment lengths (m) the simulation used, and where they came from."""
    from ..model.segments import PRESETS, segment_params

    for rel in ("simulate/summary.json", "invdyn/summary.json"):
        doc = ctx.json(rel)
        if not doc:
            continue
        stack = [doc]
        while stack:  # the first dict holding a 4-value length_m
            cur = stack.pop(0)
            if isinstance(cur, Mapping):
                L = cur.get("length_m")
                if isinstance(L, (list, tuple)) and len(L) == 4:
                    arr = np.array([_num(v) for v in L])
                    if np.all(np.isfinite(arr)) and np.all(arr > 0):
                        return arr, f"{rel} ({cur.get('name', 'segment parameters')})"
                stack.extend(v for v in cur.values() if isinstance(v, (Mapping, list)))
            elif isinstance(cur, list):
                stack.extend(v for v in cur if isinstance(v, (Mapping, list)))
    for rel in ("simulate/summary.json", "invdyn/summary.json"):
        name = _find(ctx.json(rel) or {}, "segments")
        if isinstance(name, str) and name in PRESETS:
            try:
                return segment_params(name).length_m.copy(), f"{rel} (preset {name})"
            except SitstandError:
                pass
    return None, ""


def _sec_stick(ctx: _Context) -> tuple[str, dict[str, Any]]:
    traj, t, valid = _trajectory(ctx)
    from ..model.segments import SegmentParams
    from ..model.skeleton import joint_positions

    idx_valid = np.flatnonzero(valid)
    if idx_valid.size == 0:
        raise _Skip('<p class="na">The simulation has no valid sample to draw.</p>')
    idx = np.unique(np.linspace(idx_valid[0], idx_valid[-1], 10).round().astype(int))
    idx = idx[valid[idx]]
    have_theta = all(f"theta_{k}" in traj for k in range(1, 5))
    have_target = all(f"theta_target_{k}" in traj for k in range(1, 5))
    L, source = _segment_lengths(ctx)
    mode = "segments"
    pts = tgt = None
    if L is not None and have_theta:
        seg = SegmentParams(length_m=L, mass_kg=np.ones(4), com_m=L / 2, inertia_kgm2=np.ones(4), name=source)
        theta = np.column_stack([traj[f"theta_{k}"].to_numpy(float) for k in range(1, 5)])[idx]
        pts = joint_positions(theta, seg)
        if have_target:
            th_t = np.column_stack([traj[f"theta_target_{k}"].to_numpy(float) for k in range(1, 5)])[idx]
            if np.all(np.isfinite(th_t)):
                tgt = joint_positions(th_t, seg)
        if all(c in traj for c in ("hip_x", "hip_z")):  # the lengths must reproduce the stored hip path
            hip = np.column_stack([traj["hip_x"].to_numpy(float), traj["hip_z"].to_numpy(float)])[idx]
            dev = float(np.nanmax(np.abs(hip - pts[:, 2])))
            if dev > 0.01:
                ctx.warn(f"stick figure: segment lengths from {source} put the hip up to {dev:.3f} m away from "
                         "simulate/trajectory.parquet's hip path; drew the stored hip/shoulder paths instead")
                pts = None
    if pts is None:
        if not all(c in traj for c in ("hip_x", "hip_z", "shoulder_x", "shoulder_z")):
            raise _Skip('<p class="na">Not available: no segment parameters in simulate/summary.json or '
                        "invdyn/summary.json and no hip/shoulder paths in simulate/trajectory.parquet.</p>")
        if L is None:
            ctx.warn("stick figure: no segment parameters found in simulate/summary.json or invdyn/summary.json; "
                     "drew ankle → hip → shoulder from simulate/trajectory.parquet")
        mode = "hip-shoulder"
        n = idx.size
        pts = np.zeros((n, 3, 2))
        pts[:, 1] = np.column_stack([traj["hip_x"], traj["hip_z"]]).astype(float)[idx]
        pts[:, 2] = np.column_stack([traj["shoulder_x"], traj["shoulder_z"]]).astype(float)[idx]
        tgt = None
    xs = pts[..., 0]
    width = max(float(np.nanmax(xs) - np.nanmin(xs)), 0.3)
    spacing = width + 0.15
    height = max(float(np.nanmax(pts[..., 1])), 0.5)
    if mode == "segments":
        cap = (f"Ankle → knee → hip → lumbar → shoulder at {len(idx)} instants of the simulation (poses spread "
               f"left to right), segment lengths {_e(', '.join(f'{v:.3f}' for v in L))} m from {_e(source)}.")
    else:
        cap = f"Ankle → hip → shoulder at {len(idx)} instants (stored paths; no segment parameters found)."
    if not valid.all():
        cap += f" Valid samples only: the simulation stops at {t[idx_valid[-1]]:.3f} s."
    body = ctx.figure("stick_figure", "stick figure of the simulated motion", cap, "stick",
                      min(1.5 + 0.95 * len(idx), 11.0), pts, tgt, [f"{t[ii]:.2f} s" for ii in idx], spacing, height,
                      "Simulated motion (blue)" + (", measured average (grey)" if tgt is not None else ""))
    return body, {"mode": mode, "instants_s": t[idx].tolist(), "segment_lengths_m": None if L is None else L.tolist()}
