"""The wheel holds the configs: ``pip install .`` (not editable) into a fresh venv, then a console
script composes a config from an unrelated directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_wheel_install_finds_its_configs(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "-q"]
    subprocess.run([*pip, "torch==2.13.0"], check=True)  # the CPU build (see the README)
    subprocess.run([*pip, str(ROOT)], check=True)  # a regular (non-editable) install
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    out = subprocess.run([str(venv / "bin" / "violin-train-a"), "experiment=smoke", "--cfg", "job"], cwd=elsewhere,
                         capture_output=True, text=True, env=env, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert "AudioGeneratorModule" in out.stdout and "window: 32" in out.stdout
    site = subprocess.run([str(venv / "bin" / "python"), "-c", "import violin_lightning, pathlib; "
                           "print(pathlib.Path(violin_lightning.__file__).parent)"], capture_output=True, text=True,
                          cwd=elsewhere, env=env).stdout.strip()  # fmt: skip
    conf = Path(site) / "conf"
    assert not conf.is_symlink() and (conf / "experiment" / "paper.yaml").is_file()
    assert "site-packages" in site
