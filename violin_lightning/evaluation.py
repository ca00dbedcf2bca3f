"""Evaluation from Python: :func:`evaluate` (a composed ``evaluate`` config in, the table's rows out) and
its steps: loading the models, the test data, each M row over its seeds (a ``trainer.test`` run), the
protocol and the tables. ``violin-evaluate`` (:mod:`violin_lightning.commands.evaluate`) is its command line;
the table is described there.

**DDP.** With a trainer of several ranks (``trainer=ddp``; on CPUs with ``trainer.accelerator=cpu
trainer.devices=2``) each rank loads the models on its own device and scores its shard of the windows:
the first ``n_windows`` are cut into batches of ``data.eval_batch_size`` in order and rank ``r`` takes
the batches ``r, r + world_size, ...``
(:meth:`~violin_lightning.data.datamodule.ViolinDataModule.shard_loader`, the loader of validation and
test in training too). Every measure keeps sum states that reduce over the ranks, M's noise is seeded
by ``(seed, window index)`` and a baseline's prediction depends on the window alone, so every rank
computes one process's rows. Global rank 0 alone writes and prints the tables; every rank returns the
rows. ``s/window`` is rank 0's sampling seconds over the windows rank 0 sampled. ``callbacks``
(optional, ``_target_`` nodes as in training) are added to the test trainer.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from violin_lightning import checkpoints, utils, validate
from violin_lightning.arms import guidance_for, resolve_arms
from violin_lightning.errors import InputError
from violin_lightning.metrics.functional import REPORT_GROUPS

log = logging.getLogger(__name__)

#: Table 1's columns, then ours, with the ``test/*`` name each is read from.
KEYS = {"L1": "l1", "DTW": "dtw", "Jerk": "jerk", "Jerk ×GT": "jerk_ratio", "ARD": "ard", "ARD (judge)": "ard_judge",
        "note F1": "oracle_note_f1",
        "onset F1": "oracle_onset_f1", "string acc": "oracle_string_accuracy", "semitone err": "oracle_semitone_error",
        "bowing F1": "bowing_f1", "judge note F1": "judge_note_f1", "T note F1": "guide_note_f1",
        "bone std (mm)": "bone_std_mm", "bone std max (mm)": "bone_std_max_mm", "foot speed (mm/s)": "foot_speed_mm_s",
        "foot p95 (mm/s)": "foot_speed_p95_mm_s"}  # fmt: skip
COLUMNS = ["method", *KEYS, "s/window"]
FLOAT_FORMAT = {"L1": ".4f", "DTW": ".4f", "Jerk": ".6f", "Jerk ×GT": ".2f", "ARD": ".4f", "ARD (judge)": ".4f",
                "note F1": ".3f",
                "onset F1": ".3f", "string acc": ".3f", "semitone err": ".2f", "bowing F1": ".3f",
                "judge note F1": ".3f",
                "T note F1": ".3f", "bone std (mm)": ".2f", "bone std max (mm)": ".1f", "foot speed (mm/s)": ".1f",
                "foot p95 (mm/s)": ".1f", "s/window": ".2f"}  # fmt: skip
GROUP_COLUMNS = ["method", "metric", *REPORT_GROUPS]
#: The ``measures=field`` table's columns (the measures music-to-motion papers report; docs/measures.md), with the
#: ``test/*`` name each is read from; ``sample div`` comes from the rows' seed runs together.
FIELD_KEYS = {"FID_k": "fid_k", "FID_k low": "fid_k_low", "FID_k high": "fid_k_high", "FID_g": "fid_g",
              "FID_g low": "fid_g_low", "FID_g high": "fid_g_high", "Div_k": "div_k", "Div_g": "div_g",
              "BAS (Bailando)": "bas_bailando", "BAS (FACT)": "bas_fact", "PFC": "pfc", "foot skating": "foot_skating",
              "L1 body": "l1_part_body", "L1 right hand": "l1_part_right_hand", "L1 left hand": "l1_part_left_hand",
              "L1 fingertips": "l1_part_fingertips", "PCK@0.1": "pck", "bone err (mm)": "bone_error_mm",
              "bow-attack F1": "bow_attack_f1"}  # fmt: skip
FIELD_COLUMNS = ["method", *FIELD_KEYS, "sample div (m)"]
#: The real set of FID and Div: this many of the training split's seeded windows (fewer when it has fewer).
FIELD_REFERENCE_WINDOWS = 512
BASELINES = {"Mean pose": "mean", "Other take (GT)": "other_take", "Ground truth": "ground_truth"}


def _row(name: str, res: dict) -> tuple[dict, list[dict]]:
    row = {"method": name, **{col: res.get(f"test/{k}") for col, k in KEYS.items()}}
    groups = [{"method": name, "metric": kind.upper() if kind != "jerk" else "Jerk",
               **{g: res.get(f"test/{kind}" if g == "all" else f"test/{kind}_{g}") for g in REPORT_GROUPS}}
              for kind in ("l1", "dtw", "jerk")]  # fmt: skip
    return row, groups


def _baseline_row(trainer, loader, name: str, kind: str, dm, device, base_kw: dict, guidance=None, field=None):
    """The table row and group rows of a baseline (:class:`~violin_lightning.models.baselines.PoseBaseline`
    ``kind``), snapped onto ``guidance`` when given; with ``field`` (a list of field rows) also its field row."""
    from violin_lightning.models.baselines import PoseBaseline

    extra = {} if guidance is None else {"guidance": guidance}
    module = PoseBaseline(kind, dm.fps, dm.pitch_min, **extra, **base_kw)
    scorer = _field_scorer(field, dm)
    module.scorer.attach_field(scorer)
    res = _test(trainer, module.to(device), loader)
    if field is not None:
        field.rows.append(_field_row(name, res, scorer))
    return _row(name, res)


class _Field:
    """The ``measures=field`` table in the making: the real set's features and the rows so far."""

    def __init__(self, real: dict, n_real: int) -> None:
        self.real, self.n_real, self.rows = real, n_real, []


