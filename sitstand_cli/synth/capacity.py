"""Plausibility: how hard the muscles must work for the designed motion — the capacity LPs
(:func:`muscle_capacity`, batched as one sparse LP), the sampled times of a recording and its
figures for truth.json (:func:`_capacity_figures`)."""

from __future__ import annotations

import numpy as np
from scipy import optimize

from ._common import WINDOW_HALF_S
from .motion import _STD_DURATION_S


# ============================================================================================
# plausibility


#: Samples per LP of :func:`muscle_capacity` (their block-diagonal LPs are solved as one).
_LP_BATCH: int = 400


def _batched_min_max_lp(G: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """For each sample t: min s_t subject to G_t m_t = rhs_t, 0 ≤ m_t ≤ s_t, m_t ≤ 1 — as ONE
    sparse LP minimising Σ s_t (block-diagonal and separable, so its optimum is every sample's
    own optimum). Returns (T, 13 + 1) [m_t, s_t], or None when the LP is infeasible (some sample
    cannot produce its torque)."""
    from scipy import sparse

    T, K, n = G.shape
    v = n + 1
    rows = (np.arange(T)[:, None, None] * K + np.arange(K)[None, :, None]).repeat(n, axis=2)
    cols = (np.arange(T)[:, None, None] * v + np.arange(n)[None, None, :]).repeat(K, axis=1)
    A_eq = sparse.csr_matrix((G.ravel(), (rows.ravel(), cols.ravel())), shape=(T * K, T * v))
    block = sparse.hstack([sparse.eye(n), -np.ones((n, 1))])
    A_ub = sparse.kron(sparse.eye(T), block, format="csr")
    c = np.tile(np.r_[np.zeros(n), 1.0], T)
    bounds = np.tile(np.r_[[[0.0, 1.0]] * n, [[0.0, np.inf]]], (T, 1))
    lp = optimize.linprog(c, A_ub=A_ub, b_ub=np.zeros(T * n), A_eq=A_eq, b_eq=rhs.ravel(),
                          bounds=bounds, method="highs")
    return lp.x.reshape(T, v) if lp.status == 0 else None


def muscle_capacity(theta, dtheta, tau, mp, step: int = 1) -> dict:
    """How hard the default muscles must work to produce the joint torques ``tau`` (T, 4).

    Per sample (every ``step``-th): an LP finds the activations m ∈ [0, 1]^13 with A F(m) = τ
    (F = a m + b, :func:`sitstand_cli.model.muscles.force_affine`) whose largest element is
    smallest (``peak`` (T',), the activation the motion needs at least; ``inf`` when
    infeasible), and a bounded least-squares fit (scipy.optimize.lsq_linear, 0 ≤ m ≤ 1) gives
    the residual torque that no activation pattern can remove (``residual_nm`` (T', 4)).
    ``joint_fraction`` (T', 4) is |τ_k| over the joint's isometric+velocity capacity in the
    torque's direction with the other joints free (all agonists fully active, passive forces
    included). ``activation`` (T', 13) is the LP's activation pattern. The bounded fit runs only
    where the LP is infeasible; where it is feasible the residual is that of the LP's activations.
    """
    from sitstand_cli.model.muscles import force_affine

    th, dth, tq = (np.asarray(x, float)[::step] for x in (theta, dtheta, tau))
    a, b = force_affine(th, dth, mp)
    R = mp.moment_arm_m  # (4, 13)
    n = R.shape[1]
    peak = np.empty(th.shape[0])
    act = np.full((th.shape[0], n), np.nan)
    resid = np.empty((th.shape[0], 4))
    frac = np.empty((th.shape[0], 4))
    c = np.zeros(n + 1)
    c[-1] = 1.0
    A_ub = np.hstack([np.eye(n), -np.ones((n, 1))])
    G_all = R[None] * a[:, None, :]  # (T', 4, 13) torque per unit activation
    rhs_all = tq - np.einsum("kj,tj->tk", R, b)
    pending = []
    for a0 in range(0, th.shape[0], _LP_BATCH):  # the samples' LPs are independent: one LP per batch
        idx = np.arange(a0, min(a0 + _LP_BATCH, th.shape[0]))
        x = _batched_min_max_lp(G_all[idx], rhs_all[idx])
        if x is None:
            pending.extend(idx.tolist())  # some sample is infeasible: solve this batch one by one
            continue
        peak[idx], act[idx] = x[:, -1], x[:, :-1]
        resid[idx] = np.einsum("tkj,tj->tk", G_all[idx], x[:, :-1]) - rhs_all[idx]
    for t in pending:
        G, rhs = G_all[t], rhs_all[t]
        lp = optimize.linprog(c, A_ub=A_ub, b_ub=np.zeros(n), A_eq=np.hstack([G, np.zeros((4, 1))]),
                              b_eq=rhs, bounds=[(0.0, 1.0)] * n + [(0.0, None)], method="highs")
        if lp.status == 0:
            peak[t] = lp.x[-1]
            act[t] = lp.x[:-1]
            resid[t] = G @ lp.x[:-1] - rhs  # feasible: the LP's own activations leave (almost) none
        else:  # no activation in [0, 1] produces τ: how much torque is left at best
            peak[t] = np.inf
            fit = optimize.lsq_linear(G, rhs, bounds=(0.0, 1.0), method="bvls")
            resid[t] = G @ fit.x - rhs
    up = np.clip(G_all, 0, None).sum(axis=2)
    down = np.clip(G_all, None, 0).sum(axis=2)
    frac[:] = np.where(rhs_all >= 0, rhs_all / np.maximum(up, 1e-9), rhs_all / np.minimum(down, -1e-9))
    return {"peak": peak, "residual_nm": resid, "joint_fraction": frac, "activation": act}


#: Sampling of the muscle-capacity check: every n-th sample of the 1 kHz windows; the rest of the
#: recording every ``recording``-th EMG sample (10 ms) while moving — the windows and the
#: stand-to-sits with ``margin_s`` either side — and every ``quiet``-th (0.2 s) in the quiet
#: sitting and standing between them, where only the slow sway (≤ 0.6 Hz: a 0.2 s step misses a
#: peak by ≤ 1 − cos(2π·0.6·0.1) = 7 % of the sway's own small share) changes the load. So the
#: check's cost grows with the repetitions, not with the length of the recording.
CAPACITY_STEP = {"window": 2, "recording": 10, "quiet": 200, "margin_s": 0.5}


def _capacity_times(t_emg: np.ndarray, seat_off: np.ndarray, std_start: np.ndarray) -> np.ndarray:
    """The recording times the capacity check samples (see :data:`CAPACITY_STEP`)."""
    sr, sq, margin = CAPACITY_STEP["recording"], CAPACITY_STEP["quiet"], CAPACITY_STEP["margin_s"]
    fine = t_emg[::sr]
    moving = np.zeros(fine.shape, bool)
    for lo, hi in [(s - WINDOW_HALF_S, s + WINDOW_HALF_S) for s in seat_off] + \
                  [(b, b + _STD_DURATION_S) for b in std_start]:
        i0, i1 = np.searchsorted(fine, [lo - margin, hi + margin])
        moving[i0:i1] = True
    coarse = np.zeros(fine.shape, bool)
    coarse[::max(sq // sr, 1)] = True
    return fine[moving | coarse]


def _capacity_figures(dyn, t_emg, win, tw, seat_off, std_start, mp) -> dict:
    """Muscle-capacity figures of one recording (:func:`muscle_capacity`) on every
    ``CAPACITY_STEP['window']``-th sample of each window and every
    ``CAPACITY_STEP['recording']``-th millisecond of the whole recording, with where the largest
    activation is needed."""
    sw = CAPACITY_STEP["window"]
    cw = muscle_capacity(win["theta"][:, ::sw].reshape(-1, 4), win["dtheta"][:, ::sw].reshape(-1, 4),
                         win["tau"][:, ::sw].reshape(-1, 4), mp)
    t_r = _capacity_times(t_emg, seat_off, std_start)
    th, dth, _, _, tau, _ = dyn(t_r)
    cr = muscle_capacity(th, dth, tau, mp)
    pk_w = cw["peak"].reshape(len(seat_off), -1)
    t_w = tw[::sw]
    parts = {}
    k, i = np.unravel_index(np.argmax(pk_w), pk_w.shape)
    parts["window"] = (float(pk_w[k, i]), f"repetition {k + 1}, window time {t_w[i]:.3f} s")
    rel = t_r[:, None] - seat_off[None, :]
    in_win = np.any(np.abs(rel) <= WINDOW_HALF_S, axis=1)
    std = np.zeros(t_r.shape, bool)
    for b in std_start:
        std |= (t_r >= b) & (t_r <= b + _STD_DURATION_S)
    for label, m in (("stand-to-sit", std), ("rest of the recording", ~std & ~in_win)):
        if np.any(m):
            j = np.flatnonzero(m)[np.argmax(cr["peak"][m])]
            parts[label] = (float(cr["peak"][j]), f"t = {t_r[j]:.2f} s")
    label, (peak, where) = max(parts.items(), key=lambda kv: kv[1][0])
    after = np.broadcast_to(t_w >= WINDOW_HALF_S, pk_w.shape)
    res = np.concatenate([cw["residual_nm"], cr["residual_nm"]])
    return {
        "max_activation_needed": peak,
        "max_activation_where": f"{label}: {where}",
        "max_activation_needed_by_part": {k: v[0] for k, v in parts.items()},
        "max_activation_needed_after_seat_off": float(pk_w[after].max()),
        "max_activation_needed_before_seat_off": float(pk_w[~after].max()),
        "infeasible_fraction_of_samples": float(np.mean(~np.isfinite(np.r_[cw["peak"], cr["peak"]]))),
        "max_residual_torque_nm": float(np.abs(res).max()),
        "max_residual_torque_per_joint_nm": [float(x) for x in np.abs(res).max(axis=0)],
        "max_joint_capacity_fraction": [float(x) for x in np.maximum(cw["joint_fraction"].max(axis=0),
                                                                      cr["joint_fraction"].max(axis=0))],
        "capacity_samples": int(res.shape[0]),
    }
