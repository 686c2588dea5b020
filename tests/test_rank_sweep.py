"""The adaptive rank sweep (issue 25): N = 1, 2, … until the fits computed decide the count rule as
the full sweep N = 1..muscles would (docs/synergies.md, "The rank sweep")."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from sitstand_cli.errors import SitstandError
from sitstand_cli.synergies import analysis
from sitstand_cli.synergies.analysis import extract_synergies, select_count
from sitstand_cli.synergies.count import sweep_stop
from test_synergy_baseline import BASELINE_N, BASELINE_R2, planted

TIME = np.linspace(0, 1, 100)


@pytest.fixture(scope="module")
def both():
    """The planted data of the baseline test (4 synergies, 8 repetitions): adaptive and full."""
    return extract_synergies(planted(), time=TIME), extract_synergies(planted(), time=TIME, n_max=13)


def test_adaptive_sweep_keeps_the_count_and_the_fits_of_the_full_sweep(both):
    adaptive, full = both
    fa, ff = adaptive.factorisation, full.factorisation
    assert adaptive.n == full.n == BASELINE_N
    k = fa.n_max
    assert fa.settings["ranks"] == k == 5 and fa.settings["n_max"] == 13 and fa.settings["sweep"] == "adaptive"
    assert fa.settings["sweep_stop"].startswith("stopped after N = 5: the anova rule over N = 1..13 chooses N = 4")
    # the ranks computed are the full sweep's, bit for bit (same starts, same random stream)
    assert sorted(fa.fits["n"].unique()) == list(range(1, k + 1))
    pd.testing.assert_frame_equal(fa.fits, ff.fits[ff.fits["n"] <= k].reset_index(drop=True))
    for n in range(1, k + 1):
        np.testing.assert_array_equal(fa.W[n - 1], ff.W[n - 1])
    r2 = fa.fits.pivot(index="repetition", columns="n", values="r2").to_numpy()
    np.testing.assert_allclose(r2, np.array(BASELINE_R2)[:, :k], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(adaptive.matched.W_mean, full.matched.W_mean)


def test_adaptive_tests_bound_the_full_sweeps(both):
    """The reported p-values of an adaptive sweep are intervals that hold the full sweep's."""
    adaptive, full = both
    ta, tf = adaptive.selection.tukey, full.selection.tukey
    assert len(ta) == adaptive.factorisation.n_max - 1
    p_full = tf["p"].to_numpy()[:len(ta)]
    assert np.all(ta["p_min"].to_numpy() <= p_full + 1e-12) and np.all(p_full <= ta["p"].to_numpy() + 1e-12)
    assert adaptive.selection.anova["bounds"] is True
    assert adaptive.selection.anova["F"] <= full.selection.anova["F"]
    assert adaptive.selection.anova["p"] >= full.selection.anova["p"]


def _designed(seed: int, reps: int = 10, m: int = 13) -> pd.DataFrame:
    """A fit table like sample_data's m′ (the step 4 → 5 near α = 0.05): each repetition keeps its
    offset at every N (fits increase with N), spreads shrinking with N."""
    rng = np.random.default_rng(seed)
    means = np.array([0.55, 0.87, 0.937, 0.961, 0.977, 0.989, 0.9926, 0.995, 0.997, 0.998, 0.999, 0.9995, 1.0])
    sd = np.array([0.05, 0.02, 0.01, 0.004, 0.003, 0.002, 0.001, 8e-4, 6e-4, 4e-4, 3e-4, 2e-4, 0.0])
    r2 = np.minimum(means[None] + sd[None] * rng.normal(size=reps)[:, None], 1.0)
    return pd.DataFrame({"repetition": np.tile(np.arange(reps), m), "n": np.repeat(np.arange(1, m + 1), reps),
                         "r2": r2.T.ravel()})


def _first_stop(table: pd.DataFrame, m: int = 13) -> int:
    stop = sweep_stop(n_repetitions=int(table["repetition"].nunique()), n_max=m)
    return next(k for k in range(1, m + 1) if k == m or stop(table[table["n"] <= k], k))


