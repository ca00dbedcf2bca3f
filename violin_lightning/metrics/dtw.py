"""Dynamic time warping with an L1 frame cost (paper eq. 10), two backends behind one function.

Definition (one value per sequence pair):

* frame cost ``c(i, j) = mean_d |x_i[d] - y_j[d]|`` (the L1 distance as a *mean* over the D
  coordinates, e.g. rows × 3 of the model tensor, metres);
* ``DTW(x, y) = min_path Σ_{(i, j) ∈ path} c(i, j) / n`` over monotone warping paths from
  ``(0, 0)`` to ``(n-1, n-1)`` with steps (1, 0), (0, 1), (1, 1) (the hard minimum, no soft-min);
  ``n`` is the number of valid frames of the sequence.
* With a frame mask ``[B, F]`` (shared by prediction and target), each sequence is first
  restricted to its valid frames: the valid frames of both are taken in order and joined
  (a masked gap in the middle is skipped, not warped over), so ``n = mask[b].sum()``. A pair with
  no valid frame has no value (NaN here; it is left out of the mean by the metric).
* Optional Sakoe-Chiba band: only cells with ``|i - j| <= band`` are allowed.

Backends:

* ``"numba"`` (CPU tensors/arrays): a fused kernel that computes the L1 cost on the fly, a few
  rows at a time, and runs the DP with two rolling rows; the full ``n × n`` cost matrix is never
  stored. Pairs run in parallel (``prange``).
* ``"torch"`` (any device, meant for GPUs): a batched anti-diagonal wavefront. The cost matrix is
  computed per chunk of pairs with ``torch.cdist(p=1)``, skewed so that each anti-diagonal is one
  row, and the DP runs as one loop over the ``2F - 1`` anti-diagonals (no loop over frames or pairs).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch
from numba import njit, prange

__all__ = ["dtw_pairs", "dtw_numba", "dtw_torch", "compact_valid"]

#: Rows of the cost matrix computed together in the numba kernel (each target frame is loaded once
#: per block).
_ROW_BLOCK = 4
#: Fast-math without ``nnan``/``ninf``: the DP relies on ``inf`` borders (and the band) comparing
#: correctly.
_FASTMATH = {"reassoc", "contract", "nsz", "arcp"}


@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _dp_row(cost_row, prev, cur, i, n, band, scale):
    """One DP row: ``cur[j+1] = scale·c(i, j) + min(prev[j], prev[j+1], cur[j])``; index 0 is the
    border (``prev``/``cur`` hold ``n + 1`` entries, ``inf`` outside the band)."""
    inf = np.inf
    if band < 0:
        jlo, jhi = 0, n
    else:
        jlo, jhi = max(0, i - band), min(n, i + band + 1)
    for j in range(0, jlo + 1):
        cur[j] = inf
    for j in range(jlo, jhi):
        m = prev[j]
        if prev[j + 1] < m:
            m = prev[j + 1]
        if cur[j] < m:
            m = cur[j]
        cur[j + 1] = cost_row[j] * scale + m
    for j in range(jhi + 1, n + 1):
        cur[j] = inf


@njit(parallel=True, fastmath=_FASTMATH, cache=True)
def _dtw_kernel(a, b, lengths, band, out):  # pragma: no cover - compiled
    """Fused L1-cost + DP. The target of each pair is transposed to ``[D, n]`` so that the cost of
    a block of 4 prediction frames against all target frames is accumulated as contiguous,
    vectorisable row updates (``c_r[j] += |a[i_r, d] - bT[d, j]|``), sharing each target load
    between the 4 rows. Only ``4 × n`` costs and two DP rows exist at any time."""
    n_pairs = a.shape[0]
    dim = a.shape[2]
    inv_d = 1.0 / dim
    for p in prange(n_pairs):
        n = lengths[p]
        if n <= 0:
            out[p] = np.nan
            continue
        bT = np.ascontiguousarray(b[p, :n].T)  # [D, n]
        prev = np.empty(n + 1, dtype=np.float64)
        cur = np.empty(n + 1, dtype=np.float64)
        prev[:] = np.inf
        prev[0] = 0.0
        cost = np.empty((_ROW_BLOCK, n), dtype=a.dtype)
        c0 = cost[0]
        c1 = cost[1]
        c2 = cost[2]
        c3 = cost[3]
        for i0 in range(0, n, _ROW_BLOCK):
            rows = min(_ROW_BLOCK, n - i0)
            if band < 0:
                jlo, jhi = 0, n
            else:
                jlo, jhi = max(0, i0 - band), min(n, i0 + rows - 1 + band + 1)
            cost[:, jlo:jhi] = 0
            if rows == _ROW_BLOCK:
                for d in range(dim):
                    x0 = a[p, i0, d]
                    x1 = a[p, i0 + 1, d]
                    x2 = a[p, i0 + 2, d]
                    x3 = a[p, i0 + 3, d]
                    row = bT[d]
                    for jj in range(jhi - jlo):  # (a loop from 0 vectorises; range(jlo, jhi) did not)
                        j = jlo + jj
                        y = row[j]
                        c0[j] += abs(x0 - y)
                        c1[j] += abs(x1 - y)
                        c2[j] += abs(x2 - y)
                        c3[j] += abs(x3 - y)
            else:
                for r in range(rows):
                    cr = cost[r]
                    for d in range(dim):
                        x = a[p, i0 + r, d]
                        row = bT[d]
                        for jj in range(jhi - jlo):
                            cr[jlo + jj] += abs(x - row[jlo + jj])
            for r in range(rows):
                _dp_row(cost[r], prev, cur, i0 + r, n, band, inv_d)
                prev, cur = cur, prev
        out[p] = prev[n] / n


def _as_3d(x: torch.Tensor | np.ndarray, name: str):
    if x.ndim == 4:
        x = x.reshape(x.shape[0], x.shape[1], -1)
    if x.ndim != 3:
        raise ValueError(f"dtw: {name} must be [B, F, D] or [B, F, R, 3], got shape {tuple(x.shape)}")
    return x


def compact_valid(x: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Move each sequence's valid frames to the front, in order: ``(x_compact [B,F,D], n [B] long)``.

    Frames past ``n[b]`` are zero."""
    B, F = x.shape[:2]
    if mask is None:
        return x, torch.full((B,), F, dtype=torch.long, device=x.device)
    mask = mask.to(device=x.device, dtype=torch.bool)
    n = mask.sum(1)
    if bool((n == F).all()):
        return x, n
    # Stable sort: valid frames first, original order kept.
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)
    xc = torch.gather(x, 1, order[..., None].expand(-1, -1, x.shape[2]))
    keep = torch.arange(F, device=x.device)[None, :] < n[:, None]
    return xc * keep[..., None].to(xc.dtype), n


