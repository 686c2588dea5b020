"""Importer plugins: the interface and how they are found.

An importer is a class registered under the entry-point group :data:`ENTRY_POINT_GROUP`
(``sitstand.importers.v1``; the version lets the interface change without breaking old
plugins). The built-in C3D and CSV importers are separate distributions in ``plugins/`` and are
found exactly like a third party's. Loading follows xarray's backends:

* every entry point is loaded inside ``try``: a plugin that fails to import becomes a
  :class:`~sitstand_cli.errors.SitstandWarning` naming it and a ``failed`` row in
  :func:`list_importers`, never a crash;
* two plugins with the same name: the first (by distribution name) wins, the other is reported;
* the importer is chosen from the file (``can_read``) or by name; when none can read a file, the
  error says which plugin would and why it is not available;
* the environment variable :data:`ENV_VAR` (comma-separated importer names) restricts which
  plugins load, so tests and reproducible runs ignore whatever else is installed.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any, ClassVar

from .errors import SitstandError, SitstandWarning
from .recording import Recording, describe_recording

ENTRY_POINT_GROUP = "sitstand.importers.v1"
ENV_VAR = "SITSTAND_PLUGINS"

#: Importers the project knows of, for an actionable error when one is missing:
#: name -> (distribution, file kinds).
KNOWN_IMPORTERS: dict[str, tuple[str, tuple[str, ...]]] = {
    "c3d": ("sitstand-c3d", ("c3d",)),
    "csv": ("sitstand-csv", ("csv", "tsv", "txt")),
    "opensim": ("sitstand-opensim", ("trc", "mot", "sto")),
}


class Importer(ABC):
    """Base class of importer plugins.

    Subclasses set :attr:`name` and :attr:`kinds` and implement :meth:`read`. They may refine
    :meth:`can_read` (the default accepts the file extensions in :attr:`kinds`).
    """

    #: Short unique name, used by ``--importer`` and ``SITSTAND_PLUGINS``.
    name: ClassVar[str] = ""
    #: File kinds (extensions without the dot) the importer reads.
    kinds: ClassVar[tuple[str, ...]] = ()
    #: The options ``read`` accepts: name -> accepted type(s) (checked by :meth:`check_options`).
    option_types: ClassVar[dict[str, type | tuple[type, ...]]] = {}

    def check_options(self, path: Path, options: Mapping[str, Any] | None) -> dict[str, Any]:
        """The options as a dict, or one line naming the file and the bad option."""
        options = dict(options or {})
        for key, value in options.items():
            if key not in self.option_types:
                allowed = ", ".join(sorted(self.option_types)) or "none"
                raise SitstandError(f"{path}: unknown option {key!r} for the {self.name!r} importer (options: {allowed})")
            kind = self.option_types[key]
            kinds = kind if isinstance(kind, tuple) else (kind,)
            if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
                names = " or ".join(k.__name__ for k in kinds)
                raise SitstandError(f"{path}: option {key!r} = {value!r}: expected {names}")
        return options

    def can_read(self, path: Path) -> bool:
        """Whether this importer can read ``path`` (cheap: extension, maybe a magic number)."""
        return Path(path).suffix.lower().lstrip(".") in self.kinds

    @abstractmethod
    def read(self, path: Path, options: Mapping[str, Any]) -> Recording:
        """Read ``path`` into a :class:`Recording`. ``options`` are importer-specific."""

    def describe(self, path: Path, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """What ``sitstand inspect`` shows of ``path`` (optional hook; plain, JSON-ready data).

        The default reads the file and describes the :class:`Recording`
        (:func:`sitstand_cli.recording.describe_recording`); an importer may override it to add
        format details or to avoid reading the samples.
        """
        return describe_recording(self.read(path, dict(options or {})))


@dataclass
class PluginInfo:
    """One discovered importer plugin and its state."""

    name: str
    distribution: str
    version: str
    kinds: tuple[str, ...]
    status: str  # "loaded", "failed: …", "duplicate of …", "disabled by SITSTAND_PLUGINS"
    importer: Importer | None = None

    @property
    def loaded(self) -> bool:
        return self.importer is not None


_CACHE: list[PluginInfo] | None = None


def _allowed() -> set[str] | None:
    raw = os.environ.get(ENV_VAR)
    if raw is None or not raw.strip():
        return None
    return {part.strip() for part in raw.split(",") if part.strip()}


def _load_one(ep: EntryPoint) -> PluginInfo:
    dist = ep.dist.name if ep.dist is not None else "?"
    version = ep.dist.version if ep.dist is not None else "?"
    try:
        obj = ep.load()
        importer = obj() if isinstance(obj, type) else obj
        for attr in ("name", "kinds", "can_read", "read"):
            if not hasattr(importer, attr):
                raise TypeError(f"it has no {attr!r} (an importer needs name, kinds, can_read, read)")
        kinds = tuple(importer.kinds)
    except Exception as exc:  # a broken plugin must not break sitstand
        status = f"failed: {type(exc).__name__}: {exc}"
        warnings.warn(
            f"importer plugin {ep.name!r} from {dist} {version} could not be loaded ({status[8:]})",
            SitstandWarning,
            stacklevel=3,
        )
        known = KNOWN_IMPORTERS.get(ep.name, ("", ()))[1]
        return PluginInfo(ep.name, dist, version, known, status)
    if importer.name != ep.name:
        warnings.warn(
            f"importer plugin {ep.name!r} from {dist} calls itself {importer.name!r}; "
            f"using the entry-point name",
            SitstandWarning,
            stacklevel=3,
        )
    return PluginInfo(ep.name, dist, version, kinds, "loaded", importer)


def _discover() -> list[PluginInfo]:
    allowed = _allowed()
    eps = sorted(
        entry_points(group=ENTRY_POINT_GROUP),
        key=lambda ep: (ep.name, ep.dist.name if ep.dist is not None else ""),
    )
    infos: list[PluginInfo] = []
    by_name: dict[str, PluginInfo] = {}
    for ep in eps:
        dist = ep.dist.name if ep.dist is not None else "?"
        version = ep.dist.version if ep.dist is not None else "?"
        if allowed is not None and ep.name not in allowed:
            kinds = KNOWN_IMPORTERS.get(ep.name, ("", ()))[1]
            infos.append(PluginInfo(ep.name, dist, version, kinds, f"disabled by {ENV_VAR}"))
            continue
        if ep.name in by_name and by_name[ep.name].loaded:
            first = by_name[ep.name]
            warnings.warn(
                f"importer plugin name {ep.name!r} is registered twice: by {first.distribution} "
                f"and by {dist}; using {first.distribution}",
                SitstandWarning,
                stacklevel=2,
            )
            infos.append(PluginInfo(ep.name, dist, version, (), f"duplicate of {first.distribution}"))
            continue
        info = _load_one(ep)
        infos.append(info)
        if info.loaded or ep.name not in by_name:
            by_name[ep.name] = info
    return infos


def list_importers(refresh: bool = False) -> list[PluginInfo]:
    """Every importer plugin found, loaded or not (cached; ``refresh`` looks again)."""
    global _CACHE
    if _CACHE is None or refresh:
        _CACHE = _discover()
    return list(_CACHE)


def refresh_importers() -> list[PluginInfo]:
    """Forget the cached plugin list and discover again."""
    return list_importers(refresh=True)


def loaded_importers() -> dict[str, Importer]:
    """Name -> importer, for the plugins that loaded."""
    return {i.name: i.importer for i in list_importers() if i.importer is not None}


def get_importer(name: str) -> Importer:
    """The loaded importer called ``name``, or an error that says why it is not available."""
    available = loaded_importers()
    if name in available:
        return available[name]
    for info in list_importers():
        if info.name == name:
            raise SitstandError(f"importer {name!r} ({info.distribution}) is not available: {info.status}")
    hint = ""
    if name in KNOWN_IMPORTERS:
        hint = f"; it comes with the distribution {KNOWN_IMPORTERS[name][0]}, which is not installed"
    names = ", ".join(sorted(available)) or "none"
    raise SitstandError(f"unknown importer {name!r} (loaded importers: {names}){hint}")


def choose_importer(path: Path, name: str | None = None) -> Importer:
    """The importer for ``path``: the one called ``name``, else the first that can read it."""
    path = Path(path)
    if name is not None:
        return get_importer(name)
    for importer in loaded_importers().values():
        if importer.can_read(path):
            return importer
    kind = path.suffix.lower().lstrip(".")
    for importer in loaded_importers().values():
        if kind in importer.kinds:  # the file has the kind's name but not its content: let the
            return importer          # importer that reads the kind say what is wrong with it
    for known, (dist, kinds) in KNOWN_IMPORTERS.items():
        if kind in kinds:
            state = next((i.status for i in list_importers() if i.name == known), None)
            why = "is not installed" if state is None else f"is not available ({state})"
            raise SitstandError(
                f"{path}: no importer can read .{kind} files; the {known!r} importer "
                f"(distribution {dist}) would, but it {why}"
            )
    names = ", ".join(f"{n} ({', '.join(i.kinds)})" for n, i in loaded_importers().items()) or "none"
    raise SitstandError(f"{path}: no importer can read this file (loaded importers: {names})")
