"""Tests of sitstand_cli.signals.phases: analytic events, bad input and real five-times sit-to-stand."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from conftest import shared_file
from sitstand_cli.errors import SitstandError, SitstandWarning
from sitstand_cli.signals.filters import filter_force
from sitstand_cli.signals.phases import (
    DEFAULT_GRIDS,
    find_phases,
    find_seat_contacts,
    find_seat_offs,
    resample_window,
    segment_recording,
    summarise,
    tare_seat,
    unloaded_level,
)

SLOPE_N_S = 4000.0   # seat force ramps, N/s
SEATED_N = 400.0


def seat_force(t, seat_offs, sit_downs, offset_n=0.0):
    """Piecewise-linear seat force: SEATED_N while seated, 0 standing. Unloading: a fast ramp
    (SLOPE_N_S) down to 20 N, then 200 N/s to 0, crossing 5 N exactly at the seat-off with at
    least one 64 Hz sample either side on the same line (so linear interpolation is exact);
    loading mirrors it around each sit-down."""
    fast = (SEATED_N - 20.0) / SLOPE_N_S
    knots_t, knots_f = [t[0]], [SEATED_N]
    for s, d in zip(seat_offs, sit_downs):
        knots_t += [s - 0.075 - fast, s - 0.075, s + 0.025, d - 0.025, d + 0.075, d + 0.075 + fast]
        knots_f += [SEATED_N, 20.0, 0.0, 0.0, 20.0, SEATED_N]
    knots_t.append(t[-1])
    knots_f.append(SEATED_N)
    return np.interp(t, knots_t, knots_f) + offset_n


# analytic kinematic signals around each seat-off s (window time = t − (s − 1)):
#   vx = 0.5 exp(−((t − (s − 0.4)) / 0.35)²)     rises through 0.2 m/s at s − 0.4 − 0.35 √ln 2.5
#   knee_x = 0.1 + 0.05 exp(−((t − (s + 0.42)) / 0.3)²)   maximum at s + 0.42
#   vz = 0.6 sin(π (t − (s − 0.2)) / 0.9) on [s − 0.2, s + 1.6]   falls through 0 at s + 0.7
P1_WINDOW = 1.0 - 0.4 - 0.35 * np.sqrt(np.log(2.5))
P3_WINDOW, P4_WINDOW = 1.42, 1.70


def kin_signals(t, seat_offs):
    vx = np.zeros_like(t)
    kx = np.full_like(t, 0.1)
    vz = np.zeros_like(t)
    for s in seat_offs:
        vx += 0.5 * np.exp(-(((t - (s - 0.4)) / 0.35) ** 2))
        kx += 0.05 * np.exp(-(((t - (s + 0.42)) / 0.3) ** 2))
        m = (t >= s - 0.2) & (t <= s + 1.6)
        vz[m] += 0.6 * np.sin(np.pi * (t[m] - (s - 0.2)) / 0.9)
    return vx, vz, kx


SEAT_OFFS = np.array([3.0131, 9.2047, 15.5003, 21.7771])
SIT_DOWNS = SEAT_OFFS + 3.1


def recording(force_rate=64.0, kin_rate=200.0, duration_s=27.0):
    tf = np.arange(int(duration_s * force_rate)) / force_rate
    tk = np.arange(int(duration_s * kin_rate)) / kin_rate + 0.0037  # not aligned with the force
    return tf, seat_force(tf, SEAT_OFFS, SIT_DOWNS), tk, *kin_signals(tk, SEAT_OFFS)


def test_phases_of_analytic_signals_recovered_within_1ms():
    tf, fz, tk, vx, vz, kx = recording()
    so = find_seat_offs(tf, fz)
    np.testing.assert_allclose(so, SEAT_OFFS, atol=1e-6)
    table = find_phases(so, tk, vx, vz, kx)
    assert not table["dropped"].any()
    np.testing.assert_allclose(table["phase1_s"], P1_WINDOW, atol=1e-3)
    np.testing.assert_allclose(table["phase2_s"], 1.0, atol=1e-12)
    np.testing.assert_allclose(table["phase3_s"], P3_WINDOW, atol=1e-3)
    np.testing.assert_allclose(table["phase4_s"], P4_WINDOW, atol=1e-3)
    np.testing.assert_allclose(table["window_start_s"], SEAT_OFFS - 1.0, atol=1e-6)


def test_tare_modes():
    tf, fz, *_ = recording()
    raw = fz + 37.5  # an unloaded seat reading 37.5 N
    tared, level = tare_seat(raw, tf, "auto")
    assert level == pytest.approx(37.5, abs=1e-9)
    np.testing.assert_allclose(find_seat_offs(tf, tared), SEAT_OFFS, atol=1e-6)
    empty = 37.5 + np.random.default_rng(0).normal(0, 0.5, 500)
    tared, level = tare_seat(raw, tf, "empty_chair", empty_chair=empty)
    assert level == pytest.approx(empty.mean())
    assert tare_seat(raw, tf, 30.0)[1] == 30.0
    assert tare_seat(raw, tf, "none")[1] == 0.0
    # without a tare the 5 N threshold sits below the unloaded seat: no seat-off at all
    assert find_seat_offs(tf, raw).size == 0
    with pytest.raises(SitstandError, match="needs an empty-chair recording"):
        tare_seat(raw, tf, "empty_chair")
    with pytest.raises(SitstandError, match="invalid value 'median' for tare"):
        tare_seat(raw, tf, "median")


def test_noise_spikes_and_dips_are_not_repetitions():
    tf, fz, *_ = recording()
    rng = np.random.default_rng(3)
    noisy = fz + rng.normal(0, 0.5, fz.size)      # 0.5 N noise: many crossings of 5 N on each edge
    stand = (tf > SEAT_OFFS[0] + 0.5) & (tf < SIT_DOWNS[0] - 0.5)
    i = np.nonzero(stand)[0]
    noisy[i[10]] = 60.0                            # a one-sample spike while standing
    noisy[i[40]:i[40] + 8] = 30.0                  # a 125 ms touch of the chair (< 0.5 s)
    seated = np.nonzero((tf > SIT_DOWNS[1] + 0.5) & (tf < SEAT_OFFS[2] - 0.5))[0]
    noisy[seated[5]:seated[5] + 6] = 0.0           # a 94 ms dip to zero while seated (< 0.2 s)
    so = find_seat_offs(tf, noisy)
    assert so.size == SEAT_OFFS.size
    np.testing.assert_allclose(so, SEAT_OFFS, atol=0.015)  # 0.5 N / 200 N/s = 2.5 ms per SD


def test_stand_to_sit_never_counted():
    tf, fz, *_ = recording()
    c = find_seat_contacts(tf, fz)
    # sit-downs are the starts of seated periods, seat-offs their ends; the final sit-down has
    # no seat-off and the first seated period no start
    np.testing.assert_allclose(c.on_s[1:], SIT_DOWNS, atol=1e-6)
    assert np.isnan(c.on_s[0]) and np.isnan(c.off_s[-1])
    # a recording that starts standing and ends standing: one sit-down then one seat-off
    t = np.arange(0, 10, 1 / 64)
    f = np.interp(t, [0, 3, 3.1, 6, 6.1, 10], [0, 0, 400, 400, 0, 0])
    so = find_seat_offs(t, f)
    assert so.size == 1 and 6.0 < so[0] < 6.11  # crossing at 6.099 s; interpolation to the plateau


def test_bad_input():
    tf, fz, tk, vx, vz, kx = recording()
    with pytest.raises(SitstandError, match="no seat vertical force"):
        segment_recording("r1", tf, None)
    with pytest.raises(SitstandError, match="no finite samples"):
        segment_recording("r1", tf, np.full_like(tf, np.nan))
    # threshold never crossed: the subject never stands up
    with pytest.raises(SitstandError, match="no seat-off found"):
        segment_recording("r1", tf, np.full_like(tf, SEATED_N), tare="none")
    # p1 never crossed: every repetition dropped and counted, the warning lists the reasons
    with pytest.warns(SitstandWarning, match=r"all 4 repetitions dropped: repetition 1 .*p1 = 0.2 m/s"):
        seg = segment_recording("r1", tf, fz, kin_time_s=tk, shoulder_vx_m_s=0.1 * vx, shoulder_vz_m_s=vz, knee_x_m=kx)
    assert seg.repetitions["dropped"].all() and len(seg.repetitions) == 4
    with pytest.warns(SitstandWarning, match="all 4 repetitions dropped"):
        seg = segment_recording("r1", tf, fz, kin_time_s=tk, shoulder_vx_m_s=0.1 * vx, shoulder_vz_m_s=vz,
                                knee_x_m=kx, streams={"vx": (tk, vx)})
    assert seg.windows["1khz"]["vx"].shape == (0, 2001)  # no window for a dropped repetition
    with pytest.raises(SitstandError, match="knee forward position is missing"):
        find_phases(SEAT_OFFS, tk, vx, vz, None)


def test_drops_with_reasons_and_no_markers():
    tf, fz, tk, vx, vz, kx = recording()
    vz_bad = vz.copy()
    third = (tk > SEAT_OFFS[2]) & (tk < SEAT_OFFS[2] + 1.0)
    vz_bad[third] = np.abs(vz_bad[third]) + 0.05  # never falls to 0 within the window
    kx_gap = kx.copy()
    kx_gap[(tk > SEAT_OFFS[1] + 0.2) & (tk < SEAT_OFFS[1] + 0.3)] = np.nan
    with pytest.warns(SitstandWarning, match="2 of 4 repetitions dropped"):
        seg = segment_recording("r1", tf, fz, kin_time_s=tk, shoulder_vx_m_s=vx, shoulder_vz_m_s=vz_bad, knee_x_m=kx_gap)
    tab = seg.repetitions
    assert tab["dropped"].tolist() == [False, True, True, False]
    assert "knee" in tab.loc[1, "reason"] and "p4 = 0.0 m/s" in tab.loc[2, "reason"]
    # the window of a seat-off 0.5 s after the recording start leaves the recording
    so = np.concatenate([[0.5], SEAT_OFFS])
    t2 = find_phases(so, tk, vx, vz, kx)
    assert t2.loc[0, "dropped"] and "leaves the recording" in t2.loc[0, "reason"]
    # no markers: seat-offs kept, marker phases NaN with the reason
    seg = segment_recording("r2", tf, fz)
    tab = seg.repetitions
    assert not tab["dropped"].any() and tab["phase1_s"].isna().all() and (tab["phase2_s"] == 1.0).all()
    assert (tab["reason"] == "no marker data: phases 1, 3 and 4 missing").all()


def test_resample_window_by_time():
    t = np.array([0.0, 0.1, 0.25, 0.4, 1.0])  # irregular on purpose
    v = np.stack([2 * t + 1, -t], axis=1)
    out = resample_window(t, v, 0.05, np.array([0.0, 0.1, 0.35, 0.95, 1.0]))
    np.testing.assert_allclose(out[:4, 0], 2 * np.array([0.05, 0.15, 0.4, 1.0]) + 1)
    assert np.all(np.isnan(out[4]))           # 1.05 s is outside the stream: NaN, no extrapolation
    many = resample_window(t, v, np.array([0.0, 0.5]), np.array([0.0, 0.25]))
    assert many.shape == (2, 2, 2)
    np.testing.assert_allclose(many[1, :, 1], [-0.5, -0.75])


def test_segment_recording_windows_and_summary():
    tf, fz, tk, vx, vz, kx = recording()
    te = np.arange(int(27.0 * 1000)) / 1000 + 0.0005
    emg = np.stack([np.sin(te), te], axis=1)
    seg = segment_recording(
        "r1", tf, fz, kin_time_s=tk, shoulder_vx_m_s=vx, shoulder_vz_m_s=vz, knee_x_m=kx,
        streams={"emg": (te, emg), "knee_x": (tk, kx), "force": (tf, fz)},
    )
    assert list(seg.repetitions.columns) == ["recording", "repetition", "seat_off_s", "window_start_s", "phase1_s",
                                             "phase2_s", "phase3_s", "phase4_s", "dropped", "reason"]
    assert seg.tare_level == pytest.approx(0.0)
    g = DEFAULT_GRIDS["1khz"]
    assert g.size == 2001 and DEFAULT_GRIDS["200pt"].size == 200
    w = seg.windows["1khz"]
    assert w["emg"].shape == (4, 2001, 2) and w["knee_x"].shape == (4, 2001)
    # the EMG's time channel resampled by time is the absolute time of the grid
    np.testing.assert_allclose(w["emg"][:, :, 1], (SEAT_OFFS - 1.0)[:, None] + g[None, :], atol=1e-9)
    # knee maximum of the resampled window at the phase 3 start
    assert np.all(np.abs(g[np.argmax(w["knee_x"], axis=1)] - P3_WINDOW) <= 1e-3 + 1e-9)
    s = summarise(seg.repetitions)
    assert s["n"] == 4 and s["paper_n"] == 28
    assert s["phase3_s"]["mean"] == pytest.approx(P3_WINDOW, abs=1e-3) and s["phase3_s"]["paper_mean"] == 1.42
    assert s["phase1_s"]["paper_sd"] == 0.07 and s["phase2_s"]["sd"] == pytest.approx(0.0)


# --------------------------------------------------------------------------- Eurobench 5STS

EB = "external/eurobench_pi_bench/"
VOLT_PER_N = 0.025  # the Eurobench team's conversion: (V − offset) / 0.025 → N


def eurobench(subject):
    d = pd.read_csv(shared_file(f"{EB}subject_{subject}_5sts_chair_raw_01.csv"))
    c = pd.read_csv(shared_file(f"{EB}subject_{subject}_calib_chair_raw_01.csv"))
    t = d["time"].to_numpy(float)
    rate = 1.0 / np.mean(np.diff(t))
    assert rate == pytest.approx(127.95, abs=0.02)
    fz = filter_force(d["Fz_seat"].to_numpy(float) / VOLT_PER_N, rate, 20.0)
    return t, fz, c["Fz_seat"].to_numpy(float) / VOLT_PER_N, d


@pytest.mark.parametrize("subject", ["01", "03"])
def test_eurobench_five_seat_offs(subject):
    t, fz, calib, _ = eurobench(subject)
    # The calibration trial is not an empty chair: the subject sits on it, stands once, sits
    # again. Its unloaded part gives the tare; its plain mean (which the MANIFEST quotes) lies
    # between the unloaded and the seated level.
    tared_cal, level_cal = tare_seat(fz, t, "empty_chair_auto", empty_chair=calib)
    tared_auto, level_auto = tare_seat(fz, t, "auto")
    assert level_cal == pytest.approx(level_auto, abs=1.0)           # N (≈ 40 N = 1.0 V)
    assert unloaded_level(calib) < calib.mean() - 30.0
    so_cal = find_seat_offs(t, tared_cal)
    so_auto = find_seat_offs(t, tared_auto)
    assert so_cal.size == 5 and so_auto.size == 5
    np.testing.assert_allclose(so_cal, so_auto, atol=0.01)
    # with the calibration trial's plain mean as the tare, subject 03's seated level falls
    # below 5 N and the count is wrong — that is why the mean is not the default
    so_mean = find_seat_offs(t, tare_seat(fz, t, "empty_chair", empty_chair=calib)[0])
    assert (so_mean.size == 5) == (subject == "01")
    # every window of ±1 s fits in the recording: 5 repetitions without markers
    seg = segment_recording(f"s{subject}", t, fz, tare="auto")
    assert len(seg.repetitions) == 5 and not seg.repetitions["dropped"].any()


def test_eurobench_5sts_duration_subject_01():
    """Eurobench's 5STS duration (sts_duration_5sts.m in eurobench/pi_bench) runs from the first
    trunk bend > 5° (IMU joint kinematics, which we do not compute) to the last large change of
    the seat's antero-posterior CoP (the 5th sit-down). From the seat force alone the comparable
    span is first seat-off → last sit-down (force rising through p2): shorter by the first
    repetition's forward lean before seat-off, plus the CoP settling after touchdown."""
    t, fz, _, d = eurobench("01")
    tared, _ = tare_seat(fz, t, "auto")
    c = find_seat_contacts(t, tared)
    so = c.off_s[np.isfinite(c.off_s)]
    last_sit = c.on_s[-1]
    ours = last_sit - so[0]
    theirs = 12.16909  # expected_output/subject_01_5sts/5STS_duration.yaml
    assert ours == pytest.approx(11.69, abs=0.02)             # measured 11.688 s
    assert 0.2 < theirs - ours < 0.6                           # measured 0.481 s
    # their end point, re-computed on the seat CoPx channel: |Δ CoPx| > 0.25 of its max, last time
    x = d.to_numpy(float)[1:]  # they drop the first sample
    dcop = np.abs(np.diff(x[:, d.columns.get_loc("CoPx_seat")]))
    end = x[np.nonzero(dcop / dcop.max() > 0.25)[0][-1], 0]
    assert 0.0 < end - last_sit < 0.15                         # measured 0.093 s
    # so their start lies 0.39 s before our first seat-off: the forward lean (their mean
    # flexion-momentum phase over the 5 repetitions is 0.183 s)
    assert 0.25 < so[0] - (end - theirs) < 0.55                # measured 0.388 s


