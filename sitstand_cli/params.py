"""One declaration per step parameter, and the one function that checks a parameter object.

Every field of a step's parameter dataclass (``FilterParams``, ``PhaseParams``, ``SynergyParams``,
``InvdynParams``, ``SimulateParams``) declares its constraint beside its default::

    synergy_points: int = field(default=200, metadata=param(
        range=(2, 10_000), cli="--synergy-points", help="points of the synergy window grid"))

The field's annotation is its type (``int``, ``float``, ``str``, ``bool``, ``X | None``,
``str | float``, ``tuple[int, ...]``); :func:`param` adds what the type cannot say: the allowed
range of a number (inclusive; ``above=True`` excludes the lower bound), the allowed words of a
string, the size of a string or list, the unit, the CLI option that sets it and a line of help.
:func:`check_params` checks a whole parameter object against these declarations and raises one
:class:`~sitstand_cli.errors.SitstandError` line naming the table, key, value and what is
allowed, e.g. ``segment-phases parameter synergy_points = 0: expected an integer (2…10000)``.

The rules, whatever the field:

* a bool is not a number and a number is not a bool; an integer is a number, a number with a
  fraction is not an integer; NaN and ±inf are never numbers;
* a number outside its range is refused, so a 30-digit integer or 1e308 is one line, not an
  allocation of that size or an overflow deep inside the step;
* a string holds no control character (NUL, newline, escape, DEL: category Cc) and has at most
  ``max_len`` characters (1024 unless declared); a list has at most ``max_len`` elements, each
  checked like a scalar of the element type;
* ``None`` (the string "none" in a config file or option) only where the annotation allows it.

This module imports nothing of sitstand but :mod:`sitstand_cli.errors`: the steps (no typer)
declare with it, the CLI and the tests read the declarations (:func:`declarations`; the CLI's
option help is :func:`option_help`), and :func:`markdown_table` writes the tables of
docs/reliability.md from them.
"""

from __future__ import annotations

import functools
import math
import numbers
import re
import reprlib
import types
import typing
import unicodedata
from dataclasses import MISSING, dataclass, fields, replace
from typing import Any

from .errors import SitstandError

_KEY = "sitstand.param"


@dataclass(frozen=True)
class Param:
    """The constraint of one parameter (see the module docstring)."""

    range: tuple[float, float] | None = None  # inclusive bounds of a number (of each element of a list)
    above: bool = False                       # the lower bound itself is excluded (> lo)
    choices: tuple[str, ...] = ()             # the words a string may be
    max_len: int = 1024                       # longest string; most elements of a list
    pattern: str = ""                         # a regular expression a string must match whole (case-insensitive)
    pattern_text: str = ""                    # that pattern in words, for the messages and the docs
    examples: tuple[str, ...] = ()            # strings the pattern allows (the fuzz tests' allowed cases)
    item_len: int = 256                       # longest string element of a list
    unit: str = ""                            # the unit of a number ("Hz", "s", "N")
    cli: str = ""                             # the CLI option that sets it ("" = --config only)
    none: str = ""                            # what None stands for (for the docs)
    help: str = ""                            # one line: what it is and why the range


_UNDECLARED = Param()


def param(**constraint: Any) -> dict[str, Param]:
    """The ``metadata`` of a dataclass field declaring its constraint (:class:`Param`'s fields)."""
    return {_KEY: Param(**constraint)}


@functools.lru_cache(maxsize=None)
def declarations(cls: type) -> dict[str, tuple[Param | None, Any, Any]]:
    """Each field of the parameter dataclass ``cls``: (its :class:`Param` or None when undeclared,
    its type, its default). Read once per class (do not modify the mapping)."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in fields(cls):
        default = f.default if f.default is not MISSING else (
            f.default_factory() if f.default_factory is not MISSING else MISSING)  # type: ignore[misc]
        out[f.name] = (f.metadata.get(_KEY), hints.get(f.name, Any), default)
    return out


# -- the type of a field ----------------------------------------------------------------------

def _parts(tp: Any) -> tuple[list[Any], bool]:
    """The alternatives of an annotation and whether None is one of them."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = list(typing.get_args(tp))
    else:
        args = [tp]
    return [a for a in args if a is not type(None)], type(None) in args