@pytest.mark.parametrize("seed", range(12))
def test_the_stop_decides_as_the_full_sweep_where_fewer_ranks_alone_would_not(seed):
    table = _designed(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        full = select_count(table)
        k = _first_stop(table)
        part = select_count(table[table["n"] <= k], n_max=13)
        naive = select_count(table[table["n"] <= full.n + 2])  # the rule over N = 1..N+2 alone
    assert part.n == full.n and k < 13
    p_full = full.tukey["p"].to_numpy()[:k - 1]
    assert np.all(part.tukey["p_min"].to_numpy() <= p_full + 1e-12)
    assert np.all(p_full <= part.tukey["p"].to_numpy() + 1e-12)
    if seed in (1, 7):  # the full sweep's 4 → 5 is significant (p ≈ 0.04), over N = 1..7 alone it is not
        assert full.n == 5 and naive.n == 4 and k == 8


def test_a_table_that_does_not_decide_is_refused():
    table = _designed(1)
    with pytest.raises(SitstandError, match="do not decide the anova rule over N = 1..13"):
        select_count(table[table["n"] <= 5], n_max=13)


def test_explicit_n_max_is_the_full_sweep():
    res = extract_synergies(planted(), time=TIME, n_max=7)
    fac = res.factorisation
    assert fac.n_max == 7 and fac.settings["sweep"] == "full" and fac.settings["sweep_stop"] == "full sweep N = 1..7"
    exact = select_count(fac.fits)  # the tests over the 7 ranks, as before the adaptive sweep
    np.testing.assert_array_equal(res.selection.tukey["p"].to_numpy(), exact.tukey["p"].to_numpy())
    assert "p_min" not in res.selection.tukey and "bounds" not in res.selection.anova


def test_threshold_rule_stops_at_its_count_and_linear_fit_sweeps_all():
    res = extract_synergies(planted(), time=TIME, rule="threshold")
    full = extract_synergies(planted(), time=TIME, rule="threshold", n_max=13)
    assert res.n == full.n == 4 and res.factorisation.n_max == 4
    assert "threshold rule's N = 4" in res.factorisation.settings["sweep_stop"]
    lin = extract_synergies(planted(), time=TIME, rule="linear-fit")
    assert lin.factorisation.n_max == 13 and lin.factorisation.settings["sweep"] == "full"


def test_one_repetition_uses_the_threshold_rule_and_stops_at_it():
    with pytest.warns(Warning, match="one repetition only"):
        res = extract_synergies(planted()[:1], time=TIME)
    assert res.selection.rule == "threshold" and res.factorisation.n_max == res.n == 4


def test_the_drive_count_is_not_limited_by_the_shortened_sweep(monkeypatch):
    seen = {}

    def spy(M, n, n_max, *args, **kwargs):
        seen["n_max"] = n_max
        return None

    monkeypatch.setattr(analysis, "_drive_count", spy)
    mats = planted()
    res = extract_synergies(mats, time=TIME, average=np.mean(mats, axis=0))
    assert res.factorisation.n_max == 5 and seen["n_max"] == 13


def test_the_step_records_the_ranks_and_why_the_sweep_stopped(tmp_path):
    from sitstand_cli.steps.synergies import run_synergies_table

    mats = planted()
    rows = [np.column_stack([np.full(100, r), TIME, M.T]) for r, M in enumerate(mats)]
    names = [f"m{i}" for i in range(13)]
    table = tmp_path / "acts.csv"
    np.savetxt(table, np.vstack(rows), delimiter=",", header=",".join(["repetition", "time"] + names), comments="")
    result = run_synergies_table(table, tmp_path / "out")
    sel = json.loads((tmp_path / "out" / "synergies" / "table" / "selection.json").read_text())["selection"]
    assert sel["n"] == 4 and sel["sweep"]["mode"] == "adaptive" and sel["sweep"]["ranks"] == [1, 2, 3, 4, 5]
    assert sel["sweep"]["n_max"] == 13 and sel["sweep"]["stop"].startswith("stopped after N = 5")
    assert result.summary["sweep"] == sel["sweep"]


def test_a_rule_that_never_decides_early_sweeps_every_rank():
    """Threshold 0.9999: only N = 13 (exact, R² = 1) reaches it, through the rule's fallback."""
    with pytest.warns(Warning, match="fell back"):
        res = extract_synergies(planted(), time=TIME, threshold=0.9999)
    fac = res.factorisation
    assert res.n == 13 and fac.n_max == 13 and fac.settings["sweep"] == "adaptive"
    assert fac.settings["sweep_stop"] == "reached N_max = 13: the fits of fewer ranks did not decide the count rule"
    assert "p_min" not in res.selection.tukey  # the tests over all 13 ranks, exact
