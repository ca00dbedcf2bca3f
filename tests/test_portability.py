"""The pins hold on another numeric path: the pinned computations rerun in a subprocess under other kernels.

A user's CPU is not the one the pins were recorded on. Each variation below makes this machine compute
the way another one would: torch's kernels without their SIMD paths (``ATEN_CPU_CAPABILITY=default``),
NumPy without its dispatched AVX2/FMA loops and OpenBLAS on an older core's kernels, torch on one thread. The pinned
computations of the synthesiser, the importer and the cache
(tests/_pins.py) must pass under each; ``docs/results.md`` ("What reproduces") reports the whole suite
under every variation, numba compiling for a generic CPU among them (``NUMBA_CPU_NAME=generic``, with a
``NUMBA_CACHE_DIR`` of its own: numba crashes loading the kernels it cached for this CPU).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: The pinned computations rerun: cheap ones of the synthesiser, the importer and the cache.
PINNED = (
    "tests/test_synthetic_checksum.py::test_render_violin_from_velocities_as_recorded",
    "tests/test_synthetic_checksum.py::test_validate_score_repairs_as_recorded",
    "tests/test_import_align.py::test_a_drifting_clock_is_fitted_as_recorded",
    "tests/test_cache.py::test_prepared_arrays_are_the_recorded_ones",
)


def _numpy_dispatch() -> list[str]:
    """NumPy's dispatched (not baseline) CPU features that this machine has: the ones that can be turned off."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def _variations() -> dict[str, dict[str, str]]:
    out = {"torch without SIMD kernels, one thread": {"ATEN_CPU_CAPABILITY": "default", "OMP_NUM_THREADS": "1"}}
    env = {"OPENBLAS_CORETYPE": "Nehalem"}
    if _numpy_dispatch():
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(_numpy_dispatch())
    out["NumPy without its dispatched loops, OpenBLAS on Nehalem's kernels"] = env
    return out


@pytest.mark.parametrize("variation", sorted(_variations()))
def test_the_pins_hold_under_another_numeric_path(variation):
    variation_env = _variations()[variation]
    env = {k: v for k, v in os.environ.items() if k != "VIOLIN_RECORD_PINS"} | variation_env
    probe = ("import torch; from numpy._core._multiarray_umath import __cpu_features__ as f; "
             "print(torch.backends.cpu.get_cpu_capability(), torch.get_num_threads(), *sorted(k for k, "
             "v in f.items() if v))")
    seen = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                          timeout=300).stdout.split()
    # the variation is in force in the subprocess (its own settings: the suite itself may run under another)
    if "ATEN_CPU_CAPABILITY" in variation_env:
        assert seen[:2] == ["DEFAULT", "1"], seen
    for feature in variation_env.get("NPY_DISABLE_CPU_FEATURES", "").split():
        assert feature not in seen[2:], seen
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", *PINNED],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)  # fmt: skip
    assert r.returncode == 0 and f"{len(PINNED)} passed" in r.stdout, r.stdout[-4000:] + r.stderr[-2000:]
