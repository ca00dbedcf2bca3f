"""What an animator sees first in generated motion: bones that stretch and feet that skate.

Functional forms, torchmetrics style (``_x_update`` returns sums and counts that add across batches
and processes; ``x(...)`` is compute(update(...))), and their ``Metric`` classes:

* :func:`bone_length_std` / :class:`BoneLengthStd`: per bone of :data:`~violin_lightning.skeleton.BONES`,
  the standard deviation of its length over a window's valid frames (mm), averaged over windows. A
  rigid skeleton reads 0. Bone lengths do not depend on the frame the joints are written in, so this
  reads the violin-local model tensor directly.
* :func:`foot_speed` / :class:`FootSpeed`: the speed of the ankle, heel and toe joints of both feet
  (mm/s) in the performer's pelvis frame (:func:`~violin_lightning.geometry.pelvis_frame`, the frame that
  :func:`~violin_lightning.geometry.anchor_to_world` places at the world origin for generated motion,
  which has no world pose of its own), its mean and its 95th percentile. A standing violinist's feet
  stay planted in the world; in the pelvis frame they move only as the hips sway, so the ground
  truth's own reading is the reference (the table prints both).

Inputs are model tensors ``pred [B, F, 77, 3]`` (metres) with an optional ``mask [B, F]``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from violin_lightning import skeleton as sk
from violin_lightning.metrics.functional import _check_mask

__all__ = ["bone_lengths", "bone_length_std", "feet_in_pelvis_frame", "foot_speed", "foot_speed_per_frame",
           "BoneLengthStd", "FootSpeed", "FOOT_JOINTS"]  # fmt: skip

#: The joints whose speed :func:`foot_speed` reads.
FOOT_JOINTS: tuple[int, ...] = tuple(sk.JOINT_INDEX[f"{s}_{p}"] for s in "lr" for p in ("ankle", "heel", "toe"))
#: :class:`FootSpeed`'s histogram: bins of this width (mm/s) up to :data:`SPEED_MAX_MM_S`, plus one overflow bin.
SPEED_BIN_MM_S = 0.5
SPEED_MAX_MM_S = 4000.0
_PARENT = torch.tensor([p for p, _ in sk.BONES])
_CHILD = torch.tensor([c for _, c in sk.BONES])


def _valid(mask: Tensor | None, B: int, F: int, device: torch.device) -> Tensor:
    m = _check_mask(mask, B, F, device)
    return torch.ones(B, F, dtype=torch.bool, device=device) if m is None else m


def _check(pred: Tensor) -> None:
    if pred.ndim != 4 or pred.shape[2] < sk.J or pred.shape[3] != 3:
        raise ValueError(f"pred must be a model tensor [B, F, {sk.N_ROWS}, 3], got {list(pred.shape)}")


def bone_lengths(pred: Tensor) -> Tensor:
    """``[B, F, n_bones]`` (metres): the length of each bone of :data:`~violin_lightning.skeleton.BONES`."""
    _check(pred)
    return (pred[:, :, _CHILD.to(pred.device)] - pred[:, :, _PARENT.to(pred.device)]).norm(dim=-1)


def _bone_std_update(pred: Tensor, mask: Tensor | None = None) -> tuple[Tensor, int]:
    """``(Σ over windows of each bone's length std [n_bones] in mm, number of windows)``; a window
    counts when it has at least 2 valid frames."""
    L = bone_lengths(pred.double())  # [B, F, n]
    m = _valid(mask, *pred.shape[:2], pred.device)
    n = m.sum(1)  # [B]
    keep = n >= 2
    if not keep.any():
        return L.new_zeros(L.shape[-1]), 0
    L, m, n = L[keep], m[keep, :, None].to(L.dtype), n[keep, None].to(L.dtype)
    mean = (L * m).sum(1) / n
    std = (((L - mean[:, None]) ** 2 * m).sum(1) / n).sqrt()  # population std over the valid frames
    return 1000.0 * std.sum(0), int(keep.sum())


def bone_length_std(pred: Tensor, mask: Tensor | None = None) -> Tensor:
    """``[n_bones]`` (mm): each bone's length std over a window's valid frames, averaged over windows
    (NaN without a window of 2 valid frames)."""
    total, count = _bone_std_update(pred, mask)
    return total / count if count else torch.full_like(total, float("nan"))


def feet_in_pelvis_frame(x: Tensor) -> Tensor:
    """The :data:`FOOT_JOINTS` of ``x [B, F, >=73, 3]`` (metres) in each frame's pelvis frame,
    ``[B, F, 6, 3]``: :func:`violin_lightning.geometry.pelvis_frame`'s axes and origin, in torch, so that
    a loss's gradient flows through it."""
    J = sk.JOINT_INDEX
    pelvis, lhip, rhip, spine = (x[:, :, J[n]] for n in ("pelvis", "l_hip", "r_hip", "spine1"))
    e1 = torch.nn.functional.normalize(rhip - lhip, dim=-1)
    up = spine - pelvis
    e3 = torch.nn.functional.normalize(up - (up * e1).sum(-1, keepdim=True) * e1, dim=-1)
    R = torch.stack([e1, torch.cross(e3, e1, dim=-1), e3], dim=-1)  # axes as columns
    return torch.einsum("bfij,bfki->bfkj", R, x[:, :, list(FOOT_JOINTS)] - pelvis[:, :, None])


def foot_speed_per_frame(pred: Tensor, fps: float) -> Tensor:
    """``[B, F-1, 6]`` (mm/s): the speed of each of :data:`FOOT_JOINTS` between consecutive frames, in
    the pelvis frame of each frame."""
    _check(pred)
    local = feet_in_pelvis_frame(pred[:, :, : sk.J].detach().double())
    return 1000.0 * float(fps) * (local[:, 1:] - local[:, :-1]).norm(dim=-1)


def _foot_speed_update(pred: Tensor, mask: Tensor | None = None, fps: float = 30.0) -> tuple[Tensor, Tensor, int]:
    """``(Σ speed, histogram [n_bins + 1], count)`` over the foot joints of frame pairs that are both valid."""
    v = foot_speed_per_frame(pred, fps)
    m = _valid(mask, *pred.shape[:2], pred.device)
    ok = (m[:, 1:] & m[:, :-1])[..., None].expand_as(v)
    v = v[ok]
    n_bins = int(round(SPEED_MAX_MM_S / SPEED_BIN_MM_S))
    idx = (v / SPEED_BIN_MM_S).floor().clamp(max=n_bins).long()
    hist = torch.bincount(idx, minlength=n_bins + 1).to(torch.float64)
    return v.sum(), hist, int(v.numel())


def _foot_speed_compute(total: Tensor, hist: Tensor, count: Tensor | int, q: float = 0.95) -> dict[str, Tensor]:
    """``{"mean", "p95"}`` (mm/s); the percentile is interpolated inside its histogram bin."""
    count = float(count)
    if count == 0:
        nan = torch.tensor(float("nan"), dtype=torch.float64)
        return {"mean": nan, "p95": nan}
    cum = hist.cumsum(0)
    k = int(torch.searchsorted(cum, torch.tensor(q * count, dtype=cum.dtype)))
    before = float(cum[k - 1]) if k > 0 else 0.0
    frac = (q * count - before) / max(float(hist[k]), 1.0)
    return {"mean": (total / count).double(), "p95": torch.tensor((k + frac) * SPEED_BIN_MM_S, dtype=torch.float64)}


def foot_speed(pred: Tensor, mask: Tensor | None = None, fps: float = 30.0) -> dict[str, Tensor]:
    """``{"mean", "p95"}``: the mean and 95th percentile of the foot joints' speed (mm/s) in the pelvis
    frame, over the valid frame pairs (see the module docstring)."""
    return _foot_speed_compute(*_foot_speed_update(pred, mask, fps))


class BoneLengthStd(Metric):
    """:func:`bone_length_std`: ``compute()`` is ``[n_bones]`` (mm); see the module docstring."""

    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("sum_std", default=torch.zeros(len(sk.BONES), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("windows", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, pred: Tensor, mask: Tensor | None = None) -> None:
        s, n = _bone_std_update(pred, mask)
        self.sum_std += s.to(self.sum_std)
        self.windows += n

    def compute(self) -> Tensor:
        return self.sum_std / self.windows if self.windows else torch.full_like(self.sum_std, float("nan"))


class FootSpeed(Metric):
    """:func:`foot_speed`: ``compute()`` is ``{"mean", "p95"}`` (mm/s); histogram states, so that the
    percentile reduces exactly across batches and processes."""

    higher_is_better = False
    full_state_update = False

    def __init__(self, fps: float = 30.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.fps = float(fps)
        n_bins = int(round(SPEED_MAX_MM_S / SPEED_BIN_MM_S)) + 1
        self.add_state("sum_speed", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("hist", default=torch.zeros(n_bins, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("total", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, pred: Tensor, mask: Tensor | None = None) -> None:
        s, h, n = _foot_speed_update(pred, mask, self.fps)
        self.sum_speed += s.to(self.sum_speed)
        self.hist += h.to(self.hist)
        self.total += n

    def compute(self) -> dict[str, Tensor]:
        return _foot_speed_compute(self.sum_speed, self.hist, self.total)
