# @package _global_
trainer:
  max_steps: 30
  val_check_interval: 30
  profiler: simple
