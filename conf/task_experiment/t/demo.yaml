# @package _global_
# Sized for a few minutes on 2 CPU cores, beside A, the judge A and M in the demo.
model:
  d_model: 64
  n_heads: 4
  d_ff: 128
  n_enc: 2
  n_dec: 2
  dropout: 0.1
  lr: 2.0e-3
  warmup_steps: 100
  attn_window: 2
trainer:
  max_steps: 600
  val_check_interval: 200
callbacks:
  model_checkpoint:
    every_n_train_steps: 200