# -- short recordings (issue 14, item 3) ----------------------------------------------------------

def _clip(t0, t1):
    """The analytic recording cut to [t0, t1) s (time stamps kept absolute)."""
    tf, fz, tk, vx, vz, kx = recording()
    f, k = (tf >= t0) & (tf < t1), (tk >= t0) & (tk < t1)
    return tf[f], fz[f], tk[k], vx[k], vz[k], kx[k]


def test_a_clip_shorter_than_the_window_is_dropped_with_its_reason_not_lost():
    # 0.4 s seated before the first seat-off (less than min_loaded_s = 0.5 s), 1.5 s after it
    tf, fz, tk, vx, vz, kx = _clip(SEAT_OFFS[0] - 0.4, SEAT_OFFS[0] + 1.5)
    with pytest.warns(SitstandWarning, match="all 1 repetitions dropped"):
        seg = segment_recording("short", tf, fz, kin_time_s=tk, shoulder_vx_m_s=vx, shoulder_vz_m_s=vz, knee_x_m=kx)
    row = seg.repetitions.iloc[0]
    assert row["dropped"] and row["seat_off_s"] == pytest.approx(SEAT_OFFS[0], abs=1e-6)
    # the reason says which end and by how much: 1.0 − 0.4 = 0.6 s before the recording
    start = max(tf[0], tk[0])
    assert "leaves the recording" in row["reason"]
    assert f"starts {start - (SEAT_OFFS[0] - 1.0):.3f} s before the recording" in row["reason"]
    # with a ±0.35 s window the same clip is analysed
    seg = segment_recording("short", tf, fz, streams={"vx": (tk, vx)}, window_before_s=0.35, window_after_s=0.35,
                            grids={"g": np.linspace(0, 0.7, 71)})
    assert not seg.repetitions["dropped"].any() and seg.windows["g"]["vx"].shape == (1, 71)


