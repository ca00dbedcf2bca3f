"""M, the motion generator: an x0-predicting DDPM over violin-local motion, trained with the dual loss.

Public API (stable)::

    MotionDiffusionModule(
        d_model=512, n_heads=8, d_ff=1024, n_enc=5, n_dec=4, dropout=0.1, norm_first=True,
        positions="sinusoidal", max_len=2048,
        n_performers=6, n_prev=4, n_mels=128, fps=60.0, pitch_min=55, pitch_max=102,
        timesteps=1000, schedule="cosine", linear_start=1e-4, linear_end=2e-2,
        lambda_ard=0.0, ard_weighting="none", ard_gamma=1.0, motion_velocity_weight=0.0, acceleration_weight=0.0,
        a_checkpoint=None, a_sha256=None, compute_ard=True,
        lr=1e-4, weight_decay=0.01, warmup_steps=1000, adam_betas=(0.9, 0.999),
        val_sample_batches=1, val_sampler_steps=50, val_seed=0, oracle_measures=True,
    )
        .lambda_ard: float                      # plain attribute; TwoPhaseFineTuning sets it by global_step
        .phase -> int                           # 1 while lambda_ard == 0 (L_pose only), else 2 (L_dual)
        .audio_generator -> AudioGeneratorModule | None      # frozen A (loaded lazily, never a state)
        .load_audio_generator(path=None) -> AudioGeneratorModule   # checks layout and sha256
        .set_audio_generator(a) -> None         # borrow an A already in memory (frozen here)
        .set_stats(stats: dict) -> None         # motion_mean/std [77,3], mel_mean/std [n_mels]
        .forward(xt [B,F,77,3] normalised, t [B], mel [B,F,n_mels] normalised, performer [B] long,
                 prev [B,n_prev,77,3] normalised | None, prev_mask [B,n_prev] | None,
                 mask [B,F] | None) -> x0_hat [B,F,77,3] normalised
        .compute_losses(batch, t=None, noise=None, generator=None, lambda_ard=None, counts=None) -> dict of scalars
        .ard_loss(x0_hat [B,F,77,3] normalised, midi [B,F,3,P], mask [B,F], t [B], counts=None) -> scalar
        .step_draws(batch) -> GlobalBatchDraws | None   # the step's draws for the global batch, this batch's rows
        .loss_counts() -> counts | None         # under DDP: all-reduced count / world size
        .sample(mel [B,F,n_mels] log-mel, performer [B], prev=None [B,n_prev,77,3] metres,
                prev_mask=None, steps=50, sampler="ddim", eta=0.0, generator=None, constraint=None,
                mask=None, progress=False, *, chain=0, on_step=None, return_free=False)
                -> motion [B,F,77,3] denormalised (violin-local, metres)    # the one sampler
        .sampling_evaluations(sampler, steps) -> int
        .set_judge(a) -> None                   # borrow a judge A for ard_judge in val/test
        .test_sampling: dict                    # sampler, steps, eta, seed, skeleton, smooth of ``test``
        .guidance: Guidance | None              # how ``test`` follows a guide (models/guidance.py)
        .layout() -> dict                       # skeleton.layout() + pitch range + fps

**Network (paper's input projection).** Noisy motion ``[F, 77·3] -> d`` and mel ``[F, n_mels] -> d``
are two linear layers; the motion tokens (queries) attend to the mel tokens (keys/values) with one
multi-head attention (``n_heads`` heads), added to the motion tokens as a residual.
Both token streams carry the same sinusoidal frame positions inside that attention, so motion frame i
can find mel frame i. The previous ``n_prev`` frames enter as a clean prefix: their own linear
projection, prepended as tokens (absent ones, ``prev_mask`` False, are masked out of attention and
zeroed), and dropped from the output. The trunk is the shared :class:`SkipTransformer` conditioned on
``[timestep embedding (d), performer one-hot (n_performers)]`` by adaLN-Zero on every layer; a final
zero-initialised ``Linear(d -> 77·3)`` gives x0_hat (so x0_hat starts at the mean pose).

**Losses** (``compute_losses``; all masked by ``batch["mask"]``):

* ``loss_pose`` = mean over valid frames and the 231 coordinates of ``(x0_hat - x0)²`` in M's
  normalised space (the simplified ELBO, ``docs/paper.md``).
* ``loss_ard`` = mean over valid frames of ``w_t · ||MIDI - A(denorm(x0_hat))||²`` over the 3·P
  vector; ``w_t = 1`` (``ard_weighting="none"``) or ``alpha_bar_t ** ard_gamma`` (``"alpha_bar"``:
  x0_hat is blurry at high noise). x0_hat is denormalised with M's statistics; A renormalises with
  its own. A is frozen; the gradient flows through A into M. Only computed while ``lambda_ard > 0``.
* ``loss_motion_velocity`` / ``loss_acceleration`` = masked MSE of first / second differences along time
  (normalised space); only computed when their weights are > 0 (default 0, the paper's setting).
* ``loss_contact`` / ``loss_bow_contact`` (guided training, beyond the paper; ELGAR's HICL and BICL):
  :func:`contact_losses` against the training guide of the batch, weighted by ``contact_weight`` and
  ``bow_contact_weight`` (default 0, off).
* ``loss_bone`` (beyond the paper; default off): :func:`bone_loss`, each bone's length in M's x0
  estimate against its length in the take, weighted by ``bone_weight``.
* ``loss_foot`` (beyond the paper; default off): :func:`foot_velocity_loss`, the feet's velocity in the
  performer's pelvis frame in M's x0 estimate against the take's, weighted by ``foot_weight``.
* ``loss`` = ``loss_pose + lambda_ard · loss_ard + motion_velocity_weight · loss_motion_velocity +
  acceleration_weight · loss_acceleration`` (+ the contact and bone terms).

Under DDP every masked mean divides by the all-reduced count of valid elements over the world size
(:meth:`MotionDiffusionModule.loss_counts`), so that DDP's averaged gradient is the global masked
mean's, and the step's timesteps, noise and guide draws are drawn for the whole global batch
(:meth:`MotionDiffusionModule.step_draws`): the ranks train what one process trains at the same
global batch (``docs/design.md``, "The global batch and DDP").

**The guide as a condition** (``guide_conditioning``, beyond the paper; default off): the guide's
per-frame features and a presence flag (:func:`violin_lightning.data.guide.stream`) are projected by a
zero-initialised linear layer and added to the mel tokens; in training the take's own guide (from the
prepared cache) is dropped for a ``guide_dropout`` share of the windows (classifier-free: one M with
and without a guide) and shifted by up to ``guide_jitter`` frames.

**A, the frozen audio generator** (``docs/design.md``, rules of the house). A is loaded from
``a_checkpoint`` with ``AudioGeneratorModule.load_frozen`` at fit start (``setup("fit")``) when it
is needed: for ARD in validation (``compute_ard=True``, for every λ), when ``lambda_ard > 0``, or
when a callback will need it later (a callback attribute ``requires_audio_generator`` that is
True, or else a ``lambda_ard`` attribute > 0, as TwoPhaseFineTuning has). A run with ``compute_ard=False`` and λ = 0
never loads it. A missing checkpoint is a ``FileNotFoundError`` that says to run ``make train-a``.
A's layout (joints, rows, pitch range, fps) is checked against M's with a clear error, and the file's
sha256 is recorded (``hparams.a_sha256`` and ``checkpoint["audio_generator_ref"]``); a different
file at the same path is refused at fit start.

A is held as a *borrowed* module: it moves with M's device and dtype (``_apply`` is forwarded to
it) and is always in eval mode with ``requires_grad=False``, but it is deliberately *not* a
registered child of M. So it is not in ``M.parameters()`` (never in the optimizer), not in
``M.state_dict()`` (never in M's checkpoints; ``on_save_checkpoint`` also strips any stray A keys),
and, crucially, not seen by Lightning's ``EMAWeightAveraging``: that callback zips
``parameters()``/``buffers()`` of M with its averaged copy, so a registered A would be "averaged" into
a copy that drifts by float rounding every update (``d·x + (1-d)·x != x``) and the drifted copy would
be swapped in for validation and copied back into M at the end of training. On load, A is restored
from its own file (``a_checkpoint``), never from M's checkpoint.

**Statistics.** ``motion_normalizer [77,3]`` and ``mel_normalizer [n_mels]`` are set from
``trainer.datamodule.stats`` at fit start and saved in M's checkpoint, so generation needs no dataset.

**EMA.** Add ``lightning.pytorch.callbacks.EMAWeightAveraging`` as a callback: it swaps the averaged
weights into M at ``on_validation_epoch_start`` (before any ``validation_step``) and back at
``on_validation_epoch_end``, so the validation samples below come from the EMA weights; checkpoints
hold the EMA weights in ``state_dict`` (the live ones in ``current_model_state``), so
:func:`violin_lightning.checkpoints.load_m` gets the EMA model. Use ``use_buffers=False`` so that the
buffers (statistics, schedule) are copied, not averaged.

**Validation and test.** Every batch: ``val/loss_pose`` at seeded timesteps and noise (``val_seed``).
The first ``val_sample_batches`` validation batches, and every test batch, are sampled with
:meth:`MotionDiffusionModule.sample` (validation: DDIM-``val_sampler_steps``, eta 0; test: the
settings in ``test_sampling``, which ``violin-evaluate`` sets; its ``smooth`` (default 0, off) may smooth the
samples along time (:mod:`violin_lightning.models.smoothing`), and its ``skeleton``, default ``raw``, may make
the bones rigid and plant the feet, :mod:`violin_lightning.models.rigid`), each window's noise seeded by
``(seed, window index)`` (``batch["index"]``), so a window's sample does not depend on the batch size
or order. The samples are scored by one :class:`~violin_lightning.metrics.scorer.MotionScorer` per
stage and logged at the epoch's end: ``val/l1``, ``val/dtw``, ``val/jerk`` (metres),
``val/ard`` (with A, when ``compute_ard``), ``val/ard_judge`` (with a judge A, when one was given
with :meth:`set_judge`), the oracle's measures ``val/oracle_*`` and ``val/bowing_f1`` (when
``oracle_measures``); ``test/*`` the same, plus the per-group L1, DTW and Jerk.
"""

