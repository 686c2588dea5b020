"""sitstand for Python: the chain's steps as functions, their results as pandas and NumPy.

The command line (``sitstand run``, ``sitstand simulate`` …) and this package run the same steps
on the same dataset folders, with the same parameter names (those of the ``--config`` tables,
checked by the same declarations), so a dataset made by one is read and continued by the other.

>>> import sitstand
>>> ds = sitstand.open_dataset(dataset_path)      # a dataset written by the chain
>>> ds.repetitions[["recording", "repetition", "dropped"]].values.tolist()
[['sts01', 1, False], ['sts01', 2, False]]
>>> ds.synergies("emg").W.index[:3].tolist()      # W with its muscle names
['TA', 'GAS', 'SOL']

The steps: :func:`run` (the whole chain for one subject), :func:`ingest`, :func:`filter`,
:func:`segment_phases`, :func:`extract_synergies`, :func:`invdyn`, :func:`simulate`,
:func:`report`. A bad parameter name or value is one :class:`SitstandError`; warnings are
:class:`SitstandWarning` (shown by Python, stored with the results). docs/python_api.md.
"""

from __future__ import annotations

from sitstand_cli import __version__
from sitstand_cli.errors import SitstandError, SitstandWarning

from ._dataset import Dataset, Synergies, open_dataset
from ._steps import extract_synergies, filter, ingest, invdyn, report, run, segment_phases, simulate  # noqa: A004

__all__ = ["Dataset", "SitstandError", "SitstandWarning", "Synergies", "__version__", "extract_synergies", "filter",
           "ingest", "invdyn", "open_dataset", "report", "run", "segment_phases", "simulate"]
