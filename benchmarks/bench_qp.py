"""Speed of the batched activation-decomposition QP against a per-sample SLSQP loop.

    /work/venv/bin/python benchmarks/bench_qp.py [--subset 500] [--seed 0]

Synthesises 28 repetitions × 2 s at 1 kHz (56 000 samples) of smooth sit-to-stand-like signals:
joint angles → muscle lengths and velocities → a = F^max f_fl f_fv and b = F^max f_pe with the
SPEC §7 curves; a smooth "true" activation makes the torques, and the measured activation is
that plus smooth noise and bias (so m' ≠ m). Short peaks of the torque beyond the muscles'
capacity give a few per cent of samples that need reserves.

Prints the batch time (best of 3), the SLSQP time measured on a random subset of feasible
samples in the same run and scaled to all samples, the speed-up, and the largest objective
difference on the subset; and, for the infeasible samples of a subset, the largest difference of
the reserve from scipy's BVLS (the smallest reserve).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import lsq_linear, minimize

from sitstand_cli.dynamics import qp
from sitstand_cli.model.muscles import THETA_STAND, force_affine, load_muscle_params

FS_HZ = 1000.0
REPS = 28
DURATION_S = 2.0

def smooth_noise(rng, shape, n, cutoff_samples):
    """Smooth random signals: white noise convolved with a Gaussian of the given width."""
    w = np.exp(-0.5 * (np.arange(-4 * cutoff_samples, 4 * cutoff_samples + 1) / cutoff_samples) ** 2)
    w /= np.sqrt((w**2).sum())
    white = rng.standard_normal((n + w.size - 1,) + shape)
    return np.apply_along_axis(lambda s: np.convolve(s, w, mode="valid"), 0, white)


def synthesise(seed=0):
    rng = np.random.default_rng(seed)
    n_rep = int(DURATION_S * FS_HZ)
    t = np.arange(n_rep) / FS_HZ
    s = 0.5 - 0.5 * np.cos(np.pi * np.clip((t - 0.4) / 1.2, 0, 1))  # 0 → 1 rising phase
    mp = load_muscle_params()
    A = mp.moment_arm_m
    Es, ds, ms = [], [], []
    for _ in range(REPS):
        # joint angles relative to standing: seated (ankle 0.3, knee 1.5, hip 1.4, lumbar 0.2 rad)
        seated = np.array([0.3, 1.5, 1.4, 0.2]) * rng.uniform(0.85, 1.15, 4)
        offset = (1 - s)[:, None] * seated + 0.02 * smooth_noise(rng, (4,), n_rep, 50)
        sign_ext = np.array([1.0, 1.0, -1.0, -1.0])  # SPEC §3: knee flexion +, hip flexion and lean −
        theta = THETA_STAND + offset * sign_ext
        dtheta = np.gradient(theta, 1 / FS_HZ, axis=0)
        a, b = force_affine(theta, dtheta, mp)  # the body model's muscles (SPEC §7)
        bump = np.exp(-0.5 * ((t - rng.uniform(0.7, 1.1)) / 0.3) ** 2)
        level = rng.uniform(0.05, 0.6, 13)
        m_true = np.clip(level * bump[:, None] + 0.05 + 0.03 * smooth_noise(rng, (13,), n_rep, 40), 0, 1)
        tau = (a * m_true + b) @ A.T
        # a short demand beyond capacity at the peak of some repetitions
        if rng.random() < 0.5:
            j = rng.integers(4)
            peak = np.exp(-0.5 * ((t - rng.uniform(0.8, 1.2)) / 0.02) ** 2)
            reach = np.maximum(np.sign(tau[:, j:j + 1]) * (A[j] * a), 0).sum(axis=1)
            tau[:, j] += np.sign(tau[:, j]) * 1.5 * peak * reach
        m = m_true * rng.uniform(0.7, 1.3, 13) + 0.05 * smooth_noise(rng, (13,), n_rep, 30)
        Es.append(A[None] * a[:, None, :])
        ds.append(tau - b @ A.T)
        ms.append(m)
    return np.concatenate(Es), np.concatenate(ds), np.concatenate(ms)


def slsqp_one(E, d, m):
    s = np.abs(E).max()
    Et, dt = E / s, d / s
    sol = minimize(lambda x: ((x - m) ** 2).sum(), np.clip(m, 0, 1), jac=lambda x: 2 * (x - m),
                   method="SLSQP", bounds=[(0, 1)] * m.size,
                   constraints=[{"type": "eq", "fun": lambda x: Et @ x - dt, "jac": lambda x: Et}],
                   options={"ftol": 1e-15, "maxiter": 1000})
    return sol.fun, sol.success


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subset", type=int, default=500, help="SLSQP samples (default 500)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    E, d, m = synthesise(args.seed)
    T = len(d)
    print(f"samples: {T} ({REPS} repetitions × {DURATION_S:g} s at {FS_HZ:g} Hz), "
          f"E entries up to {np.abs(E).max():.0f} N·m per unit activation, "
          f"m outside [0, 1]: {np.mean((m < 0) | (m > 1)):.1%}")

    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        res = qp.solve_activations(E, d, m)
        times.append(time.perf_counter() - t0)
    t_batch = min(times)
    it = res.iterations
    print(f"batch solver: {t_batch:.3f} s for {T} samples ({1e6 * t_batch / T:.1f} µs/sample; "
          f"best of 3: {', '.join(f'{x:.3f}' for x in times)} s)")
    print(f"  infeasible (reserve > 0): {np.sum(~res.feasible)} samples ({np.mean(~res.feasible):.1%}), "
          f"largest reserve {np.abs(res.reserve).max():.1f} N·m")
    print(f"  Newton iterations: mean {it.mean():.2f}, max {it.max()}; fallback samples: {res.n_fallback}")
    print(f"  KKT residual: max {res.kkt_residual.max():.2e} (feasible {res.kkt_residual[res.feasible].max():.2e}, "
          f"infeasible {res.kkt_residual[~res.feasible].max() if (~res.feasible).any() else 0:.2e})")
    eq = np.abs(np.einsum("tpn,tn->tp", E, res.activation) + res.reserve - d) / (1 + np.abs(d))
    print(f"  equality |E m' + r − d| / (1 + |d|): max {eq.max():.2e}")

    rng = np.random.default_rng(args.seed + 1)
    pick = rng.choice(np.flatnonzero(res.feasible), size=min(args.subset, res.feasible.sum()), replace=False)
    t0 = time.perf_counter()
    ref = [slsqp_one(E[t], d[t], m[t]) for t in pick]
    t_sub = time.perf_counter() - t0
    ref_obj = np.array([f for f, _ in ref])
    ok = np.array([s for _, s in ref])
    t_slsqp = t_sub / len(pick) * T
    diff = np.abs(res.objective[pick] - ref_obj)[ok]
    print(f"SLSQP per-sample loop: {t_sub:.2f} s on {len(pick)} random feasible samples "
          f"({1e3 * t_sub / len(pick):.2f} ms/sample) → scaled to {T} samples: {t_slsqp:.1f} s "
          f"(SLSQP success {ok.sum()}/{len(pick)})")
    print(f"  max |objective − SLSQP objective| on the subset: {diff.max():.2e}; ours lower or equal "
          f"within 1e-9 on {np.mean(res.objective[pick][ok] <= ref_obj[ok] + 1e-9):.0%}")
    print(f"speed-up: {t_slsqp / t_batch:.0f}× (goal ≥ 20× at objective difference ≤ 1e-6: "
          f"{'met' if t_slsqp / t_batch >= 20 and diff.max() <= 1e-6 else 'NOT met'})")

    bad = np.flatnonzero(~res.feasible)
    if bad.size:
        sub = rng.choice(bad, size=min(100, bad.size), replace=False)
        dr = [np.abs(res.reserve[t] - (d[t] - E[t] @ lsq_linear(E[t], d[t], bounds=(0, 1), method="bvls",
                                                                   tol=1e-14).x)).max() for t in sub]
        print(f"infeasible samples: max |reserve − BVLS smallest reserve| on {sub.size}: {max(dr):.2e} N·m")


if __name__ == "__main__":
    main()
