"""`sitstand group` (issue 24): statistics against hand and analytic values, SPM on planted
curves, synergy clustering on planted and published (musclesyneRgies) synergies, the tables of
hand-built datasets (analytic values and the golden file), the CLI, and the subject attributes."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from scipy.ndimage import gaussian_filter1d

sys.path.insert(0, str(Path(__file__).parent))
from conftest import shared_file  # noqa: E402
from group_fixtures import MUSCLES, TORQUE_PER_KG, W_BASIS, small_cohort, write_dataset  # noqa: E402

from sitstand_cli.errors import SitstandError
from sitstand_cli.group.clustering import cluster_synergies, matched_similarity
from sitstand_cli.group.spm import spm_two
from sitstand_cli.group.stats import (Design, compare_paired, compare_two, hedges_g, hedges_gz, holm, rank_biserial,
                                      rank_biserial_paired, scalar_table)

GOLDEN = Path(__file__).parent / "golden" / "group_small.json"


# ---------------------------------------------------------------- effect sizes, corrections
def test_hedges_g_by_hand() -> None:
    a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 4.0, 6.0])
    # pooled SD: ((3 · 1.6667) + (2 · 4)) / 5 = 2.6  -> sqrt 1.61245; d = (2.5 − 4) / 1.61245
    d = (2.5 - 4.0) / math.sqrt(2.6)
    assert hedges_g(a, b) == pytest.approx(d * (1 - 3 / (4 * 7 - 9)), rel=1e-12)
    diff = np.array([1.0, 2.0, 4.0])  # mean 7/3, sd sqrt(7/3)
    assert hedges_gz(diff) == pytest.approx((7 / 3) / math.sqrt(7 / 3) * (1 - 3 / (4 * 2 - 1)), rel=1e-12)


def test_rank_biserial_against_u_and_extremes() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(0, 1, 9), rng.normal(0.5, 1, 7)
    u = stats.mannwhitneyu(a, b).statistic
    assert rank_biserial(a, b) == pytest.approx(2 * u / (9 * 7) - 1, rel=1e-12)
    assert rank_biserial([5, 6], [1, 2, 3]) == 1.0 and rank_biserial([1], [1]) == 0.0
    # matched pairs: differences 1, −2, 3, 4 -> ranks 1, 2, 3, 4: (1 + 3 + 4 − 2) / 10
    assert rank_biserial_paired(np.array([1.0, -2.0, 3.0, 4.0, 0.0])) == pytest.approx(0.6, rel=1e-12)


def test_holm_by_hand() -> None:
    p = np.array([0.01, 0.04, 0.03, 0.005, math.nan])
    # sorted 0.005, 0.01, 0.03, 0.04 (m = 4): 0.02, 0.03, 0.06, max(0.06, 0.04) = 0.06
    assert holm(p)[:4] == pytest.approx([0.03, 0.06, 0.06, 0.02], rel=1e-12)
    assert math.isnan(holm(p)[4])
    assert holm(np.array([0.6, 0.7])) == pytest.approx([1.0, 1.0])


def test_compare_two_and_paired_are_scipys() -> None:
    rng = np.random.default_rng(2)
    a, b = rng.normal(1, 1, 12), rng.normal(0, 2, 8)
    r = compare_two(a, b)
    w = stats.ttest_ind(a, b, equal_var=False)
    assert (r["t"], r["p_t"]) == pytest.approx((w.statistic, w.pvalue), rel=1e-12)
    assert r["p_u"] == pytest.approx(stats.mannwhitneyu(a, b).pvalue, rel=1e-12)
    assert r["n_a"] == 12 and r["n_b"] == 8 and r["difference"] == pytest.approx(a.mean() - b.mean())
    c = a[:8] + rng.normal(0.3, 0.2, 8)
    r = compare_paired(c, a[:8])
    assert r["p_t"] == pytest.approx(stats.ttest_rel(c, a[:8]).pvalue, rel=1e-12)
    assert r["p_u"] == pytest.approx(stats.wilcoxon(c, a[:8]).pvalue, rel=1e-12)
    nan = compare_two(np.array([1.0, np.nan, 2.0]), np.array([3.0, 4.0]))
    assert nan["n_a"] == 2


def test_scalar_table_family_and_checks() -> None:
    df = pd.DataFrame({"subject": list("abcdefg"), "subject_id": list("abcdefg"), "group": list("xxxxyyy"),
                       "v": [1.0, 1.2, 0.9, 1.1, 2.0, 2.1, 1.9], "w": [1, 2, 3, 4, 1, 2, 3.5]})
    t = scalar_table(df, ["v", "w"], Design())
    assert list(t["outcome"]) == ["v", "w"] and not t["equal_n"].any()
    assert t["p_t_holm"].tolist() == pytest.approx(holm(t["p_t"].to_numpy()).tolist())
    assert (t["level_a"] == "x").all()
    # paired: the same subject id under two conditions
    pd_ = pd.DataFrame({"subject": ["a1", "a2", "b1", "b2", "c1", "c2"], "subject_id": ["a", "a", "b", "b", "c", "c"],
                        "condition": ["low", "high"] * 3, "v": [2.0, 1.0, 3.0, 2.5, 4.0, 2.0]})
    t = scalar_table(pd_, ["v"], Design(paired_by="condition"))
    assert t["design"].iloc[0] == "paired" and t["level_a"].iloc[0] == "high"
    assert t["difference"].iloc[0] == pytest.approx(np.mean([1 - 2, 2.5 - 3, 2 - 4]))


# ---------------------------------------------------------------- SPM
def _smooth(rng, n, q=101, fwhm=15.0):
    sigma = fwhm / 2.355
    y = gaussian_filter1d(rng.standard_normal((n, q)), sigma, axis=1, mode="nearest")
    return y / y.std()


def test_spm_finds_a_planted_interval_and_nothing_else() -> None:
    rng = np.random.default_rng(3)
    a, b = _smooth(rng, 10), _smooth(rng, 10)
    x = np.arange(101)
    b = b + 3.0 * np.exp(-0.5 * ((x - 50) / 6.0) ** 2)  # planted around 50 % of the rise
    r = spm_two(a, b, curve="trunk")
    assert len(r.clusters) == 1, r.clusters
    c = r.clusters[0]
    assert 30 < c["start_pct"] < 50 < c["end_pct"] < 70 and c["p"] < 0.05 and c["sign"] < 0
    null = spm_two(a, _smooth(rng, 10))
    assert null.clusters == [] and np.isfinite(null.threshold)
    few = spm_two(a[:2], b[:2])
    assert "too few" in few.note and few.clusters == []


# ---------------------------------------------------------------- synergy clustering
def _subject_W(rng, n, basis=W_BASIS):
    W = np.clip(basis[:, :n] * (1 + 0.08 * rng.standard_normal((basis.shape[0], n))), 0, None)
    perm = rng.permutation(n)  # subjects list their synergies in any order
    return (W / np.linalg.norm(W, axis=0))[:, perm], perm


def test_clustering_recovers_planted_synergies_and_the_missing_one() -> None:
    rng = np.random.default_rng(4)
    W, M, order = {}, {}, {}
    for i in range(8):
        n = 3 if i in (5, 6) else 4
        W[f"s{i}"], order[f"s{i}"] = _subject_W(rng, n)
        M[f"s{i}"] = list(MUSCLES)
    cl = cluster_synergies(W, M)
    assert cl.k == 4 and cl.muscles == list(MUSCLES)
    basis = W_BASIS / np.linalg.norm(W_BASIS, axis=0)
    for c in cl.clusters:
        j = int(np.argmax(basis.T @ c.W_mean / np.linalg.norm(c.W_mean)))
        assert basis[:, j] @ c.W_mean / np.linalg.norm(c.W_mean) > 0.98
        for s, k, sim in c.members:  # each member is its subject's copy of that basis synergy
            assert order[s][k - 1] == j and sim > 0.9
        if j == 3:
            assert sorted(c.missing) == ["s5", "s6"] and len(c.members) == 6
        else:
            assert c.missing == [] and c.shared
    assert cl.unassigned == []
    assert np.allclose(np.diag(cl.similarity), 1.0) and np.allclose(cl.similarity, cl.similarity.T)


def test_clustering_uses_only_shared_muscles_by_model_name() -> None:
    rng = np.random.default_rng(5)
    W = {"a": _subject_W(rng, 4)[0], "b": _subject_W(rng, 4)[0]}
    extra = np.vstack([W["b"], np.full((1, 4), 0.5)])  # b also recorded a muscle a lacks
    cl = cluster_synergies({"a": W["a"], "b": extra}, {"a": list(MUSCLES), "b": list(MUSCLES) + ["LD"]})
    assert cl.muscles == list(MUSCLES) and cl.muscles_left_out == {"b": ["LD"]}
    assert matched_similarity(np.eye(3), np.eye(3)[:, ::-1]) == pytest.approx(1.0)
    with pytest.raises(SitstandError, match="share fewer than 2 muscles"):
        cluster_synergies({"a": np.ones((2, 1)), "b": np.ones((2, 1))}, {"a": ["X", "Y"], "b": ["Z", "Y"]})


def test_clustering_of_musclesynergies_published_synergies() -> None:
    """musclesyneRgies' 15 walking trials: their published W (M) clustered by our rule, and our
    own NMF of their V (at their count) clustered the same way; both give the four synergies of
    walking in every trial, and our clusters' mean W match theirs (cosine ≥ 0.95)."""
    from sitstand_cli.synergies.factorise import factorise_repetitions

    npz = np.load(shared_file("external/musclesyneRgies/SYNS.npz"))
    summary = pd.read_csv(shared_file("external/musclesyneRgies/SYNS_summary.csv"))
    muscles = [str(m) for m in npz["muscles"]]
    trials = list(summary["trial"])
    theirs = cluster_synergies({t: npz[f"{t}__M"] for t in trials}, {t: muscles for t in trials},
                               {t: npz[f"{t}__P"] for t in trials})
    assert theirs.k == 5  # the median of their counts (14 × 5, 1 × 4, 1 × 6 → 5)
    full = [c for c in theirs.clusters if len(c.members) >= 14]
    assert len(full) == 4 and all(c.mean_similarity > 0.85 for c in full)
    top = {muscles[int(np.argmax(c.W_mean))] for c in full}
    assert {"SO", "TA"} <= top or {"GL", "TA"} <= top  # propulsion and swing among the walking synergies
    ours_W = {}
    for t, n in zip(trials, summary["syns"]):
        fac = factorise_repetitions([npz[f"{t}__V"]], int(n), restarts=3)
        ours_W[t] = fac.W[int(n) - 1][0]
    ours = cluster_synergies(ours_W, {t: muscles for t in trials})
    for c in full:
        best = max(float(c.W_mean @ o.W_mean / np.linalg.norm(c.W_mean) / np.linalg.norm(o.W_mean))
                   for o in ours.clusters if len(o.members))
        assert best >= 0.95, best


