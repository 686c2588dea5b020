"""Synergy step (SPEC §5): fit measures, count selection, matching, trapezoids, bad input, and
agreement with the published musclesyneRgies results."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from conftest import shared_file
from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.synergies.analysis import (
    check_matrices,
    cosine_similarity,
    extract_synergies,
    factorise_repetitions,
    fit_measures,
    fit_trapezoids,
    linear_fit_count,
    match_synergies,
    matrices_from_table,
    read_activation_table,
    select_count,
    trapezoid,
)


def _factors(rng, m=13, k=4, t=200):
    """Identifiable non-negative factors: sparse weights, bump-shaped coefficients."""
    W = rng.random((m, k)) * (rng.random((m, k)) < 0.6)
    W[np.arange(k), np.arange(k)] = 1.0
    tt = np.linspace(0, 1, t)
    centres = np.linspace(0.15, 0.85, k)
    C = np.clip(1 - np.abs(tt[None] - centres[:, None]) / 0.2, 0, None) ** 1.5
    return W, C


def _planted_set(n_rep=20, seed=0):
    """4 planted synergies, per-repetition jitter and noise of varying level."""
    rng = np.random.default_rng(seed)
    W, C = _factors(rng)
    mats = []
    for _ in range(n_rep):
        Wr = np.abs(W + 0.05 * rng.standard_normal(W.shape))
        Cr = C * (1 + 0.1 * rng.standard_normal((4, 1)))
        mats.append(Wr @ Cr + rng.uniform(0.01, 0.06) * np.abs(rng.standard_normal((13, 200))))
    return W, C, mats


@pytest.fixture(scope="module")
def planted():
    W, C, mats = _planted_set()
    return W, C, mats, factorise_repetitions(mats, 7, muscles=MUSCLES, restarts=3)


# ---------------------------------------------------------------- fit measures
def test_fit_measures_hand_example():
    M = np.array([[1.0, 2.0], [3.0, 5.0]])
    rec = np.array([[1.0, 1.0], [3.0, 4.0]])
    fm = fit_measures(M, rec)
    # SSE = 2; ‖M‖² = 39; row means 1.5, 4 → Σ(m − row mean)² = 0.5 + 2; grand mean 2.75 → 8.75
    assert fm.vaf == pytest.approx(1 - 2 / 39, abs=1e-15)
    assert fm.r2 == pytest.approx(1 - 2 / 2.5, abs=1e-15)
    assert fm.r2_grand == pytest.approx(1 - 2 / 8.75, abs=1e-15)
    np.testing.assert_allclose(fm.muscle_r2, [1 - 1 / 0.5, 1 - 1 / 2], atol=1e-15)
    np.testing.assert_allclose(fm.muscle_vaf, [1 - 1 / 5, 1 - 1 / 34], atol=1e-15)


# ---------------------------------------------------------------- analytic recovery
def test_planted_factors_recovered_up_to_order_and_scale():
    rng = np.random.default_rng(0)
    W, C = _factors(rng)
    M = W @ C
    fac = factorise_repetitions([M], 4, restarts=4, tol=1e-12, max_iter=3000, seed=1)
    row = fac.fits.loc[fac.fits["n"] == 4].iloc[0]
    assert row["vaf"] > 0.9999 and row["r2"] > 0.9999 and row["r2_grand"] > 0.9999
    sim = cosine_similarity(W, fac.W[3][0])
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(-sim)
    assert sim[rows, cols].min() >= 0.999
    # scale: unit W columns, C carries the amplitude
    Wn = W / np.linalg.norm(W, axis=0)
    Cn = C * np.linalg.norm(W, axis=0)[:, None]
    np.testing.assert_allclose(fac.C[3][0][cols], Cn[rows], atol=2e-2 * Cn.max())
    np.testing.assert_allclose(fac.W[3][0][:, cols], Wn[:, rows], atol=2e-2)


# ---------------------------------------------------------------- selection
def test_planted_count_is_chosen(planted):
    _, _, _, fac = planted
    sel = select_count(fac)  # default: r2, 0.95, anova
    assert sel.n == 4
    assert sel.rule == "anova" and sel.anova["p"] < 0.05
    step = sel.tukey.set_index("n")
    assert step.loc[3, "p"] < 0.05 and step.loc[4, "p"] >= 0.05
    assert step.loc[3, "ci_low"] <= step.loc[3, "mean_difference"] <= step.loc[3, "ci_high"]
    assert "4→5 not significant" in sel.reason
    assert set(fac.fits.columns) >= {"repetition", "n", "vaf", "r2", "r2_grand"}
    assert len(fac.fits) == 20 * 7


def test_anova_rule_differs_from_threshold_rule(planted):
    _, _, _, fac = planted
    # at threshold 0.85 N = 3 already qualifies by value, but its step to 4 is significant
    assert select_count(fac, threshold=0.85, rule="threshold").n == 3
    assert select_count(fac, threshold=0.85).n == 4


def test_fallbacks_are_stated(planted):
    _, _, _, fac = planted
    with pytest.warns(SitstandWarning, match="no N reaches"):
        sel = select_count(fac, threshold=0.9999)
    assert sel.n == 7 and "no N reaches" in sel.reason
    # up to N = 4 every step is significant and N = 4 (= N_max) has no step to test
    with pytest.warns(SitstandWarning, match="fell back"):
        sel = select_count(fac.fits[fac.fits["n"] <= 4], threshold=0.5)
    assert sel.n == 2 and "fell back" in sel.reason


def test_linear_fit_rule_by_hand():
    # a knee at 3, exactly linear after it
    curve = [0.5, 0.8, 0.9, 0.91, 0.92, 0.93]
    n, mse = linear_fit_count(curve)
    assert n == 3 and mse[2] < 1e-12 and mse[1] > 1e-4
    # second difference 0.05 at the end: MSE = 0.05²/18 > 1e-4 everywhere → n_max − 1
    assert linear_fit_count([0.1, 0.5, 0.7, 0.8, 0.9, 0.95])[0] == 5


def test_single_repetition_falls_back_to_threshold(planted):
    _, _, mats, _ = planted
    fac = factorise_repetitions(mats[:1], 5, restarts=2)
    with pytest.warns(SitstandWarning, match="one repetition"):
        sel = select_count(fac)
    assert sel.rule == "threshold" and sel.anova is None and sel.n == 4
    assert "one repetition" in sel.reason and sel.warnings


# ---------------------------------------------------------------- matching and averaging
def test_matching_undoes_permutations():
    rng = np.random.default_rng(1)
    W, C = _factors(rng)
    R = 5
    perms = [rng.permutation(4) for _ in range(R)]
    Ws = np.stack([W[:, p] * (1 + 0.02 * rng.random((13, 4))) for p in perms])
    Cs = [C[p] for p in perms]
    for ref in ("mean", "best", 0):
        mt = match_synergies(Ws, Cs, reference=ref, fit=[0.9, 0.95, 0.9, 0.9, 0.9])
        ref_rep = 1 if ref in ("mean", "best") else 0
        for r in range(R):  # synergy j of every repetition is the same planted synergy
            np.testing.assert_array_equal(perms[r][mt.order[r]], perms[ref_rep])
        assert mt.similarity.min() > 0.999 and mt.similarity.shape == (R, 4)
        np.testing.assert_allclose(mt.C_mean, C[perms[ref_rep]], atol=1e-12)
        assert mt.C_sd.max() < 1e-12 and mt.W_sd.shape == (13, 4)


# ---------------------------------------------------------------- trapezoids
def test_trapezoid_evaluation():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 0.8, 0.9])
    y = trapezoid(t, 0.1, 0.3, 0.5, 0.9, 2.0)
    np.testing.assert_allclose(y, [0, 0, 1.0, 2.0, 2.0, 1.0, 0.5, 0.0], atol=1e-12)
    step = trapezoid(t, 0.2, 0.2, 0.7, 0.7, 1.0)  # zero-length ramps are steps
    np.testing.assert_allclose(step, [0, 0, 1, 1, 1, 1, 0, 0])
    many = trapezoid(t, [0.1, 0.2], [0.3, 0.2], [0.5, 0.7], [0.9, 0.7], [2.0, 1.0])
    np.testing.assert_allclose(many, np.stack([y, step]))


def test_trapezoid_fit_recovers_parameters():
    t = np.linspace(0.0, 2.0, 401)  # s
    true = np.array([[0.3, 0.6, 1.1, 1.5, 0.8], [0.0, 0.2, 0.4, 1.0, 1.5]])
    rng = np.random.default_rng(0)
    C = trapezoid(t, *true.T) + 0.005 * rng.standard_normal((2, t.size))
    fit = fit_trapezoids(np.clip(C, 0, None), t)
    got = fit.table()[["onset", "plateau_start", "plateau_end", "offset", "height"]].to_numpy()
    np.testing.assert_allclose(got, true, atol=0.02)
    assert np.all(fit.r2 > 0.999) and np.all(fit.rms < 0.01)
    np.testing.assert_allclose(fit.evaluate(t), trapezoid(t, *got.T))


def test_trapezoid_fit_respects_ordering_on_a_bump():
    t = np.linspace(0, 1, 200)
    C = np.exp(-0.5 * ((t - 0.4) / 0.1) ** 2)[None]
    fit = fit_trapezoids(C, t)
    a, b, c, d = fit.onset[0], fit.plateau_start[0], fit.plateau_end[0], fit.offset[0]
    assert 0 <= a <= b <= c <= d <= 1
    assert fit.r2[0] > 0.95


# ---------------------------------------------------------------- bad input
def test_negative_values_are_an_error_or_clipped():
    M = np.ones((13, 50))
    M[2, :3] = -0.25
    with pytest.raises(SitstandError, match=r"repetition 1, muscle muscle2: 3 negative value\(s\) "
                                            r"\(most negative -0.25\)") as err:
        check_matrices([np.ones((13, 50)), M])
    assert "--clip-negative" in str(err.value) and "clip_negative" in str(err.value)
    with pytest.warns(SitstandWarning, match=r"clipped 3 negative"):
        checked = check_matrices([M], clip_negative=True)
    assert checked.matrices[0].min() == 0 and checked.warnings


def test_source_label_prefixes_the_messages():
    M = np.ones((13, 50))
    M[0, 3] = -1.0
    with pytest.raises(SitstandError, match=r"^acts\.csv: repetition 2, muscle TA: 1 negative value") as err:
        check_matrices([np.ones((13, 50))] * 2 + [M], muscles=MUSCLES, source="acts.csv")
    assert "\n" not in str(err.value)
    with pytest.raises(SitstandError, match=r"^acts\.csv: repetition 0, muscle TA: .*--clip-negative"):
        factorise_repetitions([M], 2, muscles=MUSCLES, source="acts.csv")
    with pytest.raises(SitstandError, match=r"^acts\.csv: repetition 0, muscle TA: .*clip_negative"):
        extract_synergies([M], n_max=2, muscles=MUSCLES, restarts=1, source="acts.csv")
    with pytest.warns(SitstandWarning, match=r"^acts\.csv: repetition 0, muscle TA: clipped 1"):
        check_matrices([M], muscles=MUSCLES, clip_negative=True, source="acts.csv")


def test_nan_names_repetition_and_muscle():
    M = np.ones((13, 50))
    M[4, 7] = np.nan
    with pytest.raises(SitstandError, match=r"repetition 2, muscle VAS: 1 NaN/infinite value\(s\) "
                                            r"\(first at sample 7\)") as err:
        check_matrices([np.ones((13, 50))] * 2 + [M], muscles=MUSCLES)
    assert "--clip-negative" in str(err.value) and "clip_negative" in str(err.value)
    M[6, 0] = np.inf
    with pytest.raises(SitstandError, match=r"^a\.parquet: repetition 0, muscles VAS, BFS: 2 NaN"):
        check_matrices([M], muscles=MUSCLES, source="a.parquet")


def test_zero_muscle_is_warned_and_handled(planted):
    _, _, mats, _ = planted
    mats = [m.copy() for m in mats[:3]]
    for m in mats:
        m[5] = 0.0
    with pytest.warns(SitstandWarning, match="muscle BFL: zero throughout"):
        fac = factorise_repetitions(mats, 4, muscles=MUSCLES, restarts=2)
    mf = fac.muscle_fits
    assert mf.loc[mf["muscle"] == "BFL", "r2"].isna().all()
    assert mf.loc[mf["muscle"] != "BFL", "r2"].notna().all()
    assert fac.fits.loc[fac.fits["n"] == 4, "r2"].min() > 0.95
    np.testing.assert_allclose(fac.W[3][:, 5, :], 0.0, atol=1e-8)


def test_n_max_larger_than_muscles():
    with pytest.raises(SitstandError, match="n_max.*number of muscles"):
        factorise_repetitions([np.ones((4, 30))], 5)


def test_options_are_checked(planted):
    _, _, _, fac = planted
    with pytest.raises(SitstandError, match="measure"):
        select_count(fac, measure="R2")
    with pytest.raises(SitstandError, match="rule"):
        select_count(fac, rule="elbow")
    for bad in (0, 0.0, -0.5, 1.01, float("nan"), "0.9", None):
        with pytest.raises(SitstandError, match=r"^invalid value .* for threshold: expected .*0 < threshold ≤ 1$"):
            select_count(fac, threshold=bad)
    with pytest.warns(SitstandWarning, match="no N reaches"):
        assert select_count(fac, threshold=1.0).n == 7  # 1 is allowed (nothing exceeds it: N_max)
    with pytest.raises(SitstandError, match="for threshold"):
        extract_synergies([np.ones((3, 20))], threshold=1.5)


# ---------------------------------------------------------------- table helper, whole step
def test_matrices_from_table_groups_and_sorts():
    rng = np.random.default_rng(0)
    rows = []
    for rep in ("a", "b"):
        for i in range(5):
            rows.append({"repetition": rep, "time": 0.01 * i, "TA": rng.random(), "GAS": rng.random()})
    df = pd.DataFrame(rows).sample(frac=1.0, random_state=1)
    out = matrices_from_table(df)
    assert out.repetitions == list(df["repetition"].unique()) and out.muscles == ("TA", "GAS")
    for label, mat, tt in zip(out.repetitions, out.matrices, out.times):
        sub = df[df["repetition"] == label].sort_values("time")
        np.testing.assert_array_equal(mat, sub[["TA", "GAS"]].to_numpy().T)
        np.testing.assert_array_equal(tt, sub["time"].to_numpy())
    single = matrices_from_table(df.drop(columns=["repetition", "time"]), muscles=["GAS"])
    assert len(single.matrices) == 1 and single.matrices[0].shape == (1, 10) and single.times is None
    with pytest.raises(SitstandError, match="missing muscle column"):
        matrices_from_table(df, muscles=["SOL"])


def _activation_frame():
    rng = np.random.default_rng(3)
    return pd.DataFrame({"repetition": np.repeat([1, 2], 6), "time": np.tile(np.arange(6) * 0.01, 2),
                         "TA": rng.random(12).round(4), "GAS": rng.random(12).round(4)})


def _same_table(got, want):
    pd.testing.assert_frame_equal(got.reset_index(drop=True), want, check_dtype=False, atol=1e-12)


def test_read_activation_table_csv_tsv_parquet(tmp_path):
    df = _activation_frame()
    csv = tmp_path / "acts.csv"
    df.to_csv(csv, index=False)
    got = read_activation_table(csv)
    _same_table(got, df)
    assert got.attrs["source"] == str(csv) and got.attrs["delimiter"] == ","
    tsv = tmp_path / "acts.tsv"
    df.to_csv(tsv, index=False, sep="\t")
    got = read_activation_table(tsv)
    _same_table(got, df)
    assert got.attrs["delimiter"] == "\t" and got.attrs["decimal"] == "."
    pq = tmp_path / "acts.parquet"
    df.to_parquet(pq, index=False)
    _same_table(read_activation_table(pq), df)
    mats = matrices_from_table(read_activation_table(pq))
    assert mats.muscles == ("TA", "GAS") and mats.repetitions == [1, 2] and mats.matrices[0].shape == (2, 6)


def test_read_activation_table_semicolon_and_decimal_comma(tmp_path):
    df = _activation_frame()
    path = tmp_path / "acts_de.csv"
    df.to_csv(path, index=False, sep=";", decimal=",")
    assert "0,0" in path.read_text() and ";" in path.read_text()
    got = read_activation_table(path)
    assert got.attrs["delimiter"] == ";" and got.attrs["decimal"] == ","
    _same_table(got, df)
    tab = tmp_path / "acts_de.txt"
    df.to_csv(tab, index=False, sep="\t", decimal=",")
    got = read_activation_table(tab)
    assert got.attrs["delimiter"] == "\t" and got.attrs["decimal"] == ","
    _same_table(got, df)


@pytest.mark.parametrize("name, content, message", [
    ("missing.csv", None, "not found"),
    ("acts.xlsx", b"TA,GAS\n1,2\n", "unknown activation table extension '.xlsx'"),
    ("acts.parquet", b"PAR1 this is not parquet", "cannot read as Parquet"),
    ("empty.parquet", b"", "the file is empty"),
    ("empty.csv", b"", "the file is empty"),
    ("blank.csv", b"\n  \n", "the file is empty"),
    ("header.csv", b"TA,GAS\n", "no data rows"),
    ("ragged.csv", b"TA,GAS\n1,2\n1,2,3,4\n", "cannot parse as delimited text"),
    ("binary.txt", b"\xff\xfe\x00\x81", "not a UTF-8 text file"),
])
def test_read_activation_table_errors_are_one_line_naming_the_file(tmp_path, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(SitstandError) as err:
        read_activation_table(path)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and message in text and "\n" not in text


def test_table_messages_name_the_file(tmp_path):
    path = tmp_path / "acts.csv"
    path.write_text("TA,GAS\n0.1,x\n0.2,0.3\n")
    with pytest.raises(SitstandError, match=r"acts\.csv: column\(s\) GAS are not numeric \(first non-number 'x'"):
        matrices_from_table(read_activation_table(path))
    path.write_text("TA,GAS\n0.1,-0.2\n0.2,0.3\n")
    mats = matrices_from_table(read_activation_table(path))
    with pytest.raises(SitstandError, match=r"^acts\.csv: repetition 0, muscle GAS: 1 negative .*--clip-negative"):
        check_matrices(mats.matrices, muscles=mats.muscles, source=path.name)


def test_extract_synergies_whole_step(planted):
    W, C, mats, _ = planted
    res = extract_synergies(mats[:8], n_max=6, muscles=MUSCLES, restarts=3,
                            time=np.linspace(0, 1.6, 200))
    assert res.n == 4
    sim = cosine_similarity(W, res.matched.W_mean)
    assert np.sort(sim.max(axis=0)).min() > 0.99
    assert res.matched.similarity.min() > 0.95
    assert res.trapezoids is not None and res.trapezoids.height.shape == (4,)
    assert np.all(res.trapezoids.offset <= 1.6)


# ---------------------------------------------------------------- published results
def test_agrees_with_musclesynergies_package():
    """SYNS.npz: musclesyneRgies' NMF of 15 walking trials (grand-mean R², linear-fit rule).

    Like for like: their V is used as stored (already amplitude-normalised, no zero left); their
    R² is the grand-mean one (= our r2_grand, checked here on their own M P); N = 1..10
    (= 13 − round(13/4), their default); the linear-fit rule with MSE ≤ 1e-4 on each trial's curve.
    """
    npz = np.load(shared_file("external/musclesyneRgies/SYNS.npz"))
    summary = pd.read_csv(shared_file("external/musclesyneRgies/SYNS_summary.csv"))
    V = [npz[f"{trial}__V"] for trial in summary["trial"]]
    for trial, v, r2 in zip(summary["trial"], V, summary["R2"]):
        assert fit_measures(v, npz[f"{trial}__M"] @ npz[f"{trial}__P"]).r2_grand == pytest.approx(r2, abs=1e-12)
    fac = factorise_repetitions(V, 10, restarts=10)
    matched, diffs = 0, []
    for r, (syns, r2) in enumerate(zip(summary["syns"], summary["R2"])):
        table = fac.fits[fac.fits["repetition"] == r]
        sel = select_count(table, measure="r2_grand", rule="linear-fit")
        matched += sel.n == syns
        diffs.append(table.set_index("n").loc[syns, "r2_grand"] - r2)
    assert matched >= 13, matched
    assert min(diffs) >= -0.005, diffs


def test_not_worse_than_sklearn_on_published_matrix():
    """The same walking matrix (ID0012), N = 5: our best r2_grand ≥ sklearn cd's best − 1e-4."""
    import warnings

    from sklearn.decomposition import NMF

    V = np.load(shared_file("external/musclesyneRgies/SYNS.npz"))["ID0012_TW_01__V"]
    ours = factorise_repetitions([V], 5, restarts=5).fits.set_index("n").loc[5, "r2_grand"]
    best = -np.inf
    for seed in range(5):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ConvergenceWarning at max_iter
            model = NMF(5, solver="cd", init="random", tol=1e-6, max_iter=1000, random_state=seed)
            Ct = model.fit_transform(V.T)
        best = max(best, fit_measures(V, (Ct @ model.components_).T).r2_grand)
    assert ours >= best - 1e-4, (ours, best)


