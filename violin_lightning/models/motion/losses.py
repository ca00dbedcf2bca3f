"""M's loss terms and the random draws of a training step.

All masked by ``batch["mask"]``:

* ``loss_pose`` = mean over valid frames and the 231 coordinates of ``(x0_hat - x0)²`` in M's normalised
  space (the simplified ELBO, ``docs/paper.md``).
* ``loss_ard`` = mean over valid frames of ``w_t · ||MIDI - A(denorm(x0_hat))||²`` over the 3·P vector;
  ``w_t = 1`` (``ard_weighting="none"``) or ``alpha_bar_t ** ard_gamma`` (``"alpha_bar"``: x0_hat is blurry at
  high noise). x0_hat is denormalised with M's statistics; A renormalises with its own. A is frozen; the
  gradient flows through A into M. Only computed while ``lambda_ard > 0``.
* ``loss_motion_velocity`` / ``loss_acceleration`` = masked MSE of first / second differences along time
  (normalised space); only computed when their weights are > 0 (default 0, the paper's setting).
* ``loss_contact`` / ``loss_bow_contact`` (guided training, beyond the paper; ELGAR's HICL and BICL):
  :func:`contact_losses` against the training guide of the batch (default 0, off).
* ``loss_bone`` (beyond the paper; default off): :func:`bone_loss`, each bone's length in M's x0 estimate
  against its length in the take.
* ``loss_foot`` (beyond the paper; default off): :func:`foot_velocity_loss`, the feet's velocity in the
  performer's pelvis frame in M's x0 estimate against the take's.
* ``loss`` = ``loss_pose + lambda_ard · loss_ard + Σ w_name · loss_name`` over the named terms of
  ``loss_weights`` (:data:`LOSS_TERMS`, ``conf/model/loss/``'s ``loss_weights`` node; a weight of 0 leaves the
  term out).

Under DDP every masked mean divides by the all-reduced count of valid elements over the world size
(:func:`~violin_lightning.models.components.ddp.ddp_counts`), so that DDP's averaged gradient is the global
masked mean's, and the step's timesteps, noise and guide draws are drawn for the whole global batch
(:func:`step_draws`): the ranks train what one process trains at the same global batch (``docs/design.md``,
"The global batch and DDP").

**The guide as a condition** (``guide_conditioning``, beyond the paper; default off): in training the take's
own guide (from the prepared cache) is dropped for a ``guide_dropout`` share of the windows (classifier-free:
one M with and without a guide) and shifted by up to ``guide_jitter`` frames (:func:`training_guide`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from violin_lightning import skeleton
from violin_lightning.models.motion.net import N_COORDS

#: How the ARD term may weight each sample by its timestep.
ARD_WEIGHTINGS = ("none", "alpha_bar")
#: The named loss terms beyond L_pose and L_ARD, each weighted by ``loss_weights[name]`` (0: off, the paper's M).
LOSS_TERMS = ("motion_velocity", "acceleration", "bone", "foot", "contact", "bow_contact")


def parse_loss_weights(weights) -> dict[str, float]:
    """``{term: weight}`` for every name of :data:`LOSS_TERMS` (a term not given weighs 0), as plain floats; an
    unknown name or a weight that is not a finite number >= 0 is a ``ValueError`` naming it."""
    given = dict(weights or {})
    unknown = sorted(set(given) - set(LOSS_TERMS))
    if unknown:
        raise ValueError(f"loss_weights: unknown loss term(s) {unknown} (the terms: {', '.join(LOSS_TERMS)})")
    out = {}
    for name in LOSS_TERMS:
        w = given.get(name, 0.0)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= float(w) < float("inf"):
            raise ValueError(f"loss_weights.{name} must be a finite number >= 0, got {w!r}")
        out[name] = float(w)
    return out

#: Maps a micro-batch's count of valid elements to the count its masked sums are divided by
#: (:func:`~violin_lightning.models.components.ddp.ddp_counts`); None: the count itself.
Counts = Callable[[Tensor], Tensor] | None


def masked_mean(values: Tensor, mask: Tensor, per_frame: int, counts: Counts = None) -> Tensor:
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


def diff_mask(mask: Tensor, order: int) -> Tensor:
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
    return masked_mean(d**2, mask, d.shape[-1], counts)


def foot_velocity_loss(x_hat: Tensor, x: Tensor, mask: Tensor, counts: Counts = None) -> Tensor:
    """Squared error of the feet's velocity (m/frame, in the pelvis frame:
    :func:`~violin_lightning.metrics.body.feet_in_pelvis_frame`) in ``x_hat`` against
    ``x`` (denormalised ``[B, F, 77, 3]``), in units of :data:`CONTACT_SCALE_M` per frame squared, meaned
    over the 6 foot joints' 18 coordinates and the frame pairs that are both valid. A standing violinist's
    feet are planted in the world; in the pelvis frame they move only with the hips' sway."""
    from violin_lightning.metrics.body import feet_in_pelvis_frame

    v_hat = torch.diff(feet_in_pelvis_frame(x_hat), dim=1).flatten(2) / CONTACT_SCALE_M
    v = torch.diff(feet_in_pelvis_frame(x), dim=1).flatten(2) / CONTACT_SCALE_M
    return masked_mean((v_hat - v) ** 2, diff_mask(mask, 1), v.shape[-1], counts)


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
    return {"loss_contact": masked_mean(d_tip, stopped, 1, counts),
            "loss_bow_contact": masked_mean(d_bow, sounding, 1, counts)}  # fmt: skip


