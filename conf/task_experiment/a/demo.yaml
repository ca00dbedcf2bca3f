# @package _global_
# Sized for ~4 minutes on 2 CPU cores (about 0.2 s per step at batch 32 x 120 frames).
model:
  d_model: 64
  n_heads: 4
  d_ff: 128
  n_enc: 2
  n_dec: 2
  dropout: 0.1
  lr: 2.0e-3
  warmup_steps: 100
trainer:
  max_steps: 1200
  val_check_interval: 300
callbacks:
  model_checkpoint:
    every_n_train_steps: 300
