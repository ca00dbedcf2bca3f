# @package _global_
model:
  d_model: 512        # ours (EDGE's sizes)
  n_heads: 8          # ours
  d_ff: 1024          # ours
  n_enc: 5            # A: 5 encoder layers like M (ours)
  n_dec: 4            # ours
  dropout: 0.1        # ours
  lr: 1.0e-4          # ours
  weight_decay: 0.01  # ours
  warmup_steps: 1000  # ours
  attn_window: null       # paper: a transformer over the whole window
  string_features: false  # paper: joints only
  pitch_candidates: false # paper: one linear head
trainer:
  max_steps: 100000   # ours: the paper does not give A's schedule
  val_check_interval: 2000
callbacks:
  model_checkpoint:
    every_n_train_steps: 10000
