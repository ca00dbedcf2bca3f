"""The results path on the smoke experiment, with the numbers the table prints checked against references
computed here: the Ground-truth row against the oracle's own reading of the test windows, the Mean pose's
Jerk, the judge column read by the judge, several seeds, an explicit A, DDPM, ``violin-generate`` on a
checkpoint ``violin-train-m`` wrote (the A recorded in it and its sha256), and ``make ablate`` end to end.
"""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
from pathlib import Path

import mir_eval
import numpy as np
import pytest
import torch

from tests.conftest import compose_config
from tests.tiny_models import write_audio
from violin_lightning.metrics.table import read_table

ROOT = Path(__file__).resolve().parent.parent
N_WINDOWS = 6


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    """A (seed 0, runs/a/latest.ckpt), a judge A (seed 1, runs/a/judge.ckpt) and M trained with
    λ_ARD = 1 through A (its checkpoint records A's path and sha256)."""
    from violin_lightning.commands.train import train

    root = tmp_path_factory.mktemp("results")
    train(compose_config("train_a", root, [f"paths.output_dir={root}/run_a"]))
    train(compose_config("train_a", root, [f"paths.output_dir={root}/run_judge", "seed=1", "link_name=judge"]))
    train(compose_config("train_m", root,
                         [f"paths.output_dir={root}/run_m", "model.compute_ard=true", "model.lambda_ard=1.0"]))
    return {"root": root, "m": root / "run_m" / "checkpoints" / "last.ckpt",
            "a": (root / "runs" / "a" / "latest.ckpt").resolve(),
            "judge": (root / "runs" / "a" / "judge.ckpt").resolve()}  # fmt: skip


def evaluate_rows(trained: dict, name: str, *more: str) -> tuple[dict, dict, Path]:
    """``violin-evaluate`` (in-process) on M: ``({method: row}, protocol, table stem)`` read back from the CSV."""
    from violin_lightning.commands.evaluate import evaluate

    root = trained["root"]
    out = root / name / "table"
    cfg = compose_config("evaluate", root, [f"paths.output_dir={root}/{name}", f"out={out}", f"ckpt={trained['m']}",
                                            f"n_windows={N_WINDOWS}", *more])  # fmt: skip
    evaluate(cfg)
    rows, protocol = read_table(out.with_suffix(".csv"))
    return {r["method"]: r for r in rows}, protocol, out


def num(row: dict, col: str) -> float:
    return float(row[col])


@pytest.fixture(scope="module")
def table(trained):
    """The default table: A from M's checkpoint, the judge from runs/a/judge.ckpt, DDIM-50, seed 0."""
    return evaluate_rows(trained, "eval")


def test_the_table_names_its_a_and_its_judge(trained, table):
    rows, protocol, _ = table
    assert list(rows) == ["M", "Mean pose", "Other take (GT)", "Ground truth"]
    assert Path(protocol["ard_model"]).resolve() == trained["a"]
    assert Path(protocol["judge_ard_model"]).resolve() == trained["judge"]
    assert protocol["n_windows"] == N_WINDOWS and protocol["sampler"] == "DDIM-50 (eta 0.0)"


