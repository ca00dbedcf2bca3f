# @package _global_
model:
  d_model: 128
  n_heads: 4
  d_ff: 256
  n_enc: 3
  n_dec: 2
  dropout: 0.0
  lr: 5.0e-4
  warmup_steps: 100
  val_sampler_steps: 20
trainer:
  max_steps: 3000
  val_check_interval: 500
callbacks:
  two_phase:
    switch_step: 2400
