"""Sinusoidal embeddings for diffusion timesteps and sequence positions.

Public API (stable)::

    sinusoidal_embedding(x: Tensor [...], dim: int, max_period: float = 10000.0) -> Tensor [..., dim]
    sinusoidal_positions(length: int, dim: int, device=None, dtype=torch.float32) -> Tensor [length, dim]
    TimestepEmbedding(dim: int, hidden_dim: int | None = None, out_dim: int | None = None)
        forward(t: Tensor [B] (int or float timesteps)) -> Tensor [B, out_dim]

The sinusoid layout is ``[cos(x * f_0), ..., cos(x * f_{h-1}), sin(x * f_0), ..., sin(x * f_{h-1})]``
with ``f_k = max_period ** (-k / h)`` and ``h = dim // 2`` (the improved-diffusion / DiT layout); an
odd ``dim`` gets one zero column at the end.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def sinusoidal_embedding(x: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal features of the scalars ``x [...]`` (timesteps or positions) -> ``[..., dim]`` float32."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=x.device, dtype=torch.float32) / half)
    args = x.to(torch.float32)[..., None] * freqs
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[..., :1])], dim=-1)
    return emb


def sinusoidal_positions(
    length: int, dim: int, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> Tensor:
    """Fixed position table ``[length, dim]`` for positions ``0 .. length-1``."""
    pos = torch.arange(length, device=device, dtype=torch.float32)
    return sinusoidal_embedding(pos, dim).to(dtype)


class TimestepEmbedding(nn.Module):
    """Timestep ``t`` -> sinusoid of width ``dim`` -> Linear -> SiLU -> Linear (``out_dim``).

    Args:
        dim: sinusoid width.
        hidden_dim: MLP hidden width (default ``4 * dim``).
        out_dim: output width (default ``dim``).
    """

    def __init__(self, dim: int, hidden_dim: int | None = None, out_dim: int | None = None) -> None:
        super().__init__()
        self.dim = dim
        hidden_dim = hidden_dim or 4 * dim
        self.out_dim = out_dim or dim
        self.mlp = nn.Sequential(nn.Linear(dim, hidden_dim), nn.SiLU(), nn.Linear(hidden_dim, self.out_dim))

    def forward(self, t: Tensor) -> Tensor:
        return self.mlp(sinusoidal_embedding(t, self.dim).to(self.mlp[0].weight.dtype))
