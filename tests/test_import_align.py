"""The importer, part 2: audio-MIDI-mocap clocks, BVH skeletons in.

Offsets are planted by the synthetic recording writer (``synthetic_markers.Clocks``) and compared
with what the importer recovers; BVH joints are compared with the forward kinematics of the file.
The 2- and 10-minute versions are in ``test_import_slow.py``.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from tests._pins import RECORD, assert_pinned, mismatches
from violin_lightning import export
from violin_lightning import skeleton as sk
from violin_lightning.data.importers import synthetic_markers as sm
from violin_lightning.data.importers.recording import ImportOptions, import_recording
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.synthetic import synthesize_take
from violin_lightning.data.take import Take
from violin_lightning.errors import RecordingError, RecordingWarning

pytest.importorskip("ezc3d")
pytest.importorskip("bvhio")

FRAME = 1.0 / 60.0


@pytest.fixture(scope="module")
def take40() -> Take:
    return synthesize_take(generate_melody(77, 40.0, name="m77"), 1, 77, fps=60)


def _planted(tmp_path, take, mocap, midi, **kw):
    ck = sm.Clocks(audio_lead_s=kw.pop("lead", 2.5), audio_tail_s=2.5, mocap_offset_s=mocap, midi_offset_s=midi, **kw)
    paths, _ = sm.write_recording(take, tmp_path / "rec", clocks=ck, seed=3)
    return paths, ck


def test_planted_offsets_are_recovered_by_correlation(tmp_path, take40):
    """No sync event: MIDI onsets and bow changes are matched with the audio's onsets."""
    paths, ck = _planted(tmp_path, take40, mocap=-1.37, midi=1.62, timecode=False)
    res = import_recording(paths["c3d"], tmp_path / "out")
    al = res.report["alignment"]
    assert al["mocap"]["method"] == "correlation" and al["midi"]["method"] == "correlation"
    assert abs(al["mocap"]["offset_s"] - ck.mocap_offset_s) < FRAME
    assert abs(al["midi"]["offset_s"] - ck.midi_offset_s) < FRAME
    assert not al["mocap"]["low_confidence"] and not al["midi"]["low_confidence"]
    # Stored in meta.json, and the take is written aligned: it starts where the mocap starts in the audio.
    meta = json.loads((res.take_dir / "meta.json").read_text())
    assert meta["extra"]["import"]["alignment"]["mocap"]["offset_s"] == al["mocap"]["offset_s"]
    imp = Take.load(res.take_dir)
    t0 = al["take_start_in_audio_s"]
    assert t0 == pytest.approx(0.0, abs=1e-9)  # the mocap started before the audio
    # The take's motion is the original at take time tau = t_audio - lead (within the alignment error).
    tau = t0 + np.arange(imp.n_frames) * FRAME - ck.audio_lead_s
    inside = (tau > 0.5) & (tau < take40.duration - 0.5)
    from violin_lightning.data.importers.processing import sample_at

    orig = sample_at(take40.joints.astype(np.float64), tau[inside] * 60.0)
    err = np.nanmean(np.linalg.norm(imp.joints[inside] - orig, axis=-1)) * 1e3
    assert err < 4.0  # 1 mm noise plus a few milliseconds of misalignment on moving joints
    # The audio is the audio file's, cut at the take's start.
    import soundfile as sf

    y, _ = sf.read(paths["audio"], dtype="float32")
    np.testing.assert_array_equal(imp.audio, y[: len(imp.audio)])


def test_sync_by_timecode_and_by_clap(tmp_path, take40):
    paths, ck = _planted(tmp_path / "tc", take40, mocap=0.73, midi=-0.41, timecode=True)
    al = import_recording(paths["c3d"], tmp_path / "out", ImportOptions(name="tc")).report["alignment"]
    assert al["mocap"]["method"] == "timecode"
    assert abs(al["mocap"]["offset_s"] - ck.mocap_offset_s) < 1e-3
    paths, ck = _planted(tmp_path / "clap", take40, mocap=-1.12, midi=0.25, timecode=False, clap=True, lead=3.0)
    al = import_recording(paths["c3d"], tmp_path / "out", ImportOptions(name="clap")).report["alignment"]
    assert al["mocap"]["method"] == "clap"
    assert abs(al["mocap"]["offset_s"] - ck.mocap_offset_s) < 2e-3
    assert al["mocap"]["clap_distance_mm"] < 5


