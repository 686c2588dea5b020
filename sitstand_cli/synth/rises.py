"""Force-level sit-to-stand rises: the vertical force under the seat and under the feet of a
sensorised chair, from the body's vertical momentum balance, with the seat-off known exactly
(issue 20 item 7; docs/synth.md "Force-level rises").

The full synthetic subject (:func:`sitstand_cli.synth.make_subject`) designs a whole motion whose
feet overshoot the body weight by ~30 % after seat-off, as healthy adults' do. A slow riser's
feet barely do: after seat-off the centre of mass gains its upward speed slowly, and the feet
creep up to the body weight instead of passing it, so "the feet reach the standing load" comes
long after the seat has unloaded. :func:`force_rises` writes that shape from three ingredients
drawn per rise (ranges: :data:`RISE_RANGES`):

* the seat's unloading: from ``seat_share · W`` to 0 over ``unload_s``, its rate a pulse
  ``∝ u^p (1 − u)^q`` (u = 0 … 1 over the unloading; q ≤ 0.5: a firm seat's contact ends with a
  finite rate, as the thighs lift off while still pressing); the regularised incomplete beta
  function gives the share unloaded;
* the centre of mass's vertical velocity: 0 → ``speed_m_s`` over ``push_s`` (starting ``lead_s``
  before the seat is empty), a cruise, back to 0 over ``brake_s`` — quintic smooth-steps with
  exact derivatives — the cruise set so that the centre of mass rises ``rise_m``;
* the vertical momentum balance of the whole body: ``F_seat + F_feet = W + M·a``, so
  ``F_feet = W + M·a − F_seat`` (W = M·g).

A draw is kept only where the feet's noise-free force stays within [0, ``overshoot_max`` × W]
and the rise lasts at most :data:`MAX_RISE_S` (redrawn otherwise, deterministically from
``seed``). The sit-down after each rise mirrors it (the centre of mass lowered by ``rise_m``,
the seat loading by a smooth-step from touch-down). The body sways all along (three slow sines,
at most 0.3 % of W in all); white noise is added last. :func:`make_chair_subject` writes such
recordings as a subject folder in raw volts (protocol 4 of issue 20).

The true seat-off of a rise is where the noise-free seat force falls through ``p2_n`` (SPEC §4:
5 N), exactly (the inverse incomplete beta function), i.e. what the seat plate's own seat-off
(:func:`sitstand_cli.signals.phases.find_seat_offs`) gives on it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitstand_cli.constants import GRAVITY_M_S2
from sitstand_cli.errors import SitstandError

from ._common import P2_N, _Channel, _output_target, _smoothstep

__all__ = ["ForceRises", "force_rises", "make_chair_subject", "CHAIR_COLUMNS"]

#: Largest body sway, share of W (added to the foot force all along).
SWAY_SHARE = 0.003

#: Longest rise (the centre of mass's push, cruise and brake), s: slow, frail risers take 2–4 s.
MAX_RISE_S = 4.5

#: Ranges the rises are drawn from (uniform): (low, high).
RISE_RANGES: dict[str, tuple[float, float]] = {
    "seat_share": (0.50, 0.85),   # share of the body weight on the seat while seated
    "unload_s": (0.30, 1.00),     # duration of the seat's unloading, s
    "p": (1.0, 3.0),              # unloading rate ∝ u^p (1 − u)^q
    "q": (0.0, 0.5),
    "speed_m_s": (0.08, 0.40),    # the centre of mass's largest upward speed, m/s
    "push_s": (0.30, 2.00),       # duration of the acceleration to it, s
    "lead_s": (0.0, 0.10),        # the acceleration starts this long before the seat has unloaded, s
    "brake_s": (0.50, 2.00),      # duration of the deceleration back to rest, s
    "rise_m": (0.20, 0.40),       # vertical rise of the centre of mass, m
    "sit_s": (1.5, 2.2),          # duration of the sit-down's descent, s
    "stand_s": (0.6, 3.0),        # standing between the end of the rise and the sit-down, s
    "seated_s": (1.5, 3.0),       # seated before a rise, s
}


@dataclass(frozen=True)
class ForceRises:
    """Vertical forces (N, on the body, z up) on a common time base and the truth."""

    time_s: np.ndarray          # (T,) from 0
    seat_fz_n: np.ndarray       # (T,) with noise
    foot_fz_n: np.ndarray       # (T,) with noise
    seat_off_s: np.ndarray      # (R,) true seat-offs: the noise-free seat force falls through p2_n
    unload_end_s: np.ndarray    # (R,) the seat force reaches 0
    weight_n: float             # W = M g
    overshoot: np.ndarray       # (R,) largest noise-free foot force of each rise (to its sit-down) / W
    foot_at_seat_off: np.ndarray  # (R,) noise-free foot force at the true seat-off / W
    draws: list[dict]           # the drawn parameters of each rise


def _unloading(u: np.ndarray, p: float, q: float) -> np.ndarray:
    """Share of the seated load already moved off the seat at u ∈ [0, 1] (0 before, 1 after):
    the regularised incomplete beta function I_u(p + 1, q + 1)."""
    from scipy.special import betainc

    return betainc(p + 1.0, q + 1.0, np.clip(u, 0.0, 1.0))


def _draw(rng: np.random.Generator) -> dict:
    d = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in RISE_RANGES.items()}
    # the centre of mass rises at its largest speed between the push and the brake
    d["cruise_s"] = d["rise_m"] / d["speed_m_s"] - 0.5 * (d["push_s"] + d["brake_s"])
    return d


def _rise_forces(t: np.ndarray, start: float, d: dict, w: float, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free seat and feet forces of one rise and its sit-down on ``t``, the seat's
    unloading starting at ``start``."""
    speed = _Channel(0.0)  # the centre of mass's vertical velocity, m/s
    push0 = start + d["unload_s"] - d["lead_s"]
    brake0 = push0 + d["push_s"] + d["cruise_s"]
    speed.ramp(push0, push0 + d["push_s"], d["speed_m_s"])
    speed.ramp(brake0, brake0 + d["brake_s"], -d["speed_m_s"])
    down0 = brake0 + d["brake_s"] + d["stand_s"]
    height = _Channel(0.0)  # the sit-down: the centre of mass lowered by rise_m
    height.ramp(down0, down0 + d["sit_s"], -d["rise_m"])
    acc = speed(t)[1] + height(t)[2]
    unloaded = _unloading((t - start) / d["unload_s"], d["p"], d["q"])
    touch = down0 + 0.55 * d["sit_s"]  # the thighs meet the seat; the seat takes the load until the descent ends
    loaded = _smoothstep((t - touch) / (down0 + d["sit_s"] - touch))[0]
    seat = d["seat_share"] * w * np.where(t < down0, 1.0 - unloaded, loaded)
    return seat, w + mass * acc - seat


