"""The body measures (:mod:`violin_lightning.metrics.body`) against NumPy references: bone length
std, foot speed in the pelvis frame and its percentile, batch accumulation, and the scorer's Jerk
ratio."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data.rest_pose import rest_pose_arrays
from violin_lightning.metrics import body
from violin_lightning.metrics.scorer import MotionScorer

FPS = 30.0


def _rest_tensor(F: int) -> np.ndarray:
    """The rest pose's first frame, held for ``F`` frames (the rest pose itself sways and breathes)."""
    joints, bow, violin = rest_pose_arrays(1, int(FPS))
    x = geometry.to_model_tensor(joints, bow, violin).astype(np.float64)  # [1, 77, 3]
    return np.repeat(x, F, axis=0)


def _rigid_motion(x: np.ndarray, seed: int) -> np.ndarray:
    """Each frame moved by its own rotation and translation: a rigid skeleton stays rigid."""
    rng = np.random.default_rng(seed)
    out = np.empty_like(x)
    for f in range(len(x)):
        a = rng.normal(size=3) * 0.3
        R = geometry.rotation_z(a[0]) @ geometry.rotation_y(a[1]) @ geometry.rotation_x(a[2])
        out[f] = x[f] @ R.T + rng.normal(size=3) * 0.1
    return out


def test_a_rigid_skeleton_reads_zero_and_a_stretching_bone_its_own_std():
    x = _rigid_motion(_rest_tensor(40), 0)
    assert body.bone_length_std(torch.from_numpy(x)[None]).max() < 1e-6
    # Stretch the right forearm: move the wrist and everything below it along the bone by s(t).
    J = sk.JOINT_INDEX
    elbow, wrist = J["r_elbow"], J["r_wrist"]
    below = [i for i in range(sk.J) if i == wrist or sk.JOINTS[i].startswith("r_") and "hand" not in sk.JOINTS[i]
             and sk.JOINTS[i] not in ("r_hip", "r_knee", "r_ankle", "r_heel", "r_toe", "r_clavicle", "r_shoulder",
                                      "r_elbow")]  # fmt: skip
    s = 0.004 * np.sin(np.linspace(0, 6 * np.pi, 40))
    y = x.copy()
    d = (x[:, wrist] - x[:, elbow]) / np.linalg.norm(x[:, wrist] - x[:, elbow], axis=-1, keepdims=True)
    y[:, below] += (s[:, None] * d)[:, None]
    L = np.linalg.norm(y[:, wrist] - y[:, elbow], axis=-1)
    std = body.bone_length_std(torch.from_numpy(y)[None])
    k = sk.BONES.index((elbow, wrist))
    assert std[k].item() == pytest.approx(1000 * L.std(), rel=1e-9)
    assert std[k].item() > 2.0


def test_foot_speed_is_read_in_the_pelvis_frame():
    x = _rest_tensor(30)
    # The whole body moving rigidly: the feet are still in the pelvis frame.
    still = body.foot_speed(torch.from_numpy(_rigid_motion(x, 1))[None], fps=FPS)
    assert still["mean"].item() < 1e-6 and still["p95"].item() <= body.SPEED_BIN_MM_S
    # The left foot sliding forward at 0.02 m/frame in the pelvis frame: 600 mm/s for its 3 joints.
    pel = geometry.pelvis_frame(x[:, : sk.J])
    forward = pel[:, :3, 1]  # R's columns are the frame's x, y (forward) and z axes
    y = x.copy()
    left = [sk.JOINT_INDEX[f"l_{p}"] for p in ("ankle", "heel", "toe")]
    y[:, left] += (0.02 * np.arange(30)[:, None] * forward)[:, None]
    v = body.foot_speed_per_frame(torch.from_numpy(y)[None], FPS)[0].numpy()
    np.testing.assert_allclose(v[:, :3], 600.0, rtol=1e-9)
    np.testing.assert_allclose(v[:, 3:], 0.0, atol=1e-9)
    r = body.foot_speed(torch.from_numpy(y)[None], fps=FPS)
    assert r["mean"].item() == pytest.approx(300.0, rel=1e-9)
    assert abs(r["p95"].item() - np.percentile(v, 95)) <= body.SPEED_BIN_MM_S


