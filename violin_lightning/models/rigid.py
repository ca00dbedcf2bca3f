"""Rigid bones for generated motion: each bone keeps one length, the joints keep M's directions.

M predicts joint positions, so its bones stretch from frame to frame (an animator's BVH shows rubber
arms). :func:`rigid_bones` rebuilds the skeleton by forward kinematics from the pelvis: each joint
lies at its bone's fixed length from its (already rebuilt) parent, in the direction M predicted.
Joints that a guide imposes (the hands and the bow of a guided sample) stay where the guide put them;
an elbow whose wrist is imposed is placed by two-bone inverse kinematics between the rebuilt
shoulder and the imposed wrist, bending toward M's elbow, so that the arm keeps its lengths and the
hand its place. The bow rows are not joints and are left as they are. The children of a joint with
several (the pelvis's hips and spine, the chest's neck and collarbones, the wrist's hand) are one rigid
cluster: their directions are the cluster's mean shape (Procrustes over the sequence) turned by the
rotation that best fits M's directions in each frame, so that every joint has one rotation, as in a
BVH skeleton, and the export reproduces it.

With ``plant_feet`` the feet stand still in the performer's pelvis frame (the frame in which exported
motion stands, :func:`~violin_lightning.geometry.anchor_to_world`): each ankle at its median place there,
the heel and the toe at their bones' lengths in their median directions, and each knee by two-bone
inverse kinematics between the rebuilt hip and the planted ankle, bending toward M's knee.

The lengths default to each sequence's median (a window's in evaluation, the whole piece's in
long-form generation); a rigid skeleton's lengths are returned unchanged.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from violin_lightning import skeleton as sk

__all__ = ["SKELETONS", "fit_skeleton", "rigid_bones"]

#: What becomes of M's joints (``skeleton=``): ``raw`` as M predicts them, ``rigid`` (:func:`rigid_bones`),
#: ``planted`` (rigid, and the feet planted).
SKELETONS = ("raw", "rigid", "planted")

_J = sk.JOINT_INDEX
_ELBOWS = {_J[f"{s}_elbow"]: (_J[f"{s}_shoulder"], _J[f"{s}_wrist"]) for s in "lr"}
_KNEES = {_J[f"{s}_knee"]: (_J[f"{s}_hip"], _J[f"{s}_ankle"]) for s in "lr"}
_FEET = {_J[f"{s}_{part}"] for s in "lr" for part in ("ankle", "heel", "toe")}
#: Joints in rebuilding order: parents before children, and the joints of the pelvis frame (spine1 and
#: the hips) before everything else, so that planted feet are placed in the rebuilt pelvis frame.
_CHILDREN = {i: [c for c in range(sk.J) if sk.PARENT_INDEX[c] == i] for i in range(sk.J)}
_ORDER = [_J["spine1"], _J["l_hip"],
          _J["r_hip"]] + [j for j in range(1, sk.J) if j not in (_J["spine1"], _J["l_hip"], _J["r_hip"])]


def fit_skeleton(x: Tensor, skeleton: str = "raw", pinned: Tensor | None = None) -> Tensor:
    """``x [B, F, 77, 3]`` as ``skeleton`` (:data:`SKELETONS`) asks; ``pinned``: the rows a guide imposes."""
    if skeleton not in SKELETONS:
        raise ValueError(f"skeleton must be one of {SKELETONS}, got {skeleton!r}")
    if skeleton == "raw":
        return x
    return rigid_bones(x, pinned, plant_feet=skeleton == "planted")


def rigid_bones(x: Tensor, pinned: Tensor | None = None, lengths: Tensor | None = None,
                plant_feet: bool = False) -> Tensor:
    """``x [B, F, 77, 3]`` (metres) with every bone at one length per sequence (see the module docstring).

    ``pinned [B, F, 77]`` (or ``[B, F, 77, 1]``) bool: rows imposed by a guide, kept where they are;
    ``lengths [B, n_bones]`` (metres, in the order of :data:`~violin_lightning.skeleton.BONES`; default:
    each sequence's median); ``plant_feet``: the feet stand still in the pelvis frame. Returns a new
    tensor; rows the guide imposes and the bow rows are unchanged."""
    from violin_lightning.data.synthetic import two_link_elbow
    from violin_lightning.metrics.body import bone_lengths

    if x.ndim != 4 or x.shape[2] != sk.N_ROWS or x.shape[3] != 3:
        raise ValueError(f"rigid_bones: x must be [B, F, {sk.N_ROWS}, 3], got {list(x.shape)}")
    B, F = x.shape[:2]
    src = x.detach().cpu().double().numpy()
    pin = np.zeros((B, F, sk.N_ROWS), bool) if pinned is None else pinned.detach().cpu().numpy().reshape(B, F,
            -1).astype(bool)
    L = (bone_lengths(x.double()).median(dim=1).values if lengths is None else lengths).detach().cpu().double().numpy()
    out = src.copy()
    bone_of = {c: k for k, (_, c) in enumerate(sk.BONES)}
    planted: np.ndarray | None = None
    clusters: dict[int, np.ndarray] = {}
    for c in _ORDER:
        p = sk.PARENT_INDEX[c]
        k = bone_of[c]
        if plant_feet and (c in _KNEES or c in _FEET):
            if planted is None:  # spine1 and the hips are rebuilt by now (_ORDER)
                planted = _planted_feet(src, out, L, bone_of)
            if c in _KNEES:
                hip, ankle = _KNEES[c]
                new = np.stack([two_link_elbow(out[b, :, hip], planted[b, :, ankle], src[b, :, c] - out[b, :, hip],
                                               L[b, k], L[b, bone_of[ankle]]) for b in range(B)])  # fmt: skip
            else:
                new = planted[:, :, c]
        elif c in _ELBOWS and pin[:, :, _ELBOWS[c][1]].any():
            shoulder, wrist = _ELBOWS[c]
            ik = np.stack([two_link_elbow(out[b, :, shoulder], src[b, :, wrist], src[b, :, c] - out[b, :, shoulder],
                                          L[b, k], L[b, bone_of[wrist]]) for b in range(B)])  # fmt: skip
            fk = _along(out[:, :, p], src[:, :, c] - src[:, :, p], L[:, k])
            new = np.where(pin[:, :, wrist, None], ik, fk)
        elif len(_CHILDREN[p]) > 1:
            if p not in clusters:
                clusters[p] = _cluster_directions(src, p)
            new = _along(out[:, :, p], clusters[p][:, :, _CHILDREN[p].index(c)], L[:, k])
        else:
            new = _along(out[:, :, p], src[:, :, c] - src[:, :, p], L[:, k])
        out[:, :, c] = np.where(pin[:, :, c, None], src[:, :, c], new)
    return torch.from_numpy(out).to(x)


def _along(parent: np.ndarray, direction: np.ndarray, length: np.ndarray) -> np.ndarray:
    """``parent + length · direction / |direction|`` (``[B, F, 3]``; ``length [B]``)."""
    n = np.linalg.norm(direction, axis=-1, keepdims=True)
    return parent + length[:, None, None] * direction / np.maximum(n, 1e-12)


def _pelvis_axes(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R [..., 3, 3] with the pelvis frame's axes as columns, origin [..., 3])`` of ``joints [..., 73, 3]``."""
    from violin_lightning import geometry

    pose = geometry.pelvis_frame(joints)
    return pose[..., :3, :], pose[..., 3, :]


def _planted_feet(src: np.ndarray, out: np.ndarray, L: np.ndarray, bone_of: dict) -> np.ndarray:
    """``[B, F, 73, 3]`` holding the planted ankles, heels and toes (other joints unset): their median
    places in M's pelvis frame, put back into the rebuilt pelvis frame of each frame."""
    R_src, o_src = _pelvis_axes(src[:, :, : sk.J])
    R_out, o_out = _pelvis_axes(out[:, :, : sk.J])
    local = np.einsum("bfij,bfki->bfkj", R_src, src[:, :, : sk.J] - o_src[:, :, None])  # R^T (x - o)
    fixed = np.zeros((src.shape[0], sk.J, 3))
    for s in "lr":
        ankle = _J[f"{s}_ankle"]
        fixed[:, ankle] = np.median(local[:, :, ankle], axis=1)
        for part in ("heel", "toe"):
            j = _J[f"{s}_{part}"]
            d = np.median(local[:, :, j] - local[:, :, ankle], axis=1)
            fixed[:, j] = fixed[:, ankle] + L[:, bone_of[j], None] * d / np.maximum(np.linalg.norm(d, axis=-1,
                    keepdims=True), 1e-12)
    world = np.zeros_like(src[:, :, : sk.J])
    world[:] = np.einsum("bfij,bkj->bfki", R_out, fixed) + o_out[:, :, None]
    return world


def _cluster_directions(src: np.ndarray, joint: int) -> np.ndarray:
    """``[B, F, k, 3]`` unit directions from ``joint`` to its ``k`` children as one rigid cluster: the
    sequence's mean shape (:func:`~violin_lightning.export.mean_cluster_shape`) turned by the rotation
    that best fits each frame's directions (Kabsch)."""
    from violin_lightning.export import kabsch_rotation, mean_cluster_shape

    D = src[:, :, _CHILDREN[joint]] - src[:, :, joint, None]
    out = np.empty_like(D)
    for b in range(len(D)):
        mean = mean_cluster_shape(D[b])
        out[b] = np.einsum("fij,kj->fki", kabsch_rotation(mean, D[b]), mean)
    return out
