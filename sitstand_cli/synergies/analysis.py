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

Fit measures (names fixed by SPEC §5): ``vaf`` = 1 − ‖M − WC‖²/‖M‖²; ``r2`` = 1 − ‖M − WC‖² /
Σ_i,t (m_i(t) − mean_t m_i)²; ``r2_grand`` = 1 − ‖M − WC‖²/Σ (m − mean(M))². Each is also
reported per muscle (``r2`` and ``vaf`` of the muscle's row).
"""

from __future__ import annotations

import functools
import io
import numbers
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import optimize, stats

from sitstand_cli.textformat import sniff_delimited
from sitstand_cli.errors import SitstandError, SitstandWarning, check_option
from sitstand_cli.synergies.nmf import nmf_best

MEASURES: tuple[str, ...] = ("vaf", "r2", "r2_grand")
RULES: tuple[str, ...] = ("anova", "threshold", "linear-fit")
REFERENCES: tuple[str, ...] = ("mean", "best")


def _warn(message: str, notes: list[str]) -> None:
    warnings.warn(message, SitstandWarning, stacklevel=3)
    notes.append(message)


def _prefix(source: str | None) -> str:
    """``"acts.csv: "`` for a source label, ``""`` without one."""
    return f"{source}: " if source else ""


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (parsers like to put newlines in theirs)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def check_threshold(threshold: object) -> float:
    """The fit threshold as a float; SitstandError unless 0 < threshold ≤ 1."""
    ok = isinstance(threshold, numbers.Real) and not isinstance(threshold, bool)
    if not ok or not 0 < float(threshold) <= 1:  # NaN fails the comparison too
        raise SitstandError(f"invalid value {threshold!r} for threshold: expected a number with 0 < threshold ≤ 1")
    return float(threshold)


def _muscle_list(names: Sequence[str], rows: np.ndarray) -> str:
    which = ", ".join(str(names[i]) for i in rows)
    return f"muscle {which}" if len(rows) == 1 else f"muscles {which}"


# --------------------------------------------------------------------------------------------
# input
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CheckedMatrices:
    """Validated repetitions: ``matrices[r]`` is (muscles, samples_r), float64, ≥ 0."""

    matrices: list[np.ndarray]
    muscles: tuple[str, ...]
    warnings: list[str] = field(default_factory=list)


def _muscle_names(m: int, muscles: Sequence[str] | None) -> tuple[str, ...]:
    if muscles is None:
        return tuple(f"muscle{i}" for i in range(m))
    muscles = tuple(muscles)
    if len(muscles) != m:
        raise SitstandError(f"muscles: {len(muscles)} names given for matrices with {m} rows")
    return muscles


def check_matrices(
    matrices: Sequence[np.ndarray] | np.ndarray,
    *,
    muscles: Sequence[str] | None = None,
    clip_negative: bool = False,
    source: str | None = None,
) -> CheckedMatrices:
    """Validate a list of repetitions, each muscles × time.

    Raises SitstandError for: no repetition, a matrix that is not 2-D, different muscle counts,
    NaN or infinite values (naming the repetition and muscle), and negative values (naming the
    repetition and muscle, how many and the most negative) unless ``clip_negative`` — then they
    are set to 0 with a warning. A muscle whose row is all zero is warned about (its per-muscle
    r2 is undefined); the factorisation still works. ``source`` (e.g. the file name) is put in
    front of every message: ``"acts.csv: repetition 2, muscle TA: …"``.
    """
    pre = _prefix(source)
    if isinstance(matrices, np.ndarray) and matrices.ndim == 2:
        matrices = [matrices]
    mats = [np.array(m_, dtype=float) for m_ in matrices]
    if not mats:
        raise SitstandError(f"{pre}synergies: no repetition given (expected at least one muscles × time matrix)")
    for r, mat in enumerate(mats):
        if mat.ndim != 2:
            raise SitstandError(f"{pre}repetition {r}: expected a 2-D muscles × time matrix, got shape {mat.shape}")
    m = mats[0].shape[0]
    try:
        names = _muscle_names(m, muscles)
    except SitstandError as exc:
        raise SitstandError(f"{pre}{exc}") from None
    notes: list[str] = []
    for r, mat in enumerate(mats):
        if mat.shape[0] != m:
            raise SitstandError(f"{pre}repetition {r}: has {mat.shape[0]} muscles, repetition 0 has {m}")
        if mat.shape[1] < 2:
            raise SitstandError(f"{pre}repetition {r}: has {mat.shape[1]} samples, expected at least 2")
        bad = ~np.isfinite(mat)
        if bad.any():
            rows = np.flatnonzero(bad.any(axis=1))
            first = int(np.flatnonzero(bad[rows[0]])[0])
            raise SitstandError(
                f"{pre}repetition {r}, {_muscle_list(names, rows)}: {int(bad.sum())} NaN/infinite value(s) "
                f"(first at sample {first}); fill or drop them before the synergy analysis "
                "(--clip-negative / clip_negative only clips negative values, it does not replace NaN)"
            )
        neg = mat < 0
        if neg.any():
            count, worst = int(neg.sum()), float(mat.min())
            rows = np.flatnonzero(neg.any(axis=1))
            where = f"repetition {r}, {_muscle_list(names, rows)}"
            if not clip_negative:
                raise SitstandError(
                    f"{pre}{where}: {count} negative value(s) (most negative {worst:.4g}); NMF needs "
                    "non-negative activations (use --clip-negative / clip_negative=True to set them to 0)"
                )
            mat[neg] = 0.0
            _warn(f"{pre}{where}: clipped {count} negative value(s) to 0 (most negative {worst:.4g}; "
                  "--clip-negative / clip_negative)", notes)
        zero = np.flatnonzero(~mat.any(axis=1))
        for i in zero:
            _warn(f"{pre}repetition {r}, muscle {names[i]}: zero throughout; its per-muscle r2 is undefined", notes)
    return CheckedMatrices(matrices=mats, muscles=names, warnings=notes)


@dataclass(frozen=True)
class ActivationMatrices:
    """Matrices read from an activation table (see :func:`matrices_from_table`)."""

    matrices: list[np.ndarray]          #: one (muscles, samples) matrix per repetition
    muscles: tuple[str, ...]
    repetitions: list[object]           #: the repetition labels, in table order
    times: list[np.ndarray] | None      #: each repetition's time column, s (None without one)


TEXT_SUFFIXES: tuple[str, ...] = (".csv", ".tsv", ".txt")
PARQUET_SUFFIXES: tuple[str, ...] = (".parquet", ".pq")


def read_activation_table(path: str | Path) -> pd.DataFrame:
    """Read a user's activation table: one column per muscle, optional ``repetition`` and
    ``time`` columns (see :func:`matrices_from_table`).

    ``.csv``, ``.tsv`` and ``.txt`` are delimited text (UTF-8, optional BOM) whose delimiter —
    comma, semicolon or tab — and decimal mark (a decimal comma in semicolon- or tab-delimited
    text) are detected; ``.parquet``/``.pq`` are read with pyarrow. The file name is stored in
    ``frame.attrs["source"]``, which :func:`matrices_from_table` uses to label its messages.

    Every failure is a one-line SitstandError naming the file: missing file, unknown extension,
    not UTF-8 text, empty file or no data rows, unparsable text, corrupt Parquet.
    """
    path = Path(path)
    if not path.exists():
        raise SitstandError(f"{path}: activation table not found")
    if not path.is_file():
        raise SitstandError(f"{path}: activation table is not a file")
    suffix = path.suffix.lower()
    if suffix not in TEXT_SUFFIXES + PARQUET_SUFFIXES:
        known = ", ".join(TEXT_SUFFIXES + PARQUET_SUFFIXES)
        raise SitstandError(f"{path}: unknown activation table extension {path.suffix or '(none)'!r}; "
                            f"expected one of {known}")
    if path.stat().st_size == 0:
        raise SitstandError(f"{path}: the file is empty")
    if suffix in PARQUET_SUFFIXES:
        import pyarrow as pa

        try:
            frame = pd.read_parquet(path)
        except (pa.ArrowException, OSError, ValueError) as exc:  # ArrowInvalid is both of the first
            raise SitstandError(f"{path}: cannot read as Parquet ({_one_line(exc)})") from None
        meta = {}
    else:
        try:
            text = path.read_text(encoding="utf-8-sig")
        except UnicodeDecodeError as exc:
            raise SitstandError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
        if not text.strip():
            raise SitstandError(f"{path}: the file is empty")
        delimiter, decimal = sniff_delimited(text[:20000])
        try:
            frame = pd.read_csv(io.StringIO(text), sep=delimiter, decimal=decimal, engine="c")
        except (pd.errors.ParserError, ValueError) as exc:  # EmptyDataError is a ValueError
            raise SitstandError(f"{path}: cannot parse as delimited text ({_one_line(exc)})") from None
        meta = {"delimiter": delimiter, "decimal": decimal}
    if frame.empty:
        raise SitstandError(f"{path}: no data rows (expected one column per muscle and one row per sample)")
    frame.attrs.update({"source": str(path), **meta})
    return frame


def matrices_from_table(
    table: pd.DataFrame, *, muscles: Sequence[str] | None = None, source: str | None = None
) -> ActivationMatrices:
    """Split an activation table into muscles × time matrices, one per repetition.

    Args:
        table: one column per muscle (activation, ≥ 0), optional ``repetition`` column (one
            matrix per distinct value, in order of first appearance; without it the whole table
            is one repetition) and optional ``time`` column (s; rows are sorted by it).
        muscles: the muscle columns to use, in this order (default: every column except
            ``repetition`` and ``time``, in table order).
        source: label for the messages (default: ``table.attrs["source"]``, set by
            :func:`read_activation_table`, else "activation table").
    """
    if not isinstance(table, pd.DataFrame):
        raise SitstandError(f"activation table: expected a pandas DataFrame, got {type(table).__name__}")
    label = source or table.attrs.get("source") or "activation table"
    meta = {"repetition", "time"}
    cols = [c for c in table.columns if c not in meta] if muscles is None else list(muscles)
    missing = [c for c in cols if c not in table.columns]
    if missing:
        raise SitstandError(f"{label}: missing muscle column(s) {', '.join(map(str, missing))}")
    if not cols:
        raise SitstandError(f"{label}: no muscle column (expected one column per muscle)")
    nonnum = [c for c in cols if not pd.api.types.is_numeric_dtype(table[c])]
    if "time" in table.columns and not pd.api.types.is_numeric_dtype(table["time"]):
        nonnum.append("time")
    if nonnum:
        col = nonnum[0]
        bad = pd.to_numeric(table[col], errors="coerce").isna() & table[col].notna()
        first = (f" (first non-number {table[col][bad].iloc[0]!r} in data row {int(np.flatnonzero(bad.to_numpy())[0]) + 1})"
                 if bad.any() else "")
        raise SitstandError(f"{label}: column(s) {', '.join(map(str, nonnum))} are not numeric{first}")
    if "repetition" in table.columns:
        groups = [(k, g) for k, g in table.groupby("repetition", sort=False)]
    else:
        groups = [(0, table)]
    mats, labels, times = [], [], []
    for label, g in groups:
        if "time" in g.columns:
            g = g.sort_values("time", kind="stable")
            times.append(g["time"].to_numpy(dtype=float))
        mats.append(g[cols].to_numpy(dtype=float).T)
        labels.append(label)
    return ActivationMatrices(
        matrices=mats, muscles=tuple(map(str, cols)), repetitions=labels,
        times=times if "time" in table.columns else None,
    )


# --------------------------------------------------------------------------------------------
# fit measures
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FitMeasures:
    """The SPEC §5 fit measures of one reconstruction; per-muscle arrays are NaN where undefined."""

    vaf: float
    r2: float
    r2_grand: float
    muscle_r2: np.ndarray
    muscle_vaf: np.ndarray


def _ratio(num, den):
    num, den = np.asarray(num, float), np.asarray(den, float)
    out = np.full(np.broadcast(num, den).shape, np.nan)
    ok = den > 0
    np.divide(num, den, out=out, where=ok)
    return 1.0 - out


def fit_measures(M: np.ndarray, reconstruction: np.ndarray) -> FitMeasures:
    """vaf, r2, r2_grand and per-muscle r2/vaf of ``reconstruction`` ≈ ``M`` (both muscles × time).

    A muscle whose row is constant (e.g. all zero) has an undefined per-muscle r2 (NaN); a zero
    row also has an undefined per-muscle vaf. The overall measures stay defined as long as M is
    not constant as a whole.
    """
    M = np.asarray(M, dtype=float)
    return _measures(M - np.asarray(reconstruction, dtype=float), _data_sums(M))


def _data_sums(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The parts of :func:`fit_measures` that depend on M only (the same for every N): per-row
    sums of squares about the row mean and about 0, and the sum of squares about the grand mean."""
    dev = M - M.mean(axis=1, keepdims=True)
    return np.einsum("it,it->i", dev, dev), np.einsum("it,it->i", M, M), ((M - M.mean()) ** 2).sum()


def _measures(res: np.ndarray, sums: tuple[np.ndarray, np.ndarray, float]) -> FitMeasures:
    ss_row, sq_row, ss_grand = sums
    sse_row = np.einsum("it,it->i", res, res)
    sse = sse_row.sum()
    return FitMeasures(
        vaf=float(_ratio(sse, sq_row.sum())),
        r2=float(_ratio(sse, ss_row.sum())),
        r2_grand=float(_ratio(sse, ss_grand)),
        muscle_r2=_ratio(sse_row, ss_row),
        muscle_vaf=_ratio(sse_row, sq_row),
    )


# --------------------------------------------------------------------------------------------
# factorisation for N = 1..N_max
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Factorisation:
    """Best factorisation of every repetition for N = 1..n_max.

    Attributes:
        W: ``W[n - 1]`` is (R, muscles, n), columns of unit length.
        C: ``C[n - 1][r]`` is (n, samples_r).
        fits: one row per (repetition, n): ``repetition``, ``n``, ``vaf``, ``r2``, ``r2_grand``,
            ``sse``, ``n_iter``, ``converged``, ``start`` (0 = SVD start when used).
        muscle_fits: one row per (repetition, n, muscle): ``r2``, ``vaf`` (NaN where undefined).
        muscles: muscle names. settings: the options used. warnings: the conditions warned about.
    """

    W: list[np.ndarray]
    C: list[list[np.ndarray]]
    fits: pd.DataFrame
    muscle_fits: pd.DataFrame
    muscles: tuple[str, ...]
    settings: dict
    warnings: list[str]

    @property
    def n_max(self) -> int:
        return len(self.W)

    @property
    def n_repetitions(self) -> int:
        return self.W[0].shape[0]


def factorise_repetitions(
    matrices: Sequence[np.ndarray] | np.ndarray,
    n_max: int | None = None,
    *,
    muscles: Sequence[str] | None = None,
    restarts: int = 5,
    svd_start: bool = True,
    seed: int | np.random.Generator = 0,
    tol: float = 1e-6,
    max_iter: int = 1000,
    clip_negative: bool = False,
    precision: str = "double",
    threads: int | None = None,
    engine: str = "auto",
    source: str | None = None,
) -> Factorisation:
    """Factorise every repetition M_r ≈ W C for N = 1..n_max; keep the best start of each.

    Args:
        matrices: repetitions, each muscles × time (times may differ between repetitions).
        n_max: largest number of synergies (default: the number of muscles); must not exceed
            the number of muscles.
        muscles: muscle names for messages and tables (default muscle0, muscle1, …).
        restarts: random starts per repetition and N (default 5), plus the SVD start when
            ``svd_start`` (default True).
        seed: seed or numpy Generator for the random starts (default 0: reproducible).
        tol: stopping tolerance on the relative change of the fit (VAF) over 10 iterations
            (default 1e-6). max_iter: iteration cap per start (default 1000).
        clip_negative: clip negative values to 0 with a warning instead of failing.
        precision: ``"double"`` (default) or ``"single"`` arithmetic in the iterations (HALS
            engine only; fits typically 1e-5 lower). threads: worker threads (default: all CPUs).
        engine: ``"auto"`` (default: the compiled ANLS engine; the NumPy HALS one for single
            precision), ``"anls"`` or ``"hals"`` — see :func:`sitstand_cli.synergies.nmf.nmf_best`.
        source: a label (e.g. the file name) put in front of the messages about the data.
    """
    pre = _prefix(source)
    checked = check_matrices(matrices, muscles=muscles, clip_negative=clip_negative, source=source)
    mats, names = checked.matrices, checked.muscles
    notes = list(checked.warnings)
    m = mats[0].shape[0]
    n_max = m if n_max is None else n_max
    if not isinstance(n_max, (int, np.integer)) or n_max < 1:
        raise SitstandError(f"{pre}invalid value {n_max!r} for n_max: expected an integer ≥ 1")
    if n_max > m:
        raise SitstandError(f"{pre}invalid value {n_max} for n_max: larger than the number of muscles ({m})")
    shortest = min(mat.shape[1] for mat in mats)
    if n_max > shortest:
        raise SitstandError(f"{pre}invalid value {n_max} for n_max: larger than the shortest repetition ({shortest} samples)")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    R = len(mats)
    # repetitions of equal length are batched together
    by_length: dict[int, list[int]] = {}
    for r, mat in enumerate(mats):
        by_length.setdefault(mat.shape[1], []).append(r)
    sums = [_data_sums(mat) for mat in mats]  # the data's side of the fit measures, once per repetition
    W_all: list[np.ndarray] = []
    C_all: list[list[np.ndarray]] = []
    rows, mrows = [], []
    for n in range(1, n_max + 1):
        W_n = np.empty((R, m, n))
        C_n: list[np.ndarray | None] = [None] * R
        info = {}
        for _, reps in sorted(by_length.items()):
            stack = np.stack([mats[r] for r in reps])
            fit = nmf_best(stack, n, restarts=restarts, svd_start=svd_start, rng=rng, tol=tol,
                           max_iter=max_iter, threads=threads, precision=precision, engine=engine)
            for i, r in enumerate(reps):
                W_n[r] = fit.W[i]
                C_n[r] = fit.C[i]
                info[r] = (fit.n_iter[i], fit.converged[i], fit.start[i])
        for r in range(R):
            res = mats[r] - W_n[r] @ C_n[r]
            fm = _measures(res, sums[r])
            rows.append({
                "repetition": r, "n": n, "vaf": fm.vaf, "r2": fm.r2, "r2_grand": fm.r2_grand,
                "sse": float(np.sum(res * res)), "n_iter": int(info[r][0]),
                "converged": bool(info[r][1]), "start": int(info[r][2]),
            })
            for i, name in enumerate(names):
                mrows.append({"repetition": r, "n": n, "muscle": name,
                              "r2": fm.muscle_r2[i], "vaf": fm.muscle_vaf[i]})
        W_all.append(W_n)
        C_all.append(C_n)  # type: ignore[arg-type]
    fits = pd.DataFrame(rows)
    not_conv = fits.loc[~fits["converged"]]
    if len(not_conv):
        _warn(f"{len(not_conv)} of {len(fits)} kept fits reached max_iter={max_iter} before tol={tol:g}", notes)
    settings = dict(n_max=int(n_max), restarts=restarts, svd_start=svd_start,
                    seed=seed if isinstance(seed, int) else None, tol=tol, max_iter=max_iter,
                    clip_negative=clip_negative, precision=precision, engine=engine)
    return Factorisation(W=W_all, C=C_all, fits=fits, muscle_fits=pd.DataFrame(mrows),
                         muscles=names, settings=settings, warnings=notes)


# --------------------------------------------------------------------------------------------
# count selection
# --------------------------------------------------------------------------------------------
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


def _threshold_choice(summary: pd.DataFrame, threshold: float, measure: str, notes: list[str]) -> tuple[int, str]:
    over = summary.loc[summary["mean"] > threshold, "n"]
    if len(over):
        n = int(over.iloc[0])
        return n, f"smallest N whose mean {measure} exceeds {threshold:g}: N = {n} (mean {summary.set_index('n').loc[n, 'mean']:.4f})"
    n = int(summary["n"].max())
    msg = f"no N reaches mean {measure} > {threshold:g} (best {summary['mean'].max():.4f}); chose N_max = {n}"
    _warn(msg, notes)
    return n, msg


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


@functools.lru_cache(maxsize=64)
def _studentized_range_ppf(q: float, k: int, dof: float) -> float:
    """``scipy.stats.studentized_range.ppf`` (a root search over numerical double integrals,
    ~0.2 s), remembered: the chain's three synergy analyses have the same repetitions and N range,
    so the same (q, k, dof)."""
    return float(stats.studentized_range.ppf(q, k, dof))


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
    pvals = np.where(np.isfinite(q), stats.studentized_range.sf(np.where(np.isfinite(q), q, 0.0), k, dof), np.nan)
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
                              summary=summary, anova=None, tukey=tukey, linear_fit_mse=lin, warnings=notes)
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
                              summary=summary, anova=None, tukey=tukey, linear_fit_mse=lin, warnings=notes)
    groups = [table.loc[table["n"] == k, measure].to_numpy(dtype=float) for k in ns]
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
                          summary=summary, anova=anova, tukey=tukey, linear_fit_mse=lin, warnings=notes)