def _field_reference(cfg: DictConfig, dm) -> _Field | None:
    """With ``measures=field``: the real set of FID and Div, the features of the training split's first
    :data:`FIELD_REFERENCE_WINDOWS` seeded windows (None otherwise)."""
    if str(cfg.get("measures", "table1")) != "field":
        return None
    from violin_lightning.metrics.field_classes import reference_features

    ds = dm.dataset("train")
    n = min(FIELD_REFERENCE_WINDOWS, len(ds))
    return _Field(reference_features((ds[i] for i in range(n)), dm.fps), n)


def _field_scorer(field: _Field | None, dm):
    if field is None:
        return None
    from violin_lightning.metrics.field_classes import FieldScorer

    return FieldScorer(dm.fps, field.real)


def _field_row(name: str, res: dict, scorer) -> dict:
    return {"method": name, **{col: res.get(f"test/{k}") for col, k in FIELD_KEYS.items()},
            "sample div (m)": scorer.sample_diversity()}  # fmt: skip


def _test(trainer, module, loader) -> dict:
    return {k: float(v) for k, v in trainer.test(module, dataloaders=loader, verbose=False)[0].items()}


def evaluate(cfg: DictConfig) -> dict:
    """Score every arm of ``cfg.ckpt`` and the baselines on the test split and write the table:
    ``{"rows": the table's rows, "table": its Markdown file}`` (``table`` None on the ranks other than
    global rank 0, which write nothing; see the module docstring for DDP)."""
    import lightning as L

    L.seed_everything(int(cfg.seed), workers=True)
    seeds = [int(s) for s in (cfg.seeds if OmegaConf.is_list(cfg.seeds) else [cfg.seeds])]
    arms = resolve_arms(cfg.ckpt)
    # The trainer first: it knows this process's rank and the world size (also in the processes
    # Lightning starts by running the command again), which the device and the loader depend on.
    callbacks = utils.instantiate_dict(cfg.get("callbacks"))
    trainer = hydra.utils.instantiate(cfg.trainer, logger=False, enable_checkpointing=False, limit_test_batches=None,
                                      enable_model_summary=False, callbacks=callbacks)  # fmt: skip
    device = _device(cfg, trainer)
    loaded, a, judge, judge_path, t = _load_models(cfg, arms, device)
    first = next(iter(loaded.values()))
    dm, split, ds, n_win, loader = _test_data(cfg, loaded, trainer)
    sampling = {"sampler": str(cfg.sampler), "steps": int(cfg.steps), "eta": float(cfg.eta)}
    base_kw = dict(mean_pose=dm.stats["motion_mean"], dataset=ds, n_windows=n_win, a=a, judge=judge)
    skeletons = {name: str(spec.get("skeleton") or cfg.get("skeleton", "raw")) for name, spec in arms.items()}
    smooths = {name: float(cfg.get("smooth", 0.0) if spec.get("smooth") is None else spec["smooth"])
               for name, spec in arms.items()}
    rows, group_rows, seed_rows = [], [], []
    field = _field_reference(cfg, dm)
    for name, spec in arms.items():
        guidance = guidance_for(spec["guide"], dm.fps, dm.pitch_min, t, cfg.get("guide_context", "take"), dm)
        if spec["ckpt"] == "mean":  # the mean pose, snapped onto the guide: what the snap alone buys
            if guidance is None or guidance.mode != "snap":
                raise InputError(f"ckpt: row {name!r}: 'mean' is the mean pose snapped onto a guide (guide.mode: snap)")
            row, groups = _baseline_row(trainer, loader, name, "mean", dm, device, base_kw, guidance, field)
            rows.append(row)
            group_rows += groups
            continue
        m = loaded[spec["ckpt"]]
        validate.check_guide_mode(guidance.mode if guidance else "", m, f"M checkpoint {m.checkpoint_path} ({name})")
        m.set_audio_generator(a)
        m.set_judge(judge)
        m.guidance = guidance
        row, groups, per_seed_rows = _m_row(trainer, m, loader, name, seeds, sampling | {"smooth": smooths[name]},
                                            skeletons[name], field, dm)  # fmt: skip
        rows.append(row)
        group_rows += groups
        seed_rows += per_seed_rows
    for name, kind in BASELINES.items():
        row, groups = _baseline_row(trainer, loader, name, kind, dm, device, base_kw, field=field)
        rows.append(row)
        group_rows += groups
    rows[-1]["L1"] = rows[-1]["DTW"] = None  # "–" as in the paper (identically 0)
    if not trainer.is_global_zero:  # every rank holds the same rows; one writes them
        return {"rows": rows, "table": None}
    protocol = _protocol(cfg, arms, skeletons, smooths, sampling, seeds, first, dm, ds, split, n_win, a, judge,
                         judge_path, t)
    if trainer.world_size > 1:
        protocol["ranks"] = (f"{trainer.world_size} (DDP): each scored its shard of the windows, whole batches of "
                             f"{dm.eval_batch_size} dealt out in turn; s/window is rank 0's")  # fmt: skip
    md = _write_tables(Path(str(cfg.out)), rows, group_rows, seed_rows, protocol, split, len(seeds) > 1)
    fields = {} if field is None else _write_field_table(Path(str(cfg.out)), field, protocol, split, seeds)
    return {"rows": rows, "table": str(md), **fields}


