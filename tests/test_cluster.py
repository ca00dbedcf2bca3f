"""Scale-out pieces: the submitit launchers (stable paths, requeue that resumes, ``make ablate`` through
``hydra/launcher=submitit_local`` giving the plain run's table), the paper's sampler in the paper's
evaluation, fp32 sampling under bf16 autocast, and ``model.compile``."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import compose_config
from violin_lightning.launcher import launcher_active, pin_paths, resume_overrides
from violin_lightning.metrics.table import read_table

ROOT = Path(__file__).resolve().parent.parent


def test_pin_paths_makes_every_path_absolute_and_adds_the_root(tmp_path):
    got = pin_paths(["experiment=smoke", "paths.runs_dir=runs", "ckpt_path=runs/m/phase1-end.ckpt",
                     "model.lambda_ard=0,1.0",
                     "paths.data_dir=/data/x", "ckpt=mean", "model.a_checkpoint=null", "seed=3"],
                     cwd=tmp_path)  # fmt: skip
    assert got == ["experiment=smoke", f"paths.runs_dir={tmp_path}/runs",
                   f"ckpt_path={tmp_path}/runs/m/phase1-end.ckpt",
                   "model.lambda_ard=0,1.0", "paths.data_dir=/data/x", "ckpt=mean", "model.a_checkpoint=null", "seed=3",
                   f"paths.root_dir={tmp_path}"]  # fmt: skip
    assert pin_paths(["paths.root_dir=work"], cwd=tmp_path) == [f"paths.root_dir={tmp_path}/work"]


def test_a_requeued_job_resumes_from_its_own_last_checkpoint(tmp_path):
    ov = ["experiment=smoke", "ckpt_path=/runs/m/phase1-end.ckpt", "model.lambda_ard=1.0"]
    assert resume_overrides(ov, tmp_path) == ov  # nothing written yet: it starts again as it first did
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "last.ckpt").write_bytes(b"x")
    assert resume_overrides(ov, tmp_path) == ["experiment=smoke", "model.lambda_ard=1.0",
                                              f"ckpt_path={tmp_path.resolve()}/checkpoints/last.ckpt"]  # fmt: skip


def test_the_launcher_configs_compose_with_the_cluster_keys():
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train_m",
                      overrides=["experiment=smoke", "hydra/launcher=submitit_slurm", "hydra.launcher.gpus_per_node=8",
                                            "hydra.launcher.partition=gpu"], return_hydra_config=True)  # fmt: skip
    lc = cfg.hydra.launcher
    assert lc._target_ == "hydra_plugins.violin_lightning_launcher.submitit.SlurmLauncher"
    assert (lc.partition, lc.gpus_per_node, lc.tasks_per_node, lc.nodes) == ("gpu", 8, 8, 1)
    assert lc.timeout_min > 0 and lc.max_num_timeout > 0 and lc.signal_delay_s > 0
    assert launcher_active(["hydra/launcher=submitit_slurm"]) and not launcher_active(["hydra/launcher=basic", "x=1"])


def _ablate(root: Path, *more: str) -> tuple[Path, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS")}
    # This checkout's package in every process (the console scripts, the submitit jobs), whatever is installed.
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    out = subprocess.run([sys.executable, "-m", "violin_lightning.commands.ablate", "experiment=smoke",
                          f"paths.root_dir={root}",
                          "--no-guided", *more], cwd=ROOT, capture_output=True, text=True, env=env,
                          timeout=1500)  # fmt: skip
    log = out.stdout + out.stderr
    assert out.returncode == 0, log[-3000:]
    return Path(re.search(r"^ablation: (.+)$", out.stdout, re.M).group(1)), log


@pytest.mark.slow
def test_make_ablate_through_submitit_local_gives_the_plain_runs_table(tmp_path):
    """The λ arms and the evaluation as submitit jobs (separate processes, the SLURM code path on one
    machine) give the table of the plain local run: the same rows, the same numbers."""
    from violin_lightning.commands.train import train

    train(compose_config("train_a", tmp_path, [f"paths.output_dir={tmp_path}/run_a"]))
    plain, _ = _ablate(tmp_path, "--retrain-phase1")
    sub, log = _ablate(tmp_path, "hydra/launcher=submitit_local")
    assert "phase 1: reusing" in log
    assert len(list(sub.glob(".submitit/[0-9]*"))) == 2  # each arm was its own submitit job
    assert len(list((sub / "evaluate").glob(".submitit/[0-9]*"))) == 1  # and so was the evaluation
    rows_p, prot_p = read_table(plain / "table.csv")
    rows_s, prot_s = read_table(sub / "table.csv")
    assert [r["method"] for r in rows_p] == ["M (λ_ARD=0)", "M (λ_ARD=1.0)", "Mean pose", "Other take (GT)",
                                             "Ground truth"]
    assert rows_p[0]["Jerk"] != rows_p[1]["Jerk"]  # two arms, two models

    def scores(rows):  # every column but the wall time per window
        return [{k: v for k, v in r.items() if k != "s/window"} for r in rows]

    assert scores(rows_s) == scores(rows_p)  # bit-equal numbers, read back from the CSVs
    assert {k for k in prot_p if prot_s.get(k) != prot_p[k]} == {"checkpoints"}  # only the arms' folders differ
    assert set(prot_s["checkpoints"]) == set(prot_p["checkpoints"])


# ---------------------------------------------------------------------------------- the paper's sampler


def test_the_paper_evaluates_with_ddpm_over_all_1000_steps_and_its_protocol_says_so(tmp_path):
    """``violin-evaluate experiment=paper``'s config (a real run would synthesise 6 h of data): DDPM
    over all of M's T = 1000 timesteps, and the protocol line of its table reads DDPM-1000."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from violin_lightning.metrics.table import format_table, sampler_protocol
    from violin_lightning.models.diffusion import GaussianDiffusion

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        ev = compose("evaluate", overrides=["experiment=paper", "paths.output_dir=."])
        m = compose("train_m", overrides=["experiment=paper", "paths.output_dir=."])
        demo = compose("evaluate", overrides=["experiment=demo", "paths.output_dir=."])
    assert (ev.sampler, ev.steps, int(m.model.timesteps)) == ("ddpm", 1000, 1000)
    assert (demo.sampler, demo.steps) == ("ddim", 50)  # DDIM stays the fast option elsewhere
    d = GaussianDiffusion(int(m.model.timesteps), str(m.model.schedule))
    assert d.evaluations(ev.sampler, ev.steps) == 1000  # the full chain, not a respaced one
    assert d.respace(ev.steps)["timesteps"].tolist() == list(range(1000))
    prot = sampler_protocol(ev.sampler, ev.steps, ev.eta, m.model.timesteps)
    assert prot == {"sampler": "DDPM-1000", "steps": 1000}
    text = format_table([{"method": "M", "L1": 0.1}], ["method", "L1"],
                        prot | {"seeds": [0], "n_windows": 1, "ard_model": "a"})
    assert "- sampler: DDPM-1000\n- steps: 1000\n" in text
    # DDPM with fewer steps than M's timesteps is respaced, and says so; DDIM states its steps and eta.
    assert sampler_protocol("ddpm", 250, 0.0, 1000) == {"sampler": "DDPM-250 (respaced from 1000)", "steps": 250}
    assert sampler_protocol("ddpm", 50, 1.0, 50) == {"sampler": "DDPM-50", "steps": 50}
    assert sampler_protocol("ddim", 50, 0.0, 1000) == {"sampler": "DDIM-50 (eta 0.0)", "steps": 50}
    with pytest.raises(ValueError, match="unknown sampler 'plms'"):
        sampler_protocol("plms", 50, 0.0, 1000)


