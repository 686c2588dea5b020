"""The cohort analysis (``sitstand group``, issue 24; docs/group.md): tidy tables of every
dataset (:mod:`.tables`), synergies clustered across subjects (:mod:`.clustering`), statistics
between groups or paired conditions on scalars (:mod:`.stats`) and curves (:mod:`.spm`), and
one group report (:mod:`.report`); :func:`run_group` does it all (:mod:`.run`)."""

from __future__ import annotations

from .options import GroupParams
from .run import GroupResult, run_group

__all__ = ["GroupParams", "GroupResult", "run_group"]
