"""The guide (notes -> per-frame fingering and bowing) against the synthetic violinist's own plan on
ground-truth takes, what its rows make the oracle read, and unplayable input."""

from __future__ import annotations

import numpy as np
import pytest

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk
from violin_lightning.data.features import notes_array
from violin_lightning.data.guide import HELD_GAP_S, guide_from_notes, tidy_transcription
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.synthetic import synthesize_take
from violin_lightning.metrics.notes import note_f1

FPS = 30


@pytest.fixture(scope="module")
def takes():
    out = []
    for seed in range(6):
        plan: dict = {}
        take = synthesize_take(generate_melody(seed, 20.0), seed % 6, seed, fps=FPS, audio="silent", dtype=np.float64,
                               plan=plan)  # fmt: skip
        out.append((take, plan, geometry.to_model_tensor(take.joints, take.bow, take.violin)))
    return out


@pytest.mark.parametrize("slurs, least", [(True, 0.97), (False, 0.95)])
def test_guide_agrees_with_the_synthetic_violinists_plan(takes, slurs, least):
    """From a take's MIDI and slurs (with the neutral style, not the performer's), the guide fingers the
    events as the synthetic violinist did, and on steady frames (50 ms or more from any change) its stop
    lies within 1 mm of the plan's vibrato-free stop. Without slurs, as from a transcription, shifts
    cost what they cost outside slurs, and a few events are fingered otherwise."""
    agree, total, near, steady = 0, 0, 0, 0
    for take, plan, x in takes:
        g = guide_from_notes(notes_array(take.midi), len(x), FPS, slur=take.extra["slur"] if slurs else None)
        ev, fing = plan["events"], plan["fingering"]
        t = np.arange(len(x)) / FPS
        for e in range(len(ev.start)):
            inside = (t >= ev.start[e] + 0.05) & (t <= ev.end[e] - 0.05)
            if not inside.any():
                continue
            f = np.flatnonzero(inside)
            total += 1
            same = ((g.strings[f, 0] == fing.strings[e, 0]) & (g.semitone[f, 0] == fing.semitone[e, 0])
                    & (g.finger[f, 0] == fing.finger[e, 0]))
            agree += bool(same.all())
            planned = ins.stop_point(int(fing.strings[e, 0]), float(fing.semitone[e, 0]))
            along = np.abs((g.stop[f, 0] - planned) @ ins.string_directions()[int(fing.strings[e, 0])])
            near += int((np.nan_to_num(along, nan=1.0) <= 0.001).sum())
            steady += len(f)
    assert total > 150
    assert agree / total >= least, agree / total
    assert near / steady >= least, near / steady


def test_the_guides_rows_play_the_notes(takes):
    """The guide's fingertips and bow, put into the ground-truth motion, make the oracle read the notes
    at least as well as the ground truth itself, with the string it plays."""
    for take, _, x in takes[:3]:
        notes = notes_array(take.midi)
        g = guide_from_notes(notes, len(x), FPS)
        for rows in ("contact", "hands"):
            mask, value = g.targets(rows)
            assert mask[:, list(sk.BOW_POSE_ROWS) + list(sk.FINGERTIPS_LEFT)].all()
            assert mask.sum(1).max() == (8 if rows == "contact" else 4 + 2 * 25)
            xg = np.where(mask[..., None], value, x)
            dec, gt = ins.decode(xg, FPS), ins.decode(x, FPS)
            assert note_f1(notes, dec.notes) >= note_f1(notes, gt.notes) - 0.02
            both = gt.contact & dec.contact
            assert np.mean(dec.string[both] == gt.string[both]) > 0.95


