"""The CSV importer: documented layouts, detection, sampling checks, and Vicon's export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import shared_file
from sitstand_cli.errors import SitstandError
from sitstand_c3d import C3DImporter
from sitstand_csv import CSVImporter


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_generic_with_time_and_units(tmp_path: Path) -> None:
    t = np.arange(64) / 64
    rows = "\n".join(f"{a:.9f},{np.sin(a):.9f},{2 * a:.9f}" for a in t)
    rec = CSVImporter().read(_write(tmp_path / "f.csv", "time,Seat_Fz [N],Foot_Fz (N)\n" + rows), {})
    assert rec.analogs.labels == ["Seat_Fz", "Foot_Fz"]
    assert rec.analogs.units == ["N", "N"]
    assert rec.analogs.rate_hz == pytest.approx(64.0, rel=1e-6)
    np.testing.assert_allclose(rec.analogs.channel("Foot_Fz"), 2 * t, atol=1e-8)


def test_semicolon_and_decimal_comma(tmp_path: Path) -> None:
    text = "time;EMG1;EMG2\n0,000;1,5;-2,25\n0,001;1,0;3,5\n0,002;0,5;4,0\n"
    rec = CSVImporter().read(_write(tmp_path / "e.csv", text), {"units": {"EMG1": "mV"}})
    assert rec.metadata["delimiter"] == ";" and rec.metadata["decimal"] == ","
    np.testing.assert_allclose(rec.analogs.data[:, 1], [-2.25, 3.5, 4.0])
    assert rec.analogs.units == ["mV", ""]
    assert rec.analogs.rate_hz == pytest.approx(1000.0)


def test_tab_delimited_without_time_needs_rate(tmp_path: Path) -> None:
    path = _write(tmp_path / "e.tsv", "A\tB\n1\t2\n3\t4\n5\t6\n")
    with pytest.raises(SitstandError, match="no time column.*rate_hz"):
        CSVImporter().read(path, {})
    rec = CSVImporter().read(path, {"rate_hz": 100.0})
    np.testing.assert_allclose(rec.analogs.time_s, [0.0, 0.01, 0.02])


def test_rate_contradicting_time_column(tmp_path: Path) -> None:
    path = _write(tmp_path / "f.csv", "time,a\n0,1\n0.01,2\n0.02,3\n")
    with pytest.raises(SitstandError, match="100 Hz but the subject file says rate_hz = 64"):
        CSVImporter().read(path, {"rate_hz": 64})


@pytest.mark.parametrize("times, word", [("0,0.01,0.01,0.03", "repeated"), ("0,0.02,0.01,0.03", "decreasing")])
def test_non_monotonic_time(tmp_path: Path, times: str, word: str) -> None:
    rows = "\n".join(f"{t},1" for t in times.split(","))
    with pytest.raises(SitstandError, match=rf"f\.csv: time column line \d+: {word} time"):
        CSVImporter().read(_write(tmp_path / "f.csv", "time,a\n" + rows), {})


def test_non_numeric_cell_named(tmp_path: Path) -> None:
    with pytest.raises(SitstandError, match=r"column 'a' line 3: expected a number, found 'oops'"):
        CSVImporter().read(_write(tmp_path / "f.csv", "time,a\n0,1\n0.01,oops\n0.02,3\n"), {})


def test_irregular_sampling_refused_then_resampled() -> None:
    path = shared_file("external/kineticstoolkit/emg_biceps_brachii.csv")
    with pytest.raises(SitstandError, match=r"irregular sampling: intervals vary by up to \d+\.\d %"):
        CSVImporter().read(path, {})
    rec = CSVImporter().read(path, {"resample": True})
    dt = np.diff(rec.analogs.time_s)
    assert np.ptp(dt) < 1e-9
    assert rec.analogs.rate_hz == pytest.approx(1923, rel=0.01)
    assert any("resampled" in w for w in rec.warnings)


def test_vicon_export_equals_c3d() -> None:
    """Vicon's CSV export of a trial equals its C3D to the export's rounding (0.005 mm, 5e-7 V)."""
    markers_csv = shared_file("external/pyomeca/markers.csv")
    analogs_csv = shared_file("external/pyomeca/analogs.csv")
    c3d = C3DImporter().read(shared_file("external/pyomeca/markers_analogs.c3d"), {})
    m = CSVImporter().read(markers_csv, {}).markers
    assert m.labels == c3d.markers.labels
    assert m.rate_hz == c3d.markers.rate_hz
    np.testing.assert_array_equal(np.isnan(m.positions_m), np.isnan(c3d.markers.positions_m))
    assert np.nanmax(np.abs(m.positions_m - c3d.markers.positions_m)) <= 5.0e-6 + 1e-9
    np.testing.assert_allclose(m.time_s, c3d.markers.time_s, atol=1e-12)

    a = CSVImporter().read(analogs_csv, {}).analogs
    # The export names channels by their last label part ("EMG1"); the C3D by "device.channel".
    index = {label.split(".")[-1]: j for j, label in enumerate(c3d.analogs.labels)}
    cols = [index[label] for label in a.labels]
    assert a.rate_hz == c3d.analogs.rate_hz == 2000.0
    assert np.max(np.abs(a.data - c3d.analogs.data[:, cols])) <= 5.0e-7 + 1e-12
    np.testing.assert_allclose(a.time_s, c3d.analogs.time_s, atol=1e-9)


def test_real_chair_csv() -> None:
    rec = CSVImporter().read(shared_file("external/eurobench_pi_bench/subject_01_5sts_chair_raw_01.csv"), {})
    assert rec.analogs.rate_hz == pytest.approx(127.95, abs=0.01)
    assert "Fz_seat" in rec.analogs.labels


def test_truncated_vicon_fixture_refused() -> None:
    # markers.trc of pyomeca is a truncated, comma-separated fixture: not a layout we read.
    path = shared_file("external/pyomeca/markers.trc")
    with pytest.raises(SitstandError, match="markers.trc"):
        CSVImporter().read(path, {})


def test_empty_and_binary(tmp_path: Path) -> None:
    with pytest.raises(SitstandError, match="empty"):
        CSVImporter().read(_write(tmp_path / "e.csv", "   \n"), {})
    (tmp_path / "b.csv").write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(SitstandError, match="b.csv"):
        CSVImporter().read(tmp_path / "b.csv", {})


@pytest.mark.parametrize("options, message", [
    ({"rate_hz": "abc"}, r"option 'rate_hz' = 'abc': expected int or float"),
    ({"units": 5}, r"option 'units' = 5: expected dict"),
    ({"resample": "false"}, r"option 'resample' = 'false': expected bool"),
    ({"foo": 1}, r"unknown option 'foo' for the 'csv' importer"),
    ({"rate_hz": -3}, r"option 'rate_hz' = -3: expected a positive number"),
])
def test_bad_options_named(tmp_path: Path, options: dict, message: str) -> None:
    path = _write(tmp_path / "f.csv", "time,a\n0,1\n0.01,2\n")
    with pytest.raises(SitstandError, match=message):
        CSVImporter().read(path, options)


def test_c3d_importer_takes_no_options(tmp_path: Path) -> None:
    with pytest.raises(SitstandError, match=r"unknown option 'rate_hz' for the 'c3d' importer \(options: none\)"):
        C3DImporter().read(tmp_path / "x.c3d", {"rate_hz": 5})
