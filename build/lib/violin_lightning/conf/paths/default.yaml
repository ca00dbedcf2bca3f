# All paths are relative to the directory the command runs in (the repository root for `make`).
root_dir: .
data_dir: ${paths.root_dir}/data/synthetic
cache_dir: ${paths.root_dir}/cache
runs_dir: ${paths.root_dir}/runs
# Where this run writes (logs, checkpoints, the resolved config). Set by Hydra.
output_dir: ${hydra:runtime.output_dir}
