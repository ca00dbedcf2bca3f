"""export: BVH written from joint positions, read back by the independent bvhio; motion.npz."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from violin_lightning import export, geometry
from violin_lightning import skeleton as sk
from violin_lightning.data.rest_pose import rest_pose_arrays

pytest.importorskip("bvhio")

PARENTS = list(sk.PARENT_INDEX)


def _rest_offsets() -> np.ndarray:
    rest = rest_pose_arrays(1)[0][0]
    off = np.zeros((sk.J, 3))
    for c, p in enumerate(PARENTS):
        if p >= 0:
            off[c] = rest[c] - rest[p]
    return off


def _rigid_motion(n: int = 24, seed: int = 0) -> np.ndarray:
    """World joints from forward kinematics of random local rotations: bone lengths are exact."""
    rng = np.random.default_rng(seed)
    ang = np.cumsum(rng.normal(0, 0.15, (n, sk.J, 3)), axis=0)
    local = export.rotation_zxy(ang)
    root = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)
    return export.forward_kinematics(_rest_offsets(), local, root, PARENTS)


def test_euler_zxy_matches_scipy_intrinsic_zxy():
    rng = np.random.default_rng(1)
    ang = rng.uniform(-np.pi, np.pi, (200, 3)) * np.array([1, 0.49, 1])  # x in (-pi/2, pi/2): unique
    R = export.rotation_zxy(ang)
    ref = Rotation.from_euler("ZXY", ang).as_matrix()  # intrinsic Z, then X, then Y = Rz Rx Ry
    np.testing.assert_allclose(R, ref, atol=1e-12)
    np.testing.assert_allclose(export.euler_zxy(R), ang, atol=1e-9)


def test_swing_and_kabsch_rotations():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    R = export.swing_rotation(a, b)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, a / np.linalg.norm(a, axis=1, keepdims=True)),
                               b / np.linalg.norm(b, axis=1, keepdims=True), atol=1e-10)  # fmt: skip
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-10)
    anti = export.swing_rotation(np.array([[0.0, 0, 1]]), np.array([[0.0, 0, -1]]))
    np.testing.assert_allclose(anti[0] @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    src = rng.normal(size=(5, 3))
    Q = Rotation.random(random_state=3).as_matrix()
    np.testing.assert_allclose(export.kabsch_rotation(src, src @ Q.T), Q, atol=1e-10)


def test_bvh_of_exact_skeleton_round_trips_through_bvhio(tmp_path):
    joints = _rigid_motion()
    path = export.write_bvh(tmp_path / "m.bvh", joints, fps=30.0)
    err = export.bvh_roundtrip_error(path, joints)
    assert err["max_mm"] < 0.01, err  # only the printed precision (1 µm, 1e-6 degrees) is lost
    text = path.read_text()
    assert text.count("Xposition") == 1 and "ROOT pelvis" in text  # only the root has positions
    assert len(re.findall(r"CHANNELS 3 Zrotation Xrotation Yrotation", text)) == sk.J - 1
    assert re.search(r"Frames: 24\nFrame Time: 0.03333333", text)


def test_bvh_offsets_are_median_bone_lengths_and_error_is_reported(tmp_path):
    joints = _rigid_motion(30, seed=4)
    rng = np.random.default_rng(5)
    noisy = joints + rng.normal(0, 0.002, joints.shape)  # 2 mm noise: bone lengths vary
    path = export.write_bvh(tmp_path / "n.bvh", noisy, fps=60.0)
    offsets = [np.array(m.split(), float) for m in re.findall(r"OFFSET ([-\d. ]+)\n", path.read_text())]
    # OFFSET lines in depth-first order, End Sites included: pick those of the joints.
    order = export._topological(PARENTS)
    lengths = []
    k = 0
    ch = export._children(PARENTS)
    for i in order:
        lengths.append((i, np.linalg.norm(offsets[k])))
        k += 1 + (0 if ch[i] else 1)  # a leaf's End Site follows it
    for i, L in lengths:
        p = PARENTS[i]
        if p >= 0:
            assert L == pytest.approx(np.median(np.linalg.norm(noisy[:, i] - noisy[:, p], axis=1)), abs=2e-6)
    err = export.bvh_roundtrip_error(path, noisy)
    # The error comes from the bone-length variation and the multi-child fits: a few mm, not zero.
    assert 0.5 < err["mean_mm"] < 8.0, err
    var = export.bone_length_variation(noisy)
    assert var["mean_mm"] > 0.5


def test_write_bvh_rejects_bad_input(tmp_path):
    j = _rigid_motion(4)
    j[2, 5] = np.nan
    with pytest.raises(ValueError, match="finite"):
        export.write_bvh(tmp_path / "x.bvh", j, 30.0)
    with pytest.raises(ValueError, match="fps"):
        export.write_bvh(tmp_path / "x.bvh", _rigid_motion(4), 0.0)


def test_motion_npz_holds_local_and_pelvis_anchored_world(tmp_path):
    joints, bow, violin = rest_pose_arrays(10, fps=30)
    x = geometry.to_model_tensor(joints, bow, violin)
    path = export.write_motion_npz(tmp_path / "motion.npz", x, 30.0, performer=3, sampler="ddim")
    d = np.load(path)
    np.testing.assert_allclose(d["x_local"], x, atol=1e-6)
    assert list(d["joint_names"]) == list(sk.JOINTS) and float(d["fps"]) == 30.0 and int(d["performer"]) == 3
    # The pelvis frame is at the origin in every frame; the violin pose maps local back to world.
    np.testing.assert_allclose(d["joints"][:, sk.JOINT_INDEX["pelvis"]], 0.0, atol=1e-6)
    pel = geometry.pelvis_frame(d["joints"].astype(np.float64))
    np.testing.assert_allclose(pel[:, :3], np.broadcast_to(np.eye(3), (10, 3, 3)), atol=1e-5)
    back = geometry.to_model_tensor(d["joints"], d["bow"], d["violin"])
    np.testing.assert_allclose(back, x, atol=1e-5)