def _oracle_reference(trained: dict) -> dict[str, float]:
    """The oracle's reading of the ground truth, computed here: ``instrument.decode`` of each counting test
    window's motion (at least 8 valid frames), scored with mir_eval against the notes of its true rolls
    (note F1: pitch and onset within 50 ms; onset F1: onsets alone), averaged over the windows."""
    import hydra

    from violin_lightning.instrument import decode
    from violin_lightning.metrics.notes import rolls_to_notes

    cfg = compose_config("evaluate", trained["root"], [])
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    ds = dm.dataset("test")
    note, onset = [], []
    for i in range(min(N_WINDOWS, len(ds))):
        item = ds[i]
        keep = item["mask"].numpy().astype(bool)
        if keep.sum() < 8:
            continue
        ref = rolls_to_notes(item["midi"].numpy()[keep].astype(np.float64), dm.fps, dm.pitch_min)
        est = decode(item["motion"].numpy()[keep].astype(np.float64), dm.fps).notes
        if len(ref) == 0 or len(est) == 0:
            note.append(float(len(ref) == len(est)))
            onset.append(float(len(ref) == len(est)))
            continue
        ref_i, est_i = np.stack([ref[:, 0], ref[:, 1]], 1), np.stack([est[:, 0], est[:, 1]], 1)
        hz = lambda m: 440.0 * 2.0 ** ((m - 69.0) / 12.0)  # noqa: E731
        _, _, f, _ = mir_eval.transcription.precision_recall_f1_overlap(ref_i, hz(ref[:, 2]), est_i, hz(est[:, 2]),
                                                                         onset_tolerance=0.05,
                                                                                 offset_ratio=None)  # fmt: skip
        note.append(float(f))
        onset.append(float(mir_eval.onset.f_measure(np.unique(ref[:, 0]), np.unique(est[:, 0]), window=0.05)[0]))
    assert len(note) >= 4
    return {"note F1": float(np.mean(note)), "onset F1": float(np.mean(onset)), "n": len(note)}


def test_ground_truth_row_is_the_oracles_reading_of_the_ground_truth(trained, table):
    rows, _, _ = table
    gt = rows["Ground truth"]
    assert num(gt, "string acc") == 1.0 and num(gt, "semitone err") == 0.0
    ref = _oracle_reference(trained)
    assert 0.0 < ref["note F1"] < 1.0  # the oracle is not perfect on these windows: the check has teeth
    assert num(gt, "note F1") == pytest.approx(ref["note F1"], rel=1e-6)  # float32 through the logger
    assert num(gt, "onset F1") == pytest.approx(ref["onset F1"], rel=1e-6)
    assert gt["L1"] in (None, "") and gt["DTW"] in (None, "")  # "–": identically 0


def test_mean_pose_row_has_zero_jerk(table):
    """A still pose has no jerk: 0 up to float32 rounding of ``x - 3x + 3x - x`` (the Ground truth's is
    about 1e-3)."""
    rows, _, _ = table
    assert 0.0 <= num(rows["Mean pose"], "Jerk") < 1e-7
    assert f"{num(rows['Mean pose'], 'Jerk'):.6f}" == "0.000000"  # as the table prints it
    assert num(rows["Ground truth"], "Jerk") > 0 and num(rows["M"], "Jerk") > 0 and num(rows["Mean pose"], "L1") > 0



#: The default table's M and Other-take rows as recorded (DDIM-50, seed 0, 6 windows).
TABLE_REFERENCE = {
    "M": {"L1": 0.03688192740082741, "DTW": 0.036881931126117706, "Jerk": 8.363249435205944e-06,
          "ARD": 1.0758880376815796, "ARD (judge)": 1.0813632011413574, "note F1": 0.1666666716337204,
          "string acc": 0.21875, "bowing F1": 0.3333333432674408},
    "Other take (GT)": {"L1": 0.039555538445711136, "DTW": 0.039548564702272415, "Jerk": 0.000744093325920403,
                        "ARD": 1.0771538019180298, "ARD (judge)": 1.081190824508667, "note F1": 0.0,
                        "string acc": 0.44476011395454407, "bowing F1": 0.0},
}  # fmt: skip


@pytest.mark.parametrize("method", sorted(TABLE_REFERENCE))
def test_the_table_rows_are_the_recorded_ones(table, method):
    """violin-evaluate's route (arms, trainer.test, the baselines, the table writer) gives the rows
    recorded for the smoke experiment: M sampled per window and the Other-take baseline."""
    rows, _, _ = table
    got = {col: num(rows[method], col) for col in TABLE_REFERENCE[method]}
    assert got == pytest.approx(TABLE_REFERENCE[method], rel=1e-5, abs=1e-9)

