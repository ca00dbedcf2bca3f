"""Violin audio from a score.

The default backend, :func:`render_violin`, is a NumPy synthesiser that needs no system package:
a band-limited Helmholtz (sawtooth-like) harmonic series with a bow-position comb and a
dynamics-dependent brightness, vibrato that ramps in, slow pitch drift, a bowed attack with
scratch noise, a release that rings on, broadband bow noise, a violin body response (a few
resonances and the bridge hill) and a room (a short diffuse reverb and a noise floor). It is
deliberately no cleaner than a recorded violin.

The optional backend, :func:`render_fluidsynth`, renders through the ``fluidsynth`` command line
with a General MIDI soundfont (program 40, violin), always under a timeout.

Sample rates must give a whole-number mel hop at the motion frame rate: 24 kHz and 44.1 kHz work
at 60 fps, 22.05 kHz does not.
"""

from __future__ import annotations

import argparse
import glob
import os
import shutil
import subprocess
import tempfile
import time
from functools import lru_cache

import numpy as np
import scipy.signal as sps

from violin_lightning.data.score import GM_VIOLIN, Score
from violin_lightning.instrument import OPEN_STRINGS

DEFAULT_SAMPLE_RATE = 24000
#: Wavetable length (samples per period).
_TABLE = 2048
#: Output gain: a note of velocity 127 peaks near this before the soft limiter.
_GAIN = 0.35
#: Seconds of audio after the last note end when no duration is given.
TAIL_S = 0.5
#: Loudness range from velocity 1 to 127 (dB): pp to ff of a violin.
DYNAMIC_RANGE_DB = 32.0
#: Reference bow speed (m/s) and force (N) for full loudness when bow curves are given.
BOW_SPEED_REF = 0.6
BOW_FORCE_REF = 1.0
SOUNDFONT_GLOBS = (
    "/usr/share/sounds/sf2/*.sf2",
    "/usr/share/soundfonts/*.sf2",
    "/usr/share/sounds/sf3/*.sf3",
)


def check_sample_rate(sample_rate: int, fps: float) -> int:
    """The mel hop ``sample_rate / fps`` in samples; raises ``ValueError`` unless it is whole."""
    hop = sample_rate / fps
    if abs(hop - round(hop)) > 1e-9:
        raise ValueError(
            f"sample rate {sample_rate} Hz gives a mel hop of {hop:.3f} samples at {fps} fps; "
            "use a rate that is a whole multiple of the frame rate (e.g. 24000 or 44100 at 60 fps)"
        )
    return int(round(hop))


def _midi_hz(p):
    return 440.0 * np.exp((np.asarray(p, dtype=np.float64) - 69.0) * (np.log(2.0) / 12.0))