def normalized_inputs(m, batch: dict) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None, Tensor]:
    motion = batch["motion"]
    mask = batch.get("mask")
    if mask is None:
        mask = torch.ones(motion.shape[:2], dtype=torch.bool, device=motion.device)
    x0 = m.motion_normalizer.normalize(motion)
    mel = m.mel_normalizer.normalize(batch["mel"])
    prev = batch.get("prev")
    prev = None if prev is None else m.motion_normalizer.normalize(prev)
    return x0, mel, prev, batch.get("prev_mask"), mask.bool()


def compute_losses(
    m, batch: dict, t: Tensor | None = None, noise: Tensor | None = None,
    generator: torch.Generator | GlobalBatchDraws | None = None, lambda_ard: float | None = None,
    counts: Counts = None,
) -> dict[str, Tensor]:  # fmt: skip
    """Loss terms of one batch (see the module docstring). ``t``/``noise`` default to uniform
    timesteps and Gaussian noise (from ``generator`` when given: a ``torch.Generator``, or a
    :class:`GlobalBatchDraws` of the global batch); ``lambda_ard`` defaults to the attribute;
    ``counts`` replaces each masked mean's count (:meth:`loss_counts`). Keys: ``loss_pose``, ``loss``
    and, when computed, ``loss_ard``, ``loss_motion_velocity``, ``loss_acceleration``, ``loss_bone``, ``loss_foot``,
    ``loss_contact``, ``loss_bow_contact``; all scalar tensors."""
    hp = m.hparams
    lam = m.lambda_ard if lambda_ard is None else float(lambda_ard)
    x0, mel, prev, prev_mask, mask = normalized_inputs(m, batch)
    t, noise = draw_timesteps_and_noise(m.diffusion, x0, t, noise, generator)
    xt = m.diffusion.q_sample(x0, t, noise)
    guide = training_guide(m, batch, generator) if hp.guide_conditioning else None
    x0_hat = m.net(xt, t, mel, batch["performer"], prev, prev_mask, mask, guide)

    out: dict[str, Tensor] = {}
    out["loss_pose"] = masked_mean((x0_hat - x0) ** 2, mask, N_COORDS, counts)
    loss = out["loss_pose"]
    weight = hp.loss_weights
    if weight["contact"] > 0 or weight["bow_contact"] > 0:
        contact = contact_losses(m.motion_normalizer.denormalize(x0_hat), batch["guide"], batch["guide_points"], mask,
                                 counts)  # fmt: skip
        for key, w in (("loss_contact", weight["contact"]), ("loss_bow_contact", weight["bow_contact"])):
            if w > 0:
                out[key] = contact[key]
                loss = loss + w * out[key]
    for key, w, fn in (("loss_bone", weight["bone"], bone_loss), ("loss_foot", weight["foot"], foot_velocity_loss)):
        if w > 0:
            denorm = m.motion_normalizer.denormalize
            out[key] = fn(denorm(x0_hat), denorm(x0), mask, counts)
            loss = loss + w * out[key]
    if lam > 0:
        out["loss_ard"] = ard_loss(m, x0_hat, batch["midi"], mask, t, counts)
        loss = loss + lam * out["loss_ard"]
    for order, w, name in (
        (1, weight["motion_velocity"], "loss_motion_velocity"),
        (2, weight["acceleration"], "loss_acceleration"),
    ):
        if w > 0:
            dm = diff_mask(mask, order)
            d_hat, d_true = torch.diff(x0_hat, n=order, dim=1), torch.diff(x0, n=order, dim=1)
            out[name] = masked_mean((d_hat - d_true) ** 2, dm, N_COORDS, counts)
            loss = loss + w * out[name]
    out["loss"] = loss
    return out


def draw_timesteps_and_noise(
    diffusion, x0: Tensor, t: Tensor | None, noise: Tensor | None, generator: torch.Generator | GlobalBatchDraws | None
) -> tuple[Tensor, Tensor]:
    """The timesteps ``[B]`` and noise (``x0``'s shape) of one batch: those given, else uniform timesteps of
    ``diffusion`` and Gaussian noise, from ``generator`` when given (a ``torch.Generator``, or the
    :class:`GlobalBatchDraws` of the global batch), else from the global RNG."""
    B = x0.shape[0]
    draws = generator if isinstance(generator, GlobalBatchDraws) else None
    if t is None:
        if draws is not None:
            t = draws.randint(0, diffusion.timesteps, (B,), x0.device)
        else:
            t = diffusion.sample_timesteps(B, x0.device, generator=generator)
    if noise is None:
        if draws is not None:
            noise = draws.randn(x0.shape, x0)
        elif generator is None:
            noise = torch.randn_like(x0)
        else:
            noise = torch.randn(x0.shape, generator=generator, device=generator.device).to(x0)
    return t, noise


