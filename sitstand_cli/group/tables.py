"""The tidy tables of a cohort (issue 24): one row per subject × repetition and one per subject,
read from the datasets ``sitstand run`` wrote, plus each subject's curves over the rise.

Every dataset is read once and reduced at once (scalars, mean curves on :data:`CURVE_POINTS`
points, the synergy matrices), so memory holds the tables, never the subjects' windows. What a
dataset lacks (a step the chain skipped, invdyn without per-repetition rows) is left empty
(NaN) and said in the subject's ``notes``; a folder that is not a finished dataset is excluded
with its reason (docs/group.md).
"""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import SitstandError
from ..subject_view import Subject

#: Points of a time-normalised curve: 0, 1, …, 100 % of the rise (phase 1 start → phase 4 start).
CURVE_POINTS = 101
#: The joints, in the order of θ_k (SPEC §3).
JOINTS = ("ankle", "knee", "hip", "lumbar")
#: The synergy analyses of a dataset (synergies/<source>/).
SYNERGY_SOURCES = ("emg", "invdyn", "invdyn_strength")
_PHASES = ("phase1_s", "phase2_s", "phase3_s", "phase4_s")


@dataclass
class SubjectData:
    """One dataset reduced: its identity and attributes, its repetition rows and subject row, its
    mean curves over the rise and its synergies (W on model muscles where mapped, C on the
    synergy grid)."""

    name: str                      # the dataset folder's name (unique in the cohort)
    path: Path
    subject_id: str
    attributes: dict[str, Any]     # group, condition, age_y …, and body_mass_kg, height_m, sex
    repetitions: pd.DataFrame      # one row per repetition found (dropped ones with their reason)
    row: dict[str, Any]            # the subject's row (means over the kept repetitions)
    curves: dict[str, np.ndarray]  # name -> (CURVE_POINTS,) mean over the kept repetitions
    synergies: dict[str, "SubjectSynergies"] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


@dataclass
class SubjectSynergies:
    """One synergy analysis of a subject: W (muscles × N, unit columns) on ``muscles`` (model
    names where the recorded ones map to a model muscle) and C (N × points) on ``time``."""

    muscles: list[str]
    W: np.ndarray
    C: np.ndarray
    time: np.ndarray
    n: int
    r2: float
    vaf: float


def find_datasets(folders: list[Path], exclude: Path | None = None) -> list[Path]:
    """The dataset folders (holding manifest.json) among ``folders`` and their direct sub-folders,
    sorted by name; ``exclude`` (the group output) is left out."""
    found: list[Path] = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise SitstandError(f"{folder}: folder not found (expected the --out folder of 'sitstand run' or datasets)")
        if (folder / "manifest.json").is_file():
            found.append(folder)
            continue
        found += [p for p in sorted(folder.iterdir()) if p.is_dir() and not p.is_symlink()
                  and not p.name.startswith(".") and (p / "manifest.json").is_file()]
    if exclude is not None:
        ex = Path(exclude).resolve()
        found = [p for p in found if p.resolve() != ex]
    names = [p.name for p in found]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SitstandError(f"{found[names.index(dup[0])]}: two datasets are named {dup[0]!r}; "
                            "the group tables need one name per dataset")
    if not found:
        raise SitstandError(f"{', '.join(map(str, folders))}: no sitstand dataset found (no manifest.json in the "
                            "folder or its sub-folders; run 'sitstand run SUBJECTS --out OUT' first)")
    return sorted(found, key=lambda p: p.name)


