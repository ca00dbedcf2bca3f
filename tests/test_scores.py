"""Scores: MIDI import, validation of bad scores, the melody generator, the music21 corpus."""

from __future__ import annotations

import importlib.util
import json
import sys
import warnings

import numpy as np
import pretty_midi
import pytest

from violin_lightning.data.score import Note, Score
from violin_lightning.data.score import corpus as C
from violin_lightning.data.score import playable as P
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.score.midi import score_from_midi
from violin_lightning.data.score.playable import (
    ScoreError,
    ScoreWarning,
    double_stop_playable,
    max_simultaneous,
    validate_score,
)
from violin_lightning.instrument import OPEN_STRINGS

HAS_MUSIC21 = importlib.util.find_spec("music21") is not None
needs_music21 = pytest.mark.skipif(not HAS_MUSIC21, reason="music21 (the [corpus] extra) is not installed")


def _write_midi(path, tracks, resolution=220):
    """tracks: list of (program, name, [(pitch, start, end, velocity), ...])."""
    pm = pretty_midi.PrettyMIDI(resolution=resolution, initial_tempo=120.0)
    for program, name, notes in tracks:
        inst = pretty_midi.Instrument(program=program, name=name)
        for p, s, e, v in notes:
            inst.notes.append(pretty_midi.Note(velocity=v, pitch=p, start=s, end=e))
        pm.instruments.append(inst)
    pm.write(str(path))
    return path


MELODY = [(67, 0.0, 0.5, 80), (71, 0.5, 1.0, 90), (74, 1.0, 2.0, 100), (79, 2.5, 3.0, 70)]


# ---------------------------------------------------------------------------------------------- MIDI


def test_score_from_midi_picks_the_violin_track(tmp_path):
    piano = [(36, 0.0, 3.0, 60), (40, 0.0, 3.0, 60), (43, 0.0, 3.0, 60), (48, 0.0, 3.0, 60)]
    path = _write_midi(tmp_path / "duo.mid", [(0, "Piano", piano), (40, "Violin", MELODY)])
    score = score_from_midi(path)
    assert score.name == "duo"
    assert score.meta["track"] == "Violin"
    got = score.as_array()
    want = np.array([[s, e, p, v] for p, s, e, v in MELODY], dtype=float)
    np.testing.assert_allclose(got, want, atol=2e-3)  # tick rounding at 220 tpq, 120 bpm


def test_score_from_midi_without_violin_track_warns_and_takes_the_melody(tmp_path):
    bass = [(40, 0.0, 1.5, 60), (43, 1.5, 3.0, 60)]
    path = _write_midi(tmp_path / "flute_bass.mid", [(32, "Bass", bass), (73, "Flute", MELODY)])
    with pytest.warns(ScoreWarning, match="no violin track"):
        score = score_from_midi(path)
    assert [n.pitch for n in score.notes] == [p for p, *_ in MELODY]


def test_score_from_midi_merges_a_part_split_over_tracks(tmp_path):
    a, b = MELODY[:2], MELODY[2:]
    path = _write_midi(tmp_path / "split.mid", [(40, "Violin", a), (40, "Violin", b)])
    assert len(score_from_midi(path).notes) == len(MELODY)


def test_score_from_midi_with_no_notes_is_refused_naming_the_file(tmp_path):
    path = _write_midi(tmp_path / "silent.mid", [(40, "Violin", [])])
    with pytest.raises(ScoreError, match="silent.mid.*no notes"):
        score_from_midi(path)


def test_score_from_midi_unreadable_file_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "garbage.mid"
    path.write_bytes(b"MThd this is not a midi file" * 3)
    with pytest.raises(ScoreError, match="garbage.mid"):
        score_from_midi(path)
    with pytest.raises(ScoreError, match="missing.mid"):
        score_from_midi(tmp_path / "missing.mid")


def test_score_from_midi_reads_10080_ticks_per_quarter(tmp_path):
    # a note 600 s in at 10080 tpq and 120 bpm lies past pretty_midi's default MAX_TICK (1e7)
    notes = [(69, 0.0, 1.0, 80), (72, 600.0, 601.0, 80)]
    path = _write_midi(tmp_path / "m21.mid", [(40, "Violin", notes)], resolution=10080)
    before = pretty_midi.pretty_midi.MAX_TICK
    with pytest.raises(ValueError):
        pretty_midi.PrettyMIDI(str(path))  # the trap itself
    score = score_from_midi(path)
    assert pretty_midi.pretty_midi.MAX_TICK == before
    np.testing.assert_allclose(score.as_array()[:, :3], [[0, 1, 69], [600, 601, 72]], atol=1e-3)


