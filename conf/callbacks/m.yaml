defaults:
  - default
ema:
  _target_: lightning.pytorch.callbacks.EMAWeightAveraging
  decay: 0.999
  # Normalisation statistics and the noise schedule are copied, not averaged.
  use_buffers: false
# The paper's schedule: L_pose until switch_step, then L_pose + λ_ARD·L_ARD (λ from model.lambda_ard).
two_phase:
  _target_: violin_lightning.callbacks.two_phase.TwoPhaseFineTuning
  switch_step: 300000
  lambda_ard: ${model.lambda_ard}
  reset_optimizer: false
  link: ${paths.runs_dir}/m/phase1-end.ckpt
# Skeleton frames (ground truth vs sampled), piano rolls (ground truth vs A(x̂0)) and, with audio, one clip of what
# the sampled motion plays (A's reading rendered by the replay writer) in TensorBoard. The rolls and the audio need
# M to have A loaded.
media:
  _target_: violin_lightning.callbacks.media.MotionMediaCallback
  every_n_val: 1
  n_frames: 4
  camera: side
  audio: true
  # null: A's media_sample_rate (conf/model/a.yaml).
  audio_sample_rate: null
