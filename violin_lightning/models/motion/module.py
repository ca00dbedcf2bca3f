"""M, the motion generator: an x0-predicting DDPM over violin-local motion, trained with the dual loss.

The LightningModule orchestrates; the parts live beside it:

* :mod:`~violin_lightning.models.motion.net`: the network (:class:`MotionFusionNet`);
* :mod:`~violin_lightning.models.motion.losses`: the loss terms and a training step's random draws;
* :mod:`~violin_lightning.models.motion.sampler`: the one sampler's conditions, network, window chain and
  the sampling of evaluation batches; :mod:`~violin_lightning.models.motion.longform` builds whole takes on it;
* :mod:`~violin_lightning.models.motion.borrowed`: A and the judge A, borrowed, never submodules;
* :mod:`violin_lightning.models.diffusion`: the noise schedule and the DDPM/DDIM samplers on any ``model_fn``.

**Statistics.** ``motion_normalizer [77,3]`` and ``mel_normalizer [n_mels]`` are set from
``trainer.datamodule.stats`` at fit start and saved in M's checkpoint, so generation needs no dataset.

**EMA.** Add ``lightning.pytorch.callbacks.EMAWeightAveraging`` as a callback: it swaps the averaged
weights into M at ``on_validation_epoch_start`` (before any ``validation_step``) and back at
``on_validation_epoch_end``, so the validation samples below come from the EMA weights; checkpoints
hold the EMA weights in ``state_dict`` (the live ones in ``current_model_state``), so
:func:`violin_lightning.checkpoints.load_m` gets the EMA model. Use ``use_buffers=False`` so that the
buffers (statistics, schedule) are copied, not averaged.

**Validation and test** sample and score windows as :mod:`~violin_lightning.models.motion.sampler` says.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import lightning as L
import torch
from torch import Tensor
from torchmetrics import MeanMetric

from violin_lightning import skeleton
from violin_lightning.data.guide import N_FEATURES as GUIDE_FEATURES
from violin_lightning.metrics.functional import REPORT_GROUPS
from violin_lightning.metrics.scorer import MotionScorer
from violin_lightning.models.components.compute import compile_trunk, fp32_sampling
from violin_lightning.models.components.ddp import ddp_counts, global_eval_batch
from violin_lightning.models.components.hparams import data_mismatches, float_list, optional, plain_hparams
from violin_lightning.models.components.normalizer import Normalizer
from violin_lightning.models.components.optim import adamw_with_warmup
from violin_lightning.models.diffusion import GaussianDiffusion
from violin_lightning.models.motion import losses
from violin_lightning.models.motion import sampler as sampling
from violin_lightning.models.motion.borrowed import BorrowsAudioGenerator
from violin_lightning.models.motion.losses import ARD_WEIGHTINGS, Counts, GlobalBatchDraws, parse_loss_weights
from violin_lightning.models.motion.net import MotionFusionNet

#: Key of the training guide's description in M's checkpoints.
GUIDE_REF_KEY = "training_guide"


#: The type of each of M's hyperparameters (:func:`plain_hparams`), in the order of its arguments.
_HPARAM_KINDS = dict(
    d_model=int, n_heads=int, d_ff=int, n_enc=int, n_dec=int, dropout=float, norm_first=bool, positions=str,
    max_len=int, n_performers=int, n_prev=int, n_mels=int, fps=float, pitch_min=int,
    pitch_max=int, timesteps=int, schedule=str, linear_start=float, linear_end=float, lambda_ard=float,
    ard_weighting=str, ard_gamma=float, loss_weights=parse_loss_weights, a_checkpoint=optional(str),
    a_sha256=optional(str), compute_ard=bool, lr=float, weight_decay=float,
    warmup_steps=int, adam_betas=float_list, val_sample_batches=int, val_sampler_steps=int, val_seed=int,
    oracle_measures=bool, noise_seed=optional(int), guide_conditioning=bool, guide_dropout=float,
    guide_jitter=float, compile=bool,
)  # fmt: skip


class MotionDiffusionModule(BorrowsAudioGenerator, L.LightningModule):
    """M: x0-predicting DDPM with ``L_pose + λ_ARD · L_ARD`` through a frozen A.

    The arguments are the keys of ``conf/model/m.yaml`` and its net, diffusion and loss nodes (the comments there
    say what each does): the trunk (``d_model`` ... ``max_len``, the net node:
    :class:`~violin_lightning.models.motion.net.MotionFusionNet`), the data layout M is trained on
    (``n_performers``, ``n_prev``, ``n_mels``, ``fps``, ``pitch_min``, ``pitch_max``; checked against the data
    module and A at fit start, stored for generation), the noise schedule (``timesteps``, ``schedule``,
    ``linear_start``, ``linear_end``, the diffusion node: :class:`GaussianDiffusion`), the loss node's named terms
    and their weights (``loss_weights``, :mod:`~violin_lightning.models.motion.losses`; ``lambda_ard`` is the
    initial λ_ARD, a plain attribute afterwards that a callback may change; ``ard_weighting``, ``ard_gamma``), A
    (``a_checkpoint``, ``a_sha256``, ``compute_ard``: :mod:`~violin_lightning.models.motion.borrowed`), AdamW with
    linear warm-up (``lr``, ``weight_decay``, ``warmup_steps``, ``adam_betas``), validation sampling
    (``val_sample_batches`` batches at DDIM-``val_sampler_steps``, noise seeded by ``val_seed``;
    ``oracle_measures``), the seed of each training step's draws (``noise_seed``: by ``(noise_seed, global_step)``
    for the whole global batch, so that a resume continues exactly and DDP draws what one process draws; None: the
    global RNG) and ``compile``.
    """

    def __init__(
        self, d_model: int = 512, n_heads: int = 8, d_ff: int = 1024, n_enc: int = 5, n_dec: int = 4,
        dropout: float = 0.1, norm_first: bool = True, positions: str = "sinusoidal", max_len: int = 2048,
        n_performers: int = 6, n_prev: int = 4, n_mels: int = 128, fps: float = 60.0, pitch_min: int = 55,
        pitch_max: int = 102, timesteps: int = 1000, schedule: str = "cosine", linear_start: float = 1e-4,
        linear_end: float = 2e-2, lambda_ard: float = 0.0, ard_weighting: str = "none", ard_gamma: float = 1.0,
        loss_weights: Mapping[str, float] | None = None, a_checkpoint: str | None = None, a_sha256: str | None = None,
        compute_ard: bool = True, lr: float = 1e-4, weight_decay: float = 0.01, warmup_steps: int = 1000,
        adam_betas: Sequence[float] = (0.9, 0.999), val_sample_batches: int = 1, val_sampler_steps: int = 50,
        val_seed: int = 0, oracle_measures: bool = True, noise_seed: int | None = 0,
        guide_conditioning: bool = False, guide_dropout: float = 0.3, guide_jitter: float = 0.0,
        compile: bool = False,
    ) -> None:  # fmt: skip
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

    # ------------------------------------------------------------------ A and the data
    @property
    def phase(self) -> int:
        """1 while ``lambda_ard == 0`` (L_pose only), 2 while ``lambda_ard > 0`` (L_dual)."""
        return 2 if self.lambda_ard > 0 else 1

    def layout(self) -> dict:
        """``skeleton.layout()`` plus ``pitch_min``, ``pitch_max`` and ``fps`` of M's data."""
        lay = skeleton.layout()
        lay.update(pitch_min=self.pitch_min, pitch_max=self.pitch_max, fps=self.fps)
        return lay

    # ------------------------------------------------------------------ fit start
    def set_stats(self, stats: dict) -> None:
        """Set the normalisers from ``{"motion_mean" [77,3], "motion_std", "mel_mean" [n_mels], "mel_std"}``."""
        self.motion_normalizer.set_stats(stats["motion_mean"], stats["motion_std"])
        self.mel_normalizer.set_stats(stats["mel_mean"], stats["mel_std"])

    def setup(self, stage: str) -> None:
        """At fit start: copy the statistics from ``trainer.datamodule.stats``, check the data layout,
        and load and check A when it is needed (see the module docstring). Every stage: ``model.compile``."""
        self.apply_compile()
        if stage != "fit":
            return
        dm = getattr(self.trainer, "datamodule", None)
        if dm is not None:
            check_datamodule(self.hparams, dm)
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

    # ------------------------------------------------------------------ losses
    def compute_losses(
        self, batch: dict, t: Tensor | None = None, noise: Tensor | None = None,
        generator: torch.Generator | GlobalBatchDraws | None = None, lambda_ard: float | None = None,
        counts: Counts = None,
    ) -> dict[str, Tensor]:  # fmt: skip
        """Loss terms of one batch (:func:`~violin_lightning.models.motion.losses.compute_losses`): ``loss_pose``,
        ``loss`` and, when computed, ``loss_ard``, ``loss_motion_velocity``, ``loss_acceleration``, ``loss_bone``,
        ``loss_foot``, ``loss_contact``, ``loss_bow_contact``; all scalar tensors."""
        return losses.compute_losses(self, batch, t, noise, generator, lambda_ard, counts)

    def training_guide_source(self) -> str:
        """Which guide M was trained with (stored in its checkpoints): none (the paper's M, whatever guides
        its sampling later), or each take's own guide from the prepared cache."""
        return losses.training_guide_source(self)

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        # Under DDP each masked mean divides by the all-reduced count over the world size (ddp_counts), and the
        # step's draws are those of the global batch (losses.step_draws).
        out = self.compute_losses(batch, generator=losses.step_draws(self, batch), counts=ddp_counts(self))
        bs = batch["motion"].shape[0]
        # Under DDP each rank's loss is world_size x its share of the global mean: the mean over the
        # ranks (sync_dist) is the global loss.
        sync = self._trainer is not None and int(self._trainer.world_size) > 1
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=bs, sync_dist=sync)
        self.log_dict({f"train/{k}": v for k, v in out.items() if k != "loss"}, batch_size=bs, sync_dist=sync)
        self.log("train/lambda_ard", float(self.lambda_ard), batch_size=bs)
        return out["loss"]

    # ------------------------------------------------------------------ sampling
    @fp32_sampling  # float32 even under bf16-mixed autocast (validation sampling under trainer=gpu)
    @torch.no_grad()
    def sample(
        self, mel: Tensor, performer: Tensor, prev: Tensor | None = None, prev_mask: Tensor | None = None,
        steps: int = 50, sampler: str = "ddim", eta: float = 0.0,
        generator: torch.Generator | Sequence[torch.Generator] | None = None,
        constraint: tuple[Tensor, Tensor] | None = None, mask: Tensor | None = None, progress: bool = False, *,
        chain: int = 0, chain_join: str = "impose", chain_lead: Tensor | None = None,
        on_step: Callable[[], None] | None = None, return_free: bool = False, guide: Tensor | None = None,
        guidance_weight: float = 1.0,
    ) -> Tensor | tuple[Tensor, Tensor]:  # fmt: skip
        """Generate motion ``[B, F, 77, 3]`` (violin-local, metres, denormalised) for the log-mel
        ``mel [B, F, n_mels]`` (not normalised) and ``performer [B]`` (indices). The one sampler: evaluation,
        validation, long-form generation (:mod:`violin_lightning.models.motion.longform`) and the media callback
        all call it. The arguments (prefix, sampler, per-window generators, inpainting constraint, window chain,
        guide stream): :func:`violin_lightning.models.motion.sampler.sample`. Runs in eval mode, without
        gradients, in float32, and restores the previous mode."""
        return sampling.sample(self, mel, performer, prev, prev_mask, steps, sampler, eta, generator, constraint, mask,
                               progress, chain=chain, chain_join=chain_join, chain_lead=chain_lead, on_step=on_step,
                               return_free=return_free, guide=guide, guidance_weight=guidance_weight)  # fmt: skip

    # ------------------------------------------------------------------ evaluation
    def sampling_evaluations(self, sampler: str, steps: int) -> int:
        """Network evaluations of one :meth:`sample` call (a progress bar's unit)."""
        return self.diffusion.evaluations(sampler, steps)

    def _eval_step(self, batch: dict, batch_idx: int, stage: str) -> None:
        hp = self.hparams
        bs = batch["motion"].shape[0]
        batch_idx = global_eval_batch(self._trainer, batch_idx)  # the noise and the sampled batches as in one process
        g = torch.Generator().manual_seed(hp.val_seed + batch_idx)
        out = self.compute_losses(batch, generator=g, lambda_ard=0.0)
        loss_metric = self.val_loss_pose if stage == "val" else self.test_loss_pose
        mask = batch.get("mask")
        n_valid = bs * batch["motion"].shape[1] if mask is None else mask.sum()
        loss_metric.update(out["loss_pose"], weight=torch.as_tensor(n_valid, dtype=torch.float32))
        self.log(f"{stage}/loss_pose", loss_metric, batch_size=bs, on_step=False, on_epoch=True)
        if stage == "val" and batch_idx >= hp.val_sample_batches:
            return
        cfg = {"sampler": "ddim", "steps": hp.val_sampler_steps, "eta": 0.0, "seed": hp.val_seed}
        cfg = cfg if stage == "val" else self.test_sampling
        t0 = time.perf_counter()
        guidance = self.guidance if stage == "test" else None
        pred, notes = sampling.sample_batch(self, batch, batch_idx, cfg, guidance)
        self._sample_seconds += time.perf_counter() - t0
        scorer = self.val_scorer if stage == "val" else self.test_scorer
        a = self._audio_generator if self._audio_generator is not None or not hp.compute_ard else self._require_a()
        scorer.update(pred, batch, a=a, judge=self._judge,
                      guide_notes=notes if guidance and guidance.source != "midi" else None)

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


    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.save_a_reference(checkpoint)  # A's keys stripped, its path and sha256 recorded
        checkpoint[GUIDE_REF_KEY] = self.training_guide_source()
        if not bool(self.motion_normalizer.initialized):
            warnings.warn("MotionDiffusionModule: saving a checkpoint without normalisation statistics", stacklevel=2)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.load_a_reference(checkpoint)  # A's keys dropped; the recorded A compared with the one in use


def check_datamodule(hp, dm: Any) -> None:
    """A ``ValueError`` naming each setting where the data module ``dm`` does not match M's hyperparameters
    ``hp`` (fps, pitch range, prefix, mel bins, performers)."""
    problems = data_mismatches(hp, dm, ("fps", "pitch_min", "pitch_max", "n_prev", "n_mels"))
    try:
        n_perf = dm.n_performers
    except (AttributeError, RuntimeError):
        n_perf = None
    if n_perf is not None and int(n_perf) > hp.n_performers:
        problems.append(f"the data module has {n_perf} performers but model.n_performers is {hp.n_performers}")
    if problems:
        raise ValueError("MotionDiffusionModule: the data does not match M: " + "; ".join(problems))
