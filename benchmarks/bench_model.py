"""Speed of the body model: inverse dynamics and muscle forces for 56 000 samples.

Goal: < 50 ms each (2-core machine). Baseline in the same run: a plain-Python Newton–Euler
recursion per sample (the test suite's reference) over 2 000 samples, scaled to 56 000.

    /work/venv/bin/python benchmarks/bench_model.py
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np

from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import table1

N = 56_000
N_BASELINE = 2_000
REPEATS = 7


def smooth_states(n: int, seed: int = 0):
    """Random smooth joint trajectories (sums of sines) at 1 kHz, with exact derivatives."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None] * 1e-3
    base = np.array([np.pi / 2 - 0.2, 0.8, -0.8, -0.3])
    theta, dtheta, ddtheta = np.tile(base, (n, 1)), np.zeros((n, 4)), np.zeros((n, 4))
    for _ in range(3):
        amp, w, ph = rng.uniform(0.05, 0.3, 4), rng.uniform(1, 8, 4), rng.uniform(0, 2 * np.pi, 4)
        theta += amp * np.sin(w * t + ph)
        dtheta += amp * w * np.cos(w * t + ph)
        ddtheta -= amp * w**2 * np.sin(w * t + ph)
    return theta, dtheta, ddtheta


def best_of(fn, repeats: int = REPEATS) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    seg = table1()
    mp = mu.load_muscle_params()
    th, dth, ddth = smooth_states(N)
    hip = np.random.default_rng(1).uniform(0, 400, (N, 2))
    act = np.random.default_rng(2).uniform(0, 1, (N, 13))

    spec = importlib.util.spec_from_file_location("ref", Path(__file__).resolve().parents[1] / "tests" / "test_skeleton.py")
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)

    t_id = best_of(lambda: sk.inverse_dynamics(th, dth, ddth, seg, hip_force=hip))
    t_fd = best_of(lambda: sk.forward_dynamics(th, dth, np.zeros_like(th), seg))
    t_mf = best_of(lambda: mu.muscle_forces(act, th, dth, mp))
    t_ne = best_of(lambda: [ref.newton_euler(th[i], dth[i], ddth[i], seg, hip[i]) for i in range(N_BASELINE)], 3)
    t_ne_scaled = t_ne * N / N_BASELINE

    # agreement of the two on the baseline's samples (sanity, not a test)
    tau = sk.inverse_dynamics(th[:N_BASELINE], dth[:N_BASELINE], ddth[:N_BASELINE], seg, hip_force=hip[:N_BASELINE])
    ne = np.array([ref.newton_euler(th[i], dth[i], ddth[i], seg, hip[i])[0] for i in range(N_BASELINE)])
    err = np.abs(tau - ne).max() / np.abs(ne).max()

    print(f"samples: {N}, best of {REPEATS}")
    print(f"inverse_dynamics (vectorised)     {t_id * 1e3:8.2f} ms   goal < 50 ms   {'OK' if t_id < 0.05 else 'SLOW'}")
    print(f"forward_dynamics (batched solve)  {t_fd * 1e3:8.2f} ms")
    print(f"muscle_forces (vectorised)        {t_mf * 1e3:8.2f} ms   goal < 50 ms   {'OK' if t_mf < 0.05 else 'SLOW'}")
    print(f"baseline: Python Newton-Euler loop {t_ne * 1e3:7.1f} ms for {N_BASELINE} -> {t_ne_scaled * 1e3:8.1f} ms for {N} (scaled)")
    print(f"speed-up of inverse_dynamics over the loop: {t_ne_scaled / t_id:6.0f}x   (max rel. difference {err:.1e})")


if __name__ == "__main__":
    main()
