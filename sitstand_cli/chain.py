"""The whole chain for one subject, and batches of subjects (``sitstand run``).

Per subject: ingest → filter → segment-phases → invdyn (average and every repetition) →
extract-synergies of the EMG windows and of invdyn's m' → simulate (driven by the m'
synergies, as the paper) → report. A step whose inputs the subject lacks is skipped with one
reason (:func:`absent_inputs`): without EMG the EMG synergies; without markers, body mass/height
or force (an EMG-only subject) invdyn, the m' synergies and simulate. Each step skips itself when its parameters and input hashes
are those of its last run (see :mod:`sitstand_cli.steps`), so changing one parameter redoes
that step and whatever depends on its outputs, nothing else.

Subjects are independent: a batch runs them one at a time per worker (memory does not grow with
the number of subjects), in this process or in a pool of processes, or as tasks on a Dask
distributed cluster (``scheduler``). ``workers`` is the number of cores the run may use
(:func:`plan_workers`). A failing subject is reported and the others go on.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from . import steps
from .errors import SitstandError, SitstandWarning
from .io.subject import SUBJECT_FILE

#: The steps in order (names as shown in progress and in the manifest), as declared in
#: :data:`sitstand_cli.steps.STEPS`.
STEPS: tuple[str, ...] = tuple(spec.name for spec in steps.STEPS)

Event = Callable[[str, str, str, float], None]  # (subject, step, status, elapsed_s)


@dataclass
class ChainOptions:
    """Step parameters for a run: one mapping per ``--config`` table (the keys of that step's
    parameters), in the field named by the table's last word ([segment-phases] → ``phases``)."""

    filter: dict[str, Any] = field(default_factory=dict)
    phases: dict[str, Any] = field(default_factory=dict)
    invdyn: dict[str, Any] = field(default_factory=dict)
    synergies: dict[str, Any] = field(default_factory=dict)
    simulate: dict[str, Any] = field(default_factory=dict)
    group: dict[str, Any] = field(default_factory=dict)  # [group]: run --group's cohort analysis (GroupParams)
    report: bool = True
    force: bool = False
    allow_implausible: bool = False  # ingest: accept a body mass / height outside the human range
    config_source: str = ""  # the config file, named in errors about its values

    @classmethod
    def from_config(cls, config: dict[str, Any], source: str) -> "ChainOptions":
        from .guard import check_config_tables

        check_config_tables(config, source, steps.CONFIG_TABLES)
        return cls(**{_field(k): dict(v) for k, v in config.items()}, config_source=source)

    def step_params(self) -> dict[str, Any]:
        """Each step's parameter object: these options applied to its chain values
        (:attr:`sitstand_cli.steps.StepSpec.chain_params`). A key that is not a parameter of its
        step, or a value its ``check`` refuses, is a SitstandError naming it."""
        where = f"{self.config_source} " if self.config_source else ""
        out: dict[str, Any] = {}
        for spec in steps.STEPS:
            if spec.params is None:
                continue
            source = f"{where}[{spec.config_table}]"
            params = spec.chain_params(getattr(self, _field(spec.config_table)), source)
            try:
                getattr(params, "check", lambda: None)()
            except SitstandError as exc:
                raise SitstandError(f"{source}: {exc}" if where else str(exc)) from None
            out[spec.name] = params
        return out

    def check(self) -> None:
        """Stop a run with a mistyped key before any subject starts."""
        self.step_params()
        self.group_params()

    def group_params(self) -> Any:
        """The [group] table as the cohort analysis' parameters (checked; docs/group.md)."""
        from .group import GroupParams

        where = f"{self.config_source} " if self.config_source else ""
        return GroupParams().with_overrides(self.group, f"{where}[group]")


@dataclass
class SubjectOutcome:
    """What happened to one subject."""

    subject: str
    dataset: str
    ok: bool
    steps: dict[str, str] = field(default_factory=dict)     # step -> "done" / "up to date" / "failed"
    elapsed_s: dict[str, float] = field(default_factory=dict)
    results: dict[str, Any] = field(default_factory=dict)    # chosen N, repetitions, verdict…
    error: str = ""
    warnings: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)   # step -> why its inputs are absent


