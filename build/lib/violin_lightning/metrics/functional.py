"""Functional forms of the paper's metrics (eqs. 9–12), torchmetrics style.

Conventions shared by every function here (see ``docs/paper.md``, "Reductions"):

* Motion inputs are ``[B, F, R, 3]`` model tensors (violin-local frame, metres; rows per
  :mod:`violin_lightning.skeleton`) or already-flattened ``[B, F, D]`` features. A 3-d input is
  always read as ``[B, F, D]``; an unbatched ``[F, 77, 3]`` tensor is refused (add a batch dim).
* ``rows`` selects rows of a ``[B, F, R, 3]`` input before anything else: a group name of
  :data:`violin_lightning.skeleton.GROUPS` (``"right_arm"``) or a sequence of row indices.
* ``mask [B, F]`` bool (True = valid frame) is optional; masked frames never count.
* Every ``||·||₁`` is the **mean** over the D coordinates (rows × 3), not the sum.
* Each metric ``x`` has ``_x_update(...) -> (sum, count)`` and ``_x_compute(sum, count)`` so that
  sums and counts add across batches and processes; ``x(...)`` is compute(update(...)).
  A metric with ``count == 0`` is NaN.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor
from torchmetrics.functional.regression.mae import _mean_absolute_error_update

from violin_lightning import skeleton as sk
from violin_lightning.metrics.dtw import dtw_pairs

__all__ = [
    "REPORT_GROUPS",
    "report_groups",
    "resolve_rows",
    "select_rows",
    "l1",
    "dtw",
    "dtw_per_sequence",
    "jerk",
    "jerk_per_frame",
    "ard",
    "ard_from_rolls",
    "per_group",
]

Rows = str | Sequence[int] | None

#: The groups reported beside each other (README and results tables), in this order.
REPORT_GROUPS: tuple[str, ...] = ("all", "joints", "right_arm", "left_arm", "left_hand", "bow")


def report_groups(groups: Sequence[str] = REPORT_GROUPS) -> dict[str, tuple[int, ...]]:
    """``{group name: rows of the model tensor}`` for the reported groups (from ``skeleton.GROUPS``)."""
    return {g: tuple(resolve_rows(g)) for g in groups}


def resolve_rows(rows: Rows) -> list[int] | None:
    """Row indices for ``rows`` (a ``skeleton.GROUPS`` name, a sequence of ints, or None = all)."""
    if rows is None:
        return None
    if isinstance(rows, str):
        if rows not in sk.GROUPS:
            raise ValueError(f"unknown row group {rows!r}; known groups: {sorted(sk.GROUPS)}")
        return list(sk.GROUPS[rows])
    out = [int(r) for r in rows]
    if not out:
        raise ValueError("rows is empty")
    return out


def select_rows(x: Tensor, rows: Rows = None, name: str = "pred") -> Tensor:
    """``[B, F, D]`` view of ``x`` (``[B, F, R, 3]`` → rows selected, flattened; ``[B, F, D]`` as is)."""
    if not isinstance(x, Tensor):
        x = torch.as_tensor(x)
    r = resolve_rows(rows)
    if x.ndim == 4:
        if r is not None:
            if max(r) >= x.shape[2] or min(r) < -x.shape[2]:
                raise ValueError(f"{name}: rows {rows!r} out of range for {x.shape[2]} rows")
            x = x[:, :, r]
        return x.reshape(x.shape[0], x.shape[1], -1)
    if x.ndim == 3:
        if tuple(x.shape[1:]) == (sk.N_ROWS, 3):
            raise ValueError(
                f"{name}: shape {tuple(x.shape)} looks like one unbatched [F, {sk.N_ROWS}, 3] sequence; "
                "add a batch dimension (x[None])"
            )
        if r is not None:
            raise ValueError(
                f"{name}: rows={rows!r} needs a [B, F, R, 3] input, got [B, F, D] {tuple(x.shape)}"
            )
        return x
    raise ValueError(f"{name}: expected [B, F, R, 3] or [B, F, D], got shape {tuple(x.shape)}")


def _check_pair(pred: Tensor, target: Tensor) -> None:
    if pred.shape != target.shape:
        raise ValueError(f"pred and target shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")


def _check_mask(mask: Tensor | None, B: int, F: int, device: torch.device) -> Tensor | None:
    if mask is None:
        return None
    mask = torch.as_tensor(mask, device=device)
    if tuple(mask.shape) != (B, F):
        raise ValueError(f"mask must be [B, F] = {(B, F)}, got {tuple(mask.shape)}")
    return mask.to(torch.bool)


def _safe_div(total: Tensor, count: Tensor | int) -> Tensor:
    count = torch.as_tensor(count, device=total.device)
    if bool(count == 0):
        return torch.full_like(total, float("nan"))
    return total / count


# --- L1 (eq. 9) ------------------------------------------------------------------------------


def _l1_update(
    pred: Tensor, target: Tensor, mask: Tensor | None = None, rows: Rows = None
) -> tuple[Tensor, int]:
    """``(Σ |pred - target| over valid frames × coordinates, number of those elements)``.

    Every frame has the same D coordinates, so sum/count is the mean over valid frames of the
    per-frame mean absolute distance (eq. 9 with the mean-over-coordinates norm). Uses
    torchmetrics' ``_mean_absolute_error_update`` on the selected elements."""
    p = select_rows(pred, rows, "pred")
    t = select_rows(target, rows, "target")
    _check_pair(p, t)
    m = _check_mask(mask, p.shape[0], p.shape[1], p.device)
    if m is not None:
        p, t = p[m], t[m]
    s, n = _mean_absolute_error_update(p.contiguous(), t.contiguous(), num_outputs=1)
    return s, n


