# @package _global_
# A research arm (docs/natural_motion.md, "Measured"): each bone's length in M's x0 estimate against the take's.
model:
  loss_weights:
    bone: 1.0