def find_subjects(paths: list[Path]) -> list[Path]:
    """Subject folders among ``paths``: a folder with a subject file, or a folder of such folders.

    Each is resolved (symbolic links followed, ``..`` removed): the dataset is named after the real
    folder, and a subject reached twice (two links to it, a link beside its target, a folder given
    twice) is run once, with one warning naming the paths that led to it."""
    found: list[Path] = []
    given: dict[Path, list[str]] = {}
    for p in map(Path, paths):
        if (p / SUBJECT_FILE).is_file():
            entries = [p]
        elif p.is_dir():
            entries = sorted(d for d in p.iterdir() if (d / SUBJECT_FILE).is_file())
            if not entries:
                raise SitstandError(f"{p}: neither a subject folder (no {SUBJECT_FILE}) nor a folder of subject folders")
        else:
            from .guard import broken_path_reason

            raise SitstandError(f"{p}: {broken_path_reason(p) or 'subject folder not found'}")
        for entry in entries:
            real = entry.resolve()
            if real not in given:
                found.append(real)
            given.setdefault(real, []).append(str(entry))
    for real, ways in given.items():
        if len(ways) > 1:
            warnings.warn(f"{real}: one subject given {len(ways)} times ({', '.join(ways)}); run once",
                          SitstandWarning, stacklevel=2)
    names = [f.name for f in found]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        both = [str(f) for f in found if f.name == dup[0]]
        raise SitstandError(f"two subject folders share the name {dup[0]!r} ({both[0]}, {both[1]}): "
                            f"their datasets would collide")
    return found


def run_subject(subject_dir: Path, out_dir: Path, options: ChainOptions | None = None,
                event: Event | None = None) -> SubjectOutcome:
    """Run the chain for one subject into ``out_dir/<subject folder name>``; never raises for a
    problem with the subject (the outcome says what failed). A bad option raises SitstandError
    before any step runs."""
    options = options or ChainOptions()
    subject_dir, out_dir = Path(subject_dir), Path(out_dir)
    name = subject_dir.name
    dataset = out_dir / name
    outcome = SubjectOutcome(subject=name, dataset=str(dataset), ok=False)
    notify = event or (lambda *a: None)
    f = options.force

    p = options.step_params()
    from . import warm

    warm.start()  # the numba kernels compile (first run) or load in the background (issue 25)

    def call(spec: steps.StepSpec) -> Callable[[], Any]:
        if spec.name == "ingest":  # the only step that reads the subject folder
            return lambda: spec.run(subject_dir, dataset, force=f, allow_implausible=options.allow_implausible)
        if spec.params is None:
            return lambda: spec.run(dataset, force=f)
        return lambda: spec.run(dataset, p[spec.name], force=f)

    plan = [(spec.name, call(spec)) for spec in steps.STEPS if options.report or spec.name != "report"]
    from .io.lock import dataset_lock

    with contextlib.ExitStack() as hold:
        try:  # one run per dataset: a second one stops here, before any work
            hold.enter_context(dataset_lock(dataset, create=True))
        except SitstandError as exc:
            outcome.error = str(exc)
            notify(name, "ingest", "failed", 0.0)
            return outcome
        return _run_plan(plan, outcome, dataset, notify)


def _run_plan(plan: list[tuple[str, Callable[[], Any]]], outcome: SubjectOutcome, dataset: Path,
              notify: Event) -> SubjectOutcome:
    with contextlib.ExitStack() as hold:  # the report's render workers, when started early
        return _run_steps(plan, outcome, dataset, notify, hold)


def _start_render_workers(hold: contextlib.ExitStack) -> None:
    """Start the report's figure-drawing processes now (:func:`sitstand_cli.figpool.started_pool`,
    as many as the report would start: 1 on two compute threads): their start-up then uses the
    core that the single-threaded steps before the synergies leave idle, instead of the report's time."""
    from .figpool import report_workers, started_pool  # without matplotlib: the workers load it

    workers = report_workers()
    if workers > 0:
        try:
            hold.enter_context(started_pool(workers))
        except Exception:  # noqa: BLE001 - e.g. no process can be started: the report starts its own or draws here
            pass


#: Steps of the chain that need what a subject may lack, and what: EMG, or markers + body + force.
_NEEDS_EMG = ("extract-synergies:emg",)
_NEEDS_BODY = ("invdyn",)


