"""Fingertip-to-string coordinates (models/components/string_features.py) against the instrument
model's own geometry, computed independently with NumPy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from violin_lightning import instrument, skeleton
from violin_lightning.models.components.string_features import (
    LOG_DISTANCE_FLOOR,
    N_CANDIDATES,
    PitchCandidates,
    StringCoordinates,
)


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
            n = float(instrument.semitones_from_distance(np.clip(d, -0.25 * instrument.STRING_LENGTH,
                    0.9 * instrument.STRING_LENGTH)))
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


# ---------------------------------------------------------------------------------------- pitch candidates
def test_pitch_candidates_match_numpy_kernels():
    rng = np.random.default_rng(1)
    n = rng.uniform(-2.0, 30.0, (3, 4, 4))
    pc = PitchCandidates(55, 102, sigma=0.35).double()
    got = pc(torch.as_tensor(n)).numpy()
    assert got.shape == (3, N_CANDIDATES, 48)
    open_ = np.array(instrument.OPEN_STRINGS, dtype=np.float64)
    pitches = np.arange(55, 103)
    for b in range(3):
        cands = [open_[s] + n[b, k, s] for k in range(4) for s in range(4)] + list(open_)
        ref = np.exp(-0.5 * ((pitches[None] - np.array(cands)[:, None]) / 0.35) ** 2)
        np.testing.assert_allclose(got[b], ref, atol=1e-12)
    with pytest.raises(ValueError, match="sigma"):
        PitchCandidates(55, 102, sigma=0.0)


def test_a_finger_on_its_stop_point_peaks_at_the_played_pitch():
    """Fingertips placed at ``instrument.stop_point(s, n)``: the (fingertip, string) candidate's
    kernel peaks at ``OPEN[s] + n`` and gives the neighbouring semitones about 0.017 of that."""
    sc, pc = StringCoordinates().double(), PitchCandidates(55, 102).double()
    for s, stops in ((0, (1, 3, 5, 7)), (1, (2, 4, 5, 7)), (2, (0, 2, 3, 5)), (3, (7, 9, 10, 12))):
        tips = torch.as_tensor(np.stack([instrument.stop_point(s, n) for n in stops]))
        k = pc(sc(tips)[..., 0])  # [C, P]
        for finger, n in enumerate(stops):
            row = k[finger * 4 + s]
            p = instrument.OPEN_STRINGS[s] + n
            assert int(row.argmax()) + 55 == p
            assert float(row[p - 55]) == pytest.approx(1.0, abs=1e-9)
            if p > 55:
                assert float(row[p - 56]) == pytest.approx(np.exp(-0.5 / 0.35**2), rel=1e-6)
        for o in range(4):  # the open strings do not depend on the fingers
            assert int(k[16 + o].argmax()) + 55 == instrument.OPEN_STRINGS[o]


def test_pitch_candidates_pass_gradients_to_the_stops():
    n = torch.full((2, 4, 4), 3.2, dtype=torch.float64, requires_grad=True)
    (PitchCandidates(55, 102).double()(n)[..., :16, :] * torch.arange(48.0, dtype=torch.float64)).sum().backward()
    assert torch.all(n.grad != 0)
