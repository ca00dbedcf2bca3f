"""Mel and MIDI rolls line up with motion frames."""

from __future__ import annotations

import numpy as np
import pretty_midi
import pytest

from tests._takes import make_midi, sine_audio
from violin_lightning.data.features import (
    DEFAULT_TARGET_SR,
    SILENCE_LOG_MEL,
    feature_sample_rate,
    frame_index,
    mel_spectrogram,
    midi_rolls,
)
from violin_lightning.data.score import Note, Score


def _click(duration: float, sr: int, times: tuple[float, ...]) -> np.ndarray:
    y = np.zeros(int(round(duration * sr)), np.float32)
    for t in times:
        y[int(round(t * sr))] = 1.0
    return y


def _energy(mel: np.ndarray) -> np.ndarray:
    return np.exp(mel).sum(axis=1)


@pytest.mark.parametrize("sr", [24000, 44100, 48000, 22050, 16000])
def test_click_lands_in_its_frame(sr):
    fps = 60
    times = (1.0, 2.0 + 0.4 / fps, 9.5)  # on a frame, off a frame, near the end
    mel = mel_spectrogram(_click(10.0, sr, times), sr, fps, n_frames=600)
    assert mel.shape == (600, 128) and mel.dtype == np.float32
    e = _energy(mel)
    for t in times:
        f = int(round(t * fps))
        lo, hi = f - 10, f + 11
        assert lo + int(np.argmax(e[lo:hi])) == f, (sr, t)


def test_resampling_only_when_hop_is_fractional():
    assert feature_sample_rate(44100, 60) == 44100
    assert feature_sample_rate(22050, 60) == DEFAULT_TARGET_SR
    assert feature_sample_rate(22050, 60, target_sr=44100) == 44100
    with pytest.raises(ValueError, match="whole hop"):
        feature_sample_rate(22050, 60, target_sr=22050)


def test_same_features_after_resampling():
    # A 440 Hz tone at 22.05 kHz resampled to 24 kHz vs the same tone made at 24 kHz.
    a = mel_spectrogram(sine_audio(3.0, 22050), 22050, 60, target_sr=24000, n_frames=180)
    b = mel_spectrogram(sine_audio(3.0, 24000), 24000, 60, n_frames=180)
    assert np.abs(a[10:-10] - b[10:-10]).max() < 0.05  # log units


def test_stereo_is_downmixed():
    y = sine_audio(2.0, 24000)
    st = np.stack([y, y], axis=1)
    np.testing.assert_allclose(mel_spectrogram(st, 24000, 60), mel_spectrogram(y, 24000, 60), atol=1e-5)


def test_length_padded_with_silence_and_trimmed():
    y = sine_audio(1.0, 24000)
    m = mel_spectrogram(y, 24000, 60, n_frames=90)
    assert m.shape == (90, 128)
    assert np.allclose(m[75:], SILENCE_LOG_MEL)  # n_fft/2 = 1024 samples = 2.6 frames after the end
    assert m[:55].max() > SILENCE_LOG_MEL + 5
    assert mel_spectrogram(y, 24000, 60, n_frames=30).shape == (30, 128)
    assert mel_spectrogram(y, 24000, 60).shape == (60, 128)


def test_tone_in_the_right_mel_bin():
    import librosa

    m = mel_spectrogram(sine_audio(2.0, 24000, freq=1000.0), 24000, 60, fmin=30.0)
    freqs = librosa.mel_frequencies(n_mels=130, fmin=30.0, fmax=12000.0)[1:-1]  # band centres
    peak = int(np.argmax(m[30]))
    assert abs(freqs[peak] - 1000.0) < (freqs[peak + 1] - freqs[peak - 1])


def test_note_marks_frame_round_t_fps():
    fps = 60
    notes = np.array([[1.0, 1.5, 60, 127], [2.0 + 0.49 / fps, 2.5, 61, 64], [3.0 + 0.51 / fps, 3.2, 62, 1]])
    r = midi_rolls(notes, 240, fps, 55, 102)
    assert r.shape == (240, 3, 48) and r.dtype == np.float32
    for (_on, off, p, v), f in zip(notes, (60, 120, 181)):
        k = int(p) - 55
        assert np.flatnonzero(r[:, 0, k]).tolist() == [f]
        active = np.flatnonzero(r[:, 1, k])
        assert active[0] == f and active[-1] == int(round(off * fps)) - 1
        np.testing.assert_allclose(r[active, 2, k], v / 127.0)
    # totals: onsets 3; frames 30 (60..89) + 30 (120..149) + 11 (181..191)
    assert r[:, 0].sum() == 3 and r[:, 1].sum() == 71
    assert r[:, 2].sum() == pytest.approx(30 + 30 * 64 / 127 + 11 / 127, rel=1e-6)


