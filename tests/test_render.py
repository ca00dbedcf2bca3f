"""Rendering: PNGs are written and drawn, the projection puts the violin where the geometry says."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from violin_lightning import geometry as g
from violin_lightning import instrument as ins
from violin_lightning import render
from violin_lightning.data.rest_pose import rest_pose_take


@pytest.fixture(scope="module")
def take():
    return rest_pose_take(n_frames=30, fps=60)


def frame(take, i=0):
    return take.joints[i], take.bow[i], take.violin[i]


def ink(img: np.ndarray) -> np.ndarray:
    """Pixels that are not white background."""
    rgb = img[..., :3].astype(np.float64)
    if rgb.max() > 1.5:
        rgb = rgb / 255.0
    return (rgb < 0.97).any(-1)


def test_projection_is_analytic():
    p = np.array([[0.1, 0.2, 0.3], [-1.0, 2.0, 5.0]])
    side, d_side = render.project(p, "side", heading=0.0)
    np.testing.assert_allclose(side, p[:, [1, 2]])  # from the performer's right: forward is screen right
    np.testing.assert_allclose(d_side, -p[:, 0])  # farther = more to the performer's left
    front, _ = render.project(p, "front", heading=0.0)
    np.testing.assert_allclose(front, np.stack([-p[:, 0], p[:, 2]], -1))
    # A heading of 90° (performer faces -x): the side camera sees forward (-x) as screen right.
    side90, _ = render.project(p, "side", heading=np.pi / 2)
    np.testing.assert_allclose(side90, np.stack([-p[:, 0], p[:, 2]], -1), atol=1e-12)
    for name in render.CAMERAS:
        B = render.camera_basis(name, 0.3)
        np.testing.assert_allclose(B @ B.T, np.eye(3), atol=1e-12)
        # Not mirrored: screen right × screen up points back at the viewer (against the look direction).
        np.testing.assert_allclose(np.cross(B[0], B[1]), -B[2], atol=1e-12)


def test_heading_from_joints(take):
    assert abs(render.heading_from_joints(take.joints[0])) < np.deg2rad(3)
    yaw = 1.1
    M = g.make_pose(g.rotation_z(yaw), np.array([3.0, -2.0, 0.0]))
    assert render.heading_from_joints(g.points_to_world(take.joints[0], M)) == pytest.approx(
        render.heading_from_joints(take.joints[0]) + yaw, abs=1e-9
    )


def test_render_frames_png(tmp_path: Path, take):
    out = render.render_frames([frame(take, 0), frame(take, 20)], tmp_path / "sub" / "grid.png",
                               cameras=("side", "front", "player"), titles=["a", "b"], dpi=60)  # fmt: skip
    assert out.exists() and out.stat().st_size > 5000
    img = mpimg.imread(out)
    h, w = img.shape[:2]
    assert h > w  # 3 rows, 2 columns of tall panels
    frac = ink(img).mean()
    assert 0.01 < frac < 0.5, frac
    # Every panel has something drawn: split the grid into 3 x 2 cells.
    for r in range(3):
        for c in range(2):
            cell = ink(img[r * h // 3 : (r + 1) * h // 3, c * w // 2 : (c + 1) * w // 2])
            assert cell.mean() > 0.005


def test_render_frames_columns_layout(tmp_path: Path, take):
    out = render.render_frames(
        [frame(take)], tmp_path / "cols.png", cameras=("side", "front"), cameras_as_columns=True, dpi=50
    )
    img = mpimg.imread(out)
    assert img.shape[1] > img.shape[0] * 0.6  # two panels side by side


def test_frame_to_array_shape_and_cameras_differ(take):
    a = render.frame_to_array(*frame(take), camera="side", size=(200, 160))
    b = render.frame_to_array(*frame(take), camera="front", size=(200, 160))
    assert a.shape == (160, 200, 3) and a.dtype == np.uint8
    assert ink(a).mean() > 0.02
    assert (np.abs(a.astype(int) - b.astype(int)).sum(-1) > 30).mean() > 0.02


def test_violin_lands_where_projected(take):
    """Pixels that change when the violin is drawn lie inside the projected violin, and the projected
    A string midpoint and the bridge are among them."""
    j, b, v = frame(take)
    lim = render.view_limits(
        render.project(render.scene_points(j, b, v), "player", render.heading_from_joints(j))[0]
    )
    with_v = render.FrameRenderer("player", (300, 300), limits=lim)
    img = with_v(j, b, v)
    no_violin = render.FrameRenderer("player", (300, 300), limits=lim)(j, b, np.full((4, 3), np.nan))
    changed = np.abs(img.astype(int) - no_violin.astype(int)).sum(-1) > 20
    assert changed.mean() > 0.01

    body = g.points_to_world(np.concatenate([v for k, v in render._VIOLIN_LOCAL.items()]), v)
    px = with_v.to_pixels(body)
    lo, hi = px.min(0) - 4, px.max(0) + 4
    rows, cols = np.nonzero(changed)
    assert rows.min() >= lo[0] and rows.max() <= hi[0] and cols.min() >= lo[1] and cols.max() <= hi[1]

    B, N = ins.string_endpoints()
    mid_a = g.points_to_world(0.5 * (B[2] + N[2])[None], v)[0]
    r, c = np.round(with_v.to_pixels(mid_a)).astype(int)
    assert changed[r - 2 : r + 3, c - 2 : c + 3].any()
    # The drawn string is light on the dark fingerboard: the brightest pixel near the midpoint is light.
    patch = img[r - 2 : r + 3, c - 2 : c + 3].astype(int).sum(-1)
    assert patch.max() > 3 * 150
    # A point well off the violin (the projected scroll end pushed sideways by 15 cm) is unchanged.
    off = g.points_to_world(np.array([[0.2, 0.15, 0.0]]), v)
    r2, c2 = np.round(with_v.to_pixels(off)[0]).astype(int)
    if 0 <= r2 < 300 and 0 <= c2 < 300:
        assert not changed[max(r2 - 1, 0) : r2 + 2, max(c2 - 1, 0) : c2 + 2].any()


def test_view_follows_the_performer(take):
    """The same take turned and moved in the world renders the same image (heading from the hips)."""
    j, b, v = frame(take)
    M = g.make_pose(g.rotation_z(2.0), np.array([5.0, 1.0, 0.0]))
    moved = (g.points_to_world(j, M), g.pose_to_world(b, M), g.pose_to_world(v, M))
    a = render.frame_to_array(j, b, v, "side", size=(160, 160)).astype(int)
    c = render.frame_to_array(*moved, "side", size=(160, 160)).astype(int)
    assert np.abs(a - c).mean() < 1.0


def test_renderer_reuses_figure_and_moves(take):
    r = render.FrameRenderer("side", (160, 160))
    imgs = [r(*frame(take, i)) for i in (0, 15, 29)]
    fig = r.fig
    assert r.fig is fig and len(fig.axes) == 1
    assert not np.array_equal(imgs[0], imgs[1])  # the bow moved
    assert all(im.shape == (160, 160, 3) for im in imgs)


def test_gaps_do_not_break_drawing(take):
    j, b, v = (a.copy() for a in frame(take))
    j[10:40] = np.nan
    b[:] = np.nan
    img = render.frame_to_array(j, b, v, "front", size=(120, 120))
    assert ink(img).mean() > 0.01


def test_motion_strip_anchored_and_recorded(tmp_path: Path, take):
    x = take.model_tensor()
    jw, bw, vw = render.motion_to_world(x, take.violin)
    np.testing.assert_allclose(jw, take.joints, atol=1e-5)
    np.testing.assert_allclose(bw, take.bow, atol=1e-5)
    ja, _, _ = render.motion_to_world(x, None)
    np.testing.assert_allclose(ja[:, 0], 0.0, atol=1e-5)  # pelvis at the origin
    p1 = render.render_motion_strip(x, None, [0, 10, 29], tmp_path / "anchored.png", fps=60, dpi=40)
    p2 = render.render_motion_strip(
        x, take.violin, [0, 29], tmp_path / "recorded.png", cameras=("front",), dpi=40
    )
    assert ink(mpimg.imread(p1)).mean() > 0.01 and ink(mpimg.imread(p2)).mean() > 0.01
    with pytest.raises(IndexError):
        render.render_motion_strip(x, None, [30], tmp_path / "bad.png")
    with pytest.raises(ValueError):
        render.render_motion_strip(x[:, :70], None, [0], tmp_path / "bad.png")
