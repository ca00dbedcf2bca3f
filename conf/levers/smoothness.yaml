# @package _global_
# A research arm (docs/natural_motion.md, "Measured"): losses on x0's first and second differences along time.
model:
  loss_weights:
    motion_velocity: 1.0
    acceleration: 1.0
