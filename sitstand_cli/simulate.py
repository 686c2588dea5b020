"""Forward simulation of standing up (SPEC §9, paper §2.3 eqs 14–16): the numerical core.

State θ, θ̇ (joint angles, SPEC §3). Each step of fourth-order Runge–Kutta integrates

    I(θ) θ̈ + h(θ, θ̇) + g(θ) = T_MUS + T_POS + T_VIS + T_FF + Φ_chair(θ, θ̇)

* T_MUS = A F(m, l̃(θ), ṽ(θ̇)), m = clip(scale · activation, 0, 1) with the activation given on
  the simulation grid, clipped at the grid points and interpolated **linearly** to the RK4 half
  steps (the midpoint is the mean of the two neighbouring samples).
* T_POS: the delayed PID of SPEC §9 on Δq = q_target − q, Δq̇ = q̇_target − q̇ (absolute segment
  angles), from a ring buffer of past errors on the step grid, delayed by λ = D steps (D an
  integer), zero for t < λ, **evaluated once per step** (at the grid point) and held over the
  four RK4 stages. The integral is the trapezoid rule over the delayed error, from the
  simulation start (default) or over a window T_I; d is the increment over one step.
* T_VIS = −B θ̇ (passive viscosity, no delay, evaluated at every stage).
* T_FF: an optional feed-forward joint torque (e.g. :func:`inverse_dynamics_feedforward`),
  interpolated like the activation.
* Φ_chair = J_hipᵀ F_chair, SPEC §6 (never pulling down), evaluated at every stage.

Simulations are batched: S simulations share the time grid and the body; initial states,
targets, activations, feed-forward torques, gains, viscosities, chair heights, delays and the
activation / gain scales may differ per simulation. The fast engine is a compiled (numba) RK4
loop (``sitstand_cli._simkernel``); the reference engine ``engine="numpy"`` is the same algorithm
batched over S with the vectorised, tested model functions of :mod:`sitstand_cli.model`.

A simulation whose state becomes non-finite or whose speed exceeds ``max_speed_rad_s`` stops at
that grid point: its samples from there on are NaN and ``valid`` False, ``diverged`` records
when and at which joint, a :class:`SitstandWarning` says so, and :meth:`SimulationResult.sim`
returns it truncated (no NaN). Details, presets and speed numbers: ``docs/simulate.md``.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sitstand_cli.constants import GRAVITY_M_S2, JOINTS, MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning, check_option
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams, table1

try:  # the compiled kernel is optional: without numba the reference engine runs (slowly)
    from sitstand_cli import _simkernel
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _simkernel = None

__all__ = [
    "GAIN_ROWS",
    "TABLE1_GAINS",
    "ControllerPreset",
    "PRESETS",
    "DEFAULT_PRESET",
    "DEFAULT_MAX_SPEED_RAD_S",
    "SimulationResult",
    "simulate",
    "inverse_dynamics_feedforward",
    "TrackingErrors",
    "tracking_errors",
    "StoodUp",
    "stood_up",
    "TorqueShares",
    "torque_shares",
    "SWEEP_NAMES",
    "parse_sweep",
    "sweep_grid",
    "sweep_arguments",
    "synergy_scales",
    "numba_available",
]

#: Rows of a gain table (6, 4); columns are the joints ankle, knee, hip, lumbar.
GAIN_ROWS: tuple[str, ...] = ("Kp_q", "Ki_q", "Kd_q", "Kp_dq", "Ki_dq", "Kd_dq")

#: The paper's Table 1 posture gains (SPEC §6), rows :data:`GAIN_ROWS`.
TABLE1_GAINS = np.array([
    [250.0, 350.0, 80.0, 400.0],      # Kp^q   N·m/rad
    [0.15, 0.15, 0.0, 0.0],           # Ki^q   N·m/(rad·s)
    [3500.0, 3500.0, 1000.0, 1000.0],  # Kd^q   N·m/rad per step increment
    [30.0, 40.0, 40.0, 40.0],         # Kp^q̇   N·m·s/rad
    [0.0, 0.0, 0.0, 0.0],             # Ki^q̇   N·m/rad
    [1500.0, 1000.0, 2500.0, 2500.0],  # Kd^q̇   N·m·s/rad per step increment
])
TABLE1_GAINS.setflags(write=False)

#: Default bound on |θ̇_k| beyond which a simulation counts as diverged, rad/s.
DEFAULT_MAX_SPEED_RAD_S = 100.0


@dataclass(frozen=True)
class ControllerPreset:
    """Posture-controller gains (6, 4) and joint viscosity B (4,) N·m·s/rad."""

    name: str
    gains: np.ndarray
    viscosity: np.ndarray
    description: str


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


_STABLE_GAINS = np.array(TABLE1_GAINS)
_STABLE_GAINS[5] = 0.0

#: Named controller configurations (SPEC §9 "Stability").
PRESETS: dict[str, ControllerPreset] = {
    "stable": ControllerPreset(
        "stable", _frozen(_STABLE_GAINS), _frozen([10.0] * 4),
        "Table 1 gains with Kd^q̇ = 0, joint viscosity B = 10 N·m·s/rad (SPEC §9 default)",
    ),
    "paper": ControllerPreset(
        "paper", _frozen(TABLE1_GAINS), _frozen([0.0] * 4),
        "the paper taken literally: Table 1 gains including Kd^q̇, no viscosity (B = 0)",
    ),
}
DEFAULT_PRESET = "stable"

_DEFAULT_MUSCLES = "default"
_MUSCLE_CACHE: dict[str, mu.MuscleParams] = {}


def numba_available() -> bool:
    """True when the compiled kernel can be used (numba importable)."""
    return _simkernel is not None


# --------------------------------------------------------------------------------------------
# result


@dataclass(frozen=True)
class SimulationResult:
    """Outputs of :func:`simulate` for S simulations on T grid points.

    Arrays are (S, T, …), time first after the simulation axis. Samples at and after a
    divergence are NaN and ``valid`` is False there; use :meth:`sim` for a truncated copy.

    time_s : (T,) s.  theta, dtheta : (S, T, 4) joint angles rad, rad/s.
    chair_force_n : (S, T, 2) chair force on the hip (Fx, Fz), N.
    hip_xz_m, shoulder_xz_m : (S, T, 2) paths of the hip and shoulder, m.
    t_mus, t_pos, t_vis, t_chair, t_ff : (S, T, 4) joint torques, N·m — muscles, posture
        controller (as applied to the joints; held over each step), viscosity, chair (J_hipᵀ F),
        feed-forward input. The equation of motion is I θ̈ + h + g = their sum.
    valid : (S, T) bool.  diverged : (S,) bool.  diverged_time_s : (S,) s (NaN if not).
    diverged_joint : (S,) joint index 0..3 (−1 if not).  diverged_reason : (S,) text ("" if not).
    config : the settings used (JSON-friendly).  warnings : messages also issued as warnings.
    seg : the segment parameters.
    """

    time_s: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    chair_force_n: np.ndarray
    hip_xz_m: np.ndarray
    shoulder_xz_m: np.ndarray
    t_mus: np.ndarray
    t_pos: np.ndarray
    t_vis: np.ndarray
    t_chair: np.ndarray
    t_ff: np.ndarray
    valid: np.ndarray
    diverged: np.ndarray
    diverged_time_s: np.ndarray
    diverged_joint: np.ndarray
    diverged_reason: tuple[str, ...]
    config: dict[str, Any]
    seg: SegmentParams
    warnings: tuple[str, ...] = field(default=())

    _PER_SAMPLE = ("theta", "dtheta", "chair_force_n", "hip_xz_m", "shoulder_xz_m",
                   "t_mus", "t_pos", "t_vis", "t_chair", "t_ff", "valid")

    @property
    def n_sims(self) -> int:
        return self.theta.shape[0]

    @property
    def n_samples(self) -> int:
        return self.theta.shape[1]

    @property
    def q(self) -> np.ndarray:
        """Absolute segment angles q = cumsum(θ), rad, (S, T, 4)."""
        return np.cumsum(self.theta, axis=-1)

    @property
    def n_valid(self) -> np.ndarray:
        """Number of valid samples per simulation, (S,)."""
        return self.valid.sum(axis=1)

    def sim(self, i: int, truncate: bool = True) -> "SimulationResult":
        """Simulation ``i`` alone (S = 1); ``truncate`` drops its samples after a divergence."""
        if not -self.n_sims <= i < self.n_sims:
            raise SitstandError(f"simulation index {i} out of range (the batch has {self.n_sims})")
        i = i % self.n_sims
        n = int(self.n_valid[i]) if truncate else self.n_samples
        kw = {name: getattr(self, name)[i:i + 1, :n] for name in self._PER_SAMPLE}
        cfg = dict(self.config)
        cfg["per_sim"] = {k: [v[i]] for k, v in self.config.get("per_sim", {}).items()}
        return replace(
            self, time_s=self.time_s[:n], config=cfg,
            diverged=self.diverged[i:i + 1], diverged_time_s=self.diverged_time_s[i:i + 1],
            diverged_joint=self.diverged_joint[i:i + 1], diverged_reason=(self.diverged_reason[i],),
            warnings=tuple(w for w in self.warnings if w.startswith(f"simulation {i} ")),
            **kw,
        )


# --------------------------------------------------------------------------------------------
# input checking


def _float_array(x, name: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise SitstandError(f"{name} must be numeric, got {type(x).__name__}") from None
    if not np.all(np.isfinite(a)):
        raise SitstandError(f"{name} has non-finite values")
    return a


def _states(x, name: str) -> np.ndarray:
    a = _float_array(x, name)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 4:
        raise SitstandError(f"{name} must have shape (4,) or (S, 4) (ankle, knee, hip, lumbar), got {np.shape(x)}")
    return a


def _series(x, name: str, width: int, what: str) -> np.ndarray | None:
    """(1 or S, T, width) from (T, width) or (S, T, width)."""
    if x is None:
        return None
    a = _float_array(x, name)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[2] != width:
        raise SitstandError(f"{name} must have shape (T, {width}) or (S, T, {width}) ({what}), got {np.shape(x)}")
    return a


def _per_sim(x, name: str, *, lower: float | None = 0.0, strict: bool = False) -> np.ndarray | None:
    """(1 or S,) from a scalar or a 1-D array."""
    if x is None:
        return None
    a = _float_array(x, name)
    if a.ndim == 0:
        a = a[None]
    if a.ndim != 1 or a.size == 0:
        raise SitstandError(
            f"{name} must be a number or a 1-D array with one value per simulation, got shape {np.shape(x)}"
        )
    if lower is not None and (np.any(a <= lower) if strict else np.any(a < lower)):
        raise SitstandError(f"{name} must be {'>' if strict else '≥'} {lower:g}, got {a.min():g}")
    return a


def _whole_steps(value_s: float, dt_s: float, name: str) -> int:
    n = value_s / dt_s
    r = round(n)
    if abs(n - r) > 1e-6 * max(1.0, abs(n)):
        raise SitstandError(
            f"{name} = {value_s:g} s is not a whole number of steps of dt_s = {dt_s:g} s ({n:.4g} steps); "
            "choose a step that divides it"
        )
    return int(r)


def _batch(sizes: dict[str, int]) -> int:
    s = {n for n in sizes.values() if n != 1}
    if len(s) > 1:
        detail = ", ".join(f"{k}: {v}" for k, v in sizes.items() if v != 1)
        raise SitstandError(f"batched inputs disagree on the number of simulations S ({detail})")
    return s.pop() if s else 1


def _muscles(arg) -> mu.MuscleParams | None:
    if arg is None:
        return None
    if isinstance(arg, mu.MuscleParams):
        return arg
    if isinstance(arg, str) and arg == _DEFAULT_MUSCLES:
        if "default" not in _MUSCLE_CACHE:
            _MUSCLE_CACHE["default"] = mu.load_muscle_params()
        return _MUSCLE_CACHE["default"]
    raise SitstandError(f"muscles must be MuscleParams, 'default' or None (muscles off), got {arg!r}")


@dataclass
class _Problem:
    S: int
    T: int
    dt: float
    th0: np.ndarray          # (S, 4)
    dth0: np.ndarray         # (S, 4)
    act: np.ndarray          # (1 or S, T, 13) raw activation (scaled + clipped in the engines)
    act_scale: np.ndarray    # (S,)
    ff: np.ndarray           # (0, 1 or S, T, 4)
    qt: np.ndarray           # (0, 1 or S, T, 4)
    dqt: np.ndarray
    gains: np.ndarray        # (S, 6, 4) with the scales applied
    kmat: np.ndarray         # (0, 2, 4, 4) or (S, 2, 4, 4): full proportional matrices, scales applied
    B: np.ndarray            # (S, 4)
    D: np.ndarray            # (S,) int delay in steps
    W: int                   # integral window in steps, 0 = whole past
    generalised: bool
    mp: mu.MuscleParams | None
    seg: SegmentParams
    chair: sk.ChairParams | None
    H: np.ndarray            # (S,)
    vmax: float


# --------------------------------------------------------------------------------------------
# the simulation


def simulate(
    theta0,
    dtheta0,
    *,
    q_target=None,
    dq_target=None,
    activation=None,
    tau_ff=None,
    n_samples: int | None = None,
    dt_s: float = 1e-3,
    t0_s: float = 0.0,
    seg: SegmentParams | None = None,
    muscles: mu.MuscleParams | str | None = _DEFAULT_MUSCLES,
    chair: sk.ChairParams | None = sk.ChairParams(),
    chair_height_m=None,
    preset: str = DEFAULT_PRESET,
    gains=None,
    gain_matrices=None,
    viscosity=None,
    delay_s=0.1,
    integral_window_s: float | None = None,
    pos_mode: str = "joint",
    activation_scale=None,
    kp_scale=None,
    kd_scale=None,
    max_speed_rad_s: float = DEFAULT_MAX_SPEED_RAD_S,
    engine: str = "auto",
    warn: bool = True,
) -> SimulationResult:
    """Forward-simulate S sit-to-stand motions at once (SPEC §9).

    Parameters (S = number of simulations, T = grid points, t_n = t0_s + n dt_s)
    ----------
    theta0, dtheta0 : (4,) or (S, 4) initial joint angles, rad, and velocities, rad/s.
    q_target, dq_target : (T, 4) or (S, T, 4) target ABSOLUTE segment angles q, rad, and their
        velocities, rad/s, on the grid. None: no posture controller (T_POS ≡ 0).
    activation : (T, 13) or (S, T, 13) muscle activation on the grid (MUSCLES order); clipped to
        [0, 1] after ``activation_scale``; None with muscles on: zero (passive forces only).
    tau_ff : (T, 4) or (S, T, 4) feed-forward joint torque, N·m, added to the joint torque.
    n_samples : T when no array above fixes it.
    dt_s : RK4 step, s (1 ms).  t0_s : time of the first grid point, s (the delay counts from it).
    seg : segment parameters (Table 1).  muscles : MuscleParams, ``"default"`` (the packaged
        file) or None (no muscles: T_MUS ≡ 0).
    chair : ChairParams or None (no chair).  chair_height_m : H per simulation, m ((S,) or scalar;
        overrides ``chair.height_m``).
    preset : ``"stable"`` (default) or ``"paper"`` — default gains and viscosity (:data:`PRESETS`).
    gains : (6, 4) or (S, 6, 4) gain table, rows :data:`GAIN_ROWS`, columns ankle..lumbar
        (overrides the preset's).  gain_matrices : None or (2, 4, 4) / (S, 2, 4, 4) full proportional
        matrices (K_q, K_q̇): component k of T_POS also gets Σ_i K_q[k, i] e^q_i + K_q̇[k, i] e^q̇_i of
        the delayed errors, in addition to the table (scaled by ``kp_scale``; a full design passes
        its matrices here with the table's Kp rows 0).  viscosity : B, N·m·s/rad, broadcastable to (S, 4) — (4,) per
        joint, (S, 1) per simulation (overrides the preset's).
    delay_s : λ, s (0.1), scalar or (S,); each must be a whole number of steps.
    integral_window_s : T_I, s; None (default) integrates from the simulation start.
    pos_mode : ``"joint"`` (T_POS,k acts at joint k) or ``"generalised"`` (T_POS,k is the
        generalised force on q_k: joint torques τ_k = Σ_(i≥k) T_POS,i).
    activation_scale, kp_scale, kd_scale : (S,) or scalar multipliers of the activation, of the
        proportional rows (Kp^q, Kp^q̇) and of the derivative rows (Kd^q, Kd^q̇).
    max_speed_rad_s : |θ̇| bound for divergence (100).  engine : ``"auto"``, ``"numba"``, ``"numpy"``.
    warn : issue a SitstandWarning for diverged simulations (they are always in the result).
    """
    check_option("engine", engine, ("auto", "numba", "numpy"))
    check_option("pos_mode", pos_mode, ("joint", "generalised"))
    check_option("controller preset", preset, PRESETS)
    if engine == "numba" and _simkernel is None:
        raise SitstandError("engine 'numba' needs the numba package (pip install numba); use engine='numpy'")
    use_numba = _simkernel is not None and engine != "numpy"
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise SitstandError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
    if not (math.isfinite(max_speed_rad_s) and max_speed_rad_s > 0):
        raise SitstandError(f"max_speed_rad_s must be > 0, got {max_speed_rad_s!r}")
    seg = table1() if seg is None else seg
    mp = _muscles(muscles)

    th0 = _states(theta0, "theta0")
    dth0 = _states(dtheta0, "dtheta0")
    qt = _series(q_target, "q_target", 4, "absolute segment angles, rad")
    dqt = _series(dq_target, "dq_target", 4, "absolute segment velocities, rad/s")
    if (qt is None) != (dqt is None):
        raise SitstandError("q_target and dq_target must be given together (or neither: no posture controller)")
    if qt is not None and qt.shape != dqt.shape:
        raise SitstandError(f"dq_target must have the shape of q_target {qt.shape}, got {dqt.shape}")
    act = _series(activation, "activation", len(MUSCLES), f"muscles {', '.join(MUSCLES)}")
    if act is not None and mp is None:
        raise SitstandError(
            "activation given but muscles=None (no muscles to activate); pass muscles or drop activation"
        )
    if chair is None and chair_height_m is not None:
        raise SitstandError(
            "chair_height_m given but chair=None (no chair); pass chair=ChairParams() or drop chair_height_m"
        )
    ff = _series(tau_ff, "tau_ff", 4, "joint torques, N·m")

    lengths = {name: a.shape[1] for name, a in (("q_target", qt), ("activation", act), ("tau_ff", ff)) if a is not None}
    if n_samples is not None:
        if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)):
            raise SitstandError(f"n_samples must be an integer, got {n_samples!r}")
        lengths["n_samples"] = int(n_samples)
    if not lengths:
        raise SitstandError("the number of grid points is unknown: give q_target, activation, tau_ff or n_samples")
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{k}: {v}" for k, v in lengths.items())
        raise SitstandError(f"inputs disagree on the number of grid points T ({detail})")
    T = next(iter(lengths.values()))
    if T < 2:
        raise SitstandError(f"a simulation needs at least 2 grid points, got T = {T}")

    base = PRESETS[preset]
    G = base.gains if gains is None else _float_array(gains, "gains")
    if G.ndim == 2:
        G = G[None]
    if G.ndim != 3 or G.shape[1:] != (6, 4):
        raise SitstandError(
            f"gains must have shape (6, 4) or (S, 6, 4) (rows {', '.join(GAIN_ROWS)}; columns "
            f"{', '.join(JOINTS)}), got {np.shape(gains)}"
        )
    Km = None
    if gain_matrices is not None:
        Km = _float_array(gain_matrices, "gain_matrices")
        if Km.ndim == 3:
            Km = Km[None]
        if Km.ndim != 4 or Km.shape[1:] != (2, 4, 4):
            raise SitstandError(f"gain_matrices must have shape (2, 4, 4) or (S, 2, 4, 4) (K_q, K_q̇), got {np.shape(gain_matrices)}")
        if qt is None:
            raise SitstandError("gain_matrices given without a target (q_target): there is no posture controller")
    B_in = base.viscosity if viscosity is None else _float_array(viscosity, "viscosity")
    if np.any(B_in < 0):
        raise SitstandError(f"viscosity must be ≥ 0 N·m·s/rad, got {B_in.min():g}")
    if B_in.ndim > 2 or (B_in.ndim >= 1 and B_in.shape[-1] not in (1, 4)):
        raise SitstandError(
            "viscosity must broadcast to (S, 4): a number, (4,) per joint, (S, 1) per simulation or (S, 4), "
            f"got {B_in.shape}"
        )
    B_in = np.atleast_2d(B_in) if B_in.ndim else B_in.reshape(1, 1)
    delays = _per_sim(delay_s, "delay_s")
    H_in = _per_sim(chair_height_m if chair_height_m is not None else (chair.height_m if chair else 0.0),
                    "chair_height_m", lower=None)
    if chair is not None and np.any(H_in <= 0):
        raise SitstandError(f"chair_height_m must be > 0 m, got {H_in.min():g}")
    scales = {n: _per_sim(v, n) for n, v in (("activation_scale", activation_scale),
                                             ("kp_scale", kp_scale), ("kd_scale", kd_scale))}

    sizes = {"theta0": th0.shape[0], "dtheta0": dth0.shape[0], "gains": G.shape[0], "viscosity": B_in.shape[0],
             "delay_s": delays.size, "chair_height_m": H_in.size}
    if Km is not None:
        sizes["gain_matrices"] = Km.shape[0]
    for name, a in (("q_target", qt), ("activation", act), ("tau_ff", ff)):
        if a is not None:
            sizes[name] = a.shape[0]
    for name, a in scales.items():
        if a is not None:
            sizes[name] = a.size
    S = _batch(sizes)

    G = np.array(np.broadcast_to(G, (S, 6, 4)))
    if scales["kp_scale"] is not None:
        G[:, [0, 3]] *= np.broadcast_to(scales["kp_scale"], (S,))[:, None, None]
    if scales["kd_scale"] is not None:
        G[:, [2, 5]] *= np.broadcast_to(scales["kd_scale"], (S,))[:, None, None]
    if Km is not None:
        Km = np.array(np.broadcast_to(Km, (S, 2, 4, 4)))
        if scales["kp_scale"] is not None:
            Km *= np.broadcast_to(scales["kp_scale"], (S,))[:, None, None, None]
    else:
        Km = np.zeros((0, 2, 4, 4))
    B = np.ascontiguousarray(np.broadcast_to(B_in, (S, 4)), dtype=float)
    D = np.array([_whole_steps(float(d), dt_s, "delay_s") for d in np.broadcast_to(delays, (S,))], dtype=np.int64)
    if integral_window_s is None:
        W = 0
    else:
        if not (isinstance(integral_window_s, (int, float)) and integral_window_s > 0):
            raise SitstandError(f"integral_window_s must be > 0 s or None (from the start), got {integral_window_s!r}")
        W = _whole_steps(float(integral_window_s), dt_s, "integral_window_s")
    a_scale = np.broadcast_to(scales["activation_scale"] if scales["activation_scale"] is not None else 1.0, (S,))

    if mp is not None and act is None:
        act = np.zeros((1, T, len(MUSCLES)))
    prob = _Problem(
        S=S, T=T, dt=float(dt_s),
        th0=np.ascontiguousarray(np.broadcast_to(th0, (S, 4))),
        dth0=np.ascontiguousarray(np.broadcast_to(dth0, (S, 4))),
        act=np.ascontiguousarray(act if act is not None else np.zeros((1, T, len(MUSCLES)))),
        act_scale=np.ascontiguousarray(a_scale, dtype=float),
        ff=np.ascontiguousarray(ff if ff is not None else np.zeros((0, T, 4))),
        qt=np.ascontiguousarray(qt if qt is not None else np.zeros((0, T, 4))),
        dqt=np.ascontiguousarray(dqt if dqt is not None else np.zeros((0, T, 4))),
        gains=np.ascontiguousarray(G), kmat=np.ascontiguousarray(Km), B=B, D=D, W=W,
        generalised=pos_mode == "generalised",
        mp=mp, seg=seg, chair=chair,
        H=np.ascontiguousarray(np.broadcast_to(H_in, (S,)), dtype=float),
        vmax=float(max_speed_rad_s),
    )
    out = _run_numba(prob) if use_numba else _run_numpy(prob)

    th, nvalid, joint, reason = out["theta"], out["n_valid"], out["joint"], out["reason"]
    time_s = t0_s + dt_s * np.arange(T)
    valid = np.arange(T)[None, :] < nvalid[:, None]
    q = np.cumsum(th, axis=-1)
    L = seg.length_m
    seg_xz = np.stack([np.cos(q), np.sin(q)], axis=-1) * L[:, None]
    hip = seg_xz[:, :, 0] + seg_xz[:, :, 1]
    shoulder = seg_xz.sum(axis=2)
    diverged = nvalid < T
    t_div = np.where(diverged, t0_s + dt_s * nvalid, np.nan)
    reasons, msgs = [], []
    for s in range(S):
        if not diverged[s]:
            reasons.append("")
            continue
        why = ("non-finite state" if reason[s] == 1 else f"|dtheta| > {max_speed_rad_s:g} rad/s")
        reasons.append(f"{why} at the {JOINTS[joint[s]]}")
        msgs.append(
            f"simulation {s} of {S} diverged at t = {t_div[s]:.3f} s ({reasons[-1]}); "
            f"its outputs stop at the last valid sample t = {time_s[nvalid[s] - 1]:.3f} s (valid mask)"
        )
    if warn:
        for m in msgs:
            warnings.warn(m, SitstandWarning, stacklevel=2)
    config = {
        "preset": preset,
        "dt_s": float(dt_s),
        "t0_s": float(t0_s),
        "integral_window_s": integral_window_s,
        "pos_mode": pos_mode,
        "interpolation": "linear (inputs at RK4 half steps = mean of neighbouring grid samples)",
        "t_pos_evaluation": "once per step at the grid point, held over the RK4 stages",
        "engine": "numba" if use_numba else "numpy",
        "muscles": None if mp is None else mp.source,
        "segments": seg.name,
        "chair": None if chair is None else {"k_z_n_per_m": chair.k_z_n_per_m, "c_x_ns_per_m": chair.c_x_ns_per_m,
                                             "c_z_ns_per_m": chair.c_z_ns_per_m},
        "posture_controller": qt is not None,
        "max_speed_rad_s": float(max_speed_rad_s),
        "per_sim": {
            "delay_s": (D * dt_s).tolist(),
            "chair_height_m": prob.H.tolist() if chair is not None else [None] * S,
            "viscosity": B.tolist(),
            "gains": prob.gains.tolist(),
            "gain_matrices": prob.kmat.tolist() if prob.kmat.shape[0] else [None] * S,
            "activation_scale": prob.act_scale.tolist(),
        },
    }
    return SimulationResult(
        time_s=time_s, theta=th, dtheta=out["dtheta"], chair_force_n=out["fch"],
        hip_xz_m=hip, shoulder_xz_m=shoulder, t_mus=out["tmus"], t_pos=out["tpos"], t_vis=out["tvis"],
        t_chair=out["tch"], t_ff=out["tff"], valid=valid, diverged=diverged, diverged_time_s=t_div,
        diverged_joint=np.where(diverged, joint, -1), diverged_reason=tuple(reasons), config=config,
        seg=seg, warnings=tuple(msgs),
    )


def _empty_outputs(S: int, T: int) -> dict[str, np.ndarray]:
    o = {k: np.full((S, T, 4), np.nan) for k in ("theta", "dtheta", "tmus", "tpos", "tvis", "tch", "tff")}
    o["fch"] = np.full((S, T, 2), np.nan)
    o["n_valid"] = np.full(S, T, dtype=np.int64)
    o["joint"] = np.full(S, -1, dtype=np.int64)
    o["reason"] = np.zeros(S, dtype=np.int64)
    return o


def _coefficients(seg: SegmentParams):
    L, Lg, m = seg.length_m, seg.com_m, seg.mass_kg
    C = np.tril(np.broadcast_to(L, (4, 4)), -1) + np.diag(Lg)
    P = C.T @ (m[:, None] * C)
    return np.ascontiguousarray(P), GRAVITY_M_S2 * (m @ C)


def _muscle_arrays(mp: mu.MuscleParams | None):
    if mp is None:
        z = np.zeros((4, len(MUSCLES)))
        return False, z, z, z, np.ones(len(MUSCLES))
    R = np.ascontiguousarray(mp.moment_arm_m, dtype=float)
    return True, R, np.ascontiguousarray(R / mp.length_m), np.ascontiguousarray(R / (10.0 * mp.length_m)), \
        np.ascontiguousarray(mp.fmax_n, dtype=float)


def _kernel_args(p: _Problem) -> list[tuple[Any, bool]]:
    """The compiled kernel's arguments after (th0, dth0, dt, T), in order, each with a flag:
    True when its first axis runs over the S simulations (so a chunk of simulations slices it)."""
    P, bg = _coefficients(p.seg)
    use_mus, R, Rn, Rv, fmax = _muscle_arrays(p.mp)
    ch = p.chair or sk.ChairParams()
    S = p.S
    # writable C arrays throughout: numba compiles (and caches) one signature per readonly-ness
    return [
        (_w(p.act), p.act.shape[0] == S), (_w(p.act_scale), True), (_w(p.ff), p.ff.shape[0] == S),
        (_w(p.qt), p.qt.shape[0] == S), (_w(p.dqt), p.dqt.shape[0] == S), (_w(p.gains), True),
        (_w(p.kmat), p.kmat.shape[0] == S),
        (_w(p.B), True), (_w(p.D, np.int64), True), (int(p.W), False), (bool(p.generalised), False),
        (use_mus, False), (_w(R), False), (_w(Rn), False), (_w(Rv), False), (_w(fmax), False),
        (_w(mu.THETA_STAND), False), (_w(P), False), (_w(p.seg.inertia_kgm2), False), (_w(bg), False),
        (_w(p.seg.length_m), False), (p.chair is not None, False), (_w(p.H), True),
        (float(ch.k_z_n_per_m), False), (float(ch.c_x_ns_per_m), False), (float(ch.c_z_ns_per_m), False),
        (float(p.vmax), False),
    ]


def _w(x, dtype=np.float64) -> np.ndarray:
    return np.require(x, dtype=dtype, requirements=("C", "W", "A"))


def _n_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _run_numba(p: _Problem, threads: int | None = None) -> dict[str, np.ndarray]:
    """Compiled engine: the simulations are split into contiguous chunks, one per thread (the
    kernel releases the GIL); each chunk is integrated by the same serial kernel, so a
    simulation's result does not depend on the batch it is in."""
    o = _empty_outputs(p.S, p.T)
    th0, dth0 = _w(p.th0), _w(p.dth0)
    args = _kernel_args(p)
    names = ("theta", "dtheta", "tmus", "tpos", "tvis", "tch", "fch", "tff", "n_valid", "joint", "reason")
    outs = [o[k] for k in names]

    def chunk(lo: int, hi: int) -> None:
        a = [x[lo:hi] if batched else x for x, batched in args]
        _simkernel.run_batch(th0[lo:hi], dth0[lo:hi], float(p.dt), int(p.T), *a, *(x[lo:hi] for x in outs))

    n = min(p.S, threads or _n_threads())
    if n <= 1:
        chunk(0, p.S)
    else:
        edges = np.linspace(0, p.S, n + 1).round().astype(int)
        with ThreadPoolExecutor(max_workers=n) as pool:
            list(pool.map(chunk, edges[:-1], edges[1:]))
    return o


def _rhs_numpy(p: _Problem, th, dth, m, ff, tpos):
    """θ̈ and the torque terms for a batch of states, with the vectorised model functions."""
    ok = np.isfinite(th).all(axis=1) & np.isfinite(dth).all(axis=1)
    if not ok.all():  # a stage left the finite range: evaluate a harmless state, poison the row
        th = np.where(ok[:, None], th, p.th0)
        dth = np.where(ok[:, None], dth, p.dth0)
    if p.mp is not None:
        a, b = mu.force_affine(th, dth, p.mp)
        tmus = (a * m + b) @ p.mp.moment_arm_m.T
    else:
        tmus = np.zeros_like(th)
    tvis = -p.B * dth
    tau = tmus + tpos + tvis + ff
    finite_tau = np.isfinite(tau).all(axis=1)
    if not finite_tau.all():  # e.g. a passive force overflowed: same treatment
        ok &= finite_tau
        tau = np.where(finite_tau[:, None], tau, 0.0)
    if p.chair is not None:
        fch = np.empty((th.shape[0], 2))
        for h in np.unique(p.H):
            rows = p.H == h
            fch[rows] = sk.chair_force(th[rows], dth[rows], p.seg, replace(p.chair, height_m=float(h)))
        dd = sk.forward_dynamics(th, dth, tau, p.seg, hip_force=fch)
        tch = sk.external_torques(th, fch, p.seg)
    else:
        fch = np.zeros((th.shape[0], 2))
        dd = sk.forward_dynamics(th, dth, tau, p.seg)
        tch = np.zeros_like(th)
    if not ok.all():
        dd[~ok] = np.nan
    return dd, tmus, tvis, fch, tch


def _run_numpy(p: _Problem) -> dict[str, np.ndarray]:
    """Reference engine: the same algorithm as the kernel, batched over S with NumPy."""
    S, T, dt = p.S, p.T, p.dt
    o = _empty_outputs(S, T)
    rows = np.arange(S)
    th, dth = p.th0.copy(), p.dth0.copy()
    active = np.ones(S, dtype=bool)
    ring = int(p.D.max()) + (p.W if p.W > 0 else 1) + 2
    ebuf = np.zeros((ring, S, 8))
    ibuf = np.zeros((ring, S, 8))
    G = p.gains
    has_t = p.qt.shape[0] > 0
    has_ff = p.ff.shape[0] > 0
    tpos = np.zeros((S, 4))
    zeros4 = np.zeros((S, 4))

    def act_at(n):
        return np.clip(p.act_scale[:, None] * p.act[:, n], 0.0, 1.0)

    def ff_at(n):
        return np.broadcast_to(p.ff[:, n], (S, 4)) if has_ff else zeros4

    with np.errstate(all="ignore"):
        m0, ff0 = act_at(0), ff_at(0)
        for n in range(T):
            if has_t:
                e = np.concatenate([p.qt[:, n] - np.cumsum(th, axis=1), p.dqt[:, n] - np.cumsum(dth, axis=1)], axis=1)
                slot = n % ring
                ebuf[slot] = e
                if n == 0:
                    ibuf[slot] = 0.0
                else:
                    prev = (n - 1) % ring
                    ibuf[slot] = ibuf[prev] + 0.5 * dt * (ebuf[prev] + e)
                b = n - p.D
                on = b >= 0
                bb = np.maximum(b, 0)
                eb = ebuf[bb % ring, rows]
                ep = np.where((bb >= 1)[:, None], ebuf[(bb - 1) % ring, rows], eb)
                a = np.maximum(bb - p.W, 0) if p.W > 0 else np.zeros(S, dtype=np.int64)
                integ = ibuf[bb % ring, rows] - np.where((a > 0)[:, None], ibuf[a % ring, rows], 0.0)
                de = eb - ep
                raw = (G[:, 0] * eb[:, :4] + G[:, 1] * integ[:, :4] + G[:, 2] * de[:, :4]
                       + G[:, 3] * eb[:, 4:] + G[:, 4] * integ[:, 4:] + G[:, 5] * de[:, 4:])
                if p.kmat.shape[0]:
                    raw = raw + np.einsum("ski,si->sk", p.kmat[:, 0], eb[:, :4]) + np.einsum("ski,si->sk", p.kmat[:, 1], eb[:, 4:])
                raw[~on] = 0.0
                tpos = np.flip(np.cumsum(np.flip(raw, 1), axis=1), 1) if p.generalised else raw
            k1, tmus, tvis, fch, tch = _rhs_numpy(p, th, dth, m0, ff0, tpos)
            idx = active
            o["theta"][idx, n], o["dtheta"][idx, n] = th[idx], dth[idx]
            o["tmus"][idx, n], o["tpos"][idx, n], o["tvis"][idx, n] = tmus[idx], tpos[idx], tvis[idx]
            o["tch"][idx, n], o["fch"][idx, n], o["tff"][idx, n] = tch[idx], fch[idx], ff0[idx]
            if n == T - 1:
                break
            m1, ff1 = act_at(n + 1), ff_at(n + 1)
            mh, ffh = 0.5 * (m0 + m1), 0.5 * (ff0 + ff1)
            h2 = 0.5 * dt
            k2 = _rhs_numpy(p, th + h2 * dth, dth + h2 * k1, mh, ffh, tpos)[0]
            v2 = dth + h2 * k1
            k3 = _rhs_numpy(p, th + h2 * v2, dth + h2 * k2, mh, ffh, tpos)[0]
            v3 = dth + h2 * k2
            k4 = _rhs_numpy(p, th + dt * v3, dth + dt * k3, m1, ff1, tpos)[0]
            v4 = dth + dt * k3
            th = th + dt / 6.0 * (dth + 2.0 * v2 + 2.0 * v3 + v4)
            dth = dth + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            finite = np.isfinite(th) & np.isfinite(dth)
            fast = np.abs(np.where(finite, dth, 0.0)) > p.vmax
            bad = active & (~finite.all(axis=1) | fast.any(axis=1))
            if bad.any():
                for s in np.flatnonzero(bad):
                    if not finite[s].all():
                        o["joint"][s], o["reason"][s] = int(np.argmin(finite[s])), 1
                    else:
                        o["joint"][s], o["reason"][s] = int(np.argmax(np.abs(dth[s]))), 2
                    o["n_valid"][s] = n + 1
                active &= ~bad
                th[bad], dth[bad] = p.th0[bad], p.dth0[bad]  # keep computing on harmless values
                if not active.any():
                    break
            m0, ff0 = m1, ff1
    return o


# --------------------------------------------------------------------------------------------
# feed-forward


def inverse_dynamics_feedforward(theta, dtheta, ddtheta, seg: SegmentParams | None = None, *,
                                 chair: sk.ChairParams | None = sk.ChairParams(), viscosity=0.0,
                                 muscles: mu.MuscleParams | str | None = None, activation=None) -> np.ndarray:
    """Feed-forward torque τ_ff (T, 4), N·m, that makes ``theta`` an exact solution.

    τ_ff = I θ̈ + h + g − Φ_chair(θ, θ̇) + B θ̇ − T_MUS(m, θ, θ̇): with it (and zero posture
    error) the model's equation of motion holds along the given trajectory. ``viscosity`` B is
    a number or (4,); ``muscles``/``activation`` as in :func:`simulate` (None: no muscles).
    """
    seg = table1() if seg is None else seg
    th, dth, ddth = (_float_array(x, n) for x, n in ((theta, "theta"), (dtheta, "dtheta"), (ddtheta, "ddtheta")))
    if th.ndim != 2 or th.shape[1] != 4 or dth.shape != th.shape or ddth.shape != th.shape:
        raise SitstandError(
            f"theta, dtheta, ddtheta must all have shape (T, 4), got {th.shape}, {dth.shape}, {ddth.shape}"
        )
    hip = sk.chair_force(th, dth, seg, chair) if chair is not None else None
    tau = sk.inverse_dynamics(th, dth, ddth, seg, hip_force=hip)
    B = _float_array(viscosity, "viscosity")
    tau = tau + np.broadcast_to(B, (4,)) * dth
    mp = _muscles(muscles)
    if mp is not None:
        m = np.zeros((th.shape[0], len(MUSCLES))) if activation is None else np.clip(
            _float_array(activation, "activation"), 0.0, 1.0)
        tau = tau - mu.muscle_torques(mu.muscle_forces(m, th, dth, mp), mp)
    return tau


# --------------------------------------------------------------------------------------------
# evaluation


@dataclass(frozen=True)
class TrackingErrors:
    """Simulated minus target joint angles, and simulated minus measured chair force.

    Over each simulation's valid samples. (S, 4) per joint: theta_rms_rad / _deg,
    theta_peak_rad / _deg (max |error|); (S,) theta_rms_all_deg (all joints pooled);
    chair_force_rms_n, chair_force_peak_n (S, 2) (Fx, Fz) or None; n_samples (S,);
    complete (S,) False where the simulation diverged (errors cover only its valid part).
    """

    theta_rms_rad: np.ndarray
    theta_rms_deg: np.ndarray
    theta_peak_rad: np.ndarray
    theta_peak_deg: np.ndarray
    theta_rms_all_deg: np.ndarray
    chair_force_rms_n: np.ndarray | None
    chair_force_peak_n: np.ndarray | None
    n_samples: np.ndarray
    complete: np.ndarray

    def as_dict(self) -> dict[str, Any]:
        return {k: (None if v is None else np.asarray(v).tolist()) for k, v in self.__dict__.items()}


def _target_like(x, result: SimulationResult, width: int, name: str) -> np.ndarray:
    a = _float_array(x, name)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (result.n_samples, width) or a.shape[0] not in (1, result.n_sims):
        raise SitstandError(
            f"{name} must have shape ({result.n_samples}, {width}) or ({result.n_sims}, {result.n_samples}, {width}), "
            f"got {np.shape(x)}"
        )
    return np.broadcast_to(a, (result.n_sims, result.n_samples, width))


def _masked_stats(err: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.where(valid[:, :, None], err, 0.0)
    n = np.maximum(valid.sum(axis=1), 1)[:, None]
    return np.sqrt((e * e).sum(axis=1) / n), np.abs(e).max(axis=1)


def tracking_errors(result: SimulationResult, theta_target, chair_force_measured=None) -> TrackingErrors:
    """RMS and peak errors of θ (per joint, rad and deg) and of the chair force (N).

    ``theta_target`` : (T, 4) or (S, T, 4) JOINT angles θ, rad, on the simulation grid;
    ``chair_force_measured`` : (T, 2) or (S, T, 2) seat force (Fx, Fz) on the hip, N, or None.
    """
    tt = _target_like(theta_target, result, 4, "theta_target")
    rms, peak = _masked_stats(result.theta - tt, result.valid)
    e = np.where(result.valid[:, :, None], result.theta - tt, 0.0)
    all_rms = np.sqrt((e * e).sum(axis=(1, 2)) / np.maximum(4 * result.valid.sum(axis=1), 1))
    f_rms = f_peak = None
    if chair_force_measured is not None:
        fm = _target_like(chair_force_measured, result, 2, "chair_force_measured")
        f_rms, f_peak = _masked_stats(result.chair_force_n - fm, result.valid)
    return TrackingErrors(
        theta_rms_rad=rms, theta_rms_deg=np.rad2deg(rms), theta_peak_rad=peak, theta_peak_deg=np.rad2deg(peak),
        theta_rms_all_deg=np.rad2deg(all_rms), chair_force_rms_n=f_rms, chair_force_peak_n=f_peak,
        n_samples=result.valid.sum(axis=1), complete=~result.diverged,
    )


@dataclass(frozen=True)
class StoodUp:
    """Did each simulation end standing? (S,) arrays and one reason per simulation."""

    stood_up: np.ndarray
    hip_height_m: np.ndarray
    hip_height_ratio: np.ndarray
    trunk_angle_deg: np.ndarray
    end_time_s: np.ndarray
    reason: tuple[str, ...]
    criteria: dict[str, float]


def stood_up(result: SimulationResult, seg: SegmentParams | None = None, *, hip_fraction: float = 0.9,
             trunk_tol_deg: float = 20.0) -> StoodUp:
    """Verdict at each simulation's last valid sample.

    Standing means: not diverged, hip height z_hip ≥ ``hip_fraction`` (0.9) × the standing hip
    height L_shank + L_thigh, and the HAT within ``trunk_tol_deg`` (20°) of vertical,
    |q4 − 90°| < trunk_tol_deg. ``seg`` defaults to the segments the result was simulated with.
    """
    seg = result.seg if seg is None else seg
    if not 0 < hip_fraction <= 1 or not trunk_tol_deg > 0:
        raise SitstandError(
            f"stood_up needs 0 < hip_fraction ≤ 1 and trunk_tol_deg > 0, got {hip_fraction}, {trunk_tol_deg}"
        )
    last = np.maximum(result.n_valid - 1, 0)
    idx = np.arange(result.n_sims)
    stand_h = float(seg.length_m[0] + seg.length_m[1])
    z = result.hip_xz_m[idx, last, 1]
    q4 = np.rad2deg(result.q[idx, last, 3])
    ratio = z / stand_h
    ok_h = ratio >= hip_fraction
    ok_t = np.abs(q4 - 90.0) < trunk_tol_deg
    verdict = ~result.diverged & ok_h & ok_t
    reasons = []
    for s in idx:
        if result.diverged[s]:
            reasons.append(f"diverged at t = {result.diverged_time_s[s]:.3f} s")
            continue
        why = []
        if not ok_h[s]:
            why.append(f"hip at {100 * ratio[s]:.0f} % of standing height (< {100 * hip_fraction:.0f} %)")
        if not ok_t[s]:
            why.append(f"trunk at {q4[s]:.0f}° (more than {trunk_tol_deg:g}° from vertical)")
        reasons.append("; ".join(why) if why else "standing")
    return StoodUp(stood_up=verdict, hip_height_m=z, hip_height_ratio=ratio, trunk_angle_deg=q4,
                   end_time_s=result.time_s[last], reason=tuple(reasons),
                   criteria={"hip_fraction": hip_fraction, "trunk_tol_deg": trunk_tol_deg,
                             "standing_hip_height_m": stand_h})


@dataclass(frozen=True)
class TorqueShares:
    """Who produced the joint torque: muscles, posture controller, viscosity, feed-forward.

    Overall (S, 4) per joint: ∫|T_x| / Σ_sources ∫|T_source| over the valid samples, for
    x = muscle, posture, viscosity, feedforward (they sum to 1 per joint; 0 where nothing acted).
    ``*_all`` (S,): the same with all joints pooled. ``over_time`` : (S, T, 4) instantaneous shares
    |T_x| / Σ|T_source| (NaN where not valid, 0 where every source is 0). The chair is external
    and not a joint torque source.
    """

    muscle: np.ndarray
    posture: np.ndarray
    viscosity: np.ndarray
    feedforward: np.ndarray
    muscle_all: np.ndarray
    posture_all: np.ndarray
    viscosity_all: np.ndarray
    feedforward_all: np.ndarray
    over_time: dict[str, np.ndarray]


def torque_shares(result: SimulationResult) -> TorqueShares:
    """How much of each joint's torque came from muscles vs the posture PID vs viscosity (vs τ_ff)."""
    v = result.valid[:, :, None]
    parts = {"muscle": result.t_mus, "posture": result.t_pos, "viscosity": result.t_vis, "feedforward": result.t_ff}
    absd = {k: np.where(v, np.abs(x), 0.0) for k, x in parts.items()}
    tot_t = sum(absd.values())
    integ = {k: a.sum(axis=1) for k, a in absd.items()}
    tot = sum(integ.values())
    tot_all = tot.sum(axis=1)
    safe = np.where(tot > 0, tot, 1.0)
    safe_all = np.where(tot_all > 0, tot_all, 1.0)
    safe_t = np.where(tot_t > 0, tot_t, 1.0)
    over = {k: np.where(v, a / safe_t, np.nan) for k, a in absd.items()}
    kw = {k: integ[k] / safe for k in parts}
    kw.update({f"{k}_all": integ[k].sum(axis=1) / safe_all for k in parts})
    return TorqueShares(over_time=over, **kw)


# --------------------------------------------------------------------------------------------
# sweeps

#: Sweepable names handled by :func:`sweep_arguments` → :func:`simulate`, with their lower bound
#: and whether it is strict. ``synergy_scale_<k>`` (k = 1, 2, …) is also accepted by
#: :func:`parse_sweep`; the caller applies it to the activation (:func:`synergy_scales`).
SWEEP_NAMES: dict[str, tuple[float, bool, str]] = {
    "chair_height_m": (0.0, True, "chair height H, m"),
    "delay_s": (0.0, False, "controller delay λ, s"),
    "activation_scale": (0.0, False, "factor on every muscle activation"),
    "kp_scale": (0.0, False, "factor on Kp^q and Kp^q̇"),
    "kd_scale": (0.0, False, "factor on Kd^q and Kd^q̇"),
    "viscosity": (0.0, False, "joint viscosity B (all joints), N·m·s/rad"),
}
_SYNERGY_RE = re.compile(r"synergy_scale_([1-9][0-9]*)")
_MAX_SWEEP_VALUES = 10000


def _check_sweep_name(name: str, spec: str) -> None:
    if name in SWEEP_NAMES or _SYNERGY_RE.fullmatch(name):
        return
    raise SitstandError(
        f"sweep {spec!r}: unknown parameter {name!r}; expected one of {', '.join(SWEEP_NAMES)} or synergy_scale_<k>"
    )


def parse_sweep(spec: str) -> tuple[str, np.ndarray]:
    """``"name=start:stop:step"`` (stop included), ``"name=v1,v2,…"`` or ``"name=v"`` → (name, values).

    >>> parse_sweep("chair_height_m=0.45:0.60:0.05")[1].tolist()
    [0.45, 0.5, 0.55, 0.6]
    """
    if not isinstance(spec, str) or spec.count("=") != 1:
        raise SitstandError(f"sweep {spec!r}: expected NAME=START:STOP:STEP or NAME=V1,V2,… (one '=')")
    name, _, body = (x.strip() for x in spec.partition("="))
    _check_sweep_name(name, spec)
    try:
        if ":" in body:
            parts = [float(x) for x in body.split(":")]
            if len(parts) != 3:
                raise SitstandError(f"sweep {spec!r}: a range needs START:STOP:STEP (three numbers), got {len(parts)}")
            start, stop, step = parts
            if not all(map(math.isfinite, parts)):
                raise SitstandError(f"sweep {spec!r}: START, STOP and STEP must be finite numbers")
            if step <= 0 or stop < start:
                raise SitstandError(f"sweep {spec!r}: need STEP > 0 and STOP ≥ START")
            count = math.floor((stop - start) / step + 1e-9) + 1
            if count > _MAX_SWEEP_VALUES:
                raise SitstandError(f"sweep {spec!r}: {count} values (more than {_MAX_SWEEP_VALUES})")
            values = np.round(start + step * np.arange(count), 12)
        else:
            values = np.array([float(x) for x in body.split(",")])
    except ValueError:
        raise SitstandError(f"sweep {spec!r}: values must be numbers (START:STOP:STEP or V1,V2,…)") from None
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise SitstandError(f"sweep {spec!r}: values must be finite numbers")
    lower, strict, what = SWEEP_NAMES.get(name, (0.0, False, "synergy factor"))
    if np.any(values <= lower) if strict else np.any(values < lower):
        raise SitstandError(f"sweep {spec!r}: {name} ({what}) must be {'>' if strict else '≥'} {lower:g}")
    if np.unique(values).size != values.size:
        raise SitstandError(f"sweep {spec!r}: repeated values")
    return name, values


def sweep_grid(specs) -> list[dict[str, float]]:
    """Cartesian product of sweep specs (strings or (name, values) pairs); first spec varies slowest."""
    parsed = []
    for spec in specs:
        if isinstance(spec, str):
            parsed.append(parse_sweep(spec))
        else:
            name, values = spec
            _check_sweep_name(name, str(name))
            parsed.append(parse_sweep(f"{name}={','.join(repr(float(v)) for v in np.atleast_1d(values))}"))
    names = [n for n, _ in parsed]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SitstandError(f"sweep parameter {dup[0]!r} given more than once")
    if not parsed:
        return [{}]
    return [dict(zip(names, map(float, combo))) for combo in itertools.product(*(v for _, v in parsed))]


def sweep_arguments(conditions: list[dict[str, float]]) -> dict[str, np.ndarray]:
    """Per-simulation keyword arguments of :func:`simulate` for a list of conditions.

    Returns e.g. {"chair_height_m": (S,), "delay_s": (S,), "viscosity": (S, 1), …} for the names
    in :data:`SWEEP_NAMES`; ``synergy_scale_<k>`` entries are skipped (they change the activation
    input: see :func:`synergy_scales`). Every condition must have the same names.
    """
    if not conditions:
        raise SitstandError("sweep has no conditions")
    keys = set(conditions[0])
    for i, c in enumerate(conditions):
        if set(c) != keys:
            raise SitstandError(f"sweep condition {i} has parameters {sorted(c)}, expected {sorted(keys)}")
        for k in c:
            _check_sweep_name(k, k)
    out: dict[str, np.ndarray] = {}
    for k in SWEEP_NAMES:
        if k in keys:
            v = np.array([float(c[k]) for c in conditions])
            out[k] = v[:, None] if k == "viscosity" else v
    return out


def synergy_scales(conditions: list[dict[str, float]], n_synergies: int) -> np.ndarray:
    """(S, n_synergies) factors from ``synergy_scale_<k>`` (k 1-based; missing → 1).

    The caller builds the per-simulation activation m_s(t) = W' (scale_s ∘ c'(t)) from it.
    """
    out = np.ones((len(conditions), n_synergies))
    for i, c in enumerate(conditions):
        for k, v in c.items():
            mt = _SYNERGY_RE.fullmatch(k)
            if mt:
                j = int(mt.group(1))
                if j > n_synergies:
                    raise SitstandError(f"sweep parameter {k}: there are only {n_synergies} synergies")
                out[i, j - 1] = v
    return out
