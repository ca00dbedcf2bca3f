"""Transformer encoder-decoder with long skip connections (U-ViT / Skip-DiT), shared by A and M.

Public API (stable)::

    SkipTransformer(
        d_model: int, n_heads: int, d_ff: int, n_enc: int = 5, n_dec: int = 4, dropout: float = 0.1,
        norm_first: bool = True, positions: str = "sinusoidal",   # "sinusoidal" | "learned" | "none"
        max_len: int = 2048, cond_dim: int | None = None, attn_window: int | None = None,
        attention: str = "masked",                                 # "masked" | "banded"
        dropout_kind: str = "torch",                               # "torch" | "bytes" (dropout.py)
    )
        forward(h: Tensor [B, L, d_model], cond: Tensor [B, cond_dim] | None = None,
                key_padding_mask: Tensor [B, L] bool (True = padding) | None = None) -> Tensor [B, L, d_model]
        .skip_sources: tuple[int, ...]   # skip_sources[i] = encoder layer whose output feeds decoder layer i

    SkipBlock(d_model, n_heads, d_ff, dropout=0.1, norm_first=True, cond_dim=None)
        forward(h [B, L, d], cond [B, cond_dim] | None, key_padding_mask [B, L] | None,
                band [L, L] bool | None) -> [B, L, d]

The input projection and the output layer belong to the models that use this trunk (A and M each
have their own); this module maps ``d_model`` tokens to ``d_model`` tokens.

**Layers.** ``n_enc`` encoder blocks run first; the encoder's deepest ``n_enc - n_dec`` blocks form
the middle of the "U" (no skip leaves them; with the paper's 5/4 this is encoder layer 4), and the
``n_dec`` decoder blocks then climb back out. Before decoder block ``i`` the running tokens are
concatenated with the saved output of encoder block ``n_dec - 1 - i`` and projected back by a
``Linear(2 d_model -> d_model)`` (U-ViT's ``skip_linear``). With ``n_enc = 5, n_dec = 4`` the skips are
``enc3 -> dec0, enc2 -> dec1, enc1 -> dec2, enc0 -> dec3``: every encoder output except the middle
block's reaches a decoder block, the shallowest reaching the last, as in a U-Net. (Pairing decoder 0
with the *last* encoder block instead would concatenate the running tokens with themselves, a skip that
carries nothing, and would leave the shallowest encoder output unused.) ``n_dec`` must be <= ``n_enc``;
with ``n_enc == n_dec`` there is no middle and decoder 0's skip is the encoder's final output.

**Blocks.** Each block is self-attention then a GELU feed-forward, each with dropout and a residual;
``norm_first=True`` (the default) is pre-norm, and a final LayerNorm closes the trunk in that case
so the output layer sees normalised tokens. ``positions`` adds fixed sinusoidal or learned absolute
positions to the input tokens (learned positions hold ``max_len`` rows; longer inputs are refused).

**Conditioning: adaLN-Zero (DiT).** When ``cond_dim`` is given, every block (and the final norm) is
conditioned on a per-sequence vector ``cond [B, cond_dim]`` (for M: timestep embedding plus performer).
Each block maps ``SiLU(cond)`` through a zero-initialised Linear to shift, scale and gate for its
attention and feed-forward branches: ``h + gate * branch(LN(h) * (1 + scale) + shift)``. We use adaLN
rather than FiLM on the residual stream, cross-attention or an extra token because (i) DiT found
adaLN-Zero the best of these for diffusion timestep/class conditioning at no extra sequence cost;
(ii) the condition is a single global vector per sequence, exactly what a per-channel modulation
expresses; (iii) the zero-initialised gate makes every residual block the identity at initialisation,
so a deep trunk starts as a well-conditioned shallow map and the long skips carry the signal early in
training. The LayerNorms inside conditioned blocks have no affine parameters (the modulation replaces
them). With ``norm_first=False`` (post-norm) the modulation is applied after each LayerNorm and the
identity-at-init property does not hold.

**Local attention.** With ``attn_window = w`` every token attends only to the tokens within ``w``
positions of it (a band mask, ``|i - j| <= w``, in every block); ``None`` (the default) attends to
the whole sequence. A reads notes from motion that is local in time (a note's pitch is where the
finger stops the string, its onset a bow change or a finger landing), and a band keeps it from
learning the long-range melodic context of its few training pieces instead. ``attention="masked"``
(the default) computes it as a band mask over the whole sequence; ``"banded"`` computes only the
``2w + 1`` scores of each query's band (:func:`banded_attention`): the same function up to rounding,
in time and memory linear in the sequence length. On CPU it is much faster in training, where the
attention dropout otherwise draws a random number for every one of the ``L x L`` scores. The two
draw different dropout masks, so a model trained with one is not bit-identical to one trained with
the other; A's and M's configs keep ``masked``.

**Dropout.** ``dropout_kind="torch"`` (the default) is ``nn.Dropout``; ``"bytes"`` draws the masks as
bytes (:mod:`.dropout`, the rate quantised to 1/256), several times cheaper on CPU. With
``attention="masked"`` the attention dropout stays scaled_dot_product_attention's own.

Attention uses ``torch.nn.functional.scaled_dot_product_attention`` (flash/efficient kernels on GPU).
Padded keys (``key_padding_mask`` True) are never attended to; outputs at padded query positions are
finite but meaningless, and callers mask them in their losses.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from violin_lightning.models.components.dropout import DROPOUTS, byte_dropout, make_dropout
from violin_lightning.models.components.embeddings import sinusoidal_positions

POSITIONS = ("sinusoidal", "learned", "none")
#: How local attention (``attn_window``) is computed: ``masked``, a band mask over the whole sequence
#: (scaled_dot_product_attention); ``banded``, over the band's keys only (:func:`banded_attention`).
ATTENTION = ("masked", "banded")


def _modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """``x * (1 + scale) + shift`` with per-sequence ``shift, scale [B, d]`` broadcast over tokens."""
    return x * (1 + scale[:, None, :]) + shift[:, None, :]


class MultiHeadSelfAttention(nn.Module):
    """Self-attention over ``[B, L, d]`` with a boolean key-padding mask (True = padding)."""

    def __init__(
        self, d_model: int, n_heads: int, dropout: float = 0.0, banded: int | None = None, dropout_kind: str = "torch"
    ) -> None:
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model ({d_model}) must be divisible by n_heads ({n_heads})")
        self.n_heads = n_heads
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.dropout = dropout
        #: With a window w, attention is computed over the 2w + 1 keys around each query only
        #: (:func:`banded_attention`); None: over all keys, with ``band`` as a mask.
        self.banded = banded
        self.dropout_kind = dropout_kind

    def forward(self, x: Tensor, key_padding_mask: Tensor | None = None, band: Tensor | None = None) -> Tensor:
        """``band [L, L]`` bool (True = may attend), or None for full attention (ignored when ``banded``)."""
        B, L, d = x.shape
        q, k, v = self.qkv(x).view(B, L, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4)
        if self.banded is not None:
            keep = None if key_padding_mask is None else ~key_padding_mask.to(torch.bool)
            y = banded_attention(q, k, v, self.banded, keep, self.dropout if self.training else 0.0, self.dropout_kind)
            return self.out(y.transpose(1, 2).reshape(B, L, d))
        attn_mask = None if band is None else band[None, None]
        if key_padding_mask is not None:
            keep = ~key_padding_mask.to(torch.bool)  # [B, L], True = attend
            # A sequence that is entirely padding would give NaN; let it attend everywhere instead.
            keep = keep | ~keep.any(dim=1, keepdim=True)
            attn_mask = keep[:, None, None, :]
            if band is not None:
                # A padded query whose band holds only padding attends to its own position (no NaN).
                attn_mask = (attn_mask & band) | torch.eye(L, dtype=torch.bool, device=x.device)
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=attn_mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self.out(y.transpose(1, 2).reshape(B, L, d))


def banded_attention(q: Tensor, k: Tensor, v: Tensor, window: int, keep: Tensor | None = None,
                     dropout_p: float = 0.0, dropout_kind: str = "torch") -> Tensor:
    """Scaled dot-product attention of ``q, k, v [B, H, L, dh]`` in which query ``i`` attends to the keys
    ``|i - j| <= window`` only, computed over those ``2 window + 1`` keys (time and memory linear in
    ``L``) instead of as a band mask over all ``L`` (quadratic, and on CPU the attention dropout's random
    numbers over ``[B, H, L, L]`` cost more than the attention itself). ``keep [B, L]`` (True = a real
    key) follows the dense path's rules: padded keys are never attended to, a sequence that is all
    padding attends to every key in its band, and a query whose band holds only padding attends to its
    own position. Equal to ``scaled_dot_product_attention`` with that mask up to rounding (tested).
    ``dropout_kind``: the attention dropout's, torch's or :func:`~.dropout.byte_dropout`."""
    B, H, L, dh = q.shape
    w = int(window)
    n = 2 * w + 1
    # key j = i - w + m at band place m; the padded keys and values shifted by m are contiguous slices
    # (faster than an unfold's strided views, forward and backward)
    kp, vp = F.pad(k, (0, 0, w, w)), F.pad(v, (0, 0, w, w))
    scores = torch.stack([(q * kp[:, :, m : m + L]).sum(-1) for m in range(n)], -1) * dh**-0.5  # [B, H, L, n]
    j = torch.arange(L, device=q.device)[:, None] + torch.arange(-w, w + 1, device=q.device)[None, :]
    allowed = ((j >= 0) & (j < L))[None, None]  # [1, 1, L, n]
    if keep is not None:
        keep = keep | ~keep.any(dim=1, keepdim=True)
        kpad = F.pad(keep, (w, w), value=False)
        near = torch.stack([kpad[:, m : m + L] for m in range(n)], -1)  # [B, L, n]
        allowed = allowed & near[:, None]
        allowed = allowed | (torch.arange(n, device=q.device) == w)  # own position
    p = scores.masked_fill(~allowed, float("-inf")).softmax(-1)
    if dropout_p > 0:
        p = byte_dropout(p, dropout_p) if dropout_kind == "bytes" else F.dropout(p, dropout_p)
    out = p[..., 0:1] * vp[:, :, 0:L]
    for m in range(1, n):
        out = out + p[..., m : m + 1] * vp[:, :, m : m + L]
    return out


class SkipBlock(nn.Module):
    """One transformer block (self-attention + feed-forward), optionally adaLN-Zero conditioned."""

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        d_ff: int,
        dropout: float = 0.1,
        norm_first: bool = True,
        cond_dim: int | None = None,
        banded: int | None = None,
        dropout_kind: str = "torch",
    ) -> None:
        super().__init__()
        self.norm_first = norm_first
        self.cond_dim = cond_dim
        affine = cond_dim is None
        self.norm1 = nn.LayerNorm(d_model, elementwise_affine=affine)
        self.norm2 = nn.LayerNorm(d_model, elementwise_affine=affine)
        self.attn = MultiHeadSelfAttention(d_model, n_heads, dropout, banded, dropout_kind)
        self.ff = nn.Sequential(
            nn.Linear(d_model, d_ff), nn.GELU(), make_dropout(dropout, dropout_kind), nn.Linear(d_ff, d_model)
        )
        self.drop1 = make_dropout(dropout, dropout_kind)
        self.drop2 = make_dropout(dropout, dropout_kind)
        if cond_dim is not None:
            self.ada = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim, 6 * d_model))
            nn.init.zeros_(self.ada[1].weight)
            nn.init.zeros_(self.ada[1].bias)

    def forward(
        self, h: Tensor, cond: Tensor | None = None, key_padding_mask: Tensor | None = None,
        band: Tensor | None = None,
    ) -> Tensor:
        if self.cond_dim is None:
            if self.norm_first:
                h = h + self.drop1(self.attn(self.norm1(h), key_padding_mask, band))
                return h + self.drop2(self.ff(self.norm2(h)))
            h = self.norm1(h + self.drop1(self.attn(h, key_padding_mask, band)))
            return self.norm2(h + self.drop2(self.ff(h)))
        if cond is None:
            raise ValueError("SkipBlock was built with cond_dim but called without cond")
        s1, c1, g1, s2, c2, g2 = self.ada(cond).chunk(6, dim=-1)
        if self.norm_first:
            a = self.attn(_modulate(self.norm1(h), s1, c1), key_padding_mask, band)
            h = h + g1[:, None, :] * self.drop1(a)
            f = self.ff(_modulate(self.norm2(h), s2, c2))
            return h + g2[:, None, :] * self.drop2(f)
        h = _modulate(self.norm1(h + g1[:, None, :] * self.drop1(self.attn(h, key_padding_mask, band))), s1, c1)
        return _modulate(self.norm2(h + g2[:, None, :] * self.drop2(self.ff(h))), s2, c2)


class SkipTransformer(nn.Module):
    """Encoder (``n_enc`` blocks) and decoder (``n_dec`` blocks) with U-Net-order long skips.

    See the module docstring for which encoder output feeds which decoder block
    (``skip_sources``) and for the adaLN-Zero conditioning. Shapes: ``h [B, L, d_model]``,
    ``cond [B, cond_dim]``, ``key_padding_mask [B, L]`` bool with True at padding -> ``[B, L, d_model]``.
    """

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        d_ff: int,
        n_enc: int = 5,
        n_dec: int = 4,
        dropout: float = 0.1,
        norm_first: bool = True,
        positions: str = "sinusoidal",
        max_len: int = 2048,
        cond_dim: int | None = None,
        attn_window: int | None = None,
        attention: str = "masked",
        dropout_kind: str = "torch",
    ) -> None:
        super().__init__()
        if attn_window is not None and int(attn_window) < 0:
            raise ValueError(f"attn_window must be >= 0 or None, got {attn_window}")
        if attention not in ATTENTION:
            raise ValueError(f"attention must be one of {ATTENTION}, got {attention!r}")
        if attention == "banded" and attn_window is None:
            raise ValueError("attention='banded' needs an attn_window (the band's half-width)")
        self.attn_window = None if attn_window is None else int(attn_window)
        self.attention = attention
        if dropout_kind not in DROPOUTS:
            raise ValueError(f"dropout_kind must be one of {DROPOUTS}, got {dropout_kind!r}")
        banded = self.attn_window if attention == "banded" else None
        if positions not in POSITIONS:
            raise ValueError(f"positions must be one of {POSITIONS}, got {positions!r}")
        if n_enc < 1 or n_dec < 0 or n_dec > n_enc:
            raise ValueError(f"need n_enc >= 1 and 0 <= n_dec <= n_enc, got n_enc={n_enc}, n_dec={n_dec}")
        self.d_model = d_model
        self.n_enc = n_enc
        self.n_dec = n_dec
        self.positions = positions
        self.max_len = max_len
        self.cond_dim = cond_dim
        self.norm_first = norm_first

        def block() -> SkipBlock:
            return SkipBlock(d_model, n_heads, d_ff, dropout, norm_first, cond_dim, banded, dropout_kind)

        self.encoder = nn.ModuleList([block() for _ in range(n_enc)])
        self.decoder = nn.ModuleList([block() for _ in range(n_dec)])
        self.skip_proj = nn.ModuleList([nn.Linear(2 * d_model, d_model) for _ in range(n_dec)])
        #: skip_sources[i]: the encoder block whose output is concatenated before decoder block i.
        self.skip_sources: tuple[int, ...] = tuple(n_dec - 1 - i for i in range(n_dec))
        if positions == "learned":
            self.pos = nn.Parameter(torch.randn(max_len, d_model) * 0.02)
        self.input_dropout = make_dropout(dropout, dropout_kind)
        self.final_norm: nn.LayerNorm | None = None
        if norm_first:
            self.final_norm = nn.LayerNorm(d_model, elementwise_affine=cond_dim is None)
            if cond_dim is not None:
                self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim, 2 * d_model))
                nn.init.zeros_(self.final_ada[1].weight)
                nn.init.zeros_(self.final_ada[1].bias)

    def forward(
        self, h: Tensor, cond: Tensor | None = None, key_padding_mask: Tensor | None = None
    ) -> Tensor:
        B, L, d = h.shape
        if d != self.d_model:
            raise ValueError(f"SkipTransformer: input width {d} != d_model {self.d_model}")
        if (cond is None) != (self.cond_dim is None):
            raise ValueError(
                f"SkipTransformer built with cond_dim={self.cond_dim} but called with cond "
                f"{'None' if cond is None else tuple(cond.shape)}"
            )
        if cond is not None and tuple(cond.shape) != (B, self.cond_dim):
            raise ValueError(f"cond has shape {tuple(cond.shape)}, expected {(B, self.cond_dim)}")
        if key_padding_mask is not None and tuple(key_padding_mask.shape) != (B, L):
            raise ValueError(f"key_padding_mask has shape {tuple(key_padding_mask.shape)}, expected {(B, L)}")
        if self.positions == "sinusoidal":
            h = h + sinusoidal_positions(L, d, device=h.device, dtype=h.dtype)
        elif self.positions == "learned":
            if L > self.max_len:
                raise ValueError(f"sequence length {L} exceeds max_len {self.max_len} of learned positions")
            h = h + self.pos[:L].to(h.dtype)
        h = self.input_dropout(h)
        band = None
        if self.attn_window is not None and self.attention == "masked":
            pos = torch.arange(L, device=h.device)
            band = (pos[:, None] - pos[None, :]).abs() <= self.attn_window

        saved: list[Tensor] = []
        for blk in self.encoder:
            h = blk(h, cond, key_padding_mask, band)
            saved.append(h)
        for i, (blk, proj) in enumerate(zip(self.decoder, self.skip_proj)):
            h = proj(torch.cat([h, saved[self.skip_sources[i]]], dim=-1))
            h = blk(h, cond, key_padding_mask, band)
        if self.final_norm is not None:
            h = self.final_norm(h)
            if cond is not None:
                shift, scale = self.final_ada(cond).chunk(2, dim=-1)
                h = _modulate(h, shift, scale)
        return h
