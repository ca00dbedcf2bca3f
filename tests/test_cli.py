"""Every console script answers --help."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = sorted(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"])


@pytest.mark.parametrize("script", SCRIPTS)
def test_console_script_answers_help(script):
    exe = Path(sys.executable).parent / script
    assert exe.exists(), f"{script} is not installed (run `make setup`)"
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    text = out.stdout.lower()
    assert "usage" in text or "powered by hydra" in text


def test_module_entry_points_answer_help():
    for mod in ("violin_lightning.commands.demo", "violin_lightning.commands.ablate",
                "violin_lightning.commands.gpu_check"):
        out = subprocess.run([sys.executable, "-m", mod, "--help"], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0 and "usage" in out.stdout.lower(), (mod, out.stderr[-2000:])
