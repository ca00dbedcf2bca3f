"""M's network: the paper's input projection (motion and mel linears, fused by one cross-attention), the clean
prefix of the previous frames, the adaLN-conditioned :class:`SkipTransformer` trunk and the output linear.

Noisy motion ``[F, 77·3] -> d`` and mel ``[F, n_mels] -> d`` are two linear layers; the motion tokens (queries)
attend to the mel tokens (keys/values) with one multi-head attention (``n_heads`` heads), added to the motion
tokens as a residual. Both token streams carry the same sinusoidal frame positions inside that attention, so
motion frame i can find mel frame i. The previous ``n_prev`` frames enter as a clean prefix: their own linear
projection, prepended as tokens (absent ones, ``prev_mask`` False, are masked out of attention and zeroed), and
dropped from the output. The trunk is conditioned on ``[timestep embedding (d), performer one-hot
(n_performers)]`` by adaLN-Zero on every layer; a final zero-initialised ``Linear(d -> 77·3)`` gives x0_hat (so
x0_hat starts at the mean pose). An optional guide stream (``guide_dim > 0``) is projected by a zero-initialised
linear layer and added to the mel tokens.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from violin_lightning import skeleton
from violin_lightning.models.components.embeddings import TimestepEmbedding, sinusoidal_positions
from violin_lightning.models.components.skip_transformer import SkipTransformer

#: Coordinates of one frame of motion (77 rows × 3).
N_COORDS = skeleton.N_ROWS * 3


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
        self, mel: Tensor, prev: Tensor | None, prev_mask: Tensor | None, mask: Tensor | None,
        guide: Tensor | None = None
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
