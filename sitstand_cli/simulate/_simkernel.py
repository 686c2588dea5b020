"""Compiled inner loop of :mod:`sitstand_cli.simulate` (numba ``@njit``).

Everything here is the closed form of SPEC §6/§7/§9 for the 4-link chain, written per scalar so
numba can compile the whole RK4 loop. The batched NumPy engine ``simulate/engine_numpy.py`` (which
calls the tested vectorised model functions) is the reference; ``tests/test_simulate.py`` checks
this kernel against it and against :mod:`sitstand_cli.model` on random states.

Dynamics are solved in absolute coordinates q = S θ: with the joint torques τ (θ-conjugate) the
q-conjugate generalised force is Q_i = τ_i − τ_(i+1), and

    M_q q̈ = Q − h_q − g_q + J_hip,qᵀ F_chair,    θ̈ = S⁻¹ q̈ = diff(q̈)

(M_q symmetric positive definite, solved by a 4×4 Cholesky). Nothing here raises, prints or
warns: divergence is returned as data.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# De Groote 2016 curve constants (copied from sitstand_cli.model.muscles at import, see _consts)
from sitstand_cli.model.muscles import FL_COEFFS, FV_COEFFS, PE_E0, PE_KPE

_FL = np.ascontiguousarray(FL_COEFFS, dtype=np.float64)
_D1, _D2, _D3, _D4 = (float(v) for v in FV_COEFFS)
_PE_OFF = math.exp(PE_KPE * (0.2 - 1.0) / PE_E0)
_PE_DEN = math.exp(PE_KPE) - _PE_OFF
_PE_K = PE_KPE / PE_E0


@njit(cache=True, nogil=True)
def _muscle_torques(th, dth, m, R, Rn, Rv, fmax, th_stand, out_tmus):
    """T_MUS = A F for one state; R (4,13) moment arms, Rn = R / l^o, Rv = R / (10 l^o)."""
    for k in range(4):
        out_tmus[k] = 0.0
    n = R.shape[1]
    for i in range(n):
        lt = 1.0
        vt = 0.0
        for k in range(4):
            lt -= Rn[k, i] * (th[k] - th_stand[k])
            vt -= Rv[k, i] * dth[k]
        fl = 0.0
        for j in range(3):
            b1 = _FL[j, 0]
            b2 = _FL[j, 1]
            b3 = _FL[j, 2]
            b4 = _FL[j, 3]
            den = b3 + b4 * lt
            d = lt - b2
            fl += b1 * math.exp(-0.5 * d * d / (den * den))
        u = _D2 * vt + _D3
        fv = _D1 * math.log(u + math.sqrt(u * u + 1.0)) + _D4
        if fv < 0.0:
            fv = 0.0
        pe = (math.exp(_PE_K * (lt - 1.0)) - _PE_OFF) / _PE_DEN
        if pe < 0.0:
            pe = 0.0
        f = fmax[i] * (fl * fv * m[i] + pe)
        for k in range(4):
            out_tmus[k] += R[k, i] * f


@njit(cache=True, nogil=True)
def _accel(th, dth, tau, P, inertia, bg, L, use_chair, H, kz, cx, cz, out_dd, out_fch, out_tch, wM, wq):
    """θ̈ for joint torques ``tau`` (muscle + posture + viscosity + feed-forward) and the chair.

    Writes θ̈ to out_dd, the chair force (Fx, Fz) to out_fch and its joint torques J_hipᵀ F to
    out_tch. wM (4,4) and wq (4,) are work arrays.
    """
    q0 = th[0]
    q1 = q0 + th[1]
    q2 = q1 + th[2]
    q3 = q2 + th[3]
    dq0 = dth[0]
    dq1 = dq0 + dth[1]
    dq2 = dq1 + dth[2]
    dq3 = dq2 + dth[3]
    c = (math.cos(q0), math.cos(q1), math.cos(q2), math.cos(q3))
    s = (math.sin(q0), math.sin(q1), math.sin(q2), math.sin(q3))
    dq = (dq0, dq1, dq2, dq3)

    # chair at the hip (SPEC §6): acts while z_hip < H, Fz ≥ 0
    fx = 0.0
    fz = 0.0
    if use_chair:
        pz = L[0] * s[0] + L[1] * s[1]
        if pz < H:
            vx = -L[0] * s[0] * dq0 - L[1] * s[1] * dq1
            vz = L[0] * c[0] * dq0 + L[1] * c[1] * dq1
            fz = kz * (H - pz) - cz * vz
            if fz < 0.0:
                fz = 0.0
            fx = -cx * vx
    out_fch[0] = fx
    out_fch[1] = fz
    qc0 = L[0] * (-s[0] * fx + c[0] * fz)
    qc1 = L[1] * (-s[1] * fx + c[1] * fz)
    out_tch[0] = qc0 + qc1
    out_tch[1] = qc1
    out_tch[2] = 0.0
    out_tch[3] = 0.0

    # generalised force on q and the mass matrix in q
    for i in range(4):
        qi = tau[i] - (tau[i + 1] if i < 3 else 0.0)
        hi = 0.0
        for j in range(4):
            sij = s[i] * c[j] - c[i] * s[j]
            cij = c[i] * c[j] + s[i] * s[j]
            hi += P[i, j] * sij * dq[j] * dq[j]
            wM[i, j] = P[i, j] * cij
        wM[i, i] += inertia[i]
        wq[i] = qi - hi - bg[i] * c[i]
    wq[0] += qc0
    wq[1] += qc1

    # Cholesky M = G Gᵀ (lower triangle of wM overwritten by G), then solve
    for j in range(4):
        d = wM[j, j]
        for k in range(j):
            d -= wM[j, k] * wM[j, k]
        d = math.sqrt(d)
        wM[j, j] = d
        for i in range(j + 1, 4):
            v = wM[i, j]
            for k in range(j):
                v -= wM[i, k] * wM[j, k]
            wM[i, j] = v / d
    for i in range(4):
        v = wq[i]
        for k in range(i):
            v -= wM[i, k] * wq[k]
        wq[i] = v / wM[i, i]
    for i in range(3, -1, -1):
        v = wq[i]
        for k in range(i + 1, 4):
            v -= wM[k, i] * wq[k]
        wq[i] = v / wM[i, i]
    out_dd[0] = wq[0]
    out_dd[1] = wq[1] - wq[0]
    out_dd[2] = wq[2] - wq[1]
    out_dd[3] = wq[3] - wq[2]


@njit(cache=True, nogil=True)
def _rhs(th, dth, m, ff, tpos, B, use_mus, R, Rn, Rv, fmax, th_stand, P, inertia, bg, L,
         use_chair, H, kz, cx, cz, out_dd, out_tmus, out_tvis, out_fch, out_tch, wtau, wM, wq):
    """Total joint torque and θ̈ for one stage."""
    if use_mus:
        _muscle_torques(th, dth, m, R, Rn, Rv, fmax, th_stand, out_tmus)
    else:
        for k in range(4):
            out_tmus[k] = 0.0
    for k in range(4):
        out_tvis[k] = -B[k] * dth[k]
        wtau[k] = out_tmus[k] + tpos[k] + out_tvis[k] + ff[k]
    _accel(th, dth, wtau, P, inertia, bg, L, use_chair, H, kz, cx, cz, out_dd, out_fch, out_tch, wM, wq)


@njit(cache=True, nogil=True)
def eval_rhs(th, dth, m, ff, tpos, B, use_mus, R, Rn, Rv, fmax, th_stand, P, inertia, bg, L,
             use_chair, H, kz, cx, cz):
    """Test hook: (θ̈, T_MUS, T_VIS, F_chair, T_chair) of one state (allocating)."""
    dd = np.zeros(4)
    tm = np.zeros(4)
    tv = np.zeros(4)
    fch = np.zeros(2)
    tch = np.zeros(4)
    _rhs(th, dth, m, ff, tpos, B, use_mus, R, Rn, Rv, fmax, th_stand, P, inertia, bg, L,
         use_chair, H, kz, cx, cz, dd, tm, tv, fch, tch, np.zeros(4), np.zeros((4, 4)), np.zeros(4))
    return dd, tm, tv, fch, tch


@njit(cache=True, nogil=True)
def _integrate_one(s_in, th0, dth0, dt, n_samples, act, act_scale, ff, qt, dqt, gains, kmat, B, D, W,
                   generalised, use_mus, R, Rn, Rv, fmax, th_stand, P, inertia, bg, L,
                   use_chair, Hs, kz, cx, cz, vmax,
                   o_th, o_dth, o_tmus, o_tpos, o_tvis, o_tch, o_fch, o_tff, o_nvalid, o_joint, o_reason):
    """RK4 of simulation ``s_in`` over n_samples grid points; outputs written in place."""
    s = np.int64(s_in)  # keep the index signed (mixed with int64 an unsigned one becomes float)
    na = act.shape[0]
    nf = ff.shape[0]
    nt = qt.shape[0]
    nmus = act.shape[2]
    a_i = s if na > 1 else 0
    f_i = s if nf > 1 else 0
    t_i = s if nt > 1 else 0
    H = Hs[s]
    Bs = B[s]
    Ds = D[s]
    sc = act_scale[s]
    G = gains[s]
    use_k = kmat.shape[0] > 0
    Km = np.zeros((2, 4, 4))
    if use_k:
        Km[:, :, :] = kmat[s if kmat.shape[0] > 1 else 0]
    ring = Ds + (W if W > 0 else 1) + 2
    ebuf = np.zeros((ring, 8))  # errors Δq, Δq̇ at past grid points
    ibuf = np.zeros((ring, 8))  # their running trapezoid integral from t = 0

    th = np.empty(4)
    dth = np.empty(4)
    y_th = np.empty(4)
    y_dth = np.empty(4)
    k_th = np.empty((4, 4))
    k_dd = np.empty((4, 4))
    m0 = np.empty(nmus)
    m1 = np.empty(nmus)
    mh = np.empty(nmus)
    ffh = np.zeros(4)
    ff0 = np.zeros(4)
    ff1 = np.zeros(4)
    tpos = np.zeros(4)
    raw = np.zeros(4)
    tm = np.zeros(4)
    tv = np.zeros(4)
    fch = np.zeros(2)
    tch = np.zeros(4)
    wtau = np.zeros(4)
    wM = np.zeros((4, 4))
    wq = np.zeros(4)
    dd = np.zeros(4)

    for k in range(4):
        th[k] = th0[s, k]
        dth[k] = dth0[s, k]
    o_joint[s] = -1
    o_reason[s] = 0
    o_nvalid[s] = n_samples
    for n in range(n_samples):
        # ---- activation and feed-forward at this grid point
        if use_mus:
            for i in range(nmus):
                v = sc * act[a_i, n, i]
                m0[i] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
        if nf > 0:
            for k in range(4):
                ff0[k] = ff[f_i, n, k]
        # ---- posture controller, evaluated once per step from the delayed error buffer
        if nt > 0:
            slot = n % ring
            qa = 0.0
            dqa = 0.0
            for k in range(4):
                qa += th[k]
                dqa += dth[k]
                ebuf[slot, k] = qt[t_i, n, k] - qa
                ebuf[slot, 4 + k] = dqt[t_i, n, k] - dqa
            if n == 0:
                for j in range(8):
                    ibuf[slot, j] = 0.0
            else:
                prev = (n - 1) % ring
                for j in range(8):
                    ibuf[slot, j] = ibuf[prev, j] + 0.5 * dt * (ebuf[prev, j] + ebuf[slot, j])
            b = n - Ds
            if b < 0:
                for k in range(4):
                    raw[k] = 0.0
            else:
                sb = b % ring
                has_prev = b >= 1
                sp = (b - 1) % ring
                a = b - W if W > 0 else 0
                if a < 0:
                    a = 0
                sa = a % ring
                for k in range(4):
                    acc = 0.0
                    for part in range(2):  # 0: q, 1: q̇
                        j = 4 * part + k
                        e = ebuf[sb, j]
                        integ = ibuf[sb, j] - (ibuf[sa, j] if a > 0 else 0.0)
                        de = (e - ebuf[sp, j]) if has_prev else 0.0
                        acc += G[3 * part, k] * e + G[3 * part + 1, k] * integ + G[3 * part + 2, k] * de
                    if use_k:  # full proportional matrices: every delayed error acts on component k
                        for i in range(4):
                            acc += Km[0, k, i] * ebuf[sb, i] + Km[1, k, i] * ebuf[sb, 4 + i]
                    raw[k] = acc
            if generalised:
                run = 0.0
                for k in range(3, -1, -1):
                    run += raw[k]
                    tpos[k] = run
            else:
                for k in range(4):
                    tpos[k] = raw[k]

        # ---- stage 1 at the grid point (also what is recorded)
        _rhs(th, dth, m0, ff0, tpos, Bs, use_mus, R, Rn, Rv, fmax, th_stand, P, inertia, bg, L,
             use_chair, H, kz, cx, cz, dd, tm, tv, fch, tch, wtau, wM, wq)
        for k in range(4):
            o_th[s, n, k] = th[k]
            o_dth[s, n, k] = dth[k]
            o_tmus[s, n, k] = tm[k]
            o_tpos[s, n, k] = tpos[k]
            o_tvis[s, n, k] = tv[k]
            o_tch[s, n, k] = tch[k]
            o_tff[s, n, k] = ff0[k]
        o_fch[s, n, 0] = fch[0]
        o_fch[s, n, 1] = fch[1]
        if n == n_samples - 1:
            break

        # ---- inputs at the next grid point and the half step (linear interpolation)
        if use_mus:
            for i in range(nmus):
                v = sc * act[a_i, n + 1, i]
                m1[i] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
                mh[i] = 0.5 * (m0[i] + m1[i])
        if nf > 0:
            for k in range(4):
                ff1[k] = ff[f_i, n + 1, k]
                ffh[k] = 0.5 * (ff0[k] + ff1[k])

        # ---- RK4 (T_POS held over the stages)
        for k in range(4):
            k_th[0, k] = dth[k]
            k_dd[0, k] = dd[k]
        for st in range(1, 4):
            h = 0.5 * dt if st < 3 else dt
            for k in range(4):
                y_th[k] = th[k] + h * k_th[st - 1, k]
                y_dth[k] = dth[k] + h * k_dd[st - 1, k]
            if st < 3:
                _rhs(y_th, y_dth, mh, ffh, tpos, Bs, use_mus, R, Rn, Rv, fmax, th_stand, P, inertia,
                     bg, L, use_chair, H, kz, cx, cz, dd, tm, tv, fch, tch, wtau, wM, wq)
            else:
                _rhs(y_th, y_dth, m1, ff1, tpos, Bs, use_mus, R, Rn, Rv, fmax, th_stand, P, inertia,
                     bg, L, use_chair, H, kz, cx, cz, dd, tm, tv, fch, tch, wtau, wM, wq)
            for k in range(4):
                k_th[st, k] = y_dth[k]
                k_dd[st, k] = dd[k]
        bad = -1
        reason = 1
        worst = -1.0
        for k in range(4):
            th[k] += dt / 6.0 * (k_th[0, k] + 2.0 * k_th[1, k] + 2.0 * k_th[2, k] + k_th[3, k])
            dth[k] += dt / 6.0 * (k_dd[0, k] + 2.0 * k_dd[1, k] + 2.0 * k_dd[2, k] + k_dd[3, k])
        for k in range(4):
            if not (math.isfinite(th[k]) and math.isfinite(dth[k])):
                bad = k
                break
        if bad < 0:
            for k in range(4):
                a_ = abs(dth[k])
                if a_ > vmax and a_ > worst:
                    worst = a_
                    bad = k
                    reason = 2
        if bad >= 0:
            o_joint[s] = bad
            o_reason[s] = reason
            o_nvalid[s] = n + 1
            break


@njit(cache=True, nogil=True)
def run_batch(th0, dth0, dt, n_samples, act, act_scale, ff, qt, dqt, gains, kmat, B, D, W, generalised,
              use_mus, R, Rn, Rv, fmax, th_stand, P, inertia, bg, L, use_chair, Hs, kz, cx, cz, vmax,
              o_th, o_dth, o_tmus, o_tpos, o_tvis, o_tch, o_fch, o_tff, o_nvalid, o_joint, o_reason):
    """All simulations of the batch, one after the other (the GIL is released: the caller runs
    chunks of simulations in threads)."""
    for s in range(th0.shape[0]):
        _integrate_one(s, th0, dth0, dt, n_samples, act, act_scale, ff, qt, dqt, gains, kmat, B, D, W,
                       generalised, use_mus, R, Rn, Rv, fmax, th_stand, P, inertia, bg, L,
                       use_chair, Hs, kz, cx, cz, vmax,
                       o_th, o_dth, o_tmus, o_tpos, o_tvis, o_tch, o_fch, o_tff, o_nvalid, o_joint, o_reason)