def absent_inputs(dataset: Path) -> dict[str, str]:
    """The chain's steps whose inputs the ingested subject lacks, with the reason (one line each):
    no EMG → the EMG synergies; no markers, no body mass/height or no force → invdyn; and every
    step that needs a skipped step's outputs (the m′ synergies, simulate; :attr:`StepSpec.needs`)."""
    from .io.store import load_manifest
    from .steps._common import missing_body

    m = load_manifest(dataset)
    if not isinstance(m.get("recordings"), dict):  # not a subject's ingest: nothing known to be absent
        return {}
    recs = [r for r in m["recordings"].values() if r.get("role") in ("sts", "bare")]
    has = {s: any(s in r.get("streams", []) for r in recs) for s in ("emg", "markers", "force")}
    skip: dict[str, str] = {}
    if not has["emg"]:
        why = ("the subject file maps no EMG channel ([emg] is empty)" if not (m.get("subject") or {}).get("emg_map")
               else "no sit-to-stand recording has EMG")
        skip.update({s: f"no EMG: {why}" for s in _NEEDS_EMG})
    body = missing_body(m)
    why_dyn = ("no markers in the recordings; inverse dynamics needs the joint angles" if not has["markers"]
               else f"no {' and '.join(body)} in subject.toml; inverse dynamics needs the body" if body
               else "no seat or foot force in the recordings; inverse dynamics needs one" if not has["force"]
               else None)
    if why_dyn:
        skip.update({s: why_dyn for s in _NEEDS_BODY})
    for spec in steps.STEPS:  # in chain order: what a skipped step would have written is absent too
        gone = [n for n in spec.needs if n in skip]
        if spec.name not in skip and gone:
            skip[spec.name] = f"needs the outputs of {gone[0]}, skipped: {skip[gone[0]].split(': ', 1)[-1]}"
    return skip


def _record_skipped(dataset: Path, skipped: dict[str, str]) -> None:
    """The skipped steps and their reasons in the manifest (``chain_skipped``), for the report."""
    from .io.store import load_manifest, save_manifest

    m = load_manifest(dataset)
    if m.get("chain_skipped", {}) != skipped:
        m["chain_skipped"] = dict(skipped)
        save_manifest(dataset, m)


def _run_steps(plan: list[tuple[str, Callable[[], Any]]], outcome: SubjectOutcome, dataset: Path,
               notify: Event, hold: contextlib.ExitStack) -> SubjectOutcome:
    name = outcome.subject
    # the report will be drawn once a step before it has work to do (an up-to-date chain starts none)
    early = any(step == "report" for step, _ in plan)
    for step, call in plan:
        if step in outcome.skipped:
            outcome.steps[step] = "skipped"
            outcome.elapsed_s[step] = 0.0
            notify(name, step, "skipped", 0.0)
            continue
        notify(name, step, "running", 0.0)
        t0 = time.perf_counter()
        if step == "simulate" and any(s == "report" for s, _ in plan):
            from .figpool import load_drawing_soon

            load_drawing_soon()  # for the report's last figures, while simulate's LAPACK runs
        caught: list[warnings.WarningMessage] = []
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", SitstandWarning)
                result = call()
        except SitstandError as exc:
            outcome.steps[step] = "failed"
            outcome.elapsed_s[step] = time.perf_counter() - t0
            outcome.error = f"{step}: {exc}"
            notify(name, step, "failed", outcome.elapsed_s[step])
            return outcome
        except OSError as exc:  # permission, disk full, file-size limit: the outside, not a bug
            from .guard import os_error_message

            outcome.steps[step] = "failed"
            outcome.elapsed_s[step] = time.perf_counter() - t0
            outcome.error = f"{step}: {os_error_message(exc)}"
            notify(name, step, "failed", outcome.elapsed_s[step])
            return outcome
        except Exception as exc:  # a bug must not stop the batch either; keep the traceback
            outcome.steps[step] = "failed"
            outcome.elapsed_s[step] = time.perf_counter() - t0
            outcome.error = f"{step}: internal error {type(exc).__name__}: {exc}\n{traceback.format_exc()}"
            notify(name, step, "failed", outcome.elapsed_s[step])
            return outcome
        finally:  # a failed step's warnings too (they often explain the failure)
            outcome.warnings += [f"{step}: {w.message}" for w in caught if issubclass(w.category, SitstandWarning)]
        status = "up to date" if getattr(result, "status", "") == "up to date" else "done"
        if early and status == "done" and step != "report":
            early = False
            _start_render_workers(hold)
        if status == "done" and (step in ("invdyn", "simulate") or step.startswith("extract-synergies:")) \
                and any(s == "report" for s, _ in plan):
            from .steps.report import prerender_figures  # its report figures drawn while the chain goes on

            prerender_figures(dataset, step)
        outcome.steps[step] = status
        outcome.elapsed_s[step] = time.perf_counter() - t0
        notify(name, step, status, outcome.elapsed_s[step])
        if step == "ingest":  # what the subject lacks is known now: those steps are skipped, each with its reason
            outcome.skipped = {k: v for k, v in absent_inputs(dataset).items() if any(k == s for s, _ in plan)}
            _record_skipped(dataset, outcome.skipped)
    outcome.results = _results(dataset)
    outcome.ok = True
    return outcome