# ---------------------------------------------------------------------------------- sampling precision


def _tiny_m(**kw):
    import torch

    from tests.test_motion_diffusion import make_m

    torch.manual_seed(0)
    return make_m(**kw)


def test_sampling_is_float32_and_equal_to_the_fp32_path_under_bf16_autocast():
    """``M.sample`` under a CPU bf16 autocast (what bf16-mixed validation opens) gives float32 motion,
    bit-equal to the sample drawn without autocast; the same network under autocast does run in bf16
    (so the guard, not the inputs, keeps the sampler in float32)."""
    import torch

    from tests.test_motion_diffusion import N_MELS

    m = _tiny_m()
    torch.nn.init.normal_(m.net.out.weight, std=0.2)  # M's output layer starts at zero (the mean pose)
    mel, perf = torch.randn(1, 8, N_MELS), torch.zeros(1, dtype=torch.long)

    def draw():
        return m.sample(mel, perf, steps=2, generator=torch.Generator().manual_seed(0))

    ref = draw()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = draw()
        assert m.net.out(torch.randn(2, m.hparams.d_model)).dtype == torch.bfloat16  # autocast is live here
    assert ref.dtype == got.dtype == torch.float32
    assert torch.equal(got, ref)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        raw = m.sample.__wrapped__(m, mel, perf, steps=2, generator=torch.Generator().manual_seed(0))
    assert not torch.equal(raw.float(), ref)  # without the guard the bf16 rounding shows


