"""The CPU thread policy of the console scripts, set before torch starts its thread pool.

torch's CPU pool is OpenMP's (``libgomp`` in the Linux wheels; MKL runs on the same runtime). OpenMP reads
its settings once, when the runtime loads with torch, so they are decided here, in the environment, when
a console script starts (``violin_lightning.commands`` calls :func:`configure` before any command imports
torch), and a process that imported torch before that keeps its own.

- **Wait policy: passive.** By default OpenMP's idle threads spin at the end of every parallel region
  before they sleep. On cores another process also uses, the spinning takes the cores that process
  needs. ``OMP_WAIT_POLICY=PASSIVE`` puts them to sleep at once. It changes no number: the same threads
  split the same work. Measured (``docs/benchmarks.md``, "Shared cores"): 60 s of audio beside one busy
  process took 44.5 s before and 28.4 s after, and 25.7 s and 32.8 s on idle cores (small checkpoints,
  whose short parallel regions do not repay waking a thread).
- **Threads: torch's own count** (one per core), as before. The count changes the rounding of every
  reduction (docs/results.md), so it is not chosen from the load of the moment: the same command on the
  same machine gives the same digits whether or not another process runs beside it.

Either is overridden by setting it: ``OMP_WAIT_POLICY=ACTIVE`` (spinning, as before), ``OMP_NUM_THREADS=N``.

**Which commands.** The passive policy is for the commands a user runs beside other work, on audio of any length:
``violin-generate``, ``violin-evaluate`` and ``violin-transcribe`` (:data:`SHARED_CORE_COMMANDS`, by the name the
process was started as, console script or ``python -m`` module). Training keeps OpenMP's default: its many short
parallel regions are where waking a sleeping thread costs most, and the demo's 30-minute budget is measured on
idle cores. The policy is set in the environment, so the processes a command starts inherit it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping
from pathlib import Path

#: What :func:`configure` sets where the environment does not already say.
DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE"}


#: The commands that set :data:`DEFAULTS`: their console scripts, and their modules run with ``python -m``.
SHARED_CORE_COMMANDS = frozenset({"violin-generate", "violin-evaluate", "violin-transcribe",
                                  "generate.py", "evaluate.py", "transcribe.py"})  # fmt: skip


def configure(environ: MutableMapping[str, str] | None = None, program: str | None = None) -> dict[str, str]:
    """Set :data:`DEFAULTS` in ``environ`` (default ``os.environ``) where they are not set, when ``program``
    (default ``sys.argv[0]``) is one of :data:`SHARED_CORE_COMMANDS`; returns what it set. Takes effect in a process
    that has not imported torch yet, and in every process it starts."""
    name = Path(sys.argv[0] if program is None else program).name
    if name not in SHARED_CORE_COMMANDS:
        return {}
    env = os.environ if environ is None else environ
    done = {}
    for key, value in DEFAULTS.items():
        if not env.get(key):
            env[key] = done[key] = value
    return done
