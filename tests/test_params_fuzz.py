"""Issue 22 item 2 and 6, issue 23 item 2: every step parameter's value checked from its one
declaration (sitstand_cli/params.py), before any work.

The cases are generated from the declarations: for every declared field of every step's
parameter dataclass, its boundaries (lo, hi, just outside them), non-finite numbers (nan, inf,
-inf), huge ones (1e308, 10**30), wrong types (a string, a bool, a list, a nested table, a
nested array), a NUL character and an over-long string. Whether each case is allowed is decided
here, by construction of the case (an integer one below the lower bound is refused, a word of
the declared choices is allowed), not by asking the checker. Each case goes

* through the dataclass check (:func:`check_params`) and the override of a config table;
* through ``--config`` of the step's CLI command (CliRunner), on a folder that is no dataset:
  an allowed value reaches the step, which refuses the folder ("not a sitstand dataset"); a
  refused value is one line naming the config file, the step, the key and what is allowed — and
  never a traceback;
* through the chain (``sitstand run --config``'s :class:`ChainOptions`).

The suite takes seconds: every refusal happens at the check, before a dataset is read.
"""

from __future__ import annotations

import math
import re
import typing
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from typer.main import get_command

from sitstand_cli import steps
from sitstand_cli.chain import ChainOptions
from sitstand_cli.cli import app
from sitstand_cli.errors import SitstandError
from sitstand_cli.params import Param, _parts, check_params, declarations

runner = CliRunner()
#: The CLI as a click command, built once (typer's runner rebuilds it on every call).
CLI = get_command(app)

#: One spec per parameter class (the extract-synergies specs share theirs), in the chain's order.
SPECS = list({spec.params: spec for spec in steps.STEPS if spec.params is not None}.values())


def _kinds(tp: Any) -> tuple[set[Any], bool, Any]:
    """The scalar kinds of a field's annotation, whether None is allowed, and a tuple's element."""
    alts, none_ok = _parts(tp)
    item = None
    kinds = set()
    for a in alts:
        if typing.get_origin(a) is tuple:
            item = typing.get_args(a)[0]
        else:
            kinds.add(a)
    return kinds, none_ok, item


def _numbers(kind: Any, decl: Param) -> list[tuple[Any, bool]]:
    """Boundary, non-finite and huge numbers for a numeric kind, with whether each is allowed."""
    cases: list[tuple[Any, bool]] = []
    lo, hi = decl.range if decl.range is not None else (None, None)
    if kind is int:
        assert lo is not None and hi is not None, "every integer parameter has a declared range"
        cases += [(int(lo), not decl.above), (int(hi), True), (int(lo) - 1, False), (int(hi) + 1, False),
                  (10**30, False), (-(10**30), False), (2.5, False)]
    else:
        assert lo is not None and hi is not None, "every number parameter has a declared range"
        step = max(abs(hi), 1.0) * 1e-6
        cases += [(float(lo), not decl.above), (float(hi), True), (float(hi) + step, False),
                  (float(lo) - abs(lo) * 1e-3 if lo != 0 else -1e-3, False),
                  (1e308, False), (-1e308, False), (10**30, False), (float("nan"), False),
                  (float("inf"), False), (float("-inf"), False)]
        if lo <= 0.5 * (lo + hi) <= hi:
            cases.append((0.5 * (lo + hi), True))
    return cases


