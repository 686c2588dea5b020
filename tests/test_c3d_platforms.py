"""C3D force platforms as forces, model outputs apart from markers, events (issue 13, item 3)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import EXTERNAL, shared_file, write_c3d
from sitstand_c3d import COP_MIN_N, C3DImporter

C3D_FILES = sorted(EXTERNAL.glob("*/*.c3d")) if EXTERNAL.is_dir() else []
#: The shared C3Ds with force platforms (FORCE_PLATFORM:USED > 0); the others must give none.
WITH_PLATES = {"Gait.c3d": 2, "Qualisys.c3d": 2, "BTS.c3d": 6, "1min_emg_static.c3d": 2, "1min_CGM_HBM_static.c3d": 2}


def _read(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return C3DImporter().read(path, {})


def _close(actual: np.ndarray, expected: np.ndarray, rel: float = 1e-9) -> None:
    """Equal to ``rel`` of the signal's largest magnitude (values that cross zero, like moments,
    have no meaningful per-sample relative error)."""
    assert actual.shape == expected.shape
    assert np.max(np.abs(actual - expected), initial=0.0) <= rel * np.max(np.abs(expected), initial=0.0)


@pytest.mark.skipif(not C3D_FILES, reason="shared data not available: ../shared/data/external has no C3D files")
@pytest.mark.parametrize("path", C3D_FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_platforms_equal_ezc3d(path: Path) -> None:
    """Forces, CoP and free moment equal ezc3d's own platform computation (units converted);
    ours is vectorised, ezc3d's loops over samples in C++."""
    import ezc3d

    rec = _read(path)
    ref = ezc3d.c3d(str(path), extract_forceplat_data=True)["data"]["platform"]
    assert len(rec.platforms) == len(ref) == WITH_PLATES.get(path.name, 0)
    for plate, pf in zip(rec.platforms, ref):
        _close(plate.force_n, pf["force"].T)
        loaded = np.abs(plate.force_n @ plate.normal) >= COP_MIN_N
        assert np.isnan(plate.cop_m[~loaded]).all()
        _close(plate.cop_m[loaded], pf["center_of_pressure"].T[loaded] * 1e-3)
        _close(plate.free_moment_nm[loaded], pf["Tz"][2][loaded] * 1e-3)
        _close(plate.corners_m, pf["corners"].T * 1e-3)
        assert plate.time_s.shape == (plate.force_n.shape[0],)
        assert plate.time_s[0] == pytest.approx(rec.analogs.time_s[0])
        assert plate.rate_hz == rec.analogs.rate_hz
        assert len(plate.channels) == 6 and all(c in rec.analogs.labels for c in plate.channels)


def _read_cal(path: Path) -> list[dict]:
    """Vicon Workstation Forcepla.cal: per plate its number, size (cm), the 6×6 calibration matrix
    (volts -> N, N·m), the true origin (cm), the plate centre in the lab (cm) and its 3×3 axes."""
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    plates, i = [], 0
    while i < len(rows):
        number = int(rows[i][0])
        cal = np.array(rows[i + 2:i + 8], dtype=float)
        origin = np.array(rows[i + 8], dtype=float)
        centre = np.array(rows[i + 9], dtype=float)
        axes = np.array(rows[i + 10:i + 13], dtype=float)
        plates.append({"number": number, "cal": cal, "origin_cm": origin, "centre_cm": centre, "axes": axes})
        i += 13
    return plates


