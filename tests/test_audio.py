"""Violin audio: pitch agreement with pyin, determinism, loudness from the bow, realism, backends."""

from __future__ import annotations

import time
from types import SimpleNamespace

import librosa
import numpy as np
import pytest

from violin_lightning.data.audio import (
    check_sample_rate,
    fluidsynth_available,
    render_audio,
    render_fluidsynth,
    render_violin,
)
from violin_lightning.data.score import Note, Score
from violin_lightning.data.score.melody import generate_melody

SR = 24000
HOP = 240  # 10 ms analysis hop


def pyin_agreement(score: Score, y: np.ndarray, sr: int = SR) -> np.ndarray:
    """Per note: does the median pyin pitch over the note's voiced frames (40 ms after the onset to
    20 ms before the offset) lie within 50 cents of the note's pitch? For a double stop, within 50
    cents of either sounding pitch (pyin is monophonic). A note with no voiced frame disagrees."""
    f0, voiced, _ = librosa.pyin(y, fmin=170.0, fmax=2400.0, sr=sr, frame_length=1024, hop_length=HOP)
    t = librosa.times_like(f0, sr=sr, hop_length=HOP)
    midi = librosa.hz_to_midi(np.where(voiced, f0, np.nan))
    ok = []
    for n in score.notes:
        sounding = [n.pitch] + [
            m.pitch for m in score.notes if m is not n and m.start < n.end and m.end > n.start
        ]
        a, b = n.start + 0.04, n.end - 0.02
        if b <= a:
            a, b = n.start + 0.01, n.end
        sel = (t >= a) & (t <= b) & np.isfinite(midi)
        if not sel.any():
            ok.append(False)
            continue
        med = float(np.median(midi[sel]))
        ok.append(min(abs(med - p) for p in sounding) <= 0.5)
    return np.array(ok)


def test_pyin_agrees_with_the_score_on_generated_melodies():
    scores = [generate_melody(s, duration_s=8.0) for s in (101, 102, 103)]
    ok = np.concatenate([pyin_agreement(s, render_violin(s, seed=i)) for i, s in enumerate(scores)])
    assert len(ok) > 40
    assert ok.mean() >= 0.9, f"pyin agrees on {ok.mean():.1%} of {len(ok)} notes"


@pytest.mark.slow
def test_pyin_agrees_with_the_score_on_a_fixed_list_of_melodies():
    ok = []
    for seed in range(10):
        s = generate_melody(seed, duration_s=30.0)
        ok.append(pyin_agreement(s, render_violin(s, seed=seed)))
    ok = np.concatenate(ok)
    assert ok.mean() >= 0.9, f"pyin agrees on {ok.mean():.1%} of {len(ok)} notes"


def test_render_is_deterministic_per_seed_and_shaped():
    s = generate_melody(5, duration_s=6.0)
    a = render_violin(s, seed=3)
    b = render_violin(s, seed=3)
    c = render_violin(s, seed=4)
    assert a.dtype == np.float32 and a.ndim == 1
    assert np.array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-2
    assert np.all(np.isfinite(a)) and np.max(np.abs(a)) < 1.0
    # default length: the score's end plus 0.5 s, in whole 60 fps frames
    n_frames = int(np.ceil((s.duration + 0.5) * 60))
    assert len(a) == n_frames * SR // 60
    assert len(render_violin(s, duration=2.5)) == int(2.5 * SR)
    assert len(render_violin(s, sample_rate=44100, duration=1.0)) == 44100


def test_sample_rate_must_give_a_whole_mel_hop():
    assert check_sample_rate(24000, 60) == 400
    assert check_sample_rate(44100, 60) == 735
    with pytest.raises(ValueError, match="22050.*367.500"):
        render_violin(Score([Note(69, 0, 1)]), sample_rate=22050)


def _frame_rms(y, hop=400):
    n = len(y) // hop
    return np.sqrt(np.mean(y[: n * hop].reshape(n, hop).astype(np.float64) ** 2, axis=1))


def test_loudness_follows_bow_speed_and_force():
    fps, dur = 60, 8.0
    t = np.arange(int(dur * fps)) / fps
    speed = 0.05 + 0.75 * (0.5 - 0.5 * np.cos(2 * np.pi * 0.4 * t))  # 0.05..0.8 m/s, 2.5 s period
    s = Score([Note(69, 0.0, dur, 80)])
    y = render_violin(s, seed=0, bow_speed=speed, fps=fps)
    rms = _frame_rms(y)[30:-30]  # leave out the attack and the end
    r = np.corrcoef(np.log(rms), np.log(speed[30:-30]))[0, 1]
    assert r > 0.9, r
    # the sign of the bow velocity does not matter (down-bow and up-bow sound alike)
    y_signed = render_violin(
        s, seed=0, bow_speed=speed * np.sign(np.sin(2 * np.pi * 0.2 * t) + 1e-9), fps=fps
    )
    np.testing.assert_allclose(_frame_rms(y_signed)[60:-60].mean(), _frame_rms(y)[60:-60].mean(), rtol=0.05)
    # more bow force, louder
    const = np.full_like(t, 0.4)
    soft = _frame_rms(render_violin(s, seed=0, bow_speed=const, bow_force=np.full_like(t, 0.3)))[
        60:-60
    ].mean()
    hard = _frame_rms(render_violin(s, seed=0, bow_speed=const, bow_force=np.full_like(t, 1.5)))[
        60:-60
    ].mean()
    assert hard > 1.3 * soft


