"""The report (sitstand_cli/report.py) on a small synthetic dataset laid out as in
docs/dataset_layout.md: 5 repetitions, 4 synergies, a 2 s simulation."""

from __future__ import annotations

import base64
import json
import struct
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from conftest import chromium

from sitstand_cli import __version__
from sitstand_cli.constants import JOINTS, MUSCLES
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.model.segments import table1
from sitstand_cli.model.skeleton import joint_positions
from sitstand_cli.signals.phases import PAPER_PHASES
from sitstand_cli.report import SECTIONS, build_report
from sitstand_cli.io.store import hash_outputs, provenance, write_json, write_table

XSS = "<script>alert(1)</script>"
N_SYN = 4
STAMP = "2024-01-01T00:00:00+00:00"


# --------------------------------------------------------------------------------------------
# the fake dataset


def _minjerk(t, t0, t1):
    s = np.clip((t - t0) / (t1 - t0), 0, 1)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _phases(ds: Path, meta: dict, rec2: str) -> list[str]:
    rng = np.random.default_rng(1)
    recs = ["sts_1"] * 3 + [rec2] * 3
    reps = [1, 2, 3, 1, 2, 3]
    dropped = np.array([False, False, False, False, True, False])
    p1 = 0.29 + 0.07 * rng.standard_normal(6)
    p3 = 1.42 + 0.10 * rng.standard_normal(6)
    p4 = 1.70 + 0.25 * rng.standard_normal(6)
    rep_id = np.full(6, -1)
    rep_id[~dropped] = np.arange(5)
    cols = {
        "recording": np.array(recs, dtype=object), "repetition": np.array(reps),
        "seat_off_s": np.array([3.1, 8.2, 13.0, 2.9, 7.5, 12.4]), "window_start_s": np.array([2.1, 7.2, 12.0, 1.9, 6.5, 11.4]),
        "phase1_s": p1, "phase2_s": np.full(6, 1.0), "phase3_s": p3, "phase4_s": p4,
        "dropped": dropped, "reason": np.array(["", "", "", "", f"marker gap {XSS}", ""], dtype=object),
        "tare_level": np.full(6, 12.0), "rep_id": rep_id,
    }
    write_table(ds / "phases/repetitions.parquet", cols, meta)
    return ["phases/repetitions.parquet"]


def _synergies(ds: Path, meta: dict, source: str) -> list[str]:
    base = ds / "synergies" / source
    rng = np.random.default_rng(2 if source == "emg" else 3)
    ns = np.arange(1, 9)
    true = 1 - 0.5 * 0.4 ** (ns - 1)  # 0.5, 0.8, 0.92, 0.968, 0.987 …
    rep = np.repeat(np.arange(5), ns.size)
    n = np.tile(ns, 5)
    r2 = np.tile(true, 5) + 0.01 * rng.standard_normal(rep.size)
    write_table(base / "fits.parquet", {
        "repetition": rep, "n": n, "vaf": r2 + 0.01, "r2": r2, "r2_grand": r2 - 0.01, "sse": 1 - r2,
        "n_iter": np.full(rep.size, 120), "converged": np.ones(rep.size, bool), "start": np.zeros(rep.size, int),
        "repetition_label": np.array([f"rep{i}" for i in rep], dtype=object)}, meta)
    summary = [{"n": int(k), "mean": float(r2[n == k].mean()), "sd": float(r2[n == k].std(ddof=1)), "count": 5}
               for k in ns]
    pvals = [1e-6, 2e-4, 0.03, 0.4, 0.7, 0.9, 0.95]
    tukey = [{"n": int(k), "n_next": int(k + 1), "mean_difference": float(true[k] - true[k - 1]), "p": p,
              "ci_low": 0.0, "ci_high": 0.1} for k, p in zip(ns[:-1], pvals)]
    sel = {"n": N_SYN, "rule": "anova", "measure": "r2", "threshold": 0.95,
           "reason": "ANOVA over N significant (F = 812, p = 1e-30); N = 4 is the smallest …",
           "anova": {"F": 812.25, "p": 1.5e-30}, "summary": summary, "tukey": tukey, "linear_fit_mse": []}
    write_json(base / "selection.json", meta | {"selection": sel})
    W = rng.uniform(0, 0.15, (13, N_SYN))
    for j, m in enumerate(["RA", "TA", "VAS", "SOL"]):  # the paper's dominant muscles
        W[MUSCLES.index(m), j] = 1.0
    wcols = {"muscle": np.array(MUSCLES, dtype=object)}
    for j in range(N_SYN):
        wcols[f"W{j + 1}_mean"] = W[:, j]
        wcols[f"W{j + 1}_sd"] = 0.1 * W[:, j]
    write_table(base / "W.parquet", wcols, meta)
    t = np.linspace(0, 2, 200)
    centres = [0.3, 0.95, 1.35, 1.7]
    ccols = {"time": t}
    traps = {k: [] for k in ("onset", "plateau_start", "plateau_end", "offset", "height", "rms", "r2")}
    for j, c in enumerate(centres):
        ccols[f"C{j + 1}_mean"] = np.exp(-0.5 * ((t - c) / 0.15) ** 2)
        ccols[f"C{j + 1}_sd"] = 0.1 + 0.05 * ccols[f"C{j + 1}_mean"]
        for k, v in zip(traps, (c - 0.3, c - 0.1, c + 0.1, c + 0.3, 0.9, 0.05, 0.93)):
            traps[k].append(v)
    write_table(base / "C.parquet", ccols, meta)
    write_table(base / "trapezoids.parquet", {"synergy": np.arange(1, N_SYN + 1)}
                | {k: np.array(v) for k, v in traps.items()}, meta)
    write_table(base / "similarity.parquet", {"repetition": np.arange(5)}
                | {f"synergy_{j + 1}": np.full(5, 0.9) for j in range(N_SYN)}, meta)
    return [f"synergies/{source}/{f}" for f in ("fits.parquet", "selection.json", "W.parquet", "C.parquet",
                                                 "trapezoids.parquet", "similarity.parquet")]