def test_window_end_beyond_the_recording_is_counted():
    tf, fz, tk, vx, vz, kx = _clip(0.0, SEAT_OFFS[1] + 0.6)
    with pytest.warns(SitstandWarning, match="1 of 2 repetitions dropped"):
        seg = segment_recording("r", tf, fz, kin_time_s=tk, shoulder_vx_m_s=vx, shoulder_vz_m_s=vz, knee_x_m=kx)
    tab = seg.repetitions
    assert tab["dropped"].tolist() == [False, True]
    end = min(tf[-1], tk[-1])
    assert f"ends {SEAT_OFFS[1] + 1.0 - end:.3f} s after it" in tab.loc[1, "reason"]
    s = summarise(tab.assign(recording="r"))
    assert s["n"] == 1 and s["n_dropped"] == 1
    assert s["dropped"] == [{"recording": "r", "repetition": 2, "seat_off_s": pytest.approx(SEAT_OFFS[1], abs=1e-6),
                             "reason": tab.loc[1, "reason"]}]


def test_a_short_noise_blip_mid_recording_is_still_no_seat_off():
    """Keeping a seated period the recording starts in does not let short blips through."""
    t = np.arange(0, 6, 1 / 64)
    f = np.interp(t, [0, 2, 2.05, 2.3, 2.35, 6], [0, 0, 60, 60, 0, 0])  # a 0.3 s touch
    assert find_seat_offs(t, f).size == 0
    f0 = np.interp(t, [0, 0.3, 0.35, 6], [300, 300, 0, 0])  # starts seated: 0.3 s then seat-off
    so = find_seat_offs(t, f0)
    assert so.size == 1 and 0.3 < so[0] < 0.36  # 5 N is crossed on the ramp 0.30–0.35 s (between samples)


