# @package _global_
# A research arm (docs/guided.md): guide conditioning with the training guide shifted by up to 2 frames (the
# timing errors of a transcription).
model:
  guide_conditioning: true
  guide_jitter: 2
