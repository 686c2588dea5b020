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
from collections.abc import Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..errors import SitstandError, one_line

META_KEY = b"sitstand"
MANIFEST = "manifest.json"
FORMAT_VERSION = 1


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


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


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success."""
    path = Path(path)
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
    table = pa.Table.from_arrays(arrays, names=names)
    table = table.replace_schema_metadata({META_KEY: dumps(dict(meta)).encode()})
    # Dictionary encoding only where values repeat (labels, ids): for measured floats it costs
    # ~5× the write time and makes the file larger.
    keep = [n for n, a in zip(names, arrays) if not pa.types.is_floating(a.type)]
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, use_dictionary=keep)


def read_meta(path: Path) -> dict[str, Any]:
    """The sitstand metadata of a Parquet file."""
    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise SitstandError(f"{path}: not a readable Parquet file ({one_line(exc)})") from None
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise SitstandError(f"{path}: no sitstand metadata (was it written by sitstand?)")
    return json.loads(raw)


def read_table(path: Path) -> tuple[Any, dict[str, Any]]:
    """A Parquet file as (pandas DataFrame, sitstand metadata)."""
    path = Path(path)
    if not path.is_file():
        raise SitstandError(f"{path}: file not found")
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise SitstandError(f"{path}: not a readable Parquet file ({one_line(exc)})") from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    meta = json.loads(raw) if raw is not None else {}
    return table.to_pandas(), meta


def read_arrays(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """A Parquet file as (column name -> numpy array, sitstand metadata), without pandas."""
    path = Path(path)
    if not path.is_file():
        raise SitstandError(f"{path}: file not found")
    table = pq.read_table(path)
    raw = (table.schema.metadata or {}).get(META_KEY)
    meta = json.loads(raw) if raw is not None else {}
    return {n: table.column(n).to_numpy() for n in table.column_names}, meta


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
        for rel in self.outputs:
            target = self.dataset / rel
            with _writing(target):
                target.parent.mkdir(parents=True, exist_ok=True)
                (self.root / rel).replace(target)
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
    """sha256 of output files given relative to the dataset folder."""
    return {rel: sha256_file(Path(dataset) / rel) for rel in outputs}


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
