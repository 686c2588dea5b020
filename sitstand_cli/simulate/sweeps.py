"""Parameter sweeps: ``name=start:stop:step`` specs, their grid, and the per-simulation
arguments of :func:`sitstand_cli.simulate.simulate`."""

from __future__ import annotations

import itertools
import math
import re

import numpy as np

from sitstand_cli.errors import SitstandError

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
#: The most simulations one sweep may ask for: the product of its specs' value counts (each
#: simulation keeps its trajectories in memory, ~60 kB; 10 000 are ~0.6 GB).
MAX_SWEEP_CONDITIONS = 10000
_MAX_SWEEP_VALUES = MAX_SWEEP_CONDITIONS  # one spec can hold no more than the whole sweep
#: The most sweep specs: one per sweepable name and per synergy factor of up to 64 synergies
#: (a spec per parameter; more can only repeat one).
MAX_SWEEP_SPECS = len(SWEEP_NAMES) + 64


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
                raise SitstandError(f"sweep {spec!r}: {count} values, more than the {MAX_SWEEP_CONDITIONS} "
                                    f"simulations a sweep may ask for (MAX_SWEEP_CONDITIONS)")
            values = np.round(start + step * np.arange(count), 12)
        else:
            count = body.count(",") + 1
            if count > _MAX_SWEEP_VALUES:
                raise SitstandError(f"sweep {spec[:60]!r}…: {count} values, more than the {MAX_SWEEP_CONDITIONS} "
                                    f"simulations a sweep may ask for (MAX_SWEEP_CONDITIONS)")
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
    """Cartesian product of sweep specs (strings or (name, values) pairs); first spec varies slowest.

    A parameter may be swept once, and the product of the specs' value counts is at most
    :data:`MAX_SWEEP_CONDITIONS`; both are checked as the specs are read (linear in their number,
    before any grid is built)."""
    specs = list(specs)
    if len(specs) > MAX_SWEEP_SPECS:
        raise SitstandError(f"{len(specs)} sweep specs: at most {MAX_SWEEP_SPECS} (one per sweepable parameter "
                            f"and synergy factor; a parameter is swept once)")
    parsed = []
    seen: set[str] = set()
    total = 1
    for spec in specs:
        if isinstance(spec, str):
            name = spec.partition("=")[0].strip()
            if name in seen:  # before parsing: a repeated spec is refused at once
                raise SitstandError(f"sweep parameter {name!r} given more than once")
            parsed.append(parse_sweep(spec))
        else:
            name, values = spec
            _check_sweep_name(name, str(name))
            if name in seen:
                raise SitstandError(f"sweep parameter {name!r} given more than once")
            values = np.atleast_1d(values)
            if values.size > _MAX_SWEEP_VALUES:
                raise SitstandError(f"sweep {name}: {values.size} values, more than the {MAX_SWEEP_CONDITIONS} "
                                    f"simulations a sweep may ask for (MAX_SWEEP_CONDITIONS)")
            parsed.append(parse_sweep(f"{name}={','.join(repr(float(v)) for v in values)}"))
        seen.add(parsed[-1][0])
        total *= parsed[-1][1].size
        if total > MAX_SWEEP_CONDITIONS:
            counts = " × ".join(str(v.size) for _, v in parsed)
            raise SitstandError(f"sweep of {', '.join(n for n, _ in parsed)}: {counts} = {total} simulations, more "
                                f"than the {MAX_SWEEP_CONDITIONS} a sweep may ask for (MAX_SWEEP_CONDITIONS)")
    if not parsed:
        return [{}]
    names = [n for n, _ in parsed]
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