from __future__ import annotations

import hashlib
import logging
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchmetrics import MeanMetric

from violin_lightning import skeleton
from violin_lightning.data.guide import N_FEATURES as GUIDE_FEATURES
from violin_lightning.metrics.functional import REPORT_GROUPS
from violin_lightning.metrics.scorer import MotionScorer
from violin_lightning.models.audio_generator import ddp_counts
from violin_lightning.models.components.compute import compile_trunk, fp32_sampling
from violin_lightning.models.components.embeddings import TimestepEmbedding, sinusoidal_positions
from violin_lightning.models.components.hparams import float_list, optional, plain_hparams
from violin_lightning.models.components.normalizer import Normalizer
from violin_lightning.models.components.optim import adamw_with_warmup
from violin_lightning.models.components.skip_transformer import SkipTransformer
from violin_lightning.models.diffusion import GaussianDiffusion
from violin_lightning.models.longform import raised_cosine
from violin_lightning.models.rigid import fit_skeleton
from violin_lightning.models.smoothing import smooth_motion
from violin_lightning.seeding import window_generators

log = logging.getLogger(__name__)

N_COORDS = skeleton.N_ROWS * 3
ARD_WEIGHTINGS = ("none", "alpha_bar")
A_REF_KEY = "audio_generator_ref"
#: Key of the training guide's description in M's checkpoints.
GUIDE_REF_KEY = "training_guide"
#: Prefixes of A's keys, stripped from any state dict M saves.
_A_PREFIXES = ("audio_generator.", "_audio_generator.", "a_model.")


#: The type of each of M's hyperparameters (:func:`plain_hparams`), in the order of its arguments.
_HPARAM_KINDS = dict(
    d_model=int, n_heads=int, d_ff=int, n_enc=int, n_dec=int, dropout=float, norm_first=bool, positions=str,
    max_len=int, n_performers=int, n_prev=int, n_mels=int, fps=float, pitch_min=int,
    pitch_max=int, timesteps=int, schedule=str, linear_start=float, linear_end=float, lambda_ard=float,
    ard_weighting=str, ard_gamma=float, motion_velocity_weight=float, acceleration_weight=float, bone_weight=float, foot_weight=float,
    a_checkpoint=optional(str), a_sha256=optional(str), compute_ard=bool, lr=float, weight_decay=float,
    warmup_steps=int, adam_betas=float_list, val_sample_batches=int, val_sampler_steps=int, val_seed=int,
    oracle_measures=bool, noise_seed=optional(int), guide_conditioning=bool, guide_dropout=float,
    guide_jitter=float, contact_weight=float, bow_contact_weight=float, compile=bool,
)  # fmt: skip


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


#: Maps a micro-batch's count of valid elements to the count its masked sums are divided by
#: (:meth:`MotionDiffusionModule.loss_counts`); None: the count itself.
Counts = Callable[[Tensor], Tensor] | None


def _masked_mean(values: Tensor, mask: Tensor, per_frame: int, counts: Counts = None) -> Tensor:
    """``sum(values * mask) / (sum(mask) * per_frame)``; ``values [B,F,...]``, ``mask [B,F]``. With
    ``counts``, ``sum(mask)`` is replaced by ``counts(sum(mask))`` (under DDP: the all-reduced count
    over the world size, so that DDP's averaged gradient is that of the global masked mean)."""
    m = mask.to(values.dtype).view(*mask.shape, *([1] * (values.dim() - 2)))
    n = mask.sum().clamp_min(1) if counts is None else counts(mask.sum())
    return (values * m).sum() / (n * per_frame)


class GlobalBatchDraws:
    """One training step's random draws (timesteps, noise, the guide's dropout and jitter) for the
    whole global batch of ``n_global`` samples, from one ``generator`` seeded alike on every rank;
    each draw returns the ``rows`` of this micro-batch (its samples' positions in the global batch).
    With one process, no accumulation and ``rows = 0 .. B-1`` every draw is what ``generator`` alone
    gives for the batch."""

    def __init__(self, generator: torch.Generator, n_global: int, rows: Tensor) -> None:
        self.generator, self.n_global = generator, int(n_global)
        self.rows = rows.to(generator.device, torch.long)

    def _shape(self, shape: Sequence[int]) -> tuple[int, ...]:
        return (self.n_global, *tuple(shape)[1:])

    def randint(self, low: int, high: int, shape: Sequence[int], device: torch.device | str) -> Tensor:
        g = self.generator
        return torch.randint(low, high, self._shape(shape), generator=g, device=g.device)[self.rows].to(device)

    def randn(self, shape: Sequence[int], like: Tensor) -> Tensor:
        g = self.generator
        return torch.randn(self._shape(shape), generator=g, device=g.device)[self.rows].to(like)

    def rand(self, shape: Sequence[int], device: torch.device | str) -> Tensor:
        g = self.generator
        return torch.rand(self._shape(shape), generator=g, device=g.device)[self.rows].to(device)


def _diff_mask(mask: Tensor, order: int) -> Tensor:
    """Valid mask of the ``order``-th difference along time: all ``order + 1`` frames valid."""
    m = mask
    for _ in range(order):
        m = m[:, 1:] & m[:, :-1]
    return m


#: Scale of the contact losses: a 1 cm miss costs 1.
CONTACT_SCALE_M = 0.01
#: How far above the string a stopping fingertip's joint sits (the pad), along the violin's z (m).
PRESS_HEIGHT_M = 0.0045


def bone_loss(x_hat: Tensor, x: Tensor, mask: Tensor, counts: Counts = None) -> Tensor:
    """Squared error of every bone's length (:func:`~violin_lightning.metrics.body.bone_lengths`) in
    ``x_hat`` against ``x`` (denormalised ``[B, F, 77, 3]``, metres), in units of :data:`CONTACT_SCALE_M`
    squared, meaned over bones and valid frames."""
    from violin_lightning.metrics.body import bone_lengths

    d = (bone_lengths(x_hat) - bone_lengths(x)) / CONTACT_SCALE_M
    return _masked_mean(d**2, mask, d.shape[-1], counts)


def foot_velocity_loss(x_hat: Tensor, x: Tensor, mask: Tensor, counts: Counts = None) -> Tensor:
    """Squared error of the feet's velocity (m/frame, in the pelvis frame:
    :func:`~violin_lightning.metrics.body.feet_in_pelvis_frame`) in ``x_hat`` against
    ``x`` (denormalised ``[B, F, 77, 3]``), in units of :data:`CONTACT_SCALE_M` per frame squared, meaned
    over the 6 foot joints' 18 coordinates and the frame pairs that are both valid. A standing violinist's
    feet are planted in the world; in the pelvis frame they move only with the hips' sway."""
    from violin_lightning.metrics.body import feet_in_pelvis_frame

    v_hat = torch.diff(feet_in_pelvis_frame(x_hat), dim=1).flatten(2) / CONTACT_SCALE_M
    v = torch.diff(feet_in_pelvis_frame(x), dim=1).flatten(2) / CONTACT_SCALE_M
    return _masked_mean((v_hat - v) ** 2, _diff_mask(mask, 1), v.shape[-1], counts)


