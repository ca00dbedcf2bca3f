"""Shared fixtures: the *real* Hydra configs, composed, shrunk and pointed at ``tmp_path``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, open_dict

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")

os.environ.setdefault("MPLBACKEND", "Agg")


def compose_config(config_name: str, tmp_path: Path, overrides: list[str] | None = None) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with the smoke experiment, every path under ``tmp_path``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            config_name=config_name,
            overrides=[
                "experiment=smoke",
                f"paths.root_dir={tmp_path}",
                f"paths.output_dir={tmp_path}/out",
                *(overrides or []),
            ],
        )
    with open_dict(cfg):
        if "trainer" in cfg:
            cfg.trainer.enable_model_summary = False
        if cfg.get("callbacks") and "progress_bar" in cfg.callbacks:
            cfg.callbacks.progress_bar = None
    return cfg


@pytest.fixture
def cfg_train_a(tmp_path: Path) -> DictConfig:
    return compose_config("train_a", tmp_path)


@pytest.fixture
def cfg_train_m(tmp_path: Path) -> DictConfig:
    return compose_config("train_m", tmp_path)


@pytest.fixture(scope="session")
def smoke_dataset(tmp_path_factory) -> Path:
    """A small synthetic dataset (the smoke experiment's size), made once per test session."""
    from violin_lightning.data.synthetic import make_dataset

    root = tmp_path_factory.mktemp("smoke_data")
    make_dataset(root, n_performers=2, n_pieces=4, piece_seconds=6.0, seed=0, fps=30, sample_rate=24000)
    return root
