"""Statistics between groups or paired conditions (issue 24; docs/group.md).

Scalars: Welch's t and Mann–Whitney U for two independent groups, the paired t and Wilcoxon's
signed-rank test for paired conditions (scipy), with effect sizes (Hedges' g; the rank-biserial
correlation) and Holm's correction within each test over the family of outcomes. Checked and
reported, never silently assumed: normality (Shapiro–Wilk per group or of the differences, n ≥ 3),
equal group sizes, the ratio of the SDs. Curves: :mod:`.spm`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

#: Below this p, Shapiro–Wilk's normality is "doubtful" in the table (the rank tests stand beside).
NORMALITY_ALPHA = 0.05


def hedges_g(a: np.ndarray, b: np.ndarray) -> float:
    """Hedges' g of two independent samples: (mean a − mean b) / pooled SD, times the small-sample
    correction J = 1 − 3 / (4 (n_a + n_b) − 9) (Hedges 1981)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    na, nb = len(a), len(b)
    if na < 2 or nb < 2:
        return math.nan
    sp = math.sqrt(((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / (na + nb - 2))
    if sp == 0:
        return math.nan
    return float((a.mean() - b.mean()) / sp * (1.0 - 3.0 / (4.0 * (na + nb) - 9.0)))


def hedges_gz(diff: np.ndarray) -> float:
    """The paired effect size: mean difference / SD of the differences (d_z) times
    J = 1 − 3 / (4 (n − 1) − 1)."""
    d = np.asarray(diff, float)
    n = len(d)
    if n < 2 or d.std(ddof=1) == 0:
        return math.nan
    return float(d.mean() / d.std(ddof=1) * (1.0 - 3.0 / (4.0 * (n - 1) - 1.0)))


def rank_biserial(a: np.ndarray, b: np.ndarray) -> float:
    """The rank-biserial correlation of two independent samples: P(a > b) − P(a < b) over all
    pairs (= 2 U_a / (n_a n_b) − 1, ties counting half); +1 when every a exceeds every b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) == 0 or len(b) == 0:
        return math.nan
    d = a[:, None] - b[None, :]
    return float((np.sum(d > 0) - np.sum(d < 0)) / d.size)


def rank_biserial_paired(diff: np.ndarray) -> float:
    """The matched-pairs rank-biserial correlation (R+ − R−) / (R+ + R−) over the non-zero
    differences (Kerby 2014); +1 when every difference is positive."""
    d = np.asarray(diff, float)
    d = d[d != 0]
    if len(d) == 0:
        return math.nan
    r = stats.rankdata(np.abs(d))
    return float((r[d > 0].sum() - r[d < 0].sum()) / r.sum())


def holm(p: np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values (NaN kept NaN, not counted): the k-th smallest of m
    is max over j ≤ k of (m − j + 1) p_(j), capped at 1."""
    p = np.asarray(p, float)
    out = np.full(p.shape, math.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = len(ok)
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    adj = np.maximum.accumulate((m - np.arange(m)) * p[order])
    out[order] = np.minimum(adj, 1.0)
    return out


def _shapiro(x: np.ndarray) -> float:
    x = np.asarray(x, float)
    if len(x) < 3 or np.ptp(x) == 0:
        return math.nan
    return float(stats.shapiro(x).pvalue)


@dataclass(frozen=True)
class Design:
    """What is compared: ``by`` (the attribute whose levels are the groups) and, for paired
    conditions, ``paired_by`` (the attribute whose two levels are compared within each subject
    id; ``by`` is then ignored)."""

    by: str = "group"
    paired_by: str | None = None


def _quiet(fn, *args, **kw):
    """A scipy test without its own warnings (small samples, ties): what they say is in the
    table's checks (n, normality, ties)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kw)


def compare_two(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Welch's t and Mann–Whitney U of two independent samples (NaN values left out), with
    Hedges' g, the rank-biserial correlation and the checks."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    row = {"n_a": len(a), "n_b": len(b), "mean_a": _mean(a), "sd_a": _sd(a), "mean_b": _mean(b), "sd_b": _sd(b),
           "difference": _mean(a) - _mean(b), "t": math.nan, "df": math.nan, "p_t": math.nan, "U": math.nan,
           "p_u": math.nan, "hedges_g": hedges_g(a, b), "rank_biserial": rank_biserial(a, b),
           "shapiro_p_a": _shapiro(a), "shapiro_p_b": _shapiro(b)}
    if len(a) >= 2 and len(b) >= 2 and (np.ptp(a) > 0 or np.ptp(b) > 0):
        t = _quiet(stats.ttest_ind, a, b, equal_var=False)
        row |= {"t": float(t.statistic), "p_t": float(t.pvalue), "df": float(t.df)}
    if len(a) >= 1 and len(b) >= 1 and not (np.ptp(np.concatenate([a, b])) == 0):
        u = _quiet(stats.mannwhitneyu, a, b, alternative="two-sided")
        row |= {"U": float(u.statistic), "p_u": float(u.pvalue)}
    return row


def compare_paired(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """The paired t and Wilcoxon's signed-rank test of a − b (pairs with a NaN left out), with
    Hedges' g_z, the matched-pairs rank-biserial correlation and the normality of the differences."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    d = a - b
    row = {"n_a": len(a), "n_b": len(b), "mean_a": _mean(a), "sd_a": _sd(a), "mean_b": _mean(b), "sd_b": _sd(b),
           "difference": _mean(d), "t": math.nan, "df": math.nan, "p_t": math.nan, "U": math.nan, "p_u": math.nan,
           "hedges_g": hedges_gz(d), "rank_biserial": rank_biserial_paired(d),
           "shapiro_p_a": _shapiro(d), "shapiro_p_b": math.nan}
    if len(d) >= 2 and np.ptp(d) > 0:
        t = _quiet(stats.ttest_rel, a, b)
        row |= {"t": float(t.statistic), "p_t": float(t.pvalue), "df": float(len(d) - 1)}
    if np.any(d != 0):
        w = _quiet(stats.wilcoxon, a, b)
        row |= {"U": float(w.statistic), "p_u": float(w.pvalue)}
    return row


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else math.nan


def _sd(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if len(x) >= 2 else math.nan


def pairs_of(subjects: pd.DataFrame, design: Design) -> tuple[list[tuple[str, str]], str, str]:
    """The comparisons (level a, level b) of the design, the attribute compared and its kind:
    every pair of the attribute's levels, in sorted order ('independent' or 'paired')."""
    key = design.paired_by or design.by
    if key not in subjects.columns:
        from ..errors import SitstandError

        raise SitstandError(f"--{'paired-by' if design.paired_by else 'by'} {key}: no subject has the attribute "
                            f"{key!r} (give it in each subject file's [subject] table, e.g. {key} = \"…\")")
    levels = sorted({str(v) for v in subjects[key].dropna()})
    pairs = [(levels[i], levels[j]) for i in range(len(levels)) for j in range(i + 1, len(levels))]
    return pairs, key, "paired" if design.paired_by else "independent"


def scalar_table(subjects: pd.DataFrame, outcomes: list[str], design: Design) -> pd.DataFrame:
    """One row per outcome × comparison: the two samples' n, mean, SD, the tests, effect sizes,
    the checks, and Holm's adjusted p within each test (``p_t_holm``, ``p_u_holm``) over every
    row (all outcomes and comparisons: the family). Paired: subjects with the same
    ``subject_id`` under the two levels of ``paired_by``."""
    pairs, key, kind = pairs_of(subjects, design)
    rows = []
    levels = subjects[key].astype(str).where(subjects[key].notna())
    for la, lb in pairs:
        if kind == "paired":
            A = subjects[levels == la].groupby("subject_id")[outcomes].mean()
            B = subjects[levels == lb].groupby("subject_id")[outcomes].mean()
            ids = A.index.intersection(B.index)
            A, B = A.loc[ids], B.loc[ids]
        else:
            A, B = subjects[levels == la], subjects[levels == lb]
        for o in outcomes:
            a = pd.to_numeric(A[o], errors="coerce").to_numpy(float)
            b = pd.to_numeric(B[o], errors="coerce").to_numpy(float)
            r = compare_paired(a, b) if kind == "paired" else compare_two(a, b)
            rows.append({"outcome": o, "attribute": key, "level_a": la, "level_b": lb, "design": kind} | r)
    table = pd.DataFrame(rows)
    if table.empty:
        return table
    table["p_t_holm"] = holm(table["p_t"].to_numpy(float))
    table["p_u_holm"] = holm(table["p_u"].to_numpy(float))
    table["equal_n"] = table["n_a"] == table["n_b"]
    table["sd_ratio"] = table["sd_a"] / table["sd_b"]
    sh = table[["shapiro_p_a", "shapiro_p_b"]].min(axis=1, skipna=True)
    table["normality"] = np.where(sh.isna(), "not checked (n < 3)",
                                  np.where(sh < NORMALITY_ALPHA, "doubtful (Shapiro–Wilk p < 0.05)", "not rejected"))
    return table


def default_outcomes(subjects: pd.DataFrame, attributes: set[str]) -> list[str]:
    """The family of outcomes tested by default: the numeric subject columns that describe the
    rise (phase durations, angles, trunk flexion, torques per kg, m′ peaks, synergy N and fit,
    simulate's errors) — not the attributes, the body, counts of repetitions, window times or
    torques in N·m (their per-kg twins are tested)."""
    skip = {"n_repetitions", "n_dropped", "phase1_s", "phase3_s", "phase4_s", "body_mass_kg", "height_m"} | attributes
    out = []
    for c in subjects.columns:
        if c in skip or c.endswith("_nm") or (c.endswith("_s") and not c.endswith(("momentum_s", "transfer_s", "extension_s", "rise_s"))):
            continue
        if c.startswith("sim_") and not c.endswith(("_deg", "_n")):
            continue
        col = pd.to_numeric(subjects[c], errors="coerce") if subjects[c].dtype != bool else None
        if col is None or pd.api.types.is_bool_dtype(subjects[c]) or col.notna().sum() == 0:
            continue
        if subjects[c].dtype == object and col.notna().sum() < subjects[c].notna().sum():
            continue  # text
        out.append(c)
    return out
