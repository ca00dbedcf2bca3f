_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
# bf16 matmuls are ~400x slower than fp32 on these CPUs: CPU runs use 32-bit.
precision: 32-true
# Counting is in iterations, not epochs.
max_steps: 1000
max_epochs: -1
val_check_interval: 250
check_val_every_n_epoch: null
log_every_n_steps: 10
num_sanity_val_steps: 0
gradient_clip_val: 1.0
deterministic: false
default_root_dir: ${paths.output_dir}
enable_model_summary: true
