"""Rigid bones and planted feet (:mod:`violin_lightning.models.rigid`) on a synthetic take with its
joints jittered: every bone at one length, M's directions kept, the rows a guide imposes untouched."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.synthetic import synthesize_take
from violin_lightning.metrics import body
from violin_lightning.models.rigid import fit_skeleton, rigid_bones

J = sk.JOINT_INDEX


@pytest.fixture(scope="module")
def take() -> np.ndarray:
    t = synthesize_take(generate_melody(1, 6.0), 1, 1, fps=30, audio="silent", dtype=np.float64)
    return geometry.to_model_tensor(t.joints, t.bow, t.violin)[None]  # [1, F, 77, 3]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_a_rigid_skeleton_comes_back_as_it_was(take):
    """Rebuilding is idempotent: a skeleton that is rigid already (here, one rebuilt once; the synthetic
    take's spine breathes by about a millimetre) comes back unchanged."""
    once = rigid_bones(torch.from_numpy(take))
    assert body.bone_length_std(once).max() < 1e-6
    np.testing.assert_allclose(rigid_bones(once).numpy(), once.numpy(), atol=1e-12)
    moved = np.abs(once.numpy() - take).max(axis=(0, 1, 3))  # the synthetic take's bones vary by < 2 mm
    assert 1000 * moved.max() < 10.0


def test_jittered_bones_become_rigid_along_ms_directions(take):
    rng = np.random.default_rng(0)
    x = take + rng.normal(scale=0.004, size=take.shape)
    assert body.bone_length_std(torch.from_numpy(x)).max() > 3.0
    out = rigid_bones(torch.from_numpy(x)).numpy()
    assert body.bone_length_std(torch.from_numpy(out)).max() < 1e-6
    L_in = np.median(np.stack([np.linalg.norm(x[0, :, c] - x[0, :, p], axis=-1) for p, c in sk.BONES], -1), 0)
    L_out = np.stack([np.linalg.norm(out[0, :, c] - out[0, :, p], axis=-1) for p, c in sk.BONES], -1)
    np.testing.assert_allclose(L_out, np.broadcast_to(L_in, L_out.shape), rtol=1e-9)  # the median length of each bone
    children = {i: [c for c in range(sk.J) if sk.PARENT_INDEX[c] == i] for i in range(sk.J)}
    for p, c in sk.BONES:
        u_out, u_m = _unit(out[0, :, c] - out[0, :, p]), _unit(x[0, :, c] - x[0, :, p])
        if len(children[p]) == 1:  # a bone of a chain points where M pointed it
            assert (u_out * u_m).sum(-1).min() > 1 - 1e-9, (sk.JOINTS[p], sk.JOINTS[c])
        else:  # a joint's several children keep one shape: every angle between them is constant
            for c2 in children[p]:
                cos = (u_out * _unit(out[0, :, c2] - out[0, :, p])).sum(-1)
                assert cos.std() < 1e-9, (sk.JOINTS[p], sk.JOINTS[c], sk.JOINTS[c2])
            # on average near M's (7 mm of 3-D jitter on 1-3 cm bones)
            assert (u_out * u_m).sum(-1).mean() > np.cos(np.deg2rad(20))
    np.testing.assert_array_equal(out[0, :, 0], x[0, :, 0])  # the pelvis stays
    np.testing.assert_array_equal(out[0, :, sk.J :], x[0, :, sk.J :])  # the bow rows are not joints


def test_imposed_rows_stay_and_the_arm_reaches_them_by_inverse_kinematics(take):
    rng = np.random.default_rng(1)
    x = take + rng.normal(scale=0.003, size=take.shape)
    pinned = np.zeros(x.shape[:3], bool)
    hand = [J["l_wrist"], *sk.LEFT_HAND_ROWS]
    pinned[:, :, hand] = True
    out = rigid_bones(torch.from_numpy(x), torch.from_numpy(pinned)).numpy()
    np.testing.assert_array_equal(out[0][:, hand], x[0][:, hand])
    upper = np.linalg.norm(out[0, :, J["l_elbow"]] - out[0, :, J["l_shoulder"]], axis=-1)
    fore = np.linalg.norm(out[0, :, J["l_wrist"]] - out[0, :, J["l_elbow"]], axis=-1)
    assert upper.std() < 1e-9 and fore.std() < 1e-9  # both arm bones rigid, the wrist where the guide put it
    # The elbow bends toward M's elbow: on M's side of the shoulder-wrist line.
    s, w, e = out[0, :, J["l_shoulder"]], out[0, :, J["l_wrist"]], x[0, :, J["l_elbow"]]
    u = _unit(w - s)
    off_out = out[0, :, J["l_elbow"]] - s - ((out[0, :, J["l_elbow"]] - s) * u).sum(-1, keepdims=True) * u
    off_m = e - s - ((e - s) * u).sum(-1, keepdims=True) * u
    assert ((off_out * off_m).sum(-1) > 0).all()


def test_planted_feet_stand_still_in_the_pelvis_frame(take):
    rng = np.random.default_rng(2)
    x = take + rng.normal(scale=0.003, size=take.shape)
    assert body.foot_speed(torch.from_numpy(x), fps=30)["mean"] > 50
    out = fit_skeleton(torch.from_numpy(x), "planted")
    speed = body.foot_speed_per_frame(out, 30)
    assert speed.max().item() < 1e-6
    # Thighs and shins too (the knee by IK); a standing leg whose planted ankle lies a hair beyond its
    # reach straightens, and its shin then differs by micrometres.
    assert body.bone_length_std(out).max().item() < 0.05
    assert fit_skeleton(torch.from_numpy(x), "raw") is not None
    torch.testing.assert_close(fit_skeleton(torch.from_numpy(x), "raw"), torch.from_numpy(x))
    with pytest.raises(ValueError, match="skeleton must be one of"):
        fit_skeleton(torch.from_numpy(x), "stiff")
