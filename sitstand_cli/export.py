"""``export``: a dataset's results in another program's formats.

``--format opensim`` writes, into ``DATASET/export/opensim/``, OpenSim storage files (the text
format of ``.mot``/``.sto``: a header ending in ``endheader``, a line of labels starting with
``time``, tab-separated rows) that ``opensim.TimeSeriesTable`` and the OpenSim GUI read:

* ``<series>_angles.mot`` — the joint angles θ_k of SPEC §3 (``ankle_angle``, ``knee_angle``,
  ``hip_angle``, ``lumbar_angle``) in degrees, ``inDegrees=yes``;
* ``<series>_torques.sto`` — from invdyn: the net joint torques T_JNT (``<joint>_moment``), the
  muscles' share T_MUS (``<joint>_muscle_moment``) and the reserves (``<joint>_reserve_moment``),
  N·m, ``inDegrees=no``;
* ``<series>_activations.sto`` — from invdyn: the activations m' of the 13 muscles (columns
  named by muscle, 0–1), as OpenSim's static optimisation names its activation file.

``<series>`` is ``average`` (the repetitions' average, invdyn's ``rep_id`` −1) and ``rep<NN>``
for every repetition (angles always; torques and activations where invdyn ran with
``--per-repetition``). Time is window time (s, 0 at the window start). The angles are sitstand's
sagittal angles with sitstand's signs, not the coordinates of an OpenSim model (see
docs/dataset_layout.md for their relation to gait2392's ``knee_angle_r`` …). ``export.json``
beside the files lists every file's series, columns, units, source table and hash; the step is
recorded in the manifest like every other.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .constants import MUSCLES
from .errors import SitstandError, warn
from .io.lock import locked
from .steps import StepResult
from .io.store import (Staging, check_no_links, load_manifest, read_arrays, record_step, sha256_file, step_entry,
                       step_is_current, verify_inputs)

FORMATS = ("opensim",)
JOINTS = ("ankle", "knee", "hip", "lumbar")
WINDOWS = "phases/windows_fine.parquet"
TORQUES = "invdyn/torques.parquet"
ACTIVATIONS = "invdyn/activations.parquet"
FOLDER = "export/opensim"
_THETA = tuple(f"theta_{k}" for k in range(1, 5))
_TORQUE_COLUMNS = tuple(f"{c}_{k}" for c in ("T_JNT", "T_MUS", "reserve") for k in range(1, 5))


def storage_text(name: str, time_s: np.ndarray, columns: dict[str, np.ndarray], *, in_degrees: bool,
                 header: dict[str, str] | None = None) -> str:
    """An OpenSim storage file (version 1) of ``columns`` over ``time_s``; NaN is written as NaN."""
    data = np.column_stack([np.asarray(time_s, dtype=np.float64)] + [np.asarray(c, dtype=np.float64) for c in columns.values()])
    lines = [name, "version=1", f"nRows={data.shape[0]}", f"nColumns={data.shape[1]}",
             f"inDegrees={'yes' if in_degrees else 'no'}"]
    lines += [f"{k}={v}" for k, v in (header or {}).items()]
    lines += ["endheader", "\t".join(["time", *columns])]
    body = io.StringIO()
    np.savetxt(body, data, fmt="%.12g", delimiter="\t")
    return "\n".join(lines) + "\n" + body.getvalue().replace("nan", "NaN")


def _series(cols: dict[str, np.ndarray]) -> list[tuple[int, np.ndarray]]:
    """(rep_id, row mask) per series of a table, the average (−1) first."""
    ids = np.unique(cols["rep_id"].astype(int))
    return [(int(i), cols["rep_id"] == i) for i in sorted(ids, key=lambda i: (i != -1, i))]


def _tag(rep_id: int) -> str:
    return "average" if rep_id == -1 else f"rep{rep_id:02d}"


def _owned(dataset: Path, manifest: dict[str, Any], step: str) -> dict[str, str | None]:
    """The files of the export folder sitstand's earlier export wrote, each with the sha256 it
    had (None: named by an ``export.json`` that gives no hash): the manifest's entry of the
    step and, for a dataset whose record of it was reset (a new ingest), the folder's own
    ``export.json``. Export replaces and deletes only these."""
    owned: dict[str, str | None] = {}
    listing = dataset / FOLDER / "export.json"
    if listing.is_file() and not listing.is_symlink():
        try:
            doc = json.loads(listing.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            doc = None
        if isinstance(doc, dict) and "sitstand_version" in doc and isinstance(doc.get("files"), list):
            owned[f"{FOLDER}/export.json"] = None
            for f in doc["files"]:
                rel = f.get("file") if isinstance(f, dict) else None
                if isinstance(rel, str) and rel.startswith(f"{FOLDER}/") and "/" not in rel[len(FOLDER) + 1:]:
                    owned[rel] = f.get("sha256") if isinstance(f.get("sha256"), str) else None
    owned.update({rel: digest for rel, digest in ((step_entry(manifest, step) or {}).get("outputs") or {}).items()
                  if rel.startswith(f"{FOLDER}/")})
    return owned


def _is_ours(path: Path, digest: str | None) -> bool:
    return digest is None or sha256_file(path) == digest


def _check_replaceable(dataset: Path, outputs: list[str], owned: dict[str, str | None]) -> None:
    """Every file the export is about to replace is one an earlier export wrote, unchanged;
    otherwise nothing is written and the one line names it (a user's own file in the export
    folder is never replaced)."""
    for rel in outputs:
        check_no_links(dataset, rel)
    for rel in outputs:
        path = dataset / rel
        if path.exists() and not (rel in owned and path.is_file() and _is_ours(path, owned[rel])):
            why = "was changed since sitstand wrote it" if rel in owned else "was not written by sitstand's export"
            raise SitstandError(f"{path}: exists and {why}; sitstand does not replace it: move it out of "
                                f"{dataset / FOLDER} and export again")


@locked()
def export_dataset(dataset: Path, fmt: str = "opensim", *, force: bool = False) -> StepResult:
    """Write the dataset's angles, torques and activations in ``fmt`` (only 'opensim')."""
    dataset = Path(dataset)
    if fmt not in FORMATS:
        raise SitstandError(f"invalid value {fmt!r} for --format: expected one of {', '.join(repr(f) for f in FORMATS)}")
    step = f"export:{fmt}"
    manifest = load_manifest(dataset)
    if step_entry(manifest, "segment-phases") is None:
        raise SitstandError(f"{dataset}: 'export' needs at least the outputs of 'segment-phases'; run 'sitstand segment-phases' first")
    bucket: list[str] = []
    inputs = [WINDOWS]
    if step_entry(manifest, "invdyn") is not None:
        inputs += [TORQUES, ACTIVATIONS]
    missing = [rel for rel in inputs if not (dataset / rel).is_file()]
    if missing:
        raise SitstandError(f"{dataset}: {missing[0]} is missing; re-run the step that writes it (--force)")
    hashes = {rel: sha256_file(dataset / rel) for rel in inputs}
    verify_inputs(dataset, manifest, hashes, "'export'")
    params = {"format": fmt, "version": 1}
    if not force and step_is_current(dataset, manifest, step, params, hashes):
        return StepResult(step, "up to date")
    if TORQUES not in inputs:
        warn(bucket, f"{dataset}: invdyn has not run: only joint angles exported (no torques, no activations)")

    files: list[dict[str, Any]] = []
    provenance = {"sitstand_version": __version__}

    def add(stage: Staging, rel: str, series: str, source: str, name: str, time: np.ndarray,
            columns: dict[str, np.ndarray], units: str, in_degrees: bool) -> None:
        text = storage_text(name, time, columns, in_degrees=in_degrees,
                            header=provenance | {"source": source, "series": series})
        stage.text(rel, text)
        files.append({"file": rel, "series": series, "source": source, "rows": int(time.size),
                      "columns": list(columns), "units": units,
                      "sha256": hashlib.sha256(text.encode("utf-8")).hexdigest()})

    with Staging(dataset) as stage:
        win, win_meta = read_arrays(dataset / WINDOWS, ("time", "rep_id", "recording", "repetition", *_THETA))
        if win_meta.get("grid", "fine") != "fine":
            raise SitstandError(f"{dataset / WINDOWS}: not the table sitstand wrote there (the windows of the "
                                f"{win_meta.get('grid')!r} grid); re-run the step that writes it (--force)")
        reps: dict[int, dict[str, Any]] = {}
        tor = act = None
        if TORQUES in inputs:
            tor, _ = read_arrays(dataset / TORQUES, ("time", "rep_id", *_THETA, *_TORQUE_COLUMNS))
            act, _ = read_arrays(dataset / ACTIVATIONS, ("time", "rep_id"))
            if not any(c.startswith("act_") for c in act):
                raise SitstandError(f"{dataset / ACTIVATIONS}: not the table sitstand wrote there (no act_<muscle> "
                                    f"column); re-run the step that writes it (--force)")
            for rep_id, rows in _series(tor):
                if rep_id == -1:
                    add(stage, f"{FOLDER}/average_angles.mot", "average", TORQUES, "sitstand joint angles",
                        tor["time"][rows], {f"{j}_angle": np.degrees(tor[f"theta_{k}"][rows]) for k, j in enumerate(JOINTS, 1)},
                        "deg", True)
        for rep_id, rows in _series(win):
            if rep_id < 0:
                continue
            reps[rep_id] = {"recording": str(win["recording"][rows][0]), "repetition": int(win["repetition"][rows][0])}
            add(stage, f"{FOLDER}/{_tag(rep_id)}_angles.mot", _tag(rep_id), WINDOWS, "sitstand joint angles",
                win["time"][rows], {f"{j}_angle": np.degrees(win[f"theta_{k}"][rows]) for k, j in enumerate(JOINTS, 1)},
                "deg", True)
        if tor is not None and act is not None:
            for rep_id, rows in _series(tor):
                cols: dict[str, np.ndarray] = {}
                for k, j in enumerate(JOINTS, 1):
                    cols[f"{j}_moment"] = tor[f"T_JNT_{k}"][rows]
                for k, j in enumerate(JOINTS, 1):
                    cols[f"{j}_muscle_moment"] = tor[f"T_MUS_{k}"][rows]
                for k, j in enumerate(JOINTS, 1):
                    cols[f"{j}_reserve_moment"] = tor[f"reserve_{k}"][rows]
                add(stage, f"{FOLDER}/{_tag(rep_id)}_torques.sto", _tag(rep_id), TORQUES, "sitstand joint torques",
                    tor["time"][rows], cols, "N·m", False)
            for rep_id, rows in _series(act):
                muscles = [m for m in MUSCLES if f"act_{m}" in act]
                add(stage, f"{FOLDER}/{_tag(rep_id)}_activations.sto", _tag(rep_id), ACTIVATIONS,
                    "sitstand muscle activations", act["time"][rows], {m: act[f"act_{m}"][rows] for m in muscles},
                    "activation (0-1)", False)
        stage.json(f"{FOLDER}/export.json", {
            "format": fmt, "sitstand_version": __version__, "inputs": hashes, "repetitions": reps,
            "conventions": {
                "time": "window time, s (0 at the window start; see phases/repetitions.parquet)",
                "angles": "SPEC §3 joint angles θ_k in degrees: ankle = shank from the forward horizontal "
                          "(90 upright), knee flexion positive, hip flexion negative, trunk forward lean negative",
                "torques": "<joint>_moment = T_JNT (net joint torque), <joint>_muscle_moment = T_MUS, "
                           "<joint>_reserve_moment = reserve, N·m, SPEC §8 signs",
                "activations": "m' per muscle (0-1)"},
            "files": files, "warnings": bucket})
        owned = _owned(dataset, manifest, step)
        _check_replaceable(dataset, stage.outputs, owned)
        outputs = stage.commit()
    for rel, digest in owned.items():  # files of an earlier export that this one did not write
        old = dataset / rel
        if rel not in outputs and old.is_file() and not old.is_symlink() and _is_ours(old, digest):
            old.unlink()
    summary = {"files": len(files), "folder": FOLDER, "series": sorted({f["series"] for f in files})}
    record_step(dataset, manifest, step, params, hashes, outputs, bucket, summary=summary)
    return StepResult(step, "written", outputs, bucket, summary)
