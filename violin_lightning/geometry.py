"""Rigid transforms: the pose convention, violin-local coordinates and back, Kabsch fits.

Pose convention (one for every object, see ``docs/design.md``): a pose ``P`` of shape ``[..., 4, 3]``
stores a rotation ``R = P[..., :3, :]`` and a translation ``t = P[..., 3, :]``. A point maps to the
world by ``x_world = R @ x_object + t``, so the *columns* of ``R`` are the object's axes in world
coordinates.

All functions take NumPy arrays with arbitrary leading (batch/frame) dimensions and work in
float64 internally where precision matters.
"""

from __future__ import annotations

import warnings

import numpy as np

from violin_lightning import skeleton as sk
from violin_lightning.errors import RotationError

#: Rotations closer than this (max |R - polar(R)|) to orthonormal are accepted silently.
ROT_TOL_SILENT = 1e-3
#: Rotations up to this deviation are re-orthonormalised with a warning; beyond it they are refused.
ROT_TOL_MAX = 0.05


def split_pose(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R [...,3,3], t [...,3])`` of a pose ``[..., 4, 3]``."""
    pose = np.asarray(pose)
    if pose.shape[-2:] != (4, 3):
        raise ValueError(f"a pose has shape [..., 4, 3], got {pose.shape}")
    return pose[..., :3, :], pose[..., 3, :]


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Stack ``R [...,3,3]`` and ``t [...,3]`` into a pose ``[..., 4, 3]``."""
    R = np.asarray(R)
    t = np.asarray(t)
    return np.concatenate([R, t[..., None, :]], axis=-2)


def identity_pose(*lead: int, dtype=np.float64) -> np.ndarray:
    p = np.zeros((*lead, 4, 3), dtype=dtype)
    p[..., :3, :] = np.eye(3, dtype=dtype)
    return p


