"""Tests of sitstand_cli.signals.filters against analytic responses and an independent package."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from conftest import shared_file
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.signals.filters import (
    EmgFilterParams,
    butter_sos,
    cutoff_correction,
    filter_emg,
    filter_force,
    filter_markers,
    highpass,
    lowpass,
    mvc_from_recordings,
    normalise_mvc,
)


def steady_amplitude(y: np.ndarray, t: np.ndarray, f_hz: float) -> float:
    """Least-squares amplitude of a sine at f_hz over the central half of y (no edge effects)."""
    n = y.size
    sl = slice(n // 4, 3 * n // 4)
    a = np.column_stack([np.sin(2 * np.pi * f_hz * t[sl]), np.cos(2 * np.pi * f_hz * t[sl])])
    coef, *_ = np.linalg.lstsq(a, y[sl], rcond=None)
    return float(np.hypot(*coef))


def pair_gain(sos: np.ndarray, f_hz: float, rate_hz: float) -> float:
    """Amplitude gain of the forward–backward pair: |H(f)|² of one pass."""
    _, h = signal.sosfreqz(sos, worN=[f_hz], fs=rate_hz)
    return float(np.abs(h[0]) ** 2)


CASES = [
    # (kind, cutoff_hz, rate_hz): the SPEC's filters at the paper's rates
    ("lowpass", 10.0, 200.0),    # markers
    ("lowpass", 20.0, 64.0),     # force, close to Nyquist
    ("highpass", 10.0, 1000.0),  # EMG high-pass
    ("lowpass", 200.0, 1000.0),  # EMG low-pass
]


@pytest.mark.parametrize("kind,fc,rate", CASES)
def test_sine_gain_matches_design_squared(kind, fc, rate):
    t = np.arange(int(20 * rate)) / rate
    fn = lowpass if kind == "lowpass" else highpass
    sos = butter_sos(fc, rate, 2, kind)
    for f in (0.5 * fc, fc, 2.0 * fc):
        if f >= rate / 2:
            continue
        y = fn(np.sin(2 * np.pi * f * t), rate, fc, 2)
        measured = steady_amplitude(y, t, f)
        assert measured == pytest.approx(pair_gain(sos, f, rate), abs=1e-3)
    # the zero-phase pair has exactly half amplitude (−6 dB) at the cut-off
    y = fn(np.sin(2 * np.pi * fc * t), rate, fc, 2)
    assert steady_amplitude(y, t, fc) == pytest.approx(0.5, abs=1e-3)


@pytest.mark.parametrize("kind,fc,rate", CASES)
def test_corrected_cutoff_gives_minus_3db_for_the_pair(kind, fc, rate):
    t = np.arange(int(20 * rate)) / rate
    fn = lowpass if kind == "lowpass" else highpass
    y = fn(np.sin(2 * np.pi * fc * t), rate, fc, 2, correct_cutoff=True)
    assert steady_amplitude(y, t, fc) == pytest.approx(1 / np.sqrt(2), abs=1e-3)
    assert cutoff_correction(2) == pytest.approx(0.8022, abs=1e-4)


def test_zero_phase_no_lag():
    rate = 200.0
    t = np.arange(4000) / rate
    rng = np.random.default_rng(1)
    x = np.convolve(rng.standard_normal(t.size), np.ones(5) / 5, mode="same")
    y = lowpass(x, rate, 10.0, 2)
    xc = signal.correlate(y - y.mean(), x - x.mean(), mode="full")
    assert np.argmax(xc) - (x.size - 1) == 0
    pulse = np.exp(-0.5 * ((t - 10.0) / 0.05) ** 2)
    yp = lowpass(pulse, rate, 10.0, 2)
    assert np.argmax(yp) == np.argmax(pulse)


def test_cutoff_above_nyquist_names_the_option():
    x = np.zeros((1000, 2))
    with pytest.raises(SitstandError, match="lowpass_hz"):
        filter_emg(x, 300.0, EmgFilterParams(lowpass_hz=200.0))
    with pytest.raises(SitstandError, match="envelope_hz"):
        filter_emg(x, 1000.0, EmgFilterParams(envelope_hz=600.0))
    with pytest.raises(SitstandError, match="cutoff_hz"):
        filter_force(np.zeros((100, 4)), 64.0, cutoff_hz=32.0)
    # 20 Hz at 64 Hz is a valid design (0.625 of Nyquist)
    filter_force(np.zeros((100, 4)), 64.0, cutoff_hz=20.0)


def test_filter_emg_paper_chain_of_a_sine_is_its_rectified_gain():
    rate, f = 1000.0, 50.0  # 20 samples per period: the peaks fall on samples
    t = np.arange(20000) / rate
    x = np.stack([np.sin(2 * np.pi * f * t), 2 * np.sin(2 * np.pi * f * t)], axis=1)
    y = filter_emg(x, rate, EmgFilterParams.paper())
    g = pair_gain(butter_sos(10.0, rate, 2, "highpass"), f, rate) * pair_gain(butter_sos(200.0, rate, 2, "lowpass"), f, rate)
    mid = slice(5000, 15000)
    assert np.all(y >= 0)
    assert y[mid, 0].max() == pytest.approx(g, rel=1e-3)
    assert y[mid, 1].max() == pytest.approx(2 * g, rel=1e-3)
    # default envelope (10 Hz, unit DC gain): the mean of the rectified sine (≈ 2/π of its
    # amplitude; exactly the mean of the sampled |sin| times the band-pass gain)
    ye = filter_emg(x, rate)
    assert ye[mid, 0].mean() == pytest.approx(np.abs(x[mid, 0]).mean() * g, rel=1e-4)
    assert np.ptp(ye[mid, 0]) < 0.02 * g  # the 100 Hz ripple is gone
    assert EmgFilterParams().envelope_hz == 10.0 and EmgFilterParams.paper().envelope_hz is None


def test_mvc_normalisation():
    a = np.array([[1.0, 2.0], [3.0, 1.0]])
    b = np.array([[2.0, 8.0]])
    mvc = mvc_from_recordings([a, b])
    np.testing.assert_array_equal(mvc, [3.0, 8.0])
    np.testing.assert_allclose(normalise_mvc(a, mvc), [[1 / 3, 0.25], [1.0, 0.125]])
    with pytest.raises(SitstandError, match="channels \\[1\\]"):
        normalise_mvc(a, [1.0, 0.0])
    with pytest.raises(SitstandError, match="one per EMG channel"):
        normalise_mvc(a, [1.0])


# ------------------------------------------------------------------------------------ markers


def smooth_markers(rate=200.0, n=2000):
    t = np.arange(n) / rate
    base = np.stack([np.sin(2 * np.pi * 0.5 * t), np.cos(2 * np.pi * 0.3 * t), 0.5 * t / t[-1]], axis=1)
    return t, np.stack([base, base + 1.0, 2 * base], axis=1)  # (T, 3, 3)


def test_filter_markers_fills_short_gaps_and_reports():
    rate = 200.0
    t, x = smooth_markers(rate)
    ref, gaps0 = filter_markers(x, rate)
    assert gaps0 == []
    y = x.copy()
    y[500:510, 1, :] = np.nan          # 50 ms: filled
    y[1000:1060, 2, 0] = np.nan        # 300 ms, one coordinate missing: stays NaN
    with pytest.warns(SitstandWarning, match="left as NaN"):
        out, gaps = filter_markers(y, rate, max_gap_s=0.1, t0_s=2.0)
    by_marker = {g.marker: g for g in gaps}
    assert by_marker[1].filled and by_marker[1].start_s == pytest.approx(2.0 + 500 / rate)
    assert by_marker[1].duration_s == pytest.approx(0.05)
    assert not by_marker[2].filled and by_marker[2].note == "longer than max_gap_s"
    assert by_marker[2].duration_s == pytest.approx(0.3)
    # filled gap: the cubic spline of a smooth signal is nearly exact
    assert np.max(np.abs(out[:, 1] - ref[:, 1])) < 1e-5
    # long gap: all three coordinates NaN, the runs on either side filtered separately
    assert np.all(np.isnan(out[1000:1060, 2])) and np.all(np.isfinite(out[:1000, 2]))
    assert np.max(np.abs(out[200:900, 2] - ref[200:900, 2])) < 1e-3
    # untouched marker identical to the clean result
    np.testing.assert_array_equal(out[:, 0], ref[:, 0])


def test_filter_markers_edge_gap_and_short_run():
    rate = 200.0
    t, x = smooth_markers(rate)
    y = x.copy()
    y[:5, 0] = np.nan                  # leading gap: not extrapolated
    y[300:700, 1] = np.nan
    y[705:1500, 1] = np.nan            # leaves a 5-sample run between long gaps: too short
    with pytest.warns(SitstandWarning):
        out, gaps = filter_markers(y, rate, max_gap_s=0.1)
    notes = {(g.marker, g.note) for g in gaps}
    assert (0, "at the recording edge") in notes
    assert (1, "valid run too short to filter") in notes
    assert np.all(np.isnan(out[:5, 0])) and np.all(np.isnan(out[700:705, 1]))
    # warn_gaps=False (the filter step, which reports the gaps per marker): silent, the same result
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        quiet, quiet_gaps = filter_markers(y, rate, max_gap_s=0.1, warn_gaps=False)
    np.testing.assert_array_equal(quiet, out)
    assert quiet_gaps == gaps


def test_filter_force_nan_runs():
    rate = 64.0
    t = np.arange(640) / rate
    f = np.stack([100 + 10 * np.sin(2 * np.pi * t), np.ones_like(t)], axis=1)
    f[300:310, 0] = np.nan
    out = filter_force(f, rate)
    assert np.all(np.isnan(out[300:310])) and np.all(np.isfinite(out[:300]))
    np.testing.assert_allclose(out[:250, 1], 1.0, atol=1e-12)


# --------------------------------------------------------------------- musclesyneRgies agreement


def _r_filtfilt(b, a, x):
    """R signal::filtfilt as documented in its source: zero initial state, zero padding at the
    end only (2·max(len(a), len(b)) zeros), forward then backward. Only to explain the
    difference; the project uses scipy's sosfiltfilt (odd extension + steady-state initial
    conditions)."""
    n = 2 * max(len(a), len(b))
    y = signal.lfilter(b, a, np.concatenate([x, np.zeros((n, x.shape[1]))]), axis=0)
    return signal.lfilter(b, a, y[::-1], axis=0)[::-1][: len(x)]


def _musclesynergies_post(x):
    """filtEMG's tail (values ≤ 0 → smallest positive value of the whole matrix, minus each
    channel's minimum, divided by its maximum)."""
    x = x.copy()
    x[x <= 0] = x[x > 0].min()
    x = x - x.min(axis=0)
    return x / x.max(axis=0)


