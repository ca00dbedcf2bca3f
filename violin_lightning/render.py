"""Drawing takes and motion: skeleton with both hands, the violin (body, neck, scroll, strings)
and the bow (stick and hair), from named cameras, with matplotlib (Agg, headless).

Everything is drawn in the world frame (metres, z up). Cameras are named view directions given
in the *performer's heading frame* (x to the performer's right, y forward, z up), which is turned
about the vertical by the performer's heading: by default the heading is estimated from the hips
of the first frame drawn, so a take recorded facing any direction is seen from the same side.
The projection is orthographic with equal aspect.

API:

* :func:`draw_frame` draws one frame on a matplotlib ``Axes`` and returns a :class:`FrameArtists`
  whose :meth:`~FrameArtists.update` redraws new poses into the same artists (fast; for video).
* :func:`render_frames` writes a PNG grid (rows = cameras, columns = frames).
* :func:`render_motion_strip` does the same for model tensors ``x [F, 77, 3]`` (violin-local),
  anchored with :func:`violin_lightning.geometry.anchor_to_world` when no violin pose is given.
* :func:`frame_to_array` and :class:`FrameRenderer` give ``H×W×3 uint8`` images (TensorBoard,
  video frames); a renderer keeps one figure for many frames.

Figures are made with ``matplotlib.figure.Figure`` and an Agg canvas directly, never through
pyplot, so nothing here depends on (or changes) the pyplot backend, and nothing leaks figures.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk

# --- cameras --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """A named orthographic view. ``look`` is the direction the camera looks along and ``up`` the
    screen's up direction, both in the performer's heading frame (x right, y forward, z up)."""

    name: str
    look: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


#: The named cameras. ``side`` looks from the performer's right (bow side), so the performer faces
#: screen right; ``front`` looks at the performer's face (their left is screen right); ``player``
#: looks from above and behind the head down along the violin (the fingerboard seen as the player
#: sees it); ``three_quarter`` looks from the front right and a little above; ``top`` looks down.
CAMERAS: dict[str, Camera] = {
    "side": Camera("side", (-1.0, 0.0, 0.0)),
    "front": Camera("front", (0.0, -1.0, 0.0)),
    "player": Camera("player", (-0.45, 0.55, -0.70), up=(-0.3, 0.6, 0.75)),
    "three_quarter": Camera("three_quarter", (-0.70, -0.60, -0.35)),
    "top": Camera("top", (0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0)),
}


def heading_from_joints(joints: np.ndarray) -> float:
    """The performer's heading (radians, counter-clockwise about +z from +y) from the hips of one
    frame ``[73, 3]``: forward = (left hip − right hip) × z. 0 when the hips are missing (NaN)."""
    j = np.asarray(joints, dtype=np.float64)
    left = j[sk.JOINT_INDEX["l_hip"]] - j[sk.JOINT_INDEX["r_hip"]]
    fwd = np.cross(left, [0.0, 0.0, 1.0])
    if not np.isfinite(fwd).all() or np.hypot(fwd[0], fwd[1]) < 1e-9:
        return 0.0
    return float(np.arctan2(-fwd[0], fwd[1]))


def _first_heading(frames_joints: Sequence[np.ndarray]) -> float:
    for j in frames_joints:
        j = np.asarray(j)
        hips = j[[sk.JOINT_INDEX["l_hip"], sk.JOINT_INDEX["r_hip"]]]
        if np.isfinite(hips).all():
            return heading_from_joints(j)
    return 0.0


def camera_basis(camera: str | Camera, heading: float = 0.0) -> np.ndarray:
    """``[3, 3]`` rows: screen right, screen up and the viewing direction (into the screen), in the world."""
    cam = CAMERAS[camera] if isinstance(camera, str) else camera
    look = np.asarray(cam.look, dtype=np.float64)
    look = look / np.linalg.norm(look)
    up = np.asarray(cam.up, dtype=np.float64)
    up = up - np.dot(up, look) * look
    up = up / np.linalg.norm(up)
    right = np.cross(look, up)
    basis = np.stack([right, up, look])
    Rz = geometry.rotation_z(heading)
    return basis @ Rz.T  # each row r -> Rz r


def project(points: np.ndarray, camera: str | Camera, heading: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic projection of world points ``[..., 3]``: ``(screen [..., 2] (m), depth [...] (m,
    larger is farther))``."""
    B = camera_basis(camera, heading)
    p = np.asarray(points, dtype=np.float64) @ B.T
    return p[..., :2], p[..., 2]


