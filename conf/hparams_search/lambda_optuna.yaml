# @package _global_
# Optuna over λ_ARD (needs the [optuna] extra: hydra-optuna-sweeper).
defaults:
  - override /hydra/sweeper: optuna
optimized_metric: val/ard
hydra:
  mode: MULTIRUN
  sweeper:
    direction: minimize
    n_trials: 8
    n_jobs: 1
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
    params:
      model.lambda_ard: interval(0.0, 3.0)
