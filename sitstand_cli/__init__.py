"""sitstand: the biomechanics of standing up from a chair.

The numerical core lives in this package's modules (one per pipeline step plus the shared body
model in :mod:`sitstand_cli.model`); :mod:`sitstand_cli.cli` is the thin Typer front end.
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("sitstand")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