def _field(table: str | None) -> str:
    """The :class:`ChainOptions` field of a ``--config`` table: its last word."""
    return str(table).rsplit("-", 1)[-1]


def _results(dataset: Path) -> dict[str, Any]:
    """Headline results from the manifest: repetitions, chosen N, simulation verdict."""
    from .io.store import load_manifest, step_entry

    m = load_manifest(dataset)
    out: dict[str, Any] = {}
    ph = (step_entry(m, "segment-phases") or {}).get("summary", {})
    out["repetitions"] = ph.get("n")
    out["repetitions_dropped"] = ph.get("n_dropped")
    for source in ("emg", "invdyn", "invdyn_strength"):
        out[f"n_synergies_{source}"] = (step_entry(m, f"extract-synergies:{source}") or {}).get("summary", {}).get("n")
    sim = (step_entry(m, "simulate") or {}).get("summary", {}).get("configured", {})
    out["stood_up"] = sim.get("stood_up", {}).get("verdict")
    out["rms_deg"] = sim.get("errors", {}).get("theta_rms_deg")
    return out


def plan_workers(workers: int | None, n_subjects: int, cpus: int | None = None) -> tuple[int, int]:
    """How a run spends its CPU budget: ``(processes, threads per process)``.

    ``workers`` is the number of cores the run may use (default: all of them). Subjects are spread
    over ``min(workers, n_subjects)`` processes; the cores left over when there are fewer subjects
    than workers go to compute threads inside each process (numba ``prange``, BLAS). So
    ``workers=1`` is one core (one subject at a time, single-threaded), one subject with
    ``workers=2`` is one process with two threads, and eight subjects with ``workers=2`` are two
    single-threaded processes.
    """
    cpus = cpus or os.cpu_count() or 1
    workers = cpus if workers is None else int(workers)
    if workers < 1:
        raise SitstandError(f"invalid value {workers} for --workers: expected 1 or more")
    procs = max(1, min(workers, n_subjects))
    return procs, max(1, min(workers, cpus) // procs)


def _worker_init(threads: int) -> None:
    """Limit this process to ``threads`` compute threads (numba ``prange``, BLAS), so that the
    workers together use the cores they were given instead of ``workers`` × cores threads
    competing for them."""
    try:
        from numba import config, set_num_threads

        set_num_threads(max(1, min(threads, config.NUMBA_NUM_THREADS)))
    except Exception:  # numba missing or odd: the chain still runs, only maybe oversubscribed
        pass
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=threads)
    except Exception:
        pass


@contextlib.contextmanager
def _threads(threads: int) -> Iterator[None]:
    """``threads`` compute threads for a run in this process; the previous limits restored after."""
    try:
        from numba import get_num_threads, set_num_threads
    except Exception:
        get_num_threads = None  # type: ignore[assignment]
    before = get_num_threads() if get_num_threads is not None else None
    try:
        from threadpoolctl import threadpool_limits
        limits: Any = threadpool_limits(limits=threads)
    except Exception:
        limits = None
    try:
        _worker_init(threads)
        yield
    finally:
        if before is not None:
            set_num_threads(before)
        if limits is not None:
            limits.restore_original_limits()


