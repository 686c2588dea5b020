"""The remembered digests (io/store.py, issue 25): of the files a step wrote, and of files that
last changed well before they were hashed; a digest given back is always that of the current bytes."""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import numpy as np

from sitstand_cli.io import store
from sitstand_cli.io.store import hash_outputs, sha256_file, write_table, written_sha256


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tick() -> None:
    time.sleep(0.05)  # past the file-system clock's tick (≤ 10 ms on Linux), so a rewrite changes the ctime


def test_written_digest_is_remembered_and_is_the_files(tmp_path: Path) -> None:
    path = tmp_path / "a.parquet"
    write_table(path, {"time": np.arange(1000.0), "x": np.sin(np.arange(1000.0))}, {"step": "test"})
    digest = written_sha256(path)
    assert digest == _digest(path)
    st = os.stat(path)
    assert store._DIGESTS[(st.st_dev, st.st_ino)][1] == digest  # remembered…
    assert sha256_file(path) == digest  # …and given back while the file is unchanged


def test_a_rewrite_of_the_same_size_is_seen_even_with_the_old_mtime(tmp_path: Path) -> None:
    path = tmp_path / "b.bin"
    path.write_bytes(b"A" * 4096)
    old = written_sha256(path)
    st = os.stat(path)
    _tick()
    with open(path, "r+b") as fh:  # in place: same inode, same size
        fh.write(b"B")
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # the mtime put back; the ctime cannot be
    assert os.stat(path).st_size == st.st_size and os.stat(path).st_mtime_ns == st.st_mtime_ns
    assert sha256_file(path) == _digest(path) != old


def test_a_replaced_file_is_hashed_again(tmp_path: Path) -> None:
    path = tmp_path / "c.bin"
    path.write_bytes(b"one")
    hash_outputs(tmp_path, ["c.bin"])
    other = tmp_path / "c.new"
    other.write_bytes(b"two")
    os.replace(other, path)  # another inode in its place
    assert sha256_file(path) == _digest(path) == hashlib.sha256(b"two").hexdigest()


def test_a_file_that_just_changed_is_not_remembered_by_sha256_file(tmp_path: Path) -> None:
    path = tmp_path / "d.bin"
    path.write_bytes(b"input")  # changed a moment ago: not settled (_SETTLED_NS = 2 s)
    assert sha256_file(path) == _digest(path)
    st = os.stat(path)
    assert (st.st_dev, st.st_ino) not in store._DIGESTS


def test_a_settled_file_is_hashed_once_and_a_change_is_seen(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "s.bin"
    path.write_bytes(b"S" * 4096)
    _tick()
    monkeypatch.setattr(store, "_SETTLED_NS", 10_000_000)  # settled 10 ms after its last change (test speed)
    calls = []
    real = store._sha256_bytes
    monkeypatch.setattr(store, "_sha256_bytes", lambda p, chunk=1 << 20: calls.append(p) or real(p, chunk))
    first = sha256_file(path)
    assert sha256_file(path) == first == _digest(path) and len(calls) == 1  # the second one remembered
    st = os.stat(path)
    _tick()
    with open(path, "r+b") as fh:
        fh.write(b"T")
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # same size, the old mtime: the ctime shows it
    assert sha256_file(path) == _digest(path) != first and len(calls) == 2


def test_whole_second_times_are_not_trusted(tmp_path: Path) -> None:
    path = tmp_path / "e.bin"
    path.write_bytes(b"coarse")
    os.utime(path, ns=(1_700_000_000_000_000_000, 1_700_000_000_000_000_000))
    st = os.stat(path)  # an mtime in whole seconds, as FAT or old ext3 keep them: too coarse to trust
    assert written_sha256(path) == _digest(path)
    assert (st.st_dev, st.st_ino) not in store._DIGESTS