def test_score_from_midi_zero_length_note_is_dropped(tmp_path):
    notes = [(69, 0.0, 1.0, 80), (74, 1.0, 1.0, 80), (76, 1.5, 2.0, 80)]
    path = _write_midi(tmp_path / "grace.mid", [(40, "Violin", notes)])
    with pytest.warns(ScoreWarning, match="zero-length"):
        score = score_from_midi(path)
    assert [n.pitch for n in score.notes] == [69, 76]
    with pytest.raises(ScoreError, match="grace.mid.*1 note-on.*no later note-off"):
        score_from_midi(path, policy="refuse")


# ---------------------------------------------------------------------------------------- validation


def _score(notes, name="bad"):
    return Score([Note(p, s, e, v) for p, s, e, v in notes], name)


def test_out_of_range_notes_are_transposed_by_octaves_with_a_warning():
    sc = _score([(40, 0, 1, 80), (110, 1, 2, 80), (69, 2, 3, 80), (30, 3, 4, 80)])
    with pytest.warns(ScoreWarning, match="'bad'.*transposed by octaves.*3 note"):
        out = validate_score(sc)
    assert [n.pitch for n in out.notes] == [64, 98, 69, 66]  # 40+24, 110-12, 69, 30+36
    assert all(P.VIOLIN_MIN <= n.pitch <= P.VIOLIN_MAX for n in out.notes)
    assert out.meta["validation"]["transposed by octaves into the violin's range"] == 3


def test_out_of_range_notes_are_refused_with_a_message_naming_score_and_note():
    sc = _score([(69, 0, 1, 80), (110, 1, 2, 80)], name="too_high")
    with pytest.raises(ScoreError, match=r"'too_high'.*pitch 110 at 1\.000.*range 55\.\.102"):
        validate_score(sc, policy="refuse")


def test_zero_length_and_reversed_notes_are_dropped_or_refused():
    sc = _score([(69, 0, 1, 80), (71, 1.0, 1.0, 80), (72, 1.2, 1.1, 80), (74, 1.5, 2.0, 80)])
    with pytest.warns(ScoreWarning, match="dropped zero-length note: 2 note"):
        out = validate_score(sc)
    assert [n.pitch for n in out.notes] == [69, 74]
    with pytest.raises(ScoreError, match="'bad'.*pitch 71.*zero or negative length"):
        validate_score(sc, policy="refuse")


def test_very_short_note_is_lengthened():
    sc = _score([(69, 0, 0.005, 80), (71, 0.5, 1.0, 80)])
    with pytest.warns(ScoreWarning, match="lengthened"):
        out = validate_score(sc)
    assert out.notes[0].duration == pytest.approx(P.MIN_NOTE_S)


def test_overlaps_beyond_a_double_stop_are_trimmed_or_refused():
    # a triad: top note plus the highest playable note below it survive
    triad = _score([(62, 0, 1, 80), (69, 0, 1, 80), (74, 0, 1, 80), (76, 1, 2, 80)], name="triad")
    with pytest.warns(ScoreWarning, match="thinned"):
        out = validate_score(triad)
    assert max_simultaneous(out) == 2
    assert sorted(n.pitch for n in out.notes if n.start == 0) == [69, 74]
    with pytest.raises(ScoreError, match=r"'triad'.*\[62, 69, 74\].*3 simultaneous notes \(at most 2"):
        validate_score(triad, policy="refuse")
    # a held note under a new double stop ends at its onset
    held = _score([(55, 0, 2, 80), (69, 1, 2, 80), (76, 1, 2, 80)], name="held")
    with pytest.warns(ScoreWarning, match="held note ended"):
        out = validate_score(held)
    assert max_simultaneous(out) == 2
    assert out.notes[0].pitch == 55 and out.notes[0].end == pytest.approx(1.0)
    with pytest.raises(ScoreError, match="'held'.*3 simultaneous"):
        validate_score(held, policy="refuse")
    # monophonic mode
    duo = _score([(62, 0, 1, 80), (69, 0, 1, 80)])
    with pytest.warns(ScoreWarning):
        assert [n.pitch for n in validate_score(duo, max_polyphony=1).notes] == [69]


