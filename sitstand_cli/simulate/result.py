"""The result of :func:`sitstand_cli.simulate.simulate`: :class:`SimulationResult`."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sitstand_cli.errors import SitstandError
from sitstand_cli.model.segments import SegmentParams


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

