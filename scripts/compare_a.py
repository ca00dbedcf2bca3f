"""A against the judge A and the learning-free oracle on the same test windows.

    python scripts/compare_a.py [--a runs/a/latest.ckpt] [--judge runs/a/judge.ckpt] [hydra overrides]

Prints, over the test windows of the experiment (default ``experiment=demo``): note F1 and onset F1
of A, of the judge A and of the oracle's decode of the ground-truth motion (all against the true
MIDI), the two A's agreement (note F1 of one's notes against the other's, and frame-level agreement
of their thresholded frame rolls), and each A's ARD on ground-truth motion.

Two protocols: per 4 s window (the one A's ``test/note_f1`` uses; notes cut by a window edge count
against the oracle, which reads motion, not rolls) and per whole test take, with the consecutive
test windows (hop = window) stitched back together: A reads each window as in training, the
oracle decodes the whole take, and notes are scored once per take.
"""

from __future__ import annotations

import argparse
import sys

import hydra
import numpy as np
import torch
from hydra import compose, initialize_config_dir

from violin_lightning import checkpoints, instrument
from violin_lightning.errors import InputError
from violin_lightning.metrics.classes import ARD, OracleMeasures, TranscriptionMeasures
from violin_lightning.metrics.notes import note_f1, onset_f1, rolls_to_notes
from violin_lightning.train import CONFIG_PATH


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--a", default="runs/a/latest.ckpt")
    p.add_argument("--judge", default="runs/a/judge.ckpt")
    p.add_argument("overrides", nargs="*", default=["experiment=demo"])
    a = p.parse_args(argv)
    try:  # the checkpoints first, before any data is made: a refused file is one line
        models = {"A": checkpoints.load_a(a.a), "judge A": checkpoints.load_a(a.judge)}
    except InputError as err:
        print(f"compare_a.py: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        cfg = compose("train_a", overrides=[*a.overrides, "paths.output_dir=."])
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    fps, pmin = float(dm.fps), int(dm.pitch_min)
    notes = {k: TranscriptionMeasures(fps, pmin) for k in models}
    agree = TranscriptionMeasures(fps, pmin)  # A's notes scored against the judge's
    oracle = OracleMeasures(fps, pmin)
    ards = {k: ARD(m) for k, m in models.items()}
    agree_frames, n_windows = [], 0
    for batch in dm.test_dataloader():
        mask = batch["mask"]
        with torch.no_grad():
            outs = {k: m.midi_from_motion(batch["motion"], mask) for k, m in models.items()}
        for k in models:
            notes[k].update(outs[k], batch["midi"], mask)
            ards[k].update(batch["motion"], batch["midi"], mask)
        agree.update(outs["A"], outs["judge A"], mask)
        oracle.update(batch["motion"], batch["motion"], batch["midi"], mask)
        for i in range(batch["motion"].shape[0]):
            n = int(mask[i].sum())
            if n >= 8:
                fa, fb = outs["A"][i, :n, 1].numpy() >= 0.5, outs["judge A"][i, :n, 1].numpy() >= 0.5
                agree_frames.append(float((fa == fb).all(axis=-1).mean()))
                n_windows += 1
    take_scores = whole_takes(dm, models, fps, pmin)
    print(f"{n_windows} test windows of {dm.window} frames at {dm.fps} fps")
    scores = {f"{k} {m} F1": v for k, met in notes.items() for m, v in zip(("note", "onset"), met.compute().values())}
    om = oracle.compute()
    scores |= {"oracle (GT motion) note F1": om["note_f1"], "oracle (GT motion) onset F1": om["onset_f1"]}
    for k, v in scores.items():
        print(f"{k:36s} {float(v):.3f}")
    print(f"{'A vs judge A: note F1':36s} {float(agree.compute()['note_f1']):.3f}")
    print(f"{'A vs judge A: frames identical':36s} {np.mean(agree_frames):.3f}")
    for k, v in ards.items():
        print(f"{k + ' ARD on GT motion':36s} {float(v.compute()):.4f}")
    n_takes = len(next(iter(take_scores.values())))
    print(f"{n_takes} whole test takes (stitched windows)")
    for k, v in take_scores.items():
        print(f"{k:36s} {np.mean(v):.3f}")
    return 0


def whole_takes(dm, models: dict, fps: float, pmin: int) -> dict[str, list[float]]:
    """Note and onset F1 per whole test take: A's outputs on the take's consecutive windows and the
    true rolls concatenated, the oracle's decode of the whole take's motion."""
    ds = dm.dataset("test")
    by_take: dict[int, list[tuple[int, int]]] = {}
    for j, (take, start) in enumerate(ds.items.tolist()):
        by_take.setdefault(int(take), []).append((int(start), j))
    scores: dict[str, list[float]] = {}
    for _, windows in sorted(by_take.items()):
        items = [ds[j] for _, j in sorted(windows)]
        motion = torch.cat([it["motion"][it["mask"]] for it in items])
        ref = rolls_to_notes(torch.cat([it["midi"][it["mask"]] for it in items]).numpy(), fps, pmin)
        est = {}
        with torch.no_grad():
            for k, m in models.items():
                rolls = [m.midi_from_motion(it["motion"][None], it["mask"][None])[0][it["mask"]] for it in items]
                est[k] = rolls_to_notes(torch.cat(rolls).numpy(), fps, pmin)
        est["oracle (GT motion)"] = instrument.decode(motion.double().numpy(), fps).notes
        for k, e in est.items():
            scores.setdefault(f"{k} note F1 (take)", []).append(note_f1(ref, e))
            scores.setdefault(f"{k} onset F1 (take)", []).append(onset_f1(ref, e))
    return scores


if __name__ == "__main__":
    raise SystemExit(main())