def _rise_end(start: float, d: dict) -> float:
    """End of the sit-down after the rise whose unloading starts at ``start``."""
    return (start + d["unload_s"] - d["lead_s"] + d["push_s"] + d["cruise_s"] + d["brake_s"] + d["stand_s"]
            + d["sit_s"])


def force_rises(
    seed: int = 0, *, n_rises: int = 5, rate_hz: float = 64.0, body_mass_kg: float = 70.0, noise_n: float = 0.5,
    overshoot_max: float = 1.02, p2_n: float = P2_N, max_draws: int = 500,
) -> ForceRises:
    """``n_rises`` sit-to-stands in one recording (seated first, seated last), sampled at
    ``rate_hz``; noise SD ``noise_n`` (N, white). Every rise's noise-free foot force stays
    ≤ ``overshoot_max`` × W. Deterministic from ``seed``."""
    if not (isinstance(n_rises, int) and 1 <= n_rises <= 100):
        raise SitstandError(f"invalid n_rises {n_rises!r}: expected an integer in 1..100")
    if not rate_hz >= 20.0:
        raise SitstandError(f"invalid rate_hz {rate_hz!r}: expected ≥ 20 Hz")
    if not (body_mass_kg > 0 and noise_n >= 0 and overshoot_max >= 1.0):
        raise SitstandError("invalid force_rises options: body_mass_kg > 0, noise_n ≥ 0 and overshoot_max ≥ 1 expected")
    rng = np.random.default_rng(seed)
    w = body_mass_kg * GRAVITY_M_S2
    draws, starts = [], []
    clock = 0.0
    for _ in range(n_rises):
        for _attempt in range(max_draws):
            d = _draw(rng)
            if not 0.0 <= d["cruise_s"] <= MAX_RISE_S - d["push_s"] - d["brake_s"]:
                continue  # the rise does not fit that speed, or takes too long
            t0 = clock + d["seated_s"]
            tl = np.arange(clock, _rise_end(t0, d) + 0.5, 1e-3)
            seat, foot = _rise_forces(tl, t0, d, w, body_mass_kg)
            if foot.max() <= (overshoot_max - SWAY_SHARE) * w and foot.min() >= 0.0:
                break
        else:
            raise SitstandError(f"force_rises: no rise with a foot force ≤ {overshoot_max} × W in {max_draws} draws")
        draws.append(d)
        starts.append(t0)
        clock = _rise_end(t0, d)
    duration = clock + float(rng.uniform(*RISE_RANGES["seated_s"]))
    t = np.arange(0.0, duration, 1.0 / rate_hz)
    seat = np.zeros_like(t)
    foot = np.zeros_like(t)
    bounds = [0.0, *[_rise_end(t0, d) for t0, d in zip(starts[:-1], draws[:-1])], np.inf]
    offs, ends, rising = [], [], []
    from scipy.special import betaincinv

    for k, (t0, d) in enumerate(zip(starts, draws)):
        m = (t >= bounds[k]) & (t < bounds[k + 1])
        seat[m], foot[m] = _rise_forces(t[m], t0, d, w, body_mass_kg)
        end = t0 + d["unload_s"]
        u_off = float(betaincinv(d["p"] + 1.0, d["q"] + 1.0, 1.0 - p2_n / (d["seat_share"] * w)))
        offs.append(end - d["unload_s"] + u_off * d["unload_s"])
        ends.append(end)
        rising.append((t0, _rise_end(t0, d) - d["sit_s"]))  # from the unloading's start to the sit-down's
    # the body sways all the time (the sum of three slow sines, at most SWAY_SHARE of W)
    foot = foot + sum(SWAY_SHARE / 3.0 * w * np.sin(2 * np.pi * f * t + ph)
                      for f, ph in zip(rng.uniform(0.2, 1.2, 3), rng.uniform(0, 2 * np.pi, 3)))
    offs_a = np.array(offs)
    over = np.array([foot[(t >= a) & (t <= b)].max() / w for a, b in rising])
    at_off = np.interp(offs_a, t, foot) / w
    seat = seat + rng.normal(0.0, noise_n, t.size)
    foot = foot + rng.normal(0.0, noise_n, t.size)
    return ForceRises(t, seat, foot, offs_a, np.array(ends), w, over, at_off, draws)


