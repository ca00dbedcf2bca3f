# @package _global_
model:
  d_model: 128
  n_heads: 4
  d_ff: 256
  n_enc: 3
  n_dec: 2
  dropout: 0.1
  lr: 1.0e-3
  warmup_steps: 100
trainer:
  max_steps: 2000
  val_check_interval: 250