# --------------------------------------------------------------------------------------------
# matching across repetitions
# --------------------------------------------------------------------------------------------
def cosine_similarity(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Cosine similarity between the columns of A (m, p) and B (m, q) → (p, q); 0 for zero columns."""
    na = np.linalg.norm(A, axis=0)
    nb = np.linalg.norm(B, axis=0)
    den = np.outer(na, nb)
    out = np.zeros(den.shape)
    np.divide(A.T @ B, den, out=out, where=den > 0)
    return out


@dataclass(frozen=True)
class MatchedSynergies:
    """Synergies of all repetitions in a common order, and their mean ± SD.

    Attributes:
        order: (R, n) — column ``order[r, j]`` of repetition r is synergy j.
        similarity: (R, n) cosine similarity of each repetition's synergy j to the reference.
        W: (R, m, n) reordered weights. C: (R, n, t) reordered coefficients, or None when the
            repetitions do not share one time grid.
        W_mean, W_sd: (m, n) mean and SD (ddof=1; 0 with one repetition) over repetitions.
        C_mean, C_sd: (n, t) the same for C, or None.
        reference: ``"best"``/repetition index or ``"mean"``; reference_repetition: the
            repetition the matching started from. iterations: re-matching rounds used.
    """

    order: np.ndarray
    similarity: np.ndarray
    W: np.ndarray
    C: np.ndarray | None
    W_mean: np.ndarray
    W_sd: np.ndarray
    C_mean: np.ndarray | None
    C_sd: np.ndarray | None
    reference: str | int
    reference_repetition: int
    iterations: int


def _assign(ref: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Columns of W matched to those of ref (Hungarian on cosine similarity)."""
    sim = cosine_similarity(ref, W)
    rows, cols = optimize.linear_sum_assignment(-sim)
    order = cols[np.argsort(rows)]
    return order, sim[np.arange(ref.shape[1]), order]


def match_synergies(
    W: np.ndarray,
    C: Sequence[np.ndarray] | np.ndarray | None = None,
    *,
    reference: str | int = "mean",
    fit: Sequence[float] | None = None,
    max_rounds: int = 20,
) -> MatchedSynergies:
    """Match the synergies of R repetitions and average them.

    Args:
        W: (R, m, n) weights (columns of any scale).
        C: the R coefficient matrices (n, t_r); averaged only when all share one t.
        reference: ``"mean"`` (default) — match to the best repetition, then re-match every
            repetition to the mean W until the assignment no longer changes; ``"best"`` — match
            to the repetition with the highest ``fit`` (the first one without ``fit``); an int —
            to that repetition.
        fit: one fit value per repetition (higher is better), used to pick the best one.
        max_rounds: cap on re-matching rounds for ``reference="mean"``.
    """
    W = np.asarray(W, dtype=float)
    if W.ndim != 3:
        raise SitstandError(f"match_synergies: W must be (repetitions, muscles, n), got shape {W.shape}")
    R, m, n = W.shape
    if isinstance(reference, str):
        check_option("reference", reference, REFERENCES)
        ref_rep = int(np.nanargmax(np.asarray(fit, float))) if fit is not None else 0
    else:
        if not 0 <= int(reference) < R:
            raise SitstandError(f"invalid value {reference!r} for reference: expected 0..{R - 1}, 'best' or 'mean'")
        ref_rep = int(reference)
    orders = np.empty((R, n), dtype=int)
    sims = np.empty((R, n))
    ref = W[ref_rep]
    rounds = 1
    for r in range(R):
        orders[r], sims[r] = _assign(ref, W[r])
    if reference == "mean":
        for rounds in range(2, max_rounds + 2):
            ref = np.take_along_axis(W, orders[:, None, :], axis=2).mean(axis=0)
            new = np.empty_like(orders)
            for r in range(R):
                new[r], sims[r] = _assign(ref, W[r])
            if np.array_equal(new, orders):
                break
            orders = new
        # keep synergy 0..n-1 in the reference repetition's own order
        perm = np.argsort(orders[ref_rep])
        orders, sims = orders[:, perm], sims[:, perm]
    Wm = np.take_along_axis(W, orders[:, None, :], axis=2)
    ddof = 1 if R > 1 else 0
    Cm = C_mean = C_sd = None
    if C is not None:
        Cs = [np.asarray(c, dtype=float) for c in C]
        if len(Cs) != R:
            raise SitstandError(f"match_synergies: {len(Cs)} C matrices for {R} repetitions")
        if len({c.shape for c in Cs}) == 1:
            Cm = np.stack([Cs[r][orders[r]] for r in range(R)])
            C_mean, C_sd = Cm.mean(axis=0), Cm.std(axis=0, ddof=ddof)
    return MatchedSynergies(
        order=orders, similarity=sims, W=Wm, C=Cm, W_mean=Wm.mean(axis=0), W_sd=Wm.std(axis=0, ddof=ddof),
        C_mean=C_mean, C_sd=C_sd, reference=reference, reference_repetition=ref_rep, iterations=rounds,
    )


# --------------------------------------------------------------------------------------------
# trapezoids
# --------------------------------------------------------------------------------------------
def trapezoid(time: np.ndarray, onset, plateau_start, plateau_end, offset, height) -> np.ndarray:
    """Evaluate trapezoids on a time grid.

    The shape is 0 before ``onset`` and after ``offset``, rises linearly to ``height`` at
    ``plateau_start``, stays there until ``plateau_end`` and falls linearly to 0 at ``offset``
    (a zero-length ramp is a step). Parameters are scalars or arrays of shape (n,); the result
    is (len(time),) or (n, len(time)). Time in any unit, the same for grid and parameters.
    """
    t = np.asarray(time, dtype=float)
    p = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (onset, plateau_start, plateau_end, offset, height)))
    a, b, c, d, h = (x[..., None] for x in p)
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(b > a, (t - a) / (b - a), 1.0)
        fall = np.where(d > c, (d - t) / (d - c), 1.0)
    shape = np.clip(np.minimum(rise, fall), 0.0, 1.0)
    shape = np.where((t < a) | (t > d), 0.0, shape)
    return h * shape