#: Column labels of the chair CSV that :func:`make_chair_subject` writes (as a sensorised
#: chair's software names its plates' vertical channels).
CHAIR_COLUMNS = {"seat_Fz": "Fz_seat", "foot_Fz": "Fz_feet"}


def make_chair_subject(
    out_dir: str | Path, seed: int = 0, *, recordings: int = 1, n_rises: int = 5, rate_hz: float = 128.0,
    body_mass_kg: float = 70.0, height_m: float = 1.70, noise_n: float = 1.0, seat: bool = False,
    volts_per_newton: float | None = 0.025, overwrite: bool = False,
) -> Path:
    """A subject folder of the sensorised-chair protocol (issue 20, protocol 4): per recording a
    ``chairNN.csv`` (``time`` s, ``Fz_feet`` and, with ``seat``, ``Fz_seat``; no units row, as
    the Eurobench chair writes it) of :func:`force_rises` (recording k from seed ``seed + k``),
    in raw volts (``volts_per_newton`` V/N plus a load-cell offset of 0.7 V seat, 1.1 V feet;
    None: newtons), a ``subject.toml`` with the mass, the height and ``[force]`` only (no
    ``[force.scale]``: the volts are left for the user, or for ingest's unit warning), and
    ``truth.json`` (per recording the true seat-offs, unloading ends, overshoots, the weight,
    the volts factor). Written into a staging folder beside ``out_dir`` and renamed into place;
    an existing non-empty ``out_dir`` needs ``overwrite``. Returns ``out_dir``."""
    import json
    import shutil
    import tempfile

    from .files import _move_into_place, _umask

    if not (isinstance(recordings, int) and 1 <= recordings <= 50):
        raise SitstandError(f"invalid recordings {recordings!r}: expected an integer in 1..50")
    if volts_per_newton is not None and not volts_per_newton > 0:
        raise SitstandError(f"invalid volts_per_newton {volts_per_newton!r}: expected a number > 0 (or None for newtons)")
    target = _output_target(out_dir, overwrite)
    rises = [force_rises(seed + k, n_rises=n_rises, rate_hz=rate_hz, body_mass_kg=body_mass_kg, noise_n=noise_n)
             for k in range(recordings)]  # (options checked here, before anything is created)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.staging-", dir=target.parent))
    done = False
    try:
        os.chmod(staging, 0o777 & ~_umask())
        names, truth = [], {"seed": seed, "weight_n": rises[0].weight_n, "volts_per_newton": volts_per_newton,
                            "offset_v": {"seat_Fz": 0.7, "foot_Fz": 1.1} if volts_per_newton else None,
                            "recordings": []}
        for k, r in enumerate(rises):
            name = f"chair{k + 1:02d}"
            names.append(name)
            cols = {"time": r.time_s}
            for chan, force in (("foot_Fz", r.foot_fz_n), ("seat_Fz", r.seat_fz_n)):
                if chan == "seat_Fz" and not seat:
                    continue
                cols[CHAIR_COLUMNS[chan]] = (force if volts_per_newton is None
                                             else volts_per_newton * force + truth["offset_v"][chan])
            header = ",".join(cols)
            np.savetxt(staging / f"{name}.csv", np.column_stack(list(cols.values())), delimiter=",", header=header,
                       comments="", fmt="%.9g")
            truth["recordings"].append({"name": name, "seat_off_s": r.seat_off_s.tolist(),
                                        "unload_end_s": r.unload_end_s.tolist(), "overshoot": r.overshoot.tolist(),
                                        "foot_at_seat_off": r.foot_at_seat_off.tolist()})
        force = "".join(f'{c} = "{CHAIR_COLUMNS[c]}"\n' for c in ("seat_Fz", "foot_Fz") if seat or c == "foot_Fz")
        recs = "".join(f'[[recording]]\nname = "{n}"\nfile = "{n}.csv"\nforce_file = "{n}.csv"\n\n' for n in names)
        (staging / "subject.toml").write_text(
            f"format = 1\n\n[subject]\nid = {json.dumps(target.name)}\nbody_mass_kg = {body_mass_kg!r}\n"
            f"height_m = {height_m!r}\n\n{recs}[force]  # raw load cells: no [force.scale] (volts)\n{force}",
            encoding="utf-8")
        (staging / "truth.json").write_text(json.dumps(truth, indent=1), encoding="utf-8")
        _move_into_place(staging, target)
        done = True
    finally:
        if not done:
            shutil.rmtree(staging, ignore_errors=True)
    return target
