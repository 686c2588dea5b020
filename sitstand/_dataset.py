"""A dataset folder as Python objects: every step's results as pandas DataFrames, read lazily."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import pandas as pd

from sitstand_cli.errors import SitstandError


@dataclass(frozen=True)
class Synergies:
    """The synergies of one analysis (``source``: ``'emg'``, ``'invdyn'`` or ``'invdyn_strength'``).

    Attributes
    ----------
    source : str
        The analysis, as in the dataset's folder ``synergies/<source>/``.
    n : int
        The chosen number of synergies.
    W : pandas.DataFrame
        The muscle weights, mean over repetitions: one row per muscle (the index holds the muscle
        names), one column per synergy (``W1`` … ``Wn``).
    C : pandas.DataFrame
        The activation coefficients, mean over repetitions: index ``time`` (s, window time), one
        column per synergy (``C1`` … ``Cn``).
    W_sd, C_sd : pandas.DataFrame
        Their standard deviations over repetitions, shaped as ``W`` and ``C``.
    selection : dict
        How ``n`` was chosen (rule, measure, threshold, reason, ANOVA, Tukey–Kramer).
    fits : pandas.DataFrame
        The fit of every repetition at every N tried (``repetition, n, vaf, r2, …``).
    """

    source: str
    n: int
    W: pd.DataFrame
    C: pd.DataFrame
    W_sd: pd.DataFrame
    C_sd: pd.DataFrame
    selection: dict[str, Any] = field(repr=False)
    fits: pd.DataFrame = field(repr=False)

    @property
    def muscles(self) -> list[str]:
        """The muscle names of ``W``'s rows."""
        return list(self.W.index)