# ---------------------------------------------------------------- tables on hand-built datasets
@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("cohort")
    truth = small_cohort(root / "out")
    from sitstand_cli.group import run_group

    res = run_group([root / "out"], root / "out" / "group")
    return root, truth, res


def test_tables_hold_the_analytic_values(cohort) -> None:
    _, truth, res = cohort
    subj = res.cohort.subjects.set_index("subject")
    for name, t in truth.items():
        row = subj.loc[name]
        assert row["group"] == t["group"] and row["n_repetitions"] == 2
        assert row["momentum_transfer_s"] == pytest.approx(t["momentum_transfer_s"], rel=1e-9)
        assert row["trunk_flexion_peak_deg"] == pytest.approx(t["trunk_deg"], rel=1e-9)
        for j, c in zip(("ankle", "knee", "hip", "lumbar"), TORQUE_PER_KG):
            assert row[f"{j}_torque_peak_nm_per_kg"] == pytest.approx(c, rel=1e-9)
            assert row[f"{j}_torque_peak_nm"] == pytest.approx(c * t["mass"], rel=1e-9)
        assert row["rise_s"] == pytest.approx(t["momentum_transfer_s"] + 1.2, rel=1e-9)
        assert row["syn_emg_r2"] == pytest.approx(0.95) and row["sim_knee_rms_deg"] == 2.0
    assert subj.loc["young2", "n_dropped"] == 1 and "window leaves" in subj.loc["young2", "dropped_reasons"]
    reps = res.cohort.repetitions
    assert len(reps) == 8 * 2 + 2 and reps["dropped"].sum() == 2
    assert set(res.cohort.curves["trunk_flexion_deg"].shape) == {8, 101}


