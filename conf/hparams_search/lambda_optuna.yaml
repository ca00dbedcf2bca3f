# @package _global_
# Optuna over λ_ARD (needs the [optuna] extra: hydra-optuna-sweeper).
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe
# The oracle's note F1 of the sampled validation windows: whether the motion plays the notes.
# Not val/ard: ARD is what L_ARD lowers, and it rewards motion that satisfies A without playing
# better (and a still pose, which A reads as silence; docs/results.md).
optimized_metric: val/oracle_note_f1
model:
  # The oracle's measures are read on this many validation batches (one is too noisy to rank λ).
  val_sample_batches: 8
hydra:
  mode: MULTIRUN
  # One directory per trial (two trials may draw the same λ).
  sweep:
    subdir: trial_${hydra.job.num}
  sweeper:
    direction: maximize
    n_trials: 8
    n_jobs: 1
    # A failed trial (an exception, or a metric that is not a number) is recorded as FAIL in the
    # study and the sweep goes on; the best of the completed trials is reported at the end.
    max_failure_rate: 1.0
    sampler:
      seed: ${seed}
    params:
      model.lambda_ard: interval(0.0, 3.0)
