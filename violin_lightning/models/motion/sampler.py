"""M's sampler: the conditions of one call, the network it hands the diffusion process (classifier-free guidance,
the inpainting constraint and the window chain applied), the post-processing of evaluation samples, and the
sampling of one evaluation batch. :meth:`~violin_lightning.models.motion.module.MotionDiffusionModule.sample` is
the one entry point; long-form generation (:mod:`violin_lightning.models.motion.longform`) builds on it.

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
with ``set_judge``), the oracle's measures ``val/oracle_*`` and ``val/bowing_f1`` (when
``oracle_measures``); ``test/*`` the same, plus the per-group L1, DTW and Jerk.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

from violin_lightning import skeleton
from violin_lightning.models.motion.longform import raised_cosine
from violin_lightning.models.motion.net import MotionFusionNet
from violin_lightning.models.rigid import fit_skeleton
from violin_lightning.models.smoothing import smooth_motion
from violin_lightning.seeding import window_generators

#: How :meth:`~violin_lightning.models.motion.module.MotionDiffusionModule.sample`'s window chain joins overlapping
#: windows (``chain_join``).
CHAIN_JOINS = ("fuse", "impose")


class WindowChain:
    """The chain of :meth:`~violin_lightning.models.motion.module.MotionDiffusionModule.sample` (``chain = O`` frames,
    windows of ``W``): window ``b``'s clean prefix is window ``b−1``'s current estimate of the ``n_prev`` frames before
    their overlap (``context``), and the overlap is joined at every step (``impose``):

    * ``join="impose"`` (EDGE's replacement): window ``b``'s first ``O`` frames are window ``b−1``'s
      last ``O``. Window ``b−1`` never sees window ``b``, and window ``b`` changes course where the
      imposed frames end.
    * ``join="fuse"``: both windows' estimates of the overlap become one cross-fade of them
      (:func:`~violin_lightning.models.motion.longform.raised_cosine`, from window ``b−1``'s to window ``b``'s), so each
      window continues into the other's frames and the change of source is spread over the overlap. ``lead [O, 77, 3]``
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


def sample(
    m, mel: Tensor, performer: Tensor, prev: Tensor | None = None, prev_mask: Tensor | None = None, steps: int = 50,
    sampler: str = "ddim", eta: float = 0.0, generator: torch.Generator | Sequence[torch.Generator] | None = None,
    constraint: tuple[Tensor, Tensor] | None = None, mask: Tensor | None = None, progress: bool = False, *,
    chain: int = 0, chain_join: str = "impose", chain_lead: Tensor | None = None,
    on_step: Callable[[], None] | None = None, return_free: bool = False, guide: Tensor | None = None,
    guidance_weight: float = 1.0,
) -> Tensor | tuple[Tensor, Tensor]:  # fmt: skip
    """The body of :meth:`~violin_lightning.models.motion.module.MotionDiffusionModule.sample` on M ``m`` (call
    that method, which runs this without gradients and in float32): motion ``[B, F, 77, 3]`` (violin-local,
    metres, denormalised) for the log-mel ``mel [B, F, n_mels]`` (not normalised) and ``performer [B]``.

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
    (:class:`~violin_lightning.models.motion.sampler.WindowChain`). ``on_step`` is called once per network
    evaluation (progress). ``return_free``: also return the network's last prediction before
    anything was imposed. ``guide [B, F, 19]``: the guide stream (features and a presence flag; an M
    trained with ``guide_conditioning``), with classifier-free ``guidance_weight`` (1: the conditional
    prediction alone; w: ``x0_uncond + w (x0_cond - x0_uncond)``, two network calls a step). Runs in
    eval mode and restores the previous mode."""
    m.motion_normalizer.require_initialized("MotionDiffusionModule motion normaliser")
    m.mel_normalizer.require_initialized("MotionDiffusionModule mel normaliser")
    was_training = m.training
    m.eval()
    try:
        cond = sampling_conditions(m, mel, performer, prev, prev_mask, mask, guide, constraint)
        cond["chain_join"] = str(chain_join)
        cond["chain_lead"] = None if chain_lead is None else m.motion_normalizer.normalize(chain_lead.to(cond["mel"]))
        state: dict[str, Tensor] = {}
        model_fn = sampling_network(m, cond, int(chain), float(guidance_weight), on_step, state)
        x0 = m.diffusion.sample(
            model_fn, (*mel.shape[:2], skeleton.N_ROWS, 3), sampler=sampler, steps=steps, eta=eta,
            generator=generator, progress=progress, constraint=cond["constraint"], dtype=cond["dtype"],
        )  # fmt: skip
        norm = m.motion_normalizer
        if return_free:
            return norm.denormalize(x0), norm.denormalize(state["free"])
        return norm.denormalize(x0)
    finally:
        m.train(was_training)


def sampling_conditions(
    m, mel: Tensor, performer: Tensor, prev: Tensor | None, prev_mask: Tensor | None, mask: Tensor | None,
    guide: Tensor | None, constraint: tuple[Tensor, Tensor] | None,
) -> dict[str, Any]:  # fmt: skip
    """The conditions of one :func:`sample` call on M's device and dtype, normalised: ``mel``,
    ``performer`` (checked), ``prev``, ``prev_mask``, ``mask``, ``guide`` (None unless M reads a guide),
    the encoded context ``ctx``, the ``constraint`` ``(mask, normalised value)`` or None, and ``dtype``."""
    dev, dtype = m.net.out.weight.device, m.net.out.weight.dtype
    norm = m.motion_normalizer
    c: dict[str, Any] = {"dtype": dtype, "mel": m.mel_normalizer.normalize(mel.to(dev, dtype))}
    c["performer"] = performer.to(dev)
    m.net.check_performer(c["performer"])
    c["prev"] = None if prev is None else norm.normalize(prev.to(dev, dtype))
    c["prev_mask"] = None if prev_mask is None else prev_mask.to(dev).bool()
    c["mask"] = None if mask is None else mask.to(dev)
    c["guide"] = None if guide is None or not m.net.guide_dim else guide.to(dev, dtype)
    c["ctx"] = m.net.encode_context(c["mel"], c["prev"], c["prev_mask"], c["mask"], c["guide"])
    c["constraint"] = None
    if constraint is not None:
        cmask, cval = constraint
        cval = cval.to(dev, dtype)
        cval = cval.expand(*mel.shape[:2], skeleton.N_ROWS, 3) if cval.dim() == 4 else cval
        c["constraint"] = (cmask.to(dev), norm.normalize(cval))
    return c


def sampling_network(
    m, c: dict[str, Any], chain: int, guidance_weight: float, on_step: Callable[[], None] | None, state: dict
) -> Callable[[Tensor, Tensor], Tensor]:
    """The network of one :func:`sample` call, ``(x_t, t) -> x0``, on the conditions ``c`` of
    :func:`sampling_conditions`: classifier-free guidance, the constraint and the window chain applied.
    It leaves its last estimate in ``state["x0"]`` and the estimate before anything was imposed in
    ``state["free"]``."""
    net, performer, cons, w = m.net, c["performer"], c["constraint"], guidance_weight
    B, Fr = c["mel"].shape[:2]
    join = {"join": c.get("chain_join", "impose"), "lead": c.get("chain_lead")}
    tie = WindowChain(chain, B, Fr, net, c["ctx"], c["prev"], c["prev_mask"], **join)
    tie_u = None
    if c["guide"] is not None and w != 1.0:
        ctx_u = net.encode_context(c["mel"], c["prev"], c["prev_mask"], c["mask"])
        tie_u = WindowChain(chain, B, Fr, net, ctx_u, c["prev"], c["prev_mask"], **join)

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


def post_process(pred: Tensor, cfg: dict, mask: Tensor, cons, guidance, guides) -> Tensor:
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


def sample_batch(m, batch: dict, batch_idx: int, cfg: dict, guidance) -> tuple[Tensor, Any]:
    """The sampled (and post-processed) motion of one evaluation batch, number ``batch_idx`` of the whole split,
    with the sampling settings ``cfg`` (sampler, steps, eta, seed; smooth, skeleton) and, when ``guidance`` is
    given, its guide read from the batch; each window's noise is seeded by ``(seed, window index)``. Returns
    ``(motion, the guide's notes or None)``."""
    bs = batch["motion"].shape[0]
    mask = batch.get("mask")
    index = batch.get("index")
    index = torch.arange(batch_idx * bs, (batch_idx + 1) * bs) if index is None else index
    notes = guides = cons = None
    if guidance is not None:  # the guide is read from the batch's audio (or, as the upper bound, its MIDI)
        guides, notes = guidance.batch_guides(batch)
        cons = guidance.constraint(guides, batch["motion"]) if guidance.mode == "constrain" else None
    feats = guidance.features(guides,
                              batch["motion"]) if guidance is not None and m.hparams.guide_conditioning else None
    pred = m.sample(
        batch["mel"], batch["performer"], batch.get("prev"), batch.get("prev_mask"), steps=int(cfg["steps"]),
        sampler=str(cfg["sampler"]), eta=float(cfg["eta"]), mask=mask,
        generator=window_generators(int(cfg["seed"]), index.tolist()), constraint=cons, guide=feats,
        guidance_weight=guidance.weight if guidance is not None else 1.0,
    )  # fmt: skip
    if guidance is not None and guidance.mode == "snap":
        pred = guidance.snap(pred, guides)
    return post_process(pred, cfg, mask, cons, guidance, guides), notes