def _target(t):
    seated = np.deg2rad([95.0, 90.0, -95.0, -5.0])
    standing = np.array([np.pi / 2, 0, 0, 0])
    s = _minjerk(t, 0.5, 1.7)[:, None]
    lean = np.deg2rad(30) * np.sin(np.pi * np.clip((t - 0.2) / 1.3, 0, 1))[:, None] * np.array([0, 0, -1, 0.3])
    return seated + s * (standing - seated) + lean


def _invdyn(ds: Path, meta: dict) -> list[str]:
    t = np.linspace(0, 2, 401)
    cols: dict[str, list] = {}
    for rid in [-1, 0, 1, 2, 3, 4]:
        th = _target(t)
        parts = {"rep_id": np.full(t.size, rid), "time": t}
        for k in range(1, 5):
            jnt = 60 * np.sin(np.pi * t / 2) * (k % 3 + 1) * (1 + 0.02 * rid)
            vis = -10 * np.gradient(th[:, k - 1], t)
            parts[f"theta_{k}"] = th[:, k - 1]
            parts[f"T_JNT_{k}"] = jnt
            parts[f"T_VIS_{k}"] = vis
            parts[f"T_MUS_{k}"] = jnt - vis
            parts[f"reserve_{k}"] = np.where((k == 3) & (t > 0.9) & (t < 1.0), 5.0, 0.0)
        parts |= {"seat_Fx": np.zeros_like(t), "seat_Fz": 400 * (1 - _minjerk(t, 0.8, 1.05)),
                  "foot_Fx": np.zeros_like(t), "foot_Fz": 760 - 400 * (1 - _minjerk(t, 0.8, 1.05)),
                  "ankle_pred_Fx": np.full(t.size, 3.0), "ankle_pred_Fz": 765 - 400 * (1 - _minjerk(t, 0.8, 1.05))}
        for c, v in parts.items():
            cols.setdefault(c, []).append(v)
    write_table(ds / "invdyn/torques.parquet", {c: np.concatenate(v) for c, v in cols.items()}, meta)
    weight = 77 * 9.80665
    summary = meta | {
        "samples": 401, "peak_torque_nm": dict(zip(JOINTS, [60.0, 120.0, 180.0, 60.0])),
        "reserve": {"samples_with_reserve": 20, "share_of_samples": 20 / 401,
                    "peak_nm": dict(zip(JOINTS, [0.0, 0.0, 5.0, 0.0])),
                    "rms_nm": dict(zip(JOINTS, [0.0, 0.0, 1.1, 0.0])),
                    "peak_time_s": dict(zip(JOINTS, [0.0, 0.0, 0.905, 0.0]))},
        "tracking_rmse": dict(zip(MUSCLES, [0.01] * 13)),
        "foot_force_check": {"rms_n": {"Fx": 3.0, "Fz": 5.0}, "peak_n": {"Fx": 3.0, "Fz": 5.0},
                             "rms_share_of_body_weight": {"Fx": 3 / weight, "Fz": 5 / weight},
                             "peak_share_of_body_weight": {"Fx": 3 / weight, "Fz": 5 / weight}},
        "segments": table1().as_dict(),
    }
    write_json(ds / "invdyn/summary.json", summary)
    return ["invdyn/torques.parquet", "invdyn/summary.json"]