def allows_none(tp: Any) -> bool:
    """Whether a field of type ``tp`` may be None."""
    return _parts(tp)[1]


def _has_control(text: str) -> bool:
    return any(unicodedata.category(ch) == "Cc" for ch in text)


def _in_range(value: int | float, decl: Param) -> bool:
    if decl.range is None:
        return True
    lo, hi = decl.range
    return (value > lo if decl.above else value >= lo) and value <= hi  # exact for ints of any size


def _scalar_ok(value: Any, kind: Any, decl: Param, max_len: int) -> bool:
    if kind is bool:
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if kind is int:  # NumPy's integers too (a parameter set from an array in Python)
        return isinstance(value, numbers.Integral) and _in_range(int(value), decl)
    if kind is float:
        if isinstance(value, numbers.Integral):
            return _in_range(int(value), decl)
        return isinstance(value, numbers.Real) and math.isfinite(value) and _in_range(float(value), decl)
    if kind is str:
        if not isinstance(value, str):
            return False
        if decl.choices:
            return value in decl.choices
        return (len(value) <= max_len and not _has_control(value)
                and (not decl.pattern or re.fullmatch(decl.pattern, value, re.IGNORECASE) is not None))
    return isinstance(value, kind) if isinstance(kind, type) else True


def conforms(value: Any, tp: Any, decl: Param) -> bool:
    """Whether ``value`` is allowed for a field of type ``tp`` declared by ``decl``."""
    kinds, none_ok = _parts(tp)
    if value is None:
        return none_ok
    for kind in kinds:
        if typing.get_origin(kind) is tuple:
            args = typing.get_args(kind)
            item = args[0] if args else Any
            if (isinstance(value, (tuple, list)) and len(value) <= decl.max_len
                    and all(_scalar_ok(v, item, decl, decl.item_len) for v in value)):
                return True
        elif _scalar_ok(value, kind, decl, decl.max_len):
            return True
    return False


# -- the words of a message -------------------------------------------------------------------

def _num(x: float) -> str:
    text = str(x) if isinstance(x, int) else f"{x:g}"
    return text.replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def _range_text(decl: Param) -> str:
    unit = f" {decl.unit}" if decl.unit else ""
    if decl.range is None:
        return decl.unit
    lo, hi = decl.range
    if decl.above:
        return f"> {_num(lo)} and ≤ {_num(hi)}{unit}"
    return f"{_num(lo)}…{_num(hi)}{unit}"


def describe(tp: Any, decl: Param) -> str:
    """What a field accepts, in words: "an integer (2…10000)", "'auto', 'median' or 'posture'",
    "a number or 'none' (> 0 and ≤ 50000 Hz)"."""
    kinds, none_ok = _parts(tp)
    words: list[str] = []
    numeric = False
    for kind in kinds:
        if kind is bool:
            words.append("true or false")
        elif kind is int:
            words.append("an integer")
            numeric = True
        elif kind is float:
            words.append("a number")
            numeric = True
        elif kind is str:
            words.extend([repr(c) for c in decl.choices] if decl.choices else
                         [decl.pattern_text or decl.pattern] if decl.pattern else
                         [f"a string of at most {decl.max_len} characters without control characters"])
        elif typing.get_origin(kind) is tuple:
            args = typing.get_args(kind)
            item = args[0] if args else Any
            name = {int: "integers", float: "numbers", str: "strings"}.get(item, "values")
            extra = [_range_text(decl)] if item in (int, float) and decl.range else []
            extra.append(f"at most {decl.max_len}")
            if item is str:
                extra.append(f"each at most {decl.item_len} characters without control characters")
            words.append(f"a list of {name} ({'; '.join(extra)})")
        else:
            words.append(getattr(kind, "__name__", str(kind)))
    if none_ok:
        words.append("'none'")
    text = words[0] if len(words) == 1 else f"{', '.join(words[:-1])} or {words[-1]}"
    rng = _range_text(decl) if numeric else ""
    return f"{text} ({rng})" if rng else text


