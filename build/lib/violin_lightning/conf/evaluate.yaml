# Evaluate a trained M checkpoint on the test split: Table 1 (L1, DTW, Jerk, ARD) and more.
#   violin-evaluate ckpt=runs/m/latest.ckpt
defaults:
  - task: evaluate
  - data: synthetic
  - trainer: cpu
  - paths: default
  - hydra: default
  - experiment: null
  - optional task_experiment@_global_: ${task}/${experiment}
  - _self_

seed: 0
# M checkpoint(s) to evaluate: a path, or a mapping {arm name: path}.
ckpt: ${paths.runs_dir}/m/latest.ckpt
# The A that scores ARD; null = the A stored in M's checkpoint. judge_a: a second A (another seed).
a_ckpt: null
judge_a_ckpt: null
sampler: ddim
steps: 50
eta: 0.0
seeds: [0]
# Number of test windows (null = all).
n_windows: null
device: auto
out: ${paths.output_dir}/table
