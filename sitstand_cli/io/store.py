"""The dataset on disk: Parquet streams with provenance, and the manifest of steps.

Layout of a dataset folder (every later step adds its own sub-folder)::

    manifest.json                      recordings and every step run, with parameters and hashes
    recordings/<name>/emg.parquet      one file per stream at its native rate, float64 ``time``
    recordings/<name>/markers.parquet  (seconds) first, then the channels
    recordings/<name>/force.parquet

Each Parquet file carries a JSON document under the schema-metadata key ``sitstand`` (see
:data:`META_KEY`): stream, rate, units per column, channel mapping, source file and its sha256,
importer, parameters of the step that wrote it, sitstand version and warnings. pandas' ``attrs``
are not relied on. Every write goes to a temporary file in the same folder and is renamed into
place, so a failed step leaves nothing half-written.
"""

from __future__ import annotations

import contextlib
import shutil
import hashlib
import json
import os
import tempfile
import threading
import time
from collections.abc import Collection, Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..errors import SitstandError, one_line
from ..parallel import map_in_order

META_KEY = b"sitstand"
MANIFEST = "manifest.json"
FORMAT_VERSION = 1


def _sha256_bytes(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


# -- the digests this process computed (issue 25) --------------------------------------------
#
# Each step hashes the files it reads (their provenance), which the step before it wrote and
# hashed a moment earlier: in the chain every output was hashed two to four times, and in a
# re-run on unchanged inputs every file twice (the reading step's inputs, the writing step's
# outputs). A digest is remembered, keyed on the file's identity (device, inode) and stamped with
# its size, modification and status-change times in nanoseconds, and :func:`sha256_file` returns
# it while the stamp is unchanged (it hashes the file otherwise). Why that is the digest of the
# current bytes: any write to the file (through any name) sets its mtime and ctime to the
# current time of the file-system clock, and user space cannot set a ctime (``utime`` sets it to
# now); replacing the file gives another inode. So a stamp shows every change made after the
# clock has moved past the stamp's times. Two kinds of digest are remembered:
#
# * of a file this process has just written and moved into place (:func:`written_sha256`,
#   called by ``record_step``): the one change its stamp cannot show is a rewrite of the same
#   size within the same clock tick (a few ms) as the step's own rename of it, which the code
#   before this cache did not see either (the step hashed the file after the rename, so a change
#   in that interval went into the manifest as the step's output);
# * of any other file whose mtime and ctime were both at least :data:`_SETTLED_NS` older than
#   the moment its hashing began (a recording, a previous run's output): a later change carries
#   a later time, so it shows.
#
# Both only when the stamp did not change while the file was hashed, and not on a file system
# whose times are whole seconds (FAT, old ext3: a second is too coarse a tick). A process
# started later has no cache and compares the bytes with the manifest.

_DIGESTS: dict[tuple[int, int], tuple[tuple[int, int, int], str]] = {}
_DIGESTS_MAX = 4096  # entries kept (a batch of many subjects in one process)
_DIGESTS_LOCK = threading.Lock()  # files are hashed on several threads (hash_outputs, issue 25)
#: How long before its hashing a file not written by this process must have last changed for its
#: digest to be remembered, ns: far beyond the file-system clock's tick (≤ 10 ms on Linux).
_SETTLED_NS = 2_000_000_000


def _stamp(st: os.stat_result) -> tuple[tuple[int, int], tuple[int, int, int]]:
    return (st.st_dev, st.st_ino), (st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def _hash_and_remember(path: Path, chunk: int, before: os.stat_result, settled_before_ns: int | None) -> str:
    """Hash ``path`` (stat'ed as ``before``); remember the digest when the stamp is unchanged after
    the hashing, its times are not whole seconds and (``settled_before_ns`` given) both are older."""
    digest = _sha256_bytes(path, chunk)
    key, stamp = _stamp(before)
    try:
        after = _stamp(os.stat(path))
    except OSError:
        return digest
    fine = stamp[1] % 1_000_000_000 and stamp[2] % 1_000_000_000
    settled = settled_before_ns is None or max(stamp[1], stamp[2]) < settled_before_ns
    if after == (key, stamp) and fine and settled:
        with _DIGESTS_LOCK:
            _DIGESTS.pop(key, None)
            _DIGESTS[key] = (stamp, digest)
            while len(_DIGESTS) > _DIGESTS_MAX:
                del _DIGESTS[next(iter(_DIGESTS))]  # the oldest
    return digest


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes (remembered while the file is unchanged; see above)."""
    started = time.time_ns()
    try:
        before = os.stat(path)
    except OSError:
        return _sha256_bytes(path, chunk)  # open() says what is wrong
    key, stamp = _stamp(before)
    found = _DIGESTS.get(key)
    if found is not None and found[0] == stamp:
        return found[1]
    return _hash_and_remember(path, chunk, before, started - _SETTLED_NS)


def written_sha256(path: Path) -> str:
    """Hex sha256 of a file this process has just written (a step's output, in place), remembered
    for :func:`sha256_file` while its stamp stays unchanged."""
    return _hash_and_remember(path, 1 << 20, os.stat(path), None)


def sha256_json(obj: Any) -> str:
    """Hex sha256 of a JSON-serialisable object in canonical form."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=_json_default).encode()).hexdigest()


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps(obj: Any) -> str:
    """JSON text with numpy scalars and paths converted."""
    return json.dumps(obj, indent=2, sort_keys=False, default=_json_default, allow_nan=True)


# -- ownership: sitstand writes only its own files, never through a symbolic link -------------

def refuse_link(path: Path) -> None:
    """A SitstandError naming ``path`` when it is a symbolic link (docs/reliability.md: sitstand
    never writes, replaces or deletes through a link)."""
    path = Path(path)
    if path.is_symlink():
        try:
            where = f" (to {os.readlink(path)})"
        except OSError:
            where = ""
        raise SitstandError(f"{path}: is a symbolic link{where}; sitstand does not write, replace or delete "
                            f"through a link (remove the link, or choose another folder)")


def check_no_links(root: Path, rel: str | Path) -> None:
    """No component of ``root/rel`` below ``root`` (the last one included) is a symbolic link.
    ``root`` itself (the dataset or output folder the user named) may be one."""
    path = Path(root)
    for part in Path(rel).parts:
        path = path / part
        refuse_link(path)


def ensure_real_dir(root: Path, rel: str | Path) -> Path:
    """The folder ``root/rel``, its missing components created one by one; none of them may be a
    symbolic link or a file."""
    path = Path(root)
    for part in Path(rel).parts:
        path = path / part
        refuse_link(path)
        try:
            path.mkdir()
        except FileExistsError:
            if not path.is_dir():
                raise SitstandError(f"{path}: a file is in the way where sitstand expects a folder") from None
    return path


def safe_replace(src: Path, root: Path, rel: str | Path) -> Path:
    """Rename the file ``src`` onto ``root/rel`` (its folders made as needed), refusing when
    any component below ``root``, the target included, is a symbolic link."""
    target = Path(root) / rel
    ensure_real_dir(root, Path(rel).parent)
    refuse_link(target)
    os.replace(src, target)
    return target


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success. A
    ``path`` that is a symbolic link is refused (the link is neither followed nor replaced)."""
    path = Path(path)
    refuse_link(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def _writing(target: Path) -> Iterator[None]:
    """An OSError while writing ``target`` (permission, disk full, file-size limit) as one line."""
    try:
        yield
    except OSError as exc:
        from ..guard import os_reason

        raise SitstandError(f"{target}: cannot write ({os_reason(exc)}); the step did not complete "
                            f"and the dataset keeps its previous outputs") from None


def write_text(path: Path, text: str) -> None:
    """Write a text file atomically."""
    with _writing(path), atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: Path, obj: Any) -> None:
    """Write a JSON file atomically."""
    write_text(path, dumps(obj) + "\n")


def provenance(step: str, parameters: Mapping[str, Any] | None = None, **extra: Any) -> dict[str, Any]:
    """The common part of every output's metadata."""
    meta: dict[str, Any] = {
        "step": step,
        "sitstand_version": __version__,
        "parameters": dict(parameters or {}),
    }
    meta.update(extra)
    return meta


def write_table(path: Path, columns: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Write columns (name -> 1-D array, equal lengths) to Parquet with ``meta`` in the schema."""
    arrays = []
    names = []
    for name, values in columns.items():
        arr = np.asarray(values)
        arrays.append(pa.array(arr) if arr.dtype.kind in "fiub" else pa.array(list(arr)))
        names.append(name)
    # a column without nulls (every numeric column: NaN is a value, not a null) is declared
    # required, so no definition levels are encoded for it or decoded when it is read (issue 25:
    # write -45 %, read -25 % for the first four steps' tables); its values are the same
    schema = pa.schema([pa.field(n, a.type, nullable=a.null_count > 0) for n, a in zip(names, arrays)],
                       metadata={META_KEY: dumps(dict(meta)).encode()})
    table = pa.Table.from_arrays(arrays, schema=schema)
    # Dictionary encoding only where values repeat (labels, ids): for measured floats it costs
    # ~5× the write time and makes the file larger. No compression and no column statistics
    # (issue 25): the measured floats hardly compress (Snappy: 215 → 189 MB for a 2 × 150 s
    # subject's first four steps) and cost 40 % of the write and half of the read; the values are
    # the same bits either way.
    keep = [n for n, a in zip(names, arrays) if not pa.types.is_floating(a.type)]
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, use_dictionary=keep, compression="none", write_statistics=False)


#: What pyarrow raises on a damaged file (truncated, zeroed, random bytes): ArrowException
#: covers ArrowInvalid, ArrowNotImplementedError, ArrowTypeError …; OSError the I/O errors.
_ARROW_ERRORS = (OSError, pa.ArrowException, ValueError)


def _unreadable(path: Path, exc: BaseException) -> SitstandError:
    return SitstandError(f"{path}: not a readable Parquet file ({one_line(exc)}); "
                         f"re-run the step that writes it (--force)")


def _sitstand_meta(path: Path, schema: pa.Schema, required: bool) -> dict[str, Any]:
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        if required:
            raise SitstandError(f"{path}: no sitstand metadata (was it written by sitstand?)")
        return {}
    try:
        meta = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SitstandError(f"{path}: damaged sitstand metadata ({one_line(exc)}); "
                            f"re-run the step that writes it (--force)") from None
    if not isinstance(meta, dict):
        raise SitstandError(f"{path}: damaged sitstand metadata (a JSON {type(meta).__name__}, expected an object)")
    return meta


def _read_parquet(path: Path, columns: Collection[str] | None = None) -> tuple[pa.Table, list[str]]:
    """The table (only the file's columns named in ``columns``, when given) and the names of all
    the file's columns."""
    path = Path(path)
    if not path.is_file():
        raise SitstandError(f"{path}: file not found")
    try:  # the file's reader, not read_table's dataset scan: one chunk per row group (to_numpy
        # without a copy) and less overhead; the same table (issue 25)
        with pq.ParquetFile(path) as pf:
            names = list(pf.schema_arrow.names)
            pick = None if columns is None else [n for n in names if n in set(columns)]
            return pf.read(columns=pick), names
    except _ARROW_ERRORS as exc:
        raise _unreadable(path, exc) from None


def read_meta(path: Path) -> dict[str, Any]:
    """The sitstand metadata of a Parquet file."""
    try:
        schema = pq.read_schema(path)
    except _ARROW_ERRORS as exc:
        raise _unreadable(Path(path), exc) from None
    return _sitstand_meta(Path(path), schema, required=True)


def read_table(path: Path) -> tuple[Any, dict[str, Any]]:
    """A Parquet file as (pandas DataFrame, sitstand metadata)."""
    table, _ = _read_parquet(path)
    meta = _sitstand_meta(Path(path), table.schema, required=False)
    try:
        return table.to_pandas(), meta
    except _ARROW_ERRORS as exc:
        raise _unreadable(Path(path), exc) from None


def read_arrays(path: Path, require: tuple[str, ...] = (),
                columns: Collection[str] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """A Parquet file as (column name -> numpy array, sitstand metadata), without pandas; a
    damaged file, or one without a column named in ``require`` (another table in its place), is a
    SitstandError naming it (never a traceback). ``columns``: read only these (those the file
    has; the others are absent from the result as they are from the file), e.g. a step that
    uses 31 of the windows' 52 columns (issue 25)."""
    table, names = _read_parquet(path, columns)
    meta = _sitstand_meta(Path(path), table.schema, required=False)
    missing = [c for c in require if c not in names]
    if missing:
        raise SitstandError(f"{path}: not the table sitstand wrote there (no column {missing[0]!r}; it has "
                            f"{', '.join(names[:6]) or 'none'}{' …' if len(names) > 6 else ''}); "
                            f"re-run the step that writes it (--force)")
    try:
        return {n: table.column(n).to_numpy() for n in table.column_names}, meta
    except _ARROW_ERRORS as exc:
        raise _unreadable(Path(path), exc) from None


class Staging:
    """Write outputs into a staging folder inside the dataset; move them into place on success."""

    def __init__(self, dataset: Path):
        from ..guard import make_output_folder

        self.dataset = make_output_folder(Path(dataset), "dataset")
        with _writing(self.dataset):
            self.root = Path(tempfile.mkdtemp(prefix=".staging-", dir=dataset))
        self.outputs: list[str] = []

    def table(self, rel: str, columns: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        with _writing(self.dataset / rel):
            write_table(self.root / rel, columns, meta)
        self.outputs.append(rel)

    def json(self, rel: str, obj: Any) -> None:
        self.text(rel, dumps(obj) + "\n")

    def text(self, rel: str, text: str) -> None:
        # an error names the output's place in the dataset, not the staging folder
        with _writing(self.dataset / rel), atomic_path(self.root / rel) as tmp:
            tmp.write_text(text, encoding="utf-8")
        self.outputs.append(rel)

    def commit(self) -> list[str]:
        """Move every output into place; none is moved when a folder or file on the way of one
        of them is a symbolic link (a dataset sub-folder linked elsewhere is refused, by name)."""
        refuse_link(self.dataset / MANIFEST)  # written after the outputs: refused before them
        for rel in self.outputs:
            check_no_links(self.dataset, rel)
        for rel in self.outputs:
            with _writing(self.dataset / rel):
                safe_replace(self.root / rel, self.dataset, rel)
        return list(self.outputs)

    def __enter__(self) -> "Staging":
        return self

    def __exit__(self, *exc: object) -> None:
        shutil.rmtree(self.root, ignore_errors=True)


# -- manifest -------------------------------------------------------------------------------

def now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _fresh_manifest() -> dict[str, Any]:
    return {"format": FORMAT_VERSION, "sitstand_version": __version__, "recordings": {}, "steps": []}


def load_manifest(dataset: Path, *, required: bool = True, rebuild: bool = False) -> dict[str, Any]:
    """The dataset's manifest (a fresh one when absent and not ``required``, or when unreadable
    and ``rebuild``: ``ingest --force`` starts the dataset's record again)."""
    path = Path(dataset) / MANIFEST
    if not path.is_file():
        if required:
            raise SitstandError(f"{dataset}: not a sitstand dataset ({MANIFEST} not found; run 'sitstand ingest' first)")
        return _fresh_manifest()
    try:
        raw = path.read_bytes()
    except OSError as exc:
        from ..guard import os_reason

        raise SitstandError(f"{path}: cannot read the manifest ({os_reason(exc)})") from None
    problem = ""
    try:
        manifest = json.loads(raw.decode("utf-8"))
        if not isinstance(manifest, dict) or not isinstance(manifest.get("steps", []), list):
            problem = f"a JSON {type(manifest).__name__} without the manifest's fields"
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        problem = f"{exc}; {len(raw)} bytes, truncated?" if isinstance(exc, json.JSONDecodeError) else str(exc)
    if problem:
        if rebuild:
            return _fresh_manifest()
        raise SitstandError(f"{path}: corrupt manifest ({problem}); {_recovery(dataset, raw)}")
    if manifest.get("format") != FORMAT_VERSION:
        raise SitstandError(f"{path}: manifest format {manifest.get('format')!r}, expected {FORMAT_VERSION}")
    return manifest


def _recovery(dataset: Path, raw: bytes) -> str:
    """How to rebuild a dataset whose manifest is unreadable: ingest again with --force (the
    subject folder named when the damaged file still shows it)."""
    import re

    found = re.search(rb'"source_folder":\s*"((?:[^"\\]|\\.)*)"', raw)
    subject = "SUBJECT_DIR"
    if found:
        try:
            subject = json.loads(b'"' + found.group(1) + b'"')
        except ValueError:
            pass
    return (f"rebuild it with 'sitstand ingest {subject} --out {dataset} --force' "
            f"(or 'sitstand run' with --force), which redoes every step")


def save_manifest(dataset: Path, manifest: Mapping[str, Any]) -> None:
    write_json(Path(dataset) / MANIFEST, manifest)


def hash_outputs(dataset: Path, outputs: list[str]) -> dict[str, str]:
    """sha256 of output files given relative to the dataset folder (files this process has just
    written: their digests are remembered, :func:`written_sha256`); a few at once on the compute
    threads (hashlib releases the GIL; issue 25)."""
    return dict(zip(outputs, map_in_order(lambda rel: written_sha256(Path(dataset) / rel), outputs)))


def record_step(dataset: Path, manifest: dict[str, Any], step: str, parameters: Mapping[str, Any],
                inputs: Mapping[str, str], outputs: list[str], warnings: list[str],
                summary: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Append a step entry (replacing an earlier one of the same step) and save the manifest."""
    entry = {
        "step": step,
        "time": now_iso(),
        "sitstand_version": __version__,
        "parameters": dict(parameters),
        "inputs": dict(inputs),
        "outputs": hash_outputs(dataset, outputs),
        "warnings": list(warnings),
        "summary": dict(summary or {}),
    }
    manifest["steps"] = [s for s in manifest.get("steps", []) if s.get("step") != step] + [entry]
    save_manifest(dataset, manifest)
    return entry


def step_entry(manifest: Mapping[str, Any], step: str) -> dict[str, Any] | None:
    """The manifest's entry of ``step``, if it ran."""
    for entry in manifest.get("steps", []):
        if entry.get("step") == step:
            return entry
    return None


def step_is_current(dataset: Path, manifest: Mapping[str, Any], step: str,
                    parameters: Mapping[str, Any], inputs: Mapping[str, str]) -> bool:
    """True when ``step`` ran with these parameters on inputs with these hashes, and its outputs
    are still on disk unchanged."""
    entry = step_entry(manifest, step)
    if entry is None:
        return False
    if sha256_json(entry.get("parameters")) != sha256_json(dict(parameters)):
        return False
    if entry.get("inputs") != dict(inputs):
        return False
    for rel, digest in entry.get("outputs", {}).items():
        path = Path(dataset) / rel
        if not path.is_file() or sha256_file(path) != digest:
            return False
    return True


# -- inputs checked against the manifest before a step uses them ----------------------------

def producer(manifest: Mapping[str, Any], rel: str) -> tuple[str, str] | None:
    """(step, sha256) of the last step whose manifest entry lists ``rel`` among its outputs."""
    for entry in reversed(manifest.get("steps", []) or []):
        outputs = entry.get("outputs") if isinstance(entry, Mapping) else None
        if isinstance(outputs, Mapping) and rel in outputs:
            return str(entry.get("step")), str(outputs[rel])
    return None


def verify_inputs(dataset: Path, manifest: Mapping[str, Any], hashes: Mapping[str, str], user: str) -> None:
    """Each of ``hashes`` (input file relative to the dataset → its sha256 now) that an earlier
    step wrote still holds what that step recorded in the manifest; otherwise a SitstandError
    naming the file, the step that wrote it and how to redo it (``user``: the step or command
    that wanted to read it). An input no entry lists (a muscle file, or the outputs of an
    earlier bare-file ingest) is not checked. The sha256 is the one each step computes of its
    inputs anyway, so the check costs no extra read."""
    for rel, digest in hashes.items():
        found = producer(manifest, rel)
        if found is None or found[1] == digest:
            continue
        step = found[0]
        command = step.split(":")[0]
        if command == "extract-synergies" and ":" in step:
            command += f" --source {step.split(':', 1)[1]}"
        raise SitstandError(
            f"{Path(dataset) / rel}: changed since '{step}' wrote it (its sha256 differs from the manifest's "
            f"record); {user} does not use it: re-run 'sitstand {command}' with --force, or 'sitstand run', "
            f"which redoes it")
