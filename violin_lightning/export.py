"""Writers for generated motion: ``motion.npz`` (arrays) and ``motion.bvh`` (a skeleton for Blender).

**npz** (:func:`write_motion_npz`): the violin-local model tensor ``x_local [F,77,3]`` and the world
placement of :func:`violin_lightning.geometry.anchor_to_world` (the performer's pelvis frame at the
origin in every frame): ``joints [F,73,3]``, ``bow [F,4,3]``, ``violin [F,4,3]`` (poses per the pose
convention), ``fps``, ``joint_names``, ``parents`` and any metadata given. Metres throughout.

**replay** (:func:`write_replay`): notes read back from motion as ``replay.mid`` and a sonified
``replay.wav`` (:func:`replay_audio`, also the sound M's validation logs to TensorBoard).

**BVH** (:func:`write_bvh`): one hierarchy from ``names``/``parents`` (default :mod:`skeleton`).

* Fixed bone offsets: each bone's length is the per-take median of the observed parent-child
  distance; its direction is the bone's direction in a rest pose (default: the first frame of
  :func:`violin_lightning.data.rest_pose.rest_pose_arrays`, which stands in the rest posture of
  :mod:`violin_lightning.data.synthetic.rest`, when the layout is the skeleton's, otherwise the
  first frame of the motion).
* Per-frame rotations (``Zrotation Xrotation Yrotation`` channels, degrees, ``R = Rz·Rx·Ry``) are
  solved top-down so that the children of a joint point along the observed bone directions: a
  joint with one child gets the smallest rotation (swing) that turns the rest direction, as carried
  by its parent, onto the observed one (the twist is inherited from the parent); a joint with
  several children (pelvis, spine3, ankles, wrists) gets the best-fit rotation of its children's
  offsets onto the observed offsets (Kabsch without translation); those offsets have the motion's own
  cluster shape (:func:`mean_cluster_shape`) turned onto the rest pose's, so that a rigid skeleton
  round-trips exactly whatever its proportions. Leaves have zero rotations.
* Only the root has position channels (``Xposition Yposition Zposition`` first).
* Axes: BVH is written Y-up, the usual convention (Blender's importer default: forward -Z, up Y):
  ``(X, Y, Z)_bvh = (x, z, -y)`` of the world here (x right, y forward, z up). Units: metres.

Joint positions reproduced by the file differ from the input because bone lengths are fixed (a
generated motion's bone lengths vary a little from frame to frame) and because a joint with
several children cannot reach all of them exactly; :func:`bvh_roundtrip_error` measures this by
parsing the file back with the independent ``bvhio`` reader.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from violin_lightning import geometry
from violin_lightning import skeleton as sk

#: World (x right, y forward, z up) -> BVH (X, Y up, Z): rows are the BVH axes in world coordinates.
WORLD_TO_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
ROT_CHANNELS = "Zrotation Xrotation Yrotation"
POS_CHANNELS = "Xposition Yposition Zposition"


# --- npz ------------------------------------------------------------------------------------------


def write_motion_npz(path: os.PathLike | str, x_local: np.ndarray, fps: float, **meta) -> Path:
    """Write ``motion.npz``: ``x_local [F,77,3]`` float32 (violin-local, metres) and the pelvis-anchored
    world ``joints [F,73,3]``, ``bow [F,4,3]``, ``violin [F,4,3]`` (float32), ``fps``, ``joint_names``,
    ``parents`` and ``meta`` (scalars or arrays; strings stored as 0-d unicode arrays). Returns the path."""
    x = np.asarray(x_local, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (sk.N_ROWS, 3):
        raise ValueError(f"x_local must be [F, {sk.N_ROWS}, 3], got {x.shape}")
    joints, bow, violin = geometry.anchor_to_world(x)
    arrays = {
        "x_local": x.astype(np.float32),
        "joints": joints.astype(np.float32),
        "bow": bow.astype(np.float32),
        "violin": violin.astype(np.float32),
        "fps": np.float64(fps),
        "joint_names": np.array(sk.JOINTS),
        "parents": np.array(sk.PARENT_INDEX, dtype=np.int64),
    }
    for k, v in meta.items():
        if k in arrays:
            raise ValueError(f"metadata key {k!r} clashes with an array of motion.npz")
        arrays[k] = np.asarray("" if v is None else v)
    path = Path(path)
    with open(path, "wb") as f:  # np.savez would append ".npz" to a name without it
        np.savez(f, **arrays)
    return path


# --- rotations ------------------------------------------------------------------------------------


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def swing_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations ``[..., 3, 3]`` turning unit vectors ``a`` onto ``b`` (``[..., 3]``).
    Antiparallel pairs get a half turn about an axis perpendicular to ``a``."""
    a, b = _normalize(a), _normalize(b)
    v = np.cross(a, b)
    c = (a * b).sum(-1)
    K = np.zeros((*v.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    anti = c < -1 + 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        R = np.eye(3) + K + K @ K / (1.0 + np.where(anti, 1.0, c))[..., None, None]
    if anti.any():
        aa = a[anti]
        perp = np.cross(aa, np.where(np.abs(aa[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
        perp = _normalize(perp)
        R[anti] = 2.0 * perp[..., :, None] * perp[..., None, :] - np.eye(3)
    return R


def mean_cluster_shape(d: np.ndarray) -> np.ndarray:
    """The mean shape ``[K, 3]`` (unit vectors) of ``K`` directions seen in ``F`` frames, ``d [F, K, 3]``:
    each frame's directions turned back onto the first frame's (Kabsch), averaged and normalised. For
    a rigid cluster it is the cluster's shape as in the first frame."""
    u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    back = kabsch_rotation(u[0], u)  # [F, 3, 3]: the first frame's directions onto each frame's
    mean = np.einsum("fji,fkj->fki", back, u).mean(0)  # R^T u, averaged over frames
    return mean / np.maximum(np.linalg.norm(mean, axis=-1, keepdims=True), 1e-12)


def kabsch_rotation(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rotations ``[..., 3, 3]`` minimising ``Σ_k |R src_k − dst_k|²`` (no translation) for
    ``src [K, 3]`` and ``dst [..., K, 3]``."""
    H = np.einsum("ki,...kj->...ij", src, dst)
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    return V @ D @ np.swapaxes(U, -1, -2)


def euler_zxy(R: np.ndarray) -> np.ndarray:
    """Angles ``[..., 3]`` (z, x, y; radians) with ``R = Rz(z) Rx(x) Ry(y)``."""
    sx = np.clip(R[..., 2, 1], -1.0, 1.0)
    x = np.arcsin(sx)
    y = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    z = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
    lock = np.abs(sx) > 1 - 1e-9  # cos x = 0: only z ± y is defined; put it all in z
    if lock.any():
        y = np.where(lock, 0.0, y)
        z = np.where(lock, np.arctan2(R[..., 1, 0], R[..., 0, 0]), z)
    return np.stack([z, x, y], -1)


def rotation_zxy(angles: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_zxy`: ``Rz(z) Rx(x) Ry(y)`` for ``angles [..., 3]`` (radians)."""
    a = np.asarray(angles, dtype=np.float64)
    return geometry.rotation_z(a[..., 0]) @ geometry.rotation_x(a[..., 1]) @ geometry.rotation_y(a[..., 2])


# --- BVH ------------------------------------------------------------------------------------------


def _children(parents: Sequence[int]) -> list[list[int]]:
    ch: list[list[int]] = [[] for _ in parents]
    for c, p in enumerate(parents):
        if p >= 0:
            ch[p].append(c)
    return ch


def _topological(parents: Sequence[int]) -> list[int]:
    roots = [i for i, p in enumerate(parents) if p < 0]
    if len(roots) != 1:
        raise ValueError(f"a BVH hierarchy needs exactly one root, got {len(roots)}")
    ch = _children(parents)
    order, stack = [], [roots[0]]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(ch[i]))
    if len(order) != len(parents):
        raise ValueError("parents do not form a tree reachable from the root")
    return order


def default_rest(names: Sequence[str]) -> np.ndarray | None:
    """World rest positions ``[J, 3]`` for the skeleton's layout, else None: the first frame of the
    rest-pose fixture, which stands in the synthetic violinist's rest posture
    (:mod:`violin_lightning.data.synthetic.rest`, the one home of the rest constants)."""
    if tuple(names) != sk.JOINTS:
        return None
    from violin_lightning.data.rest_pose import rest_pose_arrays

    return rest_pose_arrays(1)[0][0]


def solve_bvh(
    joints: np.ndarray,
    parents: Sequence[int],
    rest: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(offsets [J,3], local_rotations [F,J,3,3], root_positions [F,3])`` for world ``joints [F,J,3]``
    (all in the frame of ``joints``). ``rest [J,3]``: rest positions giving the bone directions
    (default: the first frame). See the module docstring for the solve."""
    X = np.asarray(joints, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3 or X.shape[1] != len(parents):
        raise ValueError(f"joints must be [F, {len(parents)}, 3], got {X.shape}")
    if not np.isfinite(X).all():
        raise ValueError("joints must be finite (fill or drop NaN frames before exporting)")
    order = _topological(parents)
    ch = _children(parents)
    root = order[0]
    Fr, J = X.shape[:2]
    rest = X[0] if rest is None else np.asarray(rest, dtype=np.float64)
    offsets = np.zeros((J, 3))
    for c, p in enumerate(parents):
        if p < 0:
            continue
        length = float(np.median(np.linalg.norm(X[:, c] - X[:, p], axis=-1)))
        d = rest[c] - rest[p]
        if np.linalg.norm(d) < 1e-9:
            d = X[0, c] - X[0, p]
        if np.linalg.norm(d) < 1e-9:
            d = np.array([0.0, 0.0, 1.0])
        offsets[c] = length * _normalize(d)
    for i in order:  # a joint's several children: the motion's own cluster shape, turned onto the rest's
        kids = [c for c in ch[i] if np.linalg.norm(offsets[c]) > 1e-9]
        if len(kids) > 1:
            shape = mean_cluster_shape(X[:, kids] - X[:, i, None])
            turn = kabsch_rotation(shape, offsets[kids] / np.linalg.norm(offsets[kids], axis=-1, keepdims=True))
            offsets[kids] = np.linalg.norm(offsets[kids], axis=-1, keepdims=True) * (shape @ turn.T)
    G = np.zeros((Fr, J, 3, 3))
    local = np.zeros((Fr, J, 3, 3))
    for i in order:
        p = parents[i]
        Gp = np.broadcast_to(np.eye(3), (Fr, 3, 3)) if p < 0 else G[:, p]
        kids = [c for c in ch[i] if np.linalg.norm(offsets[c]) > 1e-9]
        if not kids:
            Gi = Gp.copy()
        elif len(kids) == 1:
            c = kids[0]
            v = np.einsum("fij,j->fi", Gp, offsets[c])
            Gi = swing_rotation(v, X[:, c] - X[:, i]) @ Gp
        else:
            Gi = kabsch_rotation(offsets[kids], X[:, kids] - X[:, i, None])
        G[:, i] = Gi
        local[:, i] = np.swapaxes(Gp, -1, -2) @ Gi
    return offsets, local, X[:, root].copy()


def forward_kinematics(
    offsets: np.ndarray, local: np.ndarray, root_pos: np.ndarray, parents: Sequence[int]
) -> np.ndarray:
    """World positions ``[F, J, 3]`` of a hierarchy: ``p_c = p_i + G_i · offset_c``, ``G_c = G_i · R_c``."""
    order = _topological(parents)
    Fr, J = local.shape[:2]
    G = np.zeros((Fr, J, 3, 3))
    P = np.zeros((Fr, J, 3))
    for i in order:
        p = parents[i]
        if p < 0:
            G[:, i] = local[:, i]
            P[:, i] = root_pos
        else:
            G[:, i] = G[:, p] @ local[:, i]
            P[:, i] = P[:, p] + np.einsum("fij,j->fi", G[:, p], offsets[i])
    return P


def _bvh_hierarchy(names: list[str], parents: list[int], offsets: np.ndarray, root: int) -> list[str]:
    """The HIERARCHY section of a BVH file, depth-first from ``root`` (the order of the MOTION section's channels):
    each joint's offset and channels, an End Site continuing each leaf's incoming bone."""
    lines: list[str] = ["HIERARCHY"]
    ch = _children(parents)

    def emit(i: int, depth: int) -> None:
        ind = "\t" * depth
        p = parents[i]
        kind = "ROOT" if p < 0 else "JOINT"
        lines.append(f"{ind}{kind} {names[i]}")
        lines.append(f"{ind}{{")
        off = np.zeros(3) if p < 0 else offsets[i]
        lines.append(f"{ind}\tOFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        if p < 0:
            lines.append(f"{ind}\tCHANNELS 6 {POS_CHANNELS} {ROT_CHANNELS}")
        else:
            lines.append(f"{ind}\tCHANNELS 3 {ROT_CHANNELS}")
        if ch[i]:
            for c in ch[i]:
                emit(c, depth + 1)
        else:
            # End Site: a short continuation of the incoming bone (a bone tail for viewers).
            tail = 0.25 * offsets[i] if p >= 0 else np.array([0.0, 0.05, 0.0])
            lines.append(f"{ind}\tEnd Site")
            lines.append(f"{ind}\t{{")
            lines.append(f"{ind}\t\tOFFSET {tail[0]:.6f} {tail[1]:.6f} {tail[2]:.6f}")
            lines.append(f"{ind}\t}}")
        lines.append(f"{ind}}}")

    emit(root, 0)
    return lines


def write_bvh(
    path: os.PathLike | str, joints_world: np.ndarray, fps: float, names: Sequence[str] = sk.JOINTS,
    parents: Sequence[int] = sk.PARENT_INDEX, rest: np.ndarray | None = None,
) -> Path:  # fmt: skip
    """Write world joint positions ``[F, J, 3]`` (metres; x right, y forward, z up) as a BVH file.

    ``names``/``parents``: the hierarchy (``parents[i] = -1`` for the one root). ``rest [J, 3]``:
    world rest positions for the bone directions (default :func:`default_rest`, else the first
    frame). ``fps``: frames per second (``Frame Time = 1/fps``). Returns the path written.
    """
    names = [str(n) for n in names]
    parents = [int(p) for p in parents]
    if len(names) != len(parents):
        raise ValueError(f"{len(names)} names but {len(parents)} parents")
    if any(not n or any(ch.isspace() for ch in n) for n in names):
        raise ValueError("BVH joint names must be non-empty and contain no whitespace")
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    X = np.asarray(joints_world, dtype=np.float64) @ WORLD_TO_BVH.T
    if rest is None:
        rest = default_rest(names)
    rest_b = None if rest is None else np.asarray(rest, dtype=np.float64) @ WORLD_TO_BVH.T
    offsets, local, root_pos = solve_bvh(X, parents, rest_b)
    return write_bvh_skeleton(path, names, parents, offsets, local, root_pos, fps)


def write_bvh_skeleton(
    path: os.PathLike | str, names: Sequence[str], parents: Sequence[int], offsets: np.ndarray, local: np.ndarray,
    root_pos: np.ndarray, fps: float,
) -> Path:  # fmt: skip
    """Write a solved hierarchy (``offsets [J,3]``, ``local [F,J,3,3]``, ``root_pos [F,3]``, in the file's
    axes and units, as :func:`solve_bvh` returns them) as a BVH file at ``fps``. Returns the path."""
    names = [str(n) for n in names]
    parents = [int(p) for p in parents]
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    angles = np.rad2deg(np.unwrap(euler_zxy(local), axis=0))  # [F, J, 3], z x y
    order = _topological(parents)
    lines = _bvh_hierarchy(names, parents, offsets, order[0])
    # Channel order in the MOTION section = depth-first order of the hierarchy (as emitted).
    Fr = local.shape[0]
    lines += ["MOTION", f"Frames: {Fr}", f"Frame Time: {1.0 / float(fps):.8f}"]
    cols = [root_pos] + [angles[:, i] for i in order]
    table = np.concatenate(cols, axis=1)
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in table)
    path = Path(path)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write("\n".join(lines) + "\n" + body + "\n")
    return path


def read_bvh_positions(path: os.PathLike | str, names: Sequence[str] = sk.JOINTS) -> np.ndarray:
    """World joint positions ``[F, J, 3]`` (metres, x right, y forward, z up) of a BVH file parsed by
    the independent ``bvhio`` reader, in the order of ``names``."""
    import bvhio

    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    missing = [n for n in names if n not in joints]
    if missing:
        raise ValueError(f"{path}: the BVH has no joints {missing[:5]}")
    n_frames = len(root.Keyframes)
    out = np.zeros((n_frames, len(names), 3))
    for f in range(n_frames):
        root.loadPose(f, recursive=True)
        for k, n in enumerate(names):
            p = joints[n].PositionWorld
            out[f, k] = (p.x, p.y, p.z)
    return out @ WORLD_TO_BVH  # BVH -> world (WORLD_TO_BVH is orthonormal)


def bvh_roundtrip_error(path: os.PathLike | str, joints_world: np.ndarray, names: Sequence[str] = sk.JOINTS) -> dict:
    """Position error of a BVH file against the joints it was written from, in millimetres:
    ``{"mean_mm", "median_mm", "p95_mm", "max_mm"}`` over all frames and joints (Euclidean)."""
    got = read_bvh_positions(path, names)
    ref = np.asarray(joints_world, dtype=np.float64)
    if got.shape != ref.shape:
        raise ValueError(f"{path}: {got.shape[0]} frames x {got.shape[1]} joints, expected {ref.shape[:2]}")
    e = 1000.0 * np.linalg.norm(got - ref, axis=-1)
    return {
        "mean_mm": float(e.mean()),
        "median_mm": float(np.median(e)),
        "p95_mm": float(np.percentile(e, 95)),
        "max_mm": float(e.max()),
    }


def bone_length_variation(joints_world: np.ndarray, parents: Sequence[int] = sk.PARENT_INDEX) -> dict:
    """How much bone lengths vary over a take, in millimetres: mean and max over bones of the mean
    absolute deviation from each bone's median length (``{"mean_mm", "max_mm"}``)."""
    X = np.asarray(joints_world, dtype=np.float64)
    dev = []
    for c, p in enumerate(parents):
        if p >= 0:
            L = np.linalg.norm(X[:, c] - X[:, p], axis=-1)
            dev.append(np.abs(L - np.median(L)).mean())
    d = 1000.0 * np.asarray(dev)
    return {"mean_mm": float(d.mean()), "max_mm": float(d.max())}


# --- replay ---------------------------------------------------------------------------------------

#: Sample rate of ``replay.wav``.
REPLAY_SAMPLE_RATE = 24000


def write_notes_midi(path: os.PathLike | str, notes: np.ndarray, name: str = "notes") -> Path:
    """Notes ``[N, 4]`` (onset_s, offset_s, pitch, velocity) as a MIDI file (e.g. ``transcription.mid``)."""
    from violin_lightning.data.score import Score

    Score.from_array(np.asarray(notes).reshape(-1, 4), name=name).to_pretty_midi().write(str(path))
    return Path(path)


def replay_audio(
    notes: np.ndarray, duration: float, fps: float, sample_rate: int = REPLAY_SAMPLE_RATE, seed: int = 0,
    name: str = "replay",
) -> np.ndarray:
    """The sound of ``replay.wav``: notes ``[N, 4]`` (onset_s, offset_s, pitch, velocity) rendered by the
    project's violin synthesiser at :data:`REPLAY_SAMPLE_RATE`, ``duration`` seconds long, float32 mono
    ``[round(duration * sample_rate)]``. Another ``sample_rate`` (e.g. TensorBoard's media rate, which need
    not be a whole multiple of ``fps``) is reached by polyphase resampling of that rendering."""
    from violin_lightning.data.audio import render_violin
    from violin_lightning.data.score import Score

    sr = int(sample_rate)
    if sr < 1:
        raise ValueError(f"replay_audio: sample_rate must be >= 1, got {sample_rate}")
    sc = Score.from_array(notes, name=name)
    y = render_violin(sc, REPLAY_SAMPLE_RATE, seed=int(seed), duration=float(duration), fps=fps)
    if sr == REPLAY_SAMPLE_RATE:
        return y
    from math import gcd

    from scipy.signal import resample_poly

    g = gcd(sr, REPLAY_SAMPLE_RATE)
    z = resample_poly(y.astype(np.float64), sr // g, REPLAY_SAMPLE_RATE // g)
    n = int(round(float(duration) * sr))
    out = np.zeros(n, np.float32)
    out[: min(n, len(z))] = np.clip(z[:n], -1.0, 1.0)
    return out


def write_replay(
    folder: os.PathLike | str, notes: np.ndarray, duration: float, fps: float, name: str = "replay", seed: int = 0
) -> dict[str, Path]:
    """``replay.wav`` and ``replay.mid`` in ``folder``: notes ``[N, 4]`` (onset_s, offset_s, pitch,
    velocity; e.g. what A reads from generated motion) as MIDI and sonified with the project's violin
    synthesiser (:func:`replay_audio`), ``duration`` seconds long. Returns ``{file name: path}``."""
    import soundfile as sf

    from violin_lightning.data.score import Score

    folder = Path(folder)
    sc = Score.from_array(notes, name=name)
    y = replay_audio(notes, duration, fps, REPLAY_SAMPLE_RATE, seed=seed, name=name)
    sf.write(str(folder / "replay.wav"), y, REPLAY_SAMPLE_RATE, subtype="PCM_16")
    sc.to_pretty_midi().write(str(folder / "replay.mid"))
    return {"replay.wav": folder / "replay.wav", "replay.mid": folder / "replay.mid"}
