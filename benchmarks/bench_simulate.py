"""Speed of the forward simulation (SPEC §9): one 2 s simulation at 1 ms and a 256-simulation sweep.

Goals (issue 7): one 2 s simulation < 0.1 s after warm-up; a sweep of 256 simulations < 5 s.
The full model runs: 13 Hill muscles with an activation input, the delayed PID (stable preset,
λ = 0.1 s), viscosity, the chair and an inverse-dynamics feed-forward, along a smooth
sit-to-stand target.

Baseline, measured in the same run: the straightforward implementation — the same RK4 loop in
NumPy calling the vectorised model functions (``sitstand_cli.model``: force_affine,
chair_force, forward_dynamics, external_torques) at every stage (``engine="numpy"``, the
reference engine), timed on fewer steps and scaled linearly to the full length (it is a fixed
cost per step).

    /work/venv/bin/python benchmarks/bench_simulate.py
"""

from __future__ import annotations

import time

import numpy as np

from sitstand_cli import simulate as sm
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import table1

DT = 1e-3
T = 2001  # 2 s at 1 ms
S_SWEEP = 256
BASE_STEPS = 200
REPEATS = 5


def target(n: int, dt: float = DT):
    """Seated (95, 90, −95, −5)° → standing (90, 0, 0, 0)°, minimum-jerk between 0.5 and 1.7 s."""
    t = np.arange(n) * dt
    seat, stand = np.deg2rad([95.0, 90.0, -95.0, -5.0]), np.deg2rad([90.0, 0.0, 0.0, 0.0])
    ta, tb = 0.5, 1.7
    u = np.clip((t - ta) / (tb - ta), 0.0, 1.0)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    ds = (30 * u**2 - 60 * u**3 + 30 * u**4) / (tb - ta)
    dds = (60 * u - 180 * u**2 + 120 * u**3) / (tb - ta) ** 2
    d = stand - seat
    return seat + d * s[:, None], d * ds[:, None], d * dds[:, None]


def best_of(fn, repeats: int = REPEATS) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    seg = table1()
    chair = sk.ChairParams(height_m=0.51)
    th, dth, ddth = target(T)
    act = np.tile(np.linspace(0.05, 0.3, 13), (T, 1))
    ff = sm.inverse_dynamics_feedforward(th, dth, ddth, seg, chair=chair, viscosity=10.0,
                                         muscles="default", activation=act)
    kw = dict(q_target=np.cumsum(th, 1), dq_target=np.cumsum(dth, 1), activation=act, tau_ff=ff,
              chair=chair, preset="stable")

    t0 = time.perf_counter()
    sm.simulate(th[0], dth[0], **kw)
    warm = time.perf_counter() - t0
    t_one = best_of(lambda: sm.simulate(th[0], dth[0], **kw))
    r = sm.simulate(th[0], dth[0], **kw)
    assert not r.diverged.any()
    rs = sm.simulate(th[0], dth[0], warn=False, **kw, **sm.sweep_arguments(sm.sweep_grid(["kp_scale=1"])))
    assert np.array_equal(rs.theta, r.theta)

    # a sweep whose simulations all run the full 2 s (a diverged one stops early and would flatter
    # the time): gains, viscosity and delay around the stable preset
    conds = sm.sweep_grid(["kp_scale=0.25:1:0.25", "kd_scale=0.5:1.25:0.25", "viscosity=10:25:5",
                           "delay_s=0.04:0.1:0.02"])
    assert len(conds) == S_SWEEP, len(conds)
    swkw = sm.sweep_arguments(conds)
    # per-simulation feed-forward (S, T, 4): its viscosity term follows each simulation's B
    swkw["tau_ff"] = ff[None] + (swkw["viscosity"][:, :, None] - 10.0) * dth[None]
    n_div = int(sm.simulate(th[0], dth[0], warn=False, **{**kw, **swkw}).diverged.sum())
    t_sweep = best_of(lambda: sm.simulate(th[0], dth[0], warn=False, **{**kw, **swkw}), repeats=3)

    # baseline: the NumPy reference engine on BASE_STEPS steps, scaled to T − 1 steps
    short = {k: (v[:BASE_STEPS + 1] if isinstance(v, np.ndarray) and v.shape[0] == T else v) for k, v in kw.items()}
    swkw_short = dict(swkw, tau_ff=swkw["tau_ff"][:, :BASE_STEPS + 1])
    b_one = best_of(lambda: sm.simulate(th[0], dth[0], engine="numpy", **short), repeats=3) * (T - 1) / BASE_STEPS
    b_sweep = best_of(lambda: sm.simulate(th[0], dth[0], engine="numpy", warn=False, **{**short, **swkw_short}),
                      repeats=1) * (T - 1) / BASE_STEPS

    print(f"engine: {r.config['engine']}, threads: {sm._n_threads()}, first call (load/compile): {warm:.2f} s")
    print(f"one 2 s simulation (2000 RK4 steps, muscles + delayed PID + chair): {t_one * 1e3:7.1f} ms "
          f"(goal < 100 ms) — {t_one / 2.0 * 1e3:.1f} ms per simulated second")
    print(f"  baseline NumPy + model functions ({BASE_STEPS} steps, scaled): {b_one * 1e3:7.0f} ms "
          f"→ {b_one / t_one:.0f}× faster")
    print(f"sweep of {S_SWEEP} simulations × 2 s: {t_sweep:6.2f} s (goal < 5 s) — "
          f"{t_sweep / S_SWEEP * 1e3:.1f} ms per simulation ({n_div} diverged and stopped early)")
    print(f"  baseline NumPy batched over S ({BASE_STEPS} steps, scaled): {b_sweep:6.1f} s "
          f"→ {b_sweep / t_sweep:.0f}× faster")


if __name__ == "__main__":
    main()