# ---------------------------------------------------------------------------------- torch.compile


def test_compile_keeps_the_state_dict_keys_of_m_and_a():
    """``model.compile=true`` compiles the trunk in place: the same ``state_dict`` keys as the eager
    model (no ``_orig_mod.``), in M and in A."""
    from tests.test_motion_diffusion import make_m
    from violin_lightning.models.audio_generator import AudioGeneratorModule

    eager, comp = make_m(), make_m(compile=True)
    assert comp.apply_compile() and not eager.apply_compile()
    assert comp.net.trunk._compiled_call_impl is not None and eager.net.trunk._compiled_call_impl is None
    assert list(comp.state_dict()) == list(eager.state_dict())
    assert comp.hparams.compile is True and eager.hparams.compile is False
    a_kw = dict(d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, fps=30.0, log_media=False)
    a_e, a_c = AudioGeneratorModule(**a_kw), AudioGeneratorModule(**a_kw, compile=True)
    a_c.apply_compile()
    assert a_c.transformer._compiled_call_impl is not None
    assert list(a_c.state_dict()) == list(a_e.state_dict())


@pytest.mark.slow
def test_training_m_compiled_writes_eager_keys_and_matches_the_eager_run(tmp_path):
    """``violin-train-m model.compile=true`` on the smoke experiment (inductor on the CPU, EMA on):
    last.ckpt has the eager keys (no ``_orig_mod.``), loads into an eager M, and its weights match the
    eager run's after the same 4 steps (inductor reorders float sums: 1e-4 relative)."""
    import torch

    from violin_lightning.commands.train import train

    ov = ["model.compute_ard=false", "model.lambda_ard=0"]
    train(compose_config("train_m", tmp_path, [f"paths.output_dir={tmp_path}/eager", *ov]))
    train(compose_config("train_m", tmp_path, [f"paths.output_dir={tmp_path}/comp", "model.compile=true", *ov]))
    e = torch.load(tmp_path / "eager" / "checkpoints" / "last.ckpt", weights_only=True)
    c = torch.load(tmp_path / "comp" / "checkpoints" / "last.ckpt", weights_only=True)
    assert c["hyper_parameters"]["compile"] is True and c["global_step"] == e["global_step"] == 4
    assert not [k for k in c["state_dict"] if "_orig_mod" in k]
    assert list(c["state_dict"]) == list(e["state_dict"])
    for k, v in e["state_dict"].items():
        torch.testing.assert_close(c["state_dict"][k], v, rtol=1e-4, atol=1e-5, msg=k)
