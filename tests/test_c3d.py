"""The C3D importer against an independent reader (the pure-Python ``c3d`` package)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import EXTERNAL, write_c3d
from sitstand_cli.errors import SitstandError
from sitstand_c3d import C3DImporter

C3D_FILES = sorted(EXTERNAL.glob("*/*.c3d")) if EXTERNAL.is_dir() else []
UNIT_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def _independent(path: Path):
    """Points (m, NaN where invalid), analogs (samples × channels), rates and first frame via c3d."""
    c3d = pytest.importorskip("c3d", reason="the independent reader 'c3d' is a test dependency")
    with path.open("rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # c3d warns about parameters it does not know
        reader = c3d.Reader(fh)
        frames = list(reader.read_frames(copy=True, analog_transform=True, check_nan=True))
        unit = (reader.get("POINT:UNITS").string_value.strip("\x00 ").lower()
                if reader.get("POINT:UNITS") is not None else "mm") or "mm"
        info = (reader.point_rate, reader.analog_rate, reader.first_frame, reader.point_used)
    points = np.array([p for _, p, _ in frames], dtype=np.float64)
    analogs = np.array([a for _, _, a in frames], dtype=np.float64)
    xyz = points[:, :, :3] * UNIT_TO_M[unit] if points.size else points
    if points.size:
        xyz[points[:, :, 3] < 0] = np.nan
    analogs = analogs.transpose(0, 2, 1).reshape(-1, analogs.shape[1]) if analogs.size else analogs
    return xyz, analogs, info


@pytest.mark.skipif(not C3D_FILES, reason="shared data not available: ../shared/data/external has no C3D files")
@pytest.mark.parametrize("path", C3D_FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_agrees_with_independent_reader(path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = C3DImporter().read(path, {})
    xyz, analogs, (point_rate, analog_rate, first_frame, n_points) = _independent(path)
    if n_points:
        assert rec.markers is not None
        assert rec.markers.rate_hz == pytest.approx(point_rate)
        assert rec.markers.positions_m.shape == xyz.shape
        # invalid samples agree exactly; valid ones to 1e-6 m
        np.testing.assert_array_equal(np.isnan(rec.markers.positions_m), np.isnan(xyz))
        assert np.nanmax(np.abs(rec.markers.positions_m - xyz), initial=0.0) < 1e-6
        # c3d's first_frame is 1-based, as in the file header: sample 0 is at (first - 1) / rate
        assert rec.markers.time_s[0] == pytest.approx((first_frame - 1) / point_rate)
        assert np.allclose(np.diff(rec.markers.time_s), 1 / point_rate)
    if analogs.size:
        assert rec.analogs is not None
        assert rec.analogs.rate_hz == pytest.approx(analog_rate)
        assert rec.analogs.data.shape == analogs.shape
        scale = np.maximum(np.abs(analogs), 1e-30)
        assert np.max(np.abs(rec.analogs.data - analogs) / scale) <= 1e-9
        assert rec.analogs.time_s[0] == pytest.approx((first_frame - 1) / point_rate)


def test_first_frame_offset_in_time(external: Path) -> None:
    # Qualisys.c3d starts at frame 705 (1-based) at 200 Hz: 3.52 s after the recording start.
    rec = C3DImporter().read(external / "kineticstoolkit" / "Qualisys.c3d", {})
    assert rec.markers.time_s[0] == pytest.approx(704 / 200)
    assert rec.analogs.time_s[0] == pytest.approx(704 / 200)
    assert rec.analogs.time_s[1] - rec.analogs.time_s[0] == pytest.approx(1 / 2000)


def test_duplicate_labels_made_unique(external: Path) -> None:
    rec = C3DImporter().read(external / "btk_testing" / "Gait.c3d", {})
    labels = rec.markers.labels
    assert len(set(labels)) == len(labels)
    assert "RKNE" in labels and "RKNE_2" in labels
    assert any("duplicate label 'RKNE'" in w for w in rec.warnings)


def test_analog_only_file(external: Path) -> None:
    rec = C3DImporter().read(external / "btk_testing" / "1123x01EMG.c3d", {})
    assert rec.markers is None
    assert rec.analogs.data.shape == (4564, 8)
    assert rec.analogs.rate_hz == 1000.0


def test_force_plate_channels_kept(external: Path) -> None:
    rec = C3DImporter().read(external / "btk_testing" / "Gait.c3d", {})
    assert {"F1X", "F1Y", "F1Z", "M1X"} <= set(rec.analogs.labels)
    assert rec.metadata["force_platform"]["TYPE"] == [4, 4]


def test_written_file_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    markers = rng.normal(size=(50, 2, 3))
    markers[10, 1] = np.nan
    analogs = rng.normal(size=(250, 3)) * 1e-3
    path = write_c3d(tmp_path / "t.c3d", markers_m=markers, marker_labels=["A", ""], analogs=analogs,
                     analog_labels=["E1", "E1", "E3"], analog_units=["V", "V", "V"], first_frame=21)
    rec = C3DImporter().read(path, {})
    assert np.nanmax(np.abs(rec.markers.positions_m - markers)) < 1e-6  # float32 storage
    assert np.isnan(rec.markers.positions_m[10, 1]).all()
    assert rec.markers.labels == ["A", "marker_2"]
    assert rec.analogs.labels == ["E1", "E1_2", "E3"]
    assert rec.markers.time_s[0] == pytest.approx(20 / 200)
    np.testing.assert_allclose(rec.analogs.data, analogs, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("fraction", [0.02, 0.5, 0.95])
def test_truncated_file_refused(tmp_path: Path, fraction: float) -> None:
    src = EXTERNAL / "pyomeca" / "markers_analogs.c3d"
    if not src.is_file():
        pytest.skip(f"shared data not available: {src}")
    data = src.read_bytes()
    bad = tmp_path / "cut.c3d"
    bad.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(SitstandError, match=r"cut\.c3d: (truncated C3D|not a)"):
        C3DImporter().read(bad, {})


def test_corrupt_and_missing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"this is not a c3d file at all" * 40)
    assert not C3DImporter().can_read(bad)
    with pytest.raises(SitstandError, match="bad.c3d"):
        C3DImporter().read(bad, {})
    with pytest.raises(SitstandError, match="file not found"):
        C3DImporter().read(tmp_path / "missing.c3d", {})


def test_corrupt_c3d_through_ingest_says_what_is_wrong(tmp_path: Path) -> None:
    from sitstand_cli.steps.ingest import ingest_file

    for name, data in (("text.c3d", b"hello, not a c3d\n" * 10), ("empty.c3d", b"")):
        bad = tmp_path / name
        bad.write_bytes(data)
        with pytest.raises(SitstandError, match=rf"{name}: not a (readable )?C3D file"):
            ingest_file(bad, tmp_path / "ds")


# -- the frames decoded with numpy, as ezc3d decodes them (issue 25) ---------------------------

def _patch_offsets(raw: bytearray, values: list[int]) -> None:
    """Set ANALOG:OFFSET (int16 values; ezc3d writes zeros) in a written file's bytes."""
    import struct

    i = raw.index(b"OFFSET")
    assert abs(struct.unpack("b", raw[i - 2:i - 1])[0]) == 6 and raw[i + 8] == 2  # name length; int16 type
    ndims = raw[i + 9]
    at = i + 10 + ndims
    struct.pack_into(f"<{len(values)}h", raw, at, *values)


