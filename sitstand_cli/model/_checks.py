"""Input checks shared by the body model and the muscle model."""

from __future__ import annotations

import numpy as np

from sitstand_cli.errors import SitstandError


def as_states(x, name: str, width: int = 4) -> np.ndarray:
    """(T, width) float array from (T, width) or (width,); non-finite → SitstandError."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != width:
        raise SitstandError(f"{name} must have shape (T, {width}) or ({width},), got {np.shape(x)}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise SitstandError(
            f"{name} has non-finite values (first at sample {bad[0]}, column {bad[1]}); "
            "fill or drop gaps before the dynamics"
        )
    return a