def test_overlapping_and_repeated_notes_against_reference():
    fps, F, pmin, pmax = 50, 200, 55, 102
    rng = np.random.default_rng(3)
    n = 40
    on = rng.uniform(-0.2, 4.0, n)
    off = on + rng.uniform(0.0, 0.6, n)
    pitch = rng.integers(50, 70, n)  # some outside the range, many repeats/overlaps
    vel = rng.integers(1, 128, n)
    notes = np.stack([on, off, pitch, vel], 1).astype(np.float64)
    r = midi_rolls(notes, F, fps, pmin, pmax)
    # independent dense reference: per frame, per pitch
    ref = np.zeros_like(r)
    for f in range(F):
        for o, e, p, v in notes:
            k = int(p) - pmin
            if not 0 <= k < pmax - pmin + 1:
                continue
            s = int(np.floor(o * fps + 0.5))
            en = max(int(np.floor(e * fps + 0.5)), s + 1)
            if f == s:
                ref[f, 0, k] = 1
            if s <= f < en:
                ref[f, 1, k] = 1
                ref[f, 2, k] = max(ref[f, 2, k], v / 127)
    np.testing.assert_allclose(r, ref, atol=1e-7)


def test_repeated_note_remarks_onset_and_loudest_wins():
    r = midi_rolls(np.array([[0.0, 1.0, 60, 40], [0.5, 1.5, 60, 100], [1.5, 2.0, 60, 20]]), 150, 60)
    k = 60 - 55
    assert np.flatnonzero(r[:, 0, k]).tolist() == [0, 30, 90]
    assert r[:, 1, k].sum() == 120
    np.testing.assert_allclose(r[29, 2, k], 40 / 127, rtol=1e-6)
    np.testing.assert_allclose(r[30:90, 2, k], 100 / 127, rtol=1e-6)
    np.testing.assert_allclose(r[90:120, 2, k], 20 / 127, rtol=1e-6)
    assert r[120:].sum() == 0


def test_short_note_gets_one_frame_and_inputs_agree():
    notes = [(1.0, 1.001, 70, 90), (0.2, 0.6, 56, 60)]
    pm = make_midi(notes)
    score = Score([Note(70, 1.0, 1.001, 90), Note(56, 0.2, 0.6, 60)])
    arr = np.array([[on, off, p, v] for on, off, p, v in notes])
    a, b, c = (midi_rolls(x, 100, 60) for x in (arr, pm, score))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    assert a[:, 1, 70 - 55].sum() == 1 and a[60, 1, 70 - 55] == 1


def test_empty_midi_gives_empty_rolls():
    r = midi_rolls(pretty_midi.PrettyMIDI(), 50, 60)
    assert r.shape == (50, 3, 48) and r.sum() == 0
    assert midi_rolls(np.zeros((0, 4)), 10, 60, 60, 61).shape == (10, 3, 2)


def test_frame_index_rounds_half_up():
    assert frame_index(np.array([0.0, 1 / 60, 2.5 / 60, 2.49 / 60]), 60).tolist() == [0, 1, 3, 2]


def test_frame_alignment_across_modalities():
    """A motion event, an audio click and a MIDI onset at the same time share one frame index."""
    from tests._takes import smooth_motion
    from violin_lightning import geometry

    fps, sr, F = 60, 44100, 300
    t_event = 2.7  # frame 162
    joints, violin, bow = smooth_motion(F, fps)
    f_true = int(round(t_event * fps))
    joints[f_true:, 40, 2] += 0.3  # a step in one joint (a hand lifts) at t_event
    x = geometry.to_model_tensor(joints, bow, violin)
    # motion frame of the event: where the violin-local height of the joint jumps most
    back = geometry.points_to_world(x[:, :73], violin)[:, 40, 2]
    f_motion = int(np.argmax(np.abs(np.diff(back)))) + 1
    mel = mel_spectrogram(_click(F / fps, sr, (t_event,)), sr, fps, n_frames=F)
    f_audio = int(np.argmax(_energy(mel)))
    rolls = midi_rolls(np.array([[t_event, t_event + 0.3, 69, 80]]), F, fps)
    f_midi = int(np.flatnonzero(rolls[:, 0].any(axis=1))[0])
    assert f_motion == f_audio == f_midi == f_true
