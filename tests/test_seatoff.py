"""Seat-off without a seat sensor (issue 14 item 2): foot force, hip rise, events, and invdyn's
seat force from the momentum balance. Analytic cases, the Eurobench chair (seat and feet
plates), and the synthetic subject with its seat force removed."""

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
    from the command line give the 5 repetitions of the seat-plate run, within 50 ms."""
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
    d = seat_offs["feet"] - seat_offs["seat"]
    assert np.all(np.abs(d) < 0.050), d
