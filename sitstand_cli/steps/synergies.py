"""The ``extract-synergies`` step (one manifest entry per source: ``extract-synergies:emg``,
``:invdyn``, ``:invdyn_strength``) and the factorisation of a user's activation table."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SitstandError, warn
from ..io.lock import locked
from ..params import check_params, param
from ..synergies._common import MEASURES, RULES
from ._common import StepResult, StepSpec, _muscles, _override, synergy_step
from ._runner import StepRun


# -- extract-synergies ---------------------------------------------------------------------

@dataclass(frozen=True)
class SynergyParams:
    """Parameters of extract-synergies (SPEC §5)."""

    source: str = field(default="emg", metadata=param(
        choices=("emg", "invdyn", "table"), cli="--source",
        help="factorise the filtered EMG windows or invdyn's activations m′ ('table': set by --table)"))
    measure: str = field(default="r2", metadata=param(choices=MEASURES, cli="--measure", help="fit measure of the count"))
    threshold: float = field(default=0.95, metadata=param(
        range=(0.0, 1.0), above=True, cli="--threshold", help="fit threshold of the count (a fraction of the variance)"))
    rule: str = field(default="anova", metadata=param(
        choices=RULES, cli="--rule",
        help="count rule (SPEC §5): 'anova' (ANOVA + Tukey-Kramer), 'threshold' or 'linear-fit' (musclesyneRgies)"))
    n_max: int | None = field(default=None, metadata=param(
        range=(1, 1000), cli="--n-max",
        none="auto: N = 1, 2, … until the fits decide the count rule as N = 1..muscles would (linear-fit: all)",
        help="factorise N = 1..n_max in full (at most the muscles, checked on the data); none: stop once the rule has decided"))
    restarts: int = field(default=5, metadata=param(
        range=(0, 1000), cli="--restarts",
        help="random restarts per fit besides the SVD start (0: the SVD start alone); 1000 × N fits is hours"))
    seed: int = field(default=0, metadata=param(
        range=(0, 2**32 - 1), cli="--seed", help="random seed of the restarts (NumPy's 32-bit seed range)"))
    tol: float = field(default=1e-6, metadata=param(
        range=(0.0, 0.1), above=True, help="relative change of the fit below which an NMF stops"))
    max_iter: int = field(default=1000, metadata=param(
        range=(1, 1_000_000), help="most NMF iterations per fit; 1e6 is minutes per fit already"))
    clip_negative: bool = field(default=False, metadata=param(
        cli="--clip-negative", help="clip negative activations to 0 (with a warning) instead of refusing them"))
    weighting: str = field(default="none", metadata=param(
        choices=("none", "strength"), cli="--weighting",
        help="rows weighted by F^max·|r| (the synergies that drive the simulation), or none (SPEC §5)"))
    muscles: str | None = field(default=None, metadata=param(
        max_len=4096, none="the packaged muscle file", help="muscle parameter file of the strength weights"))

    def with_overrides(self, values: dict[str, Any], source: str) -> "SynergyParams":
        return _override(self, values, source, "extract-synergies")

    @property
    def key(self) -> str:
        """Name of this analysis' outputs: the source, with ``_strength`` when weighted."""
        return self.source if self.weighting == "none" else f"{self.source}_{self.weighting}"


