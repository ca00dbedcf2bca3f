"""A, the audio generator: motion (hands, arms, bow) -> frame-level MIDI rolls.

A maps the hands, the arm joints and the bow pose, in the violin-local frame, to the MIDI vector of
``docs/paper.md``: per frame and pitch an onset probability, a frame (note active) probability and a
velocity in [0, 1]. It is trained first, then frozen: M backpropagates through
:meth:`AudioGeneratorModule.midi_from_motion` (L_ARD) and the ARD metric scores motion with it.

Public API (stable)::

    AudioGeneratorModule(d_model=512, n_heads=8, d_ff=1024, n_enc=5, n_dec=4, dropout=0.1, ...)
        .forward(x_norm [B,F,R,3], mask [B,F] bool | None) -> logits [B,F,3,P]
        .normalize_input(x [B,F,77,3]) -> x_norm [B,F,R,3]
        .midi_from_motion(x [B,F,77,3] violin-local metres, mask=None) -> [B,F,3,P] in [0,1]
        .pitch_min, .pitch_max, .n_pitches, .fps, .input_rows
        .layout() -> dict            skeleton.layout() + pitch range + fps (+ A's own input rows)
        .check_compatible(layout)    raises LayoutMismatchError naming the checkpoint file
    data_layout(fps, pitch_min, pitch_max) -> dict   the layout to check A against
        AudioGeneratorModule.load_frozen(path, map_location="cpu") -> module (eval, no grad; safe load)

Input features: the rows ``input_rows`` (default :data:`skeleton.A_INPUT_ROWS`, 58 rows x 3) are
normalised per row and coordinate with A's own :class:`Normalizer` (statistics of the training
split, ``datamodule.stats``). With ``use_velocity_features`` the first differences along time of the
normalised rows (frame-to-frame velocity, 0 at the first frame and next to masked frames) are
appended, scaled by their own per-channel RMS estimated on training batches at fit start (stored
in the ``velocity_normalizer`` buffers). Onsets are bow reversals and finger changes, which are
clearer in velocities than in positions. With ``string_features`` the fingertip-to-string
coordinates of :class:`~violin_lightning.models.components.string_features.StringCoordinates`
(each left fingertip's position along every string in semitones and its distance to it) are
appended too, standardised with their own statistics estimated at fit start
(``string_normalizer``). Pitch is set by where a finger stops a string; in raw coordinates that is
a centimetre-scale nonlinear function A must learn first, and A's pitch errors without these
features are mostly ±1 semitone. With ``pitch_candidates`` the onset and frame logits also get
per-frame gated kernels at the candidate pitches of
:class:`~violin_lightning.models.components.string_features.PitchCandidates` (each fingertip's
stop on each string, and the open strings): the network then decides which fingertip on which
string sounds, and the pitch follows from the geometry instead of being learned bin by bin.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader
from torchmetrics import MeanMetric
from torchmetrics.classification import BinaryF1Score

from violin_lightning import skeleton
from violin_lightning.checkpoint_io import (
    A_CHECKPOINT_KEY,
    checkpoint_kind,
    read_checkpoint,
    refuse_kind,
    upgrade_hparams,
)
from violin_lightning.errors import LayoutMismatchError
from violin_lightning.metrics.classes import TranscriptionMeasures
from violin_lightning.metrics.scorer import updated
from violin_lightning.models.components.compute import compile_trunk
from violin_lightning.models.components.ddp import ddp_counts, first_differences
from violin_lightning.models.components.dropout import make_dropout
from violin_lightning.models.components.hparams import data_mismatches, optional, plain_hparams
from violin_lightning.models.components.normalizer import Normalizer
from violin_lightning.models.components.optim import adamw_with_warmup
from violin_lightning.models.components.rolls import roll_losses, roll_probabilities
from violin_lightning.models.components.skip_transformer import SkipTransformer
from violin_lightning.models.components.string_features import (
    N_CANDIDATES,
    N_STRING_FEATURES,
    PitchCandidates,
    StringCoordinates,
)

#: Key of A's self-description in its checkpoints.
CHECKPOINT_KEY = A_CHECKPOINT_KEY
#: Layout keys that must agree between A and the motion it is asked to read.
LAYOUT_KEYS = ("joints", "n_rows", "pitch_min", "pitch_max", "fps")
#: Lower bound of the velocity-feature RMS (normalised units per frame).
VELOCITY_STD_FLOOR = 1e-3


#: The type of each of A's hyperparameters (:func:`plain_hparams`), in the order of its arguments.
_HPARAM_KINDS = dict(
    d_model=int, n_heads=int, d_ff=int, n_enc=int, n_dec=int, dropout=float, norm_first=bool, positions=str,
    max_len=int, attn_window=optional(int), attention=str, dropout_kind=str, pitch_min=int, pitch_max=int, fps=float,
    input_rows=list,
    use_velocity_features=bool, string_features=bool, pitch_candidates=bool, candidate_sigma=float,
    gate_velocity=bool, onset_weight=float, frame_weight=float, midi_velocity_weight=float,
    onset_pos_weight=float, onset_threshold=float, frame_threshold=float, lr=float, weight_decay=float,
    warmup_steps=int, feature_stats_batches=int, log_media=bool, media_sample_rate=int, compile=bool,
)  # fmt: skip


def data_layout(fps: float, pitch_min: int, pitch_max: int) -> dict:
    """The layout of data (or of a model reading it) for :meth:`AudioGeneratorModule.check_compatible`:
    ``skeleton.layout()`` plus the pitch range and the fps (frames/s)."""
    lay = skeleton.layout()
    lay.update(pitch_min=int(pitch_min), pitch_max=int(pitch_max), fps=float(fps))
    return lay


def _plain_rows(rows: Iterable[int]) -> list[int]:
    out = [int(r) for r in rows]
    bad = [r for r in out if not 0 <= r < skeleton.N_ROWS]
    if bad:
        raise ValueError(f"AudioGeneratorModule: input_rows {bad} outside 0..{skeleton.N_ROWS - 1}")
    if len(set(out)) != len(out):
        raise ValueError("AudioGeneratorModule: input_rows has duplicates")
    return out


def _in_process(loader: Iterable) -> Iterable:
    """The same batches as ``loader`` without worker processes (a few batches for statistics)."""
    if not isinstance(loader, DataLoader) or loader.num_workers == 0:
        return loader
    if loader.batch_size is None:
        return DataLoader(loader.dataset, batch_sampler=loader.batch_sampler, collate_fn=loader.collate_fn)
    return DataLoader(
        loader.dataset, batch_size=loader.batch_size, sampler=loader.sampler, drop_last=loader.drop_last,
        collate_fn=loader.collate_fn,
    )  # fmt: skip


class AudioGeneratorModule(L.LightningModule):
    """Motion-to-MIDI transformer encoder-decoder with long skips (A).

    Args:
        d_model, n_heads, d_ff, n_enc, n_dec, dropout, norm_first, positions, max_len: the
            :class:`SkipTransformer` (no conditioning). ``positions`` is "sinusoidal", "learned" or
            "none"; ``max_len`` bounds the window length in frames for learned positions.
        attn_window: local attention, each frame attends to the frames within this many frames of
            it (None: the whole window); see :class:`SkipTransformer`.
        attention, dropout_kind: how the local attention is computed (``masked`` or ``banded``) and
            how dropout masks are drawn (``torch`` or ``bytes``); see :class:`SkipTransformer`.
        pitch_min, pitch_max: MIDI pitch range of the rolls, inclusive (P = pitch_max - pitch_min + 1).
        fps: motion frame rate (frames/s) the rolls are rasterised at.
        input_rows: rows of the 77-row model tensor A reads (default :data:`skeleton.A_INPUT_ROWS`).
        use_velocity_features: append the normalised first differences of the input rows.
        string_features: append the standardised fingertip-to-string coordinates (the left
            fingertips must be among ``input_rows``).
        pitch_candidates: add to the onset and frame logits the per-frame candidate pitches of
            :class:`PitchCandidates` (each fingertip's stop on each string, and the open strings),
            weighted by gates the network predicts per frame and candidate (zero at
            initialisation); the left fingertips must be among ``input_rows``.
        candidate_sigma: width of the candidate kernels in semitones.
        gate_velocity: output velocity ``sigmoid(v) * p_frame`` (see :meth:`probabilities`).
        onset_weight, frame_weight, midi_velocity_weight: weights of the three loss terms (onsets, active
            notes, MIDI velocity: how loud a note is played).
        onset_pos_weight: ``pos_weight`` of the onset BCE (onsets are sparse).
        onset_threshold, frame_threshold: probability thresholds for decoding notes and frame F1.
        lr, weight_decay, warmup_steps: AdamW; linear warm-up over ``warmup_steps`` optimizer steps,
            constant after.
        feature_stats_batches: training batches used to estimate the velocity-feature RMS and the
            string-feature statistics.
        log_media: log a piano-roll image and sonified MIDI of a fixed validation window to
            TensorBoard (only with a TensorBoardLogger).
        media_sample_rate: sample rate (Hz) of the sonified audio.
    """

    def __init__(
        self,
        d_model: int = 512,
        n_heads: int = 8,
        d_ff: int = 1024,
        n_enc: int = 5,
        n_dec: int = 4,
        dropout: float = 0.1,
        norm_first: bool = True,
        positions: str = "sinusoidal",
        max_len: int = 2048,
        attn_window: int | None = None,
        attention: str = "masked",
        dropout_kind: str = "torch",
        pitch_min: int = 55,
        pitch_max: int = 102,
        fps: float = 60.0,
        input_rows: Sequence[int] | None = None,
        use_velocity_features: bool = True,
        string_features: bool = False,
        pitch_candidates: bool = False,
        candidate_sigma: float = 0.35,
        gate_velocity: bool = True,
        onset_weight: float = 1.0,
        frame_weight: float = 1.0,
        midi_velocity_weight: float = 1.0,
        onset_pos_weight: float = 5.0,
        onset_threshold: float = 0.5,
        frame_threshold: float = 0.5,
        lr: float = 1e-4,
        weight_decay: float = 0.01,
        warmup_steps: int = 1000,
        feature_stats_batches: int = 16,
        log_media: bool = True,
        media_sample_rate: int = 16000,
        compile: bool = False,
    ) -> None:
        super().__init__()
        args = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        rows = _plain_rows(skeleton.A_INPUT_ROWS if input_rows is None else input_rows)
        if int(pitch_max) < int(pitch_min):
            raise ValueError(f"AudioGeneratorModule: pitch_max {pitch_max} < pitch_min {pitch_min}")
        # Plain python types only, so that checkpoints load with torch.load(weights_only=True).
        hp = plain_hparams(args | {"input_rows": rows}, _HPARAM_KINDS)
        self.save_hyperparameters(hp)

        self.pitch_min = hp["pitch_min"]
        self.pitch_max = hp["pitch_max"]
        self.n_pitches = self.pitch_max - self.pitch_min + 1
        self.fps = hp["fps"]
        self.input_rows = tuple(rows)
        self.register_buffer("row_index", torch.tensor(rows, dtype=torch.long), persistent=False)
        #: Where this module was loaded from (set by :meth:`load_frozen`), for error messages.
        self.checkpoint_path: str | None = None

        d_in = self._build_input_features(hp, rows)
        self._build_network(hp, d_in)
        self._build_metrics(hp)

    def _build_input_features(self, hp: dict, rows: list[int]) -> int:
        """The normalisers of the input rows and of the derived features (velocities, fingertip-to-string
        coordinates); returns the width of the input features."""
        n_rows = len(rows)
        self.normalizer = Normalizer((n_rows, 3))
        self.velocity_normalizer = Normalizer((n_rows, 3))
        d_in = n_rows * 3 * (2 if hp["use_velocity_features"] else 1)
        if hp["string_features"] or hp["pitch_candidates"]:
            missing = [skeleton.JOINTS[r] for r in skeleton.FINGERTIPS_LEFT if r not in rows]
            if missing:
                which = "string_features" if hp["string_features"] else "pitch_candidates"
                raise ValueError(f"AudioGeneratorModule: {which} needs the left fingertips in "
                                 f"input_rows; missing {missing}")
            tips = [rows.index(r) for r in skeleton.FINGERTIPS_LEFT]
            self.register_buffer("tip_index", torch.tensor(tips, dtype=torch.long), persistent=False)
            self.string_coords = StringCoordinates()
        if hp["string_features"]:
            shape = (len(tips), 4, N_STRING_FEATURES)
            self.string_normalizer = Normalizer(shape)
            d_in += int(np.prod(shape))
        return d_in

    def _build_network(self, hp: dict, d_in: int) -> None:
        """The input projection (Linear -> GELU -> Linear), the trunk, the roll head (at the priors) and the candidate
        gates (in this
        order: seeded initialisation and the ``state_dict`` keys depend on it)."""
        d = hp["d_model"]
        drop = make_dropout(hp["dropout"], hp["dropout_kind"])
        self.input_proj = nn.Sequential(nn.Linear(d_in, d), nn.GELU(), drop, nn.Linear(d, d))
        self.transformer = SkipTransformer(
            d, hp["n_heads"], hp["d_ff"], n_enc=hp["n_enc"], n_dec=hp["n_dec"], dropout=hp["dropout"],
            norm_first=hp["norm_first"], positions=hp["positions"], max_len=hp["max_len"], cond_dim=None,
            attn_window=hp["attn_window"], attention=hp["attention"],
            dropout_kind=hp["dropout_kind"],
        )  # fmt: skip
        self.head = nn.Linear(d, 3 * self.n_pitches)
        with torch.no_grad():
            # Start at the priors: onsets and active notes are rare per pitch.
            b = self.head.bias.view(3, self.n_pitches)
            b[0].fill_(-4.0)
            b[1].fill_(-3.0)
            b[2].zero_()
        if hp["pitch_candidates"]:
            self.candidates = PitchCandidates(self.pitch_min, self.pitch_max, hp["candidate_sigma"])
            # Gates for the onset and the frame logits; zero at first, so A starts as without them.
            self.candidate_gate = nn.Linear(d, 2 * N_CANDIDATES)
            nn.init.zeros_(self.candidate_gate.weight)
            nn.init.zeros_(self.candidate_gate.bias)

    def _build_metrics(self, hp: dict) -> None:
        """Frame F1, the note measures and A's ARD on ground-truth motion, one of each per stage."""
        self.val_frame_f1 = BinaryF1Score(threshold=hp["frame_threshold"])
        self.test_frame_f1 = BinaryF1Score(threshold=hp["frame_threshold"])
        notes_kw = dict(fps=self.fps, pitch_min=self.pitch_min, onset_threshold=hp["onset_threshold"],
                        frame_threshold=hp["frame_threshold"])  # fmt: skip
        self.val_notes, self.test_notes = TranscriptionMeasures(**notes_kw), TranscriptionMeasures(**notes_kw)
        self.val_ard_gt, self.test_ard_gt = MeanMetric(), MeanMetric()

    # ------------------------------------------------------------------ layout and compatibility
    def layout(self) -> dict:
        """``skeleton.layout()`` plus ``pitch_min``, ``pitch_max``, ``fps``; ``a_input_rows`` is A's own."""
        lay = skeleton.layout()
        lay.update(
            a_input_rows=list(self.input_rows),
            pitch_min=self.pitch_min,
            pitch_max=self.pitch_max,
            fps=self.fps,
        )
        return lay

    def _where(self) -> str:
        return (
            f"A checkpoint {self.checkpoint_path}" if self.checkpoint_path else "A (not loaded from a file)"
        )

    def check_compatible(self, layout: dict, what: str = "the data") -> None:
        """Raise :class:`LayoutMismatchError` unless ``layout`` agrees with :meth:`layout` on the joint
        names, the row count, the pitch range and the fps. The message names A's checkpoint file and
        every mismatch. (A's own input rows may differ from ``layout["a_input_rows"]``: A selects them
        from the full model tensor itself.)"""
        mine = self.layout()
        problems = []
        missing = [k for k in LAYOUT_KEYS if k not in layout]
        if missing:
            problems.append(f"{what} gives no {', '.join(missing)}")
        for k in LAYOUT_KEYS:
            if k not in layout:
                continue
            a, b = mine[k], layout[k]
            if k == "fps":
                same = abs(float(a) - float(b)) < 1e-6
            elif k == "joints":
                same = list(a) == list(b)
            else:
                same = int(a) == int(b)
            if not same:
                if k == "joints":
                    diff = [i for i, (p, q) in enumerate(zip(a, b)) if p != q]
                    detail = f"{len(a)} joints vs {len(b)}" + (
                        f", first difference at row {diff[0]}: {a[diff[0]]!r} vs {b[diff[0]]!r}"
                        if diff
                        else ""
                    )
                    problems.append(f"joint set differs ({detail})")
                else:
                    problems.append(f"{k} is {a} in A but {b} in {what}")
        if problems:
            raise LayoutMismatchError(f"{self._where()} is incompatible with {what}: " + "; ".join(problems))

    # ------------------------------------------------------------------ statistics
    def set_input_stats(self, motion_mean: np.ndarray | Tensor, motion_std: np.ndarray | Tensor) -> None:
        """Set A's normaliser from full-tensor statistics ``[77, 3]`` (the input rows are taken)."""
        m = torch.as_tensor(np.asarray(motion_mean) if not isinstance(motion_mean, Tensor) else motion_mean)
        s = torch.as_tensor(np.asarray(motion_std) if not isinstance(motion_std, Tensor) else motion_std)
        if tuple(m.shape) != (skeleton.N_ROWS, 3) or tuple(s.shape) != (skeleton.N_ROWS, 3):
            raise ValueError(
                f"AudioGeneratorModule.set_input_stats: expected [{skeleton.N_ROWS}, 3] statistics, "
                f"got mean {tuple(m.shape)} and std {tuple(s.shape)}"
            )
        idx = torch.tensor(self.input_rows, dtype=torch.long)
        self.normalizer.set_stats(m[idx].float(), s[idx].float())

    def string_coordinates(self, x_norm: Tensor) -> Tensor:
        """Raw fingertip-to-string coordinates ``[B, F, 4, 4, 4]`` from the normalised input rows
        ``x_norm [B, F, R, 3]`` (only with ``string_features`` or ``pitch_candidates``)."""
        tips = self.normalizer.denormalize(x_norm).index_select(2, self.tip_index.to(x_norm.device))
        return self.string_coords(tips)

    @torch.no_grad()
    def estimate_feature_stats(self, batches: Iterable[dict], max_batches: int | None = None) -> int:
        """Statistics of the derived input features over the valid frames of ``batches``:

        * velocity features: per-channel RMS of the first differences of the normalised input rows
          over the valid frame pairs (mean fixed at 0; RMS floored at :data:`VELOCITY_STD_FLOOR`);
        * string features: per-feature mean and standard deviation over the valid frames.

        Returns the number of frame pairs used (0 if only string features are used)."""
        self.normalizer.require_initialized("AudioGeneratorModule input normaliser")
        max_batches = self.hparams.feature_stats_batches if max_batches is None else max_batches
        n_rows = len(self.input_rows)
        ssq = torch.zeros(n_rows, 3, dtype=torch.float64)
        count = 0
        use_strings = bool(self.hparams.string_features)
        s_sum = s_ssq = None
        s_count = 0
        for i, batch in enumerate(batches):
            if i >= max_batches:
                break
            x = batch["motion"].to(self.normalizer.mean.device)
            mask = batch.get("mask")
            mask = (
                torch.ones(x.shape[:2], dtype=torch.bool, device=x.device)
                if mask is None
                else mask.to(x.device)
            )
            xn = self.normalize_input(x)
            d = first_differences(xn, mask)
            pair = mask.clone()
            pair[:, 0] = False
            pair[:, 1:] &= mask[:, :-1]
            ssq += (d.double() ** 2).sum(dim=(0, 1)).cpu()
            count += int(pair.sum())
            if use_strings:
                f = self.string_coordinates(xn)[mask].double().cpu()  # [N, 4, 4, 4]
                s_sum = f.sum(0) if s_sum is None else s_sum + f.sum(0)
                s_ssq = (f**2).sum(0) if s_ssq is None else s_ssq + (f**2).sum(0)
                s_count += len(f)
        if self.hparams.use_velocity_features:
            if count == 0:
                raise RuntimeError(
                    "AudioGeneratorModule.estimate_feature_stats: no valid frame pairs in the batches"
                )
            rms = (ssq / count).sqrt().float()
            self.velocity_normalizer.set_stats(torch.zeros_like(rms), rms, eps=VELOCITY_STD_FLOOR)
        if use_strings:
            if s_count < 2:
                raise RuntimeError("AudioGeneratorModule.estimate_feature_stats: no valid frames in the batches")
            mean = s_sum / s_count
            std = (s_ssq / s_count - mean**2).clamp_min(0).sqrt()
            self.string_normalizer.set_stats(mean.float(), std.float(), eps=1e-3)
        return count

    def apply_compile(self) -> bool:
        """``model.compile=true``: compile the transformer trunk in place (``state_dict`` keys unchanged);
        called at every stage's setup. Returns whether it is compiled."""
        return compile_trunk(self.transformer, bool(self.hparams.get("compile", False)))

    def setup(self, stage: str) -> None:
        """At fit start, copy the input-row statistics from ``trainer.datamodule.stats`` and estimate
        the velocity-feature scale on training batches. Every stage: ``model.compile``."""
        self.apply_compile()
        if stage != "fit":
            return
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        stats = getattr(dm, "stats", None)
        if stats is not None:
            self.set_input_stats(stats["motion_mean"], stats["motion_std"])
            keys = ("fps", "pitch_min", "pitch_max")
            problems = data_mismatches({k: getattr(self, k) for k in keys}, dm, keys)
            if problems:
                raise LayoutMismatchError(f"AudioGeneratorModule: {problems[0]}")
        elif not bool(self.normalizer.initialized):
            raise RuntimeError(
                "AudioGeneratorModule: no normalisation statistics; fit with a datamodule that has "
                "`.stats` (motion_mean, motion_std) or call set_input_stats() first"
            )
        derived = [n for n, on in (("velocity_normalizer", self.hparams.use_velocity_features),
                                   ("string_normalizer", self.hparams.string_features)) if on]
        if derived and (stats is not None or not all(bool(getattr(self, n).initialized) for n in derived)):
            if dm is None:
                raise RuntimeError(
                    "AudioGeneratorModule: velocity and string features need training batches to estimate "
                    "their scale; fit with a datamodule or call estimate_feature_stats() first"
                )
            # Whole global batches on every rank: each rank estimates what one process does.
            whole = getattr(dm, "whole_batch_dataloader", None)
            self.estimate_feature_stats(_in_process(whole() if whole is not None else dm.train_dataloader()))

    # ------------------------------------------------------------------ network
    def normalize_input(self, x: Tensor) -> Tensor:
        """``x [B, F, 77, 3]`` violin-local (metres) -> A's normalised input rows ``[B, F, R, 3]``."""
        if x.dim() != 4 or x.shape[-2:] != (skeleton.N_ROWS, 3):
            raise ValueError(
                f"AudioGeneratorModule: expected motion [B, F, {skeleton.N_ROWS}, 3], got {tuple(x.shape)}"
            )
        return self.normalizer.normalize(x.index_select(2, self.row_index.to(x.device)))

    def forward(self, x_norm: Tensor, mask: Tensor | None = None) -> Tensor:
        """Logits ``[B, F, 3, P]`` (onset logit, frame logit, velocity logit) from the normalised
        input rows ``x_norm [B, F, R, 3]``; ``mask [B, F]`` (True = valid) masks attention keys."""
        B, Fr = x_norm.shape[:2]
        feats = [x_norm.reshape(B, Fr, -1)]
        if self.hparams.use_velocity_features:
            d = self.velocity_normalizer.normalize(first_differences(x_norm, mask))
            feats.append(d.reshape(B, Fr, -1))
        coords = (
            self.string_coordinates(x_norm)
            if self.hparams.string_features or self.hparams.pitch_candidates
            else None
        )
        if self.hparams.string_features:
            feats.append(self.string_normalizer.normalize(coords).reshape(B, Fr, -1))
        h = self.input_proj(torch.cat(feats, dim=-1))
        kpm = None if mask is None else ~mask.bool()
        h = self.transformer(h, key_padding_mask=kpm)
        # The trunk ends in a LayerNorm (pre-norm) or in a post-norm block.
        out = self.head(h).view(B, Fr, 3, self.n_pitches)
        if self.hparams.pitch_candidates:
            kernels = self.candidates(coords[..., 0].to(h.dtype))  # [B, F, C, P]
            gates = self.candidate_gate(h).view(B, Fr, 2, N_CANDIDATES)
            extra = torch.einsum("bfgc,bfcp->bfgp", gates, kernels)  # onset and frame; not velocity
            out = torch.cat([out[:, :, :2] + extra, out[:, :, 2:]], dim=2)
        return out

    def probabilities(self, logits: Tensor) -> Tensor:
        """Logits ``[..., 3, P]`` -> the MIDI vector
        (:func:`~violin_lightning.models.components.rolls.roll_probabilities`,
        the velocity gated by the frame probability with ``gate_velocity``)."""
        return roll_probabilities(logits, self.hparams.gate_velocity)

    def midi_from_motion(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        """The MIDI vector ``[B, F, 3, P]`` (onset prob, frame prob, velocity in [0, 1]) of the
        denormalised violin-local motion ``x [B, F, 77, 3]`` (metres). Differentiable w.r.t. ``x``."""
        self.normalizer.require_initialized("AudioGeneratorModule input normaliser")
        return self.probabilities(self(self.normalize_input(x), mask))

    # ------------------------------------------------------------------ losses
    def compute_losses(self, logits: Tensor, midi: Tensor, mask: Tensor | None = None,
                       counts=None) -> dict[str, Tensor]:
        """Loss terms for ``logits [B,F,3,P]`` against the rolls ``midi [B,F,3,P]``
        (:func:`~violin_lightning.models.components.rolls.roll_losses` with A's weights; ``counts``
        as there)."""
        hp = self.hparams
        return roll_losses(logits, midi, mask, hp.onset_pos_weight, hp.onset_weight, hp.frame_weight,
                           hp.midi_velocity_weight,
                           counts=counts)  # fmt: skip

    def _step(self, batch: dict, counts=None) -> tuple[Tensor, dict[str, Tensor]]:
        mask = batch.get("mask")
        logits = self(self.normalize_input(batch["motion"]), mask)
        return logits, self.compute_losses(logits, batch["midi"], mask, counts)

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        # Under DDP the losses are global masked means (ddp_counts), the logged values their mean.
        counts = ddp_counts(self)
        _, losses = self._step(batch, counts)
        bs = batch["motion"].shape[0]
        self.log("train/loss", losses["loss"], prog_bar=True, batch_size=bs, sync_dist=counts is not None)
        self.log_dict({f"train/{k}": v for k, v in losses.items() if k != "loss"}, batch_size=bs,
                      sync_dist=counts is not None)
        return losses["loss"]

    # ------------------------------------------------------------------ evaluation
    def _eval_step(self, batch: dict, batch_idx: int, prefix: str) -> None:
        logits, losses = self._step(batch)
        bs = batch["motion"].shape[0]
        self.log_dict({f"{prefix}/{k}": v for k, v in losses.items()}, batch_size=bs, sync_dist=True)
        probs = self.probabilities(logits)
        midi = batch["midi"]
        mask = batch.get("mask")
        if mask is None:
            mask = torch.ones(midi.shape[:2], dtype=torch.bool, device=midi.device)
        from violin_lightning.metrics.functional import ard_from_rolls

        frame_f1 = self.val_frame_f1 if prefix == "val" else self.test_frame_f1
        frame_f1.update(probs[:, :, 1][mask].reshape(-1), (midi[:, :, 1][mask] > 0.5).reshape(-1).long())
        # A's ARD on ground-truth motion (the "GT ARD" floor), weighted by valid frames.
        ard = self.val_ard_gt if prefix == "val" else self.test_ard_gt
        n_valid = mask.sum()
        if n_valid > 0:
            ard.update(ard_from_rolls(midi, probs, mask), weight=n_valid.to(probs.dtype))
        (self.val_notes if prefix == "val" else self.test_notes).update(probs, midi, mask)
        if prefix == "val" and batch_idx == 0:
            self._log_media(probs[0], midi[0], mask[0])

    def _log_eval_epoch(self, prefix: str) -> None:
        frame_f1 = self.val_frame_f1 if prefix == "val" else self.test_frame_f1
        ard = self.val_ard_gt if prefix == "val" else self.test_ard_gt
        notes = self.val_notes if prefix == "val" else self.test_notes
        values = {"frame_f1": frame_f1, "ard_gt": ard}
        values = {k: m.compute() for k, m in values.items() if updated(m)}  # any rank's updates (DDP)
        if updated(notes):
            values.update(notes.compute())
        for name, v in values.items():
            self.log(f"{prefix}/{name}", v, prog_bar=name == "note_f1")
        for m in (frame_f1, ard, notes):
            m.reset()

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "val")

    def on_validation_epoch_end(self) -> None:
        self._log_eval_epoch("val")

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "test")

    def on_test_epoch_end(self) -> None:
        self._log_eval_epoch("test")

    # ------------------------------------------------------------------ media
    def _tensorboard(self):
        from lightning.pytorch.loggers import TensorBoardLogger

        if self._trainer is None:
            return None
        for lg in self.trainer.loggers:
            if isinstance(lg, TensorBoardLogger):
                return lg.experiment
        return None

    def _log_media(self, probs: Tensor, midi: Tensor, mask: Tensor) -> None:
        """Piano roll (truth above, prediction below) and sonified predicted MIDI of one window."""
        if not self.hparams.log_media or self.trainer.sanity_checking or not self.trainer.is_global_zero:
            return
        tb = self._tensorboard()
        if tb is None:
            return
        from violin_lightning.metrics.notes import rolls_to_notes

        keep = mask[:, None, None].to(probs.dtype)
        pr = (probs.detach() * keep).float().cpu().numpy()
        gt = (midi.detach() * keep).float().cpu().numpy()
        step = self.global_step
        tb.add_image(
            "val/pianoroll", pianoroll_image(gt, pr, self.fps, self.pitch_min), step, dataformats="HWC"
        )
        hp = self.hparams
        est = rolls_to_notes(pr, self.fps, self.pitch_min, onset_threshold=hp.onset_threshold,
                             frame_threshold=hp.frame_threshold)  # fmt: skip
        sr = hp.media_sample_rate
        audio = sonify_notes(est, sr, duration=gt.shape[0] / self.fps)
        tb.add_audio("val/audio_pred", torch.from_numpy(audio)[None], step, sample_rate=sr)
        ref = rolls_to_notes(gt, self.fps, self.pitch_min)
        tb.add_audio("val/audio_true", torch.from_numpy(sonify_notes(ref, sr, gt.shape[0] / self.fps))[None], step,
                     sample_rate=sr)  # fmt: skip

    # ------------------------------------------------------------------ optimisation
    def configure_optimizers(self):
        hp = self.hparams
        return adamw_with_warmup(self.parameters(), hp.lr, hp.weight_decay, hp.warmup_steps)

    # ------------------------------------------------------------------ checkpoints
    def describe(self) -> dict:
        """A's self-description stored in checkpoints (plain python types and tensors only)."""
        out = {
            "hparams": dict(self.hparams),
            "layout": self.layout(),
            "input_rows": list(self.input_rows),
            "pitch_min": self.pitch_min,
            "pitch_max": self.pitch_max,
            "fps": self.fps,
            "normalizer": {"mean": self.normalizer.mean.detach().cpu().clone(),
                           "std": self.normalizer.std.detach().cpu().clone()},
            "velocity_normalizer": {"mean": self.velocity_normalizer.mean.detach().cpu().clone(),
                                    "std": self.velocity_normalizer.std.detach().cpu().clone()},
        }  # fmt: skip
        if self.hparams.string_features:
            out["string_normalizer"] = {"mean": self.string_normalizer.mean.detach().cpu().clone(),
                                        "std": self.string_normalizer.std.detach().cpu().clone()}
        return out

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if not bool(self.normalizer.initialized):
            warnings.warn(
                "AudioGeneratorModule: saving a checkpoint without normalisation statistics", stacklevel=2
            )
        checkpoint[CHECKPOINT_KEY] = self.describe()

    @classmethod
    def load_frozen(
        cls, path: str | Path, map_location: str | torch.device = "cpu", layout: dict | None = None
    ) -> AudioGeneratorModule:
        """Load A from ``path`` in eval mode with ``requires_grad=False`` on every parameter, with the
        project's safe reader (:func:`violin_lightning.checkpoint_io.read_checkpoint`: ``torch.load`` with
        ``weights_only=True`` only, so loading never runs code from the file). The stored layout is
        checked against the current :mod:`skeleton`, and against ``layout`` if given; a mismatch raises
        :class:`LayoutMismatchError` naming the file. :func:`violin_lightning.checkpoints.load_a` is the same
        for the commands."""
        path = Path(path)
        ckpt = read_checkpoint(path, "A checkpoint")
        refuse_kind(path, checkpoint_kind(ckpt), "A")
        return cls.from_checkpoint(ckpt, path, layout=layout).to(map_location)

    @classmethod
    def from_checkpoint(cls, ckpt: dict, path: str | Path, layout: dict | None = None) -> AudioGeneratorModule:
        """A from an already loaded checkpoint ``ckpt`` (a dict with A's self-description, see
        :meth:`describe`), frozen; ``path`` names the file in errors."""
        desc = ckpt[CHECKPOINT_KEY]
        model = cls(**upgrade_hparams(desc["hparams"], "A", path))
        model.checkpoint_path = str(path)
        current = skeleton.layout()
        stored = desc["layout"]
        if list(stored["joints"]) != list(current["joints"]) or int(stored["n_rows"]) != int(current["n_rows"]):
            raise LayoutMismatchError(
                f"A checkpoint {path} was trained on another skeleton layout ({len(stored['joints'])} joints, "
                f"{stored['n_rows']} rows) than the current one ({len(current['joints'])} joints, "
                f"{current['n_rows']} rows)"
            )
        model.load_state_dict(ckpt["state_dict"], strict=True)
        if not bool(model.normalizer.initialized):
            raise ValueError(f"A checkpoint {path} holds no normalisation statistics")
        if layout is not None:
            model.check_compatible(layout)
        return model.freeze_()

    def freeze_(self) -> AudioGeneratorModule:
        """Eval mode and ``requires_grad=False`` on every parameter; returns ``self``."""
        self.eval()
        for p in self.parameters():
            p.requires_grad_(False)
        return self