def test_low_confidence_warns_and_offsets_override(tmp_path, take40):
    paths, ck = _planted(tmp_path, take40, mocap=0.0, midi=0.5, timecode=True)
    # A MIDI whose notes have nothing to do with the audio: its fit has no clear peak.
    import pretty_midi

    rng = np.random.default_rng(0)
    pm = pretty_midi.PrettyMIDI()
    inst = pretty_midi.Instrument(program=40)
    for t in np.sort(rng.uniform(3, 38, 20)):
        inst.notes.append(pretty_midi.Note(velocity=80, pitch=int(rng.integers(60, 80)), start=t, end=t + 0.2))
    pm.instruments.append(inst)
    pm.write(str(paths["midi"]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingWarning)
        res = import_recording(paths["c3d"], tmp_path / "out")
    msgs = [str(w.message) for w in caught if issubclass(w.category, RecordingWarning)]
    assert any(str(res.take_dir) in m and "low-confidence midi" in m and "--offset-midi" in m for m in msgs)
    assert res.report["alignment"]["midi"]["low_confidence"]
    # The user's offset wins, and says so.
    res = import_recording(paths["c3d"], tmp_path / "out",
                           ImportOptions(overwrite=True, offset_midi=0.5, drift_midi_ppm=100))
    m = res.report["alignment"]["midi"]
    assert m["method"] == "override" and m["offset_s"] == 0.5 and m["drift_ppm"] == 100.0
    notes = Take.load(res.take_dir).midi.instruments[0].notes
    first = min(inst.notes, key=lambda n: n.start)
    assert min(n.start for n in notes) == pytest.approx(0.5 + first.start * (1 + 1e-4), abs=2e-3)


# --- bad input --------------------------------------------------------------------------------------


def _error(path, tmp_path, **kw) -> str:
    out = tmp_path / "out_err"
    with pytest.raises(RecordingError) as e:
        import_recording(path, out, ImportOptions(**kw))
    assert not out.exists() or list(out.iterdir()) == []
    return str(e.value)


def test_error_midi_with_no_notes_in_the_audio_span(tmp_path, take40):
    paths, _ = _planted(tmp_path, take40, mocap=0.0, midi=0.0)
    pm = sm._midi_on_clock(take40.midi, 0.0, -600.0, 0.0)  # every note 10 minutes late
    pm.write(str(paths["midi"]))
    msg = _error(paths["c3d"], tmp_path)
    assert str(paths["midi"]) in msg and "no notes in the audio's span" in msg and "--offset-midi" in msg


def test_error_durations_beyond_the_search_range(tmp_path, take40):
    ck = sm.Clocks(audio_lead_s=15.0, audio_tail_s=15.0, mocap_offset_s=15.0, midi_offset_s=0.0)
    paths, _ = sm.write_recording(take40, tmp_path / "rec", clocks=ck, occluded_fraction=0.0)
    msg = _error(paths["c3d"], tmp_path)
    assert str(paths["c3d"]) in msg and paths["audio"].name in msg and "search range" in msg and "--max-offset-s" in msg
    # A wider range imports it.
    res = import_recording(paths["c3d"], tmp_path / "out", ImportOptions(max_offset_s=30.0))
    assert abs(res.report["alignment"]["mocap"]["offset_s"] - 15.0) < FRAME


def test_error_bvh_without_the_maps_joints_and_with_frame_time_0(tmp_path):
    take = synthesize_take(generate_melody(5, 8.0, name="b5"), 0, 5, fps=60)
    paths = sm.write_bvh_recording(take, tmp_path / "rec", noise_mm=0.0)
    bvh = paths["bvh"]
    text = bvh.read_text()
    bad = bvh.with_name("renamed.bvh")
    bad.write_text(text.replace("JOINT l_index_tip", "JOINT LeftHandIndex4"))
    for k in ("audio", "midi", "sidecar", "static", "instruments"):
        src = paths[k]
        (bad.parent / src.name.replace(bvh.stem, "renamed")).write_bytes(src.read_bytes())
    msg = _error(bad, tmp_path)
    assert str(bad) in msg and "'l_index_tip'" in msg and "bvh_violin_lightning.yaml" in msg
    zero = bvh.with_name("zero.bvh")
    zero.write_text(text.replace("Frame Time: 0.01666667", "Frame Time: 0"))
    msg = _error(zero, tmp_path, audio=paths["audio"], midi=paths["midi"], instruments=paths["instruments"])
    assert str(zero) in msg and "Frame Time" in msg and "> 0" in msg


# --- BVH in ------------------------------------------------------------------------------------------


def _encoded(joints_world: np.ndarray, names=sk.JOINTS, parents=sk.PARENT_INDEX) -> np.ndarray:
    """The positions a BVH written by ``export.write_bvh`` encodes: the exporter's own solve and
    forward kinematics (independent of bvhio, which the importer reads with)."""
    X = np.asarray(joints_world, np.float64) @ export.WORLD_TO_BVH.T
    rest = export.default_rest(list(names))
    rest = None if rest is None else rest @ export.WORLD_TO_BVH.T
    off, loc, root = export.solve_bvh(X, list(parents), rest)
    return export.forward_kinematics(off, loc, root, list(parents)) @ export.WORLD_TO_BVH


def test_bvh_from_our_exporter_imports_within_1mm_of_what_it_encodes(tmp_path):
    take = synthesize_take(generate_melody(6, 10.0, name="b6"), 4, 6, fps=60)
    paths = sm.write_bvh_recording(take, tmp_path / "rec", noise_mm=1.0)
    res = import_recording(paths["bvh"], tmp_path / "out")
    imp = Take.load(res.take_dir)
    assert res.report["alignment"]["mocap"]["method"] == "timecode"
    ref = _encoded(take.joints)[: imp.n_frames]
    e = np.linalg.norm(imp.joints - ref, axis=-1) * 1e3
    assert e.max() < 1.0 and e.mean() < 0.05  # the file's 6 decimals
    hands = list(sk.LEFT_HAND_ROWS) + list(sk.RIGHT_HAND_ROWS)
    assert e[:, hands].max() < 1.0
    # The exporter fixes bone lengths, so the file is not the take: a few millimetres from it.
    assert np.linalg.norm(imp.joints - take.joints[: imp.n_frames], axis=-1).mean() * 1e3 > 1.0
    assert imp.violin.shape == (imp.n_frames, 4, 3) and np.isfinite(imp.violin).all()


def test_bvh_mixamo_map(tmp_path):
    """A Mixamo-named skeleton (centimetres, facing +z), written by our exporter: every joint the
    map takes one-to-one lands within 1 mm of the file's forward kinematics."""
    import yaml

    from violin_lightning.data.importers.bvh import BvhMap, map_joints, read_bvh

    bmap = BvhMap.load("bvh_mixamo")
    raw = yaml.safe_load(bmap.path.read_text())["joints"]
    direct = {ours: v for ours, v in raw.items() if isinstance(v, str)}
    ours = [j for j in sk.JOINTS if j in direct]
    names = [bmap.prefix + direct[j] for j in ours]
    parents = []
    for j in ours:  # our hierarchy restricted to the directly mapped joints
        p = sk.PARENTS[j]
        while p is not None and p not in direct:
            p = sk.PARENTS[p]
        parents.append(-1 if p is None else ours.index(p))
    take = synthesize_take(generate_melody(8, 4.0, name="mx"), 2, 8, fps=60)
    J = take.joints[:, [sk.JOINT_INDEX[j] for j in ours]].astype(np.float64)
    # Mixamo's axes: y up, the character facing +z, centimetres. World (x, y, z) -> (-x, z, y) * 100.
    A = np.array([[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]])
    Jm = (J * 100.0) @ A.T @ export.WORLD_TO_BVH  # write_bvh applies WORLD_TO_BVH itself
    path = export.write_bvh(tmp_path / "mixamo.bvh", Jm, 60.0, names=names, parents=parents, rest=Jm[0])
    data = read_bvh(path, bmap)
    got = map_joints(bmap, data)
    ref = _encoded(Jm, names, parents) @ export.WORLD_TO_BVH.T @ A / 100.0  # back to our world, metres
    e = np.linalg.norm(got[:, [sk.JOINT_INDEX[j] for j in ours]] - ref, axis=-1) * 1e3
    assert e.max() < 1.0
    # The blends (heels, palm points) are made of those joints.
    lp = got[:, sk.JOINT_INDEX["l_palm_centre"]]
    j = sk.JOINT_INDEX
    want = 0.5 * got[:, j["l_wrist"]] + 0.25 * (got[:, j["l_middle_mcp"]] + got[:, j["l_ring_mcp"]])
    np.testing.assert_allclose(lp, want, atol=1e-9)


#: Float32 rounding steps of the importer's pinned values (float32 audio and markers through onset
#: envelopes, correlations and rigid fits): the tolerance of their pins (tests/_pins.py).
IMPORT_DEPTH = 64


def _clock_fit(seed: int = 5):
    """``fit_clock`` over 120 s of clicks on a clock 0.8 s ahead and 1000 ppm fast (seven correlation windows)."""
    from violin_lightning.data.importers import align

    rng = np.random.default_rng(seed)
    sr = 12000
    events = np.sort(rng.uniform(1, 118, 260))
    y = 1e-4 * rng.standard_normal(int(125 * sr)).astype(np.float32)
    for e in 0.8 + (1 + 1e-3) * events:
        i = int(e * sr)
        y[i : i + 200] += (0.5 * rng.standard_normal(200) * np.exp(-np.arange(200) / 30)).astype(np.float32)
    env, rate = align.onset_envelope(y, sr)
    return align.fit_clock("mocap", env, rate, events, (0.0, 120.0), 5.0)


def _clock_pin(fit) -> dict:
    return {"offset_s": float(fit.offset_s), "drift": float(fit.drift), "method": fit.method,
            "drift_method": fit.drift_method, "windows": int(fit.details["windows"]),
            "inliers": int(fit.details["inliers"])}  # fmt: skip


def test_a_drifting_clock_is_fitted_as_recorded():
    """The drift is recovered within 1 %, and the fit is the one recorded for this input: its offset and
    drift within float32's rounding (tests/pins/importer.json), its methods and counts exactly."""
    fit = _clock_fit()
    assert abs(fit.drift - 1e-3) < 1e-5
    assert (fit.method, fit.drift_method, fit.confidence, fit.low_confidence) == ("correlation", "windows", 1.0, False)
    assert fit.details == pytest.approx({"peak_r": 0.596, "margin": 0.866, "matched": 0.969, "windows": 7, "inliers": 7,
                                         "residual_ms": 1.03, "drift_se_ppm": 13.0, "drift_significant": True,
                                         "drift_fitted_ppm": 995.9}, abs=0.051)  # fmt: skip
    assert_pinned("importer", "drifting_clock", _clock_pin(fit), IMPORT_DEPTH)


@pytest.mark.skipif(RECORD, reason="recording pins")
@pytest.mark.parametrize("mutation", ["seed + 1", "ENV_RATE_HZ x 1.0001"])
def test_the_clock_pin_fails_on_a_seed_or_a_constant_changed(monkeypatch, mutation):
    """The clicks' seed + 1, or the onset envelope's rate x 1.0001, moves the fit beyond the tolerance."""
    from violin_lightning.data.importers import align

    if mutation != "seed + 1":
        monkeypatch.setattr(align, "ENV_RATE_HZ", align.ENV_RATE_HZ * 1.0001)
    fit = _clock_fit(6 if mutation == "seed + 1" else 5)
    bad = mismatches("importer", "drifting_clock", _clock_pin(fit), IMPORT_DEPTH, record=False)
    assert any(b.startswith(("offset_s", "drift:")) for b in bad), bad


def _clapped(tmp_path, take, seed: int = 3) -> tuple[dict, dict]:
    """A recording with a clap, its mocap 1.12 s behind the audio and its MIDI 0.25 s ahead, written with
    marker noise ``seed`` and imported: (the pin entries, the import's report)."""
    import soundfile as sf

    from violin_lightning.data.importers import markers as mk

    ck = sm.Clocks(audio_lead_s=3.0, audio_tail_s=2.5, mocap_offset_s=-1.12, midi_offset_s=0.25, timecode=False,
                   clap=True)  # fmt: skip
    paths, _ = sm.write_recording(take, tmp_path / "rec", clocks=ck, seed=seed)
    md = mk.read_c3d(paths["c3d"])
    audio, _ = sf.read(paths["audio"], dtype="float32")
    res = import_recording(paths["c3d"], tmp_path / "out")
    t = res.take
    notes = t.midi.instruments[0].notes
    al = res.report["alignment"]
    pin = {"c3d_points": md.points, "c3d_labels": ",".join(md.labels), "audio_written": audio, "joints": t.joints,
           "violin": t.violin, "bow": t.bow, "audio": t.audio, "n_frames": int(t.n_frames),
           "note_pitch": np.array([n.pitch for n in notes], np.int64),
           "note_times": np.array([(n.start, n.end) for n in notes], np.float64),
           "mocap_method": al["mocap"]["method"], "mocap_offset_s": float(al["mocap"]["offset_s"]),
           "midi_method": al["midi"]["method"], "midi_offset_s": float(al["midi"]["offset_s"]),
           "gap_frames_filled": int(res.report["marker_gap_frames_filled"]),
           "take_gap_frames": int(res.report["take_gaps"]["frames"])}  # fmt: skip
    return pin, res.report


def test_a_clapped_recording_is_written_and_imported_as_recorded(tmp_path, take40):
    """The files written and the take imported from them are the ones recorded (tests/pins/importer.json):
    every array by its fingerprint within float32's rounding, the counts, labels and methods exactly."""
    pin, report = _clapped(tmp_path, take40)
    assert pin["c3d_labels"].split(",")[-2:] == ["CLAP", "CLAPB"] and pin["c3d_points"].shape == (2808, 94, 3)
    assert len(pin["audio_written"]) == 1126400 and pin["n_frames"] == 2740 and len(pin["note_pitch"]) == 95
    al = report["alignment"]
    assert (al["mocap"]["method"], al["mocap"]["offset_s"], al["midi"]["method"]) == ("clap",
            pytest.approx(-1.12, abs=2e-3),
                                                                                       "correlation")  # fmt: skip
    assert al["midi"]["offset_s"] == pytest.approx(0.25, abs=0.01)
    assert (al["take_start_in_audio_s"], al["take_seconds"]) == (0.0, pytest.approx(45.6667, abs=1e-4))
    rigid = {k: v["rms_mm"] for k, v in report["rigid"].items()}
    assert rigid == {"violin": pytest.approx({"median": 0.603, "p95": 0.864, "max": 1.139}, abs=0.0011),
                     "bow": pytest.approx({"median": 0.538, "p95": 0.824, "max": 1.179}, abs=0.0011)}  # fmt: skip
    assert_pinned("importer", "clapped_recording", pin, IMPORT_DEPTH)


@pytest.mark.skipif(RECORD, reason="recording pins")
def test_the_recording_pin_fails_on_a_seed_changed(tmp_path, take40):
    """The marker noise's seed + 1 moves the written markers, the fitted poses and the joints beyond the tolerance."""
    pin, _ = _clapped(tmp_path, take40, seed=4)
    bad = mismatches("importer", "clapped_recording", pin, IMPORT_DEPTH, record=False)
    for name in ("c3d_points", "violin", "bow", "joints"):
        assert any(b.startswith(f"{name}.") for b in bad), (name, bad)
