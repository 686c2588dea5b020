"""Fuzzing the way in (issue 15): generated malformed CSV, TOML, C3D headers and TRC thrown at the
importers, the subject loader, the config loader and ingest.

The properties, for every generated input:

* the only exception is :class:`SitstandError` (the CLI prints it as one line and exits 1): no
  traceback, and for the C3D reader, which calls into C++, no crash of the process;
* a failed ingest leaves nothing in the dataset folder;
* an accepted file's numbers are finite, or reported: a channel holding NaN or ±inf is named in
  the recording's warnings (a channel with no number at all is refused by ingest where it is
  used); marker coordinates are finite or NaN (missing); times and rates are finite and the
  times strictly increasing.

Hypothesis runs derandomised (the same examples on every machine, no example database written)
with modest example counts, so the suite stays fast (see ``max_examples`` below).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis", reason="the fuzz suite needs hypothesis (pip install -e '.[test]')")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from sitstand_cli.chain import ChainOptions  # noqa: E402
from sitstand_cli.errors import SitstandError, SitstandWarning  # noqa: E402
from sitstand_cli.guard import load_config_file  # noqa: E402
from sitstand_cli.steps.ingest import ingest_subject  # noqa: E402
from sitstand_cli.plugins import get_importer, loaded_importers  # noqa: E402
from sitstand_cli.recording import Recording  # noqa: E402
from sitstand_cli.io.store import read_arrays  # noqa: E402
from sitstand_cli.io.subject import load_subject  # noqa: E402
from test_ingest import make_subject  # noqa: E402


def fuzz(n: int) -> settings:
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


def check_recording(rec: Recording) -> None:
    """An accepted file: finite numbers, or named in the warnings; sane times."""
    notes = "\n".join(rec.warnings)
    for stream in (rec.analogs, rec.markers):
        if stream is None:
            continue
        assert math.isfinite(stream.rate_hz) and stream.rate_hz > 0, stream.rate_hz
        t = stream.time_s
        assert np.all(np.isfinite(t)), "non-finite times"
        assert t.size < 2 or np.all(np.diff(t) > 0), "times not strictly increasing"
    if rec.analogs is not None:
        bad = ~np.isfinite(rec.analogs.data)
        for j in np.flatnonzero(bad.any(axis=0) & ~bad.all(axis=0)):
            assert f"channel {rec.analogs.labels[j]!r}" in notes, (rec.analogs.labels[j], notes)
    if rec.markers is not None:
        assert not np.isinf(rec.markers.positions_m).any(), "infinite marker coordinates"


def read_or_refuse(importer, path: Path, options: dict | None = None) -> Recording | None:
    """The importer's answer: a checked Recording, or None after a one-line SitstandError."""
    try:
        rec = importer.read(path, options or {})
    except SitstandError as exc:
        message = str(exc)
        assert message and "\n" not in message, repr(message)
        return None
    check_recording(rec)
    return rec


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


# -- CSV ----------------------------------------------------------------------------------------

NAMES = ["Seat_Fz [N]", "Seat_Fx (N)", "EMG1", "EMG1", "", " ", "a;b", "x [mV]", "\u00e9mg", "Foot_Fz [", "time2"]
TIME_NAMES = ["time", "Time (s)", "time [ms]", "t", "time_ms", "time [h]", "Zeit", None]
CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
    st.integers(-10**6, 10**6).map(str),
    st.sampled_from(["", " ", "NaN", "nan", "inf", "-inf", "1e400", "-1e400", "1e300", "abc", "1,5", "0x10",
                     "\"3\"", "1.2.3", "--1", "\u00a0", "1e-400"]),
)


