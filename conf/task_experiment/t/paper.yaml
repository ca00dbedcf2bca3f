# @package _global_
# The paper has no transcriber (guided generation goes past it): our sizes, for the paper's data.
model:
  d_model: 256        # ours
  n_heads: 4          # ours
  d_ff: 512           # ours
  n_enc: 4            # ours
  n_dec: 3            # ours
  dropout: 0.1        # ours
  lr: 3.0e-4          # ours
  warmup_steps: 1000  # ours
trainer:
  max_steps: 100000   # ours
  val_check_interval: 2000
callbacks:
  model_checkpoint:
    every_n_train_steps: 10000