def _synergy_outputs(stage: Any, res: Any, time: np.ndarray | None, muscles: tuple[str, ...],
                     repetitions: list[Any], meta: dict[str, Any], base: str) -> dict[str, Any]:
    """Write the tables of a SynergyResult under the folder ``base``; return the summary."""
    fac, sel, matched, traps = res.factorisation, res.selection, res.matched, res.trapezoids
    n = sel.n
    drive_summary = None
    if res.weights is not None:
        stage.table(f"{base}/weights.parquet", {"muscle": np.array(muscles, dtype=object), "weight": res.weights}, meta)
    if res.drive is not None:  # the synergies of the repetitions' average that drive the simulation
        d = res.drive
        nd = d.W.shape[1]  # the drive's N: the rule's, or more where its trapezoids need them (analysis._drive_count)
        dw: dict[str, np.ndarray] = {"muscle": np.array(muscles, dtype=object)}
        dw |= {f"W{j + 1}": d.W[:, j] for j in range(nd)}
        stage.table(f"{base}/drive_W.parquet", dw, meta)
        if time is not None:
            stage.table(f"{base}/drive_C.parquet", {"time": np.asarray(time, float)} | {f"C{j + 1}": d.C[j] for j in range(nd)}, meta)
        if d.trapezoids is not None:
            dt_ = d.trapezoids.table()
            dt_.insert(0, "synergy", np.arange(1, nd + 1))
            stage.table(f"{base}/drive_trapezoids.parquet", {c: dt_[c].to_numpy() for c in dt_.columns}, meta)
        drive_summary = {"n": int(nd), "n_rule": int(n), "r2": d.r2, "r2_weighted": d.r2_weighted,
                         "trapezoid_drive_r2": d.trapezoid_r2, "trapezoid_drive_r2_weighted": d.trapezoid_r2_weighted,
                         "trapezoid_r2": d.trapezoids.r2.tolist() if d.trapezoids is not None else None}
    fits = fac.fits.copy()
    fits["repetition_label"] = [str(repetitions[i]) for i in fits["repetition"]]
    stage.table(f"{base}/fits.parquet", {c: fits[c].to_numpy() for c in fits.columns}, meta)
    mf = fac.muscle_fits
    stage.table(f"{base}/muscle_fits.parquet", {c: mf[c].to_numpy() for c in mf.columns}, meta)
    w_cols: dict[str, np.ndarray] = {"muscle": np.array(muscles, dtype=object)}
    for j in range(n):
        w_cols[f"W{j + 1}_mean"] = matched.W_mean[:, j]
        w_cols[f"W{j + 1}_sd"] = matched.W_sd[:, j]
    stage.table(f"{base}/W.parquet", w_cols, meta)
    sim = {"repetition": np.arange(matched.similarity.shape[0])} | {
        f"synergy_{j + 1}": matched.similarity[:, j] for j in range(n)}
    stage.table(f"{base}/similarity.parquet", sim, meta)
    if matched.C_mean is not None and time is not None:
        c_cols = {"time": np.asarray(time, float)}
        for j in range(n):
            c_cols[f"C{j + 1}_mean"] = matched.C_mean[j]
            c_cols[f"C{j + 1}_sd"] = matched.C_sd[j]
        stage.table(f"{base}/C.parquet", c_cols, meta)
    if traps is not None:
        tt = traps.table()
        tt.insert(0, "synergy", np.arange(1, n + 1))
        stage.table(f"{base}/trapezoids.parquet", {c: tt[c].to_numpy() for c in tt.columns}, meta)
    sel_summary = sel.summary
    tukey = sel.tukey
    sweep = {"mode": fac.settings["sweep"], "ranks": list(range(1, fac.n_max + 1)), "n_max": fac.settings["n_max"],
             "stop": fac.settings["sweep_stop"]}
    selection = {
        "n": int(n), "rule": sel.rule, "measure": sel.measure, "threshold": sel.threshold,
        "reason": sel.reason, "anova": sel.anova,
        "summary": sel_summary.to_dict(orient="records"),
        "tukey": tukey.to_dict(orient="records") if len(tukey) else [],
        "linear_fit_mse": sel.linear_fit_mse.to_dict(orient="records") if len(sel.linear_fit_mse) else [],
        "sweep": sweep,
    }
    stage.json(f"{base}/selection.json", meta | {"selection": selection})
    dominant = []
    for j in range(n):
        w = matched.W_mean[:, j]
        order = np.argsort(w)[::-1]
        top = [muscles[i] for i in order[:4] if w[i] >= 0.5 * w[order[0]]]
        dominant.append(top)
    return {"n": int(n), "reason": sel.reason, "rule": sel.rule, "measure": sel.measure,
            "dominant_muscles": dominant, "repetitions": len(repetitions),
            "mean_similarity": [float(np.mean(matched.similarity[:, j])) for j in range(n)],
            "trapezoids": traps.table().to_dict(orient="records") if traps is not None else None,
            "weighting": "none" if res.weights is None else "strength",
            "weights": None if res.weights is None else dict(zip(muscles, res.weights.tolist())),
            "mean_fit": float(fac.fits.loc[fac.fits["n"] == n, sel.measure].mean()),
            "drive": drive_summary, "sweep": sweep}



