# Train M, the motion generator (audio -> motion, x0-predicting DDPM).
#   violin-train-m experiment=demo
defaults:
  - task: m
  - data: synthetic
  - model: m
  - callbacks: m
  - logger: tensorboard
  - trainer: cpu
  - paths: default
  - hydra: default
  - experiment: null
  - optional task_experiment@_global_: ${task}/${experiment}
  # research arms that compose loss terms and the guide stream (conf/levers/; make study trains them)
  - levers: null
  - debug: null
  - hparams_search: null
  - _self_

seed: 0
test: false
optimized_metric: val/ard
ckpt_path: null
# The last checkpoint is linked as <runs_dir>/<task>/<link_name>.ckpt (e.g. a judge A: link_name=judge; null: no link).
link_name: latest
