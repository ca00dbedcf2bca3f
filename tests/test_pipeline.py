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
    from violin_lightning.evaluate import evaluate
    from violin_lightning.train import train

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
    cfg_e = compose_config("evaluate", root, [f"paths.output_dir={root}/eval", f"out={root}/eval/table", f"ckpt={arms}"])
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


def test_compare_a_script_scores_windows_and_whole_takes(pipeline, capsys):
    """scripts/compare_a.py on the smoke data with A as its own judge: the two A's agree on every
    note and frame, and the per-window and whole-take scores are F1 values."""
    import importlib.util

    root: Path = pipeline["root"]
    spec = importlib.util.spec_from_file_location("compare_a", Path(__file__).parent.parent / "scripts" / "compare_a.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    a = str(root / "runs" / "a" / "latest.ckpt")
    assert mod.main(["--a", a, "--judge", a, "experiment=smoke", f"paths.root_dir={root}"]) == 0
    lines = dict(line.rsplit(None, 1) for line in capsys.readouterr().out.splitlines() if line[-1:].isdigit() and "  " in line)
    vals = {k.strip(): float(v) for k, v in lines.items()}
    assert vals["A vs judge A: note F1"] == 1.0 and vals["A vs judge A: frames identical"] == 1.0
    assert vals["A note F1"] == vals["judge A note F1"] and vals["A note F1 (take)"] == vals["judge A note F1 (take)"]
    for k in ("A note F1", "A onset F1", "oracle (GT motion) note F1", "A note F1 (take)", "oracle (GT motion) note F1 (take)"):
        assert 0.0 <= vals[k] <= 1.0, k
    assert vals["A ARD on GT motion"] > 0
