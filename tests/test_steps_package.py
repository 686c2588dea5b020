"""The steps package's declarations (sitstand_cli/steps/): what the chain, the --config check and
docs/dataset_layout.md are built from, and that they agree with each other."""

from __future__ import annotations

import dataclasses
import itertools
import re
from pathlib import Path

import pytest

from sitstand_cli import chain, steps
from sitstand_cli.errors import SitstandError
from sitstand_cli.guard import check_config_tables

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "dataset_layout.md"


def expand(pattern: str) -> set[str]:
    """``a/{b,c}.parquet`` -> {``a/b.parquet``, ``a/c.parquet``} (every brace group)."""
    parts = re.split(r"\{([^}]*)\}", pattern)
    choices = [[p] if i % 2 == 0 else p.split(",") for i, p in enumerate(parts)]
    return {"".join(c) for c in itertools.product(*choices)}


def documented() -> dict[str, set[str]]:
    """The files of the layout table, by the command named first in its 'written by' column."""
    rows = [line for line in LAYOUT.read_text(encoding="utf-8").splitlines() if line.startswith("| `")]
    assert len(rows) > 20, "the layout table was not found"
    out: dict[str, set[str]] = {}
    for row in rows:
        files, writer = row.split(" | ")[:2]
        command = writer.split()[0]
        paths = [p for p in re.findall(r"`([^`]+)`", files) if "/" in p]
        out.setdefault(command, set()).update(*map(expand, paths))
    return out


def declared_outputs() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for spec in steps.STEPS:
        out.setdefault(spec.command, set()).update(*map(expand, spec.outputs))
    return out


def test_layout_lists_every_declared_output_and_no_other() -> None:
    docs, declared = documented(), declared_outputs()
    assert set(declared) == {"ingest", "filter", "segment-phases", "invdyn", "extract-synergies", "simulate", "report"}
    for command, files in declared.items():
        assert docs.get(command) == files, command
    # the other rows are written by every step (manifest, lock) or by export, which is no chain step
    assert set(docs) - set(declared) <= {"every", "export"}


def test_every_input_is_the_output_of_an_earlier_step() -> None:
    made: set[str] = set()
    for spec in steps.STEPS:
        for pattern in spec.inputs:
            for rel in expand(pattern):
                assert rel in made, f"{spec.name} reads {rel}, which no earlier step writes"
        key = spec.name.split(":", 1)[1] if ":" in spec.name else spec.name
        made |= {rel.replace("<source>", key) for p in spec.outputs for rel in expand(p)}
    names = [s.name for s in steps.STEPS]
    for spec in steps.STEPS:
        assert all(names.index(n) < names.index(spec.name) for n in spec.needs), spec.name


def test_chain_and_config_tables_come_from_the_declarations() -> None:
    assert chain.STEPS == tuple(s.name for s in steps.STEPS)
    assert len(set(chain.STEPS)) == len(chain.STEPS)
    assert steps.CONFIG_TABLES == ("filter", "segment-phases", "invdyn", "extract-synergies", "simulate", "group")
    fields = {f.name for f in dataclasses.fields(chain.ChainOptions)}
    assert {chain._field(t) for t in steps.CONFIG_TABLES} <= fields
    params = chain.ChainOptions().step_params()
    assert set(params) == {s.name for s in steps.STEPS if s.params is not None}
    for spec in steps.STEPS:
        if spec.params is not None:
            assert isinstance(params[spec.name], spec.params)
    # the chain's own values over the defaults
    assert params["invdyn"].per_repetition is True
    assert (params["extract-synergies:emg"].source, params["extract-synergies:invdyn"].source) == ("emg", "invdyn")
    strength = params["extract-synergies:invdyn_strength"]
    assert (strength.source, strength.weighting) == ("invdyn", "strength")


def test_config_values_reach_their_steps() -> None:
    opts = chain.ChainOptions.from_config({"extract-synergies": {"restarts": 2},
                                           "simulate": {"drop_synergies": [2], "delay_s": 0.05},
                                           "segment-phases": {"window_s": 0.8}}, "c.toml")
    p = opts.step_params()
    assert [p[f"extract-synergies:{k}"].restarts for k in ("emg", "invdyn", "invdyn_strength")] == [2, 2, 2]
    # the weighted analysis keeps its weighting whatever the table says: it drives the simulation
    spec = next(s for s in steps.STEPS if s.name == "extract-synergies:invdyn_strength")
    assert spec.chain_params({"weighting": "other", "seed": 3}, "c.toml").weighting == "strength"
    assert spec.chain_params({"weighting": "other", "seed": 3}, "c.toml").seed == 3
    assert p["simulate"].drop_synergies == (2,) and p["simulate"].delay_s == pytest.approx(0.05, rel=1e-12)
    assert p["segment-phases"].window_before_s == pytest.approx(0.8, rel=1e-12)
    with pytest.raises(SitstandError, match=r"c\.toml \[invdyn\]: unknown invdyn parameter 'nope'"):
        chain.ChainOptions.from_config({"invdyn": {"nope": 1}}, "c.toml").step_params()
    with pytest.raises(SitstandError, match=r"^c\.toml \[segment-phases\]: segment-phases parameter p1_m_s = -1: expected a number \(> 0 and ≤ 5 m/s\)$"):
        chain.ChainOptions.from_config({"segment-phases": {"p1_m_s": -1}}, "c.toml").step_params()


def test_config_check_names_the_declared_tables() -> None:
    valid = ", ".join(f"[{t}]" for t in steps.CONFIG_TABLES)
    with pytest.raises(SitstandError) as info:
        check_config_tables({"filtre": {}}, "c.toml", steps.CONFIG_TABLES)
    assert str(info.value) == f"c.toml: unknown table [filtre] (a config file holds the tables {valid})"
    with pytest.raises(SitstandError, match=r"unknown table \[report\]"):
        chain.ChainOptions.from_config({"report": {}}, "c.toml")


def test_run_help_lists_the_declared_tables() -> None:
    import inspect

    from sitstand_cli.cli import run

    help_text = inspect.signature(run).parameters["config"].default.help
    assert re.findall(r"\\\[([a-z-]+)\]", help_text) == list(steps.CONFIG_TABLES)
