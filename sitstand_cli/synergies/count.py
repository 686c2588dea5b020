"""The number of synergies (SPEC §5): ANOVA + Tukey–Kramer rule (default), the plain threshold
rule, or the linear-fit rule of musclesyneRgies (:func:`select_count`)."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import optimize, special, stats

from sitstand_cli.errors import SitstandError, check_option
from sitstand_cli.synergies._common import MEASURES, RULES, _warn, check_threshold
from sitstand_cli.synergies.factorise import Factorisation


@dataclass(frozen=True)
class CountSelection:
    """The chosen number of synergies and why.

    Attributes:
        n: chosen number of synergies.
        rule: the rule actually applied (``anova`` may fall back to ``threshold``).
        measure, threshold: the settings.
        reason: one human-readable sentence (or a few) saying how n was chosen.
        summary: per n: ``n``, ``mean``, ``sd``, ``count`` of the measure over repetitions.
        anova: ``{"F": …, "p": …}`` of the one-way ANOVA over n, or None when not run.
        tukey: per neighbouring pair: ``n``, ``n_next``, ``mean_difference`` (mean at n+1 minus
            mean at n), ``p``, ``ci_low``, ``ci_high`` (95 %); empty when not run.
        linear_fit_mse: per start n of the linear-fit rule, the MSE of the line through
            n..n_max (empty unless that rule ran).
        warnings: conditions warned about.
        fallback: True when the rule's own criterion chose no N and n is its fallback (the
            ANOVA rule's smallest N over the threshold, N_max when no N reaches the threshold,
            the linear-fit rule's N_max − 1).
    """

    n: int
    rule: str
    measure: str
    threshold: float
    reason: str
    summary: pd.DataFrame
    anova: dict | None
    tukey: pd.DataFrame
    linear_fit_mse: pd.DataFrame
    warnings: list[str]
    fallback: bool = False


def _threshold_choice(summary: pd.DataFrame, threshold: float, measure: str, notes: list[str]) -> tuple[int, str]:
    over = summary.loc[summary["mean"] > threshold, "n"]
    if len(over):
        n = int(over.iloc[0])
        return n, f"smallest N whose mean {measure} exceeds {threshold:g}: N = {n} (mean {summary.set_index('n').loc[n, 'mean']:.4f})"
    n = int(summary["n"].max())
    msg = f"no N reaches mean {measure} > {threshold:g} (best {summary['mean'].max():.4f}); chose N_max = {n}"
    _warn(msg, notes)
    return n, msg


def _reaches(summary: pd.DataFrame, threshold: float) -> bool:
    return bool((summary["mean"] > threshold).any())


def linear_fit_count(curve: Sequence[float], mse_min: float = 1e-4) -> tuple[int, np.ndarray]:
    """The R²-curve linear-fit rule of musclesyneRgies (Santuz et al.), for one fit curve.

    ``curve[n - 1]`` is the fit at n = 1..n_max. For n = 1, 2, …: fit a straight line (least
    squares) to the points n..n_max and compute the mean squared residual; the chosen count is
    the first n whose MSE is ≤ ``mse_min``. The line always has at least three points, so the
    search stops at n_max − 1, which is chosen when no earlier n qualifies.

    Returns the count and the MSE for each n tried (NaN where not reached).
    """
    y = np.asarray(curve, dtype=float)
    n_max = y.size
    if n_max < 3:
        raise SitstandError(f"linear-fit rule: needs n_max ≥ 3 (got {n_max})")
    mse = np.full(n_max, np.nan)
    for n in range(1, n_max - 1):
        x = np.arange(n, n_max + 1, dtype=float)
        yy = y[n - 1:]
        coef = np.polyfit(x, yy, 1)
        mse[n - 1] = np.mean((np.polyval(coef, x) - yy) ** 2)
        if mse[n - 1] <= mse_min:
            return n, mse
    return n_max - 1, mse


#: Gauss–Legendre nodes of :func:`studentized_range_sf`: z (the inner integral over [−9, 9]) and log s
#: (the outer one; more where the dof are few and the distribution of s is wide). Measured against
#: an integration with 2× the nodes and against scipy: |Δp| ≤ 3e-13 for k = 2..20, dof ≥ 4.
_SR_Z_NODES, _SR_S_NODES, _SR_S_NODES_FEW_DOF = 128, 48, 96

#: Below this many degrees of freedom :func:`studentized_range_sf` is scipy's (heavy tails of s).
_SR_MIN_DOF = 4


@functools.lru_cache(maxsize=8)
def _legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.polynomial.legendre.leggauss(n)


def studentized_range_sf(q, k: int, dof: float) -> np.ndarray:
    """P(Q > q) of the studentized range of k means with ``dof`` degrees of freedom, for an array
    of q ≥ 0: the double integral of ``scipy.stats.studentized_range.sf`` by fixed Gauss–Legendre
    rules, all q at once (scipy integrates each q adaptively: ~15 ms per value, the count rule's
    largest cost outside the NMF). With s = S/σ (density of √(χ²_dof/dof)) and Φ, φ the normal
    cdf and pdf: P(Q > q) = ∫ g(s) k ∫ φ(z) [Φ(z)^(k−1) − (Φ(z) − Φ(z − q s))^(k−1)] dz ds, the outer
    integral over log s between the 1e-16 and 1 − 1e-16 quantiles, the inner over z ∈ [−9, 9]
    (φ < 1e-18 outside). Agrees with scipy to ~1e-13 (scipy's own floor: it returns 1.4e-13
    for p that are smaller; tests/test_synergies.py); dof < 4: scipy's."""
    q = np.asarray(q, dtype=float)
    if dof < _SR_MIN_DOF:
        return np.asarray(stats.studentized_range.sf(q, k, dof), dtype=float)
    qs = q.reshape(-1)
    s_lo = np.sqrt(2.0 * special.gammaincinv(dof / 2.0, 1e-16) / dof)
    s_hi = np.sqrt(2.0 * special.gammainccinv(dof / 2.0, 1e-16) / dof)
    x, w = _legendre(_SR_S_NODES if dof >= 30 else _SR_S_NODES_FEW_DOF)
    lo, hi = np.log(s_lo), np.log(s_hi)
    t = 0.5 * (hi - lo) * x + 0.5 * (hi + lo)
    s = np.exp(t)
    # density of s in log s (the Jacobian s included), times the weights
    log_g = (0.5 * dof * np.log(dof) - special.gammaln(0.5 * dof) - (0.5 * dof - 1.0) * np.log(2.0)
             + dof * t - 0.5 * dof * s * s)
    gw = np.exp(log_g) * (0.5 * (hi - lo) * w)
    xz, wz = _legendre(_SR_Z_NODES)
    z = 9.0 * xz
    cdf_z = special.ndtr(z)
    inner_w = k * 9.0 * wz * np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)
    diff = cdf_z - special.ndtr(z - (qs[:, None] * s[None, :])[:, :, None])     # (q, s, z)
    tail = cdf_z ** (k - 1) - diff ** (k - 1)
    return np.clip((tail @ inner_w) @ gw, 0.0, 1.0).reshape(q.shape)


