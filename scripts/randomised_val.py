"""T on whole takes of one split, heard as they are and under held-out draws of the randomiser
(``violin_lightning.data.randomise``; seeds from ``HELD_OUT_SEED`` up, never drawn for training), and
under single conditions applied to the take's own audio: how the randomiser's ranges were chosen on
the validation pieces, with the NumPy synthesiser's audio alone.

    python scripts/randomised_val.py --t-ckpt runs/t/latest.ckpt [--split val] [--draws 3]
                                     [--data-dir data/demo] [--window 120] [--fluidsynth]

``--fluidsynth`` (only once the ranges are frozen: FluidSynth audio never chooses them) adds every
FluidSynth soundfont found, counted once by real path, and the first one's renderings in a room, over
noise and under an accompaniment.

Rows: note F1 and onset F1 (mir_eval, onset 50 ms, no offset; T's notes as read, before the guide's
tidying), the mean over the split's takes.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from violin_lightning.checkpoints import load_t
from violin_lightning.data import features
from violin_lightning.data import randomise as rz
from violin_lightning.data.audio import SOUNDFONT_GLOBS, render_fluidsynth
from violin_lightning.data.cache import make_splits
from violin_lightning.data.renderings import take_score
from violin_lightning.data.take import Take, find_takes
from violin_lightning.metrics.notes import note_measures
from violin_lightning.models.longform import transcribe_long

SR = 24000


def _conditions(take: Take, n: int, seed: int) -> dict[str, np.ndarray]:
    y = np.asarray(take.audio, np.float64)[:n]
    y = np.pad(y, (0, n - len(y)))
    sc = take_score(take)
    return {
        "room RT60 1.5 s, distant": rz.apply_room(y, SR, 1.5, seed, "distant"),
        "room RT60 2.5 s, distant": rz.apply_room(y, SR, 2.5, seed, "distant"),
        "pink noise, SNR 10 dB": rz.add_noise(y, SR, 10.0, "pink", seed),
        "piano at 0 dB": rz.mix_at_snr(y, rz.accompaniment(sc, SR, n, seed, "piano"), 0.0),
        "strings at 0 dB": rz.mix_at_snr(y, rz.accompaniment(sc, SR, n, seed, "strings"), 0.0),
    }


def _soundfonts() -> list[str]:
    """Every soundfont of the usual folders, once by real path, FluidR3_GM first when present."""
    if shutil.which("fluidsynth") is None:
        return []
    seen: dict[str, str] = {}
    for pattern in SOUNDFONT_GLOBS:
        for f in sorted(glob.glob(pattern)):
            seen.setdefault(os.path.realpath(f), os.path.realpath(f))
    return sorted(seen, key=lambda f: (not Path(f).stem.startswith("FluidR3"), f))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--t-ckpt", default="runs/t/latest.ckpt")
    p.add_argument("--data-dir", default="data/demo")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--draws", type=int, default=3, help="held-out randomiser draws per take")
    p.add_argument("--window", type=int, default=120, help="T's window (frames), as trained")
    p.add_argument("--no-conditions", action="store_true", help="skip the single conditions")
    p.add_argument("--json", help="also write the per-take numbers here")
    p.add_argument("--fluidsynth", action="store_true", help="also every FluidSynth soundfont found")
    a = p.parse_args(argv)
    if not Path(a.t_ckpt).is_file():
        print(f"--t-ckpt: no such file {a.t_ckpt}", file=sys.stderr)
        return 2
    t = load_t(a.t_ckpt)
    dirs = find_takes(Path(a.data_dir))
    takes = [Take.load(d) for d in dirs]
    splits = make_splits([{"piece": x.piece, "performer": x.performer, "n_frames": x.n_frames} for x in takes])
    takes = [x for x in takes if x.piece in set(splits[a.split])]
    fps, n_mels = float(t.fps), int(t.hparams.n_mels)
    soundfonts = _soundfonts() if a.fluidsynth else []
    if a.fluidsynth and not soundfonts:
        print("--fluidsynth: no fluidsynth command or no soundfont found; skipping FluidSynth", file=sys.stderr)
    rows: dict[str, list[dict]] = {}

    def score(name: str, y: np.ndarray, take: Take, ref: np.ndarray) -> None:
        mel = features.mel_spectrogram(y, SR, fps, n_mels=n_mels, target_sr=SR, n_frames=take.n_frames)
        notes = t.read_notes(transcribe_long(t, mel, a.window))
        rows.setdefault(name, []).append({"take": take.name, **note_measures(ref, notes)})

    for i, take in enumerate(tqdm(takes, desc=f"{a.split} takes", unit="take")):
        if take.sample_rate != SR:
            print(f"take {take.name}: {take.sample_rate} Hz, this probe reads {SR} Hz", file=sys.stderr)
            return 2
        ref = features.notes_array(take.midi)
        n = take.n_frames * features.hop_length(SR, fps)
        score("the take's own audio", take.audio, take, ref)
        for k in range(a.draws):
            d = rz.draw_conditions(rz.HELD_OUT_SEED + 1000 * i + k)
            score("held-out randomiser draws", rz.render_randomised(take_score(take), SR, d, n), take, ref)
        if not a.no_conditions:
            for name, y in _conditions(take, n, rz.HELD_OUT_SEED + i).items():
                score(name, y, take, ref)
        for j, sf in enumerate(soundfonts):
            fs = render_fluidsynth(take_score(take), SR, sf, duration=n / SR)
            label = Path(sf).stem
            score(f"FluidSynth {label}", fs, take, ref)
            if j == 0 and not a.no_conditions:
                fake = dataclasses.replace(take, audio=fs)
                for name, y in _conditions(fake, n, rz.HELD_OUT_SEED + i).items():
                    score(f"FluidSynth {label}, {name}", y, take, ref)
    print(f"\nT {a.t_ckpt} on the {len(takes)} {a.split} takes (whole takes; mean over takes)\n")
    print("| audio | note F1 | onset F1 |\n|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {np.mean([x['note_f1'] for x in r]):.3f} | {np.mean([x['onset_f1'] for x in r]):.3f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
