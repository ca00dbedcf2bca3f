# @package _global_
# One training and one validation batch, no checkpoints or logs written.
trainer:
  fast_dev_run: true
  max_steps: 1
test: false