def test_type4_plate_from_raw_channels_and_calibration_file(external: Path) -> None:
    """Gait.c3d's type-4 plates against an independent computation: its raw channels times the
    calibration matrix of Forcepla.cal, turned into lab axes by the file's own axes matrix."""
    path = external / "btk_testing" / "Gait.c3d"
    plates_cal = _read_cal(shared_file("external/btk_testing/Forcepla.cal"))
    rec = _read(path)
    assert [p.type for p in rec.platforms] == [4, 4]
    for plate, cal in zip(rec.platforms, plates_cal):
        raw = np.column_stack([rec.analogs.channel(c) for c in plate.channels])  # (T, 6)
        loads = raw @ cal["cal"].T  # plate axes: N and N·m
        force_plate, moment_plate = loads[:, :3], loads[:, 3:]
        force_lab = force_plate @ cal["axes"].T
        fz = plate.force_n[:, 2]
        stance = fz > 50.0
        assert stance.sum() > 300
        # the force ON THE BODY points up while the foot is on the plate (lab z up)
        assert fz.max() > 700 and fz.min() > -25
        scale = np.linalg.norm(force_lab[stance], axis=1)[:, None]
        # measured 4e-8: the C3D's float32 CAL_MATRIX holds the .cal file's 4-5 digits
        assert np.max(np.abs(plate.force_n[stance] - force_lab[stance]) / scale) < 1e-6
        # CoP: moments about the true origin, which lies origin_cm below the surface centre
        # (the .cal origin is the surface centre seen from the sensor, in cm, sign as in the file)
        a, b, c = cal["origin_cm"] * 1e-2
        fx, fy, fzp = force_plate[stance].T
        mx, my = moment_plate[stance, 0], moment_plate[stance, 1]
        dz = -c  # the surface is at z = -c in plate axes (plate z points down)
        px = (dz * fx - my) / fzp
        py = (mx + dz * fy) / fzp
        cop_plate = np.column_stack([px + a, py + b, np.zeros_like(px)])
        cop_lab = cal["centre_cm"] * 1e-2 + cop_plate @ cal["axes"].T
        assert np.max(np.abs(plate.cop_m[stance] - cop_lab)) < 1e-6  # m (measured 6e-8 m)
        # and the CoP lies on the plate once the foot carries weight (near heel strike and toe-off
        # the CoP of a few tens of newtons is noise)
        lo, hi = plate.corners_m.min(axis=0), plate.corners_m.max(axis=0)
        cop = plate.cop_m[fz > 200.0, :2]
        assert np.all((cop >= lo[:2]) & (cop <= hi[:2]))


def test_quiet_standing_force_is_body_weight_up(external: Path) -> None:
    """Quiet standing on two floor plates: the summed vertical force on the body is positive and
    nearly constant (SD < 1 % of its mean; measured 0.25 %), and each CoP stays on its plate."""
    rec = _read(external / "gaitalytics" / "1min_emg_static.c3d")
    total = sum(p.force_n[:, 2] for p in rec.platforms)
    assert total.mean() > 400 and total.std() < 0.01 * total.mean()
    for plate in rec.platforms:
        lo, hi = plate.corners_m.min(axis=0), plate.corners_m.max(axis=0)
        cop = plate.cop_m[np.isfinite(plate.cop_m[:, 0])]
        assert cop.shape[0] > 0.9 * plate.cop_m.shape[0]
        assert np.all((cop[:, :2] >= lo[:2]) & (cop[:, :2] <= hi[:2]))


def _with_model_outputs(path: Path) -> Path:
    """A small C3D with 2 markers, one Plug-in-Gait-style angle and one power, and 2 events."""
    import ezc3d

    t = 50
    markers = np.zeros((t, 4, 3))
    markers[:, 0] = [0.1, 0.2, 0.9]
    markers[:, 1] = [0.3, 0.2, 0.5]
    markers[:, 2] = np.nan  # an angle that the model left undefined: not a marker with no data
    markers[:, 3, 2] = np.linspace(0, 1, t) * 1e-3  # written in "mm" by the helper: value ×1000
    write_c3d(path, markers_m=markers, marker_labels=["RASI", "RKNE", "LKneeAngles", "LHipPower"],
              point_rate=100.0, analogs=np.zeros((t * 10, 1)), analog_labels=["EMG1"])
    c3d = ezc3d.c3d(str(path))
    c3d.add_parameter("POINT", "ANGLES", ["LKneeAngles"])
    c3d.add_parameter("POINT", "ANGLE_UNITS", ["deg"])
    c3d.add_parameter("POINT", "POWERS", ["LHipPower"])
    c3d.add_parameter("POINT", "POWER_UNITS", ["W"])
    c3d.add_parameter("POINT", "DESCRIPTIONS", ["right ASIS", "right knee", "", ""])
    c3d.add_parameter("EVENT", "USED", [2])
    c3d.add_parameter("EVENT", "LABELS", ["Standing4", "Seating4"])
    c3d.add_parameter("EVENT", "CONTEXTS", ["General", "General"])
    c3d.add_parameter("EVENT", "TIMES", np.array([[0.0, 0.0], [0.35, 0.12]]))
    c3d.write(str(path))
    return path


