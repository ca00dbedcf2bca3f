"""A take: one recorded (or synthesised) performance on disk and in memory.

On disk a take is a directory::

    <take>/
      motion.npz   joints [F,73,3] (metres, world, z up), violin [F,4,3], bow [F,4,3] (poses,
                   see geometry.py), fps (scalar)
      audio.wav    mono or stereo WAV, any sample rate (stereo is downmixed on load)
      score.mid    the MIDI the take plays
      meta.json    {"performer", "piece", "fps", "sample_rate", "source", "format_version"}

NaN runs in the motion are *gaps* (marker occlusion): they are allowed and reported
(:meth:`Take.gaps`, :meth:`Take.report`); the data pipeline fills or masks them. Anything else that
is wrong raises :class:`TakeError`, whose message names the file and the problem (see
:meth:`Take.load` for the checks). A take that loads only after a repair (rotations
re-orthonormalised) emits a :class:`TakeWarning` naming the file. :meth:`Take.save` is atomic.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pretty_midi
import soundfile as sf

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data.score import Score
from violin_lightning.errors import RotationError, TakeError, TakeWarning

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
#: The MIDI may end this much later than the motion (plus ``LENGTH_TOLERANCE_S``): release tails.
MIDI_TAIL_S = 1.0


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
        """Runs of frames ``[start, end)`` in which any joint or pose value is NaN (marker gaps)."""
        bad = (
            np.isnan(self.joints).any(axis=(1, 2))
            | np.isnan(self.violin).any(axis=(1, 2))
            | np.isnan(self.bow).any(axis=(1, 2))
        )
        return _runs(bad)

    def report(self) -> str:
        """A one-paragraph summary: name, performer, piece, frames, fps, duration, audio, notes and the
        gaps (count, frames, longest run, and which of joints/violin/bow they touch)."""
        gaps = self.gaps()
        n_gap = sum(e - s for s, e in gaps)
        lines = [
            f"take {self.name or '(unnamed)'}" + (f" at {self.path}" if self.path else ""),
            f"  performer {self.performer!r}, piece {self.piece!r}, source {self.source!r}",
            f"  motion: {self.n_frames} frames at {self.fps} fps = {self.duration:.3f} s",
            f"  audio: {len(self.audio)} samples at {self.sample_rate} Hz = {len(self.audio) / self.sample_rate:.3f} s",
            f"  midi: {sum(len(i.notes) for i in self.midi.instruments)} notes, ends at "
            f"{self.midi.get_end_time():.3f} s",
        ]
        if not gaps:
            lines.append("  gaps: none")
        else:
            longest = max(e - s for s, e in gaps)
            parts = [
                k
                for k, a in (("joints", self.joints), ("violin", self.violin), ("bow", self.bow))
                if np.isnan(a).any()
            ]
            shown = ", ".join(f"{s}-{e - 1}" if e - s > 1 else f"{s}" for s, e in gaps[:8])
            more = f" and {len(gaps) - 8} more" if len(gaps) > 8 else ""
            lines.append(
                f"  gaps: {len(gaps)} runs, {n_gap} frames ({100.0 * n_gap / self.n_frames:.1f}%), longest {longest} "
                f"frames ({longest / self.fps:.3f} s), in {'/'.join(parts)}; frames {shown}{more}"
            )
        return "\n".join(lines)

    def model_tensor(self) -> np.ndarray:
        """``x0 [F, 77, 3]`` in the violin-local frame (NaN where the take has gaps)."""
        return geometry.to_model_tensor(self.joints, self.bow, self.violin).astype(np.float32)

    # --- disk --------------------------------------------------------------------------

    def save(self, directory: os.PathLike | str, overwrite: bool = False) -> Path:
        """Write the take atomically: into a temporary sibling directory, renamed into place at the end.

        An exception at any point leaves no ``directory`` (or the previous one, with ``overwrite``) and
        no temporary directory behind. Arrays are checked first (shapes, fps, sample rate, performer),
        so a take that :meth:`load` would refuse for those reasons is not written.
        """
        directory = Path(directory)
        self._check_for_save(directory)
        if directory.exists() and not overwrite:
            raise TakeError(directory, "already exists (pass overwrite=True to replace it)")
        directory.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", suffix=".tmp", dir=directory.parent))
        old = None
        try:
            np.savez(
                tmp / MOTION_FILE,
                joints=np.asarray(self.joints, np.float32),
                violin=np.asarray(self.violin, np.float32),
                bow=np.asarray(self.bow, np.float32),
                fps=np.int64(self.fps),
            )
            sf.write(
                tmp / AUDIO_FILE, np.asarray(self.audio, np.float32), int(self.sample_rate), subtype="PCM_16"
            )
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
                old = Path(
                    tempfile.mkdtemp(prefix=f".{directory.name}.", suffix=".old", dir=directory.parent)
                )
                old.rmdir()
                directory.rename(old)
            tmp.rename(directory)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            if old is not None and old.exists() and not directory.exists():
                old.rename(directory)  # put the previous take back
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self.path = directory
        return directory

    def _check_for_save(self, directory: Path) -> None:
        j, v, b = (np.asarray(a) for a in (self.joints, self.violin, self.bow))
        if j.ndim != 3 or j.shape[1:] != (sk.J, 3) or j.shape[0] < 1:
            raise TakeError(
                directory, f"cannot save: joints have shape {j.shape}, expected [F>=1, {sk.J}, 3]"
            )
        for name, a in (("violin", v), ("bow", b)):
            if a.shape != (j.shape[0], 4, 3):
                raise TakeError(
                    directory, f"cannot save: {name} has shape {a.shape}, expected [{j.shape[0]}, 4, 3]"
                )
        if int(self.fps) not in KNOWN_FPS:
            raise TakeError(directory, f"cannot save: unknown fps {self.fps!r} (known: {KNOWN_FPS})")
        if int(self.sample_rate) <= 0:
            raise TakeError(directory, f"cannot save: bad sample_rate {self.sample_rate!r}")
        if not isinstance(self.performer, str) or not self.performer.strip():
            raise TakeError(directory, f"cannot save: unknown performer {self.performer!r}")

    @classmethod
    def load(cls, directory: os.PathLike | str) -> Take:
        """Load and validate a take. Raises :class:`TakeError` naming the file and the problem.

        Checks, in order: the directory and its four files exist; ``meta.json`` is a JSON object
        with a non-empty performer, a piece, a known fps, a positive integer sample rate and a format
        version this code reads; ``motion.npz`` holds numeric ``joints [F,73,3]``, ``violin`` and
        ``bow [F,4,3]`` with F >= 1, an fps matching ``meta.json`` and no inf (NaN gaps are allowed);
        rotations deviate from orthonormal by at most ``geometry.ROT_TOL_MAX`` with det > 0 (beyond
        ``geometry.ROT_TOL_SILENT`` they are re-orthonormalised with a :class:`TakeWarning`);
        ``audio.wav`` is readable, non-empty, finite, at the stated sample rate and as long as the
        motion within ``LENGTH_TOLERANCE_S``; ``score.mid`` is a readable MIDI file that does not
        end more than ``LENGTH_TOLERANCE_S + MIDI_TAIL_S`` after the motion.
        """
        directory = Path(directory)
        if not directory.exists():
            raise TakeError(directory, "take directory does not exist")
        if not directory.is_dir():
            raise TakeError(directory, "is not a directory (a take is a directory)")
        missing = [f for f in TAKE_FILES if not (directory / f).is_file()]
        if missing:
            also = f" (also missing: {', '.join(missing[1:])})" if len(missing) > 1 else ""
            raise TakeError(directory / missing[0], f"missing file{also}")

        meta_path = directory / META_FILE
        meta = _read_meta(meta_path)
        performer, fps, sample_rate = meta["performer"], meta["fps"], meta["sample_rate"]

        motion_path = directory / MOTION_FILE
        joints, violin, bow = _read_motion(motion_path, fps)
        n = joints.shape[0]

        audio_path = directory / AUDIO_FILE
        audio = _read_audio(audio_path, sample_rate)
        dur_motion, dur_audio = n / fps, audio.shape[0] / sample_rate
        if abs(dur_motion - dur_audio) > LENGTH_TOLERANCE_S:
            raise TakeError(
                audio_path,
                f"audio lasts {dur_audio:.3f} s but motion lasts {dur_motion:.3f} s "
                f"({n} frames at {fps} fps; tolerance {LENGTH_TOLERANCE_S} s)",
            )

        midi = _read_midi(directory / MIDI_FILE, dur_motion)
        extra = meta.get("extra", {})
        return cls(
            joints=joints, violin=violin, bow=bow, audio=audio, sample_rate=sample_rate, midi=midi, performer=performer,
            piece=str(meta["piece"]), fps=fps, source=str(meta.get("source", "unknown")), name=directory.name,
            path=directory, extra=dict(extra) if isinstance(extra, dict) else {},
        )  # fmt: skip


def _read_midi(midi_path: Path, dur_motion: float) -> pretty_midi.PrettyMIDI:
    """A take's ``score.mid``: a :class:`TakeError` when it is not a readable MIDI file or ends more than
    ``LENGTH_TOLERANCE_S + MIDI_TAIL_S`` after the motion (``dur_motion`` s)."""
    try:
        midi = pretty_midi.PrettyMIDI(str(midi_path))
    except Exception as e:  # mido raises OSError, EOFError, KeyError, ValueError ... on bad files
        raise TakeError(midi_path, f"corrupt MIDI ({type(e).__name__}: {e})") from e
    end = midi.get_end_time()
    if end > dur_motion + LENGTH_TOLERANCE_S + MIDI_TAIL_S:
        raise TakeError(midi_path, f"MIDI ends at {end:.3f} s, after the motion ends ({dur_motion:.3f} s)")
    return midi


def _read_meta(path: Path) -> dict:
    """``meta.json``, validated: returns the dict with ``fps`` and ``sample_rate`` as ints."""
    try:
        meta = json.loads(path.read_bytes())
    except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise TakeError(path, f"corrupt metadata ({type(e).__name__}: {e})") from e
    if not isinstance(meta, dict):
        raise TakeError(path, f"metadata is not a JSON object (got {type(meta).__name__})")
    for key in ("performer", "piece", "fps", "sample_rate"):
        if key not in meta:
            raise TakeError(path, f"metadata lacks '{key}'")
    performer = meta["performer"]
    if not isinstance(performer, str) or not performer.strip():
        raise TakeError(path, f"unknown performer {performer!r} (a non-empty name is required)")
    meta["fps"] = _as_int(meta["fps"])
    if meta["fps"] not in KNOWN_FPS:
        raise TakeError(path, f"unknown fps {meta['fps']!r} (known: {KNOWN_FPS})")
    sr = _as_int(meta["sample_rate"])
    if not isinstance(sr, int) or sr <= 0:
        raise TakeError(path, f"bad sample_rate {meta['sample_rate']!r} (a positive integer in Hz)")
    meta["sample_rate"] = sr
    version = meta.get("format_version", FORMAT_VERSION)
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= FORMAT_VERSION:
        raise TakeError(path, f"format_version {version!r} is not one this code reads (1..{FORMAT_VERSION})")
    return meta


def _as_int(v: object) -> int | object:
    """``v`` as an int when it is an integral number (60 or 60.0), else ``v`` unchanged (or None for bools)."""
    if isinstance(v, bool):
        return None
    if isinstance(v, int):
        return v
    if isinstance(v, float) and np.isfinite(v) and v == int(v):
        return int(v)
    return v


def _read_motion(path: Path, fps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(joints [F,73,3], violin [F,4,3], bow [F,4,3])`` float32 from ``motion.npz``, validated."""
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise TakeError(path, "not an .npz archive (a single .npy array?)")
        with z:
            missing = [k for k in ("joints", "violin", "bow", "fps") if k not in z.files]
            if missing:
                raise TakeError(
                    path, f"missing array(s) {', '.join(missing)} (has: {', '.join(z.files) or 'none'})"
                )
            arrays = {k: z[k] for k in ("joints", "violin", "bow", "fps")}
    except TakeError:
        raise
    except Exception as e:  # zipfile.BadZipFile, ValueError (pickled data), OSError, EOFError ...
        raise TakeError(path, f"corrupt motion file ({type(e).__name__}: {e})") from e
    stored_fps = arrays["fps"]
    if stored_fps.size != 1 or not np.issubdtype(stored_fps.dtype, np.number):
        raise TakeError(
            path, f"fps must be one number, got shape {stored_fps.shape} dtype {stored_fps.dtype}"
        )
    if float(stored_fps.reshape(())) != fps:
        raise TakeError(path, f"fps {stored_fps.reshape(())} disagrees with meta.json fps {fps}")
    out = {}
    for name, tail in (("joints", (sk.J, 3)), ("violin", (4, 3)), ("bow", (4, 3))):
        a = arrays[name]
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise TakeError(path, f"{name} has dtype {a.dtype}, expected floats")
        if a.ndim != 3 or a.shape[1:] != tail:
            raise TakeError(path, f"{name} has shape {a.shape}, expected [F, {tail[0]}, {tail[1]}]")
        out[name] = np.asarray(a, dtype=np.float32)
    n = out["joints"].shape[0]
    if n < 1:
        raise TakeError(path, "motion has no frames")
    for name in ("violin", "bow"):
        if out[name].shape[0] != n:
            raise TakeError(path, f"{name} has {out[name].shape[0]} frames but joints have {n}")
    for name, a in out.items():
        if np.isinf(a).any():
            f = int(np.flatnonzero(np.isinf(a).reshape(n, -1).any(1))[0])
            raise TakeError(
                path, f"{name} contain inf values (first at frame {f}; only NaN gaps are allowed)"
            )
    for name in ("violin", "bow"):
        out[name] = _checked_rotations(path, name, out[name])
    return out["joints"], out["violin"], out["bow"]


