"""TensorBoard media for M's validation: skeleton frames, piano rolls and the replay audio of one fixed window.

:class:`MotionMediaCallback` logs, every ``every_n_val``-th validation run (the sanity check is
skipped) and only when a :class:`~lightning.pytorch.loggers.TensorBoardLogger` is attached:

* ``val/skeleton``: ``n_frames`` evenly spread frames of the first window of the first validation
  batch (a fixed window: validation loaders are deterministic), top row the ground truth, bottom
  row M's sample, drawn by :class:`violin_lightning.render.FrameRenderer` from ``camera`` with one
  shared view (pelvis-anchored world, :func:`violin_lightning.geometry.anchor_to_world`).
* ``val/pianoroll``: the ground-truth MIDI rolls above ``A(x̂0)``, A's reading of the sample
  (:func:`violin_lightning.models.audio_generator.pianoroll_image`); only when M has A loaded.
* ``val/audio_replay``: what the sampled motion plays, one clip of the window: the notes of ``A(x̂0)`` (read with
  A's thresholds, :func:`violin_lightning.metrics.notes.rolls_to_notes`) rendered by the replay writer
  (:func:`violin_lightning.export.replay_audio`, the sound of ``violin-generate``'s ``replay.wav``) at
  ``audio_sample_rate`` (default A's ``media_sample_rate``); only when M has A loaded and ``audio`` is on.
  A window in which A reads no note gives a near-silent clip (the synthesiser's noise floor).

**Hook.** If the module sets ``pl_module.media_sample = {"motion", "pred", "midi", "midi_pred"}``
(tensors ``[B,F,77,3]`` / ``[B,F,3,P]``, item 0 used; ``midi_pred`` optional) during the first
validation batch, that is used. Otherwise the callback samples the window itself, at the end of
validation batch 0 (when EMA weights, if any, are in place), with ``pl_module.sample`` (DDIM,
``steps`` or the module's ``val_sampler_steps``, a generator seeded with ``seed``), and reads A
from ``pl_module.audio_generator``. Cost: one window sampled, ``2 · n_frames`` frames drawn and one
window's audio rendered.
"""

from __future__ import annotations

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from violin_lightning import skeleton as sk

SKELETON_TAG = "val/skeleton"
PIANOROLL_TAG = "val/pianoroll"
AUDIO_TAG = "val/audio_replay"
#: The audio rate when neither the callback nor A names one (A's default ``media_sample_rate``).
DEFAULT_AUDIO_SAMPLE_RATE = 16000


def _tensorboard(trainer):
    from lightning.pytorch.loggers import TensorBoardLogger

    for lg in trainer.loggers:
        if isinstance(lg, TensorBoardLogger):
            return lg.experiment
    return None


def skeleton_grid(
    rows: list[np.ndarray], frame_indices: list[int], camera: str = "side", size: tuple[int, int] = (256, 256)
) -> np.ndarray:
    """``uint8 [len(rows)·H, n·W, 3]``: the chosen frames of each motion ``x [F, 77, 3]`` (violin-local,
    one motion per row), pelvis-anchored, drawn from ``camera`` with one fixed view for all panels."""
    from violin_lightning import geometry, render

    worlds = [geometry.anchor_to_world(np.asarray(x, dtype=np.float64)) for x in rows]
    pts = np.concatenate([render.scene_points(j[i], b[i], v[i]) for j, b, v in worlds for i in frame_indices])
    lim = render.view_limits(render.project(pts, camera, 0.0)[0])
    rend = render.FrameRenderer(camera, size, heading=0.0, limits=lim)
    try:
        img_rows = [np.concatenate([rend(j[i], b[i], v[i]) for i in frame_indices], axis=1) for j, b, v in worlds]
    finally:
        rend.close()
    for r in img_rows[1:]:
        r[:2] = 128  # a thin separator line between the rows
    return np.concatenate(img_rows, axis=0)


