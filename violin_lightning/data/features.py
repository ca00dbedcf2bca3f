"""Frame-aligned features: audio -> log-mel at the motion fps, MIDI -> rolls at the motion fps.

Both features have one row per motion frame: row ``i`` describes time ``i / fps`` seconds.

* **Mel.** The STFT hop is exactly ``sample_rate / fps`` samples, and frames are centred, so mel
  frame ``i`` is centred on sample ``i * hop``, i.e. on time ``i / fps``. When ``sample_rate / fps``
  is not a whole number (22.05 kHz at 60 fps), the audio is resampled (soxr) to a rate that gives a
  whole hop (default 24 kHz); the hop is never rounded, so frames never drift.
* **Rolls.** ``[F, 3, P]``: channel 0 onset {0, 1}, channel 1 frame/active {0, 1}, channel 2
  velocity / 127 of the loudest active note (0 where inactive), pitches ``pitch_min..pitch_max``
  inclusive. A note starting at ``t`` s marks onset frame ``frame_index(t, fps)`` = round(t * fps)
  (halves round up) and is active on frames ``round(start*fps) .. round(end*fps) - 1`` (at least
  one frame).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pretty_midi

from violin_lightning.data.score import Score

#: Sample rate the audio is resampled to when ``sample_rate / fps`` is not a whole number.
DEFAULT_TARGET_SR = 24000
#: Mel power floor before the logarithm: ``log(max(mel_power, LOG_FLOOR))``.
LOG_FLOOR = 1e-5
#: The log-mel value of silence (also used to pad mel frames past the end of the audio).
SILENCE_LOG_MEL = float(np.log(LOG_FLOOR))
DEFAULT_PITCH_MIN = 55
DEFAULT_PITCH_MAX = 102


def frame_index(t: np.ndarray | float, fps: float) -> np.ndarray:
    """The frame of time ``t`` seconds: ``round(t * fps)`` with halves rounded up (int64)."""
    return np.floor(np.asarray(t, dtype=np.float64) * fps + 0.5).astype(np.int64)


def feature_sample_rate(sr: int, fps: float, target_sr: int | None = None) -> int:
    """The sample rate mel features are computed at.

    ``target_sr`` given: that rate (it must be a whole multiple of ``fps``). Otherwise ``sr`` if
    ``sr / fps`` is whole, else :data:`DEFAULT_TARGET_SR`. Raises ``ValueError`` when the chosen
    rate gives no whole hop.
    """
    rate = int(target_sr) if target_sr is not None else (int(sr) if _whole(sr, fps) else DEFAULT_TARGET_SR)
    if not _whole(rate, fps):
        raise ValueError(
            f"sample rate {rate} Hz / {fps} fps = {rate / fps:g} samples is not a whole hop; "
            f"configure a sample rate that is a multiple of the fps (e.g. 24000 or 44100 at 60 fps)"
        )
    return rate


def hop_length(sr: int, fps: float) -> int:
    """Samples per motion frame, ``sr / fps``; ``ValueError`` if that is not a whole number."""
    if not _whole(sr, fps):
        raise ValueError(f"{sr} Hz / {fps} fps is not a whole number of samples")
    return int(round(sr / fps))


def default_n_fft(hop: int) -> int:
    """The smallest power of two >= 4 hops (2048 at 24 kHz / 60 fps, about 85 ms)."""
    return 1 << math.ceil(math.log2(4 * hop))


def mel_spectrogram(
    audio: np.ndarray,
    sr: int,
    fps: float,
    n_mels: int = 128,
    target_sr: int | None = None,
    n_fft: int | None = None,
    fmin: float = 30.0,
    fmax: float | None = None,
    n_frames: int | None = None,
) -> np.ndarray:
    """Log-mel spectrogram ``[F, n_mels]`` float32 with one row per motion frame.

    ``audio`` is ``[S]`` (mono) or ``[S, C]`` (soundfile layout; channels are averaged) at ``sr`` Hz.
    The audio is resampled to :func:`feature_sample_rate` ``(sr, fps, target_sr)`` if that differs
    from ``sr``. Values are ``log(max(P, LOG_FLOOR))`` of the mel power ``P`` (|STFT|², Slaney mel
    filters, Hann window of ``n_fft`` samples, default :func:`default_n_fft`), natural log.

    Frames are centred (zero padding at both ends), so row ``i`` is centred on time ``i / fps``.
    ``n_frames`` (default ``round(duration * fps)``) sets F: the audio is zero-padded (silence) or
    trimmed to exactly ``n_frames`` hops.
    """
    import librosa  # imported here: the training step loop never needs it

    y = np.asarray(audio, dtype=np.float32)
    if y.ndim == 2:
        y = y.mean(axis=1)
    if y.ndim != 1:
        raise ValueError(f"audio must be [S] or [S, C], got shape {np.shape(audio)}")
    rate = feature_sample_rate(sr, fps, target_sr)
    if rate != sr:
        y = librosa.resample(y, orig_sr=int(sr), target_sr=rate, res_type="soxr_hq").astype(np.float32)
    hop = hop_length(rate, fps)
    if n_frames is None:
        n_frames = int(round(y.shape[0] / hop))
    n_frames = int(n_frames)
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    want = n_frames * hop
    if y.shape[0] < want:
        y = np.pad(y, (0, want - y.shape[0]))
    else:
        y = y[:want]
    if n_frames == 0:
        return np.zeros((0, n_mels), np.float32)
    n_fft = int(n_fft) if n_fft else default_n_fft(hop)
    S = librosa.feature.melspectrogram(
        y=y,
        sr=rate,
        n_fft=n_fft,
        hop_length=hop,
        center=True,
        pad_mode="constant",
        power=2.0,
        n_mels=n_mels,
        fmin=fmin,
        fmax=fmax,
    )  # [n_mels, n_frames + 1]
    S = S[:, :n_frames]
    return np.log(np.maximum(S, LOG_FLOOR)).T.astype(np.float32, copy=False)


def notes_array(notes: np.ndarray | Score | pretty_midi.PrettyMIDI) -> np.ndarray:
    """Notes as ``[N, 4]`` float64 (onset_s, offset_s, pitch_midi, velocity_1_127).

    Accepts that array, a :class:`Score` or a ``PrettyMIDI`` (all non-drum instruments).
    """
    if isinstance(notes, pretty_midi.PrettyMIDI):
        rows = [[n.start, n.end, n.pitch,
                 n.velocity] for inst in notes.instruments if not inst.is_drum for n in inst.notes]
        return np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    if isinstance(notes, Score):
        return np.asarray([[n.start, n.end, n.pitch, n.velocity] for n in notes.notes], dtype=np.float64).reshape(-1, 4)
    arr = np.asarray(notes, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"notes must be [N, 4] (onset_s, offset_s, pitch, velocity), got shape {arr.shape}")
    return arr


def midi_rolls(
    notes: np.ndarray | Score | pretty_midi.PrettyMIDI,
    n_frames: int,
    fps: float,
    pitch_min: int = DEFAULT_PITCH_MIN,
    pitch_max: int = DEFAULT_PITCH_MAX,
) -> np.ndarray:
    """MIDI rolls ``[n_frames, 3, P]`` float32, ``P = pitch_max - pitch_min + 1`` (see module doc).

    Overlapping notes of one pitch: the frame channel is their union and the velocity channel the
    loudest active note; a repeated note re-marks its onset even when the previous note of the same
    pitch is still sounding. Notes outside the pitch range or after the last frame are ignored.
    """
    arr = notes_array(notes)
    if pitch_max < pitch_min:
        raise ValueError(f"pitch_max {pitch_max} < pitch_min {pitch_min}")
    if not np.isfinite(arr).all():
        raise ValueError("notes contain non-finite values")
    P = int(pitch_max - pitch_min + 1)
    rolls = np.zeros((int(n_frames), 3, P), dtype=np.float32)
    if arr.shape[0] == 0 or n_frames <= 0:
        return rolls
    start = frame_index(arr[:, 0], fps)
    end = np.maximum(frame_index(arr[:, 1], fps), start + 1)
    pitch = np.rint(arr[:, 2]).astype(np.int64) - pitch_min
    vel = np.clip(arr[:, 3], 0.0, 127.0).astype(np.float32) / np.float32(127.0)
    keep = (pitch >= 0) & (pitch < P) & (start < n_frames) & (end > 0)
    for s, e, p, v in zip(start[keep], end[keep], pitch[keep], vel[keep]):
        if s >= 0:
            rolls[s, 0, p] = 1.0
        a, b = max(int(s), 0), min(int(e), int(n_frames))
        rolls[a:b, 1, p] = 1.0
        np.maximum(rolls[a:b, 2, p], v, out=rolls[a:b, 2, p])
    return rolls


def _whole(sr: float, fps: float) -> bool:
    q = float(sr) / float(fps)
    return abs(q - round(q)) < 1e-9 and round(q) > 0


def read_audio(path: os.PathLike | str) -> tuple[np.ndarray, int]:
    """``(audio [S] or [S, C] float32, sample_rate)`` of any file librosa reads (WAV, FLAC, OGG, MP3
    where a decoder exists), at its own rate. :class:`~violin_lightning.errors.InputError` names the
    file when it is missing, unreadable, empty or not finite."""
    import warnings

    import librosa

    from violin_lightning.errors import InputError

    path = Path(path)
    if not path.exists():
        raise InputError(f"audio file {path} does not exist")
    if not path.is_file():
        raise InputError(f"audio path {path} is not a file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # librosa's audioread fallback warning
            y, sr = librosa.load(str(path), sr=None, mono=False)
    except Exception as err:
        raise InputError(f"audio file {path} could not be read ({type(err).__name__}: {err})") from None
    y = np.asarray(y, dtype=np.float32)
    if y.ndim == 2:
        y = y.T  # librosa [C, S] -> soundfile layout [S, C]
    if y.size == 0:
        raise InputError(f"audio file {path} has no samples")
    claimed = wav_declared_seconds(path)
    if claimed is not None and claimed > y.shape[0] / sr + 0.05:
        warnings.warn(f"audio file {path}: its header claims {claimed:.1f} s but it holds {y.shape[0] / sr:.2f} s (a "
                      "truncated file?); using the samples it holds", stacklevel=2)  # fmt: skip
    if not np.isfinite(y).all():
        raise InputError(f"audio file {path} holds non-finite samples")
    return y, int(sr)


#: The lowest sample rate a recording is read at: the mel's upper bands are empty below it, and the
#: randomised renderings T trains on span 16-96 kHz (:data:`violin_lightning.data.randomise.RANGES`).
MIN_RECORDING_RATE = 16000
#: A recording's peak is brought to this (about -6 dBFS, the randomiser's reference) when it lies outside
#: the levels T trained on.
REFERENCE_PEAK = 0.5


def check_recording(audio: np.ndarray, sr: int, what: str) -> np.ndarray:
    """A user's recording (``audio`` ``[S]`` or ``[S, C]`` at ``sr`` Hz, as :func:`read_audio` returns it)
    made fit for T and M to read, or an :class:`~violin_lightning.errors.InputError` naming ``what``.

    - A rate below :data:`MIN_RECORDING_RATE` is refused.
    - A stereo pair in anti-phase (the mono mix cancels: its RMS under a tenth of the channels') is read
      from its louder channel.
    - A DC offset beyond twice the randomiser's range (``dc_offset``) is removed; a peak above full
      scale, or under the randomiser's lowest level by 6 dB, is scaled to :data:`REFERENCE_PEAK`.
    - Clipping (runs of 3 or more samples flat at a full-scale peak, on more than 0.1 % of the samples)
      is only reported: it cannot be undone.

    Each change or report is a ``UserWarning``. Audio inside the trained ranges is returned unchanged
    (the same array)."""
    import warnings

    from violin_lightning.data.randomise import RANGES
    from violin_lightning.errors import InputError

    if sr < MIN_RECORDING_RATE:
        raise InputError(f"{what} is sampled at {sr} Hz; at least {MIN_RECORDING_RATE} Hz is needed (below it the "
                         "mel's upper bands are empty, and T was trained on 16-96 kHz): use "
                         "the original recording")  # fmt: skip
    y = audio
    if y.ndim == 2 and y.shape[1] > 1:
        ch = np.sqrt(np.mean(np.square(y, dtype=np.float64), axis=0))
        mix = float(np.sqrt(np.mean(np.square(y.mean(axis=1), dtype=np.float64))))
        if ch.max() > 1e-4 and mix < 0.1 * ch.mean():
            k = int(np.argmax(ch))
            warnings.warn(f"{what}: its {y.shape[1]} channels cancel when mixed to mono (anti-phase: the mix is "
                          f"{20 * np.log10(max(mix, 1e-12) / ch.mean()):.0f} dB under the channels); reading channel "
                          f"{k + 1} alone", stacklevel=2)  # fmt: skip
            y = y[:, k]
    # clipping: runs of 3 or more samples flat at a peak at full scale, as a converter or a limiter leaves them
    peak = float(np.abs(y).max())
    at = np.abs(y) >= peak * (1 - 1e-4) if 0.99 <= peak <= 1.0 + 1e-6 else np.zeros(y.shape, bool)
    at = at.any(axis=1) if at.ndim == 2 else at
    share = float((at[2:] & at[1:-1] & at[:-2]).mean()) if at.size > 2 else 0.0
    if share > 1e-3:
        warnings.warn(f"{what}: {100 * share:.1f} % of its samples sit flat at full scale (clipped); T reads clipped "
                      "audio less well, and clipping cannot be undone", stacklevel=2)  # fmt: skip
    mono = y.mean(axis=1) if y.ndim == 2 else y
    dc_max = 2 * max(abs(v) for v in RANGES["chain"]["dc_offset"])
    dc = float(np.mean(mono, dtype=np.float64))
    if abs(dc) > dc_max:
        warnings.warn(f"{what}: a DC offset of {dc:+.3f} (T trained on at most ±{dc_max / 2:g}); removed", stacklevel=2)
        y = (y - y.mean(axis=0, dtype=np.float64)).astype(np.float32)
    peak = float(np.abs(y).max())
    lowest = REFERENCE_PEAK * 10 ** ((RANGES["chain"]["gain_db"][0] - 6.0) / 20)
    if peak > 1.0 or 1e-4 <= peak < lowest:
        how = ("above full scale" if peak > 1.0 else f"under the quietest level T trained on "
                                                     f"({20 * np.log10(lowest):.0f} dBFS)")
        warnings.warn(f"{what}: its peak is {20 * np.log10(peak):+.1f} dBFS, {how}; scaled to "
                      f"{20 * np.log10(REFERENCE_PEAK):.0f} dBFS", stacklevel=2)  # fmt: skip
        y = (y * (REFERENCE_PEAK / peak)).astype(np.float32)
    return y


def wav_declared_seconds(path: os.PathLike | str) -> float | None:
    """The length a WAV file's header declares (its ``data`` chunk size over the frame size), or None
    for a file that is not a RIFF/WAVE file or has no readable ``fmt``/``data`` chunks. Decoders read
    what a truncated file holds without a word; this tells the two apart."""
    import struct

    with open(path, "rb") as f:
        head = f.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            return None
        rate = align = None
        while True:
            chunk = f.read(8)
            if len(chunk) < 8:
                return None
            cid, size = chunk[:4], struct.unpack("<I", chunk[4:])[0]
            if cid == b"fmt ":
                fmt = f.read(size)
                if len(fmt) < 14:
                    return None
                rate, align = struct.unpack("<I", fmt[4:8])[0], struct.unpack("<H", fmt[12:14])[0]
                f.seek(size % 2, 1)
            elif cid == b"data":
                return size / (rate * align) if rate and align else None
            else:
                f.seek(size + size % 2, 1)