@functools.lru_cache(maxsize=64)
def _studentized_range_ppf(q: float, k: int, dof: float) -> float:
    """The q-quantile of the studentized range: the root of 1 − :func:`studentized_range_sf` = q
    (``brentq`` to 1e-13 in the quantile; scipy's ppf is the same root search over its adaptive
    integrals, ~0.2 s), remembered: the chain's three synergy analyses have the same
    repetitions and N range, so the same (q, k, dof)."""
    if dof < _SR_MIN_DOF:
        return float(stats.studentized_range.ppf(q, k, dof))

    def excess(x: float) -> float:
        return float(studentized_range_sf(np.array([x]), k, dof)[0]) - (1.0 - q)

    hi = 8.0
    while excess(hi) > 0.0:
        hi *= 2.0
    return float(optimize.brentq(excess, 0.0, hi, xtol=1e-13, rtol=1e-14))


def tukey_kramer_neighbours(groups: Sequence[np.ndarray], alpha: float = 0.05) -> pd.DataFrame:
    """Tukey–Kramer tests of each group against the next (group i+1 vs i), the comparisons the
    count rule needs, with the studentized range distribution over all k groups — the same
    statistic, p-value and interval as ``scipy.stats.tukey_hsd`` gives for those pairs, without
    its other k(k−1)/2 − (k−1) p-values (the slow part: ~1.3 s for 13 groups).

    Returns ``mean_difference`` (mean of i+1 minus mean of i), ``p``, ``ci_low``, ``ci_high``.
    """
    k = len(groups)
    n = np.array([len(g) for g in groups], dtype=float)
    means = np.array([np.mean(g) for g in groups])
    dof = n.sum() - k
    mse = sum(float(((np.asarray(g) - m) ** 2).sum()) for g, m in zip(groups, means)) / dof
    diff = means[1:] - means[:-1]
    se = np.sqrt(mse / 2.0 * (1.0 / n[1:] + 1.0 / n[:-1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.abs(diff) / se
    pvals = np.where(np.isfinite(q), studentized_range_sf(np.where(np.isfinite(q), q, 0.0), k, dof), np.nan)
    half = _studentized_range_ppf(1 - alpha, k, dof) * se
    return pd.DataFrame({"mean_difference": diff, "p": pvals, "ci_low": diff - half, "ci_high": diff + half})


def select_count(
    fits: pd.DataFrame | Factorisation,
    *,
    measure: str = "r2",
    threshold: float = 0.95,
    rule: str = "anova",
    alpha: float = 0.05,
    mse_min: float = 1e-4,
    n_max: int | None = None,
) -> CountSelection:
    """Choose the number of synergies from a fit table (SPEC §5).

    Args:
        fits: the ``fits`` table of :func:`factorise_repetitions` (or the Factorisation).
        measure: ``vaf``, ``r2`` (default) or ``r2_grand``.
        threshold: the mean fit a count must exceed (default 0.95; 0 < threshold ≤ 1).
        rule: ``anova`` (default) — one-way ANOVA of the measure over N across repetitions, then
            Tukey–Kramer between neighbouring N: the smallest N whose mean exceeds the threshold
            and whose step to N+1 is not significant (p ≥ alpha); if none, the smallest N over
            the threshold (N_max itself has no step to test, so it is reached only through
            this fallback); ``threshold`` — the smallest N over the threshold; ``linear-fit`` —
            :func:`linear_fit_count` on the mean curve over repetitions (threshold unused).
            With a single repetition the ANOVA is impossible: warned, and the threshold rule is
            used. In every rule, if no N reaches the threshold, N_max is chosen with a warning.
        alpha: significance level (default 0.05). mse_min: linear-fit rule's MSE bound (1e-4).
        n_max: the N_max the ``anova`` rule is for (default: the table's largest N). Larger than
            the table's N = 1..K (an adaptive sweep that stopped at K, :func:`sweep_stop`): the
            ANOVA and the Tukey–Kramer tests are those of the sweep N = 1..n_max, bounded over
            every value the ranks K+1..n_max could take (:func:`_bounded_decision`); the table
            must decide the rule (else SitstandError). The Tukey table's ``p`` is then the
            largest p-value those ranks allow and ``p_min`` the smallest; ``anova`` holds the
            smallest F and the largest p (``"bounds": True``).
    """
    check_option("measure", measure, MEASURES)
    check_option("rule", rule, RULES)
    threshold = check_threshold(threshold)
    if not 0 < alpha < 1:
        raise SitstandError(f"invalid value {alpha!r} for alpha: expected 0 < alpha < 1")
    table = fits.fits if isinstance(fits, Factorisation) else fits
    notes: list[str] = []
    summary = (table.groupby("n")[measure].agg(["mean", "std", "count"]).reset_index()
               .rename(columns={"std": "sd"}).sort_values("n").reset_index(drop=True))
    ns = summary["n"].to_numpy()
    n_rep = int(table["repetition"].nunique())
    tukey = pd.DataFrame(columns=["n", "n_next", "mean_difference", "p", "ci_low", "ci_high"])
    lin = pd.DataFrame(columns=["n", "mse"])
    anova = None
    applied = rule
    if rule == "linear-fit":
        n, mse = linear_fit_count(summary["mean"].to_numpy(), mse_min)
        lin = pd.DataFrame({"n": ns, "mse": mse})
        reason = (f"linear-fit rule on the mean {measure} curve: smallest N whose straight-line fit "
                  f"over N..{ns.max()} has MSE ≤ {mse_min:g}: N = {n}")
        if not np.isfinite(mse[n - 1]) or mse[n - 1] > mse_min:
            reason = (f"linear-fit rule on the mean {measure} curve: no N up to {ns.max() - 2} has MSE ≤ "
                      f"{mse_min:g}; chose N_max − 1 = {n}")
            _warn(reason, notes)
        return CountSelection(n=n, rule=rule, measure=measure, threshold=threshold, reason=reason,
                              summary=summary, anova=None, tukey=tukey, linear_fit_mse=lin, warnings=notes,
                              fallback=not (np.isfinite(mse[n - 1]) and mse[n - 1] <= mse_min))
    if rule == "anova" and n_rep < 2:
        _warn("one repetition only: the ANOVA over N is impossible; used the threshold rule", notes)
        applied = "threshold"
    if rule == "anova" and applied == "anova" and len(ns) < 2:
        _warn("only one N factorised: the ANOVA over N is impossible; used the threshold rule", notes)
        applied = "threshold"
    if applied == "threshold":
        n, why = _threshold_choice(summary, threshold, measure, notes)
        reason = why if rule == "threshold" else "one repetition only (no ANOVA); " + why
        return CountSelection(n=n, rule=applied, measure=measure, threshold=threshold, reason=reason,
                              summary=summary, anova=None, tukey=tukey, linear_fit_mse=lin, warnings=notes,
                              fallback=not _reaches(summary, threshold))
    groups = [table.loc[table["n"] == k, measure].to_numpy(dtype=float) for k in ns]
    if n_max is not None and n_max > ns.max():
        if not np.array_equal(ns, np.arange(1, len(ns) + 1)):
            raise SitstandError(f"select_count: n_max = {n_max} needs the fits of N = 1..K, got N = {ns.tolist()}")
        bounded = _bounded_decision(groups, int(n_max), threshold, alpha, n_rep, pvalues=True)
        if bounded is None:
            raise SitstandError(f"select_count: the fits of N = 1..{ns.max()} do not decide the anova rule over "
                                f"N = 1..{n_max}: factorise more ranks")
        n, anova, tukey, anova_txt = bounded
        tukey.insert(0, "n", ns[:-1])
        tukey.insert(1, "n_next", ns[1:])
        i = n - 1
        reason = (f"{anova_txt}; N = {n} is the smallest N with mean {measure} {summary['mean'].iloc[i]:.4f} > "
                  f"{threshold:g} and step {n}→{n + 1} not significant (p ≥ {tukey['p_min'].iloc[i]:.3g} whatever the fits of "
                  f"N = {ns.max() + 1}..{n_max})")
        return CountSelection(n=n, rule="anova", measure=measure, threshold=threshold, reason=reason,
                              summary=summary, anova=anova, tukey=tukey, linear_fit_mse=lin, warnings=notes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # constant groups (e.g. N = muscles, fit 1) are handled below
        F, p = stats.f_oneway(*groups)
        tukey = tukey_kramer_neighbours(groups, alpha)
    tukey.insert(0, "n", ns[:-1])
    tukey.insert(1, "n_next", ns[1:])
    anova = {"F": float(F), "p": float(p)}
    step_p = tukey["p"].to_numpy(dtype=float)
    means = summary["mean"].to_numpy()
    if not np.isfinite(p):
        # every group constant and equal: no effect of N at all
        significant = np.zeros(len(ns) - 1, dtype=bool)
        anova_txt = "ANOVA undefined (no variance at any N): no step counted as significant"
    elif p >= alpha:
        significant = np.zeros(len(ns) - 1, dtype=bool)
        anova_txt = f"ANOVA over N not significant (F = {F:.3g}, p = {p:.3g}): no step counted as significant"
    else:
        # NaN p (two constant neighbours) means no difference: not significant
        significant = np.nan_to_num(step_p, nan=1.0) < alpha
        anova_txt = f"ANOVA over N significant (F = {F:.3g}, p = {p:.3g}); Tukey–Kramer between neighbours"
    # N_max has no step to N+1, so it is never a candidate of this rule (only of the fallback)
    for i, k in enumerate(ns[:-1]):
        if means[i] > threshold and not significant[i]:
            n = int(k)
            reason = (f"{anova_txt}; N = {n} is the smallest N with mean {measure} {means[i]:.4f} > "
                      f"{threshold:g} and step {n}→{n + 1} not significant (p = {step_p[i]:.3g})")
            return CountSelection(n=n, rule="anova", measure=measure, threshold=threshold, reason=reason,
                                  summary=summary, anova=anova, tukey=tukey, linear_fit_mse=lin, warnings=notes)
    n, why = _threshold_choice(summary, threshold, measure, notes)
    if means.max() > threshold:
        msg = (f"{anova_txt}; no N over the threshold has a non-significant step to N+1; fell back to "
               f"the {why}")
        _warn(msg, notes)
    else:
        msg = f"{anova_txt}; {why}"
    return CountSelection(n=n, rule="anova", measure=measure, threshold=threshold, reason=msg,
                          summary=summary, anova=anova, tukey=tukey, linear_fit_mse=lin, warnings=notes,
                          fallback=True)


def _bounded_decision(groups: Sequence[np.ndarray], n_max: int, threshold: float, alpha: float, n_rep: int,
                      *, pvalues: bool):
    """The ``anova`` rule over N = 1..n_max from the fits of N = 1..K only (K = len(groups) < n_max),
    or None when those fits do not decide it.

    What ranks K+1..n_max leave open is their within-group sum of squares: the Tukey–Kramer tests
    of the full sweep use k = n_max groups, dof = (all fits) − n_max and the pooled within-group
    variance MSE of all n_max groups; k and dof are known, MSE lies in [SSW_K / dof,
    (SSW_K + (n_max − K)·R·(1 − lo)²/4) / dof] (SSW_K: the computed groups' sum of squares; each
    higher group holds R fits in [lo, 1], lo = the worst fit at rank K — one more synergy does not
    fit a repetition worse — so its sum of squares is at most R(1 − lo)²/4, Popoviciu). A step is
    significant for sure when its studentized range q at the largest MSE exceeds the critical
    value, not significant for sure when q at the smallest MSE does not. The ANOVA's F is at
    least SSB_K/(n_max − 1)/MSE_max (the between-group sum of squares of all groups is at least
    that of the computed ones about their own mean); the rule is decided when that F is
    significant, and, going up from N = 1, every N over the threshold before the chosen one has a
    step significant for sure and the chosen one a step not significant for sure.

    Returns (n, anova, tukey, text) with the p-values (``pvalues``; else only n is set).
    """
    k = len(groups)
    sizes = np.array([len(g) for g in groups], dtype=float)
    means = np.array([np.mean(g) for g in groups])
    dof = sizes.sum() + (n_max - k) * n_rep - n_max
    if k < 2 or dof <= 0:
        return None
    ssw = sum(float(((np.asarray(g) - mu) ** 2).sum()) for g, mu in zip(groups, means))
    lo = float(np.min(groups[-1]))
    mse_lo = ssw / dof
    mse_hi = (ssw + (n_max - k) * n_rep * (1.0 - lo) ** 2 / 4.0) / dof
    grand = float((sizes * means).sum() / sizes.sum())
    f_lo = float((sizes * (means - grand) ** 2).sum()) / (n_max - 1) / mse_hi if mse_hi > 0 else np.nan
    p_anova = float(stats.f.sf(f_lo, n_max - 1, dof)) if np.isfinite(f_lo) else np.nan
    if not p_anova < alpha:
        return None
    q_crit = _studentized_range_ppf(1 - alpha, n_max, dof)
    diff = means[1:] - means[:-1]
    inv = 1.0 / sizes[1:] + 1.0 / sizes[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        q_big = np.abs(diff) / np.sqrt(mse_lo / 2.0 * inv)    # the largest q (smallest MSE)
        q_small = np.abs(diff) / np.sqrt(mse_hi / 2.0 * inv)  # the smallest q (largest MSE)
    sure_sig = np.nan_to_num(q_small, nan=0.0) > q_crit
    sure_ns = ~(np.nan_to_num(q_big, nan=0.0) > q_crit)
    n = None
    for i in range(k - 1):
        if means[i] > threshold:
            if sure_ns[i]:
                n = i + 1
                break
            if not sure_sig[i]:
                return None
    if n is None or not pvalues:
        return None if n is None else (n, None, None, "")

    both = np.concatenate([q_small, q_big])   # one call: the integrals of all q share their nodes
    p = np.where(np.isfinite(both), studentized_range_sf(np.where(np.isfinite(both), both, 0.0), n_max, dof), np.nan)
    p_max, p_min = p[:k - 1], p[k - 1:]
    half = q_crit * np.sqrt(mse_hi / 2.0 * inv)
    tukey = pd.DataFrame({"mean_difference": diff, "p": p_max, "p_min": p_min, "ci_low": diff - half,
                          "ci_high": diff + half})
    anova = {"F": f_lo, "p": p_anova, "bounds": True}
    text = (f"ranks N = 1..{k} of N_max = {n_max} factorised (adaptive sweep); ANOVA over N = 1..{n_max} "
            f"significant whatever the fits of N = {k + 1}..{n_max} (F ≥ {f_lo:.3g}, p ≤ {p_anova:.3g}); "
            f"Tukey–Kramer between neighbours with k = {n_max} groups, p bounded")
    return n, anova, tukey, text


def sweep_stop(*, measure: str = "r2", threshold: float = 0.95, rule: str = "anova", alpha: float = 0.05,
               n_repetitions: int, n_max: int) -> Callable[[pd.DataFrame, int], str | None]:
    """The stop test of the adaptive rank sweep (``factorise_repetitions(stop=…)``): after rank K,
    stop when the fits of N = 1..K decide the count rule as a full sweep N = 1..n_max would:

    * ``rule="anova"`` (≥ 2 repetitions): the rule over N = 1..n_max is decided whatever the fits
      of the ranks not factorised (:func:`_bounded_decision`); in practice one or two ranks past
      the chosen N (docs/synergies.md, "The rank sweep");
    * ``rule="threshold"``, or ``"anova"`` with one repetition (then the threshold rule): some
      N ≤ K has a mean fit over the threshold — the smallest such N does not depend on higher ranks.

    Otherwise the sweep goes on (to n_max; the ``linear-fit`` rule needs the whole curve: no
    adaptive sweep). Returns the test; its non-empty answer is the recorded reason.
    """
    check_option("measure", measure, MEASURES)
    check_option("rule", rule, RULES)
    if rule == "linear-fit":
        raise SitstandError("the linear-fit rule needs the fit curve up to N_max: no adaptive sweep")
    exact = rule == "threshold" or n_repetitions < 2

    def stop(fits: pd.DataFrame, k: int) -> str | None:
        if k >= n_max:
            return None
        if exact:
            means = fits.groupby("n")[measure].mean()
            over = means.index[means.to_numpy() > threshold]
            if len(over):
                return (f"stopped after N = {k}: the threshold rule's N = {int(over[0])} (the smallest N over the "
                        f"threshold) does not depend on higher N")
            return None
        groups = [g[measure].to_numpy(dtype=float) for _, g in fits.groupby("n")]  # N ascending
        decided = _bounded_decision(groups, n_max, threshold, alpha, n_repetitions, pvalues=False)
        if decided is None:
            return None
        return (f"stopped after N = {k}: the anova rule over N = 1..{n_max} chooses N = {decided[0]} whatever the "
                f"fits of N = {k + 1}..{n_max}")

    return stop


