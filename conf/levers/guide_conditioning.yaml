# @package _global_
# A research arm (docs/guided.md, "Guided training"): the guide as a second input stream of M, dropped for
# model.guide_dropout of the training windows (classifier-free). make study's levers stage trains it.
model:
  guide_conditioning: true