def test_model_outputs_kept_apart_and_events(tmp_path: Path) -> None:
    rec = _read(_with_model_outputs(tmp_path / "pig.c3d"))
    assert rec.markers.labels == ["RASI", "RKNE"]
    assert rec.markers.descriptions == ["right ASIS", "right knee"]
    mo = rec.model_outputs
    assert mo is not None and mo.labels == ["LKneeAngles", "LHipPower"] and mo.kinds == ["angle", "power"]
    assert mo.units == {"angle": "deg", "power": "W"}
    # model outputs are in the file's units, not converted as lengths
    np.testing.assert_allclose(mo.values[:, 1, 2], np.linspace(0, 1, 50), rtol=1e-6, atol=1e-6)
    assert [(e.label, e.context) for e in rec.events] == [("Seating4", "General"), ("Standing4", "General")]
    assert [e.time_s for e in rec.events] == pytest.approx([0.12, 0.35])


def _gait_variant(tmp_path: Path, name: str, **changes) -> Path:
    """Gait.c3d with some FORCE_PLATFORM parameters replaced (a fixture, written to tmp_path)."""
    import ezc3d

    c = ezc3d.c3d(str(shared_file("external/btk_testing/Gait.c3d")))
    for key, value in changes.items():
        c["parameters"]["FORCE_PLATFORM"][key]["value"] = value
    path = tmp_path / name
    c.write(str(path))
    return path


def test_type3_kistler_equals_ezc3d(tmp_path: Path) -> None:
    """A type-3 (8-channel Kistler) plate, made from Gait.c3d's channels: equal to ezc3d's."""
    import ezc3d

    path = _gait_variant(tmp_path, "kistler.c3d", TYPE=np.array([3, 4]),
                         CHANNEL=np.array([[1, 7], [2, 8], [3, 9], [4, 10], [5, 11], [6, 12], [13, 19], [14, 20]]),
                         ORIGIN=np.array([[120.0, -1.9], [200.0, -1.9], [-40.0, -53.0]]))
    rec = _read(path)
    ref = ezc3d.c3d(str(path), extract_forceplat_data=True)["data"]["platform"]
    plate = rec.platforms[0]
    assert plate.type == 3 and len(plate.channels) == 8
    _close(plate.force_n, ref[0]["force"].T)
    loaded = np.isfinite(plate.cop_m[:, 0])
    assert loaded.any()
    _close(plate.cop_m[loaded], ref[0]["center_of_pressure"].T[loaded] * 1e-3)


def test_unusable_platform_is_a_warning_and_a_clear_error_when_chosen(tmp_path: Path) -> None:
    from sitstand_cli.errors import SitstandError
    from sitstand_cli.io.platforms import site_force

    path = _gait_variant(tmp_path, "bad.c3d", TYPE=np.array([7, 4]))
    rec = _read(path)
    assert [p.number for p in rec.platforms] == [2]
    notes = [w for w in rec.warnings if "force platform 1" in w]
    assert notes == ["bad.c3d: force platform 1: not computed as forces (TYPE 7 is not supported "
                     "(types 2, 3 and 4 are)); its channels are kept"]
    assert "F1X" in rec.analogs.labels
    with pytest.raises(SitstandError, match=r"^x: platform 1 could not be computed as forces \(TYPE 7 is not supported"):
        site_force(rec.platforms, [1], np.array([1.0, 0, 0]), "x", rec.metadata["platform_errors"])
