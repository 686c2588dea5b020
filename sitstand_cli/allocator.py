"""glibc's allocator thresholds while a subject runs on a Dask worker (issue 25).

A Dask nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``
(``distributed.nanny.pre-spawn-environ``), so that a worker gives freed memory back to the
system at once. Setting a threshold by hand also switches off glibc's *dynamic* mmap threshold
(which otherwise rises to 32 MiB as large blocks are freed), so every block above 128 KiB —
most of the chain's temporary arrays — is a fresh ``mmap`` whose pages fault in on first touch
and an ``munmap`` when freed. Measured on the 2 × 150 s bench subject in a 1-worker
``LocalCluster``: segment-phases 1.7 s and invdyn 3.4 s against 1.0 s and 1.5 s without the
setting, 3.3–3.7 s of system time against 0.7–1.1 s (docs/batch.md).

:func:`relaxed_thresholds` sets the thresholds glibc's dynamic rule reaches on its own (mmap
32 MiB, trim 64 MiB) while one or more subjects run in this process, then puts back the
environment's (or glibc's default) and returns the freed memory to the system
(``malloc_trim(0)``): the worker keeps its small footprint between subjects. Nothing happens
where the C library is not glibc.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import threading
from collections.abc import Iterator
from typing import Any

#: ``mallopt`` parameters (glibc's malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

#: glibc's defaults (64-bit) and the values its dynamic rule reaches: the mmap threshold rises to
#: ``DEFAULT_MMAP_THRESHOLD_MAX`` (32 MiB) and the trim threshold follows at twice it.
_DEFAULT_BYTES = 128 * 1024
RELAXED_MMAP_BYTES = 32 * 1024 * 1024
RELAXED_TRIM_BYTES = 64 * 1024 * 1024

_LOCK = threading.Lock()
_ACTIVE = [0]  # subjects running inside relaxed_thresholds in this process


def _glibc() -> Any | None:
    """The process's C library if it is glibc (``mallopt`` and ``malloc_trim``), else None."""
    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):
            return None
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        return libc
    except (OSError, AttributeError):
        return None


def _environment_bytes(name: str) -> int:
    """The threshold the environment sets (``MALLOC_TRIM_THRESHOLD_``, ``MALLOC_MMAP_THRESHOLD_``),
    or glibc's default when it sets none or something that is not a number."""
    try:
        return int(os.environ[name])
    except (KeyError, ValueError):
        return _DEFAULT_BYTES


@contextlib.contextmanager
def relaxed_thresholds(libc: Any | None = None) -> Iterator[bool]:
    """glibc's mmap and trim thresholds at :data:`RELAXED_MMAP_BYTES` / :data:`RELAXED_TRIM_BYTES`
    while the block runs (nested or from several threads: from the first entry to the last exit),
    then the environment's put back and the free memory returned to the system. Yields whether
    the thresholds were changed (False where the C library is not glibc). ``libc``: for tests."""
    libc = _glibc() if libc is None else libc
    if libc is None:
        yield False
        return
    with _LOCK:
        _ACTIVE[0] += 1
        if _ACTIVE[0] == 1:
            libc.mallopt(_M_MMAP_THRESHOLD, RELAXED_MMAP_BYTES)
            libc.mallopt(_M_TRIM_THRESHOLD, RELAXED_TRIM_BYTES)
    try:
        yield True
    finally:
        with _LOCK:
            _ACTIVE[0] -= 1
            if _ACTIVE[0] == 0:
                libc.mallopt(_M_TRIM_THRESHOLD, _environment_bytes("MALLOC_TRIM_THRESHOLD_"))
                libc.mallopt(_M_MMAP_THRESHOLD, _environment_bytes("MALLOC_MMAP_THRESHOLD_"))
                libc.malloc_trim(0)
