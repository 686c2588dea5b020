"""The synergy results are those of the code before issue 25's speed work (commit 67c8b7d).

The NMF kernel's C half-step now solves its NNLS through one inverse of the whole Gram matrix
(``_nmfkernel.nnls_cols_inverse``): the same sub-problem solution up to rounding, so the fits
must stay those of 67c8b7d. The numbers below were produced by running this test's data through
``extract_synergies`` at 67c8b7d (``git worktree add /tmp/base67 67c8b7d``; the default settings:
5 random starts + the SVD start, seed 0, tol 1e-6, N = 1..13). Tolerance: R² of every
(repetition, N) fit within 1e-6 and the Tukey–Kramer p-values within 1e-6 (docs/synergies.md,
"Speed"); the chosen N exactly. Measured difference at the time of writing: 0 (to the 1e-10
the numbers are stored with); on the 46-repetition chain subject ≤ 1e-10 for EMG, m′ and the
strength-weighted m′.
"""

from __future__ import annotations

import numpy as np
import pytest

from sitstand_cli.synergies.analysis import extract_synergies

#: 67c8b7d's R² per repetition (rows) and N = 1..13 (columns).
BASELINE_R2 = [
    [0.1811525532, 0.5584030976, 0.7874649712, 0.9966531323, 0.9972251676, 0.9977197509, 0.9980928909, 0.9984951572, 0.9988599935, 0.9991627867, 0.9994888146, 0.9997538486, 1.0000000000],
    [0.1927728172, 0.5416220057, 0.7915337027, 0.9958765600, 0.9966841988, 0.9971550762, 0.9977674326, 0.9982013253, 0.9986325805, 0.9990312150, 0.9994345602, 0.9997154425, 1.0000000000],
    [0.1335283453, 0.5246921002, 0.8095907752, 0.9960555707, 0.9966921134, 0.9973250159, 0.9978092576, 0.9982915392, 0.9986959891, 0.9990611871, 0.9994112306, 0.9997426741, 1.0000000000],
    [0.1875193406, 0.5511336164, 0.8060661072, 0.9963669957, 0.9970658260, 0.9976320203, 0.9981574436, 0.9985492795, 0.9989366270, 0.9992521028, 0.9995436127, 0.9998066948, 1.0000000000],
    [0.2335161590, 0.6194156870, 0.8671855356, 0.9964811923, 0.9970606279, 0.9976082403, 0.9980996235, 0.9985258828, 0.9989130505, 0.9992445899, 0.9995281298, 0.9997732888, 1.0000000000],
    [0.1239263649, 0.5059776731, 0.7806865670, 0.9968231516, 0.9973834518, 0.9978113721, 0.9982350484, 0.9986303875, 0.9989718973, 0.9992794400, 0.9995454574, 0.9997869835, 1.0000000000],
    [0.1803599212, 0.5546653045, 0.7964767717, 0.9960263329, 0.9967642456, 0.9973094733, 0.9978224442, 0.9982967326, 0.9987109686, 0.9990710063, 0.9994486041, 0.9997424105, 1.0000000000],
    [0.1438912002, 0.5364826917, 0.7983640358, 0.9959033395, 0.9966869727, 0.9972575962, 0.9977957933, 0.9983044855, 0.9987354791, 0.9991614440, 0.9994844561, 0.9997642145, 1.0000000000],
]
#: 67c8b7d's Tukey–Kramer p-values, N → N + 1 for N = 1..12.
BASELINE_TUKEY_P = [0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1]
BASELINE_N = 4


def planted(seed: int = 3, reps: int = 8, m: int = 13, t: int = 100, k: int = 4) -> list[np.ndarray]:
    """``reps`` noisy repetitions of 4 planted synergies (sparse W, Gaussian bursts in C)."""
    rng = np.random.default_rng(seed)
    W = rng.random((m, k)) * (rng.random((m, k)) < 0.6)
    W[np.arange(k), np.arange(k)] = 1.0
    tt = np.linspace(0, 1, t)
    out = []
    for _ in range(reps):
        c = np.linspace(0.15, 0.85, k) + rng.normal(0, 0.02, k)
        C = np.exp(-0.5 * ((tt[None] - c[:, None]) / 0.08) ** 2)
        out.append(np.abs(W + 0.05 * rng.normal(size=W.shape)) @ C + 0.03 * np.abs(rng.normal(size=(m, t))))
    return out


def test_synergy_fits_equal_the_baseline_before_the_speed_work():
    # the full sweep N = 1..13 of 67c8b7d (the default now stops once the rule has decided:
    # tests/test_rank_sweep.py holds that one to these numbers)
    res = extract_synergies(planted(), time=np.linspace(0, 1, 100), n_max=13)
    fits = res.factorisation.fits
    r2 = fits.pivot(index="repetition", columns="n", values="r2").to_numpy()
    assert res.n == BASELINE_N
    np.testing.assert_allclose(r2, np.array(BASELINE_R2), rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.selection.tukey["p"].to_numpy(), BASELINE_TUKEY_P, rtol=0, atol=1e-6)


def test_fit_tables_equal_fit_measures_of_each_kept_fit():
    """The fit tables (built for all (n, repetition) at once, issue 25) hold fit_measures of each
    kept reconstruction W C, and the kept fits are nmf_best's at each N with its own SVD (the one
    SVD per repetition shared by all N gives the same starts): bit for bit up to 1e-12."""
    from sitstand_cli.synergies.analysis import factorise_repetitions, fit_measures
    from sitstand_cli.synergies.nmf import nmf_best

    mats = planted(seed=5, reps=4, t=60)
    mats = mats[:2] + [m[:, :50] for m in mats[2:]]     # two lengths: two batches per N
    fac = factorise_repetitions(mats, 6, muscles=[f"m{i}" for i in range(13)], restarts=2, seed=7)
    rng = np.random.default_rng(7)
    for n in range(1, 7):
        for reps in ([2, 3], [0, 1]):  # the shorter batch first (factorise_repetitions sorts by length)
            fit = nmf_best(np.stack([mats[r] for r in reps]), n, restarts=2, rng=rng)
            for i, r in enumerate(reps):
                np.testing.assert_allclose(fac.W[n - 1][r], fit.W[i], rtol=0, atol=1e-12)
                fm = fit_measures(mats[r], fit.W[i] @ fit.C[i])
                row = fac.fits[(fac.fits["n"] == n) & (fac.fits["repetition"] == r)].iloc[0]
                assert (row["vaf"], row["r2"], row["r2_grand"]) == pytest.approx((fm.vaf, fm.r2, fm.r2_grand), rel=1e-12)
                assert row["n_iter"] == fit.n_iter[i] and row["start"] == fit.start[i]
                mrows = fac.muscle_fits[(fac.muscle_fits["n"] == n) & (fac.muscle_fits["repetition"] == r)]
                assert list(mrows["muscle"]) == [f"m{i}" for i in range(13)]
                np.testing.assert_allclose(mrows["r2"].to_numpy(), fm.muscle_r2, rtol=1e-12)
                np.testing.assert_allclose(mrows["vaf"].to_numpy(), fm.muscle_vaf, rtol=1e-12)
    assert list(fac.fits["n"]) == [n for n in range(1, 7) for _ in range(4)]
    assert list(fac.fits["repetition"]) == list(range(4)) * 6
