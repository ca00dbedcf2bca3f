"""Shared fixtures: the *real* Hydra configs, composed, shrunk and pointed at ``tmp_path``; and tiny real M, A and T
checkpoints (``m_ckpt``, ``a_ckpt``, ``t_ckpt``, one per test module) on :mod:`tests.tiny_models`."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, open_dict

from tests.tiny_models import FPS, N_MELS, N_PREV, ToyData, fixed_transcriber, save_t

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


@pytest.fixture(scope="module")
def m_ckpt(tmp_path_factory) -> Path:
    """A real M trained 2 steps, saved by the Trainer in a run layout: <run>/checkpoints/last.ckpt, with
    the data module's settings in it."""
    import lightning as L

    from violin_lightning.models.motion.module import MotionDiffusionModule

    torch.manual_seed(0)
    run = tmp_path_factory.mktemp("run m")
    m = MotionDiffusionModule(
        d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, n_performers=2, n_prev=N_PREV, n_mels=N_MELS,
        fps=FPS, timesteps=40, warmup_steps=1, lr=5e-2, compute_ard=False, oracle_measures=False,
    )  # fmt: skip
    tr = L.Trainer(accelerator="cpu", devices=1, max_steps=2, logger=False, enable_checkpointing=False,
                   enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)  # fmt: skip
    tr.fit(m, datamodule=ToyData())
    path = run / "checkpoints" / "last.ckpt"
    path.parent.mkdir()
    tr.save_checkpoint(path)
    return path


@pytest.fixture(scope="module")
def a_ckpt(tmp_path_factory) -> Path:
    from violin_lightning.models.audio_generator import CHECKPOINT_KEY, AudioGeneratorModule

    torch.manual_seed(1)
    a = AudioGeneratorModule(d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, fps=FPS,
                             use_velocity_features=False, log_media=False, warmup_steps=1)  # fmt: skip
    st = ToyData().stats
    a.set_input_stats(st["motion_mean"], st["motion_std"])
    path = tmp_path_factory.mktemp("a") / "a.ckpt"
    torch.save({"state_dict": a.state_dict(), CHECKPOINT_KEY: a.describe()}, path)
    return path


@pytest.fixture(scope="module")
def t_ckpt(tmp_path_factory) -> Path:
    """A small T that hears one note of pitch 69 from its window's start, whatever the audio."""
    return save_t(fixed_transcriber(69), tmp_path_factory.mktemp("t") / "t.ckpt")