@pytest.mark.slow
def test_the_judge_column_is_read_by_the_judge(trained, table):
    """A judge that differs from A gives a different ARD; A as its own judge gives A's ARD; and A given as
    ``a_ckpt`` (the judge's file) gives, in the ARD column, what the judge column said."""
    rows, _, _ = table
    for method in ("M", "Mean pose", "Ground truth"):
        ard, judged = num(rows[method], "ARD"), num(rows[method], "ARD (judge)")
        assert ard > 0 and judged > 0 and abs(ard - judged) > 1e-4 * ard, method
    same, _, _ = evaluate_rows(trained, "eval_same_judge", f"judge_a_ckpt={trained['a']}")
    for method in ("M", "Ground truth"):
        assert num(same[method], "ARD (judge)") == pytest.approx(num(same[method], "ARD"), rel=1e-6)
        assert num(same[method], "ARD") == pytest.approx(num(rows[method], "ARD"), rel=1e-6)
    swapped, protocol, _ = evaluate_rows(trained, "eval_a_is_judge", f"a_ckpt={trained['judge']}")
    assert Path(protocol["ard_model"]).resolve() == trained["judge"]
    for method in ("M", "Ground truth"):
        assert num(swapped[method], "ARD") == pytest.approx(num(rows[method], "ARD (judge)"), rel=1e-6)


@pytest.mark.slow
def test_two_seeds_give_a_mean_and_a_spread(trained, table):
    rows, _, _ = table
    two, protocol, out = evaluate_rows(trained, "eval_seeds", "seeds=[0,1]")
    assert protocol["seeds"] == [0, 1]
    seeds = {r["method"]: r for r in read_table(out.with_name(out.name + "_seeds").with_suffix(".csv"))[0]}
    assert list(seeds) == ["M (seed 0)", "M (seed 1)", "M (std over 2 seeds)"]
    for col in ("L1", "DTW", "Jerk", "ARD"):
        a, b = num(seeds["M (seed 0)"], col), num(seeds["M (seed 1)"], col)
        # The seed changes the samples (the smoke A, 4 steps, reads nearly any motion alike: ARD may not move).
        assert a != b or col == "ARD", col
        assert num(two["M"], col) == pytest.approx((a + b) / 2, rel=1e-9), col
        assert num(seeds["M (std over 2 seeds)"], col) == pytest.approx(abs(a - b) / 2, rel=1e-6), col
        assert a == pytest.approx(num(rows["M"], col), rel=1e-9), col  # seed 0 alone is the default table's row
    # The baselines do not sample: one value, whatever the seeds.
    assert num(two["Mean pose"], "L1") == num(rows["Mean pose"], "L1")


@pytest.mark.slow
def test_ddpm_is_its_own_sampler(trained, table):
    rows, _, _ = table
    ddpm, protocol, _ = evaluate_rows(trained, "eval_ddpm", "sampler=ddpm")
    assert protocol["sampler"] == "DDPM-50" and protocol["steps"] == 50
    assert num(ddpm["M"], "L1") > 0 and num(ddpm["M"], "L1") != num(rows["M"], "L1")
    assert num(ddpm["Ground truth"], "note F1") == num(rows["Ground truth"], "note F1")  # the baselines do not sample