def dtw_numba(
    pred: np.ndarray, target: np.ndarray, lengths: np.ndarray | None = None, band: int | None = None
) -> np.ndarray:
    """DTW per pair with the fused numba kernel. ``pred``/``target`` ``[B, F, D]`` (float32 or float64,
    valid frames first), ``lengths [B]`` valid frames per pair (default F). Returns ``[B]`` float64
    (NaN where a pair has no valid frame)."""
    a = np.ascontiguousarray(pred)
    b = np.ascontiguousarray(target)
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float32)
    b = b.astype(a.dtype, copy=False)
    if a.shape != b.shape or a.ndim != 3:
        raise ValueError(f"dtw_numba: pred and target must both be [B, F, D], got {a.shape} and {b.shape}")
    if lengths is None:
        lengths = np.full(a.shape[0], a.shape[1], dtype=np.int64)
    lengths = np.ascontiguousarray(lengths, dtype=np.int64)
    if lengths.shape != (a.shape[0],) or (lengths > a.shape[1]).any():
        raise ValueError(f"dtw_numba: lengths must be [B] with values <= F={a.shape[1]}, got {lengths}")
    out = np.empty(a.shape[0], dtype=np.float64)
    # numba's OpenMP layer runs on the OpenMP runtime torch loaded (the same libgomp.so.1) and sets its
    # thread count at every launch: left alone, the first DTW of a run would change the thread count of
    # every later torch op in the process (a multirun's next job included), and with it the rounding of
    # training. The kernel runs on torch's count, and torch's count is put back whatever happens.
    threads = torch.get_num_threads()
    try:
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
        # One pair per work item: threads that get descheduled on a busy machine do not hold up a
        # static share of the pairs.
        with numba.parallel_chunksize(1):
            _dtw_kernel(a, b, lengths, -1 if band is None else int(band), out)
    finally:
        torch.set_num_threads(threads)
    return out