def _lerp(table: np.ndarray, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Linear interpolation in a table closed by one extra sample: ``table[idx] .. table[idx+1]``."""
    lo = table[idx]
    return lo + w * (table[idx + 1] - lo)


@lru_cache(maxsize=8)
def _wavetables(sample_rate: int) -> tuple[np.ndarray, np.ndarray]:
    """``(dark, bright)`` one-period tables ``[128, _TABLE]`` per MIDI pitch: a Helmholtz
    sawtooth spectrum (1/k) with a bow-position comb (bow at 1/9 of the string), band-limited to
    45% of the sample rate for a pitch 1 semitone sharp (vibrato room). The dark table adds a
    k^-0.8 tilt (soft playing)."""
    k = np.arange(1, _TABLE // 2)
    beta = 1.0 / 9.0
    comb = 0.15 + 0.85 * np.abs(np.sinc(k * beta))
    saw = comb / k
    dark = np.zeros((128, _TABLE))
    bright = np.zeros((128, _TABLE))
    for p in range(128):
        kmax = int(0.45 * sample_rate / (_midi_hz(p) * 2 ** (1.0 / 12.0)))
        kmax = max(1, min(kmax, len(k)))
        for out, tilt in ((bright, 0.0), (dark, 0.8)):
            spec = np.zeros(_TABLE // 2 + 1, dtype=np.complex128)
            spec[1 : kmax + 1] = -1j * saw[:kmax] * np.power(k[:kmax], -tilt)
            wave = np.fft.irfft(spec, n=_TABLE)
            out[p] = wave / np.max(np.abs(wave))
    # one extra sample closes the period for interpolation
    return np.concatenate([dark, dark[:, :1]], axis=1), np.concatenate([bright, bright[:, :1]], axis=1)


@lru_cache(maxsize=8)
def _body_ir(sample_rate: int) -> np.ndarray:
    """Impulse response (``[n]`` float64, 0.17 s) of the body: resonances near the air mode A0
    (~275 Hz), the corpus modes CBR/B1-/B1+ (~420, 470, 540 Hz), ~750 Hz and ~1.4 kHz, and the
    bridge hill (~2.5 kHz), in parallel with a direct path; then a 190 Hz high-pass (weak radiation
    below A0) and a 6.5 kHz low-pass."""
    modes = (
        (275.0, 10.0, 1.0),
        (420.0, 14.0, 0.6),
        (470.0, 18.0, 0.9),
        (540.0, 16.0, 0.8),
        (750.0, 10.0, 0.4),
        (1400.0, 6.0, 0.35),
        (2500.0, 2.5, 0.8),
    )
    n = int(0.17 * sample_rate)
    imp = np.zeros(n)
    imp[0] = 1.0
    ir = 0.35 * imp
    for f, q, g in modes:
        if f >= 0.45 * sample_rate:
            continue
        b, a = sps.iirpeak(f, q, fs=sample_rate)
        ir = ir + g * sps.lfilter(b, a, imp)
    hp = sps.butter(2, 190.0, btype="highpass", fs=sample_rate, output="sos")
    lp = sps.butter(2, min(6500.0, 0.45 * sample_rate), btype="lowpass", fs=sample_rate, output="sos")
    ir = sps.sosfilt(np.vstack([hp, lp]), ir)
    return ir * np.hanning(2 * n)[n:] ** 0.25  # taper the (already decayed) tail


@lru_cache(maxsize=8)
def _noise_filter(sample_rate: int):
    return sps.butter(
        2, [700.0, min(7000.0, 0.45 * sample_rate)], btype="bandpass", fs=sample_rate, output="sos"
    )


def _raised_cosine(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _frames_to_samples(curve: np.ndarray, fps: float, sample_rate: int, n: int, what: str) -> np.ndarray:
    curve = np.asarray(curve, dtype=np.float64).reshape(-1)
    if curve.size == 0 or not np.all(np.isfinite(curve)):
        raise ValueError(f"{what} must be a non-empty finite per-frame curve, got shape {curve.shape}")
    tf = np.arange(curve.size) / fps
    ts = np.arange(n) / sample_rate
    return np.interp(ts, tf, curve)


def render_violin(
    score: Score,
    sample_rate: int = DEFAULT_SAMPLE_RATE,
    seed: int = 0,
    duration: float | None = None,
    bow_speed: np.ndarray | None = None,
    bow_force: np.ndarray | None = None,
    fps: float = 60,
    style: object | None = None,
) -> np.ndarray:
    """Render ``score`` as violin-like audio: ``[round(duration * sample_rate)]`` float32 mono in
    [-1, 1].

    ``duration`` (s) defaults to the length of ``bow_speed`` (``F / fps``) when given, else the
    score's end plus ``TAIL_S``, rounded up to whole frames. ``bow_speed`` (m/s, sign ignored) and
    ``bow_force`` (N), per frame at ``fps``, set the loudness (amplitude ∝ (|v|/0.6)^0.9 ·
    (F/1)^0.3) and the brightness; without them the loudness follows each note's velocity over a
    ``DYNAMIC_RANGE_DB`` range. ``style`` may carry ``vibrato_rate_hz`` (default 5.5) and
    ``vibrato_width_semitones`` (peak deviation, default 0.2). Deterministic per ``seed``.

    The random draws come from one generator, in this order: per note (its release, pitch, phase,
    attack and swell), then the bow noise, the room, the body's share of the room and the noise floor.
    """
    check_sample_rate(sample_rate, fps)
    sr = int(sample_rate)
    if duration is None:
        if bow_speed is not None:
            duration = len(np.asarray(bow_speed).reshape(-1)) / fps
        else:
            duration = np.ceil((score.duration + TAIL_S) * fps) / fps
    n_total = int(round(float(duration) * sr))
    if n_total <= 0:
        return np.zeros(0, dtype=np.float32)
    rng = np.random.default_rng([int(seed), 0x7A1])
    vibrato = _vibrato_of(style)
    bow_amp, bright_curve = _bow_curves(bow_speed, bow_force, fps, sr, n_total)
    tone, bow_env = _play_notes(score, rng, sr, n_total, vibrato, bow_amp is None, bright_curve)
    if bow_amp is not None:
        tone *= bow_amp
        bow_env *= bow_amp
    noise = sps.sosfilt(_noise_filter(sr), rng.standard_normal(n_total, dtype=np.float32))
    x = tone + 0.12 * bow_env * noise
    return _body_and_room(x, rng, sr, n_total)


def _vibrato_of(style: object | None) -> tuple[float, float]:
    """``(rate_hz, width_semitones)`` of ``style``'s vibrato (defaults 5.5 Hz, 0.2 semitones)."""
    vib_rate = getattr(style, "vibrato_rate_hz", None)
    vib_rate = 5.5 if vib_rate is None else float(vib_rate)
    vib_width = getattr(style, "vibrato_width_semitones", None)
    vib_width = 0.2 if vib_width is None else float(vib_width)
    return vib_rate, vib_width


def _bow_curves(bow_speed, bow_force, fps: float, sr: int, n_total: int):
    """``(amplitude, brightness)`` per sample from the bow's speed and force per frame, or
    ``(None, None)`` without bow curves (the notes' velocities set the loudness then)."""
    if bow_speed is None:
        if bow_force is not None:
            raise ValueError("bow_force needs bow_speed")
        return None, None
    v = np.abs(_frames_to_samples(bow_speed, fps, sr, n_total, "bow_speed"))
    bow_amp = np.power(np.minimum(v / BOW_SPEED_REF, 3.0), 0.9)
    if bow_force is not None:
        force = np.maximum(_frames_to_samples(bow_force, fps, sr, n_total, "bow_force"), 0.0)
        bow_amp = bow_amp * np.power(np.minimum(force / BOW_FORCE_REF, 3.0), 0.3)
        bright_curve = np.clip(0.25 + 0.5 * force / BOW_FORCE_REF, 0.0, 1.0)
    else:
        bright_curve = np.clip(0.2 + 0.6 * np.minimum(v / BOW_SPEED_REF, 1.0), 0.0, 1.0)
    return bow_amp, bright_curve


def _play_notes(score: Score, rng, sr: int, n_total: int, vibrato, by_velocity: bool, bright_curve):
    """The notes' tone and bow envelope (where and how hard the bow is on the string, which drives the
    bow noise), ``[n_total]`` each. A new onset stops the ringing of earlier notes (the bow or finger
    takes the string): each note is cut at the next onset after it, ignoring notes of its own chord."""
    dark, bright = _wavetables(sr)
    tone = np.zeros(n_total)
    bow_env = np.zeros(n_total)
    onsets = np.unique(np.round([n.start for n in score.notes], 6))
    prev_slur = -1
    prev_end = -1.0
    for note in score.notes:
        i0 = int(round(note.start * sr))
        if i0 >= n_total:
            continue
        dur = max(note.end - note.start, 1.0 / sr)
        is_open = note.pitch in OPEN_STRINGS
        tau = rng.uniform(0.2, 0.3) if is_open else rng.uniform(0.05, 0.1)  # release time constant
        k_next = np.searchsorted(onsets, note.start + 0.03, side="right")
        t_cut = onsets[k_next] - note.start if k_next < len(onsets) else np.inf  # next onset, from this one
        t_cut = max(t_cut, dur)
        i2 = min(n_total, i0 + int(round(min(dur + 3.0 * tau, t_cut + 0.06) * sr)))
        t = np.arange(i2 - i0) / sr
        legato = note.slur >= 0 and note.slur == prev_slur and abs(note.start - prev_end) < 0.03
        prev_slur, prev_end = note.slur, note.end
        dev = _pitch_deviation(rng, t, dur, is_open, legato, vibrato, sr)
        wave = _wave(rng, note, dev, sr, dark, bright, None if bright_curve is None else bright_curve[i0:i2])
        env, on_bow = _envelope(rng, t, dur, tau, t_cut, legato, sr)
        level = 10.0 ** ((note.velocity - 127.0) / 127.0 * DYNAMIC_RANGE_DB / 20.0) if by_velocity else 1.0
        tone[i0:i2] += level * env * wave
        bow_env[i0:i2] += level * on_bow
    return tone, bow_env


def _pitch_deviation(
    rng, t: np.ndarray, dur: float, is_open: bool, legato: bool, vibrato, sr: int
) -> np.ndarray:
    """A note's pitch deviation (semitones) over ``t``: vibrato ramped in after 150-300 ms on notes
    over 300 ms (a quarter as wide on open strings), slow drift, and a glitch at a bowed attack."""
    vib_rate, vib_width = vibrato
    dev = np.zeros_like(t)
    if dur > 0.3:
        delay = rng.uniform(0.15, 0.3)
        width = vib_width * rng.uniform(0.8, 1.2) * (0.25 if is_open else 1.0)
        rate = vib_rate * rng.uniform(0.93, 1.07)
        ramp = _raised_cosine((t - delay) / 0.3)
        dev += width * ramp * np.sin(2 * np.pi * rate * t + rng.uniform(0, 2 * np.pi))
    for _ in range(2):
        dev += rng.uniform(0.01, 0.03) * np.sin(
            2 * np.pi * rng.uniform(0.3, 2.0) * t + rng.uniform(0, 2 * np.pi)
        )
    if not legato:
        n_g = min(len(t), int(0.08 * sr))
        dev[:n_g] += rng.uniform(-0.25, 0.25) * np.exp(-t[:n_g] / 0.015)
    return dev


def _wave(rng, note, dev: np.ndarray, sr: int, dark, bright, bright_curve) -> np.ndarray:
    """A note's waveform from the wavetables at its pitch plus ``dev``, from a random phase: between
    the dark and the bright table by ``bright_curve`` per sample, else by the note's velocity."""
    f = _midi_hz(note.pitch + dev)
    phase = rng.uniform() + np.cumsum(f) / sr
    pos = (phase - np.floor(phase)) * _TABLE
    idx = pos.astype(np.intp)
    w = pos - idx
    p = int(np.clip(note.pitch, 0, 127))
    if bright_curve is not None:
        wave_d = _lerp(dark[p], idx, w)
        return wave_d + bright_curve * (_lerp(bright[p], idx, w) - wave_d)
    mix = float(np.clip(note.velocity / 127.0, 0.05, 1.0))
    return _lerp(dark[p] + mix * (bright[p] - dark[p]), idx, w)


def _envelope(rng, t: np.ndarray, dur: float, tau: float, t_cut: float, legato: bool, sr: int):
    """A note's envelope (a bowed attack, a sustain with a small swell or fade, a free release after
    the note's end, cut at ``t_cut``) and its bow envelope (the envelope while the bow is on the
    string, plus the scratch of a bow change)."""
    attack = 0.012 if legato else rng.uniform(0.03, 0.06)
    n_att = min(len(t), int(attack * sr) + 1)
    env = 1.0 + rng.uniform(-0.12, 0.12) * np.minimum(t / dur, 1.0)
    env[:n_att] *= _raised_cosine(t[:n_att] / attack)
    after = t > dur
    env[after] *= np.exp(-(t[after] - dur) / tau)
    cut = t > t_cut
    env[cut] *= np.exp(-(t[cut] - t_cut) / 0.012)
    on_bow = np.where(after, 0.0, env)
    if not legato:
        n_scr = min(len(t), int(min(0.1, dur) * sr))
        on_bow[:n_scr] += 1.5 * np.exp(-t[:n_scr] / 0.02)  # scratch at the bow change
    return env, on_bow


def _body_and_room(x: np.ndarray, rng, sr: int, n_total: int) -> np.ndarray:
    """``x`` through the body and the room in one convolution (the body IR, plus the body IR through a
    diffuse exponential tail: RT60 0.45-0.7 s, 8 ms pre-delay), a noise floor 58 dB below full scale
    and a soft limiter (keeps ff below full scale): float32."""
    rt60 = rng.uniform(0.45, 0.7)
    n_ir = int(0.6 * sr)
    ti = np.arange(n_ir) / sr
    room = rng.standard_normal(n_ir) * np.exp(-6.91 * ti / rt60)
    room[: int(0.008 * sr)] = 0.0
    room = sps.sosfilt(sps.butter(1, 4000.0, fs=sr, output="sos"), room)
    room /= np.sqrt(np.sum(room**2))
    body = _body_ir(sr)
    ir = rng.uniform(0.25, 0.4) * sps.fftconvolve(body, room)
    ir[: len(body)] += body
    y = sps.oaconvolve(x.astype(np.float32), ir.astype(np.float32))[:n_total].astype(np.float64)
    floor = sps.sosfilt(
        sps.butter(1, 1500.0, fs=sr, output="sos"), rng.standard_normal(n_total, dtype=np.float32)
    )
    y = _GAIN * y + 10 ** (-58.0 / 20.0) * floor / (np.std(floor) + 1e-12)
    y = np.tanh(y)
    return y.astype(np.float32)


# --------------------------------------------------------------------------------------------------
# FluidSynth


def find_soundfont() -> str | None:
    """The first General MIDI soundfont found in the usual system folders, or None."""
    for pattern in SOUNDFONT_GLOBS:
        found = sorted(glob.glob(pattern))
        if found:
            # prefer a real file over the Debian "default-GM" alternatives link when both exist
            real = [f for f in found if not os.path.islink(f)]
            return (real or found)[0]
    return None


def fluidsynth_available() -> bool:
    """Whether the ``fluidsynth`` command and a soundfont are installed."""
    return shutil.which("fluidsynth") is not None and find_soundfont() is not None


def render_fluidsynth(
    score: Score,
    sample_rate: int = DEFAULT_SAMPLE_RATE,
    soundfont: str | None = None,
    timeout_s: float = 60,
    duration: float | None = None,
    program: int = GM_VIOLIN,
) -> np.ndarray:
    """Render ``score`` with the ``fluidsynth`` command line and a GM soundfont (``program`` 40,
    violin) as float32 mono, trimmed (or zero-padded) to ``duration`` s (default: the score's end),
    so a held or unterminated note cannot run on. Raises ``RuntimeError`` when fluidsynth or the
    soundfont is missing, fails, or runs past ``timeout_s``."""
    import soundfile as sf

    exe = shutil.which("fluidsynth")
    soundfont = soundfont or find_soundfont()
    if exe is None or soundfont is None:
        raise RuntimeError(
            "fluidsynth backend needs the fluidsynth command and a GM soundfont (apt: fluidsynth fluid-soundfont-gm)"
        )
    if not os.path.exists(soundfont):
        raise RuntimeError(f"soundfont {soundfont!r} does not exist")
    n = int(round((score.duration if duration is None else duration) * sample_rate))
    with tempfile.TemporaryDirectory() as tmp:
        mid = os.path.join(tmp, "score.mid")
        wav = os.path.join(tmp, "score.wav")
        score.to_pretty_midi(program=program).write(mid)
        cmd = [
            exe,
            "-ni",
            "-q",
            "-g",
            "0.7",
            "-r",
            str(int(sample_rate)),
            "-T",
            "wav",
            "-F",
            wav,
            soundfont,
            mid,
        ]
        try:
            proc = subprocess.run(cmd, capture_output=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as e:
            raise RuntimeError(f"fluidsynth ran past {timeout_s} s on score {score.name!r}") from e
        if proc.returncode != 0 or not os.path.exists(wav):
            raise RuntimeError(
                f"fluidsynth failed on score {score.name!r} (rc {proc.returncode}): "
                f"{proc.stderr.decode(errors='ignore')[-500:]}"
            )
        y, sr = sf.read(wav, dtype="float32", always_2d=True)
    if sr != sample_rate:
        raise RuntimeError(f"fluidsynth wrote {sr} Hz, asked for {sample_rate} Hz")
    y = y.mean(axis=1)
    out = np.zeros(n, dtype=np.float32)
    out[: min(n, len(y))] = y[:n]
    return out


#: Keyword arguments of :func:`render_violin` that have no meaning for FluidSynth (it plays the
#: score's velocities); :func:`render_audio` drops them for that backend.
_NUMPY_ONLY = ("seed", "bow_speed", "bow_force", "fps", "style")


def render_audio(score: Score, backend: str = "numpy", **kw) -> np.ndarray:
    """Render with ``backend`` ``"numpy"`` (:func:`render_violin`, the default) or
    ``"fluidsynth"`` (:func:`render_fluidsynth`); keyword arguments go to that function, except that
    ``seed``, ``bow_speed``, ``bow_force``, ``fps`` and ``style`` are ignored by FluidSynth."""
    if backend == "numpy":
        return render_violin(score, **kw)
    if backend == "fluidsynth":
        return render_fluidsynth(score, **{k: v for k, v in kw.items() if k not in _NUMPY_ONLY})
    raise ValueError(f"unknown audio backend {backend!r}; use 'numpy' or 'fluidsynth'")


def main(argv: list[str] | None = None) -> None:
    """Render a generated melody (or a MIDI file) to a WAV file; ``--benchmark`` reports speed."""
    from violin_lightning.data.score.melody import generate_melody
    from violin_lightning.data.score.midi import score_from_midi

    ap = argparse.ArgumentParser(description="Render violin audio from a MIDI file or a generated melody.")
    ap.add_argument("--midi", help="MIDI file to render (default: a generated melody)")
    ap.add_argument("--seed", type=int, default=0, help="melody and synthesiser seed")
    ap.add_argument("--duration", type=float, default=30.0, help="generated melody length (s)")
    ap.add_argument("--sample-rate", type=int, default=DEFAULT_SAMPLE_RATE)
    ap.add_argument("--backend", choices=("numpy", "fluidsynth"), default="numpy")
    ap.add_argument("--out", help="output WAV path")
    ap.add_argument("--benchmark", action="store_true", help="print the real-time factor")
    args = ap.parse_args(argv)
    score = score_from_midi(args.midi) if args.midi else generate_melody(args.seed, duration_s=args.duration)
    kw = {"sample_rate": args.sample_rate}
    if args.backend == "numpy":
        kw["seed"] = args.seed
        render_violin(Score(score.notes[:4], "warmup"), **kw)  # fill the table caches
    t0 = time.perf_counter()
    y = render_audio(score, backend=args.backend, **kw)
    dt = time.perf_counter() - t0
    if args.benchmark:
        print(
            f"{len(y) / args.sample_rate:.1f} s of audio in {dt:.3f} s: {len(y) / args.sample_rate / dt:.0f}x real time"
        )
    if args.out:
        import soundfile as sf

        sf.write(args.out, y, args.sample_rate)


if __name__ == "__main__":
    main()