def test_planted_differences_found_and_synergy_not_shared(cohort) -> None:
    root, _, res = cohort
    sc = res.scalars.set_index("outcome")
    for o in ("momentum_transfer_s", "trunk_flexion_peak_deg"):
        assert sc.loc[o, "p_t_holm"] < 0.05, sc.loc[o]
    assert sc.loc["ankle_torque_peak_nm_per_kg", "p_t"] != sc.loc["ankle_torque_peak_nm_per_kg", "p_t"]  # no variance: NaN
    trunk = [r for r in res.spm if r.curve == "trunk_flexion_deg"][0]
    assert len(trunk.clusters) == 1 and trunk.clusters[0]["start_pct"] < 20 and trunk.clusters[0]["end_pct"] > 80
    missing = [c for c in res.clustering.clusters if c.missing]
    assert len(missing) == 1 and missing[0].missing == ["older1"] and not res.clustering.unassigned
    out = root / "out" / "group"
    for name in ("subjects", "repetitions", "statistics", "spm", "curves", "synergy_members", "synergy_W"):
        assert (out / f"{name}.parquet").is_file() and (out / f"{name}.csv").is_file()
        assert len(pd.read_parquet(out / f"{name}.parquet")) == len(pd.read_csv(out / f"{name}.csv"))
    summary = json.loads((out / "group.json").read_text())
    assert {s["outcome"] for s in summary["significant_after_holm"]} >= {"momentum_transfer_s", "trunk_flexion_peak_deg"}


