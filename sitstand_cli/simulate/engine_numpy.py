"""The reference engine: the same RK4 algorithm as the compiled kernel, batched over the
simulations with the vectorised, tested model functions of :mod:`sitstand_cli.model`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk

from .problem import _empty_outputs, _Problem


def _rhs_numpy(p: _Problem, th, dth, m, ff, tpos):
    """θ̈ and the torque terms for a batch of states, with the vectorised model functions."""
    ok = np.isfinite(th).all(axis=1) & np.isfinite(dth).all(axis=1)
    if not ok.all():  # a stage left the finite range: evaluate a harmless state, poison the row
        th = np.where(ok[:, None], th, p.th0)
        dth = np.where(ok[:, None], dth, p.dth0)
    if p.mp is not None:
        a, b = mu.force_affine(th, dth, p.mp)
        tmus = (a * m + b) @ p.mp.moment_arm_m.T
    else:
        tmus = np.zeros_like(th)
    tvis = -p.B * dth
    tau = tmus + tpos + tvis + ff
    finite_tau = np.isfinite(tau).all(axis=1)
    if not finite_tau.all():  # e.g. a passive force overflowed: same treatment
        ok &= finite_tau
        tau = np.where(finite_tau[:, None], tau, 0.0)
    if p.chair is not None:
        fch = np.empty((th.shape[0], 2))
        for h in np.unique(p.H):
            rows = p.H == h
            fch[rows] = sk.chair_force(th[rows], dth[rows], p.seg, replace(p.chair, height_m=float(h)))
        dd = sk.forward_dynamics(th, dth, tau, p.seg, hip_force=fch)
        tch = sk.external_torques(th, fch, p.seg)
    else:
        fch = np.zeros((th.shape[0], 2))
        dd = sk.forward_dynamics(th, dth, tau, p.seg)
        tch = np.zeros_like(th)
    if not ok.all():
        dd[~ok] = np.nan
    return dd, tmus, tvis, fch, tch


def _run_numpy(p: _Problem) -> dict[str, np.ndarray]:
    """Reference engine: the same algorithm as the kernel, batched over S with NumPy."""
    S, T, dt = p.S, p.T, p.dt
    o = _empty_outputs(S, T)
    rows = np.arange(S)
    th, dth = p.th0.copy(), p.dth0.copy()
    active = np.ones(S, dtype=bool)
    ring = int(p.D.max()) + (p.W if p.W > 0 else 1) + 2
    ebuf = np.zeros((ring, S, 8))
    ibuf = np.zeros((ring, S, 8))
    G = p.gains
    has_t = p.qt.shape[0] > 0
    has_ff = p.ff.shape[0] > 0
    tpos = np.zeros((S, 4))
    zeros4 = np.zeros((S, 4))

    def act_at(n):
        return np.clip(p.act_scale[:, None] * p.act[:, n], 0.0, 1.0)

    def ff_at(n):
        return np.broadcast_to(p.ff[:, n], (S, 4)) if has_ff else zeros4

    with np.errstate(all="ignore"):
        m0, ff0 = act_at(0), ff_at(0)
        for n in range(T):
            if has_t:
                e = np.concatenate([p.qt[:, n] - np.cumsum(th, axis=1), p.dqt[:, n] - np.cumsum(dth, axis=1)], axis=1)
                slot = n % ring
                ebuf[slot] = e
                if n == 0:
                    ibuf[slot] = 0.0
                else:
                    prev = (n - 1) % ring
                    ibuf[slot] = ibuf[prev] + 0.5 * dt * (ebuf[prev] + e)
                b = n - p.D
                on = b >= 0
                bb = np.maximum(b, 0)
                eb = ebuf[bb % ring, rows]
                ep = np.where((bb >= 1)[:, None], ebuf[(bb - 1) % ring, rows], eb)
                a = np.maximum(bb - p.W, 0) if p.W > 0 else np.zeros(S, dtype=np.int64)
                integ = ibuf[bb % ring, rows] - np.where((a > 0)[:, None], ibuf[a % ring, rows], 0.0)
                de = eb - ep
                raw = (G[:, 0] * eb[:, :4] + G[:, 1] * integ[:, :4] + G[:, 2] * de[:, :4]
                       + G[:, 3] * eb[:, 4:] + G[:, 4] * integ[:, 4:] + G[:, 5] * de[:, 4:])
                if p.kmat.shape[0]:
                    raw = raw + np.einsum("ski,si->sk", p.kmat[:, 0], eb[:, :4]) + np.einsum("ski,si->sk", p.kmat[:, 1], eb[:, 4:])
                raw[~on] = 0.0
                tpos = np.flip(np.cumsum(np.flip(raw, 1), axis=1), 1) if p.generalised else raw
            k1, tmus, tvis, fch, tch = _rhs_numpy(p, th, dth, m0, ff0, tpos)
            idx = active
            o["theta"][idx, n], o["dtheta"][idx, n] = th[idx], dth[idx]
            o["tmus"][idx, n], o["tpos"][idx, n], o["tvis"][idx, n] = tmus[idx], tpos[idx], tvis[idx]
            o["tch"][idx, n], o["fch"][idx, n], o["tff"][idx, n] = tch[idx], fch[idx], ff0[idx]
            if n == T - 1:
                break
            m1, ff1 = act_at(n + 1), ff_at(n + 1)
            mh, ffh = 0.5 * (m0 + m1), 0.5 * (ff0 + ff1)
            h2 = 0.5 * dt
            k2 = _rhs_numpy(p, th + h2 * dth, dth + h2 * k1, mh, ffh, tpos)[0]
            v2 = dth + h2 * k1
            k3 = _rhs_numpy(p, th + h2 * v2, dth + h2 * k2, mh, ffh, tpos)[0]
            v3 = dth + h2 * k2
            k4 = _rhs_numpy(p, th + dt * v3, dth + dt * k3, m1, ff1, tpos)[0]
            v4 = dth + dt * k3
            th = th + dt / 6.0 * (dth + 2.0 * v2 + 2.0 * v3 + v4)
            dth = dth + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            finite = np.isfinite(th) & np.isfinite(dth)
            fast = np.abs(np.where(finite, dth, 0.0)) > p.vmax
            bad = active & (~finite.all(axis=1) | fast.any(axis=1))
            if bad.any():
                for s in np.flatnonzero(bad):
                    if not finite[s].all():
                        o["joint"][s], o["reason"][s] = int(np.argmin(finite[s])), 1
                    else:
                        o["joint"][s], o["reason"][s] = int(np.argmax(np.abs(dth[s]))), 2
                    o["n_valid"][s] = n + 1
                active &= ~bad
                th[bad], dth[bad] = p.th0[bad], p.dth0[bad]  # keep computing on harmless values
                if not active.any():
                    break
            m0, ff0 = m1, ff1
    return o

