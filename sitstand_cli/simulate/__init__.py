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
loop (``sitstand_cli.simulate._simkernel``); the reference engine ``engine="numpy"`` is the same algorithm
batched over S with the vectorised, tested model functions of :mod:`sitstand_cli.model`.

A simulation whose state becomes non-finite or whose speed exceeds ``max_speed_rad_s`` stops at
that grid point: its samples from there on are NaN and ``valid`` False, ``diverged`` records
when and at which joint, a :class:`SitstandWarning` says so, and :meth:`SimulationResult.sim`
returns it truncated (no NaN). Details, presets and speed numbers: ``docs/simulate.md``.

The package's rooms (what each may import: docs/CONVENTIONS.md, "simulate/"): ``api`` (the
presets, :func:`simulate` and its argument checks, :func:`inverse_dynamics_feedforward`),
``problem`` (shared input checkers, the engines' input :class:`_Problem` and output arrays),
``result`` (:class:`SimulationResult`), ``engine_numpy`` (the reference engine),
``engine_numba`` (glue to the compiled kernel), ``evaluation`` (tracking errors, stood-up,
torque shares) and ``sweeps``. Import the names from here, ``sitstand_cli.simulate``.
"""

from __future__ import annotations

from .api import (DEFAULT_MAX_SPEED_RAD_S, DEFAULT_PRESET, GAIN_ROWS, PRESETS, TABLE1_GAINS, ControllerPreset,
                  inverse_dynamics_feedforward, simulate)
from .engine_numba import _coefficients, _muscle_arrays, _n_threads, numba_available
from .evaluation import StoodUp, TorqueShares, TrackingErrors, stood_up, torque_shares, tracking_errors
from .result import SimulationResult
from .sweeps import SWEEP_NAMES, parse_sweep, sweep_arguments, sweep_grid, synergy_scales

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