def _norm_emg(time_s, x, cycles):
    """normEMG(trim=TRUE, cy_max=3, cycle_div=c(100, 100)): drop the first and last cycle; each
    stance (touchdown → lift-off) and swing (lift-off → next touchdown) to 100 points by linear
    interpolation over its samples."""
    cy = cycles[1:-1]
    out = []
    for j in range(3):
        i1 = int(np.nonzero(time_s >= cy[j, 0])[0][0])
        i2 = int(np.nonzero(time_s >= cy[j, 1])[0][0]) - 1
        i3 = int(np.nonzero(time_s >= cy[j + 1, 0])[0][0]) - 1
        for a, b in ((i1, i2), (i2 + 1, i3)):
            seg = x[a:b + 1]
            xi = np.linspace(0, seg.shape[0] - 1, 100)
            out.append(np.stack([np.interp(xi, np.arange(seg.shape[0]), seg[:, c]) for c in range(x.shape[1])], axis=1))
    return np.concatenate(out)


def test_musclesynergies_filtemg_normemg_reproduced():
    raw = pd.read_csv(shared_file("external/musclesyneRgies/RAW_DATA_ID0012_TW_01_emg.csv"))
    cycles = pd.read_csv(shared_file("external/musclesyneRgies/RAW_DATA_ID0012_TW_01_cycles.csv")).to_numpy(float)
    ref = pd.read_csv(shared_file("external/musclesyneRgies/FILT_EMG_ID0012_TW_01.csv")).to_numpy(float)[:, 1:]
    t = raw["time"].to_numpy(float)
    x = raw.to_numpy(float)[:, 1:]
    rate = round(1 / np.mean(np.diff(t)))
    assert rate == 1000 and x.shape[1] == 13 and ref.shape == (600, 13)

    # musclesyneRgies filtEMG defaults: demean, HP 50 Hz 4th order, full-wave, LP 20 Hz 4th order
    params = EmgFilterParams(highpass_hz=50.0, lowpass_hz=None, order=4, envelope_hz=20.0, envelope_order=4)
    ours = _norm_emg(t, _musclesynergies_post(filter_emg(x, rate, params)), cycles)
    r = np.array([np.corrcoef(ours[:, c], ref[:, c])[0, 1] for c in range(13)])
    rms_pct = 100 * np.sqrt(np.mean((ours - ref) ** 2, axis=0)) / ref.max(axis=0)
    assert r.min() > 0.9999
    assert rms_pct.max() < 1.5      # measured 1.20 % (RF); median 0.002 %
    assert np.median(rms_pct) < 0.01

    # the residual is R's filtfilt edge handling (it moves the channel minima that filtEMG
    # subtracts): emulating it reproduces the package to round-off
    xd = x - x.mean(axis=0)
    b, a = signal.butter(4, 50 / 500, "high")
    y = np.abs(_r_filtfilt(b, a, xd))
    b, a = signal.butter(4, 20 / 500, "low")
    y = _r_filtfilt(b, a, y)
    r_like = _norm_emg(t, _musclesynergies_post(y), cycles)
    np.testing.assert_allclose(r_like, ref, atol=1e-9)


