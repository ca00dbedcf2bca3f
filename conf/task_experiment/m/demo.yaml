# @package _global_
# Sized for ~10 minutes of phase 1 on 2 CPU cores (about 0.3 s per step at batch 16 x 120 frames).
data:
  batch_size: 16
model:
  d_model: 128
  n_heads: 4
  d_ff: 256
  n_enc: 3
  n_dec: 2
  dropout: 0.0
  timesteps: 1000
  lr: 1.0e-3
  warmup_steps: 100
  val_sampler_steps: 20
  # The arm the guided default follows (violin-generate, runs/m/latest.ckpt): chosen on the validation
  # pieces by the rule of docs/guided.md (the best oracle note F1 with Jerk within 1.1x of the unguided
  # arm), which picked lambda_ard = 0; the ablation still trains and tables both arms, 0 and 1.0.
  lambda_ard: 0.0
trainer:
  max_steps: 2100
  val_check_interval: 500
callbacks:
  model_checkpoint:
    every_n_train_steps: 500
  ema:
    decay: 0.995
  two_phase:
    switch_step: 1800
