"""Synergies of all repetitions ordered alike: cosine similarity of W columns and a Hungarian
assignment to a reference, then W and C averaged (:func:`match_synergies`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from sitstand_cli.errors import SitstandError, check_option
from sitstand_cli.synergies._common import REFERENCES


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


