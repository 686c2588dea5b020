"""Ingest of C3D force platforms as seat/foot forces, model outputs and events (issue 13, item 3)."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_file
from sitstand_c3d import C3DImporter
from sitstand_cli.errors import SitstandError
from sitstand_cli.steps.ingest import ingest
from sitstand_cli.io.store import read_arrays, load_manifest
from test_c3d_platforms import _with_model_outputs

SUBJECT = '''format = 1
[subject]
id = "gait"
body_mass_kg = 70.0
height_m = 1.70
[[recording]]
name = "walk"
file = "{file}"
[markers]
posterior = ["VSAC"]
[force]
{force}
'''


def _subject(tmp_path: Path, source: Path, force: str) -> Path:
    folder = tmp_path / "subj"
    folder.mkdir(exist_ok=True)
    if not (folder / source.name).exists():
        shutil.copy(source, folder / source.name)
    (folder / "subject.toml").write_text(SUBJECT.format(file=source.name, force=force), encoding="utf-8")
    return folder


def _ingest(folder: Path, out: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ingest(folder, out, force=True)


def test_platform_sites_in_spec_axes(tmp_path: Path) -> None:
    gait = shared_file("external/btk_testing/Gait.c3d")
    folder = _subject(tmp_path, gait, 'seat = "platform:1"\nfoot = "platform:1+2"')
    _ingest(folder, tmp_path / "ds")
    cols, meta = read_arrays(tmp_path / "ds" / "recordings" / "walk" / "force.parquet")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = C3DImporter().read(gait, {})
    p1, p2 = rec.platforms
    forward = np.array(meta["forward_lab"])
    assert meta["forward_method"] == "toe-heel" and meta["platforms"] == {"seat": [1], "foot": [1, 2]}
    assert forward[2] == 0 and np.linalg.norm(forward) == pytest.approx(1.0, rel=1e-12)
    # the walk goes along lab x in this file (the toes point along ±x)
    assert abs(forward[0]) > 0.95
    np.testing.assert_allclose(cols["time"], p1.time_s, rtol=1e-12)
    np.testing.assert_allclose(cols["seat_Fz"], p1.force_n[:, 2], rtol=1e-12)
    np.testing.assert_allclose(cols["seat_Fx"], p1.force_n @ forward, rtol=1e-12, atol=1e-9)
    both = p1.force_n + p2.force_n
    np.testing.assert_allclose(cols["foot_Fz"], both[:, 2], rtol=1e-12)
    np.testing.assert_allclose(np.column_stack([cols[f"foot_lab_F{a}"] for a in "xyz"]), both, rtol=1e-12)
    # the combined CoP is the mean of the plates' CoPs weighted by their vertical loads
    cop = np.column_stack([cols[f"foot_lab_CoP{a}"] for a in "xyz"])
    ok1, ok2 = np.isfinite(p1.cop_m[:, 0]), np.isfinite(p2.cop_m[:, 0])
    for ok, plate in ((ok1 & ~ok2, p1), (ok2 & ~ok1, p2)):
        np.testing.assert_allclose(cop[ok], plate.cop_m[ok], rtol=1e-9)
    two = ok1 & ok2
    w1, w2 = p1.force_n[two, 2], p2.force_n[two, 2]
    expected = (w1[:, None] * p1.cop_m[two] + w2[:, None] * p2.cop_m[two]) / (w1 + w2)[:, None]
    assert two.sum() > 100
    np.testing.assert_allclose(cop[two], expected, rtol=1e-9)
    assert np.isnan(cop[~ok1 & ~ok2]).all()
    assert meta["units"]["foot_Fz"] == "N" and meta["units"]["foot_lab_CoPx"] == "m"
    assert meta["platform_info"]["2"]["type"] == 4 and meta["platform_info"]["2"]["channels"][0] == "F2X"
    # the chain's filter reads the four channels and ignores the lab extras
    from sitstand_cli.steps import run_filter
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_filter(tmp_path / "ds")
    fcols, _ = read_arrays(tmp_path / "ds" / "filtered" / "walk" / "force.parquet")
    assert set(fcols) == {"time", "seat_Fx", "seat_Fz", "foot_Fx", "foot_Fz"}


def test_given_forward_and_column_sums(tmp_path: Path) -> None:
    gait = shared_file("external/btk_testing/Gait.c3d")
    folder = _subject(tmp_path, gait, 'forward = "-y"\nfoot = "platform:2"\nseat_Fz = "F1Z + F2Z"\nseat_Fx = "F1X"')
    _ingest(folder, tmp_path / "ds")
    cols, meta = read_arrays(tmp_path / "ds" / "recordings" / "walk" / "force.parquet")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = C3DImporter().read(gait, {})
    assert meta["forward_lab"] == [0.0, -1.0, 0.0] and meta["forward_method"] == "given (-y)"
    np.testing.assert_allclose(cols["foot_Fx"], -rec.platforms[1].force_n[:, 1], rtol=1e-12)
    np.testing.assert_allclose(cols["seat_Fz"], rec.analogs.channel("F1Z") + rec.analogs.channel("F2Z"), rtol=1e-12)
    assert meta["channel_map"] == {"seat_Fz": "F1Z + F2Z", "seat_Fx": "F1X"}


@pytest.mark.parametrize("force, message", [
    ('seat = "platform:3"', "platform 3 not found; the file has platforms 1, 2"),
    ('seat = "platform:1"\nseat_Fz = "F1Z"', "the seat force comes from force.seat"),
    ('seat = "plate 1"', 'expected "platform:N"'),
    ('seat = "platform:1+1"', "names a platform twice"),
    ('forward = "x"\nseat = "platform:1"', "force.forward: expected one of +x, -x, +y, -y"),
    ('seat_Fz = "platform:1"', "platforms give a whole site; write seat = 'platform:1'"),
    ('seat_Fz = "F1Z + NOPE"', "force channel 'NOPE' (seat_Fz term 2) not found"),
])
def test_bad_platform_selection_is_one_line(tmp_path: Path, force: str, message: str) -> None:
    folder = _subject(tmp_path, shared_file("external/btk_testing/Gait.c3d"), force)
    with pytest.raises(SitstandError) as info:
        _ingest(folder, tmp_path / "ds")
    assert message in str(info.value) and "\n" not in str(info.value)
    assert not (tmp_path / "ds" / "manifest.json").exists()


def test_tilted_plate_refused(tmp_path: Path) -> None:
    """BTS.c3d's lab is y-up: its plates are vertical in lab z, which sitstand takes as up."""
    folder = _subject(tmp_path, shared_file("external/kineticstoolkit/BTS.c3d"), 'forward = "+x"\nfoot = "platform:1"')
    with pytest.raises(SitstandError, match=r"platform 1's surface is tilted 90° from the lab horizontal"):
        _ingest(folder, tmp_path / "ds")


