"""The smoothing post-filter (``smooth=``): a Gaussian along time over the valid frames, pinned rows kept."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d

from violin_lightning.models.smoothing import gaussian_kernel, smooth_motion


def _reference(x: np.ndarray, sigma: float, valid: np.ndarray) -> np.ndarray:
    """By loops: each valid frame is the kernel-weighted mean of the valid frames within 3 sigma."""
    r = int(np.ceil(3 * sigma))
    out = x.copy()
    B, F = x.shape[:2]
    for b in range(B):
        for i in range(F):
            if not valid[b, i]:
                continue
            num, den = 0.0, 0.0
            for j in range(max(0, i - r), min(F, i + r + 1)):
                if valid[b, j]:
                    w = np.exp(-0.5 * ((j - i) / sigma) ** 2)
                    num, den = num + w * x[b, j], den + w
            out[b, i] = num / den
    return out


@pytest.mark.parametrize("sigma", [0.7, 1.0, 2.0])
def test_smooth_motion_is_the_normalised_gaussian_over_valid_frames(sigma):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 30, 5, 3))
    valid = np.ones((2, 30), bool)
    valid[1, 22:] = False  # a window that ends early
    got = smooth_motion(torch.from_numpy(x), sigma, valid=torch.from_numpy(valid)).numpy()
    np.testing.assert_allclose(got, _reference(x, sigma, valid), rtol=1e-10, atol=1e-12)
    assert np.array_equal(got[1, 22:], x[1, 22:])  # invalid frames keep their values
    # away from the edges it is scipy's Gaussian filter (truncated at 3 sigma)
    r = int(np.ceil(3 * sigma))
    ref = gaussian_filter1d(x[0], sigma, axis=0, mode="constant", radius=r)
    np.testing.assert_allclose(got[0, r:-r], ref[r:-r], rtol=1e-9, atol=1e-12)
    assert float(np.abs(np.diff(got[0], 3, axis=0)).mean()) < 0.5 * float(np.abs(np.diff(x[0], 3, axis=0)).mean())


def test_pinned_rows_keep_their_values_and_sigma_zero_is_the_identity():
    x = torch.randn(1, 20, 4, 3)
    pinned = torch.zeros(1, 20, 4, 1, dtype=torch.bool)
    pinned[:, :, 2] = True
    got = smooth_motion(x, 1.5, pinned=pinned)
    assert torch.equal(got[:, :, 2], x[:, :, 2])
    assert not torch.allclose(got[:, :, 0], x[:, :, 0])
    assert got.dtype == x.dtype
    assert smooth_motion(x, 0.0) is x
    k = gaussian_kernel(1.5)
    assert len(k) == 11 and abs(float(k.sum()) - 1.0) < 1e-12


def test_m_test_step_post_process_smooths_before_the_skeleton_and_keeps_the_guides_rows():
    from tests.test_motion_diffusion import toy_batches
    from violin_lightning import skeleton as sk
    from violin_lightning.models.motion.sampler import post_process
    from violin_lightning.models.rigid import fit_skeleton

    x = toy_batches(1)[0]["motion"][None].double()
    x = x + 0.002 * torch.randn_like(x)
    mask = torch.ones(x.shape[:2], dtype=torch.bool)
    cmask = torch.zeros(*x.shape[:2], sk.N_ROWS, 1, dtype=torch.bool)
    cmask[:, :, list(sk.FINGERTIPS_LEFT)] = True
    post = post_process
    assert post(x, {"skeleton": "raw"}, mask, (cmask, x), None, None) is x  # off: the raw sample
    got = post(x, {"smooth": 1.5, "skeleton": "raw"}, mask, (cmask, x), None, None)
    torch.testing.assert_close(got, smooth_motion(x, 1.5, cmask, mask))
    assert torch.equal(got[:, :, list(sk.FINGERTIPS_LEFT)], x[:, :, list(sk.FINGERTIPS_LEFT)])
    rigid = post(x, {"smooth": 1.5, "skeleton": "rigid"}, mask, (cmask, x), None, None)
    torch.testing.assert_close(rigid, fit_skeleton(got, "rigid", cmask))
