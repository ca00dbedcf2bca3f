# @package _global_
# A research arm (docs/natural_motion.md, "Measured"): the feet's velocity in the pelvis frame against the take's.
model:
  loss_weights:
    foot: 1.0
