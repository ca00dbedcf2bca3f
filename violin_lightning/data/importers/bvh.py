"""Solved skeletons in: BVH files through bvhio, and BVH maps that say which BVH joints are ours.

A BVH map is a YAML file in ``conf/import/`` with ``kind: bvh``::

    kind: bvh
    units: m          # the BVH's length unit (m, cm, mm, in)
    up: +y            # the BVH's up axis (BVH files are y-up by convention)
    forward: -z       # the axis the performer faces (optional; only the heading depends on it)
    joints:
      pelvis: Hips                                    # one BVH joint
      l_palm_centre: {blend: {LeftHand: 0.5, LeftHandMiddle1: 0.25, LeftHandRing1: 0.25}}
      r_heel: {blend: {RightFoot: 1.25, RightToeBase: -0.25}}   # weights sum to 1

Every one of our 73 joints needs an entry: a BVH joint name, ``{joint: NAME}``, ``{mean: [..]}``
or ``{blend: {NAME: weight}}`` (weights summing to 1; negative weights extrapolate). ``prefix``
(optional, e.g. ``"mixamorig:"``) is tried before each name.

Shipped: ``bvh_violin_lightning`` (the skeleton ``export.write_bvh`` writes: our names, metres,
y up, forward -z) and ``bvh_mixamo`` (the Mixamo rig's names, with hands; centimetres; its palm
points and heels are blends of its joints, approximate).

The world positions are the file's forward kinematics: for each joint ``G = G_parent · R_local``
and ``p = p_parent + G_parent · offset`` (the root's position channels move it), from bvhio's
parsed channels. The violin and the bow are not in a BVH: their poses come from the instruments'
markers in ``<stem>_instruments.c3d`` / ``.trc`` (or ``--instruments``) through the marker map's
``rigid`` section, on the same mocap clock.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from violin_lightning import skeleton as sk
from violin_lightning.data.importers.marker_map import MAP_DIR
from violin_lightning.data.importers.markers import axes_rotation, parse_axis, unit_scale
from violin_lightning.errors import RecordingError

DEFAULT_BVH_MAP = "bvh_violin_lightning"


@dataclass
class BvhMap:
    path: Path
    name: str
    units: str
    up: str
    forward: str | None
    joints: dict[str, dict[str, float]]  # our joint -> {bvh joint: weight}
    prefix: str = ""  # tried before each BVH name (e.g. "mixamorig:")

    @classmethod
    def load(cls, name_or_path: os.PathLike | str | None = None) -> BvhMap:
        p = Path(name_or_path) if name_or_path is not None else MAP_DIR / f"{DEFAULT_BVH_MAP}.yaml"
        if name_or_path is not None and not p.suffix and not p.exists():
            p = MAP_DIR / f"{name_or_path}.yaml"
        if not p.is_file():
            shipped = sorted(q.stem for q in MAP_DIR.glob("bvh_*.yaml"))
            raise RecordingError(p, f"BVH map does not exist (shipped: {', '.join(shipped)})")
        try:
            raw = yaml.safe_load(p.read_text())
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            raise RecordingError(p, f"BVH map does not parse{where}: {getattr(e, 'problem', None) or e}") from e
        if not isinstance(raw, dict) or raw.get("kind") != "bvh":
            raise RecordingError(p, "not a BVH map (it needs 'kind: bvh'; marker maps go to --map)")
        units = raw.get("units", "m")
        unit_scale(units, p, "units in the BVH map")
        up = raw.get("up", "+y")
        parse_axis(up, p, "up axis in the BVH map")
        fwd = raw.get("forward")
        if fwd is not None:
            i, _ = parse_axis(fwd, p, "forward axis in the BVH map")
            if i == parse_axis(up, p)[0]:
                raise RecordingError(p, f"forward axis {fwd!r} is the up axis {up!r}")
        jr = raw.get("joints")
        if not isinstance(jr, dict):
            raise RecordingError(p, "BVH map has no 'joints' mapping")
        unknown = [j for j in jr if j not in sk.JOINT_INDEX]
        if unknown:
            raise RecordingError(p, f"joints: unknown joint {unknown[0]!r}")
        missing = [j for j in sk.JOINTS if j not in jr]
        if missing:
            raise RecordingError(p,
                                 f"joints: {len(missing)} of the {sk.J} joints have no rule: {', '.join(missing[:12])}")
        joints = {j: _rule(p, j, jr[j]) for j in sk.JOINTS}
        extra = sorted(set(raw) - {"kind", "name", "description", "units", "up", "forward", "joints", "prefix"})
        if extra:
            raise RecordingError(p, f"unknown key(s) {', '.join(extra)} in the BVH map")
        return cls(p, str(raw.get("name") or p.stem), str(units), str(up), fwd, joints, str(raw.get("prefix") or ""))

    def bvh_joints(self) -> list[str]:
        out: list[str] = []
        for w in self.joints.values():
            out += [n for n in w if n not in out]
        return out


def _rule(path: Path, joint: str, v) -> dict[str, float]:
    where = f"joints.{joint}"
    if isinstance(v, str):
        return {v: 1.0}
    if isinstance(v, dict) and len(v) == 1:
        (k, x), = v.items()
        if k == "joint" and isinstance(x, str):
            return {x: 1.0}
        if k == "mean" and isinstance(x, list) and x and all(isinstance(n, str) for n in x):
            return {n: 1.0 / len(x) for n in x}
        if k == "blend" and isinstance(x, dict) and x and all(isinstance(w, (int, float)) for w in x.values()):
            total = float(sum(x.values()))
            if abs(total - 1.0) > 1e-6:
                raise RecordingError(path, f"{where}.blend: weights sum to {total:g}, not 1")
            return {str(n): float(w) for n, w in x.items()}
    raise RecordingError(path,
                         f"{where}: expected a BVH joint name, {{joint: N}}, {{mean: [..]}} or "
                         f"{{blend: {{N: w}}}}, got {v!r}")


@dataclass
class BvhData:
    path: Path
    names: list[str]
    positions: np.ndarray  # [F, J, 3] world (z up), metres
    fps: float

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        return self.n_frames / self.fps


_FRAME_TIME = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S+)\s*$", re.I)
_FRAMES = re.compile(r"^\s*Frames\s*:\s*(\S+)\s*$", re.I)


def _check_header(path: Path) -> tuple[int, float]:
    """``(frames, frame_time)`` from the MOTION header, refusing what bvhio would misread."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            first = f.readline()
            if first.strip().upper() != "HIERARCHY":
                raise RecordingError(path, "not a BVH file (line 1 must be HIERARCHY)")
            frames = frame_time = None
            for i, line in enumerate(f, start=2):
                m = _FRAMES.match(line)
                if m:
                    frames = (i, m.group(1))
                m = _FRAME_TIME.match(line)
                if m:
                    frame_time = (i, m.group(1))
                    break
    except OSError as e:
        raise RecordingError(path, f"cannot read ({e})") from e
    if frames is None or frame_time is None:
        raise RecordingError(path, "BVH has no MOTION header with 'Frames:' and 'Frame Time:'")
    try:
        n, dt = int(frames[1]), float(frame_time[1])
    except ValueError as e:
        raise RecordingError(path, f"unreadable MOTION header ({e})") from e
    if not np.isfinite(dt) or dt <= 0:
        raise RecordingError(path,
                             f"BVH 'Frame Time' is {frame_time[1]} (line {frame_time[0]}): it must be > 0 s (1 / fps)")
    if n < 2:
        raise RecordingError(path, f"BVH has {n} frames (line {frames[0]}); a take needs at least 2")
    return n, dt


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def read_bvh(path: os.PathLike | str, bmap: BvhMap) -> BvhData:
    """The world positions of every BVH joint the map names (forward kinematics; see the module doc)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "BVH file does not exist")
    n_frames, frame_time = _check_header(path)
    try:
        import bvhio
    except ImportError as e:  # pragma: no cover - a dependency of the [import] extra
        raise RecordingError(path, "reading BVH needs bvhio (pip install 'violin-lightning[import]')") from e
    try:
        bvh = bvhio.readAsBvh(str(path))
    except Exception as e:  # bvhio raises ValueError / IndexError / SyntaxError on malformed files
        raise RecordingError(path, f"not a readable BVH file ({type(e).__name__}: {e})") from e
    layout = bvh.Root.layout()  # [(joint, index, depth)] depth-first
    names = [j.Name for j, _, _ in layout]
    have = set(names)
    need = bmap.bvh_joints()

    def find(n: str) -> str | None:
        for cand in (bmap.prefix + n, n):
            if cand in have:
                return cand
        return None

    missing = [n for n in need if find(n) is None]
    if missing:
        users = [j for j, w in bmap.joints.items() if missing[0] in w]
        raise RecordingError(
            path,
            f"BVH joint {missing[0]!r} named by the BVH map {bmap.path} (for {', '.join(users[:3])}) is not in the file"
            + (f" ({len(missing) - 1} more missing: {', '.join(missing[1:6])})" if len(missing) > 1 else "")
            + f"; the file has {len(names)} joints, e.g. {', '.join(names[:6])}",
        )
    parent = {}
    for j, _, _ in layout:
        for c in j.Children:
            parent[c.Name] = j.Name
    F = len(bvh.Root.Keyframes)
    G: dict[str, np.ndarray] = {}
    P: dict[str, np.ndarray] = {}
    for j, _, _ in layout:
        q = np.array([(k.Rotation.w, k.Rotation.x, k.Rotation.y, k.Rotation.z) for k in j.Keyframes], np.float64)
        pos = np.array([(k.Position.x, k.Position.y, k.Position.z) for k in j.Keyframes], np.float64)
        if len(q) != F:
            raise RecordingError(path, f"BVH joint {j.Name!r} has {len(q)} frames, the root {F}")
        R = _quat_to_matrix(q)
        p = parent.get(j.Name)
        if p is None:
            G[j.Name], P[j.Name] = R, pos
        else:
            G[j.Name] = G[p] @ R
            P[j.Name] = P[p] + np.einsum("fij,fj->fi", G[p], pos)
    scale = unit_scale(bmap.units, bmap.path, "units in the BVH map")
    A = axes_rotation(bmap.up, bmap.forward, bmap.path)
    X = np.stack([P[find(n)] for n in need], 1) * scale @ A.T
    fps = 1.0 / frame_time
    if abs(fps - round(fps)) < 1e-4 * fps:  # "Frame Time: 0.01666667" is 60 fps
        fps = float(round(fps))
    return BvhData(path, need, X, fps)


def map_joints(bmap: BvhMap, data: BvhData) -> np.ndarray:
    """Our 73 joints ``[F, 73, 3]`` from the BVH joints."""
    col = {n: k for k, n in enumerate(data.names)}
    out = np.zeros((data.n_frames, sk.J, 3))
    for j, w in bmap.joints.items():
        out[:, sk.JOINT_INDEX[j]] = sum(wt * data.positions[:, col[n]] for n, wt in w.items())
    return out
