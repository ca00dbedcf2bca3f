# Train T, the transcriber (audio -> frame-level MIDI), the front end of guided generation.
#   violin-train-t experiment=demo
defaults:
  - task: t
  - data: synthetic
  - model: t
  - callbacks: t
  - logger: tensorboard
  - trainer: cpu
  - paths: default
  - hydra: default
  - experiment: null
  - optional task_experiment@_global_: ${task}/${experiment}
  - debug: null
  - hparams_search: null
  - _self_

seed: 0
# Also run the test split after fitting, with the last checkpoint.
test: true
optimized_metric: val/note_f1
ckpt_path: null
# The last checkpoint is linked as <runs_dir>/t/<link_name>.ckpt.
link_name: latest
