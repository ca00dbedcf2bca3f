# @package _global_
# Seconds on a CPU: for tests and for checking that a pipeline runs end to end.
data:
  fps: 30
  window: 32
  hop: 32
  batch_size: 4
  train_windows_per_epoch: 64
  synthesize:
    n_performers: 2
    n_pieces: 4
    piece_seconds: 6.0
trainer:
  max_steps: 4
  val_check_interval: 2
  limit_val_batches: 2
  limit_test_batches: 2
  log_every_n_steps: 1
callbacks:
  model_checkpoint:
    every_n_train_steps: 2
paths:
  data_dir: ${paths.root_dir}/data/smoke