def _golden_view(res) -> dict:
    cols = ["subject", "group", "n_repetitions", "n_dropped", "momentum_transfer_s", "rise_s", "trunk_flexion_peak_deg",
            "trunk_flexion_mean_deg", "knee_angle_mean_deg", "mprime_ES_peak", "syn_emg_n"]
    sc = res.scalars[["outcome", "mean_a", "mean_b", "t", "p_t", "p_t_holm", "p_u", "hedges_g", "rank_biserial"]]
    sc = sc[sc["outcome"].isin(cols)]
    return {"subjects": res.cohort.subjects[cols].to_dict(orient="list"),
            "statistics": sc.set_index("outcome").to_dict(orient="index")}


def test_group_tables_match_golden(cohort) -> None:
    """The small hand-built cohort's tables against tests/golden/group_small.json (regenerate
    deliberately: python tests/golden/group_golden.py)."""
    _, _, res = cohort
    if not GOLDEN.is_file():
        pytest.fail(f"{GOLDEN} is missing: create it with 'python tests/golden/group_golden.py'")
    gold = json.loads(GOLDEN.read_text())
    new = json.loads(json.dumps(_golden_view(res), default=float))
    assert new["subjects"]["subject"] == gold["subjects"]["subject"]
    for k, v in gold["subjects"].items():
        if isinstance(v[0], str):
            assert new["subjects"][k] == v, k
        else:
            assert np.allclose(np.asarray(new["subjects"][k], float), np.asarray(v, float), rtol=1e-9, equal_nan=True), k
    assert set(new["statistics"]) == set(gold["statistics"])
    for o, row in gold["statistics"].items():
        for k, v in row.items():
            assert np.isclose(new["statistics"][o][k], v, rtol=1e-7, equal_nan=True), (o, k)


