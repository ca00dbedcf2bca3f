"""Take on disk: every bad input is refused with a TakeError naming the file; gaps, report, atomic save."""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data import take as take_mod
from violin_lightning.data.rest_pose import rest_pose_take
from violin_lightning.data.take import (
    AUDIO_FILE,
    LENGTH_TOLERANCE_S,
    META_FILE,
    MIDI_FILE,
    MOTION_FILE,
    TAKE_FILES,
    Take,
    TakeError,
    TakeWarning,
)


@pytest.fixture(scope="module")
def base_take() -> Take:
    return rest_pose_take(n_frames=60, fps=60, sample_rate=8000)


@pytest.fixture
def take_dir(tmp_path: Path, base_take: Take) -> Path:
    return base_take.save(tmp_path / "take")


def expect_error(directory: Path, file: str | None, match: str) -> TakeError:
    """Load must fail with a TakeError whose message names ``directory/file`` and matches ``match``."""
    with pytest.raises(TakeError) as info:
        Take.load(directory)
    target = directory / file if file else directory
    msg = str(info.value)
    assert str(target) in msg, msg
    assert info.value.path == target
    assert match.lower() in msg.lower(), msg
    return info.value


def rewrite_motion(d: Path, **changes) -> None:
    with np.load(d / MOTION_FILE) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(d / MOTION_FILE, **arrays)


def rewrite_meta(d: Path, **changes) -> None:
    meta = json.loads((d / META_FILE).read_text())
    for k, v in changes.items():
        if v is ...:
            meta.pop(k)
        else:
            meta[k] = v
    (d / META_FILE).write_text(json.dumps(meta))


# --- the good case -------------------------------------------------------------------------------


def test_round_trip(take_dir: Path, base_take: Take):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = Take.load(take_dir)
    np.testing.assert_allclose(t.joints, base_take.joints, atol=0)
    np.testing.assert_allclose(t.violin, base_take.violin, atol=0)
    np.testing.assert_allclose(t.bow, base_take.bow, atol=0)
    np.testing.assert_allclose(t.audio, base_take.audio, atol=1.0 / 32767)  # PCM_16
    assert (t.fps, t.sample_rate, t.performer, t.piece, t.name) == (60, 8000, "rest_pose", "open_a", "take")
    notes = t.score.as_array()
    assert notes.shape == (1, 4) and notes[0, 2] == 69  # (onset_s, offset_s, pitch, velocity)
    assert t.gaps() == []
    assert sorted(p.name for p in take_dir.iterdir()) == sorted(TAKE_FILES)


# --- directory and files ---------------------------------------------------------------------------


def test_missing_directory(tmp_path: Path):
    expect_error(tmp_path / "nope", None, "does not exist")


def test_directory_is_a_file(tmp_path: Path):
    (tmp_path / "f").write_text("x")
    expect_error(tmp_path / "f", None, "not a directory")


@pytest.mark.parametrize("name", TAKE_FILES)
def test_missing_file(take_dir: Path, name: str):
    (take_dir / name).unlink()
    expect_error(take_dir, name, "missing file")


# --- meta.json -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("content", ["{not json", "", "\xff\xfe garbage", "[1, 2]", '"a string"'])
def test_corrupt_meta(take_dir: Path, content: str):
    (take_dir / META_FILE).write_bytes(content.encode("latin-1"))
    expect_error(take_dir, META_FILE, "metadata")


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"performer": ...}, "lacks 'performer'"),
        ({"performer": ""}, "unknown performer"),
        ({"performer": "   "}, "unknown performer"),
        ({"performer": None}, "unknown performer"),
        ({"piece": ...}, "lacks 'piece'"),
        ({"fps": 59}, "unknown fps"),
        ({"fps": "60"}, "unknown fps"),
        ({"fps": True}, "unknown fps"),
        ({"fps": ...}, "lacks 'fps'"),
        ({"sample_rate": -8000}, "sample_rate"),
        ({"sample_rate": "fast"}, "sample_rate"),
        ({"format_version": 99}, "format_version"),
    ],
)
def test_bad_meta_values(take_dir: Path, changes: dict, match: str):
    rewrite_meta(take_dir, **changes)
    expect_error(take_dir, META_FILE, match)


def test_integral_float_fps_is_accepted(take_dir: Path):
    rewrite_meta(take_dir, fps=60.0)
    assert Take.load(take_dir).fps == 60


# --- motion.npz --------------------------------------------------------------------------------------------


