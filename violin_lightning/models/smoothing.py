"""A smoothing post-filter for generated motion (beyond the paper; off by default, ``smooth=0``).

:func:`smooth_motion` convolves every free coordinate along time with a Gaussian of ``sigma`` frames.
It is a normalised convolution over the valid frames: frames past a window's end (or a piece's) take no
part, and near an edge the kernel is truncated and renormalised, so the ends are not pulled toward
zero or toward a padded copy. Rows a guide imposes (``pinned``: the hands and the bow of a guided
sample) keep their values, so the fingertips stay on their stop points. It runs after sampling and
before the skeleton pass (:func:`violin_lightning.models.rigid.fit_skeleton`), which then restores one
length per bone. Results of the filtered motion are reported as their own rows; the results table's
main rows are raw samples (docs/natural_motion.md).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["gaussian_kernel", "smooth_motion"]


def gaussian_kernel(sigma: float) -> Tensor:
    """The normalised Gaussian ``[2r + 1]`` (float64) of ``sigma`` frames, ``r = ceil(3 sigma)``."""
    r = max(1, math.ceil(3.0 * float(sigma)))
    u = torch.arange(-r, r + 1, dtype=torch.float64)
    k = torch.exp(-0.5 * (u / float(sigma)) ** 2)
    return k / k.sum()


def smooth_motion(x: Tensor, sigma: float, pinned: Tensor | None = None, valid: Tensor | None = None) -> Tensor:
    """``x [B, F, R, 3]`` smoothed along time by a Gaussian of ``sigma`` frames (``sigma <= 0``: ``x``
    unchanged). ``valid [B, F]`` (bool): the frames that take part (default all); invalid frames keep
    their values. ``pinned [B, F, R, 1]`` (bool): entries that keep their values (a guide's rows)."""
    if float(sigma) <= 0:
        return x
    B, F = x.shape[:2]
    k = gaussian_kernel(sigma).to(x.device)
    r = (len(k) - 1) // 2
    v = torch.ones(B, F, dtype=torch.bool, device=x.device) if valid is None else valid.to(x.device, torch.bool)
    w = v.to(torch.float64)
    xs = x.to(torch.float64).reshape(B, F, -1) * w[..., None]  # [B, F, C]
    C = xs.shape[-1]
    num = torch.nn.functional.conv1d(xs.permute(0, 2, 1).reshape(B * C, 1, F), k.view(1, 1, -1), padding=r)
    den = torch.nn.functional.conv1d(w.view(B, 1, F), k.view(1, 1, -1), padding=r)  # [B, 1, F]
    out = (num.view(B, C, F) / den.clamp_min(1e-12)).permute(0, 2, 1).reshape(x.shape)
    keep = ~v.view(B, F, *([1] * (x.dim() - 2)))
    if pinned is not None:
        keep = keep | pinned.to(x.device, torch.bool)
    return torch.where(keep, x.to(torch.float64), out).to(x.dtype)
