"""The step commands' options read from the parameter declarations (sitstand_cli/params.py).

A step command lists its options in its signature (their names and types, which the tests hold
against the declarations: tests/test_cli_params.py); their help is written from the declaration
of the field each sets (:func:`sitstand_cli.params.option_help`: what it is, what it accepts,
its default) when the help is shown — so the declarations, and the step modules that hold them,
are imported by ``sitstand COMMAND --help``, not by every start of the command line.

:func:`given` turns the text of an option that takes a word or a number (``--tare``, a cut-off
that may be 'none') into the value the declaration checks; :func:`step_params` makes a step's
parameter object from ``--config`` and the options, each value checked once, by
:func:`sitstand_cli.params.check_params`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from typer.core import TyperCommand

from .cli_common import _call

#: Options that set a field under another name, per step (segment-phases' ``window_s`` sets both sides).
ALIASES: dict[str, dict[str, tuple[str, str]]] = {"segment-phases": {
    "--window-s": ("window_before_s", "the window around seat-off, ± s: sets --window-before-s and --window-after-s"),
}}


def _params_class(table: str) -> type:
    """The parameter class of a ``--config`` table: a step's, or the cohort analysis' [group]."""
    if table == "group":
        from .group import GroupParams

        return GroupParams
    from .steps import STEPS

    return next(s.params for s in STEPS if s.config_table == table)


def option_helps(table: str) -> dict[str, str]:
    """The help of every option of the step whose ``--config`` table is ``table``, by option
    (``--marker-cutoff-hz``), written from the declarations."""
    from .params import declarations, option_help

    cls = _params_class(table)
    helps = {decl.cli.split("/")[0]: option_help(cls, name)
             for name, (decl, _, _) in declarations(cls).items() if decl is not None and decl.cli}
    return helps | {option: option_help(cls, name, what) for option, (name, what) in ALIASES.get(table, {}).items()}


def step_command(table: str) -> type[TyperCommand]:
    """The command class of a step (``app.command(cls=step_command("filter"))``): before its help
    is shown, each option that sets a parameter gets the help written from its declaration."""

    class StepCommand(TyperCommand):
        def format_help(self, ctx: Any, formatter: Any) -> None:
            fill_help(self, table)
            super().format_help(ctx, formatter)

    StepCommand.__name__ = StepCommand.__qualname__ = f"StepCommand[{table}]"
    return StepCommand


def fill_help(command: Any, table: str) -> None:
    """Set the help of ``command``'s (a click command's) parameter options from the declarations
    of ``table``'s step."""
    helps = option_helps(table)
    for p in command.params:
        if p.param_type_name == "option":
            text = next((helps[o] for o in p.opts if o in helps), None)
            if text is not None:
                p.help = escape(text)  # rich markup: a '[' of the text is shown as itself


def config_option(table: str | None) -> Any:
    """The ``--config FILE`` option of a command (the same file as ``sitstand run --config``)."""
    if table is None:
        what = ("the file of 'sitstand run --config' (TOML, one table per step), checked whole before any work as "
                "run checks it; this command has no parameters of its own")
    else:
        what = (f"TOML file whose \\[{table}] table sets any parameter (the file of 'sitstand run --config': "
                f"its other tables are for the other steps)")
    return typer.Option(None, "--config", help=what[:1].upper() + what[1:] + ".")


def given(cls: type, values: dict[str, Any]) -> dict[str, Any]:
    """The options the user gave (not None, not an empty repeatable option), by field name; the
    text of an option whose field takes a number besides words or 'none' becomes the number
    (any other text is left for the declaration's check to refuse, naming the option)."""
    from .params import _parts, declarations

    out: dict[str, Any] = {}
    decls = declarations(cls)
    for name, value in values.items():
        if value is None or (isinstance(value, (list, tuple)) and not value):
            continue
        if isinstance(value, list):
            value = tuple(value)
        elif isinstance(value, Path):
            value = str(value)
        elif isinstance(value, str) and name in decls:
            value = _number_or_word(value, _parts(decls[name][1])[0])
        out[name] = value
    return out


def _number_or_word(text: str, kinds: list[Any]) -> Any:
    word = text.strip()
    for kind in (int, float):
        if kind in kinds:
            try:
                return kind(word)
            except ValueError:
                pass
    return text


def step_params(base: Any, config: Path | None, table: str, options: dict[str, Any]) -> Any:
    """``base`` (a step's parameter object) with the ``[table]`` table of ``config`` and then the
    ``options`` (:func:`given`) set; a bad value is one line naming the file or option."""
    from .steps import load_config

    params = _call(base.with_overrides, _call(load_config, config, table), str(config))
    return _call(params.with_overrides, options, "options")


def check_config(config: Path | None) -> None:
    """A command without parameters of its own (ingest, report): the ``--config`` file checked
    whole, as ``sitstand run`` checks it (every table, key and value), before any work."""
    if config is None:
        return
    from .chain import ChainOptions
    from .guard import load_config_file

    options = _call(ChainOptions.from_config, _call(load_config_file, config), str(config))
    _call(options.check)
