"""The remembered digests of the files a step wrote (io/store.py, issue 25): a digest is always
that of the file's current bytes."""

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
    assert store._WRITTEN[(st.st_dev, st.st_ino)][1] == digest  # remembered…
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


def test_a_file_sitstand_did_not_write_is_never_remembered(tmp_path: Path) -> None:
    path = tmp_path / "d.bin"
    path.write_bytes(b"input")
    before = dict(store._WRITTEN)
    assert sha256_file(path) == _digest(path)
    assert store._WRITTEN == before


def test_whole_second_times_are_not_trusted(tmp_path: Path) -> None:
    path = tmp_path / "e.bin"
    path.write_bytes(b"coarse")
    os.utime(path, ns=(1_700_000_000_000_000_000, 1_700_000_000_000_000_000))
    st = os.stat(path)  # an mtime in whole seconds, as FAT or old ext3 keep them: too coarse to trust
    assert written_sha256(path) == _digest(path)
    assert (st.st_dev, st.st_ino) not in store._WRITTEN