# --- the scene in world coordinates -------------------------------------------------------------

_SIDE_OF = np.array([0 if n.startswith("l_") else 1 if n.startswith("r_") else 2 for n in sk.JOINTS])
_PALM = {sk.JOINT_INDEX[f"{s}_{m}"] for s in "lr" for m in sk.PALM_MARKERS}
#: Bones drawn as lines (the palm markers are drawn as dots), and the knuckle line of each hand.
DRAWN_BONES: tuple[tuple[int, int], ...] = tuple((p, c) for p, c in sk.BONES if c not in _PALM) + tuple(
    (sk.JOINT_INDEX[f"{s}_{a}_mcp"], sk.JOINT_INDEX[f"{s}_{b}_mcp"])
    for s in "lr"
    for a, b in zip(sk.FINGERS[:-1], sk.FINGERS[1:])
)
_BONE_SIDE = np.array([_SIDE_OF[c] if _SIDE_OF[c] == _SIDE_OF[p] else 2 for p, c in DRAWN_BONES])
_BONE_A = np.array([p for p, _ in DRAWN_BONES])
_BONE_B = np.array([c for _, c in DRAWN_BONES])
_HAND_ROWS = np.array(sk.HAND_ROWS)

#: Colours: left side, right side, centre; violin; bow.
COLOURS = {
    "left": "#1f5fbf",
    "right": "#c8322a",
    "centre": "#555555",
    "violin_body": "#b5651d",
    "violin_back": "#7a3f10",
    "fingerboard": "#1a1a1a",
    "string": "#d8d8d8",
    "bridge": "#e8c07a",
    "stick": "#4a2a12",
    "hair": "#c9b26b",
}
_SIDE_COLOURS = (COLOURS["left"], COLOURS["right"], COLOURS["centre"])


def _outline(z: float) -> np.ndarray:
    """The violin body outline ``[K, 3]`` (closed polygon) at height ``z`` in the violin frame."""
    x, hw = ins.BODY_OUTLINE_X, ins.BODY_OUTLINE_HALF_WIDTH
    top = np.stack([x, hw, np.full_like(x, z)], -1)
    bot = np.stack([x[::-1], -hw[::-1], np.full_like(x, z)], -1)
    return np.concatenate([top, bot])


def _violin_local_geometry() -> dict[str, np.ndarray]:
    B, N = ins.string_endpoints()
    fb_z0, fb_z1 = -0.010, ins.NUT_HEIGHT - 0.004  # fingerboard surface at its body end and at the nut
    fb = np.array(
        [
            [0.060, 0.021, fb_z0],
            [ins.STRING_LENGTH, 0.012, fb_z1],
            [ins.STRING_LENGTH, -0.012, fb_z1],
            [0.060, -0.021, fb_z0],
        ]
    )
    neck_z = ins.NUT_HEIGHT - 0.022
    neck = np.array([[0.190, 0.014, ins.BODY_TOP_Z], [ins.NECK_END_X, 0.011, neck_z],
                     [ins.NECK_END_X, -0.011, neck_z], [0.190, -0.014, ins.BODY_TOP_Z]])  # fmt: skip
    # Pegbox and scroll: a side profile (x-z plane) closed into a polygon.
    xs, xe = ins.NECK_END_X, ins.SCROLL_END_X
    zb = ins.NUT_HEIGHT - 0.004
    ang = np.linspace(0, 2 * np.pi, 14)
    r = 0.017
    cx, cz = xe - r, zb + 0.004
    scroll_curl = np.stack([cx + r * np.cos(ang), np.zeros_like(ang), cz + r * np.sin(ang)], -1)
    pegbox = np.array(
        [[xs, 0.0, zb], [cx - 0.005, 0.0, zb + 0.012], [cx, 0.0, cz - r], [xs, 0.0, zb - 0.025]]
    )
    scroll_top = np.array(
        [[xs, 0.011, zb], [cx, 0.010, zb + 0.004], [xe, 0.0, cz], [cx, -0.010, zb + 0.004], [xs, -0.011, zb]]
    )
    bridge = np.array([[0.0, 0.022, -0.004], [0.0, 0.0, 0.0015], [0.0, -0.022, -0.004]])
    tail = np.array([[-0.160, 0.0, ins.BODY_TOP_Z + 0.010]]).repeat(4, 0)
    tail[:, 1] = np.array([1.5, 0.5, -0.5, -1.5]) * 0.006
    return {
        "top": _outline(ins.BODY_TOP_Z),
        "back": _outline(ins.BODY_TOP_Z - 0.040),
        "fingerboard": fb,
        "neck": neck,
        "pegbox": pegbox,
        "scroll_curl": scroll_curl,
        "scroll_top": scroll_top,
        "bridge": bridge,
        "string_a": np.concatenate([tail, B]),  # tailpiece to bridge, then bridge to nut
        "string_b": np.concatenate([B, N]),
    }


