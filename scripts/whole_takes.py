"""Whole test takes generated long-form, the way a user gets them: ``violin-generate`` on each test take's
audio file, then the oracle's reading of the whole generated motion against the take's MIDI.

    python scripts/whole_takes.py [--guides t none tracker midi] [--mode autoregressive] [--blend B]
                                  [--overlap O] [hydra overrides]

Rows: each guide source (``t``, the default; ``tracker``; ``none``, the paper's unguided M; ``midi``,
the upper bound: the take's own MIDI as the transcription), the ground truth's motion (its seam
ratios read at the first guide's junctions: what the measure gives for motion with no seams), and
each transcription's own note F1. Columns as Table 1's note measures, plus Jerk (m/frame³) and the seam
jerk ratios of the long-form output (:func:`violin_lightning.metrics.seams.seam_jerk`: third
differences crossing a window junction, and those touching a cross-fade, each against those inside
windows; the mean over takes and the largest take's). Written with the one table writer to
``runs/whole_takes``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra import compose, initialize_config_dir

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning.data.features import notes_array
from violin_lightning.data.take import Take
from violin_lightning.generate import generate
from violin_lightning.metrics import functional as fn
from violin_lightning.metrics.notes import note_f1, onset_f1, oracle_measures
from violin_lightning.metrics.seams import seam_jerk
from violin_lightning.metrics.table import write_table
from violin_lightning.models.longform import cross_fade_seams
from violin_lightning.train import CONFIG_PATH

COLUMNS = ["method", "note F1", "onset F1", "string acc", "semitone err", "transcription note F1", "Jerk", "seam ratio",
           "seam ratio max", "blend ratio", "blend ratio max"]
FORMAT = {"note F1": ".3f", "onset F1": ".3f", "string acc": ".3f", "semitone err": ".2f",
          "transcription note F1": ".3f", "Jerk": ".6f", "seam ratio": ".2f",
          "blend ratio": ".2f",
          "seam ratio max": ".2f", "blend ratio max": ".2f"}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--guides", nargs="+", default=["t", "tracker", "none", "midi"], choices=["t", "tracker", "none", "midi"])
    p.add_argument("--mode", default="autoregressive", choices=["autoregressive", "inpaint"])
    p.add_argument("--ckpt", default="runs/m/latest.ckpt")
    p.add_argument("--t-ckpt", default="runs/t/latest.ckpt")
    p.add_argument("--out", default="runs/whole_takes")
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--overlap", type=float, default=None, help="inpaint overlap, a fraction of the window (default: conf/generate.yaml's)")
    p.add_argument("--blend", type=float, default=None, help="autoregressive cross-fade, a fraction of the window (default: conf/generate.yaml's)")
    p.add_argument("--join", default=None, choices=["impose", "fuse"], help="inpaint: how overlaps join (default: conf/generate.yaml's)")
    p.add_argument("overrides", nargs="*", default=["experiment=demo"])
    a = p.parse_args(argv)
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        cfg = compose("evaluate", overrides=[*a.overrides, "paths.output_dir=."])
        gen = compose("generate", overrides=["audio=unused"])
    blend = float(a.blend) if a.blend is not None else float(gen.blend)
    overlap = float(a.overlap) if a.overlap is not None else float(gen.overlap)
    a.join = a.join or str(gen.inpaint_join)
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    fps = float(dm.fps)
    acc: dict[str, list[dict]] = {}
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        for name in dm.split_take_names("test"):
            take = Take.load(Path(cfg.data.data_dir) / name)
            gt = geometry.to_model_tensor(take.joints, take.bow, take.violin).astype(np.float64)
            ref, dec_gt = notes_array(take.midi), ins.decode(gt, fps)
            gt_row = acc.setdefault("Ground truth", [])
            for g in a.guides:
                out = Path(tmp) / f"{name}-{g}"
                midi = Path(cfg.data.data_dir) / name / "score.mid"
                r = generate(Path(cfg.data.data_dir) / name / "audio.wav", a.ckpt, out, steps=a.steps, mode=a.mode, blend=blend, overlap=overlap,
                             inpaint_join=a.join,
                             performer=int(dm.performers.index(take.performer)), video=False, bvh=False, progress=False,
                             guide=g, t_ckpt=a.t_ckpt, guide_midi=midi)  # fmt: skip
                d = np.load(out / "motion.npz")
                x = d["x_local"].astype(np.float64)[: len(gt)]
                trans = _transcription(out, ref) if g not in ("none", "midi") else None
                acc.setdefault(_label(g), []).append(_row(ins.decode(x, fps), dec_gt, ref, x, trans, r["seams"]))
                if len(gt_row) == len(acc[_label(g)]) - 1:  # the ground truth, measured at the same seams
                    gt_row.append(_row(dec_gt, dec_gt, ref, gt, None, _seams_at(gt, d)))
            print(f"{name}: done ({time.time() - t0:.0f} s)", flush=True)
    rows = [{"method": k, **{c: _summary(c, [v[c.removesuffix(" max")] for v in vals]) for c in COLUMNS[1:]}}
            for k, vals in acc.items()]  # fmt: skip
    protocol = {"sampler": f"DDIM-{a.steps} (eta 0)", "steps": a.steps, "seeds": [0], "n_windows": "whole takes",
                "takes": len(dm.split_take_names("test")), "mode": a.mode, **({"blend": blend} if a.mode == "autoregressive" else {"overlap": overlap, "join": a.join}), "ard_model": "n/a", "checkpoint": a.ckpt,
                "transcriber": a.t_ckpt, "elapsed_s": round(time.time() - t0)}  # fmt: skip
    md, _ = write_table(rows, Path(a.out), COLUMNS, protocol, title="Whole test takes, long-form", float_format=FORMAT)
    print(Path(md).read_text())
    return 0


def _seams_at(x: np.ndarray, d) -> dict:
    """The seam measure of motion ``x`` at the window junctions and cross-fades of a generated
    ``motion.npz`` ``d``: how large the ratio is for motion that has no seams there."""
    junctions, blends = cross_fade_seams(d["window_starts"].tolist(), int(d["overlap_frames"]), len(x))
    return seam_jerk(x, junctions, blends)


def _summary(column: str, values: list[float]) -> float:
    """A column over the takes: the mean, or the largest take's value for a ``max`` column (NaN if none)."""
    v = np.asarray(values, np.float64)
    if np.isnan(v).all():
        return float("nan")
    return float(np.nanmax(v) if column.endswith(" max") else np.nanmean(v))


def _label(g: str) -> str:
    return {"t": "M + guide (T)", "tracker": "M + guide (tracker)", "none": "M (unguided)", "midi": "M + guide (true MIDI)"}[g]


def _transcription(out: Path, ref: np.ndarray) -> float:
    import pretty_midi

    from violin_lightning.data.features import notes_array as na

    return note_f1(ref, na(pretty_midi.PrettyMIDI(str(out / "transcription.mid"))))


def _row(dec, dec_gt, ref, x, trans, seams: dict) -> dict:
    om = oracle_measures(dec, dec_gt, ref)
    jerk = float(fn.jerk(torch.from_numpy(x)[None], fps=30.0))
    return {"note F1": om["note_f1"], "onset F1": onset_f1(ref, dec.notes), "string acc": om["string_accuracy"],
            "semitone err": om["semitone_error"], "transcription note F1": np.nan if trans is None else trans,
            "Jerk": jerk, "seam ratio": seams.get("ratio", np.nan), "blend ratio": seams.get("blend_ratio", np.nan)}  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