def test_neighbour_tukey_kramer_equals_scipy_tukey_hsd() -> None:
    """The count rule's Tukey–Kramer tests against SciPy's tukey_hsd on unequal group sizes."""
    from scipy import stats

    from sitstand_cli.synergies.analysis import tukey_kramer_neighbours

    rng = np.random.default_rng(5)
    groups = [rng.normal(0.02 * i ** 0.5, 0.01 + 0.002 * i, 20 + (i % 3)) for i in range(7)]
    ours = tukey_kramer_neighbours(groups, 0.05)
    ref = stats.tukey_hsd(*groups)
    ci = ref.confidence_interval(0.95)
    for i in range(len(groups) - 1):
        assert ours["mean_difference"][i] == pytest.approx(ref.statistic[i + 1, i], abs=1e-12)
        assert ours["p"][i] == pytest.approx(ref.pvalue[i + 1, i], rel=1e-6, abs=1e-12)
        assert ours["ci_low"][i] == pytest.approx(ci.low[i + 1, i], rel=1e-6)
        assert ours["ci_high"][i] == pytest.approx(ci.high[i + 1, i], rel=1e-6)


@pytest.mark.parametrize("k, dof", [(2, 4), (3, 10), (6, 30), (8, 113), (13, 585), (20, 3000)])
def test_studentized_range_quadrature_equals_scipy(k: int, dof: int) -> None:
    """The count rule's fixed-node studentized range (issue 25: all q at once instead of scipy's
    adaptive integral per q) against scipy's sf and ppf, from p ≈ 1 down to p below scipy's floor."""
    from scipy import stats

    from sitstand_cli.synergies.count import _studentized_range_ppf, studentized_range_sf

    q = np.array([0.0, 0.2, 0.7, 1.5, 2.5, 3.5, 4.5, 6.0, 8.0, 12.0, 40.0])
    ours = studentized_range_sf(q, k, dof)
    ref = stats.studentized_range.sf(q, k, dof)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-10)
    assert ours[0] == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.diff(ours) <= 1e-15)  # non-increasing in q
    assert _studentized_range_ppf(0.95, k, dof) == pytest.approx(stats.studentized_range.ppf(0.95, k, dof), rel=1e-10)
    assert studentized_range_sf(np.array([[1.0, 2.0]]), k, dof).shape == (1, 2)


