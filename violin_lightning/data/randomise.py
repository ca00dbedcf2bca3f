"""Randomised renderings of a score: another violin, in another room, through another chain, over
noise and an accompaniment. Beside :mod:`.audio` (the NumPy synthesiser); like it, it needs no
system package, no soundfont and no recorded sample: every sound is made here from parameters.

T, the transcriber, trains on these renderings so that it hears violins other than the synthetic
violinist's own (``data.t_renderings``). The parts, each usable alone:

* :func:`draw_conditions` ``(seed)``: one seeded, reproducible draw of every parameter, a
  JSON-serialisable dict (it goes to the prepared cache with the rendering it made);
* :func:`render_randomised` ``(score, sr, draws)``: the score played by the drawn instrument, in the
  drawn room, over the drawn accompaniment and noise, through the drawn chain;
* :func:`render_instrument`, :func:`apply_room` (and :func:`room_ir`), :func:`add_noise`,
  :func:`accompaniment` with :func:`mix_at_snr`, :func:`apply_chain`: the stages, which also apply
  to audio from anywhere else (a FluidSynth rendering, a recording).

:data:`RANGES` holds every range drawn; ``docs/guided.md`` ("Randomised renderings") documents them.
Every random number comes from ``numpy.random.default_rng`` seeded with the stage's seed, so the same
draws give the same audio on any machine up to float rounding.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.signal as sps

from violin_lightning.data.audio import _midi_hz, _raised_cosine
from violin_lightning.data.score import Note, Score

#: Version of the draws' layout (written with every draw).
DRAWS_VERSION = 1
#: Wavetable length (samples per period) of the randomised instruments.
_TABLE = 2048
NOISE_KINDS = ("white", "pink", "hum", "room")
TIMBRES = ("piano", "strings")
DISTANCES = {"close": 12.0, "distant": -3.0}
#: Seeds of :func:`draw_conditions` from here up are never drawn for training (held-out conditions).
HELD_OUT_SEED = 2**31

#: Every range :func:`draw_conditions` draws from (uniform unless said otherwise). Frozen on the
#: validation pieces with the NumPy audio alone; ``docs/guided.md`` says when.
RANGES: dict = {
    "instrument": {
        # harmonic spectrum: amplitude of harmonic k ~ comb(k * bow_position) / k^(1 + tilt)
        "spectral_tilt": (-0.35, 0.6),  # 0: the Helmholtz 1/k; > 0 darker (a student violin), < 0 brighter
        "bow_position": (1 / 14, 1 / 5),  # bow-bridge distance / string length (the comb's notches)
        "odd_even_db": (-4.0, 4.0),  # even harmonics' level against the odd ones
        "harmonic_jitter_db": (0.0, 6.0),  # per-harmonic irregularity (std, dB), fixed per instrument
        # body: the air and corpus modes of audio._body_ir, each moved and re-weighted
        "mode_shift": (0.88, 1.12),  # per mode, frequency factor
        "mode_q": (0.6, 1.6),  # per mode, Q factor
        "mode_gain": (0.35, 1.7),  # per mode, gain factor
        "bridge_hill_hz": (1900.0, 3300.0),
        "bridge_hill_gain": (0.15, 1.6),  # a student violin's hill is weak, a fine old one's strong
        "body_direct": (0.15, 0.6),  # the body's direct path against its resonances
        "body_lowcut_hz": (140.0, 260.0),
        "body_highcut_hz": (4500.0, 9500.0),
        "bow_noise": (0.02, 0.35),  # broadband bow noise against the tone (audio.py: 0.12)
        "attack_s": (0.012, 0.12),
        "scratch": (0.0, 3.0),  # scratch at a bow change (audio.py: 1.5)
        "vibrato_rate_hz": (4.0, 7.5),
        "vibrato_depth_semitones": (0.0, 0.45),  # peak deviation
        "vibrato_delay_s": (0.05, 0.5),
        "portamento_prob": (0.0, 0.5),  # share of note changes that glide
        "portamento_s": (0.03, 0.12),
        "swell_db": (0.0, 8.0),  # per-note crescendo/decrescendo depth
        "phrase_swell_db": (0.0, 6.0),  # slow level changes across phrases
        "dynamic_range_db": (18.0, 40.0),  # velocity 1 .. 127
        "release_s": (0.03, 0.25),
    },
    "room": {
        "rt60_s": (0.0, 2.5),
        "predelay_s": (0.0, 0.03),
        "distance_p_close": 0.5,  # close microphone, else distant
        "drr_close_db": (6.0, 18.0),  # direct-to-reverberant ratio
        "drr_distant_db": (-8.0, 4.0),
        "n_early": (3, 12),  # early reflections (integer)
        "early_span_s": (0.008, 0.06),
    },
    "chain": {
        "eq_tilt_db_per_octave": (-3.0, 3.0),  # around 1 kHz
        "lowcut_hz": (20.0, 300.0),
        "highcut_hz": (3500.0, 12000.0),  # the microphone/preamp roll-off
        "p_highcut": 0.5,
        "codec_lowpass_hz": (8000.0, 16000.0),  # a steep low-pass, as a lossy codec's
        "p_codec": 0.5,
        "sample_rate_hz": (16000, 96000),  # resampled there and back (log-uniform, integer)
        "p_resample": 0.5,
        "gain_db": (-30.0, 10.0),  # on a peak of -6 dBFS: a 40 dB range, the top clips
        "clip_drive": (1.0, 6.0),
        "p_clip": 0.3,
        "compress_threshold_db": (-30.0, -8.0),  # against the peak
        "compress_ratio": (1.5, 8.0),
        "p_compress": 0.4,
        "dc_offset": (-0.02, 0.02),
    },
    "noise": {
        "p_noise": 0.8,
        "kinds": NOISE_KINDS,  # one, uniformly
        "snr_db": (10.0, 40.0),
    },
    "accompaniment": {
        "p_accompaniment": 0.5,
        "timbres": TIMBRES,  # one, uniformly
        "p_from_score": 0.7,  # the harmony of the score's notes, else generated chords
        "snr_db": (-5.0, 20.0),  # violin against accompaniment
    },
}


# ----------------------------------------------------------------------------------------- draws


def _u(rng, lo_hi) -> float:
    lo, hi = lo_hi
    return float(rng.uniform(lo, hi))


def draw_conditions(seed: int) -> dict:
    """One seeded draw of every parameter of :func:`render_randomised` (JSON-serialisable: floats,
    ints, strings, bools, lists, ``None`` for a stage left out). Same seed, same draws."""
    rng = np.random.default_rng([int(seed), 0x5EED, DRAWS_VERSION])
    R = RANGES
    ri = R["instrument"]
    n_modes = len(_BODY_MODES)
    inst = {k: _u(rng, ri[k]) for k in (
        "spectral_tilt", "bow_position", "odd_even_db", "harmonic_jitter_db", "bridge_hill_hz", "bridge_hill_gain",
        "body_direct", "body_lowcut_hz", "body_highcut_hz", "bow_noise", "attack_s", "scratch", "vibrato_rate_hz",
        "vibrato_depth_semitones", "vibrato_delay_s", "portamento_prob", "portamento_s", "swell_db",
        "phrase_swell_db", "dynamic_range_db", "release_s")}  # fmt: skip
    inst["mode_shift"] = [float(v) for v in rng.uniform(*ri["mode_shift"], n_modes)]
    inst["mode_q"] = [float(v) for v in rng.uniform(*ri["mode_q"], n_modes)]
    inst["mode_gain"] = [float(v) for v in rng.uniform(*ri["mode_gain"], n_modes)]
    inst["seed"] = int(rng.integers(2**31))
    rr = R["room"]
    close = bool(rng.uniform() < rr["distance_p_close"])
    room = {
        "rt60_s": _u(rng, rr["rt60_s"]),
        "predelay_s": _u(rng, rr["predelay_s"]),
        "distance": "close" if close else "distant",
        "drr_db": _u(rng, rr["drr_close_db"] if close else rr["drr_distant_db"]),
        "n_early": int(rng.integers(rr["n_early"][0], rr["n_early"][1] + 1)),
        "early_span_s": _u(rng, rr["early_span_s"]),
        "seed": int(rng.integers(2**31)),
    }
    rc = R["chain"]
    lo_sr, hi_sr = rc["sample_rate_hz"]
    chain = {
        "eq_tilt_db_per_octave": _u(rng, rc["eq_tilt_db_per_octave"]),
        "lowcut_hz": float(math.exp(rng.uniform(math.log(rc["lowcut_hz"][0]), math.log(rc["lowcut_hz"][1])))),
        "highcut_hz": _u(rng, rc["highcut_hz"]) if rng.uniform() < rc["p_highcut"] else None,
        "codec_lowpass_hz": _u(rng, rc["codec_lowpass_hz"]) if rng.uniform() < rc["p_codec"] else None,
        "sample_rate_hz": (
            int(round(math.exp(rng.uniform(math.log(lo_sr), math.log(hi_sr)))))
            if rng.uniform() < rc["p_resample"]
            else None
        ),  # fmt: skip
        "gain_db": _u(rng, rc["gain_db"]),
        "clip_drive": _u(rng, rc["clip_drive"]) if rng.uniform() < rc["p_clip"] else None,
        "compress_threshold_db": _u(rng, rc["compress_threshold_db"]),
        "compress_ratio": _u(rng, rc["compress_ratio"]) if rng.uniform() < rc["p_compress"] else None,
        "dc_offset": _u(rng, rc["dc_offset"]),
    }
    rn = R["noise"]
    noise = None
    if rng.uniform() < rn["p_noise"]:
        noise = {"kind": str(rn["kinds"][int(rng.integers(len(rn["kinds"])))]), "snr_db": _u(rng, rn["snr_db"]),
                 "seed": int(rng.integers(2**31))}  # fmt: skip
    ra = R["accompaniment"]
    acc = None
    if rng.uniform() < ra["p_accompaniment"]:
        acc = {"timbre": str(ra["timbres"][int(rng.integers(len(ra["timbres"])))]),
               "from_score": bool(rng.uniform() < ra["p_from_score"]), "snr_db": _u(rng, ra["snr_db"]),
               "seed": int(rng.integers(2**31))}  # fmt: skip
    return {"version": DRAWS_VERSION, "seed": int(seed), "instrument": inst, "room": room, "chain": chain,
            "noise": noise, "accompaniment": acc}  # fmt: skip


# ----------------------------------------------------------------------------------- instrument

#: (frequency Hz, Q, gain) of the body's modes, as :func:`violin_lightning.data.audio._body_ir`
#: (the bridge hill is drawn on its own).
_BODY_MODES = ((275.0, 10.0, 1.0), (420.0, 14.0, 0.6), (470.0, 18.0, 0.9), (540.0, 16.0, 0.8), (750.0, 10.0, 0.4),
               (1400.0, 6.0, 0.35))  # fmt: skip


def body_ir(sr: int, inst: dict) -> np.ndarray:
    """The drawn body's impulse response ``[n]`` float64 (0.17 s): its modes and bridge hill in
    parallel with a direct path, between its low and high cut."""
    n = int(0.17 * sr)
    imp = np.zeros(n)
    imp[0] = 1.0
    ir = inst["body_direct"] * imp
    modes = [(f * s, q * qs, g * gs) for (f, q, g), s, qs, gs in
             zip(_BODY_MODES, inst["mode_shift"], inst["mode_q"], inst["mode_gain"])]  # fmt: skip
    modes.append((inst["bridge_hill_hz"], 2.5, inst["bridge_hill_gain"]))
    for f, q, g in modes:
        if f >= 0.45 * sr:
            continue
        b, a = sps.iirpeak(f, q, fs=sr)
        ir = ir + g * sps.lfilter(b, a, imp)
    hp = sps.butter(2, inst["body_lowcut_hz"], btype="highpass", fs=sr, output="sos")
    lp = sps.butter(2, min(inst["body_highcut_hz"], 0.45 * sr), btype="lowpass", fs=sr, output="sos")
    ir = sps.sosfilt(np.vstack([hp, lp]), ir)
    return ir * np.hanning(2 * n)[n:] ** 0.25


def _instrument_tables(sr: int, inst: dict, pitches) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """``{pitch: (dark, bright)}`` one-period tables (closed by one extra sample) of the drawn
    harmonic spectrum, band-limited to 45 % of ``sr`` a semitone sharp."""
    k = np.arange(1, _TABLE // 2)
    comb = 0.12 + 0.88 * np.abs(np.sinc(k * inst["bow_position"]))
    rng = np.random.default_rng([inst["seed"], 1])
    jitter = 10 ** (rng.normal(0.0, 1.0, len(k)) * inst["harmonic_jitter_db"] / 20.0)
    even = np.where(k % 2 == 0, 10 ** (inst["odd_even_db"] / 20.0), 1.0)
    amp = comb * jitter * even / np.power(k, 1.0 + inst["spectral_tilt"])
    out = {}
    for p in sorted({int(np.clip(p, 0, 127)) for p in pitches}):
        kmax = int(0.45 * sr / (_midi_hz(p) * 2 ** (1.0 / 12.0)))
        kmax = max(1, min(kmax, len(k)))
        pair = []
        for tilt in (0.8, 0.0):
            spec = np.zeros(_TABLE // 2 + 1, dtype=np.complex128)
            spec[1 : kmax + 1] = -1j * amp[:kmax] * np.power(k[:kmax], -tilt)
            wave = np.fft.irfft(spec, n=_TABLE)
            wave /= np.max(np.abs(wave)) + 1e-12
            pair.append(np.concatenate([wave, wave[:1]]))
        out[p] = (pair[0], pair[1])
    return out


def _as_score(score_or_notes) -> Score:
    if isinstance(score_or_notes, Score):
        return score_or_notes
    a = np.asarray(score_or_notes, np.float64).reshape(-1, 4)
    return Score(
        [Note(int(round(p)), float(s), float(e), int(np.clip(round(v), 1, 127))) for s, e, p, v in a]
    )


def render_instrument(score, sr: int, inst: dict, n_samples: int | None = None) -> np.ndarray:
    """``score`` (a :class:`Score` or notes ``[N, 4]``) played by the drawn instrument ``inst`` (the
    ``"instrument"`` part of :func:`draw_conditions`), dry: ``[n_samples]`` float64 (default: the
    score's end plus 0.5 s). The loudness follows the velocities over the drawn dynamic range, with
    swells; a new onset cuts the notes before it (as :func:`.audio.render_violin`)."""
    score = _as_score(score)
    sr = int(sr)
    n = int(round((score.duration + 0.5) * sr)) if n_samples is None else int(n_samples)
    tone = np.zeros(n)
    bow_env = np.zeros(n)
    if n == 0 or not score.notes:
        return tone
    rng = np.random.default_rng([inst["seed"], 2])
    tables = _instrument_tables(sr, inst, [nt.pitch for nt in score.notes])
    onsets = np.unique(np.round([nt.start for nt in score.notes], 6))
    prev_pitch, prev_end, prev_slur = None, -1.0, -1
    for note in score.notes:
        i0 = int(round(note.start * sr))
        if i0 >= n:
            continue
        dur = max(note.end - note.start, 1.0 / sr)
        tau = inst["release_s"] * rng.uniform(0.7, 1.3)
        k_next = np.searchsorted(onsets, note.start + 0.03, side="right")
        t_cut = max(onsets[k_next] - note.start if k_next < len(onsets) else np.inf, dur)
        i2 = min(n, i0 + int(round(min(dur + 3.0 * tau, t_cut + 0.06) * sr)))
        t = np.arange(i2 - i0) / sr
        connected = abs(note.start - prev_end) < 0.03
        legato = connected and note.slur >= 0 and note.slur == prev_slur
        # pitch: vibrato after its delay on notes long enough, slow drift, a glide from the last note
        dev = np.zeros_like(t)
        if dur > 0.25:
            ramp = _raised_cosine((t - inst["vibrato_delay_s"] * rng.uniform(0.7, 1.3)) / 0.3)
            rate = inst["vibrato_rate_hz"] * rng.uniform(0.93, 1.07)
            dev += inst["vibrato_depth_semitones"] * rng.uniform(0.7, 1.2) * ramp * np.sin(
                2 * np.pi * rate * t + rng.uniform(0, 2 * np.pi))  # fmt: skip
        dev += rng.uniform(0.005, 0.03) * np.sin(
            2 * np.pi * rng.uniform(0.3, 2.0) * t + rng.uniform(0, 2 * np.pi)
        )
        if (
            connected
            and prev_pitch is not None
            and prev_pitch != note.pitch
            and rng.uniform() < inst["portamento_prob"]
        ):
            g = min(inst["portamento_s"], 0.5 * dur)
            dev += (prev_pitch - note.pitch) * (1.0 - _raised_cosine(t / g))
        f = _midi_hz(note.pitch + dev)
        phase = rng.uniform() + np.cumsum(f) / sr
        pos = (phase - np.floor(phase)) * _TABLE
        idx = pos.astype(np.intp)
        w = pos - idx
        dark, bright = tables[int(np.clip(note.pitch, 0, 127))]
        mix = float(np.clip(note.velocity / 127.0, 0.05, 1.0))
        table = dark + mix * (bright - dark)
        wave = table[idx] + w * (table[idx + 1] - table[idx])
        # envelope: attack, a swell over the note, release after its end, cut at the next onset
        attack = 0.012 if legato else inst["attack_s"] * rng.uniform(0.7, 1.3)
        swell_db = inst["swell_db"] * rng.uniform(-1.0, 1.0)
        shape = np.sin(np.pi * np.minimum(t / dur, 1.0)) if rng.uniform() < 0.5 else np.minimum(t / dur, 1.0)
        env = 10 ** (swell_db * shape / 20.0)
        n_att = min(len(t), int(attack * sr) + 1)
        env[:n_att] *= _raised_cosine(t[:n_att] / attack)
        after = t > dur
        env[after] *= np.exp(-(t[after] - dur) / tau)
        cut = t > t_cut
        env[cut] *= np.exp(-(t[cut] - t_cut) / 0.012)
        on_bow = np.where(after, 0.0, env)
        if not legato:
            n_scr = min(len(t), int(min(0.1, dur) * sr))
            on_bow[:n_scr] += inst["scratch"] * np.exp(-t[:n_scr] / 0.02)
        level = 10.0 ** ((note.velocity - 127.0) / 127.0 * inst["dynamic_range_db"] / 20.0)
        tone[i0:i2] += level * env * wave
        bow_env[i0:i2] += level * on_bow
        prev_pitch, prev_end, prev_slur = note.pitch, note.end, note.slur
    # slow swells across phrases
    if inst["phrase_swell_db"] > 0:
        tt = np.arange(n) / sr
        rate = rng.uniform(0.08, 0.4)
        tone *= 10 ** (
            inst["phrase_swell_db"] / 2 * np.sin(2 * np.pi * rate * tt + rng.uniform(0, 2 * np.pi)) / 20.0
        )
    bp = sps.butter(2, [700.0, min(7000.0, 0.45 * sr)], btype="bandpass", fs=sr, output="sos")
    noise = sps.sosfilt(bp, rng.standard_normal(n))
    x = tone + inst["bow_noise"] * bow_env * noise
    return sps.oaconvolve(x, body_ir(sr, inst))[:n]


# ----------------------------------------------------------------------------------------- room


def _drr_of(distance) -> float:
    if isinstance(distance, str):
        if distance not in DISTANCES:
            raise ValueError(
                f"distance must be one of {sorted(DISTANCES)} or a direct-to-reverberant ratio in dB, got {distance!r}"
            )
        return DISTANCES[distance]
    return float(distance)


def room_ir(sr: int, rt60_s: float, seed: int, distance: str | float = "close", predelay_s: float = 0.01,
            n_early: int = 6, early_span_s: float = 0.03) -> np.ndarray:  # fmt: skip
    """A synthetic room impulse response ``[n]`` float64: the direct sound at sample 0, ``n_early``
    early reflections within ``early_span_s`` after ``predelay_s``, and a diffuse tail (Gaussian noise,
    slightly low-passed, under an exponential whose energy falls 60 dB in ``rt60_s``) starting at the
    pre-delay. ``distance``: ``"close"`` (direct-to-reverberant ratio 12 dB), ``"distant"`` (-3 dB) or
    a ratio in dB: the direct sound's energy against everything after it. ``rt60_s`` 0: the direct
    sound alone."""
    rt60_s = float(rt60_s)
    if rt60_s < 0:
        raise ValueError(f"rt60_s must be >= 0, got {rt60_s}")
    if rt60_s == 0:
        return np.ones(1)
    rng = np.random.default_rng([int(seed), 0x8007])
    drr = _drr_of(distance)
    d0 = int(round(max(predelay_s, 0.0) * sr)) + 1
    n = d0 + int(math.ceil(1.2 * rt60_s * sr)) + 1
    t = np.arange(n - d0) / sr
    tail = rng.standard_normal(n - d0) * np.exp(-3.0 * math.log(10.0) * t / rt60_s)  # energy: -60 dB at rt60
    tail = sps.sosfilt(sps.butter(1, min(6000.0, 0.45 * sr), fs=sr, output="sos"), tail)
    tail[: max(1, int(0.002 * sr))] *= np.linspace(0.0, 1.0, max(1, int(0.002 * sr)))
    late = np.zeros(n)
    late[d0:] = tail
    e_tail = float(np.sum(late**2)) + 1e-30
    early = np.zeros(n)
    for _ in range(int(n_early)):
        j = d0 + int(rng.uniform(0.0, early_span_s) * sr)
        if j < n:
            early[j] += rng.uniform(-1.0, 1.0) * math.exp(-3.0 * math.log(10.0) * (j - d0) / sr / rt60_s)
    e_early = float(np.sum(early**2))
    if e_early > 0:  # the early reflections carry a third of the reverberant energy
        early *= math.sqrt(0.5 * e_tail / e_early)
    rev = early + late
    rev *= math.sqrt(10 ** (-drr / 10.0) / (float(np.sum(rev**2)) + 1e-30))
    rev[0] = 1.0
    return rev


def apply_room(audio: np.ndarray, sr: int, rt60_s: float, seed: int, distance: str | float = "close",
               predelay_s: float = 0.01, n_early: int = 6, early_span_s: float = 0.03) -> np.ndarray:  # fmt: skip
    """``audio`` ``[S]`` in a room (:func:`room_ir`), same length and dtype, scaled to the input's
    RMS level (a room does not make a recording louder)."""
    x = np.asarray(audio)
    ir = room_ir(int(sr), rt60_s, seed, distance, predelay_s, n_early, early_span_s)
    if len(ir) == 1:
        return x.copy()
    y = sps.oaconvolve(x.astype(np.float64), ir)[: len(x)]
    return (y * (_rms(x) / (_rms(y) + 1e-20))).astype(x.dtype)


# ---------------------------------------------------------------------------------------- noise


def _rms(x) -> float:
    x = np.asarray(x, np.float64)
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def noise_signal(n: int, sr: int, kind: str, seed: int) -> np.ndarray:
    """``n`` samples of noise of ``kind``: ``white``; ``pink`` (-3 dB per octave, Voss-free: white
    shaped in the frequency domain); ``hum`` (mains at 50 or 60 Hz with its harmonics, slowly
    wavering); ``room`` (a room tone: pink-ish rumble below ~400 Hz and an air-conditioning hiss).
    Unit RMS, float64."""
    if kind not in NOISE_KINDS:
        raise ValueError(f"noise kind must be one of {NOISE_KINDS}, got {kind!r}")
    rng = np.random.default_rng([int(seed), 0x401E, NOISE_KINDS.index(kind)])
    n, sr = int(n), int(sr)
    if n == 0:
        return np.zeros(0)
    if kind == "white":
        x = rng.standard_normal(n)
    elif kind in ("pink", "room"):
        spec = np.fft.rfft(rng.standard_normal(n))
        f = np.fft.rfftfreq(n, 1.0 / sr)
        f[0] = f[1] if len(f) > 1 else 1.0
        if kind == "pink":
            spec /= np.sqrt(f)
        else:
            spec *= 1.0 / np.sqrt(1.0 + (f / 400.0) ** 4) + 0.05 / np.sqrt(1.0 + (f / 6000.0) ** 2)
        x = np.fft.irfft(spec, n=n)
    else:
        mains = 50.0 if rng.uniform() < 0.5 else 60.0
        t = np.arange(n) / sr
        # the mains frequency wavers by 0.2 %: the phase integrates it
        cycles = np.cumsum(1.0 + 0.002 * np.sin(2 * np.pi * rng.uniform(0.05, 0.3) * t)) / sr * mains
        x = np.zeros(n)
        for h in range(1, 8):
            if h * mains >= 0.45 * sr:
                break
            x += rng.uniform(0.2, 1.0) / h * np.sin(2 * np.pi * h * cycles + rng.uniform(0, 2 * np.pi))
        x += 0.01 * rng.standard_normal(n)
    return x / (_rms(x) + 1e-20)


def add_noise(audio: np.ndarray, sr: int, snr_db: float, kind: str, seed: int) -> np.ndarray:
    """``audio`` plus noise of ``kind`` (:func:`noise_signal`) at ``snr_db``: the signal's power over
    the noise's, over the whole clip. Same length and dtype."""
    x = np.asarray(audio)
    noise = noise_signal(len(x), sr, kind, seed)
    return mix_at_snr(x, noise, snr_db)


def mix_at_snr(signal: np.ndarray, other: np.ndarray, snr_db: float) -> np.ndarray:
    """``signal + g * other`` with ``g`` such that the power of ``signal`` over that of ``g * other``
    is ``snr_db`` (whole clips; ``other`` is trimmed or zero-padded to ``signal``'s length). Silence
    in either returns ``signal`` unchanged. Same dtype as ``signal``."""
    x = np.asarray(signal)
    o = np.zeros(len(x))
    m = min(len(x), len(other))
    o[:m] = np.asarray(other, np.float64)[:m]
    ps, po = _rms(x), _rms(o)
    if ps == 0 or po == 0:
        return x.copy()
    g = ps / po * 10 ** (-float(snr_db) / 20.0)
    return (x.astype(np.float64) + g * o).astype(x.dtype)


# -------------------------------------------------------------------------------- accompaniment

_TRIADS = [(r, q) for r in range(12) for q in ((0, 4, 7), (0, 3, 7))]


def _chords(
    notes: np.ndarray | None, duration: float, rng
) -> list[tuple[float, float, int, tuple[int, ...]]]:
    """``(start, end, root pitch class, intervals)`` spans covering ``duration`` s: 1-3 s each; the
    triad that best covers the pitch classes the violin plays in the span (weighted by duration), or,
    without notes (or where the violin rests), a chord a fifth or a step from the last."""
    spans, t, root, q = [], 0.0, int(rng.integers(12)), (0, 4, 7)
    while t < duration:
        e = min(duration, t + float(rng.uniform(1.0, 3.0)))
        if notes is not None and len(notes):
            w = np.zeros(12)
            ov = np.clip(np.minimum(notes[:, 1], e) - np.maximum(notes[:, 0], t), 0.0, None)
            np.add.at(w, np.rint(notes[:, 2]).astype(int) % 12, ov)
        else:
            w = np.zeros(12)
        if w.sum() > 0:
            scores = [sum(w[(r + i) % 12] for i in qq) + 0.3 * w[r] for r, qq in _TRIADS]
            root, q = _TRIADS[int(np.argmax(scores))]
        else:
            root = (root + int(rng.choice([5, 7, 2, 10, 0]))) % 12
            q = (0, 4, 7) if rng.uniform() < 0.6 else (0, 3, 7)
        spans.append((t, e, root, q))
        t = e
    return spans


def _piano_note(f0: float, sr: int, n: int, rng) -> np.ndarray:
    """One struck note, ``n`` samples: an inharmonic partial series, each partial decaying (the higher
    the faster), a 4 ms attack."""
    t = np.arange(n) / sr
    out = np.zeros(n)
    b = 1e-4 * rng.uniform(0.5, 2.0)  # inharmonicity
    for k in range(1, 16):
        fk = k * f0 * math.sqrt(1 + b * k * k)
        if fk >= 0.45 * sr:
            break
        decay = rng.uniform(0.6, 1.5) * 2.5 / (1 + 0.4 * k)
        out += (1.0 / k**1.2) * np.exp(-t / decay) * np.sin(2 * np.pi * fk * t + rng.uniform(0, 2 * np.pi))
    att = min(n, int(0.004 * sr) + 1)
    out[:att] *= np.linspace(0.0, 1.0, att)
    return out


def _string_table(f0: float, sr: int) -> np.ndarray:
    """One period (closed by one extra sample) of a bowed ensemble voice: harmonics 1/k^1.4 up to 45 %
    of ``sr``."""
    k = np.arange(1, 24)
    k = k[k * f0 < 0.45 * sr]
    spec = np.zeros(_TABLE // 2 + 1, dtype=np.complex128)
    spec[k] = -1j / k**1.4
    wave = np.fft.irfft(spec, n=_TABLE)
    wave /= np.max(np.abs(wave)) + 1e-12
    return np.concatenate([wave, wave[:1]])


def _string_note(table: np.ndarray, f0: float, sr: int, n: int, rng) -> np.ndarray:
    """A sustained note of ``n`` samples from ``table``: a slight vibrato, a slow attack, a 0.15 s release."""
    t = np.arange(n) / sr
    vib = 1 + 0.003 * np.sin(2 * np.pi * rng.uniform(4.5, 6.0) * t)
    phase = np.cumsum(f0 * vib) / sr + rng.uniform()
    pos = (phase - np.floor(phase)) * _TABLE
    idx = pos.astype(np.intp)
    w = pos - idx
    out = table[idx] + w * (table[idx + 1] - table[idx])
    env = _raised_cosine(t / rng.uniform(0.08, 0.3)) * _raised_cosine((n / sr - t) / 0.15)
    return out * env


def accompaniment(score_or_notes, sr: int, n_samples: int, seed: int, timbre: str = "piano") -> np.ndarray:
    """Other voices under a violin: ``[n_samples]`` float64, unit RMS (or zeros). The harmony follows
    ``score_or_notes`` (a :class:`Score` or notes ``[N, 4]``; spans of 1-3 s, each the triad that
    best covers the violin's pitch classes there); ``None`` generates chords. ``timbre``
    ``"piano"``: a bass note and the chord struck at each span (an inharmonic, decaying partial
    series) and re-struck on some beats; ``"strings"``: a sustained bass and chord (a bowed,
    band-limited harmonic series with a slow attack). Bass 36-47, chord tones 48-59, each an octave
    up with probability 0.3 (under and into the violin's range). Mix it with :func:`mix_at_snr`."""
    if timbre not in TIMBRES:
        raise ValueError(f"timbre must be one of {TIMBRES}, got {timbre!r}")
    sr, n = int(sr), int(n_samples)
    out = np.zeros(n)
    if n == 0:
        return out
    notes = None
    if score_or_notes is not None:
        sc = _as_score(score_or_notes)
        notes = np.asarray([[x.start, x.end, x.pitch, x.velocity] for x in sc.notes], np.float64).reshape(
            -1, 4
        )
    rng = np.random.default_rng([int(seed), 0xACC, TIMBRES.index(timbre)])
    voices: dict[int, np.ndarray] = {}  # per pitch: a struck piano note, or a string voice's period
    for s, e, root, q in _chords(notes, n / sr, rng):
        bass = 36 + (root - 36) % 12
        chord = sorted(48 + (root + i - 48) % 12 + (12 if rng.uniform() < 0.3 else 0) for i in q)
        pitches = [bass, *chord]
        i0, i1 = int(s * sr), min(n, int(e * sr))
        if timbre == "piano":
            strikes = [s]
            if e - s > 1.2 and rng.uniform() < 0.6:
                strikes.append(s + (e - s) / 2)
            for ts in strikes:
                j0 = int(ts * sr)
                m = min(n - j0, int(3.0 * sr))
                for p in pitches:
                    if p not in voices:
                        voices[p] = _piano_note(float(_midi_hz(p)), sr, int(3.0 * sr), rng)
                    v = rng.uniform(0.5, 1.0) * (1.3 if p == bass else 1.0)
                    out[j0 : j0 + m] += v * voices[p][:m]
        else:
            m = i1 - i0
            for p in pitches:
                if p not in voices:
                    voices[p] = _string_table(float(_midi_hz(p)), sr)
                out[i0:i1] += rng.uniform(0.5, 1.0) * _string_note(voices[p], float(_midi_hz(p)), sr, m, rng)
    r = _rms(out)
    return out / r if r > 0 else out


# ---------------------------------------------------------------------------------------- chain


def apply_chain(audio: np.ndarray, sr: int, chain: dict) -> np.ndarray:
    """``audio`` through the drawn recording chain (the ``"chain"`` part of :func:`draw_conditions`),
    in this order: EQ tilt (dB per octave around 1 kHz), low cut (2nd-order high-pass), high cut
    (2nd-order low-pass, if drawn), the level set to a -6 dBFS peak and then the gain, soft clipping
    (``tanh`` with the drive, if drawn), compression (a feed-forward RMS compressor, if drawn), a
    codec-like steep low-pass (8th-order, if drawn and below Nyquist), the sample rate there and back
    (polyphase, if drawn), a DC offset. float32."""
    sr = int(sr)
    x = np.asarray(audio, np.float64)
    if x.size == 0:
        return x.astype(np.float32)
    tilt = chain["eq_tilt_db_per_octave"]
    if tilt:
        spec = np.fft.rfft(x)
        f = np.maximum(np.fft.rfftfreq(len(x), 1.0 / sr), 20.0)
        spec *= 10 ** (tilt * np.log2(f / 1000.0) / 20.0)
        x = np.fft.irfft(spec, n=len(x))
    x = sps.sosfilt(sps.butter(2, chain["lowcut_hz"], btype="highpass", fs=sr, output="sos"), x)
    if chain.get("highcut_hz") and chain["highcut_hz"] < 0.45 * sr:
        x = sps.sosfilt(sps.butter(2, chain["highcut_hz"], fs=sr, output="sos"), x)
    peak = float(np.max(np.abs(x))) + 1e-20
    x = x * (0.5 / peak) * 10 ** (chain["gain_db"] / 20.0)
    if chain.get("clip_drive"):
        d = chain["clip_drive"]
        x = np.tanh(d * x) / d
    if chain.get("compress_ratio"):
        x = compress(x, sr, chain["compress_threshold_db"], chain["compress_ratio"])
    if chain.get("codec_lowpass_hz") and chain["codec_lowpass_hz"] < 0.45 * sr:
        x = sps.sosfiltfilt(sps.butter(8, chain["codec_lowpass_hz"], fs=sr, output="sos"), x)
    if chain.get("sample_rate_hz") and int(chain["sample_rate_hz"]) != sr:
        x = resample_there_and_back(x, sr, int(chain["sample_rate_hz"]))
    x = x + chain["dc_offset"]
    return x.astype(np.float32)


def compress(x: np.ndarray, sr: int, threshold_db: float, ratio: float, attack_s: float = 0.005,
             release_s: float = 0.1) -> np.ndarray:  # fmt: skip
    """A feed-forward compressor: above ``threshold_db`` (relative to the clip's peak) the level (a
    one-pole RMS follower, ``attack_s``/``release_s`` approximated by their mean) rises ``1/ratio`` dB
    per dB."""
    x = np.asarray(x, np.float64)
    peak = float(np.max(np.abs(x))) + 1e-20
    a = math.exp(-1.0 / (0.5 * (attack_s + release_s) * sr))
    power = sps.lfilter([1 - a], [1, -a], x * x)
    level_db = 10 * np.log10(np.maximum(power, 1e-20) / peak**2) + 3.0  # sine RMS to peak
    over = np.maximum(level_db - threshold_db, 0.0)
    return x * 10 ** (-over * (1 - 1 / float(ratio)) / 20.0)


def resample_there_and_back(x: np.ndarray, sr: int, via_sr: int) -> np.ndarray:
    """``x`` at ``sr`` resampled to ``via_sr`` and back (polyphase, Kaiser window), same length: below
    ``sr`` it loses everything above ``via_sr / 2``."""
    g = math.gcd(int(sr), int(via_sr))
    up, down = int(via_sr) // g, int(sr) // g
    y = sps.resample_poly(x, up, down)
    z = sps.resample_poly(y, down, up)
    out = np.zeros(len(x))
    out[: min(len(x), len(z))] = z[: len(x)]
    return out


# ------------------------------------------------------------------------------------ rendering


def render_randomised(score, sr: int, draws: dict, n_samples: int | None = None) -> np.ndarray:
    """``score`` (a :class:`Score` or notes ``[N, 4]``) rendered under ``draws``
    (:func:`draw_conditions`): the drawn instrument (:func:`render_instrument`), the accompaniment
    mixed at its SNR, both in the drawn room (:func:`apply_room`), noise at its SNR
    (:func:`add_noise`), the chain (:func:`apply_chain`). ``[n_samples]`` float32 (default: the
    score's end plus 0.5 s)."""
    score = _as_score(score)
    sr = int(sr)
    n = int(round((score.duration + 0.5) * sr)) if n_samples is None else int(n_samples)
    x = render_instrument(score, sr, draws["instrument"], n)
    acc = draws.get("accompaniment")
    if acc:
        other = accompaniment(score if acc["from_score"] else None, sr, n, acc["seed"], acc["timbre"])
        x = mix_at_snr(x, other, acc["snr_db"])
    room = draws["room"]
    x = apply_room(x, sr, room["rt60_s"], room["seed"], room["drr_db"], room["predelay_s"], room["n_early"],
                   room["early_span_s"])  # fmt: skip
    noise = draws.get("noise")
    if noise:
        x = add_noise(x, sr, noise["snr_db"], noise["kind"], noise["seed"])
    return apply_chain(x, sr, draws["chain"])
