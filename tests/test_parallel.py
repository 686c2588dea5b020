"""parallel.map_in_order (issue 25): a loop's results, first exception and warnings, in the
items' order, whatever order the threads finish in."""

from __future__ import annotations

import threading
import time
import warnings

import pytest

from sitstand_cli import parallel
from sitstand_cli.errors import SitstandError, SitstandWarning


def _slow_first(k: int) -> int:
    """Item 0 finishes last: the threads' order is the reverse of the items'."""
    time.sleep(0.2 if k == 0 else 0.0)
    warnings.warn(f"item {k}", SitstandWarning)
    return k * k


def test_results_and_warnings_in_the_items_order() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = parallel.map_in_order(_slow_first, range(4), threads=2)
    assert out == [0, 1, 4, 9]
    assert [str(w.message) for w in caught] == ["item 0", "item 1", "item 2", "item 3"]
    assert all(w.category is SitstandWarning for w in caught)


def test_the_first_exception_in_order_is_raised_and_later_items_dropped() -> None:
    def fn(k: int) -> int:
        time.sleep(0.2 if k == 1 else 0.0)  # item 3 fails first in time, item 1 first in order
        warnings.warn(f"item {k}", SitstandWarning)
        if k in (1, 3):
            raise SitstandError(f"bad {k}")
        return k

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(SitstandError, match="bad 1"):
            parallel.map_in_order(fn, range(5), threads=2)
    # as the loop: items 0 and 1 warned, then 1 raised; nothing after it is shown
    assert [str(w.message) for w in caught] == ["item 0", "item 1"]


def test_an_error_filter_raises_as_in_the_loop() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", SitstandWarning)
        with pytest.raises(SitstandWarning, match="item 0"):
            parallel.map_in_order(_slow_first, range(3), threads=2)


def test_other_threads_warnings_pass_through_and_the_hook_is_removed() -> None:
    before = warnings.showwarning
    seen: list[str] = []

    def fn(k: int) -> int:
        if k == 0:  # a thread that is not the map's warns while the map runs
            t = threading.Thread(target=warnings.warn, args=("outside", SitstandWarning))
            t.start()
            t.join()
        return k

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        inside = warnings.showwarning
        assert parallel.map_in_order(fn, range(3), threads=2) == [0, 1, 2]
        seen = [str(w.message) for w in caught]
        assert warnings.showwarning is inside  # the map's hook removed
    assert seen == ["outside"]
    assert warnings.showwarning is before


def test_one_thread_is_the_plain_loop_in_this_thread(monkeypatch) -> None:
    monkeypatch.setattr(parallel, "compute_threads", lambda: 1)
    names = parallel.map_in_order(lambda _: threading.current_thread().name, range(3))
    assert names == [threading.current_thread().name] * 3


def test_compute_threads_follows_numbas_thread_count() -> None:
    numba = pytest.importorskip("numba")
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)  # what sitstand run gives each subject of a single-threaded batch
        assert parallel.compute_threads() == 1
    finally:
        numba.set_num_threads(before)
    assert parallel.compute_threads() == before


def test_a_map_inside_a_map_runs_in_its_callers_thread() -> None:
    """The budget is taken by the outer map: an inner one is the plain loop (no oversubscription)."""
    def outer(k: int) -> list[bool]:
        me = threading.current_thread().name
        return [me == name for name in parallel.map_in_order(lambda _: threading.current_thread().name, range(3),
                                                              threads=2)]
    assert parallel.map_in_order(outer, range(2), threads=2) == [[True] * 3] * 2


def test_the_calls_see_the_callers_numpy_errstate() -> None:
    """numpy's errstate is a context variable: a worker thread would start from the defaults
    (a warning, not the caller's "raise" or "ignore")."""
    import numpy as np

    def divide(k: int) -> float:
        return float(np.divide(np.float64(k), np.float64(0.0)))

    with np.errstate(divide="raise"):
        with pytest.raises(FloatingPointError):
            parallel.map_in_order(divide, range(1, 4), threads=2)
    with np.errstate(divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("error")
        assert parallel.map_in_order(divide, [1, 2], threads=2) == [np.inf, np.inf]
