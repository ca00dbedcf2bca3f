# @package _global_
model:
  d_model: 32
  n_heads: 2
  d_ff: 64
  n_enc: 2
  n_dec: 1
  dropout: 0.0
  warmup_steps: 1
  attention: banded       # as the demo's T
  dropout_kind: bytes
