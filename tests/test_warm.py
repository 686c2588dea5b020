"""The numba kernels made ready in a background thread at the chain's start (sitstand_cli/warm.py)."""

from __future__ import annotations

from sitstand_cli import warm


_WARM_CHECK = """
import numpy as np
from sitstand_cli import warm
from sitstand_cli.simulate import _simkernel, simulate
from sitstand_cli.synergies import _nmfkernel
from sitstand_cli.synergies.nmf import nmf_best

th = warm.start()
assert th is not None and th.daemon
assert warm.start() is None                      # once per process
th.join(timeout=600)
assert not th.is_alive()
assert len(_nmfkernel.anls_range.signatures) == 1, _nmfkernel.anls_range.signatures
assert len(_simkernel.run_batch.signatures) == 1, _simkernel.run_batch.signatures
rng = np.random.default_rng(1)
fit = nmf_best(rng.random((3, 13, 40)), 3, restarts=2)
assert np.all(fit.sse > 0)
r = simulate(np.array([[1.2, 0.4, -1.0, 0.2], [1.3, 0.3, -0.9, 0.1]]), np.zeros(4), n_samples=20,
             engine="numba", warn=False)
assert r.theta.shape[:2] == (2, 20)
assert len(_nmfkernel.anls_range.signatures) == 1, _nmfkernel.anls_range.signatures
assert len(_simkernel.run_batch.signatures) == 1, _simkernel.run_batch.signatures
print("warm ok")
"""


def test_warm_compiles_the_signatures_the_chain_calls():
    """One background thread per process; after it, each kernel holds exactly one compiled
    signature, and a chain-shaped call (another size, several threads) adds none: the warm-up
    compiled the signature the chain uses, not a look-alike. In a fresh interpreter: in the test
    session other tests have called the kernels with other signatures already."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _WARM_CHECK], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0 and "warm ok" in done.stdout, done.stderr[-3000:]


def test_an_error_in_the_warm_up_is_left_to_the_real_call(monkeypatch):
    def boom() -> None:
        raise RuntimeError("compile failed")

    monkeypatch.setattr(warm, "warm_kernels", boom)
    monkeypatch.setattr(warm, "_thread", None)
    th = warm.start()
    th.join(timeout=10)
    assert not th.is_alive()                         # finished quietly, nothing raised here