def cases_for(decl: Param, tp: Any) -> list[tuple[Any, bool]]:
    """(value, allowed) for one declared field."""
    kinds, none_ok, item = _kinds(tp)
    free_string = str in kinds and not decl.choices and not decl.pattern
    out: list[tuple[Any, bool]] = [(None, none_ok)]
    numeric = [k for k in kinds if k in (int, float)]
    for kind in numeric:
        out += _numbers(kind, decl)
    if str in kinds:
        out += [(c, True) for c in decl.choices]
        out += [(c, True) for c in decl.examples] + ([("x" * 8, False)] if decl.pattern else [])
        out += [("a\x00b", False), ("a\nb", False), ("x" * (decl.max_len + 1), False),
                ("x" * decl.max_len, free_string)]
    if bool in kinds:
        out += [(True, True), (False, True)]
    else:
        out += [(True, False), (False, False)]
    if item is not None:  # a list: its elements like scalars of the element type
        element = _numbers(item, decl) if item in (int, float) else [
            *[(e, True) for e in (decl.examples or ("ok",))], ("a\x00b", False), ("x" * (decl.item_len + 1), False)]
        out += [([v], ok) for v, ok in element if not isinstance(v, float) or math.isfinite(v)]
        out += [([], True), ([element[0][0]] * (decl.max_len + 1), False), ("x", False),
                ([[1]], False), ([{"a": 1}], False)]
    else:
        out += [([1, 2], False), ([[[1.0]]], False)]
    out += [({"a": {"b": 1}}, False)]
    if not free_string and not numeric:
        out += [("x", False), (1, False), (0.5, False)]
    elif not free_string:
        out += [("x", "x" in decl.choices)]
    else:
        out += [("x", True), (1, False)]
    return out


#: Values allowed by their own declaration but refused together with the other fields' defaults
#: (the class' ``combination_error``): a delay of 0 with the default gains = 'design'.
REFUSED_WITH_THE_DEFAULTS = {("simulate", "delay_s", "0.0")}


def all_cases() -> list[tuple[Any, str, str, Any, bool]]:
    found = []
    for spec in SPECS:
        for name, (decl, tp, _) in declarations(spec.params).items():
            if decl is None:
                continue  # test_every_field_of_every_step_is_declared names it
            for value, ok in cases_for(decl, tp):
                ok = ok and (spec.config_table, name, repr(value)) not in REFUSED_WITH_THE_DEFAULTS
                found.append((spec, name, repr(value)[:40], value, ok))
    return found


CASES = all_cases()


def _shape(value: Any) -> str:
    """The class of a generated value (for the CLI's sample: one case per class and field)."""
    if isinstance(value, float) and not math.isfinite(value):
        return "non-finite"
    if isinstance(value, (int, float)) and not isinstance(value, bool) and abs(value) > 1e20:
        return "huge"
    return type(value).__name__


def cli_sample(cases: list[tuple[Any, str, str, Any, bool]]) -> list[tuple[Any, str, str, Any, bool]]:
    """Per field, its first allowed case, its first refused one, and its first refused
    non-finite, huge, nested-table and string values: the CLI's path after the TOML reader is
    the same for every refused value (the full set runs through the checks above)."""
    seen: set[tuple[str, str, str]] = set()
    out = []
    for case in cases:
        spec, name, _, value, ok = case
        kind = "ok" if ok else (_shape(value) if _shape(value) in ("non-finite", "huge", "dict", "str") else "refused")
        key = (spec.config_table, name, kind)
        if key not in seen and (ok or kind != "refused" or (spec.config_table, name, "first") not in seen):
            seen.add(key)
            if not ok:
                seen.add((spec.config_table, name, "first"))
            out.append(case)
    return out


CLI_CASES = cli_sample(CASES)


def _id(case: tuple[Any, str, str, Any, bool]) -> str:
    spec, name, shown, _, ok = case
    return f"{spec.config_table}.{name}={shown}{'' if ok else '!'}"


def test_every_field_of_every_step_is_declared() -> None:
    for spec in SPECS:
        for name, (decl, _, default) in declarations(spec.params).items():
            assert decl is not None, f"{spec.params.__name__}.{name}"
            assert decl.help, f"{spec.params.__name__}.{name} has no help"
        check_params(spec.params(), spec.config_table)  # the defaults are allowed
        check_params(spec.params(**spec.chain_base), spec.config_table)  # and the chain's values


