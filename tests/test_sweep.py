"""The Optuna sweeper option (``hparams_search=lambda_optuna``): a failed trial does not end the
sweep. A real Hydra multirun of ``violin-train-m`` on the smoke experiment, in a subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent


def test_optuna_sweep_survives_a_failed_trial(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    cmd = [
        sys.executable, "-c", "from violin_lightning.commands.train import main_m; main_m()", "-m",
        "experiment=smoke", "hparams_search=lambda_optuna", f"paths.root_dir={tmp_path}",
        f"hydra.sweep.dir={sweep}", "hydra.sweeper.n_trials=4",
        "hydra/sweeper/sampler=random",
        # λ = -1 is refused by M (ValueError): those trials fail; λ = 0 trains without A.
        "model.lambda_ard=choice(-1.0,0.0)", "optimized_metric=val/l1", "test=false", "link_name=null",
        "callbacks.progress_bar=null", "trainer.enable_model_summary=false",
    ]  # fmt: skip
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-4000:]
    # Each trial is a job directory holding its overrides; the failed ones say why in the log.
    lambdas = {}
    for job in sorted(sweep.glob("trial_*")):
        overrides = yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text())
        lam = float(next(o.split("=", 1)[1] for o in overrides if o.startswith("model.lambda_ard=")))
        lambdas[int(job.name.removeprefix("trial_"))] = (lam, (job / "checkpoints" / "last.ckpt").is_file())
    assert len(lambdas) == 4, lambdas
    failed = [j for j, (lam, _) in lambdas.items() if lam < 0]
    completed = [j for j, (lam, _) in lambdas.items() if lam == 0]
    assert failed and completed, lambdas  # the seeded sampler drew both values
    assert all(not ok for j, (_, ok) in lambdas.items() if j in failed)
    assert all(ok for j, (_, ok) in lambdas.items() if j in completed)
    assert log.count("lambda_ard must be >= 0") >= len(failed)
    # The sweep still ended with the best completed trial.
    res = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    assert float(res["best_params"]["model.lambda_ard"]) == 0.0
    assert res["best_value"] > 0.0
