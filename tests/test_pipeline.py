"""End to end on the smoke experiment: train A, train M (two phases, ARD through A), branch a
λ arm from phase1-end.ckpt, evaluate into a Table-1 layout table. The real configs, composed."""

from __future__ import annotations

from pathlib import Path

import pytest
from omegaconf import open_dict

from tests.conftest import compose_config
from violin_lightning.metrics.table import read_table


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    from violin_lightning.commands.evaluate import evaluate
    from violin_lightning.commands.train import train

    root = tmp_path_factory.mktemp("pipeline")
    out = {}
    cfg_a = compose_config("train_a", root, [f"paths.output_dir={root}/run_a"])
    out["a"] = train(cfg_a)
    cfg_m = compose_config(
        "train_m", root, [f"paths.output_dir={root}/run_m", "model.compute_ard=true", "model.lambda_ard=1.0"]
    )
    out["m"] = train(cfg_m)
    # A phase-2 arm with another λ, branched from the phase-1 checkpoint.
    phase1 = root / "runs" / "m" / "phase1-end.ckpt"
    cfg_arm = compose_config(
        "train_m", root,
        [f"paths.output_dir={root}/arm", "model.compute_ard=true", "model.lambda_ard=0.3", f"ckpt_path={phase1}",
         "link_name=null", "optimized_metric=val/oracle_note_f1"],
    )  # fmt: skip
    out["arm"] = train(cfg_arm)
    arms = root / "arms.yaml"
    arms.write_text(f'"M (λ=1)": {root}/runs/m/latest.ckpt\n"M (λ=0.3)": {root}/arm/checkpoints/last.ckpt\n')
    cfg_e = compose_config("evaluate", root,
                           [f"paths.output_dir={root}/eval", f"out={root}/eval/table", f"ckpt={arms}"])
    with open_dict(cfg_e):
        cfg_e.n_windows = 6
    out["eval"] = evaluate(cfg_e)
    out["root"] = root
    return out


def test_train_a_writes_a_stable_link_and_tests(pipeline):
    root: Path = pipeline["root"]
    link = root / "runs" / "a" / "latest.ckpt"
    assert link.is_symlink() and link.resolve().is_file()
    assert "test/note_f1" in pipeline["a"] and 0.0 <= pipeline["a"]["test/note_f1"] <= 1.0
    assert (root / "run_a" / "config.yaml").is_file()


def test_train_m_two_phases_with_ard(pipeline):
    root: Path = pipeline["root"]
    assert (root / "runs" / "m" / "phase1-end.ckpt").resolve().is_file()
    m = pipeline["m"]
    assert m["train/lambda_ard"] == pytest.approx(1.0)  # phase 2 at the end
    assert m["val/ard"] > 0 and m["optimized"] == pytest.approx(m["val/ard"])


def test_branch_keeps_its_own_lambda_and_leaves_latest_alone(pipeline):
    root: Path = pipeline["root"]
    assert pipeline["arm"]["train/lambda_ard"] == pytest.approx(0.3)
    # The metric hparams_search=lambda_optuna maximises is logged by a real M run.
    arm = pipeline["arm"]
    assert 0.0 <= arm["val/oracle_note_f1"] <= 1.0 and arm["optimized"] == pytest.approx(arm["val/oracle_note_f1"])
    assert (root / "runs" / "m" / "latest.ckpt").resolve().parent.parent == root / "run_m"


def test_evaluate_writes_table_1(pipeline):
    rows, protocol = read_table(Path(pipeline["eval"]["table"]).with_suffix(".csv"))
    methods = [r["method"] for r in rows]
    assert methods == ["M (λ=1)", "M (λ=0.3)", "Mean pose", "Other take (GT)", "Ground truth"]
    gt = rows[-1]
    assert gt["L1"] in (None, "") and float(gt["Jerk"]) > 0
    for r in rows[:-1]:
        assert float(r["L1"]) > 0 and float(r["DTW"]) > 0
    # DTW never exceeds L1 (the diagonal is one warping path), up to float32 rounding of the sums.
    for r in rows[:-1]:
        assert float(r["DTW"]) <= float(r["L1"]) * (1 + 1e-6)
    assert protocol["n_windows"] == 6 and protocol["sampler"].startswith("DDIM")
    assert protocol["ard_model"].endswith("latest.ckpt")


def test_checkpoints_load_with_weights_only(pipeline):
    import torch

    root: Path = pipeline["root"]
    for ckpt in (root / "runs" / "a" / "latest.ckpt", root / "runs" / "m" / "latest.ckpt",
                 root / "runs" / "m" / "phase1-end.ckpt"):  # fmt: skip
        state = torch.load(ckpt, weights_only=True)
        assert state["global_step"] > 0
        assert not any(k.startswith("_audio_generator") for k in state["state_dict"])


def test_whole_take_protocol_generates_each_test_take_and_reads_it(pipeline):
    """``violin-evaluate protocol=takes``: each test take generated long-form; the ground truth reads itself exactly,
    and M held to the take's own MIDI plays far more of its notes than M unguided."""
    from hydra import compose, initialize_config_dir

    from violin_lightning import validate
    from violin_lightning.config import CONFIG_PATH
    from violin_lightning.errors import InputError
    from violin_lightning.whole_takes import COLUMNS, evaluate_takes

    root: Path = pipeline["root"]
    cfg = compose_config("evaluate", root,
                         [f"paths.output_dir={root}/takes", f"out={root}/takes/table", "protocol=takes",
                                            f"ckpt={root}/runs/m/latest.ckpt", "takes.guides=[none,midi]"])  # fmt: skip
    validate.check_evaluate(cfg)
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        gen = compose("generate", overrides=["audio=unused"])
    res = evaluate_takes(cfg, gen)
    rows = {r["method"]: r for r in res["rows"]}
    assert sorted(rows) == ["Ground truth", "M (unguided)", "M + guide (true MIDI)"]
    gt = rows["Ground truth"]
    assert gt["string acc"] == 1.0 and gt["semitone err"] == 0.0 and 0.5 < gt["note F1"] <= 1.0
    assert rows["M + guide (true MIDI)"]["note F1"] > rows["M (unguided)"]["note F1"] + 0.3
    table, protocol = read_table(Path(res["table"]).with_suffix(".csv"))
    assert sorted(r["method"] for r in table) == sorted(rows) and list(table[0]) == COLUMNS
    assert protocol["n_windows"] == "whole takes" and protocol["mode"] == "autoregressive"
    from omegaconf import OmegaConf

    for bad, msg in ((["seeds=[0,1]"], "one seed"), (["takes.guides=[none,piano]"], "takes.guides"),
                     (["takes.mode=sideways"], "takes.mode"), (["takes.overlap=0"], "takes.overlap"),
                     ([], "one M checkpoint")):  # fmt: skip
        c = compose_config("evaluate", root,
                           ["protocol=takes", f"ckpt={root}/runs/m/latest.ckpt", "takes.guides=[none]", *bad])
        if not bad:  # a mapping of rows: the protocol scores one checkpoint
            c.ckpt = OmegaConf.create({"a": f"{root}/runs/m/latest.ckpt"})
        with pytest.raises(InputError, match=msg):
            validate.check_evaluate(c)