def _l1_compute(sum_abs_error: Tensor, count: Tensor | int) -> Tensor:
    """L1 = sum / count (NaN when nothing was counted)."""
    return _safe_div(sum_abs_error, count).reshape(())


def l1(pred: Tensor, target: Tensor, mask: Tensor | None = None, rows: Rows = None) -> Tensor:
    """Paper eq. 9: mean over valid frames of ``mean_d |x_gt - x_pred|`` (metres). Scalar tensor."""
    return _l1_compute(*_l1_update(pred, target, mask, rows))


# --- DTW (eq. 10) ----------------------------------------------------------------------------


def dtw_per_sequence(
    pred: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    rows: Rows = None,
    band: int | None = None,
    backend: str = "auto",
) -> Tensor:
    """Paper eq. 10 per pair, ``[B]``: ``min_path Σ c(i, j) / n`` with ``c`` the mean absolute
    difference over coordinates (metres) and ``n`` the pair's number of valid frames (each sequence
    restricted to its valid frames, in order; see :mod:`violin_lightning.metrics.dtw`). NaN for a
    pair without valid frames. ``band``: Sakoe-Chiba radius in frames. ``backend``: ``"auto"``
    (numba on CPU, torch wavefront elsewhere), ``"numba"``, ``"torch"``. Not differentiable."""
    p = select_rows(pred, rows, "pred")
    t = select_rows(target, rows, "target")
    _check_pair(p, t)
    m = _check_mask(mask, p.shape[0], p.shape[1], p.device)
    return dtw_pairs(p, t, m, band=band, backend=backend)


def _dtw_update(pred: Tensor, target: Tensor, mask: Tensor | None = None, **kw) -> tuple[Tensor, int]:
    """``(Σ per-pair DTW, number of pairs with at least one valid frame)``; ``kw``: ``rows``, ``band``,
    ``backend`` of :func:`dtw_per_sequence`."""
    d = dtw_per_sequence(pred, target, mask, **kw)
    ok = ~torch.isnan(d)
    return d[ok].sum(), int(ok.sum())


def _dtw_compute(total: Tensor, count: Tensor | int) -> Tensor:
    """DTW = mean over pairs (NaN when there was none)."""
    return _safe_div(total, count).reshape(())


def dtw(pred: Tensor, target: Tensor, mask: Tensor | None = None, **kw) -> Tensor:
    """Mean over sequence pairs of :func:`dtw_per_sequence` (metres; ``kw``: ``rows``, ``band``,
    ``backend``). Scalar tensor."""
    return _dtw_compute(*_dtw_update(pred, target, mask, **kw))


# --- Jerk (eq. 11) ---------------------------------------------------------------------------


def _jerk_update(
    pred: Tensor, mask: Tensor | None = None, rows: Rows = None, fps: float = 60.0, physical: bool = False
) -> tuple[Tensor, int]:
    """``(Σ over valid frames of mean_d |Δ³x|, number of valid frames)``.

    ``Δ³x_i = x_{i+3} - 3 x_{i+2} + 3 x_{i+1} - x_i`` (metres per frame³), for ``i = 0..F-4``; a
    frame ``i`` is valid when frames ``i..i+3`` all are. ``physical=True`` multiplies by ``fps³``
    (m/s³)."""
    x = select_rows(pred, rows, "pred")
    B, F = x.shape[:2]
    m = _check_mask(mask, B, F, x.device)
    if F < 4:
        return x.new_zeros(()), 0
    per_frame = jerk_per_frame(x)  # [B, F-3]
    if m is not None:
        ok = m[:, 3:] & m[:, 2:-1] & m[:, 1:-2] & m[:, :-3]
        per_frame = per_frame[ok]
    total = per_frame.sum()
    if physical:
        total = total * float(fps) ** 3
    return total, int(per_frame.numel())


def jerk_per_frame(pred: Tensor, rows: Rows = None) -> Tensor:
    """``[B, F-3]``: ``mean_d |Δ³x_i|`` (metres/frame³) over the coordinates, ``Δ³x_i = x_{i+3} −
    3x_{i+2} + 3x_{i+1} − x_i`` (eq. 11 before the mean over frames); no mask."""
    x = select_rows(pred, rows, "pred")
    d3 = x[:, 3:] - 3.0 * x[:, 2:-1] + 3.0 * x[:, 1:-2] - x[:, :-3]  # [B, F-3, D]
    return d3.abs().mean(-1)


