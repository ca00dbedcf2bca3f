"""The MIDI-roll head both A (motion -> MIDI) and the transcriber T (audio -> MIDI) end in: logits
``[B, F, 3, P]`` (onset, frame, velocity per pitch), their losses against true rolls, and the MIDI
vector they stand for."""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor


def roll_probabilities(logits: Tensor, gate_velocity: bool = True) -> Tensor:
    """Logits ``[..., 3, P]`` -> the MIDI vector: onset and frame probabilities (sigmoid) and the
    velocity in [0, 1]. With ``gate_velocity`` the velocity is ``sigmoid(v) * p_frame``, so that it goes
    to 0 where no note sounds, as in the true rolls (the velocity loss is trained on active frames only
    and would leave inactive pitches at an arbitrary value, which L_ARD and ARD, summing over all 3·P
    entries, would count)."""
    p = torch.sigmoid(logits)
    if gate_velocity:
        p = torch.stack([p[..., 0, :], p[..., 1, :], p[..., 2, :] * p[..., 1, :]], dim=-2)
    return p


def roll_losses(
    logits: Tensor,
    midi: Tensor,
    mask: Tensor | None = None,
    onset_pos_weight: float = 5.0,
    onset_weight: float = 1.0,
    frame_weight: float = 1.0,
    midi_velocity_weight: float = 1.0,
    counts: Callable[[Tensor], Tensor] | None = None,
) -> dict[str, Tensor]:
    """Loss terms for ``logits [B,F,3,P]`` against the rolls ``midi [B,F,3,P]``:

    * ``loss_onset``: BCE-with-logits (``pos_weight = onset_pos_weight``), mean over valid frames and
      pitches;
    * ``loss_frame``: BCE-with-logits, mean over valid frames and pitches;
    * ``loss_midi_velocity``: squared error of ``sigmoid(velocity logit)`` against velocity/127, mean over
      the valid (frame, pitch) entries where the note is active (0 if there are none);
    * ``loss``: the weighted sum.

    ``counts`` replaces each mean's count of entries by ``counts(count)`` (under DDP: the all-reduced
    count over the world size, so that the averaged gradient is the global mean's)."""
    P = logits.shape[-1]
    if mask is None:
        mask = torch.ones(midi.shape[:2], dtype=torch.bool, device=midi.device)
    m = mask.to(logits.dtype)[..., None].expand(-1, -1, P)  # [B,F,P]
    n = m.sum().clamp_min(1.0) if counts is None else counts(m.sum())
    pw = torch.tensor(onset_pos_weight, dtype=logits.dtype, device=logits.device)
    bce_on = F.binary_cross_entropy_with_logits(logits[:, :, 0], midi[:, :, 0], pos_weight=pw, reduction="none")
    bce_fr = F.binary_cross_entropy_with_logits(logits[:, :, 1], midi[:, :, 1], reduction="none")
    active = m * (midi[:, :, 1] > 0.5).to(logits.dtype)
    se_vel = (torch.sigmoid(logits[:, :, 2]) - midi[:, :, 2]) ** 2
    n_active = active.sum().clamp_min(1.0) if counts is None else counts(active.sum())
    out = {
        "loss_onset": (bce_on * m).sum() / n,
        "loss_frame": (bce_fr * m).sum() / n,
        "loss_midi_velocity": (se_vel * active).sum() / n_active,
    }
    out["loss"] = (onset_weight * out["loss_onset"] + frame_weight * out["loss_frame"]
                   + midi_velocity_weight * out["loss_midi_velocity"])
    return out
