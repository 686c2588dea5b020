"""The compiled (numba) kernels made ready in a background thread while the chain's first steps run.

numba compiles a kernel at its first call and keeps the result on disk (``cache=True``, in the
package's ``__pycache__`` or ``$NUMBA_CACHE_DIR``). The first ``sitstand run`` after an install
therefore compiled the NMF kernel (at the first synergy step) and the simulation kernel (at
``simulate``) while the user waited, ~10–20 s in all; later runs load them from the cache
(~0.5 s per process). :func:`start` runs a tiny call of each kernel in a daemon thread when the
chain starts: the compile (or the cache load) then overlaps ingest, filter, segment-phases and
invdyn, which leave a core mostly idle, and the step that needs a kernel finds it compiled — or
waits only for the rest of a compile already under way (numba's compiler lock: a kernel is never
compiled twice). The tiny calls have the argument types of the chain's calls (C-contiguous
writable float64 arrays, the same flags), so they compile the very signatures the chain uses.

The thread only warms: it writes no file of ours, and an error in it is ignored (the step that
calls the kernel then meets the same error itself and reports it as usual).
"""

from __future__ import annotations

import threading

_lock = threading.Lock()
_thread: threading.Thread | None = None


def warm_nmf() -> None:
    """Compile (or load from the cache) the NMF kernel with the signature the chain calls. Needs
    NumPy and numba only: the editable install's build step (setup.py) calls it too."""
    import numpy as np

    from .synergies.nmf import nmf_best

    # one signature serves both C solvers (``c_solver`` is a runtime flag of the kernel)
    nmf_best(np.random.default_rng(0).random((1, 4, 12)), 2, restarts=1, threads=1)


def warm_simulate() -> None:
    """Compile (or load from the cache) the simulation kernel with the signature the chain calls."""
    import numpy as np

    try:
        from .simulate import numba_available, simulate
    except ImportError:  # pragma: no cover - the simulation's dependencies are part of the package
        return
    if numba_available():
        simulate(np.array([np.pi / 2, 0.0, 0.0, 0.0]), np.zeros(4), n_samples=3, engine="numba", warn=False)


def warm_kernels() -> None:
    """Call each compiled kernel once on a tiny problem (compiles it, or loads it from the cache)."""
    warm_nmf()
    warm_simulate()


def _run() -> None:
    try:
        warm_kernels()
    except Exception:  # noqa: BLE001 - see the module docstring: the real call reports it
        pass


def start() -> threading.Thread | None:
    """Start :func:`warm_kernels` in a daemon thread, once per process; None when numba is absent
    or it was started already. Returns the thread (``join`` waits for it)."""
    global _thread
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency; without it nothing compiles
        return None
    with _lock:
        if _thread is not None:
            return None
        _thread = threading.Thread(target=_run, name="sitstand-warm-kernels", daemon=True)
        _thread.start()
        return _thread
