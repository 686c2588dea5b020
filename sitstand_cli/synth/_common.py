"""What every room of the synth package shares (docs/CONVENTIONS.md "synth/"): the streams'
rates, the analysis window, the paper's phase starts, SPEC §4's thresholds, the marker, landmark
and force-column names written to a subject, and the smooth building blocks (quintic
smooth-step, :class:`_Channel`)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitstand_cli.errors import SitstandError


#: Native rates of the streams, Hz (SPEC §1).
EMG_RATE_HZ = 1000
MARKER_RATE_HZ = 200
FORCE_RATE_HZ = 64

#: Half width of the analysis window around seat-off, s (SPEC §4).
WINDOW_HALF_S = 1.0

#: Paper §3.1 phase starts in window time, (mean, SD) s: phases 1–4 (phase 2 is seat-off).
PAPER_PHASES_S = ((0.29, 0.07), (1.00, 0.0), (1.42, 0.10), (1.70, 0.25))

#: SPEC §4 thresholds: p1 (shoulder forward velocity, m/s), p2 (seat Fz, N), p4 (m/s).
P1_M_S, P2_N, P4_M_S = 0.2, 5.0, 0.0

#: The 17 markers written to the C3D (Helen Hayes style, + C7 and CLAV on the trunk).
MARKER_LABELS: tuple[str, ...] = (
    "LASI", "RASI", "SACR", "LTRO", "RTRO", "LKNE", "RKNE", "LANK", "RANK",
    "LHEE", "RHEE", "LTOE", "RTOE", "LSHO", "RSHO", "C7", "CLAV",
)

#: Landmark → marker labels map written to subject.toml (the ingest's [markers] table).
MARKER_MAP: dict[str, list[str]] = {
    "ankle": ["LANK", "RANK"],
    "knee": ["LKNE", "RKNE"],
    "trochanter": ["LTRO", "RTRO"],
    "asis": ["LASI", "RASI"],
    "posterior": ["SACR"],
    "shoulder": ["LSHO", "RSHO"],
}

#: Force channel → column label (subject.toml [force]); the CSV header adds " [N]".
FORCE_COLUMNS: dict[str, str] = {
    "seat_Fx": "Seat_Fx", "seat_Fz": "Seat_Fz", "foot_Fx": "Foot_Fx", "foot_Fz": "Foot_Fz",
}

_DEG = math.pi / 180.0


# ============================================================================================
# smooth building blocks


def _smoothstep(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic smooth-step s(u) = 10u³ − 15u⁴ + 6u⁵ on [0, 1] (0 before, 1 after), s', s''."""
    u = np.clip(u, 0.0, 1.0)
    s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u**2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


@dataclass
class _Channel:
    """base + Σ delta·s((t − t0)/(t1 − t0)) + Σ amp·sin(2π f t + φ), with exact derivatives."""

    base: float
    ramps: list[tuple[float, float, float]] = field(default_factory=list)  # (t0, t1, delta)
    sines: list[tuple[float, float, float]] = field(default_factory=list)  # (amp, f_hz, phase)

    def ramp(self, t0: float, t1: float, delta: float) -> None:
        if not t1 > t0:
            raise SitstandError(f"internal trajectory ramp needs t1 > t0, got {t0} .. {t1}")
        self.ramps.append((float(t0), float(t1), float(delta)))

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        v = np.full(t.shape, self.base)
        dv = np.zeros(t.shape)
        ddv = np.zeros(t.shape)
        for t0, t1, d in self.ramps:
            w = t1 - t0
            lo, hi = np.searchsorted(t, [t0, t1]) if t.ndim == 1 and _sorted(t) else (None, None)
            if lo is not None:
                v[hi:] += d
                sl = slice(lo, hi)
                s, ds, dds = _smoothstep((t[sl] - t0) / w)
                v[sl] += d * s
                dv[sl] += d * ds / w
                ddv[sl] += d * dds / w**2
            else:
                s, ds, dds = _smoothstep((t - t0) / w)
                v += d * s
                dv += d * ds / w
                ddv += d * dds / w**2
        for amp, f, ph in self.sines:
            om = 2.0 * math.pi * f
            v += amp * np.sin(om * t + ph)
            dv += amp * om * np.cos(om * t + ph)
            ddv -= amp * om**2 * np.sin(om * t + ph)
        return v, dv, ddv


def _sorted(t: np.ndarray) -> bool:
    return t.size < 2 or bool(np.all(np.diff(t) >= 0))


def _output_target(out_dir: str | Path, overwrite: bool) -> Path:
    """The absolute folder a synth layout writes: refused in one line when it is a symbolic link,
    exists and is not a folder, or holds files and ``overwrite`` is not set (every layout's staging
    then renames into it)."""
    target = Path(os.path.abspath(out_dir))
    if target.is_symlink():  # renaming the staged folder onto it would fail; writing into it is not ours
        raise SitstandError(f"output folder {out_dir} is a symbolic link (to {os.readlink(target)!r}); synth writes "
                            f"a folder of its own, never through a link: give the real path or a new folder")
    if target.exists():
        if not target.is_dir():
            raise SitstandError(f"output folder {out_dir} exists and is not a folder")
        if any(target.iterdir()) and not overwrite:
            raise SitstandError(f"output folder {out_dir} is not empty (use overwrite)")
    return target