#: Rotations whose ``max |RᵀR − I|`` is below this are taken as they are (float32 round-off).
_FAST_ORTHO_TOL = 1e-5


def _checked_rotations(path: Path, name: str, pose: np.ndarray) -> np.ndarray:
    """Validate (and where needed re-orthonormalise) the rotations of poses ``[F, 4, 3]``.

    Fast path: frames with ``max |RᵀR − I| < 1e-5`` and det > 0 are within float32 round-off of a
    rotation and are kept. The rest go through :func:`geometry.orthonormalize` (refused beyond
    ``ROT_TOL_MAX`` or if det <= 0, a :class:`TakeWarning` beyond ``ROT_TOL_SILENT``).
    """
    R = pose[:, :3, :].astype(np.float64)
    G = np.einsum("fji,fjk->fik", R, R) - np.eye(3)
    det = (
        R[:, 0, 0] * (R[:, 1, 1] * R[:, 2, 2] - R[:, 1, 2] * R[:, 2, 1])
        - R[:, 0, 1] * (R[:, 1, 0] * R[:, 2, 2] - R[:, 1, 2] * R[:, 2, 0])
        + R[:, 0, 2] * (R[:, 1, 0] * R[:, 2, 1] - R[:, 1, 1] * R[:, 2, 0])
    )
    with np.errstate(invalid="ignore"):
        ok = (np.abs(G).max(axis=(1, 2)) < _FAST_ORTHO_TOL) & (det > 0)  # NaN frames: False
    gap = np.isnan(R).any(axis=(1, 2))
    todo = ~ok & ~gap
    if not todo.any():
        return pose
    frames = np.flatnonzero(todo)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fixed = geometry.orthonormalize(R[frames], what=f"{name} rotation")
        except RotationError as e:
            # The message's rotation index counts the checked frames; name the frame instead.
            bad = frames[min(_index_in(str(e)), len(frames) - 1)]
            raise TakeError(path, f"{e} [frame {bad}]") from e
    for w in caught:
        warnings.warn(f"{path}: {w.message}", TakeWarning, stacklevel=4)
    pose = pose.copy()
    pose[frames, :3, :] = fixed.astype(np.float32)
    return pose


