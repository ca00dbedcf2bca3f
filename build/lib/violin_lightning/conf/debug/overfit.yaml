# @package _global_
# Overfit a few batches: the loss must fall.
trainer:
  overfit_batches: 2
  max_steps: 200
  val_check_interval: 50
