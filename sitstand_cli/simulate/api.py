"""The public entry :func:`simulate` (argument checks, batching, the result), the controller
presets, and :func:`inverse_dynamics_feedforward`."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from sitstand_cli.constants import JOINTS, MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning, check_option
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams, table1

from .engine_numba import _run_numba, numba_available
from .engine_numpy import _run_numpy
from .problem import _DEFAULT_MUSCLES, _batch, _float_array, _muscles, _per_sim, _Problem, _series, _states, _whole_steps
from .result import SimulationResult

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
    if engine == "numba" and not numba_available():
        raise SitstandError("engine 'numba' needs the numba package (pip install numba); use engine='numpy'")
    use_numba = numba_available() and engine != "numpy"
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