def _json(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise SitstandError(f"{path}: unreadable JSON ({exc})") from None


def _parquet(path: Path, columns: list[str] | None = None, prefixes: tuple[str, ...] = ()) -> pd.DataFrame | None:
    """A Parquet table (None when absent); ``columns`` and the columns starting with ``prefixes``
    only, when given (the windows hold 50 columns; the group needs a dozen)."""
    if not path.is_file():
        return None
    try:
        if columns is not None or prefixes:
            import pyarrow.parquet as pq

            names = pq.read_schema(path).names
            columns = [c for c in names if c in (columns or ()) or c.startswith(prefixes)] if prefixes else columns
        return pd.read_parquet(path, columns=columns)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise SitstandError(f"{path}: unreadable Parquet table ({type(exc).__name__}: {exc})") from None


def attributes_of(manifest: dict[str, Any]) -> dict[str, Any]:
    """The body and the subject attributes of a manifest (group, condition, age_y …), read through
    the steps' typed subject view; the sex as the subject file gave it (None when it did not: the
    tables do not show the model's default as a recorded sex)."""
    subject = Subject.from_manifest(manifest)
    out: dict[str, Any] = {"body_mass_kg": subject.mass_kg, "height_m": subject.height_m, "sex": subject.sex_recorded}
    out |= {k: v for k, v in (("group", subject.group), ("condition", subject.condition)) if v is not None}
    return out | dict(subject.attributes)


def _normalise(t: np.ndarray, y: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """y(t) (T, k) resampled onto CURVE_POINTS points from t0 to t1 (linear; t increasing),
    every column at once (as np.interp: the end values outside t)."""
    grid = np.clip(np.linspace(t0, t1, CURVE_POINTS), t[0], t[-1])
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 2)
    w = ((grid - t[i]) / (t[i + 1] - t[i]))[:, None]
    return y[i] * (1.0 - w) + y[i + 1] * w


def _model_names(manifest: dict[str, Any]) -> dict[str, str]:
    """recorded muscle -> model muscle (itself where unmapped); 'none' ones left out."""
    subj = manifest.get("subject") or {}
    mm = subj.get("emg_model_map") or {}
    mapping = mm.get("mapping") if isinstance(mm, dict) else None
    rec = subj.get("emg_muscles") or []
    out = {}
    for m in rec:
        target = (mapping or {}).get(m, m)
        if target and str(target).lower() != "none":
            out[m] = str(target)
    return out


def read_subject(dataset: Path) -> SubjectData:
    """One dataset reduced to its rows, curves and synergies (module docstring). Raises a
    SitstandError naming the folder when it has no segmented repetitions (nothing to compare)."""
    dataset = Path(dataset)
    manifest = _json(dataset / "manifest.json") or {}
    subject = Subject.from_manifest(manifest)
    sid = subject.id or dataset.name
    attrs = attributes_of(manifest)
    mass = subject.mass_kg
    notes: list[str] = []
    reps = _parquet(dataset / "phases" / "repetitions.parquet")
    if reps is None:
        raise SitstandError(f"{dataset}: no phases/repetitions.parquet (segment-phases did not run)")
    reps = reps.copy()
    kept = reps[~reps["dropped"].astype(bool)]
    if kept.empty:
        raise SitstandError(f"{dataset}: every repetition was dropped ({'; '.join(map(str, reps['reason'].dropna().unique()[:3]))})")
    for a, b, name in (("phase1_s", "phase2_s", "flexion_momentum_s"), ("phase2_s", "phase3_s", "momentum_transfer_s"),
                       ("phase3_s", "phase4_s", "extension_s"), ("phase1_s", "phase4_s", "rise_s")):
        reps[name] = reps[b] - reps[a]
    scale = reps["time_scale"].to_numpy(float) if "time_scale" in reps else np.ones(len(reps))
    for name in ("flexion_momentum_s", "momentum_transfer_s", "extension_s", "rise_s"):
        reps[name] = reps[name] * np.nan_to_num(scale, nan=1.0)  # grid time → real time (cycles, issue 20)

    curves_per_rep: dict[int, dict[str, np.ndarray]] = {}
    fine = _parquet(dataset / "phases" / "windows_fine.parquet",
                    ["rep_id", "time", "q_4"] + [f"theta_{k}" for k in range(1, 5)], ("emg_",))
    model = _model_names(manifest)
    if fine is not None:
        theta = [f"theta_{k}" for k in range(1, 5)]
        emg_cols = [c for c in fine.columns if c.startswith("emg_") and c[4:] in model]
        for rid, w in fine.groupby("rep_id", sort=True):
            row = reps.loc[reps["rep_id"] == rid]
            if row.empty or bool(row["dropped"].iloc[0]):
                continue
            t0, t1 = float(row["phase1_s"].iloc[0]), float(row["phase4_s"].iloc[0])
            if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
                continue
            t = w["time"].to_numpy(float)
            ang = np.degrees(w[theta].to_numpy(float))
            trunk = 90.0 - np.degrees(w["q_4"].to_numpy(float))
            y = _normalise(t, np.column_stack([ang, trunk, w[emg_cols].to_numpy(float)]), t0, t1)
            c = {f"angle_{j}_deg": y[:, i] for i, j in enumerate(JOINTS)}
            c["trunk_flexion_deg"] = y[:, 4]
            c |= {f"emg_{model[m[4:]]}": y[:, 5 + i] for i, m in enumerate(emg_cols)}
            curves_per_rep[int(rid)] = c
    else:
        notes.append("no phases/windows_fine.parquet: no angle or EMG curves")

    tq = _parquet(dataset / "invdyn" / "torques.parquet", ["rep_id", "time"] + [f"T_JNT_{k}" for k in range(1, 5)])
    act = _parquet(dataset / "invdyn" / "activations.parquet", ["rep_id", "time"], ("act_",))
    if tq is not None:
        if not (tq["rep_id"] >= 0).any():
            notes.append("invdyn has no per-repetition rows: torques and m' from the average only")
        for frame, kind in ((tq, "torque"), (act, "mprime")):
            if frame is None:
                continue
            cols = ([f"T_JNT_{k}" for k in range(1, 5)] if kind == "torque"
                    else [c for c in frame.columns if c.startswith("act_")])
            for rid, w in frame.groupby("rep_id", sort=True):
                rid = int(rid)
                rows = reps.loc[(reps["rep_id"] == rid) & ~reps["dropped"].astype(bool)] if rid >= 0 else kept
                if rows.empty:
                    continue
                t0, t1 = float(rows["phase1_s"].mean()), float(rows["phase4_s"].mean())
                y = _normalise(w["time"].to_numpy(float), w[cols].to_numpy(float), t0, t1)
                c = curves_per_rep.setdefault(max(rid, -1), {})  # -1: invdyn's average of the repetitions
                if kind == "torque":
                    for i, j in enumerate(JOINTS):
                        c[f"torque_{j}_nm"] = y[:, i]
                        if mass:
                            c[f"torque_{j}_nm_per_kg"] = y[:, i] / float(mass)
                else:
                    c |= {f"mprime_{col[4:]}": y[:, i] for i, col in enumerate(cols)}
    else:
        notes.append("no invdyn outputs: no torques or m'")

    # per-repetition scalars from the curves over the rise
    scal = {rid: _curve_scalars(c) for rid, c in curves_per_rep.items() if rid >= 0}
    avg = _curve_scalars(curves_per_rep.get(-1, {}))
    extra = pd.DataFrame.from_dict(scal, orient="index") if scal else pd.DataFrame()
    if not extra.empty:
        reps = reps.merge(extra, left_on="rep_id", right_index=True, how="left")
    for key, value in avg.items():  # only from the average where no repetition has it
        if key not in reps.columns:
            reps[key] = np.where(~reps["dropped"].astype(bool), value, np.nan)
    reps.insert(0, "subject", dataset.name)
    for k, v in attrs.items():
        if k not in reps.columns:
            reps[k] = v

    # mean curves over the kept repetitions (the average's torques where no repetition has them)
    curves: dict[str, np.ndarray] = {}
    names = sorted({n for rid, c in curves_per_rep.items() if rid >= 0 for n in c})
    for n in names:
        stack = [c[n] for rid, c in curves_per_rep.items() if rid >= 0 and n in c]
        curves[n] = np.mean(stack, axis=0)
    for n, v in curves_per_rep.get(-1, {}).items():
        curves.setdefault(n, v)

    row = _subject_row(dataset, manifest, reps, attrs)
    syn = {}
    for source in SYNERGY_SOURCES:
        s = _synergies(dataset / "synergies" / source, model if source == "emg" else None)
        if s is not None:
            syn[source] = s
            row[f"syn_{source}_n"] = s.n
            row[f"syn_{source}_r2"] = s.r2
            row[f"syn_{source}_vaf"] = s.vaf
    row |= _simulate_row(dataset)
    skipped = manifest.get("chain_skipped") or {}
    row["chain_skipped"] = "; ".join(f"{k}: {v}" for k, v in skipped.items()) if skipped else ""
    return SubjectData(dataset.name, dataset, sid, attrs, reps, row, curves, syn, notes)


def _curve_scalars(c: dict[str, np.ndarray]) -> dict[str, float]:
    """Peaks and means over the rise of one repetition's curves."""
    out: dict[str, float] = {}
    for j in JOINTS:
        a = c.get(f"angle_{j}_deg")
        if a is not None:
            out[f"{j}_angle_max_deg"], out[f"{j}_angle_min_deg"] = float(a.max()), float(a.min())
            out[f"{j}_angle_mean_deg"] = float(a.mean())
        for unit in ("nm", "nm_per_kg"):
            t = c.get(f"torque_{j}_{unit}")
            if t is not None:
                out[f"{j}_torque_peak_{unit}"] = float(t[np.argmax(np.abs(t))])  # signed, largest in magnitude
                out[f"{j}_torque_mean_{unit}"] = float(t.mean())
    if "trunk_flexion_deg" in c:
        out["trunk_flexion_peak_deg"] = float(c["trunk_flexion_deg"].max())
        out["trunk_flexion_mean_deg"] = float(c["trunk_flexion_deg"].mean())
    for n, v in c.items():
        if n.startswith("mprime_"):
            out[f"{n}_peak"] = float(v.max())
    return out


#: The repetition columns averaged into the subject row.
def _rep_numeric(reps: pd.DataFrame) -> list[str]:
    skip = {"repetition", "rep_id", "window_start_s", "seat_off_s", "tare_level", "cycle_end_s", "time_scale",
            "cycle_duration_s", "phase2_s", "body_mass_kg", "height_m"}
    return [c for c in reps.columns if c not in skip and pd.api.types.is_numeric_dtype(reps[c])
            and not pd.api.types.is_bool_dtype(reps[c])]


def _subject_row(dataset: Path, manifest: dict[str, Any], reps: pd.DataFrame, attrs: dict[str, Any]) -> dict[str, Any]:
    kept = reps[~reps["dropped"].astype(bool)]
    row: dict[str, Any] = {"subject": dataset.name, "subject_id": Subject.from_manifest(manifest).id or dataset.name}
    row |= attrs
    row["n_repetitions"] = int(len(kept))
    row["n_dropped"] = int(len(reps) - len(kept))
    reasons = reps.loc[reps["dropped"].astype(bool), "reason"].dropna().astype(str)
    row["dropped_reasons"] = "; ".join(f"{r} (×{n})" for r, n in reasons.value_counts().items())
    for c in _rep_numeric(reps):
        if c in attrs:
            continue
        v = kept[c].to_numpy(float)
        row[c] = float(np.nanmean(v)) if np.isfinite(v).any() else math.nan
    return row


def _synergies(folder: Path, model: dict[str, str] | None) -> SubjectSynergies | None:
    W = _parquet(folder / "W.parquet")
    C = _parquet(folder / "C.parquet")
    sel = _json(folder / "selection.json")
    if W is None or C is None or sel is None:
        return None
    wcols = sorted((c for c in W.columns if c.startswith("W") and c.endswith("_mean")), key=lambda c: int(c[1:-5]))
    ccols = sorted((c for c in C.columns if c.startswith("C") and c.endswith("_mean")), key=lambda c: int(c[1:-5]))
    names = [str(m) for m in W["muscle"]]
    Wm = W[wcols].to_numpy(float)
    if model is not None:  # recorded → model muscles; two recorded names of one model muscle averaged
        keep = [i for i, m in enumerate(names) if m in model]
        targets = [model[names[i]] for i in keep]
        uniq = list(dict.fromkeys(targets))
        Wm = np.stack([Wm[[keep[i] for i, t in enumerate(targets) if t == u]].mean(axis=0) for u in uniq]) if uniq else Wm[:0]
        names = uniq
    n = int((sel.get("selection") or {}).get("n", len(wcols)))
    fits = _parquet(folder / "fits.parquet")
    r2 = vaf = math.nan
    if fits is not None and "n" in fits:
        f = fits[fits["n"] == n]
        r2 = float(f["r2"].mean()) if "r2" in f and len(f) else math.nan
        vaf = float(f["vaf"].mean()) if "vaf" in f and len(f) else math.nan
    return SubjectSynergies(names, Wm, C[ccols].to_numpy(float).T, C["time"].to_numpy(float), n, r2, vaf)


def _simulate_row(dataset: Path) -> dict[str, Any]:
    s = _json(dataset / "simulate" / "summary.json")
    out: dict[str, Any] = {}
    if s is None:
        return out
    conf = (s.get("summary") or {}).get("configured") or {}
    stood = (conf.get("stood_up") or {}).get("verdict")
    out["sim_stood_up"] = None if stood is None else bool(stood)
    err = conf.get("errors") or {}
    for j in JOINTS:
        v = (err.get("theta_rms_deg") or {}).get(j)
        out[f"sim_{j}_rms_deg"] = math.nan if v is None else float(v)
    for ax in ("Fx", "Fz"):
        v = (err.get("chair_force_rms_n") or {}).get(ax)
        out[f"sim_seat_{ax.lower()}_rms_n"] = math.nan if v is None else float(v)
    return out


@dataclass
class Cohort:
    """The cohort's tables: repetitions (subject × repetition), subjects (one row each), curves
    (name -> subjects × CURVE_POINTS, rows in ``subjects`` order; NaN rows for subjects without
    that curve), synergies per subject, and the datasets excluded with their reasons."""

    repetitions: pd.DataFrame
    subjects: pd.DataFrame
    curves: dict[str, np.ndarray]
    synergies: dict[str, dict[str, SubjectSynergies]]  # source -> subject -> synergies
    excluded: list[tuple[str, str]]
    notes: dict[str, list[str]]
    attributes: set[str] = field(default_factory=set)  # the attribute columns (group, age_y, body …)


def collect(datasets: list[Path]) -> Cohort:
    """Read every dataset one at a time (:func:`read_subject`); a dataset that cannot be read is
    excluded with its reason (never the whole cohort)."""
    reps, rows, excluded = [], [], []
    have: list[dict[str, np.ndarray]] = []
    syn: dict[str, dict[str, SubjectSynergies]] = {}
    notes: dict[str, list[str]] = {}
    attributes: set[str] = set()

    def read(ds: Path) -> SubjectData | str:
        try:
            return read_subject(ds)
        except SitstandError as exc:
            return str(exc)

    # a few datasets read at once (Parquet reads release the GIL); each result is already reduced to
    # its rows, curves and synergies (the windows are dropped in read_subject): memory holds the tables
    with ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
        results = list(pool.map(read, datasets))
    for ds, s in zip(datasets, results):
        if isinstance(s, str):
            excluded.append((Path(ds).name, s))
            continue
        reps.append(s.repetitions)
        rows.append(s.row)
        attributes |= set(s.attributes)
        have.append(s.curves)
        for src, v in s.synergies.items():
            syn.setdefault(src, {})[s.name] = v
        if s.notes:
            notes[s.name] = s.notes
    if not rows:
        raise SitstandError("no dataset could be read: " + "; ".join(f"{n}: {r}" for n, r in excluded[:3]))
    # every curve any subject has; a subject without it has a NaN row (SPM and the figures use the
    # subjects that have it, and say how many)
    names = sorted({n for c in have for n in c})
    nan = np.full(CURVE_POINTS, np.nan)
    return Cohort(
        repetitions=pd.concat(reps, ignore_index=True, sort=False),
        subjects=pd.DataFrame(rows),
        curves={n: np.stack([c.get(n, nan) for c in have]) for n in names},
        synergies=syn, excluded=excluded, notes=notes, attributes=attributes)