def _jerk_compute(total: Tensor, count: Tensor | int) -> Tensor:
    """Jerk = sum / count (NaN when no frame had 4 valid neighbours)."""
    return _safe_div(total, count).reshape(())


def jerk(
    pred: Tensor, mask: Tensor | None = None, rows: Rows = None, fps: float = 60.0, physical: bool = False
) -> Tensor:
    """Paper eq. 11: mean over frames of ``mean_d |∂³x/∂i³|`` with the third finite difference;
    m/frame³ by default (the paper's unit), m/s³ with ``physical=True`` (× fps³). Scalar tensor."""
    return _jerk_compute(*_jerk_update(pred, mask, rows, fps, physical))


# --- ARD (eq. 12) ----------------------------------------------------------------------------


def _check_midi(midi: Tensor, name: str) -> None:
    if midi.ndim != 4 or midi.shape[2] != 3:
        raise ValueError(f"{name}: MIDI rolls must be [B, F, 3, P], got shape {tuple(midi.shape)}")


def _ard_update(midi_true: Tensor, midi_pred: Tensor, mask: Tensor | None = None) -> tuple[Tensor, int]:
    """``(Σ over valid frames of ||MIDI_i - Â_i||₂ over the 3·P vector, number of valid frames)``."""
    _check_midi(midi_true, "midi_true")
    _check_midi(midi_pred, "midi_pred")
    if midi_true.shape != midi_pred.shape:
        raise ValueError(
            f"ARD: true and predicted MIDI shapes differ: {tuple(midi_true.shape)} vs {tuple(midi_pred.shape)} "
            "(check A's pitch range and the data's pitch range)"
        )
    midi_true = midi_true.to(device=midi_pred.device, dtype=midi_pred.dtype)
    B, F = midi_true.shape[:2]
    dist = torch.linalg.vector_norm((midi_true - midi_pred).reshape(B, F, -1), ord=2, dim=-1)  # [B, F]
    m = _check_mask(mask, B, F, dist.device)
    if m is not None:
        dist = dist[m]
    return dist.sum(), int(dist.numel())


def _ard_compute(total: Tensor, count: Tensor | int) -> Tensor:
    """ARD = sum / count (NaN when nothing was counted)."""
    return _safe_div(total, count).reshape(())


def ard_from_rolls(midi_true: Tensor, midi_pred: Tensor, mask: Tensor | None = None) -> Tensor:
    """Paper eq. 12 on precomputed rolls ``[B, F, 3, P]`` (onset, frame, velocity/127): the mean over
    valid frames of the unsquared L2 distance over the 3·P vector. Scalar tensor."""
    return _ard_compute(*_ard_update(midi_true, midi_pred, mask))


def midi_from_motion(a_model, motion: Tensor) -> Tensor:
    """``a_model.midi_from_motion(motion)`` (or ``a_model(motion)`` for a plain callable), with the
    motion moved to A's device when A has parameters."""
    fn = getattr(a_model, "midi_from_motion", None)
    if fn is None:
        if not callable(a_model):
            raise TypeError(
                f"ARD: a_model must have midi_from_motion(x) or be callable, got {type(a_model)!r}"
            )
        fn = a_model
    params = getattr(a_model, "parameters", None)
    if callable(params):
        first = next(iter(params()), None)
        if first is not None:
            motion = motion.to(device=first.device)
    return fn(motion)


def _check_a_compat(a_model, midi_true: Tensor) -> None:
    lo, hi = getattr(a_model, "pitch_min", None), getattr(a_model, "pitch_max", None)
    if lo is not None and hi is not None and int(hi) - int(lo) + 1 != midi_true.shape[-1]:
        raise ValueError(
            f"ARD: A's pitch range {lo}..{hi} ({int(hi) - int(lo) + 1} pitches) does not match the true MIDI "
            f"rolls' P = {midi_true.shape[-1]}"
        )


def ard(pred: Tensor, midi: Tensor, a_model, mask: Tensor | None = None) -> Tensor:
    """Paper eq. 12: mean over valid frames of ``||MIDI_i - A(x̂)_i||₂`` (unsquared, over the 3·P
    vector). ``pred [B, F, 77, 3]`` denormalised violin-local motion, ``midi [B, F, 3, P]`` true
    rolls, ``a_model`` any object with ``midi_from_motion`` (the training A or a judge A; it is
    only called, never stored or switched to train/eval). Scalar tensor."""
    _check_a_compat(a_model, midi)
    return ard_from_rolls(midi, midi_from_motion(a_model, pred), mask)


# --- per-group -------------------------------------------------------------------------------


def per_group(
    fn: Callable[..., Tensor], *args, groups: Sequence[str] = REPORT_GROUPS, **kwargs
) -> dict[str, Tensor]:
    """``{group: fn(*args, rows=group, **kwargs)}`` for :func:`l1`, :func:`dtw` or :func:`jerk`."""
    if "rows" in kwargs:
        raise ValueError("per_group sets rows itself; do not pass rows")
    return {g: fn(*args, rows=g, **kwargs) for g in groups}