def test_report_is_self_contained_and_escaped(tmp_path) -> None:
    evil = '<script>alert("x")</script>'
    for i in range(3):
        for g in ("a&b", evil):
            write_dataset(tmp_path / "out", name=f"{'ab' if g == 'a&b' else 'ev'}{i}", group=g, mass=70.0,
                          mt_s=[0.42 + 0.01 * i], trunk_deg=50.0 + i + (5 if g == evil else 0),
                          act={m: 0.3 + 0.01 * i for m in MUSCLES}, seed=i, extra_attrs={"note": evil})
    from sitstand_cli.group import run_group

    run_group([tmp_path / "out"], tmp_path / "g")
    html = (tmp_path / "g" / "report.html").read_text()
    assert "<script>" not in html and "&lt;script&gt;" in html and "a&amp;b" in html
    assert "http://" not in html and "https://" not in html and html.count("data:image/png;base64,") >= 4


def test_errors_are_one_line(tmp_path) -> None:
    from sitstand_cli.group import run_group

    with pytest.raises(SitstandError, match="no sitstand dataset found"):
        run_group([tmp_path], tmp_path / "g")
    write_dataset(tmp_path / "o", name="x1", group="same", mass=70.0, mt_s=[0.4], trunk_deg=50, act={m: 0.3 for m in MUSCLES})
    write_dataset(tmp_path / "o", name="x2", group="same", mass=70.0, mt_s=[0.4], trunk_deg=51, act={m: 0.3 for m in MUSCLES},
                  condition="other")
    with pytest.raises(SitstandError, match="one level only"):
        run_group([tmp_path / "o"], tmp_path / "g")
    with pytest.raises(SitstandError, match="no subject has the attribute 'cohort'"):
        run_group([tmp_path / "o"], tmp_path / "g", by="cohort")
    with pytest.raises(SitstandError, match="--outcomes: 'nope'"):
        run_group([tmp_path / "o"], tmp_path / "g", by="condition", outcomes=["nope"])


def test_paired_conditions(tmp_path) -> None:
    from sitstand_cli.group import run_group

    for i in range(4):
        for cond, add in (("low", 6.0), ("high", 0.0)):
            write_dataset(tmp_path / "o", name=f"p{i}_{cond}", subject_id=f"p{i}", group="all", condition=cond,
                          mass=70.0, mt_s=[0.42 + 0.01 * i], trunk_deg=50.0 + 2 * i + add + 0.3 * (i % 2) * add,
                          act={m: 0.3 + 0.01 * i for m in MUSCLES}, seed=i)
    res = run_group([tmp_path / "o"], tmp_path / "g", paired_by="condition")
    row = res.scalars.set_index("outcome").loc["trunk_flexion_peak_deg"]
    assert row["design"] == "paired" and row["n_a"] == 4
    assert row["difference"] == pytest.approx(-np.mean([6.0, 7.8, 6.0, 7.8]), rel=1e-9)
    assert [r.design for r in res.spm][0] == "paired"


# ---------------------------------------------------------------- subject attributes
def _subject_file(tmp_path: Path, extra: str) -> Path:
    d = tmp_path / "s"
    d.mkdir(exist_ok=True)
    (d / "a.csv").write_text("time,EMG\n0,0\n")
    (d / "subject.toml").write_text(f'format = 1\n[subject]\nid = "s1"\n{extra}\n[[recording]]\nfile = "a.csv"\n'
                                    '[emg]\nTA = "EMG"\n', encoding="utf-8")
    return d


def test_subject_attributes_are_read_and_checked(tmp_path) -> None:
    from sitstand_cli.io.subject import load_subject

    s = load_subject(_subject_file(tmp_path, 'group = "older"\ncondition = "low chair"\nage_y = 71\nbmi = 24.5\nfalls = true'))
    assert s.attributes == {"group": "older", "condition": "low chair", "age_y": 71, "bmi": 24.5, "falls": True}
    for extra, match in (("group = [1, 2]", "expected a scalar"), ('group = ""', "non-empty one-line string"),
                         (f'group = "{"x" * 201}"', "at most 200"), ('"bad name" = 1', "not a name"),
                         ('mvc = 3', "reserved"), ("chair_heigth_m = 0.5", "did you mean chair_height_m"),
                         ("visit = 2024-01-01", "expected a scalar"), ('group = "a\\nb"', "one-line")):
        with pytest.raises(SitstandError, match=match):
            load_subject(_subject_file(tmp_path, extra))