def _subject_task(args: tuple[str, str, dict[str, Any], Any]) -> dict[str, Any]:
    """Picklable worker entry point: returns the outcome as a dict. On a Dask worker the subject
    runs on the worker's threads (its ``nthreads``, e.g. 1), as in a process pool, not on all the
    machine's cores in every worker (issue 25: 2 workers × 2 threads on 2 cores were 16 % slower),
    with the worker's statistical profiler paused (:func:`_dask_profiler_paused`)."""
    subject, out, opts, queue = args
    event = None
    if queue is not None:
        event = lambda s, st, status, el: queue.put((s, st, status, el))  # noqa: E731
    options = ChainOptions(**opts)
    threads = _dask_worker_threads()
    relaxed = _relaxed_allocator() if threads else contextlib.nullcontext()
    with _threads(threads) if threads else contextlib.nullcontext(), _dask_profiler_paused(), relaxed:
        return asdict(run_subject(Path(subject), Path(out), options, event))


def _relaxed_allocator() -> contextlib.AbstractContextManager[Any]:
    """On a Dask worker whose environment fixes glibc's trim threshold (a nanny sets
    ``MALLOC_TRIM_THRESHOLD_``): the allocator's thresholds relaxed while the subject runs
    (:func:`sitstand_cli.allocator.relaxed_thresholds`; invdyn 3.4 → 1.5 s on the bench subject)."""
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ and "MALLOC_MMAP_THRESHOLD_" not in os.environ:
        return contextlib.nullcontext()
    from .allocator import relaxed_thresholds

    return relaxed_thresholds()


def _dask_worker_threads() -> int | None:
    """The threads of the Dask worker running this task, or None when not on one."""
    if "distributed" not in sys.modules:  # a process pool worker: its threads are set already
        return None
    try:
        from distributed import get_worker

        worker = get_worker()
    except Exception:  # noqa: BLE001 - not inside a Dask task
        return None
    n = getattr(getattr(worker, "state", None), "nthreads", None) or getattr(worker, "nthreads", None)
    return int(n) if n else None


#: Per Dask worker in this process (``id``): the sitstand subjects running on it, and whether
#: :func:`_dask_profiler_paused` stopped its profiler.
_PAUSE_LOCK = threading.Lock()
_PAUSED: dict[int, dict[str, Any]] = {}


@contextlib.contextmanager
def _dask_profiler_paused(timeout_s: float = 2.0) -> Iterator[None]:
    """Stop the Dask worker's statistical profiler while a subject runs on it; restart it once no
    subject runs there. Nothing when not on a Dask worker or when its profiler is off
    (``distributed.worker.profile.enabled``).

    The profiler (on by default) samples the stack of every task thread every 10 ms
    (``distributed.worker.profile.interval``) on the worker's event loop, which takes the GIL
    from the task each time and walks its deep stack twice: measured on the bench subject in a
    2 × 1-thread ``LocalCluster``, 59–62 s of CPU per subject with it against 51 s without it and
    51–54 s in a ``--workers 2`` process (docs/batch.md). Stop and start run on the worker's event
    loop (tornado's callbacks are not thread-safe), in order; the stop is waited for (at most
    ``timeout_s``) so that the chain starts unsampled."""
    found = _dask_profile_callback()
    if found is None:
        yield
        return
    worker, callback = found
    with _PAUSE_LOCK:
        state = _PAUSED.setdefault(id(worker), {"tasks": 0, "stopped": False})
        state["tasks"] += 1

    def pause() -> None:
        with _PAUSE_LOCK:
            if state["tasks"] and callback.is_running():
                callback.stop()
                state["stopped"] = True

    def resume() -> None:
        with _PAUSE_LOCK:
            if not state["tasks"] and state["stopped"]:
                state["stopped"] = False
                callback.start()

    try:
        _on_loop(worker, pause, timeout_s)
        yield
    finally:
        with _PAUSE_LOCK:
            state["tasks"] -= 1
            last = not state["tasks"]
        if last:
            _on_loop(worker, resume, timeout_s)


def _dask_profile_callback() -> tuple[Any, Any] | None:
    """The Dask worker running this task and its profiler's periodic callback, or None."""
    if "distributed" not in sys.modules:
        return None
    try:
        from distributed import get_worker

        worker = get_worker()
        callback = getattr(worker, "periodic_callbacks", {}).get("profile")
    except Exception:  # noqa: BLE001 - not inside a Dask task, or a worker of another shape
        return None
    return (worker, callback) if callback is not None else None