@st.composite
def csv_texts(draw) -> tuple[bytes, dict]:
    delimiter = draw(st.sampled_from([",", ";", "\t"]))
    time_name = draw(st.sampled_from(TIME_NAMES))
    names = draw(st.lists(st.sampled_from(NAMES), min_size=1, max_size=4))
    n_rows = draw(st.integers(0, 25))
    rate = draw(st.sampled_from([1000.0, 64.0, 1.0, 0.5]))
    header = ([time_name] if time_name else []) + names
    rows = []
    for i in range(n_rows):
        cells = ([repr(i / rate + draw(st.sampled_from([0.0, 0.0, 0.0, 1e-3, -1.0])) / rate)] if time_name else [])
        cells += [draw(CELLS) if draw(st.integers(0, 4)) == 0 else repr(0.1 * i + j) for j in range(len(names))]
        shape = draw(st.integers(0, 9))
        if shape == 0:
            cells = cells[:-1]          # a short row
        elif shape == 1:
            cells = cells + ["7"]       # a long row
        rows.append(delimiter.join(cells))
    text = "\n".join([delimiter.join(header)] + rows) + draw(st.sampled_from(["\n", "", "\n\n"]))
    raw = text.encode("utf-8")
    if draw(st.integers(0, 5)) == 0:   # a stray byte that is not UTF-8, or a NUL
        at = draw(st.integers(0, len(raw)))
        raw = raw[:at] + draw(st.sampled_from([b"\xff", b"\xe9", b"\x00", b"\r"])) + raw[at:]
    options = draw(st.sampled_from([{}, {}, {"rate_hz": 100.0}, {"resample": True}, {"rate_hz": -1.0}]))
    return raw, options


@fuzz(60)
@given(case=csv_texts())
def test_csv_importer_generated_tables(work: Path, case: tuple[bytes, dict]) -> None:
    raw, options = case
    path = work / "table.csv"
    path.write_bytes(raw)
    read_or_refuse(get_importer("csv"), path, options)


VICON = """Devices
1000
,,Seat,,
Frame,Sub Frame,Fx,Fz
,,N,N
1,0,1.0,400.0
1,1,1.1,401.0
2,0,1.2,402.0
2,1,1.3,403.0

Trajectories
500
,,LANK,,,RANK,,
Frame,Sub Frame,X,Y,Z,X,Y,Z
,,mm,mm,mm,mm,mm,mm
1,0,10,20,30,11,21,31
2,0,10,20,30,11,21,31
3,0,10,20,30,,,
"""


@st.composite
def mutated(draw, text: str) -> bytes:
    """Character-level damage: replace, insert or delete a few characters or lines."""
    lines = text.splitlines(keepends=True)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["replace", "insert", "delete", "drop-line", "dup-line", "cut"]))
        joined = "".join(lines)
        if not joined:
            break
        at = draw(st.integers(0, max(len(joined) - 1, 0)))
        piece = draw(st.sampled_from([",", ";", "\t", "\n", "x", "-", "9", ".", "e", "nan", "inf", "1e999", " ", "", "\"", "#"]))
        if op == "replace":
            joined = joined[:at] + piece + joined[at + 1:]
        elif op == "insert":
            joined = joined[:at] + piece + joined[at:]
        elif op == "delete":
            joined = joined[:at] + joined[at + draw(st.integers(1, 5)):]
        elif op == "cut":
            joined = joined[:at]
        lines = joined.splitlines(keepends=True)
        if op in ("drop-line", "dup-line") and lines:
            k = draw(st.integers(0, len(lines) - 1))
            lines = lines[:k] + ([lines[k]] * 2 if op == "dup-line" else []) + lines[k + 1:]
    return "".join(lines).encode("utf-8")


@fuzz(100)
@given(raw=mutated(VICON))
def test_csv_importer_damaged_vicon_export(work: Path, raw: bytes) -> None:
    path = work / "vicon.csv"
    path.write_bytes(raw)
    read_or_refuse(get_importer("csv"), path)


# -- TRC ----------------------------------------------------------------------------------------