# ---------------------------------------------------------------- CLI and synth --cohort
def test_group_cli_prints_the_summary_and_one_line_errors(cohort, tmp_path) -> None:
    from typer.testing import CliRunner

    from sitstand_cli.cli import app

    root, _, _ = cohort
    runner = CliRunner()
    r = runner.invoke(app, ["group", str(root / "out"), "--out", str(tmp_path / "g"), "--no-report",
                            "--outcomes", "momentum_transfer_s,trunk_flexion_peak_deg"])
    assert r.exit_code == 0, r.output
    assert "group: 8 subject(s) by group (older 4, young 4)" in r.output
    assert "scalars: 2 comparison(s), 2 with Holm-corrected p < 0.05" in r.output
    assert "not in older1" in r.output and not (tmp_path / "g" / "report.html").exists()
    r = runner.invoke(app, ["group", str(root / "out"), "--out", str(tmp_path / "g"), "--by", "nothing"])
    assert r.exit_code == 1 and "no subject has the attribute 'nothing'" in r.output
    assert len([ln for ln in r.output.splitlines() if ln.strip()]) == 1


def test_cohort_options_are_checked_and_the_plant_is_drawn(tmp_path) -> None:
    import json as _json

    from sitstand_cli.synth import make_cohort, make_subject

    for kw, match in (({"effect": "big"}, "expected 'planted' or 'null'"), ({"per_group": 1}, "per_group"),
                      ({"repetitions": 0}, "repetitions")):
        with pytest.raises(SitstandError, match=match):
            make_cohort(tmp_path / "c", **kw)
    assert not (tmp_path / "c").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(SitstandError, match="not empty"):
        make_cohort(tmp_path / "full")
    with pytest.raises(SitstandError, match="momentum_transfer_s"):
        make_subject(tmp_path / "s0", momentum_transfer_s=(0.9, 0.0))
    with pytest.raises(SitstandError, match="trunk_lean_deg"):
        make_subject(tmp_path / "s0", trunk_lean_deg=40)
    make_subject(tmp_path / "s1", recordings=1, repetitions=1, check_muscles=False, momentum_transfer_s=(0.5, 0.0),
                 attributes={"group": "test", "age_y": 30})
    truth = _json.loads((tmp_path / "s1" / "truth.json").read_text())
    ph = truth["recordings"][0]["phase_window_s"][0]
    assert ph[2] - ph[1] == pytest.approx(0.5, abs=1e-5) and ph[3] - ph[2] >= 0.4 - 1e-6
    from sitstand_cli.io.subject import load_subject

    assert load_subject(tmp_path / "s1").attributes == {"group": "test", "age_y": 30}


