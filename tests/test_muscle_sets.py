"""Any recorded muscle set (issue 14, item 1): the subject file's [emg] names, the map to the
model's 13 muscles, and a subject with 8 real EMG channels of other names through `sitstand run`."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from sitstand_cli.cli import app
from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError
from sitstand_cli.io.muscle_map import base_name, model_emg, resolve_model_map
from sitstand_cli.io.subject import load_subject

from conftest import shared_file

runner = CliRunner()

#: The issue's 8 muscles (Santuz et al.'s abbreviations): vastus medialis / lateralis, rectus
#: femoris, semitendinosus, biceps femoris, gastrocnemius lateralis / medialis, tibialis anterior.
EIGHT = ("VM", "VL", "RF", "ST", "BF", "GL", "GM", "TA")


# -- the map -----------------------------------------------------------------------------------

@pytest.mark.parametrize("name, base", [
    ("VM_R", "VM"), ("R_VM", "VM"), ("Right VM", "VM"), ("RVL", "VL"), ("TA l", "TA"), ("Tib_Ant", "TIBANT"),
    ("RF", "RF"), ("LD", "LD"), ("RF_L", "RF"), ("left.GL", "GL"), ("VMO", "VMO"), ("foo", "FOO"),
])
def test_base_names(name, base):
    assert base_name(name) == base


def test_issue_muscles_map_from_anatomy():
    mm = resolve_model_map(EIGHT, {"GM": "GAS"})
    assert mm.feeds == {"TA": ["TA"], "GAS": ["GL", "GM"], "RF": ["RF"], "VAS": ["VM", "VL"], "BFL": ["BF"]}
    # ST is a proxy of BFL; the direct BF recording wins, and ST feeds nothing
    assert mm.mapping["ST"] is None and "not used" in mm.source["ST"]
    assert mm.source["GM"] == "subject file" and mm.source["VM"] == "built-in alias"
    assert mm.free == ("SOL", "BFS", "GMA", "SAR", "RA", "ES", "LD", "IL")
    assert mm.tracked.tolist() == [m in mm.feeds for m in MUSCLES]


def test_ambiguous_name_is_never_guessed():
    mm = resolve_model_map(EIGHT)
    assert mm.mapping["GM"] is None and mm.source["GM"] == "ambiguous"
    assert mm.feeds["GAS"] == ["GL"]
    assert any("GM" in n and "ambiguous" in n and "[emg.model_map]" in n for n in mm.notes)


def test_proxy_used_without_a_direct_recording_and_none_excludes():
    mm = resolve_model_map(["SM_R", "SM_L", "RF_R", "GMED", "XYZ"], {"RF_R": "none"})
    assert mm.feeds == {"BFL": ["SM_R", "SM_L"]}
    assert mm.source["GMED"] == "no model counterpart" and mm.source["XYZ"] == "unknown name"
    assert mm.mapping["RF_R"] is None and "RF" in mm.free


def test_model_names_map_to_themselves():
    mm = resolve_model_map(MUSCLES)
    assert mm.feeds == {m: [m] for m in MUSCLES} and mm.free == () and not mm.notes


def test_model_emg_is_the_mean_of_the_feeding_muscles():
    rng = np.random.default_rng(0)
    emg = rng.uniform(0, 1, (3, 50, len(EIGHT)))
    emg[1, 5, EIGHT.index("VL")] = np.nan  # one missing sample: VAS is VM alone there
    mm = resolve_model_map(EIGHT, {"GM": "GAS"})
    out = model_emg(emg, EIGHT, mm)
    assert out.shape == (3, 50, 13)
    vm, vl = emg[..., EIGHT.index("VM")], emg[..., EIGHT.index("VL")]
    expect = np.where(np.isfinite(vl), (vm + vl) / 2, vm)
    np.testing.assert_allclose(out[..., MUSCLES.index("VAS")], expect, rtol=1e-15)
    np.testing.assert_array_equal(out[..., MUSCLES.index("TA")], emg[..., EIGHT.index("TA")])
    assert np.isnan(out[..., MUSCLES.index("SOL")]).all()


# -- the subject file -----------------------------------------------------------------------------

def _subject(tmp_path: Path, emg: str) -> Path:
    (tmp_path / "a.c3d").write_bytes(b"")
    (tmp_path / "subject.toml").write_text(
        "format = 1\n[subject]\nid = \"s\"\nbody_mass_kg = 70\nheight_m = 1.75\n"
        "[[recording]]\nfile = \"a.c3d\"\n" + emg, encoding="utf-8")
    return tmp_path


def test_subject_file_takes_any_muscle_names(tmp_path):
    s = load_subject(_subject(tmp_path, '[emg]\nVM_R = "EMG 1"\nGM = "EMG 2"\n[emg.mvc]\nVM_R = 0.3\n'
                                        '[emg.model_map]\nGM = "GAS"\n'))
    assert s.emg == {"VM_R": "EMG 1", "GM": "EMG 2"} and s.mvc == {"VM_R": 0.3}
    assert s.emg_model_map == {"GM": "GAS"}


@pytest.mark.parametrize("emg, message", [
    ('[emg]\nVM = "a"\n[emg.model_map]\nVM = "VASTUS"\n', r"emg\.model_map\.VM: expected a model muscle"),
    ('[emg]\nVM = "a"\n[emg.model_map]\nVL = "VAS"\n', r"emg\.model_map\.VL: not a muscle listed in \[emg\]"),
    ('[emg]\nVM = "a"\n[emg.mvc]\nVL = 1.0\n', r"emg\.mvc\.VL: an MVC value for a muscle not mapped"),
    ('[emg]\ntime = "a"\n', r"emg\.time: a muscle name"),
    ('[emg]\n"V M" = "a"\n', r"emg\.V M: a muscle name"),
])
def test_subject_file_errors_name_the_key(tmp_path, emg, message):
    with pytest.raises(SitstandError, match=message):
        load_subject(_subject(tmp_path, emg))


# -- acceptance: 8 real EMG channels of other names through `sitstand run` -------------------------

def _real_emg_subject(folder: Path) -> Path:
    """A synthetic subject (markers, forces) whose EMG is replaced by 8 real channels from
    musclesyneRgies' raw treadmill EMG (1000 Hz, as synth's), repeated to the recording's length."""
    import ezc3d

    from sitstand_cli.synth import make_subject

    raw = pd.read_csv(shared_file("external/musclesyneRgies/RAW_DATA_ID0012_TW_01_emg.csv"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(folder, seed=3, recordings=1, repetitions=2, duration_s=16.0, check_muscles=False)
    toml = (folder / "subject.toml").read_text()
    c3d_name = re.search(r'^file = "(.+)"$', toml, re.M).group(1)
    c = ezc3d.c3d(str(folder / c3d_name))
    n = c["data"]["analogs"].shape[2]
    reps = -(-n // len(raw))
    emg_v = np.stack([np.tile(raw[m].to_numpy(float), reps)[:n] * 1e-6 for m in EIGHT])  # µV → V
    c["parameters"]["ANALOG"]["LABELS"]["value"] = [f"{m} right" for m in EIGHT]
    c["parameters"]["ANALOG"]["UNITS"]["value"] = ["V"] * len(EIGHT)
    c["parameters"]["ANALOG"]["USED"]["value"] = [len(EIGHT)]
    for key in ("SCALE", "OFFSET"):
        c["parameters"]["ANALOG"][key]["value"] = [c["parameters"]["ANALOG"][key]["value"][0]] * len(EIGHT)
    c["data"]["analogs"] = emg_v[None]
    c.write(str(folder / c3d_name))
    # the synthetic MVC values belong to the synthetic EMG: the real channels have none
    head, rest = toml.split("\n[emg]\n", 1)
    tail = rest[rest.index("\n[markers]"):]
    emg = "\n".join(f'{m} = "{m} right"' for m in EIGHT)
    (folder / "subject.toml").write_text(f"{head}\n[emg]\n{emg}\n\n[emg.model_map]\nGM = \"GAS\"\n{tail}")
    return folder


@pytest.fixture(scope="module")
def real_emg_run(tmp_path_factory) -> tuple[Path, object]:
    folder = _real_emg_subject(tmp_path_factory.mktemp("subjects") / "eight")
    out = tmp_path_factory.mktemp("runs")
    config = out / "fast.toml"
    config.write_text("[extract-synergies]\nrestarts = 2\nn_max = 6\n")
    result = runner.invoke(app, ["run", str(folder), "--out", str(out / "ds"), "--config", str(config), "--no-report"])
    return out / "ds", result


def test_eight_real_muscles_run_through_sitstand_run(real_emg_run):
    ds_root, result = real_emg_run
    assert result.exit_code == 0, result.output
    datasets = [p.parent for p in ds_root.rglob("manifest.json")]
    assert len(datasets) == 1
    ds = datasets[0]
    # synergies of the EMG windows: on the 8 recorded muscles, under their own names
    W = pd.read_parquet(ds / "synergies/emg/W.parquet")
    assert list(W["muscle"]) == list(EIGHT)
    # invdyn: the mapped muscles tracked, the other model muscles free
    inv = json.loads((ds / "invdyn/summary.json").read_text())["summary"]
    emap = inv["emg_model_map"]
    assert emap["feeds"] == {"TA": ["TA"], "GAS": ["GL", "GM"], "RF": ["RF"], "VAS": ["VM", "VL"], "BFL": ["BF"]}
    assert emap["free"] == ["SOL", "BFS", "GMA", "SAR", "RA", "ES", "LD", "IL"]
    avg = inv["average"]
    assert avg["free_muscles"] == emap["free"]
    assert all(avg["tracking_rmse"][m] is None for m in emap["free"])
    assert all(avg["tracking_rmse"][m] is not None for m in emap["feeds"])
    # the model's VAS EMG is the mean of the VM and VL windows
    win = pd.read_parquet(ds / "phases/windows_fine.parquet")
    act = pd.read_parquet(ds / "invdyn/activations.parquet")
    avg_act = act[act["rep_id"] == -1]
    vas = win.groupby("time")[["emg_VM", "emg_VL"]].mean().mean(axis=1).to_numpy()
    np.testing.assert_allclose(avg_act["emg_VAS"].to_numpy(), vas, rtol=1e-9)
    assert avg_act["emg_SOL"].isna().all()
    # the free muscles carry the torque the tracked ones cannot: the soleus (ankle plantarflexor,
    # no EMG) is used, and the synergies of m' are on the model's 13
    assert avg["free_muscle_peak_activation"]["SOL"] > 0.0
    Wi = pd.read_parquet(ds / "synergies/invdyn/W.parquet")
    assert list(Wi["muscle"]) == list(MUSCLES)
    sim = json.loads((ds / "simulate/summary.json").read_text())["summary"]
    assert {"configured", "all_synergies_off"} <= set(sim)
    # the map's notes are shown and recorded with the results
    manifest = json.loads((ds / "manifest.json").read_text())
    ingest_warnings = next(s for s in manifest["steps"] if s["step"] == "ingest")["warnings"]
    assert any("ST" in w and "proxy" in w for w in ingest_warnings)
    assert any("free in invdyn" in w for w in ingest_warnings)


def test_report_shows_the_map_and_the_free_muscles(real_emg_run):
    ds_root, result = real_emg_run
    assert result.exit_code == 0, result.output
    ds = next(ds_root.rglob("manifest.json")).parent
    out = runner.invoke(app, ["report", str(ds)])
    assert out.exit_code == 0, out.output
    html = (ds / "report" / "report.html").read_text()
    assert "Model muscles and the EMG that feeds them" in html
    assert "<td>VAS</td><td>VM + VL</td>" in html and "<td>SOL</td><td>none: free in the QP" in html
    assert "ST (built-in proxy, not used (a direct recording exists))" in html


# -- the free-muscle weight, measured against the full EMG -----------------------------------------

def _invdyn_activations(folder: Path, out: Path, **invdyn) -> pd.DataFrame:
    from sitstand_cli import steps
    from sitstand_cli.steps.ingest import ingest_subject

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ingest_subject(folder, out)
        steps.run_filter(out)
        steps.run_segment_phases(out)
        steps.run_invdyn(out, steps.InvdynParams(**invdyn), force=True)
    act = pd.read_parquet(out / "invdyn/activations.parquet")
    return act[act["rep_id"] == -1].reset_index(drop=True)


def test_free_muscles_recover_the_full_emg_activations(tmp_path):
    """Leaving 8 of 13 EMG channels out of [emg] (a lab's 5-muscle set remains), the QP's m'
    stays close to the m' computed with every channel, closer with the default weight 1 than
    with a small weight 0.1 (docs/qp.md, "Why c = 1")."""
    from sitstand_cli.synth import make_subject

    full = tmp_path / "full"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_subject(full, seed=1, recordings=1, repetitions=2, duration_s=16.0, check_muscles=False)
    keep = ("TA", "GAS", "RF", "VAS", "BFL")
    part = tmp_path / "part"
    part.mkdir()
    for f in full.iterdir():
        if f.is_file():
            (part / f.name).write_bytes(f.read_bytes())
    lines = (part / "subject.toml").read_text().splitlines()
    lines = [ln for ln in lines if not any(ln.startswith(f"{m} =") for m in MUSCLES if m not in keep)]
    (part / "subject.toml").write_text("\n".join(lines) + "\n")
    ref = _invdyn_activations(full, tmp_path / "ds_full")
    cols = [f"act_{m}" for m in MUSCLES]

    def rms(act):
        return float(np.sqrt(np.nanmean((act[cols].to_numpy() - ref[cols].to_numpy()) ** 2)))

    default = _invdyn_activations(part, tmp_path / "ds_part")
    small = _invdyn_activations(part, tmp_path / "ds_part", free_muscle_weight=0.1)
    summary = json.loads((tmp_path / "ds_part" / "invdyn/summary.json").read_text())["summary"]
    assert summary["emg_model_map"]["free"] == [m for m in MUSCLES if m not in keep]
    print(f"m' RMS vs full EMG: weight 1 {rms(default):.3f}, weight 0.1 {rms(small):.3f}")
    assert rms(default) < 0.08
    assert rms(default) < 0.8 * rms(small)


def test_real_c3d_emg_labels_resolve():
    """EMG labels as two labs' C3D files spell them (sides, spaces, a label cut at 32 characters)."""
    import ezc3d

    labels = []
    for rel in ("external/btk_testing/1123x01EMG.c3d", "external/kineticstoolkit/BTS.c3d"):
        c = ezc3d.c3d(str(shared_file(rel)))
        labels += [lab for lab in c["parameters"]["ANALOG"]["LABELS"]["value"] if " " in lab]
    mm = resolve_model_map(labels)
    assert mm.feeds == {
        "TA": ["Right Tibialis Anterior", "Left Tibialis Anterior", "Left Tibialis anterior", "Right Tibialis anterior"],
        "GAS": ["Right Gastrocnemius Lateralis", "Left Gastrocnemius Lateralis", "Left Gastrocnemius medialis",
                "Right Gastrocnemius medialis"],
        "RF": ["Right Rectus Femoris", "Left Rectus Femoris", "Left Rectus femoris", "Right Rectus femoris"],
        "BFL": ["Right Biceps Femoris Caput Longu", "Left Biceps Femoris Caput Longus"],
    }
    # the semimembranosus is a proxy of BFL, not used where the biceps femoris was recorded
    assert mm.source["Left Semimembranosus"].startswith("built-in proxy, not used")
    assert resolve_model_map(["Left Semimembranosus"]).feeds == {"BFL": ["Left Semimembranosus"]}


@pytest.mark.parametrize("value", ["0", "-1", "nan"])
def test_bad_free_muscle_weight_is_one_line(real_emg_run, value):
    ds_root, _ = real_emg_run
    ds = next(ds_root.rglob("manifest.json")).parent
    out = runner.invoke(app, ["invdyn", str(ds), "--free-muscle-weight", value])
    assert out.exit_code != 0 and "free_muscle_weight (--free-muscle-weight)" in out.output
