"""T, the transcriber: audio -> notes, the front end of guided generation. Two sources:

* :class:`TranscriberModule`, learned: a LightningModule on the same :class:`ViolinDataModule` as A
  and M, mapping the log-mel ``[B, F, n_mels]`` to frame MIDI rolls ``[B, F, 3, P]`` in A's layout
  (onset, frame, velocity), with A's head and losses (:mod:`.components.rolls`) and A's note measures
  (``val/note_f1``, ``test/note_f1``, ...). ``make train-t`` trains it and links ``runs/t/latest.ckpt``.
* :func:`track_notes`, training-free: librosa's pyin pitch track cut into notes at pitch changes and
  at onsets (librosa's onset detection), with onsets moved ``latency_s`` earlier (a pitch tracker
  hears a bowed note's pitch a little after it begins).

Either gives notes ``[N, 4]`` (onset_s, offset_s, pitch, velocity); :func:`violin_lightning.data.guide.guide_from_notes`
turns them into the guide M follows.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import numpy as np
import torch
from torch import Tensor, nn
from torchmetrics.classification import BinaryF1Score

from violin_lightning.checkpoint_io import T_CHECKPOINT_KEY
from violin_lightning.metrics.classes import TranscriptionMeasures
from violin_lightning.metrics.scorer import updated
from violin_lightning.models.components.ddp import ddp_counts, first_differences
from violin_lightning.models.components.dropout import make_dropout
from violin_lightning.models.components.normalizer import Normalizer
from violin_lightning.models.components.optim import adamw_with_warmup
from violin_lightning.models.components.rolls import roll_losses, roll_probabilities
from violin_lightning.models.components.skip_transformer import SkipTransformer

#: Key of T's self-description in its checkpoints.
CHECKPOINT_KEY = T_CHECKPOINT_KEY


class TranscriberModule(L.LightningModule):
    """T: log-mel -> MIDI rolls. The mel is normalised with the training split's statistics (stored in
    the checkpoint); with ``mel_deltas`` its frame-to-frame differences (onsets) are appended. An MLP
    input projection, the shared :class:`SkipTransformer` (``attn_window``: ±frames of local attention,
    computed as a band mask or over the band alone, ``attention``; ``dropout_kind``: torch's dropout or
    the cheaper byte masks of :mod:`.components.dropout`)
    and a linear roll head; ``thresholds`` read notes from the rolls."""

    def __init__(
        self, d_model: int = 256, n_heads: int = 4, d_ff: int = 512, n_enc: int = 4, n_dec: int = 3,
        dropout: float = 0.1, attn_window: int | None = 4, n_mels: int = 128, fps: float = 60.0,
        pitch_min: int = 55, pitch_max: int = 102, mel_deltas: bool = True, onset_pos_weight: float = 5.0,
        onset_threshold: float = 0.5, frame_threshold: float = 0.5, orphan_frames: int | None = 3, lr: float = 1e-3,
        weight_decay: float = 0.01, warmup_steps: int = 100, attention: str = "masked", dropout_kind: str = "torch",
    ) -> None:  # fmt: skip
        super().__init__()
        hp = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        self.save_hyperparameters(hp)
        self.fps, self.pitch_min, self.pitch_max = float(fps), int(pitch_min), int(pitch_max)
        self.n_pitches = self.pitch_max - self.pitch_min + 1
        self.mel_normalizer = Normalizer(int(n_mels))
        d_in = int(n_mels) * (2 if mel_deltas else 1)
        self.input_proj = nn.Sequential(nn.Linear(d_in, d_model), nn.GELU(), make_dropout(dropout, dropout_kind),
                                        nn.Linear(d_model, d_model))  # fmt: skip
        self.transformer = SkipTransformer(d_model, n_heads, d_ff, n_enc=n_enc, n_dec=n_dec, dropout=dropout,
                                           attn_window=attn_window, attention=attention,
                                           dropout_kind=dropout_kind)  # fmt: skip
        self.head = nn.Linear(d_model, 3 * self.n_pitches)
        with torch.no_grad():  # start at the priors: onsets and active notes are rare per pitch
            b = self.head.bias.view(3, self.n_pitches)
            b[0].fill_(-4.0)
            b[1].fill_(-3.0)
            b[2].zero_()
        kw = dict(fps=self.fps, pitch_min=self.pitch_min, onset_threshold=onset_threshold,
                  frame_threshold=frame_threshold)
        self.val_notes, self.test_notes = TranscriptionMeasures(**kw), TranscriptionMeasures(**kw)
        self.val_frame_f1, self.test_frame_f1 = BinaryF1Score(frame_threshold), BinaryF1Score(frame_threshold)

    # --------------------------------------------------------------------------- network
    def forward(self, mel: Tensor, mask: Tensor | None = None) -> Tensor:
        """Logits ``[B, F, 3, P]`` from the log-mel ``mel [B, F, n_mels]`` (not normalised)."""
        x = self.mel_normalizer.normalize(mel)
        feats = [x, first_differences(x, mask)] if self.hparams.mel_deltas else [x]
        h = self.transformer(self.input_proj(torch.cat(feats, -1)),
                             key_padding_mask=None if mask is None else ~mask.bool())
        return self.head(h).view(*mel.shape[:2], 3, self.n_pitches)

    @torch.no_grad()
    def transcribe(self, mel: Tensor, mask: Tensor | None = None) -> Tensor:
        """The MIDI vector ``[B, F, 3, P]`` (onset and frame probabilities, velocity) of ``mel [B, F, n_mels]``."""
        self.mel_normalizer.require_initialized("TranscriberModule mel normaliser")
        return roll_probabilities(self(mel.to(self.head.weight), mask))

    def read_notes(self, rolls: np.ndarray, sustained_start: bool = False) -> np.ndarray:
        """Notes ``[N, 4]`` from T's rolls ``[F, 3, P]``: :func:`~violin_lightning.metrics.notes.rolls_to_notes`
        with T's thresholds, and a run of ``orphan_frames`` active frames whose attack T missed still
        starts a note (a missed note would leave the guide's bow off the string)."""
        from violin_lightning.metrics.notes import rolls_to_notes

        hp = self.hparams
        return rolls_to_notes(rolls, self.fps, self.pitch_min, hp.onset_threshold, hp.frame_threshold,
                              sustained_start=sustained_start, orphan_frames=hp.get("orphan_frames", 3))  # fmt: skip

    def notes(self, mel: Tensor, mask: Tensor | None = None, sustained_start: bool = True) -> list[np.ndarray]:
        """Notes ``[N, 4]`` of each window of ``mel [B, F, n_mels]`` (its valid frames), read by
        :meth:`read_notes`; ``sustained_start``: a note sounding at a window's first frame starts there."""
        probs = self.transcribe(mel, mask).float().cpu().numpy()
        keep = np.ones(probs.shape[:2], bool) if mask is None else mask.cpu().numpy().astype(bool)
        return [self.read_notes(probs[b][keep[b]], sustained_start) for b in range(len(probs))]

    # --------------------------------------------------------------------------- training
    def setup(self, stage: str) -> None:
        """At fit start: the mel statistics of the training split (``trainer.datamodule.stats``)."""
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if stage == "fit" and getattr(dm, "stats", None) is not None:
            self.mel_normalizer.set_stats(dm.stats["mel_mean"], dm.stats["mel_std"])

    def _losses(self, batch: dict, counts=None) -> tuple[Tensor, dict[str, Tensor]]:
        logits = self(batch["mel"], batch.get("mask"))
        return logits, roll_losses(logits, batch["midi"], batch.get("mask"), self.hparams.onset_pos_weight,
                                   counts=counts)

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        counts = ddp_counts(self)  # under DDP: global masked means, as in A
        _, losses = self._losses(batch, counts)
        bs = batch["mel"].shape[0]
        self.log("train/loss", losses["loss"], prog_bar=True, batch_size=bs, sync_dist=counts is not None)
        self.log_dict({f"train/{k}": v for k, v in losses.items() if k != "loss"}, batch_size=bs,
                      sync_dist=counts is not None)
        return losses["loss"]

    def _eval_step(self, batch: dict, stage: str) -> None:
        logits, losses = self._losses(batch)
        self.log_dict({f"{stage}/{k}": v for k, v in losses.items()}, batch_size=batch["mel"].shape[0], sync_dist=True)
        probs = roll_probabilities(logits)
        mask = batch.get("mask")
        mask = torch.ones(probs.shape[:2], dtype=torch.bool, device=probs.device) if mask is None else mask.bool()
        getattr(self, f"{stage}_notes").update(probs, batch["midi"], mask)
        getattr(self, f"{stage}_frame_f1").update(probs[:, :, 1][mask].reshape(-1),
                                                  (batch["midi"][:, :, 1][mask] > 0.5).long().reshape(-1))

    def _log_epoch(self, stage: str) -> None:
        notes, frame = getattr(self, f"{stage}_notes"), getattr(self, f"{stage}_frame_f1")
        if updated(notes):  # any rank's updates (DDP)
            for k, v in notes.compute().items():
                self.log(f"{stage}/{k}", v, prog_bar=k == "note_f1")
            self.log(f"{stage}/frame_f1", frame.compute())
        notes.reset()
        frame.reset()

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._eval_step(batch, "val")

    def on_validation_epoch_end(self) -> None:
        self._log_epoch("val")

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._eval_step(batch, "test")

    def on_test_epoch_end(self) -> None:
        self._log_epoch("test")

    def configure_optimizers(self):
        hp = self.hparams
        return adamw_with_warmup(self.parameters(), hp.lr, hp.weight_decay, hp.warmup_steps)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[CHECKPOINT_KEY] = {"fps": self.fps, "pitch_min": self.pitch_min, "pitch_max": self.pitch_max,
                                      "n_mels": int(self.hparams.n_mels)}  # fmt: skip


# ------------------------------------------------------------------------------- training-free


def track_notes(audio: np.ndarray, sr: int, fps: float, latency_s: float = 0.03, min_frames: int = 2,
                fmin_midi: int = 54, fmax_midi: int = 103) -> np.ndarray:  # fmt: skip
    """Notes ``[N, 4]`` of mono ``audio`` at ``sr`` Hz with no learning: pyin's pitch per frame (hop
    ``sr / fps``), rounded to semitones and median-filtered over 3 frames; a note is a run of one pitch
    of at least ``min_frames`` frames, split where librosa's onset detection finds an onset inside it;
    onsets and offsets are moved ``latency_s`` earlier; velocity from the run's RMS level."""
    import librosa
    from scipy.ndimage import median_filter

    y = np.asarray(audio, np.float32)
    y = y.mean(axis=1) if y.ndim == 2 else y
    hop = int(round(sr / fps))
    f0, voiced, _ = librosa.pyin(y, fmin=librosa.midi_to_hz(fmin_midi), fmax=librosa.midi_to_hz(fmax_midi), sr=sr,
                                 frame_length=2048, hop_length=hop)  # fmt: skip
    n = len(f0)
    pitch = np.where(voiced, np.round(librosa.hz_to_midi(np.where(voiced, f0, 440.0))), -1).astype(int)
    pitch = median_filter(pitch, size=3, mode="nearest")
    env = librosa.onset.onset_strength(y=y, sr=sr, hop_length=hop)
    onsets = np.zeros(n, bool)
    found = librosa.onset.onset_detect(onset_envelope=env, sr=sr, hop_length=hop, units="frames")
    onsets[found[found < n]] = True
    rms = librosa.feature.rms(y=y, frame_length=2048, hop_length=hop)[0][:n]
    shift = latency_s * fps
    notes, i = [], 0
    while i < n:
        if pitch[i] < 0:
            i += 1
            continue
        j = i + 1
        while j < n and pitch[j] == pitch[i] and not (onsets[j] and j - i >= min_frames):
            j += 1
        if j - i >= min_frames:
            level = float(np.clip((librosa.amplitude_to_db(np.array([rms[i:j].mean() + 1e-9]))[0] + 40.0) / 40.0, 0, 1))
            notes.append((max(i - shift, 0.0) / fps, max(j - shift, 1.0) / fps, float(pitch[i]), 40.0 + 70.0 * level))
        i = j
    return np.asarray(notes, np.float64).reshape(-1, 4)
