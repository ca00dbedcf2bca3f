"""What a guide plays, without sampling M: each window's ground-truth motion with the guide's rows put in
(both hands and the bow, as ``violin-evaluate``'s guided rows hold them while sampling), read by the oracle
per window as Table 1 reads a row (its note F1, onset F1, string accuracy and semitone error).

    python scripts/guide_probe.py [--split test] [--source t midi] [--held-gap S] [hydra overrides]

The oracle reads the left fingertips and the bow, which the guided M's sampler takes from the guide, so
these columns equal the guided rows' (on the demo: string accuracy 0.9387 here, 0.939 in Table 1) in a
minute instead of a table's run; use it to try a transcriber or a tidying rule on the validation split.
Each take's guide is planned on its whole transcription (``guide_context=take``). ``--held-gap`` sets
:data:`violin_lightning.data.guide.HELD_GAP_S` for the run.
"""

from __future__ import annotations

import argparse

import hydra
import numpy as np
import torch
from hydra import compose, initialize_config_dir

from violin_lightning import checkpoints
from violin_lightning.arms import guidance_for
from violin_lightning.config import CONFIG_PATH
from violin_lightning.data import guide as guide_mod
from violin_lightning.metrics.notes import note_f1, oracle_window_measures, rolls_to_notes


def probe(dm, split: str, source: str, t=None) -> dict[str, float]:
    """The oracle's window measures of the guide of ``source`` (``t`` or ``midi``) on ``split``, each window
    given its slice of its take's guide by the same :class:`~violin_lightning.models.guidance.Guidance` as
    ``violin-evaluate``'s guided rows, and the guide notes' F1 against the true MIDI (mean over takes)."""
    g = guidance_for({"source": source, "mode": "constrain", "rows": "hands"}, dm.fps, dm.pitch_min, t, "take", dm)
    ds = dm.dataset(split)
    items = [ds[i] for i in range(len(ds))]
    f1 = []
    for k in sorted({int(it["take"]) for it in items}):
        take = dm.full_take(k)
        plan = g.take_guide(take)
        f1.append(note_f1(rolls_to_notes(np.asarray(take["midi"]), dm.fps, dm.pitch_min),
                          plan.notes if plan is not None else np.zeros((0, 4))))  # fmt: skip
    batch = {k: torch.stack([it[k] for it in items]) for k in ("motion", "midi", "mask", "take", "start")}
    guides, _ = g.batch_guides(batch)
    x = batch["motion"]
    held = g.constraint(guides, x)
    if held is not None:
        x = torch.where(held[0], held[1], x)
    r = oracle_window_measures(x, batch["motion"], batch["midi"], batch["mask"], fps=dm.fps, pitch_min=dm.pitch_min)
    return {k: float(v) for k, v in r.items()} | {"guide note F1": float(np.mean(f1)), "windows": len(items)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--source", nargs="+", default=["t", "midi"], choices=["t", "midi"])
    p.add_argument("--held-gap", type=float, default=None,
                   help=f"HELD_GAP_S for this run (default {guide_mod.HELD_GAP_S})")
    p.add_argument("overrides", nargs="*", default=["experiment=demo"])
    a = p.parse_args(argv)
    if a.held_gap is not None:
        guide_mod.HELD_GAP_S = float(a.held_gap)
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        cfg = compose("evaluate", overrides=[*a.overrides, "paths.output_dir=."])
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    t = checkpoints.load_t(str(cfg.t_ckpt), "cpu") if "t" in a.source else None
    for source in a.source:
        r = probe(dm, a.split, source, t)
        print(f"{source:5s} {a.split} ({r['windows']} windows): string acc {r['string_accuracy']:.4f}  semitone err "
              f"{r['semitone_error']:.3f}  note F1 {r['note_f1']:.3f}  onset F1 {r['onset_f1']:.3f}  "
              f"guide notes' F1 {r['guide note F1']:.3f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