def test_the_generator_covers_every_class_of_value() -> None:
    """A check of the generator itself: refused and allowed cases for every field, and the named
    shapes among them."""
    assert len(CASES) > 700
    for spec, name in FIELDS:
        mine = [ok for s, n, _, _, ok in CASES if s is spec and n == name]
        assert True in mine and False in mine, (spec.name, name)
    values = [v for *_, v, _ in CASES]
    assert any(isinstance(v, float) and math.isnan(v) for v in values)
    assert 10**30 in values and 1e308 in values and {"a": {"b": 1}} in values and "a\x00b" in values


def _assert_one_line(message: str, key: str) -> None:
    assert "\n" not in message and len(message) < 400, message
    assert f"parameter {key}" in message or f"parameters: {key} = " in message, message
    assert "expected" in message or "give" in message, message


#: Every declared field: the tests below run all of a field's cases in one test (fast; a failure
#: names the case).
FIELDS = [(spec, name) for spec in SPECS for name, (decl, _, _) in declarations(spec.params).items() if decl is not None]


def _each(cases: list[tuple[Any, str, str, Any, bool]], field: tuple[Any, str], check: Any, *args: Any) -> None:
    spec, name = field
    mine = [c for c in cases if c[0] is spec and c[1] == name]
    assert mine
    for case in mine:
        try:
            check(case, *args)
        except BaseException as exc:  # noqa: BLE001 - re-raised, naming the case
            raise AssertionError(f"case {_id(case)}: {type(exc).__name__}: {exc}") from exc


def _field_id(field: tuple[Any, str]) -> str:
    return f"{field[0].config_table}.{field[1]}"


@pytest.mark.parametrize("field", FIELDS, ids=_field_id)
def test_dataclass_check(field: tuple[Any, str]) -> None:
    _each(CASES, field, _dataclass_case)


def _dataclass_case(case: tuple[Any, str, str, Any, bool]) -> None:
    spec, name, _, value, ok = case
    params = replace(spec.params(), **{name: value})
    if ok:
        assert check_params(params, spec.config_table) is params
    else:
        with pytest.raises(SitstandError) as info:
            check_params(params, spec.config_table)
        _assert_one_line(str(info.value), name)
        assert str(info.value).startswith((f"{spec.config_table} parameter {name} = ",
                                           f"{spec.config_table} parameters: {name} = "))


def _none_is_a_word(spec: Any, name: str) -> bool:
    """Whether the word "none" (how a config file or option says None) is a value of its own
    for this field: one of its words (tare, anatomical_zero), or any string of a free string
    field that cannot be None (seat_off_event_pattern)."""
    decl, tp, _ = declarations(spec.params)[name]
    kinds, none_ok, _ = _kinds(tp)
    return "none" in decl.choices or (str in kinds and not decl.choices and not decl.pattern and not none_ok)


def _toml(value: Any) -> str:
    """A value as TOML writes it (None as the word 'none', as a user would)."""
    if value is None:
        return '"none"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\x00", "\\u0000").replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"
    raise AssertionError(value)


def _config(path: Path, table: str, name: str, value: Any) -> Path:
    path.write_text(f'[{table}]\n{name} = {_toml(value)}\n', encoding="utf-8")
    return path


@pytest.mark.parametrize("field", FIELDS, ids=_field_id)
def test_config_override_and_chain(field: tuple[Any, str]) -> None:
    _each(CASES, field, _override_case)


def _override_case(case: tuple[Any, str, str, Any, bool]) -> None:
    spec, name, _, value, ok = case
    ok = ok or (value is None and _none_is_a_word(spec, name))
    raw = "none" if value is None else value
    table = {name: raw}
    if ok:
        got = spec.params().with_overrides(table, "c.toml")
        want = tuple(value) if isinstance(value, list) else value
        if value is None and _none_is_a_word(spec, name):
            want = "none"  # the word itself
        assert getattr(got, name) == want
        if name not in spec.chain_fixed:
            ChainOptions.from_config({spec.config_table: table}, "c.toml").check()
    else:
        with pytest.raises(SitstandError) as info:
            spec.params().with_overrides(table, "c.toml")
        _assert_one_line(str(info.value), name)
        assert str(info.value).startswith((f"c.toml: {spec.config_table} parameter {name} = ",
                                           f"c.toml: {spec.config_table} parameters: {name} = "))
        if name not in spec.chain_fixed:
            with pytest.raises(SitstandError) as info:
                ChainOptions.from_config({spec.config_table: table}, "c.toml").check()
            assert str(info.value).startswith((f"c.toml [{spec.config_table}]: {spec.config_table} parameter {name} = ",
                                               f"c.toml [{spec.config_table}]: {spec.config_table} parameters: {name} = "))