def test_corrupt_npz(take_dir: Path):
    data = (take_dir / MOTION_FILE).read_bytes()
    (take_dir / MOTION_FILE).write_bytes(data[: len(data) // 2])  # truncated zip
    expect_error(take_dir, MOTION_FILE, "corrupt motion file")


def test_garbage_npz(take_dir: Path):
    (take_dir / MOTION_FILE).write_bytes(b"definitely not a zip archive" * 10)
    expect_error(take_dir, MOTION_FILE, "corrupt motion file")


def test_npy_instead_of_npz(take_dir: Path):
    with open(take_dir / MOTION_FILE, "wb") as f:
        np.save(f, np.zeros((3, sk.J, 3)))
    expect_error(take_dir, MOTION_FILE, "not an .npz")


def test_pickled_array_refused(take_dir: Path):
    rewrite_motion(take_dir, joints=np.array([{"a": 1}], dtype=object))
    expect_error(take_dir, MOTION_FILE, "corrupt motion file")


@pytest.mark.parametrize("key", ["joints", "violin", "bow", "fps"])
def test_missing_array(take_dir: Path, key: str):
    rewrite_motion(take_dir, **{key: None})
    expect_error(take_dir, MOTION_FILE, f"missing array(s) {key}")


@pytest.mark.parametrize(
    "key, shape, match",
    [
        ("joints", (60, sk.J - 1, 3), "joints has shape"),
        ("joints", (60, sk.J * 3), "joints has shape"),
        ("joints", (0, sk.J, 3), "no frames"),
        ("violin", (60, 3, 3), "violin has shape"),
        ("bow", (59, 4, 3), "bow has 59 frames"),
    ],
)
def test_wrong_shapes(take_dir: Path, key: str, shape: tuple, match: str):
    a = np.zeros(shape, np.float32)
    if key in ("violin", "bow") and shape[1:] == (4, 3):
        a[:, :3] = np.eye(3)
    rewrite_motion(take_dir, **{key: a})
    expect_error(take_dir, MOTION_FILE, match)


def test_string_dtype_refused(take_dir: Path):
    rewrite_motion(take_dir, joints=np.full((60, sk.J, 3), "x"))
    expect_error(take_dir, MOTION_FILE, "dtype")


def test_fps_disagreement(take_dir: Path):
    rewrite_motion(take_dir, fps=np.int64(30))
    expect_error(take_dir, MOTION_FILE, "disagrees with meta.json fps")


@pytest.mark.parametrize("key", ["joints", "violin", "bow"])
def test_inf_refused(take_dir: Path, base_take: Take, key: str):
    a = getattr(base_take, key).copy()
    a[17, 1, 2] = np.inf
    rewrite_motion(take_dir, **{key: a})
    err = expect_error(take_dir, MOTION_FILE, "inf")
    assert "frame 17" in str(err)


# --- rotations ------------------------------------------------------------------------------------------------


def _stretch(pose: np.ndarray, frame: int, dev: float) -> np.ndarray:
    """Stretch frame ``frame``'s rotation along its first axis so that max |R − polar(R)| = dev."""
    pose = pose.astype(np.float64).copy()
    R = pose[frame, :3, :]
    e = dev / np.abs(R[:, 0]).max()
    R[:, 0] *= 1 + e
    return pose


@pytest.mark.parametrize("key", ["violin", "bow"])
def test_rotation_far_from_orthonormal_refused(take_dir: Path, base_take: Take, key: str):
    rewrite_motion(take_dir, **{key: _stretch(getattr(base_take, key), 23, 0.08)})
    err = expect_error(take_dir, MOTION_FILE, f"{key} rotation")
    assert "refused" in str(err) and "frame 23" in str(err)


@pytest.mark.parametrize("key", ["violin", "bow"])
def test_reflection_refused(take_dir: Path, base_take: Take, key: str):
    a = getattr(base_take, key).copy()
    a[5, :3, 2] *= -1  # det -1, still orthonormal
    rewrite_motion(take_dir, **{key: a})
    err = expect_error(take_dir, MOTION_FILE, "reflection")
    assert "frame 5" in str(err)


def test_rotation_slightly_off_warns_and_is_repaired(take_dir: Path, base_take: Take):
    rewrite_motion(take_dir, bow=_stretch(base_take.bow, 40, 0.01).astype(np.float32))
    with pytest.warns(TakeWarning) as rec:
        t = Take.load(take_dir)
    assert any(str(take_dir / MOTION_FILE) in str(w.message) for w in rec)
    R = t.bow[40, :3, :].astype(np.float64)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(t.bow[40], base_take.bow[40], atol=1e-6)  # the polar factor is the original


def test_rotation_within_silent_tolerance_no_warning(take_dir: Path, base_take: Take):
    rewrite_motion(take_dir, violin=_stretch(base_take.violin, 3, 5e-4).astype(np.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = Take.load(take_dir)
    assert geometry.rotation_deviation(t.violin[3, :3, :].astype(np.float64)) < 1e-6


# --- gaps and report --------------------------------------------------------------------------------------------


def test_nan_gaps_allowed_and_reported(take_dir: Path, base_take: Take):
    joints = base_take.joints.copy()
    joints[10:15, sk.JOINT_INDEX["r_wrist"]] = np.nan
    bow = base_take.bow.copy()
    bow[30] = np.nan
    violin = base_take.violin.copy()
    violin[59, 0, 0] = np.nan  # one NaN entry is a gap too
    rewrite_motion(take_dir, joints=joints, bow=bow, violin=violin)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = Take.load(take_dir)
    assert t.gaps() == [(10, 15), (30, 31), (59, 60)]
    rep = t.report()
    assert "3 runs, 7 frames" in rep
    assert "longest 5 frames" in rep
    assert "joints/violin/bow" in rep
    assert "10-14, 30, 59" in rep
    assert "60 frames at 60 fps = 1.000 s" in rep
    assert np.isnan(t.model_tensor()[30]).any()


def test_report_without_gaps(base_take: Take):
    rep = base_take.report()
    assert "gaps: none" in rep and "1 notes" in rep and "8000 Hz" in rep


# --- audio ------------------------------------------------------------------------------------------------------


def test_corrupt_wav(take_dir: Path):
    (take_dir / AUDIO_FILE).write_bytes(b"RIFF\x00\x00\x00\x00WAVEjunkjunk")
    expect_error(take_dir, AUDIO_FILE, "unreadable audio")


def test_zero_byte_wav(take_dir: Path):
    (take_dir / AUDIO_FILE).write_bytes(b"")
    expect_error(take_dir, AUDIO_FILE, "unreadable audio")


def test_empty_wav(take_dir: Path):
    sf.write(take_dir / AUDIO_FILE, np.zeros(0, np.float32), 8000, subtype="PCM_16")
    expect_error(take_dir, AUDIO_FILE, "no samples")


def test_non_finite_audio(take_dir: Path, base_take: Take):
    a = base_take.audio.copy()
    a[100] = np.nan
    sf.write(take_dir / AUDIO_FILE, a, 8000, subtype="FLOAT")
    expect_error(take_dir, AUDIO_FILE, "non-finite")


def test_sample_rate_disagreement(take_dir: Path, base_take: Take):
    sf.write(take_dir / AUDIO_FILE, base_take.audio, 16000, subtype="PCM_16")
    expect_error(take_dir, AUDIO_FILE, "disagrees with meta.json sample_rate")


def test_stereo_is_downmixed(take_dir: Path, base_take: Take):
    stereo = np.stack([base_take.audio, np.zeros_like(base_take.audio)], -1)
    sf.write(take_dir / AUDIO_FILE, stereo, 8000, subtype="FLOAT")
    t = Take.load(take_dir)
    np.testing.assert_allclose(t.audio, 0.5 * base_take.audio, atol=1e-7)


@pytest.mark.parametrize("delta_s, ok", [(-2 * LENGTH_TOLERANCE_S, False), (2 * LENGTH_TOLERANCE_S, False),
                                         (-0.5 * LENGTH_TOLERANCE_S, True),
                                         (0.5 * LENGTH_TOLERANCE_S, True)])  # fmt: skip
def test_length_tolerance(take_dir: Path, base_take: Take, delta_s: float, ok: bool):
    n = len(base_take.audio) + int(round(delta_s * 8000))
    sf.write(take_dir / AUDIO_FILE, np.zeros(n, np.float32), 8000, subtype="PCM_16")
    if ok:
        assert Take.load(take_dir).audio.shape == (n,)
    else:
        err = expect_error(take_dir, AUDIO_FILE, "but motion lasts 1.000 s")
        assert f"audio lasts {n / 8000:.3f} s" in str(err)


# --- MIDI ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("content", [b"garbage bytes, not MIDI", b"MThd\x00\x00\x00\x06\x00\x01", b""])
def test_corrupt_midi(take_dir: Path, content: bytes):
    (take_dir / MIDI_FILE).write_bytes(content)
    expect_error(take_dir, MIDI_FILE, "corrupt MIDI")


def test_truncated_midi(take_dir: Path):
    data = (take_dir / MIDI_FILE).read_bytes()
    (take_dir / MIDI_FILE).write_bytes(data[: len(data) - 6])
    expect_error(take_dir, MIDI_FILE, "corrupt MIDI")


def test_midi_longer_than_motion(tmp_path: Path, base_take: Take):
    import copy

    t = copy.deepcopy(base_take)
    t.midi.instruments[0].notes[0].end = 5.0
    d = t.save(tmp_path / "long_midi")
    expect_error(d, MIDI_FILE, "after the motion ends")


# --- atomic save
# -------------------------------------------------------------------------------------------------------


def _boom(*args, **kwargs):
    raise RuntimeError("disk full (simulated)")


def test_save_failure_leaves_nothing(tmp_path: Path, base_take: Take, monkeypatch):
    monkeypatch.setattr(take_mod.sf, "write", _boom)  # fails after motion.npz is written
    with pytest.raises(RuntimeError, match="simulated"):
        base_take.save(tmp_path / "t")
    assert list(tmp_path.iterdir()) == []


def test_failed_overwrite_keeps_old_take(tmp_path: Path, base_take: Take, monkeypatch):
    d = base_take.save(tmp_path / "t")
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    monkeypatch.setattr(take_mod.json, "dumps", _boom)  # fails at the last file
    with pytest.raises(RuntimeError):
        base_take.save(d, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["t"]
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before


def test_failed_swap_restores_old_take(tmp_path: Path, base_take: Take, monkeypatch):
    """A failure in the final rename (after the old take was moved aside) puts the old take back."""
    d = base_take.save(tmp_path / "t")
    real_rename = Path.rename

    def rename(self, target):
        if str(self).endswith(".tmp"):
            raise OSError("rename failed (simulated)")
        return real_rename(self, target)

    monkeypatch.setattr(Path, "rename", rename)
    with pytest.raises(OSError, match="simulated"):
        base_take.save(d, overwrite=True)
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["t"]
    Take.load(d)


def test_overwrite(tmp_path: Path, base_take: Take):
    d = base_take.save(tmp_path / "t")
    with pytest.raises(TakeError, match="already exists"):
        base_take.save(d)
    import copy

    t2 = copy.deepcopy(base_take)
    t2.performer = "someone_else"
    t2.save(d, overwrite=True)
    assert Take.load(d).performer == "someone_else"
    assert [p.name for p in tmp_path.iterdir()] == ["t"]


def test_save_refuses_bad_arrays(tmp_path: Path, base_take: Take):
    import copy

    t = copy.deepcopy(base_take)
    t.joints = t.joints[:, :10]
    with pytest.raises(TakeError, match="cannot save: joints"):
        t.save(tmp_path / "bad")
    assert list(tmp_path.iterdir()) == []


def test_load_is_fast(tmp_path: Path):
    """A 3-minute take at 60 fps loads well under a second (generous bound; shared CPUs are noisy)."""
    t = rest_pose_take(n_frames=60 * 180, fps=60, sample_rate=24000)
    d = t.save(tmp_path / "long")
    Take.load(d)  # warm the file cache
    t0 = time.perf_counter()
    loaded = Take.load(d)
    dt = time.perf_counter() - t0
    assert loaded.n_frames == 10800
    assert dt < 1.5, f"loading a 3-minute take took {dt:.3f} s"


# --- the rest-pose fixture itself ------------------------------------------------------------------------------


def test_rest_pose_plays_the_a_string():
    """The fixture's bow touches the A string 30 mm from the bridge around the middle of the hair, and
    the left fingertips hover just above the A string (checked with instrument.py's geometry)."""
    from violin_lightning import instrument as ins

    t = rest_pose_take(n_frames=60, fps=60)
    x = t.model_tensor().astype(np.float64)
    R, tb = x[:, sk.BOW_R_ROWS], x[:, sk.BOW_T_ROW]
    dist, a, beta = ins.hair_string_geometry(R, tb)
    np.testing.assert_allclose(dist[:, 2], 0.0, atol=1e-5)
    np.testing.assert_allclose(beta[:, 2], 0.030, atol=1e-5)
    np.testing.assert_allclose(a[:, 2], 0.325 - 0.05 * np.cos(np.pi * np.arange(60) / 60), atol=1e-5)
    np.testing.assert_allclose(np.degrees(ins.bow_inclination(R)), ins.STRING_INCLINATION_DEG[2], atol=1e-3)
    B, N = ins.string_endpoints()
    u = (B[2] - N[2]) / np.linalg.norm(B[2] - N[2])
    tips = x[:, list(sk.FINGERTIPS_LEFT)]
    w = tips - N[2]
    off = w - (w @ u)[..., None] * u
    np.testing.assert_allclose(np.linalg.norm(off, axis=-1), 0.008, atol=1e-4)  # 8 mm above the string
    # The oracle reads the motion as the MIDI: one A4 (open A string) over the take.
    res = ins.decode(x, 60.0)
    assert (res.string == 2).all() and res.contact.all()
    assert res.notes.shape[0] == 1 and res.notes[0, 2] == 69 and res.notes[0, 0] < 0.05
    assert (res.bow_velocity[1:-1] > 0).all()  # a down-bow
    # Bone lengths are constant over the take (a rigid skeleton).
    j = t.joints.astype(np.float64)
    lengths = np.linalg.norm(j[:, [c for _, c in sk.BONES]] - j[:, [p for p, _ in sk.BONES]], axis=-1)
    assert np.ptp(lengths, axis=0).max() < 2e-3
    assert (lengths > 0.005).all() and (lengths < 0.6).all()
