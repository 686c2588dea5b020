"""The muscle drive: planted synergies W, their activation coefficients C (smooth trapezoids tied
to each repetition's phases), band-limited noise carriers and the SPEC §2 chain's gain
(:func:`paper_chain_gain`)."""

from __future__ import annotations

import numpy as np
from scipy import signal

from sitstand_cli.constants import MUSCLES
from sitstand_cli.errors import SitstandError

from ._common import EMG_RATE_HZ, WINDOW_HALF_S, _smoothstep


# ============================================================================================
# planted synergies and EMG


#: Planted synergy weights before normalisation (paper §3.2, §4): rows MUSCLES, columns
#: 1 trunk flexion (RA, IL, TA), 2 seat-off (TA, RF, VAS onset), 3 extension (VAS, GMA, ES,
#: BFL), 4 deceleration / standing balance (SOL, GAS).
_W0 = {
    #        syn1  syn2  syn3  syn4
    "TA":  (0.45, 1.00, 0.10, 0.15),
    "GAS": (0.00, 0.05, 0.15, 0.70),
    "SOL": (0.00, 0.00, 0.20, 1.00),
    "RF":  (0.25, 0.55, 0.35, 0.00),
    "VAS": (0.05, 0.45, 1.00, 0.10),
    "BFL": (0.00, 0.05, 0.55, 0.15),
    "BFS": (0.00, 0.05, 0.30, 0.10),
    "GMA": (0.00, 0.10, 0.80, 0.05),
    "SAR": (0.20, 0.20, 0.10, 0.00),
    "RA":  (1.00, 0.15, 0.00, 0.00),
    "ES":  (0.05, 0.15, 0.75, 0.30),
    "LD":  (0.10, 0.05, 0.20, 0.10),
    "IL":  (0.60, 0.25, 0.05, 0.00),
}


def planted_synergies(n_synergies: int = 4, rng: np.random.Generator | None = None, jitter: float = 0.1) -> np.ndarray:
    """W (13 × n_synergies), non-negative, unit-length columns: the first ``n_synergies`` of the
    paper-like set above, each non-zero weight scaled by (1 + jitter·N(0, 1)) (clipped ≥ 0)."""
    if n_synergies not in range(1, 5):
        raise SitstandError(f"n_synergies must be 1..4 (the planted paper-like set), got {n_synergies!r}")
    W = np.array([_W0[m] for m in MUSCLES])[:, :n_synergies]
    if rng is not None and jitter > 0:
        W = W * np.clip(1.0 + jitter * rng.standard_normal(W.shape), 0.2, None)
    return W / np.linalg.norm(W, axis=0)


def _trapezoid(t: np.ndarray, onset: float, p0: float, p1: float, offset: float, height: float) -> np.ndarray:
    """Smooth trapezoid: 0 before onset, smooth-step up to ``height`` at p0, plateau to p1,
    smooth-step down to 0 at offset."""
    up = _smoothstep((t - onset) / max(p0 - onset, 1e-6))[0]
    down = _smoothstep((t - p1) / max(offset - p1, 1e-6))[0]
    return height * (up - down)


def _synergy_coefficients(tw: np.ndarray, phases: np.ndarray, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """C (n × len(tw)) on the window grid ``tw`` (s from the window start) for window-relative
    phase starts ``phases`` (4,), and the trapezoid parameters (n × 5: onset, plateau start,
    plateau end, offset, height) — each tied to the repetition's phases."""
    p1, p2, p3, p4 = phases
    j = lambda sd: float(rng.normal(0.0, sd))  # noqa: E731
    rows = [
        (p1 - 0.20 + j(0.02), p1 + 0.05, p1 + 0.35 + j(0.03), p2 - 0.05, 0.40),  # trunk flexion
        (p2 - 0.35 + j(0.02), p2 - 0.10, p2 + 0.08 + j(0.02), p3 - 0.05, 0.45),  # seat-off
        (p2 - 0.05 + j(0.02), p2 + 0.15, p3 + 0.12 + j(0.02), p4 + 0.05, 0.45),  # extension
        (p3 + 0.02 + j(0.02), p4 - 0.05, p4 + 0.10, min(p4 + 0.25, 2.0 * WINDOW_HALF_S - 0.01), 0.35),  # balance
    ][:n]
    pars = []
    for on, a, b, off, hgt in rows:
        on = max(on, 0.0)
        a, b = max(a, on + 0.03), max(b, a + 0.02)
        off = min(max(off, b + 0.05), 2.0 * WINDOW_HALF_S)
        pars.append((on, a, b, off, hgt * (1.0 + 0.15 * rng.standard_normal())))
    pars = np.array(pars)
    C = np.stack([_trapezoid(tw, *p) for p in pars])
    return np.clip(C, 0.0, None), pars


def _bandlimited_noise(rng: np.random.Generator, n: int, fs: float, lo_hz: float, hi_hz: float, channels: int) -> np.ndarray:
    """Unit-variance Gaussian noise band-limited to [lo, hi] Hz (4th-order Butterworth, zero
    phase), (channels, n)."""
    sos = signal.butter(4, [lo_hz, hi_hz], btype="bandpass", fs=fs, output="sos")
    x = signal.sosfiltfilt(sos, rng.standard_normal((channels, n + 2000)), axis=1)[:, 1000:-1000]
    return x / x.std(axis=1, keepdims=True)


def paper_chain_gain(fs: float = EMG_RATE_HZ, carrier_hz: tuple[float, float] = (20.0, 450.0)) -> float:
    """Standard deviation of the SPEC §2 band-pass (2nd-order Butterworth 10–200 Hz, zero
    phase) output for a unit-variance carrier band-limited to ``carrier_hz`` — computed from the
    filters' frequency responses (so mean |filtered| = gain·√(2/π) per unit carrier SD)."""
    f = np.linspace(0.0, fs / 2, 200001)
    sos_c = signal.butter(4, list(carrier_hz), btype="bandpass", fs=fs, output="sos")
    hp = signal.butter(2, 10.0, btype="highpass", fs=fs, output="sos")
    lp = signal.butter(2, 200.0, btype="lowpass", fs=fs, output="sos")
    hc = np.abs(signal.sosfreqz(sos_c, worN=f, fs=fs)[1]) ** 4  # zero phase: |H|² in amplitude
    hs = (np.abs(signal.sosfreqz(hp, worN=f, fs=fs)[1]) * np.abs(signal.sosfreqz(lp, worN=f, fs=fs)[1])) ** 4
    return float(np.sqrt(np.trapezoid(hc * hs, f) / np.trapezoid(hc, f)))