@dataclass(frozen=True)
class TrapezoidFit:
    """Least-squares trapezoids, one per row; arrays of shape (n,). Times in the grid's unit."""

    onset: np.ndarray
    plateau_start: np.ndarray
    plateau_end: np.ndarray
    offset: np.ndarray
    height: np.ndarray
    rms: np.ndarray       #: RMS of the residual, unit of the data
    r2: np.ndarray        #: 1 − SSE / Σ(c − mean c)² (NaN for a constant row)

    def evaluate(self, time: np.ndarray) -> np.ndarray:
        """(n, len(time)) values of the fitted trapezoids on any time grid."""
        return trapezoid(time, self.onset, self.plateau_start, self.plateau_end, self.offset, self.height)

    def table(self) -> pd.DataFrame:
        return pd.DataFrame({k: getattr(self, k) for k in
                             ("onset", "plateau_start", "plateau_end", "offset", "height", "rms", "r2")})


def _from_fractions(q: np.ndarray, t0: float, t1: float) -> tuple[float, float, float, float]:
    a = t0 + (t1 - t0) * q[0]
    b = a + (t1 - a) * q[1]
    c = b + (t1 - b) * q[2]
    d = c + (t1 - c) * q[3]
    return a, b, c, d


def _to_fractions(a, b, c, d, t0, t1) -> np.ndarray:
    def frac(x, lo):
        return 0.0 if t1 <= lo else float(np.clip((x - lo) / (t1 - lo), 0.0, 1.0))
    return np.array([frac(a, t0), frac(b, a), frac(c, b), frac(d, c)])