def _simulate(ds: Path, meta: dict) -> list[str]:
    t = np.linspace(0, 2, 401)
    target = _target(t)
    theta = target + np.deg2rad(1.0) * np.sin(3 * t)[:, None] * np.array([1, -1, 1, -1])
    pos = joint_positions(theta, table1())
    seat = 400 * (1 - _minjerk(t, 0.8, 1.05))
    cols = {"time": t}
    for k in range(1, 5):
        cols[f"theta_{k}"] = theta[:, k - 1]
        cols[f"theta_target_{k}"] = target[:, k - 1]
        cols[f"dtheta_{k}"] = np.gradient(theta[:, k - 1], t)
    cols |= {"chair_Fx": -5 * np.sin(4 * t) * (seat > 1), "chair_Fz": 1.05 * seat, "seat_Fx": np.zeros_like(t),
             "seat_Fz": seat, "hip_x": pos[:, 2, 0], "hip_z": pos[:, 2, 1],
             "shoulder_x": pos[:, 4, 0], "shoulder_z": pos[:, 4, 1]}
    for k in range(1, 5):
        cols[f"T_MUS_{k}"] = 50 * np.sin(np.pi * t / 2) * k
        cols[f"T_POS_{k}"] = 5 * np.cos(3 * t)
        cols[f"T_VIS_{k}"] = -10 * cols[f"dtheta_{k}"]
        cols[f"T_CHAIR_{k}"] = 0.3 * seat * (k != 4)
    cols["valid"] = np.ones(t.size, bool)
    write_table(ds / "simulate/trajectory.parquet", cols, meta)
    shares = {j: {"muscle": 0.8 - 0.1 * i, "posture": 0.1 + 0.1 * i, "viscosity": 0.1} for i, j in enumerate(JOINTS)}
    write_json(ds / "simulate/summary.json", meta | {
        "errors": {"theta_rms_deg": dict(zip(JOINTS, [0.7] * 4)), "theta_peak_deg": dict(zip(JOINTS, [1.0] * 4)),
                   "chair_force_rms_n": {"Fx": 3.0, "Fz": 12.0}, "chair_force_peak_n": {"Fx": 5.0, "Fz": 20.0}},
        "stood_up": {"verdict": True, "reasons": ["standing"]},
        "torque_shares": shares,
        "diverged": {"flag": False, "time_s": None, "joint": None},
        "config": {"preset": "stable", "dt_s": 0.001, "segments": "table1"},
    })
    return ["simulate/trajectory.parquet", "simulate/summary.json"]


STEP_NAMES = ("segment-phases", "invdyn", "extract-synergies:emg", "extract-synergies:invdyn", "simulate")
SOURCES = ("emg", "invdyn")


