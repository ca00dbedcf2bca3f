"""``violin-evaluate``: every metric on the test split for one or more M checkpoints.

It writes one table (Markdown + CSV + protocol JSON, with :func:`metrics.table.write_table`) in
the layout of the paper's Table 1 — L1, DTW, Jerk, ARD — plus the columns that go past the paper:
ARD scored by a *judge* A (another seed), the oracle's named measures (note F1, onset F1, string
accuracy, semitone error) and bowing F1. Rows: each M arm, two trivial baselines on the same
windows (the mean pose, and the ground truth of another take), and the Ground truth.

    violin-evaluate experiment=demo ckpt=runs/m/latest.ckpt
    violin-evaluate experiment=demo ckpt=arms.yaml     # arms.yaml: {"M (λ_ARD=0)": a.ckpt, ...}
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from violin_lightning import utils
from violin_lightning.train import CONFIG_PATH

log = logging.getLogger(__name__)

#: Table 1's columns, then ours.
COLUMNS = ["method", "L1", "DTW", "Jerk", "ARD", "ARD (judge)", "note F1", "onset F1", "string acc",
           "semitone err", "bowing F1", "s/window"]  # fmt: skip
FLOAT_FORMAT = {"L1": ".4f", "DTW": ".4f", "Jerk": ".6f", "ARD": ".4f", "ARD (judge)": ".4f", "note F1": ".3f",
                "onset F1": ".3f", "string acc": ".3f", "semitone err": ".2f", "bowing F1": ".3f", "s/window": ".2f"}  # fmt: skip
GROUP_COLUMNS = ["method", "metric", "all", "joints", "right_arm", "left_arm", "left_hand", "bow"]


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def load_m(path: str | Path, device: torch.device, a_ckpt: str | None = None):
    """Load an M checkpoint (EMA weights when it was trained with EMA) with its A, if it has one."""
    from violin_lightning.models.motion_diffusion import MotionDiffusionModule

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: M checkpoint does not exist (train one with `make train-m`)")
    try:
        m = MotionDiffusionModule.load_from_checkpoint(str(path), map_location="cpu", weights_only=False)
    except (KeyError, TypeError, RuntimeError) as e:
        raise ValueError(f"{path}: not an M (MotionDiffusionModule) checkpoint ({type(e).__name__}: {e})") from e
    m.to(device).eval()
    return m


def load_a(path: str | Path | None, device: torch.device):
    if path is None:
        return None
    from violin_lightning.models.audio_generator import AudioGeneratorModule

    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: A checkpoint does not exist (train one with `make train-a`)")
    return AudioGeneratorModule.load_frozen(str(path), map_location="cpu").to(device)


def resolve_arms(ckpt) -> dict[str, str]:
    """``ckpt`` as ``{row name: checkpoint}``: a checkpoint path (one row, "M"), a mapping, or a
    ``.yaml``/``.json`` file holding that mapping (names may hold any characters there)."""
    if isinstance(ckpt, DictConfig):
        return {str(k): str(v) for k, v in OmegaConf.to_container(ckpt, resolve=True).items()}
    if isinstance(ckpt, Mapping):
        return {str(k): str(v) for k, v in ckpt.items()}
    path = Path(str(ckpt))
    if path.suffix in (".yaml", ".yml", ".json"):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the list of checkpoints to evaluate does not exist")
        arms = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
        if not isinstance(arms, dict) or not arms:
            raise ValueError(f"{path}: expected a mapping {{row name: checkpoint path}}")
        return {str(k): str(v) for k, v in arms.items()}
    return {"M": str(path)}


def _windows(dm, n_windows: int | None) -> list[dict]:
    out, n = [], 0
    for batch in dm.test_dataloader():
        out.append(batch)
        n += batch["motion"].shape[0]
        if n_windows is not None and n >= n_windows:
            break
    if not out:
        raise RuntimeError("the test split has no windows; use more pieces or a smaller data.window")
    if n_windows is not None:
        keep, rest = [], n_windows
        for b in out:
            k = min(rest, b["motion"].shape[0])
            keep.append({key: v[:k] for key, v in b.items()})
            rest -= k
            if rest == 0:
                break
        out = keep
    return out


def _cat(batches: Iterable[dict], key: str) -> torch.Tensor:
    return torch.cat([b[key] for b in batches])


def score(pred: torch.Tensor, gt: dict, fps: float, pitch_min: int, a_model=None, judge=None,
          gt_decoded: list | None = None) -> dict:
    """Every metric of ``pred [N,F,77,3]`` against the ground-truth windows ``gt`` (concatenated
    batch: motion, midi, mask). Returns the row values and the per-group values."""
    from violin_lightning import instrument
    from violin_lightning.metrics import functional as fn
    from violin_lightning.metrics.notes import bowing_f1, oracle_measures, rolls_to_notes

    motion, midi, mask = gt["motion"], gt["midi"], gt["mask"]
    row: dict = {
        "L1": float(fn.l1(pred, motion, mask)),
        "DTW": float(fn.dtw(pred, motion, mask)),
        "Jerk": float(fn.jerk(pred, mask, fps=fps)),
    }
    with torch.no_grad():
        if a_model is not None:
            row["ARD"] = float(fn.ard(pred, midi, a_model, mask))
        if judge is not None:
            row["ARD (judge)"] = float(fn.ard(pred, midi, judge, mask))
    groups = {
        "L1": {k: float(v) for k, v in fn.per_group(fn.l1, pred, motion, mask).items()},
        "DTW": {k: float(v) for k, v in fn.per_group(fn.dtw, pred, motion, mask).items()},
        "Jerk": {k: float(v) for k, v in fn.per_group(fn.jerk, pred, mask, fps=fps).items()},
    }
    acc: dict[str, list[float]] = {"note F1": [], "onset F1": [], "string acc": [], "semitone err": [], "bowing F1": []}
    p_np, g_np, m_np = pred.double().cpu().numpy(), motion.double().cpu().numpy(), mask.cpu().numpy()
    for i in range(p_np.shape[0]):
        n = int(m_np[i].sum())
        if n < 8:
            continue
        ref = rolls_to_notes(midi[i, :n].cpu().numpy(), fps, pitch_min)
        dec_gt = gt_decoded[i] if gt_decoded is not None else instrument.decode(g_np[i, :n], fps)
        dec = instrument.decode(p_np[i, :n], fps)
        om = oracle_measures(dec, dec_gt, ref)
        acc["note F1"].append(om["note_f1"])
        acc["onset F1"].append(om["onset_f1"])
        acc["string acc"].append(om["string_accuracy"])
        acc["semitone err"].append(om["semitone_error"])
        acc["bowing F1"].append(bowing_f1(p_np[i, :n], g_np[i, :n], fps))
    for k, v in acc.items():
        row[k] = float(np.nanmean(v)) if v and not np.all(np.isnan(v)) else float("nan")
    return {"row": row, "groups": groups}


def evaluate(cfg: DictConfig) -> dict:
    """Score every arm of ``cfg.ckpt`` on the test split and write the table. Returns the rows."""
    import lightning as L

    from violin_lightning import instrument
    from violin_lightning.metrics.table import format_table, write_table

    L.seed_everything(int(cfg.seed), workers=True)
    device = resolve_device(str(cfg.device))
    arms = resolve_arms(cfg.ckpt)
    seeds = [int(s) for s in (cfg.seeds if OmegaConf.is_list(cfg.seeds) else [cfg.seeds])]

    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    batches = _windows(dm, cfg.get("n_windows"))
    gt = {k: _cat(batches, k) for k in ("motion", "midi", "mask", "mel", "performer", "prev", "prev_mask", "take")}
    gt = {k: v.to(device) for k, v in gt.items()}
    fps, pitch_min = float(dm.fps), int(dm.pitch_min)
    n_win = int(gt["motion"].shape[0])
    log.info("test split: %d windows of %d frames from %d takes", n_win, gt["motion"].shape[1],
             len(set(gt["take"].tolist())))  # fmt: skip

    first_m = load_m(next(iter(arms.values())), device)
    a_path = cfg.get("a_ckpt") or first_m.hparams.get("a_checkpoint")
    a_model = load_a(a_path, device) if a_path and Path(a_path).is_file() else None
    judge_path = cfg.get("judge_a_ckpt")
    if judge_path is None:
        default_judge = Path(cfg.paths.runs_dir) / "a" / "judge.ckpt"
        judge_path = str(default_judge) if default_judge.exists() else None
    judge = load_a(judge_path, device) if judge_path else None
    if a_model is None:
        log.warning("no A checkpoint: the ARD column stays empty")

    g_np = gt["motion"].double().cpu().numpy()
    m_np = gt["mask"].cpu().numpy()
    gt_decoded = [instrument.decode(g_np[i, : int(m_np[i].sum())], fps) if m_np[i].sum() >= 8 else None
                  for i in range(n_win)]  # fmt: skip
    rows, group_rows = [], []

    def add(name: str, pred: torch.Tensor, secs: float | None = None) -> None:
        s = score(pred, gt, fps, pitch_min, a_model, judge, gt_decoded)
        row = {"method": name, **s["row"]}
        if secs is not None:
            row["s/window"] = secs
        rows.append(row)
        for metric, vals in s["groups"].items():
            group_rows.append({"method": name, "metric": metric, **vals})
        log.info("%s: %s", name, {k: round(v, 5) for k, v in s["row"].items() if isinstance(v, float)})

    sampler, steps, eta = str(cfg.sampler), int(cfg.steps), float(cfg.eta)
    for name, path in arms.items():
        m = first_m if path == next(iter(arms.values())) else load_m(path, device)
        preds, secs = [], 0.0
        for seed in seeds:
            g = torch.Generator(device=device).manual_seed(seed)
            t0 = time.perf_counter()
            out = []
            for b in batches:
                bb = {k: v.to(device) for k, v in b.items()}
                with torch.no_grad():
                    out.append(m.sample(bb["mel"], bb["performer"], prev=bb["prev"], prev_mask=bb["prev_mask"],
                                        steps=steps, sampler=sampler, eta=eta, generator=g, mask=bb["mask"]))  # fmt: skip
            secs += time.perf_counter() - t0
            preds.append(torch.cat(out))
        pred = torch.cat(preds) if len(preds) > 1 else preds[0]
        if len(preds) > 1:
            gt_rep = {k: v.repeat(len(preds), *[1] * (v.ndim - 1)) for k, v in gt.items()}
            s = score(pred, gt_rep, fps, pitch_min, a_model, judge, gt_decoded * len(preds))
            rows.append({"method": name, **s["row"], "s/window": secs / (n_win * len(seeds))})
            for metric, vals in s["groups"].items():
                group_rows.append({"method": name, "metric": metric, **vals})
        else:
            add(name, pred, secs / n_win)

    # Baselines on the same windows: the training mean pose, and the ground truth of another take.
    mean = torch.as_tensor(dm.stats["motion_mean"], dtype=gt["motion"].dtype, device=device)
    add("Mean pose", mean.expand_as(gt["motion"]).clone())
    add("Other take (GT)", _other_take(gt["motion"], gt["take"]))
    add("Ground truth", gt["motion"])
    gt_row = rows[-1]
    for k in ("L1", "DTW"):
        gt_row[k] = None  # "–" as in the paper (identically 0)

    protocol = {
        "sampler": f"{sampler.upper()}" + (f"-{steps} (eta {eta})" if sampler == "ddim" else f"-{first_m.hparams.timesteps}"),
        "steps": steps if sampler == "ddim" else int(first_m.hparams.timesteps),
        "seeds": seeds,
        "n_windows": n_win,
        "window_frames": int(gt["motion"].shape[1]),
        "fps": fps,
        "test_takes": sorted({dm.take_names[int(t)] for t in gt["take"].tolist()}),
        "ard_model": str(a_path) if a_model is not None else "none",
        "judge_ard_model": str(judge_path) if judge is not None else "none",
        "units": "L1, DTW: metres (mean over coordinates, violin-local frame); Jerk: m/frame^3; ARD: L2 over 3P",
        "checkpoints": {k: str(v) for k, v in arms.items()},
    }
    out = Path(str(cfg.out))
    md, csv = write_table(rows, out, COLUMNS, protocol, title="Table 1 (test split)", float_format=FLOAT_FORMAT,
                          notes=["The paper's DTW of 257 cannot be reproduced from its eq. 10 with any natural "
                                 "reduction; ours is (1/F)·path sum of per-frame mean-abs costs (PAPER.md).",
                                 "Baselines: the training mean pose; the ground truth of another test take."])  # fmt: skip
    write_table(group_rows, out.with_name(out.name + "_groups"), GROUP_COLUMNS, protocol,
                title="Per-group L1, DTW and Jerk", float_format=".5f")  # fmt: skip
    print(format_table(rows, COLUMNS, float_format=FLOAT_FORMAT))
    print(f"table: {md} ({csv})")
    return {"rows": rows, "table": str(md)}


def _other_take(motion: torch.Tensor, take: torch.Tensor) -> torch.Tensor:
    """For each window, the ground truth of a window from a different take (the next one that is)."""
    n = motion.shape[0]
    idx = []
    for i in range(n):
        j = next((k % n for k in range(i + 1, i + n) if int(take[k % n]) != int(take[i])), (i + 1) % n)
        idx.append(j)
    return motion[torch.as_tensor(idx, device=motion.device)]


@utils.task_wrapper
def _run(cfg: DictConfig) -> dict:
    utils.print_config_tree(cfg, save_to=Path(cfg.paths.output_dir) / "config.yaml")
    return evaluate(cfg)


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="evaluate")
def main(cfg: DictConfig) -> None:
    _run(cfg)


if __name__ == "__main__":
    main()
