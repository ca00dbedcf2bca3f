"""MotionMediaCallback: skeleton frames and piano rolls in TensorBoard during M's validation."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

from tests.tiny_models import FPS, N_MELS, N_PREV, ToyData
from violin_lightning.callbacks.media import PIANOROLL_TAG, SKELETON_TAG, MotionMediaCallback, skeleton_grid
from violin_lightning.models.audio_generator import AudioGeneratorModule
from violin_lightning.models.motion.module import MotionDiffusionModule

event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")


class ToyDataVal(ToyData):
    def val_dataloader(self):
        return self.train_dataloader()


def _m() -> MotionDiffusionModule:
    torch.manual_seed(0)
    return MotionDiffusionModule(
        d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, n_performers=2, n_prev=N_PREV, n_mels=N_MELS,
        fps=FPS, timesteps=20, warmup_steps=1, lr=1e-2, compute_ard=False, oracle_measures=False,
        val_sampler_steps=2,
    )  # fmt: skip


def _fit(m, logger, cb, steps=2):
    tr = L.Trainer(accelerator="cpu", devices=1, max_steps=steps, logger=logger, callbacks=[cb],
                   enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                   val_check_interval=1, check_val_every_n_epoch=None, limit_val_batches=1,
                   num_sanity_val_steps=1)  # fmt: skip
    tr.fit(m, datamodule=ToyDataVal())
    return tr


def _images(logdir) -> dict:
    ea = event_accumulator.EventAccumulator(str(logdir), size_guidance={"images": 0})
    ea.Reload()
    return {t: ea.Images(t) for t in ea.Tags()["images"]}


def test_logs_skeleton_and_pianoroll_every_n_val(tmp_path):
    m = _m()
    a = AudioGeneratorModule(d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, fps=FPS,
                             use_velocity_features=False, log_media=False)  # fmt: skip
    st = ToyData().stats
    a.set_input_stats(st["motion_mean"], st["motion_std"])
    m.set_audio_generator(a)
    logger = TensorBoardLogger(tmp_path, name="tb")
    cb = MotionMediaCallback(every_n_val=2, n_frames=3, size=(64, 96))
    _fit(m, logger, cb, steps=4)  # 4 validation runs (sanity check not counted) -> logged at runs 0 and 2
    imgs = _images(logger.log_dir)
    assert set(imgs) == {SKELETON_TAG, PIANOROLL_TAG}
    assert len(imgs[SKELETON_TAG]) == 2 and len(imgs[PIANOROLL_TAG]) == 2
    assert (imgs[SKELETON_TAG][0].width, imgs[SKELETON_TAG][0].height) == (3 * 64, 2 * 96)


def test_silent_without_tensorboard(tmp_path):
    m = _m()
    cb = MotionMediaCallback()
    _fit(m, CSVLogger(tmp_path), cb)  # no TensorBoard: nothing to do, no error
    assert cb._pending is None


class _Stashing(MotionDiffusionModule):
    def validation_step(self, batch, batch_idx):
        super().validation_step(batch, batch_idx)
        if batch_idx == 0:  # the hook: "pred" is the ground truth itself, so both rows must be equal
            self.media_sample = {"motion": batch["motion"], "pred": batch["motion"].clone()}


def test_module_stash_is_used(tmp_path):
    torch.manual_seed(0)
    m = _Stashing(**dict(_m().hparams))
    logger = TensorBoardLogger(tmp_path, name="tb")
    _fit(m, logger, MotionMediaCallback(n_frames=2, size=(64, 64)), steps=1)
    (ev,) = _images(logger.log_dir)[SKELETON_TAG]
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(ev.encoded_image_string)).convert("RGB")).astype(int)
    assert img.shape == (128, 128, 3)
    assert np.abs(img[2:64] - img[66:128]).mean() < 1.0  # same motion in both rows (up to JPEG/PNG noise)


def test_skeleton_grid_rows_differ_for_different_motion():
    st = ToyData().stats
    x = np.broadcast_to(st["motion_mean"], (5, 77, 3)).astype(np.float64)
    y = x.copy()
    y[:, 20:25] += 0.2  # move the left arm
    img = skeleton_grid([x, y], [0, 4], size=(80, 80))
    assert img.shape == (160, 160, 3) and img.dtype == np.uint8
    assert np.abs(img[:80].astype(int) - img[80:].astype(int)).sum() > 0
    np.testing.assert_array_equal(img[:80, :80], img[:80, 80:])  # static motion: identical frames