def test_trapezoid_row_fit_is_bit_for_bit_scipys_least_squares() -> None:
    """The row fit runs scipy's TRF through ``_trf.trf_exact`` (issue 25: without least_squares'
    per-call wrappers, the Jacobian's points in one call): against ``least_squares`` itself on the
    same residual and starts (its serial 2-point Jacobian), the same fit to the bit."""
    from scipy import optimize

    import sitstand_cli.synergies.trapezoids as tz

    rng = np.random.default_rng(11)
    t = np.linspace(0.0, 2.0, 150)
    bumps = np.stack([np.exp(-0.5 * ((t - c) / w) ** 2) for c, w in ((0.4, 0.1), (1.0, 0.3), (1.6, 0.05))])
    C = np.vstack([bumps + 0.05 * rng.random(bumps.shape), 0.3 * rng.random((2, t.size)), np.zeros((1, t.size)),
                   np.where(t > 1.2, 1.0, 0.0)])   # noisy bumps, noise, a zero row, a step at the window's end
    fast = tz.fit_trapezoids(C, t)
    for j, y in enumerate(C):
        peak = float(y.max())
        if peak <= 0:
            assert fast.height[j] == 0.0 and fast.rms[j] == 0.0
            continue

        def resid(x, y=y):
            return tz._trapezoid_one(t, *tz._from_fractions(x[:4], t[0], t[-1]), x[4]) - y

        sols = [optimize.least_squares(resid, x0, bounds=(tz._ROW_LB, tz._ROW_UB), method="trf",
                                       x_scale=np.array([1, 1, 1, 1, peak])) for x0 in tz._row_starts(t, y)]
        best = min(sols, key=lambda s: s.cost)   # the first of equal costs, as the fit keeps
        a, b, c, d = tz._from_fractions(best.x[:4], t[0], t[-1])
        np.testing.assert_array_equal([fast.onset[j], fast.plateau_start[j], fast.plateau_end[j], fast.offset[j],
                                       fast.height[j]], [a, b, c, d, best.x[4]], err_msg=f"row {j}")
        assert fast.rms[j] == np.sqrt(2.0 * best.cost / t.size)
    assert np.all(fast.r2[:3] > 0.9) and fast.r2[-1] > 0.95  # real fits, not a degenerate case


