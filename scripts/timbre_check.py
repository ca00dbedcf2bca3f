"""Robustness to timbre: generate motion from the same scores rendered by the NumPy synthesiser and
by FluidSynth (General MIDI violin), and compare the oracle's reading of the generated motion
against the MIDI.

    python scripts/timbre_check.py --ckpt runs/m/latest.ckpt [--pieces 3 --seconds 30]

Needs the ``fluidsynth`` CLI and a GM soundfont (``apt install fluidsynth fluid-soundfont-gm``).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import soundfile as sf

from violin_lightning import instrument
from violin_lightning.data.audio import fluidsynth_available, render_fluidsynth
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.synthetic import synthesize_take
from violin_lightning.generate import generate
from violin_lightning.metrics.notes import note_f1, onset_f1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", default="runs/m/latest.ckpt")
    p.add_argument("--pieces", type=int, default=3)
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--fps", type=int, default=30, help="M's frame rate")
    p.add_argument("--mode", default="inpaint")
    a = p.parse_args(argv)
    if not fluidsynth_available():
        print("timbre check: fluidsynth or a GM soundfont is not installed; nothing to compare")
        return 2
    rows = {"numpy": [], "fluidsynth": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.pieces):
            take = synthesize_take(generate_melody(1000 + k, duration_s=a.seconds), performer=k % 6, seed=k,
                                   fps=a.fps, sample_rate=24000)  # fmt: skip
            ref = take.score.as_array()
            audio = {"numpy": take.audio,
                     "fluidsynth": render_fluidsynth(take.score, sample_rate=24000, duration=take.duration)}  # fmt: skip
            for name, wav in audio.items():
                path = Path(tmp) / f"{name}_{k}.wav"
                sf.write(path, np.asarray(wav, np.float32), 24000)
                out = generate(path, a.ckpt, Path(tmp) / f"out_{name}_{k}", performer=k % 6, mode=a.mode,
                               video=False, bvh=False, progress=False)  # fmt: skip
                x = np.load(Path(out["out_dir"]) / "motion.npz")["x_local"].astype(np.float64)
                dec = instrument.decode(x, a.fps)
                rows[name].append((onset_f1(ref, dec.notes), note_f1(ref, dec.notes)))
    print(f"{a.pieces} pieces of {a.seconds:.0f} s, {a.mode}, DDIM-50, oracle reading of the generated motion vs the MIDI")
    print("| audio | onset F1 | note F1 |\n|---|---|---|")
    for name, r in rows.items():
        r = np.array(r)
        print(f"| {name} | {r[:, 0].mean():.3f} | {r[:, 1].mean():.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