_VIOLIN_LOCAL = _violin_local_geometry()


def _bow_local_geometry() -> dict[str, np.ndarray]:
    H = ins.HAIR_LENGTH
    back = -0.5 * (ins.BOW_LENGTH - H)  # the stick's button end behind the frog
    xs = np.linspace(back, H + 0.01, 12)
    f = np.clip(xs / H, 0.0, 1.0)
    stick = np.stack(
        [xs, np.zeros_like(xs), ins.STICK_HEIGHT_FROG + (ins.STICK_HEIGHT_TIP - ins.STICK_HEIGHT_FROG) * f],
        -1,
    )
    hair = np.array([[0.0, 0.0, 0.0], [H, 0.0, 0.0]])
    frog = np.array(
        [
            [0.0, 0.0, 0.0],
            [-0.045, 0.0, 0.004],
            [-0.045, 0.0, ins.STICK_HEIGHT_FROG],
            [0.0, 0.0, ins.STICK_HEIGHT_FROG],
        ]
    )
    head = np.array([[H, 0.0, 0.0], [H + 0.012, 0.0, ins.STICK_HEIGHT_TIP + 0.002]])
    return {"stick": stick, "hair": hair, "frog": frog, "head": head}


_BOW_LOCAL = _bow_local_geometry()


def scene_points(joints: np.ndarray, bow: np.ndarray, violin: np.ndarray) -> np.ndarray:
    """Every world point the scene draws, ``[K, 3]`` (NaN rows kept), for framing a view."""
    parts = [np.asarray(joints, dtype=np.float64).reshape(-1, 3)]
    for geo, pose in ((_VIOLIN_LOCAL, violin), (_BOW_LOCAL, bow)):
        pts = np.concatenate(list(geo.values()))
        parts.append(geometry.points_to_world(pts, np.asarray(pose, dtype=np.float64)))
    return np.concatenate(parts)


def view_limits(
    points_2d: np.ndarray, margin: float = 0.05, min_half: float = 0.15
) -> tuple[float, float, float, float]:
    """``(centre_x, centre_y, half_width, half_height)`` (screen metres) of a view holding the finite
    screen points ``[..., 2]`` with ``margin`` metres to spare (each half at least ``min_half``)."""
    p = np.asarray(points_2d).reshape(-1, 2)
    p = p[np.isfinite(p).all(-1)]
    if len(p) == 0:
        return 0.0, 1.0, 1.0, 1.0
    lo, hi = p.min(0), p.max(0)
    c = 0.5 * (lo + hi)
    hw, hh = (max(0.5 * float(d) + margin, min_half) for d in (hi - lo))
    return float(c[0]), float(c[1]), hw, hh


def fit_window(limits: tuple[float, float, float, float], aspect: float) -> tuple[float, float, float, float]:
    """Widen a window ``(cx, cy, half_width, half_height)`` to ``half_width / half_height = aspect``."""
    cx, cy, hw, hh = limits
    if hw / hh < aspect:
        hw = hh * aspect
    else:
        hh = hw / aspect
    return cx, cy, hw, hh


# --- artists -----------------------------------------------------------------------------------


