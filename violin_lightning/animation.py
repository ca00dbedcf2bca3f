"""Files for the animator's tools, written from the pelvis-anchored world motion of ``motion.npz``
(``docs/animation.md``).

**Marker recordings** (:func:`write_markers`): ``motion.c3d`` and/or ``motion.trc``, the virtual markers of
the importer's shipped marker set (``conf/import/vl_fullbody_hands.yaml``) placed on the motion by the
synthetic recordings' writer (:func:`~violin_lightning.data.importers.synthetic_markers.write_recording`:
no noise, no gaps), with ``motion.wav`` (the input audio, with a Broadcast WAV timecode matching the C3D's),
``motion.mid`` (the guide's notes) and ``motion.json``: a recording ``violin-import`` reads back.

**A retargeting-ready BVH** (:func:`write_rig_bvh`): a rig preset (:data:`RIGS`) is one of the importer's
shipped BVH maps, read for its joint names, units and axes, so a file written with a preset imports
through that map. Joints the map makes by blending (Mixamo has no heels and no palm points) are left
out of the file; every other joint keeps our hierarchy. The rest pose (the bone offsets) is a T-pose
(:func:`t_pose`): arms out to the sides, palms down, fingers straight, legs straight down, the feet
forward. ``root``: ``keep`` (the root as in the npz) or ``in_place`` (the root's travel over the
floor taken off every joint, its height kept). ``fps``: the local rotations are resampled (slerp; the
root's position by a cubic spline) at that rate, so frames at times the motion has are its own.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from violin_lightning import export
from violin_lightning import skeleton as sk

#: The writers ``violin-generate formats=`` chooses from (``motion.npz`` is always written).
FORMATS = ("npz", "bvh", "c3d", "trc")
#: Rig presets of ``rig=``: the BVH map (``conf/import/``) each one writes for.
RIGS = {"violin_lightning": "bvh_violin_lightning", "mixamo": "bvh_mixamo"}
#: What becomes of the root's motion (``root=``).
ROOTS = ("keep", "in_place")


# --- rigs -------------------------------------------------------------------------------------------


def rig_layout(rig: str) -> dict:
    """The preset ``rig``'s layout: ``ours`` (our joints in the file), ``names`` (the file's names, the
    map's prefix included), ``parents`` (our hierarchy on those joints), ``dropped`` (our joints the map
    blends), ``to_file [3, 3]`` (world metres -> the file's axes and units) and ``map`` (the map's name)."""
    from violin_lightning.data.importers.bvh import BvhMap, axes_rotation
    from violin_lightning.data.importers.markers import unit_scale

    if rig not in RIGS:
        raise ValueError(f"unknown rig {rig!r} ({', '.join(RIGS)})")
    bmap = BvhMap.load(RIGS[rig])
    direct = {j: next(iter(w)) for j, w in bmap.joints.items() if len(w) == 1 and next(iter(w.values())) == 1.0}
    ours = [j for j in sk.JOINTS if j in direct]
    parents = []
    for j in ours:  # our hierarchy restricted to the joints the file has
        p = sk.PARENTS[j]
        while p is not None and p not in direct:
            p = sk.PARENTS[p]
        parents.append(-1 if p is None else ours.index(p))
    R = axes_rotation(bmap.up, bmap.forward, bmap.path)  # file axes -> world
    return {
        "ours": ours, "names": [bmap.prefix + direct[j] for j in ours], "parents": parents,
        "dropped": [j for j in sk.JOINTS if j not in direct], "map": bmap.name,
        "to_file": R.T / unit_scale(bmap.units, bmap.path),
    }  # fmt: skip


#: T-pose directions (world: x right, y forward, z up) of the bones from a joint's parent; the hands and
#: digits are placed by :func:`t_pose` from the motion's own hand shape.
_T_DIRECTIONS = {
    "spine1": (0, 0, 1), "spine2": (0, 0, 1), "spine3": (0, 0, 1), "neck": (0, 0, 1), "head": (0, 0, 1),
    "head_top": (0, 0, 1),
    "l_hip": (-1, 0, -0.8), "l_knee": (0, 0, -1), "l_ankle": (0, 0, -1), "l_heel": (0, -0.4, -1), "l_toe": (0, 1, -0.5),
    "r_hip": (1, 0, -0.8), "r_knee": (0, 0, -1), "r_ankle": (0, 0, -1), "r_heel": (0, -0.4, -1), "r_toe": (0, 1, -0.5),
    "l_clavicle": (-1, 0, 0.3), "l_shoulder": (-1, 0, 0), "l_elbow": (-1, 0, 0), "l_wrist": (-1, 0, 0),
    "r_clavicle": (1, 0, 0.3), "r_shoulder": (1, 0, 0), "r_elbow": (1, 0, 0), "r_wrist": (1, 0, 0),
}  # fmt: skip


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def t_pose(joints_world: np.ndarray, ours: list[str], parents: list[int]) -> np.ndarray:
    """Rest positions ``[K, 3]`` (world; only their directions matter, the lengths are the motion's) of a
    T-pose for the joints ``ours`` of ``joints_world [F, K, 3]``: the body's bones along :data:`_T_DIRECTIONS`;
    each hand the motion's mean shape turned so that the knuckles point along the arm and the palm faces
    down (the index's knuckle forward of the little finger's), each digit straight along its knuckle."""
    X = np.asarray(joints_world, np.float64)
    k = {j: i for i, j in enumerate(ours)}
    dirs: dict[str, np.ndarray] = {j: _unit(np.asarray(d, float)) for j, d in _T_DIRECTIONS.items()}
    for side, out in (("l", -1.0), ("r", 1.0)):
        w = f"{side}_wrist"
        kids = [j for j in ours if parents[k[j]] == k[w]]
        shape = export.mean_cluster_shape(X[:, [k[j] for j in kids]] - X[:, k[w], None])
        s = dict(zip(kids, shape))
        along = _unit(sum(s[f"{side}_{f}_mcp"] for f in sk.FINGERS))
        across = s[f"{side}_index_mcp"] - s[f"{side}_little_mcp"]
        across = _unit(across - (across @ along) * along)
        src = np.stack([along, across, np.cross(along, across)], 1)
        dst = np.stack([[out, 0, 0], [0, 1, 0], np.cross([out, 0, 0], [0, 1, 0])], 1)
        Q = dst @ src.T
        for j in kids:
            dirs[j] = Q @ s[j]
        for digit, parts in (("thumb", sk.THUMB_JOINTS), *((f, sk.FINGER_JOINTS) for f in sk.FINGERS)):
            for part in parts[1:]:
                dirs[f"{side}_{digit}_{part}"] = dirs[f"{side}_{digit}_{parts[0]}"]
    rest = np.zeros((len(ours), 3))
    for i, j in enumerate(ours):  # parents come before their children in sk.JOINTS
        p = parents[i]
        if p >= 0:
            rest[i] = rest[p] + 0.1 * dirs[j]
    return rest


def _resample(offsets_local: np.ndarray, root: np.ndarray, fps: float, out_fps: float):
    """Local rotations ``[F, J, 3, 3]`` (slerp) and root positions ``[F, 3]`` (cubic) at ``out_fps`` over the
    motion's span: ``(local, root)``."""
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, Slerp

    F, J = offsets_local.shape[:2]
    t = np.arange(F) / fps
    n = int(np.floor(t[-1] * out_fps + 1e-9)) + 1
    tau = np.minimum(np.arange(n) / out_fps, t[-1])
    local = np.empty((n, J, 3, 3))
    for j in range(J):
        local[:, j] = Slerp(t, Rotation.from_matrix(offsets_local[:, j]))(tau).as_matrix()
    return local, CubicSpline(t, root, axis=0)(tau)


def write_rig_bvh(
    path: os.PathLike | str, joints_world: np.ndarray, fps: float, rig: str | None = "violin_lightning",
    root: str = "keep", out_fps: float | None = None,
) -> Path:  # fmt: skip
    """Write world joints ``[F, 73, 3]`` (metres) as a retargeting-ready BVH with the preset ``rig`` (see the
    module doc; None: :func:`violin_lightning.export.write_bvh`'s file, our names with the rest posture of
    :func:`~violin_lightning.export.default_rest`); ``out_fps``: the file's frame rate (default ``fps``).
    Returns the path."""
    if root not in ROOTS:
        raise ValueError(f"unknown root {root!r} ({', '.join(ROOTS)})")
    lay = rig_layout(rig or "violin_lightning")
    X = place_root(joints_world, root)[0][:, [sk.JOINT_INDEX[j] for j in lay["ours"]]]
    A = lay["to_file"]
    rest = (t_pose(X, lay["ours"], lay["parents"]) if rig else export.default_rest(sk.JOINTS)) @ A.T
    offsets, local, root_pos = export.solve_bvh(X @ A.T, lay["parents"], rest)
    if out_fps is not None and float(out_fps) != float(fps):
        local, root_pos = _resample(local, root_pos, float(fps), float(out_fps))
    return export.write_bvh_skeleton(path, lay["names"], lay["parents"], offsets, local, root_pos,
                                     float(out_fps or fps))  # fmt: skip


def place_root(joints_world: np.ndarray, root: str = "keep", *poses: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(joints, *poses)``: ``joints_world [F, 73, 3]`` and the poses ``[F, 4, 3]`` (the bow's, the violin's)
    with the root's motion ``kept`` or put ``in_place`` (the pelvis's travel over the floor, x and y, taken off
    every joint and every pose's translation; its height kept)."""
    X = np.array(joints_world, dtype=np.float64)
    out = [np.array(P, dtype=np.float64) for P in poses]
    if root == "in_place":
        shift = X[:, sk.JOINT_INDEX["pelvis"], :2].copy()
        X[..., :2] -= shift[:, None]
        for P in out:
            P[:, 3, :2] -= shift
    return (X, *out)


def read_rig_bvh(path: os.PathLike | str, rig: str) -> tuple[list[str], np.ndarray]:
    """``(our joint names, world positions [F, K, 3] in metres)`` of a BVH written with the preset ``rig``,
    parsed by the independent ``bvhio`` reader."""
    lay = rig_layout(rig)
    raw = export.read_bvh_positions(path, lay["names"]) @ export.WORLD_TO_BVH.T  # the file's own axes
    return lay["ours"], raw @ np.linalg.inv(lay["to_file"]).T


# --- markers ----------------------------------------------------------------------------------------


def resample_motion(joints: np.ndarray, bow: np.ndarray, violin: np.ndarray, fps: float, out_fps: float):
    """``(joints, bow, violin)`` at ``out_fps`` over the motion's span: joints and translations by a cubic
    spline, the rotations by slerp; frames at times the motion has are its own."""
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, Slerp

    t = np.arange(len(joints)) / float(fps)
    n = int(np.floor(t[-1] * out_fps + 1e-9)) + 1
    tau = np.minimum(np.arange(n) / float(out_fps), t[-1])
    J = CubicSpline(t, np.asarray(joints, np.float64), axis=0)(tau)
    poses = []
    for P in (bow, violin):
        P = np.asarray(P, np.float64)
        R = Slerp(t, Rotation.from_matrix(np.swapaxes(P[:, :3], 1, 2)))(tau).as_matrix()
        poses.append(np.concatenate([np.swapaxes(R, 1, 2), CubicSpline(t, P[:, 3], axis=0)(tau)[:, None]], 1))
    return J, poses[0], poses[1]


def write_markers(
    folder: os.PathLike | str, joints: np.ndarray, bow: np.ndarray, violin: np.ndarray, fps: float,
    audio: np.ndarray, sample_rate: int, notes: np.ndarray | None, formats: tuple[str, ...] = ("c3d",),
    name: str = "motion", performer: str = "0", piece: str = "generated",
) -> dict[str, Path]:  # fmt: skip
    """The motion as a marker recording in ``folder`` (see the module doc): ``{kind: path}`` for ``c3d``,
    ``trc`` (y up, as OpenSim reads it; import it with ``--up +y``), ``audio``, ``midi`` and ``sidecar``.
    ``fps`` must be a whole number of frames per second (the recording's rate)."""
    from violin_lightning.data.importers.synthetic_markers import write_recording
    from violin_lightning.data.score import Score
    from violin_lightning.data.take import Take

    if float(fps) != round(float(fps)):
        raise ValueError(f"a marker recording needs a whole number of frames per second, got {fps}")
    audio = np.asarray(audio, np.float32)
    if audio.ndim == 2:  # channels averaged, as the features read them
        audio = audio.mean(axis=int(np.argmin(audio.shape)))
    notes = np.zeros((0, 4)) if notes is None else np.asarray(notes, np.float64).reshape(-1, 4)
    take = Take(joints=np.asarray(joints, np.float32), violin=np.asarray(violin, np.float32),
                bow=np.asarray(bow, np.float32), audio=audio, sample_rate=int(sample_rate),
                midi=Score.from_array(notes, name=piece).to_pretty_midi(), performer=str(performer), piece=str(piece),
                fps=int(round(float(fps))), source="generated", name=name)  # fmt: skip
    paths, _ = write_recording(take, folder, name=name, formats=tuple(formats), noise_mm=0.0, occluded_fraction=0.0,
                               static=False)  # fmt: skip
    return paths
