# @package _global_
# The paper's numbers. Values marked "ours" are decisions for what the paper leaves open (docs/paper.md).
# Shared part (data); the per-task part is task_experiment/<task>/paper.yaml.
data:
  fps: 60             # paper: 60 fps
  window: 480         # paper: 8 s windows at 60 fps
  hop: 480
  n_mels: 128         # paper: 128-bin mel spectrogram
  n_prev: 4           # paper: previous 4 frames
  batch_size: 260     # paper: batch 260
  num_workers: 4      # ours (GPU machines)
  pin_memory: true
  persistent_workers: true
  synthesize:
    n_performers: 6   # paper: 6 performers
    n_pieces: 81      # paper: 81 pieces, about 6 h
    piece_seconds: 270.0