def contact_losses(x: Tensor, guide: Tensor, points: Tensor, mask: Tensor, counts: Counts = None) -> dict[str, Tensor]:
    """ELGAR's contact terms on denormalised motion ``x [B, F, 77, 3]`` (violin frame, metres), with the
    guide of the batch (``guide [B, F, 18]`` features, ``points [B, F, 2, 3]``: the stop point and the bow's
    contact point): ``loss_contact``, the squared distance of the stopping fingertip (the guide's finger)
    to its stop point (raised by the pad, :data:`PRESS_HEIGHT_M`), and ``loss_bow_contact``, the squared
    distance of the bow's hair line to the contact point on the played string; each a mean over the
    valid frames where the guide plays, in units of :data:`CONTACT_SCALE_M` squared."""
    tips = x[:, :, list(skeleton.FINGERTIPS_LEFT)]  # [B, F, 4, 3]
    finger = torch.round(guide[..., 8] * 4).long()  # 0 open, 1..4
    sounding = (guide[..., 4] > 0.5) & mask.bool()
    stopped = sounding & (finger > 0)
    k = (finger - 1).clamp(0, 3)
    tip = torch.gather(tips, 2, k[..., None, None].expand(-1, -1, 1, 3))[:, :, 0]
    target = points[:, :, 0].to(x) + x.new_tensor([0.0, 0.0, PRESS_HEIGHT_M])
    d_tip = ((tip - target) ** 2).sum(-1) / CONTACT_SCALE_M**2
    t = x[:, :, skeleton.BOW_T_ROW]
    b = x[:, :, list(skeleton.BOW_R_ROWS), 0]
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    r = points[:, :, 1].to(x) - t
    d_bow = ((r - (r * b).sum(-1, keepdim=True) * b) ** 2).sum(-1) / CONTACT_SCALE_M**2
    return {"loss_contact": _masked_mean(d_tip, stopped, 1, counts),
            "loss_bow_contact": _masked_mean(d_bow, sounding, 1, counts)}  # fmt: skip


class MotionFusionNet(nn.Module):
    """M's network: input projection (motion/mel linears + cross-attention fusion), clean prefix,
    adaLN-conditioned :class:`SkipTransformer`, output linear. See the module docstring."""

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        d_ff: int,
        n_enc: int,
        n_dec: int,
        dropout: float,
        norm_first: bool,
        positions: str,
        max_len: int,
        n_performers: int,
        n_prev: int,
        n_mels: int,
        guide_dim: int = 0,
    ) -> None:
        super().__init__()
        d = d_model
        self.d_model = d
        self.n_performers = n_performers
        self.n_prev = n_prev
        self.motion_in = nn.Linear(N_COORDS, d)
        self.mel_in = nn.Linear(n_mels, d)
        # A guide stream (guided training): per-frame guide features and a presence flag, fused with the
        # mel tokens; zero-initialised, so that M starts as the unguided M.
        self.guide_dim = int(guide_dim)
        if self.guide_dim:
            self.guide_in = nn.Linear(self.guide_dim + 1, d)
            nn.init.zeros_(self.guide_in.weight)
            nn.init.zeros_(self.guide_in.bias)
        self.prev_in = nn.Linear(N_COORDS, d)
        self.fusion_norm_q = nn.LayerNorm(d)
        self.fusion_norm_kv = nn.LayerNorm(d)
        self.fusion = nn.MultiheadAttention(d, n_heads, dropout=dropout, batch_first=True)
        self.time_embed = TimestepEmbedding(d, out_dim=d)
        cond_dim = d + n_performers
        self.trunk = SkipTransformer(
            d, n_heads, d_ff, n_enc=n_enc, n_dec=n_dec, dropout=dropout, norm_first=norm_first,
            positions=positions, max_len=max_len + n_prev, cond_dim=cond_dim,
        )  # fmt: skip
        self.out = nn.Linear(d, N_COORDS)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def encode_context(
        self, mel: Tensor, prev: Tensor | None, prev_mask: Tensor | None, mask: Tensor | None, guide: Tensor | None = None
    ) -> dict[str, Tensor | None]:
        """The parts that do not depend on ``x_t`` or ``t`` (reused over sampling steps). ``guide [B, F,
        guide_dim + 1]``: guide features and a presence flag (zeros: no guide)."""
        B, Fr, _ = mel.shape
        pos = sinusoidal_positions(Fr, self.d_model, device=mel.device, dtype=mel.dtype)
        c = self.mel_in(mel)
        if self.guide_dim:
            c = c + self.guide_in(guide if guide is not None else mel.new_zeros(B, Fr, self.guide_dim + 1))
        kv = self.fusion_norm_kv(c + pos)
        mel_kpm = None if mask is None else ~mask.bool()
        if mel_kpm is not None:
            mel_kpm = mel_kpm & mel_kpm.logical_not().any(dim=1, keepdim=True)  # never all-masked rows
        frame_valid = torch.ones(B, Fr, dtype=torch.bool, device=mel.device) if mask is None else mask.bool()
        ctx = {"pos": pos, "kv": kv, "mel_kpm": mel_kpm, "frame_valid": frame_valid}
        return ctx | self.encode_prefix(prev, prev_mask, frame_valid)

    def encode_prefix(self, prev: Tensor | None, prev_mask: Tensor | None, frame_valid: Tensor) -> dict[str, Tensor]:
        """The clean prefix's tokens ``prev_tok`` and the trunk's padding mask ``kpm`` (prefix, then
        frames). ``prev [B, n_prev, 77, 3]`` normalised (None: no prefix)."""
        B = frame_valid.shape[0]
        dev = frame_valid.device
        if prev is None:
            prev = self.prev_in.weight.new_zeros(B, self.n_prev, skeleton.N_ROWS, 3)
            prev_mask = torch.zeros(B, self.n_prev, dtype=torch.bool, device=dev)
        elif prev_mask is None:
            prev_mask = torch.ones(B, self.n_prev, dtype=torch.bool, device=dev)
        if tuple(prev.shape[1:]) != (self.n_prev, skeleton.N_ROWS, 3):
            raise ValueError(
                f"prev must be [B, {self.n_prev}, {skeleton.N_ROWS}, 3], got {tuple(prev.shape)}"
            )
        pm = prev_mask.bool()
        prev_tok = self.prev_in(prev.reshape(B, self.n_prev, -1) * pm[..., None].to(prev.dtype))
        return {"prev_tok": prev_tok, "kpm": ~torch.cat([pm, frame_valid], dim=1)}

    def check_performer(self, performer: Tensor) -> None:
        """Raise ``ValueError`` unless every index is in ``0 .. n_performers - 1`` (a host sync)."""
        if performer.numel() and (performer.min() < 0 or performer.max() >= self.n_performers):
            raise ValueError(
                f"performer index out of range 0..{self.n_performers - 1}: got {performer.tolist()}"
            )

    def condition(self, t: Tensor, performer: Tensor) -> Tensor:
        """``[timestep embedding (d), performer one-hot]`` ``[B, d + n_performers]``."""
        onehot = F.one_hot(performer.long(), self.n_performers).to(self.out.weight.dtype)
        return torch.cat([self.time_embed(t), onehot], dim=-1)

    def denoise(self, xt: Tensor, t: Tensor, cond: Tensor, ctx: dict) -> Tensor:
        B, Fr = xt.shape[:2]
        m = self.motion_in(xt.reshape(B, Fr, -1))
        q = self.fusion_norm_q(m + ctx["pos"])
        fused, _ = self.fusion(q, ctx["kv"], ctx["kv"], key_padding_mask=ctx["mel_kpm"], need_weights=False)
        h = torch.cat([ctx["prev_tok"], m + fused], dim=1)
        h = self.trunk(h, cond, ctx["kpm"])[:, self.n_prev :]
        return self.out(h).view(B, Fr, skeleton.N_ROWS, 3)

    def forward(
        self,
        xt: Tensor,
        t: Tensor,
        mel: Tensor,
        performer: Tensor,
        prev: Tensor | None = None,
        prev_mask: Tensor | None = None,
        mask: Tensor | None = None,
        guide: Tensor | None = None,
    ) -> Tensor:
        if not self.training:  # checked outside the training step (which the data module guards)
            self.check_performer(performer)
        ctx = self.encode_context(mel, prev, prev_mask, mask, guide)
        return self.denoise(xt, t, self.condition(t, performer), ctx)


#: How :meth:`MotionDiffusionModule.sample`'s window chain joins overlapping windows (``chain_join``).
CHAIN_JOINS = ("fuse", "impose")


