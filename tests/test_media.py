"""MotionMediaCallback: skeleton frames, piano rolls and the replay audio in TensorBoard during M's validation."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

from tests.tiny_models import FPS, N_MELS, N_PREV, WINDOW, ToyData
from violin_lightning import export
from violin_lightning.callbacks.media import (
    AUDIO_TAG,
    PIANOROLL_TAG,
    SKELETON_TAG,
    MotionMediaCallback,
    skeleton_grid,
)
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


def _audio(logdir) -> dict:
    ea = event_accumulator.EventAccumulator(str(logdir), size_guidance={"audio": 0})
    ea.Reload()
    return {t: ea.Audio(t) for t in ea.Tags()["audio"]}


def _fixed_a(pitch: int | None = 69, media_sample_rate: int = 16000) -> AudioGeneratorModule:
    """An A that reads one note of ``pitch`` (velocity about 112) over the whole window, whatever the motion
    (None: no note)."""
    a = AudioGeneratorModule(d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, fps=FPS,
                             use_velocity_features=False, log_media=False,
                             media_sample_rate=media_sample_rate)  # fmt: skip
    st = ToyData().stats
    a.set_input_stats(st["motion_mean"], st["motion_std"])
    with torch.no_grad():
        a.head.weight.zero_()
        b = a.head.bias.view(3, -1)
        b[:2].fill_(-10.0)
        b[2].fill_(2.0)
        if pitch is not None:
            b[:2, pitch - a.pitch_min] = 10.0
    return a.eval()


def _peak_hz(y: np.ndarray, sr: int) -> float:
    spec = np.abs(np.fft.rfft(y * np.hanning(len(y))))
    f = np.fft.rfftfreq(len(y), 1.0 / sr)
    return float(f[np.argmax(spec * (f > 100))])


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
    clips = _audio(logger.log_dir)
    assert set(clips) == {AUDIO_TAG} and len(clips[AUDIO_TAG]) == 2  # beside the images, as often


def test_m_run_logs_the_replay_audio_of_a_reading(tmp_path):
    """The M run's event file holds one clip per validation: A's reading of the sampled window (here always one
    A4) rendered by the replay writer, at A's media rate, the window long, not silent."""
    import io

    import soundfile as sf

    m = _m()
    m.set_audio_generator(_fixed_a(69, media_sample_rate=8000))
    logger = TensorBoardLogger(tmp_path, name="tb")
    _fit(m, logger, MotionMediaCallback(n_frames=2, size=(32, 32)), steps=1)
    (ev,) = _audio(logger.log_dir)[AUDIO_TAG]
    n = round(WINDOW / FPS * 8000)
    assert ev.sample_rate == 8000 and ev.length_frames == n and ev.content_type == "audio/wav"
    y, sr = sf.read(io.BytesIO(ev.encoded_audio_string), dtype="float32")
    assert sr == 8000 and y.shape == (n,)
    assert np.sqrt(np.mean(y**2)) > 0.01  # not silent
    assert abs(12 * np.log2(_peak_hz(y, sr) / 440.0)) < 0.5  # the note A read, A4
    # the replay writer's sound of that note, up to the 16-bit WAV in the event file
    ref = export.replay_audio(np.array([[0.0, WINDOW / FPS, 69, 112]]), WINDOW / FPS, FPS, 8000, seed=0)
    assert np.abs(y - ref).max() < 2e-3


def test_audio_off_or_without_a_logs_no_audio(tmp_path):
    m = _m()
    m.set_audio_generator(_fixed_a(69))
    logger = TensorBoardLogger(tmp_path / "off", name="tb")
    _fit(m, logger, MotionMediaCallback(n_frames=2, size=(32, 32), audio=False), steps=1)
    assert _audio(logger.log_dir) == {} and SKELETON_TAG in _images(logger.log_dir)
    logger = TensorBoardLogger(tmp_path / "no_a", name="tb")
    _fit(_m(), logger, MotionMediaCallback(n_frames=2, size=(32, 32)), steps=1)  # no A: nothing to read
    assert _audio(logger.log_dir) == {} and SKELETON_TAG in _images(logger.log_dir)


def test_replay_clip_rate_length_and_silence():
    rolls = np.zeros((30, 3, 48), np.float32)
    cb = MotionMediaCallback()
    sr, quiet = cb.replay_clip(rolls, FPS, 55)  # no A: the default rate and thresholds
    assert sr == 16000 and quiet.shape == (16000,) and quiet.dtype == np.float32
    rolls[0, 0, 69 - 55] = 1.0
    rolls[:, 1, 69 - 55] = 1.0
    rolls[:, 2, 69 - 55] = 0.8
    sr, loud = MotionMediaCallback(audio_sample_rate=12000).replay_clip(rolls, FPS, 55, _fixed_a())
    assert sr == 12000 and loud.shape == (12000,)
    rms_quiet, rms_loud = np.sqrt(np.mean(quiet**2)), np.sqrt(np.mean(loud**2))
    assert rms_loud > 0.01 and rms_quiet < 0.1 * rms_loud  # no note: only the synthesiser's noise floor
    with pytest.raises(ValueError, match="audio_sample_rate"):
        MotionMediaCallback(audio_sample_rate=0)


def test_replay_audio_is_replay_wav_at_any_rate(tmp_path):
    import soundfile as sf

    notes = np.array([[0.1, 0.9, 64, 90], [0.5, 1.2, 71, 100]])
    files = export.write_replay(tmp_path, notes, 1.5, 60.0, seed=3)
    wav, sr = sf.read(files["replay.wav"], dtype="float32")
    y = export.replay_audio(notes, 1.5, 60.0, seed=3)
    assert sr == export.REPLAY_SAMPLE_RATE and y.shape == wav.shape == (36000,)
    assert np.abs(wav - y).max() < 1e-4  # 16-bit PCM
    z = export.replay_audio(notes, 1.5, 60.0, 16000, seed=3)  # 16 kHz is no whole multiple of 60 fps
    assert z.shape == (24000,) and z.dtype == np.float32
    assert np.sqrt(np.mean(z**2)) == pytest.approx(np.sqrt(np.mean(y**2)), rel=0.05)
    sel = slice(int(0.15 * 16000), int(0.45 * 16000))  # E4 alone
    assert abs(12 * np.log2(_peak_hz(z[sel], 16000) / 329.63)) < 0.5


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
