"""`synth --cohort` → `run --group` → the group tables and report, on real chain outputs (a
2 × 2 planted cohort, one recording of 2 repetitions each: the smallest the chain's synergy
count accepts), and the group report in a headless browser."""

from __future__ import annotations

import json
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import chromium
from typer.testing import CliRunner

from sitstand_cli.cli import app


@pytest.fixture(scope="module")
def chain_cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("chain_cohort")
    runner = CliRunner()
    r = runner.invoke(app, ["synth", "--cohort", "planted", "--per-group", "2", "--repetitions", "2",
                            "--seed", "7", "--out", str(root / "coh")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["run", str(root / "coh"), "--out", str(root / "out"), "--no-report", "--workers", "2",
                            "--group"])
    assert r.exit_code == 0, r.output
    return root, r.output


def _truth(coh: Path, name: str) -> dict:
    npz = np.load(coh / name / "truth.npz")
    ph = npz["sts01_phase_window_s"]
    q4 = np.degrees(npz["sts01_theta"].sum(axis=2))  # q4 = θ1 + θ2 + θ3 + θ4 (SPEC §3)
    grid = npz["window_grid_s"]
    peaks = [np.max(90.0 - q4[r][(grid >= ph[r, 0]) & (grid <= ph[r, 3])]) for r in range(len(ph))]
    return {"momentum_transfer_s": float(np.mean(ph[:, 2] - ph[:, 1])), "trunk_flexion_peak_deg": float(np.mean(peaks))}


def test_run_group_tables_follow_the_truth(chain_cohort) -> None:
    root, output = chain_cohort
    assert "group: 4 subject(s) by group (control 2, test 2)" in output
    subj = pd.read_csv(root / "out" / "group" / "subjects.csv").set_index("subject")
    assert sorted(subj.index) == ["control01", "control02", "test01", "test02"]
    assert (subj["condition"] == "standard_chair").all() and subj["age_y"].between(20, 35).all()
    plan = json.loads((root / "coh" / "cohort.json").read_text())
    for s in plan["subjects"]:
        t = _truth(root / "coh", s["name"])
        row = subj.loc[s["name"]]
        assert row["group"] == s["group"] and row["n_repetitions"] == 2
        assert abs(row["momentum_transfer_s"] - t["momentum_transfer_s"]) < 0.02, (s["name"], row["momentum_transfer_s"], t)
        assert abs(row["trunk_flexion_peak_deg"] - t["trunk_flexion_peak_deg"]) < 2.0, (s["name"], t)
        assert row["syn_emg_n"] == s["n_synergies"]
    reps = pd.read_parquet(root / "out" / "group" / "repetitions.parquet")
    assert len(reps) == 8 and set(reps["group"]) == {"control", "test"}
    summary = json.loads((root / "out" / "group" / "group.json").read_text())
    clusters = summary["synergy_clusters"]["clusters"]
    assert summary["synergy_clusters"]["k"] == 4
    assert [c["missing"] for c in clusters if c["missing"]] == [["test01"]]  # the planted missing synergy


class _Tags(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


@pytest.mark.skipif(chromium() is None, reason="no chromium / chromium-browser on PATH")
def test_group_report_in_headless_browser(chain_cohort, tmp_path) -> None:
    root, _ = chain_cohort
    page = root / "out" / "group" / "report.html"
    text = page.read_text(encoding="utf-8")
    n_img = text.count("<img ")
    assert n_img >= 4 and "<script" not in text  # curves, m′, synergy W/C, similarity (no SPM with 2 a side)
    base = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-extensions", "--hide-scrollbars", f"--user-data-dir={tmp_path / 'profile'}"]
    dom = subprocess.run([*base, "--enable-logging=stderr", "--v=0", "--dump-dom", page.as_uri()],
                         capture_output=True, text=True, timeout=90)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert [ln for ln in dom.stderr.splitlines() if "CONSOLE" in ln] == []
    parser = _Tags()
    parser.feed(dom.stdout)
    assert sum(t == "img" for t, _ in parser.tags) == n_img
    assert sum(t == "h2" for t, _ in parser.tags) >= 4
    probe = tmp_path / "probe.html"  # every image decoded: its natural size written into the DOM after loading
    probe.write_text(text.replace("</body>", "<script>window.addEventListener('load', () => { for (const i of "
                                  "document.images) i.setAttribute('data-natural', i.naturalWidth + 'x' + "
                                  "i.naturalHeight); });</script></body>"), encoding="utf-8")
    dom2 = subprocess.run([*base, "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                          capture_output=True, text=True, timeout=90)
    parser = _Tags()
    parser.feed(dom2.stdout)
    natural = [a.get("data-natural") for t, a in parser.tags if t == "img"]
    assert len(natural) == n_img and all(n and n != "0x0" for n in natural), natural
