# The embedded default: takes from the synthetic violinist, created on first use.
_target_: violin_lightning.data.datamodule.ViolinDataModule
data_dir: ${paths.data_dir}
cache_dir: ${paths.cache_dir}
fps: 60
sample_rate: 24000
n_mels: 128
pitch_min: 55
pitch_max: 102
window: 480
hop: 480
n_prev: 4
# The global batch: samples per optimizer step over all ranks and gradient-accumulation micro-batches.
# Each rank loads batch_size / (world size x trainer.accumulate_grad_batches) per micro-batch; it must
# divide (an error names the numbers). Validation/test batches: eval_batch_size (default batch_size),
# each evaluated whole on one rank, the batches dealt out round-robin.
batch_size: 16
train_windows_per_epoch: 4096
num_workers: 0
pin_memory: false
persistent_workers: false
max_gap_frames: 12
max_masked_fraction: 0.2
val_fraction: 0.15
test_fraction: 0.15
split_file: null
seed: ${seed}
# T's randomised renderings (violin_lightning/data/renderings.py): this many renderings per training
# take under seeded draws of instrument, room, chain, noise and accompaniment, their log-mel cached
# once; a training window hears the take's own audio with probability plain_share, else one of them.
# 0 (A and M): the take's own audio only. T's experiments set it (conf/task_experiment/t/).
renderings: 0
renderings_seed: 0
plain_share: 0.25
# Processes that build the cache's entries (and T's renderings) when prepare_data runs.
prepare_workers: 1
performers: null
# "synthetic": when data_dir holds no takes, prepare_data synthesises them first (violin-synth
# arguments below). data=takes sets "takes": recorded takes only, never synthesised.
source: synthetic
synthesize:
  n_performers: 6
  n_pieces: 12
  piece_seconds: 30.0
  seed: 0
  source: melody
  workers: 1
# Validation and test batches (null: batch_size).
eval_batch_size: null
# The mel's STFT size (null: the smallest power of two of at least 4 hops) and band (fmax null: sample_rate / 2).
n_fft: null
fmin: 30.0
fmax: null
# A take that cannot be prepared stops the run (raise) or is left out with a warning (skip).
on_error: raise