@pytest.mark.parametrize("seed", range(6))
def test_trf_exact_is_bit_for_bit_scipys_trf(seed: int) -> None:
    """``_trf.trf_exact`` against ``least_squares(method="trf")`` on a bounded exponential-sum fit
    (some bounds active at the optimum, one unbounded parameter, a non-unit x_scale, tight and
    default tolerances): the same x, cost and number of evaluations, to the bit."""
    from scipy import optimize

    from sitstand_cli.synergies._trf import trf_exact

    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 3.0, 80)
    y = 2.0 * np.exp(-1.3 * t) + 0.5 * np.exp(-0.2 * t) + 0.02 * rng.standard_normal(t.size)

    def fun(x):
        return x[0] * np.exp(-x[1] * t) + x[2] * np.exp(-x[3] * t) - y

    def points(X):
        return np.stack([fun(x) for x in X])

    lb, ub = np.array([0.0, 0.0, 0.0, 0.5]), np.array([np.inf, 0.15, 3.0, 1.0])   # the rates 0.2, 1.3 held
    x0 = rng.uniform([0.1, 0.01, 0.1, 0.6], [3.0, 0.14, 2.0, 0.99])
    scale = np.array([1.0, 0.5, 2.0, 1.0])
    for tol in ({}, {"ftol": 1e-12, "xtol": 1e-12, "gtol": 1e-12}):
        ref = optimize.least_squares(fun, x0, bounds=(lb, ub), method="trf", x_scale=scale, **tol)
        x, cost, nfev = trf_exact(fun, points, x0, lb, ub, scale, **tol)
        np.testing.assert_array_equal(x, ref.x)
        assert cost == ref.cost and nfev == ref.nfev
        assert np.count_nonzero(ref.active_mask) >= 1   # the bounds at work
