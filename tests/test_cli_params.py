"""Issue 23 item 2: every step parameter reaches its step from the command line — by its option
and by ``--config`` — and each option's help is written from the parameter's declaration,
stating the dataclass' default.

Generated over every field of every step's parameter class (``steps.STEPS``): a new field is
covered without a line here (and fails test_params_fuzz's check when it has no declaration).
The step functions are replaced by recorders, so the tests see the parameter object each
command built and need no dataset.
"""

from __future__ import annotations

import re
import typing
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from rich.markup import escape
from typer.main import get_command

from sitstand_cli import steps
from sitstand_cli.cli import app
from sitstand_cli.params import _parts, declarations, default_text, option_help

runner = CliRunner()
CLI = get_command(app)
SPECS = list({spec.params: spec for spec in steps.STEPS if spec.params is not None}.values())
#: The function each command calls, by command (replaced by a recorder in the tests).
RUNS = {"filter": "run_filter", "segment-phases": "run_segment_phases", "extract-synergies": "run_extract_synergies",
        "invdyn": "run_invdyn", "simulate": "run_simulate"}


def other_value(decl: Any, tp: Any, default: Any) -> Any:
    """An allowed value of the field other than its default, chosen from its declaration."""
    kinds, _ = _parts(tp)
    for kind in kinds:
        if typing.get_origin(kind) is tuple:
            item = typing.get_args(kind)[0]
            return (int(decl.range[0]),) if item is int else (decl.examples[0],)
    if bool in kinds:
        return not default
    if str in kinds and decl.choices:
        return next(c for c in decl.choices if c != default and c != "table")  # 'table': set by --table
    if str in kinds and decl.examples:
        return next(e for e in decl.examples if e != default)
    for kind in (int, float):
        if kind in kinds:
            lo, hi = decl.range
            value = kind(hi) if hi != default else kind(lo) + (1 if kind is int else 0.5 * (hi - lo))
            return value
    return "other.toml"


FIELDS = [(spec, name, other_value(decl, tp, default))
          for spec in SPECS for name, (decl, tp, default) in declarations(spec.params).items()]


def _id(case: tuple[Any, str, Any]) -> str:
    return f"{case[0].command}.{case[1]}"


def _invoke(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, command: str, args: list[str]) -> Any:
    """Run ``sitstand COMMAND DATASET ARGS`` with the step replaced; return the parameters it got."""
    got: list[Any] = []

    def record(dataset: Path, params: Any, **kwargs: Any) -> Any:
        got.append(params)
        return steps.StepResult(command, "up to date")

    monkeypatch.setattr(steps, RUNS[command], record)
    result = runner.invoke(CLI, [command, str(tmp_path)] + args)
    assert result.exit_code == 0 and len(got) == 1, result.output
    return got[0]


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


@pytest.mark.parametrize("case", FIELDS, ids=_id)
def test_every_parameter_is_reachable_by_config(case: tuple[Any, str, Any], tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    spec, name, value = case
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"[{spec.config_table}]\n{name} = {_toml(value)}\n", encoding="utf-8")
    params = _invoke(monkeypatch, tmp_path, spec.command, ["--config", str(cfg)])
    assert getattr(params, name) == value
    assert getattr(params, name) != getattr(spec.params(), name)  # the case changes something


def _option_args(decl: Any, value: Any) -> list[str]:
    flags = decl.cli.split("/")
    if isinstance(value, bool):
        return [flags[0]] if value else []  # the secondary flag is click's (--no-x, --average)
    if isinstance(value, tuple):
        return [a for v in value for a in (flags[0], str(v))]
    return [flags[0], str(value)]


