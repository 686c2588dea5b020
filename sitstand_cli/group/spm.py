"""Statistical parametric mapping of the curves over the rise (spm1d; issue 24, docs/group.md).

Each curve is one value per subject per point of the rise (0–100 %, :data:`CURVE_POINTS`),
the mean over the subject's kept repetitions. Two independent groups: spm1d's two-sample t
with unequal variances (Welch); paired conditions: the paired t. Inference at α two-tailed by
random field theory (the threshold t* for the whole curve, so one curve's test holds its
family-wise error at α over the rise); each supra-threshold cluster with its extent (start
and end in % of the rise) and its p-value. Curves are separate tests (no correction across
curves: say which curve answers the question before looking).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np


@dataclass
class SpmResult:
    """One curve's SPM{t}: the t curve, the threshold, the clusters (start %, end %, p, sign)."""

    curve: str
    level_a: str
    level_b: str
    design: str
    n_a: int
    n_b: int
    t: np.ndarray
    threshold: float
    clusters: list[dict[str, float]] = field(default_factory=list)
    mean_a: np.ndarray | None = None
    sd_a: np.ndarray | None = None
    mean_b: np.ndarray | None = None
    sd_b: np.ndarray | None = None
    note: str = ""

    @property
    def significant(self) -> bool:
        return bool(self.clusters)


def _percent(i: float, n: int) -> float:
    return 100.0 * float(i) / (n - 1)


def spm_two(a: np.ndarray, b: np.ndarray, *, alpha: float = 0.05, paired: bool = False, curve: str = "",
            level_a: str = "a", level_b: str = "b") -> SpmResult:
    """SPM{t} of the curves ``a`` (n_a × Q) against ``b`` (n_b × Q): Welch two-sample, or paired
    (rows matched). Needs ≥ 3 subjects a side (2 paired); fewer, or a curve without variance,
    gives no test (``note`` says why). Rows with a NaN (a subject without this curve) are left out
    (paired: the pair)."""
    import spm1d

    a, b = np.asarray(a, float), np.asarray(b, float)
    if paired:  # pairs where both subjects have the curve
        ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
        a, b = a[ok], b[ok]
    else:  # the subjects that have the curve
        a, b = a[np.isfinite(a).all(axis=1)], b[np.isfinite(b).all(axis=1)]
    q = a.shape[1]
    res = SpmResult(curve, level_a, level_b, "paired" if paired else "independent", len(a), len(b),
                    np.full(q, math.nan), math.nan, [], a.mean(0) if len(a) else None,
                    a.std(0, ddof=1) if len(a) > 1 else None, b.mean(0) if len(b) else None,
                    b.std(0, ddof=1) if len(b) > 1 else None)
    if (paired and len(a) < 3) or (not paired and min(len(a), len(b)) < 3):
        res.note = "too few subjects for SPM (needs 3 per group, 3 pairs)"
        return res
    tiny = 1e-12 * max(1.0, float(np.abs(np.concatenate([a, b])).max()))
    spreads = [(a - b).std(0)] if paired else [a.std(0), b.std(0)]
    if not all(np.all(sd > tiny) for sd in spreads):
        res.note = ("no variance within a group at some point of the rise (e.g. an activation at its bound 0 in "
                    "every subject): no SPM")
        return res
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # spm1d's own notes (smoothness estimates) stay out of pytest -W error
            t = spm1d.stats.ttest_paired(a, b) if paired else spm1d.stats.ttest2(a, b, equal_var=False)
            ti = t.inference(alpha, two_tailed=True, interp=True)
    except Exception as exc:  # spm1d's SPM1DError and numerical failures: said, never a crash
        res.note = f"spm1d could not test this curve: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}"
        return res
    res.t = np.asarray(ti.z, float)
    res.threshold = float(ti.zstar)
    for c in ti.clusters:
        x0, x1 = c.endpoints
        res.clusters.append({"start_pct": _percent(x0, q), "end_pct": _percent(x1, q), "p": float(c.P),
                             "sign": 1.0 if float(np.nanmean(res.t[int(math.floor(x0)):int(math.ceil(x1)) + 1])) > 0 else -1.0})
    return res


def spm_curves(curves: dict[str, np.ndarray], groups: dict[str, np.ndarray], pairs: list[tuple[str, str]], *,
               paired_index: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] | None = None,
               alpha: float = 0.05) -> list[SpmResult]:
    """SPM of every curve for every comparison: ``groups`` level -> the curve rows of its subjects;
    with ``paired_index`` (a, b) -> (rows of a, rows of b) matched by subject, the paired test."""
    out = []
    for name, y in curves.items():
        for la, lb in pairs:
            if paired_index is not None:
                ia, ib = paired_index[(la, lb)]
                out.append(spm_two(y[ia], y[ib], alpha=alpha, paired=True, curve=name, level_a=la, level_b=lb))
            else:
                out.append(spm_two(y[groups[la]], y[groups[lb]], alpha=alpha, curve=name, level_a=la, level_b=lb))
    return out