def _wavefront(cost: torch.Tensor, n: torch.Tensor, band: int | None) -> torch.Tensor:
    """DP over anti-diagonals of ``cost [B, F, F]``; returns the path sums ``[B]`` at ``(n-1, n-1)``."""
    B, F, _ = cost.shape
    dev, dt = cost.device, cost.dtype
    K = 2 * F - 1
    k = torch.arange(K, device=dev)[:, None]
    i = torch.arange(F, device=dev)[None, :]
    j = k - i
    valid = (j >= 0) & (j < F)
    if band is not None:
        valid &= (i - j).abs() <= band
    flat = (i * F + j.clamp(0, F - 1)).reshape(-1)
    skew = cost.reshape(B, F * F)[:, flat].reshape(B, K, F)
    skew = skew.masked_fill(~valid[None], math.inf)
    # Rolling diagonals with an inf border at index 0: r[:, 1 + i] holds cell (i, k - i).
    r2 = torch.full((B, F + 1), math.inf, device=dev, dtype=dt)  # diagonal k-2
    r1 = torch.full((B, F + 1), math.inf, device=dev, dtype=dt)  # diagonal k-1
    r0 = torch.full((B, F + 1), math.inf, device=dev, dtype=dt)  # diagonal k
    r1[:, 1] = skew[:, 0, 0]  # k = 0: the start cell
    end_k = (2 * n - 2).clamp(min=0)
    end_i = (n - 1).clamp(min=0)[:, None] + 1
    out = torch.where(end_k == 0, r1.gather(1, end_i)[:, 0], torch.full_like(end_k, math.nan, dtype=dt))
    for kk in range(1, K):
        best = torch.minimum(torch.minimum(r1[:, :-1], r1[:, 1:]), r2[:, :-1])
        torch.add(skew[:, kk], best, out=r0[:, 1:])
        out = torch.where(end_k == kk, r0.gather(1, end_i)[:, 0], out)
        r2, r1, r0 = r1, r0, r2
    return out


def dtw_torch(
    pred: torch.Tensor,
    target: torch.Tensor,
    lengths: torch.Tensor | None = None,
    band: int | None = None,
    max_chunk_elements: int = 2**27,
) -> torch.Tensor:
    """DTW per pair with the batched anti-diagonal wavefront, on the tensors' device.

    ``pred``/``target`` ``[B, F, D]`` (valid frames first), ``lengths [B]`` (default F). Pairs are
    processed in chunks so that a chunk's skewed cost matrix holds at most ``max_chunk_elements``
    numbers. Returns ``[B]`` in the input's floating dtype (NaN where a pair has no valid frame)."""
    if pred.shape != target.shape or pred.ndim != 3:
        raise ValueError(
            f"dtw_torch: pred and target must both be [B, F, D], got {pred.shape} and {target.shape}"
        )
    B, F, D = pred.shape
    if not pred.is_floating_point():
        pred = pred.float()
    target = target.to(pred.dtype)
    if lengths is None:
        lengths = torch.full((B,), F, dtype=torch.long, device=pred.device)
    lengths = lengths.to(device=pred.device, dtype=torch.long)
    out = torch.full((B,), math.nan, dtype=pred.dtype, device=pred.device)
    if B == 0 or F == 0:
        return out
    chunk = max(1, max_chunk_elements // (2 * F * F))
    with torch.no_grad():
        for s in range(0, B, chunk):
            a, b = pred[s : s + chunk], target[s : s + chunk]
            cost = torch.cdist(a, b, p=1.0) / D
            res = _wavefront(cost, lengths[s : s + chunk], band)
            out[s : s + chunk] = res / lengths[s : s + chunk].clamp(min=1).to(res.dtype)
    out[lengths == 0] = math.nan
    return out


def dtw_pairs(
    pred: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor | None = None,
    band: int | None = None,
    backend: str = "auto",
) -> torch.Tensor:
    """DTW (eq. 10) of each pair: ``[B]``, NaN for a pair without valid frames.

    ``pred``/``target`` ``[B, F, D]`` or ``[B, F, R, 3]`` (flattened to D = R·3); ``mask [B, F]``
    bool, shared by both. ``backend``: ``"auto"`` (numba for CPU tensors, torch otherwise),
    ``"numba"`` or ``"torch"``. The frame cost is the mean absolute difference over the D
    coordinates; the path sum is divided by the number of valid frames (see the module docstring).
    Not differentiable (computed without gradients)."""
    pred = _as_3d(torch.as_tensor(pred), "pred")
    target = _as_3d(torch.as_tensor(target), "target")
    if pred.shape != target.shape:
        raise ValueError(f"dtw: pred and target shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")
    if mask is not None and tuple(mask.shape) != tuple(pred.shape[:2]):
        raise ValueError(f"dtw: mask must be [B, F] = {tuple(pred.shape[:2])}, got {tuple(mask.shape)}")
    if band is not None and band < 0:
        raise ValueError(f"dtw: band must be >= 0 or None, got {band}")
    if backend == "auto":
        backend = "numba" if pred.device.type == "cpu" else "torch"
    pred, target = pred.detach(), target.detach()
    a, n = compact_valid(pred, mask)
    b, _ = compact_valid(target, mask)
    if backend == "numba":
        if pred.device.type != "cpu":
            raise ValueError("dtw: the numba backend needs CPU tensors; use backend='torch' on other devices")
        dt = torch.float64 if pred.dtype == torch.float64 else torch.float32
        res = dtw_numba(a.to(dt).numpy(), b.to(dt).numpy(), n.numpy(), band)
        return torch.from_numpy(res).to(dtype=dt)
    if backend == "torch":
        return dtw_torch(a, b, n, band)
    raise ValueError(f"dtw: unknown backend {backend!r} (use 'auto', 'numba' or 'torch')")
