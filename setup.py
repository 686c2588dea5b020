"""setuptools hook (the metadata is in pyproject.toml): an editable install compiles the numba
kernels into the source tree's numba cache, so that the first ``sitstand run`` after
``pip install -e .`` (README Quickstart) does not wait for the compiler (issue 25).

The build step runs ``sitstand_cli.warm.warm_nmf`` and ``warm_simulate`` in a child process of
the build environment (``[build-system] requires`` lists NumPy, SciPy and numba for it); numba
writes the compiled kernels beside their sources (``__pycache__/*.nbi``/``*.nbc``), where the
installed package finds them: an editable install runs the very source files, and numba's cache
is keyed on the file, its time stamp and size, the numba version and the CPU. Anything that goes
wrong (no numba, another numba version at run time, a read-only tree, a time-out) only means the
kernels compile at the first run as before: this step never fails the install and prints one
line saying what it did. A regular (non-editable) install copies the sources elsewhere, so there
the cache could not be found: the step is skipped. ``SITSTAND_NO_BUILD_COMPILE=1`` skips it too.
No C compiler is involved.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent

_COMPILE = """
import sys
sys.path.insert(0, sys.argv[1])
from sitstand_cli import warm
warm.warm_nmf()
try:
    import scipy  # noqa: F401 - the simulation's import needs it
except ImportError:
    print("nmf")
else:
    warm.warm_simulate()
    print("nmf simulate")
"""


def compile_kernels(root: Path = ROOT) -> str:
    """Compile the kernels into the numba cache of the source tree at ``root``; print and return
    one line saying what happened, never raise."""
    if os.environ.get("SITSTAND_NO_BUILD_COMPILE"):
        return ""
    t0 = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-c", _COMPILE, str(root)], capture_output=True, text=True,
                              timeout=900, cwd=str(root))
    except (OSError, subprocess.SubprocessError) as exc:
        line = f"sitstand: numba kernels not compiled at install ({exc}); they compile at the first run"
    else:
        if done.returncode == 0:
            which = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else "?"
            line = f"sitstand: numba kernels compiled at install ({which}, {time.perf_counter() - t0:.0f} s)"
        else:
            last = (done.stderr.strip().splitlines() or ["?"])[-1]
            line = f"sitstand: numba kernels not compiled at install ({last}); they compile at the first run"
    print(line)
    return line


class BuildPyWithKernels(build_py):
    """build_py, then (editable installs only) :func:`compile_kernels`."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            compile_kernels()


if __name__ == "__main__":  # setuptools' build backend runs this file as __main__ (tests import it)
    setup(cmdclass={"build_py": BuildPyWithKernels})
