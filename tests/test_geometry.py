"""Rigid transforms against independent references (4×4 homogeneous matrices, analytic values)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from violin_lightning import geometry as g
from violin_lightning import skeleton as sk
from violin_lightning.data.rest_pose import rest_pose_arrays


def random_rotations(rng: np.random.Generator, *shape: int) -> np.ndarray:
    """Uniform-ish random rotations ``[*shape, 3, 3]`` (QR of Gaussians, det fixed to +1)."""
    A = rng.normal(size=(*shape, 3, 3))
    Q, Rr = np.linalg.qr(A)
    Q = Q * np.sign(np.diagonal(Rr, axis1=-2, axis2=-1))[..., None, :]
    Q[np.linalg.det(Q) < 0, :, 0] *= -1
    return Q


def random_poses(rng: np.random.Generator, *shape: int, scale: float = 2.0) -> np.ndarray:
    return g.make_pose(random_rotations(rng, *shape), rng.normal(scale=scale, size=(*shape, 3)))


def homogeneous(pose: np.ndarray) -> np.ndarray:
    """The 4×4 matrix ``[[R, t], [0, 1]]`` of a pose ``[..., 4, 3]``, built entry by entry."""
    H = np.zeros((*pose.shape[:-2], 4, 4))
    H[..., :3, :3] = pose[..., :3, :]
    H[..., :3, 3] = pose[..., 3, :]
    H[..., 3, 3] = 1.0
    return H


def from_homogeneous(H: np.ndarray) -> np.ndarray:
    return g.make_pose(H[..., :3, :3], H[..., :3, 3])


def test_random_rotations_are_rotations():
    R = random_rotations(np.random.default_rng(0), 100)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_points_round_trip_batched():
    rng = np.random.default_rng(1)
    pose = random_poses(rng, 3, 7)  # [B, F, 4, 3]
    x = rng.normal(size=(3, 7, 11, 3))
    local = g.points_to_local(x, pose)
    np.testing.assert_allclose(g.points_to_world(local, pose), x, atol=1e-6, rtol=0)
    # Against the homogeneous reference: x̃ = H⁻¹ [x; 1].
    Hinv = np.linalg.inv(homogeneous(pose))
    xh = np.concatenate([x, np.ones((*x.shape[:-1], 1))], -1)
    ref = np.einsum("bfij,bfnj->bfni", Hinv, xh)[..., :3]
    np.testing.assert_allclose(local, ref, atol=1e-9)
    # Distances are preserved by a rigid transform.
    np.testing.assert_allclose(
        np.linalg.norm(local[..., 0, :] - local[..., 1, :], axis=-1),
        np.linalg.norm(x[..., 0, :] - x[..., 1, :], axis=-1),
    )


def test_pose_round_trip_and_homogeneous_reference():
    rng = np.random.default_rng(2)
    ref = random_poses(rng, 5, 6)
    pose = random_poses(rng, 5, 6)
    local = g.pose_to_local(pose, ref)
    np.testing.assert_allclose(g.pose_to_world(local, ref), pose, atol=1e-6, rtol=0)
    H_ref, H = homogeneous(ref), homogeneous(pose)
    np.testing.assert_allclose(local, from_homogeneous(np.linalg.inv(H_ref) @ H), atol=1e-9)
    np.testing.assert_allclose(
        g.pose_to_world(local, ref), from_homogeneous(H_ref @ homogeneous(local)), atol=1e-9
    )
    np.testing.assert_allclose(g.invert_pose(pose), from_homogeneous(np.linalg.inv(H)), atol=1e-9)
    # The rotation rows compose as rotations: R_refᵀ R is orthonormal (the point transform is not applied).
    R = local[..., :3, :]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)


def test_pose_local_moves_points_consistently():
    """A point fixed on the bow maps to the same place via bow-in-violin and via the world."""
    rng = np.random.default_rng(3)
    violin, bow = random_poses(rng, 20), random_poses(rng, 20)
    p_bow = rng.normal(size=(20, 4, 3))
    via_world = g.points_to_local(g.points_to_world(p_bow, bow), violin)
    via_local = g.points_to_world(p_bow, g.pose_to_local(bow, violin))
    np.testing.assert_allclose(via_local, via_world, atol=1e-9)


def test_model_tensor_round_trip():
    rng = np.random.default_rng(4)
    F = 9
    joints = rng.normal(size=(F, sk.J, 3))
    violin, bow = random_poses(rng, F), random_poses(rng, F)
    x = g.to_model_tensor(joints, bow, violin)
    assert x.shape == (F, sk.N_ROWS, 3)
    j2, b2 = g.from_model_tensor(x, violin)
    np.testing.assert_allclose(j2, joints, atol=1e-6, rtol=0)
    np.testing.assert_allclose(b2, bow, atol=1e-6, rtol=0)
    # In the violin frame the violin is the identity.
    np.testing.assert_allclose(g.pose_to_local(violin, violin), g.identity_pose(F), atol=1e-9)


# --- Kabsch -----------------------------------------------------------------------------------

#: Five violin markers (violin frame, m): scroll, tail button, upper bout G side, lower bout E side,
#: bridge G end.
VIOLIN_TEMPLATE = np.array(
    [
        [0.40, 0.0, -0.02],
        [-0.165, 0.0, -0.05],
        [0.12, 0.08, -0.033],
        [-0.10, -0.10, -0.033],
        [0.0, 0.02, -0.004],
    ]
)
#: Four bow markers (bow frame, m): frog, tip, one on the stick, one on a 3 cm outrigger at the frog.
BOW_TEMPLATE = np.array([[0.0, 0.0, 0.03], [0.65, 0.0, 0.012], [0.30, 0.0, 0.015], [-0.02, 0.03, 0.02]])


@pytest.mark.parametrize("template", [VIOLIN_TEMPLATE, BOW_TEMPLATE], ids=["violin5", "bow4"])
def test_kabsch_exact_and_noisy(template):
    rng = np.random.default_rng(5)
    n = 4000
    pose = random_poses(rng, n, scale=1.0)
    clean = g.points_to_world(np.broadcast_to(template, (n, *template.shape)), pose)
    fit, rms = g.kabsch(clean, template)
    np.testing.assert_allclose(fit, pose, atol=1e-9)
    np.testing.assert_allclose(rms, 0.0, atol=1e-9)

    sigma = 0.5e-3  # 0.5 mm per coordinate
    noisy = clean + rng.normal(scale=sigma, size=clean.shape)
    fit, rms = g.kabsch(noisy, template)
    assert (np.linalg.det(fit[..., :3, :]) > 0).all()
    # Residual: sum of squares ~ sigma² χ²(3M - 6), so E[rms²] = sigma² (3M - 6) / M.
    M = len(template)
    expected = sigma**2 * (3 * M - 6) / M
    assert abs(np.mean(rms**2) / expected - 1.0) < 0.05
    # The fitted pose is close to the true one: marker error about sigma, far below the template size.
    err = np.linalg.norm(g.points_to_world(np.broadcast_to(template, clean.shape), fit) - clean, axis=-1)
    assert np.median(err) < 2 * sigma
    ang = np.arccos(
        np.clip(
            (np.trace(np.swapaxes(fit[..., :3, :], -1, -2) @ pose[..., :3, :], axis1=-2, axis2=-1) - 1) / 2,
            -1,
            1,
        )
    )
    # Rotation precision about an axis is about sigma / sqrt(moment of the markers about it); the
    # weakest axis has the smallest eigenvalue of the inertia tensor.
    c = template - template.mean(0)
    inertia = (c**2).sum() * np.eye(3) - c.T @ c
    bound = sigma / np.sqrt(np.linalg.eigvalsh(inertia)[0])
    assert np.median(ang) < 2.0 * bound
    assert np.median(ang) > 0.2 * bound  # the noise is really there


# --- orthonormalize -------------------------------------------------------------------------------


def _perturbed(dev: float, seed: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """``(R, Q)``: a rotation Q stretched along its first axis so that max |R − polar(R)| = dev exactly.
    R = Q diag(1 + e, 1, 1) has polar factor Q and R − Q = e Q[:, 0] e₀ᵀ."""
    Q = random_rotations(np.random.default_rng(seed), 8)
    e = dev / np.abs(Q[:, :, 0]).max(axis=-1)
    R = Q.copy()
    R[:, :, 0] *= (1 + e)[:, None]
    return R, Q


def test_rotation_deviation_is_the_constructed_value():
    R, _ = _perturbed(0.02)
    np.testing.assert_allclose(g.rotation_deviation(R), 0.02, rtol=1e-9)


def test_orthonormalize_thresholds():
    R, Q = _perturbed(5e-4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = g.orthonormalize(R)  # silent below 1e-3
    np.testing.assert_allclose(out, Q, atol=1e-12)

    R, Q = _perturbed(0.01)
    with pytest.warns(UserWarning, match="re-orthonormalised"):
        out = g.orthonormalize(R, what="violin rotation")
    np.testing.assert_allclose(out, Q, atol=1e-12)

    R, _ = _perturbed(0.08)
    with pytest.raises(g.RotationError, match="deviates"):
        g.orthonormalize(R)
    # Just either side of the limit.
    with pytest.warns(UserWarning):
        g.orthonormalize(_perturbed(0.049)[0])
    with pytest.raises(g.RotationError):
        g.orthonormalize(_perturbed(0.051)[0])


def test_orthonormalize_refuses_reflections_and_inf_passes_nan():
    Q = random_rotations(np.random.default_rng(7), 4)
    refl = Q @ np.diag([1.0, 1.0, -1.0])
    with pytest.raises(g.RotationError, match="reflection"):
        g.orthonormalize(refl)
    bad = Q.copy()
    bad[1, 0, 0] = np.inf
    with pytest.raises(g.RotationError, match="inf"):
        g.orthonormalize(bad)
    gap = Q.copy()
    gap[2] = np.nan
    out = g.orthonormalize(gap)
    assert np.isnan(out[2]).all()
    np.testing.assert_allclose(out[[0, 1, 3]], Q[[0, 1, 3]], atol=1e-12)


# --- anchoring ----------------------------------------------------------------------------------


def test_pelvis_frame_faces_forward():
    """Rest pose: the performer faces +y, right is +x, so the pelvis frame is about the identity."""
    joints, _, _ = rest_pose_arrays(3)
    P = g.pelvis_frame(joints)
    R = P[:, :3, :]
    np.testing.assert_allclose(P[:, 3], joints[:, sk.JOINT_INDEX["pelvis"]], atol=1e-12)
    assert (R[:, 0, 0] > 0.99).all()  # x toward the right hip
    assert (R[:, 1, 1] > 0.99).all()  # y forward: where the toes point
    assert (R[:, 2, 2] > 0.99).all()
    toe_fwd = joints[:, sk.JOINT_INDEX["l_toe"]] - joints[:, sk.JOINT_INDEX["l_heel"]]
    assert ((toe_fwd * R[:, :, 1]).sum(-1) > 0.1).all()


def test_anchor_to_world_pelvis_at_origin_and_exact_inverse():
    joints, bow, violin = rest_pose_arrays(40)
    rng = np.random.default_rng(8)
    # Put the take somewhere else in the world, turned: the anchored result must not depend on that.
    M = random_poses(rng)
    joints_w, bow_w, violin_w = (
        g.points_to_world(joints, M),
        g.pose_to_world(bow, M),
        g.pose_to_world(violin, M),
    )
    x = g.to_model_tensor(joints_w, bow_w, violin_w)
    ja, ba, va = g.anchor_to_world(x)
    np.testing.assert_allclose(ja[:, sk.JOINT_INDEX["pelvis"]], 0.0, atol=1e-9)
    np.testing.assert_allclose(g.pelvis_frame(ja), g.identity_pose(40), atol=1e-9)
    # Exact inverse of from_model_tensor: the anchored world gives back the model tensor.
    np.testing.assert_allclose(g.to_model_tensor(ja, ba, va), x, atol=1e-9)
    jb, bb = g.from_model_tensor(x, va)
    np.testing.assert_allclose(jb, ja, atol=1e-12)
    np.testing.assert_allclose(bb, ba, atol=1e-12)
    # Independent reference: the world expressed in each frame's pelvis frame.
    pel = g.pelvis_frame(joints_w)
    np.testing.assert_allclose(ja, g.points_to_local(joints_w, pel), atol=1e-9)
    np.testing.assert_allclose(va, g.pose_to_local(violin_w, pel), atol=1e-9)