class _WindowChain:
    """The chain of :meth:`MotionDiffusionModule.sample` (``chain = O`` frames, windows of ``W``):
    window ``b``'s clean prefix is window ``b−1``'s current estimate of the ``n_prev`` frames before
    their overlap (``context``), and the overlap is joined at every step (``impose``):

    * ``join="impose"`` (EDGE's replacement): window ``b``'s first ``O`` frames are window ``b−1``'s
      last ``O``. Window ``b−1`` never sees window ``b``, and window ``b`` changes course where the
      imposed frames end.
    * ``join="fuse"``: both windows' estimates of the overlap become one cross-fade of them
      (:func:`~violin_lightning.models.longform.raised_cosine`, from window ``b−1``'s to window ``b``'s), so each window continues into
      the other's frames and the change of source is spread over the overlap. ``lead [O, 77, 3]``
      (normalised): finished frames that window 0's first ``O`` are fused with in the same way.

    ``O = 0``, or a single window without ``lead``: the context as encoded, nothing joined."""

    def __init__(self, overlap: int, B: int, W: int, net: MotionFusionNet, ctx: dict, prev_n, prev_mask,
                 join: str = "impose", lead: Tensor | None = None) -> None:  # fmt: skip
        if overlap and not 0 < overlap <= W // 2:
            raise ValueError(f"chain overlap must be in 1..{W // 2} frames for windows of {W}, got {overlap}")
        if join not in CHAIN_JOINS:
            raise ValueError(f"chain_join must be one of {CHAIN_JOINS}, got {join!r}")
        if lead is not None and (join != "fuse" or tuple(lead.shape) != (int(overlap), skeleton.N_ROWS, 3)):
            raise ValueError(f"chain_lead must be [{overlap}, {skeleton.N_ROWS}, 3] with chain_join='fuse'")
        self.on = bool(overlap) and (B > 1 or lead is not None)
        self.ov, self.H, self.net, self.ctx = int(overlap), W - int(overlap), net, ctx
        self.join, self.lead = join, lead
        npv = net.n_prev
        dev = ctx["frame_valid"].device
        self.w = torch.from_numpy(raised_cosine(self.ov)).view(-1, 1, 1).to(dev) if overlap else None
        self.prev_n = prev_n if prev_n is not None else net.prev_in.weight.new_zeros(B, npv, skeleton.N_ROWS, 3)
        self.pmask = prev_mask if prev_mask is not None else torch.full((B, npv), prev_n is not None, device=dev)

    def context(self, x0: Tensor | None) -> dict:
        if not self.on or x0 is None:
            return self.ctx
        npv, H = self.net.n_prev, self.H
        tail = x0[:-1, max(H - npv, 0) : H]
        if tail.shape[1] < npv:
            tail = torch.cat([self.prev_n[1:, : npv - tail.shape[1]], tail], dim=1)
        pv = torch.cat([self.prev_n[:1], tail], dim=0)
        pm = torch.cat([self.pmask[:1], torch.ones_like(self.pmask[1:])], dim=0)
        return self.ctx | self.net.encode_prefix(pv, pm, self.ctx["frame_valid"])

    def impose(self, x0: Tensor) -> Tensor:
        if not self.on:
            return x0
        out = x0.clone()
        if self.join == "impose":
            out[1:, : self.ov] = x0[:-1, self.H :]
            return out
        w = self.w.to(x0.dtype)
        if x0.shape[0] > 1:
            fused = (1 - w) * x0[:-1, self.H :] + w * x0[1:, : self.ov]
            out[1:, : self.ov] = fused
            out[:-1, self.H :] = fused
        if self.lead is not None:
            out[0, : self.ov] = (1 - w) * self.lead.to(x0) + w * x0[0, : self.ov]
        return out


