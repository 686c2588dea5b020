"""Seat-off without a seat sensor (issue 14 item 2): foot force, hip rise, events, and invdyn's
seat force from the momentum balance. Analytic cases, the Eurobench chair (seat and feet
plates), and the synthetic subject with its seat force removed. Issue 20: the seat-off from the
feet's force rate (no standing load needed), synth.force_rises' slow rises (foot ≤ 1.02 W),
the sensorised chair in volts (synth.make_chair_subject) and the units message."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import SAMPLE_DATA, shared_file
from sitstand_cli.errors import SitstandError
from sitstand_cli.signals.filters import filter_force
from sitstand_cli.signals.phases import find_seat_offs, tare_seat
from sitstand_cli.signals.seatoff import (
    choose_source,
    normalise_events,
    seat_offs_from_events,
    seat_offs_from_foot,
    seat_offs_from_foot_rate,
    seat_offs_from_hip,
    standing_level,
)
from sitstand_cli.io.store import read_arrays

G = 9.80665


# ------------------------------------------------------------------------------- analytic cases


def test_foot_force_seat_off_is_where_the_feet_reach_the_standing_load():
    """Foot force: seated 300 N, standing 700 N; each rise is a linear ramp that overshoots to
    800 N and settles back, so the feet reach the standing load at a known time."""
    t = np.arange(0, 20, 1 / 64)
    w, seated = 700.0, 300.0
    reach = np.array([3.0, 9.0, 15.0])  # the foot force passes 700 N here, rising
    knots_t, knots_f = [0.0], [seated]
    for r in reach:
        # 300 → 800 N over 0.5 s (1000 N/s), through 700 at r; back to 700 at r + 0.4; sit at r + 3
        knots_t += [r - 0.4, r + 0.1, r + 0.4, r + 3.0, r + 3.5]
        knots_f += [seated, 800.0, w, w, seated]
    knots_t.append(20.0)
    knots_f.append(seated)
    f = np.interp(t, knots_t, knots_f)
    assert standing_level(t, f) == pytest.approx(w, rel=1e-9)
    offs, level = seat_offs_from_foot(t, f)
    assert level == pytest.approx(w, rel=1e-9)
    np.testing.assert_allclose(offs, reach, atol=1e-9)
    # the plate's own offset (an untared plate) does not matter: the level is measured
    offs2, level2 = seat_offs_from_foot(t, f + 52.0)
    np.testing.assert_allclose(offs2, reach, atol=1e-9)
    assert level2 == pytest.approx(w + 52.0, rel=1e-9)
    # someone who never sits: no seat-off
    assert seat_offs_from_foot(t, np.full_like(t, w) + np.sin(t))[0].size == 0


def _steep_then_creep(t, ends, *, seated=300.0, w=700.0, fast=0.97, creep_s=1.0, second=0.0):
    """Foot force of rises whose seat unloads with a rate rising linearly to the end (the feet
    take the load as 300 + (0.97 W − 300)·u², u = 0 … 1 over 0.4 s, ending at each of ``ends``),
    then creep to W over ``creep_s`` (the body's deceleration ending); ``second`` adds a later,
    steeper push (a bump of that many N, 0.15–0.45 s after the end). Sit down 3 s later."""
    f = np.full_like(t, seated)
    for end in ends:
        u = np.clip((t - (end - 0.4)) / 0.4, 0.0, 1.0)
        rise = (fast * w - seated) * u**2
        c = np.clip((t - end) / creep_s, 0.0, 1.0)
        rise = rise + (1.0 - fast) * w * (3 * c**2 - 2 * c**3)
        b = np.clip((t - end - 0.15) / 0.3, 0.0, 1.0)
        rise = rise + second * np.sin(np.pi * b) ** 2
        down = np.clip((t - end - 3.0) / 1.0, 0.0, 1.0)
        f = f + rise * (1.0 - down)
    return f


def test_foot_rate_seat_off_is_the_end_of_the_steep_loading():
    """The seat's unloading is the feet's loading: the seat-off is where the foot force stops
    rising fast, whether or not the feet then reach the standing load quickly. Exact rate (no
    smoothing): within one sample (1/128 s) of the end of the unloading; the old rule (the feet
    reach W) is a creep later."""
    t = np.arange(0, 22, 1 / 128)
    ends = np.array([3.0, 9.5, 16.0])
    f = _steep_then_creep(t, ends)
    offs, level = seat_offs_from_foot_rate(t, f, rate_cutoff_hz=None)
    assert level == pytest.approx(700.0, rel=1e-6)
    np.testing.assert_allclose(offs, ends, atol=1 / 128)
    old = seat_offs_from_foot(t, f)[0]
    assert np.all(old - ends > 0.3), old - ends  # the feet reach W only at the end of the creep
    # the default 8 Hz low-pass of the rate moves it by a few ms only
    np.testing.assert_allclose(seat_offs_from_foot_rate(t, f)[0], ends, atol=0.015)
    # unit-free: a plate in volts (0.025 V/N) with an offset gives the same times
    np.testing.assert_allclose(seat_offs_from_foot_rate(t, 0.025 * f + 1.3, rate_cutoff_hz=None)[0], offs, atol=1e-9)
    # a steeper second push after seat-off (peak foot force rate later) does not move it
    f2 = _steep_then_creep(t, ends, second=300.0)
    np.testing.assert_allclose(seat_offs_from_foot_rate(t, f2, rate_cutoff_hz=None)[0], ends, atol=1 / 128)
    # a pause in the loading (lean: 60 % of the seat's load to the feet, 0.6 s still, then the
    # lift): the fall after the lean, with the seat still carrying 40 % of its load, is not the
    # seat-off (it would be 0.96 s early); the end of the lift is
    lean = np.zeros_like(t)
    for end in ends:
        u1 = np.clip((t - (end - 1.3)) / 0.4, 0.0, 1.0)
        u2 = np.clip((t - (end - 0.3)) / 0.3, 0.0, 1.0)
        down = np.clip((t - end - 3.0) / 1.0, 0.0, 1.0)
        lean += (240.0 * (3 * u1**2 - 2 * u1**3) + 160.0 * u2**2) * (1.0 - down)
    paused = 300.0 + lean
    np.testing.assert_allclose(seat_offs_from_foot_rate(t, paused, rate_cutoff_hz=None)[0], ends, atol=1 / 128)
    np.testing.assert_allclose(seat_offs_from_foot_rate(t, paused, rate_cutoff_hz=None, deficit_share=1.0)[0],
                               ends - 0.96, atol=0.01)
    # missing samples: a gap while seated changes nothing; a gap over the second loading loses
    # that seat-off (unknown), never invents one at the gap
    g = f.copy()
    g[(t > 1.0) & (t < 1.4)] = np.nan
    np.testing.assert_allclose(seat_offs_from_foot_rate(t, g, rate_cutoff_hz=None)[0], ends, atol=1 / 128)
    g[(t > ends[1] - 0.2) & (t < ends[1] + 0.02)] = np.nan
    np.testing.assert_allclose(seat_offs_from_foot_rate(t, g, rate_cutoff_hz=None)[0], ends[[0, 2]], atol=1 / 128)
    # someone who never sits: no seat-off; a bad share is named
    assert seat_offs_from_foot_rate(t, np.full_like(t, 700.0) + np.sin(t))[0].size == 0
    with pytest.raises(SitstandError, match="rate_share"):
        seat_offs_from_foot_rate(t, f, rate_share=1.5)


def test_hip_rise_seat_off_is_the_velocity_crossing():
    """Hip height: seated 0.50 m, a quintic... here a smooth-step rise of 0.40 m over T = 1 s;
    v = (Δ/T) 6u(1 − u) crosses 0.1 m/s at u = (1 − √(1 − 4·0.1 T/(6Δ)))/2."""
    dt = 1 / 200
    t = np.arange(0, 12, dt)
    starts = np.array([2.0, 7.0])
    z = np.full_like(t, 0.5)
    for s in starts:
        u = np.clip((t - s) / 1.0, 0, 1)
        z += np.where(t < s + 4.0, 0.4 * (3 * u**2 - 2 * u**3), 0.0)  # stands 3 s, then drops back
    vz = np.gradient(z, t)
    u_c = (1 - np.sqrt(1 - 4 * 0.1 / (6 * 0.4))) / 2
    offs = seat_offs_from_hip(t, z, vz)
    np.testing.assert_allclose(offs, starts + u_c, atol=2e-4)  # the crossing, linearly interpolated
    assert seat_offs_from_hip(t, np.full_like(t, 0.5)).size == 0  # no rise: no seat-off


def test_events_in_any_stored_shape_and_the_label_pattern():
    shapes = [
        [{"label": "Standing4", "time_s": 4.0}, {"label": "Foot Strike", "context": "Left", "time_s": 1.0}],
        [("Standing4", 4.0), ("Foot Strike", 1.0)],
        {"Standing4": [4.0], "Foot Strike": 1.0},
        {"labels": ["Standing4", "Foot Strike"], "times_s": [4.0, 1.0]},
    ]
    for raw in shapes:
        ev = normalise_events(raw)
        assert sorted(t for _, t in ev) == [1.0, 4.0]
        np.testing.assert_array_equal(seat_offs_from_events(ev), [4.0])
    ev = normalise_events([("Seat off", 2.5), ("General Seat-Off 2", 7.5), ("Lift off", 9.0), ("Heel strike", 3.0),
                           ("seatoff", float("nan"))])
    np.testing.assert_array_equal(seat_offs_from_events(ev), [2.5, 7.5, 9.0])
    np.testing.assert_array_equal(seat_offs_from_events(ev, r"^heel"), [3.0])
    with pytest.raises(SitstandError, match="seat_off_event_pattern"):
        seat_offs_from_events(ev, "(")


def test_auto_takes_the_first_available_source_and_a_missing_one_is_named():
    have = {"seat": False, "foot": True, "kinematics": True, "events": True}
    assert choose_source("auto", have) == "foot"
    assert choose_source("auto", have | {"seat": True}) == "seat"
    assert choose_source("auto", {"events": True}) == "events"
    assert choose_source("kinematics", have) == "kinematics"
    with pytest.raises(SitstandError, match=r"--seat-off-source seat needs a seat vertical force \(seat_Fz\)"):
        choose_source("seat", have)
    with pytest.raises(SitstandError, match="no seat-off source"):
        choose_source("auto", {})
    with pytest.raises(SitstandError, match="expected one of auto, seat, foot, kinematics, events"):
        choose_source("chair", have)


# ------------------------------------------------ synthetic slow rises (synth.force_rises, issue 20)


def test_force_rises_obey_the_momentum_balance_and_the_bound():
    """The generator's own truth: without noise, the seat plate's seat-off (SPEC §4, p2 = 5 N)
    is the planted one; the feet never carry more than 1.02 W; the vertical impulse of seat +
    feet − W over the whole recording (rest to rest) is zero up to the body sway's."""
    from sitstand_cli.synth import force_rises

    r = force_rises(3, rate_hz=128.0, noise_n=0.0, body_mass_kg=64.0)
    t, w = r.time_s, r.weight_n
    assert w == pytest.approx(64.0 * G)
    assert r.seat_off_s.size == r.unload_end_s.size == 5
    assert np.all(r.overshoot <= 1.02) and np.all(r.overshoot >= 1.0)
    assert r.foot_fz_n.max() <= 1.02 * w
    np.testing.assert_allclose(find_seat_offs(t, r.seat_fz_n), r.seat_off_s, atol=2e-3)
    assert np.all((r.unload_end_s - r.seat_off_s > 0) & (r.unload_end_s - r.seat_off_s < 0.2))
    impulse = np.sum(r.seat_fz_n + r.foot_fz_n - w) / 128.0
    assert abs(impulse) < 0.002 * w, impulse / w  # sway ±0.3 % W at 0.2–1.2 Hz: ≤ 0.0025 W·s
    seated_impulse = np.sum(r.seat_fz_n) / 128.0
    assert seated_impulse > 3.0 * w  # (so the balance above is not trivial)
    again = force_rises(3, rate_hz=128.0, noise_n=0.0, body_mass_kg=64.0)
    np.testing.assert_array_equal(again.foot_fz_n, r.foot_fz_n)
    with pytest.raises(SitstandError, match="n_rises"):
        force_rises(0, n_rises=0)


@pytest.mark.parametrize("rate_hz", [64.0, 128.0])
def test_slow_rises_seat_off_from_the_feet_within_30_ms(rate_hz):
    """Issue 20's bar: synthetic rises whose foot force never exceeds 1.02 × body weight, every
    seat-off from the feet within 30 ms of the truth (measured −11.3 … +7.7 ms on these 50 per
    rate; −27 … +9 ms on 300 others). Ten recordings of five rises: noise SD
    0.5, 2 and 5 N, body mass 50–110 kg, some plates in volts with an offset (0.025 V/N, +1.3 V:
    unit-free), filtered as the filter step does (20 Hz). The old rule (the feet reach the
    standing load) misses 9 (64 Hz) and 5 (128 Hz) of them by more than 30 ms, up to +155 ms
    (late: the feet creep up to W; overshoot 1.007–1.019)."""
    from sitstand_cli.synth import force_rises

    new, old, over = [], [], []
    for seed in range(10):
        r = force_rises(seed, rate_hz=rate_hz, noise_n=(0.5, 2.0, 5.0)[seed % 3], body_mass_kg=(50.0, 70.0, 110.0)[seed % 3])
        foot = r.foot_fz_n if seed % 2 == 0 else 0.025 * r.foot_fz_n + 1.3
        foot = filter_force(foot, rate_hz, 20.0)
        found = seat_offs_from_foot_rate(r.time_s, foot)[0]
        assert found.size == r.seat_off_s.size, (seed, found, r.seat_off_s)
        new += (found - r.seat_off_s).tolist()
        o = seat_offs_from_foot(r.time_s, foot)[0]
        old += (o - r.seat_off_s).tolist() if o.size == r.seat_off_s.size else [np.inf]
        over += r.overshoot.tolist()
    new, old = np.array(new), np.array(old)
    assert np.all(np.abs(new) <= 0.030), new
    assert np.mean(np.abs(new)) < 0.010
    assert np.any(np.abs(old) > 0.030)
    assert max(over) <= 1.02 and min(over) < 1.01


def test_a_foot_shuffle_before_the_rise_does_not_move_the_seat_off():
    """Feet repositioned as the rise begins (a +15 % W bump of ~0.1 s from 0.1 s before to
    0.2 s after the start of the seat's unloading; its rate is as steep as the unloading's): the
    search starts at the run of rising foot force that holds the half-load time, and a fall
    while the seat still carries a quarter of its load is a pause, so the bump's fall is not
    taken for the seat-off (measured −11.8 … +9.3 ms on seeds 0–9, as without the bump; the
    largest rate within 0.5 s instead gave −268 … −371 ms in 2 and 1 of 50 at −0.1 and 0 s)."""
    from sitstand_cli.synth import force_rises

    for seed in range(4):
        r = force_rises(seed, rate_hz=128.0, noise_n=1.0)
        t = r.time_s
        for lead_s in (0.1, 0.0, -0.2):
            f = r.foot_fz_n.copy()
            for d, so in zip(r.draws, r.seat_off_s):
                f += 0.15 * r.weight_n * np.exp(-0.5 * ((t - (so - d["unload_s"] - lead_s)) / 0.03) ** 2)
            found = seat_offs_from_foot_rate(t, filter_force(f, 128.0, 20.0))[0]
            assert found.size == 5 and np.all(np.abs(found - r.seat_off_s) < 0.030), (seed, lead_s, found - r.seat_off_s)


def test_foot_rate_seat_off_does_not_depend_on_the_standing_level(monkeypatch):
    """The standing level only finds the seated periods: taken 15 % low or up to 30 % high
    (a subject who never stands still, like Eurobench 03, whose level is 12 % high), the slow
    rises' seat-offs do not move at all (the old rule's are what that level decides)."""
    import sitstand_cli.signals.seatoff as so
    from sitstand_cli.synth import force_rises

    rises = [force_rises(seed, rate_hz=128.0, noise_n=(0.5, 2.0, 5.0)[seed % 3]) for seed in range(4)]
    feet = [filter_force(r.foot_fz_n, 128.0, 20.0) for r in rises]
    ref = [seat_offs_from_foot_rate(r.time_s, f)[0] for r, f in zip(rises, feet)]
    measured = so.standing_level
    for k in (0.85, 1.15, 1.30):
        monkeypatch.setattr(so, "standing_level", lambda t, f, k=k: k * measured(t, f))
        for r, f, x in zip(rises, feet, ref):
            found, level = so.seat_offs_from_foot_rate(r.time_s, f)
            assert level == pytest.approx(k * measured(r.time_s, f))
            np.testing.assert_allclose(found, x, atol=1e-9)
            assert np.all(np.abs(found - r.seat_off_s) < 0.030)


def test_foot_rate_on_the_synthetic_subject_without_markers():
    """The full synthetic subject (feet up to 1.31 W after seat-off, a second push 0.2 s after
    it): the feet-only seat-offs within 10 ms of the planted ones (measured −6 … −4 ms); the old
    rule −39 … −46 ms."""
    truth = json.loads((SAMPLE_DATA / "synth01" / "truth.json").read_text())
    for rec in truth["recordings"]:
        d = pd.read_csv(SAMPLE_DATA / "synth01" / f"{rec['name']}_force.csv")
        t = d["time"].to_numpy(float)
        foot = filter_force(d["Foot_Fz [N]"].to_numpy(float), 64.0, 20.0)
        planted = np.array(rec["seat_off_s"])
        found = seat_offs_from_foot_rate(t, foot)[0]
        assert found.size == planted.size
        assert np.all(np.abs(found - planted) < 0.010), found - planted
        assert np.all(seat_offs_from_foot(t, foot)[0] - planted < -0.030)


# --------------------------------------------------------------------------- Eurobench chair

EB = "external/eurobench_pi_bench/"


@pytest.mark.parametrize("subject", ["01", "03"])
def test_eurobench_seat_offs_from_the_foot_force(subject):
    """Five seat-offs from the feet plate alone, within 50 ms of the seat plate's (measured
    −22 … −41 ms for 01, −18 … −33 ms for 03: the feet take the full load while the body still
    accelerates upward, just before the seat unloads)."""
    d = pd.read_csv(shared_file(f"{EB}subject_{subject}_5sts_chair_raw_01.csv"))
    t = d["time"].to_numpy(float)
    rate = 1.0 / np.mean(np.diff(t))
    seat = filter_force(d["Fz_seat"].to_numpy(float) / 0.025, rate, 20.0)
    feet = filter_force(d["Fz_feet"].to_numpy(float) / 0.025, rate, 20.0)
    from_seat = find_seat_offs(t, tare_seat(seat, t, "auto")[0])
    from_feet, level = seat_offs_from_foot(t, feet)
    assert from_seat.size == 5 and from_feet.size == 5
    diff = from_feet - from_seat
    assert np.all(np.abs(diff) < 0.050), diff
    assert np.all(diff < 0)  # always a little early, never late
    # the standing level vs the body weight on both plates while seated (seat + feet): 01
    # stands still between rises (level within 1 %); 03 never does (the level, from the turning
    # points of the standing oscillation, is 12 % high), yet its seat-offs are as close: the
    # foot force rises steeply through it
    tared = tare_seat(seat, t, "auto")[0]
    weight = np.median((tared + feet)[tared > 30.0])
    assert level == pytest.approx(weight, rel=0.15)
    # issue 20: the end of the feet's steep loading, 5/5 within 30 ms (measured +1.0 … +7.4 ms
    # and −7.9 … −1.1 ms for 01, +1.0 … +17.7 ms for 03), however far the feet go above W
    rate_based, level2 = seat_offs_from_foot_rate(t, feet)
    assert level2 == level
    d = rate_based - from_seat
    assert rate_based.size == 5 and np.all(np.abs(d) < 0.030), d
    assert np.all(np.abs(d) < np.abs(diff)) or np.abs(d).max() < 0.020


# ------------------------------------------------- synthetic subject with its seat force removed


def _dataset(tmp: Path, name: str, edit=None) -> Path:
    from sitstand_cli import steps
    from sitstand_cli.steps.ingest import ingest_subject

    subj = Path(shutil.copytree(SAMPLE_DATA / "synth01", tmp / name / "subject"))
    if edit is not None:
        edit(subj)
    ds = tmp / name / "ds"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ingest_subject(subj, ds)
        steps.run_filter(ds)
    return ds


def _drop_seat(subj: Path) -> None:
    p = subj / "subject.toml"
    p.write_text("\n".join(ln for ln in p.read_text().splitlines() if not ln.startswith("seat_F")) + "\n")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The sample subject with and without its seat force: segment-phases and invdyn (every
    repetition), default parameters."""
    from sitstand_cli import steps

    tmp = tmp_path_factory.mktemp("seatoff")
    out = {}
    for name, edit in (("seat", None), ("noseat", _drop_seat)):
        ds = _dataset(tmp, name, edit)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ph = steps.run_segment_phases(ds)
            inv = steps.run_invdyn(ds, steps.InvdynParams(per_repetition=True))
        out[name] = {"ds": ds, "phases": ph, "invdyn": inv, "warnings": [str(w.message) for w in caught],
                     "reps": read_arrays(ds / "phases/repetitions.parquet")[0],
                     "torques": read_arrays(ds / "invdyn/torques.parquet")[0]}
    return out


def test_synthetic_without_seat_force_same_repetitions_from_the_foot_force(runs):
    s, n = runs["seat"], runs["noseat"]
    assert set(s["phases"].summary["seat_off_source"]) == {"sts01", "sts02"}
    assert all(v["source"] == "seat" for v in s["phases"].summary["seat_off_source"].values())
    assert all(v["source"] == "foot" for v in n["phases"].summary["seat_off_source"].values())
    assert set(n["reps"]["seat_off_source"]) == {"foot"}
    assert any("seat-offs from the foot" in w for w in n["warnings"])
    assert len(s["reps"]["seat_off_s"]) == len(n["reps"]["seat_off_s"]) == 10
    assert list(n["reps"]["recording"]) == list(s["reps"]["recording"])
    diff = n["reps"]["seat_off_s"] - s["reps"]["seat_off_s"]
    assert np.all(np.abs(diff) < 0.050), diff  # measured −1 … +9 ms (with the markers' inertial term)
    assert all(v["inertial_term"] for v in n["phases"].summary["seat_off_source"].values())
    truth = json.loads((SAMPLE_DATA / "synth01" / "truth.json").read_text())
    planted = np.concatenate([r["seat_off_s"] for r in truth["recordings"]])
    assert np.all(np.abs(s["reps"]["seat_off_s"] - planted) < 0.010)  # measured +2 … +7 ms
    assert np.all(np.abs(n["reps"]["seat_off_s"] - planted) < 0.020)  # measured +2 … +15 ms


def _per_rep(run, j, col):
    tor, reps = run["torques"], run["reps"]
    m = tor["rep_id"] == j
    return reps["window_start_s"][j] + tor["time"][m], tor[col][m]


def test_estimated_seat_force_matches_the_planted_one(runs):
    """The seat force from the momentum balance vs the synthetic chair's (truth.npz), at the
    same absolute times, over each window: RMS < 5 % of body weight (measured 0.2–0.3 %)."""
    n = runs["noseat"]
    truth = np.load(SAMPLE_DATA / "synth01" / "truth.npz")
    weight = 72.0 * G
    assert n["invdyn"].summary["seat_force_source"].startswith("estimated from the whole body's momentum balance")
    assert runs["seat"]["invdyn"].summary["seat_force_source"] == "measured"
    assert any("seat force estimated" in w for w in n["warnings"])
    for j, rec in enumerate(n["reps"]["recording"]):
        t, fz = _per_rep(n, j, "seat_Fz")
        _, fx = _per_rep(n, j, "seat_Fx")
        tt, planted = truth[f"{rec}_force_t_s"], truth[f"{rec}_force_seat_n"]
        for est, k in ((fz, 1), (fx, 0)):
            ok = np.isfinite(est)
            assert ok.mean() > 0.95
            rms = np.sqrt(np.mean((est[ok] - np.interp(t[ok], tt, planted[:, k])) ** 2))
            assert rms / weight < 0.01, (rec, j, k, rms / weight)
        assert np.all(fz[np.isfinite(fz)] >= 0.0)
        assert np.all(fz[t > n["reps"]["seat_off_s"][j] + 0.1] == 0.0)  # zero once the seat has unloaded
        assert fx[-1] == 0.0  # and horizontally once the hip is above the chair


def test_invdyn_torques_without_seat_force_match_the_seat_force_run(runs):
    """Per repetition, at the same absolute times: knee, hip and lumbar within 5 % of the peak
    of the seat-force run (hip and lumbar are exactly equal: the force acts at the hip; knee
    measured ≤ 2.2 %); the ankle RMS within 5 % (measured 1.2–2.2 %), its largest difference
    (measured 4.3–8.1 % of peak: the kinematics' error in Σ m a) no larger than 1.5 × the
    seat-force run's own largest error against the true torque (measured ≤ 1.14 ×)."""
    s, n = runs["seat"], runs["noseat"]
    truth = np.load(SAMPLE_DATA / "synth01" / "truth.npz")
    for j, rec in enumerate(s["reps"]["recording"]):
        rep = int(s["reps"]["repetition"][j]) - 1
        for k in range(1, 5):
            t, a = _per_rep(s, j, f"T_JNT_{k}")
            tn, b = _per_rep(n, j, f"T_JNT_{k}")
            b = np.interp(t, tn, b, left=np.nan, right=np.nan)
            ok = np.isfinite(a) & np.isfinite(b)
            assert ok.mean() > 0.9
            peak = np.max(np.abs(a[ok]))
            d = np.abs(a[ok] - b[ok])
            if k > 1:
                assert d.max() < 0.05 * peak, (rec, j, k, d.max() / peak)
            else:
                assert np.sqrt(np.mean(d**2)) < 0.05 * peak, (rec, j, np.sqrt(np.mean(d**2)) / peak)
                so = truth[f"{rec}_seat_off_s"][rep]
                true = np.interp(t, so - 1.0 + np.arange(2001) * 1e-3, truth[f"{rec}_torque_nm"][rep][:, 0],
                                 left=np.nan, right=np.nan)
                both = ok & np.isfinite(true)
                err_seat = np.max(np.abs(a[both] - true[both]))
                err_foot = np.max(np.abs(b[both] - true[both]))
                assert err_foot < 1.5 * err_seat, (rec, j, err_foot, err_seat)


def test_other_sources_on_the_synthetic_subject(runs, tmp_path):
    from sitstand_cli import steps

    ds = Path(shutil.copytree(runs["noseat"]["ds"], tmp_path / "ds"))
    ref = runs["seat"]["reps"]["seat_off_s"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # the hip's rise: the 10 seat-offs, a little early (measured −58 … −80 ms: the synthetic
        # chair is a spring, the hip starts rising before the seat unloads), so that the ±1 s
        # window ends before phase 4 in some repetitions: those are dropped with that reason
        kin = steps.run_segment_phases(ds, steps.PhaseParams(seat_off_source="kinematics"), force=True)
        reps = read_arrays(ds / "phases/repetitions.parquet")[0]
        assert kin.summary["n"] + kin.summary["n_dropped"] == 10 and kin.summary["n"] >= 5
        assert set(reps["seat_off_source"]) == {"kinematics"}
        assert all("phase 3 and window end" in r for r, x in zip(reps["reason"], reps["dropped"]) if x)
        d = reps["seat_off_s"] - ref
        assert np.all((d > -0.100) & (d < 0.0)), d
        # the recording's own events, stored with the recording
        from sitstand_cli.io.store import write_table

        for name in ("sts01", "sts02"):
            so = ref[runs["seat"]["reps"]["recording"] == name]
            events = [{"label": f"Standing{i + 1}", "time_s": float(x), "context": "General"} for i, x in enumerate(so)]
            events.append({"label": "Foot Strike", "context": "Left", "time_s": 0.5})
            if name == "sts01":
                (ds / f"recordings/{name}/events.json").write_text(json.dumps({"events": events}))
            else:  # as ingest writes a C3D's EVENT group
                write_table(ds / f"recordings/{name}/events.parquet",
                            {k: np.array([e[k] for e in events], dtype=object if k != "time_s" else float)
                             for k in ("label", "time_s", "context")}, {"stream": "events"})
        ev = steps.run_segment_phases(ds, steps.PhaseParams(seat_off_source="events"), force=True)
        reps = read_arrays(ds / "phases/repetitions.parquet")[0]
        assert ev.summary["n"] == 10
        np.testing.assert_allclose(reps["seat_off_s"], ref, atol=1e-9)
        # auto still prefers the foot force to the events
        auto = steps.run_segment_phases(ds, steps.PhaseParams(), force=True)
        assert {v["source"] for v in auto.summary["seat_off_source"].values()} == {"foot"}
        # asking for the seat force where there is none: every recording left out, the reason named
        with pytest.raises(SitstandError, match=r"--seat-off-source seat needs a seat vertical force \(seat_Fz\)"):
            steps.run_segment_phases(ds, steps.PhaseParams(seat_off_source="seat"), force=True)
        with pytest.raises(SitstandError, match="seat_off_source"):
            steps.run_segment_phases(ds, steps.PhaseParams(seat_off_source="chair"), force=True)


def test_cli_option(runs, tmp_path):
    from typer.testing import CliRunner

    from sitstand_cli.cli import app

    ds = Path(shutil.copytree(runs["noseat"]["ds"], tmp_path / "ds"))
    res = CliRunner().invoke(app, ["segment-phases", str(ds), "--seat-off-source", "foot", "--force"])
    assert res.exit_code == 0, res.output
    assert "seat-off from: sts01 foot, sts02 foot" in res.output
    assert "anatomical zero" in res.output
    res = CliRunner().invoke(app, ["segment-phases", str(ds), "--seat-off-source", "chair"])
    assert res.exit_code != 0
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--seat-off-source" in lines[0]


def test_eurobench_feet_plate_only_through_the_cli(tmp_path):
    """The Eurobench recording with only its feet plate mapped: ingest, filter, segment-phases
    from the command line give the 5 repetitions of the seat-plate run, within 30 ms (issue 20:
    the feet's force rate, no markers)."""
    from typer.testing import CliRunner

    from sitstand_cli.cli import app

    src = shared_file(f"{EB}subject_01_5sts_chair_raw_01.csv")
    runner = CliRunner()
    seat_offs = {}
    for plate in ("seat", "feet"):
        subj = tmp_path / f"eb01_{plate}"
        subj.mkdir()
        shutil.copy(src, subj / "trial.csv")
        key = "seat" if plate == "seat" else "foot"
        (subj / "subject.toml").write_text(f"""format = 1
[subject]
id = "eb01"
body_mass_kg = 70.0
height_m = 1.70
[[recording]]
name = "5sts"
file = "trial.csv"
force_file = "trial.csv"
[force]
{key}_Fx = "Fx_{plate}"
{key}_Fz = "Fz_{plate}"
[force.scale]
{key}_Fx = 40.0
{key}_Fz = 40.0
""")
        ds = tmp_path / f"ds_{plate}"
        for args in (["ingest", str(subj), "--out", str(ds)], ["filter", str(ds)], ["segment-phases", str(ds)]):
            result = runner.invoke(app, args)
            assert result.exit_code == 0, result.output
        assert f"seat-off from: 5sts {key}" in result.stdout and "5 repetitions" in result.stdout
        reps = pd.read_parquet(ds / "phases" / "repetitions.parquet")
        assert len(reps) == 5 and not reps["dropped"].any() and set(reps["seat_off_source"]) == {key}
        seat_offs[plate] = reps["seat_off_s"].to_numpy()
        manifest = json.loads((ds / "manifest.json").read_text())
        summary = next(st["summary"] for st in manifest["steps"] if st.get("step") == "segment-phases")
        if key == "foot":
            assert summary["seat_off_source"]["5sts"]["method"] == "force rate"
            assert "the end of the feet's steep loading" in result.output
    d = seat_offs["feet"] - seat_offs["seat"]
    assert np.all(np.abs(d) < 0.030), d


# ------------------------------------------------------- force channels in volts (issue 20 item 8)


def test_unscaled_force_note_names_the_unit_and_force_scale():
    from sitstand_cli.io.quality import unscaled_force_note

    volts = np.array([0.1, 1.5, 3.0, 2.9])
    note = unscaled_force_note("trial.csv", "'Fz_seat'", "seat_Fz", "", volts, 70.0)
    assert note.startswith("trial.csv: force channel 'Fz_seat' (seat_Fz) has no unit, and its values reach only 2.997 (")
    assert "0.44 % of the body weight of 70 kg in N, 686 N" in note
    assert "give [force.scale] seat_Fz = <newtons per unit>" in note
    note = unscaled_force_note("trial.csv", "'Fz_feet'", "foot_Fz", "mV", volts * 10.0, 70.0)
    assert "(foot_Fz) is in 'mV', not N" in note and "[force.scale] foot_Fz" in note
    # the numbers are compared with the body weight in N: 3000 mV is not far below it (ingest's
    # plain "is in 'mV', not N" warning still applies)
    assert unscaled_force_note("t", "x", "foot_Fz", "mV", volts * 1e3, 70.0) is None
    # newtons, a large signal, a horizontal channel, another unit or no mass: nothing to say
    assert unscaled_force_note("t", "x", "seat_Fz", "N", volts, 70.0) is None
    assert unscaled_force_note("t", "x", "seat_Fz", "", volts * 300.0, 70.0) is None
    assert unscaled_force_note("t", "x", "seat_Fx", "V", volts, 70.0) is None
    assert unscaled_force_note("t", "x", "seat_Fz", "lbf", volts, 70.0) is None
    assert unscaled_force_note("t", "x", "seat_Fz", "V", volts, None) is None


def _volt_subject(folder: Path, unit: str, scale: bool) -> tuple[Path, np.ndarray]:
    """synth.make_chair_subject's sensorised chair (seat and feet, raw volts at 0.025 V/N plus
    load-cell offsets, 64 Hz), its CSV header given ``unit`` in brackets (or none), with or
    without [force.scale]."""
    from sitstand_cli.synth import make_chair_subject

    make_chair_subject(folder, 4, rate_hz=64.0, seat=True)
    truth = json.loads((folder / "truth.json").read_text())
    if unit:
        csv = folder / "chair01.csv"
        lines = csv.read_text().splitlines()
        lines[0] = ",".join(c if c == "time" else f"{c} [{unit}]" for c in lines[0].split(","))
        csv.write_text("\n".join(lines) + "\n")
    if scale:
        with (folder / "subject.toml").open("a") as fh:
            fh.write("[force.scale]\nseat_Fz = 40.0\nfoot_Fz = 40.0\n")
    return folder, np.array(truth["recordings"][0]["seat_off_s"])


@pytest.mark.parametrize("unit", ["", "V"])
def test_force_in_volts_is_named_at_ingest_and_at_the_seat_threshold(tmp_path, unit):
    """A raw chair in volts without [force.scale]: ingest warns once per vertical channel (the
    unit, the size against the body weight, [force.scale]), stored with the dataset; the seat's
    p2 threshold then fails with the unit named; the feet alone still give the seat-offs
    (unit-free) within 30 ms of the truth. With [force.scale] no such warning."""
    from sitstand_cli import steps
    from sitstand_cli.errors import SitstandWarning
    from sitstand_cli.steps.ingest import ingest_subject

    subj, truth = _volt_subject(tmp_path / "raw", unit, scale=False)
    assert truth.size == 5
    said = "has no unit" if not unit else "is in 'V', not N"
    with pytest.warns(SitstandWarning) as caught:
        ingest_subject(subj, tmp_path / "ds")
    notes = [str(w.message) for w in caught if "[force.scale]" in str(w.message)]
    assert len(notes) == 2 and all(said in n and "of the body weight of 70 kg" in n for n in notes), notes
    assert any("'Fz_seat' (seat_Fz)" in n for n in notes) and any("'Fz_feet' (foot_Fz)" in n for n in notes)
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert sum("[force.scale]" in w for w in manifest["steps"][0]["warnings"]) == 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        steps.run_filter(tmp_path / "ds")
        with pytest.raises(SitstandError, match=r"never falls below p2 = 5.0 N.*seat force seat_Fz was ingested "
                                                r"(without a unit|in 'V'), not N: give \[force.scale\] seat_Fz.*newtons\) or "
                                                r"--seat-off-source foot \(unit-free\)"):
            steps.run_segment_phases(tmp_path / "ds")
        steps.run_segment_phases(tmp_path / "ds", steps.PhaseParams(seat_off_source="foot"), force=True)
    reps = read_arrays(tmp_path / "ds" / "phases" / "repetitions.parquet")[0]
    kept = ~np.asarray(reps["dropped"], bool)
    found = np.asarray(reps["seat_off_s"], float)
    assert found.size == truth.size and np.all(np.abs(found - truth) < 0.030), found - truth
    assert kept.sum() == truth.size
    # scaled: no unit warning, and the seat plate works
    subj2, _ = _volt_subject(tmp_path / "scaled", unit, scale=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ingest_subject(subj2, tmp_path / "ds2")
    assert not [w for w in caught if "[force.scale]" in str(w.message)]


def test_feet_only_chair_from_init_to_seat_offs(tmp_path):
    """Protocol 4 end to end as a new user meets it: synth's feet-only chair in raw volts,
    `init CSV --out S`, only the mass and the height written in, then ingest (the unit warning),
    filter, segment-phases: the five seat-offs from the feet, within 30 ms of the truth."""
    from typer.testing import CliRunner

    from sitstand_cli.cli import app
    from sitstand_cli.synth import make_chair_subject

    lab = make_chair_subject(tmp_path / "lab", 7, rate_hz=128.0)
    truth = np.array(json.loads((lab / "truth.json").read_text())["recordings"][0]["seat_off_s"])
    runner = CliRunner()
    res = runner.invoke(app, ["init", str(lab / "chair01.csv"), "--out", str(tmp_path / "S")])
    assert res.exit_code == 0, res.output
    toml = tmp_path / "S" / "subject.toml"
    text = toml.read_text()
    assert 'foot_Fz = "Fz_feet"' in text
    lines = [("body_mass_kg = 70.0" if "# body_mass_kg" in ln else "height_m = 1.70" if "# height_m" in ln else ln)
             for ln in text.splitlines()]
    toml.write_text("\n".join(lines) + "\n")
    ds = tmp_path / "D"
    res = runner.invoke(app, ["ingest", str(tmp_path / "S"), "--out", str(ds)])
    assert res.exit_code == 0, res.output
    assert "has no unit, and its values reach only" in res.output and "[force.scale] foot_Fz" in res.output
    for args in (["filter", str(ds)], ["segment-phases", str(ds)]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
    assert "seat-off from: chair01 foot" in res.output and "5 repetitions (0 dropped)" in res.output
    found = pd.read_parquet(ds / "phases" / "repetitions.parquet")["seat_off_s"].to_numpy()
    assert found.size == 5 and np.all(np.abs(found - truth) < 0.030), found - truth


def test_make_chair_subject_writes_the_rises_in_volts_atomically(tmp_path):
    from sitstand_cli.synth import force_rises, make_chair_subject

    out = make_chair_subject(tmp_path / "chair", 2, recordings=2, rate_hz=64.0, seat=True, noise_n=0.5)
    assert sorted(p.name for p in out.iterdir()) == ["chair01.csv", "chair02.csv", "subject.toml", "truth.json"]
    d = pd.read_csv(out / "chair02.csv")
    r = force_rises(3, rate_hz=64.0, noise_n=0.5)  # recording k from seed + k
    np.testing.assert_allclose(d["Fz_feet"], 0.025 * r.foot_fz_n + 1.1, rtol=1e-8)
    np.testing.assert_allclose(d["Fz_seat"], 0.025 * r.seat_fz_n + 0.7, rtol=1e-8)
    truth = json.loads((out / "truth.json").read_text())
    np.testing.assert_allclose(truth["recordings"][1]["seat_off_s"], r.seat_off_s)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left
    with pytest.raises(SitstandError, match="is not empty"):
        make_chair_subject(out, 5)
    np.testing.assert_allclose(pd.read_csv(out / "chair02.csv")["Fz_feet"], d["Fz_feet"])  # untouched
    with pytest.raises(SitstandError, match="volts_per_newton"):
        make_chair_subject(tmp_path / "bad", volts_per_newton=-1.0)
    assert not (tmp_path / "bad").exists()


def test_report_names_the_foot_method():
    from sitstand_cli.report.phases import _seat_off_and_zero

    class _Ctx:
        def step(self, name):
            assert name == "segment-phases"
            return {"summary": {"seat_off_source": {"chair01": {"source": "foot", "method": "force rate"},
                                                    "sts01": {"source": "seat"}}}}

    html = _seat_off_and_zero(_Ctx())
    assert "foot (force rate)" in html and "no seat force" in html