_SHOW = reprlib.Repr()
_SHOW.maxlevel, _SHOW.maxlist, _SHOW.maxtuple, _SHOW.maxdict = 3, 6, 6, 4
_SHOW.maxstring, _SHOW.maxlong, _SHOW.maxother = 60, 40, 60


def shown(value: Any) -> str:
    """A value as a message quotes it: short (a deeply nested array or a 400-digit number is cut
    with '...'), one line; None as 'none', a tuple as a list (as in the config file)."""
    if value is None:
        return "'none'"
    return _SHOW.repr(list(value) if isinstance(value, tuple) else value)


# -- the check ----------------------------------------------------------------------------------

def check_value(cls: type, name: str, value: Any, table: str, source: str | None = None,
                key: str | None = None, cli: str = "") -> None:
    """Check one ``value`` for the field ``name`` of ``cls`` (``key`` and its option ``cli`` name it
    in the message when it is set under another name, e.g. segment-phases' ``window_s``)."""
    decl, tp, _ = declarations(cls)[name]
    decl = decl or _UNDECLARED
    if not conforms(value, tp, decl):
        if key is not None:
            decl = replace(decl, cli=cli)
        raise SitstandError(_message(table, key or name, value, tp, decl, source))


def _message(table: str, key: str, value: Any, tp: Any, decl: Param, source: str | None) -> str:
    option = f" ({decl.cli})" if decl.cli and source == "options" else ""
    where = f"{source}: " if source else ""
    return f"{where}{table} parameter {key}{option} = {shown(value)}: expected {describe(tp, decl)}"


def check_params(params: Any, table: str, source: str | None = None) -> Any:
    """Check every declared field of the parameter object ``params`` (of the step whose
    ``--config`` table is ``table``); ``source`` (a config file and table, or "options" for the
    CLI) starts the message. Returns ``params``; raises one SitstandError line for the first
    field that is not allowed, or for a combination the class refuses (its method
    ``combination_error()``: a message, or None)."""
    for name, (decl, tp, _) in declarations(type(params)).items():
        decl = decl or _UNDECLARED  # a field not (yet) declared: its annotation's type, finite, no control characters
        value = getattr(params, name)
        if not conforms(value, tp, decl):
            raise SitstandError(_message(table, name, value, tp, decl, source))
    together = getattr(params, "combination_error", None)  # a rule on several fields, if the class has one
    problem = together() if callable(together) else None
    if problem:
        raise SitstandError(f"{source + ': ' if source else ''}{table} parameters: {problem}")
    return params


# -- the docs -----------------------------------------------------------------------------------

def override(params: Any, values: dict[str, Any], source: str, step: str) -> Any:
    """A copy of the parameter dataclass ``params`` with ``values`` set, checked against the
    fields' declarations (:func:`sitstand_cli.params.check_params`); unknown names are an error
    naming them; the string "none" (any case) means None where the field allows None (a filter
    switched off) and "none" is not one of its words (segment-phases' ``tare`` and
    ``anatomical_zero``, whose modes include "none")."""
    decls = declarations(type(params))
    for key in values:
        if key not in decls:
            raise SitstandError(f"{source}: unknown {step} parameter {key!r} (expected one of {', '.join(sorted(decls))})")

    def none(key: str, value: Any) -> bool:
        decl, tp, _ = decls[key]
        return (isinstance(value, str) and value.lower() == "none" and allows_none(tp)
                and "none" not in (decl.choices if decl else ()))

    clean = {k: (None if none(k, v) else v) for k, v in values.items()}
    # a TOML array for a tuple parameter (drop_synergies, sweep): the dataclasses hold tuples
    clean = {k: tuple(v) if isinstance(v, list) and any(typing.get_origin(t) is tuple for t in _parts(decls[k][1])[0])
             else v for k, v in clean.items()}
    return check_params(replace(params, **clean), step, source)


def _default_text(value: Any, decl: Param) -> str:
    if value is None:
        return f"none ({decl.none})" if decl.none else "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return _num(value)
    if isinstance(value, tuple):
        return "[]" if not value else repr(list(value))
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:36]}…'"


