"""Small, valid takes for tests and benchmarks, independent of the synthetic violinist.

Motion is smooth (sums of slow sines) with valid rotations, audio is a sine tone (optionally with
clicks), MIDI holds a few notes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pretty_midi

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data.take import Take


def smooth_motion(n_frames: int, fps: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(joints [F,73,3], violin [F,4,3], bow [F,4,3])`` float32, world, metres."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    base = rng.normal(0.0, 0.3, size=(sk.J, 3)) + np.array([0.0, 0.0, 1.2])
    amp = rng.uniform(0.005, 0.05, size=(sk.J, 3))
    freq = rng.uniform(0.2, 2.0, size=(sk.J, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(sk.J, 3))
    joints = base + amp * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
    a = 0.3 * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 6))
    b = 0.2 * np.sin(2 * np.pi * 0.5 * t + rng.uniform(0, 6))
    Rv = geometry.rotation_z(a) @ geometry.rotation_x(b)
    tv = np.stack([0.2 + 0.02 * np.sin(t), 0.1 + 0.01 * np.cos(2 * t), 1.4 + 0.01 * np.sin(3 * t)], -1)
    violin = geometry.make_pose(Rv, tv)
    c = 0.5 * np.sin(2 * np.pi * 0.7 * t + rng.uniform(0, 6))
    Rb = Rv @ geometry.rotation_y(0.4 + 0.1 * c) @ geometry.rotation_z(c)
    tb = tv + np.stack([0.1 * np.sin(2 * np.pi * 0.7 * t), 0.05 * np.cos(t), 0.05 + 0 * t], -1)
    bow = geometry.make_pose(Rb, tb)
    return joints.astype(np.float32), violin.astype(np.float32), bow.astype(np.float32)


def sine_audio(duration: float, sr: int, freq: float = 440.0, clicks: tuple[float, ...] = (),
               amp: float = 0.1) -> np.ndarray:
    n = int(round(duration * sr))
    y = amp * np.sin(2 * np.pi * freq * np.arange(n) / sr)
    for c in clicks:
        y[int(round(c * sr))] += 0.9
    return y.astype(np.float32)


def make_midi(notes: list[tuple[float, float, int, int]] | None) -> pretty_midi.PrettyMIDI:
    """``notes``: (onset_s, offset_s, pitch, velocity); ``None`` -> a few default notes."""
    pm = pretty_midi.PrettyMIDI(initial_tempo=120.0)
    inst = pretty_midi.Instrument(program=40, name="violin")
    if notes is None:
        notes = [(0.5, 1.0, 67, 80), (1.0, 1.5, 69, 90), (1.5, 2.5, 71, 100)]
    for on, off, p, v in notes:
        inst.notes.append(pretty_midi.Note(velocity=int(v), pitch=int(p), start=float(on), end=float(off)))
    pm.instruments.append(inst)
    return pm


def make_take(
    n_frames: int = 300,
    fps: int = 60,
    sr: int = 24000,
    performer: str = "p0",
    piece: str = "piece0",
    seed: int = 0,
    notes: list[tuple[float, float, int, int]] | None = None,
    clicks: tuple[float, ...] = (),
    audio: np.ndarray | None = None,
) -> Take:
    joints, violin, bow = smooth_motion(n_frames, fps, seed)
    if audio is None:
        audio = sine_audio(n_frames / fps, sr, clicks=clicks)
    return Take(
        joints=joints,
        violin=violin,
        bow=bow,
        audio=audio,
        sample_rate=sr,
        midi=make_midi(notes),
        performer=performer,
        piece=piece,
        fps=fps,
        source="test",
    )


def make_dataset(
    root: Path,
    n_performers: int = 2,
    n_pieces: int = 4,
    n_frames: int = 300,
    fps: int = 60,
    sr: int = 24000,
    seed: int = 0,
) -> list[Path]:
    """Every performer plays every piece: ``root/<performer>_<piece>/``."""
    out = []
    for p in range(n_performers):
        for q in range(n_pieces):
            take = make_take(n_frames, fps, sr, f"perf{p}", f"piece{q:02d}", seed=seed + 100 * p + q)
            out.append(take.save(Path(root) / f"perf{p}_piece{q:02d}"))
    return out
