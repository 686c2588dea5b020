"""The designed motion (docs/synth.md): body lengths, the C² targets (:class:`_Path`), the
designed motion of a recording (:class:`_Motion`), its Gaussian smoothing (:class:`_Smoothed`,
the written motion), the repetitions' ramps anchored to four times (:func:`_build_motion`) and
the seated pose."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from sitstand_cli.constants import GRAVITY_M_S2
from sitstand_cli.errors import SitstandError, check_option
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

from ._common import _DEG, _Channel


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


#: Hip path of the rise: at phase 3 (knee most forward) the hip has risen this fraction of the
#: way from the seat to standing and rises at this speed, m/s.
_RISE = {"lift_dz_m": 0.01, "lift_vz_m_s": 0.25, "knee_dz_m": 0.07, "knee_vz_m_s": 0.45,
         "peak_dz_m": 0.002, "peak_acc_m_s2": 0.6}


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