def _whole_file_read(path: Path, monkeypatch: pytest.MonkeyPatch):
    import sitstand_c3d

    with monkeypatch.context() as mp:
        mp.setattr(sitstand_c3d, "_read_fast", lambda *a: None)
        return C3DImporter().read(path, {})


def test_fast_frames_equal_ezc3d_bit_for_bit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Analog offsets (negative too: ezc3d takes |OFFSET|), scales, GEN_SCALE ≠ 1 and residual
    words on which readers differ (NaN, −0.0, −inf as a float32) give, decoded with numpy, the
    same arrays to the last bit as ezc3d's whole-file read."""
    import ezc3d
    import struct

    import sitstand_c3d

    rng = np.random.default_rng(3)
    markers = rng.normal(0.0, 0.5, (40, 3, 3))
    markers[4, 1] = np.nan
    analogs = rng.normal(0.0, 1.0, (200, 4)) * 1e3
    base = write_c3d(tmp_path / "base.c3d", markers_m=markers, marker_labels=["a", "b", "c"],
                     analogs=analogs, analog_labels=list("wxyz"))
    c3d = ezc3d.c3d(str(base))
    c3d["parameters"]["ANALOG"]["SCALE"]["value"] = np.array([0.1, 0.00244140625, 3.3e-4, 1.7])
    c3d["parameters"]["ANALOG"]["GEN_SCALE"]["value"] = np.array([0.7])
    scaled = tmp_path / "scaled.c3d"
    c3d.write(str(scaled))
    start = (int(c3d["parameters"]["POINT"]["DATA_START"]["value"][0]) - 1) * 512
    raw = bytearray(scaled.read_bytes())
    _patch_offsets(raw, [-3, 5, 0, 2047])
    frame = (4 * 3 + 4 * 5) * 4  # 3 points, 4 channels × 5 samples per frame, 4-byte words
    patterns = sitstand_c3d._RESIDUAL_PROBES
    for j, (mask, residual) in enumerate(patterns):
        struct.pack_into("<hh", raw, start + (7 + 3 * j) * frame + 16 * (j % 3) + 12, mask, residual)
    path = tmp_path / "patched.c3d"
    path.write_bytes(bytes(raw))

    assert sitstand_c3d._read_fast(path, len(raw), sitstand_c3d._check_structure(path, len(raw))[0]) is not None, \
        "the installed ezc3d decodes the probe frames otherwise: the fast path is off"
    fast = C3DImporter().read(path, {})
    whole = _whole_file_read(path, monkeypatch)
    assert np.array_equal(fast.markers.positions_m, whole.markers.positions_m, equal_nan=True)
    j = patterns.index((0, -16512))  # the usual mark of a missing sample (−1.0): invalid for every reader
    assert np.isnan(whole.markers.positions_m[7 + 3 * j, j % 3]).all()
    assert np.isnan(whole.markers.positions_m[4, 1]).all()
    assert fast.analogs.data.tobytes() == whole.analogs.data.tobytes()
    assert not np.allclose(whole.analogs.data, analogs)  # the offsets, scales and GEN_SCALE did act
    assert fast.warnings == whole.warnings and fast.metadata == whole.metadata
    assert [e.time_s for e in fast.events] == [e.time_s for e in whole.events]


@pytest.mark.skipif(not C3D_FILES, reason="shared data not available: ../shared/data/external has no C3D files")
@pytest.mark.parametrize("path", C3D_FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_fast_read_equals_whole_file_read(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every shared recording reads the same (arrays bit for bit, labels, metadata, platforms)
    with or without the fast path; the files it does not take (DEC) are read whole as before."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fast = C3DImporter().read(path, {})
        whole = _whole_file_read(path, monkeypatch)
    for a, b in ((fast.markers, whole.markers), (fast.analogs, whole.analogs), (fast.model_outputs, whole.model_outputs)):
        assert (a is None) == (b is None)
        if a is not None:
            for name in a.__dataclass_fields__:
                x, y = getattr(a, name), getattr(b, name)
                assert np.array_equal(x, y, equal_nan=True) if isinstance(x, np.ndarray) else x == y, name
    assert fast.warnings == whole.warnings
    assert [(p.number, p.channels) for p in fast.platforms] == [(p.number, p.channels) for p in whole.platforms]
    for p, q in zip(fast.platforms, whole.platforms):
        assert np.array_equal(p.force_n, q.force_n, equal_nan=True) and np.array_equal(p.cop_m, q.cop_m, equal_nan=True)
