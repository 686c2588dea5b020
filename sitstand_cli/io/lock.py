"""One writer per dataset: an advisory lock (``fcntl.flock``) on ``DATASET/.sitstand.lock``.

Every step that writes into a dataset (ingest, filter, segment-phases, extract-synergies, invdyn,
simulate, report, export) and a whole ``sitstand run`` of a subject hold the lock while they work. A
second process that wants the same dataset does not wait: it stops at once with one line naming
the process that holds the lock (pid, command, since when), so two runs never both do the full
work nor interleave their outputs. Run it again when the first has finished; its steps are then
up to date and skipped (docs/reliability.md).

The lock is re-entrant inside one process (``run`` holds it and its steps take it again), and
the kernel releases it when the holder ends, even by ``kill -9``: a lock file left behind is
never stale. The file itself is left in place (deleting it would let two processes lock two
different files); it holds only the current holder's description.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import os
import sys
import threading
from collections.abc import Callable, Iterator
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TypeVar

from ..errors import SitstandError

LOCK_FILE = ".sitstand.lock"
F = TypeVar("F", bound=Callable[..., Any])

_held: set[str] = set()  # resolved datasets whose lock this process holds
_guard = threading.Lock()


def _describe_holder(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 4096).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    return text.splitlines()[0] if text else "another process"


@contextlib.contextmanager
def dataset_lock(dataset: Path, *, create: bool = False) -> Iterator[None]:
    """Hold the dataset's lock for the ``with`` block, or raise SitstandError when another
    process holds it. ``create``: make the dataset folder when it does not exist (ingest);
    otherwise a missing folder is left for the step to report."""
    from ..guard import make_output_folder, os_reason

    try:
        import fcntl
    except ImportError:  # not a POSIX system: no advisory locks, the steps run unguarded
        fcntl = None  # type: ignore[assignment]

    dataset = Path(dataset)
    created = False
    if create:
        created = not dataset.exists()
        make_output_folder(dataset, "--out")
    elif not dataset.is_dir():
        yield
        return
    if fcntl is None:
        yield
        return
    key = str(dataset.resolve())
    with _guard:
        reentered = key in _held
    if reentered:  # the outer holder releases it
        yield
        return

    path = dataset / LOCK_FILE
    try:
        # O_NOFOLLOW: a lock file that is a symbolic link (to a user's file) is never opened
        # for writing through it, so the link's target keeps its bytes
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
    except OSError as exc:
        reason = os_reason(exc)
        fd = -1
    if fd < 0:
        from .store import refuse_link

        refuse_link(path)  # one line naming the link, when that is why
        raise SitstandError(f"{dataset}: cannot write in the dataset folder ({reason})")
    if not _regular(fd):
        os.close(fd)
        raise SitstandError(f"{path}: is not a regular file; sitstand keeps its lock there (remove it and run again)")
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise SitstandError(f"{path}: cannot lock the dataset ({os_reason(exc)})") from None
            holder = _describe_holder(fd)
            raise SitstandError(
                f"{dataset}: in use by {holder}; wait for it to finish and run again "
                f"(its finished steps will then be up to date)"
            ) from None
        since = datetime.now(timezone.utc).isoformat(timespec="seconds")
        command = " ".join(Path(a).name if i == 0 else a for i, a in enumerate(sys.argv[:3]))
        note = f"sitstand process {os.getpid()} ('{command}', since {since})\n"
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, note.encode("utf-8", "backslashreplace"), 0)  # argv may hold non-UTF-8 names
        except OSError:
            pass  # the description is a courtesy; the lock itself holds
        with _guard:
            _held.add(key)
        try:
            yield
        finally:
            with _guard:
                _held.discard(key)
            if created:
                _remove_if_empty(dataset, path)
    finally:
        os.close(fd)  # releases the lock


def _regular(fd: int) -> bool:
    import stat

    return stat.S_ISREG(os.fstat(fd).st_mode)


def _remove_if_empty(dataset: Path, path: Path) -> None:
    """A dataset folder this call created and that stayed empty (the step failed) goes again,
    lock included, so that a failed ingest leaves nothing behind. Done while the lock is held:
    a process that opened the file meanwhile finds it locked and stops."""
    try:
        if [p.name for p in dataset.iterdir()] == [LOCK_FILE]:
            path.unlink()
            dataset.rmdir()
    except OSError:
        pass


def locked(arg: int = 0, *, create: bool = False) -> Callable[[F], F]:
    """Decorator: hold the lock of the dataset given as positional argument ``arg`` while the
    step runs."""
    def wrap(fn: F) -> F:
        @functools.wraps(fn)
        def inner(*args: Any, **kwargs: Any) -> Any:
            with dataset_lock(Path(args[arg]), create=create):
                return fn(*args, **kwargs)
        return inner  # type: ignore[return-value]
    return wrap