def _cli_args(spec: Any, folder: Path) -> list[str]:
    return [spec.command, str(folder)]


@pytest.mark.parametrize("field", FIELDS, ids=_field_id)
def test_cli_config(field: tuple[Any, str], tmp_path: Path) -> None:
    """Through ``--config`` of the step's command: exit 1, one line, no traceback; a refused value
    names the file, the step and the key; an allowed one reaches the step (which then refuses
    the folder that is no dataset)."""
    _each(CLI_CASES, field, _cli_case, tmp_path)


def _cli_case(case: tuple[Any, str, str, Any, bool], tmp_path: Path) -> None:
    spec, name, _, value, ok = case
    ok = ok or (value is None and _none_is_a_word(spec, name))
    if name == "source" and value == "table":
        return  # set by --table (no dataset): tested in test_synergies
    cfg = _config(tmp_path / "c.toml", spec.config_table, name, value)
    result = runner.invoke(CLI, _cli_args(spec, tmp_path / "nodata") + ["--config", str(cfg)])
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    if ok:
        assert "not a sitstand dataset" in lines[0], lines[0]
    else:
        assert (f"c.toml: {spec.config_table} parameter {name} = " in lines[0]
                or f"c.toml: {spec.config_table} parameters: {name} = " in lines[0]), lines[0]


# -- CLI options ------------------------------------------------------------------------------

def _options(spec: Any) -> dict[str, Any]:
    command = CLI.commands[spec.command]  # type: ignore[attr-defined]
    return {opt: p for p in command.params for opt in p.opts}


def _option_cases() -> list[tuple[Any, str, str, str, bool]]:
    """Number options given out of range, non-finite or huge on the command line."""
    found = []
    for spec in SPECS:
        opts = _options(spec)
        for name, (decl, tp, _) in declarations(spec.params).items():
            if decl is None or not decl.cli or decl.cli not in opts or getattr(opts[decl.cli], "is_flag", False):
                continue
            kinds, _, item = _kinds(tp)
            kind = item if item is not None else next((k for k in (int, float) if k in kinds), None)
            if kind not in (int, float):
                found.append((spec, name, decl.cli, "no-such-word" if decl.choices else "a\x01b", False))
                continue
            seen: set[tuple[str, bool]] = set()
            for value, ok in _numbers(kind, decl):  # the first of each class of value (cli_sample)
                ok = ok and (spec.config_table, name, repr(value)) not in REFUSED_WITH_THE_DEFAULTS
                if (_shape(value), ok) not in seen:
                    seen.add((_shape(value), ok))
                    found.append((spec, name, decl.cli, str(value), ok))
    return found


OPTION_CASES = _option_cases()


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.command)
def test_cli_options(spec: Any, tmp_path: Path) -> None:
    """Number options out of range, non-finite or huge, and words that are none of the choices,
    on the command line: exit 1 and one line naming the option (or click's own refusal of a text
    that is no integer, exit 2); allowed values reach the step."""
    for case in [c for c in OPTION_CASES if c[0] is spec]:
        try:
            _option_case(case, tmp_path)
        except BaseException as exc:  # noqa: BLE001 - re-raised, naming the case
            raise AssertionError(f"{case[2]} {case[3]!r}: {type(exc).__name__}: {exc}") from exc


