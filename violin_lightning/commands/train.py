"""Thin Hydra entry points: ``violin-train-a`` (A), ``violin-train-m`` (M) and ``violin-train-t`` (T).

Each composes the config, prints it, saves it beside the checkpoints, seeds everything,
instantiates the data module, model, callbacks, loggers and trainer from their ``_target_`` nodes,
fits (and tests), and returns the metric a sweeper optimises.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from violin_lightning import faults, utils, validate
from violin_lightning.commands import cli
from violin_lightning.config import CONFIG_PATH
from violin_lightning.errors import InputError, RunFault, Terminated


@utils.task_wrapper
def train(cfg: DictConfig) -> dict:
    """Fit (and optionally test) the task's model. Returns the logged metrics."""
    import lightning as L

    cli.checked(validate.check_train, cfg)
    out_dir = Path(cfg.paths.output_dir)
    utils.print_config_tree(cfg, save_to=out_dir / "config.yaml")
    L.seed_everything(cfg.seed, workers=True)

    datamodule = hydra.utils.instantiate(cfg.data)
    model = hydra.utils.instantiate(cfg.model)
    callbacks = utils.instantiate_dict(cfg.get("callbacks"))
    loggers = utils.instantiate_dict(cfg.get("logger"))
    # Checkpoints are written atomically (faults.AtomicCheckpointIO): a failed write never replaces last.ckpt.
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False,
                                      plugins=[faults.AtomicCheckpointIO()])  # fmt: skip

    # ckpt_path passed the safe loader in check_train; Lightning loads it with weights_only=True too.
    try:
        _fit_or_stop(trainer, "fit", model, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"), weights_only=True)
    except _data_errors() as err:  # a take the cache cannot prepare: bad input, as violin-prepare says it
        raise InputError(" ".join(str(err).split())) from None
    metrics = {k: v for k, v in trainer.callback_metrics.items()}

    ckpt_cb = faults.model_checkpoint(trainer)
    last = Path(ckpt_cb.dirpath) / "last.ckpt" if ckpt_cb is not None and ckpt_cb.dirpath else None
    if last is not None and last.exists():
        utils.log.info("checkpoint: %s", last)
        if cfg.get("link_name"):
            link = utils.link_stable(last, Path(cfg.paths.runs_dir) / cfg.task_name / f"{cfg.link_name}.ckpt")
            utils.log.info("linked as %s", link)

    if cfg.get("test"):
        _fit_or_stop(trainer, "test", model, datamodule=datamodule,
                     ckpt_path="last" if last is not None and last.exists() else None, weights_only=True)
        metrics.update(trainer.callback_metrics)

    # The TensorBoard HParams view compares runs (e.g. the λ_ARD arms) on their final metrics.
    hparams = utils.hparams_for_logging(cfg)
    final = {k: float(v) for k, v in metrics.items() if k.startswith(("val/", "test/"))}
    for lg in loggers:
        if hasattr(lg, "log_hyperparams"):
            lg.log_hyperparams(hparams, metrics=final)

    value = utils.metric_value(metrics, cfg.get("optimized_metric"))
    utils.log.info("%s = %s", cfg.get("optimized_metric"), value)
    return {k: (float(v) if hasattr(v, "item") else v) for k, v in metrics.items()} | {"optimized": value}


def _fit_or_stop(trainer, fn: str, *args, **kwargs) -> None:
    """``trainer.fit`` or ``trainer.test``; a SIGTERM stops it at the end of the current step
    (:class:`faults.PreemptionCheckpoint` writes last.ckpt there) and raises
    :class:`~violin_lightning.errors.Terminated`."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    try:
        with faults.sigterm_deferred():
            getattr(trainer, fn)(*args, **kwargs)
    except SIGTERMException:
        what = (faults.preempted_message(trainer) if fn == "fit" else "stopped by SIGTERM while testing "
                                                                      "(training had finished)")
        raise Terminated(what) from None


def _data_errors() -> tuple[type[Exception], ...]:
    """The errors of preparing the data (a corrupt take, audio shorter than its motion, a frame rate the
    takes do not have, too few pieces for the splits): bad input, named by the take."""
    from violin_lightning.errors import PrepareError, TakeError

    return PrepareError, TakeError


def _remove_run_without_checkpoints(run_dir: Path, runs_dir: Path) -> Path | None:
    """Remove the run folder of a run that failed before its first checkpoint: only a folder inside
    ``runs_dir`` (where every run gets its own), holding no checkpoint and not holding the current
    folder. Its path, or None when it was kept."""
    import shutil

    run, root, here = run_dir.resolve(), runs_dir.resolve(), Path.cwd().resolve()
    if not run.is_dir() or root not in run.parents or run == here or run in here.parents or any(run.rglob("*.ckpt")):
        return None
    shutil.rmtree(run, ignore_errors=True)
    return run_dir


def _job(cfg: DictConfig) -> float | None:
    prog = f"violin-train-{cfg.task_name}"
    try:
        with faults.sigterm_raises():
            return train(cfg)["optimized"]
    except InputError as err:
        if not cli.single_run():  # in a sweep the bad job fails alone
            raise
        gone = _remove_run_without_checkpoints(Path(cfg.paths.output_dir), Path(cfg.paths.runs_dir))
        cli.say_error(prog, f"{err}" + (f" (the run folder {gone} was removed)" if gone else ""))
        raise SystemExit(2) from None
    except Terminated as err:
        cli.say_error(prog, err)
        raise SystemExit(faults.EXIT_SIGTERM) from None
    except RunFault as err:
        cli.say_error(prog, err)
        raise SystemExit(faults.EXIT_FAULT) from None
    except RuntimeError as err:
        line = faults.peer_failure(err)
        if line is None:
            raise
        cli.say_error(prog, line)
        raise SystemExit(faults.EXIT_FAULT) from None


_hydra_a = hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="train_a")(_job)
_hydra_m = hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="train_m")(_job)
_hydra_t = hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="train_t")(_job)


def main_a() -> None:
    """``violin-train-a [overrides]``: train A (``conf/train_a.yaml``)."""
    cli.hydra_command("violin-train-a", "train_a", validate.check_train, _hydra_a)


def main_m() -> None:
    """``violin-train-m [overrides]``: train M (``conf/train_m.yaml``)."""
    cli.hydra_command("violin-train-m", "train_m", validate.check_train, _hydra_m)


def main_t() -> None:
    """``violin-train-t [overrides]``: train T, the transcriber (``conf/train_t.yaml``)."""
    cli.hydra_command("violin-train-t", "train_t", validate.check_train, _hydra_t)
