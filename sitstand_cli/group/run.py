"""`sitstand group`: the cohort analysis end to end (issue 24; docs/group.md).

:func:`run_group` reads the datasets (:mod:`.tables`), clusters the synergies
(:mod:`.clustering`), compares the groups or paired conditions on scalars (:mod:`.stats`) and
curves (:mod:`.spm`), and writes the tables (Parquet + CSV), ``group.json`` and the report
(:mod:`.report`) into the output folder — staged, then moved into place, so a failure leaves
the previous output as it was.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import SitstandError, SitstandWarning
from ..io.store import dumps, ensure_real_dir, refuse_link, safe_replace, sha256_file
from ..params import check_params
from .clustering import Clustering, cluster_synergies
from .options import GroupParams
from .spm import SpmResult, spm_curves
from .stats import Design, default_outcomes, pairs_of, scalar_table
from .tables import CURVE_POINTS, Cohort, collect, find_datasets

#: Every curve family tested by SPM by default (the per-kg torques, not the N·m twins).
DEFAULT_CURVE_PREFIXES = ("angle_", "trunk_flexion", "torque_", "mprime_", "emg_")


@dataclass
class GroupResult:
    out: Path
    cohort: Cohort
    design: Design
    scalars: pd.DataFrame
    spm: list[SpmResult]
    clustering: Clustering | None
    outputs: list[str] = field(default_factory=list)
    datasets: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0


def _curve_names(cohort: Cohort) -> list[str]:
    return [n for n in cohort.curves if n.startswith(DEFAULT_CURVE_PREFIXES) and not n.endswith("_nm")]


def run_group(inputs: list[Path], out: Path, *, by: str = "group", paired_by: str | None = None,
              synergy_source: str = "emg", clusters: int | None = None, outcomes: list[str] | None = None,
              alpha: float = 0.05, report: bool = True, exclude: dict[str, str] | None = None) -> GroupResult:
    """The cohort analysis of the datasets in ``inputs`` (folders of datasets, e.g. the --out of
    ``sitstand run``, or datasets), written to ``out``; the keywords are :class:`GroupParams`'
    fields (checked against their declarations first); ``exclude`` dataset name -> reason (e.g.
    the subjects whose chain failed in ``run --group``) are left out with that reason."""
    t_start = time.perf_counter()
    params = check_params(GroupParams(by=by, paired_by=paired_by, synergy_source=synergy_source, clusters=clusters,
                                      outcomes=None if outcomes is None else tuple(outcomes), alpha=alpha,
                                      report=report), "group")
    outcomes = None if params.outcomes is None else list(params.outcomes)
    out = Path(out)
    if out.is_symlink():
        raise SitstandError(f"{out}: the group output folder is a symbolic link; give a real folder")
    design = Design(by=by, paired_by=paired_by)
    datasets = find_datasets(inputs, exclude=out)
    exclude = dict(exclude or {})
    cohort = collect([d for d in datasets if d.name not in exclude])
    cohort.excluded = [(n, r) for n, r in exclude.items() if n in {d.name for d in datasets}] + cohort.excluded
    notes: list[str] = []
    subjects = cohort.subjects
    key = paired_by or by
    if key not in subjects.columns or subjects[key].isna().all():
        raise SitstandError(f"--{'paired-by' if paired_by else 'by'} {key}: no subject has the attribute {key!r} "
                            f"(add {key} = \"…\" to the [subject] table of each subject file and run again)")
    without = subjects.loc[subjects[key].isna(), "subject"].tolist()
    if without:
        cohort.excluded += [(s, f"no {key!r} attribute in its subject file") for s in without]
        keep = subjects[key].notna().to_numpy()
        cohort.subjects = subjects = subjects[keep].reset_index(drop=True)
        cohort.curves = {n: v[keep] for n, v in cohort.curves.items()}
    pairs, key, kind = pairs_of(subjects, design)
    if not pairs:
        raise SitstandError(f"--{'paired-by' if paired_by else 'by'} {key}: the subjects have one level only "
                            f"({subjects[key].astype(str).iloc[0]!r}); a comparison needs two")
    attrs = set(cohort.attributes) | {"subject", "subject_id", "dropped_reasons", "chain_skipped"}
    if outcomes is None:
        outcomes = default_outcomes(subjects, attrs)
    else:
        bad = [o for o in outcomes if o not in subjects.columns]
        if bad:
            raise SitstandError(f"--outcomes: {bad[0]!r} is not a column of the subject table "
                                f"(columns: {', '.join(c for c in subjects.columns[:12])} …; see subjects.csv)")
    scalars = scalar_table(subjects, outcomes, design)

    levels = subjects[key].astype(str)
    groups = {lv: np.flatnonzero(levels.to_numpy() == lv) for lv in levels.unique()}
    paired_index = None
    if kind == "paired":
        paired_index = {}
        for la, lb in pairs:
            ia, ib = [], []
            for sid, rows in subjects.groupby("subject_id").groups.items():
                ra = [i for i in rows if levels.iloc[i] == la]
                rb = [i for i in rows if levels.iloc[i] == lb]
                if ra and rb:
                    ia.append(ra[0])
                    ib.append(rb[0])
            paired_index[(la, lb)] = (np.array(ia, int), np.array(ib, int))
    curves = {n: cohort.curves[n] for n in _curve_names(cohort)}
    spm = spm_curves(curves, groups, pairs, paired_index=paired_index, alpha=alpha)

    clustering = None
    src = cohort.synergies.get(synergy_source, {})
    src = {s: v for s, v in src.items() if s in set(subjects["subject"])}
    lacking = sorted(set(subjects["subject"]) - set(src))
    if lacking and len(src) >= 2:
        notes.append(f"synergy clustering ({synergy_source}): {len(lacking)} subject(s) without synergies/"
                     f"{synergy_source} left out: {', '.join(lacking[:10])}{' …' if len(lacking) > 10 else ''}")
    if len(src) >= 2:
        try:
            grid = next(iter(src.values())).C.shape[1]
            C = {s: v.C for s, v in src.items() if v.C.shape[1] == grid}
            clustering = cluster_synergies({s: v.W for s, v in src.items()}, {s: v.muscles for s, v in src.items()},
                                           C if len(C) == len(src) else None, k=clusters)
        except SitstandError as exc:
            notes.append(f"synergy clustering ({synergy_source}): {exc}")
    else:
        notes.append(f"synergy clustering ({synergy_source}): {len(src)} subject(s) with synergies/{synergy_source}; needs 2")
    for msg in notes:
        warnings.warn(msg, SitstandWarning, stacklevel=2)
    result = GroupResult(out, cohort, design, scalars, spm, clustering, warnings=notes, datasets=datasets)
    parameters = asdict(params) | {"outcomes": outcomes, "exclude": exclude}
    result.outputs = _write(result, report=report, alpha=alpha, synergy_source=synergy_source, parameters=parameters)
    result.seconds = time.perf_counter() - t_start
    return result


def _frame_spm(spm: list[SpmResult]) -> pd.DataFrame:
    rows = []
    for r in spm:
        base = {"curve": r.curve, "level_a": r.level_a, "level_b": r.level_b, "design": r.design, "n_a": r.n_a,
                "n_b": r.n_b, "threshold_t": r.threshold, "note": r.note}
        if not r.clusters:
            rows.append(base | {"cluster": 0, "start_pct": math.nan, "end_pct": math.nan, "p": math.nan, "sign": math.nan})
        for i, c in enumerate(r.clusters, start=1):
            rows.append(base | {"cluster": i} | c)
    return pd.DataFrame(rows)


def _frame_clusters(cl: Clustering) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    members = pd.DataFrame([{"cluster": c.index, "shared": c.shared, "subject": s, "synergy": n, "similarity": v}
                            for c in cl.clusters for s, n, v in c.members]
                           + [{"cluster": 0, "shared": False, "subject": s, "synergy": n, "similarity": v}
                              for s, n, v in cl.unassigned])
    w = pd.DataFrame({"muscle": cl.muscles} | {f"cluster{c.index}_{k}": getattr(c, f"W_{k}") for c in cl.clusters
                                               for k in ("mean", "sd")})
    cdict: dict[str, Any] = {}
    for c in cl.clusters:
        if c.C_mean is not None:
            cdict[f"cluster{c.index}_mean"], cdict[f"cluster{c.index}_sd"] = c.C_mean, c.C_sd
    ct = pd.DataFrame(cdict)
    if not ct.empty:
        ct.insert(0, "time_fraction", np.linspace(0.0, 1.0, len(ct)))
    return members, w, ct


#: The file that lists what the group analysis wrote (and so may replace or delete next time).
SUMMARY_FILE = "group.json"


def _owned(out: Path) -> dict[str, str]:
    """The files of ``out`` that an earlier ``sitstand group`` wrote, with their sha256, as its
    group.json lists them; only these are replaced or deleted (docs/reliability.md). A group.json
    that is not ours is refused (it would be overwritten)."""
    listing = out / SUMMARY_FILE
    if not listing.exists():
        return {}
    refuse_link(listing)
    try:
        files = json.loads(listing.read_text(encoding="utf-8"))["provenance"]["outputs"]
        return {str(f["path"]): str(f["sha256"]) for f in files}
    except (OSError, ValueError, KeyError, TypeError):
        raise SitstandError(f"{listing}: exists and is not the list of a sitstand group analysis; "
                            f"sitstand does not overwrite it (move it, or give another --out)") from None


def _check_replaceable(out: Path, written: list[str], owned: dict[str, str]) -> None:
    """Every file about to be replaced was written, unchanged, by the last group analysis."""
    for rel in written:
        target = out / rel
        refuse_link(target)
        if target.exists() and rel != SUMMARY_FILE and owned.get(rel) != sha256_file(target):
            why = "was changed since sitstand wrote it" if rel in owned else "was not written by sitstand group"
            raise SitstandError(f"{target}: exists and {why}; sitstand does not overwrite it "
                                f"(move it, or give another --out)")


def _provenance(result: GroupResult, parameters: dict[str, Any]) -> dict[str, Any]:
    """Where the analysis came from: each dataset's manifest with its sha256, the parameters,
    the sitstand version (the output files are added by :func:`_write`)."""
    return {"sitstand_version": __version__, "parameters": parameters,
            "inputs": [{"dataset": str(d), "manifest_sha256": sha256_file(d / "manifest.json")}
                       for d in result.datasets if (d / "manifest.json").is_file()]}


def _write(result: GroupResult, *, report: bool, alpha: float, synergy_source: str,
           parameters: dict[str, Any]) -> list[str]:
    """Stage every table, group.json and the report, then rename them into ``result.out``; files
    of an earlier analysis that this one does not write again are deleted (only those)."""
    result.out.parent.mkdir(parents=True, exist_ok=True)  # the folders above the one sitstand makes are the user's
    out = ensure_real_dir(result.out.parent, result.out.name)
    owned = _owned(out)
    staging = Path(tempfile.mkdtemp(prefix=".group-staging-", dir=out))
    written: list[str] = []
    try:
        tables: dict[str, pd.DataFrame] = {
            "repetitions": result.cohort.repetitions, "subjects": result.cohort.subjects,
            "statistics": result.scalars, "spm": _frame_spm(result.spm),
            "excluded": pd.DataFrame(result.cohort.excluded, columns=["subject", "reason"]),
        }
        curves = result.cohort.curves
        if curves:
            long = pd.DataFrame({"subject": np.repeat(result.cohort.subjects["subject"].to_numpy(), CURVE_POINTS),
                                 "rise_pct": np.tile(np.linspace(0, 100, CURVE_POINTS), len(result.cohort.subjects))}
                                | {n: v.reshape(-1) for n, v in curves.items()})
            tables["curves"] = long
        if result.clustering is not None:
            m, w, c = _frame_clusters(result.clustering)
            tables["synergy_members"], tables["synergy_W"] = m, w
            if not c.empty:
                tables["synergy_C"] = c
            subj = result.clustering.subjects
            tables["synergy_similarity"] = pd.DataFrame(result.clustering.similarity, columns=subj).assign(
                subject=subj)[["subject"] + subj]
        for name, frame in tables.items():
            frame = _plain(frame)
            frame.to_parquet(staging / f"{name}.parquet", index=False)
            frame.to_csv(staging / f"{name}.csv", index=False)
            written += [f"{name}.parquet", f"{name}.csv"]
        summary = _summary(result, alpha, synergy_source)
        if report:
            from .report import build_group_report

            (staging / "report.html").write_text(build_group_report(result, summary), encoding="utf-8")
            written.append("report.html")
        summary["provenance"] = _provenance(result, parameters) | {
            "outputs": [{"path": rel, "sha256": sha256_file(staging / rel)} for rel in written]}
        (staging / SUMMARY_FILE).write_text(dumps(summary) + "\n", encoding="utf-8")
        written.append(SUMMARY_FILE)
        stale = [rel for rel in owned if rel not in written and (out / rel).is_file()]
        _check_replaceable(out, written + stale, owned)
        for rel in written:
            safe_replace(staging / rel, out, rel)
        for rel in stale:
            (out / rel).unlink()
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return written


def _plain(frame: pd.DataFrame) -> pd.DataFrame:
    """Object columns holding mixed scalars (attributes) as text, so Parquet takes them."""
    frame = frame.copy()
    for c in frame.columns:
        if frame[c].dtype == object:
            vals = frame[c].dropna()
            if len(vals) and not all(isinstance(v, str) for v in vals):
                if all(isinstance(v, bool) for v in vals):
                    continue
                frame[c] = frame[c].map(lambda v: None if v is None or (isinstance(v, float) and math.isnan(v)) else str(v))
    return frame


def _finite(x: Any) -> Any:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return x
    return v if math.isfinite(v) else None


def _summary(result: GroupResult, alpha: float, synergy_source: str) -> dict[str, Any]:
    sc = result.scalars
    sig = sc[(sc["p_t_holm"] < alpha) | (sc["p_u_holm"] < alpha)] if len(sc) else sc
    cl = result.clustering
    return {
        "design": {"by": result.design.by, "paired_by": result.design.paired_by, "alpha": alpha},
        "subjects": len(result.cohort.subjects),
        "levels": result.cohort.subjects[result.design.paired_by or result.design.by].astype(str).value_counts().to_dict(),
        "excluded": [{"subject": s, "reason": r} for s, r in result.cohort.excluded],
        "notes": result.cohort.notes,
        "outcomes_tested": int(sc["outcome"].nunique()) if len(sc) else 0,
        "significant_after_holm": [
            {"outcome": r.outcome, "level_a": r.level_a, "level_b": r.level_b, "difference": _finite(r.difference),
             "p_t_holm": _finite(r.p_t_holm), "p_u_holm": _finite(r.p_u_holm), "hedges_g": _finite(r.hedges_g)}
            for r in sig.itertuples()],
        "spm": [{"curve": r.curve, "level_a": r.level_a, "level_b": r.level_b, "threshold_t": _finite(r.threshold),
                 "clusters": r.clusters, "note": r.note} for r in result.spm],
        "synergy_clusters": None if cl is None else {
            "source": synergy_source, "k": cl.k, "rule": cl.rule, "muscles": cl.muscles, "rounds": cl.rounds,
            "muscles_left_out": cl.muscles_left_out,
            "clusters": [{"cluster": c.index, "members": len(c.members), "shared": c.shared,
                          "mean_similarity": _finite(c.mean_similarity), "missing": c.missing} for c in cl.clusters],
            "subject_specific": [{"subject": s, "synergy": n, "best_similarity": v} for s, n, v in cl.unassigned]},
        "warnings": result.warnings,
    }
