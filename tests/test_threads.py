"""The console scripts' thread policy (``violin_lightning/threads.py``): OpenMP's idle threads sleep instead of
spinning, set before torch loads, and a value the user set is kept."""

from __future__ import annotations

import os
import subprocess
import sys

from violin_lightning import threads

PROBE = ("import os, sys; sys.argv[0] = {program!r}; import violin_lightning.commands; print('torch' in sys.modules, "
         "os.environ.get('OMP_WAIT_POLICY'), os.environ.get('OMP_NUM_THREADS'))")


def test_configure_sets_the_passive_wait_policy_only_where_it_is_not_set():
    gen = "/usr/bin/violin-generate"
    env = {}
    assert threads.configure(env, gen) == {"OMP_WAIT_POLICY": "PASSIVE"} and env == {"OMP_WAIT_POLICY": "PASSIVE"}
    env = {"OMP_WAIT_POLICY": "ACTIVE", "OMP_NUM_THREADS": "1"}
    assert threads.configure(env, gen) == {} and env == {"OMP_WAIT_POLICY": "ACTIVE", "OMP_NUM_THREADS": "1"}
    env = {"OMP_WAIT_POLICY": ""}  # set but empty: as unset
    assert threads.configure(env, gen) == {"OMP_WAIT_POLICY": "PASSIVE"}


def test_only_generation_evaluation_and_transcription_sleep_their_threads():
    """Training, the demo and the other commands keep OpenMP's default; generate, evaluate and transcribe, as
    console scripts or python -m modules, take the passive policy."""
    for program in ("violin-generate", "violin-evaluate", "violin-transcribe",
                    "/repo/commands/generate.py", "/x/commands/evaluate.py", "transcribe.py"):  # fmt: skip
        env: dict[str, str] = {}
        assert threads.configure(env, program) == {"OMP_WAIT_POLICY": "PASSIVE"}, program
    for program in ("violin-train-m", "violin-train-a", "/x/commands/demo.py", "violin-import", "pytest", ""):
        env = {}
        assert threads.configure(env, program) == {} and env == {}, program


def test_a_command_sets_it_before_torch_loads_and_keeps_the_users():
    """Importing the commands package (what every console script does first) sets the policy with torch not yet
    loaded, so OpenMP reads it; the thread count is left to torch, or to the user's OMP_NUM_THREADS."""
    base = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    cases = [("violin-generate", {}, "False PASSIVE None"),
             ("violin-generate", {"OMP_WAIT_POLICY": "ACTIVE", "OMP_NUM_THREADS": "1"}, "False ACTIVE 1"),
             ("violin-train-m", {}, "False None None")]  # fmt: skip
    for program, extra, want in cases:
        probe = PROBE.format(program=program)
        out = subprocess.run([sys.executable, "-c", probe], env=base | extra, capture_output=True, text=True,
                             timeout=120)  # fmt: skip
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.strip() == want, out.stdout
