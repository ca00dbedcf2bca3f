model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "step{step:07d}"
  auto_insert_metric_name: false
  every_n_train_steps: 500
  save_top_k: -1
  save_last: true
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
progress_bar:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 10
# A NaN or infinite loss: stop (the checkpoints on disk are of earlier steps) or skip the step (docs/faults.md).
nonfinite:
  _target_: violin_lightning.faults.NonFiniteLoss
  action: stop
  max_skips: 10
# The last step: write last.ckpt there, also when max_steps is not a multiple of every_n_train_steps.
final:
  _target_: violin_lightning.faults.FinalCheckpoint
# SIGTERM (pre-emption): write last.ckpt at the end of the running step, then exit 143 (docs/faults.md).
preemption:
  _target_: violin_lightning.faults.PreemptionCheckpoint