@pytest.mark.parametrize("case", [c for c in FIELDS if declarations(c[0].params)[c[1]][0].cli], ids=_id)
def test_every_declared_option_sets_its_parameter(case: tuple[Any, str, Any], tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    spec, name, value = case
    decl = declarations(spec.params)[name][0]
    if isinstance(value, bool) and not value:
        opts = {o: p for p in CLI.commands[spec.command].params for o in (*p.opts, *p.secondary_opts)}
        off = opts[decl.cli].secondary_opts[0]
        params = _invoke(monkeypatch, tmp_path, spec.command, [off])
    else:
        params = _invoke(monkeypatch, tmp_path, spec.command, _option_args(decl, value))
    assert getattr(params, name) == value


def test_options_without_a_declaration_are_the_commands_own() -> None:
    """Besides the declared options, a step command has only its own (dataset, --config,
    --force, --preset of filter, --window-s, --table/--out of extract-synergies): a parameter
    option cannot be added to cli.py without its declaration."""
    own = {"--config", "--force", "--help"}
    extra = {"filter": {"--preset"}, "segment-phases": {"--window-s"}, "extract-synergies": {"--table", "--out"}}
    for spec in SPECS:
        declared = {d.cli.split("/")[0] for d, _, _ in declarations(spec.params).values() if d.cli}
        options = {p.opts[0] for p in CLI.commands[spec.command].params if p.param_type_name == "option"}
        assert options - declared - own == extra.get(spec.command, set()), spec.command
        assert declared <= options, spec.command


def test_the_help_is_the_declarations() -> None:
    """Each option's help, as ``--help`` shows it, is the text written from its declaration and
    states the dataclass' default; cli.py writes none of it (no default repeated by hand)."""
    fresh = get_command(app)  # before any help was shown
    for spec in SPECS:
        params = {o: p for p in fresh.commands[spec.command].params for o in p.opts}
        decls = {d.cli.split("/")[0]: name for name, (d, _, _) in declarations(spec.params).items() if d.cli}
        for option, name in decls.items():
            assert not params[option].help, f"{spec.command} {option}: help written by hand in cli.py"
        shown = runner.invoke(fresh, [spec.command, "--help"], env={"COLUMNS": "250"})
        assert shown.exit_code == 0, shown.output
        flat = re.sub(r"[\s│]+", " ", shown.output)
        for option, name in decls.items():
            text = option_help(spec.params, name)
            assert params[option].help == escape(text)
            assert text.endswith(f"(default: {default_text(spec.params, name)}).")
            assert f"(default: {default_text(spec.params, name)})" in flat, (spec.command, option)
    assert "(default: 10 Hz)" in option_help(steps.FilterParams, "marker_cutoff_hz")
    assert option_help(steps.SynergyParams, "n_max").endswith(
        "(default: auto: N = 1, 2, … until the fits decide the count rule as N = 1..muscles would (linear-fit: all)).")
    assert option_help(steps.InvdynParams, "per_repetition").endswith("(default: off).")
    assert "an integer 2…10000" in option_help(steps.PhaseParams, "synergy_points")


def test_sweep_help_names_every_sweepable_parameter() -> None:
    from sitstand_cli.simulate import SWEEP_NAMES

    text = option_help(steps.SimulateParams, "sweep")
    assert all(n in text for n in SWEEP_NAMES) and "synergy_scale_K" in text


def test_every_command_with_parameters_takes_config() -> None:
    """The README's promise: every step command (and run) takes --config FILE."""
    for command in {spec.command for spec in steps.STEPS} | {"run"}:
        opts = {o for p in CLI.commands[command].params for o in p.opts}
        assert "--config" in opts, command


@pytest.mark.parametrize("command", ["ingest", "report"])
def test_config_of_a_command_without_parameters_is_checked_whole(command: str, tmp_path: Path) -> None:
    """ingest and report have no parameters of their own: their --config file is checked as run
    checks it, before any work — one line naming the file, the table, the key and what is allowed."""
    cfg = tmp_path / "c.toml"
    cfg.write_text("[simulate]\ndelay_s = -1\n", encoding="utf-8")
    target = tmp_path / "nothing"
    args = [command, str(target), "--config", str(cfg)] + (["--out", str(tmp_path / "ds")] if command == "ingest" else [])
    result = runner.invoke(CLI, args)
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert result.exit_code == 1 and len(lines) == 1, result.output
    assert lines[0] == f"error: {cfg} [simulate]: simulate parameter delay_s = -1: expected a number (0…1 s)"
    cfg.write_text("[simulat]\ndelay_s = 0.1\n", encoding="utf-8")
    result = runner.invoke(CLI, args)
    assert result.exit_code == 1 and "unknown table [simulat]" in result.output and str(cfg) in result.output
    assert not (tmp_path / "ds").exists()
    cfg.write_text("[simulate]\ndelay_s = 0.2\n", encoding="utf-8")  # a good file: the command goes on
    result = runner.invoke(CLI, args)
    assert result.exit_code == 1 and str(target) in result.output and "c.toml" not in result.output


def test_a_bad_config_value_of_a_step_is_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('[invdyn]\nsegments = "tabel1"\n', encoding="utf-8")
    result = runner.invoke(CLI, ["invdyn", str(tmp_path), "--config", str(cfg)])
    assert result.exit_code == 1
    assert result.output.strip() == (f"error: {cfg}: invdyn parameter segments = 'tabel1': expected 'subject', "
                                     "'table1', 'de_leva_male' or 'de_leva_female'")


def test_a_number_option_may_be_none_or_refused_in_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A cut-off that may be switched off takes 'none' on the command line; another text is
    refused by the declaration's check, naming the option."""
    assert _invoke(monkeypatch, tmp_path, "filter", ["--emg-highpass-hz", "none"]).emg_highpass_hz is None
    assert _invoke(monkeypatch, tmp_path, "filter", ["--envelope-hz", "None"]).emg_envelope_hz is None
    assert _invoke(monkeypatch, tmp_path, "segment-phases", ["--tare", "12.5"]).tare == 12.5
    assert _invoke(monkeypatch, tmp_path, "segment-phases", ["--tare", " Auto"]).tare == "auto"
    result = runner.invoke(CLI, ["filter", str(tmp_path), "--emg-highpass-hz", "ten"])
    assert result.exit_code == 1
    assert result.output.strip() == ("error: options: filter parameter emg_highpass_hz (--emg-highpass-hz) = 'ten': "
                                     "expected a number or 'none' (0.1…50000 Hz)")


def test_window_s_sets_both_sides_and_its_help_is_the_windows_declaration(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    params = _invoke(monkeypatch, tmp_path, "segment-phases", ["--window-s", "1.5"])
    assert params.window_before_s == params.window_after_s == 1.5
    command = get_command(app)
    runner.invoke(command, ["segment-phases", "--help"])
    help_text = next(p.help for p in command.commands["segment-phases"].params if "--window-s" in p.opts)
    assert help_text.endswith("; a number > 0 and ≤ 60 s (default: 1 s).") and "--window-before-s" in help_text
