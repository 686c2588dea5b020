"""A synthetic sit-to-stand subject whose every hidden quantity is known (``sitstand synth``).

:func:`make_subject` writes a complete subject folder that ``sitstand ingest`` reads like a real
one — ``subject.toml``, one C3D (17 markers at 200 Hz, 13 raw EMG channels at 1000 Hz) and one
force CSV (seat and foot forces at 64 Hz) per recording — plus the ground truth
(``truth.npz`` and a readable ``truth.json``). ``docs/synth.md`` explains every choice.

The motion is designed as a C² function of time — the absolute pelvis and HAT angles are sums
of quintic smooth-steps, and the shank and thigh angles solve two designed targets, the hip
height and the whole-body centre of mass's forward position (quintic Hermite pieces; seated: the
hip on the chair's spring at the height that carries the static seat load, CoM given by the
trunk) — and then smoothed: the final joint angles are a Gaussian sum (σ = 40 ms, −3 dB at
3.3 Hz) over the designed ones, C^∞, with exact derivatives at any time, so the true
accelerations carry nothing a 10 Hz marker chain cannot recover. Designing the CoM path keeps
the ankle torque within what the muscles (one weak dorsiflexor) can give and the CoM over the
feet after seat-off. Each repetition's pieces are anchored to four times that are shifted until
SPEC §4's phase definitions, applied to the noise-free smoothed signals, give the drawn phase
starts. Forces come from the body model (:mod:`sitstand_cli.model.skeleton`): the seat force
is the chair model at the true state, the joint torques are inverse dynamics with that force,
the foot force is the ankle reaction. Plausibility (centre of mass and centre of pressure over
the feet, muscle capacity through an LP and a bounded least-squares fit of the 13 muscles of
:mod:`sitstand_cli.model.muscles`) is measured and returned, never assumed; a shortfall is a
:class:`SitstandError` (nothing written) unless ``allow_implausible`` makes it a warning. Output
is atomic (a staging folder beside ``out_dir``, renamed into place at the end). EMG is band-limited noise modulated by envelopes built from planted
synergies W (13 × N) and their activation coefficients C on each repetition's window.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import optimize, signal

from sitstand_cli.constants import GRAVITY_M_S2, MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning, check_option
from sitstand_cli.landmarks import pelvis_markers_for
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.muscles import MuscleParams
from sitstand_cli.model.segments import SegmentParams, de_leva

__all__ = [
    "SynthResult",
    "make_subject",
    "default_lengths",
    "PAPER_PHASES_S",
    "MARKER_LABELS",
    "EMG_RATE_HZ",
    "MARKER_RATE_HZ",
    "FORCE_RATE_HZ",
    "WINDOW_HALF_S",
    "planted_synergies",
    "paper_chain_gain",
    "measure_events",
    "muscle_capacity",
    "default_duration_s",
    "CAPACITY_STEP",
    "SMOOTH_SIGMA_S",
    "HEIGHT_RANGE_M",
    "REF_HEIGHT_M",
]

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


# ============================================================================================
# body geometry


def default_lengths(height_m: float, sex: str = "male") -> np.ndarray:
    """Segment lengths (shank, thigh, pelvis, HAT), m, for a subject of ``height_m``.

    Shank (lateral malleolus → knee) and thigh (knee → hip joint centre) are de Leva's (1996)
    mean lengths scaled by height / de Leva's mean stature (1.741 m male, 1.735 m female);
    pelvis (hip → L5/S1) is 0.10 m and HAT (L5/S1 → acromion) 0.40 m for 1.74 m, scaled by
    height (shoulder ≈ 0.818 × height above the floor, hip ≈ 0.53 × height: Winter 2009).
    """
    check_option("sex", sex, ("male", "female"))
    if sex == "male":
        base, h0 = (0.4340, 0.4222), 1.741
    else:
        base, h0 = (0.4323, 0.3685), 1.735
    s = height_m / h0
    return np.array([base[0] * s, base[1] * s, 0.100 * height_m / 1.74, 0.400 * height_m / 1.74])


def _com_coefficients(seg: SegmentParams) -> np.ndarray:
    """β (4,), m: the whole-chain CoM is x = Σ β_i cos q_i, z = Σ β_i sin q_i."""
    L, Lg, m = seg.length_m, seg.com_m, seg.mass_kg
    C = np.tril(np.broadcast_to(L, (4, 4)), -1) + np.diag(Lg)
    return (m @ C) / m.sum()


def _two_link_ik(x, z, seg: SegmentParams) -> tuple[np.ndarray, np.ndarray]:
    """Shank and thigh angles (q1, q2), rad, that put the hip at (x, z), knee in front of the
    ankle–hip line."""
    l1, l2 = seg.length_m[0], seg.length_m[1]
    d = np.hypot(x, z)
    ca = (l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d)
    if np.any(np.abs(ca) >= 1.0):
        raise SitstandError("synthetic pose puts the hip out of reach of the legs")
    q1 = np.arctan2(z, x) - np.arccos(ca)
    q2 = np.arctan2(z - l1 * np.sin(q1), x - l1 * np.cos(q1))
    return q1, q2


def _hermite5(T: float, s0, s1) -> np.ndarray:
    """Coefficients c0..c5 (in τ = t − t0) of the quintic on [0, T] that starts with
    (value, velocity, acceleration) ``s0`` and ends with ``s1``."""
    (p0, v0, a0), (p1, v1, a1) = s0, s1
    return np.array([
        p0, v0, a0 / 2.0,
        (20 * (p1 - p0) - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3),
        (30 * (p0 - p1) + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4),
        (12 * (p1 - p0) - 6 * (v1 + v0) * T - (a0 - a1) * T**2) / (2 * T**5),
    ])


@dataclass
class _Path:
    """A C² target made of pieces from breakpoints on: ``seat`` pieces follow the seated
    reference function, the others are quintics (Hermite joins, so value, velocity and
    acceleration are continuous at every breakpoint)."""

    starts: list[float] = field(default_factory=lambda: [-math.inf])
    pieces: list[np.ndarray | None] = field(default_factory=lambda: [None])  # None = seated

    def add(self, t0: float, coef: np.ndarray | None) -> None:
        """A piece from ``t0`` on (replacing the piece that starts at ``t0``, if any)."""
        if t0 == self.starts[-1]:
            self.pieces[-1] = coef
        elif t0 > self.starts[-1]:
            self.starts.append(float(t0))
            self.pieces.append(coef)
        else:
            raise SitstandError(f"internal trajectory pieces out of order at {t0:.3f} s")

    def hermite(self, t0: float, t1: float, s0, s1, then: str = "hold") -> None:
        """Quintic from state ``s0`` at t0 to ``s1`` at t1, followed by a constant (``hold``,
        s1 must be at rest) or by the seated reference (``seat``, s1 must be its state)."""
        if not t1 > t0:
            raise SitstandError(f"internal trajectory piece needs t1 > t0, got {t0} .. {t1}")
        self.add(t0, _hermite5(t1 - t0, s0, s1))
        self.add(t1, np.array([s1[0], 0.0, 0.0, 0.0, 0.0, 0.0]) if then == "hold" else None)

    def __call__(self, t: np.ndarray, seat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v, dv, ddv = (np.array(x, dtype=float, copy=True) for x in seat)
        idx = np.searchsorted(np.array(self.starts), t, side="right") - 1
        for k in np.unique(idx):
            c = self.pieces[k]
            if c is None:
                continue
            m = idx == k
            tau = t[m] - self.starts[k]
            v[m] = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))))
            dv[m] = c[1] + tau * (2 * c[2] + tau * (3 * c[3] + tau * (4 * c[4] + tau * 5 * c[5])))
            ddv[m] = 2 * c[2] + tau * (6 * c[3] + tau * (12 * c[4] + tau * 20 * c[5]))
        return v, dv, ddv


@dataclass
class _Motion:
    """The designed motion of one recording.

    Prescribed (C² everywhere): the absolute pelvis and HAT angles q3, q4 (sums of quintic
    smooth-steps) and two targets for the legs — the hip height Z(t) and the whole-chain
    CoM's forward position X(t). The shank and thigh angles q1, q2 solve
    z_hip(q1, q2) = Z, x_CoM(q1, q2, q3, q4) = X (Newton, 2 × 2); their derivatives follow
    exactly from the differentiated constraints (linear 2 × 2 systems), so θ, θ̇, θ̈ are exact.
    This is the *designed* motion; the written one is :class:`_Smoothed` over it.

    Seated, Z is the height at which the chair's spring carries the static share of the weight
    that leaves the centre of pressure at ``cop_x_m`` (:meth:`z_seat`, for the seated leg pose
    ``kleg``/``xh0``), and X is the CoM of that seated leg pose with the current trunk
    (:meth:`x_seat`): the hip stays on the seat (it moves by well under a millimetre) and the
    seat unloads as the trunk leans. Rising, standing and sitting down, Z and X are quintic
    Hermite pieces (:class:`_Path`) joined to the seated reference with matched value,
    velocity and acceleration. ``w`` (0 seated … 1 standing) only weights the standing EMG tone.
    """

    q3: _Channel
    q4: _Channel
    kleg: _Channel  # β1 cos q1 + β2 cos q2 of the seated leg pose, m
    xh0: _Channel  # seated hip x, m
    w: _Channel  # standing weight (EMG postural tone), 0 … 1
    seg: SegmentParams
    chair: sk.ChairParams
    cop_x_m: float
    zp: _Path = field(default_factory=_Path)
    xp: _Path = field(default_factory=_Path)

    def __post_init__(self) -> None:
        self.beta = _com_coefficients(self.seg)

    def trunk(self, t):
        return self.q3(t), self.q4(t)

    def x_seat(self, t, trunk=None):
        """CoM x of the seated leg pose with the current trunk, with derivatives."""
        (q3, d3, dd3), (q4, d4, dd4) = trunk or self.trunk(t)
        k, dk, ddk = self.kleg(t)
        b = self.beta
        x = k + b[2] * np.cos(q3) + b[3] * np.cos(q4)
        dx = dk - b[2] * np.sin(q3) * d3 - b[3] * np.sin(q4) * d4
        ddx = (ddk - b[2] * (np.cos(q3) * d3**2 + np.sin(q3) * dd3)
               - b[3] * (np.cos(q4) * d4**2 + np.sin(q4) * dd4))
        return x, dx, ddx

    def z_seat(self, t, trunk=None, xs=None):
        """Seated hip height H − F/k_z with F = W (x_cop − x_CoM) / (x_cop − x_hip)."""
        xs = xs or self.x_seat(t, trunk)
        h, dh, ddh = self.xh0(t)
        n, dn, ddn = self.cop_x_m - xs[0], -xs[1], -xs[2]
        d, dd, ddd = self.cop_x_m - h, -dh, -ddh
        r = n / d
        dr = (dn * d - n * dd) / d**2
        ddr = (ddn * d - n * ddd) / d**2 - 2.0 * dd * dr / d
        c = self.seg.total_mass_kg * GRAVITY_M_S2 / self.chair.k_z_n_per_m
        return self.chair.height_m - c * r, -c * dr, -c * ddr

    def targets(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        trunk = self.trunk(t)
        xs = self.x_seat(t, trunk)
        return self.zp(t, self.z_seat(t, trunk, xs)), self.xp(t, xs), trunk

    def seat_state(self, t0: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(z, ż, z̈) and (x, ẋ, ẍ) of the seated references at time t0."""
        t = np.array([t0])
        trunk = self.trunk(t)
        xs = self.x_seat(t, trunk)
        zs = self.z_seat(t, trunk, xs)
        return tuple(float(a[0]) for a in zs), tuple(float(a[0]) for a in xs)

    def state(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ, θ̇, θ̈ (T, 4), rad, rad/s, rad/s², at times t (s)."""
        t = np.atleast_1d(np.asarray(t, float))
        (Z, dZ, ddZ), (X, dX, ddX), ((q3, d3, dd3), (q4, d4, dd4)) = self.targets(t)
        l1, l2 = self.seg.length_m[0], self.seg.length_m[1]
        b = self.beta
        R = X - b[2] * np.cos(q3) - b[3] * np.cos(q4)
        q1 = np.full(t.shape, 80.0 * _DEG)
        q2 = math.pi - np.arcsin(np.clip((Z - l1 * np.sin(q1)) / l2, -0.99, 0.99))
        for _ in range(50):
            s1, c1, s2, c2 = np.sin(q1), np.cos(q1), np.sin(q2), np.cos(q2)
            f1 = l1 * s1 + l2 * s2 - Z
            f2 = b[0] * c1 + b[1] * c2 - R
            if max(np.max(np.abs(f1)), np.max(np.abs(f2))) < 1e-13:
                break
            j11, j12, j21, j22 = l1 * c1, l2 * c2, -b[0] * s1, -b[1] * s2
            det = j11 * j22 - j12 * j21
            dq1 = (j22 * f1 - j12 * f2) / det
            dq2 = (-j21 * f1 + j11 * f2) / det
            scale = np.minimum(1.0, 0.2 / np.maximum(np.abs(dq1) + np.abs(dq2), 1e-300))
            q1, q2 = q1 - scale * dq1, q2 - scale * dq2
        else:
            raise SitstandError("synthetic motion: the leg angles did not converge (internal)")
        if np.any(q2 - q1 < 0.0):
            raise SitstandError("synthetic motion: the designed targets hyperextend the knee (internal)")
        s1, c1, s2, c2 = np.sin(q1), np.cos(q1), np.sin(q2), np.cos(q2)
        j11, j12, j21, j22 = l1 * c1, l2 * c2, -b[0] * s1, -b[1] * s2
        det = j11 * j22 - j12 * j21

        def solve(r1, r2):
            return (j22 * r1 - j12 * r2) / det, (-j21 * r1 + j11 * r2) / det

        s3, c3, s4, c4 = np.sin(q3), np.cos(q3), np.sin(q4), np.cos(q4)
        d1, d2 = solve(dZ, dX + b[2] * s3 * d3 + b[3] * s4 * d4)
        ddR = ddX + b[2] * (c3 * d3**2 + s3 * dd3) + b[3] * (c4 * d4**2 + s4 * dd4)
        dd1, dd2 = solve(ddZ + l1 * s1 * d1**2 + l2 * s2 * d2**2, ddR + b[0] * c1 * d1**2 + b[1] * c2 * d2**2)
        q = np.stack([q1, q2, q3, q4], axis=-1)
        dq = np.stack([d1, d2, d3, d4], axis=-1)
        ddq = np.stack([dd1, dd2, dd3, dd4], axis=-1)
        return sk.joint_angles(q), sk.joint_angles(dq), sk.joint_angles(ddq)


#: Standard deviation σ of the Gaussian that smooths the designed joint angles, s. Its power
#: response exp(−(2πfσ)²) is −3 dB at 0.1325/σ ≈ 3.3 Hz, 0.13 at 6 Hz and 0.02 at 8 Hz, so the
#: true θ̈ keeps ≥ 99 % of its power below 6 Hz (sit-to-stand has essentially nothing above
#: ~5 Hz, and the SPEC chain low-passes markers at 10 Hz).
SMOOTH_SIGMA_S = 0.040
#: Sampling of the designed (unsmoothed) angles that the Gaussian sum runs over, s, and the
#: kernel support in σ (exp(−8²/2) ≈ 1e-14: truncation far below float precision).
_SMOOTH_DT_S = 1e-3
_SMOOTH_SUPPORT = 8.0


class _Smoothed:
    """The final motion: the designed joint angles θ_d (a :class:`_Motion`, C²) sampled every
    ``dt`` = 1 ms and smoothed by a Gaussian of SD σ = :data:`SMOOTH_SIGMA_S`,

        θ(t) = dt Σ_j θ_d(t_j) g_σ(t − t_j),   t_j = j·dt,

    a sum of Gaussian bumps: C^∞ in t, and its derivatives (θ̇, θ̈, the jerk) are the same sums
    with g_σ', g_σ'', g_σ''' — exact at any t, not finite differences. (dt Σ_j g_σ(t − t_j) = 1
    to rounding for σ/dt = 40 — Poisson summation, error 2 exp(−2π²σ²/dt²) — so rest poses
    are kept.) Everything downstream (chair
    force, inverse dynamics, events, markers) is computed from this θ, so it stays consistent.
    The designed samples are computed once per span and extended on demand.
    """

    def __init__(self, raw: _Motion, t_lo: float, t_hi: float, sigma_s: float = SMOOTH_SIGMA_S,
                 dt_s: float = _SMOOTH_DT_S) -> None:
        self.raw, self.seg, self.w = raw, raw.seg, raw.w
        self.sigma, self.dt = float(sigma_s), float(dt_s)
        self.K = int(math.ceil(_SMOOTH_SUPPORT * self.sigma / self.dt))
        self._j0, self._th = 0, np.zeros((0, 4))
        self._cover(t_lo, t_hi)

    def _cover(self, t_lo: float, t_hi: float) -> None:
        j_lo = int(math.floor(t_lo / self.dt)) - self.K - 1
        j_hi = int(math.ceil(t_hi / self.dt)) + self.K + 1
        if self._th.shape[0] and j_lo >= self._j0 and j_hi < self._j0 + self._th.shape[0]:
            return
        if self._th.shape[0]:
            j_lo, j_hi = min(j_lo, self._j0), max(j_hi, self._j0 + self._th.shape[0] - 1)
        self._j0 = j_lo
        self._th = self.raw.state(np.arange(j_lo, j_hi + 1) * self.dt)[0]

    def _kernels(self, x: np.ndarray, order: int) -> list[np.ndarray]:
        """dt·g_σ^(k)(x σ) for k = 0..order at x = (t − t_j)/σ."""
        sig = self.sigma
        g = np.exp(-0.5 * x * x) * (self.dt / (sig * math.sqrt(2.0 * math.pi)))
        ker = [g, -x * g / sig, (x * x - 1.0) * g / sig**2, -(x**3 - 3.0 * x) * g / sig**3]
        return ker[:order + 1]

    def derivatives(self, t, order: int = 2) -> tuple[np.ndarray, ...]:
        """θ and its first ``order`` (≤ 3) time derivatives (T, 4) at times t (s).

        Times on a uniform grid whose step is a whole number of ``dt`` share one set of kernel
        weights: the sums are then one correlation per derivative (the same values to rounding).
        """
        t = np.atleast_1d(np.asarray(t, float))
        if t.size == 0:
            return tuple(np.zeros((0, 4)) for _ in range(order + 1))
        self._cover(float(t.min()), float(t.max()))
        m = np.arange(-self.K, self.K + 2)
        dt = self.dt
        if t.size > 64:
            h = (t[-1] - t[0]) / (t.size - 1)
            n = int(round(h / dt))
            if n >= 1 and abs(h / dt - n) < 1e-9 and np.all(np.abs(np.diff(t) - h) < 1e-9):
                f0 = math.floor(t[0] / dt)
                ker = self._kernels((t[0] / dt - f0 - m) * dt / self.sigma, order)
                a = f0 - self.K - self._j0
                raw = self._th[a:a + (t.size - 1) * n + 2 * self.K + 2]
                out = []
                for w in ker:
                    full = signal.oaconvolve(raw, w[::-1, None], mode="valid", axes=0)
                    out.append(full[::n][:t.size])
                return tuple(out)
        out = [np.empty((t.size, 4)) for _ in range(order + 1)]
        for a in range(0, t.size, 512):
            tt = t[a:a + 512]
            j = np.floor(tt / dt).astype(np.int64)[:, None] + m[None, :]  # (n, 2K+2)
            ker = self._kernels((tt[:, None] - j * dt) / self.sigma, order)
            th = self._th[j - self._j0]  # (n, 2K+2, 4)
            for k in range(order + 1):
                out[k][a:a + 512] = np.einsum("nm,nmc->nc", ker[k], th)
        return tuple(out)

    def state(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ, θ̇, θ̈ (T, 4), rad, rad/s, rad/s², at times t (s)."""
        return self.derivatives(t, 2)


# ============================================================================================
# the repetitions: poses, ramps anchored to events


@dataclass
class _Rep:
    """One sit-to-stand (STS) and the stand-to-sit (STD) that follows it."""

    seat_off_s: float  # planned absolute seat-off time
    drawn: np.ndarray  # (4,) drawn window-relative phase starts
    seated: dict  # seated pose before the STS: xh0, kleg (m), q3, q4 (rad)
    lean: dict  # q3, q4 (rad): the trunk's deepest flexion, just after seat-off
    std_start_s: float  # absolute start of the following stand-to-sit
    next_seated: dict | None  # pose after the stand-to-sit (None: the recording ends standing)
    anchors: np.ndarray = field(default_factory=lambda: np.zeros(4))  # a1..a4 absolute, s


#: Sit-to-stand timing, s relative to the anchors a1..a4 (see _sts_ramps).
_STS_TIMING: dict = {
    "q4_flex": (-0.25, 0.25), "q4_ext": (0.10, 0.05),
    "q3_flex": (-0.20, 0.15), "q3_ext": (0.10, 0.00),
    "lift": (-0.30, 0.05), "knee": 0.0, "rise_end": 0.00, "settle": 0.30, "com": (-0.05, 0.40),
}


def _sts_ramps(rep: _Rep, stand: dict, ch: _Motion) -> None:
    """One sit-to-stand, anchored to a1 (trunk flexion → phase 1), a2 (hip lift → seat-off),
    a3 (the hip's forward-to-upward change → knee most forward, phase 3) and a4 (end of the
    rise → phase 4)."""
    a1, a2, a3, a4 = rep.anchors
    s, ln = rep.seated, rep.lean
    T, R = _STS_TIMING, _RISE
    ch.q4.ramp(a1 + T["q4_flex"][0], a2 + T["q4_flex"][1], ln["q4"] - s["q4"])
    ch.q4.ramp(a2 + T["q4_ext"][0], a4 + T["q4_ext"][1], stand["q4"] - ln["q4"])
    ch.q3.ramp(a1 + T["q3_flex"][0], a2 + T["q3_flex"][1], ln["q3"] - s["q3"])
    ch.q3.ramp(a2 + T["q3_ext"][0], a4 + T["q3_ext"][1], stand["q3"] - ln["q3"])
    tz = a2 + T["lift"][0]
    zs, _ = ch.seat_state(tz)
    H = stand["chair_height_m"]
    k_lift = (H + R["lift_dz_m"], R["lift_vz_m_s"], 0.0)
    k3 = (H + R["knee_dz_m"], R["knee_vz_m_s"], 0.0)
    ch.zp.hermite(tz, a2 + T["lift"][1], zs, k_lift)
    ch.zp.hermite(a2 + T["lift"][1], a3 + T["knee"], k_lift, k3)
    k4 = (stand["z"] + R["peak_dz_m"], 0.0, -R["peak_acc_m_s2"])  # a true maximum: phase 4 is a clean crossing
    ch.zp.hermite(a3 + T["knee"], a4 + T["rise_end"], k3, k4)
    ch.zp.hermite(a4 + T["rise_end"], a4 + T["settle"], k4, (stand["z"], 0.0, 0.0))
    tx = a2 + T["com"][0]
    _, xs = ch.seat_state(tx)
    ch.xp.hermite(tx, a3 + T["com"][1], xs, (stand["x"], 0.0, 0.0))
    ch.w.ramp(a2 - 0.2, a2 + 0.2, 1.0)


#: Stand-to-sit timing, s from its start.
_STD_TIMING = {"lean_end": 1.10, "back0": 1.25, "back1": 2.50, "descent0": 0.10, "touch": 1.30, "seat": 1.70}
#: Duration of the stand-to-sit, s (its last ramp ends here).
_STD_DURATION_S = 2.5


def _std_ramps(rep: _Rep, stand: dict, ch: _Motion) -> None:
    """The stand-to-sit that follows ``rep`` (from rep.std_start_s): the seated reference is
    switched to the next seated pose while standing, the trunk flexes, the hip is lowered onto
    the seat with the CoM over the feet until touch-down, the chair takes the load, the trunk
    returns to the seated posture."""
    b = rep.std_start_s
    n, s = rep.next_seated, rep.seated
    T = _STD_TIMING
    ch.kleg.ramp(b - 0.6, b - 0.3, n["kleg"] - s["kleg"])  # not used while standing
    ch.xh0.ramp(b - 0.6, b - 0.3, n["xh0"] - s["xh0"])
    ch.q4.ramp(b, b + T["lean_end"], stand["std_q4"] - stand["q4"])
    ch.q4.ramp(b + T["back0"], b + T["back1"], n["q4"] - stand["std_q4"])
    ch.q3.ramp(b + 0.05, b + T["lean_end"], stand["std_q3"] - stand["q3"])
    ch.q3.ramp(b + T["back0"], b + T["back1"], n["q3"] - stand["std_q3"])
    tt, ts = b + T["touch"], b + T["seat"]
    zs, xs = ch.seat_state(ts)
    z_t = (stand["chair_height_m"] - 0.004, -0.02, 0.0)
    ch.zp.hermite(b + T["descent0"], tt, (stand["z"], 0.0, 0.0), z_t, then="seat")
    ch.zp.hermite(tt, ts, z_t, zs, then="seat")
    ch.xp.hermite(b + T["descent0"], ts, (stand["x"], 0.0, 0.0), xs, then="seat")
    ch.w.ramp(tt - 0.2, tt + 0.2, -1.0)


def _build_motion(reps: list[_Rep], first_seated: dict, stand: dict, seg: SegmentParams,
                  chair: sk.ChairParams, cop_x_m: float,
                  sway: list[list[tuple[float, float, float]]] | None = None) -> _Motion:
    s = first_seated
    ch = _Motion(q3=_Channel(s["q3"]), q4=_Channel(s["q4"]), kleg=_Channel(s["kleg"]), xh0=_Channel(s["xh0"]),
                 w=_Channel(0.0), seg=seg, chair=chair, cop_x_m=cop_x_m)
    for c, sines in zip((ch.q3, ch.q4), sway or []):
        c.sines.extend(sines)
    for rep in reps:
        _sts_ramps(rep, stand, ch)
        if rep.next_seated is not None:
            _std_ramps(rep, stand, ch)
    return ch


# ============================================================================================
# SPEC §4 events on the noise-free signals


def _signals(motion: _Motion, t: np.ndarray, seg: SegmentParams, chair: sk.ChairParams) -> dict:
    th, dth, _ = motion.state(t)
    v = sk.joint_velocities(th, dth, seg)
    return {
        "shoulder_vx": v[:, 4, 0],
        "shoulder_vz": v[:, 4, 1],
        "knee_x": sk.joint_positions(th, seg)[:, 1, 0],
        "seat_fz": sk.chair_force(th, dth, seg, chair)[:, 1],
    }


def _scalar(motion, seg, chair, key):
    return lambda tt: float(_signals(motion, np.array([tt]), seg, chair)[key][0])


def _refine_crossing(f, t_lo: float, t_hi: float) -> float:
    """Root of f in [t_lo, t_hi] (sign change), to 1e-10 s.

    Solved for the offset from ``t_lo``: the solvers' relative tolerances then act on a
    millisecond, not on the absolute time (1e-12 × 1800 s would be 2 ns)."""
    return t_lo + float(optimize.brentq(lambda u: f(t_lo + u), 0.0, t_hi - t_lo, xtol=1e-12, rtol=1e-12))


def _refine_maximum(f, t_lo: float, t_mid: float, t_hi: float) -> float:
    """Maximum of f in [t_lo, t_hi] (bracketed by t_mid), to 1e-10 s.

    Bounded Brent stops at sqrt(eps)·|x| + xatol, so the offset from ``t_mid`` is searched, not
    the absolute time: at t = 944 s sqrt(eps)·t is 14 µs, and the anchors of a long recording's
    repetitions never converged to 1 µs ("phase times did not converge")."""
    res = optimize.minimize_scalar(lambda u: -f(t_mid + u), bounds=(t_lo - t_mid, t_hi - t_mid),
                                   method="bounded", options={"xatol": 1e-10})
    return float(t_mid + res.x)


def measure_events(motion: _Motion, seg: SegmentParams, chair: sk.ChairParams, t_guess: float,
                   dt: float = 1e-3) -> np.ndarray | None:
    """Absolute times of the phase 1–4 starts of the sit-to-stand whose seat-off is near
    ``t_guess``, by SPEC §4's definitions on the noise-free signals (None when not found)."""
    t = np.arange(t_guess - 2.0, t_guess + 2.0 + dt / 2, dt)
    sig = _signals(motion, t, seg, chair)
    fz = sig["seat_fz"]
    # seat-off: the seat force falls below p2 after having carried load (first, near t_guess)
    near = np.abs(t - t_guess) <= 0.8
    down = np.flatnonzero((fz[:-1] >= P2_N) & (fz[1:] < P2_N) & near[1:])
    if down.size == 0:
        return None
    i = down[np.argmin(np.abs(t[down] - t_guess))]
    ts = _refine_crossing(lambda x: _scalar(motion, seg, chair, "seat_fz")(x) - P2_N, t[i], t[i + 1])
    # phase 1: last rise of the forward shoulder velocity above p1 before seat-off
    vx = sig["shoulder_vx"]
    up = np.flatnonzero((vx[:-1] <= P1_M_S) & (vx[1:] > P1_M_S) & (t[1:] <= ts))
    if up.size == 0:
        return None
    j = up[-1]
    t1 = _refine_crossing(lambda x: _scalar(motion, seg, chair, "shoulder_vx")(x) - P1_M_S, t[j], t[j + 1])
    # phase 3: the knee's forward position is largest after seat-off (within the window)
    win = (t >= ts) & (t <= ts + WINDOW_HALF_S)
    k = np.flatnonzero(win)[np.argmax(sig["knee_x"][win])]
    if k in (np.flatnonzero(win)[0], np.flatnonzero(win)[-1]):
        return None
    t3 = _refine_maximum(_scalar(motion, seg, chair, "knee_x"), t[k - 1], t[k], t[k + 1])
    # phase 4: the vertical shoulder velocity falls to p4 after phase 3
    vz = sig["shoulder_vz"]
    dn = np.flatnonzero((vz[:-1] > P4_M_S) & (vz[1:] <= P4_M_S) & (t[:-1] >= t3))
    if dn.size == 0:
        return None
    m = dn[0]
    t4 = _refine_crossing(lambda x: _scalar(motion, seg, chair, "shoulder_vz")(x) - P4_M_S, t[m], t[m + 1])
    return np.array([t1, ts, t3, t4])


# ============================================================================================
# poses


#: Depth of the seated hip below the seat height, m (where the spring carries the seated load).
_SEATED_DEPTH_M = 0.045


def _seated_pose(xh0: float, q3: float, q4: float, seg: SegmentParams, chair: sk.ChairParams) -> dict:
    """Seated leg pose: hip at x = ``xh0`` (m) and 4.5 cm below the seat height (about where the
    spring carries the seated load); ``kleg`` is its legs' term of the CoM x (β1 cos q1 + β2 cos q2)."""
    z = chair.height_m - _SEATED_DEPTH_M
    q1, q2 = _two_link_ik(np.array(xh0), np.array(z), seg)
    b = _com_coefficients(seg)
    return {"xh0": float(xh0), "z": float(z), "q1": float(q1), "q2": float(q2), "q3": float(q3), "q4": float(q4),
            "kleg": float(b[0] * math.cos(q1) + b[1] * math.cos(q2))}


# ============================================================================================
# plausibility


#: Samples per LP of :func:`muscle_capacity` (their block-diagonal LPs are solved as one).
_LP_BATCH: int = 400


def _batched_min_max_lp(G: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """For each sample t: min s_t subject to G_t m_t = rhs_t, 0 ≤ m_t ≤ s_t, m_t ≤ 1 — as ONE
    sparse LP minimising Σ s_t (block-diagonal and separable, so its optimum is every sample's
    own optimum). Returns (T, 13 + 1) [m_t, s_t], or None when the LP is infeasible (some sample
    cannot produce its torque)."""
    from scipy import sparse

    T, K, n = G.shape
    v = n + 1
    rows = (np.arange(T)[:, None, None] * K + np.arange(K)[None, :, None]).repeat(n, axis=2)
    cols = (np.arange(T)[:, None, None] * v + np.arange(n)[None, None, :]).repeat(K, axis=1)
    A_eq = sparse.csr_matrix((G.ravel(), (rows.ravel(), cols.ravel())), shape=(T * K, T * v))
    block = sparse.hstack([sparse.eye(n), -np.ones((n, 1))])
    A_ub = sparse.kron(sparse.eye(T), block, format="csr")
    c = np.tile(np.r_[np.zeros(n), 1.0], T)
    bounds = np.tile(np.r_[[[0.0, 1.0]] * n, [[0.0, np.inf]]], (T, 1))
    lp = optimize.linprog(c, A_ub=A_ub, b_ub=np.zeros(T * n), A_eq=A_eq, b_eq=rhs.ravel(),
                          bounds=bounds, method="highs")
    return lp.x.reshape(T, v) if lp.status == 0 else None


def muscle_capacity(theta, dtheta, tau, mp, step: int = 1) -> dict:
    """How hard the default muscles must work to produce the joint torques ``tau`` (T, 4).

    Per sample (every ``step``-th): an LP finds the activations m ∈ [0, 1]^13 with A F(m) = τ
    (F = a m + b, :func:`sitstand_cli.model.muscles.force_affine`) whose largest element is
    smallest (``peak`` (T',), the activation the motion needs at least; ``inf`` when
    infeasible), and a bounded least-squares fit (scipy.optimize.lsq_linear, 0 ≤ m ≤ 1) gives
    the residual torque that no activation pattern can remove (``residual_nm`` (T', 4)).
    ``joint_fraction`` (T', 4) is |τ_k| over the joint's isometric+velocity capacity in the
    torque's direction with the other joints free (all agonists fully active, passive forces
    included). ``activation`` (T', 13) is the LP's activation pattern. The bounded fit runs only
    where the LP is infeasible; where it is feasible the residual is that of the LP's activations.
    """
    from sitstand_cli.model.muscles import force_affine

    th, dth, tq = (np.asarray(x, float)[::step] for x in (theta, dtheta, tau))
    a, b = force_affine(th, dth, mp)
    R = mp.moment_arm_m  # (4, 13)
    n = R.shape[1]
    peak = np.empty(th.shape[0])
    act = np.full((th.shape[0], n), np.nan)
    resid = np.empty((th.shape[0], 4))
    frac = np.empty((th.shape[0], 4))
    c = np.zeros(n + 1)
    c[-1] = 1.0
    A_ub = np.hstack([np.eye(n), -np.ones((n, 1))])
    G_all = R[None] * a[:, None, :]  # (T', 4, 13) torque per unit activation
    rhs_all = tq - np.einsum("kj,tj->tk", R, b)
    pending = []
    for a0 in range(0, th.shape[0], _LP_BATCH):  # the samples' LPs are independent: one LP per batch
        idx = np.arange(a0, min(a0 + _LP_BATCH, th.shape[0]))
        x = _batched_min_max_lp(G_all[idx], rhs_all[idx])
        if x is None:
            pending.extend(idx.tolist())  # some sample is infeasible: solve this batch one by one
            continue
        peak[idx], act[idx] = x[:, -1], x[:, :-1]
        resid[idx] = np.einsum("tkj,tj->tk", G_all[idx], x[:, :-1]) - rhs_all[idx]
    for t in pending:
        G, rhs = G_all[t], rhs_all[t]
        lp = optimize.linprog(c, A_ub=A_ub, b_ub=np.zeros(n), A_eq=np.hstack([G, np.zeros((4, 1))]),
                              b_eq=rhs, bounds=[(0.0, 1.0)] * n + [(0.0, None)], method="highs")
        if lp.status == 0:
            peak[t] = lp.x[-1]
            act[t] = lp.x[:-1]
            resid[t] = G @ lp.x[:-1] - rhs  # feasible: the LP's own activations leave (almost) none
        else:  # no activation in [0, 1] produces τ: how much torque is left at best
            peak[t] = np.inf
            fit = optimize.lsq_linear(G, rhs, bounds=(0.0, 1.0), method="bvls")
            resid[t] = G @ fit.x - rhs
    up = np.clip(G_all, 0, None).sum(axis=2)
    down = np.clip(G_all, None, 0).sum(axis=2)
    frac[:] = np.where(rhs_all >= 0, rhs_all / np.maximum(up, 1e-9), rhs_all / np.minimum(down, -1e-9))
    return {"peak": peak, "residual_nm": resid, "joint_fraction": frac, "activation": act}


#: Sampling of the muscle-capacity check: every n-th sample of the 1 kHz windows; the rest of the
#: recording every ``recording``-th EMG sample (10 ms) while moving — the windows and the
#: stand-to-sits with ``margin_s`` either side — and every ``quiet``-th (0.2 s) in the quiet
#: sitting and standing between them, where only the slow sway (≤ 0.6 Hz: a 0.2 s step misses a
#: peak by ≤ 1 − cos(2π·0.6·0.1) = 7 % of the sway's own small share) changes the load. So the
#: check's cost grows with the repetitions, not with the length of the recording.
CAPACITY_STEP = {"window": 2, "recording": 10, "quiet": 200, "margin_s": 0.5}


def _capacity_times(t_emg: np.ndarray, seat_off: np.ndarray, std_start: np.ndarray) -> np.ndarray:
    """The recording times the capacity check samples (see :data:`CAPACITY_STEP`)."""
    sr, sq, margin = CAPACITY_STEP["recording"], CAPACITY_STEP["quiet"], CAPACITY_STEP["margin_s"]
    fine = t_emg[::sr]
    moving = np.zeros(fine.shape, bool)
    for lo, hi in [(s - WINDOW_HALF_S, s + WINDOW_HALF_S) for s in seat_off] + \
                  [(b, b + _STD_DURATION_S) for b in std_start]:
        i0, i1 = np.searchsorted(fine, [lo - margin, hi + margin])
        moving[i0:i1] = True
    coarse = np.zeros(fine.shape, bool)
    coarse[::max(sq // sr, 1)] = True
    return fine[moving | coarse]


def _capacity_figures(dyn, t_emg, win, tw, seat_off, std_start, mp) -> dict:
    """Muscle-capacity figures of one recording (:func:`muscle_capacity`) on every
    ``CAPACITY_STEP['window']``-th sample of each window and every
    ``CAPACITY_STEP['recording']``-th millisecond of the whole recording, with where the largest
    activation is needed."""
    sw = CAPACITY_STEP["window"]
    cw = muscle_capacity(win["theta"][:, ::sw].reshape(-1, 4), win["dtheta"][:, ::sw].reshape(-1, 4),
                         win["tau"][:, ::sw].reshape(-1, 4), mp)
    t_r = _capacity_times(t_emg, seat_off, std_start)
    th, dth, _, _, tau, _ = dyn(t_r)
    cr = muscle_capacity(th, dth, tau, mp)
    pk_w = cw["peak"].reshape(len(seat_off), -1)
    t_w = tw[::sw]
    parts = {}
    k, i = np.unravel_index(np.argmax(pk_w), pk_w.shape)
    parts["window"] = (float(pk_w[k, i]), f"repetition {k + 1}, window time {t_w[i]:.3f} s")
    rel = t_r[:, None] - seat_off[None, :]
    in_win = np.any(np.abs(rel) <= WINDOW_HALF_S, axis=1)
    std = np.zeros(t_r.shape, bool)
    for b in std_start:
        std |= (t_r >= b) & (t_r <= b + _STD_DURATION_S)
    for label, m in (("stand-to-sit", std), ("rest of the recording", ~std & ~in_win)):
        if np.any(m):
            j = np.flatnonzero(m)[np.argmax(cr["peak"][m])]
            parts[label] = (float(cr["peak"][j]), f"t = {t_r[j]:.2f} s")
    label, (peak, where) = max(parts.items(), key=lambda kv: kv[1][0])
    after = np.broadcast_to(t_w >= WINDOW_HALF_S, pk_w.shape)
    res = np.concatenate([cw["residual_nm"], cr["residual_nm"]])
    return {
        "max_activation_needed": peak,
        "max_activation_where": f"{label}: {where}",
        "max_activation_needed_by_part": {k: v[0] for k, v in parts.items()},
        "max_activation_needed_after_seat_off": float(pk_w[after].max()),
        "max_activation_needed_before_seat_off": float(pk_w[~after].max()),
        "infeasible_fraction_of_samples": float(np.mean(~np.isfinite(np.r_[cw["peak"], cr["peak"]]))),
        "max_residual_torque_nm": float(np.abs(res).max()),
        "max_residual_torque_per_joint_nm": [float(x) for x in np.abs(res).max(axis=0)],
        "max_joint_capacity_fraction": [float(x) for x in np.maximum(cw["joint_fraction"].max(axis=0),
                                                                      cr["joint_fraction"].max(axis=0))],
        "capacity_samples": int(res.shape[0]),
    }


#: Starting offsets of the anchors from the drawn event times, s (typical converged values).
_ANCHOR_START_S = np.array([0.04, 0.025, -0.05, 0.0])


def _place_events(rep: _Rep, build, seg: SegmentParams, chair: sk.ChairParams,
                  tol_s: float = 1e-6, max_iter: int = 30) -> np.ndarray:
    """Shift the anchors of ``rep`` until SPEC §4's events on the noise-free motion
    ``build()`` fall on the drawn times (damped Newton, finite-difference Jacobian, steps
    limited to 50 ms). Returns the measured absolute event times."""
    target = rep.seat_off_s - WINDOW_HALF_S + rep.drawn
    rep.anchors = target.copy()

    def events(anchors):
        rep.anchors = anchors
        return measure_events(build(), seg, chair, anchors[1])

    anc = target + _ANCHOR_START_S
    ev = events(anc.copy())
    for _ in range(max_iter):
        if ev is None:
            raise SitstandError("synthetic repetition: SPEC §4 events not found on the designed motion")
        err = target - ev
        if np.max(np.abs(err)) < tol_s:
            break
        J = np.empty((4, 4))
        for k in range(4):
            d = np.zeros(4)
            d[k] = 1e-4
            e = events(anc + d)
            J[:, k] = (e - ev) / 1e-4 if e is not None else np.eye(4)[:, k]
        try:
            step = np.linalg.solve(J, err)
        except np.linalg.LinAlgError:
            step = err
        step *= min(1.0, 0.05 / max(np.max(np.abs(step)), 1e-12))
        for _ in range(8):  # backtrack where an event disappears (e.g. no knee excursion)
            ev_new = events((anc + step).copy())
            if ev_new is not None:
                break
            step *= 0.5
        anc = anc + step
        ev = ev_new
    else:
        raise SitstandError(f"synthetic repetition: phase times did not converge (error {np.max(np.abs(err)):.2g} s)")
    rep.anchors = anc
    return ev


#: Retargeting of a phase 3 the body cannot reach (:func:`_place_reachable`): step, s, and the
#: latest phase 3 tried (window time, s; the clip's upper end).
_RETARGET = {"step_s": 0.01, "p3_max_s": 1.55}  # = _PHASE_CLIP["p3"][1] (defined further down)


def _place_reachable(rep: _Rep, build, seg: SegmentParams, chair: sk.ChairParams) -> tuple[np.ndarray, dict | None]:
    """:func:`_place_events`, and where the body's designed motion cannot reach the drawn phase
    3 (the anchors do not converge or an event disappears; e.g. seed 3's 1.60 m female body
    with the hip at −0.24 m × s needed its knee's most forward point ≥ 0.41 s after seat-off,
    not the clip's 0.40 s), phase 3 is
    moved later in 10 ms steps up to the clip's 1.55 s, phase 4 with it (kept ≥ phase 3 +
    0.40 s). Returns the measured event times and the retarget (None when the draw was
    reached; else the paper draw and the target used, both window time). The reference body
    reaches every draw: its output is that of the plain placement."""
    paper = rep.drawn.copy()
    first_error = None
    while True:
        try:
            ev = _place_events(rep, build, seg, chair)
        except SitstandError as exc:
            first_error = first_error or exc
            t3 = float(rep.drawn[2]) + _RETARGET["step_s"]
            if t3 > _RETARGET["p3_max_s"] + 1e-9:
                raise SitstandError(f"{first_error} (also with phase 3 moved up to {_RETARGET['p3_max_s']:.2f} s "
                                    f"in the window)") from None
            t4 = min(max(float(rep.drawn[3]), t3 + _PHASE_CLIP["p4_after_p3"]), _PHASE_CLIP["p4_max"])
            rep.drawn = np.array([rep.drawn[0], rep.drawn[1], t3, t4])
            continue
        if first_error is None:
            return ev, None
        return ev, {"paper_draw_s": [float(x) for x in paper], "target_s": [float(x) for x in rep.drawn],
                    "reason": str(first_error)}


# ============================================================================================
# planted synergies and EMG


#: Planted synergy weights before normalisation (paper §3.2, §4): rows MUSCLES, columns
#: 1 trunk flexion (RA, IL, TA), 2 seat-off (TA, RF, VAS onset), 3 extension (VAS, GMA, ES,
#: BFL), 4 deceleration / standing balance (SOL, GAS).
_W0 = {
    #        syn1  syn2  syn3  syn4
    "TA":  (0.45, 1.00, 0.10, 0.15),
    "GAS": (0.00, 0.05, 0.15, 0.70),
    "SOL": (0.00, 0.00, 0.20, 1.00),
    "RF":  (0.25, 0.55, 0.35, 0.00),
    "VAS": (0.05, 0.45, 1.00, 0.10),
    "BFL": (0.00, 0.05, 0.55, 0.15),
    "BFS": (0.00, 0.05, 0.30, 0.10),
    "GMA": (0.00, 0.10, 0.80, 0.05),
    "SAR": (0.20, 0.20, 0.10, 0.00),
    "RA":  (1.00, 0.15, 0.00, 0.00),
    "ES":  (0.05, 0.15, 0.75, 0.30),
    "LD":  (0.10, 0.05, 0.20, 0.10),
    "IL":  (0.60, 0.25, 0.05, 0.00),
}


def planted_synergies(n_synergies: int = 4, rng: np.random.Generator | None = None, jitter: float = 0.1) -> np.ndarray:
    """W (13 × n_synergies), non-negative, unit-length columns: the first ``n_synergies`` of the
    paper-like set above, each non-zero weight scaled by (1 + jitter·N(0, 1)) (clipped ≥ 0)."""
    if n_synergies not in range(1, 5):
        raise SitstandError(f"n_synergies must be 1..4 (the planted paper-like set), got {n_synergies!r}")
    W = np.array([_W0[m] for m in MUSCLES])[:, :n_synergies]
    if rng is not None and jitter > 0:
        W = W * np.clip(1.0 + jitter * rng.standard_normal(W.shape), 0.2, None)
    return W / np.linalg.norm(W, axis=0)


def _trapezoid(t: np.ndarray, onset: float, p0: float, p1: float, offset: float, height: float) -> np.ndarray:
    """Smooth trapezoid: 0 before onset, smooth-step up to ``height`` at p0, plateau to p1,
    smooth-step down to 0 at offset."""
    up = _smoothstep((t - onset) / max(p0 - onset, 1e-6))[0]
    down = _smoothstep((t - p1) / max(offset - p1, 1e-6))[0]
    return height * (up - down)


def _synergy_coefficients(tw: np.ndarray, phases: np.ndarray, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """C (n × len(tw)) on the window grid ``tw`` (s from the window start) for window-relative
    phase starts ``phases`` (4,), and the trapezoid parameters (n × 5: onset, plateau start,
    plateau end, offset, height) — each tied to the repetition's phases."""
    p1, p2, p3, p4 = phases
    j = lambda sd: float(rng.normal(0.0, sd))  # noqa: E731
    rows = [
        (p1 - 0.20 + j(0.02), p1 + 0.05, p1 + 0.35 + j(0.03), p2 - 0.05, 0.40),  # trunk flexion
        (p2 - 0.35 + j(0.02), p2 - 0.10, p2 + 0.08 + j(0.02), p3 - 0.05, 0.45),  # seat-off
        (p2 - 0.05 + j(0.02), p2 + 0.15, p3 + 0.12 + j(0.02), p4 + 0.05, 0.45),  # extension
        (p3 + 0.02 + j(0.02), p4 - 0.05, p4 + 0.10, min(p4 + 0.25, 2.0 * WINDOW_HALF_S - 0.01), 0.35),  # balance
    ][:n]
    pars = []
    for on, a, b, off, hgt in rows:
        on = max(on, 0.0)
        a, b = max(a, on + 0.03), max(b, a + 0.02)
        off = min(max(off, b + 0.05), 2.0 * WINDOW_HALF_S)
        pars.append((on, a, b, off, hgt * (1.0 + 0.15 * rng.standard_normal())))
    pars = np.array(pars)
    C = np.stack([_trapezoid(tw, *p) for p in pars])
    return np.clip(C, 0.0, None), pars


def _bandlimited_noise(rng: np.random.Generator, n: int, fs: float, lo_hz: float, hi_hz: float, channels: int) -> np.ndarray:
    """Unit-variance Gaussian noise band-limited to [lo, hi] Hz (4th-order Butterworth, zero
    phase), (channels, n)."""
    sos = signal.butter(4, [lo_hz, hi_hz], btype="bandpass", fs=fs, output="sos")
    x = signal.sosfiltfilt(sos, rng.standard_normal((channels, n + 2000)), axis=1)[:, 1000:-1000]
    return x / x.std(axis=1, keepdims=True)


def paper_chain_gain(fs: float = EMG_RATE_HZ, carrier_hz: tuple[float, float] = (20.0, 450.0)) -> float:
    """Standard deviation of the SPEC §2 band-pass (2nd-order Butterworth 10–200 Hz, zero
    phase) output for a unit-variance carrier band-limited to ``carrier_hz`` — computed from the
    filters' frequency responses (so mean |filtered| = gain·√(2/π) per unit carrier SD)."""
    f = np.linspace(0.0, fs / 2, 200001)
    sos_c = signal.butter(4, list(carrier_hz), btype="bandpass", fs=fs, output="sos")
    hp = signal.butter(2, 10.0, btype="highpass", fs=fs, output="sos")
    lp = signal.butter(2, 200.0, btype="lowpass", fs=fs, output="sos")
    hc = np.abs(signal.sosfreqz(sos_c, worN=f, fs=fs)[1]) ** 4  # zero phase: |H|² in amplitude
    hs = (np.abs(signal.sosfreqz(hp, worN=f, fs=fs)[1]) * np.abs(signal.sosfreqz(lp, worN=f, fs=fs)[1])) ** 4
    return float(np.sqrt(np.trapezoid(hc * hs, f) / np.trapezoid(hc, f)))


# ============================================================================================
# markers


def _rot2(u: np.ndarray, ang: float) -> np.ndarray:
    c, s = math.cos(ang), math.sin(ang)
    return np.stack([c * u[..., 0] - s * u[..., 1], s * u[..., 0] + c * u[..., 1]], axis=-1)


#: Half distances between left and right markers (lateral offsets ±y), m.
_LATERAL_M = {"ASI": 0.12, "TRO": 0.17, "KNE": 0.14, "ANK": 0.13, "HEE": 0.11, "TOE": 0.12, "SHO": 0.19}
#: Pelvis depth (ASIS mid-point to SACR), m, and the forward axis tilt below the perpendicular
#: of the hip→L5/S1 segment (anterior pelvic tilt), rad.
PELVIS_DEPTH_M = 0.16
PELVIS_TILT_RAD = 10.0 * _DEG


def _sagittal_markers(theta: np.ndarray, seg: SegmentParams, foot: dict) -> dict[str, np.ndarray]:
    """Sagittal (x, z) positions (T, 2) of every marker, ankle joint at the origin."""
    jp = sk.joint_positions(theta, seg)
    q = sk.absolute_angles(theta)
    T = theta.shape[0]
    e3 = np.stack([np.cos(q[:, 2]), np.sin(q[:, 2])], axis=-1)
    e4 = np.stack([np.cos(q[:, 3]), np.sin(q[:, 3])], axis=-1)
    u = _rot2(e3, -math.pi / 2 - PELVIS_TILT_RAD)  # pelvis forward axis (SACR → ASIS)
    asis, sacr = pelvis_markers_for(jp[:, 3], u, PELVIS_DEPTH_M)
    n4 = _rot2(e4, -math.pi / 2)  # forward normal of the HAT
    ones = np.ones((T, 1))
    floor = -foot["ankle_height_m"]
    return {
        "ASI": asis, "SACR": sacr, "TRO": jp[:, 2], "KNE": jp[:, 1], "ANK": jp[:, 0],
        "HEE": ones * np.array([foot["heel_x_m"], floor + 0.035]),
        "TOE": ones * np.array([foot["toe_x_m"] - 0.03, floor + 0.025]),
        "SHO": jp[:, 4],
        "C7": jp[:, 4] + 0.05 * e4 - 0.07 * n4,
        "CLAV": jp[:, 4] - 0.04 * e4 + 0.07 * n4,
    }


def _lab_markers(sag: dict[str, np.ndarray], origin_m, facing_rad: float, ankle_height_m: float) -> np.ndarray:
    """(3, 17, T) lab positions in m: sagittal x → lab direction ``facing``, left = +y of the
    subject, z up; the ankle joint at ``origin_m`` (x, y) and ``ankle_height_m`` above the floor."""
    T = next(iter(sag.values())).shape[0]
    out = np.empty((3, len(MARKER_LABELS), T))
    c, s = math.cos(facing_rad), math.sin(facing_rad)
    for i, label in enumerate(MARKER_LABELS):
        key = label if label in ("SACR", "C7", "CLAV") else label[1:]
        side = 0.0 if key in ("SACR", "C7", "CLAV") else (1.0 if label[0] == "L" else -1.0)
        p = sag[key]
        y = side * _LATERAL_M.get(key, 0.0)
        out[0, i] = origin_m[0] + c * p[:, 0] - s * y
        out[1, i] = origin_m[1] + s * p[:, 0] + c * y
        out[2, i] = ankle_height_m + p[:, 1]
    return out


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


#: The reference body the defaults below were designed and measured on (the sample subject:
#: 72 kg, 1.74 m, male). For another body, the lengths of the setting scale by height / this
#: (geometric similarity): the chair height (when no chair is given), the foot (heel and toe x,
#: when not given) and the seated hip x with its SD. docs/synth.md.
REF_HEIGHT_M = 1.74
#: The reference body's foot: heel and toe x from the ankle, m.
_REF_FOOT_X_M = (-0.06, 0.19)
#: Default mean poses and their per-repetition SDs: seated hip x (m, from the ankle, for the
#: reference body), seated pelvis / HAT angles (deg), the lean at seat-off (deg).
_POSES = {
    "seated_xh0": (-0.24, 0.004), "seated_q3": (88.0, 2.0), "seated_q4": (84.0, 1.5),
    "lean_q3": (48.0, 1.5), "lean_q4": (36.0, 1.5),
}
#: Standing pose θ1 (deg), knee flexion θ2 (deg), absolute pelvis / HAT angles (deg).
_STAND_DEG = {"q1": 84.0, "theta2": 10.0, "q3": 88.0, "q4": 86.0}
#: Hip path of the rise: at phase 3 (knee most forward) the hip has risen this fraction of the
#: way from the seat to standing and rises at this speed, m/s.
_RISE = {"lift_dz_m": 0.01, "lift_vz_m_s": 0.25, "knee_dz_m": 0.07, "knee_vz_m_s": 0.45,
         "peak_dz_m": 0.002, "peak_acc_m_s2": 0.6}
#: Trunk lean of the stand-to-sit (absolute pelvis / HAT angles, deg).
_STD_DEG = {"q4": 45.0, "q3": 55.0}
#: Seated centre of pressure under the feet that sets the seat load (m from the ankle): the chair
#: carries W (x_cop − x_CoM)/(x_cop − x_hip). 3 cm: the feet carry enough of the weight for the
#: knee-extension moment that the passive vasti need (seated knee flexors ~0.85 active instead
#: of ~0.98 at 10 cm) while the ankle keeps a small plantarflexion moment.
_SEATED_COP_X_M = 0.03
#: Clipping of the drawn phase starts (window time, s), see _draw_phases.
_PHASE_CLIP = {"p1": (0.15, 0.45), "p3": (1.40, 1.55), "p4_after_p3": 0.40, "p4_max": 1.95}
#: Margins around each repetition in the schedule, s: first seat-off, after the seat-off to
#: the stand-to-sit, the stand-to-sit, quiet sitting after it before the next window.
_SCHEDULE = {"first_seat_off_s": 3.0, "stand_min_s": 1.0, "sit_min_s": 0.6, "tail_s": 0.5}


def _body_chair(height_m: float) -> sk.ChairParams:
    """The chair for a body of ``height_m`` when the caller gave none: SPEC §6's, its seat height
    scaled by height / :data:`REF_HEIGHT_M` (a lab sets the seat to the subject's leg length; the
    sample body keeps SPEC's 0.555 m exactly)."""
    ref = sk.ChairParams()
    return sk.ChairParams(height_m=ref.height_m * (float(height_m) / REF_HEIGHT_M), k_z_n_per_m=ref.k_z_n_per_m,
                          c_x_ns_per_m=ref.c_x_ns_per_m, c_z_ns_per_m=ref.c_z_ns_per_m)


def _lean_com_x(xh0: float, seg: SegmentParams, chair: sk.ChairParams) -> float:
    """CoM x (m) of the seated leg pose with hip x ``xh0`` and the trunk at the mean lean of
    seat-off (:data:`_POSES`): where the CoM leaves the seat."""
    q3, q4 = _POSES["lean_q3"][0] * _DEG, _POSES["lean_q4"][0] * _DEG
    b = _com_coefficients(seg)
    return _seated_pose(xh0, q3, q4, seg, chair)["kleg"] + b[2] * math.cos(q3) + b[3] * math.cos(q4)


def _seated_hip_x(seg: SegmentParams, chair: sk.ChairParams, scale: float) -> float:
    """Mean seated hip x (m from the ankle) of this body on ``chair``: the one that puts the CoM
    at the seat-off lean (:func:`_lean_com_x`) where the reference body's is (−0.029 m at hip x
    −0.24 m), times ``scale`` (height / :data:`REF_HEIGHT_M`), rounded to 0.1 mm (the reference
    body gets −0.24 m exactly). So the CoM leaves the seat as far over the (scaled) feet for the
    body's own segment proportions: de Leva's female legs (thigh 0.85 of the shank, the male's
    0.97) and trunk put it 1.2–1.4 cm further back at the same scaled hip x (docs/synth.md)."""
    ref_seg = de_leva(72.0, default_lengths(REF_HEIGHT_M, "male"), "male")
    x0 = _POSES["seated_xh0"][0]
    target = _lean_com_x(x0, ref_seg, sk.ChairParams()) * scale
    f = lambda x: _lean_com_x(x, seg, chair) - target  # noqa: E731
    lo, hi = x0 * scale - 0.1, x0 * scale + 0.1
    if not f(lo) < 0.0 < f(hi):
        raise SitstandError("synthetic pose: no seated hip position puts this body's CoM over the feet at seat-off")
    return float(round(optimize.brentq(f, lo, hi, xtol=1e-12), 4))


def _draw_phases(rng: np.random.Generator) -> np.ndarray:
    """Window-relative phase starts drawn from the paper (PAPER_PHASES_S), clipped to what the
    designed motion can do within the default muscles (docs/synth.md): phase 1 to
    [0.15, 0.45] s, phase 3 to [1.40, 1.55] s (the knee's forward excursion after seat-off
    needs ≥ 0.4 s), phase 4 to [t3 + 0.40, 1.95] s (the extension after the knee's most
    forward point needs ≥ 0.4 s; the paper's 0.28 s mean would need several times the knee
    and ankle capacity). A body that cannot reach the drawn phase 3 gets it later
    (:func:`_place_reachable`)."""
    (m1, s1), _, (m3, s3), (m4, s4) = PAPER_PHASES_S
    t1 = float(np.clip(rng.normal(m1, s1), *_PHASE_CLIP["p1"]))
    t3 = float(np.clip(rng.normal(m3, s3), *_PHASE_CLIP["p3"]))
    t4 = float(np.clip(rng.normal(m4, s4), t3 + _PHASE_CLIP["p4_after_p3"], _PHASE_CLIP["p4_max"]))
    return np.array([t1, 1.0, t3, t4])


def _min_duration_s(n: int) -> float:
    """Shortest recording that holds ``n`` repetitions with the schedule margins, s."""
    S = _SCHEDULE
    per_rep_min = WINDOW_HALF_S + 0.2 + S["stand_min_s"] + _STD_DURATION_S + S["sit_min_s"] + WINDOW_HALF_S
    last = WINDOW_HALF_S + 0.2 + S["stand_min_s"] + _STD_DURATION_S + S["tail_s"]
    return S["first_seat_off_s"] + (n - 1) * per_rep_min + last


def default_duration_s(repetitions: int) -> float:
    """The recording length :func:`make_subject` uses when ``duration_s`` is None: the shortest
    schedule plus 0.6 s, rounded up to 0.5 s (34 s for 5 repetitions)."""
    return math.ceil((_min_duration_s(repetitions) + 0.6) * 2.0) / 2.0


def _schedule(rng, n: int, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Planned seat-off times and stand-to-sit starts (absolute, s)."""
    S = _SCHEDULE
    per_rep_min = WINDOW_HALF_S + 0.2 + S["stand_min_s"] + _STD_DURATION_S + S["sit_min_s"] + WINDOW_HALF_S
    need = _min_duration_s(n)
    if duration_s < need:
        raise SitstandError(f"duration_s = {duration_s:g} s is too short for {n} repetitions: needs at least {need:.1f} s")
    slack = duration_s - need
    period = per_rep_min + slack / max(n, 1)
    seat_off = S["first_seat_off_s"] + slack / (2 * max(n, 1)) + period * np.arange(n)
    jitter = rng.uniform(-0.25, 0.25, n) * min(1.0, slack / max(n, 1))
    seat_off = seat_off + jitter
    stand = np.minimum(
        S["stand_min_s"] + 0.5 * (period - per_rep_min),
        np.r_[seat_off[1:] - WINDOW_HALF_S - S["sit_min_s"] - _STD_DURATION_S, duration_s - S["tail_s"] - _STD_DURATION_S]
        - seat_off - WINDOW_HALF_S - 0.2,
    )
    std_start = seat_off + WINDOW_HALF_S + 0.2 + np.maximum(stand, S["stand_min_s"])
    return seat_off, std_start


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


def _subject_toml(sid, body_mass_kg, height_m, sex, chair_h, recs, mvc) -> str:
    lines = ["# Synthetic subject written by sitstand synth (sitstand_cli/synth.py); see docs/synth.md.",
             "format = 1", "", "[subject]"]
    for k, v in (("id", sid), ("body_mass_kg", float(body_mass_kg)), ("height_m", float(height_m)),
                 ("sex", sex), ("chair_height_m", float(chair_h))):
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
    if opts["duration_s"] is None:
        opts["duration_s"] = default_duration_s(int(repetitions))
    mp, muscle_info = _resolve_muscles(muscles)
    if not check_muscles:
        mp = None
    muscle_info["checked"] = bool(check_muscles)
    out = Path(out_dir)
    target = Path(os.path.abspath(out))
    if target.exists() or target.is_symlink():
        if not target.is_dir():
            raise SitstandError(f"output folder {out} exists and is not a folder")
        if any(target.iterdir()) and not overwrite:
            raise SitstandError(f"output folder {out} is not empty (use overwrite)")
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
        res = _write_subject(staging, mp, muscle_info, **opts)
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


#: Accepted body height, m (the segment model and the designed motion are meant for adults).
HEIGHT_RANGE_M = (1.2, 2.2)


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


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) \
        and math.isfinite(float(v))


def _validate_options(o: dict) -> None:
    """Every option of :func:`make_subject`, checked before anything is created; one
    :class:`SitstandError` line naming the first bad option."""
    def need_int(name, lo, hi=None):
        v = o[name]
        if not _is_int(v) or v < lo or (hi is not None and v > hi):
            what = f"≥ {lo}" if hi is None else f"in {lo}..{hi}"
            raise SitstandError(f"{name} must be an integer {what}, got {v!r}")

    def need_real(name, what, ok):
        v = o[name]
        if not _is_real(v) or not ok(float(v)):
            raise SitstandError(f"{name} must be {what}, got {v!r}")

    need_int("seed", 0)
    need_int("recordings", 1)
    need_int("repetitions", 1)
    need_int("n_synergies", 1, 4)
    if not isinstance(o["subject_id"], str) or not o["subject_id"].strip():
        raise SitstandError(f"subject_id must be a non-empty string, got {o['subject_id']!r}")
    check_option("sex", o["sex"], ("male", "female"))
    if o["duration_s"] is not None:
        need_real("duration_s", "a number > 0 (s)", lambda v: v > 0)
        need = _min_duration_s(int(o["repetitions"]))
        if o["duration_s"] < need:
            raise SitstandError(f"duration_s = {o['duration_s']:g} s is too short for {o['repetitions']} "
                                f"repetitions: needs at least {need:.1f} s")
    need_real("body_mass_kg", "a number > 0 (kg)", lambda v: v > 0)
    lo, hi = HEIGHT_RANGE_M
    need_real("height_m", f"a number in {lo:g}..{hi:g} (m)", lambda v: lo <= v <= hi)
    for name in ("marker_noise_m", "force_noise_n", "emg_noise_v"):
        need_real(name, "a number ≥ 0", lambda v: v >= 0)
    for name in ("facing_deg", "ankle_height_m", "heel_x_m", "toe_x_m"):
        if o[name] is not None or name in ("facing_deg", "ankle_height_m"):
            need_real(name, "a finite number", lambda v: True)
    # the foot the caller did not give scales with the body (height valid by now): docs/synth.md
    ref_heel, ref_toe = _REF_FOOT_X_M
    scale = float(o["height_m"]) / REF_HEIGHT_M
    if o["heel_x_m"] is None:
        o["heel_x_m"] = ref_heel * scale
    if o["toe_x_m"] is None:
        o["toe_x_m"] = ref_toe * scale
    if not o["heel_x_m"] < o["toe_x_m"]:
        raise SitstandError(f"heel_x_m must be < toe_x_m, got {o['heel_x_m']!r} and {o['toe_x_m']!r}")
    lab = o["lab_origin_m"]
    if not (isinstance(lab, (tuple, list)) and len(lab) == 2 and all(_is_real(v) for v in lab)):
        raise SitstandError(f"lab_origin_m must be two finite numbers (x, y in m), got {lab!r}")
    if o["chair"] is not None and not isinstance(o["chair"], sk.ChairParams):
        raise SitstandError(f"chair must be a ChairParams or None, got {type(o['chair']).__name__}")


def _resolve_muscles(muscles) -> tuple[MuscleParams, dict]:
    """The muscle parameters for the capacity check and what truth.json records of them: the
    file, its sha256 (None when the numbers are not the file's) and a sha256 of the numbers."""
    from sitstand_cli.model.muscles import load_muscle_params

    if isinstance(muscles, MuscleParams):
        mp = muscles
    elif muscles is None or isinstance(muscles, (str, os.PathLike)):
        mp = load_muscle_params(muscles)
    else:
        raise SitstandError(f"muscles must be a muscle parameter file or MuscleParams, got {type(muscles).__name__}")
    numbers = json.dumps({"names": list(mp.names), "fmax_n": mp.fmax_n.tolist(), "length_m": mp.length_m.tolist(),
                          "moment_arm_m": mp.moment_arm_m.tolist()}, sort_keys=True)
    src = Path(mp.source)
    sha = None
    if src.is_file():
        same = not isinstance(muscles, MuscleParams)
        if not same:
            try:
                f = load_muscle_params(src)
                same = all(np.array_equal(getattr(f, a), getattr(mp, a)) for a in ("fmax_n", "length_m", "moment_arm_m"))
            except SitstandError:
                same = False
        if same:
            sha = hashlib.sha256(src.read_bytes()).hexdigest()
    info = {"file": mp.source, "sha256": sha,
            "params_sha256": hashlib.sha256(numbers.encode("utf-8")).hexdigest()}
    return mp, info


def _write_subject(out: Path, mp: MuscleParams | None, muscle_info: dict, *, seed, subject_id, recordings,
                   repetitions, duration_s, body_mass_kg, height_m, sex, chair, n_synergies, marker_noise_m,
                   force_noise_n, emg_noise_v, marker_gaps, facing_deg, lab_origin_m, ankle_height_m, heel_x_m,
                   toe_x_m, check_muscles, allow_implausible) -> SynthResult:
    """The body of :func:`make_subject`: everything written into ``out`` (the staging folder);
    options already validated, ``mp`` None = no plausibility check."""
    from sitstand_cli import __version__

    chair = chair or _body_chair(height_m)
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
            lean = {"q3": rng.normal(*_POSES["lean_q3"]) * D, "q4": rng.normal(*_POSES["lean_q4"]) * D}
            reps.append(_Rep(seat_off_s=float(seat_off_plan[k]), drawn=_draw_phases(rng), seated=seated[k],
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
                msg = f"{name}: the designed motion " + "; ".join(bad) + f" (muscles {muscle_info['file']})"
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
                              [(n, c.name, f.name) for n, c, f in rec_files], mvc)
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