def test_generate_on_a_trained_m_uses_the_a_recorded_in_it(trained, tmp_path):
    """violin-generate on the checkpoint violin-train-m wrote: the A recorded in it (path and sha256) reads
    the motion back into replay.mid; once that path holds another A, the sha256 check refuses it."""
    import pretty_midi

    from violin_lightning import checkpoints, utils
    from violin_lightning.commands import generate as gen

    m = checkpoints.load_m(trained["m"])
    recorded = Path(m.hparams["a_checkpoint"])
    assert recorded.resolve() == trained["a"]
    assert m.hparams["a_sha256"] == hashlib.sha256(trained["a"].read_bytes()).hexdigest()
    audio = write_audio(tmp_path / "piece.wav", 3.0)
    r = gen.generate(audio, trained["m"], tmp_path / "out", steps=4, guide="none", video=False, progress=False)
    assert r["replay_notes"] is not None
    notes = pretty_midi.PrettyMIDI(str(tmp_path / "out" / "replay.mid")).instruments
    assert sum(len(i.notes) for i in notes) == r["replay_notes"]
    assert (tmp_path / "out" / "replay.wav").is_file()
    try:  # the recorded path now holds the judge A: same layout, other weights, other sha256
        utils.link_stable(trained["judge"], recorded)
        r = gen.generate(audio, trained["m"], tmp_path / "out2", steps=4, guide="none", video=False, progress=False)
    finally:
        utils.link_stable(trained["a"], recorded)
    assert r["replay_notes"] is None and not (tmp_path / "out2" / "replay.wav").exists()
    assert any(f"the A checkpoint at {recorded} is not the one recorded in {trained['m']} (sha256 differs)" in msg
               for msg in r["messages"]), r["messages"]  # fmt: skip


@pytest.mark.slow
def test_make_ablate_runs_phase_1_once_and_branches_two_arms_into_one_table(trained):
    """``make ablate`` on the smoke experiment: phase 1 runs once, both λ arms resume from the one
    phase1-end.ckpt it wrote (step 2) and train to step 4 in phase 2 with their own λ, and one table
    scores both arms and the baselines."""
    root = trained["root"]
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS")}
    out = subprocess.run(["make", "-s", "-C", str(ROOT), "ablate", "EXPERIMENT=smoke",
                          f"ARGS=paths.root_dir={root} --retrain-phase1 --no-guided"],
                         capture_output=True, text=True, env=env, timeout=1500)  # fmt: skip
    log = out.stdout + out.stderr
    assert out.returncode == 0, log[-3000:]
    assert log.count("phase 1: λ_ARD = 0 for 2 steps") == 1
    commands = [ln for ln in out.stdout.splitlines() if ln.startswith("+ ") and "violin-train-m" in ln]
    assert len(commands) == 2 and "trainer.max_steps=2" in commands[0] and " -m " in commands[1]
    phase1 = (root / "runs" / "m" / "phase1-end.ckpt").resolve()
    assert torch.load(phase1, weights_only=True)["global_step"] == 2
    assert f"ckpt_path={phase1}" in commands[1]  # every arm branches from this one file
    sweep = Path(re.search(r"^ablation: (.+)$", out.stdout, re.M).group(1))
    arms = {}
    for lam in ("0", "1.0"):
        arms[lam] = ckpt = torch.load(sweep / f"lambda_ard_{lam}" / "checkpoints" / "last.ckpt", weights_only=True)
        assert ckpt["global_step"] == 4 and ckpt["hyper_parameters"]["lambda_ard"] == float(lam)
        assert not (sweep / f"lambda_ard_{lam}" / "checkpoints" / "phase1-end.ckpt").exists()
    w0, w1 = arms["0"]["current_model_state"], arms["1.0"]["current_model_state"]
    assert any(not torch.equal(w0[k], w1[k]) for k in w0)  # the λ term moved the second arm elsewhere
    arm_log = "\n".join(p.read_text() for p in (sweep / "lambda_ard_1.0").rglob("*.log"))
    assert "branching at step 2 from a phase-1 checkpoint: phase 2 with λ_ARD=1" in arm_log
    rows, protocol = read_table(sweep / "table.csv")
    by = {r["method"]: r for r in rows}
    assert list(by) == ["M (λ_ARD=0)", "M (λ_ARD=1.0)", "Mean pose", "Other take (GT)", "Ground truth"]
    assert num(by["M (λ_ARD=0)"], "Jerk") != num(by["M (λ_ARD=1.0)"], "Jerk")  # two arms, two models, two rows
    assert num(by["Ground truth"], "string acc") == 1.0 and num(by["Mean pose"], "Jerk") < 1e-7
    assert set(protocol["checkpoints"]) == {"M (λ_ARD=0)", "M (λ_ARD=1.0)"}