def _split(table: pd.DataFrame, index: str, letter: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``W<j>_mean`` / ``W<j>_sd`` columns into two frames with columns ``W<j>``."""
    table = table.set_index(index)
    mean = table[[c for c in table.columns if c.endswith("_mean")]]
    sd = table[[c for c in table.columns if c.endswith("_sd")]]
    mean.columns = [c[: -len("_mean")] for c in mean.columns]
    sd.columns = [c[: -len("_sd")] for c in sd.columns]
    return mean, sd


class Dataset:
    """The results of the chain in one dataset folder (docs/dataset_layout.md), read when first
    asked for and kept.

    Make one with :func:`open_dataset` (or get one from a step function). Each attribute reads
    its file once; a step run through :mod:`sitstand` returns a new :class:`Dataset`, so its
    results are read afresh.

    Examples
    --------
    >>> ds = sitstand.open_dataset(dataset_path)
    >>> ds.subject["id"]
    'synth01'
    >>> ds.provenance["step"].tolist()
    ['ingest', 'filter', 'segment-phases', 'extract-synergies:emg']
    >>> ds.angles.columns[:4].tolist()
    ['rep_id', 'recording', 'repetition', 'time']
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"sitstand.Dataset({str(self.path)!r})"

    def __fspath__(self) -> str:
        return str(self.path)

    # -- the manifest ---------------------------------------------------------------------------

    @cached_property
    def manifest(self) -> dict[str, Any]:
        """The dataset's ``manifest.json``: subject, recordings, every step with its parameters,
        input and output hashes, warnings and summary."""
        from sitstand_cli.io.store import load_manifest

        return load_manifest(self.path)

    @property
    def subject(self) -> dict[str, Any]:
        """The subject as ingested (id, body mass, height, sex, chair height, muscles …)."""
        return dict(self.manifest.get("subject") or {})

    @property
    def recordings(self) -> list[str]:
        """The names of the ingested recordings."""
        return list(self.manifest.get("recordings") or {})

    @cached_property
    def provenance(self) -> pd.DataFrame:
        """One row per step run on the dataset: ``step, time, sitstand_version, parameters,
        inputs, outputs, warnings`` (inputs and outputs map each file to its sha256)."""
        rows = [{"step": s.get("step"), "time": s.get("time"), "sitstand_version": s.get("sitstand_version"),
                 "parameters": s.get("parameters", {}), "inputs": s.get("inputs", {}),
                 "outputs": s.get("outputs", {}), "warnings": s.get("warnings", [])}
                for s in self.manifest.get("steps", [])]
        return pd.DataFrame(rows, columns=["step", "time", "sitstand_version", "parameters", "inputs", "outputs",
                                           "warnings"])

    def summary(self, step: str) -> dict[str, Any]:
        """The summary a step recorded in the manifest (``'segment-phases'``, ``'invdyn'``,
        ``'extract-synergies:emg'``, ``'simulate'`` …)."""
        from sitstand_cli.io.store import step_entry

        entry = step_entry(self.manifest, step)
        if entry is None:
            raise SitstandError(f"{self.path}: no step '{step}' in the manifest (run it first; done: "
                                f"{', '.join(self.provenance['step'])})")
        return dict(entry.get("summary") or {})

    @property
    def results(self) -> dict[str, Any]:
        """The headline numbers ``sitstand run`` prints: repetitions (and dropped), the chosen
        number of synergies per source, whether the simulation stood up and its RMS angle error
        per joint (deg)."""
        from sitstand_cli.chain import _results

        return _results(self.path)

    # -- the tables -----------------------------------------------------------------------------

    def table(self, rel: str) -> pd.DataFrame:
        """Any Parquet table of the dataset by its path inside it (docs/dataset_layout.md), e.g.
        ``ds.table("filtered/sts01/emg.parquet")``."""
        from sitstand_cli.io.store import read_table

        path = self.path / rel
        if not path.is_file():
            raise SitstandError(f"{path}: not in the dataset (the step that writes it has not run)")
        return read_table(path)[0]

    def _json(self, rel: str) -> dict[str, Any]:
        path = self.path / rel
        if not path.is_file():
            raise SitstandError(f"{path}: not in the dataset (the step that writes it has not run)")
        return json.loads(path.read_text(encoding="utf-8"))

    @cached_property
    def repetitions(self) -> pd.DataFrame:
        """Every repetition found (``phases/repetitions.parquet``): recording, repetition,
        seat-off and phase times, dropped and why."""
        return self.table("phases/repetitions.parquet")

    def windows(self, grid: str = "fine") -> pd.DataFrame:
        """The windows around seat-off of every repetition kept, on the ``'fine'`` (1 kHz) or the
        ``'synergy'`` (200-point) grid: EMG, angles θ, q and derivatives, landmarks, forces."""
        if grid not in ("fine", "synergy"):
            raise SitstandError(f"invalid value {grid!r} for grid: expected 'fine' or 'synergy'")
        return self._windows_fine if grid == "fine" else self.table("phases/windows_synergy.parquet")

    @cached_property
    def _windows_fine(self) -> pd.DataFrame:
        return self.table("phases/windows_fine.parquet")

    @property
    def angles(self) -> pd.DataFrame:
        """The joint angles θ_1…θ_4 (ankle, knee, hip, lumbar; rad, SPEC §3) of every repetition's
        window on the fine grid: ``rep_id, recording, repetition, time, theta_1 … theta_4``."""
        w = self.windows("fine")
        return w[["rep_id", "recording", "repetition", "time"] + [f"theta_{k}" for k in range(1, 5)]]

    @cached_property
    def torques(self) -> pd.DataFrame:
        """Inverse dynamics (``invdyn/torques.parquet``): per ``rep_id`` (−1: the repetitions'
        average) and time, joint torques T_JNT, T_VIS, T_MUS, reserves (N·m) and forces (N)."""
        return self.table("invdyn/torques.parquet")

    @cached_property
    def activations(self) -> pd.DataFrame:
        """The muscle activations m′ of invdyn (``act_<muscle>``) beside the EMG they track
        (``emg_<muscle>``), per ``rep_id`` and time."""
        return self.table("invdyn/activations.parquet")

    def synergies(self, source: str = "emg") -> Synergies:
        """The synergies of the EMG windows (``'emg'``), of invdyn's m′ (``'invdyn'``) or the
        strength-weighted ones that drive the simulation (``'invdyn_strength'``)."""
        base = f"synergies/{source}"
        if not (self.path / base / "W.parquet").is_file():
            raise SitstandError(f"{self.path / base}: no synergies of source {source!r} (run extract-synergies"
                                f"{'' if source == 'emg' else ' --source invdyn'} first)")
        W, W_sd = _split(self.table(f"{base}/W.parquet"), "muscle", "W")
        C, C_sd = _split(self.table(f"{base}/C.parquet"), "time", "C")
        selection = self._json(f"{base}/selection.json").get("selection", {})
        return Synergies(source, int(selection.get("n", W.shape[1])), W, C, W_sd, C_sd, selection,
                         self.table(f"{base}/fits.parquet"))

    @cached_property
    def simulation(self) -> pd.DataFrame:
        """The forward simulation as configured (``simulate/trajectory.parquet``): simulated and
        measured angles, chair and seat forces, torques, per time."""
        return self.table("simulate/trajectory.parquet")

    @property
    def simulation_summary(self) -> dict[str, Any]:
        """The simulation's verdicts and errors (``simulate/summary.json``): as configured, with
        all synergies off, the robustness companions and the paper preset; the gains."""
        return self._json("simulate/summary.json").get("summary", {})


def open_dataset(path: str | Path) -> Dataset:
    """Open a dataset folder written by the chain (``sitstand ingest``/``run`` or
    :func:`sitstand.run`).

    Parameters
    ----------
    path : str or path-like
        The dataset folder (the one holding ``manifest.json``).

    Returns
    -------
    Dataset
        Its results, read when first asked for.

    Raises
    ------
    SitstandError
        When ``path`` is no sitstand dataset.

    Examples
    --------
    >>> ds = sitstand.open_dataset(dataset_path)
    >>> int(ds.results["repetitions"]) == int((~ds.repetitions["dropped"]).sum())
    True
    >>> sitstand.open_dataset("no/such/folder")
    Traceback (most recent call last):
    ...
    sitstand_cli.errors.SitstandError: no/such/folder: not a sitstand dataset (manifest.json not found; run 'sitstand ingest' first)
    """
    ds = Dataset(path)
    ds.manifest  # noqa: B018 - a folder that is no dataset is refused here, not at the first table
    return ds
