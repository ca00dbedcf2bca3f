"""The synthetic violinist (data/synthetic/) and the oracle (instrument.decode) on its takes."""

from __future__ import annotations

import mir_eval
import numpy as np
import pytest

from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk
from violin_lightning.data import synthetic as syn
from violin_lightning.data.score import Note, Score
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.take import Take

#: The fixed list of generated melodies the oracle is held to.
MELODY_SEEDS = (0, 1, 2, 3, 4, 5)
MELODY_SECONDS = 20.0


def note_f1(ref: np.ndarray, est: np.ndarray) -> float:
    if len(est) == 0:
        return 0.0
    return mir_eval.transcription.precision_recall_f1_overlap(
        ref[:, :2], mir_eval.util.midi_to_hz(ref[:, 2]), est[:, :2], mir_eval.util.midi_to_hz(est[:, 2]),
        onset_tolerance=0.05, offset_ratio=None,
    )[2]  # fmt: skip


@pytest.fixture(scope="module")
def melody_takes() -> list[Take]:
    return [
        syn.synthesize_take(generate_melody(s, MELODY_SECONDS), s % 6, s, audio="silent") for s in MELODY_SEEDS
    ]


def _detache_score() -> Score:
    """Separate bows (no slurs) on all four strings, stopped and open, no vibrato (notes < 0.3 s)."""
    pitches = [55, 57, 59, 60, 62, 64, 66, 67, 69, 71, 73, 74, 76, 78, 80, 81, 83, 79, 72, 65, 58]
    return Score([Note(p, 0.25 * i, 0.25 * i + 0.24, 70 + (i % 5) * 8) for i, p in enumerate(pitches)], "detache")


# --- takes ------------------------------------------------------------------------------------


def test_take_is_valid_and_in_world_coordinates(tmp_path):
    take = syn.synthesize_take(_detache_score(), 2, 7, sample_rate=24000)
    assert take.performer == "p2" and take.piece == "detache" and take.source == "synthetic"
    assert take.joints.shape == (take.n_frames, sk.J, 3) and np.isfinite(take.joints).all()
    # World: the performer stands on the floor (z up), head above 1.4 m.
    assert take.joints[:, sk.JOINT_INDEX["l_toe"], 2].max() < 0.1
    assert take.joints[:, sk.JOINT_INDEX["head"], 2].min() > 1.4
    assert abs(len(take.audio) / take.sample_rate - take.duration) < 0.05
    assert np.abs(take.audio).max() > 0.01
    loaded = Take.load(take.save(tmp_path / "t"))
    np.testing.assert_allclose(loaded.model_tensor(), take.model_tensor(), atol=1e-5)
    assert len(loaded.midi.instruments[0].notes) == len(_detache_score().notes)


def test_determinism():
    score = generate_melody(11, 8.0)
    a = syn.synthesize_take(score, 3, 5)
    b = syn.synthesize_take(score, 3, 5)
    for name in ("joints", "violin", "bow", "audio"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.score.as_array(), b.score.as_array())
    c = syn.synthesize_take(score, 3, 6)
    assert not np.array_equal(a.joints, c.joints)


def test_bones_keep_their_length():
    take = syn.synthesize_take(generate_melody(4, 10.0), 1, 1, audio="silent")
    j = take.joints.astype(np.float64)
    for child, parent in sk.BONES:
        name = sk.JOINTS[child]
        if name in ("head", "head_top", "neck") or "_hip" in name:
            continue  # the head follows the chinrest; hips follow the pelvis frame
        length = np.linalg.norm(j[:, child] - j[:, parent], axis=-1)
        assert length.max() - length.min() < 0.004, f"{sk.JOINTS[parent]}->{name} varies by {np.ptp(length):.4f} m"


def test_performers_differ_and_are_deterministic():
    styles = syn.performer_styles(6, seed=0)
    assert [s.name for s in styles] == [f"p{i}" for i in range(6)]
    assert styles == syn.performer_styles(6, seed=0)
    for key, (lo, hi) in syn.STYLE_RANGES.items():
        vals = np.array([getattr(s, key) for s in styles])
        assert np.all((vals >= lo) & (vals <= hi))
        assert np.ptp(vals) > 0.5 * (hi - lo), key  # stratified: every parameter spreads
    with pytest.raises(ValueError):
        syn.performer_styles(0)