def _fit_one(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    t0, t1 = float(t[0]), float(t[-1])
    peak = float(y.max())
    if peak <= 0:
        return np.array([t0, t0, t0, t0, 0.0]), 0.0
    best = None
    for level in (0.2, 0.5, 0.8):
        above = np.flatnonzero(y >= level * peak)
        first, last = t[above[0]], t[above[-1]]
        width = max(last - first, (t1 - t0) / len(t))
        a, b = max(t0, first - 0.25 * width), min(first + 0.25 * width, last)
        c, d = max(b, last - 0.25 * width), min(t1, last + 0.25 * width)
        x0 = np.append(np.clip(_to_fractions(a, b, c, d, t0, t1), 0, 1), peak)

        def resid(x):
            a_, b_, c_, d_ = _from_fractions(x[:4], t0, t1)
            return trapezoid(t, a_, b_, c_, d_, x[4]) - y

        sol = optimize.least_squares(resid, x0, bounds=([0, 0, 0, 0, 0], [1, 1, 1, 1, np.inf]),
                                     method="trf", x_scale=np.array([1, 1, 1, 1, peak]))
        if best is None or sol.cost < best.cost:
            best = sol
    a, b, c, d = _from_fractions(best.x[:4], t0, t1)
    return np.array([a, b, c, d, best.x[4]]), 2.0 * best.cost


def fit_trapezoids(C: np.ndarray, time: np.ndarray | None = None) -> TrapezoidFit:
    """Fit a trapezoid to each row of C by least squares.

    Args:
        C: (n, t) non-negative coefficients (e.g. the matched mean C), or a single row (t,).
        time: (t,) increasing time grid (default: 0..1, the fraction of the window).

    The breakpoints are constrained to onset ≤ plateau_start ≤ plateau_end ≤ offset within
    [time[0], time[-1]] (a nested-fraction parametrisation with box bounds), height ≥ 0, and the
    shape is zero outside [onset, offset]. Three starts (from the 20, 50 and 80 % crossings of
    the row's peak) are tried; the best is kept.
    """
    C = np.atleast_2d(np.asarray(C, dtype=float))
    nrow, T = C.shape
    t = np.linspace(0.0, 1.0, T) if time is None else np.asarray(time, dtype=float)
    if t.shape != (T,):
        raise SitstandError(f"fit_trapezoids: time has shape {t.shape}, expected ({T},)")
    if T < 2 or np.any(np.diff(t) <= 0):
        raise SitstandError("fit_trapezoids: time must be strictly increasing with at least 2 samples")
    params = np.empty((nrow, 5))
    sse = np.empty(nrow)
    for j in range(nrow):  # a handful of rows; each is a small bounded least-squares problem
        params[j], sse[j] = _fit_one(t, C[j])
    ss = ((C - C.mean(axis=1, keepdims=True)) ** 2).sum(axis=1)
    return TrapezoidFit(
        onset=params[:, 0], plateau_start=params[:, 1], plateau_end=params[:, 2], offset=params[:, 3],
        height=params[:, 4], rms=np.sqrt(sse / T), r2=_ratio(sse, ss),
    )


# --------------------------------------------------------------------------------------------
# whole step
# --------------------------------------------------------------------------------------------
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

    W: (m, n) W′ = diag(s)⁻¹ W_s (unweighted back). C: (n, t). trapezoids: fitted to C (or None
    without a time grid). r2: fit of W′ C to M (unweighted); r2_weighted: of W_s C to diag(s) M.
    """

    W: np.ndarray
    C: np.ndarray
    trapezoids: TrapezoidFit | None
    weights: np.ndarray
    r2: float
    r2_weighted: float


def drive_synergies(M: np.ndarray, n: int, weights=None, *, time: np.ndarray | None = None, restarts: int = 5,
                    seed: int = 0, tol: float = 1e-6, max_iter: int = 1000) -> DriveSynergies:
    """Factorise diag(s) M ≈ W_s C at rank n (s = ``weights``, default all 1) and return
    W′ = diag(s)⁻¹ W_s, C and the trapezoids of C."""
    M = np.asarray(M, float)
    s = np.ones(M.shape[0]) if weights is None else np.asarray(weights, float)
    fit = nmf_best((s[:, None] * M)[None], int(n), restarts=restarts, rng=seed, tol=tol, max_iter=max_iter)
    Ws, C = fit.W[0], fit.C[0]
    W = Ws / s[:, None]
    r2 = fit_measures(M, W @ C).r2
    r2w = fit_measures(s[:, None] * M, Ws @ C).r2
    return DriveSynergies(W=W, C=C, trapezoids=fit_trapezoids(C, time) if time is not None else None,
                          weights=s, r2=float(r2), r2_weighted=float(r2w))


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
    fac = factorise_repetitions(matrices, n_max, muscles=muscles, restarts=restarts, svd_start=svd_start,
                                seed=seed, tol=tol, max_iter=max_iter, clip_negative=clip_negative,
                                source=source)
    sel = select_count(fac, measure=measure, threshold=threshold, rule=rule)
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
        drive = drive_synergies(average, n, weights, time=time, restarts=restarts,
                                seed=seed if isinstance(seed, int) else 0, tol=tol, max_iter=max_iter)
    return SynergyResult(factorisation=fac, selection=sel, matched=matched, trapezoids=traps, warnings=notes,
                         weights=weights, drive=drive)
