"""Fit measures (SPEC §5: ``vaf``, ``r2``, ``r2_grand``, also per muscle) and the best NMF of every
repetition for N = 1..N_max (:func:`factorise_repetitions`), or for N = 1, 2, … until a ``stop``
test says the count is decided (the adaptive sweep of :func:`extract_synergies`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sitstand_cli.errors import SitstandError
from sitstand_cli.synergies._common import _prefix, _warn
from sitstand_cli.synergies.inputs import check_matrices
from sitstand_cli.synergies.nmf import nmf_best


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


def _fit_tables(sse_rows: np.ndarray, sse_direct: np.ndarray, sums: list, info: np.ndarray,
                names: Sequence[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The fit table (one row per (n, repetition)) and the per-muscle one (per (n, repetition,
    muscle)), rows ordered by n, then repetition, then muscle, from the per-muscle residual sums
    of squares ``sse_rows`` (n_max, R, m), the whole ones ``sse_direct`` (n_max, R), the data sums of :func:`_data_sums` per repetition and
    ``info`` (n_max, R, 3): iterations, converged flag, winning start. The same numbers as
    :func:`_measures` of each reconstruction, for all (n, repetition) at once."""
    n_max, R, m = sse_rows.shape
    ss_row = np.stack([s[0] for s in sums])            # (R, m)
    sq_row = np.stack([s[1] for s in sums])
    ss_grand = np.array([s[2] for s in sums])          # (R,)
    sse = sse_rows.sum(axis=2)                          # (n_max, R)
    fits = pd.DataFrame({
        "repetition": np.tile(np.arange(R), n_max),
        "n": np.repeat(np.arange(1, n_max + 1), R),
        "vaf": _ratio(sse, sq_row.sum(axis=1)[None]).ravel(),
        "r2": _ratio(sse, ss_row.sum(axis=1)[None]).ravel(),
        "r2_grand": _ratio(sse, ss_grand[None]).ravel(),
        "sse": sse_direct.ravel(),
        "n_iter": info[:, :, 0].ravel(),
        "converged": info[:, :, 1].ravel().astype(bool),
        "start": info[:, :, 2].ravel(),
    })
    muscle_fits = pd.DataFrame({
        "repetition": np.tile(np.repeat(np.arange(R), m), n_max),
        "n": np.repeat(np.arange(1, n_max + 1), R * m),
        "muscle": np.tile(np.asarray(names, dtype=object), n_max * R),
        "r2": _ratio(sse_rows, ss_row[None]).ravel(),
        "vaf": _ratio(sse_rows, sq_row[None]).ravel(),
    })
    return fits, muscle_fits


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
        muscles: muscle names. settings: the options used — ``n_max`` is the largest rank the
            sweep was allowed (the bound), ``ranks`` the number of ranks factorised (1..ranks,
            = ``n_max`` unless a ``stop`` test ended the sweep), ``sweep`` ``"full"`` or
            ``"adaptive"`` and ``sweep_stop`` why the sweep ended. warnings: the conditions warned about.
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
        """The largest rank factorised (``settings["n_max"]`` is the largest one allowed)."""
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
    stop: Callable[[pd.DataFrame, int], str | None] | None = None,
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
        stop: the adaptive sweep: after each rank K < n_max, ``stop(fits, K)`` is called with the
            fit table of ranks 1..K; a non-empty string ends the sweep there (it is recorded as
            ``settings["sweep_stop"]``). The ranks computed are bit for bit those of the full
            sweep (the random starts of rank K are drawn after those of ranks 1..K − 1 from the
            one generator, whether or not higher ranks follow).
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
    # the SVD of every repetition, once (the NNDSVD start of each N is built from it)
    svds = {length: np.linalg.svd(np.stack([mats[r] for r in reps]), full_matrices=False)
            for length, reps in by_length.items()} if svd_start else {}
    W_all: list[np.ndarray] = []
    C_all: list[list[np.ndarray]] = []
    sse_rows = np.empty((n_max, R, m))          # per (n, repetition, muscle) residual sum of squares
    sse = np.empty((n_max, R))                  # ‖M − WC‖² (the table's ``sse``)
    info = np.empty((n_max, R, 3), dtype=np.int64)  # n_iter, converged, start
    why = f"full sweep N = 1..{n_max}"
    for n in range(1, n_max + 1):
        W_n = np.empty((R, m, n))
        C_n: list[np.ndarray | None] = [None] * R
        for length, reps in sorted(by_length.items()):
            stack = np.stack([mats[r] for r in reps])
            fit = nmf_best(stack, n, restarts=restarts, svd_start=svd_start, rng=rng, tol=tol,
                           max_iter=max_iter, threads=threads, precision=precision, engine=engine,
                           svd=svds.get(length))
            for i, r in enumerate(reps):
                W_n[r] = fit.W[i]
                C_n[r] = fit.C[i]
                info[n - 1, r] = (fit.n_iter[i], fit.converged[i], fit.start[i])
        for r in range(R):
            res = mats[r] - W_n[r] @ C_n[r]
            sse_rows[n - 1, r] = np.einsum("it,it->i", res, res)
            sse[n - 1, r] = np.sum(res * res)
        W_all.append(W_n)
        C_all.append(C_n)  # type: ignore[arg-type]
        if stop is not None:
            if n == n_max:
                why = f"reached N_max = {n_max}: the fits of fewer ranks did not decide the count rule"
                break
            said = stop(_fit_tables(sse_rows[:n], sse[:n], sums, info[:n], names)[0], n)
            if said:
                why = said
                break
    done = len(W_all)
    fits, muscle_fits = _fit_tables(sse_rows[:done], sse[:done], sums, info[:done], names)
    not_conv = fits.loc[~fits["converged"]]
    if len(not_conv):
        _warn(f"{len(not_conv)} of {len(fits)} kept fits reached max_iter={max_iter} before tol={tol:g}", notes)
    settings = dict(n_max=int(n_max), ranks=done, sweep="full" if stop is None else "adaptive", sweep_stop=why,
                    restarts=restarts, svd_start=svd_start,
                    seed=seed if isinstance(seed, int) else None, tol=tol, max_iter=max_iter,
                    clip_negative=clip_negative, precision=precision, engine=engine)
    return Factorisation(W=W_all, C=C_all, fits=fits, muscle_fits=muscle_fits,
                         muscles=names, settings=settings, warnings=notes)