class MotionMediaCallback(Callback):
    """See the module docstring. ``every_n_val``: log every n-th validation run. ``n_frames``: frames
    per row. ``camera``: a :data:`violin_lightning.render.CAMERAS` name. ``steps``: DDIM steps when the
    callback samples (default the module's ``val_sampler_steps``). ``size``: ``(W, H)`` of one panel
    in pixels. ``requires_audio_generator``: ask M to load A at fit start (for the piano roll) even when
    M itself does not need it. ``audio``: log the replay audio of A's reading. ``audio_sample_rate``: its
    rate in Hz (None: A's ``media_sample_rate``)."""

    def __init__(
        self,
        every_n_val: int = 1,
        n_frames: int = 4,
        camera: str = "side",
        steps: int | None = None,
        size: tuple[int, int] = (256, 256),
        seed: int = 0,
        requires_audio_generator: bool = False,
        audio: bool = True,
        audio_sample_rate: int | None = None,
    ) -> None:
        if every_n_val < 1 or n_frames < 1:
            raise ValueError(f"every_n_val ({every_n_val}) and n_frames ({n_frames}) must be >= 1")
        if audio_sample_rate is not None and int(audio_sample_rate) < 1:
            raise ValueError(f"audio_sample_rate ({audio_sample_rate}) must be >= 1 or None")
        self.every_n_val = int(every_n_val)
        self.n_frames = int(n_frames)
        self.camera = camera
        self.steps = steps
        self.size = (int(size[0]), int(size[1]))
        self.seed = int(seed)
        self.requires_audio_generator = bool(requires_audio_generator)
        self.audio = bool(audio)
        self.audio_sample_rate = None if audio_sample_rate is None else int(audio_sample_rate)
        self._n_val = 0
        self._pending: dict | None = None

    def _due(self, trainer) -> bool:
        return (
            not trainer.sanity_checking
            and trainer.is_global_zero
            and self._n_val % self.every_n_val == 0
            and _tensorboard(trainer) is not None
        )

    def on_validation_epoch_start(self, trainer, pl_module) -> None:
        self._pending = None
        if hasattr(pl_module, "media_sample"):
            pl_module.media_sample = None

    @torch.no_grad()
    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if batch_idx != 0 or dataloader_idx != 0 or not self._due(trainer):
            return
        stash = getattr(pl_module, "media_sample", None)
        one = {k: v[:1] for k, v in batch.items() if torch.is_tensor(v)}
        mask = one.get("mask")
        if isinstance(stash, dict) and stash.get("pred") is not None:
            motion, pred = stash.get("motion", one["motion"])[:1], stash["pred"][:1]
            midi = stash.get("midi", one.get("midi"))
            midi_pred = stash.get("midi_pred")
            midi = None if midi is None else midi[:1]
            midi_pred = None if midi_pred is None else midi_pred[:1]
        else:
            steps = self.steps or int(getattr(pl_module.hparams, "val_sampler_steps", 20))
            pred = pl_module.sample(
                one["mel"], one["performer"], one.get("prev"), one.get("prev_mask"), steps=steps, sampler="ddim",
                eta=0.0, generator=torch.Generator().manual_seed(self.seed), mask=mask,
            )  # fmt: skip
            motion, midi = one["motion"], one.get("midi")
            a = getattr(pl_module, "audio_generator", None)
            wanted = midi is not None or self.audio
            midi_pred = None if a is None or not wanted else a.midi_from_motion(pred, mask=mask)
        keep = None if mask is None else mask[0].bool().cpu().numpy()

        def cpu(t):
            return None if t is None else t[0].detach().float().cpu().numpy()

        self._pending = {
            "motion": cpu(motion), "pred": cpu(pred), "midi": cpu(midi), "midi_pred": cpu(midi_pred), "keep": keep,
        }  # fmt: skip

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking:
            return
        pending, self._pending = self._pending, None
        self._n_val += 1
        tb = _tensorboard(trainer)
        if pending is None or tb is None:
            return
        keep = pending["keep"]
        motion, pred = pending["motion"], pending["pred"]
        if keep is not None:
            motion, pred = motion[keep], pred[keep]
        if len(motion) == 0 or motion.shape[1:] != (sk.N_ROWS, 3):
            return
        idx = sorted({int(i) for i in np.linspace(0, len(motion) - 1, self.n_frames).round()})
        step = trainer.global_step
        tb.add_image(SKELETON_TAG, skeleton_grid([motion, pred], idx, self.camera, self.size), step, dataformats="HWC")
        fps = float(getattr(pl_module, "fps", 60.0))
        pitch_min = int(getattr(pl_module, "pitch_min", 55))
        pr = pending["midi_pred"]
        if pr is not None and keep is not None:
            pr = pr[keep]
        if pending["midi"] is not None and pr is not None:
            from violin_lightning.models.audio_generator import pianoroll_image

            gt = pending["midi"] if keep is None else pending["midi"][keep]
            tb.add_image(PIANOROLL_TAG, pianoroll_image(gt, pr, fps, pitch_min), step, dataformats="HWC")
        if self.audio and pr is not None:
            sr, y = self.replay_clip(pr, fps, pitch_min, getattr(pl_module, "audio_generator", None))
            tb.add_audio(AUDIO_TAG, torch.from_numpy(y)[None], step, sample_rate=sr)

    def replay_clip(self, rolls: np.ndarray, fps: float, pitch_min: int, a=None) -> tuple[int, np.ndarray]:
        """``(sample rate, float32 mono audio)`` of the rolls ``[F, 3, P]`` (A's reading): their notes, with A's
        thresholds when ``a`` is given (else 0.5), rendered by :func:`violin_lightning.export.replay_audio` for
        ``F / fps`` seconds."""
        from violin_lightning.export import replay_audio
        from violin_lightning.metrics.notes import rolls_to_notes

        hp = getattr(a, "hparams", {}) or {}
        sr = self.audio_sample_rate or int(hp.get("media_sample_rate", DEFAULT_AUDIO_SAMPLE_RATE))
        notes = rolls_to_notes(rolls, fps, pitch_min, onset_threshold=float(hp.get("onset_threshold", 0.5)),
                               frame_threshold=float(hp.get("frame_threshold", 0.5)))  # fmt: skip
        return sr, replay_audio(notes, len(rolls) / fps, fps, sr, seed=self.seed)