def test_fingertip_lands_on_the_bowed_string_at_the_stop():
    """Mid-note, a fingertip of the left hand sits press_mm above the stop d = L(1 − 2^(−n/12)) of the
    string the bow plays (no vibrato on these short notes); open-string notes have none there."""
    take = syn.synthesize_take(_detache_score(), 0, 3, audio="silent")
    style = syn.performer_styles(6)[0]
    x = take.model_tensor().astype(np.float64)
    tips = x[:, sk.idx(*(f"l_{f}_tip" for f in sk.FINGERS))]
    psi = np.rad2deg(ins.bow_inclination(x[:, sk.BOW_R_ROWS]))
    up = np.array([0.0, 0.0, 1.0])
    for note in take.score.notes:
        f = int(round(0.5 * (note.start + note.end) * take.fps))
        s = int(np.argmin(np.abs(psi[f] - np.array(ins.STRING_INCLINATION_DEG))))
        assert abs(psi[f] - ins.STRING_INCLINATION_DEG[s]) < 0.01  # bow exactly on one string
        n = note.pitch - ins.OPEN_STRINGS[s]
        assert n >= 0
        d = np.linalg.norm(tips[f] - (ins.stop_point(s, n) + style.press_mm / 1000 * up), axis=-1)
        if n == 0:
            # open string: every fingertip is lifted at least 10 mm off the string line
            B, N = ins.string_endpoints()
            u = ins.string_directions()[s]
            rel = tips[f] - B[s]
            h = np.linalg.norm(rel - (rel @ u)[:, None] * u, axis=-1)
            assert h.min() > 0.010, f"{note}: a fingertip {h.min() * 1000:.1f} mm from the open string"
        else:
            assert d.min() < 0.002, f"{note}: nearest fingertip {d.min() * 1000:.1f} mm from the stop"


def test_bow_reverses_at_every_onset_of_separate_bows():
    take = syn.synthesize_take(_detache_score(), 4, 2, audio="silent")
    res = ins.decode(take.model_tensor(), take.fps)
    v = res.bow_velocity
    notes = take.score.notes
    signs = []
    for note in notes:
        mid = int(round(0.5 * (note.start + note.end) * take.fps))
        signs.append(np.sign(v[mid]))
        on = int(round(note.start * take.fps))
        # the bow is (nearly) at rest at the onset, the reversal: speed minimum against the note's peak
        peak = np.abs(v[on : int(round(note.end * take.fps))]).max()
        assert np.abs(v[on - 1 : on + 2]).min() < 0.25 * peak
        assert abs(v[mid]) > 0.05
    assert all(a == -b for a, b in zip(signs[:-1], signs[1:])), "strokes must alternate"
    assert signs[0] > 0  # the first stroke is a down-bow


def test_slurs_keep_the_bow_direction():
    notes = [Note(p, 0.2 * i, 0.2 * i + 0.2, 80, slur=0) for i, p in enumerate((62, 64, 66, 67))]
    notes += [Note(p, 0.8 + 0.2 * i, 0.8 + 0.2 * i + 0.2, 80, slur=1) for i, p in enumerate((69, 71, 73, 74))]
    take = syn.synthesize_take(Score(notes, "slurs"), 0, 0, audio="silent")
    v = ins.decode(take.model_tensor(), take.fps).bow_velocity
    mids = [int(round(0.5 * (n.start + n.end) * take.fps)) for n in take.score.notes]
    s = np.sign(v[mids])
    assert np.all(s[:4] == s[0]) and np.all(s[4:] == -s[0])


def test_trajectories_are_c2():
    """C2 motion with a bounded third derivative: sampled twice as densely (480 -> 960 fps, where
    every blend spans many frames), the largest third difference of every coordinate shrinks
    about 8x; a jump in the second derivative (a smoothstep blend, a raw OU path, an IK clamp)
    would shrink it only 4x, a kink 2x."""
    from violin_lightning import geometry

    score = generate_melody(2, 4.0)
    xs = []
    for fps in (480, 960):
        t = syn.synthesize_take(score, 2, 9, fps=fps, audio="silent", dtype=np.float64)
        xs.append(geometry.to_model_tensor(t.joints, t.bow, t.violin))
    d_lo, d_hi = (np.abs(np.diff(x, 3, axis=0)).max(axis=0) for x in xs)
    moving = d_lo > 1e-9
    ratio = d_lo[moving] / d_hi[moving]
    assert ratio.min() > 5.0, f"min ratio {ratio.min():.2f}"
    assert np.median(ratio) > 6.5