def _run_synergies(matrices: list[np.ndarray], muscles: tuple[str, ...], time: np.ndarray | None,
                   params: SynergyParams, bucket: list[str], source: str | None = None,
                   average: np.ndarray | None = None) -> Any:
    from ..synergies.analysis import extract_synergies, strength_weights

    weights = None
    if params.weighting == "strength":
        mp = _muscles(Path(params.muscles) if params.muscles else None)
        unknown = [m for m in muscles if m not in mp.names]
        if unknown:
            raise SitstandError(f"--weighting strength: muscle {unknown[0]!r} is not in the muscle file {mp.source}")
        rows = [mp.names.index(m) for m in muscles]
        weights = strength_weights(mp.fmax_n[rows], mp.moment_arm_m[:, rows])
    res = extract_synergies(matrices, n_max=params.n_max, measure=params.measure, threshold=params.threshold,
                            rule=params.rule, muscles=muscles, time=time, restarts=params.restarts,
                            seed=params.seed, tol=params.tol, max_iter=params.max_iter,
                            clip_negative=params.clip_negative, source=source, weights=weights,
                            average=average)
    bucket.extend(w for w in res.warnings if w not in bucket)
    return res


@locked()
def run_extract_synergies(dataset: Path, params: SynergyParams | None = None, *, force: bool = False) -> StepResult:
    """Synergies of the per-repetition windows (EMG) or of invdyn's activations m'."""
    params = check_params(params or SynergyParams(), "extract-synergies")
    if params.source == "emg":
        spec, rel, prefix = SPECS[0], "phases/windows_synergy.parquet", "emg_"
    elif params.source == "invdyn":
        spec, rel, prefix = SPECS[1], "invdyn/activations_synergy.parquet", "act_"
    else:
        raise SitstandError(f"invalid value {params.source!r} for --source: expected 'emg' or 'invdyn'")
    with spec.begin(dataset, params, force=force) as run:
        return _extract(run, params, rel, prefix)


def _options(params: SynergyParams) -> dict[str, str]:
    """One declaration per source; the manifest name is the analysis' (weighted or not)."""
    return {"step": synergy_step(params.key),
            "label": "extract-synergies" + (f" --source {params.source}" if params.source != "emg" else "")}


def _extract(run: StepRun, params: SynergyParams, rel: str, prefix: str) -> StepResult:
    dataset = run.dataset
    if run.is_current():
        return run.up_to_date()
    cols, _ = run.read_arrays(rel)
    muscles = tuple(c[len(prefix):] for c in cols if c.startswith(prefix) and np.isfinite(cols[c]).any())
    if not muscles:
        raise SitstandError(f"{dataset / rel}: no muscle activity to factorise")
    rep = cols["rep_id"]
    average = None
    if params.source == "invdyn" and params.weighting != "none" and (rep == -1).any():
        # the weighted analysis also factorises the repetitions' average m′: it drives the simulation
        average = np.stack([cols[f"{prefix}{m}"][rep == -1] for m in muscles])
    if params.source == "invdyn" and (rep >= 0).any():
        keep = rep >= 0  # per-repetition activations; the average (rep_id -1) is not a repetition
        cols = {k: v[keep] for k, v in cols.items()}
        rep = cols["rep_id"]
    ids = np.unique(rep)
    data = np.column_stack([cols[f"{prefix}{m}"] for m in muscles])
    matrices = [data[rep == i].T for i in ids]
    time = cols["time"][rep == ids[0]]
    bucket = run.warnings
    empty = [c[len(prefix):] for c in cols if c.startswith(prefix) and not np.isfinite(cols[c]).any()]
    if empty and params.source == "emg" and run.subject.emg_map:
        warn(bucket, f"extract-synergies: no EMG in the windows for {', '.join(empty)}: left out of the synergies")
    res = _run_synergies(matrices, muscles, time, params, bucket, average=average)
    summary = _synergy_outputs(run, res, time, muscles, list(ids), run.meta(source=params.source), f"synergies/{params.key}")
    return run.commit(summary)