def make_dataset(root: Path, steps=STEP_NAMES, evil: bool = False) -> Path:
    """The dataset; ``evil`` puts markup into a recording name, the subject id, a parameter value,
    an input path and warnings."""
    rec2 = XSS if evil else "sts_2"
    ds = root / "ds"
    ds.mkdir(parents=True)
    writers = {"segment-phases": lambda m: _phases(ds, m, rec2), "invdyn": lambda m: _invdyn(ds, m),
               "extract-synergies:emg": lambda m: _synergies(ds, m, "emg"),
               "extract-synergies:invdyn": lambda m: _synergies(ds, m, "invdyn"),
               "simulate": lambda m: _simulate(ds, m)}
    warn = {"segment-phases": [f"{rec2}: repetition 2 dropped (marker gap {XSS})"],
            "extract-synergies:emg": [], "extract-synergies:invdyn": [],
            "invdyn": ["invdyn: reserve torques needed in 20 of 401 samples; largest 5.0 N·m at the hip (t = 0.905 s)"],
            "simulate": []}
    entries = [{"step": "ingest", "time": "2024-01-01T00:00:00+00:00", "sitstand_version": __version__,
                "parameters": {"importer": XSS if evil else "c3d", "format": 1},
                "inputs": {"sts_1.c3d": "a" * 64, f"{rec2}.c3d": "b" * 64}, "outputs": {},
                "warnings": ["subject.toml: [emg] maps 13 of 13 muscles"], "summary": {"recordings": 2}}]
    for step in steps:
        meta = provenance(step, {"alpha": 0.05} if step.startswith("extract-synergies") else {"preset": "default"},
                          warnings=warn[step])
        outputs = writers[step](meta)
        entries.append({"step": step, "time": "2024-01-01T00:00:00+00:00", "sitstand_version": __version__,
                        "parameters": dict(meta["parameters"]), "inputs": {"filtered/sts_1/force.parquet": "c" * 64},
                        "outputs": hash_outputs(ds, outputs), "warnings": warn[step], "summary": {}})
    manifest = {"format": 1, "sitstand_version": __version__,
                "subject": {"id": f"S01{XSS}" if evil else "S01", "body_mass_kg": 77.0, "height_m": 1.76, "sex": "male",
                            "chair_height_m": 0.555, "source_folder": "/data/S01"},
                "recordings": {"sts_1": {"role": "sts", "source": "sts_1.c3d", "streams": ["emg", "force", "markers"]},
                               rec2: {"role": "sts", "source": f"{rec2}.c3d", "streams": ["emg", "force", "markers"]}},
                "steps": entries}
    write_json(ds / "manifest.json", manifest)
    return ds


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    ds = make_dataset(root)
    res = build_report(ds, root / "out" / "report.html", timestamp=STAMP)
    return ds, res


# --------------------------------------------------------------------------------------------
# the full report


