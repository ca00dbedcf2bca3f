"""Every entry config, experiment and group option composes; the model and data nodes instantiate."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest
from omegaconf import OmegaConf

from tests.conftest import CONF_DIR, compose_config

CONF = Path(CONF_DIR)
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
GROUPS = ["data", "trainer", "logger", "debug"]


def test_every_experiment_has_both_task_halves():
    for exp in EXPERIMENTS:
        for task in ("a", "m"):
            assert (CONF / "task_experiment" / task / f"{exp}.yaml").is_file(), (exp, task)


@pytest.mark.parametrize("config_name", ["train_a", "train_m"])
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_composes_and_instantiates(tmp_path, config_name, experiment):
    overrides = [f"experiment={experiment}"]
    if experiment == "paper":
        # The paper's batch of 260 needs a GPU; composing and instantiating does not.
        overrides.append("data.batch_size=4")
    cfg = compose_config(config_name, tmp_path, overrides)
    OmegaConf.resolve(cfg)
    assert cfg.task_name == config_name[-1]
    model = hydra.utils.instantiate(cfg.model)
    dm = hydra.utils.instantiate(cfg.data)
    assert model is not None and dm is not None
    for node in cfg.callbacks.values():
        hydra.utils.instantiate(node)


def test_one_experiment_name_configures_each_task(tmp_path):
    a = compose_config("train_a", tmp_path, ["experiment=demo"])
    m = compose_config("train_m", tmp_path, ["experiment=demo"])
    assert a.model._target_.endswith("AudioGeneratorModule")
    assert m.model._target_.endswith("MotionDiffusionModule")
    # The shared half (data) is the same; each task gets its own model sizes and schedule.
    assert a.data.window == m.data.window == 120
    assert a.trainer.max_steps != m.trainer.max_steps or a.model.lr != m.model.lr


def test_paper_numbers(tmp_path):
    a = compose_config("train_a", tmp_path, ["experiment=paper"])
    m = compose_config("train_m", tmp_path, ["experiment=paper"])
    assert (m.data.fps, m.data.window, m.data.batch_size, m.data.n_mels, m.data.n_prev) == (60, 480, 260, 128, 4)
    assert (m.model.n_enc, m.model.n_dec, m.model.timesteps, m.model.n_performers) == (5, 4, 1000, 6)
    assert m.trainer.max_steps == 400_000
    assert (a.model.n_enc, a.model.n_dec) == (5, 4)


@pytest.mark.parametrize("group", GROUPS)
def test_every_group_option_composes(tmp_path, group):
    for option in sorted(p.stem for p in (CONF / group).glob("*.yaml")):
        overrides = [f"{group}={option}"]
        if group == "data" and option == "takes":
            overrides.append(f"data.data_dir={tmp_path}/takes")
        cfg = compose_config("train_m", tmp_path, overrides)
        OmegaConf.resolve(cfg)
        if group == "trainer":
            assert cfg.trainer.max_steps >= 1 and cfg.trainer.max_epochs == -1
        if group == "logger":
            for node in cfg.logger.values():
                hydra.utils.instantiate(node)


def test_counting_is_in_steps(tmp_path):
    for name in ("train_a", "train_m"):
        cfg = compose_config(name, tmp_path, ["experiment=demo"])
        assert cfg.trainer.max_epochs == -1
        assert isinstance(cfg.trainer.val_check_interval, int)
        assert cfg.trainer.check_val_every_n_epoch is None
        assert isinstance(cfg.callbacks.model_checkpoint.every_n_train_steps, int)


def test_sweep_dirs_carry_overrides():
    hy = OmegaConf.to_container(OmegaConf.load(CONF / "hydra" / "default.yaml"), resolve=False)
    assert hy["sweep"]["subdir"] == "${hydra.job.override_dirname}"
    assert hy["run"]["dir"].startswith("${paths.runs_dir}/${task_name}/")


def test_cpu_defaults_to_no_workers_and_fp32(tmp_path):
    cfg = compose_config("train_m", tmp_path, ["experiment=demo"])
    assert cfg.data.num_workers == 0
    assert cfg.trainer.precision == "32-true"


def test_missing_optimized_metric_is_reported(caplog):
    """A run that did not log its ``optimized_metric`` returns None (a sweeper fails the trial) and
    warns with the metrics that were logged."""
    import logging

    import torch

    from violin_lightning.utils import metric_value

    metrics = {"val/l1": torch.tensor(0.25), "val/oracle_note_f1": 0.5}
    assert metric_value(metrics, "val/l1") == pytest.approx(0.25)
    assert metric_value(metrics, None) is None
    with caplog.at_level(logging.WARNING, logger="violin_lightning"):
        assert metric_value(metrics, "val/ard") is None
    assert "val/ard was not logged" in caplog.text and "val/l1, val/oracle_note_f1" in caplog.text


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_recorded_takes_are_never_synthesised(tmp_path, experiment):
    """``data=takes`` with any experiment (which all set ``data.synthesize.*``): the data module
    ignores the synthesis settings, and an empty data folder is an error naming it; nothing is made."""
    from violin_lightning.errors import PrepareError

    empty = tmp_path / "my takes"
    empty.mkdir()
    cfg = compose_config("train_a", tmp_path, [f"experiment={experiment}", "data=takes", f"data.data_dir={empty}"])
    assert cfg.data.source == "takes" and cfg.data.synthesize is not None  # the experiment's block comes back ...
    dm = hydra.utils.instantiate(cfg.data)
    assert dm.synthesize is None  # ... and is ignored
    with pytest.raises(PrepareError, match="my takes: no takes found"):
        dm.prepare_data()
    assert list(empty.iterdir()) == []
