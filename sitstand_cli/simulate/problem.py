"""Input checks shared by the API and the evaluation, and the engines' contract: a checked
:class:`_Problem` in, the dict of :func:`_empty_outputs` out."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitstand_cli.errors import SitstandError
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

_DEFAULT_MUSCLES = "default"
_MUSCLE_CACHE: dict[str, mu.MuscleParams] = {}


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


def _empty_outputs(S: int, T: int) -> dict[str, np.ndarray]:
    o = {k: np.full((S, T, 4), np.nan) for k in ("theta", "dtheta", "tmus", "tpos", "tvis", "tch", "tff")}
    o["fch"] = np.full((S, T, 2), np.nan)
    o["n_valid"] = np.full(S, T, dtype=np.int64)
    o["joint"] = np.full(S, -1, dtype=np.int64)
    o["reason"] = np.zeros(S, dtype=np.int64)
    return o