def _option_case(case: tuple[Any, str, str, str, bool], tmp_path: Path) -> None:
    spec, name, option, text, ok = case
    result = runner.invoke(CLI, _cli_args(spec, tmp_path / "nodata") + [option, text])
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    if ok:
        assert result.exit_code == 1 and "not a sitstand dataset" in lines[-1], result.output
    elif result.exit_code == 2:  # click refused the text itself (an integer option given 2.5)
        assert "Invalid value" in result.output and option in result.output, result.output
    else:
        assert result.exit_code == 1 and len(lines) == 1, result.output
        assert (f"parameter {name} ({option}) = " in lines[0] or f"for {option}" in lines[0]
                or f"parameters: {name} = " in lines[0]), lines[0]


def test_window_s_is_checked_by_the_window_declaration() -> None:
    assert steps.PhaseParams().with_overrides({"window_s": 60}, "c.toml").window_after_s == 60.0
    for bad in (0, -1, 61, 1e9, float("nan"), float("inf"), True, "1", [1]):
        with pytest.raises(SitstandError, match=r"^c\.toml: segment-phases parameter window_s = .*: expected a "
                                                r"number \(> 0 and ≤ 60 s\)$"):
            steps.PhaseParams().with_overrides({"window_s": bad}, "c.toml")


def test_messages_state_the_allowed_range() -> None:
    """The wording the issue asks for, on the values of its report."""
    with pytest.raises(SitstandError) as info:
        ChainOptions.from_config({"segment-phases": {"synergy_points": 0}}, "c.toml").check()
    assert str(info.value) == "c.toml [segment-phases]: segment-phases parameter synergy_points = 0: expected an integer (2…10000)"
    cases = [
        (("segment-phases", "synergy_points", 10**30), "an integer (2…10000)"),
        (("segment-phases", "window_before_s", 1e9), "a number (> 0 and ≤ 60 s)"),
        (("segment-phases", "p2_n", 1e308), "a number (> 0 and ≤ 10000 N)"),
        (("segment-phases", "fine_rate_hz", 1e9), "a number (10…10000 Hz)"),
        (("filter", "marker_order", 1000), "an integer (1…8)"),
        (("filter", "marker_cutoff_hz", 1e-9), "a number (0.1…50000 Hz)"),
        (("extract-synergies", "restarts", 10**6), "an integer (0…1000)"),
        (("extract-synergies", "seed", -1), "an integer (0…4294967295)"),
        (("extract-synergies", "seed", 1e30), "an integer (0…4294967295)"),
        (("extract-synergies", "max_iter", 10**12), "an integer (1…1000000)"),
        (("extract-synergies", "muscles", "mus\x00cles.toml"), "a string of at most 4096 characters without control characters or 'none'"),
        (("simulate", "dt_s", 0), "a number (> 1e-5 and ≤ 0.01 s)"),
        (("simulate", "dt_s", 1e-9), "a number (> 1e-5 and ≤ 0.01 s)"),
        (("simulate", "delay_s", 1e6), "a number (0…1 s)"),
        (("simulate", "delay_s", float("inf")), "a number (0…1 s)"),
        (("simulate", "drop_synergies", [1] * 10**6), "a list of integers (1…1000; at most 1000)"),
    ]
    for (table, key, value), expected in cases:
        with pytest.raises(SitstandError) as info:
            ChainOptions.from_config({table: {key: value}}, "c.toml").check()
        message = str(info.value)
        assert message.startswith(f"c.toml [{table}]: {table} parameter {key} = ") and message.endswith(f": expected {expected}"), message
        assert len(message) < 300, message  # a million-element list or a 30-digit number is cut short


def test_a_combination_of_values_is_checked_before_work() -> None:
    """simulate: delay_s = 0 is allowed by itself (a controller without delay, preset gains; a
    sweep from 0) but the gain design needs a delay (it was a ZeroDivisionError inside it)."""
    assert steps.SimulateParams().with_overrides({"delay_s": 0, "gains": "preset"}, "c.toml").delay_s == 0
    with pytest.raises(SitstandError) as info:
        ChainOptions.from_config({"simulate": {"delay_s": 0}}, "c.toml").check()
    assert str(info.value).startswith("c.toml [simulate]: simulate parameters: delay_s = 0 with gains = 'design': "
                                      "the gain design needs a delay > 0")
    with pytest.raises(SitstandError, match=r"^simulate parameters: delay_s = 0 with gains = 'design'"):
        steps.run_simulate(Path("nodata"), steps.SimulateParams(delay_s=0.0))


