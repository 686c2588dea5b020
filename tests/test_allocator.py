"""glibc's allocator thresholds relaxed while a subject runs on a Dask worker (sitstand_cli.allocator)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from sitstand_cli import allocator, chain


class _FakeLibc:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def mallopt(self, param: int, value: int) -> int:
        self.calls.append(("mallopt", param, value))
        return 1

    def malloc_trim(self, pad: int) -> int:
        self.calls.append(("malloc_trim", pad))
        return 1


def test_thresholds_relaxed_inside_and_the_environments_put_back_after(monkeypatch) -> None:
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    libc = _FakeLibc()
    with allocator.relaxed_thresholds(libc) as changed:
        assert changed
        assert libc.calls == [("mallopt", -3, 32 * 2 ** 20), ("mallopt", -1, 64 * 2 ** 20)]
    # Dask's trim threshold back, glibc's default mmap threshold, the free memory returned
    assert libc.calls[2:] == [("mallopt", -1, 65536), ("mallopt", -3, 128 * 1024), ("malloc_trim", 0)]


def test_nested_and_concurrent_subjects_restore_once_at_the_last_exit(monkeypatch) -> None:
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "262144")
    libc = _FakeLibc()
    entered, release = threading.Barrier(2), threading.Event()

    def subject() -> None:
        with allocator.relaxed_thresholds(libc):
            entered.wait()
            release.wait()

    other = threading.Thread(target=subject)
    other.start()
    with allocator.relaxed_thresholds(libc):
        entered.wait()
        release.set()
        other.join()
        assert [c for c in libc.calls if c[0] == "malloc_trim"] == []  # the other's exit restored nothing
    assert libc.calls.count(("mallopt", -3, 32 * 2 ** 20)) == 1
    assert libc.calls[-2:] == [("mallopt", -3, 262144), ("malloc_trim", 0)]


def test_real_glibc_calls_leave_numpy_working() -> None:
    """On this machine's C library (skipped where it is not glibc): the calls are accepted and
    large temporaries still allocate and free inside and after."""
    if allocator._glibc() is None:
        pytest.skip("the C library is not glibc: relaxed_thresholds does nothing here")
    with allocator.relaxed_thresholds() as changed:
        assert changed
        a = np.ones((4096, 1024))
        assert float(a.sum()) == 4096 * 1024
    assert float(np.ones((1024, 1024)).sum()) == 1024 * 1024


def test_only_a_fixed_threshold_in_the_environment_turns_it_on(monkeypatch) -> None:
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    with chain._relaxed_allocator() as changed:
        assert changed is None  # contextlib.nullcontext: glibc's dynamic thresholds are left alone
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    assert isinstance(chain._relaxed_allocator(), type(allocator.relaxed_thresholds()))
