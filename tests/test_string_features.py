"""Fingertip-to-string coordinates (models/components/string_features.py) against the instrument
model's own geometry, computed independently with NumPy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from violin_lightning import instrument, skeleton
from violin_lightning.models.components.string_features import LOG_DISTANCE_FLOOR, StringCoordinates


def _numpy_reference(tips: np.ndarray) -> np.ndarray:
    """[K, 3] -> [K, 4, 4]: (semitones, lateral, vertical, log distance) per string, from the
    string endpoints of ``instrument`` (lateral: the component of the offset perpendicular to the
    string in the plane holding it and the z axis' normal; vertical: the remaining one)."""
    bridge, nut = instrument.string_endpoints()
    out = np.zeros((len(tips), 4, 4))
    for s in range(4):
        u = (bridge[s] - nut[s]) / np.linalg.norm(bridge[s] - nut[s])
        lat = np.cross([0.0, 0.0, 1.0], u)
        lat /= np.linalg.norm(lat)
        lat *= np.sign(lat[1])
        up = np.cross(u, lat)
        up *= np.sign(up[2])
        for k, p in enumerate(tips):
            rel = p - nut[s]
            d = float(rel @ u)
            n = float(instrument.semitones_from_distance(np.clip(d, -0.25 * instrument.STRING_LENGTH, 0.9 * instrument.STRING_LENGTH)))
            a, b = float(rel @ lat), float(rel @ up)
            out[k, s] = (n, a, b, np.log(np.hypot(a, b) + LOG_DISTANCE_FLOOR))
    return out


def test_stop_points_read_back_as_their_semitones():
    sc = StringCoordinates().double()
    for s in range(4):
        for n in (0.0, 1.0, 4.5, 7.0, 12.0):
            f = sc(torch.as_tensor(instrument.stop_point(s, n))[None])[0, s]
            assert float(f[0]) == pytest.approx(n, abs=1e-9)
            assert abs(float(f[1])) < 1e-9 and abs(float(f[2])) < 1e-9
            assert float(f[3]) == pytest.approx(np.log(LOG_DISTANCE_FLOOR), abs=2e-3)


def test_matches_numpy_reference_and_orientation():
    rng = np.random.default_rng(0)
    tips = np.column_stack([rng.uniform(0.1, 0.34, 20), rng.uniform(-0.02, 0.02, 20), rng.uniform(-0.03, 0.02, 20)])
    got = StringCoordinates().double()(torch.as_tensor(tips)).numpy()
    np.testing.assert_allclose(got, _numpy_reference(tips), atol=1e-9)
    # A point on the A string moved 3 mm towards the G string and 4 mm up reads (+3 mm, +4 mm).
    p = instrument.stop_point(2, 5.0) + np.array([0.0, 0.003, 0.004])
    f = StringCoordinates().double()(torch.as_tensor(p)[None])[0, 2].numpy()
    assert f[1] == pytest.approx(0.003, abs=2e-4) and f[2] == pytest.approx(0.004, abs=3e-4)


def test_from_motion_picks_the_left_fingertips_and_is_differentiable():
    x = torch.randn(2, 5, skeleton.N_ROWS, 3, dtype=torch.float64) * 0.05 + 0.2
    x.requires_grad_(True)
    sc = StringCoordinates().double()
    f = sc.from_motion(x)
    assert f.shape == (2, 5, 4, 4, 4)
    torch.testing.assert_close(f, sc(x[:, :, list(skeleton.FINGERTIPS_LEFT)]))
    f.sum().backward()
    g = x.grad.abs().sum(dim=(0, 1, 3))
    assert torch.all(g[list(skeleton.FINGERTIPS_LEFT)] > 0)
    others = [r for r in range(skeleton.N_ROWS) if r not in skeleton.FINGERTIPS_LEFT]
    assert torch.all(g[others] == 0)
    with pytest.raises(ValueError, match="77"):
        sc.from_motion(torch.zeros(3, 10, 3))