@locked(1, create=True)
def run_synergies_table(table: Path, out: Path, params: SynergyParams | None = None) -> StepResult:
    """Synergies of an activation table a user brings (CSV or Parquet; one column per muscle,
    optional ``repetition`` and ``time`` columns), written into the folder ``out``."""
    from ..synergies.analysis import matrices_from_table, read_activation_table

    table, out = Path(table), Path(out)
    params = check_params(params or SynergyParams(source="table"), "extract-synergies")
    frame = read_activation_table(table)
    mats = matrices_from_table(frame, source=table.name)
    time = mats.times[0] if mats.times and all(len(t) == len(mats.times[0]) for t in mats.times) else None
    out.mkdir(parents=True, exist_ok=True)
    # always redone (force): the table is the user's, outside any dataset
    with _TABLE_SPEC.begin(out, params, force=True, sources={table.name: table}, required=False) as run:
        run.is_current()
        run.manifest.setdefault("recordings", {})
        res = _run_synergies(mats.matrices, mats.muscles, time, params, run.warnings, source=table.name)
        summary = _synergy_outputs(run, res, time, mats.muscles, list(mats.repetitions),
                                   run.meta(step="extract-synergies", source=str(table.resolve())), "synergies/table")
        result = run.commit(summary)
    result.step = "extract-synergies"
    return result


_OUTPUTS = ("synergies/<source>/{fits,muscle_fits,W,C,trapezoids,similarity}.parquet", "synergies/<source>/selection.json")
#: the strength-weighted analysis also writes its weights and the synergies of the average m' (issue 12)
_STRENGTH_OUTPUTS = ("synergies/<source>/{weights,drive_W,drive_C,drive_trapezoids}.parquet",)

SPECS = (
    StepSpec(synergy_step("emg"), "extract-synergies", run_extract_synergies, SynergyParams, "extract-synergies",
             chain_base={"source": "emg"}, needs=("segment-phases",), inputs=("phases/windows_synergy.parquet",),
             outputs=_OUTPUTS, param_files=("muscles",), options=_options),
    StepSpec(synergy_step("invdyn"), "extract-synergies", run_extract_synergies, SynergyParams, "extract-synergies",
             chain_base={"source": "invdyn"}, needs=("invdyn",), inputs=("invdyn/activations_synergy.parquet",),
             outputs=_OUTPUTS, param_files=("muscles",), options=_options),
    # the strength-weighted synergies of m' that drive the simulation (issue 12)
    StepSpec(synergy_step("invdyn_strength"), "extract-synergies", run_extract_synergies, SynergyParams,
             "extract-synergies", chain_base={"source": "invdyn", "weighting": "strength"}, chain_fixed=("weighting",),
             needs=("invdyn",), inputs=("invdyn/activations_synergy.parquet",), outputs=_OUTPUTS + _STRENGTH_OUTPUTS,
             param_files=("muscles",), options=_options),
)

#: ``extract-synergies --table``: a user's activation table into a folder of its own (no chain step)
_TABLE_SPEC = StepSpec(synergy_step("table"), "extract-synergies", run_synergies_table, SynergyParams,
                       outputs=_OUTPUTS + _STRENGTH_OUTPUTS)