def test_tidying_makes_a_staggered_double_stop_one_event_and_joins_broken_notes():
    """A transcription's staggered double stop (the lower voice 3 frames late) becomes one two-string
    event; a note broken by a one-frame dropout while the other voice sounds, and a one-frame fragment
    before its note, are joined; a repeated note with nothing sounding across its gap stays two."""
    f = 1 / FPS
    notes = np.array([[1.0, 1.6, 66, 80], [1.0 + 3 * f, 2.5, 58, 70],  # D-string + G-string voices, staggered
                      [1.6 + f, 2.5, 66, 80],  # ... the upper voice broken by a 1-frame dropout
                      [3.0, 3.0 + f, 69, 80], [3.0 + f, 3.5, 69, 80],  # a 1-frame fragment, then its note
                      [4.0, 4.3, 71, 80], [4.3 + f, 4.6, 71, 80]])  # a repeated note  # fmt: skip
    tidy, counts = tidy_transcription(notes, FPS)
    expected = [[1.0, 2.5, 58, 70], [1.0, 2.5, 66, 80], [3.0, 3.5, 69, 80], [4.0, 4.3, 71, 80], [4.3 + f, 4.6, 71, 80]]
    np.testing.assert_allclose(tidy, expected)
    assert counts == {"double-stop onsets aligned": 1, "note pieces joined": 2, "third voices dropped": 0}
    raw = guide_from_notes(notes, 150, FPS)
    g = guide_from_notes(notes, 150, FPS, tidy=True)
    frames = np.arange(31, 75)  # the double stop's frames
    assert (g.strings[frames] == [0, 1]).all()  # G and D together, as written
    assert not (raw.strings[frames] == [0, 1]).all(axis=1).all()  # untidied, part of it is single notes
    assert g.repairs == {k: v for k, v in counts.items() if v} and len(g.notes) == 5
    with pytest.raises(ValueError, match="no slurs"):
        guide_from_notes(notes, 150, FPS, slur=np.zeros(len(notes), int), tidy=True)


def test_tidying_holds_a_flickering_double_stop_voice_and_drops_a_third_voice():
    """Under a held voice, pieces of the other voice join across gaps up to HELD_GAP_S (not beyond, and
    not without the held voice); a blip inside a double stop is dropped, so that the validator does not
    end the double stop at its onset."""
    f = 1 / FPS
    notes = np.array([[1.0, 2.5, 58, 70],  # G-string voice held ...
                      [1.0, 1.3, 66, 80], [1.45, 1.8, 66, 80], [1.9, 2.5, 66, 80],  # ... D-string voice flickers
                      [2.6, 2.9, 71, 80], [3.05, 3.3, 71, 80],  # a repeated note, nothing across: two notes
                      [3.5, 4.2, 58, 70], [3.5, 3.7, 66, 80], [4.0, 4.2, 66, 80],  # a gap longer than HELD_GAP_S
                      [5.0, 6.0, 67, 80], [5.0, 6.0, 74, 80], [5.4, 5.4 + 3 * f, 68, 60]])  # a third voice  # fmt: skip
    assert HELD_GAP_S < 0.3 < 2 * HELD_GAP_S
    tidy, counts = tidy_transcription(notes, FPS)
    expected = [[1.0, 2.5, 58, 70], [1.0, 2.5, 66, 80], [2.6, 2.9, 71, 80], [3.05, 3.3, 71, 80],
                [3.5, 4.2, 58, 70], [3.5, 3.7, 66, 80], [4.0, 4.2, 66, 80], [5.0, 6.0, 67, 80],
                [5.0, 6.0, 74, 80]]  # fmt: skip
    np.testing.assert_allclose(tidy, expected)
    assert counts == {"double-stop onsets aligned": 0, "note pieces joined": 2, "third voices dropped": 1}
    g, raw = guide_from_notes(notes, 200, FPS, tidy=True), guide_from_notes(notes, 200, FPS)
    held, chord = np.arange(31, 75), np.arange(151, 180)  # frames inside the held double stop and the chord
    assert (g.strings[held] == [0, 1]).all() and (g.strings[chord, 1] >= 0).all()
    assert (raw.strings[held, 1] < 0).any() and (raw.strings[chord, 1] < 0).any()  # untidied: single notes


