"""Recorded muscles → the model's 13 (docs/qp.md, "Any recorded muscle set").

A subject file's ``[emg]`` names the recorded muscles as the lab named them (VM, VL, ST, GL …).
EMG synergies are computed on those muscles under their own names; inverse dynamics and the
simulation need the model's muscles (:data:`~sitstand_cli.constants.MUSCLES`). This module
holds the built-in aliases and resolves the map:

* the subject file's ``[emg.model_map]`` (recorded name = model muscle, or "none") wins;
* otherwise a recorded name is looked up in :data:`ALIASES` after a side marker is taken off
  (``VM_R``, ``R_VM``, ``Right VM``, ``RVM`` → ``VM``; a name that is itself an alias, e.g.
  ``RF`` or ``LD``, is never stripped);
* a name in :data:`AMBIGUOUS` (``GM``: gluteus medius or gastrocnemius medialis) is never guessed:
  it stays out of invdyn with a warning until the subject file maps it;
* anything else (e.g. gluteus medius, peroneus longus: no counterpart in the sagittal model) is
  used for synergies only, with a note.

A model muscle fed by several recorded muscles gets their mean (equal weights, all MVC
normalised). An alias is *direct* (the same anatomical muscle: VM, VL → VAS; GL → GAS) or a
*proxy* (a synergist with the same actions: ST, SM → BFL, the model's only biarticular
hamstring); proxies are used only for a model muscle with no direct recording. Model muscles
with no recorded muscle are *free* in the activation QP (a small activation cost instead of
tracking; :mod:`sitstand_cli.dynamics.qp`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from ..constants import MUSCLES

#: "none" in ``[emg.model_map]``: the recorded muscle feeds no model muscle.
NONE = "none"

_DIRECT: dict[str, tuple[str, ...]] = {
    "TA": ("TA", "TIBANT", "TIBIALISANTERIOR", "TIBIALIS", "TIBIALISANT", "TIBANTERIOR"),
    "GAS": ("GAS", "GASTROC", "GASTROCNEMIUS", "GL", "GASL", "GASLAT", "LG", "LGAS", "GASTROCLAT",
            "GASTROCNEMIUSLATERALIS", "GASTROCNEMIUSLATERALE", "MG", "GASM", "GASMED", "MGAS",
            "GASTROCMED", "GASTROCNEMIUSMEDIALIS", "GASTROCNEMIUSMEDIALE", "GASTROMED", "GASTROLAT",
            "GASTROCNEMIUSMED", "GASTROCNEMIUSLAT", "MEDGAS", "LATGAS"),
    "SOL": ("SOL", "SO", "SOLEUS"),
    "RF": ("RF", "RECFEM", "RECTFEM", "RECTUSFEM", "RECTUSFEMORIS"),
    "VAS": ("VAS", "VASTI", "VM", "VMO", "VL", "VI", "VASMED", "VASLAT", "VASINT", "VASTUSMEDIALIS",
            "VASTUSLATERALIS", "VASTUSINTERMEDIUS", "VASTUSMED", "VASTUSLAT", "VASTUSINT", "VASTMED", "VASTLAT"),
    "BFL": ("BFL", "BF", "BFLH", "BFCL", "BICFEM", "BICEPSFEMORIS", "BICEPSFEMORISLONGHEAD", "BICEPSFEMORISCAPUTLONGUS",
            "BICEPSFEMORISCAPUTLONGU",  # C3D labels are cut at 32 characters
            "LH", "LATHAM", "LATERALHAMSTRINGS", "HAMLAT", "HAMSTRINGLAT", "HAMSTRINGSLAT", "BICEPSFEM"),
    "BFS": ("BFS", "BFSH", "BICEPSFEMORISSHORTHEAD"),
    "GMA": ("GMA", "GMAX", "GLMAX", "GLUTMAX", "GLUTEUSMAXIMUS"),
    "SAR": ("SAR", "SART", "SARTORIUS"),
    "RA": ("RA", "RECABD", "RECTABD", "RECTUSABD", "RECTUSABDOMINIS"),
    "ES": ("ES", "LES", "ERECTORSPINAE", "ERECSPIN", "ERCSPN", "ERECTOR", "PARASPINALS", "LUMBARES"),
    "LD": ("LD", "LATDORSI", "LATISSIMUS", "LATISSIMUSDORSI"),
    "IL": ("IL", "IP", "ILIO", "ILIOPSOAS", "PSOAS", "ILIACUS"),
}
_PROXY: dict[str, tuple[str, ...]] = {
    # semitendinosus and semimembranosus extend the hip and flex the knee like the biceps femoris
    # long head, the model's only biarticular hamstring (Gait 2392 bifemlh)
    "BFL": ("ST", "SM", "SEMITEND", "SEMITENDINOSUS", "SEMIMEM", "SEMIMEMB", "SEMIMEMBRANOSUS", "MH",
            "MEDHAM", "MEDIALHAMSTRINGS", "HAM", "HAMSTRINGS", "HS", "HAMMED", "HAMSTRINGMED", "HAMSTRINGSMED"),
}

#: Normalised recorded name → (model muscle, "direct" | "proxy").
ALIASES: dict[str, tuple[str, str]] = (
    {a: (m, "direct") for m, names in _DIRECT.items() for a in names}
    | {a: (m, "proxy") for m, names in _PROXY.items() for a in names}
)

#: Names labs use for different muscles: never mapped without the subject file's word.
AMBIGUOUS: dict[str, str] = {
    "GM": "gluteus medius, gluteus maximus or gastrocnemius medialis",
    "GLUT": "gluteus maximus or gluteus medius",
    "GLUTEUS": "gluteus maximus or gluteus medius",
}

#: Muscles labs often record that the sagittal model does not have (a note says so).
NO_COUNTERPART: dict[str, str] = {
    **{k: "gluteus medius" for k in ("GMED", "GLMED", "GLUTMED", "GLUTEUSMEDIUS", "GLUTEUSMED")},
    **{k: "tensor fasciae latae" for k in ("TFL", "TENSORFASCIAELATAE")},
    **{k: "peroneus (fibularis) longus" for k in ("PL", "PERL", "PERONEUS", "PERONEUSLONGUS", "FIBULARISLONGUS",
                                                   "PERLONG", "PERONLONG", "PERONEUSLONG")},
    **{k: "the adductors" for k in ("ADD", "ADDL", "ADDM", "ADDUCTOR", "ADDUCTORS", "ADDUCTORLONGUS")},
    **{k: "the abdominal obliques" for k in ("EO", "IO", "OBL", "EXTOBL", "INTOBL")},
}

_SIDE_WORDS = r"(?:R|L|RT|LT|RIGHT|LEFT|DX|SX|D|S)"
_SIDE_PREFIX = re.compile(rf"^{_SIDE_WORDS}[\s_.\-]+")
_SIDE_SUFFIX = re.compile(rf"[\s_.\-]+{_SIDE_WORDS}$")


def _squash(name: str) -> str:
    return re.sub(r"[^A-Z0-9]", "", name.upper())


def base_name(recorded: str) -> str:
    """The recorded name normalised for the alias lookup: upper case, side marker and
    separators removed (``"VM_R"`` → ``"VM"``, ``"Right Tib_Ant"`` → ``"TIBANT"``)."""
    up = recorded.strip().upper()
    whole = _squash(up)
    if _known(whole):
        return whole
    stripped = _SIDE_SUFFIX.sub("", _SIDE_PREFIX.sub("", up))
    key = _squash(stripped)
    if _known(key):
        return key
    # a bare side letter glued to a known name: RVL, LTA, VLR, TAL
    for cand in (whole[1:] if whole[:1] in "RL" else "", whole[:-1] if whole[-1:] in "RL" else ""):
        if _known(cand):
            return cand
    return key


def _known(key: str) -> bool:
    return key in ALIASES or key in AMBIGUOUS or key in NO_COUNTERPART


@dataclass(frozen=True)
class ModelMap:
    """The resolved map. ``mapping``: recorded name → model muscle or None (feeds invdyn only
    when listed in ``used``); ``source``: recorded name → "subject file" | "built-in alias"
    | "built-in proxy" | "ambiguous" | "no model counterpart" | "unknown name"; ``feeds``: model muscle → the
    recorded muscles averaged for it; ``free``: model muscles without EMG (free in the QP)."""

    recorded: tuple[str, ...]
    mapping: dict[str, str | None]
    source: dict[str, str]
    feeds: dict[str, list[str]]
    free: tuple[str, ...]
    notes: list[str] = field(default_factory=list)

    @property
    def tracked(self) -> np.ndarray:
        """(13,) bool in MUSCLES order: the model muscle has EMG to track."""
        return np.array([m in self.feeds for m in MUSCLES])

    def as_dict(self) -> dict:
        return {"mapping": dict(self.mapping), "source": dict(self.source),
                "feeds": {m: list(v) for m, v in self.feeds.items()}, "free": list(self.free)}

    @classmethod
    def from_dict(cls, recorded: Sequence[str], d: Mapping) -> "ModelMap":
        return cls(tuple(recorded), dict(d["mapping"]), dict(d["source"]),
                   {m: list(v) for m, v in d["feeds"].items()}, tuple(d["free"]))


def resolve_model_map(recorded: Sequence[str], explicit: Mapping[str, str] | None = None) -> ModelMap:
    """Map recorded muscles to model muscles (see the module doc). ``explicit`` is the subject
    file's ``[emg.model_map]`` (recorded name → model muscle or "none"), already checked."""
    explicit = dict(explicit or {})
    mapping: dict[str, str | None] = {}
    source: dict[str, str] = {}
    kind: dict[str, str] = {}
    notes: list[str] = []
    for name in recorded:
        if name in explicit:
            target = explicit[name]
            mapping[name] = None if target == NONE else target
            source[name] = "subject file"
            kind[name] = "direct"
            continue
        key = base_name(name)
        if key in AMBIGUOUS:
            mapping[name], source[name] = None, "ambiguous"
            notes.append(f"EMG {name}: ambiguous muscle name ({AMBIGUOUS[key]}): not mapped to a model muscle, "
                         f"used for synergies only; say which in subject.toml [emg.model_map] "
                         f"({name} = \"<one of {', '.join(MUSCLES)}>\" or \"none\")")
        elif key in ALIASES:
            mapping[name], k = ALIASES[key]
            source[name] = "built-in alias" if k == "direct" else "built-in proxy"
            kind[name] = k
        elif key in NO_COUNTERPART:
            mapping[name], source[name] = None, "no model counterpart"
            notes.append(f"EMG {name}: {NO_COUNTERPART[key]} has no counterpart in the sagittal model: "
                         f"used for synergies only")
        else:
            mapping[name], source[name] = None, "unknown name"
            notes.append(f"EMG {name}: no model muscle of that name or alias: used for synergies only "
                         f"(map it in subject.toml [emg.model_map] if it is one of {', '.join(MUSCLES)})")
    feeds: dict[str, list[str]] = {}
    for m in MUSCLES:
        direct = [n for n in recorded if mapping.get(n) == m and kind.get(n) == "direct"]
        proxy = [n for n in recorded if mapping.get(n) == m and kind.get(n) == "proxy"]
        if direct:
            feeds[m] = direct
            for n in proxy:
                source[n] = "built-in proxy, not used (a direct recording exists)"
                notes.append(f"EMG {n}: a proxy of {m}, not used for it: {m} has its own recording "
                             f"({', '.join(direct)})")
        elif proxy:
            feeds[m] = proxy
    for n in recorded:  # a proxy left out feeds nothing
        if mapping.get(n) is not None and not any(n in v for v in feeds.values()):
            mapping[n] = None
    free = tuple(m for m in MUSCLES if m not in feeds)
    return ModelMap(tuple(recorded), mapping, source, feeds, free, notes)


def model_emg(emg: np.ndarray, recorded: Sequence[str], mmap: ModelMap) -> np.ndarray:
    """Model-muscle activation m (..., 13) from recorded EMG (..., n_recorded): the mean of the
    recorded muscles feeding each model muscle (NaN where none does, or all are NaN)."""
    emg = np.asarray(emg, float)
    index = {n: i for i, n in enumerate(recorded)}
    out = np.full(emg.shape[:-1] + (len(MUSCLES),), np.nan)
    for j, m in enumerate(MUSCLES):
        cols = [index[n] for n in mmap.feeds.get(m, []) if n in index]
        if not cols:
            continue
        block = emg[..., cols]
        count = np.isfinite(block).sum(axis=-1)
        total = np.where(np.isfinite(block), block, 0.0).sum(axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[..., j] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return out