class _FakePool:
    """A stand-in for the report's render pool (a context manager whose ``submit`` the test defines)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class _Tags(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_html_self_contained_with_every_section(full_report):
    ds, res = full_report
    assert res.warnings == ()
    # every section but the reference angles (synth's subject has no IK file: tests/test_opencap.py)
    assert all(v for k, v in res.sections.items() if k != "reference-angles"), res.sections
    assert not res.sections["reference-angles"]
    text = res.html.read_text(encoding="utf-8")
    for _, title in SECTIONS:
        assert title in text
    parser = _Tags()
    parser.feed(text)
    tags = parser.tags
    assert not [t for t, _ in tags if t in ("script", "link", "iframe", "object", "embed")]
    for tag, attrs in tags:
        for key in ("src", "href"):
            v = attrs.get(key)
            if v is not None:
                assert v.startswith("data:image/png;base64,") or v.startswith("#"), (tag, v[:60])
    assert "http://" not in text.replace("http://www.w3.org", "") and "https://" not in text
    imgs = [a for t, a in tags if t == "img"]
    assert len(imgs) == 2 * (1 + N_SYN) + 2 + 1 + 1 + 1  # 2 × (fit, synergies), angles+force, stick, invdyn, torques
    for a in imgs:
        w, h = _png_size(base64.b64decode(a["src"].split(",", 1)[1]))
        assert w > 300 and h > 150 and a["alt"]
        assert int(a["width"]) == w and int(a["height"]) == h


def test_html_content(full_report):
    ds, res = full_report
    text = res.html.read_text(encoding="utf-8")
    assert text.count("Chosen number of synergies: <strong>N = 4</strong>") == 2  # emg, invdyn
    assert "F = 812.2" in text and "p = 1.5e-30" in text
    # phase table: this dataset and the paper's values
    for col, (pm, psd) in PAPER_PHASES.items():
        assert (f"{pm:.2f} ± {psd:.2f}" if psd is not None else f"<td>{pm:.2f}</td>") in text
    assert "Repetitions kept: <strong>5</strong>, dropped: 1 (paper: 28)" in text
    # warnings of every step, listed by step, and the provenance hashes
    assert "subject.toml: [emg] maps 13 of 13 muscles" in text
    assert "reserve torques needed in 20 of 401 samples" in text
    manifest = json.loads((ds / "manifest.json").read_text())
    for entry in manifest["steps"]:
        for digest in [*entry["inputs"].values(), *entry["outputs"].values()]:
            assert digest in text
    assert text.count(">ok<") == sum(len(e["outputs"]) for e in manifest["steps"])
    assert "Stood up: <strong>yes" in text
    # invdyn check in N and % body weight, reserves per joint
    assert "<td>Fz</td><td>5.0</td><td>5.0</td><td>0.7</td><td>0.7</td>" in text
    t = np.linspace(0, 2, 401)
    n_res = int(((t > 0.9) & (t < 1.0)).sum())  # samples with reserve in the average (rep_id −1)
    assert f"<td>hip</td><td>{n_res}</td><td>5.00</td><td>1.10</td><td>0.905</td>" in text
    # torque shares from simulate/summary.json, %
    assert "<td>ankle</td><td>80.0</td><td>10.0</td><td>10.0</td>" in text
    assert STAMP in text and __version__ in text


def test_figures_written(full_report):
    ds, res = full_report
    names = [*(f"fit_vs_n_{s}" for s in SOURCES), *(f"synergy_{s}_{j}" for s in SOURCES for j in range(1, N_SYN + 1)),
             "sim_angles", "sim_seat_force", "stick_figure", "invdyn_torques", "sim_torques"]
    fig_dir = res.html.parent / "figures"
    assert sorted(res.figures) == sorted(fig_dir / f"{n}.{e}" for n in names for e in ("png", "svg"))
    for p in res.figures:
        assert p.stat().st_size > 1000
    svg = (fig_dir / "fit_vs_n_emg.svg").read_text()
    assert "<svg" in svg and "<dc:date>" not in svg
    assert not list(fig_dir.glob(".*.tmp"))


def test_summary_json(full_report):
    ds, res = full_report
    s = json.loads(res.summary.read_text())
    assert res.summary == res.html.parent / "summary.json"
    assert s["n_synergies"] == {"emg": 4, "invdyn": 4}
    for src in SOURCES:
        assert s["synergy_count"][src]["anova"] == {"F": 812.25, "p": 1.5e-30}
        steps = [(d["n"], d["n_next"]) for d in s["synergy_count"][src]["significant_steps"]]
        assert steps == [(1, 2), (2, 3), (3, 4)]
        assert [syn["dominant_muscles"][0] for syn in s["synergies"][src]] == ["RA", "TA", "VAS", "SOL"]
    assert s["repetitions"]["n"] == 5 and s["repetitions"]["n_dropped"] == 1 and s["repetitions"]["paper_n"] == 28
    assert s["phase_timing"]["phase2_s"]["mean"] == pytest.approx(1.0)
    assert s["phase_timing"]["phase1_s"]["paper_mean"] == 0.29 and s["phase_timing"]["phase2_s"]["paper_sd"] is None
    assert s["invdyn"]["foot_force_check"]["rms_n"]["Fz"] == 5.0
    t = np.linspace(0, 2, 401)
    assert s["invdyn"]["reserve"]["per_joint"]["hip"]["samples"] == int(((t > 0.9) & (t < 1.0)).sum())
    sim = s["simulation"]
    assert sim["stood_up"]["verdict"] is True and sim["diverged"]["flag"] is False
    assert sim["torque_shares"]["ankle"] == {"muscle": 0.8, "posture": 0.1, "viscosity": 0.1}
    # the errors recomputed from the trajectory: θ_sim − θ_target = 1° sin(3t)
    t = np.linspace(0, 2, 401)
    rms = float(np.sqrt(np.mean(np.sin(3 * t) ** 2)))
    for j in JOINTS:
        assert sim["errors_from_trajectory"]["theta_rms_deg"][j] == pytest.approx(rms, rel=1e-9)
    assert s["stick_figure"]["mode"] == "segments" and len(s["stick_figure"]["instants_s"]) == 10
    assert [st["step"] for st in s["provenance"]["steps"]] == ["ingest", *STEP_NAMES]
    assert all(v == "ok" for st in s["provenance"]["steps"] for v in st["output_status"].values())
    assert s["warnings"]["by_step"]["invdyn"][0].startswith("invdyn: reserve torques")
    assert s["report"]["sections"] == {k: True for k, _ in SECTIONS} | {"reference-angles": False}
    assert s["report"]["generated"] == STAMP


def test_escaping(tmp_path):
    ds = make_dataset(tmp_path, steps=("segment-phases",), evil=True)
    res = build_report(ds, tmp_path / "r" / "report.html", timestamp=STAMP)
    text = res.html.read_text(encoding="utf-8")
    assert "<script" not in text.lower()
    escaped = "&lt;script&gt;alert(1)&lt;/script&gt;"
    # title, heading, subject table; recording in the dropped and kept tables and the recordings
    # table; the dropped reason; the warning (twice in it); the ingest parameter and input path
    assert text.count(escaped) >= 11
    assert f"<td>{escaped}</td><td>2</td><td>marker gap {escaped}</td>" in text
    s = json.loads(res.summary.read_text())
    assert s["warnings"]["by_step"]["segment-phases"] == [f"{XSS}: repetition 2 dropped (marker gap {XSS})"]


def test_deterministic(tmp_path, full_report):
    _, res1 = full_report
    ds = make_dataset(tmp_path)
    res2 = build_report(ds, tmp_path / "again" / "report.html", timestamp=STAMP)
    for p1 in res1.figures:
        p2 = res2.html.parent / "figures" / p1.name
        assert p1.read_bytes() == p2.read_bytes(), p1.name


def test_only_phases(tmp_path):
    ds = make_dataset(tmp_path, steps=("segment-phases",))
    res = build_report(ds, tmp_path / "r" / "report.html", timestamp=STAMP)
    text = res.html.read_text(encoding="utf-8")
    assert res.warnings == ()
    assert res.sections["phases"] and res.sections["provenance"]
    assert not any(v for k, v in res.sections.items() if k not in ("phases", "provenance"))
    for step in ("extract-synergies", "invdyn", "simulate"):
        assert f"Not available: run <code>sitstand {step}</code>" in text
    assert "synergies/&lt;source&gt;/selection.json" in text
    for _, title in SECTIONS:
        assert title in text
    assert res.figures == ()
    s = json.loads(res.summary.read_text())
    assert s["n_synergies"] == {} and s["simulation"] is None and s["repetitions"]["n"] == 5


def test_fallbacks_and_broken_input(tmp_path):
    ds = make_dataset(tmp_path, steps=("segment-phases", "simulate"))
    # no segment parameters anywhere (simulate's "segments" is not a preset) → stored hip/shoulder paths
    doc = json.loads((ds / "simulate/summary.json").read_text())
    doc["config"]["segments"] = "de_leva(77.0 kg, male)"
    del doc["torque_shares"]
    write_json(ds / "simulate/summary.json", doc)
    (ds / "synergies/emg").mkdir(parents=True)
    (ds / "synergies/emg/selection.json").write_text("{not json")
    with pytest.warns(SitstandWarning) as rec:
        res = build_report(ds, tmp_path / "r" / "report.html", timestamp=STAMP)
    msgs = [str(w.message) for w in rec]
    assert any("stick figure: no segment parameters" in m for m in msgs)
    assert any("synergies/emg could not be drawn" in m and "not valid JSON" in m for m in msgs)
    assert set(res.warnings) == set(msgs)
    assert res.sections["stick-figure"] and res.sections["torque-shares"] and not res.sections["synergy-count"]
    s = json.loads(res.summary.read_text())
    assert s["stick_figure"]["mode"] == "hip-shoulder"
    assert "computed from simulate/trajectory.parquet" in s["simulation"]["torque_shares_source"]
    shares = s["simulation"]["torque_shares"]
    for j in JOINTS:
        assert sum(shares[j].values()) == pytest.approx(1.0)
    text = res.html.read_text(encoding="utf-8")
    assert "Could not be built" in text and "stick figure: no segment parameters" in text


def test_table1_preset_name_is_enough(tmp_path):
    ds = make_dataset(tmp_path, steps=("simulate",))  # simulate's config says segments "table1"
    res = build_report(ds, tmp_path / "r" / "report.html", timestamp=STAMP)
    assert res.warnings == ()
    s = json.loads(res.summary.read_text())
    assert s["stick_figure"]["mode"] == "segments"
    assert s["stick_figure"]["segment_lengths_m"] == table1().length_m.tolist()


def test_not_a_dataset(tmp_path):
    with pytest.raises(SitstandError, match="manifest.json not found"):
        build_report(tmp_path, tmp_path / "report.html")


# --------------------------------------------------------------------------------------------
# headless browser


@pytest.mark.skipif(chromium() is None, reason="no chromium / chromium-browser on PATH")
def test_headless_browser(full_report, tmp_path):
    _, res = full_report
    exe = chromium()
    base = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-extensions", "--hide-scrollbars", f"--user-data-dir={tmp_path / 'profile'}"]
    url = res.html.resolve().as_uri()
    dom = subprocess.run([*base, "--enable-logging=stderr", "--v=0", "--dump-dom", url],
                         capture_output=True, text=True, timeout=60)
    assert dom.returncode == 0, dom.stderr[-2000:]
    console = [ln for ln in dom.stderr.splitlines() if "CONSOLE" in ln]
    assert console == [], console
    parser = _Tags()
    parser.feed(dom.stdout)
    imgs = [a for t, a in parser.tags if t == "img"]
    assert len(imgs) == 15 and all(int(a["width"]) > 0 and int(a["height"]) > 0 for a in imgs)
    assert {a.get("id") for t, a in parser.tags if t == "section"} >= {k for k, _ in SECTIONS}
    # every image decoded by the browser: a copy of the page whose script (added only here, the
    # report itself has none) writes each image's natural size into the DOM after loading
    probe = tmp_path / "probe.html"
    probe.write_text(res.html.read_text(encoding="utf-8").replace(
        "</body>", "<script>window.addEventListener('load', () => { for (const i of document.images) "
        "i.setAttribute('data-natural', i.naturalWidth + 'x' + i.naturalHeight); });</script></body>"),
        encoding="utf-8")
    dom2 = subprocess.run([*base, "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                          capture_output=True, text=True, timeout=60)
    parser2 = _Tags()
    parser2.feed(dom2.stdout)
    natural = [a.get("data-natural") for t, a in parser2.tags if t == "img"]
    assert len(natural) == 15 and None not in natural, natural
    for a, nat in zip(imgs, natural):  # decoded at the size the page declares
        assert nat == f"{a['width']}x{a['height']}", (a.get("alt"), nat)
    shot = tmp_path / "shot.png"
    run = subprocess.run([*base, f"--screenshot={shot}", "--window-size=1200,4000", url],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and shot.is_file(), run.stderr[-2000:]
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[..., :3]
    assert img.shape[:2] == (4000, 1200)
    ink = (img < 0.9).any(axis=2).mean()
    assert ink > 0.02  # text and figures, not a blank page
    blue = (np.abs(img - np.array([31, 119, 180]) / 255).max(axis=2) < 0.08).sum()
    assert blue > 500  # the figures' C0 lines were decoded and painted


def test_report_outside_the_dataset_is_redone_when_its_files_change(tmp_path):
    """A report written with --out elsewhere is not in the dataset's manifest by path, but its
    files are tracked by hash: deleting or editing one makes the next run rewrite it."""
    from sitstand_cli.steps import run_report

    ds = make_dataset(tmp_path)
    out = tmp_path / "elsewhere" / "r.html"
    assert run_report(ds, out).status == "written"
    assert run_report(ds, out).status == "up to date"
    (tmp_path / "elsewhere" / "figures" / "stick_figure.png").unlink()
    assert run_report(ds, out).status == "written"
    assert (tmp_path / "elsewhere" / "figures" / "stick_figure.png").is_file()
    (tmp_path / "elsewhere" / "summary.json").write_text("{}")
    assert run_report(ds, out).status == "written"
    assert run_report(ds, out).status == "up to date"


def test_figures_drawn_by_workers_are_the_same_bytes(tmp_path, full_report):
    """The render pool (2 processes) and drawing in this process write identical files and page."""
    ds = make_dataset(tmp_path)
    serial = build_report(ds, tmp_path / "serial" / "report.html", timestamp=STAMP, figure_workers=1)
    pooled = build_report(ds, tmp_path / "pooled" / "report.html", timestamp=STAMP, figure_workers=2)
    assert [p.name for p in serial.figures] == [p.name for p in pooled.figures]
    assert len(serial.figures) == 2 * 15
    for a, b in zip(serial.figures, pooled.figures):
        assert a.read_bytes() == b.read_bytes(), a.name
    page = serial.html.read_text(encoding="utf-8")
    assert "\x00" not in page and page.count("data:image/png;base64,") == 15
    assert page.replace("serial", "pooled") == pooled.html.read_text(encoding="utf-8").replace("serial", "pooled")


def test_a_broken_render_pool_leaves_the_figures_to_this_process(tmp_path, full_report, monkeypatch):
    """A worker that fails (e.g. a script without a main guard breaks the spawned pool): every
    figure is drawn in this process instead, the same bytes."""
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    import sitstand_cli.report as report

    class Broken(_FakePool):
        def submit(self, *args):
            f = Future()
            f.set_exception(BrokenProcessPool("a child process terminated abruptly"))
            return f

    monkeypatch.setattr(report, "render_pool", lambda workers: Broken())
    _, res1 = full_report
    ds = make_dataset(tmp_path)
    res2 = build_report(ds, tmp_path / "broken" / "report.html", timestamp=STAMP, figure_workers=2)
    assert not res2.warnings
    assert [p.name for p in res2.figures] == [p.name for p in res1.figures]
    for a, b in zip(res1.figures, res2.figures):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_figures_no_worker_has_started_are_drawn_here(tmp_path, full_report, monkeypatch):
    """This process draws too: once the sections are built, the figures still queued for a
    worker (here: a pool that never runs one) are taken back (cancelled) and drawn here, in
    the page's order, the same bytes."""
    from concurrent.futures import Future

    import sitstand_cli.report as report

    queued: list[Future] = []

    class Idle(_FakePool):
        def submit(self, *args):
            queued.append(Future())
            return queued[-1]

    monkeypatch.setattr(report, "render_pool", lambda workers: Idle())
    _, res1 = full_report
    ds = make_dataset(tmp_path)
    res2 = build_report(ds, tmp_path / "idle" / "report.html", timestamp=STAMP, figure_workers=2)
    assert len(queued) == 15 and all(f.cancelled() for f in queued)
    assert not res2.warnings
    assert [p.name for p in res2.figures] == [p.name for p in res1.figures]
    for a, b in zip(res1.figures, res2.figures):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_a_pool_started_ahead_is_used_and_left_running(tmp_path, full_report):
    """``sitstand run`` starts the render workers after its first step (figrender.started_pool):
    the report draws with that pool (the same bytes), does not shut it down, and a report made
    after the block starts its own pool again."""
    from sitstand_cli import figrender

    _, res1 = full_report
    ds = make_dataset(tmp_path)
    with figrender.started_pool(1) as pool:
        with figrender.render_pool(1) as given:
            assert given is pool
        with figrender.render_pool(2) as other:  # another size: a pool of its own
            assert other is not pool
        res2 = build_report(ds, tmp_path / "early" / "report.html", timestamp=STAMP, figure_workers=2)
        assert pool.submit(int, "7").result(timeout=60) == 7  # still running after the report
    assert figrender._STARTED == {}
    with figrender.render_pool(1) as after:
        assert after is not pool
    assert [p.name for p in res2.figures] == [p.name for p in res1.figures]
    for a, b in zip(res1.figures, res2.figures):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_adaptive_sweep_shows_the_bounded_tests(tmp_path):
    """A selection from an adaptive rank sweep (issue 25, docs/synergies.md "The rank sweep"): the
    fit-vs-N section says where the sweep stopped (escaped), gives the ANOVA as bounds and each
    Tukey p as the interval p_min…p, and marks a step whose interval straddles α as open."""
    ds = make_dataset(tmp_path, steps=("extract-synergies:emg",))
    path = ds / "synergies" / "emg" / "selection.json"
    doc = json.loads(path.read_text())
    sel = doc["selection"]
    ns = list(range(1, 7))                                   # the ranks factorised: N = 1..6 of 13
    sel["summary"] = [s for s in sel["summary"] if s["n"] in ns]
    p_max = [2e-6, 4e-4, 0.031, 0.41, 0.08]                  # the largest p the missing ranks allow
    p_min = [1e-6, 2e-4, 0.012, 0.36, 0.02]                  # the smallest; step 5→6 straddles 0.05
    sel["tukey"] = [t | {"p": a, "p_min": b} for t, a, b in zip(sel["tukey"], p_max, p_min)]
    sel["anova"] = {"F": 250.5, "p": 1e-20, "bounds": True}
    stop = f"stopped after N = 6: the anova rule over N = 1..13 chooses N = 4 {XSS}"
    sel["sweep"] = {"mode": "adaptive", "ranks": ns, "n_max": 13, "stop": stop}
    path.write_text(json.dumps(doc))
    res = build_report(ds, tmp_path / "r" / "report.html", timestamp=STAMP)
    text = res.html.read_text(encoding="utf-8")
    assert "<script" not in text.lower()
    assert "Adaptive rank sweep: stopped after N = 6" in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "One-way ANOVA over N = 1…13: F ≥ 250.5, p ≤ 1e-20." in text
    assert "<td>0.012…0.031</td><td>significant</td>" in text
    assert "<td>0.36…0.41</td><td>n.s.</td>" in text
    assert "<td>0.02…0.08</td><td>open</td>" in text
    summary = json.loads(res.summary.read_text())
    emg = summary["synergy_count"]["emg"]
    assert emg["sweep"] == sel["sweep"] and emg["anova"] == {"F": 250.5, "p": 1e-20, "bounds": True}
    assert [f["n"] for f in emg["fit"]] == ns
