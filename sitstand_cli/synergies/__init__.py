"""Muscle synergies: NMF (``nmf``, compiled kernel ``_nmfkernel``) and the synergy analysis
(``analysis``: rank choice, activation tables).

The analysis' names are reachable from here, so ``from sitstand_cli.synergies import
extract_synergies`` keeps working (loaded on first use: importing ``synergies.nmf`` alone
does not load the analysis); the repository imports from ``sitstand_cli.synergies.analysis``.
"""

import importlib


def __getattr__(name: str):
    if name.startswith("__"):
        raise AttributeError(name)
    return getattr(importlib.import_module("sitstand_cli.synergies.analysis"), name)