@pytest.mark.parametrize("subject", ["01", "03"])
def test_eurobench_clips_count_every_repetition_with_its_reason(subject):
    """Real recordings cut into short clips: each seat-off is found (the clip may start seated
    for less than min_loaded_s) and the ones whose ±1 s window does not fit are counted as dropped
    with the side and shortfall; none is lost to "no seat-off found"."""
    t, fz, _, _ = eurobench(subject)
    so = find_seat_offs(t, tare_seat(fz, t, "auto")[0])
    level = tare_seat(fz, t, "auto")[1]
    for k, (lead, tail) in enumerate([(0.3, 0.6), (0.8, 1.4), (1.3, 0.7), (1.4, 1.4)]):
        keep = (t >= so[k] - lead) & (t <= so[k] + tail)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SitstandWarning)
            seg = segment_recording(f"s{subject}-clip{k}", t[keep], fz[keep], tare=level)
        tab = seg.repetitions
        assert len(tab) == 1 and tab["seat_off_s"].iloc[0] == pytest.approx(so[k], abs=0.02)
        fits = lead >= 1.0 and tail >= 1.0
        assert bool(tab["dropped"].iloc[0]) == (not fits)
        reason = tab["reason"].iloc[0]
        if lead < 1.0:
            assert "before the recording" in reason
        if tail < 1.0:
            assert "after it" in reason
