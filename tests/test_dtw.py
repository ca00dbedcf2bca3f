"""DTW (paper eq. 10): both backends against one plain O(F²) NumPy DP, and known cases."""

from __future__ import annotations

import numba
import numpy as np
import pytest
import torch

from violin_lightning import skeleton as sk
from violin_lightning.metrics import DTW, dtw, dtw_per_sequence, l1
from violin_lightning.metrics.dtw import dtw_numba, dtw_torch

BACKENDS = ("numba", "torch")


def dtw_reference(x: np.ndarray, y: np.ndarray, band: int | None = None) -> float:
    """Plain DP: cost = mean |x_i - y_j| over coordinates, hard min over paths, / n."""
    n = len(x)
    D = np.full((n + 1, n + 1), np.inf)
    D[0, 0] = 0.0
    for i in range(n):
        for j in range(n):
            if band is not None and abs(i - j) > band:
                continue
            c = np.mean(np.abs(x[i] - y[j]))
            D[i + 1, j + 1] = c + min(D[i, j], D[i, j + 1], D[i + 1, j])
    return D[n, n] / n


def reference_batch(pred, target, mask, band=None) -> np.ndarray:
    pred = np.asarray(pred, np.float64).reshape(pred.shape[0], pred.shape[1], -1)
    target = np.asarray(target, np.float64).reshape(pred.shape)
    out = []
    for b in range(pred.shape[0]):
        m = np.ones(pred.shape[1], bool) if mask is None else np.asarray(mask[b])
        out.append(dtw_reference(pred[b, m], target[b, m], band) if m.any() else np.nan)
    return np.array(out)