def _on_loop(worker: Any, fn: Callable[[], None], timeout_s: float) -> None:
    """``fn()`` called on ``worker``'s event loop; waits for it at most ``timeout_s`` (a busy or
    closing loop then runs it later, or never)."""
    done = threading.Event()

    def call() -> None:
        try:
            fn()
        finally:
            done.set()

    try:
        worker.loop.add_callback(call)
    except Exception:  # noqa: BLE001 - a closed loop: nothing to pause
        return
    done.wait(timeout_s)


def run_batch(subjects: list[Path], out_dir: Path, options: ChainOptions | None = None, *,
              workers: int | None = None, scheduler: str | None = None, event: Event | None = None,
              poll: Callable[[], None] | None = None) -> list[SubjectOutcome]:
    """Run every subject on ``workers`` cores (default: all; see :func:`plan_workers`), or as
    tasks on a Dask cluster (``scheduler``: address ``tcp://…`` or a ``distributed.Client``).
    Outcomes are in the subjects' order."""
    options = options or ChainOptions()
    options.check()
    # absolute paths: process-pool and cluster workers need not share this working folder
    subjects = [Path(s).resolve() for s in subjects]
    out_dir = Path(out_dir).resolve()
    procs, threads = plan_workers(workers, len(subjects))
    from .guard import make_output_folder

    make_output_folder(out_dir, "--out")
    opts = asdict(options)
    if scheduler is not None:
        return _run_dask(subjects, out_dir, opts, scheduler, event)
    if procs == 1:
        with _threads(threads):
            return [run_subject(s, out_dir, options, event) for s in subjects]
    import concurrent.futures as cf
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # no fork of a process that may hold threads (numba, BLAS)
    # Workers are reused for several subjects: each pays the interpreter start, the imports and
    # loading the numba cache once, not once per subject (a subject's memory is released when its
    # chain returns: the peak RSS of a worker stays that of one subject).
    with (ctx.Manager() if event is not None else contextlib.nullcontext()) as manager:
        queue = manager.Queue() if event is not None else None
        with cf.ProcessPoolExecutor(max_workers=procs, mp_context=ctx, initializer=_worker_init,
                                    initargs=(threads,)) as pool:
            futures = [pool.submit(_subject_task, (str(s), str(out_dir), opts, queue)) for s in subjects]
            pending = set(futures)
            while pending:
                done, pending = cf.wait(pending, timeout=0.2)
                while queue is not None and not queue.empty():
                    event(*queue.get())
                if poll is not None:
                    poll()
            while queue is not None and not queue.empty():
                event(*queue.get())
        return [SubjectOutcome(**fut.result()) for fut in futures]


def _run_dask(subjects: list[Path], out_dir: Path, opts: dict[str, Any], scheduler: Any,
              event: Event | None) -> list[SubjectOutcome]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SitstandError("--scheduler needs dask.distributed: pip install 'sitstand[dask]'") from None
    if isinstance(scheduler, Client):
        client = scheduler
    else:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, ValueError, TypeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise SitstandError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there ({first})") from None
    try:
        futures = {client.submit(_subject_task, (str(s), str(out_dir), opts, None), pure=False): s for s in subjects}
        results: dict[str, SubjectOutcome] = {}
        for fut in as_completed(futures):
            outcome = SubjectOutcome(**fut.result())
            results[str(futures[fut])] = outcome
            if event is not None:
                for step, status in outcome.steps.items():
                    event(outcome.subject, step, status, outcome.elapsed_s.get(step, 0.0))
        return [results[str(s)] for s in subjects]
    finally:
        if not isinstance(scheduler, Client):
            client.close()


def group_after_batch(out_dir: Path, outcomes: list[SubjectOutcome], options: ChainOptions | None = None):
    """``run … --group``: the cohort analysis (``sitstand group``, docs/group.md) of the batch's
    datasets into ``out_dir/group``, with the [group] table of the run's config; the subjects whose
    chain failed are excluded with their error."""
    from .group import run_group

    failed = {Path(o.dataset).name: f"the chain failed: {(o.error or 'unknown error').splitlines()[0]}"
              for o in outcomes if not o.ok and o.dataset}
    params = (options or ChainOptions()).group_params()
    return run_group([Path(out_dir)], Path(out_dir) / "group", **asdict(params), exclude=failed)
