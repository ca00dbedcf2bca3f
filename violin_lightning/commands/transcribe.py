"""``violin-transcribe``: an audio file in, the notes it plays out, as a MIDI file.

    violin-transcribe audio="my take.flac" out=my_take.mid                # T (runs/t/latest.ckpt)
    violin-transcribe audio=my_take.wav out=my_take.mid source=tracker    # pyin, no training
    violin-transcribe audio=my_take.wav t_ckpt=runs/t/other.ckpt out=other.mid

The notes are read the way guided generation reads them (:func:`violin_lightning.models.guidance.guide_for_audio`,
the one way through): T's rolls over the whole piece in half-overlapping windows
(:func:`~violin_lightning.models.motion.longform.transcribe_long`, a progress bar over the windows of long
audio), or the pitch tracker; then tidied (:func:`~violin_lightning.data.guide.tidy_transcription`:
a double stop's staggered onsets aligned, a note read in pieces joined, a third voice inside a double
stop dropped) and validated as a playable violin score. So the file is the ``transcription.mid`` that
``violin-generate`` would write for the same audio and T: the notes the motion would play.

**Input.** Any file librosa reads, any sample rate, mono or stereo (channels are averaged). The log-mel
is computed exactly as T's training data computed it, with the data settings stored in T's checkpoint.

**Output.** ``out`` (default ``<run dir>/transcription.mid``), written to a temporary sibling file and
renamed when complete, so a failure never leaves a file that looks complete. Bad input is one line
(``violin-transcribe: error: ...``), exit code 2, nothing written (docs/bad_input.md).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from violin_lightning import checkpoints, export, validate
from violin_lightning.commands import cli
from violin_lightning.utils import atomic_write

__all__ = ["SOURCES", "main", "transcribe"]

#: Who reads the notes: T (learned) or the pitch tracker (pyin).
SOURCES = ("t", "tracker")


def _say(msg: str) -> None:
    print(f"violin-transcribe: {msg}", file=sys.stderr, flush=True)


def transcribe(audio_path, out, source: str = "t", t_ckpt=None, *, window: int | None = None, fps: float = 30.0,
               device: str = "auto", progress: bool = True, overwrite: bool = False,
               quiet: bool = False) -> dict:  # fmt: skip
    """Transcribe ``audio_path`` into the MIDI file ``out`` (options as in ``conf/transcribe.yaml``).
    Returns ``out``, ``notes [N, 4]`` (onset_s, offset_s, pitch, velocity: the notes written),
    ``n_notes``, ``duration_s``, ``fps``, ``source``, ``message``, ``repairs`` (what the tidying and the
    score validator changed) and ``timings`` (s per stage). Bad input raises :class:`InputError`."""
    from violin_lightning.data.features import check_recording, read_audio
    from violin_lightning.models.guidance import guide_for_audio

    say = (lambda msg: None) if quiet else _say
    validate.check_transcribe_options(source, window, fps)
    audio_path, out = Path(audio_path), Path(out)
    validate.check_midi_out("out", out, overwrite)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    audio, sr = read_audio(audio_path)
    audio = check_recording(audio, sr, f"audio file {audio_path}")
    duration = audio.shape[0] / sr
    t, mel, W = None, None, None
    if source == "t":
        t = checkpoints.load_t(t_ckpt, checkpoints.resolve_device(device))
        spec = checkpoints.t_data_spec(t, window)
        mel = spec.mel(audio, sr, f"audio file {audio_path}")
        fps, W, F = spec.fps, spec.window, len(mel)
        say(f"{audio_path.name}: {duration:.2f} s at {sr} Hz -> {F} frames at {fps:g} fps; T windows of {W} frames "
            f"(from {spec.source})")  # fmt: skip
    else:
        fps = float(fps)
        F = int(duration * fps) + 1
        say(f"{audio_path.name}: {duration:.2f} s at {sr} Hz; the pitch tracker (pyin) at {fps:g} frames/s")
    timings["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    guide, notes, msg = guide_for_audio(source, audio, sr, mel, fps, W, t, 0, None, progress and not quiet, n_frames=F)
    timings["transcribe"] = time.perf_counter() - t0
    if guide is None:
        msg = msg.replace(": generating unguided motion", "")
    say(msg.replace("guided by the transcription of ", "read by "))
    notes = np.asarray(notes, np.float64).reshape(-1, 4)
    atomic_write(out, lambda tmp: export.write_notes_midi(tmp, notes, audio_path.stem), keep_suffix=True)
    say(f"wrote {out} ({len(notes)} notes in {duration:.1f} s; {sum(timings.values()):.1f} s)")
    return {"out": out, "notes": notes, "n_notes": len(notes), "duration_s": duration, "fps": float(fps),
            "source": source, "message": msg, "repairs": dict(guide.repairs) if guide is not None else {},
            "timings": timings}  # fmt: skip


def _run(cfg) -> dict:
    cli.checked(validate.check_transcribe, cfg)
    return transcribe(cfg.audio, cfg.out, source=str(cfg.source), t_ckpt=cfg.get("t_ckpt"), window=cfg.get("window"),
                      fps=float(cfg.fps), device=str(cfg.device), progress=bool(cfg.progress),
                      overwrite=bool(cfg.overwrite))  # fmt: skip


def main() -> None:
    """``violin-transcribe audio=... [out=...] [source=t|tracker]`` (Hydra; see ``conf/transcribe.yaml``)."""
    import hydra

    from violin_lightning.config import CONFIG_PATH

    @hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="transcribe")
    def _hydra_main(cfg) -> None:
        cli.run_one_output("violin-transcribe", cfg, _run, "file")

    cli.hydra_command("violin-transcribe", "transcribe", validate.check_transcribe, _hydra_main)


if __name__ == "__main__":
    main()