def test_a_deeply_nested_config_is_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[filter]\nmarker_cutoff_hz = " + "[" * 5000 + "]" * 5000 + "\n")
    result = runner.invoke(CLI, ["filter", str(tmp_path), "--config", str(cfg)])
    assert result.exit_code == 1 and result.exception is None or isinstance(result.exception, SystemExit)
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "c.toml: not read: arrays or inline tables nested too deeply" in lines[0], result.output
    cfg.write_text("[filter]\nmarker_cutoff_hz = " + "[" * 200 + "]" * 200 + "\n")
    result = runner.invoke(CLI, ["filter", str(tmp_path), "--config", str(cfg)])
    assert "c.toml: filter parameter marker_cutoff_hz = [[[[...]]]]: expected a number (0.1…50000 Hz)" in result.output


def test_steps_check_their_parameters_before_reading_the_dataset(tmp_path: Path) -> None:
    """A parameter object made in Python (no override) is checked at the step's start: the step
    refuses the value, not the missing dataset."""
    for spec in SPECS:
        for name, (decl, tp, _) in declarations(spec.params).items():
            if decl is None:
                continue
            value = next(v for v, ok in cases_for(decl, tp) if not ok and v is not None)
            with pytest.raises(SitstandError, match=rf"^{re.escape(spec.config_table)} parameter {name} = "):
                spec.run(tmp_path / "nodata", replace(spec.params(), **{name: value}))


def test_declared_choices_match_the_core() -> None:
    """The words declared in the steps are the core's (they are copied where importing the core
    at the steps' import would be slow)."""
    from sitstand_cli.simulate import PRESETS
    from sitstand_cli.synergies.analysis import MEASURES, RULES

    sim = declarations(steps.SimulateParams)
    assert sim["preset"][0].choices == tuple(PRESETS)
    syn = declarations(steps.SynergyParams)
    assert syn["measure"][0].choices == MEASURES and syn["rule"][0].choices == RULES


# -- the CLI's options and help against the declarations (issue 23 item 2) ---------------------

def _help_states(help_text: str, default: Any) -> bool:
    """Whether an option's help states ``default``: "default 10", "default: 0.1", "'auto'
    (…; default)", "r2 (default)", "'stable' (default: …)"."""
    if isinstance(default, tuple):  # a repeatable option: none given is the empty default
        return default == () and "repeatable" in help_text
    if isinstance(default, bool) or default is None:
        return re.search(r"\bdefault\b", help_text) is not None
    if isinstance(default, (int, float)):
        found = re.findall(r"\bdefault:?\s+(-?\d+(?:\.\d*)?(?:e[-+]?\d+)?)", help_text)
        return any(math.isclose(float(x), default, rel_tol=1e-12, abs_tol=0.0) for x in found)
    word = re.escape(str(default))
    return re.search(rf"(?<![\w-])'?{word}'?\s*\([^()]*\bdefault\b|\bdefault:?\s+'?{word}'?(?![\w-])", help_text) is not None


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.command)
def test_cli_options_are_the_declared_ones_with_their_defaults(spec: Any) -> None:
    """Every declared option exists on the step's command and its help, as ``--help`` shows it
    (written from the declaration then), states the dataclass' default; the command takes
    --config (every parameter is reachable)."""
    shown = runner.invoke(CLI, [spec.command, "--help"], env={"COLUMNS": "200"})
    assert shown.exit_code == 0, shown.output
    opts = _options(spec)
    assert "--config" in opts, f"{spec.command} has no --config"
    for name, (decl, tp, default) in declarations(spec.params).items():
        if decl is None or not decl.cli:
            continue
        assert decl.cli in opts, f"{spec.command}: {name} declares {decl.cli}, which the command does not have"
        help_text = opts[decl.cli].help or ""
        assert _help_states(help_text, default), f"{spec.command} {decl.cli}: the help does not state the default {default!r}: {help_text!r}"
        # the option parses the field's type: an integer for an int, a number (or text, for a
        # cut-off that may be 'none') for a float, a flag for a bool, text or a path for a string
        annotation = opts[decl.cli].type_descriptor.annotation
        kinds, _, item = _kinds(tp)
        # (a number that may be 'none' is text: the word is given as itself)
        allowed = {int: (int,), float: (float, str), bool: (bool,), str: (str, Path)}
        if item is not None:
            assert annotation == list[item], (spec.command, decl.cli, annotation)
        else:
            base = next(iter(kinds)) if len(kinds) == 1 and not _kinds(tp)[1] else str  # 'auto' or a number: text
            assert annotation in allowed[base], (spec.command, decl.cli, annotation)


