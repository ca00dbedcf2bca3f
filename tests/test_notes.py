"""Rolls to notes, the named note measures, and bowing F1, on hand-built known cases."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from violin_lightning import skeleton as sk
from violin_lightning.metrics import (
    bow_changes,
    bowing_f1,
    note_f1,
    onset_f1,
    oracle_measures,
    rolls_to_notes,
)
from violin_lightning.metrics.notes import bow_coordinate, bowing_prf

FPS = 60.0
P = 48


def _rolls(F, notes, pitch_min=55):
    """Rolls by hand: onset frame round(start·fps), active round(start·fps)..round(end·fps)-1."""
    r = np.zeros((F, 3, P), np.float32)
    for start, end, pitch, vel in notes:
        p = int(pitch) - pitch_min
        a, b = round(start * FPS), max(round(end * FPS), round(start * FPS) + 1)
        r[a, 0, p] = 1
        r[a:b, 1, p] = 1
        r[a:b, 2, p] = vel / 127.0
    return r


NOTES = np.array(
    [
        [0.0, 0.5, 55, 64],  # at frame 0, the lowest pitch
        [0.25, 1.0, 69, 100],  # overlapping (a double stop)
        [1.0, 1.25, 69, 30],  # same pitch, starts where the previous ends (legato repeat)
        [1.5, 1.5 + 1 / FPS, 102, 127],  # one frame, the highest pitch
        [1.75, 2.0, 76, 1],
    ]
)


def test_rolls_to_notes_round_trip():
    F = 120  # the last note ends exactly at the end
    got = rolls_to_notes(_rolls(F, NOTES), FPS)
    exp = NOTES[np.lexsort((NOTES[:, 2], NOTES[:, 0]))]
    assert got.shape == (5, 4) and got.dtype == np.float64
    np.testing.assert_allclose(got[:, :3], exp[:, :3], atol=1e-9)
    np.testing.assert_allclose(got[:, 3], exp[:, 3], atol=1e-3)  # velocity/127 stored as float32
    # torch input and a batch element straight from a model output work the same way
    np.testing.assert_allclose(rolls_to_notes(torch.from_numpy(_rolls(F, NOTES)), FPS), got)


def test_rolls_to_notes_peak_picking_and_thresholds():
    F = 30
    r = np.zeros((F, 3, P), np.float32)
    # A smeared onset bump (0.3, 0.8, 0.6) is one note, starting at its peak; frame prob 0.7 then 0.4.
    r[4:7, 0, 10] = [0.3, 0.8, 0.6]
    r[5:12, 1, 10] = 0.7
    r[12:15, 1, 10] = 0.4
    r[5:12, 2, 10] = 0.5
    # A plateau of two onset frames is one note; a sub-threshold onset (0.45) is none.
    r[20:22, 0, 3] = 0.9
    r[20:23, 1, 3] = 0.9
    r[25, 0, 7] = 0.45
    r[25:28, 1, 7] = 1.0
    # Frame activity without an onset starts nothing.
    r[0:5, 1, 30] = 1.0
    got = rolls_to_notes(r, FPS, pitch_min=55)
    np.testing.assert_allclose(got[:, :3], [[5 / FPS, 12 / FPS, 65], [20 / FPS, 23 / FPS, 58]], atol=1e-9)
    np.testing.assert_allclose(got[0, 3], 0.5 * 127, atol=1e-3)
    low = rolls_to_notes(r, FPS, frame_threshold=0.3)
    assert np.isclose(low[low[:, 2] == 65][0, 1], 15 / FPS)
    assert len(rolls_to_notes(r, FPS, onset_threshold=0.4)) == 3
    assert len(rolls_to_notes(r, FPS, min_frames=4)) == 1  # the 3-frame note is dropped
    assert rolls_to_notes(np.zeros((10, 3, P)), FPS).shape == (0, 4)
    with pytest.raises(ValueError, match=r"\[F, 3, P\]"):
        rolls_to_notes(np.zeros((10, P)), FPS)


def test_note_f1_known_cases():
    ref = NOTES.copy()
    assert note_f1(ref, ref) == 1.0
    late = ref.copy()
    late[:, :2] += 0.03
    assert note_f1(ref, late) == 1.0  # within 50 ms
    later = ref.copy()
    later[:, :2] += 0.07
    assert note_f1(ref, later) == 0.0
    wrong = ref.copy()
    wrong[:, 2] += 1
    assert note_f1(ref, wrong) == 0.0  # pitch-aware
    # 2 of 3 estimates match 2 of 5 references: P = 2/3, R = 2/5, F = 2PR/(P+R) = 0.5
    est = np.vstack([ref[:2], [[3.0, 3.5, 60, 80]]])
    assert np.isclose(note_f1(ref, est), 0.5)
    # offsets are ignored
    short = ref.copy()
    short[:, 1] = short[:, 0] + 0.01
    assert note_f1(ref, short) == 1.0
    assert note_f1(np.zeros((0, 4)), np.zeros((0, 4))) == 1.0
    assert note_f1(ref, np.zeros((0, 4))) == 0.0
    assert note_f1(np.zeros((0, 4)), ref) == 0.0


def test_onset_f1_known_cases():
    ref = NOTES.copy()
    wrong = ref.copy()
    wrong[:, 2] += 5
    assert onset_f1(ref, wrong) == 1.0  # pitch-agnostic
    chord = np.vstack([ref, [[0.0, 0.5, 62, 64]]])  # a second note at 0.0 is the same onset
    assert onset_f1(ref, chord) == 1.0
    # 4 unique onsets of 5 matched (one moved by 0.2 s): P = R = 4/5
    moved = ref.copy()
    moved[-1, :2] += 0.2
    assert np.isclose(onset_f1(ref, moved), 0.8)
    assert onset_f1(np.zeros((0, 4)), np.zeros((0, 4))) == 1.0
    assert onset_f1(ref, np.zeros((0, 4))) == 0.0


def test_oracle_measures_on_known_frames():
    ref = NOTES[:2]
    gt = SimpleNamespace(
        notes=ref,
        string=np.array([0, 0, 1, 1, -1, 2]),
        contact=np.array([1, 1, 1, 1, 0, 1], bool),
        semitone=np.array([55.0, 55.0, 62.0, 63.0, np.nan, 70.0]),
    )
    pred = SimpleNamespace(
        notes=ref[:1],
        string=np.array([0, 1, 1, 1, 3, -1]),
        contact=np.array([1, 1, 1, 1, 1, 0], bool),
        semitone=np.array([55.5, 55.0, 61.0, 63.0, 70.0, np.nan]),
    )
    m = oracle_measures(pred, gt, ref)
    assert np.isclose(m["string_accuracy"], 3 / 5)  # frames 0,2,3 right of the 5 with gt contact
    assert np.isclose(m["semitone_error"], (0.5 + 0 + 1 + 0) / 4)  # frames 0..3 have both contacts
    assert np.isclose(m["note_f1"], 2 * 1 * 0.5 / 1.5)
    assert m["onset_f1"] == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="different frames"):
        oracle_measures(SimpleNamespace(**{**vars(pred), "string": pred.string[:3]}), gt, ref)


# --- bowing ---------------------------------------------------------------------------------------


def _bow_motion(s: np.ndarray, seed: int = 0) -> np.ndarray:
    """Motion whose bow crosses the bridge at hair coordinate ``s`` (m from the frog) per frame."""
    rng = np.random.default_rng(seed)
    u = np.array([0.3, 1.0, 0.2])
    u /= np.linalg.norm(u)
    v = np.cross(u, [0.0, 0.0, 1.0])
    v /= np.linalg.norm(v)
    w = np.cross(u, v)
    R = np.stack([u, v, w], axis=1)  # columns: hair axis, y, z (the bow's axes in the violin frame)
    x = rng.normal(scale=0.1, size=(len(s), sk.N_ROWS, 3))
    x[:, list(sk.BOW_R_ROWS)] = R
    x[:, sk.BOW_T_ROW] = -s[:, None] * u + 0.02 * w  # the hair passes 2 cm off the bridge along z
    return x


def _sine(F=300, period=60.0, shift=0.0, sign=1.0):
    f = np.arange(F, dtype=np.float64)
    return 0.3 + sign * 0.25 * np.sin(2 * np.pi * (f - shift) / period)


def test_bow_coordinate_and_changes_of_a_sinusoidal_bow():
    x = _bow_motion(_sine())
    np.testing.assert_allclose(bow_coordinate(x), _sine(), atol=1e-12)
    frames, dirs = bow_changes(x, FPS)
    # maxima (turn to up-bow, -1) at 15 + 60k, minima (turn to down-bow, +1) at 45 + 60k
    exp = np.arange(15, 300, 30)
    np.testing.assert_array_equal(frames, exp)
    np.testing.assert_array_equal(dirs, np.where((exp - 15) % 60 == 0, -1, 1))


def test_bowing_f1_known_cases():
    gt = _bow_motion(_sine())
    assert bowing_f1(gt, gt, FPS) == 1.0
    assert bowing_f1(_bow_motion(_sine(shift=3)), gt, FPS) == 1.0  # within ±3 frames
    assert bowing_f1(_bow_motion(_sine(shift=5)), gt, FPS) == 0.0
    assert bowing_f1(_bow_motion(_sine(sign=-1.0)), gt, FPS) == 0.0  # same frames, wrong directions
    jitter = _sine() + 0.002 * np.random.default_rng(1).standard_normal(300)  # 2 mm noise
    assert bowing_f1(_bow_motion(jitter), gt, FPS) == 1.0
    # three times as many strokes, changes at 5, 15, …, 295: all 10 true changes are found among
    # the 30 predicted ones: P = 1/3, R = 1, F = 1/2
    p, r, f = bowing_prf(_bow_motion(_sine(period=20.0, shift=10.0)), gt, FPS)
    assert np.isclose(p, 1 / 3) and r == 1.0 and np.isclose(f, 0.5)
    still = _bow_motion(np.full(300, 0.3))
    assert bowing_f1(still, still, FPS) == 1.0 and bowing_f1(still, gt, FPS) == 0.0


def test_bow_changes_of_a_synthetic_take_agree_with_the_oracle():
    """On the synthetic violinist's motion, the reversals of the hair coordinate fall within ±3
    frames of the sign changes of the oracle's bow velocity, one for one."""
    import warnings

    from violin_lightning import instrument as ins
    from violin_lightning.data.score import Note, Score
    from violin_lightning.data.synthetic import synthesize_take

    notes = [
        Note(p, 0.5 + 0.5 * i, 0.95 + 0.5 * i, 80) for i, p in enumerate([62, 64, 66, 67, 69, 71, 73, 74])
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        take = synthesize_take(Score(notes, name="scale"), performer=0, seed=0, audio="silent")
    x = take.model_tensor()
    frames, dirs = bow_changes(x, take.fps)
    v = ins.decode(x, take.fps).bow_velocity
    sign = np.sign(np.where(np.abs(v) > 0.02, v, 0.0))
    nz = np.flatnonzero(sign)
    flips = nz[1:][np.diff(sign[nz]) != 0]
    assert len(frames) == len(flips) == len(notes) - 1  # one bow per note
    assert np.all(np.abs(frames - flips) <= 3), (frames, flips)
    np.testing.assert_array_equal(dirs, sign[flips].astype(int))  # the direction the bow turns to
