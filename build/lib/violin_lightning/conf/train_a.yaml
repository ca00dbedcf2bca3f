# Train A, the audio generator (motion -> frame-level MIDI).
#   violin-train-a experiment=demo
defaults:
  - task: a
  - data: synthetic
  - model: a
  - callbacks: a
  - logger: tensorboard
  - trainer: cpu
  - paths: default
  - hydra: default
  - experiment: null
  # The per-task half of an experiment: conf/task_experiment/<task>/<experiment>.yaml
  - optional task_experiment@_global_: ${task}/${experiment}
  - debug: null
  - hparams_search: null
  - _self_

seed: 0
# Also run the test split after fitting, with the best/last checkpoint.
test: true
# The metric returned to a sweeper (Optuna) and printed at the end.
optimized_metric: val/note_f1
# Resume from a checkpoint ("last" = <run_dir>/checkpoints/last.ckpt of `ckpt_path`'s run).
ckpt_path: null
# The last checkpoint is linked as <runs_dir>/<task>/<link_name>.ckpt (e.g. a judge A: link_name=judge; null: no link).
link_name: latest
