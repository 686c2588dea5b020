"""The in-memory recording an importer returns: streams of samples with their own time base.

An importer turns one file into a :class:`Recording`. Markers are a :class:`MarkerStream`
(positions in metres, NaN where a marker is invalid or missing); analog channels (EMG, force
plates, anything else) are a :class:`Stream`. Each stream carries its own rate and a float64
time column in seconds from the recording start, with the file's first-frame offset honoured.

Optional parts an importer may fill: model outputs (Plug-in-Gait angles, forces, moments,
powers… stored like markers but kept apart from them, :attr:`Recording.model_outputs`), the
file's events (:class:`Event`) and force platforms computed as forces (:class:`Platform`: force
ON THE BODY and centre of pressure in the file's lab axes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Stream:
    """Channels sampled together: ``data`` is (T, C), ``time_s`` is (T,)."""

    rate_hz: float
    time_s: np.ndarray
    data: np.ndarray
    labels: list[str]
    units: list[str]
    #: Optional free-text description per label (C3D ANALOG:DESCRIPTIONS); empty when none.
    descriptions: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.time_s = np.asarray(self.time_s, dtype=np.float64)
        self.data = np.asarray(self.data, dtype=np.float64)
        if self.data.ndim != 2 or self.data.shape != (self.time_s.size, len(self.labels)):
            raise ValueError(
                f"stream data shape {self.data.shape} does not match {self.time_s.size} samples "
                f"× {len(self.labels)} labels"
            )
        if len(self.units) != len(self.labels):
            raise ValueError("one unit per label is required")

    def channel(self, label: str) -> np.ndarray:
        """The samples of one channel."""
        return self.data[:, self.labels.index(label)]


@dataclass
class MarkerStream:
    """3-D marker trajectories: ``positions_m`` is (T, M, 3) in metres, NaN where invalid."""

    rate_hz: float
    time_s: np.ndarray
    positions_m: np.ndarray
    labels: list[str]
    #: Optional free-text description per label (C3D POINT:DESCRIPTIONS); empty when none.
    descriptions: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.time_s = np.asarray(self.time_s, dtype=np.float64)
        self.positions_m = np.asarray(self.positions_m, dtype=np.float64)
        if self.positions_m.shape != (self.time_s.size, len(self.labels), 3):
            raise ValueError(
                f"marker array shape {self.positions_m.shape} does not match "
                f"({self.time_s.size}, {len(self.labels)}, 3)"
            )


@dataclass
class ModelOutputs:
    """3-D model outputs sampled with the markers (Plug-in-Gait angles, forces, moments, powers…).

    ``values`` is (T, N, 3) in the file's units (``units[kind]``, e.g. "deg", "N", "Nmm",
    "W"), ``kinds[i]`` the group of output i ("angle", "force", "moment", "power", "scalar",
    "reaction"…). They are not marker positions and are never treated as such.
    """

    rate_hz: float
    time_s: np.ndarray
    values: np.ndarray
    labels: list[str]
    kinds: list[str]
    units: dict[str, str] = field(default_factory=dict)
    descriptions: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.time_s = np.asarray(self.time_s, dtype=np.float64)
        self.values = np.asarray(self.values, dtype=np.float64)
        if self.values.shape != (self.time_s.size, len(self.labels), 3) or len(self.kinds) != len(self.labels):
            raise ValueError(
                f"model output array shape {self.values.shape} does not match "
                f"({self.time_s.size}, {len(self.labels)}, 3) with one kind per label"
            )


@dataclass
class Event:
    """One event of the file (C3D EVENT group): a label at a time, in s from the recording start."""

    label: str
    time_s: float
    context: str = ""
    description: str = ""


@dataclass
class Platform:
    """A force platform as forces, in the file's lab axes (not yet SPEC's sagittal axes).

    ``force_n`` is (T, 3), the force exerted ON THE BODY by the plate (z up: > 0 when someone
    stands on a floor plate), ``cop_m`` (T, 3) the centre of pressure in metres (NaN while the
    plate carries less than :attr:`cop_min_n`), ``free_moment_nm`` (T,) the vertical free moment
    about the centre of pressure (N·m; NaN where the CoP is). ``corners_m`` (4, 3) are the plate's
    corners in the lab (C3D order), ``channels`` the analog labels it is computed from.
    """

    number: int  # 1-based, as in the file
    type: int
    rate_hz: float
    time_s: np.ndarray
    force_n: np.ndarray
    cop_m: np.ndarray
    free_moment_nm: np.ndarray
    corners_m: np.ndarray
    origin_m: np.ndarray
    channels: list[str]
    cop_min_n: float = 0.0

    @property
    def normal(self) -> np.ndarray:
        """Unit normal of the plate's surface (from its corners), its largest lab component
        positive (+z for a floor plate in a z-up lab, +y in a y-up lab)."""
        c = np.asarray(self.corners_m, float)
        n = np.cross(c[0] - c[2], c[1] - c[3])
        n = n / np.linalg.norm(n)
        return n if n[np.argmax(np.abs(n))] > 0 else -n


@dataclass
class Recording:
    """What an importer read from one file."""

    path: Path
    markers: MarkerStream | None = None
    analogs: Stream | None = None
    #: Model outputs kept apart from the markers (C3D POINT:ANGLES, FORCES, MOMENTS, POWERS…).
    model_outputs: ModelOutputs | None = None
    #: The file's events (C3D EVENT group), in time order.
    events: list[Event] = field(default_factory=list)
    #: Force platforms computed as forces (C3D FORCE_PLATFORM), in the file's order.
    platforms: list[Platform] = field(default_factory=list)
    #: Human-readable warnings raised while reading (duplicate labels, gaps, …).
    warnings: list[str] = field(default_factory=list)
    #: Format details worth keeping (manufacturer, first frame, force-plate parameters…).
    metadata: dict[str, Any] = field(default_factory=dict)


def unique_labels(labels: list[str], prefix: str) -> tuple[list[str], list[str]]:
    """Make blank and duplicate labels unique; return the labels and one warning per change.

    Blank labels become ``{prefix}{index}`` (1-based); the second and later copies of a label get
    ``_2``, ``_3``, … appended.
    """
    out: list[str] = []
    notes: list[str] = []
    seen: dict[str, int] = {}
    taken = {lab.strip() for lab in labels}
    for i, raw in enumerate(labels, start=1):
        lab = raw.strip()
        if not lab:
            lab = f"{prefix}{i}"
            notes.append(f"blank {prefix.rstrip('_')} label at position {i} named {lab!r}")
        if lab in seen:
            seen[lab] += 1
            new = f"{lab}_{seen[lab]}"
            while new in taken:
                seen[lab] += 1
                new = f"{lab}_{seen[lab]}"
            notes.append(f"duplicate label {lab!r} at position {i} renamed {new!r}")
            lab = new
        else:
            seen[lab] = 1
        taken.add(lab)
        out.append(lab)
    return out, notes


def non_finite_notes(source: str, data: np.ndarray, labels: list[str], where: Any) -> list[str]:
    """One note per channel of ``data`` (T, C) that holds NaN or infinite values: how many, and
    where the first is (``where(row)`` says it: "line 12", "t = 0.35 s"). Importers keep such
    values (NaN marks a missing sample) and report them with this, so that no non-finite number
    passes unreported. A channel without any number is left out: ingest refuses it where it is
    used ("is all NaN") and does not store it otherwise."""
    bad = ~np.isfinite(np.asarray(data, dtype=np.float64))
    if not bad.any():
        return []
    counts = np.where(bad.all(axis=0), 0, bad.sum(axis=0))
    first = bad.argmax(axis=0)
    notes = []
    for j in np.flatnonzero(counts):
        notes.append(f"{source}: channel {labels[j]!r}: {int(counts[j])} empty, NaN or infinite sample(s), "
                     f"the first at {where(int(first[j]))}")
    return notes


def infinite_to_nan(source: str, positions: np.ndarray, labels: list[str]) -> list[str]:
    """Marker coordinates that are ±inf become NaN (missing), in place; one note per marker."""
    where = np.isinf(positions)
    inf = where.any(axis=2)
    notes = []
    for k in np.flatnonzero(inf.any(axis=0)):
        notes.append(f"{source}: marker {labels[k]!r}: {int(inf[:, k].sum())} infinite sample(s) read as missing")
    if notes:
        positions[where] = np.nan
    return notes


# -- a recording as plain data (``sitstand inspect``, an importer's default ``describe``) --------

def _timing(time_s: np.ndarray, rate_hz: float) -> dict[str, Any]:
    n = int(time_s.size)
    return {"rate_hz": float(rate_hz), "samples": n,
            "start_s": float(time_s[0]) if n else None,
            "duration_s": float(n / rate_hz) if n and rate_hz > 0 else 0.0}


def _share(valid: np.ndarray) -> float:
    return float(valid.mean()) if valid.size else 0.0


def describe_recording(rec: Recording) -> dict[str, Any]:
    """Streams, labels, model outputs, events and platforms of a recording, as plain data."""
    streams: list[dict[str, Any]] = []
    if rec.markers is not None:
        m = rec.markers
        desc = m.descriptions or [""] * len(m.labels)
        valid = np.isfinite(m.positions_m).all(axis=2)  # (T, M)
        streams.append({"stream": "markers", "units": "m", **_timing(m.time_s, m.rate_hz), "labels": [
            {"label": lab, "description": d, "valid_share": _share(valid[:, k])}
            for k, (lab, d) in enumerate(zip(m.labels, desc))]})
    if rec.model_outputs is not None:
        mo = rec.model_outputs
        desc = mo.descriptions or [""] * len(mo.labels)
        streams.append({"stream": "model_outputs", "units": dict(mo.units), **_timing(mo.time_s, mo.rate_hz),
                        "labels": [{"label": lab, "kind": kind, "unit": mo.units.get(kind, ""), "description": d}
                                   for lab, kind, d in zip(mo.labels, mo.kinds, desc)]})
    if rec.analogs is not None:
        a = rec.analogs
        desc = a.descriptions or [""] * len(a.labels)
        finite = np.isfinite(a.data)
        with np.errstate(invalid="ignore"):
            flat = np.nanmax(a.data, axis=0, initial=-np.inf) == np.nanmin(a.data, axis=0, initial=np.inf)
        streams.append({"stream": "analogs", "units": sorted({u for u in a.units if u}), **_timing(a.time_s, a.rate_hz),
                        "labels": [{"label": lab, "unit": u, "description": d, "constant": bool(flat[j]),
                                    "valid_share": _share(finite[:, j])}
                                   for j, (lab, u, d) in enumerate(zip(a.labels, a.units, desc))]})
    platforms = []
    for p in rec.platforms:
        load = p.force_n @ p.normal
        platforms.append({
            "number": p.number, "type": p.type, "channels": list(p.channels),
            "corners_m": np.round(np.asarray(p.corners_m), 6).tolist(),
            "centre_m": np.round(np.asarray(p.corners_m).mean(axis=0), 6).tolist(),
            "normal": np.round(p.normal, 6).tolist(),
            "max_load_n": float(np.nanmax(load)) if load.size else 0.0,
            "loaded_share": _share(np.abs(load) >= max(p.cop_min_n, 1e-12)),
        })
    return {
        "file": str(rec.path),
        "format": rec.metadata.get("format"),
        "streams": streams,
        "events": [{"label": e.label, "time_s": e.time_s, "context": e.context, "description": e.description}
                   for e in rec.events],
        "platforms": platforms,
        "metadata": {k: v for k, v in rec.metadata.items() if k != "force_platform"},
        "warnings": list(rec.warnings),
    }
