"""SPEC §4's events measured on the noise-free motion (:func:`measure_events`, refined to
1e-10 s) and their placement: each repetition's anchors shifted until the measured phase starts
fall on the drawn ones (:func:`_place_events`, :func:`_place_reachable`), the draws from the
paper (:func:`_draw_phases`)."""

from __future__ import annotations

import numpy as np
from scipy import optimize

from sitstand_cli.errors import SitstandError
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

from ._common import P1_M_S, P2_N, P4_M_S, PAPER_PHASES_S, WINDOW_HALF_S
from .motion import _Motion, _Rep


# ============================================================================================
# SPEC §4 events on the noise-free signals


def _signals(motion: _Motion, t: np.ndarray, seg: SegmentParams, chair: sk.ChairParams) -> dict:
    th, dth, _ = motion.state(t)
    v = sk.joint_velocities(th, dth, seg)
    return {
        "shoulder_vx": v[:, 4, 0],
        "shoulder_vz": v[:, 4, 1],
        "knee_x": sk.joint_positions(th, seg)[:, 1, 0],
        "seat_fz": sk.chair_force(th, dth, seg, chair)[:, 1],
    }


def _scalar(motion, seg, chair, key):
    return lambda tt: float(_signals(motion, np.array([tt]), seg, chair)[key][0])


def _refine_crossing(f, t_lo: float, t_hi: float) -> float:
    """Root of f in [t_lo, t_hi] (sign change), to 1e-10 s.

    Solved for the offset from ``t_lo``: the solvers' relative tolerances then act on a
    millisecond, not on the absolute time (1e-12 × 1800 s would be 2 ns)."""
    return t_lo + float(optimize.brentq(lambda u: f(t_lo + u), 0.0, t_hi - t_lo, xtol=1e-12, rtol=1e-12))


def _refine_maximum(f, t_lo: float, t_mid: float, t_hi: float) -> float:
    """Maximum of f in [t_lo, t_hi] (bracketed by t_mid), to 1e-10 s.

    Bounded Brent stops at sqrt(eps)·|x| + xatol, so the offset from ``t_mid`` is searched, not
    the absolute time: at t = 944 s sqrt(eps)·t is 14 µs, and the anchors of a long recording's
    repetitions never converged to 1 µs ("phase times did not converge")."""
    res = optimize.minimize_scalar(lambda u: -f(t_mid + u), bounds=(t_lo - t_mid, t_hi - t_mid),
                                   method="bounded", options={"xatol": 1e-10})
    return float(t_mid + res.x)


def measure_events(motion: _Motion, seg: SegmentParams, chair: sk.ChairParams, t_guess: float,
                   dt: float = 1e-3) -> np.ndarray | None:
    """Absolute times of the phase 1–4 starts of the sit-to-stand whose seat-off is near
    ``t_guess``, by SPEC §4's definitions on the noise-free signals (None when not found)."""
    t = np.arange(t_guess - 2.0, t_guess + 2.0 + dt / 2, dt)
    sig = _signals(motion, t, seg, chair)
    fz = sig["seat_fz"]
    # seat-off: the seat force falls below p2 after having carried load (first, near t_guess)
    near = np.abs(t - t_guess) <= 0.8
    down = np.flatnonzero((fz[:-1] >= P2_N) & (fz[1:] < P2_N) & near[1:])
    if down.size == 0:
        return None
    i = down[np.argmin(np.abs(t[down] - t_guess))]
    ts = _refine_crossing(lambda x: _scalar(motion, seg, chair, "seat_fz")(x) - P2_N, t[i], t[i + 1])
    # phase 1: last rise of the forward shoulder velocity above p1 before seat-off
    vx = sig["shoulder_vx"]
    up = np.flatnonzero((vx[:-1] <= P1_M_S) & (vx[1:] > P1_M_S) & (t[1:] <= ts))
    if up.size == 0:
        return None
    j = up[-1]
    t1 = _refine_crossing(lambda x: _scalar(motion, seg, chair, "shoulder_vx")(x) - P1_M_S, t[j], t[j + 1])
    # phase 3: the knee's forward position is largest after seat-off (within the window)
    win = (t >= ts) & (t <= ts + WINDOW_HALF_S)
    k = np.flatnonzero(win)[np.argmax(sig["knee_x"][win])]
    if k in (np.flatnonzero(win)[0], np.flatnonzero(win)[-1]):
        return None
    t3 = _refine_maximum(_scalar(motion, seg, chair, "knee_x"), t[k - 1], t[k], t[k + 1])
    # phase 4: the vertical shoulder velocity falls to p4 after phase 3
    vz = sig["shoulder_vz"]
    dn = np.flatnonzero((vz[:-1] > P4_M_S) & (vz[1:] <= P4_M_S) & (t[:-1] >= t3))
    if dn.size == 0:
        return None
    m = dn[0]
    t4 = _refine_crossing(lambda x: _scalar(motion, seg, chair, "shoulder_vz")(x) - P4_M_S, t[m], t[m + 1])
    return np.array([t1, ts, t3, t4])


# ============================================================================================
# event placement


#: Starting offsets of the anchors from the drawn event times, s (typical converged values).
_ANCHOR_START_S = np.array([0.04, 0.025, -0.05, 0.0])


