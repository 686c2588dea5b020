"""Glue to the compiled engine (:mod:`sitstand_cli.simulate._simkernel`, numba): kernel arguments from a
:class:`_Problem`, and the batch split over threads."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from sitstand_cli.constants import GRAVITY_M_S2, MUSCLES
from sitstand_cli.model import muscles as mu
from sitstand_cli.model import skeleton as sk
from sitstand_cli.model.segments import SegmentParams

from .problem import _empty_outputs, _Problem

try:  # the compiled kernel is optional: without numba the reference engine runs (slowly)
    from . import _simkernel
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _simkernel = None


def numba_available() -> bool:
    """True when the compiled kernel can be used (numba importable)."""
    return _simkernel is not None


def _coefficients(seg: SegmentParams):
    L, Lg, m = seg.length_m, seg.com_m, seg.mass_kg
    C = np.tril(np.broadcast_to(L, (4, 4)), -1) + np.diag(Lg)
    P = C.T @ (m[:, None] * C)
    return np.ascontiguousarray(P), GRAVITY_M_S2 * (m @ C)


def _muscle_arrays(mp: mu.MuscleParams | None):
    if mp is None:
        z = np.zeros((4, len(MUSCLES)))
        return False, z, z, z, np.ones(len(MUSCLES))
    R = np.ascontiguousarray(mp.moment_arm_m, dtype=float)
    return True, R, np.ascontiguousarray(R / mp.length_m), np.ascontiguousarray(R / (10.0 * mp.length_m)), \
        np.ascontiguousarray(mp.fmax_n, dtype=float)


def _kernel_args(p: _Problem) -> list[tuple[Any, bool]]:
    """The compiled kernel's arguments after (th0, dth0, dt, T), in order, each with a flag:
    True when its first axis runs over the S simulations (so a chunk of simulations slices it)."""
    P, bg = _coefficients(p.seg)
    use_mus, R, Rn, Rv, fmax = _muscle_arrays(p.mp)
    ch = p.chair or sk.ChairParams()
    S = p.S
    # writable C arrays throughout: numba compiles (and caches) one signature per readonly-ness
    return [
        (_w(p.act), p.act.shape[0] == S), (_w(p.act_scale), True), (_w(p.ff), p.ff.shape[0] == S),
        (_w(p.qt), p.qt.shape[0] == S), (_w(p.dqt), p.dqt.shape[0] == S), (_w(p.gains), True),
        (_w(p.kmat), p.kmat.shape[0] == S),
        (_w(p.B), True), (_w(p.D, np.int64), True), (int(p.W), False), (bool(p.generalised), False),
        (use_mus, False), (_w(R), False), (_w(Rn), False), (_w(Rv), False), (_w(fmax), False),
        (_w(mu.THETA_STAND), False), (_w(P), False), (_w(p.seg.inertia_kgm2), False), (_w(bg), False),
        (_w(p.seg.length_m), False), (p.chair is not None, False), (_w(p.H), True),
        (float(ch.k_z_n_per_m), False), (float(ch.c_x_ns_per_m), False), (float(ch.c_z_ns_per_m), False),
        (float(p.vmax), False),
    ]


def _w(x, dtype=np.float64) -> np.ndarray:
    return np.require(x, dtype=dtype, requirements=("C", "W", "A"))


def _n_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _run_numba(p: _Problem, threads: int | None = None) -> dict[str, np.ndarray]:
    """Compiled engine: the simulations are split into contiguous chunks, one per thread (the
    kernel releases the GIL); each chunk is integrated by the same serial kernel, so a
    simulation's result does not depend on the batch it is in."""
    o = _empty_outputs(p.S, p.T)
    th0, dth0 = _w(p.th0), _w(p.dth0)
    args = _kernel_args(p)
    names = ("theta", "dtheta", "tmus", "tpos", "tvis", "tch", "fch", "tff", "n_valid", "joint", "reason")
    outs = [o[k] for k in names]

    def chunk(lo: int, hi: int) -> None:
        a = [x[lo:hi] if batched else x for x, batched in args]
        _simkernel.run_batch(th0[lo:hi], dth0[lo:hi], float(p.dt), int(p.T), *a, *(x[lo:hi] for x in outs))

    n = min(p.S, threads or _n_threads())
    if n <= 1:
        chunk(0, p.S)
    else:
        edges = np.linspace(0, p.S, n + 1).round().astype(int)
        with ThreadPoolExecutor(max_workers=n) as pool:
            list(pool.map(chunk, edges[:-1], edges[1:]))
    return o