def test_ground_truth_jerk_is_of_the_order_of_mocap(melody_takes):
    # Paper GT jerk: 0.000193 (mean over frames and coordinates of |Δ³x|, 60 fps, metres).
    jerk = np.mean([np.abs(np.diff(t.model_tensor().astype(np.float64), 3, axis=0)).mean() for t in melody_takes])
    assert 0.5 * 0.000193 < jerk < 5 * 0.000193


# --- the oracle ---------------------------------------------------------------------------------


def test_oracle_note_f1_on_ground_truth(melody_takes):
    f1 = [note_f1(t.score.as_array(), ins.decode(t.model_tensor(), t.fps).notes) for t in melody_takes]
    assert np.mean(f1) >= 0.98, f1
    assert min(f1) >= 0.95, f1


def test_oracle_note_f1_at_2mm_noise(melody_takes):
    rng = np.random.default_rng(0)
    f1 = []
    for t in melody_takes:
        x = t.model_tensor().astype(np.float64)
        f1.append(note_f1(t.score.as_array(), ins.decode(x + rng.normal(0, 0.002, x.shape), t.fps).notes))
    assert np.mean(f1) >= 0.9, f1


def test_oracle_graded_outputs(melody_takes):
    t = melody_takes[0]
    res = ins.decode(t.model_tensor(), t.fps)
    F = t.n_frames
    for name in ("string", "semitone", "bow_velocity", "bow_position", "contact"):
        assert getattr(res, name).shape == (F,)
    assert res.fps == t.fps
    # No contact before the first note (the bow is lifted), contact through the notes.
    first = t.score.notes[0]
    assert not res.contact[: int(first.start * t.fps) - 8].any()
    mid = int(0.5 * (first.start + first.end) * t.fps)
    assert res.contact[mid] and 0 <= res.string[mid] <= 3
    assert res.semitone[mid] == pytest.approx(first.pitch, abs=0.4) or t.score.notes[1].start == first.start
    assert np.isnan(res.semitone[~res.contact]).all()
    assert np.all((res.bow_position[res.contact] > 0) & (res.bow_position[res.contact] < ins.HAIR_LENGTH))
    # Velocity follows the MIDI velocity.
    ref = t.score.as_array()
    m = mir_eval.transcription.match_notes(
        ref[:, :2], mir_eval.util.midi_to_hz(ref[:, 2]), res.notes[:, :2], mir_eval.util.midi_to_hz(res.notes[:, 2]),
        onset_tolerance=0.05, offset_ratio=None,
    )  # fmt: skip
    r = np.corrcoef([ref[i, 3] for i, _ in m], [res.notes[j, 3] for _, j in m])[0, 1]
    assert r > 0.8


def test_oracle_handles_motion_without_a_bow_on_the_strings(melody_takes):
    x = melody_takes[0].model_tensor().astype(np.float64)
    x[:, sk.BOW_T_ROW, 2] += 0.2  # the whole bow 20 cm above the violin
    res = ins.decode(x, 60)
    assert res.contact.mean() < 0.02 and len(res.notes) == 0
    x[:, sk.BOW_T_ROW, 2] -= 0.19  # 1 cm above: a systematic offset is still playing
    assert len(ins.decode(x, 60).notes) > 0.8 * len(melody_takes[0].score.notes)
    x2 = np.zeros((50, sk.N_ROWS, 3))
    x2[:, sk.BOW_R_ROWS] = np.eye(3)
    out = ins.decode(x2, 60)
    assert out.notes.shape[1] == 4 and len(out.notes) == 0


# --- bad scores ------------------------------------------------------------------------------


def test_bad_scores():
    with pytest.raises(ValueError, match="no notes"):
        syn.synthesize_take(Score([], "empty"), 0, 0, audio="silent")
    # Out of range: moved by octaves (with a warning from validation) and played.
    t = syn.synthesize_take(Score([Note(40, 0.0, 0.5), Note(110, 0.5, 1.0)], "low"), 0, 0, audio="silent")
    pitches = sorted(n.pitch for n in t.score.notes)
    assert all(55 <= p <= 102 for p in pitches) and pitches == [52 + 12, 110 - 12]
    # Zero-length note dropped; chords thinned to a double stop.
    t = syn.synthesize_take(
        Score([Note(60, 0.0, 0.0), Note(62, 0.2, 0.8), Note(69, 0.2, 0.8), Note(76, 0.2, 0.8), Note(71, 0.9, 1.2)],
              "bad"),
        0, 0, audio="silent",
    )  # fmt: skip
    starts = [round(n.start - t.score.notes[0].start, 3) for n in t.score.notes]
    assert starts.count(0.0) == 2 and len(starts) == 3
    with pytest.raises(ValueError, match="performer"):
        syn.synthesize_take(_detache_score(), 9, 0)