def test_tidying_leaves_a_clean_transcription_as_it_is(takes):
    """The synthetic takes' own MIDI (chords exactly together, no broken notes) comes out of
    :func:`tidy_transcription` unchanged."""
    for take, _, _ in takes:
        notes = notes_array(take.midi)
        tidy, counts = tidy_transcription(notes, FPS)
        np.testing.assert_array_equal(tidy, notes[np.lexsort((notes[:, 2], notes[:, 0]))])
        assert counts == {"double-stop onsets aligned": 0, "note pieces joined": 0, "third voices dropped": 0}


def test_unplayable_notes_are_repaired_and_counted_never_raised():
    notes = np.array([[0.1, 0.6, 69, 80], [0.1, 0.6, 73, 80], [0.1, 0.6, 76, 80],  # three at once
                      [0.8, 1.2, 30, 80], [1.3, 1.6, 110, 80], [5.0, 6.0, 69, 80]])  # fmt: skip
    g = guide_from_notes(notes, 60, FPS)  # 2 s of frames: the last note lies outside
    assert g is not None and g.repairs["outside the frames"] == 1
    assert sum(v for k, v in g.repairs.items() if k != "outside the frames") >= 3
    assert (g.strings >= 0).any() and (g.strings[:, 1] >= 0).sum() > 0  # a double stop is kept
    assert guide_from_notes(np.zeros((0, 4)), 60, FPS) is None
    assert guide_from_notes(np.array([[3.0, 4.0, 69, 80]]), 60, FPS) is None  # nothing inside the frames


def test_features_and_flags_follow_the_plan():
    notes = np.array([[0.2, 0.7, 69, 80], [0.7, 1.2, 71, 80], [1.5, 1.9, 76, 100]])
    g = guide_from_notes(notes, 75, FPS)
    assert np.flatnonzero(g.onset).tolist() == [6, 21, 45]
    assert np.flatnonzero(g.bow_change).tolist() == [21, 45]
    f = g.features()
    assert f.shape == (75, 18) and np.isfinite(f).all()
    for frame in (10, 30, 50):  # the one-hot of the sounding string
        assert f[frame, g.strings[frame, 0]] == 1.0 and f[frame, :4].sum() == 1.0
    assert g.strings[10, 0] == 2 and not f[40, :5].any()  # A4 on the A string; a rest
    assert g.direction[10] == -g.direction[30] != 0  # every note its own stroke


def test_the_cache_holds_each_takes_training_guide(takes):
    """The prepared cache stores the guide planned from the take's own MIDI: its features, the stop
    point of the stopping finger (on its string) and the bow's contact point (on the played string)."""
    from violin_lightning.data import cache
    from violin_lightning.data.guide import training_arrays

    take, _, x = takes[0]
    cfg = cache.feature_config({"fps": FPS})
    arrays, _ = cache.compute_entry(take, cfg)
    feats, points = training_arrays(notes_array(take.midi), len(x), FPS)
    np.testing.assert_array_equal(arrays["guide"], feats)
    np.testing.assert_array_equal(arrays["guide_points"], points)
    g = guide_from_notes(notes_array(take.midi), len(x), FPS)
    on = np.flatnonzero((g.strings[:, 0] >= 0) & (g.strings[:, 1] < 0))
    assert len(on) > 100
    B, _ = ins.string_endpoints()
    u = ins.string_directions()
    for f in on[::25]:
        s = g.strings[f, 0]
        np.testing.assert_allclose(points[f, 0], ins.stop_point(s, g.semitone[f, 0]), atol=1e-6)
        r = points[f, 1] - B[s]
        assert np.linalg.norm(r - (r @ u[s]) * u[s]) < 1e-6  # the contact point lies on the string
    assert not points[g.strings[:, 0] < 0].any()
