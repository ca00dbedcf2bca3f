"""``violin-evaluate``: every measure on the test split for one or more M checkpoints, in one table.

    violin-evaluate experiment=demo ckpt=runs/m/latest.ckpt
    violin-evaluate experiment=demo ckpt=arms.yaml     # arms.yaml: {"M (λ_ARD=0)": a.ckpt, ...}
    violin-evaluate experiment=demo protocol=takes     # whole test takes, long-form (violin_lightning.whole_takes)

One route: every row is a ``trainer.test`` run. M's rows are M's own ``test_step`` (``M.sample`` on each
window, its noise seeded by ``(seed, window index)``), the baselines' rows the same scorer on their
predictions (:mod:`violin_lightning.models.baselines`): the training mean pose, the ground truth of
another take, and the Ground truth. The table (Markdown + CSV + protocol JSON, by
:func:`violin_lightning.metrics.table.write_table`) has the paper's Table 1 columns (L1, DTW, Jerk,
ARD) and ours: ARD by a judge A (another seed), the oracle's note F1, onset F1, string accuracy and
semitone error, and bowing F1. With several ``seeds`` each M row is the mean over seeds and
``<out>_seeds`` lists every seed and the spread. ``measures=field`` adds ``<out>_field``, the measures
music-to-motion papers report (FID_k, FID_g, Div, Beat Align, PFC, foot skating, the violin papers' measures and
sample diversity; docs/measures.md), over the same rows.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from violin_lightning import faults, utils, validate
from violin_lightning.commands import cli
from violin_lightning.config import CONFIG_PATH
from violin_lightning.errors import InputError, Terminated
from violin_lightning.evaluation import BASELINES, COLUMNS, FLOAT_FORMAT, GROUP_COLUMNS, KEYS, evaluate

__all__ = ["BASELINES", "COLUMNS", "FLOAT_FORMAT", "GROUP_COLUMNS", "KEYS", "evaluate", "main"]


@utils.task_wrapper
def _run(cfg: DictConfig) -> dict:
    cli.checked(validate.check_evaluate, cfg)
    utils.print_config_tree(cfg, save_to=Path(cfg.paths.output_dir) / "config.yaml")
    if cfg.get("protocol", "windows") == "takes":
        from hydra import compose

        from violin_lightning.whole_takes import evaluate_takes

        res = evaluate_takes(cfg, compose("generate", overrides=["audio=unused"]))
        print(Path(res["table"]).read_text())
        return {}
    return evaluate(cfg)


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="evaluate")
def _hydra_main(cfg: DictConfig) -> None:
    out = Path(str(cfg.out))
    # The tables this run writes (<out>, <out>_groups, <out>_seeds, <out>_field): removed again if it is stopped.
    written = faults.OutputGuard(out.parent, [f"{out.name}.*", f"{out.name}_groups.*", f"{out.name}_seeds.*",
                                              f"{out.name}_field.*"])  # fmt: skip
    try:
        with faults.sigterm_raises():
            _run(cfg)
    except InputError as err:
        cli.say_error("violin-evaluate", err)
        raise SystemExit(2) from None
    except Terminated as err:
        gone = written.remove_written()
        cli.say_error("violin-evaluate",
                      f"{err}; no table was kept at {out}" + (f" ({len(gone)} partial files removed)" if gone else ""))
        raise SystemExit(faults.EXIT_SIGTERM) from None


def main() -> None:
    """``violin-evaluate [overrides]`` (``conf/evaluate.yaml``)."""
    cli.hydra_command("violin-evaluate", "evaluate", validate.check_evaluate, _hydra_main)


if __name__ == "__main__":
    main()
