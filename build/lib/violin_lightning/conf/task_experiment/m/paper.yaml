# @package _global_
model:
  d_model: 512        # ours (EDGE's sizes)
  n_heads: 8          # ours
  d_ff: 1024          # ours
  n_enc: 5            # paper: 5 encoder layers
  n_dec: 4            # paper: 4 decoder layers with long skips
  dropout: 0.1        # ours
  n_performers: 6     # paper: 6-d performer one-hot
  timesteps: 1000     # paper: 1000 denoising steps (T = 1000 implied)
  schedule: cosine    # ours (the paper cites improved DDPM)
  lambda_ard: 1.0     # ours (not given); the ablation arm 0 is the baseline
  lr: 1.0e-4          # ours
  weight_decay: 0.01  # ours
  warmup_steps: 1000  # ours
trainer:
  max_steps: 400000   # paper: 300k + 100k iterations
  val_check_interval: 5000
callbacks:
  model_checkpoint:
    every_n_train_steps: 10000
  ema:
    decay: 0.9999     # ours
  two_phase:
    switch_step: 300000   # paper: 300k iterations of L_pose, then 100k with L_dual
