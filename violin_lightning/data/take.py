"""A take: one recorded (or synthesised) performance on disk and in memory.

On disk a take is a directory::

    <take>/
      motion.npz   joints [F,73,3] (metres, world), violin [F,4,3], bow [F,4,3] (poses, see
                   geometry.py), fps (scalar)
      audio.wav    mono or stereo WAV, any sample rate (stereo is downmixed on load)
      score.mid    the MIDI the take plays
      meta.json    {"performer", "piece", "fps", "sample_rate", "source", "format_version"}

NaN runs in the motion are *gaps* (marker occlusion): they are allowed and reported; the data
pipeline fills or masks them. Anything else that is wrong raises :class:`TakeError`, whose message
names the file and the problem.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pretty_midi
import soundfile as sf

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data.score import Score

FORMAT_VERSION = 1
MOTION_FILE = "motion.npz"
AUDIO_FILE = "audio.wav"
MIDI_FILE = "score.mid"
META_FILE = "meta.json"
TAKE_FILES = (MOTION_FILE, AUDIO_FILE, MIDI_FILE, META_FILE)

#: Frame rates a take may have.
KNOWN_FPS = (24, 25, 30, 50, 60, 100, 120, 240)
#: Motion and audio lengths may disagree by this many seconds (trailing samples, a last frame).
LENGTH_TOLERANCE_S = 0.1


class TakeError(ValueError):
    """A take that cannot be used. The message names the file and what is wrong."""

    def __init__(self, path: os.PathLike | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclass
class Take:
    joints: np.ndarray  # [F, 73, 3] float32, metres, world
    violin: np.ndarray  # [F, 4, 3] pose
    bow: np.ndarray  # [F, 4, 3] pose
    audio: np.ndarray  # [S] float32 mono
    sample_rate: int
    midi: pretty_midi.PrettyMIDI
    performer: str
    piece: str
    fps: int = 60
    source: str = "unknown"
    name: str = ""
    path: Path | None = None
    extra: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def duration(self) -> float:
        return self.n_frames / self.fps

    @property
    def score(self) -> Score:
        return Score.from_pretty_midi(self.midi, self.piece)

    def gaps(self) -> list[tuple[int, int]]:
        """Runs of frames ``[start, end)`` in which any joint or pose value is NaN."""
        bad = np.isnan(self.joints).any(axis=(1, 2)) | np.isnan(self.violin).any(axis=(1, 2)) | np.isnan(self.bow).any(axis=(1, 2))
        return _runs(bad)

    def model_tensor(self) -> np.ndarray:
        """``x0 [F, 77, 3]`` in the violin-local frame (NaN where the take has gaps)."""
        return geometry.to_model_tensor(self.joints, self.bow, self.violin).astype(np.float32)

    # --- disk --------------------------------------------------------------------------

    def save(self, directory: os.PathLike | str, overwrite: bool = False) -> Path:
        """Write the take atomically: into a temporary sibling directory, then rename."""
        directory = Path(directory)
        if directory.exists() and not overwrite:
            raise TakeError(directory, "already exists (pass overwrite=True to replace it)")
        directory.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", suffix=".tmp", dir=directory.parent))
        try:
            np.savez(
                tmp / MOTION_FILE,
                joints=np.asarray(self.joints, np.float32),
                violin=np.asarray(self.violin, np.float32),
                bow=np.asarray(self.bow, np.float32),
                fps=np.int64(self.fps),
            )
            sf.write(tmp / AUDIO_FILE, np.asarray(self.audio, np.float32), int(self.sample_rate), subtype="PCM_16")
            self.midi.write(str(tmp / MIDI_FILE))
            meta = {
                "performer": self.performer,
                "piece": self.piece,
                "fps": int(self.fps),
                "sample_rate": int(self.sample_rate),
                "source": self.source,
                "format_version": FORMAT_VERSION,
                **({"extra": self.extra} if self.extra else {}),
            }
            (tmp / META_FILE).write_text(json.dumps(meta, indent=2))
            if directory.exists():
                old = directory.with_name(f".{directory.name}.old")
                shutil.rmtree(old, ignore_errors=True)
                directory.rename(old)
                tmp.rename(directory)
                shutil.rmtree(old, ignore_errors=True)
            else:
                tmp.rename(directory)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self.path = directory
        return directory

    @classmethod
    def load(cls, directory: os.PathLike | str) -> Take:
        """Load and validate a take. Raises :class:`TakeError` naming the file and the problem."""
        directory = Path(directory)
        if not directory.is_dir():
            raise TakeError(directory, "take directory does not exist")
        for f in TAKE_FILES:
            if not (directory / f).is_file():
                raise TakeError(directory / f, "missing file")

        meta_path = directory / META_FILE
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
            raise TakeError(meta_path, f"corrupt metadata ({e})") from e
        if not isinstance(meta, dict):
            raise TakeError(meta_path, "metadata is not a JSON object")
        for key in ("performer", "piece", "fps", "sample_rate"):
            if key not in meta:
                raise TakeError(meta_path, f"metadata lacks '{key}'")
        performer = meta["performer"]
        if not isinstance(performer, str) or not performer.strip():
            raise TakeError(meta_path, f"unknown performer {performer!r}")
        fps = meta["fps"]
        if not isinstance(fps, int) or fps not in KNOWN_FPS:
            raise TakeError(meta_path, f"unknown fps {fps!r} (known: {KNOWN_FPS})")

        motion_path = directory / MOTION_FILE
        try:
            with np.load(motion_path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in ("joints", "violin", "bow", "fps")}
        except KeyError as e:
            raise TakeError(motion_path, f"missing array {e}") from e
        except Exception as e:  # zipfile.BadZipFile, ValueError, OSError, EOFError ...
            raise TakeError(motion_path, f"corrupt motion file ({type(e).__name__}: {e})") from e
        joints, violin, bow = arrays["joints"], arrays["violin"], arrays["bow"]
        if int(arrays["fps"]) != fps:
            raise TakeError(motion_path, f"fps {int(arrays['fps'])} disagrees with meta.json fps {fps}")
        if joints.ndim != 3 or joints.shape[1:] != (sk.J, 3):
            raise TakeError(motion_path, f"joints have shape {joints.shape}, expected [F, {sk.J}, 3]")
        n = joints.shape[0]
        if n < 1:
            raise TakeError(motion_path, "motion has no frames")
        for name, a in (("violin", violin), ("bow", bow)):
            if a.shape != (n, 4, 3):
                raise TakeError(motion_path, f"{name} pose has shape {a.shape}, expected [{n}, 4, 3]")
        for name, a in (("joints", joints), ("violin", violin), ("bow", bow)):
            if np.isinf(a).any():
                raise TakeError(motion_path, f"{name} contain inf values (only NaN gaps are allowed)")
        for name, a in (("violin", violin), ("bow", bow)):
            try:
                R = geometry.orthonormalize(a[:, :3, :], what=f"{name} rotation")
            except geometry.RotationError as e:
                raise TakeError(motion_path, str(e)) from e
            a = a.astype(np.float64)
            a[:, :3, :] = R
            if name == "violin":
                violin = a.astype(np.float32)
            else:
                bow = a.astype(np.float32)

        audio_path = directory / AUDIO_FILE
        try:
            audio, sr = sf.read(audio_path, dtype="float32", always_2d=True)
        except Exception as e:
            raise TakeError(audio_path, f"unreadable audio ({type(e).__name__}: {e})") from e
        if audio.shape[0] == 0:
            raise TakeError(audio_path, "audio has no samples")
        audio = audio.mean(axis=1)  # downmix
        if sr != meta["sample_rate"]:
            raise TakeError(audio_path, f"sample rate {sr} disagrees with meta.json sample_rate {meta['sample_rate']}")
        if not np.isfinite(audio).all():
            raise TakeError(audio_path, "audio contains non-finite samples")
        dur_motion, dur_audio = n / fps, audio.shape[0] / sr
        if abs(dur_motion - dur_audio) > LENGTH_TOLERANCE_S:
            raise TakeError(
                audio_path,
                f"audio lasts {dur_audio:.3f} s but motion lasts {dur_motion:.3f} s "
                f"(tolerance {LENGTH_TOLERANCE_S} s)",
            )

        midi_path = directory / MIDI_FILE
        try:
            midi = pretty_midi.PrettyMIDI(str(midi_path))
        except Exception as e:
            raise TakeError(midi_path, f"corrupt MIDI ({type(e).__name__}: {e})") from e
        end = midi.get_end_time()
        if end > dur_motion + LENGTH_TOLERANCE_S + 1.0:
            raise TakeError(midi_path, f"MIDI ends at {end:.3f} s, after the motion ends ({dur_motion:.3f} s)")

        return cls(
            joints=joints.astype(np.float32),
            violin=violin,
            bow=bow,
            audio=audio,
            sample_rate=int(sr),
            midi=midi,
            performer=performer,
            piece=str(meta["piece"]),
            fps=fps,
            source=str(meta.get("source", "unknown")),
            name=directory.name,
            path=directory,
            extra=dict(meta.get("extra", {})),
        )


def find_takes(root: os.PathLike | str) -> list[Path]:
    """Take directories under ``root`` (any directory holding a ``meta.json``), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise TakeError(root, "dataset directory does not exist")
    return sorted(p.parent for p in root.rglob(META_FILE) if not p.parent.name.startswith("."))


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    d = np.diff(f.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))
