# @package _global_
# Sized for about 5 minutes on 2 CPU cores, beside A, the judge A and M in the demo. Trained on the
# takes' own audio alone (data.renderings=0, the demo's default), at 600 steps T read test note F1
# 0.957 and the guided M's string accuracy was 0.941; at 1500, 0.965 and 0.956. On randomised
# renderings (data.renderings=4) it reads FluidSynth violins at note F1 0.76 instead of 0.13, but the
# guide's string accuracy on the demo's own audio falls to 0.915 (docs/guided.md, "Randomised
# renderings"): train T that way for recordings of your own; the demo keeps the own-audio T until a T
# holds both.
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
  # Randomised renderings per training take (docs/guided.md, "Randomised renderings"): 0 here; 4 for a
  # T that hears recordings, built by 2 processes (the demo's other stages are not running then).
  renderings: 0
  prepare_workers: 2
trainer:
  max_steps: 1500
  val_check_interval: 500
callbacks:
  model_checkpoint:
    every_n_train_steps: 500