def _place_events(rep: _Rep, build, seg: SegmentParams, chair: sk.ChairParams,
                  tol_s: float = 1e-6, max_iter: int = 30) -> np.ndarray:
    """Shift the anchors of ``rep`` until SPEC §4's events on the noise-free motion
    ``build()`` fall on the drawn times (damped Newton, finite-difference Jacobian, steps
    limited to 50 ms). Returns the measured absolute event times."""
    target = rep.seat_off_s - WINDOW_HALF_S + rep.drawn
    rep.anchors = target.copy()

    def events(anchors):
        rep.anchors = anchors
        return measure_events(build(), seg, chair, anchors[1])

    anc = target + _ANCHOR_START_S
    ev = events(anc.copy())
    for _ in range(max_iter):
        if ev is None:
            raise SitstandError("synthetic repetition: SPEC §4 events not found on the designed motion")
        err = target - ev
        if np.max(np.abs(err)) < tol_s:
            break
        J = np.empty((4, 4))
        for k in range(4):
            d = np.zeros(4)
            d[k] = 1e-4
            e = events(anc + d)
            J[:, k] = (e - ev) / 1e-4 if e is not None else np.eye(4)[:, k]
        try:
            step = np.linalg.solve(J, err)
        except np.linalg.LinAlgError:
            step = err
        step *= min(1.0, 0.05 / max(np.max(np.abs(step)), 1e-12))
        for _ in range(8):  # backtrack where an event disappears (e.g. no knee excursion)
            ev_new = events((anc + step).copy())
            if ev_new is not None:
                break
            step *= 0.5
        anc = anc + step
        ev = ev_new
    else:
        raise SitstandError(f"synthetic repetition: phase times did not converge (error {np.max(np.abs(err)):.2g} s)")
    rep.anchors = anc
    return ev


#: Retargeting of a phase 3 the body cannot reach (:func:`_place_reachable`): step, s, and the
#: latest phase 3 tried (window time, s; the clip's upper end).
_RETARGET = {"step_s": 0.01, "p3_max_s": 1.55}  # = _PHASE_CLIP["p3"][1] (defined further down)


def _place_reachable(rep: _Rep, build, seg: SegmentParams, chair: sk.ChairParams) -> tuple[np.ndarray, dict | None]:
    """:func:`_place_events`, and where the body's designed motion cannot reach the drawn phase
    3 (the anchors do not converge or an event disappears; e.g. seed 3's 1.60 m female body
    with the hip at −0.24 m × s needed its knee's most forward point ≥ 0.41 s after seat-off,
    not the clip's 0.40 s), phase 3 is
    moved later in 10 ms steps up to the clip's 1.55 s, phase 4 with it (kept ≥ phase 3 +
    0.40 s). Returns the measured event times and the retarget (None when the draw was
    reached; else the paper draw and the target used, both window time). The reference body
    reaches every draw: its output is that of the plain placement."""
    paper = rep.drawn.copy()
    first_error = None
    while True:
        try:
            ev = _place_events(rep, build, seg, chair)
        except SitstandError as exc:
            first_error = first_error or exc
            t3 = float(rep.drawn[2]) + _RETARGET["step_s"]
            if t3 > _RETARGET["p3_max_s"] + 1e-9:
                raise SitstandError(f"{first_error} (also with phase 3 moved up to {_RETARGET['p3_max_s']:.2f} s "
                                    f"in the window)") from None
            t4 = min(max(float(rep.drawn[3]), t3 + _PHASE_CLIP["p4_after_p3"]), _PHASE_CLIP["p4_max"])
            rep.drawn = np.array([rep.drawn[0], rep.drawn[1], t3, t4])
            continue
        if first_error is None:
            return ev, None
        return ev, {"paper_draw_s": [float(x) for x in paper], "target_s": [float(x) for x in rep.drawn],
                    "reason": str(first_error)}


#: Clipping of the drawn phase starts (window time, s), see _draw_phases.
_PHASE_CLIP = {"p1": (0.15, 0.45), "p3": (1.40, 1.55), "p4_after_p3": 0.40, "p4_max": 1.95}


def _draw_phases(rng: np.random.Generator) -> np.ndarray:
    """Window-relative phase starts drawn from the paper (PAPER_PHASES_S), clipped to what the
    designed motion can do within the default muscles (docs/synth.md): phase 1 to
    [0.15, 0.45] s, phase 3 to [1.40, 1.55] s (the knee's forward excursion after seat-off
    needs ≥ 0.4 s), phase 4 to [t3 + 0.40, 1.95] s (the extension after the knee's most
    forward point needs ≥ 0.4 s; the paper's 0.28 s mean would need several times the knee
    and ankle capacity). A body that cannot reach the drawn phase 3 gets it later
    (:func:`_place_reachable`)."""
    (m1, s1), _, (m3, s3), (m4, s4) = PAPER_PHASES_S
    t1 = float(np.clip(rng.normal(m1, s1), *_PHASE_CLIP["p1"]))
    t3 = float(np.clip(rng.normal(m3, s3), *_PHASE_CLIP["p3"]))
    t4 = float(np.clip(rng.normal(m4, s4), t3 + _PHASE_CLIP["p4_after_p3"], _PHASE_CLIP["p4_max"]))
    return np.array([t1, 1.0, t3, t4])