def _load_models(cfg: DictConfig, arms: dict, device) -> tuple[dict, object, object, Path, object]:
    """``(loaded, A, judge, judge_path, T)``: every arm's M (by checkpoint, checked against the data
    config and the sampler), the A of the ARD column (from the first M, or ``a_ckpt``), the judge A
    when its checkpoint exists (else None) and T when a guide transcribes."""
    loaded: dict[str, object] = {}
    for spec in arms.values():
        if spec["ckpt"] != "mean" and spec["ckpt"] not in loaded:
            loaded[spec["ckpt"]] = checkpoints.load_m(spec["ckpt"], device)
    for m in loaded.values():
        validate.check_compatible(m, cfg.data, f"M checkpoint {m.checkpoint_path}")
    first = next(iter(loaded.values()))
    a, how = checkpoints.find_a(first, cfg.get("a_ckpt"))
    if a is None:
        raise InputError(f"the ARD column needs A: {how}")
    judge_path = cfg.get("judge_a_ckpt") or (Path(cfg.paths.runs_dir) / "a" / "judge.ckpt")
    judge = checkpoints.load_a(judge_path, device, layout=first.layout()) if Path(judge_path).is_file() else None
    needs_t = any((s["guide"] or {}).get("source", "t") == "t" for s in arms.values() if s["guide"])
    t = checkpoints.load_t(cfg.t_ckpt, device) if needs_t else None
    for m in loaded.values():
        validate.check_steps(str(cfg.sampler), int(cfg.steps), m, f"M checkpoint {m.checkpoint_path}")
    return loaded, a, judge, judge_path, t


def _device(cfg: DictConfig, trainer):
    """Where the models are loaded: ``device`` (auto: CUDA when available) for one process; with several
    ranks each rank's own (``trainer.strategy.root_device``, ``cuda:<local rank>`` on GPUs), where
    Lightning moves that rank's modules, so that the borrowed A, judge and T are beside them."""
    device = checkpoints.resolve_device(str(cfg.device))
    return trainer.strategy.root_device if int(trainer.world_size) > 1 else device