def test_model_outputs_and_events_stored_apart(tmp_path: Path) -> None:
    folder = tmp_path / "subj"
    folder.mkdir()
    _with_model_outputs(folder / "pig.c3d")
    (folder / "subject.toml").write_text(
        'format = 1\n[subject]\nid = "s"\nbody_mass_kg = 70.0\nheight_m = 1.7\n'
        '[[recording]]\nfile = "pig.c3d"\n', encoding="utf-8")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = ingest(folder, tmp_path / "ds")
    # the all-NaN model output is not a marker: no "all NaN" warning for it
    assert not [w for w in result.warnings if "LKneeAngles" in w], result.warnings
    assert not [w for w in caught if "LKneeAngles" in str(w.message)]
    ds = tmp_path / "ds" / "recordings" / "pig"
    m, mmeta = read_arrays(ds / "markers.parquet")
    assert mmeta["markers"] == ["RASI", "RKNE"] and "LHipPower_z" not in m
    mo, mo_meta = read_arrays(ds / "model_outputs.parquet")
    assert mo_meta["kinds"] == {"LKneeAngles": "angle", "LHipPower": "power"}
    assert mo_meta["units"]["LHipPower_z"] == "W" and mo_meta["units"]["LKneeAngles_x"] == "deg"
    np.testing.assert_allclose(mo["LHipPower_z"], np.linspace(0, 1, 50), rtol=1e-6, atol=1e-6)
    ev, ev_meta = read_arrays(ds / "events.parquet")
    assert list(ev["label"]) == ["Seating4", "Standing4"]
    np.testing.assert_allclose(ev["time_s"], [0.12, 0.35], rtol=1e-6)
    assert ev_meta["source"]["path"] == "pig.c3d"
    entry = load_manifest(tmp_path / "ds")["recordings"]["pig"]
    assert entry["streams"] == ["markers"] and entry["extras"] == ["events", "model_outputs"]


def test_inverted_plate_polarity_is_warned_and_scale_flips_it(tmp_path: Path) -> None:
    gait = shared_file("external/btk_testing/Gait.c3d")
    import ezc3d

    c = ezc3d.c3d(str(gait))
    c["parameters"]["FORCE_PLATFORM"]["CAL_MATRIX"]["value"] = -c["parameters"]["FORCE_PLATFORM"]["CAL_MATRIX"]["value"]
    flipped = tmp_path / "flipped.c3d"
    c.write(str(flipped))
    folder = _subject(tmp_path, flipped, 'foot = "platform:2"')
    result = _ingest(folder, tmp_path / "ds")
    assert any("foot_Fz is mostly negative" in w and "[force.scale] foot_Fz = -1.0" in w for w in result.warnings)
    folder = _subject(tmp_path, flipped, 'foot = "platform:2"\n[force.scale]\nfoot_Fz = -1.0\nfoot_Fx = -1.0')
    result = _ingest(folder, tmp_path / "ds2")
    assert not any("mostly negative" in w for w in result.warnings)
    cols, _ = read_arrays(tmp_path / "ds2" / "recordings" / "walk" / "force.parquet")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = C3DImporter().read(gait, {})
    np.testing.assert_allclose(cols["foot_Fz"], rec.platforms[1].force_n[:, 2], rtol=1e-6)