# --- dataset command --------------------------------------------------------------------------


def test_make_dataset_and_cli(tmp_path, capsys):
    paths = syn.make_dataset(tmp_path / "d", n_performers=2, n_pieces=1, piece_seconds=4.0, seed=3, fps=30)
    assert len(paths) == 2 and all(p.is_dir() for p in paths)
    takes = [Take.load(p) for p in paths]
    assert sorted(t.performer for t in takes) == ["p0", "p1"] and takes[0].fps == 30
    mtime = (paths[0] / "motion.npz").stat().st_mtime_ns
    syn.make_dataset(tmp_path / "d", n_performers=2, n_pieces=1, piece_seconds=4.0, seed=3, fps=30)
    assert (paths[0] / "motion.npz").stat().st_mtime_ns == mtime  # kept, not rewritten
    from violin_lightning.commands.synth import main

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0 and "violin-synth" in capsys.readouterr().out
    assert main([str(tmp_path / "e"), "--source", str(tmp_path / "nothing")]) == 2


def test_make_dataset_from_midi_folder(tmp_path):
    folder = tmp_path / "midi"
    folder.mkdir()
    _detache_score().to_pretty_midi().write(str(folder / "a.mid"))
    paths = syn.make_dataset(tmp_path / "out", n_performers=1, n_pieces=3, source=str(folder), audio="silent")
    assert len(paths) == 1
    assert len(Take.load(paths[0]).score.notes) == len(_detache_score().notes)


@pytest.mark.slow
def test_oracle_note_f1_on_corpus_parts(tmp_path_factory):
    pytest.importorskip("music21")
    from violin_lightning.data.score.corpus import corpus_scores
    from violin_lightning.data.synthetic.dataset import excerpt

    parts = corpus_scores(tmp_path_factory.mktemp("corpus"), max_parts=6, progress=False)
    f1 = []
    for i, part in enumerate(parts):
        t = syn.synthesize_take(excerpt(part, 30.0), i % 6, i, audio="silent")
        f1.append(note_f1(t.score.as_array(), ins.decode(t.model_tensor(), t.fps).notes))
    assert np.mean(f1) >= 0.98, f1


def test_violin_synth_retimbre_copies_the_takes_with_fluidsynth_audio(tmp_path, capsys):
    """``violin-synth DST --retimbre SRC``: the same motion, MIDI and piece, audio rendered by FluidSynth, a
    suffixed name; ``--with-originals`` links the originals beside the copies; a folder without takes is refused."""
    from violin_lightning.commands.synth import main
    from violin_lightning.data.audio import fluidsynth_available

    if not fluidsynth_available():
        pytest.skip("needs the fluidsynth command and a GM soundfont")
    (src,) = syn.make_dataset(tmp_path / "src", n_performers=1, n_pieces=1, piece_seconds=3.0, seed=1, fps=30)
    assert main([str(tmp_path / "dst"), "--retimbre", str(tmp_path / "src"), "--with-originals"]) == 0
    copy, orig = Take.load(tmp_path / "dst" / f"{src.name}_fs"), Take.load(src)
    np.testing.assert_array_equal(copy.joints, orig.joints)
    assert copy.piece == orig.piece and copy.extra["audio"] == "fluidsynth" and copy.sample_rate == orig.sample_rate
    assert abs(len(copy.audio) - len(orig.audio)) <= orig.sample_rate // 10
    assert not np.allclose(copy.audio[: len(orig.audio)], orig.audio[: len(copy.audio)])
    assert (tmp_path / "dst" / src.name / "motion.npz").stat().st_ino == (src / "motion.npz").stat().st_ino
    capsys.readouterr()
    assert main([str(tmp_path / "e"), "--retimbre", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "e"), "--retimbre", str(tmp_path / "empty")]) == 2
    assert "no takes" in capsys.readouterr().err and not (tmp_path / "e").exists()