def _test_data(cfg: DictConfig, loaded: dict, trainer=None):
    """``(datamodule, split, dataset, n_windows, loader)``: the split's first ``n_windows`` windows
    (all by default) in order, the loader this rank's shard of them under ``trainer``
    (:meth:`~violin_lightning.data.datamodule.ViolinDataModule.shard_loader`); every M must match the
    data module."""
    from torch.utils.data import Subset

    dm = hydra.utils.instantiate(cfg.data)
    if not dm.has_takes():  # evaluation scores the data it is given and never synthesises any
        raise InputError(f"data.data_dir: {dm.data_dir} holds no takes; evaluation never synthesises data: point "
                         "data.data_dir at the takes M was trained on (make data, or the "
                         "training run's data folder)")  # fmt: skip
    dm.prepare_data()
    dm.setup("test")
    for m in loaded.values():
        validate.check_compatible(m, dm, f"M checkpoint {m.checkpoint_path}")
    split = str(cfg.get("split", "test"))
    ds = dm.dataset(split)
    n_win = len(ds) if cfg.get("n_windows") is None else min(int(cfg.n_windows), len(ds))
    what = f"the {split} split" if n_win == len(ds) else f"the {split} split's first n_windows={n_win}"
    loader = dm.shard_loader(Subset(ds, range(n_win)), trainer, what)
    return dm, split, ds, n_win, loader


def _m_row(trainer, m, loader, name: str, seeds: list[int], sampling: dict, skeleton: str, field, dm):
    """:func:`_score_over_seeds`, with the field's measures scored beside when ``field`` is given (its row added)."""
    scorer, results = _field_scorer(field, dm), []
    m.test_scorer.attach_field(scorer)
    try:
        out = _score_over_seeds(trainer, m, loader, name, seeds, sampling, skeleton, results)
    finally:
        m.test_scorer.attach_field(None)
    if field is not None:
        field.rows.append(_field_row(name, results[0], scorer))
    return out


def _score_over_seeds(
    trainer, m, loader, name: str, seeds: list[int], sampling: dict, skeleton: str, results: list | None = None
) -> tuple[dict, list[dict], list[dict]]:
    """One M row: ``(row, group rows, seed rows)``, the mean over ``seeds`` of M's test run with
    ``sampling`` and ``skeleton`` (each seed's row, and the spread over several, in the seed rows).
    ``s/window``: this rank's sampling seconds over the windows of its shard, which it samples all.
    ``results``: receives the mean over seeds of every ``test/*`` value."""
    per_seed, seed_rows = [], []
    n_local = len(loader.sampler)
    for seed in seeds:
        m.test_sampling = sampling | {"seed": seed, "skeleton": skeleton}
        res = _test(trainer, m, loader)
        per_seed.append(res | {"test/s_per_window": m._sample_seconds / n_local})
        seed_rows.append(_row(f"{name} (seed {seed})",
                              per_seed[-1])[0] | {"s/window": per_seed[-1]["test/s_per_window"]})
    mean = {k: float(np.mean([r[k] for r in per_seed])) for k in per_seed[0]}
    if results is not None:
        results.append(mean)
    row, groups = _row(name, mean)
    if len(seeds) > 1:
        std = {k: float(np.std([r[k] for r in per_seed])) for k in per_seed[0]}
        seed_rows.append(_row(f"{name} (std over {len(seeds)} seeds)", std)[0])
    return row | {"s/window": mean["test/s_per_window"]}, groups, seed_rows


