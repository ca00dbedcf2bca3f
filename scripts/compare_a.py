"""A against the judge A and the learning-free oracle on the same test windows.

    python scripts/compare_a.py [--a runs/a/latest.ckpt] [--judge runs/a/judge.ckpt] [hydra overrides]

Prints, over the test windows of the experiment (default ``experiment=demo``): note F1 and onset F1
of A, of the judge A and of the oracle's decode of the ground-truth motion (all against the true
MIDI), the two A's agreement (note F1 of one's notes against the other's, and frame-level agreement
of their thresholded frame rolls), and each A's ARD on ground-truth motion.
"""

from __future__ import annotations

import argparse

import hydra
import numpy as np
import torch
from hydra import compose, initialize_config_dir

from violin_lightning import instrument
from violin_lightning.metrics.functional import ard
from violin_lightning.metrics.notes import note_f1, onset_f1, rolls_to_notes
from violin_lightning.models.audio_generator import AudioGeneratorModule
from violin_lightning.train import CONFIG_PATH


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--a", default="runs/a/latest.ckpt")
    p.add_argument("--judge", default="runs/a/judge.ckpt")
    p.add_argument("overrides", nargs="*", default=["experiment=demo"])
    a = p.parse_args(argv)
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        cfg = compose("train_a", overrides=[*a.overrides, "paths.output_dir=."])
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    models = {"A": AudioGeneratorModule.load_frozen(a.a), "judge A": AudioGeneratorModule.load_frozen(a.judge)}
    fps, pmin = float(dm.fps), int(dm.pitch_min)
    scores: dict[str, list[float]] = {}
    agree_notes, agree_frames, ards = [], [], {k: [] for k in models}
    for batch in dm.test_dataloader():
        with torch.no_grad():
            outs = {k: m.midi_from_motion(batch["motion"], batch["mask"]) for k, m in models.items()}
            for k, m in models.items():
                ards[k].append(float(ard(batch["motion"], batch["midi"], m, batch["mask"])))
        for i in range(batch["motion"].shape[0]):
            n = int(batch["mask"][i].sum())
            if n < 8:
                continue
            ref = rolls_to_notes(batch["midi"][i, :n].numpy(), fps, pmin)
            est = {k: rolls_to_notes(v[i, :n].numpy(), fps, pmin) for k, v in outs.items()}
            est["oracle (GT motion)"] = instrument.decode(batch["motion"][i, :n].double().numpy(), fps).notes
            for k, e in est.items():
                scores.setdefault(f"{k} note F1", []).append(note_f1(ref, e))
                scores.setdefault(f"{k} onset F1", []).append(onset_f1(ref, e))
            agree_notes.append(note_f1(est["A"], est["judge A"]))
            fa = outs["A"][i, :n, 1].numpy() >= 0.5
            fb = outs["judge A"][i, :n, 1].numpy() >= 0.5
            agree_frames.append(float((fa == fb).all(axis=-1).mean()))
    print(f"{len(agree_notes)} test windows of {dm.window} frames at {dm.fps} fps")
    for k, v in scores.items():
        print(f"{k:32s} {np.mean(v):.3f}")
    print(f"{'A vs judge A: note F1':32s} {np.mean(agree_notes):.3f}")
    print(f"{'A vs judge A: frames identical':32s} {np.mean(agree_frames):.3f}")
    for k, v in ards.items():
        print(f"{k + ' ARD on GT motion':32s} {np.mean(v):.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
