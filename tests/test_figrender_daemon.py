"""The report draws its figures in its own process inside a daemonic process (a Dask worker of a
LocalCluster: ``distributed.worker.daemon`` is on by default), which may not start processes."""

from __future__ import annotations

import multiprocessing


def _workers(queue) -> None:
    from sitstand_cli.figrender import report_workers

    queue.put(report_workers())


def test_report_workers_is_none_in_a_daemonic_process():
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    for daemon in (True, False):
        p = ctx.Process(target=_workers, args=(queue,), daemon=daemon)
        p.start()
        got = queue.get(timeout=120)
        p.join(timeout=60)
        if daemon:
            assert got == 0  # no worker: the report draws every figure itself
        else:
            assert 0 <= got <= 1