class FrameArtists:
    """The artists of one drawn frame on an ``Axes``; :meth:`update` redraws new poses into them."""

    def __init__(
        self, ax: Axes, camera: str | Camera, heading: float, show_joints: bool = True, lw: float = 1.6
    ):
        self.ax = ax
        self.camera = camera
        self.heading = float(heading)
        self.basis = camera_basis(camera, heading)
        bone_colours = [_SIDE_COLOURS[s] for s in _BONE_SIDE]
        is_hand = np.isin(_BONE_B, _HAND_ROWS)
        widths = np.where(is_hand, 0.6 * lw, lw)
        self.bones = LineCollection([], colors=bone_colours, linewidths=widths, capstyle="round")
        self.joints = ax.scatter([], [], s=2.5, c="#222222", linewidths=0) if show_joints else None
        self.head = Circle((0, 0), 0.1, fill=False, ec=COLOURS["centre"], lw=lw)
        self.violin_polys = PolyCollection(
            [],
            facecolors=[COLOURS["violin_back"], COLOURS["violin_body"], COLOURS["violin_back"], COLOURS["fingerboard"],
                        COLOURS["violin_back"], COLOURS["violin_back"], COLOURS["violin_back"]],
            edgecolors="#3b1d06",
            linewidths=0.5,
            alpha=0.92,
        )  # fmt: skip
        self.strings = LineCollection([], colors=COLOURS["string"], linewidths=0.6)
        self.bridge = LineCollection([], colors=COLOURS["bridge"], linewidths=1.5)
        self.stick = LineCollection([], colors=COLOURS["stick"], linewidths=1.4, capstyle="round")
        self.hair = LineCollection([], colors=COLOURS["hair"], linewidths=1.1)
        for a in (self.bones, self.violin_polys, self.strings, self.bridge, self.stick, self.hair):
            ax.add_collection(a)
        ax.add_patch(self.head)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xticks([])
        ax.set_yticks([])
        for s in ax.spines.values():
            s.set_visible(False)

    def _proj(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = p @ self.basis.T
        return q[..., :2], q[..., 2]

    def update(self, joints: np.ndarray, bow: np.ndarray, violin: np.ndarray) -> None:
        """Redraw world ``joints [73,3]``, ``bow [4,3]`` and ``violin [4,3]`` poses (NaN: not drawn)."""
        joints = np.asarray(joints, dtype=np.float64)
        bow = np.asarray(bow, dtype=np.float64)
        violin = np.asarray(violin, dtype=np.float64)
        j2, jd = self._proj(joints)
        self.bones.set_segments(np.stack([j2[_BONE_A], j2[_BONE_B]], 1))
        if self.joints is not None:
            self.joints.set_offsets(np.nan_to_num(j2, nan=1e6))
        h, ht = joints[sk.JOINT_INDEX["head"]], joints[sk.JOINT_INDEX["head_top"]]
        if np.isfinite(h).all() and np.isfinite(ht).all():
            # "head" is the skull's centre, "head_top" the crown: a circle through the crown.
            c2, _ = self._proj(h + 0.2 * (ht - h))
            self.head.set_center(tuple(c2))
            self.head.set_radius(max(0.8 * float(np.linalg.norm(ht - h)), 0.04))
            self.head.set_visible(True)
        else:
            self.head.set_visible(False)
        body_depth = float(np.nanmean(jd)) if np.isfinite(jd).any() else 0.0

        vw = {k: geometry.points_to_world(v, violin) for k, v in _VIOLIN_LOCAL.items()}
        vp = {k: self._proj(v) for k, v in vw.items()}
        # Polygons far to near (painter's order within the violin).
        order = ["back", "top", "neck", "fingerboard", "pegbox", "scroll_top", "scroll_curl"]
        self.violin_polys.set_verts([vp[k][0] for k in order])
        s_a, s_b = vp["string_a"][0], vp["string_b"][0]
        self.strings.set_segments(
            [np.stack([s_a[i], s_a[i + 4]]) for i in range(4)]
            + [np.stack([s_b[i], s_b[i + 4]]) for i in range(4)]
        )
        self.bridge.set_segments([vp["bridge"][0]])
        bw = {k: geometry.points_to_world(v, bow) for k, v in _BOW_LOCAL.items()}
        bp = {k: self._proj(v)[0] for k, v in bw.items()}
        self.stick.set_segments([bp["stick"], bp["frog"], bp["head"]])
        self.hair.set_segments([bp["hair"]])

        # Depth order between body, violin and bow: nearer (smaller depth) on top.
        v_depth = np.nanmean(vp["top"][1]) if np.isfinite(vp["top"][1]).any() else body_depth
        b_depth = np.nanmean(self._proj(bw["hair"])[1]) if np.isfinite(bw["hair"]).any() else body_depth
        ranks = np.argsort(np.argsort(-np.array([body_depth, v_depth, b_depth])))  # far -> low zorder
        zb, zv, zw = (2.0 + 2.0 * r for r in ranks)
        self.bones.set_zorder(zb)
        self.head.set_zorder(zb)
        if self.joints is not None:
            self.joints.set_zorder(zb + 0.1)
        self.violin_polys.set_zorder(zv)
        self.strings.set_zorder(zv + 0.2)
        self.bridge.set_zorder(zv + 0.3)
        self.hair.set_zorder(zw)
        self.stick.set_zorder(zw + 0.1)

    def set_view(self, cx: float, cy: float, half_width: float, half_height: float) -> None:
        """Show this window (screen metres); with equal aspect the axes' box shrinks to its shape."""
        self.ax.set_xlim(cx - half_width, cx + half_width)
        self.ax.set_ylim(cy - half_height, cy + half_height)


def draw_frame(
    ax: Axes,
    joints: np.ndarray,
    bow: np.ndarray,
    violin: np.ndarray,
    camera: str | Camera = "side",
    *,
    heading: float | None = None,
    limits: tuple[float, float, float, float] | None = None,
    title: str | None = None,
    show_joints: bool = True,
) -> FrameArtists:
    """Draw one frame (world ``joints [73,3]``, ``bow [4,3]``, ``violin [4,3]``, metres) on ``ax``.

    ``camera``: a name in :data:`CAMERAS` or a :class:`Camera`. ``heading`` (radians): the performer's
    heading; ``None`` estimates it from this frame's hips. ``limits``: ``(centre_x, centre_y, half_width,
    half_height)``, the window shown, in screen metres (see :func:`view_limits`; the axes' box takes its
    shape, equal aspect); ``None`` frames this frame's content.
    Returns the :class:`FrameArtists`, whose ``update`` redraws other poses into the same axes.
    """
    if heading is None:
        heading = _first_heading([joints])
    art = FrameArtists(ax, camera, heading, show_joints=show_joints)
    art.update(joints, bow, violin)
    if limits is None:
        limits = view_limits(project(scene_points(joints, bow, violin), camera, heading)[0])
    art.set_view(*limits)
    if title:
        ax.set_title(title, fontsize=8)
    return art


def _camera_name(camera: str | Camera) -> str:
    return camera if isinstance(camera, str) else camera.name


def _shared_limits(
    frames: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    cameras: Sequence[str | Camera],
    heading: float,
) -> list[tuple[float, float, float, float]]:
    """Per camera a window holding every frame, all of one size (the largest half-width and height)."""
    pts = np.concatenate([scene_points(*f) for f in frames])
    lims = [view_limits(project(pts, c, heading)[0]) for c in cameras]
    hw = max(v[2] for v in lims)
    hh = max(v[3] for v in lims)
    return [(v[0], v[1], hw, hh) for v in lims]


def render_frames(
    frames: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], path: os.PathLike | str,
    cameras: Sequence[str | Camera] = ("side", "front"), titles: Sequence[str] | None = None, *,
    heading: float | None = None, cameras_as_columns: bool = False, panel_height: float = 3.0, dpi: int = 100,
    suptitle: str | None = None,
) -> Path:  # fmt: skip
    """Write a PNG grid of ``frames`` (each ``(joints [73,3], bow [4,3], violin [4,3])``, world, metres).

    Rows are ``cameras`` and columns are frames (swapped with ``cameras_as_columns``). All panels show
    one window size, so one scale; each camera's panels share its view. ``titles``: one per frame.
    ``heading``: as in :func:`draw_frame` (``None``: from the first frame with hips). ``panel_height``
    in inches; the panel width follows the content's aspect. Returns the path written (parent
    directories are created).
    """
    if len(frames) == 0:
        raise ValueError("render_frames needs at least one frame")
    if len(cameras) == 0:
        raise ValueError("render_frames needs at least one camera")
    if titles is not None and len(titles) != len(frames):
        raise ValueError(f"got {len(titles)} titles for {len(frames)} frames")
    frames = [tuple(np.asarray(a, dtype=np.float64) for a in f) for f in frames]
    if heading is None:
        heading = _first_heading([f[0] for f in frames])
    lims = _shared_limits(frames, cameras, heading)
    aspect = lims[0][2] / lims[0][3]
    nr, nc = (len(frames), len(cameras)) if cameras_as_columns else (len(cameras), len(frames))
    top = 0.35 if (titles is not None or suptitle) else 0.05
    fig = Figure(
        figsize=(panel_height * aspect * nc + 0.3, panel_height * nr + top + (0.3 if suptitle else 0.0)),
        dpi=dpi,
    )
    FigureCanvasAgg(fig)
    axes = fig.subplots(nr, nc, squeeze=False)
    for ci, cam in enumerate(cameras):
        for fi, (j, b, v) in enumerate(frames):
            r, c = (fi, ci) if cameras_as_columns else (ci, fi)
            ax = axes[r, c]
            label = []
            if titles is not None and (r == 0 or cameras_as_columns) and (c == 0 or not cameras_as_columns):
                label.append(titles[fi])
            if cameras_as_columns and r == 0:
                label.append(_camera_name(cam))
            draw_frame(ax, j, b, v, cam, heading=heading, limits=lims[ci], title=" · ".join(label) or None)
            if not cameras_as_columns and c == 0:
                ax.set_ylabel(_camera_name(cam), fontsize=8)
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    H = fig.get_figheight()
    fig.subplots_adjust(
        left=0.3 / fig.get_figwidth(), right=0.995, bottom=0.02 / H, top=1 - top / H, wspace=0.02, hspace=0.12
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def motion_to_world(
    x_local: np.ndarray, violin: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(joints [F,73,3], bow [F,4,3], violin [F,4,3])`` in the world from a model tensor
    ``x [F, 77, 3]`` (violin-local): with the recorded ``violin [F,4,3]`` pose when given (exact),
    otherwise anchored at the pelvis (:func:`geometry.anchor_to_world`)."""
    x = np.asarray(x_local, dtype=np.float64)
    if x.shape[-2:] != (sk.N_ROWS, 3):
        raise ValueError(f"motion has shape {x.shape}, expected [F, {sk.N_ROWS}, 3]")
    if violin is None:
        return geometry.anchor_to_world(x)
    violin = np.asarray(violin, dtype=np.float64)
    joints, bow = geometry.from_model_tensor(x, violin)
    return joints, bow, violin


def render_motion_strip(
    x_local: np.ndarray,
    violin: np.ndarray | None,
    frame_indices: Sequence[int],
    path: os.PathLike | str,
    cameras: Sequence[str | Camera] = ("side", "front"),
    *,
    fps: float | None = None,
    titles: Sequence[str] | None = None,
    **kwargs,
) -> Path:
    """Render chosen frames of a model tensor ``x [F, 77, 3]`` (violin-local, metres) as a PNG grid.

    ``violin [F, 4, 3]``: the recorded violin pose, or ``None`` to anchor the pelvis at the world
    origin (generated motion). ``frame_indices``: the columns. Titles default to ``"frame i"`` or,
    with ``fps``, ``"t = s"``. Other keyword arguments go to :func:`render_frames`.
    """
    joints, bow, vio = motion_to_world(x_local, violin)
    idx = [int(i) for i in frame_indices]
    n = joints.shape[0]
    for i in idx:
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for motion of {n} frames")
    if titles is None:
        titles = [f"t = {i / fps:.2f} s" if fps else f"frame {i}" for i in idx]
    return render_frames([(joints[i], bow[i], vio[i]) for i in idx], path, cameras, titles, **kwargs)


class FrameRenderer:
    """One reusable figure that renders frames to ``H×W×3 uint8`` arrays (video, TensorBoard).

    ``size``: ``(width, height)`` in pixels. ``limits``: a fixed view ``(centre_x, centre_y, half_width,
    half_height)`` (screen metres, widened to the canvas' aspect by :func:`fit_window`); ``None`` frames the first frame
    rendered and keeps that view. ``heading``: as in
    :func:`draw_frame`, fixed at the first frame when ``None``.
    """

    def __init__(
        self,
        camera: str | Camera = "side",
        size: tuple[int, int] = (384, 384),
        *,
        heading: float | None = None,
        limits: tuple[float, float, float, float] | None = None,
        dpi: int = 100,
        show_joints: bool = True,
    ) -> None:
        self.camera = camera
        self.size = (int(size[0]), int(size[1]))
        self.heading = heading
        self.limits = limits
        self.dpi = dpi
        self.fig = Figure(figsize=(self.size[0] / dpi, self.size[1] / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0, 0, 1, 1))
        self.show_joints = show_joints
        self.artists: FrameArtists | None = None

    def __call__(self, joints: np.ndarray, bow: np.ndarray, violin: np.ndarray) -> np.ndarray:
        """Render one frame (world poses) to ``[H, W, 3] uint8``."""
        if self.artists is None:
            if self.heading is None:
                self.heading = _first_heading([joints])
            self.artists = FrameArtists(self.ax, self.camera, self.heading, show_joints=self.show_joints)
            if self.limits is None:
                self.limits = view_limits(
                    project(scene_points(joints, bow, violin), self.camera, self.heading)[0]
                )
            self.limits = fit_window(self.limits, self.size[0] / self.size[1])
            self.artists.set_view(*self.limits)
        self.artists.update(joints, bow, violin)
        self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        return buf[..., :3].copy()

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``[..., 2]`` as ``(row, column)`` of world points in the rendered array
        (valid after the first frame)."""
        if self.artists is None:
            raise RuntimeError("render a frame first")
        p2, _ = project(points, self.camera, self.heading)
        disp = self.ax.transData.transform(np.asarray(p2).reshape(-1, 2))
        h = self.size[1]
        rc = np.stack([h - disp[:, 1], disp[:, 0]], -1)
        return rc.reshape(*np.shape(points)[:-1], 2)

    def close(self) -> None:
        self.fig.clear()


def frame_to_array(
    joints: np.ndarray,
    bow: np.ndarray,
    violin: np.ndarray,
    camera: str | Camera = "side",
    *,
    size: tuple[int, int] = (384, 384),
    heading: float | None = None,
    limits: tuple[float, float, float, float] | None = None,
) -> np.ndarray:
    """One frame (world poses) as an ``[H, W, 3] uint8`` image, ``size = (W, H)`` pixels. For many
    frames keep a :class:`FrameRenderer` instead (it reuses one figure)."""
    r = FrameRenderer(camera, size, heading=heading, limits=limits)
    try:
        return r(joints, bow, violin)
    finally:
        r.close()


# --------------------------------------------------------------------------------------- previews


def preview_limits(joints: np.ndarray, bow: np.ndarray, violin: np.ndarray, camera: str, heading: float, n: int = 60):
    """A fixed view ``(cx, cy, half_w, half_h)`` holding ``n`` evenly spread frames of the motion."""
    idx = np.unique(np.linspace(0, len(joints) - 1, min(n, len(joints))).round().astype(int))
    pts = np.concatenate([scene_points(joints[i], bow[i], violin[i]) for i in idx])
    return view_limits(project(pts, camera, heading)[0])


def ffmpeg_exe() -> str | None:
    """The ffmpeg binary: the one on PATH, else the one inside the ``imageio-ffmpeg`` wheel (a dependency,
    so every install has one); None when neither is there."""
    import shutil

    import imageio_ffmpeg

    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # the wheel's binary is missing for this platform
        return None


def _video_codec(ffmpeg: str) -> str:
    import subprocess

    try:
        enc = subprocess.run([ffmpeg, "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=20).stdout
    except (OSError, subprocess.SubprocessError):
        return "mpeg4"
    return "libx264" if "libx264" in enc else "mpeg4"


def write_preview_video(
    path: Path,
    joints: np.ndarray,
    bow: np.ndarray,
    violin: np.ndarray,
    fps: float,
    audio_path: Path | None,
    camera: str = "side",
    size: tuple[int, int] = (384, 384),
    max_fps: float = 30.0,
    progress: bool = True,
    frame_png: Path | None = None,
) -> dict:
    """Render every frame (or every ``round(fps / max_fps)``-th) with :class:`FrameRenderer` from a fixed
    camera and pipe them to ``ffmpeg`` (H.264 where available, yuv420p), with ``audio_path`` muxed in
    (AAC). ``frame_png``: also save the middle frame there. Returns ``{"frames", "video_fps", "seconds"}``.
    Needs ffmpeg (:func:`ffmpeg_exe`; ``RuntimeError`` otherwise)."""
    import subprocess
    import time

    from matplotlib.image import imsave
    from tqdm.auto import tqdm

    ffmpeg = ffmpeg_exe()
    if ffmpeg is None:
        raise RuntimeError("ffmpeg is not on PATH and imageio-ffmpeg is not installed")
    step = max(1, int(round(fps / max_fps)))
    vfps = fps / step
    heading = 0.0  # pelvis-anchored motion faces +y in every frame
    rend = FrameRenderer(camera, size, heading=heading, limits=preview_limits(joints, bow, violin, camera, heading))
    frames = range(0, len(joints), step)
    cmd = [ffmpeg, "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{size[0]}x{size[1]}", "-r", f"{vfps:.6f}", "-i", "-"]  # fmt: skip
    if audio_path is not None:
        cmd += ["-i", str(audio_path), "-map", "0:v", "-map", "1:a", "-c:a", "aac", "-b:a", "160k", "-shortest"]
    cmd += ["-c:v", _video_codec(ffmpeg), "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(path)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    mid = len(frames) // 2
    try:
        for n, i in enumerate(tqdm(frames, desc="preview video", unit="frame", disable=not progress)):
            img = rend(joints[i], bow[i], violin[i])
            if n == mid and frame_png is not None:
                imsave(str(frame_png), img)
            proc.stdin.write(np.ascontiguousarray(img).tobytes())
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        rc = proc.wait()
    except BrokenPipeError:
        rc = proc.wait()
        err = proc.stderr.read().decode(errors="replace")
    finally:
        rend.close()
    if rc != 0:
        raise RuntimeError(f"ffmpeg failed (exit {rc}): {err.strip()[-500:]}")
    return {"frames": len(frames), "video_fps": vfps, "seconds": time.perf_counter() - t0}


def write_contact_sheet(path: Path, x_local: np.ndarray, fps: float, camera: str = "side", n: int = 8) -> Path:
    """``preview.png``: ``n`` evenly spread frames of generated motion in one row (pelvis-anchored)."""
    idx = np.unique(np.linspace(0, len(x_local) - 1, min(n, len(x_local))).round().astype(int))
    return render_motion_strip(x_local, None, idx, path, cameras=(camera,), fps=fps, heading=0.0)


def write_preview(folder: Path, x_local: np.ndarray, world: tuple, audio: np.ndarray, sr: int, fps: float,
                  camera: str = "side", progress: bool = True) -> tuple[dict[str, Path], str | None]:  # fmt: skip
    """The preview of generated motion in ``folder``: ``preview.mp4`` (the input ``audio`` muxed in) and
    ``preview_frame.png`` when there is an ffmpeg (:func:`ffmpeg_exe`), else a ``preview.png`` contact sheet.
    ``world``: ``geometry.anchor_to_world(x_local)``. Returns ``({file name: path}, a message or None)``."""
    import soundfile as sf

    folder = Path(folder)
    if ffmpeg_exe() is None:
        sheet = write_contact_sheet(folder / "preview.png", x_local, fps, camera)
        return {"preview.png": sheet}, ("no ffmpeg (neither on PATH nor from imageio-ffmpeg): no preview.mp4; wrote "
                                        "preview.png, a contact sheet of frames instead")  # fmt: skip
    wav = folder / ".audio.wav"
    sf.write(str(wav), audio, sr, subtype="FLOAT")
    write_preview_video(folder / "preview.mp4", *world, fps, wav, camera, progress=progress,
                        frame_png=folder / "preview_frame.png")  # fmt: skip
    wav.unlink()
    return {"preview.mp4": folder / "preview.mp4", "preview_frame.png": folder / "preview_frame.png"}, None
