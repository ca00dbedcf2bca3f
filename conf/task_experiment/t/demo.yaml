# @package _global_
# Sized for about 5 minutes on 2 CPU cores, beside A, the judge A and M in the demo. Trained on the
# takes' own audio alone (data.renderings=0), at 600 steps T read test note F1 0.957 and the guided
# M's string accuracy was 0.941; at 1500, 0.965 and 0.956. On the randomised renderings (below) it
# reads 0.942 and the guide's string accuracy is 0.915, and it reads FluidSynth violins at note F1
# 0.76 instead of 0.13 (docs/guided.md, "Randomised renderings").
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
data:
  # T hears randomised renderings (docs/guided.md, "Randomised renderings"): 4 per training take,
  # built by 2 processes (the demo's other stages are not running then).
  renderings: 4
  prepare_workers: 2
trainer:
  max_steps: 1500
  val_check_interval: 500
callbacks:
  model_checkpoint:
    every_n_train_steps: 500
