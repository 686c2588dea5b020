"""A subject run on a Dask worker pauses the worker's statistical profiler (issue 25: it cost
15–20 % of a subject's CPU), and restarts it after; nothing changes outside a Dask worker."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitstand_cli import chain
from sitstand_cli.chain import ChainOptions, SubjectOutcome

distributed = pytest.importorskip("distributed", reason="dask.distributed is an optional extra")


def _profiler_running() -> bool:
    return distributed.get_worker().periodic_callbacks["profile"].is_running()


def _inside_and_after() -> tuple[bool, bool, bool]:
    before = _profiler_running()
    with chain._dask_profiler_paused():
        inside = _profiler_running()
        with chain._dask_profiler_paused():  # a second subject on the same worker (nthreads > 1)
            pass
        still = _profiler_running()  # the first one still runs: still paused
    return before, inside, still


@pytest.fixture
def cluster():
    """One in-process worker (its objects visible here), with the profiler on (the default)."""
    import dask

    with dask.config.set({"distributed.worker.profile.enabled": True}), \
            distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                     dashboard_address=":0") as cl, distributed.Client(cl) as client:
        yield cl, client


def test_the_profiler_is_paused_while_a_subject_runs_and_restarted_after(cluster) -> None:
    cl, client = cluster
    assert client.submit(_inside_and_after, pure=False).result() == (True, False, False)
    assert client.submit(_profiler_running, pure=False).result()  # restarted when the last ended


def test_a_subject_task_runs_with_the_profiler_paused(cluster, monkeypatch, tmp_path: Path) -> None:
    """The batch's task (chain._subject_task, what run_batch submits) runs the chain unsampled."""
    cl, client = cluster
    seen: list[bool] = []

    def fake_run_subject(subject, out, options, event):
        seen.append(_profiler_running())
        return SubjectOutcome(subject=Path(subject).name, dataset=str(out), ok=True)

    monkeypatch.setattr(chain, "run_subject", fake_run_subject)  # the worker runs in this process
    from dataclasses import asdict

    args = (str(tmp_path / "s1"), str(tmp_path / "out"), asdict(ChainOptions(report=False)), None)
    assert client.submit(chain._subject_task, args, pure=False).result()["ok"]
    assert seen == [False]
    assert client.submit(_profiler_running, pure=False).result()


def test_nothing_to_pause_outside_a_dask_worker() -> None:
    with chain._dask_profiler_paused():
        assert chain._dask_profile_callback() is None