# ---------------------------------------------------------------------- media helpers
def pianoroll_image(true_rolls: np.ndarray, pred_rolls: np.ndarray, fps: float, pitch_min: int) -> np.ndarray:
    """RGB ``uint8 [H, W, 3]`` image: the true frame roll (onsets marked) above the predicted frame
    probabilities (predicted onset probabilities overlaid); rolls ``[F, 3, P]``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n_frames, _, n_p = true_rolls.shape
    fig = Figure(figsize=(8, 4.5), dpi=80)
    axes = fig.subplots(2, 1, sharex=True)
    extent = (0, n_frames / fps, pitch_min - 0.5, pitch_min + n_p - 0.5)
    for ax, rolls, title in ((axes[0], true_rolls, "truth"), (axes[1], pred_rolls, "A")):
        ax.imshow(rolls[:, 1].T, origin="lower", aspect="auto", extent=extent, cmap="Greys", vmin=0, vmax=1)
        on = rolls[:, 0].T
        ax.imshow(np.ma.masked_less(on, 0.1), origin="lower", aspect="auto", extent=extent, cmap="autumn_r",
                  vmin=0, vmax=1, alpha=0.8)  # fmt: skip
        ax.set_ylabel(f"{title}: MIDI pitch")
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.ascontiguousarray(np.asarray(canvas.buffer_rgba())[..., :3])


def sonify_notes(notes: np.ndarray, sample_rate: int, duration: float) -> np.ndarray:
    """Sine-wave rendering (pretty_midi, no soundfont) of notes ``[N, 4]`` (onset_s, offset_s,
    pitch, velocity 1..127): float32 ``[round(duration * sample_rate)]`` with peak <= 0.9."""
    import pretty_midi

    n = int(round(duration * sample_rate))
    pm = pretty_midi.PrettyMIDI()
    inst = pretty_midi.Instrument(program=40)
    for on, off, pitch, vel in np.asarray(notes, dtype=np.float64).reshape(-1, 4):
        if off > on:
            inst.notes.append(
                pretty_midi.Note(int(np.clip(round(vel), 1, 127)), int(pitch), float(on), float(off))
            )
    pm.instruments.append(inst)
    audio = np.zeros(n, dtype=np.float32)
    if inst.notes:
        y = pm.synthesize(fs=sample_rate).astype(np.float32)[:n]
        audio[: len(y)] = y
        peak = float(np.abs(audio).max())
        if peak > 0 and math.isfinite(peak):
            audio *= 0.9 / peak
    return audio
