"""Shared fixtures. Real recordings live in ../shared/data beside the project; tests that need
them skip with a reason where that folder is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT_ROOT.parent / "shared" / "data"
EXTERNAL = SHARED_DATA / "external"
SAMPLE_DATA = PROJECT_ROOT / "sample_data"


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