def test_unplayable_double_stop_is_thinned_or_refused():
    sc = _score([(55, 0, 1, 80), (90, 0, 1, 80)], name="wide")
    with pytest.warns(ScoreWarning, match="thinned"):
        out = validate_score(sc)
    assert [n.pitch for n in out.notes] == [90]
    with pytest.raises(ScoreError, match="'wide'.*cannot be played on adjacent strings"):
        validate_score(sc, policy="refuse")


def test_legato_overlap_and_restrike_are_ended_silently():
    sc = _score([(69, 0, 1.02, 80), (71, 1.0, 2.0, 80), (71, 1.5, 2.5, 80)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = validate_score(sc, policy="refuse")
    ends = [round(n.end, 6) for n in out.notes]
    assert ends == [1.0, 1.5, 2.5]
    assert max_simultaneous(out) == 1


def test_empty_score_is_refused():
    with pytest.raises(ScoreError, match="'empty' has no notes"):
        validate_score(Score([], "empty"))
    with pytest.raises(ScoreError, match="no playable notes"):
        validate_score(_score([(69, 1, 1, 80)], "zero"))


def test_double_stop_playable_known_intervals():
    # first-position thirds, sixths, octaves, fifths with open strings, unison with an open string
    for low, high in [
        (62, 69),
        (69, 76),
        (55, 62),
        (66, 69),
        (64, 72),
        (60, 72),
        (71, 79),
        (69, 69),
        (74, 76),
    ]:
        assert double_stop_playable(low, high), (low, high)
    # a minor second in first position, a two-string skip, an interval wider than two strings
    for low, high in [(60, 61), (57, 76), (55, 90), (57, 58)]:
        assert not double_stop_playable(low, high), (low, high)


# ---------------------------------------------------------------------------------- generated melodies

SEEDS = list(range(12))


@pytest.fixture(scope="module")
def melodies():
    return [generate_melody(s, duration_s=30.0) for s in SEEDS]


def _first_position_string(p: int) -> int:
    return max(s for s, o in enumerate(OPEN_STRINGS) if p >= o)


def test_melody_is_deterministic_per_seed():
    a, b, c = generate_melody(7), generate_melody(7), generate_melody(8)
    assert np.array_equal(a.as_array(), b.as_array())
    assert [n.slur for n in a.notes] == [n.slur for n in b.notes]
    assert not (a.as_array().shape == c.as_array().shape and np.allclose(a.as_array(), c.as_array()))


def test_melody_properties(melodies):
    for m in melodies:
        arr = m.as_array()
        assert 55 <= arr[:, 2].min() and arr[:, 2].max() <= 93
        assert m.duration <= 30.0 + 1e-9 and m.duration > 24.0
        assert max_simultaneous(m) <= 2
        assert np.all(arr[:, 1] > arr[:, 0])
        assert 1 <= arr[:, 3].min() and arr[:, 3].max() <= 127
        # rests: a gap of at least 0.2 s between the end of the sounding notes and the next onset
        onsets = np.unique(arr[:, 0])
        gaps = [t - arr[arr[:, 0] < t, 1].max() for t in onsets[1:]]
        assert max(gaps) >= 0.2, m.name
        # varied rhythm and dynamics (velocity phrases)
        ioi = np.round(np.diff(onsets) * m.meta["tempo_bpm"] / 60.0 * 12) / 12
        assert len(np.unique(ioi)) >= 3, m.name
        assert arr[:, 3].std() > 5, m.name
        # slurs: groups of consecutive notes, ids in time order
        groups = {}
        for n in m.notes:
            if n.slur >= 0:
                groups.setdefault(n.slur, []).append(n)
        assert len(groups) >= 3, m.name
        assert all(len({n.start for n in g}) >= 2 for g in groups.values())
        # string crossings (first-position string of consecutive notes changes)
        mono = [n.pitch for n in m.notes]
        strings = [_first_position_string(p) for p in mono]
        assert sum(a != b for a, b in zip(strings, strings[1:])) >= 5, m.name
    # position shifts: notes above first position on the E string, in most melodies
    assert sum(any(n.pitch > 83 for n in m.notes) for m in melodies) >= len(melodies) // 2
    # double stops occasionally, always playable
    n_ds = 0
    for m in melodies:
        by_start = {}
        for n in m.notes:
            by_start.setdefault(n.start, []).append(n.pitch)
        pairs = [sorted(v) for v in by_start.values() if len(v) == 2]
        assert all(double_stop_playable(*p) for p in pairs)
        n_ds += bool(pairs)
        assert len(pairs) <= 0.2 * len(by_start)
    assert n_ds >= len(melodies) // 2


def test_melody_tempo_argument_sets_the_beat():
    m = generate_melody(3, duration_s=20.0, tempo_bpm=90.0)
    beat = 60.0 / 90.0
    onsets = np.unique(m.as_array()[:, 0]) / beat
    # onsets lie on a 1/12-beat grid (sixteenths and triplets)
    np.testing.assert_allclose(onsets * 12, np.round(onsets * 12), atol=1e-6)


# ------------------------------------------------------------------------------------- music21 corpus


def test_corpus_without_music21_raises_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "music21", None)
    with pytest.raises(ImportError, match=r"\[corpus\]"):
        C.corpus_scores(tmp_path)


@needs_music21
def test_part_to_score_ties_chords_grace_slurs_and_tempo_clamp():
    from music21 import chord, note, spanner, stream, tempo, tie

    part = stream.Part()
    part.append(tempo.MetronomeMark(number=1000))  # absurd: clamped to 200 bpm, 0.3 s per quarter
    a = note.Note("A4", quarterLength=1.0)
    g = note.Note("B4")
    g.duration = g.duration.getGraceDuration()
    b1 = note.Note("C5", quarterLength=1.0)
    b1.tie = tie.Tie("start")
    b2 = note.Note("C5", quarterLength=1.0)
    b2.tie = tie.Tie("stop")
    d = note.Note("D5", quarterLength=1.0)
    ch = chord.Chord(["D4", "A4"], quarterLength=2.0)
    for el in (a, g, b1, b2, d, ch):
        part.append(el)
    part.insert(0, spanner.Slur(b1, d))
    score, grace = C.part_to_score(part, part, "unit")
    assert grace == 1
    arr = score.as_array()
    want = np.array([[0.0, 0.3, 69], [0.3, 0.9, 72], [0.9, 1.2, 74], [1.2, 1.8, 62], [1.2, 1.8, 69]])
    np.testing.assert_allclose(arr[:, :3], want, atol=1e-9)
    assert [n.slur for n in score.notes] == [-1, 0, 0, -1, -1]


@needs_music21
@pytest.mark.slow
def test_corpus_scores_extracts_and_caches_a_few_parts(tmp_path, monkeypatch):
    scores = C.corpus_scores(tmp_path, max_parts=2, progress=False)
    assert len(scores) == 2
    for sc in scores:
        assert len(sc.notes) > 20
        assert all(P.VIOLIN_MIN <= n.pitch <= P.VIOLIN_MAX and n.end > n.start for n in sc.notes)
        assert max_simultaneous(sc) <= 2
        assert sc.meta["source"] == "music21"
    cached = sorted(tmp_path.glob("*.json"))
    assert cached and all(
        json.loads(p.read_text())["extractor_version"] == C.CORPUS_EXTRACTOR_VERSION for p in cached
    )
    assert not list(tmp_path.glob("*.tmp"))

    def no_parse(*a, **k):
        raise AssertionError("the cache was not used")

    monkeypatch.setattr(C, "_extract_file", no_parse)
    again = C.corpus_scores(tmp_path, max_parts=2, progress=False)
    assert [s.as_array().tolist() for s in again] == [s.as_array().tolist() for s in scores]


@needs_music21
@pytest.mark.slow
def test_corpus_quartet_part_has_slurs_and_drops_grace_notes(tmp_path):
    files = dict(C.corpus_violin_files())
    rel = "mozart/k80/movement1.mxl"
    assert rel in files
    assert len(files) >= 50  # quartets, Bach, Corelli, Schumann
    rec = C._extract_file(rel, files[rel])
    assert rec["skipped"] == []
    names = [d["meta"]["part_name"] for d in rec["parts"]]
    assert names == ["Violin I", "Violin II"]
    first = Score.from_dict(rec["parts"][0])
    assert rec["parts"][0]["meta"]["grace_notes_dropped"] > 0
    groups = [n.slur for n in first.notes if n.slur >= 0]
    assert len(set(groups)) > 10 and len(groups) > 2 * len(set(groups)) - 1
    assert np.all(np.diff(groups) >= 0)
    validated = validate_score(first, policy="transpose")
    assert 60.0 < validated.duration < 400.0
