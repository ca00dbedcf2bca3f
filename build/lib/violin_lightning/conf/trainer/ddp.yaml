defaults:
  - gpu
devices: -1
strategy: ddp
sync_batchnorm: false
use_distributed_sampler: false
