"""Muscle synergies (SPEC §5; paper §2.1, §3.2): factorise, choose the count, match, summarise.

The chain, top to bottom:

1. :func:`check_matrices` — validate the repetitions (muscles × time, non-negative, no NaN).
2. :func:`factorise_repetitions` — best NMF M ≈ W C of every repetition for N = 1..N_max
   (random restarts + an SVD start, batched by :mod:`sitstand_cli.synergies.nmf`), with the fit table.
3. :func:`select_count` — the number of synergies: ANOVA + Tukey–Kramer rule of SPEC §5
   (default), the plain threshold rule, or the linear-fit rule of musclesyneRgies.
4. :func:`match_synergies` — order the synergies of all repetitions alike (cosine similarity of
   W columns, Hungarian assignment) and average W and C.
5. :func:`fit_trapezoids` — a least-squares trapezoid per mean C row; :func:`trapezoid`
   evaluates one on any time grid (the forward simulation uses it).

:func:`extract_synergies` runs 1–5. :func:`read_activation_table` reads a user's activation table
(CSV/TSV/TXT or Parquet) and :func:`matrices_from_table` turns it (one column per muscle, optional
``repetition`` and ``time`` columns) into the list of matrices.

This module holds the whole step (:func:`extract_synergies`, the strength weights and the
synergies that drive the simulation); the parts live in rooms beside it, in the order of the
chain — ``inputs`` (1 and the activation tables), ``factorise`` (2 and the fit measures),
``count`` (3), ``matching`` (4), ``trapezoids`` (5), ``_common`` (option values, notes) — and
every name is importable from here (``__all__``).

Fit measures (names fixed by SPEC §5): ``vaf`` = 1 − ‖M − WC‖²/‖M‖²; ``r2`` = 1 − ‖M − WC‖² /
Σ_i,t (m_i(t) − mean_t m_i)²; ``r2_grand`` = 1 − ‖M − WC‖²/Σ (m − mean(M))². Each is also
reported per muscle (``r2`` and ``vaf`` of the muscle's row).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from sitstand_cli.errors import SitstandError, check_option
from sitstand_cli.synergies._common import MEASURES, REFERENCES, RULES, _warn, check_threshold
from sitstand_cli.synergies.count import (CountSelection, linear_fit_count, select_count, sweep_stop,
                                          tukey_kramer_neighbours)
from sitstand_cli.synergies.factorise import Factorisation, FitMeasures, factorise_repetitions, fit_measures
from sitstand_cli.synergies.inputs import (PARQUET_SUFFIXES, TEXT_SUFFIXES, ActivationMatrices, CheckedMatrices,
                                           check_matrices, matrices_from_table, read_activation_table)
from sitstand_cli.synergies.matching import MatchedSynergies, cosine_similarity, match_synergies
from sitstand_cli.synergies.nmf import nmf_best
from sitstand_cli.synergies.trapezoids import TrapezoidFit, fit_trapezoid_drive, fit_trapezoids, trapezoid

#: every name of the analysis, importable from here as before it was cut into rooms
__all__ = [
    "ActivationMatrices",
    "CheckedMatrices",
    "CountSelection",
    "DriveSynergies",
    "Factorisation",
    "FitMeasures",
    "MEASURES",
    "MatchedSynergies",
    "PARQUET_SUFFIXES",
    "REFERENCES",
    "RULES",
    "SynergyResult",
    "TEXT_SUFFIXES",
    "TrapezoidFit",
    "check_matrices",
    "check_threshold",
    "cosine_similarity",
    "drive_synergies",
    "extract_synergies",
    "factorise_repetitions",
    "fit_measures",
    "fit_trapezoids",
    "linear_fit_count",
    "match_synergies",
    "matrices_from_table",
    "read_activation_table",
    "select_count",
    "strength_weights",
    "trapezoid",
    "tukey_kramer_neighbours",
]


@dataclass(frozen=True)
class SynergyResult:
    """Everything the synergy step produces (see the module docstring for the chain)."""

    factorisation: Factorisation
    selection: CountSelection
    matched: MatchedSynergies
    trapezoids: TrapezoidFit | None
    warnings: list[str]
    weights: np.ndarray | None = None      # (m,) strength weights s, or None (unweighted)
    drive: "DriveSynergies | None" = None   # synergies of the repetitions' average (``average=``)

    @property
    def n(self) -> int:
        return self.selection.n


def strength_weights(fmax_n, moment_arm_m) -> np.ndarray:
    """Strength weights s_i = F_i^max ‖r_i‖ (r_i: muscle i's moment arms at the four joints),
    normalised to max 1: how much joint torque a unit of activation of muscle i makes."""
    s = np.asarray(fmax_n, float) * np.linalg.norm(np.asarray(moment_arm_m, float), axis=0)
    if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise SitstandError("strength weights need F^max > 0 and a non-zero moment arm for every muscle")
    return s / s.max()


@dataclass(frozen=True)
class DriveSynergies:
    """Synergies of one matrix (the repetitions' average) at a given N, in activation units.

    W: (m, n) W′ = diag(s)⁻¹ W_s (unweighted back). C: (n, t). trapezoids: with a time grid, W_s
    and the trapezoids are fitted together (:func:`fit_trapezoid_drive`) and C is then W_s's best
    non-negative C (what each trapezoid summarises); without one, the NMF's W, C and None.
    r2: fit of W′ C to M (unweighted); r2_weighted: of W_s C to diag(s) M; trapezoid_r2(_weighted):
    the same with the trapezoids for C (the activation the simulation is driven by).
    """

    W: np.ndarray
    C: np.ndarray
    trapezoids: TrapezoidFit | None
    weights: np.ndarray
    r2: float
    r2_weighted: float
    trapezoid_r2: float | None = None
    trapezoid_r2_weighted: float | None = None


def drive_synergies(M: np.ndarray, n: int, weights=None, *, time: np.ndarray | None = None, restarts: int = 5,
                    seed: int = 0, tol: float = 1e-6, max_iter: int = 1000) -> DriveSynergies:
    """Factorise diag(s) M ≈ W_s C at rank n (s = ``weights``, default all 1) and return
    W′ = diag(s)⁻¹ W_s, C and the trapezoids (with ``time``: W_s refitted with them, :class:`DriveSynergies`)."""
    M = np.asarray(M, float)
    s = np.ones(M.shape[0]) if weights is None else np.asarray(weights, float)
    # the per-group C solver (bit for bit as before issue 25): this fit drives the simulation, whose
    # gain design downstream is an optimiser that a rounding-level change of W (1e-13) can move to
    # another optimum (measured on sample_data/synth01: Kp by ~50 N·m/rad, angles by ~0.1–1°); one
    # matrix × 6 starts, so the faster solver would save nothing here (docs/synergies.md)
    fit = nmf_best((s[:, None] * M)[None], int(n), restarts=restarts, rng=seed, tol=tol, max_iter=max_iter,
                   c_solver="groups")
    Ws, C = fit.W[0], fit.C[0]
    traps = drive = None
    if time is not None:  # the drive: W_s refitted together with the trapezoids, from C's own (issue 21 item 4)
        drive = fit_trapezoid_drive(s[:, None] * M, fit_trapezoids(C, time), time)
        Ws, C, traps = drive.W_s, drive.C, drive.trapezoids
    W = Ws / s[:, None]
    r2 = fit_measures(M, W @ C).r2
    r2w = fit_measures(s[:, None] * M, Ws @ C).r2
    tr2 = tr2w = None
    if traps is not None:
        T = traps.evaluate(time)
        tr2, tr2w = float(fit_measures(M, W @ T).r2), float(fit_measures(s[:, None] * M, Ws @ T).r2)
    return DriveSynergies(W=W, C=C, trapezoids=traps, weights=s, r2=float(r2), r2_weighted=float(r2w),
                          trapezoid_r2=tr2, trapezoid_r2_weighted=tr2w)


def _drive_count(M: np.ndarray, n: int, n_max: int, measure: str, threshold: float, weights, *,
                 time: np.ndarray | None, **options) -> DriveSynergies:
    """The drive's synergies, from the rule's N up: the first N whose trapezoid drive (W_s T, the
    activation the simulation is given) fits diag(s) M above the count's threshold in the count's
    measure; the search stops at n_max or when one more synergy does not improve that fit (then
    the best so far). The rule's N is chosen on W_s C, and a trapezoid loses more of a C row the
    more bursts it has (issue 21 item 4; docs/synergies.md)."""
    best = drive_synergies(M, n, weights, time=time, **options)
    if best.trapezoids is None:
        return best
    fit = _trapezoid_fit(best, M, time, measure)
    for k in range(n + 1, min(n_max, M.shape[0]) + 1):
        if fit > threshold:
            break
        drive = drive_synergies(M, k, weights, time=time, **options)
        fit_k = _trapezoid_fit(drive, M, time, measure)
        if fit_k <= fit:
            break
        best, fit = drive, fit_k
    return best


def _trapezoid_fit(drive: DriveSynergies, M: np.ndarray, time: np.ndarray, measure: str) -> float:
    """The count's measure of the weighted trapezoid drive W_s T against diag(s) M."""
    s = drive.weights[:, None]
    return float(getattr(fit_measures(s * M, (s * drive.W) @ drive.trapezoids.evaluate(time)), measure))


def extract_synergies(
    matrices: Sequence[np.ndarray] | np.ndarray,
    *,
    n_max: int | None = None,
    measure: str = "r2",
    threshold: float = 0.95,
    rule: str = "anova",
    muscles: Sequence[str] | None = None,
    time: np.ndarray | None = None,
    reference: str | int = "mean",
    restarts: int = 5,
    svd_start: bool = True,
    seed: int | np.random.Generator = 0,
    tol: float = 1e-6,
    max_iter: int = 1000,
    clip_negative: bool = False,
    source: str | None = None,
    weights: np.ndarray | None = None,
    average: np.ndarray | None = None,
) -> SynergyResult:
    """Factorise, choose N, match the repetitions at that N and fit trapezoids to the mean C.

    ``weights`` (m,) > 0, e.g. :func:`strength_weights`: every repetition is factorised as
    diag(s) M_r ≈ W_s C (so the fit measures and the count are those of the weighted matrices)
    and the stored W are W′ = diag(s)⁻¹ W_s (activation units). ``average`` (m, t): also
    factorise this matrix (the repetitions' average) at the chosen N with the same weights
    (:func:`drive_synergies`, ``result.drive``).

    Options are those of :func:`factorise_repetitions`, :func:`select_count` and
    :func:`match_synergies`; ``time`` (s, shared grid) is used for the trapezoids, which are only
    fitted when all repetitions share one time grid (otherwise None, with a warning). ``source``
    (e.g. the file name) is put in front of the messages about the data. ``threshold`` must be
    0 < threshold ≤ 1 (checked before anything is factorised).

    The rank sweep: ``n_max=None`` (default) with the ``anova`` or ``threshold`` rule factorises
    N = 1, 2, … and stops once the fits computed decide the rule as the full sweep N = 1..number
    of muscles would (:func:`sweep_stop`; the ANOVA/Tukey tests are those of the full sweep,
    bounded over the ranks not factorised: ``select_count(…, n_max=…)``), at the latest at the
    number of muscles; the ``linear-fit`` rule, which needs the whole curve, sweeps N = 1..number
    of muscles. An explicit ``n_max`` sweeps N = 1..n_max in full (the tests over all of them).
    ``factorisation.settings`` records the ranks factorised and why the sweep stopped.
    """
    check_option("measure", measure, MEASURES)
    check_option("rule", rule, RULES)
    threshold = check_threshold(threshold)
    if weights is not None:
        weights = np.asarray(weights, float)
        mats = [np.asarray(M, float) for M in (matrices if not isinstance(matrices, np.ndarray) or matrices.ndim == 3 else [matrices])]
        if weights.shape != (mats[0].shape[0],) or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
            raise SitstandError(f"weights must be {mats[0].shape[0]} positive numbers (one per muscle), got shape {weights.shape}")
        matrices = [weights[:, None] * M for M in mats]
    stop = None
    if n_max is None and rule != "linear-fit":
        many = not isinstance(matrices, np.ndarray) or matrices.ndim == 3
        n_rep = len(matrices) if many else 1
        n_muscles = np.shape(matrices[0] if many else matrices)[0]
        stop = sweep_stop(measure=measure, threshold=threshold, rule=rule, n_repetitions=n_rep, n_max=n_muscles)
    fac = factorise_repetitions(matrices, n_max, muscles=muscles, restarts=restarts, svd_start=svd_start,
                                seed=seed, tol=tol, max_iter=max_iter, clip_negative=clip_negative,
                                source=source, stop=stop)
    sel = select_count(fac, measure=measure, threshold=threshold, rule=rule, n_max=fac.settings["n_max"])
    n = sel.n
    fit_n = fac.fits.loc[fac.fits["n"] == n].sort_values("repetition")[measure].to_numpy()
    matched = match_synergies(fac.W[n - 1], fac.C[n - 1], reference=reference, fit=fit_n)
    notes = list(fac.warnings) + list(sel.warnings)
    traps = None
    if matched.C_mean is None:
        _warn("repetitions have different lengths: C is not averaged and no trapezoid is fitted "
              "(resample them to a common grid)", notes)
    else:
        traps = fit_trapezoids(matched.C_mean, time)
    if weights is not None:  # W′ = diag(s)⁻¹ W_s: back in activation units (C unchanged)
        matched = replace(matched, W=matched.W / weights[None, :, None], W_mean=matched.W_mean / weights[:, None],
                          W_sd=matched.W_sd / weights[:, None])
    drive = None
    if average is not None:
        drive = _drive_count(average, n, fac.settings["n_max"], measure, threshold, weights, time=time, restarts=restarts,
                             seed=seed if isinstance(seed, int) else 0, tol=tol, max_iter=max_iter)
    return SynergyResult(factorisation=fac, selection=sel, matched=matched, trapezoids=traps, warnings=notes,
                         weights=weights, drive=drive)

