"""The parameters of the cohort analysis (``sitstand group``, ``run --group``), declared once.

Each field declares its constraint beside its default (:func:`sitstand_cli.params.param`), as the
steps' parameters do: one checker (:func:`sitstand_cli.params.check_params`) refuses a bad value
in one line naming it, the CLI's option help is written from the declaration, and the ``[group]``
table of a ``--config`` file sets any of them (docs/group.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..params import override, param

#: The synergy analyses that can be clustered (synergies/<source>/ of each dataset).
CLUSTER_SOURCES = ("emg", "invdyn", "invdyn_strength")

_ATTRIBUTE = dict(pattern=r"[a-z_][a-z0-9_]*", pattern_text="a subject attribute's name (letters, digits, _)",
                  examples=("group", "condition", "age_band"), max_len=64)


@dataclass(frozen=True)
class GroupParams:
    """What ``sitstand group`` compares and how (docs/group.md)."""

    by: str = field(default="group", metadata=param(
        **_ATTRIBUTE, cli="--by", help="the subject attribute whose levels are compared (independent groups)"))
    paired_by: str | None = field(default=None, metadata=param(
        **_ATTRIBUTE, cli="--paired-by", none="independent groups (--by)",
        help="compare the levels of this attribute within each subject id (paired design; e.g. condition)"))
    synergy_source: str = field(default="emg", metadata=param(
        choices=CLUSTER_SOURCES, cli="--synergy-source", help="the synergies clustered across subjects"))
    clusters: int | None = field(default=None, metadata=param(
        range=(1, 50), cli="--clusters", none="the median of the subjects' synergy counts, rounded up",
        help="number of synergy clusters"))
    outcomes: tuple[str, ...] | None = field(default=None, metadata=param(
        max_len=500, item_len=128, cli="--outcomes", none="every outcome of the rise (docs/group.md)",
        help="the subject-table columns to test (the option repeated, or comma-separated)"))
    alpha: float = field(default=0.05, metadata=param(
        range=(0.0, 0.5), above=True, cli="--alpha",
        help="significance level of the tests, of the Holm correction and of SPM"))
    report: bool = field(default=True, metadata=param(cli="--report/--no-report", help="write the HTML group report"))

    def with_overrides(self, values: dict[str, Any], source: str) -> "GroupParams":
        return override(self, values, source, "group")
