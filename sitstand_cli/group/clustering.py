"""Synergies across subjects (issue 24; docs/group.md, *Synergy clusters*).

On the muscles every subject has (model muscles where the recorded names map to one), each
subject's synergy vectors (W columns, unit length on those muscles) are clustered by a
k-means on cosine similarity constrained to one synergy per subject per cluster:

* k = the median of the subjects' synergy counts N (rounded up) — the number most subjects
  have; a subject with fewer leaves clusters without its member ("not shared by" it), one with
  more leaves synergies without a cluster ("subject-specific");
* the start: the synergies of the medoid subject among those with N = k (the one whose
  synergies match everyone's best, summed similarity after Hungarian assignment);
* each round assigns every subject's synergies to the cluster means by the Hungarian
  assignment on cosine similarity, keeping a pair only at similarity ≥ ``min_similarity``
  (default 0.6), then recomputes each mean (renormalised); it stops when no assignment
  changes (at most 50 rounds);
* a cluster is *shared* when it has a member in at least half the subjects.

Per cluster: its members with their similarity (scalar product of unit vectors) to the cluster
mean, mean W ± SD, mean activation coefficient C ± SD over normalised time (each member's C
scaled by its W column's norm on the shared muscles, so W C keeps its size) and the subjects
that lack it. The subject × subject similarity is the mean cosine similarity of the two
subjects' synergies matched by the Hungarian assignment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import SitstandError

MIN_SIMILARITY = 0.6
MAX_ROUNDS = 50


@dataclass
class Cluster:
    index: int                                   # 1-based
    members: list[tuple[str, int, float]]        # (subject, synergy number 1-based, similarity to the mean)
    W_mean: np.ndarray
    W_sd: np.ndarray
    C_mean: np.ndarray | None
    C_sd: np.ndarray | None
    missing: list[str]                           # subjects without a member
    shared: bool

    @property
    def mean_similarity(self) -> float:
        return float(np.mean([m[2] for m in self.members])) if self.members else math.nan


@dataclass
class Clustering:
    muscles: list[str]
    subjects: list[str]
    k: int
    clusters: list[Cluster]
    unassigned: list[tuple[str, int, float]]     # (subject, synergy, best similarity to a mean)
    similarity: np.ndarray                       # subjects × subjects
    muscles_left_out: dict[str, list[str]] = field(default_factory=dict)
    rounds: int = 0
    rule: str = ""


def _unit(W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(W, axis=0)
    return W / np.where(n > 0, n, 1.0), n


def _assign(S: np.ndarray, min_sim: float) -> list[tuple[int, int, float]]:
    """Hungarian assignment maximising similarity S (synergies × clusters); pairs below min_sim dropped."""
    r, c = linear_sum_assignment(-S)
    return [(int(i), int(j), float(S[i, j])) for i, j in zip(r, c) if S[i, j] >= min_sim]


def matched_similarity(A: np.ndarray, B: np.ndarray) -> float:
    """Mean cosine similarity of the columns of A and B (unit columns) matched by the Hungarian
    assignment (min(N_A, N_B) pairs)."""
    if A.shape[1] == 0 or B.shape[1] == 0:
        return math.nan
    S = A.T @ B
    r, c = linear_sum_assignment(-S)
    return float(S[r, c].mean())


def cluster_synergies(W: dict[str, np.ndarray], muscles: dict[str, list[str]], C: dict[str, np.ndarray] | None = None,
                      *, k: int | None = None, min_similarity: float = MIN_SIMILARITY) -> Clustering:
    """Cluster the synergies of several subjects (module docstring). ``W`` subject -> (m_s × N_s)
    on ``muscles[subject]``; ``C`` subject -> (N_s × T) on one common normalised-time grid, or None.
    ``k`` None: the median rule."""
    subjects = sorted(W)
    if len(subjects) < 2:
        raise SitstandError(f"synergy clustering needs at least 2 subjects with synergies, found {len(subjects)}")
    shared = [m for m in muscles[subjects[0]] if all(m in muscles[s] for s in subjects)]
    if len(shared) < 2:
        raise SitstandError("the subjects share fewer than 2 muscles (by model muscle): no synergy clustering "
                            "(map the recorded names with [emg.model_map])")
    left = {s: [m for m in muscles[s] if m not in shared] for s in subjects}
    U, norms = {}, {}
    for s in subjects:
        idx = [muscles[s].index(m) for m in shared]
        U[s], norms[s] = _unit(np.asarray(W[s], float)[idx])
    counts = np.array([U[s].shape[1] for s in subjects])
    rule = "given"
    if k is None:
        k = int(math.ceil(np.median(counts)))
        rule = f"median of the subjects' N ({', '.join(map(str, sorted(counts)))}) rounded up"
    if k < 1:
        raise SitstandError(f"number of synergy clusters must be ≥ 1, got {k}")
    sim = np.full((len(subjects), len(subjects)), math.nan)
    for i, a in enumerate(subjects):
        for j, b in enumerate(subjects):
            sim[i, j] = matched_similarity(U[a], U[b])
    candidates = [i for i, s in enumerate(subjects) if U[s].shape[1] == k] or list(range(len(subjects)))
    medoid = subjects[max(candidates, key=lambda i: np.nansum(sim[i]))]
    centres = U[medoid][:, :k].copy()
    if centres.shape[1] < k:  # no subject has k synergies: the start takes other subjects' leftovers
        extra = np.concatenate([U[s] for s in subjects if s != medoid], axis=1)
        need = k - centres.shape[1]
        worst = np.argsort((centres.T @ extra).max(axis=0))[:need]
        centres = np.concatenate([centres, extra[:, worst]], axis=1)
    assign: dict[str, list[tuple[int, int, float]]] = {}
    rounds = 0
    for rounds in range(1, MAX_ROUNDS + 1):
        new = {s: _assign(U[s].T @ centres, min_similarity) for s in subjects}
        same = new.keys() == assign.keys() and all([(i, j) for i, j, _ in new[s]] == [(i, j) for i, j, _ in assign[s]]
                                                    for s in subjects)
        assign = new
        for j in range(k):
            vecs = [U[s][:, i] for s in subjects for i, jj, _ in assign[s] if jj == j]
            if vecs:
                c = np.mean(vecs, axis=0)
                centres[:, j] = c / (np.linalg.norm(c) or 1.0)
        if same:
            break
    clusters = []
    unassigned = []
    for s in subjects:
        taken = {i for i, _, _ in assign[s]}
        S = U[s].T @ centres
        unassigned += [(s, i + 1, float(S[i].max())) for i in range(U[s].shape[1]) if i not in taken]
    for j in range(k):
        mem = [(s, i) for s in subjects for i, jj, _ in assign[s] if jj == j]
        vecs = np.array([U[s][:, i] for s, i in mem]) if mem else np.zeros((0, len(shared)))
        members = [(s, i + 1, float(U[s][:, i] @ centres[:, j])) for s, i in mem]
        Cm = Cs = None
        if C is not None and mem and all(s in C for s, _ in mem):
            rows = np.array([np.asarray(C[s], float)[i] * norms[s][i] for s, i in mem])
            Cm, Cs = rows.mean(0), (rows.std(0, ddof=1) if len(rows) > 1 else np.zeros(rows.shape[1]))
        have = {s for s, _ in mem}
        clusters.append(Cluster(j + 1, members, vecs.mean(0) if len(vecs) else np.full(len(shared), math.nan),
                                vecs.std(0, ddof=1) if len(vecs) > 1 else np.zeros(len(shared)), Cm, Cs,
                                [s for s in subjects if s not in have], len(have) >= len(subjects) / 2))
    # order: shared first, then by size; numbered again
    clusters.sort(key=lambda c: (-len(c.members), c.index))
    for n, c in enumerate(clusters, start=1):
        c.index = n
    return Clustering(shared, subjects, k, clusters, unassigned, sim, {s: v for s, v in left.items() if v}, rounds, rule)
