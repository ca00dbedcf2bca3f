# @package _global_
# T of the demo: it hears other violins, rooms and mixes (docs/transcription.md). Trained on the takes'
# own audio and on 4 randomised renderings of each training take (data.renderings=4; docs/guided.md,
# "Randomised renderings"), at width 128 with dropout 0.1. The band attention is computed over the band
# alone and the dropout masks are drawn as bytes (model.attention=banded, model.dropout_kind=bytes):
# at this width that makes a training step 0.6x as long on 2 CPU cores (make bench ARGS=t_step), so
# the T stage of make demo fits its budget. data.renderings=0 model.d_model=64 model.d_ff=128
# model.attention=masked model.dropout_kind=torch trains the previous T, which hears the synthesiser
# alone.
model:
  d_model: 128
  n_heads: 4
  d_ff: 256
  n_enc: 2
  n_dec: 2
  dropout: 0.1
  lr: 2.0e-3
  warmup_steps: 100
  attn_window: 2
  attention: banded
  dropout_kind: bytes
data:
  # Randomised renderings per training take, built by 2 processes (the demo's other stages are not
  # running then) and cached: about 130 s on 2 cores, once.
  renderings: 4
  prepare_workers: 2
trainer:
  max_steps: 1500
  val_check_interval: 500
callbacks:
  model_checkpoint:
    every_n_train_steps: 500