class MotionDiffusionModule(L.LightningModule):
    """M: x0-predicting DDPM with ``L_pose + λ_ARD · L_ARD`` through a frozen A.

    Args:
        d_model, n_heads, d_ff, n_enc, n_dec, dropout, norm_first, positions, max_len: the trunk
            (:class:`SkipTransformer`); ``max_len`` bounds the window in frames for learned positions.
        n_performers: size of the performer one-hot; ``batch["performer"]`` indexes it.
        n_prev: frames of the clean prefix (paper: 4). n_mels: mel bins (paper: 128).
        fps, pitch_min, pitch_max: the data layout M is trained on (checked against the data module
            and A at fit start; stored for generation).
        timesteps, schedule, linear_start, linear_end: :class:`GaussianDiffusion`.
        lambda_ard: initial λ_ARD (a plain attribute afterwards; a callback may change it).
        ard_weighting: "none" or "alpha_bar" (weight ``alpha_bar_t ** ard_gamma`` per sample).
        motion_velocity_weight, acceleration_weight: optional smoothness losses on x0's first and second
            differences along time (0 = off).
        bone_weight: optional bone-length loss (0 = off): :func:`bone_loss` of x0's bones against the take's.
        foot_weight: optional foot-velocity loss (0 = off): :func:`foot_velocity_loss`, the feet's velocity
            in the pelvis frame against the take's.
        a_checkpoint: path of A's checkpoint (``make train-a``); None when A is never needed.
        a_sha256: expected sha256 of that file (filled in when A is loaded; checked on later loads).
        compute_ard: compute ARD in validation/test (needs A for every λ).
        lr, weight_decay, warmup_steps, adam_betas: AdamW with linear warm-up over ``warmup_steps``
            optimizer steps, constant after.
        val_sample_batches: how many validation batches (from the first) are sampled and scored.
        val_sampler_steps: DDIM steps for validation sampling (eta 0). val_seed: seed of the val noise.
        oracle_measures: score sampled windows with the oracle's note measures and bowing F1.
        noise_seed: seeds each training step's timesteps and noise by ``(noise_seed, global_step)``,
            drawn for the whole global batch (each rank and micro-batch takes its samples' rows), so
            that a resume continues exactly and DDP draws what one process draws (None: the global
            RNG).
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
        n_performers: int = 6,
        n_prev: int = 4,
        n_mels: int = 128,
        fps: float = 60.0,
        pitch_min: int = 55,
        pitch_max: int = 102,
        timesteps: int = 1000,
        schedule: str = "cosine",
        linear_start: float = 1e-4,
        linear_end: float = 2e-2,
        lambda_ard: float = 0.0,
        ard_weighting: str = "none",
        ard_gamma: float = 1.0,
        motion_velocity_weight: float = 0.0,
        acceleration_weight: float = 0.0,
        bone_weight: float = 0.0,
        foot_weight: float = 0.0,
        a_checkpoint: str | None = None,
        a_sha256: str | None = None,
        compute_ard: bool = True,
        lr: float = 1e-4,
        weight_decay: float = 0.01,
        warmup_steps: int = 1000,
        adam_betas: Sequence[float] = (0.9, 0.999),
        val_sample_batches: int = 1,
        val_sampler_steps: int = 50,
        val_seed: int = 0,
        oracle_measures: bool = True,
        noise_seed: int | None = 0,
        guide_conditioning: bool = False,
        guide_dropout: float = 0.3,
        guide_jitter: float = 0.0,
        contact_weight: float = 0.0,
        bow_contact_weight: float = 0.0,
        compile: bool = False,
    ) -> None:
        super().__init__()
        args = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        if ard_weighting not in ARD_WEIGHTINGS:
            raise ValueError(f"ard_weighting must be one of {ARD_WEIGHTINGS}, got {ard_weighting!r}")
        if not float(lambda_ard) >= 0.0:  # also refuses NaN
            raise ValueError(f"MotionDiffusionModule: lambda_ard must be >= 0, got {lambda_ard}")
        # Plain python types only, so that checkpoints load with torch.load(weights_only=True).
        hp = plain_hparams(args, _HPARAM_KINDS)
        self.save_hyperparameters(hp)
        self.fps = hp["fps"]
        self.pitch_min, self.pitch_max = hp["pitch_min"], hp["pitch_max"]
        #: λ_ARD of the current step: a plain attribute, set by TwoPhaseFineTuning by global_step.
        self.lambda_ard: float = hp["lambda_ard"]
        self._build_model(hp)
        # A is borrowed, not registered (see the module docstring): object.__setattr__ bypasses
        # nn.Module's registration of submodules.
        object.__setattr__(self, "_audio_generator", None)
        self._build_evaluation(hp)

    def _build_model(self, hp: dict) -> None:
        """The network, the noise schedule and the two normalisers (in this order: seeded initialisation
        and the ``state_dict`` keys depend on it)."""
        self.net = MotionFusionNet(
            hp["d_model"], hp["n_heads"], hp["d_ff"], hp["n_enc"], hp["n_dec"], hp["dropout"], hp["norm_first"],
            hp["positions"], hp["max_len"], hp["n_performers"], hp["n_prev"], hp["n_mels"],
            GUIDE_FEATURES if hp["guide_conditioning"] else 0,
        )  # fmt: skip
        self.diffusion = GaussianDiffusion(
            hp["timesteps"], hp["schedule"], hp["linear_start"], hp["linear_end"]
        )
        self.motion_normalizer = Normalizer((skeleton.N_ROWS, 3))
        self.mel_normalizer = Normalizer(hp["n_mels"])

    def _build_evaluation(self, hp: dict) -> None:
        """The validation and test metrics, how ``test`` samples, the judge A and the guidance."""
        self.val_loss_pose = MeanMetric()
        self.test_loss_pose = MeanMetric()
        # One scorer per stage (metrics.scorer): the results table is read from the test one.
        self.val_scorer = MotionScorer(self.fps, self.pitch_min, oracle=hp["oracle_measures"])
        self.test_scorer = MotionScorer(self.fps, self.pitch_min, REPORT_GROUPS, oracle=hp["oracle_measures"])
        #: How ``test`` samples (``violin-evaluate`` sets it): sampler, its steps, eta and the seed of
        #: the per-window noise.
        self.test_sampling: dict = {"sampler": "ddim", "steps": hp["val_sampler_steps"], "eta": 0.0,
                                    "seed": hp["val_seed"]}  # fmt: skip
        object.__setattr__(self, "_judge", None)
        #: How ``test`` follows a guide (:class:`~violin_lightning.models.guidance.Guidance`; None: unguided).
        self.guidance = None
        self._sample_seconds = 0.0

    # ------------------------------------------------------------------ A handling
    @property
    def audio_generator(self):
        """The frozen A (``AudioGeneratorModule``) or None if not loaded."""
        return self._audio_generator

    @property
    def phase(self) -> int:
        """1 while ``lambda_ard == 0`` (L_pose only), 2 while ``lambda_ard > 0`` (L_dual)."""
        return 2 if self.lambda_ard > 0 else 1

    def layout(self) -> dict:
        """``skeleton.layout()`` plus ``pitch_min``, ``pitch_max`` and ``fps`` of M's data."""
        lay = skeleton.layout()
        lay.update(pitch_min=self.pitch_min, pitch_max=self.pitch_max, fps=self.fps)
        return lay

    def _needs_a(self) -> bool:
        if self.hparams.compute_ard or self.lambda_ard > 0:
            return True
        trainer = self._trainer
        if trainer is not None:
            for cb in trainer.callbacks:
                # A callback that will set λ_ARD > 0 later (TwoPhaseFineTuning) needs A from the start.
                req = getattr(cb, "requires_audio_generator", None)
                if req is None:
                    lam = getattr(cb, "lambda_ard", 0.0)
                    req = isinstance(lam, (int, float)) and lam > 0
                if req:
                    return True
        return False

    def set_audio_generator(self, a: nn.Module) -> None:
        """Borrow an already loaded A (frozen here: eval mode, ``requires_grad=False``), moved to M's
        device and dtype. Its layout is checked against :meth:`layout` when A has ``check_compatible``."""
        if hasattr(a, "check_compatible"):
            a.check_compatible(self.layout(), what="M (MotionDiffusionModule)")
        a.eval()
        for p in a.parameters():
            p.requires_grad_(False)
        ref = self.net.out.weight
        a.to(device=ref.device, dtype=ref.dtype)
        object.__setattr__(self, "_audio_generator", a)

    def load_audio_generator(self, path: str | Path | None = None):
        """Load A from ``path`` (default ``hparams.a_checkpoint``) with ``AudioGeneratorModule.load_frozen``,
        check its layout and file hash, borrow it and return it."""
        path = self.hparams.a_checkpoint if path is None else str(path)
        hint = (
            "train A first with `make train-a` (it writes runs/a/latest.ckpt) and set model.a_checkpoint, "
            "or run with model.compute_ard=false and lambda_ard=0, which does not need A"
        )
        if path is None:
            raise FileNotFoundError(
                "MotionDiffusionModule needs the audio generator A (ARD is computed: compute_ard=True or "
                f"lambda_ard > 0) but model.a_checkpoint is not set; {hint}"
            )
        if not Path(path).is_file():
            raise FileNotFoundError(f"A checkpoint {path} (model.a_checkpoint) does not exist; {hint}")
        sha = file_sha256(path)
        expected = self.hparams.a_sha256
        if expected is not None and expected != sha:
            raise ValueError(
                f"A checkpoint {path} has sha256 {sha[:12]}… but this M was trained against A with sha256 "
                f"{expected[:12]}…; point model.a_checkpoint at the original file, or start a new run "
                "(model.a_sha256=null) to train against this A"
            )
        from violin_lightning.models.audio_generator import AudioGeneratorModule

        a = AudioGeneratorModule.load_frozen(path, map_location="cpu", layout=self.layout())
        self.set_audio_generator(a)
        self.hparams.a_checkpoint = str(path)
        self.hparams.a_sha256 = sha
        log.info("M uses A from %s (sha256 %s)", path, sha)
        return a

    def _require_a(self):
        if self._audio_generator is None:
            self.load_audio_generator()
        return self._audio_generator

    def _borrowed(self) -> list[nn.Module]:
        return [m for m in (self.__dict__.get("_audio_generator"), self.__dict__.get("_judge")) if m is not None]

    def _apply(self, fn, recurse: bool = True):
        # Forward device/dtype moves to the borrowed A's, so that they move with M.
        super()._apply(fn, recurse)
        for a in self._borrowed():
            a._apply(fn, recurse)
            a.to(device=self.net.out.weight.device)  # updates Lightning's device bookkeeping of A (no copy)
        return self

    def train(self, mode: bool = True):
        super().train(mode)
        for a in self._borrowed():
            a.eval()  # A stays in eval mode whatever train() is called with
        return self

    # ------------------------------------------------------------------ fit start
    def set_stats(self, stats: dict) -> None:
        """Set the normalisers from ``{"motion_mean" [77,3], "motion_std", "mel_mean" [n_mels], "mel_std"}``."""
        self.motion_normalizer.set_stats(stats["motion_mean"], stats["motion_std"])
        self.mel_normalizer.set_stats(stats["mel_mean"], stats["mel_std"])

    def _check_datamodule(self, dm: Any) -> None:
        problems = []
        hp = self.hparams
        for key, mine in (
            ("fps", hp.fps),
            ("pitch_min", hp.pitch_min),
            ("pitch_max", hp.pitch_max),
            ("n_prev", hp.n_prev),
            ("n_mels", hp.n_mels),
        ):
            theirs = getattr(dm, key, None)
            if theirs is not None and abs(float(theirs) - float(mine)) > 1e-6:
                problems.append(f"{key} is {mine} in the model config but {theirs} in the data module")
        try:
            n_perf = dm.n_performers
        except (AttributeError, RuntimeError):
            n_perf = None
        if n_perf is not None and int(n_perf) > hp.n_performers:
            problems.append(
                f"the data module has {n_perf} performers but model.n_performers is {hp.n_performers}"
            )
        if problems:
            raise ValueError("MotionDiffusionModule: the data does not match M: " + "; ".join(problems))

    def setup(self, stage: str) -> None:
        """At fit start: copy the statistics from ``trainer.datamodule.stats``, check the data layout,
        and load and check A when it is needed (see the module docstring). Every stage: ``model.compile``."""
        self.apply_compile()
        if stage != "fit":
            return
        dm = getattr(self.trainer, "datamodule", None)
        if dm is not None:
            self._check_datamodule(dm)
            stats = getattr(dm, "stats", None)
            if stats is not None:
                self.set_stats(stats)
        for norm, what in ((self.motion_normalizer, "motion"), (self.mel_normalizer, "mel")):
            if not bool(norm.initialized):
                raise RuntimeError(
                    f"MotionDiffusionModule: no {what} normalisation statistics; fit with a data module that "
                    "has `.stats` (motion_mean/std, mel_mean/std) or call set_stats() first"
                )
        if self._needs_a() and self._audio_generator is None:
            self.load_audio_generator()

    def apply_compile(self) -> bool:
        """``model.compile=true``: compile the skip-transformer trunk in place (the training step's and
        the sampler's network evaluations run through it; ``state_dict`` keys are unchanged). Called at
        every stage's setup (after EMA has copied the eager module); returns whether it is compiled."""
        return compile_trunk(self.net.trunk, bool(self.hparams.get("compile", False)))

    def on_validation_epoch_start(self) -> None:
        # EMAWeightAveraging copies M at its own setup, before ours; until its first update its
        # buffers hold the initial (identity) statistics. The swap at the start of validation then
        # brings those in, e.g. in the sanity check; restore the real statistics in that case.
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if not bool(self.motion_normalizer.initialized) and getattr(dm, "stats", None) is not None:
            self.set_stats(dm.stats)

    # ------------------------------------------------------------------ network
    def forward(self, *args: Tensor | None, **kwargs: Tensor | None) -> Tensor:
        """x0_hat ``[B,F,77,3]`` (normalised) from ``xt`` (normalised), ``t [B]`` and the conditions
        (``mel`` and ``prev`` normalised): :meth:`MotionFusionNet.forward`'s arguments."""
        return self.net(*args, **kwargs)

    def _normalized_inputs(self, batch: dict) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None, Tensor]:
        motion = batch["motion"]
        mask = batch.get("mask")
        if mask is None:
            mask = torch.ones(motion.shape[:2], dtype=torch.bool, device=motion.device)
        x0 = self.motion_normalizer.normalize(motion)
        mel = self.mel_normalizer.normalize(batch["mel"])
        prev = batch.get("prev")
        prev = None if prev is None else self.motion_normalizer.normalize(prev)
        return x0, mel, prev, batch.get("prev_mask"), mask.bool()

    # ------------------------------------------------------------------ losses
    def compute_losses(
        self,
        batch: dict,
        t: Tensor | None = None,
        noise: Tensor | None = None,
        generator: torch.Generator | GlobalBatchDraws | None = None,
        lambda_ard: float | None = None,
        counts: Counts = None,
    ) -> dict[str, Tensor]:
        """Loss terms of one batch (see the module docstring). ``t``/``noise`` default to uniform
        timesteps and Gaussian noise (from ``generator`` when given: a ``torch.Generator``, or a
        :class:`GlobalBatchDraws` of the global batch); ``lambda_ard`` defaults to the attribute;
        ``counts`` replaces each masked mean's count (:meth:`loss_counts`). Keys: ``loss_pose``, ``loss``
        and, when computed, ``loss_ard``, ``loss_motion_velocity``, ``loss_acceleration``, ``loss_bone``, ``loss_foot``,
        ``loss_contact``, ``loss_bow_contact``; all scalar tensors."""
        hp = self.hparams
        lam = self.lambda_ard if lambda_ard is None else float(lambda_ard)
        x0, mel, prev, prev_mask, mask = self._normalized_inputs(batch)
        B = x0.shape[0]
        draws = generator if isinstance(generator, GlobalBatchDraws) else None
        if t is None:
            if draws is not None:
                t = draws.randint(0, self.diffusion.timesteps, (B,), x0.device)
            else:
                t = self.diffusion.sample_timesteps(B, x0.device, generator=generator)
        if noise is None:
            if draws is not None:
                noise = draws.randn(x0.shape, x0)
            elif generator is None:
                noise = torch.randn_like(x0)
            else:
                noise = torch.randn(x0.shape, generator=generator, device=generator.device).to(x0)
        xt = self.diffusion.q_sample(x0, t, noise)
        guide = self.training_guide(batch, generator) if hp.guide_conditioning else None
        x0_hat = self.net(xt, t, mel, batch["performer"], prev, prev_mask, mask, guide)

        out: dict[str, Tensor] = {}
        out["loss_pose"] = _masked_mean((x0_hat - x0) ** 2, mask, N_COORDS, counts)
        loss = out["loss_pose"]
        if hp.contact_weight > 0 or hp.bow_contact_weight > 0:
            contact = contact_losses(self.motion_normalizer.denormalize(x0_hat), batch["guide"], batch["guide_points"], mask,
                                     counts)  # fmt: skip
            for key, w in (("loss_contact", hp.contact_weight), ("loss_bow_contact", hp.bow_contact_weight)):
                if w > 0:
                    out[key] = contact[key]
                    loss = loss + w * out[key]
        for key, w, fn in (("loss_bone", hp.bone_weight, bone_loss), ("loss_foot", hp.foot_weight, foot_velocity_loss)):
            if w > 0:
                denorm = self.motion_normalizer.denormalize
                out[key] = fn(denorm(x0_hat), denorm(x0), mask, counts)
                loss = loss + w * out[key]
        if lam > 0:
            out["loss_ard"] = self.ard_loss(x0_hat, batch["midi"], mask, t, counts)
            loss = loss + lam * out["loss_ard"]
        for order, w, name in (
            (1, hp.motion_velocity_weight, "loss_motion_velocity"),
            (2, hp.acceleration_weight, "loss_acceleration"),
        ):
            if w > 0:
                dm = _diff_mask(mask, order)
                d_hat, d_true = torch.diff(x0_hat, n=order, dim=1), torch.diff(x0, n=order, dim=1)
                out[name] = _masked_mean((d_hat - d_true) ** 2, dm, N_COORDS, counts)
                loss = loss + w * out[name]
        out["loss"] = loss
        return out

    def training_guide_source(self) -> str:
        """Which guide M was trained with (stored in its checkpoints): none (the paper's M, whatever guides
        its sampling later), or each take's own guide from the prepared cache, as a condition and/or in
        the contact losses."""
        hp = self.hparams
        uses = [u for u, on in (("as a condition", hp.guide_conditioning),
                                ("in the contact losses", hp.contact_weight > 0 or hp.bow_contact_weight > 0)) if on]  # fmt: skip
        if not uses:
            return "none"
        jitter = f", jittered by up to {hp.guide_jitter:g} frames" if hp.guide_conditioning and hp.guide_jitter else ""
        return f"each take's own MIDI, planned by data.guide (the prepared cache){jitter}, " + " and ".join(uses)

    def training_guide(self, batch: dict, generator: torch.Generator | GlobalBatchDraws | None = None) -> Tensor:
        """The guide stream of a training batch ``[B, F, GUIDE_FEATURES + 1]``: the take's own guide
        (``batch["guide"]``) with a presence flag, dropped for a ``guide_dropout`` share of the windows (so
        that one M serves with and without a guide) and shifted by up to ``guide_jitter`` frames (the
        timing errors a transcription makes)."""
        g = batch["guide"].to(self.net.out.weight)
        B, Fr = g.shape[:2]
        dev = g.device
        if isinstance(generator, GlobalBatchDraws):
            u = generator.rand((B,), dev)
        else:
            u = torch.rand(B, generator=generator, device=generator.device if generator is not None else dev).to(dev)
        keep = (u >= self.hparams.guide_dropout).to(g.dtype)
        j = int(round(self.hparams.guide_jitter))
        if j > 0:
            if isinstance(generator, GlobalBatchDraws):
                shifts = generator.randint(-j, j + 1, (B,), dev)
            else:
                shifts = torch.randint(-j, j + 1, (B,), generator=generator, device=generator.device if generator is not None else dev)
            g = torch.stack([torch.roll(g[b], int(shifts[b]), dims=0) for b in range(B)])
        flag = torch.ones(B, Fr, 1, dtype=g.dtype, device=dev)
        return torch.cat([g, flag], -1) * keep[:, None, None]

    def ard_loss(self, x0_hat: Tensor, midi: Tensor, mask: Tensor, t: Tensor, counts: Counts = None) -> Tensor:
        """L_ARD: masked mean over frames of ``w_t · ||MIDI - A(denorm(x0_hat))||²`` (squared L2 over
        the 3·P vector). ``x0_hat`` is in M's normalised space; gradients flow through A."""
        a = self._require_a()
        pred = a.midi_from_motion(self.motion_normalizer.denormalize(x0_hat), mask=mask)
        if pred.shape != midi.shape:
            raise ValueError(f"A's MIDI {tuple(pred.shape)} does not match the batch's {tuple(midi.shape)}")
        d2 = ((pred - midi.to(pred.dtype)) ** 2).flatten(2).sum(-1)  # [B, F]
        if self.hparams.ard_weighting == "alpha_bar":
            w = self.diffusion.alphas_cumprod[t].to(d2.dtype) ** self.hparams.ard_gamma
            d2 = d2 * w[:, None]
        return _masked_mean(d2, mask, 1, counts)

    def step_generator(self) -> torch.Generator | None:
        """The generator of this training step's timesteps and noise: seeded by
        ``(noise_seed, global_step)``, the same on every rank, so that a resumed run draws exactly the
        noise an uninterrupted run would (Lightning does not checkpoint the global RNG) and the ranks
        share out one stream (:meth:`step_draws`). None: global RNG."""
        seed = self.hparams.get("noise_seed")
        if seed is None:
            return None
        g = torch.Generator(device=self.device)
        # (The rank's term, rank * 104_729, is gone: rank 0's stream is the one the ranks share out.)
        g.manual_seed((int(seed) * 1_000_003 + int(self.global_step) * 7_919) % (2**63))
        return g

    def step_draws(self, batch: dict) -> GlobalBatchDraws | None:
        """This micro-batch's rows of the step's draws for the global batch (``B x world_size x
        accumulate_grad_batches`` samples): the rows are the positions of its samples in the global
        batch, ``batch["index"] % n_global`` (the data module's global sample numbers), or, in a batch
        without ``index``, the rank's block. None when ``noise_seed`` is None."""
        g = self.step_generator()
        if g is None:
            return None
        B = batch["motion"].shape[0]
        tr = self._trainer
        world = int(tr.world_size) if tr is not None else 1
        acc = int(getattr(tr, "accumulate_grad_batches", 1) or 1) if tr is not None else 1
        n_global = B * world * acc
        index = batch.get("index")
        if index is None:
            rows = torch.arange(B) + (self.global_rank if tr is not None else 0) * B
        else:
            rows = index.detach().to("cpu", torch.long) % n_global
        return GlobalBatchDraws(g, n_global, rows)

    def loss_counts(self) -> Counts:
        """Under DDP: each masked mean's count becomes ``all_reduce_sum(count) / world_size``
        (:func:`~violin_lightning.models.audio_generator.ddp_counts`), so that DDP's average of the
        ranks' gradients is the gradient of the global masked mean, as one process at the same global
        batch computes it. None with one process (the plain masked mean)."""
        return ddp_counts(self)

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        losses = self.compute_losses(batch, generator=self.step_draws(batch), counts=self.loss_counts())
        bs = batch["motion"].shape[0]
        # Under DDP each rank's loss is world_size x its share of the global mean: the mean over the
        # ranks (sync_dist) is the global loss.
        sync = self._trainer is not None and int(self._trainer.world_size) > 1
        self.log("train/loss", losses["loss"], prog_bar=True, batch_size=bs, sync_dist=sync)
        self.log_dict({f"train/{k}": v for k, v in losses.items() if k != "loss"}, batch_size=bs, sync_dist=sync)
        self.log("train/lambda_ard", float(self.lambda_ard), batch_size=bs)
        return losses["loss"]

    # ------------------------------------------------------------------ sampling
    @fp32_sampling  # float32 even under bf16-mixed autocast (validation sampling under trainer=gpu)
    @torch.no_grad()
    def sample(
        self,
        mel: Tensor,
        performer: Tensor,
        prev: Tensor | None = None,
        prev_mask: Tensor | None = None,
        steps: int = 50,
        sampler: str = "ddim",
        eta: float = 0.0,
        generator: torch.Generator | Sequence[torch.Generator] | None = None,
        constraint: tuple[Tensor, Tensor] | None = None,
        mask: Tensor | None = None,
        progress: bool = False,
        *,
        chain: int = 0,
        chain_join: str = "impose",
        chain_lead: Tensor | None = None,
        on_step: Callable[[], None] | None = None,
        return_free: bool = False,
        guide: Tensor | None = None,
        guidance_weight: float = 1.0,
    ) -> Tensor | tuple[Tensor, Tensor]:
        """Generate motion ``[B, F, 77, 3]`` (violin-local, metres, denormalised) for the log-mel
        ``mel [B, F, n_mels]`` (not normalised) and ``performer [B]`` (indices). The one sampler:
        evaluation, validation, long-form generation (:mod:`violin_lightning.models.longform`) and
        the media callback all call it.

        ``prev [B, n_prev, 77, 3]`` (metres) with ``prev_mask [B, n_prev]`` is the clean prefix
        (None: no prefix). ``sampler``: "ddim" (``steps``, ``eta``) or "ddpm" (ancestral over M's T
        timesteps respaced to ``steps``; ``steps = T``: the full chain; ``eta`` unused).
        ``generator``: one ``torch.Generator``, or one per window (then each window's noise is its own
        stream and does not depend on the batch). ``constraint=(mask, value)``: ``value`` in metres
        (broadcastable to ``[B,F,77,3]``) imposed where the bool ``mask`` is True at every step
        (inpainting). ``chain = O > 0`` ties consecutive windows of the batch (EDGE): at every step
        window ``b``'s first ``O`` frames take window ``b−1``'s estimate of its last ``O`` frames, and
        its clean prefix is window ``b−1``'s estimate of the ``n_prev`` frames before those (``prev``
        and ``prev_mask`` then apply to window 0 only); ``chain_join="fuse"`` instead cross-fades both
        windows' estimates of the overlap into one at every step, and fuses window 0's first ``O`` frames
        with ``chain_lead [O, 77, 3]`` (metres; finished frames before the batch) when given
        (:class:`_WindowChain`). ``on_step`` is called once per network
        evaluation (progress). ``return_free``: also return the network's last prediction before
        anything was imposed. ``guide [B, F, 19]``: the guide stream (features and a presence flag; an M
        trained with ``guide_conditioning``), with classifier-free ``guidance_weight`` (1: the conditional
        prediction alone; w: ``x0_uncond + w (x0_cond - x0_uncond)``, two network calls a step). Runs in
        eval mode and restores the previous mode."""
        self.motion_normalizer.require_initialized("MotionDiffusionModule motion normaliser")
        self.mel_normalizer.require_initialized("MotionDiffusionModule mel normaliser")
        was_training = self.training
        self.eval()
        try:
            cond = self._sampling_conditions(mel, performer, prev, prev_mask, mask, guide, constraint)
            cond["chain_join"] = str(chain_join)
            cond["chain_lead"] = None if chain_lead is None else self.motion_normalizer.normalize(chain_lead.to(cond["mel"]))
            state: dict[str, Tensor] = {}
            model_fn = self._sampling_network(cond, int(chain), float(guidance_weight), on_step, state)
            x0 = self.diffusion.sample(
                model_fn, (*mel.shape[:2], skeleton.N_ROWS, 3), sampler=sampler, steps=steps, eta=eta,
                generator=generator, progress=progress, constraint=cond["constraint"], dtype=cond["dtype"],
            )  # fmt: skip
            norm = self.motion_normalizer
            if return_free:
                return norm.denormalize(x0), norm.denormalize(state["free"])
            return norm.denormalize(x0)
        finally:
            self.train(was_training)

    def _sampling_conditions(
        self,
        mel: Tensor,
        performer: Tensor,
        prev: Tensor | None,
        prev_mask: Tensor | None,
        mask: Tensor | None,
        guide: Tensor | None,
        constraint: tuple[Tensor, Tensor] | None,
    ) -> dict[str, Any]:
        """The conditions of one :meth:`sample` call on M's device and dtype, normalised: ``mel``,
        ``performer`` (checked), ``prev``, ``prev_mask``, ``mask``, ``guide`` (None unless M reads a guide),
        the encoded context ``ctx``, the ``constraint`` ``(mask, normalised value)`` or None, and ``dtype``."""
        dev, dtype = self.net.out.weight.device, self.net.out.weight.dtype
        norm = self.motion_normalizer
        c: dict[str, Any] = {"dtype": dtype, "mel": self.mel_normalizer.normalize(mel.to(dev, dtype))}
        c["performer"] = performer.to(dev)
        self.net.check_performer(c["performer"])
        c["prev"] = None if prev is None else norm.normalize(prev.to(dev, dtype))
        c["prev_mask"] = None if prev_mask is None else prev_mask.to(dev).bool()
        c["mask"] = None if mask is None else mask.to(dev)
        c["guide"] = None if guide is None or not self.net.guide_dim else guide.to(dev, dtype)
        c["ctx"] = self.net.encode_context(c["mel"], c["prev"], c["prev_mask"], c["mask"], c["guide"])
        c["constraint"] = None
        if constraint is not None:
            cmask, cval = constraint
            cval = cval.to(dev, dtype)
            cval = cval.expand(*mel.shape[:2], skeleton.N_ROWS, 3) if cval.dim() == 4 else cval
            c["constraint"] = (cmask.to(dev), norm.normalize(cval))
        return c

    def _sampling_network(
        self, c: dict[str, Any], chain: int, guidance_weight: float, on_step: Callable[[], None] | None, state: dict
    ) -> Callable[[Tensor, Tensor], Tensor]:
        """The network of one :meth:`sample` call, ``(x_t, t) -> x0``, on the conditions ``c`` of
        :meth:`_sampling_conditions`: classifier-free guidance, the constraint and the window chain applied.
        It leaves its last estimate in ``state["x0"]`` and the estimate before anything was imposed in
        ``state["free"]``."""
        net, performer, cons, w = self.net, c["performer"], c["constraint"], guidance_weight
        B, Fr = c["mel"].shape[:2]
        join = {"join": c.get("chain_join", "impose"), "lead": c.get("chain_lead")}
        tie = _WindowChain(chain, B, Fr, net, c["ctx"], c["prev"], c["prev_mask"], **join)
        tie_u = None
        if c["guide"] is not None and w != 1.0:
            ctx_u = net.encode_context(c["mel"], c["prev"], c["prev_mask"], c["mask"])
            tie_u = _WindowChain(chain, B, Fr, net, ctx_u, c["prev"], c["prev_mask"], **join)

        def model_fn(xt: Tensor, t: Tensor) -> Tensor:
            cond = net.condition(t, performer)
            x0 = net.denoise(xt, t, cond, tie.context(state.get("x0")))
            if tie_u is not None:
                x0_u = net.denoise(xt, t, cond, tie_u.context(state.get("x0")))
                x0 = x0_u + w * (x0 - x0_u)
            state["free"] = x0
            if cons is not None:  # imposed here too, so that the chain and the prefixes see it
                x0 = torch.where(cons[0], cons[1], x0)
            state["x0"] = x0 = tie.impose(x0)
            if on_step is not None:
                on_step()
            return x0

        return model_fn

    # ------------------------------------------------------------------ evaluation
    def set_judge(self, judge: nn.Module | None) -> None:
        """Borrow a second A (another seed) that scores ``ard_judge`` in validation and test; like A it
        is never a submodule, a state or in M's checkpoints."""
        if judge is not None:
            judge.eval()
            for p in judge.parameters():
                p.requires_grad_(False)
        object.__setattr__(self, "_judge", judge)

    def sampling_evaluations(self, sampler: str, steps: int) -> int:
        """Network evaluations of one :meth:`sample` call (a progress bar's unit)."""
        return self.diffusion.evaluations(sampler, steps)

    def _global_eval_batch(self, batch_idx: int) -> int:
        """The batch's number in the whole split: the data module deals evaluation batches out to the
        ranks round-robin (rank ``r`` gets ``r, r + world_size, ...``), so rank ``r``'s ``batch_idx``
        is batch ``batch_idx * world_size + r``."""
        tr = self._trainer
        if tr is None or int(tr.world_size) <= 1:
            return int(batch_idx)
        return int(batch_idx) * int(tr.world_size) + int(tr.global_rank)

    def _eval_step(self, batch: dict, batch_idx: int, stage: str) -> None:
        hp = self.hparams
        bs = batch["motion"].shape[0]
        batch_idx = self._global_eval_batch(batch_idx)  # the noise and the sampled batches as in one process
        g = torch.Generator().manual_seed(hp.val_seed + batch_idx)
        losses = self.compute_losses(batch, generator=g, lambda_ard=0.0)
        loss_metric = self.val_loss_pose if stage == "val" else self.test_loss_pose
        mask = batch.get("mask")
        n_valid = bs * batch["motion"].shape[1] if mask is None else mask.sum()
        loss_metric.update(losses["loss_pose"], weight=torch.as_tensor(n_valid, dtype=torch.float32))
        self.log(f"{stage}/loss_pose", loss_metric, batch_size=bs, on_step=False, on_epoch=True)
        if stage == "val" and batch_idx >= hp.val_sample_batches:
            return
        cfg = {"sampler": "ddim", "steps": hp.val_sampler_steps, "eta": 0.0, "seed": hp.val_seed}
        cfg = cfg if stage == "val" else self.test_sampling
        index = batch.get("index")
        index = torch.arange(batch_idx * bs, (batch_idx + 1) * bs) if index is None else index
        t0 = time.perf_counter()
        guidance = self.guidance if stage == "test" else None
        notes = guides = cons = None
        if guidance is not None:  # the guide is read from the batch's audio (or, as the upper bound, its MIDI)
            guides, notes = guidance.batch_guides(batch)
            cons = guidance.constraint(guides, batch["motion"]) if guidance.mode == "constrain" else None
        feats = guidance.features(guides, batch["motion"]) if guidance is not None and hp.guide_conditioning else None
        pred = self.sample(
            batch["mel"], batch["performer"], batch.get("prev"), batch.get("prev_mask"), steps=int(cfg["steps"]),
            sampler=str(cfg["sampler"]), eta=float(cfg["eta"]), mask=mask,
            generator=window_generators(int(cfg["seed"]), index.tolist()), constraint=cons, guide=feats,
            guidance_weight=guidance.weight if guidance is not None else 1.0,
        )  # fmt: skip
        if guidance is not None and guidance.mode == "snap":
            pred = guidance.snap(pred, guides)
        pred = self._post_process(pred, cfg, mask, cons, guidance, guides)
        self._sample_seconds += time.perf_counter() - t0
        scorer = self.val_scorer if stage == "val" else self.test_scorer
        a = self._audio_generator if self._audio_generator is not None or not hp.compute_ard else self._require_a()
        scorer.update(pred, batch, a=a, judge=self._judge, guide_notes=notes if guidance and guidance.source != "midi" else None)

    @staticmethod
    def _post_process(pred: Tensor, cfg: dict, mask: Tensor, cons, guidance, guides) -> Tensor:
        """The sampled windows after the optional post-filter (``cfg["smooth"]``, a Gaussian of that many
        frames, :func:`~violin_lightning.models.smoothing.smooth_motion`) and skeleton pass
        (``cfg["skeleton"]``); the rows the guide set stay where it set them."""
        sigma, skel = float(cfg.get("smooth", 0.0) or 0.0), cfg.get("skeleton", "raw")
        if sigma <= 0 and skel == "raw":
            return pred
        pinned = cons if cons is not None or guidance is None else guidance.constraint(guides, pred, rows="hands")
        pinned = None if pinned is None else pinned[0]
        if sigma > 0:
            pred = smooth_motion(pred, sigma, pinned, mask)
        return pred if skel == "raw" else fit_skeleton(pred, skel, pinned)

    def _log_scores(self, stage: str) -> None:
        scorer = self.val_scorer if stage == "val" else self.test_scorer
        values = scorer.compute()
        scorer.reset()
        for k, v in values.items():
            self.log(f"{stage}/{k}", v, prog_bar=k == "oracle_note_f1" and stage == "val")

    def on_validation_epoch_end(self) -> None:
        self._log_scores("val")

    def on_test_epoch_start(self) -> None:
        self._sample_seconds = 0.0

    def on_test_epoch_end(self) -> None:
        self._log_scores("test")

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "val")

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "test")

    # ------------------------------------------------------------------ optimizer
    def configure_optimizers(self):
        hp = self.hparams
        return adamw_with_warmup(self.parameters(), hp.lr, hp.weight_decay, hp.warmup_steps, hp.adam_betas)

    # ------------------------------------------------------------------ checkpoints
    @staticmethod
    def _strip_a(state: dict | None) -> None:
        if state is None:
            return
        for k in [k for k in state if k.startswith(_A_PREFIXES)]:
            del state[k]

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # EMAWeightAveraging's own on_save_checkpoint runs first and may have moved the live
        # weights to "current_model_state"; strip A from both.
        self._strip_a(checkpoint.get("state_dict"))
        self._strip_a(checkpoint.get("current_model_state"))
        checkpoint[A_REF_KEY] = {"path": self.hparams.a_checkpoint, "sha256": self.hparams.a_sha256}
        checkpoint[GUIDE_REF_KEY] = self.training_guide_source()
        if not bool(self.motion_normalizer.initialized):
            warnings.warn(
                "MotionDiffusionModule: saving a checkpoint without normalisation statistics", stacklevel=2
            )

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Drop any stray A keys; compare the A recorded in the checkpoint with the one in use.

        On a resumed fit A has already been loaded in ``setup`` (which runs before the checkpoint
        is restored); a different file than the one the checkpoint was trained with is refused."""
        self._strip_a(checkpoint.get("state_dict"))
        self._strip_a(checkpoint.get("current_model_state"))
        ref = checkpoint.get(A_REF_KEY) or {}
        ref_sha, cur = ref.get("sha256"), self.hparams.a_sha256
        if ref_sha and cur and ref_sha != cur:
            msg = (
                f"the checkpoint was trained against A with sha256 {ref_sha[:12]}… ({ref.get('path')}) but "
                f"the A in use ({self.hparams.a_checkpoint}) has sha256 {cur[:12]}…"
            )
            fitting = self._trainer is not None and self._trainer.state.fn == "fit"
            if fitting:
                raise ValueError(f"MotionDiffusionModule: {msg}; resume with the original A file")
            warnings.warn(f"MotionDiffusionModule: {msg}", stacklevel=2)
        elif ref_sha and cur is None:
            self.hparams.a_sha256 = ref_sha
        if ref.get("path") and self.hparams.a_checkpoint is None:
            self.hparams.a_checkpoint = ref["path"]
