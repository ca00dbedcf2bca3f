# @package _global_
# Sized for ~5 minutes on 2 CPU cores (about 0.35 s per step at batch 32 x 120 frames): the demo
# trains this A and the judge A, and must stay under 30 minutes with M.
# Eight training pieces are few: a transformer over the whole 4 s window learns their melodies
# (98 % of training frames' pitch right, 76 % of test frames'). Local attention (±1 frame a layer,
# ±4 over the 4 blocks) and the fingertip-to-string coordinates make A read pitch from where the
# fingers stop the strings instead. Window chosen on the validation pieces' note F1 after 1000 steps:
# ±1 0.693, ±2 0.669, ±4 0.665 (±8: 0.649 after 1200); at ±1, 0.679 after 750 steps.
# That A still read 85-89 % of unseen frames' pitch (errors ±1 semitone): it learned pitch bin by
# bin. The pitch candidates (gated kernels at each fingertip's stop on each string) leave it only
# the choice of fingertip and string: validation note F1 0.898 after 800 steps (0.887 after 600).
# The band is computed over its keys alone and the dropout masks are drawn as bytes (attention: banded,
# dropout_kind: bytes): the same network in about half the step time on 2 CPU cores (docs/benchmarks.md).
model:
  d_model: 64
  n_heads: 4
  d_ff: 128
  n_enc: 2
  n_dec: 2
  dropout: 0.1
  lr: 2.0e-3
  warmup_steps: 100
  attn_window: 1
  attention: banded
  dropout_kind: bytes
  string_features: true
  pitch_candidates: true
trainer:
  max_steps: 800
  val_check_interval: 200
callbacks:
  model_checkpoint:
    every_n_train_steps: 200
