"""Shared fixtures. Real recordings live in ../shared/data beside the project; tests that need
them skip with a reason where that folder is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT_ROOT.parent / "shared" / "data"
EXTERNAL = SHARED_DATA / "external"
SAMPLE_DATA = PROJECT_ROOT / "sample_data"


def chromium() -> str | None:
    """The headless browser of the report tests (.ci/run installs Debian's chromium), or None."""
    import shutil

    return next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


def shared_file(relative: str) -> Path:
    """Path to a file under ../shared/data, or skip the test with the reason it is missing."""
    path = SHARED_DATA / relative
    if not path.exists():
        pytest.skip(f"shared data not available: {path} (tests with real recordings need ../shared/data)")
    return path


@pytest.fixture
def external() -> Path:
    """The folder of real recordings from other labs (skips when absent)."""
    if not EXTERNAL.is_dir():
        pytest.skip(f"shared data not available: {EXTERNAL}")
    return EXTERNAL


def write_c3d(path: Path, *, markers_m=None, marker_labels=(), point_rate=200.0,
              analogs=None, analog_labels=(), analog_rate=1000.0, analog_units=None,
              first_frame: int = 1) -> Path:
    """Write a small C3D with ezc3d (markers in mm, float format) for test fixtures.

    ``markers_m`` is (T, M, 3) in metres (NaN = invalid); ``analogs`` is (T * n, C) with
    n = analog_rate / point_rate samples per frame.
    """
    import ezc3d
    import numpy as np

    c3d = ezc3d.c3d()
    n_frames = markers_m.shape[0] if markers_m is not None else analogs.shape[0] * point_rate // analog_rate
    c3d["parameters"]["POINT"]["RATE"]["value"] = [point_rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(marker_labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c3d["parameters"]["ANALOG"]["RATE"]["value"] = [analog_rate]
    c3d["parameters"]["ANALOG"]["LABELS"]["value"] = list(analog_labels)
    if analog_units is not None:
        c3d["parameters"]["ANALOG"]["UNITS"]["value"] = list(analog_units)
    if markers_m is not None:
        pts = np.ones((4, markers_m.shape[1], markers_m.shape[0]))
        pts[:3] = markers_m.transpose(2, 1, 0) * 1000.0
        c3d["data"]["points"] = pts
        c3d["data"]["meta_points"]["residuals"] = np.where(
            np.isnan(markers_m).any(axis=2).T[None], -1.0, 0.0)
        c3d["data"]["meta_points"]["camera_masks"] = np.zeros((7, markers_m.shape[1], markers_m.shape[0]), dtype=bool)
    else:
        c3d["data"]["points"] = np.zeros((4, 0, int(n_frames)))
    if analogs is not None:
        c3d["data"]["analogs"] = np.asarray(analogs, float).T[None]
    c3d["header"]["points"]["first_frame"] = first_frame - 1
    c3d.write(str(path))
    return path


@pytest.fixture(scope="session")
def sample_chain(tmp_path_factory) -> Path:
    """The whole chain (default parameters, no report) on sample_data/synth01, run once."""
    import warnings

    from sitstand_cli.chain import ChainOptions, run_subject

    out = tmp_path_factory.mktemp("sample_chain")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        outcome = run_subject(SAMPLE_DATA / "synth01", out, ChainOptions(report=False))
    assert outcome.ok, outcome.error
    return Path(outcome.dataset)
