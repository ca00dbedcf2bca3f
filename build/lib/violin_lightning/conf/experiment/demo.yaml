# @package _global_
# Minutes on 2 CPU cores. 30 fps halves the frames of the paper's 60 fps; 4 s windows.
data:
  fps: 30
  window: 120
  hop: 120
  batch_size: 32
  train_windows_per_epoch: 4096
  synthesize:
    n_performers: 6
    n_pieces: 12
    piece_seconds: 40.0
paths:
  data_dir: ${paths.root_dir}/data/demo
