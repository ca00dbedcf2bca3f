# Data-parallel training on every visible GPU (devices: -1), one process per GPU.
# data.batch_size stays the global batch: each rank loads batch_size / (world size x
# accumulate_grad_batches), and the ranks share out one global stream of windows and noise, with the
# masked losses normalised by the all-reduced count, so a run trains what one process trains at the
# same global batch (docs/design.md, "The global batch and DDP"). Validation and test are sharded by
# the data module (whole batches, round-robin); limit_val_batches counts each rank's batches.
defaults:
  - gpu
devices: -1
strategy: ddp
sync_batchnorm: false
# The data module shards training and evaluation itself; Lightning must not add its own sampler.
use_distributed_sampler: false
