"""The seams of long-form motion: jerk where windows join against jerk inside them, and the optional
post-filter that smooths the joins (reported apart from the raw motion)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from violin_lightning.metrics.functional import jerk_per_frame


def seam_jerk(x: np.ndarray, junctions: Sequence[int], blends: Sequence[tuple[int, int]] = (), rows=None) -> dict:
    """Jerk at window seams against jerk inside windows (raw motion ``x [F, R, 3]``).

    A third difference ``Δ³x_i`` (frames ``i..i+3``) *crosses* a junction ``j`` (a frame where the source of
    the output changes) when ``i < j <= i + 3``. ``seam`` = mean per-frame jerk
    (:func:`~violin_lightning.metrics.functional.jerk_per_frame`) of the differences that cross a
    junction; ``blend`` = mean over differences touching a cross-fade span; ``inside`` = mean over
    differences that neither cross a junction nor touch a blend. ``ratio = seam / inside``,
    ``blend_ratio = blend / inside`` (NaN when undefined). ``rows``: model-tensor rows (default all)."""
    xt = torch.as_tensor(np.asarray(x, dtype=np.float64))[None]
    j = jerk_per_frame(xt, rows)[0].numpy() if xt.shape[1] >= 4 else np.zeros(0)
    i = np.arange(len(j))
    cross = np.zeros(len(j), bool)
    for q in junctions:
        cross |= (i < q) & (q <= i + 3)
    touch = np.zeros(len(j), bool)
    for a, b in blends:
        touch |= (i + 3 >= a) & (i < b)
    inside = ~cross & ~touch
    mean = lambda m: float(j[m].mean()) if m.any() else float("nan")  # noqa: E731
    seam, blend, ins = mean(cross), mean(touch), mean(inside)
    return {
        "seam": seam,
        "inside": ins,
        "ratio": seam / ins if ins > 0 else float("nan"),
        "blend": blend,
        "blend_ratio": blend / ins if ins > 0 else float("nan"),
        "n_seam": int(cross.sum()),
        "n_inside": int(inside.sum()),
    }


def smooth_seams(x: np.ndarray, junctions: Sequence[int], radius: int = 4, sigma: float = 1.5) -> np.ndarray:
    """Optional post-filter: near each junction (± ``radius`` frames) the motion is blended (raised cosine
    in the distance to the junction) toward a Gaussian-smoothed copy (``sigma`` frames). Elsewhere the
    motion is unchanged."""
    from scipy.ndimage import gaussian_filter1d

    x = np.asarray(x, dtype=np.float64)
    sm = gaussian_filter1d(x, sigma, axis=0, mode="nearest")
    wgt = np.zeros(len(x))
    for q in junctions:
        d = np.abs(np.arange(len(x)) - (q - 0.5))
        wgt = np.maximum(wgt, np.where(d <= radius, 0.5 + 0.5 * np.cos(np.pi * d / (radius + 1)), 0.0))
    return ((1 - wgt)[:, None, None] * x + wgt[:, None, None] * sm).astype(np.float32)
