# Recorded takes on disk (see README, "Takes: the data contract"). Nothing is synthesised: with
# source: takes the data module ignores data.synthesize, whatever an experiment sets there, and a
# data_dir without takes is an error naming it. The other keys are synthetic.yaml's (batch_size: the
# global batch over ranks and gradient accumulation).
defaults:
  - synthetic
source: takes
# The folder of recorded takes: required (data.data_dir=...).
data_dir: null