def points_to_local(x: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Paper eq. 8: ``x̃ = Rᵀ (x − t)`` for points ``x [..., N, 3]`` and a pose ``[..., 4, 3]``."""
    R, t = split_pose(pose)
    # Row-vector form: (Rᵀ v)ᵀ = vᵀ R.
    return np.einsum("...nj,...jk->...nk", x - t[..., None, :], R)


def points_to_world(x_local: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Inverse of :func:`points_to_local`: ``x = R x̃ + t``."""
    R, t = split_pose(pose)
    return np.einsum("...nk,...jk->...nj", x_local, R) + t[..., None, :]


def pose_to_local(pose: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """A pose expressed in the frame of ``ref``: ``R = R_refᵀ R``, ``t = R_refᵀ (t − t_ref)``.

    Poses compose; the point transform is *not* applied to the rotation rows.
    """
    R, t = split_pose(pose)
    Rr, tr = split_pose(ref)
    R_loc = np.einsum("...ji,...jk->...ik", Rr, R)
    t_loc = np.einsum("...ji,...j->...i", Rr, t - tr)
    return make_pose(R_loc, t_loc)


def pose_to_world(pose_local: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pose_to_local`: ``R = R_ref R̃``, ``t = R_ref t̃ + t_ref``."""
    R, t = split_pose(pose_local)
    Rr, tr = split_pose(ref)
    return make_pose(np.einsum("...ij,...jk->...ik", Rr, R), np.einsum("...ij,...j->...i", Rr, t) + tr)


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """The pose of the world in the object's frame."""
    R, t = split_pose(pose)
    Rt = np.swapaxes(R, -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, t))


# --- the model tensor ----------------------------------------------------------------------


def to_model_tensor(joints: np.ndarray, bow: np.ndarray, violin: np.ndarray) -> np.ndarray:
    """World joints ``[F,73,3]`` and bow/violin poses ``[F,4,3]`` -> ``x0 [F,77,3]`` (violin frame)."""
    joints_local = points_to_local(joints, violin)
    bow_local = pose_to_local(bow, violin)
    return np.concatenate([joints_local, bow_local], axis=-2)


def from_model_tensor(x: np.ndarray, violin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`to_model_tensor`: ``(joints [F,73,3], bow [F,4,3])`` in the world."""
    joints = points_to_world(x[..., : sk.J, :], violin)
    bow = pose_to_world(x[..., sk.J :, :], violin)
    return joints, bow


# --- rotations -----------------------------------------------------------------------------


def rotation_deviation(R: np.ndarray) -> np.ndarray:
    """Max absolute entry of ``R − polar(R)`` per matrix (``[...]``)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    return np.abs(R - U @ Vt).max(axis=(-1, -2))


def orthonormalize(
    R: np.ndarray, *, silent_tol: float = ROT_TOL_SILENT, max_tol: float = ROT_TOL_MAX, what: str = "rotation"
) -> np.ndarray:
    """Project noisy rotations ``[..., 3, 3]`` onto SO(3) by SVD (the polar factor).

    Deviations (max |R − polar(R)|) up to ``silent_tol`` are accepted silently, up to ``max_tol``
    with a warning. Larger deviations, reflections (det < 0) and non-finite matrices raise
    :class:`RotationError`. NaN matrices (gaps) pass through unchanged.
    """
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    out = flat.copy()
    finite = np.isfinite(flat).all(axis=(1, 2))
    nan = np.isnan(flat).any(axis=(1, 2))
    if (~finite & ~nan).any():
        raise RotationError(f"{what}: non-finite (inf) rotation entries")
    if finite.any():
        f = flat[finite]
        det = np.linalg.det(f)
        if (det <= 0).any():
            i = int(np.flatnonzero(finite)[np.argmax(det <= 0)])
            raise RotationError(f"{what}: rotation {i} has det {np.linalg.det(flat[i]):.3f} <= 0 (a reflection)")
        U, _, Vt = np.linalg.svd(f)
        polar = U @ Vt
        dev = np.abs(f - polar).max(axis=(1, 2))
        worst = float(dev.max())
        if worst > max_tol:
            i = int(np.flatnonzero(finite)[np.argmax(dev)])
            raise RotationError(
                f"{what}: rotation {i} deviates from orthonormal by {worst:.3g} (> {max_tol}); refused"
            )
        if worst > silent_tol:
            warnings.warn(
                f"{what}: rotations deviate from orthonormal by up to {worst:.3g}; re-orthonormalised",
                stacklevel=2,
            )
        out[finite] = polar
    return out.reshape(R.shape)


def rotation_x(angle: np.ndarray | float) -> np.ndarray:
    """Rotation matrices about the x axis, ``[..., 3, 3]``."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rotation_y(angle: np.ndarray | float) -> np.ndarray:
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rotation_z(angle: np.ndarray | float) -> np.ndarray:
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def frame_from_axes(x_axis: np.ndarray, up_hint: np.ndarray) -> np.ndarray:
    """A right-handed rotation whose first column is ``x_axis`` and whose z column is the part of
    ``up_hint`` orthogonal to it (Gram-Schmidt). Shapes ``[..., 3]`` -> ``[..., 3, 3]``."""
    x = x_axis / np.linalg.norm(x_axis, axis=-1, keepdims=True)
    z = up_hint - (up_hint * x).sum(-1, keepdims=True) * x
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


# --- Kabsch --------------------------------------------------------------------------------


def kabsch(
    markers: np.ndarray,
    template: np.ndarray,
    weights: np.ndarray | None = None,
    min_markers: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Fit the rigid pose that maps a marker ``template [M,3]`` (object frame) onto observed
    ``markers [..., M, 3]`` (world): ``markers ≈ R @ template + t``.

    Returns ``(pose [..., 4, 3], rms_residual [...])`` with the residual in the markers' unit.

    **Missing markers.** A marker that is NaN in a frame (any coordinate) is left out of that frame's
    fit, as is one whose ``weights [..., M]`` entry is 0 (weights, when given, weigh each marker's
    squared residual; they must be >= 0). The residual is then the RMS over the markers used. A frame
    with fewer than ``min_markers`` usable markers (default 3, the fewest that fix a rotation) gets a
    NaN pose and a NaN residual. With no NaN and no weights this is the plain Kabsch fit.
    """
    X = np.asarray(markers, dtype=np.float64)
    T = np.asarray(template, dtype=np.float64)
    missing = np.isnan(X).any(axis=-1)
    if weights is None and not missing.any():
        return _kabsch_complete(X, T)
    w = np.ones(X.shape[:-1]) if weights is None else np.broadcast_to(np.asarray(weights, np.float64), X.shape[:-1])
    if (w < 0).any():
        raise ValueError("kabsch: weights must be >= 0")
    w = np.where(missing, 0.0, w)
    n_used = (w > 0).sum(axis=-1)
    ok = n_used >= max(int(min_markers), 1)
    Xz = np.where(missing[..., None], 0.0, X)
    wsum = np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)  # [..., 1]
    cx = np.einsum("...m,...mi->...i", w, Xz) / wsum  # [..., 3]
    ct = np.einsum("...m,mi->...i", w, T) / wsum
    Tc = T - ct[..., None, :]  # [..., M, 3]
    Xc = Xz - cx[..., None, :]
    H = np.einsum("...m,...mi,...mj->...ij", w, Tc, Xc)
    R = _rotation_from_cross_covariance(H)
    t = cx - np.einsum("...ij,...j->...i", R, ct)
    fit = np.einsum("...ij,mj->...mi", R, T) + t[..., None, :]
    sq = np.where(w > 0, ((fit - Xz) ** 2).sum(-1), 0.0)
    rms = np.sqrt((w * sq).sum(-1) / wsum[..., 0])
    pose = make_pose(R, t)
    pose = np.where(ok[..., None, None], pose, np.nan)
    rms = np.where(ok, rms, np.nan)
    return pose, rms


def _rotation_from_cross_covariance(H: np.ndarray) -> np.ndarray:
    """The rotation ``R`` (det +1) maximising ``trace(R H)`` for ``H = Σ template·markerᵀ``."""
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1
    D[..., 1, 1] = 1
    D[..., 2, 2] = d
    return np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)


def _kabsch_complete(X: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`kabsch` with every marker present and equal weights."""
    cx = X.mean(axis=-2, keepdims=True)
    ct = T.mean(axis=-2, keepdims=True)
    H = np.einsum("mi,...mj->...ij", T - ct, X - cx)  # template^T markers
    R = _rotation_from_cross_covariance(H)
    t = cx[..., 0, :] - np.einsum("...ij,j->...i", R, ct[0])
    fit = np.einsum("...ij,mj->...mi", R, T) + t[..., None, :]
    rms = np.sqrt(((fit - X) ** 2).sum(-1).mean(-1))
    return make_pose(R, t), rms


# --- anchoring generated motion -------------------------------------------------------------


def pelvis_frame(joints: np.ndarray) -> np.ndarray:
    """The performer's pelvis frame ``[..., 4, 3]`` from joints ``[..., 73, 3]``.

    Origin at the pelvis joint; x from the left hip to the right hip (the performer's right); z
    toward ``spine1`` (orthogonalised against x), so z is "up the spine"; y = z × x points forward
    (the direction the performer faces).
    """
    pel = joints[..., sk.JOINT_INDEX["pelvis"], :]
    x = joints[..., sk.JOINT_INDEX["r_hip"], :] - joints[..., sk.JOINT_INDEX["l_hip"], :]
    up = joints[..., sk.JOINT_INDEX["spine1"], :] - pel
    return make_pose(frame_from_axes(x, up), pel)


def anchor_violin_pose(x_local: np.ndarray) -> np.ndarray:
    """The violin's world pose for generated motion ``x [F, 77, 3]`` (violin-local), which has no
    recorded violin pose: the performer's pelvis frame is placed at the world origin in every
    frame (x to the performer's right, y forward, z up the spine), so the violin moves as the
    performer holds it. Use with :func:`from_model_tensor`."""
    pel_local = pelvis_frame(np.asarray(x_local, dtype=np.float64)[..., : sk.J, :])
    # world = pelvis^{-1} ∘ violin-local  =>  violin pose in world = inverse of pelvis-in-violin.
    return invert_pose(pel_local)


def anchor_to_world(x_local: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(joints [F,73,3], bow [F,4,3], violin [F,4,3])`` in the world for generated motion."""
    violin = anchor_violin_pose(x_local)
    joints, bow = from_model_tensor(np.asarray(x_local, dtype=np.float64), violin)
    return joints, bow, violin