def test_the_metrics_accumulate_over_uneven_batches_as_one_call():
    rng = np.random.default_rng(3)
    base = _rest_tensor(24)
    x = torch.from_numpy(base[None] + rng.normal(scale=0.003, size=(7, *base.shape)))
    mask = torch.ones(7, 24, dtype=torch.bool)
    mask[2, 18:] = False
    mask[5, :23] = False  # one valid frame: counts for no bone std, no speed
    bones, feet = body.BoneLengthStd(), body.FootSpeed(FPS)
    for sl in (slice(0, 3), slice(3, 4), slice(4, 7)):
        bones.update(x[sl], mask[sl])
        feet.update(x[sl], mask[sl])
    torch.testing.assert_close(bones.compute(), body.bone_length_std(x, mask))
    once = body.foot_speed(x, mask, FPS)
    got = feet.compute()
    for k in ("mean", "p95"):
        assert got[k].item() == pytest.approx(once[k].item(), rel=1e-12)
    # The reference: NumPy over the 6 windows that count.
    ref = []
    for b in range(7):
        keep = mask[b].numpy()
        if keep.sum() >= 2:
            xb = x[b].numpy()[keep]
            ref.append([1000 * np.linalg.norm(xb[:, c] - xb[:, p], axis=-1).std() for p, c in sk.BONES])
    np.testing.assert_allclose(bones.compute().numpy(), np.mean(ref, 0), rtol=1e-9)


def test_the_scorer_reports_jerk_as_a_ratio_to_the_ground_truth():
    rng = np.random.default_rng(4)
    base = _rest_tensor(20)
    target = torch.from_numpy(base[None] + rng.normal(scale=0.001, size=(3, *base.shape))).float()
    batch = {"motion": target, "midi": torch.zeros(3, 20, 3, 48), "mask": torch.ones(3, 20, dtype=torch.bool)}
    sc = MotionScorer(FPS, 55, groups=("all", "left_hand"), oracle=False)
    sc.update(target, batch)
    r = sc.compute()
    assert r["jerk_ratio"] == pytest.approx(1.0) and r["jerk_ratio_left_hand"] == pytest.approx(1.0)
    sc.reset()
    sc.update(3.0 * (target - target.mean(1, keepdim=True)) + target.mean(1, keepdim=True), batch)
    r = sc.compute()
    assert r["jerk_ratio"] == pytest.approx(3.0, rel=1e-4)
    assert r["bone_std_mm"] > 0 and r["bone_std_max_mm"] >= r["bone_std_mm"] and r["foot_speed_p95_mm_s"] > 0


def test_the_synthetic_violinists_bones_are_rigid():
    """Every bone of a synthetic take keeps its length within 2 mm (std over the take), the neck to
    the head exactly (the head follows the chinrest at a fixed neck length)."""
    from violin_lightning.data.score.melody import generate_melody
    from violin_lightning.data.synthetic import synthesize_take

    for seed in (0, 3):
        take = synthesize_take(generate_melody(seed, 12.0), seed, seed, fps=30, audio="silent", dtype=np.float64)
        x = geometry.to_model_tensor(take.joints, take.bow, take.violin)
        std = body.bone_length_std(torch.from_numpy(x)[None])
        assert std.max().item() <= 2.0, sk.BONES[int(std.argmax())]
        neck_head = sk.BONES.index((sk.JOINT_INDEX["neck"], sk.JOINT_INDEX["head"]))
        assert std[neck_head].item() < 0.01
        world = np.linalg.norm(take.joints[:, sk.JOINT_INDEX["head"]] - take.joints[:, sk.JOINT_INDEX["neck"]], axis=-1)
        assert 1000 * world.std() < 0.01