def _protocol(cfg, arms, skeletons, smooths, sampling, seeds, first, dm, ds, split, n_win, a, judge, judge_path,
              t) -> dict:
    """The table's protocol: sampler, seeds, windows, test takes, models, units, arms and guides."""
    from violin_lightning.metrics.table import sampler_protocol

    return {
        **sampler_protocol(sampling["sampler"], sampling["steps"], sampling["eta"], int(first.hparams.timesteps)),
        "seeds": seeds, "split": split, "n_windows": n_win, "window_frames": int(dm.window), "fps": float(dm.fps),
        "windows_that_count": "note measures: windows with at least 8 valid frames; noise seeded by "
                              "(seed, window index)",
        "test_takes": sorted({dm.take_names[ds.locate(i)[0]] for i in range(n_win)}),
        "ard_model": str(a.checkpoint_path),
        "judge_ard_model": str(judge_path) if judge is not None else "none",
        "units": "L1, DTW: metres (mean over coordinates, violin-local frame); Jerk: m/frame^3; ARD: L2 over 3P; "
        "bone std: mm (per bone within a window, mean and max over bones); foot speed: mm/s in the pelvis frame",
        "checkpoints": {k: v["ckpt"] for k, v in arms.items()},
        "guides": {k: v["guide"] for k, v in arms.items() if v["guide"]} or "none",
        "skeletons": {k: v for k, v in skeletons.items() if v != "raw" and arms[k]["ckpt"] != "mean"}
        or "raw (M's joints as predicted) in every row",
        "post_filter": {k: f"Gaussian, sigma {v:g} frames, before the skeleton pass" for k, v in smooths.items()
                        if v > 0 and arms[k]["ckpt"] != "mean"} or "none (raw samples) in every row",
        "transcriber": str(cfg.t_ckpt) if t is not None else "none",
        "guide_context": "each window's guide is its slice of its take's guide (the whole take transcribed)"
        if cfg.get("guide_context", "take") == "take" else "each window transcribed and planned alone",
    }  # fmt: skip


def _write_tables(
    out: Path, rows: list[dict], group_rows: list[dict], seed_rows: list[dict], protocol: dict, split: str,
    several_seeds: bool
) -> Path:
    """Table 1 at ``out`` (Markdown and CSV; the Markdown file is returned, and the table printed), the per-group
    table at ``<out>_groups`` and, with several seeds, every seed at ``<out>_seeds``."""
    from violin_lightning.metrics.table import format_table, write_table

    md, csv = write_table(rows, out, COLUMNS, protocol, title=f"Table 1 ({split} split)", float_format=FLOAT_FORMAT,
                          notes=["DTW is (1/F)·the warping path's sum of per-frame mean-abs costs (docs/paper.md).",
                                 "Baselines: the training mean pose; the ground truth "
                                 "of another test take."])  # fmt: skip
    write_table(group_rows, out.with_name(out.name + "_groups"), GROUP_COLUMNS, protocol,
                title="Per-group L1, DTW and Jerk", float_format=".5f")  # fmt: skip
    if several_seeds:
        write_table(seed_rows, out.with_name(out.name + "_seeds"), COLUMNS, protocol, title="Every seed",
                    float_format=FLOAT_FORMAT)  # fmt: skip
    print(format_table(rows, COLUMNS, float_format=FLOAT_FORMAT))
    print(f"table: {md} ({csv})")
    return md


def _write_field_table(out: Path, field: _Field, protocol: dict, split: str, seeds: list[int]) -> dict:
    """The ``measures=field`` table at ``<out>_field`` (Markdown and CSV, by the one table writer), printed:
    ``{"field_rows", "field_table"}`` (its Markdown file)."""
    from violin_lightning.metrics.table import format_table, write_table

    protocol = protocol | {
        "field_reference": f"FID and Div against the features of the training split's first {field.n_real} "
                           "seeded windows, standardised by their mean and std; FID intervals: 95 % bootstrap "
                           "(200 resamplings of both sets)",
        "field_frame": "24 SMPL-like joints of our 73, in the window frame: the first frame's pelvis frame, y up the "
                       "spine, root at the origin (docs/measures.md)",
        "sample_diversity": f"over the {len(seeds)} seed(s) of each M row (– with one seed or a baseline)",
    }  # fmt: skip
    fmt = {c: ".3f" for c in FIELD_COLUMNS} | {c: ".4f" for c in FIELD_COLUMNS if c.startswith("L1")}
    fmt |= {"PFC": ".4g", "sample div (m)": ".4f"}
    md, csv = write_table(field.rows, out.with_name(out.name + "_field"), FIELD_COLUMNS, protocol,
                          title=f"The field's measures ({split} split)", float_format=fmt,
                          notes=["Formulas, variants and the fixes of the published code: docs/measures.md.",
                                 "bow-attack F1 is SyncViolinist's (bow-hand velocity sign changes), not the "
                                 "oracle's bowing F1 of Table 1."])  # fmt: skip
    print(format_table(field.rows, FIELD_COLUMNS, float_format=fmt))
    print(f"table: {md} ({csv})")
    return {"field_rows": field.rows, "field_table": str(md)}
