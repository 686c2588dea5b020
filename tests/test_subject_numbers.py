"""Issue 22 item 2: the subject file's numbers beyond the body (MVC values, [force.scale],
[force.offset]) finite and within a stated range (io/subject.py NUMBER_RANGES), refused in one
line naming the file, key, value and range — before anything is read or written."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandError
from sitstand_cli.io.subject import NUMBER_RANGES, load_subject
from test_ingest import make_subject

runner = CliRunner()



def _subject(tmp_path: Path, mvc: str = "0.5", scale: str | None = None, offset: str | None = None) -> Path:
    subj = make_subject(tmp_path / "subj")
    text = (subj / "subject.toml").read_text().replace("TA = 0.5", f"TA = {mvc}")
    extra = ""
    if scale is not None:
        extra += f"\n[force.scale]\nseat_Fz = {scale}\n"
    if offset is not None:
        extra += f"\n[force.offset]\nseat_Fz = {offset}\n"
    (subj / "subject.toml").write_text(text + extra)
    return subj


@pytest.mark.parametrize("value", ["1e-9", "0.5", "120.0", "40000", "1e9"])
def test_mvc_values_in_range_are_read(tmp_path: Path, value: str) -> None:
    assert load_subject(_subject(tmp_path, mvc=value)).mvc["TA"] == pytest.approx(float(value), rel=1e-12)


@pytest.mark.parametrize("value", ["1e-300", "1e300", "9.9e-10", "1.01e9", "0", "-1", "nan", "inf", "-inf",
                                   "1000000000000000000000000000000", '"big"', "true", "[1, 2]", "{a = 1}"])
def test_mvc_values_out_of_range_are_one_line(tmp_path: Path, value: str) -> None:
    subj = _subject(tmp_path, mvc=value)
    with pytest.raises(SitstandError) as info:
        load_subject(subj)
    message = str(info.value)
    assert message.startswith(f"{subj / 'subject.toml'}: emg.mvc.TA: ") and "\n" not in message, message
    result = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert "emg.mvc.TA" in result.output and not (tmp_path / "ds").exists()


def test_the_range_is_stated(tmp_path: Path) -> None:
    subj = _subject(tmp_path, mvc="1e300")
    with pytest.raises(SitstandError) as info:
        load_subject(subj)
    lo, hi, what = NUMBER_RANGES["emg.mvc"]
    assert str(info.value) == (f"{subj / 'subject.toml'}: emg.mvc.TA: 1e+300 is outside 1e-09…1e+09 ({what}): "
                               "a wrong unit or a typo?")
    subj = _subject(tmp_path / "b", scale="1e-300")
    with pytest.raises(SitstandError, match=r"force\.scale\.seat_Fz: 1e-300 is outside 1e-06…1e\+06 \(N per unit"):
        load_subject(subj)


@pytest.mark.parametrize(("scale", "ok"), [("1e-6", True), ("-1e6", True), ("1000.0", True), ("-250", True),
                                           ("1e-300", False), ("1e300", False), ("-1e300", False), ("9e-7", False),
                                           ("0", False), ("nan", False), ("inf", False), ('"x"', False)])
def test_force_scale_range(tmp_path: Path, scale: str, ok: bool) -> None:
    subj = _subject(tmp_path, scale=scale)
    if ok:
        assert load_subject(subj).force_scale["seat_Fz"] == pytest.approx(float(scale), rel=1e-12)
        return
    with pytest.raises(SitstandError) as info:
        load_subject(subj)
    assert str(info.value).startswith(f"{subj / 'subject.toml'}: force.scale.seat_Fz: "), str(info.value)


@pytest.mark.parametrize(("offset", "ok"), [("0", True), ("-12.5", True), ("1e9", True), ("1e300", False), ("-inf", False)])
def test_force_offset_range(tmp_path: Path, offset: str, ok: bool) -> None:
    subj = _subject(tmp_path, offset=offset)
    if ok:
        assert load_subject(subj).force_offset["seat_Fz"] == pytest.approx(float(offset), rel=1e-12)
        return
    with pytest.raises(SitstandError, match=r"force\.offset\.seat_Fz: "):
        load_subject(subj)


def test_a_huge_scale_through_ingest_is_one_line(tmp_path: Path) -> None:
    """The shape of the report's traceback (a force scale of 1e308 overflowed inside ingest)."""
    subj = _subject(tmp_path, scale="1e308")
    result = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert result.exit_code == 1 and len(lines) == 1 and "force.scale.seat_Fz: 1e+308 is outside" in lines[0], result.output
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize(("offset", "ok"), [("0.25", True), ("-86400", True), ("86401", False), ("1e300", False)])
def test_force_time_offset_range(tmp_path: Path, offset: str, ok: bool) -> None:
    subj = make_subject(tmp_path / "subj")
    path = subj / "subject.toml"
    path.write_text(path.read_text().replace("force_time_offset_s = 0.25", f"force_time_offset_s = {offset}"))
    if ok:
        assert load_subject(subj).recordings[0].force_time_offset_s == pytest.approx(float(offset), rel=1e-12)
        return
    with pytest.raises(SitstandError, match=r"subject\.toml: recording\[1\]\.force_time_offset_s: .* is outside 0…86400"):
        load_subject(subj)


def test_a_control_character_in_a_key_is_shown_escaped(tmp_path: Path) -> None:
    """A NUL (or ESC) quoted from the subject file reaches the terminal escaped, on one line."""
    subj = make_subject(tmp_path / "subj")
    path = subj / "subject.toml"
    path.write_text(path.read_text().replace("TA = 0.5", '"T\\u0000A\\u001b[31m" = 0.5'))
    result = runner.invoke(app, ["ingest", str(subj), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 1 and "\x00" not in result.output and "\x1b" not in result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "emg.mvc.T\\x00A\\x1b[31m: an MVC value for a muscle not mapped" in lines[0], result.output