@pytest.mark.parametrize("channels", [2, 3, 5, 13])
def test_filter_emg_on_threads_is_one_thread_bit_for_bit(channels, monkeypatch):
    """A recording's channels in blocks on the compute threads (issue 25): the same numbers bit
    for bit as all channels in one call (blocks of ≥ 2 channels; channel offsets differ, so the
    mean removal matters)."""
    from sitstand_cli import parallel

    rng = np.random.default_rng(channels)
    x = rng.normal(0, 1e-4, (6001, channels)) + rng.normal(0, 1e-3, channels)
    monkeypatch.setattr(parallel, "compute_threads", lambda: 1)
    one = filter_emg(x, 1000.0)
    for threads in (2, 3):
        monkeypatch.setattr(parallel, "compute_threads", lambda n=threads: n)
        np.testing.assert_array_equal(filter_emg(x, 1000.0), one)
    assert one.shape == x.shape and (one >= 0).all()


def test_filter_markers_on_threads_is_one_thread_bit_for_bit(monkeypatch):
    """The gap-free markers' block split among the compute threads (issue 25): the same numbers
    bit for bit, gaps and their reports too."""
    from sitstand_cli import parallel

    rng = np.random.default_rng(5)
    pos = np.cumsum(rng.normal(0, 1e-3, (3000, 7, 3)), axis=0)
    pos[100:110, 2] = np.nan  # one marker with a filled gap, filtered on its own
    monkeypatch.setattr(parallel, "compute_threads", lambda: 1)
    one, gaps = filter_markers(pos, 200.0)
    for threads in (2, 3):
        monkeypatch.setattr(parallel, "compute_threads", lambda n=threads: n)
        out, g = filter_markers(pos, 200.0)
        np.testing.assert_array_equal(out, one)
        assert g == gaps
    assert np.isfinite(one).all() and len(gaps) == 1 and gaps[0].filled
