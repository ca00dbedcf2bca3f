"""The animator's files (docs/animation.md): C3D and TRC through violin-import, the rig presets' BVH read
back by bvhio and by the importer's BVH maps, frame rates, the root, and ``violin-generate formats=``.

The motion is a synthetic take fitted to one skeleton (what ``violin-generate``'s default ``skeleton=planted``
does to M's joints) and anchored as ``motion.npz`` anchors it; every number is compared with those joints.
The files print 6 decimals (1 µm; 1e-6 degrees of rotation over a metre of chain is 2e-5 mm), so a round
trip keeps far inside the 1 mm asked for; the tolerances below are that 1 mm.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from violin_lightning import animation, export, geometry
from violin_lightning import skeleton as sk

pytest.importorskip("bvhio")

FPS = 30
MM = 1.0  # the round trips' bound (mm)
PALM = [sk.JOINT_INDEX[f"{s}_{p}"] for s in "lr" for p in ("palm_index_base", "palm_little_base", "palm_centre")]


@pytest.fixture(scope="module")
def take():
    from violin_lightning.data.score.melody import generate_melody
    from violin_lightning.data.synthetic import synthesize_take

    return synthesize_take(generate_melody(21, 3.0, name="anim"), 3, 21, fps=FPS)


@pytest.fixture(scope="module")
def npz(take, tmp_path_factory):
    """``motion.npz`` of the take fitted to one skeleton: ``{"joints", "bow", "violin"}`` as written."""
    from violin_lightning.models.rigid import fit_skeleton

    x = fit_skeleton(torch.from_numpy(take.model_tensor())[None].float(), "planted")[0].numpy()
    path = export.write_motion_npz(tmp_path_factory.mktemp("npz") / "motion.npz", x, FPS)
    d = np.load(path)
    return {k: d[k].astype(np.float64) for k in ("joints", "bow", "violin")}


def _shared(n_in: int, n_out: int, fps_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``(of the input, of the output)`` at the times both have."""
    g = math.gcd(FPS, fps_out)
    i = np.arange(0, n_in, FPS // g)
    k = i * fps_out // FPS
    keep = k < n_out
    return i[keep], k[keep]


@pytest.mark.parametrize("rig", list(animation.RIGS))
@pytest.mark.parametrize("fps", [None, 24, 30, 60, 120])
def test_rig_bvh_reads_back_through_bvhio_within_1mm_at_shared_times(rig, fps, npz, tmp_path):
    path = animation.write_rig_bvh(tmp_path / "m.bvh", npz["joints"], FPS, rig, out_fps=fps)
    ours, got = animation.read_rig_bvh(path, rig)
    ref = npz["joints"][:, [sk.JOINT_INDEX[j] for j in ours]]
    n_out = int(np.floor((len(ref) - 1) * (fps or FPS) / FPS)) + 1
    assert got.shape == (n_out, len(ours), 3)
    i, k = _shared(len(ref), len(got), fps or FPS)
    assert len(i) >= len(ref) // 5
    e = 1e3 * np.linalg.norm(got[k] - ref[i], axis=-1)
    assert e.max() < MM, (rig, fps, e.max())
    text = path.read_text()
    assert f"Frame Time: {1.0 / (fps or FPS):.8f}" in text
    if rig == "mixamo":
        assert "ROOT mixamorig:Hips" in text and "Heel" not in text and "palm" not in text
        assert len(ours) == sk.J - 10  # no heels, no palm points, no hand backs


def test_rig_rest_is_a_t_pose(tmp_path, npz):
    """Zero rotations are a T-pose: arms out to the sides level with the shoulders, legs straight down,
    the spine up; in Mixamo's axes (y up, facing +z) the left arm points +x."""
    import bvhio

    for rig in animation.RIGS:
        lay = animation.rig_layout(rig)
        path = animation.write_rig_bvh(tmp_path / f"{rig}.bvh", npz["joints"], FPS, rig)
        off = {j.Name: np.array([j.Offset.x, j.Offset.y, j.Offset.z]) for j, _, _ in
               bvhio.readAsBvh(str(path)).Root.layout()}  # fmt: skip
        to_world = np.linalg.inv(lay["to_file"])
        d = {j: (to_world @ off[n]) / np.linalg.norm(to_world @ off[n]) for j, n in zip(lay["ours"], lay["names"]) if
             np.linalg.norm(off[n]) > 0}  # fmt: skip
        for side, out in (("l", -1.0), ("r", 1.0)):
            for j in ("elbow", "wrist"):
                np.testing.assert_allclose(d[f"{side}_{j}"], [out, 0, 0], atol=1e-6)
            assert d[f"{side}_middle_pip"] @ [out, 0, 0] > 0.95  # the fingers straight out along the arm
            np.testing.assert_allclose(d[f"{side}_knee"], [0, 0, -1], atol=1e-6)
            np.testing.assert_allclose(d[f"{side}_ankle"], [0, 0, -1], atol=1e-6)
        np.testing.assert_allclose(d["spine2"], [0, 0, 1], atol=1e-6)
        if rig == "mixamo":
            assert off["mixamorig:LeftForeArm"][0] > 0 and abs(off["mixamorig:LeftForeArm"][1]) < 1e-6


def test_root_in_place_takes_the_travel_off(take, tmp_path):
    """A take that travels (the world joints, not the anchored ones): in place, the pelvis stays over the
    origin at its own height and every joint keeps its place relative to it, within 1 mm."""
    from violin_lightning.models.rigid import fit_skeleton

    x = fit_skeleton(torch.from_numpy(take.model_tensor())[None].float(), "planted")[0].numpy()
    joints = geometry.from_model_tensor(x.astype(np.float64), take.violin.astype(np.float64))[0]
    joints = joints + np.linspace(0, 1, len(joints))[:, None, None] * np.array([0.5, -0.3, 0.0])  # a walk
    pel = sk.JOINT_INDEX["pelvis"]
    path = animation.write_rig_bvh(tmp_path / "p.bvh", joints, FPS, "mixamo", root="in_place")
    ours, got = animation.read_rig_bvh(path, "mixamo")
    np.testing.assert_allclose(got[:, ours.index("pelvis"), :2], 0.0, atol=1e-5)
    np.testing.assert_allclose(got[:, ours.index("pelvis"), 2], joints[:, pel, 2], atol=1e-5)
    ref = joints[:, [sk.JOINT_INDEX[j] for j in ours]]
    rel = ref - np.concatenate([ref[:, :1, :2], np.zeros((len(ref), 1, 1))], -1)
    assert 1e3 * np.linalg.norm(got - rel, axis=-1).max() < MM
    kept = animation.read_rig_bvh(animation.write_rig_bvh(tmp_path / "k.bvh", joints, FPS, "mixamo"), "mixamo")[1]
    assert 1e3 * np.linalg.norm(kept - ref, axis=-1).max() < MM


def test_mixamo_preset_reimports_through_the_shipped_map(npz, tmp_path):
    """The Mixamo file through the importer's BVH reader and ``conf/import/bvh_mixamo.yaml``: every joint the
    map takes one-to-one within 1 mm of the npz; the joints the map blends (heels, palm points, hand backs)
    are the map's estimate, as far off as its blends are from our skeleton."""
    from violin_lightning.data.importers.bvh import BvhMap, map_joints, read_bvh

    path = animation.write_rig_bvh(tmp_path / "mixamo.bvh", npz["joints"], FPS, "mixamo")
    bmap = BvhMap.load("bvh_mixamo")
    got = map_joints(bmap, read_bvh(path, bmap))
    lay = animation.rig_layout("mixamo")
    e = 1e3 * np.linalg.norm(got - npz["joints"], axis=-1)
    assert e[:, [sk.JOINT_INDEX[j] for j in lay["ours"]]].max() < MM
    dropped = [sk.JOINT_INDEX[j] for j in lay["dropped"]]
    assert sorted(lay["dropped"]) == sorted(["l_heel", "r_heel"] + [f"{s}_{p}" for s in "lr" for p in sk.PALM_MARKERS])
    assert e[:, dropped].min() > MM  # blends, not the joints: the policy docs/animation.md states
    j = sk.JOINT_INDEX  # the blends are of joints the file has
    want = 0.5 * got[:, j["l_wrist"]] + 0.25 * (got[:, j["l_middle_mcp"]] + got[:, j["l_ring_mcp"]])
    np.testing.assert_allclose(got[:, j["l_palm_centre"]], want, atol=1e-9)


@pytest.mark.parametrize("kind", ["c3d", "trc"])
def test_markers_round_trip_through_violin_import_within_1mm(kind, npz, take, tmp_path):
    """``motion.c3d`` / ``motion.trc``: ezc3d (or the TRC reader) reads the markers back, and
    ``violin-import`` gives the motion back: every joint within 1 mm, the palm points (which the marker map
    places by offsets measured on the synthetic hands) too, and the instruments' poses."""
    from violin_lightning.commands.import_recordings import main
    from violin_lightning.data.importers import markers as mk
    from violin_lightning.data.importers import synthetic_markers as sm
    from violin_lightning.data.take import Take

    paths = animation.write_markers(tmp_path / "rec", npz["joints"], npz["bow"], npz["violin"], FPS, take.audio,
                                    take.sample_rate, take.score.as_array(), (kind,))  # fmt: skip
    assert {p.name for p in paths.values()} == {f"motion.{kind}", "motion.wav", "motion.mid", "motion.json"}
    if kind == "c3d":
        pytest.importorskip("ezc3d")
        md = mk.read_c3d(paths["c3d"])
        assert md.labels == sm.marker_labels() and md.points.shape[:2] == (len(npz["joints"]), len(md.labels))
    args = [str(paths[kind]), "--out", str(tmp_path / "takes"), "--fps", str(FPS), "-q"]
    if kind == "trc":
        args += ["--up", "+y", "--offset-mocap", "0"]
    assert main(args) == 0
    imp = Take.load(tmp_path / "takes" / "motion")
    F = len(npz["joints"])
    assert imp.n_frames == F
    e = 1e3 * np.linalg.norm(imp.joints - npz["joints"], axis=-1)
    rest = [i for i in range(sk.J) if i not in PALM]
    assert e[:, rest].max() < MM and e[:, PALM].max() < MM, (e[:, rest].max(), e[:, PALM].max())
    for obj in ("violin", "bow"):
        assert 1e3 * np.abs(getattr(imp, obj)[:, 3] - npz[obj][:, 3]).max() < MM
        np.testing.assert_allclose(getattr(imp, obj)[:, :3], npz[obj][:, :3], atol=1e-4)


def test_generate_writes_the_formats_asked_for_and_the_default_is_unchanged(m_ckpt, tmp_path):
    from tests.tiny_models import write_audio
    from violin_lightning import generation

    audio = write_audio(tmp_path / "in.wav", 2.0)
    r = generation.generate(audio, m_ckpt, tmp_path / "d", steps=2, video=False, progress=False, guide="none")
    assert sorted(r["files"]) == ["motion.bvh", "motion.npz"]
    d = np.load(r["files"]["motion.npz"])
    again = export.write_bvh(tmp_path / "again.bvh", geometry.anchor_to_world(d["x_local"])[0], float(d["fps"]))
    assert r["files"]["motion.bvh"].read_bytes() == again.read_bytes()  # today's writer, as before
    r = generation.generate(audio, m_ckpt, tmp_path / "a", steps=2, video=False, progress=False, guide="none",
                            formats=["npz", "bvh", "c3d", "trc"], rig="mixamo", export_fps=60)  # fmt: skip
    assert {"motion.npz", "motion.bvh", "motion.c3d", "motion.trc", "motion.wav"} <= set(r["files"])
    fps = float(np.load(r["files"]["motion.npz"])["fps"])
    ours, got = animation.read_rig_bvh(r["files"]["motion.bvh"], "mixamo")
    joints = geometry.anchor_to_world(np.load(r["files"]["motion.npz"])["x_local"])[0]
    i, k = np.arange(len(joints)), np.arange(len(joints)) * int(60 // fps)
    e = 1e3 * np.linalg.norm(got[k] - joints[i][:, [sk.JOINT_INDEX[j] for j in ours]], axis=-1)
    assert e.max() < MM
    r = generation.generate(audio, m_ckpt, tmp_path / "n", steps=2, video=False, progress=False, guide="none",
                            formats="npz")  # fmt: skip
    assert sorted(r["files"]) == ["motion.npz"]
