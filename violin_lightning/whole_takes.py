"""The whole-take protocol (``violin-evaluate protocol=takes``): every test take generated long-form the way a user
gets it (:func:`~violin_lightning.generation.generate` on the take's audio file), then the oracle's reading of the
whole generated motion against the take's MIDI.

Rows: each guide source of ``takes.guides`` (``t``, the default; ``tracker``; ``none``, the paper's unguided M;
``midi``, the upper bound: the take's own MIDI as the transcription), the ground truth's motion (its seam ratios read
at the first guide's junctions: what the measure gives for motion with no seams), and each transcription's own note
F1. Columns as Table 1's note measures, plus Jerk (m/frame³) and the seam jerk ratios of the long-form output
(:func:`violin_lightning.metrics.seams.seam_jerk`: third differences crossing a window junction, and those touching
a cross-fade, each against those inside windows; the mean over takes and the largest take's). Written with the one
table writer to ``out``.
"""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning.data.features import notes_array
from violin_lightning.data.take import Take
from violin_lightning.generation import generate
from violin_lightning.metrics import functional as fn
from violin_lightning.metrics.notes import note_f1, onset_f1, oracle_measures
from violin_lightning.metrics.seams import seam_jerk
from violin_lightning.metrics.table import write_table
from violin_lightning.models.motion.longform import cross_fade_seams

log = logging.getLogger(__name__)

COLUMNS = ["method", "note F1", "onset F1", "string acc", "semitone err", "transcription note F1", "Jerk", "seam ratio",
           "seam ratio max", "blend ratio", "blend ratio max"]  # fmt: skip
FLOAT_FORMAT = {"note F1": ".3f", "onset F1": ".3f", "string acc": ".3f", "semitone err": ".2f",
                "transcription note F1": ".3f", "Jerk": ".6f", "seam ratio": ".2f", "blend ratio": ".2f",
                "seam ratio max": ".2f", "blend ratio max": ".2f"}  # fmt: skip
#: The guide sources of the rows, and each row's name.
LABELS = {"t": "M + guide (T)", "tracker": "M + guide (tracker)", "none": "M (unguided)",
          "midi": "M + guide (true MIDI)"}


def evaluate_takes(cfg: DictConfig, generate_defaults: DictConfig) -> dict:
    """The whole-take table of the M checkpoint ``cfg.ckpt`` (``conf/evaluate.yaml`` with ``protocol=takes``;
    ``cfg.takes`` sets the guides, the long-form mode and its joins, null taking ``generate_defaults``, the
    composed ``conf/generate.yaml``). Returns ``{"rows", "table"}`` (the rows and the Markdown table's path)."""
    opts = cfg.takes
    blend = float(opts.blend if opts.blend is not None else generate_defaults.blend)
    overlap = float(opts.overlap if opts.overlap is not None else generate_defaults.overlap)
    join = str(opts.inpaint_join or generate_defaults.inpaint_join)
    mode, seed = str(opts.mode), int(list(cfg.seeds)[0])
    ckpt, t_ckpt = str(cfg.ckpt), str(cfg.t_ckpt)
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    fps, data_dir = float(dm.fps), Path(cfg.data.data_dir)
    names = dm.split_take_names(str(cfg.get("split", "test")))
    acc: dict[str, list[dict]] = {}
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            take = Take.load(data_dir / name)
            gt = geometry.to_model_tensor(take.joints, take.bow, take.violin).astype(np.float64)
            ref, dec_gt = notes_array(take.midi), ins.decode(gt, fps)
            gt_row = acc.setdefault("Ground truth", [])
            for g in opts.guides:
                out = Path(tmp) / f"{name}-{g}"
                r = generate(data_dir / name / "audio.wav", ckpt, out, sampler=str(cfg.sampler), steps=int(cfg.steps),
                             eta=float(cfg.eta), seed=seed, mode=mode, blend=blend, overlap=overlap, inpaint_join=join,
                             performer=int(dm.performers.index(take.performer)), video=False, bvh=False, progress=False,
                             device=str(cfg.device), guide=str(g), t_ckpt=t_ckpt,
                             guide_midi=data_dir / name / "score.mid")  # fmt: skip
                d = np.load(out / "motion.npz")
                x = d["x_local"].astype(np.float64)[: len(gt)]
                trans = _transcription(out, ref) if g not in ("none", "midi") else None
                acc.setdefault(LABELS[g], []).append(_row(ins.decode(x, fps), dec_gt, ref, x, trans, r["seams"]))
                if len(gt_row) == len(acc[LABELS[g]]) - 1:  # the ground truth, measured at the same seams
                    gt_row.append(_row(dec_gt, dec_gt, ref, gt, None, _seams_at(gt, d)))
            log.info("%s: done (%.0f s)", name, time.time() - t0)
    rows = [{"method": k, **{c: _summary(c, [v[c.removesuffix(" max")] for v in vals]) for c in COLUMNS[1:]}}
            for k, vals in acc.items()]  # fmt: skip
    joins = {"blend": blend} if mode == "autoregressive" else {"overlap": overlap, "join": join}
    protocol = {"sampler": f"{str(cfg.sampler).upper()}-{int(cfg.steps)} (eta {float(cfg.eta):g})",
                "steps": int(cfg.steps),
                "seeds": [seed], "n_windows": "whole takes", "takes": len(names), "mode": mode, **joins,
                "ard_model": "n/a", "checkpoint": ckpt, "transcriber": t_ckpt,
                "elapsed_s": round(time.time() - t0)}  # fmt: skip
    md, _ = write_table(rows, Path(str(cfg.out)), COLUMNS, protocol, title="Whole test takes, long-form",
                        float_format=FLOAT_FORMAT)  # fmt: skip
    return {"rows": rows, "table": md}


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


def _transcription(out: Path, ref: np.ndarray) -> float:
    import pretty_midi

    return note_f1(ref, notes_array(pretty_midi.PrettyMIDI(str(out / "transcription.mid"))))


def _row(dec, dec_gt, ref, x, trans, seams: dict) -> dict:
    om = oracle_measures(dec, dec_gt, ref)
    jerk = float(fn.jerk(torch.from_numpy(x)[None], fps=30.0))
    return {"note F1": om["note_f1"], "onset F1": onset_f1(ref, dec.notes), "string acc": om["string_accuracy"],
            "semitone err": om["semitone_error"], "transcription note F1": np.nan if trans is None else trans,
            "Jerk": jerk, "seam ratio": seams.get("ratio", np.nan),
            "blend ratio": seams.get("blend_ratio", np.nan)}  # fmt: skip