def training_guide_source(m) -> str:
    """Which guide M was trained with (stored in its checkpoints): none (the paper's M, whatever guides
    its sampling later), or each take's own guide from the prepared cache, as a condition and/or in
    the contact losses."""
    hp = m.hparams
    uses = [u for u, on in (("as a condition", hp.guide_conditioning),
                            ("in the contact losses",
                             hp.loss_weights["contact"] > 0 or hp.loss_weights["bow_contact"] > 0)) if on]  # fmt: skip
    if not uses:
        return "none"
    jitter = f", jittered by up to {hp.guide_jitter:g} frames" if hp.guide_conditioning and hp.guide_jitter else ""
    return f"each take's own MIDI, planned by data.guide (the prepared cache){jitter}, " + " and ".join(uses)


def training_guide(m, batch: dict, generator: torch.Generator | GlobalBatchDraws | None = None) -> Tensor:
    """The guide stream of a training batch ``[B, F, GUIDE_FEATURES + 1]``: the take's own guide
    (``batch["guide"]``) with a presence flag, dropped for a ``guide_dropout`` share of the windows (so
    that one M serves with and without a guide) and shifted by up to ``guide_jitter`` frames (the
    timing errors a transcription makes)."""
    g = batch["guide"].to(m.net.out.weight)
    B, Fr = g.shape[:2]
    dev = g.device
    if isinstance(generator, GlobalBatchDraws):
        u = generator.rand((B,), dev)
    else:
        u = torch.rand(B, generator=generator, device=generator.device if generator is not None else dev).to(dev)
    keep = (u >= m.hparams.guide_dropout).to(g.dtype)
    j = int(round(m.hparams.guide_jitter))
    if j > 0:
        if isinstance(generator, GlobalBatchDraws):
            shifts = generator.randint(-j, j + 1, (B,), dev)
        else:
            shifts = torch.randint(-j, j + 1, (B,), generator=generator,
                                   device=generator.device if generator is not None else dev)
        g = torch.stack([torch.roll(g[b], int(shifts[b]), dims=0) for b in range(B)])
    flag = torch.ones(B, Fr, 1, dtype=g.dtype, device=dev)
    return torch.cat([g, flag], -1) * keep[:, None, None]


def ard_loss(m, x0_hat: Tensor, midi: Tensor, mask: Tensor, t: Tensor, counts: Counts = None) -> Tensor:
    """L_ARD: masked mean over frames of ``w_t · ||MIDI - A(denorm(x0_hat))||²`` (squared L2 over
    the 3·P vector). ``x0_hat`` is in M's normalised space; gradients flow through A."""
    a = m._require_a()
    pred = a.midi_from_motion(m.motion_normalizer.denormalize(x0_hat), mask=mask)
    if pred.shape != midi.shape:
        raise ValueError(f"A's MIDI {tuple(pred.shape)} does not match the batch's {tuple(midi.shape)}")
    d2 = ((pred - midi.to(pred.dtype)) ** 2).flatten(2).sum(-1)  # [B, F]
    if m.hparams.ard_weighting == "alpha_bar":
        w = m.diffusion.alphas_cumprod[t].to(d2.dtype) ** m.hparams.ard_gamma
        d2 = d2 * w[:, None]
    return masked_mean(d2, mask, 1, counts)


def step_generator(m) -> torch.Generator | None:
    """The generator of this training step's timesteps and noise: seeded by
    ``(noise_seed, global_step)``, the same on every rank, so that a resumed run draws exactly the
    noise an uninterrupted run would (Lightning does not checkpoint the global RNG) and the ranks
    share out one stream (:meth:`step_draws`). None: global RNG."""
    seed = m.hparams.get("noise_seed")
    if seed is None:
        return None
    g = torch.Generator(device=m.device)
    # (The rank's term, rank * 104_729, is gone: rank 0's stream is the one the ranks share out.)
    g.manual_seed((int(seed) * 1_000_003 + int(m.global_step) * 7_919) % (2**63))
    return g


def step_draws(m, batch: dict) -> GlobalBatchDraws | None:
    """This micro-batch's rows of the step's draws for the global batch (``B x world_size x
    accumulate_grad_batches`` samples): the rows are the positions of its samples in the global
    batch, ``batch["index"] % n_global`` (the data module's global sample numbers), or, in a batch
    without ``index``, the rank's block. None when ``noise_seed`` is None."""
    g = step_generator(m)
    if g is None:
        return None
    B = batch["motion"].shape[0]
    tr = m._trainer
    world = int(tr.world_size) if tr is not None else 1
    acc = int(getattr(tr, "accumulate_grad_batches", 1) or 1) if tr is not None else 1
    n_global = B * world * acc
    index = batch.get("index")
    if index is None:
        rows = torch.arange(B) + (m.global_rank if tr is not None else 0) * B
    else:
        rows = index.detach().to("cpu", torch.long) % n_global
    return GlobalBatchDraws(g, n_global, rows)
