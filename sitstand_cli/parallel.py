"""Independent pieces of a step's work on the process's compute threads (issue 25).

The chain's first steps are single-threaded numpy/scipy code, and their pieces (a recording, a
repetition) do not depend on each other. numpy's and scipy's loops release the GIL, so
:func:`map_in_order` runs the pieces on a few threads and gives their results back in order,
**as a serial loop would**: the same calls on the same arrays (so the same numbers bit for bit),
the same results in the same order, the first exception in the items' order raised (the items
after it are dropped, as a loop would never have run them), and the warnings each call issued
shown in the calling thread in the items' order, after every call has returned — the same
warnings in the same order as the loop, whatever order the threads ran in.

How many threads: :func:`compute_threads`, the compute-thread budget ``sitstand run`` gives a
subject (numba's thread count, which ``chain._threads`` / ``_worker_init`` set: 1 for each
subject of a batch of single-threaded subjects), else the CPUs this process may run on — the
rule the report's render workers follow (``figpool.render_workers``).

The calls must not enter ``warnings.catch_warnings`` (it swaps process-wide state, so it is not
thread-safe): the step does that around the map, not inside the pieces.
"""

from __future__ import annotations

import contextvars
import os
import sys
import threading
import warnings
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

_local = threading.local()  # .sink: the warnings of the call this worker thread is running


def _trim() -> None:
    """The memory the worker threads freed given back to the system (glibc's ``malloc_trim``):
    each thread allocates from its own arena, which keeps what it freed, so without this every
    map would leave its threads' temporaries resident and the chain's later peak that much
    higher."""
    from .allocator import _glibc

    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)


def compute_threads() -> int:
    """The compute threads this process was given: numba's thread count when numba is loaded
    (``sitstand run`` sets it per subject), else the CPUs this process may run on."""
    numba = sys.modules.get("numba")
    # not while another thread is still importing it (the chain's warm-up thread): its thread
    # count would wait for that import; then nothing has set it yet either (``sitstand run`` and
    # a batch's workers import numba before the subject runs)
    if numba is not None and not getattr(getattr(numba, "__spec__", None), "_initializing", False):
        try:
            return max(1, int(numba.get_num_threads()))
        except Exception:  # noqa: BLE001 - numba still importing (the warm-up thread) or odd: the CPUs
            pass
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def map_in_order(fn: Callable[[T], R], items: Iterable[T], threads: int | None = None) -> list[R]:
    """``[fn(x) for x in items]`` on up to ``threads`` threads (default :func:`compute_threads`),
    with the loop's results, first exception and warnings (module doc)."""
    items = list(items)
    n = min(len(items), compute_threads() if threads is None else max(1, int(threads)))
    if getattr(_local, "sink", None) is not None:  # inside a map's call: the threads are taken
        n = 1
    if n <= 1:
        return [fn(x) for x in items]
    sinks: list[list[tuple[Any, ...]]] = [[] for _ in items]
    # each call in a copy of the caller's context: its context variables (numpy's errstate among
    # them) as in the loop, not a new thread's defaults
    contexts = [contextvars.copy_context() for _ in items]

    def call(k: int) -> R:
        _local.sink = sinks[k]
        try:
            return contexts[k].run(fn, items[k])
        finally:
            _local.sink = None

    previous = warnings.showwarning

    def show(message: Any, category: Any, filename: str, lineno: int, file: Any = None, line: Any = None) -> None:
        sink = getattr(_local, "sink", None)
        if sink is None:  # another thread's warning: as before
            previous(message, category, filename, lineno, file, line)
        else:
            sink.append((message, category, filename, lineno, file, line))

    warnings.showwarning = show  # the filters still act in the worker ("error" raises there)
    try:
        with ThreadPoolExecutor(max_workers=n, thread_name_prefix="sitstand-map") as pool:
            futures = [pool.submit(call, k) for k in range(len(items))]
            outcomes: list[tuple[bool, Any]] = []
            try:
                for fut in futures:
                    try:
                        outcomes.append((True, fut.result()))
                    except Exception as exc:  # noqa: BLE001 - raised below, in the loop's order
                        outcomes.append((False, exc))
            except BaseException:  # Ctrl-C while waiting: the pieces not started are not run
                for fut in futures:
                    fut.cancel()
                raise
    finally:
        if warnings.showwarning is show:
            warnings.showwarning = previous
        _trim()
    results: list[R] = []
    for sink, (ok, value) in zip(sinks, outcomes):
        for w in sink:
            previous(*w)
        if not ok:
            raise value
        results.append(value)
    return results