def _inputs(seed=0, B=5, F=23, R=5):
    g = torch.Generator().manual_seed(seed)
    pred = torch.randn(B, F, R, 3, generator=g, dtype=torch.float64)
    target = torch.randn(B, F, R, 3, generator=g, dtype=torch.float64)
    mask = torch.rand(B, F, generator=g) > 0.3
    mask[0] = True  # full
    mask[1] = False  # empty
    mask[2, :] = False
    mask[2, 7] = True  # a single frame
    return pred, target, mask


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("band", [None, 0, 3])
def test_dtw_matches_numpy_reference_with_masks(backend, band):
    pred, target, mask = _inputs()
    got = dtw_per_sequence(pred, target, mask, band=band, backend=backend).double().numpy()
    ref = reference_batch(pred.numpy(), target.numpy(), mask.numpy(), band)
    assert np.isnan(got[1]) and np.isnan(ref[1])
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-7, equal_nan=True)
    # The metric value is the mean over the pairs that have valid frames.
    np.testing.assert_allclose(
        float(dtw(pred, target, mask, band=band, backend=backend)), np.nanmean(ref), rtol=1e-5
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_dtw_float32_against_reference_full_width(backend):
    """Model-tensor width (77 rows × 3 = 231), float32 inputs, lengths that are not a multiple of
    the kernel's 4-row block."""
    g = torch.Generator().manual_seed(1)
    pred = torch.randn(3, 30, sk.N_ROWS, 3, generator=g) * 0.1
    target = pred.roll(2, dims=1) + 0.01 * torch.randn(3, 30, sk.N_ROWS, 3, generator=g)
    mask = torch.ones(3, 30, dtype=torch.bool)
    mask[1, 27:] = False
    mask[2, 10:13] = False
    got = dtw_per_sequence(pred, target, mask, backend=backend).double().numpy()
    ref = reference_batch(pred.numpy(), target.numpy(), mask.numpy())
    np.testing.assert_allclose(got, ref, rtol=1e-5)


def test_backends_agree_on_long_sequences():
    g = torch.Generator().manual_seed(2)
    pred = torch.randn(3, 150, 40, generator=g)
    target = torch.randn(3, 150, 40, generator=g)
    n = torch.tensor([150, 97, 1])
    a = dtw_numba(pred.numpy(), target.numpy(), n.numpy(), band=20)
    b = dtw_torch(pred.double(), target.double(), n, band=20).numpy()
    np.testing.assert_allclose(a, b, rtol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_dtw_of_a_sequence_with_itself_is_zero(backend):
    pred, _, mask = _inputs(seed=3)
    d = dtw_per_sequence(pred, pred.clone(), mask, backend=backend)
    ok = mask.any(1)
    assert torch.all(d[ok].abs() < 1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_band_zero_is_frame_aligned_l1(backend):
    """With a zero-width band the only path is the diagonal: DTW = mean frame L1 = eq. 9."""
    pred, target, _ = _inputs(seed=4)
    d = dtw_per_sequence(pred, target, band=0, backend=backend)
    per_seq = torch.stack([l1(pred[b : b + 1], target[b : b + 1]) for b in range(len(pred))])
    torch.testing.assert_close(d.double(), per_seq, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_time_shifted_copy_is_far_below_its_l1(backend):
    fps, F, shift = 60, 240, 6
    t = np.arange(F + shift) / fps
    rng = np.random.default_rng(5)
    freq = rng.uniform(0.5, 2.0, size=(sk.N_ROWS, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(sk.N_ROWS, 3))
    traj = 0.1 * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])  # [F+s, 77, 3] metres
    x = torch.tensor(traj[shift:][None])
    y = torch.tensor(traj[:-shift][None])  # the same motion, 6 frames (100 ms) late
    d = float(dtw(x, y, backend=backend))
    e = float(l1(x, y))
    assert e > 0.005
    assert d < 0.1 * e, (d, e)


@pytest.mark.parametrize("backend", BACKENDS)
def test_rows_select_a_group(backend):
    pred, target, mask = _inputs(seed=6, R=sk.N_ROWS, F=12, B=3)
    got = dtw_per_sequence(pred, target, mask, rows="bow", backend=backend)
    rows = list(sk.GROUPS["bow"])
    ref = reference_batch(pred[:, :, rows].numpy(), target[:, :, rows].numpy(), mask.numpy())
    np.testing.assert_allclose(got.double().numpy(), ref, rtol=1e-5, equal_nan=True)


def test_metric_class_split_batches_equal_whole():
    pred, target, mask = _inputs(seed=7)
    whole = DTW()
    whole.update(pred, target, mask)
    parts = DTW()
    parts.update(pred[:2], target[:2], mask[:2])
    parts.update(pred[2:], target[2:], mask[2:])
    ref = np.nanmean(reference_batch(pred.numpy(), target.numpy(), mask.numpy()))
    np.testing.assert_allclose(float(whole.compute()), ref, rtol=1e-5)
    np.testing.assert_allclose(float(parts.compute()), ref, rtol=1e-5)
    assert int(parts.total) == int(mask.any(1).sum())


def test_bad_inputs_raise_clear_errors():
    x = torch.zeros(2, 5, 4, 3)
    with pytest.raises(ValueError, match="backend"):
        dtw(x, x, backend="cuda-magic")
    with pytest.raises(ValueError, match="shapes differ"):
        dtw(x, torch.zeros(2, 6, 4, 3))
    with pytest.raises(ValueError, match="mask"):
        dtw(x, x, mask=torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="band"):
        dtw(x, x, band=-1)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="numba has one thread here: nothing to change")
def test_dtw_numba_leaves_torch_s_thread_count_as_it_was():
    """numba's OpenMP layer shares torch's OpenMP runtime and sets its thread count at each launch: the DTW
    kernel must leave torch's count as it found it (else the rest of a run, and a multirun's next job,
    train with numba's count and round differently)."""
    n = torch.get_num_threads()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 16, 6)).astype(np.float32)
    try:
        torch.set_num_threads(1)
        dtw_numba(x, x[:, ::-1].copy())
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(n)
