"""The 13 Hill-type muscles with constant moment arms (SPEC §7, paper eqs 7–13).

    F_i = F_i^max ( f_fl(l̃_i) f_fv(ṽ_i) m_i + f_pe(l̃_i) ),   T_MUS = A F

with l_i = l_i^o − Σ_k r_ki (θ_k − θ_k^stand), l̃ = l / l^o, ṽ = (dl/dt) / (10 l^o) (lengthening
positive) and r_ki > 0 when tension in muscle i drives θ_k up. The curves are De Groote et al.
(2016), identical to OpenSim's DeGrooteFregly2016Muscle. Two guards keep F ≥ 0 outside the
curves' physiological range (documented in docs/model.md): the force–velocity factor is floored
at 0 (the formula turns negative for shortening faster than v_max, ṽ < −1) and the passive curve
is floored at 0 (negative below l̃ = 0.2). Parameters come from a TOML file
(:func:`load_muscle_params`), by default ``sitstand_cli/data/muscles_default.toml`` written by
``scripts/derive_muscle_params.py``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from sitstand_cli.constants import JOINTS, MUSCLES
from sitstand_cli.errors import SitstandError
from sitstand_cli.model._checks import as_states as _as_states

__all__ = [
    "THETA_STAND",
    "FL_COEFFS",
    "FV_COEFFS",
    "PE_KPE",
    "PE_E0",
    "f_fl",
    "f_fv",
    "f_pe",
    "MuscleParams",
    "load_muscle_params",
    "default_muscle_file",
    "REFERENCE_BODY",
    "scale_to_subject",
    "subject_muscles",
    "muscle_lengths",
    "muscle_velocities",
    "normalized_lengths",
    "normalized_velocities",
    "force_affine",
    "muscle_forces",
    "muscle_torques",
    "max_joint_torques",
]

#: Joint angles at upright standing, rad (SPEC §3): the reference of l^o.
THETA_STAND = np.array([math.pi / 2, 0.0, 0.0, 0.0])

#: De Groote et al. 2016 active force–length: rows (b1, b2, b3, b4) of the three Gaussians.
FL_COEFFS = np.array([
    [0.8150671134243542, 1.055033428970575, 0.162384573599574, 0.063303448465465],
    [0.433004984392647, 0.716775413397760, -0.029947116970696, 0.200356847296188],
    [0.1, 1.0, 0.353553390593274, 0.0],
])
#: De Groote et al. 2016 force–velocity (d1, d2, d3, d4).
FV_COEFFS = (-0.3211346127989808, -8.149, -0.374, 0.8825327733249912)
#: De Groote et al. 2016 passive force–length: kPE and strain e0 at one normalised force.
PE_KPE = 4.0
PE_E0 = 0.6
_PE_MIN = 0.2  # normalised length where the passive curve is zero


def f_fl(x):
    """Active force–length multiplier of normalised length ``x`` (De Groote 2016)."""
    x = np.asarray(x, dtype=float)
    out = np.zeros_like(x)
    d = np.empty_like(x)
    w = np.empty_like(x)
    for b1, b2, b3, b4 in FL_COEFFS:  # b1 exp(−½ (x − b2)² / (b3 + b4 x)²), in place for speed
        np.subtract(x, b2, out=d)
        d *= d
        if b4 == 0.0:
            d *= -0.5 / (b3 * b3)
        else:
            np.multiply(x, b4, out=w)
            w += b3
            w *= w
            d /= w
            d *= -0.5
        np.exp(d, out=d)
        d *= b1
        out += d
    return out


def f_fv(v):
    """Force–velocity multiplier of normalised velocity ``v`` (lengthening > 0; f_fv(0) ≈ 1)."""
    d1, d2, d3, d4 = FV_COEFFS
    u = d2 * np.asarray(v, dtype=float) + d3
    return d1 * np.log(u + np.sqrt(u * u + 1.0)) + d4


def f_pe(x):
    """Passive force–length multiplier of normalised length ``x`` (De Groote 2016, kPE = 4, e0 = 0.6)."""
    x = np.asarray(x, dtype=float)
    offset = math.exp(PE_KPE * (_PE_MIN - 1.0) / PE_E0)
    return (np.exp(PE_KPE * (x - 1.0) / PE_E0) - offset) / (math.exp(PE_KPE) - offset)


# --------------------------------------------------------------------------------------------
# parameters


@dataclass(frozen=True)
class MuscleParams:
    """Muscle parameters, both legs (and both sides of the trunk) summed.

    names : muscle names, == :data:`sitstand_cli.constants.MUSCLES`.
    fmax_n : (13,) maximum isometric force F^max, N.
    length_m : (13,) l^o, muscle(-tendon) length at upright standing, m.
    moment_arm_m : (4, 13) r_ki, m, joints (ankle, knee, hip, lumbar) × muscles; r > 0 drives θ_k up.
    source : the file the numbers were read from.
    citations : per-muscle source text from the file.
    """

    names: tuple[str, ...]
    fmax_n: np.ndarray
    length_m: np.ndarray
    moment_arm_m: np.ndarray
    source: str = "custom"
    citations: dict[str, str] = field(default_factory=dict)
    #: how the numbers were scaled from the file's (:func:`scale_to_subject`), None: the file's own
    scaling: dict[str, object] | None = None

    def __post_init__(self) -> None:
        n = len(self.names)
        for attr, shape in (("fmax_n", (n,)), ("length_m", (n,)), ("moment_arm_m", (4, n))):
            value = np.array(getattr(self, attr), dtype=float)
            if value.shape != shape:
                raise SitstandError(f"muscle parameters {self.source}: {attr} must have shape {shape}, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise SitstandError(f"muscle parameters {self.source}: {attr} has non-finite values")
            value.setflags(write=False)
            object.__setattr__(self, attr, value)
        object.__setattr__(self, "names", tuple(self.names))
        if np.any(self.fmax_n <= 0) or np.any(self.length_m <= 0):
            raise SitstandError(f"muscle parameters {self.source}: fmax_n and length_m must be > 0")

    def as_dict(self) -> dict[str, object]:
        """Plain-Python form for metadata (JSON-friendly)."""
        return {
            "source": self.source,
            "names": list(self.names),
            "fmax_n": self.fmax_n.tolist(),
            "length_m": self.length_m.tolist(),
            "moment_arm_m": self.moment_arm_m.tolist(),
            "scaling": self.scaling,
        }


def default_muscle_file() -> Path:
    """Path of the packaged default parameter file."""
    return Path(str(resources.files("sitstand_cli") / "data" / "muscles_default.toml"))


def _number(value, path: str, muscle: str, fname: str, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SitstandError(f"{path}: muscle {muscle}: field {fname} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise SitstandError(f"{path}: muscle {muscle}: field {fname} must be > 0, got {value!r}")
    return float(value)


def load_muscle_params(path: str | Path | None = None) -> MuscleParams:
    """Read muscle parameters from a TOML file (None: the packaged default).

    The file has one table per muscle, ``[muscles.<NAME>]`` for every name in
    :data:`~sitstand_cli.constants.MUSCLES`, with ``fmax_n`` (> 0, N, both legs), ``length_m``
    (> 0, m, at upright standing), ``moment_arm_m`` (4 numbers: ankle, knee, hip, lumbar, m, SPEC
    §7 signs) and a ``source`` string. Anything wrong raises :class:`SitstandError` naming the
    file, the muscle and the field.
    """
    p = default_muscle_file() if path is None else Path(path)
    where = str(p)
    try:
        with open(p, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise SitstandError(f"{where}: muscle parameter file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SitstandError(f"{where}: not a valid TOML file ({exc})") from None
    table = doc.get("muscles")
    if not isinstance(table, dict):
        raise SitstandError(f"{where}: no [muscles.<NAME>] tables (expected {', '.join(MUSCLES)})")
    unknown = [k for k in table if k not in MUSCLES]
    if unknown:
        raise SitstandError(f"{where}: muscle {unknown[0]}: unknown muscle (expected one of {', '.join(MUSCLES)})")
    fmax, length, arms, cites = [], [], [], {}
    for name in MUSCLES:
        entry = table.get(name)
        if entry is None:
            raise SitstandError(f"{where}: muscle {name}: missing (every muscle of {', '.join(MUSCLES)} is needed)")
        if not isinstance(entry, dict):
            raise SitstandError(f"{where}: muscle {name}: must be a table with fmax_n, length_m, moment_arm_m")
        for fname in ("fmax_n", "length_m", "moment_arm_m"):
            if fname not in entry:
                raise SitstandError(f"{where}: muscle {name}: field {fname} missing")
        fmax.append(_number(entry["fmax_n"], where, name, "fmax_n", positive=True))
        length.append(_number(entry["length_m"], where, name, "length_m", positive=True))
        r = entry["moment_arm_m"]
        if not isinstance(r, list) or len(r) != len(JOINTS):
            shape = len(r) if isinstance(r, list) else type(r).__name__
            raise SitstandError(
                f"{where}: muscle {name}: field moment_arm_m must be a list of 4 numbers "
                f"({', '.join(JOINTS)}), got {shape}"
            )
        arms.append([_number(v, where, name, "moment_arm_m", positive=False) for v in r])
        cites[name] = str(entry.get("source", ""))
    return MuscleParams(
        names=MUSCLES,
        fmax_n=np.array(fmax),
        length_m=np.array(length),
        moment_arm_m=np.array(arms).T,
        source=where,
        citations=cites,
    )


# --------------------------------------------------------------------------------------------
# scaling to the subject (docs/model.md, "Scaled to the subject")

#: The body the packaged parameters belong to: Gait 2392's generic model, 75.16 kg (the sum of
#: its bodies' masses in gait2392_thelen2003muscle.osim) and about 1.80 m tall (OpenSim's
#: description of the generic Gait 2392 / 2354 model).
REFERENCE_BODY = {"body_mass_kg": 75.1646, "height_m": 1.80, "sex": "male"}


def scale_to_subject(mp: MuscleParams, body_mass_kg: float, height_m: float, sex: str | None = None,
                     reference: dict | None = None) -> MuscleParams:
    """The muscles of ``mp`` (those of ``reference``, default :data:`REFERENCE_BODY`) scaled to a
    body of ``body_mass_kg`` and ``height_m``.

    Lengths (l^o and every moment arm) scale with the segments, as OpenSim's scale tool scales
    a muscle's path with its bodies: × s_L = height / reference height (the segments of the
    model are de Leva's proportions of the height, so every segment scales by s_L). Normalised
    fibre length and velocity, l̃ and ṽ, are then unchanged at every joint angle and velocity.
    Maximum isometric forces: × s_F = (m h) / (m_ref h_ref) / s_L = m / m_ref — muscle volume
    ∝ body mass × height (Handsfield et al. 2014, J Biomech 47:631, the same relation for men
    and women) and force ∝ volume / fibre length with fibre length ∝ height. So every joint's
    torque capacity scales with m h, as the gravitational torque of the body does. ``sex`` is
    recorded (the source gives no sex-specific factor: sex acts through the segment proportions).
    """
    ref = dict(REFERENCE_BODY if reference is None else reference)
    for name, value in (("body_mass_kg", body_mass_kg), ("height_m", height_m)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise SitstandError(f"scaling the muscles: {name} must be a finite number > 0, got {value!r}")
    s_len = float(height_m) / float(ref["height_m"])
    s_force = float(body_mass_kg) / float(ref["body_mass_kg"])
    scaling = {
        "rule": "lengths and moment arms x height/h_ref (segments); F^max x mass/m_ref "
                "(volume ~ mass x height, Handsfield et al. 2014; force ~ volume / fibre length)",
        "reference": ref, "body_mass_kg": float(body_mass_kg), "height_m": float(height_m), "sex": sex,
        "length_factor": s_len, "force_factor": s_force, "from": mp.source,
    }
    return MuscleParams(
        names=mp.names, fmax_n=mp.fmax_n * s_force, length_m=mp.length_m * s_len,
        moment_arm_m=mp.moment_arm_m * s_len,
        source=f"{mp.source} scaled to {float(body_mass_kg):g} kg, {float(height_m):g} m",
        citations=dict(mp.citations), scaling=scaling,
    )


def subject_muscles(path: str | Path | None, body_mass_kg: float | None, height_m: float | None,
                    sex: str | None = None) -> MuscleParams:
    """The muscles a subject's model uses: the subject's own file ``path`` as it is (it wins,
    unscaled), else the packaged default scaled to the body (:func:`scale_to_subject`); the
    packaged default unscaled only when mass or height is unknown."""
    if path is not None:
        return load_muscle_params(path)
    mp = load_muscle_params()
    if body_mass_kg is None or height_m is None:
        return mp
    return scale_to_subject(mp, body_mass_kg, height_m, sex)


# --------------------------------------------------------------------------------------------
# kinematics of the muscles


def muscle_lengths(theta, mp: MuscleParams) -> np.ndarray:
    """l_i = l_i^o − Σ_k r_ki (θ_k − θ_k^stand), m, (T, 13)."""
    th = _as_states(theta, "theta", 4)
    return mp.length_m - (th - THETA_STAND) @ mp.moment_arm_m


def muscle_velocities(dtheta, mp: MuscleParams) -> np.ndarray:
    """dl_i/dt = −Σ_k r_ki θ̇_k, m/s (lengthening positive), (T, 13)."""
    dth = _as_states(dtheta, "dtheta", 4)
    return -dth @ mp.moment_arm_m


def normalized_lengths(theta, mp: MuscleParams) -> np.ndarray:
    """l̃ = l / l^o, (T, 13)."""
    return muscle_lengths(theta, mp) / mp.length_m


def normalized_velocities(dtheta, mp: MuscleParams) -> np.ndarray:
    """ṽ = (dl/dt) / (10 l^o), (T, 13)."""
    return muscle_velocities(dtheta, mp) / (10.0 * mp.length_m)


def force_affine(theta, dtheta, mp: MuscleParams) -> tuple[np.ndarray, np.ndarray]:
    """(a, b), both (T, 13) N, with F = a m + b for activation m ∈ [0, 1].

    a = F^max f_fl(l̃) max(f_fv(ṽ), 0), b = F^max max(f_pe(l̃), 0).
    """
    th, dth = _as_states(theta, "theta", 4), _as_states(dtheta, "dtheta", 4)
    if th.shape[0] != dth.shape[0]:
        raise SitstandError(f"theta and dtheta must have the same number of samples, got {th.shape[0]} and {dth.shape[0]}")
    lt = normalized_lengths(th, mp)
    vt = normalized_velocities(dth, mp)
    a = mp.fmax_n * f_fl(lt) * np.maximum(f_fv(vt), 0.0)
    b = mp.fmax_n * np.maximum(f_pe(lt), 0.0)
    return a, b


def muscle_forces(activation, theta, dtheta, mp: MuscleParams, tol: float = 1e-9) -> np.ndarray:
    """Muscle tensions F ≥ 0, N, (T, 13), from activations m ∈ [0, 1] (T, 13).

    Activations are validated, not silently clipped: values outside [−tol, 1 + tol] or
    non-finite raise :class:`SitstandError`; values within ``tol`` of the bounds (round-off of a
    QP) are clipped.
    """
    m = _as_states(activation, "activation", len(mp.names))
    lo, hi = m.min(), m.max()
    if lo < -tol or hi > 1.0 + tol:
        t, i = np.unravel_index(np.argmax(np.maximum(-m, m - 1.0)), m.shape)
        raise SitstandError(
            f"activation must be within [0, 1]; muscle {mp.names[i]} has {m[t, i]:.6g} at sample {t} "
            "(clip it with numpy.clip first if that is intended)"
        )
    a, b = force_affine(theta, dtheta, mp)
    if a.shape[0] != m.shape[0]:
        raise SitstandError(f"activation has {m.shape[0]} samples but theta has {a.shape[0]}")
    return a * np.clip(m, 0.0, 1.0) + b


def muscle_torques(forces, mp: MuscleParams) -> np.ndarray:
    """T_MUS = A F, N·m, (T, 4) from tensions (T, 13)."""
    f = _as_states(forces, "forces", len(mp.names))
    return f @ mp.moment_arm_m.T


def max_joint_torques(theta, mp: MuscleParams) -> tuple[np.ndarray, np.ndarray]:
    """Isometric torque range of each joint with the other joints' torques unconstrained.

    Returns (t_up, t_down), (T, 4) N·m: the largest torque driving θ_k up (all muscles with
    r_k > 0 fully active, all others passive) and the most negative (muscles with r_k < 0
    active). Passive forces of every muscle are included. A quick capacity check, not a QP.
    """
    th = _as_states(theta, "theta", 4)
    a, b = force_affine(th, np.zeros_like(th), mp)
    r = mp.moment_arm_m  # (4, 13)
    passive = b @ r.T
    up = passive + a @ np.clip(r, 0, None).T
    down = passive + a @ np.clip(r, None, 0).T
    return up, down