def test_loudness_follows_velocity_without_bow_curves():
    vels = [20, 50, 80, 110, 127]
    s = Score([Note(69, i * 1.0, i * 1.0 + 0.8, v) for i, v in enumerate(vels)])
    rms = _frame_rms(render_violin(s, seed=0))
    per_note = [rms[int((i + 0.2) * 60) : int((i + 0.7) * 60)].mean() for i in range(len(vels))]
    assert np.all(np.diff(per_note) > 0), per_note
    db = 20 * np.log10(per_note[-1] / per_note[0])
    assert 15 < db < 40, db  # pp to ff


def test_audio_is_not_cleaner_than_a_violin():
    # a sustained note: energy between the harmonics (bow noise, room) is present but well below the tone
    s = Score([Note(69, 0.0, 2.0, 90)])
    y = render_violin(s, seed=0)[int(0.5 * SR) : int(1.8 * SR)].astype(np.float64)
    spec = np.abs(np.fft.rfft(y * np.hanning(len(y)))) ** 2
    f = np.fft.rfftfreq(len(y), 1 / SR)
    near = np.abs(((f + 220) % 440) - 220) < 40  # within 40 Hz of a harmonic of 440 Hz (vibrato)
    band = (f > 300) & (f < 8000)
    between = spec[band & ~near].sum() / spec[band].sum()
    assert 10 ** (-5.0) < between < 10 ** (-1.0), between
    # the body colours the spectrum: harmonic amplitudes do not fall as a plain 1/k sawtooth does
    h = np.array([spec[np.argmin(np.abs(f - 440 * k))] for k in range(1, 9)]) ** 0.5
    saw = 1.0 / np.arange(1, 9)
    assert np.std(np.log(h / h[0]) - np.log(saw)) > 0.2
    # a rest is not digital silence (room noise floor)
    q = render_violin(Score([Note(69, 0.0, 0.5, 90)]), seed=0, duration=3.0)[int(2.5 * SR) :]
    assert 1e-5 < np.sqrt(np.mean(q.astype(np.float64) ** 2)) < 1e-2


def test_double_stop_sounds_both_pitches():
    both = Score([Note(62, 0.0, 1.5, 90), Note(69, 0.0, 1.5, 90)])
    y = render_violin(both, seed=0)[int(0.3 * SR) : int(1.4 * SR)].astype(np.float64)
    spec = np.abs(np.fft.rfft(y * np.hanning(len(y))))
    f = np.fft.rfftfreq(len(y), 1 / SR)

    def peak(hz):
        return spec[(f > hz * 0.97) & (f < hz * 1.03)].max()

    floor = np.median(spec[(f > 150) & (f < 1000)])
    assert peak(293.66) > 30 * floor and peak(440.0) > 30 * floor


def test_vibrato_comes_from_style():
    s = Score([Note(71, 0.0, 3.0, 90)])  # a stopped note (open strings get little vibrato)

    def spread(style):
        y = render_violin(s, seed=0, style=style)
        f0, v, _ = librosa.pyin(y, fmin=300, fmax=600, sr=SR, frame_length=1024, hop_length=HOP)
        m = librosa.hz_to_midi(f0[int(1.0 * SR / HOP) : int(2.8 * SR / HOP)])
        return np.nanstd(m), np.nanmedian(m)

    narrow, med_n = spread(SimpleNamespace(vibrato_width_semitones=0.05, vibrato_rate_hz=5.0))
    wide, med_w = spread(SimpleNamespace(vibrato_width_semitones=0.4, vibrato_rate_hz=6.5))
    assert wide > 3 * narrow
    assert abs(med_n - 71) < 0.1 and abs(med_w - 71) < 0.15
    # a sine of peak deviation w has standard deviation w / sqrt(2)
    assert wide == pytest.approx(0.4 / np.sqrt(2), rel=0.35)


def test_render_speed_is_far_above_real_time():
    s = generate_melody(0, duration_s=20.0)
    render_violin(Score(s.notes[:3]))  # table caches
    t0 = time.perf_counter()
    y = render_violin(s, seed=0)
    rt = len(y) / SR / (time.perf_counter() - t0)
    assert rt > 20, f"{rt:.0f}x real time"  # measured >= 100x on one core; loose for shared machines


def test_render_audio_dispatch():
    s = Score([Note(69, 0.0, 0.5, 80)])
    np.testing.assert_array_equal(render_audio(s, seed=2), render_violin(s, seed=2))
    with pytest.raises(ValueError, match="unknown audio backend 'sox'"):
        render_audio(s, backend="sox")


needs_fluidsynth = pytest.mark.skipif(
    not fluidsynth_available(), reason="fluidsynth or a GM soundfont is not installed"
)


@needs_fluidsynth
def test_fluidsynth_backend_renders_trimmed_violin():
    s = generate_melody(1, duration_s=8.0)
    y = render_audio(s, backend="fluidsynth", sample_rate=SR, seed=3, fps=60)  # numpy-only options ignored
    assert y.dtype == np.float32 and len(y) == int(round(s.duration * SR))
    assert np.sqrt(np.mean(y.astype(np.float64) ** 2)) > 1e-3
    ok = pyin_agreement(s, y)
    assert ok.mean() >= 0.7, ok.mean()


@needs_fluidsynth
def test_fluidsynth_runs_under_a_timeout():
    s = generate_melody(1, duration_s=8.0)
    with pytest.raises(RuntimeError, match="ran past"):
        render_fluidsynth(s, SR, timeout_s=1e-4)