def _index_in(message: str) -> int:
    """The rotation index in a :class:`~violin_lightning.errors.RotationError` message (0 if none)."""
    m = re.search(r"rotation (\d+)", message)
    return int(m.group(1)) if m else 0


def _read_audio(path: Path, sample_rate: int) -> np.ndarray:
    """Mono float32 samples of ``audio.wav``, validated against ``sample_rate``."""
    try:
        audio, sr = sf.read(path, dtype="float32", always_2d=True)
    except Exception as e:  # soundfile.LibsndfileError (a RuntimeError), OSError ...
        raise TakeError(path, f"unreadable audio ({type(e).__name__}: {e})") from e
    if audio.shape[0] == 0:
        raise TakeError(path, "audio has no samples")
    if sr != sample_rate:
        raise TakeError(path, f"sample rate {sr} disagrees with meta.json sample_rate {sample_rate}")
    audio = audio[:, 0] if audio.shape[1] == 1 else audio.mean(axis=1)  # downmix
    if not np.isfinite(audio).all():
        raise TakeError(path, "audio contains non-finite samples")
    return np.ascontiguousarray(audio, dtype=np.float32)


def find_takes(root: os.PathLike | str) -> list[Path]:
    """Take directories under ``root`` (any directory holding a ``meta.json``), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise TakeError(root, "dataset directory does not exist")
    return sorted(p.parent for p in root.rglob(META_FILE) if not p.parent.name.startswith("."))


def incomplete_takes(root: os.PathLike | str) -> list[tuple[Path, list[str]]]:
    """Folders under ``root`` that hold some of a take's files but no ``meta.json``: ``[(folder, the
    take files it has)]``, sorted (folders whose name starts with a dot, such as caches, are left out)."""
    root = Path(root)
    found: dict[Path, list[str]] = {}
    for name in (MOTION_FILE, AUDIO_FILE, MIDI_FILE):
        for p in root.rglob(name):
            d = p.parent
            if not any(part.startswith(".") for part in d.relative_to(root).parts) and not (d / META_FILE).exists():
                found.setdefault(d, []).append(name)
    return sorted(found.items())


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    d = np.diff(f.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))