def trc_text(n_frames: int = 6, rate: float = 100.0, sep: str = "\t") -> str:
    markers = ["LANK", "RANK"]
    head = [sep.join(["PathFileType", "4", "(X/Y/Z)", "t.trc"]),
            sep.join(["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                      "OrigDataStartFrame", "OrigNumFrames"]),
            sep.join([f"{rate:g}", f"{rate:g}", str(n_frames), str(len(markers)), "mm", f"{rate:g}", "1", str(n_frames)]),
            sep.join(["Frame#", "Time"] + [x for m in markers for x in (m, "", "")]),
            sep.join(["", ""] + [f"{a}{k + 1}" for k in range(len(markers)) for a in "XYZ"]),
            ""]
    rows = [sep.join([str(i + 1), f"{i / rate:.5f}"] + [f"{100.0 * (k + 1) + i:.3f}" for k in range(6)])
            for i in range(n_frames)]
    return "\n".join(head + rows) + "\n"


def trc_importers() -> list:
    """The CSV importer (as ``--importer csv``) and every loaded importer that reads .trc."""
    found = {"csv": get_importer("csv")}
    found.update({name: imp for name, imp in loaded_importers().items() if "trc" in getattr(imp, "kinds", ())})
    return list(found.values())


@fuzz(60)
@given(raw=mutated(trc_text()), sep=st.sampled_from(["\t", ","]))
def test_trc_damaged(work: Path, raw: bytes, sep: str) -> None:
    if sep == ",":
        raw = raw.replace(b"\t", b",")
    path = work / "markers.trc"
    path.write_bytes(raw)
    for importer in trc_importers():
        read_or_refuse(importer, path)


def test_trc_importers_found() -> None:
    """The TRC fuzzing covers what is installed: the CSV importer always, a TRC reader if any."""
    names = [imp.name for imp in trc_importers()]
    assert names[0] == "csv"


# -- TOML: the subject file and --config ------------------------------------------------------

TOML_VALUES = st.one_of(
    st.sampled_from(['"text"', '""', "0", "-1", "70.0", "1e30", "nan", "inf", "-inf", "true", "[]", "[1, 2]",
                     '["LANK"]', "{}", '{a = 1}', '"../outside.c3d"', '"/etc/passwd"', '"sts01.c3d"', "1979-05-27",
                     '"EMG_TA"', '"\u00e9"', "0x10", "2.5", '"none"', '"EMG_NOPE"']),
)
SUBJECT_KEYS = ["format", "subject.id", "subject.body_mass_kg", "subject.height_m", "subject.sex",
                "subject.chair_height_m", "recording.file", "recording.name", "recording.force_file",
                "recording.force_time_offset_s", "recording.role", "recording.importer", "recording.options",
                "emg.TA", "emg.BICEPS", "emg.mvc.TA", "markers.ankle", "markers.toe", "force.seat_Fz",
                "force.scale.seat_Fz", "force.offset.foot_Fz", "extra"]


def _set_in_toml(text: str, dotted: str, value: str) -> str:
    """The subject file with ``dotted`` set to ``value`` (raw TOML), or the key added to its table."""
    table, _, key = dotted.rpartition(".")
    lines = text.splitlines()
    header = {"": None, "recording": "[[recording]]"}.get(table, f"[{table}]")
    start = 0 if header is None else next((i + 1 for i, ln in enumerate(lines) if ln.strip() == header), None)
    if start is None:
        return text + f"\n[{table}]\n{key} = {value}\n"
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("[")), len(lines))
    for i in range(start, end):
        if lines[i].split("=")[0].strip() == key:
            lines[i] = f"{key} = {value}"
            return "\n".join(lines) + "\n"
    lines.insert(start if header is not None else 0, f"{key} = {value}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def subject(work: Path) -> Path:
    return make_subject(work / "subject")


@fuzz(120)
@given(edits=st.lists(st.tuples(st.sampled_from(SUBJECT_KEYS), TOML_VALUES), min_size=1, max_size=3),
       damage=st.integers(0, 5), data=st.data())
def test_subject_loader(subject: Path, edits: list, damage: int, data) -> None:
    original = (subject / "subject.toml").read_text()
    text = original
    for key, value in edits:
        text = _set_in_toml(text, key, value)
    raw = text.encode("utf-8") if damage else data.draw(mutated(text))
    try:
        (subject / "subject.toml").write_bytes(raw)
        try:
            subj = load_subject(subject)
        except SitstandError as exc:
            assert "\n" not in str(exc) and "subject.toml" in str(exc), str(exc)
            return
        assert math.isfinite(subj.body_mass_kg) and subj.body_mass_kg > 0
        assert math.isfinite(subj.height_m) and subj.height_m > 0
        for spec in subj.recordings:  # paths stay inside the subject folder
            for f in (spec.file, spec.force_file):
                if f is not None:
                    f.resolve().relative_to(subject.resolve())
    finally:
        (subject / "subject.toml").write_text(original)


CONFIG_KEYS = {
    "filter": ["emg_highpass_hz", "emg_order", "emg_envelope_hz", "correct_cutoff", "max_gap_s", "bogus"],
    "segment-phases": ["p2_n", "tare", "synergy_points", "angles", "angle_lowpass_hz"],
    "invdyn": ["segments", "viscosity_nms_per_rad", "reserve_weight"],
    "extract-synergies": ["threshold", "rule", "n_max", "seed"],
    "simulate": ["delay_s", "drop_synergies", "sweep", "preset"],
    "filtre": ["emg_order"],
}


@st.composite
def config_texts(draw) -> str:
    text = draw(st.sampled_from(["", "", "emg_order = 2\n", "filter = 1\n", "\xe9 = 1\n"]))
    for table in draw(st.lists(st.sampled_from(sorted(CONFIG_KEYS)), max_size=4, unique=True)):
        keys = draw(st.lists(st.sampled_from(CONFIG_KEYS[table]), min_size=1, max_size=3, unique=True))
        text += f"[{table}]\n" + "".join(f"{k} = {draw(TOML_VALUES)}\n" for k in keys)
    return text


@fuzz(60)
@given(text=config_texts())
def test_config_loader(work: Path, text: str) -> None:
    path = work / "config.toml"
    path.write_text(text, encoding="utf-8")
    try:
        ChainOptions.from_config(load_config_file(path), str(path)).check()
    except SitstandError as exc:
        assert "\n" not in str(exc) and "config.toml" in str(exc), str(exc)


# -- ingest: nothing half-written, numbers finite or reported ----------------------------------

@fuzz(25)
@given(case=csv_texts())
def test_ingest_with_a_generated_force_file(work: Path, subject: Path, case: tuple[bytes, dict]) -> None:
    raw, _ = case
    header = b"time,Seat_Fx [N],Seat_Fz [N],Foot_Fx [N],Foot_Fz [N]\n"
    body = raw.split(b"\n", 1)[1] if b"\n" in raw else b""
    force = subject / "sts01_force.csv"
    original = force.read_bytes()
    ds = work / "ds"
    shutil.rmtree(ds, ignore_errors=True)
    try:
        force.write_bytes(header + body)
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always", SitstandWarning)
            try:
                result = ingest_subject(subject, ds)
            except SitstandError as exc:
                assert "\n" not in str(exc)
                assert not ds.exists() or not [p for p in ds.rglob("*") if p.name != ".sitstand.lock"]
                return
        notes = "\n".join(result.warnings)
        for rel in result.outputs:
            columns, meta = read_arrays(ds / rel)
            for name, values in columns.items():
                if values.dtype.kind != "f" or np.isfinite(values).all():
                    continue
                if meta["stream"] == "markers":  # NaN is a missing marker (a gap, reported by filter)
                    assert not np.isinf(values).any(), (rel, name)
                else:
                    label = meta["channel_map"][name]
                    assert f"channel {label!r}" in notes and meta["source"]["path"] in notes, (rel, name, notes)
    finally:
        force.write_bytes(original)


# -- C3D headers: in a child process, so that a crash of the C++ reader fails the test --------------

C3D_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from pathlib import Path
    import numpy as np
    from hypothesis import given, settings, HealthCheck, strategies as st
    from conftest import write_c3d
    from test_fuzz import read_or_refuse
    from sitstand_c3d import C3DImporter

    work = Path({work!r})
    rng = np.random.default_rng(0)
    base = write_c3d(work / "base.c3d", markers_m=0.5 + 0.01 * rng.standard_normal((40, 3, 3)),
                     marker_labels=["LANK", "RANK", "LSHO"], analogs=1e-4 * rng.standard_normal((200, 2)),
                     analog_labels=["EMG1", "EMG2"], analog_units=["V", "V"]).read_bytes()
    # a second base with a type-2 force platform (FORCE_PLATFORM parameters damaged too)
    import ezc3d
    plate = write_c3d(work / "plate.c3d", markers_m=0.5 + 0.01 * rng.standard_normal((40, 2, 3)),
                      marker_labels=["LANK", "RANK"],
                      analogs=np.column_stack([rng.standard_normal((200, 2)), 700 + rng.standard_normal((200, 1)),
                                               rng.standard_normal((200, 3))]),
                      analog_labels=["Fx1", "Fy1", "Fz1", "Mx1", "My1", "Mz1"],
                      analog_units=["N", "N", "N", "Nmm", "Nmm", "Nmm"])
    c3d = ezc3d.c3d(str(plate))
    fp = c3d["parameters"]["FORCE_PLATFORM"]
    fp["USED"]["value"] = [1]
    fp["TYPE"]["value"] = [2]
    fp["CHANNEL"]["value"] = np.arange(1, 7).reshape(6, 1)
    fp["CORNERS"]["value"] = np.array([[200.0, 0, 0], [0, 0, 0], [0, 400.0, 0], [200.0, 400.0, 0]]).T[:, :, None]
    fp["ORIGIN"]["value"] = np.array([[0.0], [0.0], [-40.0]])
    fp["ZERO"]["value"] = [1, 0]
    c3d.write(str(plate))
    assert len(C3DImporter().read(plate, {{}}).platforms) == 1
    bases = [base, plate.read_bytes()]
    importer = C3DImporter()
    seen = {{"ok": 0, "refused": 0}}

    @settings(max_examples={n}, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(edits=st.lists(st.tuples(st.integers(0, 1535), st.integers(0, 255)), min_size=1, max_size=4),
           cut=st.one_of(st.none(), st.integers(0, 6000)), which=st.sampled_from([0, 1]))
    def run(edits, cut, which):
        raw = bytearray(bases[which])
        for at, value in edits:
            raw[at] = value
        raw = bytes(raw[:cut] if cut is not None else raw)
        path = work / "case.c3d"
        path.write_bytes(raw)  # left behind if the reader crashes: the case to look at
        seen["ok" if read_or_refuse(importer, path) is not None else "refused"] += 1

    run()
    print(seen["ok"], seen["refused"])
""")


def test_c3d_damaged_headers_and_parameters(work: Path) -> None:
    folder = work / "c3d"
    folder.mkdir(exist_ok=True)
    script = C3D_SCRIPT.format(tests=str(Path(__file__).parent), work=str(folder), n=300)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600,
                          cwd=folder, env=os.environ | {"PYTHONWARNINGS": "ignore"})
    if proc.returncode < 0:
        pytest.fail(f"the C3D reader crashed (signal {-proc.returncode}) on {folder / 'case.c3d'}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    ok, refused = map(int, proc.stdout.split()[-2:])
    assert ok > 0 and refused > 0, (ok, refused)  # the damage reaches both outcomes