def test_group_imports_only_its_map() -> None:
    """docs/CONVENTIONS.md's row for group/: errors, params, subject_view, io.store, report._common and
    the version only (besides itself)."""
    import ast

    import sitstand_cli.group as grp

    for path in Path(grp.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 2:
                names = node.module or ",".join(a.name for a in node.names)  # `from .. import __version__`
                assert names in ("errors", "params", "subject_view", "io.store", "report._common", "__version__"), (path.name, names)
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                assert not any(n.split(".")[0] in ("typer", "rich") for n in names), path.name
                assert not any(n.startswith("sitstand_cli") for n in names), (path.name, names)


def test_a_subject_without_invdyn_keeps_its_angles_and_is_left_out_of_the_torques(tmp_path) -> None:
    import shutil as _shutil

    from sitstand_cli.group import run_group

    truth = small_cohort(tmp_path / "out", per_group=4)
    _shutil.rmtree(tmp_path / "out" / "young3" / "invdyn")
    res = run_group([tmp_path / "out"], tmp_path / "g", report=False)
    subj = res.cohort.subjects.set_index("subject")
    assert math.isnan(subj.loc["young3", "knee_torque_peak_nm_per_kg"])
    assert subj.loc["young3", "trunk_flexion_peak_deg"] == pytest.approx(truth["young3"]["trunk_deg"], rel=1e-9)
    assert "no invdyn outputs" in "; ".join(res.cohort.notes["young3"])
    row = res.scalars.set_index("outcome").loc["knee_torque_mean_nm_per_kg"]
    assert (row["n_a"], row["n_b"]) == (4, 3)  # older, young
    spm = {r.curve: r for r in res.spm}
    assert (spm["torque_knee_nm_per_kg"].n_a, spm["torque_knee_nm_per_kg"].n_b) == (4, 3)
    assert (spm["trunk_flexion_deg"].n_a, spm["trunk_flexion_deg"].n_b) == (4, 4)
    assert np.isnan(res.cohort.curves["torque_knee_nm_per_kg"][list(subj.index).index("young3")]).all()


def test_group_output_records_its_provenance_and_owns_only_what_it_wrote(tmp_path) -> None:
    """docs/reliability.md's rules for the group folder: group.json names the datasets' manifests
    with their sha256, the parameters, the version and every file written with its sha256; a file
    sitstand did not write (or one changed since) is refused in one line and left as it was; a
    file of the earlier analysis that is not written again is deleted; a linked folder is refused."""
    import hashlib

    from sitstand_cli.group import run_group

    small_cohort(tmp_path / "out", per_group=3)
    group = tmp_path / "out" / "group"
    run_group([tmp_path / "out"], group, report=False)
    summary = json.loads((group / "group.json").read_text())
    prov = summary["provenance"]
    assert prov["parameters"]["by"] == "group" and prov["sitstand_version"]
    assert len(prov["inputs"]) == 6
    first = Path(prov["inputs"][0]["dataset"])
    assert prov["inputs"][0]["manifest_sha256"] == hashlib.sha256((first / "manifest.json").read_bytes()).hexdigest()
    for f in prov["outputs"]:
        assert hashlib.sha256((group / f["path"]).read_bytes()).hexdigest() == f["sha256"]

    run_group([tmp_path / "out"], group, report=False)  # its own files: replaced
    assert (group / "synergy_W.csv").is_file()
    from sitstand_cli.errors import SitstandWarning

    with pytest.warns(SitstandWarning, match="0 subject"):  # no synergies/invdyn here: no cluster tables
        run_group([tmp_path / "out"], group, report=False, synergy_source="invdyn")
    assert not (group / "synergy_W.csv").exists()  # the earlier analysis' file, not written again: deleted
    run_group([tmp_path / "out"], group, report=False)

    (group / "statistics.csv").write_text("my own notes\n")
    with pytest.raises(SitstandError, match=r"statistics\.csv: exists and was changed since sitstand wrote it"):
        run_group([tmp_path / "out"], group, report=False)
    assert (group / "statistics.csv").read_text() == "my own notes\n"

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.html").write_text("<p>my report</p>")
    with pytest.raises(SitstandError, match=r"report\.html: exists and was not written by sitstand group"):
        run_group([tmp_path / "out"], mine)
    assert (mine / "report.html").read_text() == "<p>my report</p>" and sorted(p.name for p in mine.iterdir()) == ["report.html"]

    (mine / "report.html").unlink()
    (mine / "group.json").write_text('{"mine": 1}')
    with pytest.raises(SitstandError, match=r"group\.json: exists and is not the list of a sitstand group analysis"):
        run_group([tmp_path / "out"], mine)
    assert (mine / "group.json").read_text() == '{"mine": 1}'

    victim = tmp_path / "victim"
    victim.mkdir()
    (tmp_path / "link").symlink_to(victim)
    with pytest.raises(SitstandError, match="symbolic link"):
        run_group([tmp_path / "out"], tmp_path / "link")
    assert list(victim.iterdir()) == []


def test_group_parameters_are_declared_once_reachable_by_option_and_config(tmp_path, monkeypatch) -> None:
    """Issue 23's rule for the cohort analysis too: each GroupParams field is set by its option
    and by the [group] table of --config (the file of 'sitstand run --config'), its help states
    the declared default, a bad value is one line naming it, and 'run --config' checks [group]
    before any subject starts."""
    from dataclasses import fields

    from typer.testing import CliRunner

    import sitstand_cli.group as grp
    from sitstand_cli.cli import app
    from sitstand_cli.group import GroupParams
    from sitstand_cli.params import option_help

    seen: list[dict] = []
    monkeypatch.setattr(grp, "run_group", lambda inputs, out, **kw: seen.append(kw) or (_ for _ in ()).throw(SitstandError("recorded")))
    runner = CliRunner()
    other = {"by": "condition", "paired_by": "visit", "synergy_source": "invdyn", "clusters": 3,
             "outcomes": ("rise_s", "momentum_transfer_s"), "alpha": 0.01, "report": False}
    assert set(other) == {f.name for f in fields(GroupParams)}
    cfg = tmp_path / "c.toml"
    cfg.write_text("[group]\n" + "".join(
        f"{k} = {str(v).lower() if isinstance(v, bool) else repr(list(v)).replace(chr(39), chr(34)) if isinstance(v, tuple) else repr(v).replace(chr(39), chr(34))}\n"
        for k, v in other.items()), encoding="utf-8")
    runner.invoke(app, ["group", str(tmp_path), "--config", str(cfg)])
    assert seen[-1] == other
    runner.invoke(app, ["group", str(tmp_path), "--by", "condition", "--paired-by", "visit", "--synergy-source", "invdyn",
                        "--clusters", "3", "--outcomes", "rise_s,momentum_transfer_s", "--alpha", "0.01", "--no-report"])
    assert seen[-1] == other
    runner.invoke(app, ["group", str(tmp_path), "--outcomes", "rise_s", "--outcomes", "momentum_transfer_s"])
    assert seen[-1]["outcomes"] == ("rise_s", "momentum_transfer_s") and seen[-1]["by"] == "group"

    import re

    from rich.markup import escape
    from typer.main import get_command

    from sitstand_cli.params import declarations, default_text

    fresh = get_command(app)  # before any help was shown: cli.py writes no parameter help by hand
    options = {o: p for p in fresh.commands["group"].params for o in p.opts}
    decls = {d.cli.split("/")[0]: name for name, (d, _, _) in declarations(GroupParams).items()}
    assert set(decls) <= set(options) and not any(options[o].help for o in decls)
    from click.testing import CliRunner as ClickRunner

    flat = re.sub(r"[\s│]+", " ", ClickRunner().invoke(fresh, ["group", "--help"], env={"COLUMNS": "250"}).output)
    for option, name in decls.items():
        assert options[option].help == escape(option_help(GroupParams, name))
        assert f"(default: {default_text(GroupParams, name)})" in flat, option
    assert "(default: 0.05)" in flat and "(default: 'group')" in flat

    bad = tmp_path / "bad.toml"
    bad.write_text("[group]\nalpha = 2\n", encoding="utf-8")
    res = runner.invoke(app, ["group", str(tmp_path), "--config", str(bad)])
    assert res.exit_code != 0 and "alpha = 2" in res.output and "0.5" in res.output and len(res.output.strip().splitlines()) == 1
    res = runner.invoke(app, ["group", str(tmp_path), "--synergy-source", "both"])
    assert res.exit_code != 0 and "synergy_source" in res.output and "invdyn_strength" in res.output
    bad.write_text("[group]\nbye = 2\n", encoding="utf-8")
    (tmp_path / "s1").mkdir()
    (tmp_path / "s1" / "subject.toml").write_text('[subject]\nid = "s1"\n', encoding="utf-8")
    res = runner.invoke(app, ["run", str(tmp_path / "s1"), "--out", str(tmp_path / "o"), "--config", str(bad), "--group"])
    assert res.exit_code != 0 and "unknown group parameter 'bye'" in res.output and not (tmp_path / "o").exists()