def markdown_table(cls: type) -> str:
    """The parameter table of one step (key, unit, default, allowed, CLI option, meaning), as in
    docs/reliability.md."""
    rows = ["| key | unit | default | allowed | option | meaning |", "| --- | --- | --- | --- | --- | --- |"]
    for name, (decl, tp, default) in declarations(cls).items():
        decl = decl or Param()
        cells = [f"`{name}`", decl.unit or "–", _default_text(default, decl), describe(tp, decl),
                 f"`{decl.cli}`" if decl.cli else "–", decl.help or "–"]
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows)


BEGIN_TABLES = "<!-- parameter tables: generated from the declarations by scripts/parameter_tables.py; do not edit -->"
END_TABLES = "<!-- end of the parameter tables -->"


def markdown_tables(steps: list[tuple[str, type]]) -> str:
    """The parameter tables of docs/reliability.md: one per (``--config`` table, parameter class),
    between :data:`BEGIN_TABLES` and :data:`END_TABLES`."""
    parts = [BEGIN_TABLES]
    for table, cls in steps:
        parts += ["", f"`[{table}]` ({cls.__name__}):", "", markdown_table(cls)]
    return "\n".join(parts + ["", END_TABLES])


# -- the CLI's help -----------------------------------------------------------------------------

def _allowed_text(tp: Any, decl: Param, default: Any) -> str:
    """What an option accepts, for its help: the range (with the unit), the words unless the help
    already quotes each, 'none' and what it stands for (unless None is the default)."""
    kinds, none_ok = _parts(tp)
    quoted = lambda words: all(f"'{w}'" in decl.help for w in words)  # noqa: E731 - the help says them
    items: list[str] = []
    for kind in kinds:
        if typing.get_origin(kind) is tuple:
            item = (typing.get_args(kind) or (Any,))[0]
            each = f"each {'an integer' if item is int else 'a number'} {_range_text(decl)}; " if item in (int, float) else ""
            items.append(f"repeatable ({each}at most {decl.max_len})")
        elif kind in (int, float) and decl.range:
            items.append(f"{'an integer' if kind is int else 'a number'} {_range_text(decl)}")
        elif kind is str and decl.choices and not quoted(decl.choices):
            items.extend(repr(c) for c in decl.choices)
        elif kind is str and decl.pattern and not quoted(re.findall(r"'([^']+)'", decl.pattern_text)):
            items.append(decl.pattern_text)
    if none_ok and default is not None:  # None as the default is said by the default
        items.append(f"'none' ({decl.none})" if decl.none else "'none'")
    if not items:
        return ""
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"


def default_text(cls: type, name: str) -> str:
    """A field's default as the CLI's help states it: "10 Hz", "'auto'", "the packaged muscle
    file" (what None stands for), "off" (a flag's), "none" (an empty list)."""
    decl, tp, default = declarations(cls)[name]
    decl = decl or _UNDECLARED
    if default is None:
        return decl.none or "none"
    if isinstance(default, bool):
        return "on" if default else "off"
    if isinstance(default, (int, float)):
        return f"{_num(default)} {decl.unit}".strip()
    if isinstance(default, tuple):
        return "none" if not default else ", ".join(map(str, default))
    return repr(default)


def option_help(cls: type, name: str, what: str | None = None) -> str:
    """The help of the CLI option of the field ``name`` of ``cls``, written from its declaration:
    what it is (``what``, else the declared help), what it accepts and its default, e.g.
    "Marker low-pass cut-off; a number 0.1…50000 Hz (default: 10 Hz)." The CLI shows this text
    (``sitstand COMMAND --help``) and repeats no default by hand."""
    decl, tp, default = declarations(cls)[name]
    decl = decl or _UNDECLARED
    text = what or decl.help or name
    allowed = _allowed_text(tp, decl, default)
    text = f"{text[:1].upper()}{text[1:]}" + (f"; {allowed}" if allowed else "")
    return f"{text} (default: {default_text(cls, name)})."