def test_the_help_check_can_fail() -> None:
    assert _help_states("Cut-off, Hz (default 10).", 10.0) and not _help_states("Cut-off, Hz (default 10).", 1.0)
    assert not _help_states("Cut-off, Hz (default 100).", 10.0)
    assert _help_states("'chain-fit' (the chain; default) or 'segment' (atan2)", "chain-fit")
    assert not _help_states("'chain-fit' (the chain; default) or 'segment' (atan2)", "segment")
    assert _help_states("r2 (default), vaf", "r2") and not _help_states("r2 (default), vaf", "vaf")
    assert _help_states("'stable' (default: B = 10)", "stable") and _help_states("(default: 'auto')", "auto")
    assert _help_states("Switch K off (repeatable).", ()) and not _help_states("Switch K off.", ())
    assert _help_states("Penalty (default: none, the rule).", None) and not _help_states("Penalty.", None)


def test_the_docs_tables_are_the_declarations() -> None:
    """docs/reliability.md's parameter tables equal what scripts/parameter_tables.py writes from
    the declarations (run it after changing a declaration)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "parameter_tables.py"
    spec = importlib.util.spec_from_file_location("parameter_tables", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    text = module.DOC.read_text(encoding="utf-8")
    assert module.tables() in text, "docs/reliability.md: run python scripts/parameter_tables.py"
    for spec_ in SPECS:
        for name, (decl, _, _) in declarations(spec_.params).items():
            assert f"| `{name}` |" in text


# -- found at the bounds, on a real chain -------------------------------------------------------

def test_a_seat_force_that_never_unloads_drops_the_rises_without_a_traceback() -> None:
    """p2_n = 10000, tare = ±100000 or min_load_n = 10000 (allowed values) on the sample subject:
    the seat force shows no seat-off while the markers show the rises; the rows of those rises
    were concatenated to an empty table, their ``dropped`` column became object, and
    ``~dropped`` (-2) a KeyError. Now: every rise dropped with its reason, in a warning."""
    import numpy as np

    from sitstand_cli.errors import SitstandWarning
    from sitstand_cli.signals.phases import segment_recording

    t = np.arange(0.0, 20.0, 0.01)
    hip = np.where((t % 10.0) > 5.0, 0.9, 0.5)  # two rises, at 5 s and 15 s
    zeros = np.zeros_like(t)
    with pytest.warns(SitstandWarning, match=r"all 2 repetitions dropped: .*without a seat-off"):
        seg = segment_recording("rec", t, np.full_like(t, 500.0), kin_time_s=t, shoulder_vx_m_s=zeros,
                                shoulder_vz_m_s=zeros, knee_x_m=zeros, hip_z_m=hip, tare="none", p2_n=10_000.0)
    table = seg.repetitions
    assert len(table) == 2 and table["dropped"].dtype == bool and table["dropped"].all()
    assert all("the seat force shows no seat-off there" in r for r in table["reason"])
